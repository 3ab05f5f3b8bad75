/* Sampling: chi-square goodness of fit of brdf_sample against brdf_pdf
 * (the way pbrt's and Mitsuba's BSDF tests do it), and the pdf's
 * integral. For each model x evaluator x n x incidence angle, a mixture
 * material (kd 0.3, ks 0.7) draws 40000 directions; they are binned on the
 * sphere in coordinates around the mirror direction R_v (radial bins
 * graded to the lobe width, 8 azimuth bins); the expected count of each
 * cell is the integral of brdf_pdf over it (test-side Gauss-Legendre), so
 * the sampler and the pdf are checked against each other through
 * independent code paths. Cells expecting < 5 are pooled. A fit fails when
 * its p-value (Wilson-Hilferty) is below 1e-5 (Sidak-style for ~400 fits
 * at 0.5 %). The pdf integrates to the fraction of draws that produced a
 * direction: 1 for the Phong rows, less where a drawn H faces away from V. */
#include <string.h>

#include "brdf_test.h"

enum { NR = 16, NP = 8, SAMPLES = 40000 };

struct frame {
        double a[3], t[3], b[3];
};

static void make_frame(const double a[3], struct frame *f)
{
        double s = copysign(1.0, a[2]), p = -1 / (s + a[2]), q = a[0] * a[1] * p;

        memcpy(f->a, a, sizeof(f->a));
        f->t[0] = 1 + s * a[0] * a[0] * p, f->t[1] = s * q, f->t[2] = -s * a[0];
        f->b[0] = q, f->b[1] = s + a[1] * a[1] * p, f->b[2] = -a[1];
}

/* radial coordinate in [0, 1] from c = cos(angle to axis) */
static double rmap(double c, double s)
{
        return -expm1(-s * (1 - c)) / -expm1(-2 * s);
}

static double rinv(double r, double s)
{
        /* 1 - e^(-2s) rounds to 1 for large s: clamp at c = -1 */
        return fmax(-1, 1 + log1p(-r * -expm1(-2 * s)) / s);
}

/* Wilson-Hilferty upper tail of chi-square with k dof. */
static double chi2_p(double x, int k)
{
        double z = (cbrt(x / k) - (1 - 2.0 / (9 * k))) / sqrt(2.0 / (9 * k));

        return 0.5 * erfc(z / sqrt(2));
}

static double pdf_at(const struct brdf_material *m, const float N[3], const float V[3],
                     const struct frame *f, double c, double phi)
{
        double s = sqrt(fmax(0, 1 - c * c));
        float L[3];

        for (int i = 0; i < 3; i++)
                L[i] = (float)(c * f->a[i] + s * (cos(phi) * f->t[i] + sin(phi) * f->b[i]));
        return brdf_pdf(m, N, V, L);
}

