/* Properties over random and extreme inputs: names round-trip; invalid
 * parameters rejected with a message naming the parameter (ret untouched);
 * outputs finite and >= 0 for every model x evaluator at n from 1e-3 to
 * 1e6, including c = 1, 0, < 0, L = -V, grazing, unnormalized, zero, NaN
 * and Inf vectors; reciprocity for the reciprocal rows; batched == scalar;
 * the float lobe matches the double lobe (the accuracy claim of the
 * 1 - c formulation); ks = 0 means no specular. */
#include <errno.h>
#include <float.h>
#include <string.h>

#include "brdf_test.h"

static void test_names(void)
{
        const char *const *l[3] = { brdf_model_names(), brdf_evaluator_names(),
                                    brdf_normalization_names() };
        int counts[3] = { 0 };

        for (int k = 0; k < 3; k++)
                for (int i = 0; l[k][i]; i++) {
                        int e = -1, r;

                        counts[k]++;
                        if (k == 0)
                                r = brdf_model_from_name(l[k][i], (enum brdf_model *)&e);
                        else if (k == 1)
                                r = brdf_evaluator_from_name(l[k][i], (enum brdf_evaluator *)&e);
                        else
                                r = brdf_normalization_from_name(l[k][i], (enum brdf_normalization *)&e);
                        CHECK(r == 0 && e == i, "name %s", l[k][i]);
                }
        CHECK(counts[0] == 6 && counts[1] == 10 && counts[2] == 4, "counts %d %d %d", counts[0],
              counts[1], counts[2]);
        CHECK(strcmp(brdf_model_name(BRDF_BLINN_HEIGHTFIELD), "blinn-heightfield") == 0, "name");
        CHECK(strcmp(brdf_evaluator_name(BRDF_EVAL_CS16_PAPER), "cs16-paper") == 0, "name");
        CHECK(brdf_model_name((enum brdf_model)99) == NULL, "out of range");
        {
                enum brdf_model m = BRDF_BLINN;

                CHECK(brdf_model_from_name("Phong", &m) == -EINVAL && m == BRDF_BLINN, "case");
                CHECK(brdf_model_from_name(NULL, &m) == -EINVAL, "NULL");
        }
}

static void expect_reject(struct brdf_params p, const char *want)
{
        struct brdf_material m;
        struct core_error err = { 0 };

        memset(&m, 0xab, sizeof(m));
        CHECK(brdf_material_init(&m, &p, &err) == -EINVAL, "accepted, wanted %s", want);
        CHECK(strstr(err.msg, want) == err.msg, "message '%s' does not start with '%s'", err.msg, want);
        CHECK(((unsigned char *)&m)[0] == 0xab, "ret touched on failure");
}

static void test_validation(void)
{
        struct brdf_params ok = { BRDF_PHONG, BRDF_EVAL_CS16, BRDF_NORM_EXACT, 64,
                                  { 0.3f, 0.3f, 0.3f }, { 0.7f, 0.7f, 0.7f } };
        struct brdf_params p;
        struct brdf_material m;

        CHECK(brdf_material_init(&m, &ok, NULL) == 0, "valid material rejected");
        p = ok, p.n = -1;
        expect_reject(p, "n: must be > 0, got -1");
        p = ok, p.n = 0;
        expect_reject(p, "n: must be > 0, got 0");
        p = ok, p.n = NAN;
        expect_reject(p, "n: must be a finite number");
        p = ok, p.n = INFINITY;
        expect_reject(p, "n: must be a finite number");
        p = ok, p.n = 2e6;
        expect_reject(p, "n: must be <= 1e+06");
        p = ok, p.kd[1] = 0.5f;
        expect_reject(p, "kd+ks: channel 1 sum 1.2 exceeds 1");
        p = ok, p.ks[2] = -0.1f;
        expect_reject(p, "ks[2]: must be finite and >= 0");
        p = ok, p.kd[0] = NAN;
        expect_reject(p, "kd[0]: must be finite and >= 0");
        p = ok, p.model = (enum brdf_model)9;
        expect_reject(p, "model: unknown value 9");
        p = ok, p.evaluator = (enum brdf_evaluator)-1;
        expect_reject(p, "evaluator: unknown value -1");
        p = ok, p.normalization = (enum brdf_normalization)4;
        expect_reject(p, "normalization: unknown value 4");
        /* none: the classic model, not energy-conserving by design */
        p = ok, p.normalization = BRDF_NORM_NONE, p.kd[0] = 0.9f;
        CHECK(brdf_material_init(&m, &p, NULL) == 0, "none with kd+ks > 1");
        p = ok, p.ks[0] = p.ks[1] = p.ks[2] = 0;
        CHECK(brdf_material_init(&m, &p, NULL) == 0 && !brdf_has_specular(&m) &&
                      m.w_specular == 0,
              "ks = 0");
        p = ok, p.kd[0] = p.kd[1] = p.kd[2] = 0;
        CHECK(brdf_material_init(&m, &p, NULL) == 0 && brdf_has_specular(&m) &&
                      m.w_specular == 1,
              "kd = 0");
}

