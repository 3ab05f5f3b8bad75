/* Importance sampling. The specular sampler draws the lobe cosine c with
 * density proportional to the evaluated lobe g(c) on [0, 1] (by its
 * closed-form inverse CDF), and a uniform azimuth, around an axis:
 *   Phong rows: the axis is R_v = 2 (N.V) N - V and the drawn direction is L
 *               (pdf_L = p(c) / (2 pi));
 *   Blinn rows: the axis is N and the drawn direction is H, L = reflect(V, H)
 *               (pdf_L = p(c) / (2 pi) / (4 V.H)).
 * Inverse CDFs in c:
 *   pow:    F(c) = c^(n+1)                        c = xi^(1/(n+1))
 *   cs_k:   u = 1 + (c-1)/s, s = k/n, F ~ u^(k+1) - u_lo^(k+1),
 *           u = (u_lo^(k+1) + xi (1 - u_lo^(k+1)))^(1/(k+1))
 *   cs_16 as published: the same with the odd root of a possibly negative
 *           u_lo (the base is not clamped), u_lo from the cut-off.
 *   Schlick: its CDF (a log plus a linear term) has no closed-form
 *           inverse, so it is drawn from its envelope: with x = 1 - c,
 *           g = (1-x) / (1 + (n-1) x) <= h = 1 / (1 + (n-1) x), and h has
 *           F(x) = log1p((n-1) x) / log1p(n-1), x = expm1(xi log1p(n-1)) / (n-1).
 *           g / h = c <= 1, so f cos / pdf stays bounded (drawing by cos^n,
 *           whose tail is far lighter than Schlick's, has unbounded
 *           variance: the Monte Carlo test caught that).
 * 1 - c is carried separately so sin t stays accurate when n = 1e6. */
#include <errno.h>
#include <math.h>

#include "brdf_internal.h"

struct spec_shape {
        double lo_u, lo_u_pow; /* u at the lower end, its (k+1)th power */
        double s;              /* k / n */
        int k;                 /* 0: pow, -1: Schlick's envelope */
        double sm, sl;         /* Schlick: n - 1, log1p(n - 1) */
};

static void shape_of(const struct brdf_material *m, struct spec_shape *sh)
{
        double n = m->p.n, lo;

        sh->k = m->k;
        sh->sm = sh->sl = 0;
        if (sh->k == -1) {
                sh->sm = n - 1;
                sh->sl = log1p(sh->sm);
        }
        if (sh->k <= 0)
                return;
        sh->s = sh->k / n;
        lo = 0;
        if (m->p.evaluator == BRDF_EVAL_CS16_PAPER)
                lo = fmax(0, cos(fmin(6.0 / sqrt(n), BRDF_PI / 2)));
        sh->lo_u = 1 + (lo - 1) / sh->s;
        if (m->p.evaluator != BRDF_EVAL_CS16_PAPER && sh->lo_u < 0)
                sh->lo_u = 0;
        sh->lo_u_pow = pow(sh->lo_u, sh->k + 1); /* odd power keeps the sign */
}

/* Draws c; returns 1 - c in *ret_omc. */
static double draw_c(const struct spec_shape *sh, double n, double xi, double *ret_omc)
{
        double u, x;

        if (sh->k == 0) {
                double e = log(fmax(xi, 1e-300)) / (n + 1);

                *ret_omc = -expm1(e);
                return exp(e);
        }
        if (sh->k < 0) {
                x = fabs(sh->sm) < 1e-9 ? xi : expm1(xi * sh->sl) / sh->sm;
                x = x < 0 ? 0 : x > 1 ? 1 : x;
                *ret_omc = x;
                return 1 - x;
        }
        x = sh->lo_u_pow + xi * (1 - sh->lo_u_pow);
        u = x >= 0 ? pow(x, 1.0 / (sh->k + 1)) : -pow(-x, 1.0 / (sh->k + 1));
        if (u > 1)
                u = 1;
        *ret_omc = sh->s * (1 - u);
        return 1 - *ret_omc;
}

/* Density of the drawn c on [0, 1]. */
static double density_c(const struct brdf_material *m, double c)
{
        double n = m->p.n;

        if (!(c > 0) || c > 1)
                return c > 1 && c < 1 + 1e-12 ? density_c(m, 1) : 0;
        if (m->k == 0)
                return (n + 1) * pow(c, n);
        if (m->k < 0) {
                double sm = n - 1;

                if (fabs(sm) < 1e-9)
                        return 1;
                return sm / (log1p(sm) * (1 + sm * (1 - c)));
        }
        return brdf_lobe(m, c) / m->lobe_int;
}

