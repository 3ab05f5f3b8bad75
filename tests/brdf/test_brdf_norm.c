/* Normalization and white furnace, for every model x evaluator x
 * normalization and n in {1, 2, 8, 16, 17, 64, 100, 1024, 1e4, 1e5, 1e6}:
 *  (a) the row's defining integral, integrated here in the paper's own
 *      angle t (test-side Gauss-Legendre), equals the library's quadrature
 *      in the cosine, and equals 1 within 1e-6 for the exact normalization
 *      (and for analytic with exact pow);
 *  (b) the directional albedo at 21 incidence angles (library quadrature)
 *      never exceeds the defining integral D (so <= 1 when normalized
 *      exactly), equals D at normal incidence for the RDF rows (where D is
 *      by definition the albedo at V = N) and, for the exact
 *      normalization, agrees with importance-sampled Monte Carlo (mean of
 *      f cos / pdf of brdf_sample) within 5 standard errors.
 * Rows whose D exceeds 1 (paper's fit, none, analytic with an
 * approximation) are printed: their maximum albedo is D, the energy gain
 * brdf-table reports. */
#include "brdf_test.h"

static const double ns[] = { 1, 2, 8, 16, 17, 64, 100, 1024, 1e4, 1e5, 1e6 };

struct tctx {
        const struct brdf_material *m;
};

/* The row's condition as an integrand in t, with the sin t of dw. */
static double row_integrand(double t, void *ctx)
{
        const struct tctx *q = ctx;
        const struct brdf_material *m = q->m;
        double c = cos(t), s = sin(t);

        switch (m->p.model) {
        case BRDF_PHONG:
        case BRDF_BLINN_NDF:
                return brdf_lobe(m, c) * s;
        case BRDF_PHONG_MODIFIED:
        case BRDF_BLINN_HEIGHTFIELD:
                return brdf_lobe(m, c) * c * s;
        case BRDF_BLINN:
                return brdf_lobe(m, cos(t / 2)) * s;
        default:
                return brdf_lobe(m, cos(t / 2)) * c * s;
        }
}

static double defining_integral(const struct brdf_material *m)
{
        struct tctx q = { m };
        bool blinn = m->p.model == BRDF_BLINN || m->p.model == BRDF_BLINN_MODIFIED;
        double kinks[4], scale = blinn ? 2 : 1;
        int nk = lobe_kinks(m, scale, kinks);

        return 2 * M_PI * m->coef *
               integrate_t(row_integrand, &q, scale / sqrt(m->p.n), M_PI / 2, kinks, nk);
}

static bool is_rdf(int model)
{
        return model <= BRDF_BLINN_MODIFIED;
}

/* Monte Carlo albedo of the specular factor; returns mean, *ret_se.
 * With ideal importance sampling most weights are equal and a few are 0
 * (below the horizon): then the sample variance says little when no or
 * few zeros were drawn, so *ret_se also covers a Poisson upper bound on
 * the zero count (z + 5 sqrt(z+1) + 5) times the largest weight. */
static double mc_albedo(const struct brdf_material *m, double theta, int count,
                        struct rng *r, double *ret_se)
{
        double wmax = 0;
        int zeros = 0;
        float N[3] = { 0, 0, 1 }, V[3] = { (float)sin(theta), 0, (float)cos(theta) };
        double s = 0, s2 = 0;

        for (int i = 0; i < count; i++) {
                struct brdf_sample smp;
                double w = 0;

                if (brdf_sample(m, N, V, rng_f(r), rng_f(r), rng_f(r), &smp) == 0)
                        w = smp.specular / smp.pdf;
                s += w;
                s2 += w * w;
                zeros += w == 0;
                wmax = fmax(wmax, w);
        }
        s /= count;
        *ret_se = sqrt(fmax(0, s2 / count - s * s) / count) +
                  wmax * (5 * sqrt(zeros + 1.0) + 5) / count / 5;
        return s;
}

int main(void)
{
        struct rng rng = { 12345 };
        int n_gain = 0, n_mc = 0;
        double worst_exact = 0, worst_mc = 0;

        for (int mo = 0; mo < BRDF_MODEL_COUNT; mo++)
                for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++)
                        for (int z = 0; z < BRDF_NORMALIZATION_COUNT; z++)
                                for (size_t i = 0; i < sizeof(ns) / sizeof(ns[0]); i++) {
                                        struct brdf_material m;
                                        double d, dl, amax = 0, a0 = 0;
                                        const char *name = brdf_model_name(mo);
                                        const char *evn = brdf_evaluator_name(ev);

                                        if (make_material(&m, mo, ev, z, ns[i], 0, 1) < 0) {
                                                CHECK(0, "init %s %s n=%g", name, evn, ns[i]);
                                                continue;
                                        }
                                        d = defining_integral(&m);
                                        dl = brdf_norm_integral(&m);
                                        CHECK(fabs(d - dl) <= 1e-8 * d, "%s %s %s n=%g: t-quadrature %.12g vs library %.12g",
                                              name, evn, brdf_normalization_name(z), ns[i], d, dl);
                                        if (z == BRDF_NORM_EXACT ||
                                            (z == BRDF_NORM_ANALYTIC && ev == BRDF_EVAL_EXACT)) {
                                                CHECK(fabs(d - 1) <= 1e-6, "%s %s %s n=%g: defining integral %.12g != 1",
                                                      name, evn, brdf_normalization_name(z), ns[i], d);
                                                if (fabs(d - 1) > worst_exact)
                                                        worst_exact = fabs(d - 1);
                                        }
                                        for (int j = 0; j <= 20; j++) {
                                                double th = j < 20 ? j * (M_PI / 2) / 20 : acos(1e-3);
                                                double a = brdf_albedo_specular(&m, cos(th));

                                                CHECK(isfinite(a) && a >= 0, "albedo %g", a);
                                                if (j == 0)
                                                        a0 = a;
                                                if (a > amax)
                                                        amax = a;
                                                if (z == BRDF_NORM_EXACT && (j % 5 == 1 || j == 20)) {
                                                        double se, mc = mc_albedo(&m, th, 4096, &rng, &se);
                                                        double dev = fabs(mc - a) / (se + 1e-7);

                                                        n_mc++;
                                                        if (dev > worst_mc)
                                                                worst_mc = dev;
                                                        CHECK(fabs(mc - a) <= 5 * se + 1e-7,
                                                              "%s %s n=%g theta=%.3f: MC %.6g +- %.2g vs quadrature %.6g",
                                                              name, evn, ns[i], th, mc, se, a);
                                                }
                                        }
                                        /* Energy: the albedo peaks at normal incidence
                                         * and never exceeds the defining integral. */
                                        CHECK(amax <= d * (1 + 1e-8) + 1e-12, "%s %s %s n=%g: max albedo %.10g > D %.10g",
                                              name, evn, brdf_normalization_name(z), ns[i], amax, d);
                                        if (is_rdf(mo))
                                                CHECK(fabs(a0 - d) <= 1e-8 * d, "%s %s n=%g: albedo(0) %.12g != D %.12g",
                                                      name, evn, ns[i], a0, d);
                                        if (amax > 1 + 1e-9)
                                                n_gain++;
                                }
        printf("exact normalization: worst |D - 1| = %.3g\n", worst_exact);
        printf("Monte Carlo vs quadrature: %d comparisons, worst %.2f standard errors\n", n_mc,
               worst_mc);
        printf("rows with max albedo > 1 (paper fit / none / analytic with an approximation): %d\n",
               n_gain);
        CHECK(n_gain > 0, "expected the paper's fit to gain energy somewhere");
        return test_exit("test_brdf_norm");
}