static void rand_unit(struct rng *r, float v[3])
{
        double z = 2 * rng_d(r) - 1, p = 2 * M_PI * rng_d(r), s = sqrt(fmax(0, 1 - z * z));

        v[0] = (float)(s * cos(p));
        v[1] = (float)(s * sin(p));
        v[2] = (float)z;
}

/* A random vector, or one of the extremes. */
static void nasty(struct rng *r, const float N[3], const float V[3], float out[3])
{
        static const float specials[][3] = {
                { 0, 0, 0 }, { NAN, 0, 1 }, { INFINITY, 0, 0 }, { 1e30f, 1e30f, 1e30f },
                { 1e-30f, 0, 0 }, { 0, 0, 5 }, { 1, 0, 1e-7f }, { 0, 0, -1 },
        };
        unsigned k = (unsigned)(rng_u64(r) % 16);

        if (k < 8) {
                memcpy(out, specials[k], sizeof(specials[k]));
        } else if (k == 8) {
                for (int i = 0; i < 3; i++)
                        out[i] = -V[i]; /* L = -V */
        } else if (k == 9) {
                for (int i = 0; i < 3; i++)
                        out[i] = N[i]; /* c exactly 1 with V = N */
        } else if (k == 10) {
                /* mirror of V: R.V = 1 */
                float d = N[0] * V[0] + N[1] * V[1] + N[2] * V[2];

                for (int i = 0; i < 3; i++)
                        out[i] = 2 * d * N[i] - V[i];
        } else {
                rand_unit(r, out);
        }
}

static bool finite_nonneg(float x)
{
        return isfinite(x) && x >= 0;
}

static void test_extremes(void)
{
        static const double ns[] = { 1e-3, 0.5, 1, 1.5, 3, 16, 17, 100, 1024, 1e5, 1e6 };
        struct rng r = { 99 };

        for (int mo = 0; mo < BRDF_MODEL_COUNT; mo++)
                for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++)
                        for (size_t i = 0; i < sizeof(ns) / sizeof(ns[0]); i++) {
                                struct brdf_material m;

                                if (make_material(&m, mo, ev, BRDF_NORM_EXACT, ns[i], 0.3f, 0.7f) < 0) {
                                        CHECK(0, "init");
                                        continue;
                                }
                                for (int j = 0; j < 300; j++) {
                                        float N[3], V[3], L[3], d, s, d2, s2, p;
                                        struct brdf_sample smp;

                                        rand_unit(&r, N);
                                        nasty(&r, N, N, V);
                                        nasty(&r, N, V, L);
                                        if (j % 3 == 0)
                                                rand_unit(&r, V);
                                        brdf_eval(&m, N, V, L, &d, &s);
                                        brdf_eval_cos(&m, N, V, L, &d2, &s2);
                                        CHECK(finite_nonneg(d) && finite_nonneg(s) && finite_nonneg(d2) &&
                                                      finite_nonneg(s2),
                                              "%s %s n=%g: %g %g %g %g", brdf_model_name(mo),
                                              brdf_evaluator_name(ev), ns[i], d, s, d2, s2);
                                        p = brdf_pdf(&m, N, V, L);
                                        CHECK(finite_nonneg(p), "pdf %g", p);
                                        brdf_sample(&m, N, V, rng_f(&r), rng_f(&r), rng_f(&r), &smp);
                                        CHECK(finite_nonneg(smp.pdf) && finite_nonneg(smp.diffuse) &&
                                                      finite_nonneg(smp.specular) &&
                                                      finite_nonneg(smp.weight[0]),
                                              "sample %g %g %g", smp.pdf, smp.specular, smp.weight[0]);
                                        /* the batch on the same (possibly nasty) input */
                                        {
                                                const float *Np[3] = { &N[0], &N[1], &N[2] };
                                                const float *Vp[3] = { &V[0], &V[1], &V[2] };
                                                const float *Lp[3] = { &L[0], &L[1], &L[2] };

                                                brdf_eval_cos_batch(&m, 1, Np, Vp, Lp, &d, &s);
                                                CHECK(finite_nonneg(d) && finite_nonneg(s), "batch %g %g", d, s);
                                        }
                                }
                                /* c exactly 1, 0 and negative in the lobe itself */
                                CHECK(brdf_lobe(&m, 1) > 0 && brdf_lobe(&m, 1) <= 1, "lobe(1)");
                                CHECK(brdf_lobe(&m, 0) == 0 && brdf_lobe(&m, -0.5) == 0 &&
                                              brdf_lobe(&m, NAN) == 0,
                                      "lobe(<=0)");
                        }
}