static int fit(int mo, int ev, double n, double th, struct rng *rng, double *ret_p)
{
        static double obs[NR][NP], expct[NR][NP];
        struct brdf_material m;
        struct frame f;
        float N[3] = { 0, 0, 1 }, V[3] = { (float)sin(th), 0, (float)cos(th) };
        double rv[3] = { -sin(th), 0, cos(th) }, s, total = 0, chi = 0, pool_o = 0, pool_e = 0;
        int ok = 0, cells = 0;
        bool blinn = mo >= BRDF_BLINN;

        if (make_material(&m, mo, ev, BRDF_NORM_EXACT, n, 0.3f, 0.7f) < 0)
                return -1;
        make_frame(rv, &f);
        s = fmax(blinn ? n / 4 : n, 1);
        memset(obs, 0, sizeof(obs));
        for (int i = 0; i < SAMPLES; i++) {
                struct brdf_sample smp;
                double c, phi;
                int ri, pi;

                if (brdf_sample(&m, N, V, rng_f(rng), rng_f(rng), rng_f(rng), &smp) < 0)
                        continue;
                ok++;
                c = smp.L[0] * f.a[0] + smp.L[1] * f.a[1] + smp.L[2] * f.a[2];
                phi = atan2(smp.L[0] * f.b[0] + smp.L[1] * f.b[1] + smp.L[2] * f.b[2],
                            smp.L[0] * f.t[0] + smp.L[1] * f.t[1] + smp.L[2] * f.t[2]);
                ri = (int)(rmap(fmax(-1, fmin(1, c)), s) * NR);
                pi = (int)((phi + M_PI) / (2 * M_PI) * NP);
                obs[ri < 0 ? 0 : ri >= NR ? NR - 1 : ri][pi < 0 ? 0 : pi >= NP ? NP - 1 : pi]++;
        }
        for (int ri = 0; ri < NR; ri++) {
                double chi_lo = rinv((ri + 1.0) / NR, s), chi_hi = rinv((double)ri / NR, s);

                /* sub-panels in c: the outermost bin spans most of the
                 * sphere and holds the lobe's tail, which decays on the
                 * scale 1/s from its inner edge; c = 0 is the horizon's kink */
                double br[48];
                int nb = 0;

                br[nb++] = chi_lo;
                for (double d = 0.25 / s; d < 2 && nb < 40; d *= 2)
                        if (1 - d > chi_lo && 1 - d < chi_hi)
                                br[nb++] = 1 - d;
                if (chi_lo < 0 && chi_hi > 0)
                        br[nb++] = 0;
                br[nb++] = chi_hi;
                qsort(br, nb, sizeof(br[0]), cmp_d);
                for (int pi = 0; pi < NP; pi++) {
                        double p0 = -M_PI + 2 * M_PI * pi / NP, p1 = p0 + 2 * M_PI / NP, sum = 0;
                        double pm = 0.5 * (p0 + p1), ph = 0.5 * (p1 - p0);

                        for (int q = 0; q + 1 < nb; q++) {
                                double cm = 0.5 * (br[q] + br[q + 1]), ch = 0.5 * (br[q + 1] - br[q]);

                                for (int a = 0; a < 10; a++)
                                        for (int sa = -1; sa <= 1; sa += 2)
                                                for (int b = 0; b < 10; b++)
                                                        for (int sb = -1; sb <= 1; sb += 2)
                                                                sum += ch * gl20_w[a] * gl20_w[b] *
                                                                       pdf_at(&m, N, V, &f, cm + sa * ch * gl20_x[a],
                                                                              pm + sb * ph * gl20_x[b]);
                        }
                        expct[ri][pi] = sum * ph * SAMPLES;
                        total += expct[ri][pi];
                }
        }
        for (int ri = 0; ri < NR; ri++)
                for (int pi = 0; pi < NP; pi++) {
                        double e = expct[ri][pi], o = obs[ri][pi];

                        if (e < 5) {
                                pool_o += o, pool_e += e;
                                continue;
                        }
                        chi += (o - e) * (o - e) / e;
                        cells++;
                }
        if (pool_e > 0) {
                chi += (pool_o - pool_e) * (pool_o - pool_e) / fmax(pool_e, 1);
                cells++;
        }
        *ret_p = cells > 1 ? chi2_p(chi, cells - 1) : 1;
        {
                double integral = total / SAMPLES, frac = (double)ok / SAMPLES;

                /* Blinn rows: pdf_L = p(H) / (4 V.H) has an integrable
                 * 1/|L+V| singularity at L = -V, which the cells' product
                 * Gauss-Legendre resolves to ~1e-2 only (for heavy-tailed
                 * lobes: Schlick at n = 8 is the worst, 8e-3) */
                double qtol = blinn ? 1e-2 : 3e-3;

                CHECK(fabs(integral - frac) <= 5 * sqrt(frac * (1 - frac) / SAMPLES) + qtol,
                      "%s %s n=%g theta=%g: Int pdf %.5f vs drawn fraction %.5f", brdf_model_name(mo),
                      brdf_evaluator_name(ev), n, th, integral, frac);
                if (!blinn)
                        CHECK(fabs(integral - 1) <= 3e-3, "%s %s n=%g theta=%g: Int pdf %.5f != 1",
                              brdf_model_name(mo), brdf_evaluator_name(ev), n, th, integral);
        }
        return 0;
}

int main(void)
{
        static const int evs[] = { BRDF_EVAL_EXACT, BRDF_EVAL_CS16_PAPER, BRDF_EVAL_CS16, BRDF_EVAL_CS4,
                                   BRDF_EVAL_CS256, BRDF_EVAL_SCHLICK };
        static const double ns[] = { 1.5, 8, 100, 1e4 }, ths[] = { 0.3, 1.2 };
        struct rng rng = { 2024 };
        double worst = 1;
        int fits = 0;

        for (int mo = 0; mo < BRDF_MODEL_COUNT; mo++)
                for (size_t e = 0; e < sizeof(evs) / sizeof(evs[0]); e++)
                        for (size_t i = 0; i < sizeof(ns) / sizeof(ns[0]); i++)
                                for (size_t j = 0; j < 2; j++) {
                                        double p;

                                        if (fit(mo, evs[e], ns[i], ths[j], &rng, &p) < 0) {
                                                CHECK(0, "init");
                                                continue;
                                        }
                                        fits++;
                                        worst = fmin(worst, p);
                                        CHECK(p >= 1e-5, "%s %s n=%g theta=%g: chi-square p = %.3g",
                                              brdf_model_name(mo), brdf_evaluator_name(evs[e]), ns[i], ths[j], p);
                                }
        printf("chi-square: %d fits, smallest p-value %.3g\n", fits, worst);
        return test_exit("test_brdf_sample");
}
