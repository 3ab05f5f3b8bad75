/* Quadrature in double: adaptive Gauss-Kronrod 7-15, the directional
 * albedo and the defining integral of each row.
 *
 * The albedo is a 2-D integral over the hemisphere, reduced to 1-D: the
 * lobe depends on one angle (t around R_v = reflect(V) for the Phong rows,
 * alpha of H around N for the Blinn rows), and for a fixed lobe angle the
 * azimuthal integral of the rest, clipped by the horizon, has a closed form
 * (integrals of 1, cos phi, cos^2 phi over [-phi0, phi0]). The 1-D integral
 * over the lobe cosine is split where the integrand has kinks (the lobe's
 * cut-off, where the horizon starts to clip) and at the lobe's scale
 * c = 1 - j/n, then integrated adaptively. */
#include <math.h>

#include "brdf_internal.h"

/* Kronrod 15-point nodes (positive half) and weights, Gauss 7 weights. */
static const double xk[8] = {
        0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
        0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
        0.586087235467691130294144845693013, 0.405845151377397166906606412076961,
        0.207784955007898467600689403773245, 0.000000000000000000000000000000000,
};
static const double wk[8] = {
        0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
        0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
        0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
        0.204432940075298892414161999234649, 0.209482141084727828012999174891714,
};
static const double wg[4] = {
        0.129484966168869693270611432679082, 0.279705391489276667901467771423780,
        0.381830050505118944950369775488975, 0.417959183673469387755102040816327,
};

static double gk15(brdf_quad_fn f, void *ctx, double a, double b, double *ret_err)
{
        double h = 0.5 * (b - a), m = 0.5 * (a + b), fc = f(m, ctx);
        double k = wk[7] * fc, g = wg[3] * fc;

        for (int i = 0; i < 7; i++) {
                double s = f(m - h * xk[i], ctx) + f(m + h * xk[i], ctx);

                k += wk[i] * s;
                if (i % 2 == 1)
                        g += wg[i / 2] * s;
        }
        *ret_err = fabs((k - g) * h);
        return k * h;
}

static double adapt(brdf_quad_fn f, void *ctx, double a, double b, double tol,
                    int depth)
{
        double err, m = 0.5 * (a + b), r = gk15(f, ctx, a, b, &err);

        /* |K15 - G7| overestimates the K15 error by orders of magnitude for
         * smooth integrands, so comparing it to tol is conservative. The
         * relative floor stops the recursion where rounding noise of the
         * integrand dominates (pow(c, 1e6) carries ~n eps = 1e-10 of it);
         * the depth limit bounds the work at a discontinuity. */
        if (err <= tol || err <= 1e-10 * fabs(r) || depth >= 40 || m <= a || m >= b)
                return r;
        return adapt(f, ctx, a, m, 0.5 * tol, depth + 1) +
               adapt(f, ctx, m, b, 0.5 * tol, depth + 1);
}

double brdf_quad(brdf_quad_fn f, void *ctx, double a, double b, double rel_tol)
{
        double err, est;

        if (!(b > a))
                return 0;
        est = gk15(f, ctx, a, b, &err);
        /* Absolute floor so an integral that is ~0 still terminates. */
        return adapt(f, ctx, a, b, rel_tol * fabs(est) + 1e-300, 0);
}

static void sort(double *p, int n)
{
        for (int i = 1; i < n; i++)
                for (int j = i; j > 0 && p[j - 1] > p[j]; j--) {
                        double t = p[j];

                        p[j] = p[j - 1];
                        p[j - 1] = t;
                }
}

double brdf_quad_breaks(brdf_quad_fn f, void *ctx, const double *pts, int npts,
                        double rel_tol)
{
        double sum = 0, est = 0, err;

        /* A first estimate of the total sets one absolute tolerance for all
         * pieces (a tiny piece needs no relative accuracy of its own). */
        for (int i = 0; i + 1 < npts; i++)
                if (pts[i + 1] > pts[i])
                        est += fabs(gk15(f, ctx, pts[i], pts[i + 1], &err));
        for (int i = 0; i + 1 < npts; i++)
                if (pts[i + 1] > pts[i])
                        sum += adapt(f, ctx, pts[i], pts[i + 1], rel_tol * est + 1e-300, 0);
        return sum;
}

/* Sorted break points in [lo, 1]: lo, the lobe's cut-off, 1 - j/n, 1. */
int brdf_lobe_breaks(const struct brdf_material *m, double lo, double *pts, int max)
{
        static const double js[] = { 300, 100, 30, 10, 3, 1, 0.3, 0.03 };
        double n = m->p.n, cut = -1;
        int np = 0;

        if (m->p.evaluator == BRDF_EVAL_CS16_PAPER)
                cut = cos(fmin(6.0 / sqrt(n), BRDF_PI / 2));
        else if (m->k > 0)
                cut = 1 - m->k / n;
        pts[np++] = lo;
        if (cut > lo && cut < 1)
                pts[np++] = cut;
        for (size_t i = 0; i < sizeof(js) / sizeof(js[0]) && np < max - 1; i++) {
                double c = 1 - js[i] / n;

                if (c > lo && c < 1)
                        pts[np++] = c;
        }
        pts[np++] = 1;
        sort(pts, np);
        return np;
}

static int add_break(double *pts, int np, int max, double c)
{
        if (np < max && c > 0 && c < 1)
                pts[np++] = c;
        return np;
}