static void test_reciprocity_and_batch(void)
{
        enum { COUNT = 1024 };
        static float buf[11][COUNT];
        static const double ns[] = { 1, 3, 16, 100, 1024, 1e4, 1e5, 1e6 };
        struct rng r = { 7 };
        float worst_rel = 0;

        for (int mo = 0; mo < BRDF_MODEL_COUNT; mo++)
                for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++)
                        for (size_t i = 0; i < sizeof(ns) / sizeof(ns[0]); i++) {
                                struct brdf_material m;
                                const float *N[3] = { buf[0], buf[1], buf[2] };
                                const float *V[3] = { buf[3], buf[4], buf[5] };
                                const float *L[3] = { buf[6], buf[7], buf[8] };
                                bool recip = mo == BRDF_PHONG_MODIFIED || mo == BRDF_BLINN_MODIFIED ||
                                             mo == BRDF_BLINN_HEIGHTFIELD;
                                /* float rounding of a unit vector moves 1 - c by ~1e-7,
                                 * which the lobe turns into ~n * 1e-7 relative */
                                float tol = 1e-5f + 3e-7f * (float)ns[i];

                                float floor_abs;

                                make_material(&m, mo, ev, BRDF_NORM_EXACT, ns[i], 0.2f, 0.8f);
                                /* deep in a lobe's tail (u -> 0) float keeps fewer
                                 * relative digits: bound the error there by the
                                 * peak value coef instead */
                                floor_abs = 2e-5f * m.coef_f;
                                for (int j = 0; j < COUNT; j++) {
                                        float n[3], v[3], l[3], t[3];
                                        double w = 1 / sqrt(ns[i]);

                                        rand_unit(&r, n);
                                        rand_unit(&r, v);
                                        if (v[0] * n[0] + v[1] * n[1] + v[2] * n[2] < 0)
                                                for (int k = 0; k < 3; k++)
                                                        v[k] = -v[k];
                                        /* half the L near the lobe's peak, so the test
                                         * sees nonzero lobes even at n = 1e6 */
                                        rand_unit(&r, t);
                                        if (j % 2) {
                                                float d = n[0] * v[0] + n[1] * v[1] + n[2] * v[2];

                                                for (int k = 0; k < 3; k++)
                                                        l[k] = 2 * d * n[k] - v[k] + (float)(w * rng_d(&r)) * t[k];
                                                double ll = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);

                                                for (int k = 0; k < 3; k++)
                                                        l[k] = (float)(l[k] / ll);
                                        } else {
                                                memcpy(l, t, sizeof(l));
                                        }
                                        for (int k = 0; k < 3; k++) {
                                                buf[k][j] = n[k];
                                                buf[3 + k][j] = v[k];
                                                buf[6 + k][j] = l[k];
                                        }
                                }
                                brdf_eval_cos_batch(&m, COUNT, N, V, L, buf[9], buf[10]);
                                for (int j = 0; j < COUNT; j++) {
                                        float n[3] = { buf[0][j], buf[1][j], buf[2][j] };
                                        float v[3] = { buf[3][j], buf[4][j], buf[5][j] };
                                        float l[3] = { buf[6][j], buf[7][j], buf[8][j] };
                                        float d, s, d2, s2, big;

                                        brdf_eval_cos(&m, n, v, l, &d, &s);
                                        big = fmaxf(s, buf[10][j]);
                                        CHECK(fabsf(d - buf[9][j]) <= 1e-6f &&
                                                      fabsf(s - buf[10][j]) <= tol * big + floor_abs,
                                              "%s %s n=%g: batch %g %g vs scalar %g %g N=(%.9g %.9g %.9g) V=(%.9g %.9g %.9g) L=(%.9g %.9g %.9g)", brdf_model_name(mo),
                                              brdf_evaluator_name(ev), ns[i], buf[9][j], buf[10][j], d, s, n[0], n[1], n[2], v[0], v[1], v[2], l[0], l[1], l[2]);
                                        if (big > 0 && fabsf(s - buf[10][j]) / big > worst_rel)
                                                worst_rel = fabsf(s - buf[10][j]) / big;
                                        if (!recip)
                                                continue;
                                        brdf_eval(&m, n, v, l, &d, &s);
                                        brdf_eval(&m, n, l, v, &d2, &s2);
                                        CHECK(fabsf(s - s2) <= tol * fmaxf(s, s2) + floor_abs,
                                              "%s %s n=%g: f(V,L) %g != f(L,V) %g", brdf_model_name(mo),
                                              brdf_evaluator_name(ev), ns[i], s, s2);
                                }
                        }
        printf("batch vs scalar: worst relative difference %.3g\n", (double)worst_rel);
}