static double dotd(const double a[3], const double b[3])
{
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static int unitd(const float a[3], double r[3])
{
        double l2 = (double)a[0] * a[0] + (double)a[1] * a[1] + (double)a[2] * a[2];

        if (!isfinite(l2) || l2 < 1e-30)
                return -1;
        l2 = 1 / sqrt(l2);
        for (int i = 0; i < 3; i++)
                r[i] = a[i] * l2;
        return 0;
}

static bool is_phong(const struct brdf_material *m)
{
        return m->p.model == BRDF_PHONG || m->p.model == BRDF_PHONG_MODIFIED;
}

/* Orthonormal t, b around unit a (Duff et al. 2017). */
static void basis(const double a[3], double t[3], double b[3])
{
        double s = copysign(1.0, a[2]), p = -1 / (s + a[2]), q = a[0] * a[1] * p;

        t[0] = 1 + s * a[0] * a[0] * p;
        t[1] = s * q;
        t[2] = -s * a[0];
        b[0] = q;
        b[1] = s + a[1] * a[1] * p;
        b[2] = -a[1];
}

static void around(const double a[3], double c, double omc, double phi, double r[3])
{
        double t[3], b[3], s = sqrt(fmax(0, omc * (2 - omc)));

        basis(a, t, b);
        for (int i = 0; i < 3; i++)
                r[i] = c * a[i] + s * (cos(phi) * t[i] + sin(phi) * b[i]);
}

double brdf_pdf_specular(const struct brdf_material *m, const double N[3],
                         const double V[3], const double L[3])
{
        double nv = dotd(N, V), h[3], hl, c;

        if (!(nv > 0))
                return 0;
        if (is_phong(m)) {
                double rv[3];

                for (int i = 0; i < 3; i++)
                        rv[i] = 2 * nv * N[i] - V[i];
                return density_c(m, dotd(L, rv)) / (2 * BRDF_PI);
        }
        for (int i = 0; i < 3; i++)
                h[i] = L[i] + V[i];
        hl = sqrt(dotd(h, h));
        if (!(hl > 1e-12))
                return 0;
        c = dotd(N, h) / hl;
        /* V.H = |L+V| / 2 for unit L, V. */
        return density_c(m, c) / (2 * BRDF_PI) / (2 * hl);
}

static double pdf_mix(const struct brdf_material *m, const double n[3], const double v[3],
                      const double l[3])
{
        double ps = m->w_specular > 0 ? brdf_pdf_specular(m, n, v, l) : 0;
        double pd = fmax(0, dotd(n, l)) / BRDF_PI;

        return m->w_specular * ps + (1 - m->w_specular) * pd;
}

float brdf_pdf(const struct brdf_material *m, const float N[3], const float V[3],
               const float L[3])
{
        double n[3], v[3], l[3], p;

        if (unitd(N, n) < 0 || unitd(V, v) < 0 || unitd(L, l) < 0)
                return 0.f;
        p = pdf_mix(m, n, v, l);
        return isfinite(p) && p > 0 && p < 3e38 ? (float)p : 0.f;
}

static int sample_fail(struct brdf_sample *r)
{
        *r = (struct brdf_sample){ .lobe = BRDF_LOBE_NONE };
        return -EDOM;
}

/* The specular direction, or -EDOM. */
static int draw_specular(const struct brdf_material *m, const double n[3], const double v[3],
                         double u2, double u3, double l[3])
{
        struct spec_shape sh;
        double c, omc, d[3], nv = dotd(n, v), vh;

        shape_of(m, &sh);
        c = draw_c(&sh, m->p.n, u2, &omc);
        if (is_phong(m)) {
                double rv[3];

                for (int i = 0; i < 3; i++)
                        rv[i] = 2 * nv * n[i] - v[i];
                around(rv, c, omc, 2 * BRDF_PI * u3, l);
                return 0;
        }
        around(n, c, omc, 2 * BRDF_PI * u3, d);
        vh = dotd(v, d);
        if (!(vh > 0))
                return -EDOM; /* H faces away from V: no L */
        for (int i = 0; i < 3; i++)
                l[i] = 2 * vh * d[i] - v[i];
        return 0;
}

static void draw_diffuse(const double n[3], double u2, double u3, double l[3])
{
        double t[3], b[3], r = sqrt(u2), phi = 2 * BRDF_PI * u3, z = sqrt(fmax(0, 1 - u2));

        basis(n, t, b);
        for (int i = 0; i < 3; i++)
                l[i] = r * cos(phi) * t[i] + r * sin(phi) * b[i] + z * n[i];
}

int brdf_sample(const struct brdf_material *m, const float N[3], const float V[3],
                float u1, float u2, float u3, struct brdf_sample *ret)
{
        double n[3], v[3], l[3], p, len;
        float lf[3], d, s;
        bool spec;

        if (unitd(N, n) < 0 || unitd(V, v) < 0 || !(dotd(n, v) > 0) ||
            !(m->has_diffuse || m->has_specular))
                return sample_fail(ret);
        u1 = u1 >= 0.f && u1 < 1.f ? u1 : 0.f;
        u2 = u2 >= 0.f && u2 < 1.f ? u2 : 0.f;
        u3 = u3 >= 0.f && u3 < 1.f ? u3 : 0.f;
        spec = u1 < m->w_specular;
        if (spec) {
                if (draw_specular(m, n, v, u2, u3, l) < 0)
                        return sample_fail(ret);
        } else {
                draw_diffuse(n, u2, u3, l);
        }
        len = sqrt(dotd(l, l));
        if (!(len > 0))
                return sample_fail(ret);
        for (int i = 0; i < 3; i++) {
                l[i] /= len;
                lf[i] = (float)l[i];
        }
        p = pdf_mix(m, n, v, l);
        if (!(p > 0) || !isfinite(p))
                return sample_fail(ret);
        brdf_eval_cos(m, N, V, lf, &d, &s);
        *ret = (struct brdf_sample){
                .L = { lf[0], lf[1], lf[2] },
                .pdf = (float)p,
                .diffuse = d,
                .specular = s,
                .lobe = spec ? BRDF_LOBE_SPECULAR : BRDF_LOBE_DIFFUSE,
        };
        for (int i = 0; i < 3; i++)
                ret->weight[i] = (float)((m->p.kd[i] * d + m->p.ks[i] * s) / p);
        return 0;
}