struct albedo_ctx {
        const struct brdf_material *m;
        double co, so; /* cos, sin theta_o */
};

static double clamp1(double x)
{
        return x < -1 ? -1 : x > 1 ? 1 : x;
}

/* Phong rows: c = cos t around R_v; N.L = a + b cos phi. */
static double phong_azimuth(const struct albedo_ctx *q, double c)
{
        double s = sqrt(fmax(0, 1 - c * c)), a = c * q->co, b = s * q->so, p0;

        if (b <= 0)
                p0 = a > 0 ? BRDF_PI : 0;
        else
                p0 = acos(clamp1(-a / b));
        if (q->m->p.model == BRDF_PHONG)
                return 2 * p0;
        return 2 * (a * p0 + b * sin(p0));
}

/* Blinn rows: c = cos alpha of H; V.H = A + B cos phi, N.L = 2 (V.H) c - cos_o;
 * the integrand times 4 V.H (the Jacobian dw_l = 4 V.H dw_h). */
static double blinn_azimuth(const struct albedo_ctx *q, double c)
{
        double s = sqrt(fmax(0, 1 - c * c)), A = c * q->co, B = s * q->so;
        double tau = q->co / (2 * c), p0, i0, i1, i2, vh, vh2;

        if (B <= 0)
                p0 = A > tau ? BRDF_PI : 0;
        else
                p0 = acos(clamp1((tau - A) / B));
        i0 = 2 * p0;
        i1 = 2 * sin(p0);
        i2 = p0 + sin(p0) * cos(p0);
        vh = A * i0 + B * i1;                           /* Int V.H */
        vh2 = A * A * i0 + 2 * A * B * i1 + B * B * i2; /* Int (V.H)^2 */
        switch (q->m->p.model) {
        case BRDF_BLINN:
                return 4 * vh;
        case BRDF_BLINN_MODIFIED:
                return 8 * c * vh2 - 4 * q->co * vh;
        case BRDF_BLINN_NDF:
                return i0;
        case BRDF_BLINN_HEIGHTFIELD:
        default:
                return 2 * c * vh2 - q->co * vh;
        }
}

static double albedo_integrand(double c, void *ctx)
{
        const struct albedo_ctx *q = ctx;
        double g = brdf_lobe(q->m, c);

        if (g == 0)
                return 0;
        if (q->m->p.model == BRDF_PHONG || q->m->p.model == BRDF_PHONG_MODIFIED)
                return g * phong_azimuth(q, c);
        return g * blinn_azimuth(q, c);
}

double brdf_albedo_specular(const struct brdf_material *m, double cos_theta_o)
{
        struct albedo_ctx q = { .m = m };
        double pts[24], to;
        int np;

        if (!(cos_theta_o > 0))
                return 0;
        q.co = fmin(cos_theta_o, 1);
        q.so = sqrt(fmax(0, 1 - q.co * q.co));
        to = acos(q.co);
        np = brdf_lobe_breaks(m, 0, pts, 20);
        if (m->p.model == BRDF_PHONG || m->p.model == BRDF_PHONG_MODIFIED) {
                np = add_break(pts, np, 24, q.so);
        } else {
                np = add_break(pts, np, 24, cos((BRDF_PI / 2 + to) / 2));
                np = add_break(pts, np, 24, cos((BRDF_PI / 2 - to) / 2));
        }
        sort(pts, np);
        return m->coef * brdf_quad_breaks(albedo_integrand, &q, pts, np, 1e-12);
}

double brdf_albedo(const struct brdf_material *m, double cos_theta_o)
{
        double s = m->has_specular ? brdf_albedo_specular(m, cos_theta_o) : 0, best = 0;

        if (!(cos_theta_o > 0))
                return 0;
        for (int i = 0; i < 3; i++) {
                double a = m->p.kd[i] + m->p.ks[i] * s;

                if (a > best)
                        best = a;
        }
        return best;
}

/* The rows' conditions, integrated in the paper's own variable cos t (not
 * in the lobe cosine the closed forms use), as an independent check. */
static double norm_integrand(double x, void *ctx)
{
        const struct brdf_material *m = ctx;

        switch (m->p.model) {
        case BRDF_PHONG:
        case BRDF_BLINN_NDF:
                return brdf_lobe(m, x);
        case BRDF_PHONG_MODIFIED:
        case BRDF_BLINN_HEIGHTFIELD:
                return brdf_lobe(m, x) * x;
        case BRDF_BLINN:
                return brdf_lobe(m, sqrt(0.5 * (1 + x)));
        case BRDF_BLINN_MODIFIED:
        default:
                return brdf_lobe(m, sqrt(0.5 * (1 + x))) * x;
        }
}

double brdf_norm_integral(const struct brdf_material *m)
{
        double pts[16];
        int np = brdf_lobe_breaks(m, 0, pts, 16);

        if (m->p.model == BRDF_BLINN || m->p.model == BRDF_BLINN_MODIFIED) {
                /* Map the lobe's breaks c_h to cos t = 2 c_h^2 - 1. */
                double h[16];
                int nh = 0;

                np = brdf_lobe_breaks(m, sqrt(0.5), h, 16);
                for (int i = 0; i < np; i++)
                        pts[nh++] = fmax(0, 2 * h[i] * h[i] - 1);
                pts[0] = 0;
                pts[nh - 1] = 1;
        }
        return 2 * BRDF_PI * m->coef * brdf_quad_breaks(norm_integrand, (void *)m, pts, np, 1e-13);
}