/* The float lobe (through brdf_eval_cos on exact geometry) against the
 * double lobe: V = N, L at angle t, Phong modified: fcos = coef g(cos t) cos t. */
static void test_float_accuracy(void)
{
        static const double ns[] = { 1, 16, 1024, 1e5, 1e6 };

        for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++)
                for (size_t i = 0; i < sizeof(ns) / sizeof(ns[0]); i++) {
                        struct brdf_material m;
                        double worst = 0;

                        make_material(&m, BRDF_PHONG, ev, BRDF_NORM_NONE, ns[i], 0, 1);
                        for (int j = 1; j < 400; j++) {
                                /* t up to 6 lobe widths; t values exact in float */
                                float t = (float)(j * 0.015 / sqrt(ns[i])), d, s;
                                float N[3] = { 0, 0, 1 }, V[3] = { 0, 0, 1 };
                                float L[3] = { sinf(t), 0, cosf(t) };
                                double ct = cos((double)t) , want;

                                if ((double)t >= M_PI / 2)
                                        break;
                                /* L as stored, in double */
                                ct = L[2] / sqrt((double)L[0] * L[0] + (double)L[2] * L[2]);
                                want = brdf_lobe(&m, ct);
                                brdf_eval_cos(&m, N, V, L, &d, &s);
                                if (want > 1e-6 && ev != BRDF_EVAL_CS16_PAPER)
                                        worst = fmax(worst, fabs(s - want) / want);
                        }
                        /* measured: <= 2.7e-6 for pow and cs_16, 1.6e-5 for
                         * cs_256 (8 squarings multiply the float error of u) */
                        CHECK(worst < 3e-5, "%s n=%g: float lobe rel. error %.3g", brdf_evaluator_name(ev),
                              ns[i], worst);
                        if (ev == BRDF_EVAL_EXACT || ev == BRDF_EVAL_CS16)
                                printf("float lobe vs double, %s n=%g: worst relative error %.3g\n",
                                       brdf_evaluator_name(ev), ns[i], worst);
                }
}

/* t at and next to the cut-off: the paper's 6/sqrt(n) and cs_k's exact
 * zero acos(1 - k/n). Phong, V = N, L at angle t: fcos = coef g(cos t).
 * cs_k is continuous there (value ~0 on both sides); the paper's lobe
 * jumps to 0 at 6/sqrt(n) from at most 3.5e-15 (its regrown base). */
static void test_cutoff(void)
{
        static const double ns[] = { 16, 17, 100, 1024, 1e4, 1e6 };
        static const double eps[] = { -1e-3, -1e-6, 0, 1e-6, 1e-3 };

        for (size_t i = 0; i < sizeof(ns) / sizeof(ns[0]); i++)
                for (int ev = BRDF_EVAL_CS16_PAPER; ev <= BRDF_EVAL_CS16; ev++) {
                        struct brdf_material m;
                        double tc = ev == BRDF_EVAL_CS16_PAPER ? 6 / sqrt(ns[i]) : acos(1 - 16 / ns[i]);

                        make_material(&m, BRDF_PHONG, ev, BRDF_NORM_NONE, ns[i], 0, 1);
                        for (size_t j = 0; j < sizeof(eps) / sizeof(eps[0]); j++) {
                                double t = tc * (1 + eps[j]);
                                float N[3] = { 0, 0, 1 }, V[3] = { 0, 0, 1 };
                                float L[3] = { (float)sin(t), 0, (float)cos(t) }, d, s;

                                if (t >= M_PI / 2)
                                        continue;
                                brdf_eval_cos(&m, N, V, L, &d, &s);
                                CHECK(finite_nonneg(s) && s <= 1e-6f, "%s n=%g t=tc(1%+g): %g",
                                      brdf_evaluator_name(ev), ns[i], eps[j], s);
                                CHECK(brdf_lobe(&m, cos(t)) <= 3.6e-15 || eps[j] < 0,
                                      "%s n=%g past the cut: lobe %g", brdf_evaluator_name(ev), ns[i],
                                      brdf_lobe(&m, cos(t)));
                        }
                }
}

int main(void)
{
        test_names();
        test_validation();
        test_extremes();
        test_reciprocity_and_batch();
        test_float_accuracy();
        test_cutoff();
        return test_exit("test_brdf_props");
}
