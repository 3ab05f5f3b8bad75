/* Normalization: coef(n) for every (model, evaluator, normalization), in
 * double, once per material.
 *
 * Every row's defining integral is a combination of the lobe's moments
 * M_j(a) = Int_a^1 g(c) c^j dc (docs/brdf.md derives them):
 *   Phong, NDF:                  Int = M_0(0)
 *   modified Phong, heightfield: Int = M_1(0)
 *   Blinn RDF (c = cos(t/2), cos t = 2c^2 - 1, d(cos t) = 4c dc):
 *                                Int = 4 M_1(1/sqrt2)
 *   modified Blinn RDF:          Int = 8 M_3(1/sqrt2) - 4 M_1(1/sqrt2)
 * and coef = 1 / (2 pi Int).
 *
 * The moments in closed form:
 *   pow:  Int_a^1 c^(n+j) dc = -expm1((n+j+1) log a) / (n+j+1)
 *         (expm1: no cancellation when n -> 0).
 *   cs_k: with s = k/n <= 1 (the material guarantees k <= n) and
 *         u = 1 + (c-1)/s, c = (1-s) + s u, dc = s du,
 *         M_j = s sum_i C(j,i) (1-s)^(j-i) s^i (1 - u_lo^(k+i+1)) / (k+i+1),
 *         u_lo = max(0, 1 - (1-a)/s): a sum of positive terms, so it is
 *         accurate for every n, 1 <= n <= 1e6, with no cancellation.
 *   cs_16 as published: the base is not clamped and s = 16/n is unbounded
 *         for small n (the binomial sum would cancel), so the degree-19
 *         polynomial is integrated by 16-point Gauss-Legendre, exact for
 *         degree <= 31 up to rounding.
 *   Schlick: a rational function; adaptive Gauss-Kronrod to 1e-14. */
#include <math.h>

#include "brdf_internal.h"

/* Gauss-Legendre nodes/weights on [-1, 1] by Newton on P_m. */
static void gauss_legendre(int m, double *x, double *w)
{
        for (int i = 0; i < (m + 1) / 2; i++) {
                double z = cos(BRDF_PI * (i + 0.75) / (m + 0.5)), pp = 1, z1;

                do {
                        double p1 = 1, p2 = 0;

                        for (int j = 1; j <= m; j++) {
                                double p3 = p2;

                                p2 = p1;
                                p1 = ((2.0 * j - 1) * z * p2 - (j - 1.0) * p3) / j;
                        }
                        pp = m * (z * p1 - p2) / (z * z - 1);
                        z1 = z;
                        z = z1 - p1 / pp;
                } while (fabs(z - z1) > 1e-15);
                x[i] = -z;
                x[m - 1 - i] = z;
                w[i] = w[m - 1 - i] = 2 / ((1 - z * z) * pp * pp);
        }
}

static double moment_pow(double n, int j, double a)
{
        double e = n + j + 1;

        if (a <= 0)
                return 1 / e;
        return -expm1(e * log(a)) / e;
}

static double binom(int j, int i)
{
        static const double t[4][4] = {
                { 1, 0, 0, 0 }, { 1, 1, 0, 0 }, { 1, 2, 1, 0 }, { 1, 3, 3, 1 },
        };

        return t[j][i];
}

static double moment_cs(double n, int k, int j, double a)
{
        double s = k / n, ulo = 1 - (1 - a) / s, sum = 0;

        if (ulo < 0)
                ulo = 0;
        for (int i = 0; i <= j; i++) {
                double e = k + i + 1;

                sum += binom(j, i) * pow(1 - s, j - i) * pow(s, i) *
                       (ulo > 0 ? -expm1(e * log(ulo)) : 1.0) / e;
        }
        return s * sum;
}

