/* Paper reproduction: with the paper's cs_16 (cut-off 6/sqrt(n)) and its
 * fitted coefficients (Table 1, right column), recompute
 *   res(n) = |2 pi coef(n) Int(n) - 1|, n = 16..1024 (every integer),
 * per row, by this test's own quadrature in t, and
 *   Delta(t, n) = cos^n t - cs_16(t, n), its max and min over
 *   t in [0, pi/2], n = 16..1024,
 * print them beside the paper's figures and assert the values measured
 * here (pinned to their measured precision; docs/brdf.md discusses where
 * they differ from the paper's). */
#include "brdf_test.h"

/* Measured by this test (and brdf-table); see docs/brdf.md. */
#define PIN_PHONG 4.7059e-4
#define PIN_PHONG_N 956
#define PIN_PHONGM 1.2745e-3
#define PIN_PHONGM_N 32
#define PIN_BLINN 5.2078e-3
#define PIN_BLINN_N 160
#define PIN_BLINNM 5.6125e-2
#define PIN_BLINNM_N 16
#define PIN_DMAX 1.70125e-2

struct row {
        enum brdf_model model;
        double paper_res; /* the paper's max res(n); < 0: garbled in the OCR */
        double pinned;    /* measured here */
        double pinned_n;  /* where the max is */
};

static double row_integrand(double t, void *ctx)
{
        const struct brdf_material *m = ctx;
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

static double res_of(enum brdf_model model, double n)
{
        struct brdf_material m;
        bool blinn = model == BRDF_BLINN || model == BRDF_BLINN_MODIFIED;
        double kinks[4], scale = blinn ? 2 : 1, in;
        int nk;

        if (make_material(&m, model, BRDF_EVAL_CS16_PAPER, BRDF_NORM_NONE, n, 0, 1) < 0)
                return NAN;
        nk = lobe_kinks(&m, scale, kinks);
        in = integrate_t(row_integrand, &m, scale / sqrt(n), M_PI / 2, kinks, nk);
        return fabs(2 * M_PI * brdf_coef(model, BRDF_EVAL_CS16_PAPER, BRDF_NORM_PAPER, n) * in - 1);
}

/* cs_16 exactly as the paper states it (not through the library). */
static double cs16_paper(double t, double n)
{
        double u = (n / 16) * (cos(t) - 1) + 1;

        if (t > 6 / sqrt(n))
                return 0;
        u *= u;
        u *= u;
        u *= u;
        return u * u;
}

int main(void)
{
        static const struct row rows[] = {
                { BRDF_PHONG, 4.7e-4, PIN_PHONG, PIN_PHONG_N },
                { BRDF_PHONG_MODIFIED, 1.3e-3, PIN_PHONGM, PIN_PHONGM_N },
                { BRDF_BLINN, 1.5e-3, PIN_BLINN, PIN_BLINN_N },
                { BRDF_BLINN_MODIFIED, -1, PIN_BLINNM, PIN_BLINNM_N },
                { BRDF_BLINN_NDF, 4.7e-4, PIN_PHONG, PIN_PHONG_N },
                { BRDF_BLINN_HEIGHTFIELD, 1.3e-3, PIN_PHONGM, PIN_PHONGM_N },
        };
        double dmax = -1, dmin = 1, dmax_t = 0, dmax_n = 0, dmin_t = 0, dmin_n = 0;

        printf("%-18s %12s %8s %12s\n", "row", "max res(n)", "at n", "paper");
        for (size_t r = 0; r < sizeof(rows) / sizeof(rows[0]); r++) {
                double worst = 0, wn = 0;

                for (int n = 16; n <= 1024; n++) {
                        double res = res_of(rows[r].model, n);

                        CHECK(isfinite(res), "res(%d)", n);
                        if (res > worst) {
                                worst = res;
                                wn = n;
                        }
                }
                printf("%-18s %12.5g %8g %12.2g%s\n", brdf_model_name(rows[r].model), worst, wn,
                       rows[r].paper_res, rows[r].paper_res < 0 ? " (garbled)" : "");
                CHECK(fabs(worst - rows[r].pinned) <= 1e-3 * rows[r].pinned && wn == rows[r].pinned_n,
                      "%s: max res %.6g at n=%g, pinned %.6g at n=%g", brdf_model_name(rows[r].model),
                      worst, wn, rows[r].pinned, rows[r].pinned_n);
        }
        /* Delta on a fine grid in t per n, refined around the extremes. */
        for (int n = 16; n <= 1024; n++) {
                const int steps = 20000;

                for (int i = 0; i <= steps; i++) {
                        double t = (M_PI / 2) * i / steps, d = pow(cos(t), n) - cs16_paper(t, n);

                        if (d > dmax) {
                                dmax = d;
                                dmax_t = t;
                                dmax_n = n;
                        }
                        if (d < dmin) {
                                dmin = d;
                                dmin_t = t;
                                dmin_n = n;
                        }
                }
        }
        printf("Delta(t, n): max %.6g (t=%.5f, n=%g), paper 1.7e-2; min %.6g (t=%.5f, n=%g), paper -9.7e-3\n",
               dmax, dmax_t, dmax_n, dmin, dmin_t, dmin_n);
        CHECK(fabs(dmax - PIN_DMAX) <= 1e-4 * fabs(PIN_DMAX), "max Delta %.8g, pinned %.8g", dmax, PIN_DMAX);
        /* cs_16 <= cos^n wherever its base is >= 0: (1/k) log(1 - k y) is
         * decreasing in k (concavity), so with y = 1 - cos t,
         * 16 log(1 - (n/16) y) <= n log(1 - y). Past the base's zero the
         * regrown u^16 stays below cos^n up to 6/sqrt(n) (at most 3.5e-15
         * against e^-18). So the minimum of Delta is 0 up to rounding, not
         * the paper's -9.7e-3 (docs/brdf.md). */
        CHECK(dmin <= 0 && dmin > -1e-12, "min Delta %.8g, expected 0 up to rounding", dmin);
        /* Library lobe == the paper's formula. */
        for (int n = 16; n <= 1024; n += 101) {
                struct brdf_material m;

                make_material(&m, BRDF_PHONG, BRDF_EVAL_CS16_PAPER, BRDF_NORM_NONE, n, 0, 1);
                for (double t = 0; t < M_PI / 2; t += 0.001) {
                        double a = brdf_lobe(&m, cos(t)), b = cs16_paper(t, n);

                        if (fabs(t - 6 / sqrt(n)) > 1e-9)
                                CHECK(fabs(a - b) <= 1e-12, "n=%d t=%g: lobe %g vs %g", n, t, a, b);
                }
        }
        return test_exit("test_brdf_paper");
}