static double moment_paper(const struct brdf_material *m, int j, double a)
{
        double x[16], w[16], lo, sum = 0, n = m->p.n;

        lo = cos(fmin(6.0 / sqrt(n), BRDF_PI / 2));
        if (lo < a)
                lo = a;
        gauss_legendre(16, x, w);
        for (int i = 0; i < 16; i++) {
                double c = lo + (1 - lo) * 0.5 * (x[i] + 1);
                double u = (n / 16) * (c - 1) + 1;

                u *= u;
                u *= u;
                u *= u;
                u *= u;
                sum += w[i] * u * pow(c, j);
        }
        return sum * 0.5 * (1 - lo);
}

struct moment_ctx {
        const struct brdf_material *m;
        int j;
};

static double moment_integrand(double c, void *ctx)
{
        const struct moment_ctx *q = ctx;

        return brdf_lobe(q->m, c) * pow(c, q->j);
}

double brdf_lobe_moment(const struct brdf_material *m, int j, double a)
{
        struct moment_ctx q = { m, j };
        double pts[16];
        int np;

        if (m->k == 0)
                return moment_pow(m->p.n, j, a);
        if (m->p.evaluator == BRDF_EVAL_CS16_PAPER)
                return moment_paper(m, j, a);
        if (m->k > 0)
                return moment_cs(m->p.n, m->k, j, a);
        np = brdf_lobe_breaks(m, a, pts, 16);
        return brdf_quad_breaks(moment_integrand, &q, pts, np, 1e-14);
}

double brdf_model_integral(const struct brdf_material *m)
{
        const double h = sqrt(0.5);

        switch (m->p.model) {
        case BRDF_PHONG:
        case BRDF_BLINN_NDF:
                return brdf_lobe_moment(m, 0, 0);
        case BRDF_PHONG_MODIFIED:
        case BRDF_BLINN_HEIGHTFIELD:
                return brdf_lobe_moment(m, 1, 0);
        case BRDF_BLINN:
                return 4 * brdf_lobe_moment(m, 1, h);
        case BRDF_BLINN_MODIFIED:
        default:
                return 8 * brdf_lobe_moment(m, 3, h) - 4 * brdf_lobe_moment(m, 1, h);
        }
}

/* Table 1, middle column: closed forms for exact cos^n. */
static double coef_analytic(enum brdf_model model, double n)
{
        const double pi = BRDF_PI;

        switch (model) {
        case BRDF_PHONG:
        case BRDF_BLINN_NDF:
                return (n + 1) / (2 * pi);
        case BRDF_PHONG_MODIFIED:
        case BRDF_BLINN_HEIGHTFIELD:
                return (n + 2) / (2 * pi);
        case BRDF_BLINN:
                return (n + 2) / (4 * pi * (2 - exp2(-n / 2)));
        case BRDF_BLINN_MODIFIED:
        default:
                return (n + 2) * (n + 4) / (8 * pi * (exp2(-n / 2) + n));
        }
}

/* Table 1, right column: the paper's least-squares fits for cs_16. */
static double coef_paper(enum brdf_model model, double n)
{
        const double pi = BRDF_PI;

        switch (model) {
        case BRDF_PHONG:
        case BRDF_BLINN_NDF:
                return 1.063 * n / (2 * pi);
        case BRDF_PHONG_MODIFIED:
        case BRDF_BLINN_HEIGHTFIELD:
                return (1.063 * n + 1) / (2 * pi);
        case BRDF_BLINN:
                return (1.068 * n + 0.96) / (8 * pi);
        case BRDF_BLINN_MODIFIED:
        default:
                return (1.027 * n + 4.8) / (8 * pi);
        }
}

double brdf_coef_of(const struct brdf_material *m)
{
        switch (m->p.normalization) {
        case BRDF_NORM_NONE:
                return 1;
        case BRDF_NORM_ANALYTIC:
                return coef_analytic(m->p.model, m->p.n);
        case BRDF_NORM_PAPER:
                return coef_paper(m->p.model, m->p.n);
        case BRDF_NORM_EXACT:
        default:
                return 1 / (2 * BRDF_PI * brdf_model_integral(m));
        }
}
