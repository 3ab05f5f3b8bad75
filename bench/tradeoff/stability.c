/* stability: the BRDF API at the extremes, called directly.
 *
 * Two sets of inputs:
 *   params    brdf_material_init() with n at and beyond its limits (0,
 *             negative, denormal, near 0, 1e6, just above 1e6, NaN, Inf)
 *             and broken kd/ks, for every model x evaluator x
 *             normalization: how many were accepted, the first error, the
 *             coef range of the accepted ones;
 *   geometry  every entry point (brdf_eval, brdf_eval_cos, the batched
 *             kernel, brdf_sample, brdf_pdf) at degenerate geometry, for
 *             every model x evaluator x normalization and n from 1e-9 to
 *             1e6: how many outputs were NaN/Inf or negative, the ranges
 *             that came out, scalar-vs-batched agreement (unit inputs only:
 *             the batch does not renormalize), and where a closed form
 *             exists (the exact mirror direction, lobe = 1 for every
 *             evaluator) the largest deviation from coef * model factor.
 * Nothing here decides pass or fail; bench/report prints what came out. */
#include <errno.h>
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "brdf.h"
#include "tradeoff.h"

static const double eval_n[] = {1e-9, 1e-3, 0.5, 1, 16, 1024, 1e6};
#define EVAL_N_COUNT (sizeof(eval_n) / sizeof(eval_n[0]))
#define BATCH        16 /* enough to run the vector body of a batched kernel */

struct param_case {
        const char *name, *input;
        double n;
        float kd, ks;
};

/* clang-format off: one case per line reads better than the tool's layout */
static const struct param_case param_cases[] = {
    {"n_zero", "n = 0", 0, 0.3f, 0.5f},
    {"n_negative", "n = -1", -1, 0.3f, 0.5f},
    {"n_denormal", "n = 1e-310 (denormal)", 1e-310, 0.3f, 0.5f},
    {"n_tiny", "n = 1e-9", 1e-9, 0.3f, 0.5f},
    {"n_small", "n = 1e-3", 1e-3, 0.3f, 0.5f},
    {"n_max", "n = 1e6 (BRDF_N_MAX)", 1e6, 0.3f, 0.5f},
    {"n_above_max", "n = 1e6 + 1", 1e6 + 1, 0.3f, 0.5f},
    {"n_huge", "n = 1e300", 1e300, 0.3f, 0.5f},
    {"n_nan", "n = NaN", NAN, 0.3f, 0.5f},
    {"n_inf", "n = +Inf", INFINITY, 0.3f, 0.5f},
    {"kd_nan", "kd = NaN, n = 32", 32, NAN, 0.5f},
    {"ks_negative", "ks = -0.5, n = 32", 32, 0.3f, -0.5f},
    {"ks_inf", "ks = +Inf, n = 32", 32, 0.3f, INFINITY},
    {"kd_ks_over_1", "kd = 0.6, ks = 0.6 (sum 1.2), n = 32", 32, 0.6f, 0.6f},
    {"black", "kd = ks = 0, n = 32", 32, 0.0f, 0.0f},
};
/* clang-format on */

struct geo_case {
        const char *name, *input;
        float N[3], V[3], L[3];
        bool unit;   /* inputs unit length: batch must agree with scalar */
        bool mirror; /* V is the exact mirror of L: lobe argument 1 */
};

#define S45 0.70710678f
#define C60 0.5f
#define S60 0.86602540f

/* clang-format off */
static const struct geo_case geo_cases[] = {
        { "mirror_normal", "N = V = L = +z (R.V = N.H = 1 exactly)",
          { 0, 0, 1 }, { 0, 0, 1 }, { 0, 0, 1 }, true, true },
        { "mirror_60", "L at 60 deg, V its mirror (cos = 1 up to rounding)",
          { 0, 0, 1 }, { -S60, 0, C60 }, { S60, 0, C60 }, true, true },
        { "cos_zero", "L at 45 deg, V at 45 deg on the same side: R.V = 0",
          { 0, 0, 1 }, { S45, 0, S45 }, { S45, 0, S45 }, true, false },
        { "cos_negative", "V = L at 60 deg: R.V = -0.5, N.V > 0",
          { 0, 0, 1 }, { S60, 0, C60 }, { S60, 0, C60 }, true, false },
        { "l_minus_v_normal", "L = +z, V = -z (L = -V, V below)",
          { 0, 0, 1 }, { 0, 0, -1 }, { 0, 0, 1 }, true, false },
        { "l_minus_v_oblique", "L = (0.6, 0, 0.8), V = -L (H undefined)",
          { 0, 0, 1 }, { -0.6f, 0, -0.8f }, { 0.6f, 0, 0.8f }, true, false },
        { "grazing_l_exact", "L = +x (N.L = 0 exactly), V = +z",
          { 0, 0, 1 }, { 0, 0, 1 }, { 1, 0, 0 }, true, false },
        { "grazing_mirror", "L = (1, 0, 1e-4), V = (-1, 0, 1e-4): mirror at 89.994 deg",
          { 0, 0, 1 }, { -1, 0, 1e-4f }, { 1, 0, 1e-4f }, true, true },
        { "grazing_l_below", "L = (1, 0, -1e-7) (just below), V = +z",
          { 0, 0, 1 }, { 0, 0, 1 }, { 1, 0, -1e-7f }, true, false },
        { "zero_n", "N = 0", { 0, 0, 0 }, { 0, 0, 1 }, { 0, 0, 1 }, false, false },
        { "zero_v", "V = 0", { 0, 0, 1 }, { 0, 0, 0 }, { 0, 0, 1 }, false, false },
        { "zero_l", "L = 0", { 0, 0, 1 }, { 0, 0, 1 }, { 0, 0, 0 }, false, false },
        { "long_lv", "mirror at 30 deg with |L| = |V| = 1000",
          { 0, 0, 1 }, { -500, 0, 866.0254f }, { 500, 0, 866.0254f }, false, true },
        { "long_n", "mirror at 30 deg with |N| = 2",
          { 0, 0, 2 }, { -0.5f, 0, 0.8660254f }, { 0.5f, 0, 0.8660254f }, false, true },
        { "short_vectors", "mirror at 30 deg with |L| = |V| = 1e-3",
          { 0, 0, 1 }, { -5e-4f, 0, 8.660254e-4f }, { 5e-4f, 0, 8.660254e-4f }, false, true },
        { "denormal_l", "L = (0, 0, 1e-40) (denormal)",
          { 0, 0, 1 }, { 0, 0, 1 }, { 0, 0, 1e-40f }, false, false },
        { "huge_l", "L = (0, 0, 1e38) (squares overflow)",
          { 0, 0, 1 }, { 0, 0, 1 }, { 0, 0, 1e38f }, false, false },
        { "nan_n", "N = (NaN, 0, 1)", { NAN, 0, 1 }, { 0, 0, 1 }, { 0, 0, 1 }, false, false },
        { "nan_v", "V = (0, NaN, 1)", { 0, 0, 1 }, { 0, NAN, 1 }, { 0, 0, 1 }, false, false },
        { "nan_l", "L = (0, 0, NaN)", { 0, 0, 1 }, { 0, 0, 1 }, { 0, 0, NAN }, false, false },
        { "inf_l", "L = (+Inf, 0, 1)", { 0, 0, 1 }, { 0, 0, 1 }, { INFINITY, 0, 1 }, false, false },
        { "minus_inf_v", "V = (0, 0, -Inf)", { 0, 0, 1 }, { 0, 0, -INFINITY }, { 0, 0, 1 }, false, false },
};
/* clang-format on */

#define PARAM_CASES (sizeof(param_cases) / sizeof(param_cases[0]))
#define GEO_CASES   (sizeof(geo_cases) / sizeof(geo_cases[0]))

static struct brdf_params make_params(int model, int ev, int z, double n, float kd, float ks)
{
        struct brdf_params p = {
            .model = (enum brdf_model)model,
            .evaluator = (enum brdf_evaluator)ev,
            .normalization = (enum brdf_normalization)z,
            .n = n,
            .kd = {kd, kd, kd},
            .ks = {ks, ks, ks},
        };
        return p;
}

static struct json_object *param_row(const struct param_case *pc)
{
        struct json_object *o = json_object_new_object();
        char first[CORE_ERROR_MSG_MAX] = "";
        double cmin = INFINITY, cmax = -INFINITY;
        int ok = 0, bad = 0;

        for (int model = 0; model < BRDF_MODEL_COUNT; model++) {
                for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++) {
                        for (int z = 0; z < BRDF_NORMALIZATION_COUNT; z++) {
                                struct brdf_params p =
                                    make_params(model, ev, z, pc->n, pc->kd, pc->ks);
                                struct brdf_material m;
                                struct core_error err = {0};

                                if (brdf_material_init(&m, &p, &err) == 0) {
                                        ok++;
                                        cmin = fmin(cmin, m.coef);
                                        cmax = fmax(cmax, m.coef);
                                } else {
                                        bad++;
                                        if (!first[0])
                                                snprintf(first, sizeof(first), "%s", err.msg);
                                }
                        }
                }
        }
        json_object_object_add(o, "case", json_object_new_string(pc->name));
        json_object_object_add(o, "input", json_object_new_string(pc->input));
        json_object_object_add(o, "accepted", json_object_new_int(ok));
        json_object_object_add(o, "rejected", json_object_new_int(bad));
        json_object_object_add(o, "first_error", json_object_new_string(first));
        json_object_object_add(o, "coef_min", ok ? tradeoff_num(cmin) : NULL);
        json_object_object_add(o, "coef_max", ok ? tradeoff_num(cmax) : NULL);
        return o;
}

struct geo_acc {
        long evals, nonfinite, negative, samples, sample_edom, sample_bad;
        long edom_u[4]; /* refused draws per u triple */
        long edom_model[BRDF_MODEL_COUNT];
        double spec_fcos_min, spec_fcos_max, f_spec_max, diffuse_max, pdf_max;
        double batch_diff, mirror_dev;
};

static void see(struct geo_acc *a, float x)
{
        a->evals++;
        if (!isfinite(x))
                a->nonfinite++;
        else if (x < 0)
                a->negative++;
}

/* The specular fcos the models must give when the lobe argument is 1
 * (the lobe is 1 for every evaluator there). */
static double mirror_expect(const struct brdf_material *m, const float N[3], const float L[3])
{
        double ln = sqrt((double)L[0] * L[0] + (double)L[1] * L[1] + (double)L[2] * L[2]);
        double nn = sqrt((double)N[0] * N[0] + (double)N[1] * N[1] + (double)N[2] * N[2]);
        double nl = ((double)N[0] * L[0] + (double)N[1] * L[1] + (double)N[2] * L[2]) / (ln * nn);

        switch (m->p.model) {
        case BRDF_PHONG:
        case BRDF_BLINN:
                return m->coef;
        case BRDF_PHONG_MODIFIED:
        case BRDF_BLINN_MODIFIED:
                return m->coef * nl;
        case BRDF_BLINN_NDF:
                return m->coef / (4 * nl); /* V.H = N.L when H = N */
        default:
                return m->coef * 0.25 * nl;
        }
}

/* Batched against scalar, as a share of the lobe's scale (coef for the
 * specular factor, 1/pi for the diffuse one): relative errors of values
 * that are themselves ~0 say nothing. */
static void batch_check(const struct brdf_material *m, const struct geo_case *g, float d1, float s1,
                        struct geo_acc *a)
{
        float n[3][BATCH], v[3][BATCH], l[3][BATCH], od[BATCH], os[BATCH];
        const float *const N[3] = {n[0], n[1], n[2]};
        const float *const V[3] = {v[0], v[1], v[2]};
        const float *const L[3] = {l[0], l[1], l[2]};
        double scale_s = fmax(m->coef, fabs((double)s1)), scale_d = 1 / M_PI;

        for (int k = 0; k < 3; k++) {
                for (int i = 0; i < BATCH; i++) {
                        n[k][i] = g->N[k];
                        v[k][i] = g->V[k];
                        l[k][i] = g->L[k];
                }
        }
        brdf_eval_cos_batch(m, BATCH, N, V, L, od, os);
        for (int i = 0; i < BATCH; i++) {
                see(a, od[i]);
                see(a, os[i]);
                if (g->unit && isfinite(os[i]) && isfinite(od[i])) {
                        a->batch_diff = fmax(a->batch_diff, fabs((double)os[i] - s1) / scale_s);
                        a->batch_diff = fmax(a->batch_diff, fabs((double)od[i] - d1) / scale_d);
                }
        }
}

static void sample_check(const struct brdf_material *m, const struct geo_case *g, struct geo_acc *a)
{
        static const float us[4][3] = {
            {0, 0, 0},
            {0.5f, 0.5f, 0.5f},
            {0.25f, 0.999f, 0.75f},
            {0.99999994f, 0.99999994f, 0.99999994f},
        };

        for (int i = 0; i < 4; i++) {
                struct brdf_sample s;
                int r = brdf_sample(m, g->N, g->V, us[i][0], us[i][1], us[i][2], &s);
                bool bad = false;

                a->samples++;
                if (r == -EDOM) {
                        a->sample_edom++;
                        a->edom_u[i]++;
                        a->edom_model[m->p.model]++;
                        continue;
                }
                bad =
                    !isfinite(s.pdf) || s.pdf < 0 || !isfinite(s.diffuse) || !isfinite(s.specular);
                for (int k = 0; k < 3; k++)
                        bad = bad || !isfinite(s.L[k]) || !isfinite(s.weight[k]) || s.weight[k] < 0;
                if (r != 0 || bad)
                        a->sample_bad++;
                else
                        a->pdf_max = fmax(a->pdf_max, s.pdf);
        }
        {
                float pdf = brdf_pdf(m, g->N, g->V, g->L);

                see(a, pdf);
                if (isfinite(pdf))
                        a->pdf_max = fmax(a->pdf_max, pdf);
        }
}

static void geo_one(const struct brdf_material *m, const struct geo_case *g, struct geo_acc *a)
{
        float d, s, dc, sc;

        brdf_eval(m, g->N, g->V, g->L, &d, &s);
        see(a, d);
        see(a, s);
        if (isfinite(s))
                a->f_spec_max = fmax(a->f_spec_max, s);
        brdf_eval_cos(m, g->N, g->V, g->L, &dc, &sc);
        see(a, dc);
        see(a, sc);
        if (isfinite(sc)) {
                a->spec_fcos_min = fmin(a->spec_fcos_min, sc);
                a->spec_fcos_max = fmax(a->spec_fcos_max, sc);
        }
        if (isfinite(dc))
                a->diffuse_max = fmax(a->diffuse_max, dc);
        if (g->mirror && m->has_specular) {
                double e = mirror_expect(m, g->N, g->L);

                a->mirror_dev = fmax(a->mirror_dev, fabs(sc - e) / e);
        }
        batch_check(m, g, dc, sc, a);
        sample_check(m, g, a);
}

/* V a valid direction above the surface: brdf_sample has no reason to
 * refuse (its -EDOM is documented for V below or invalid vectors). */
static bool v_above(const struct geo_case *g)
{
        float d = g->N[0] * g->V[0] + g->N[1] * g->V[1] + g->N[2] * g->V[2];
        bool finite = true;

        for (int k = 0; k < 3; k++)
                finite = finite && isfinite(g->N[k]) && isfinite(g->V[k]);
        return finite && d > 0 && g->unit;
}

static struct json_object *geo_row(const struct geo_case *g)
{
        struct geo_acc a = {.spec_fcos_min = INFINITY, .spec_fcos_max = -INFINITY};
        struct json_object *o = json_object_new_object();
        long materials = 0;

        for (size_t i = 0; i < EVAL_N_COUNT; i++) {
                for (int model = 0; model < BRDF_MODEL_COUNT; model++) {
                        for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++) {
                                for (int z = 0; z < BRDF_NORMALIZATION_COUNT; z++) {
                                        struct brdf_params p =
                                            make_params(model, ev, z, eval_n[i], 0.3f, 0.5f);
                                        struct brdf_material m;

                                        if (brdf_material_init(&m, &p, NULL) < 0)
                                                continue;
                                        materials++;
                                        geo_one(&m, g, &a);
                                }
                        }
                }
        }
        json_object_object_add(o, "case", json_object_new_string(g->name));
        json_object_object_add(o, "input", json_object_new_string(g->input));
        json_object_object_add(o, "materials", json_object_new_int64(materials));
        json_object_object_add(o, "outputs", json_object_new_int64(a.evals));
        json_object_object_add(o, "nonfinite", json_object_new_int64(a.nonfinite));
        json_object_object_add(o, "negative", json_object_new_int64(a.negative));
        json_object_object_add(o, "spec_fcos_min", tradeoff_num(a.spec_fcos_min));
        json_object_object_add(o, "spec_fcos_max", tradeoff_num(a.spec_fcos_max));
        json_object_object_add(o, "spec_f_max", tradeoff_num(a.f_spec_max));
        json_object_object_add(o, "diffuse_fcos_max", tradeoff_num(a.diffuse_max));
        json_object_object_add(o, "batch_max_diff", g->unit ? tradeoff_num(a.batch_diff) : NULL);
        json_object_object_add(o, "samples", json_object_new_int64(a.samples));
        json_object_object_add(o, "sample_edom", json_object_new_int64(a.sample_edom));
        json_object_object_add(o, "sample_bad", json_object_new_int64(a.sample_bad));
        {
                struct json_object *eu = json_object_new_array();

                for (int i = 0; i < 4; i++)
                        json_object_array_add(eu, json_object_new_int64(a.edom_u[i]));
                json_object_object_add(o, "sample_edom_per_u", eu);
                eu = json_object_new_object();
                for (int k = 0; k < BRDF_MODEL_COUNT; k++)
                        json_object_object_add(eu, brdf_model_name(k), json_object_new_int64(a.edom_model[k]));
                json_object_object_add(o, "sample_edom_per_model", eu);
        }
        json_object_object_add(o, "v_above", json_object_new_boolean(v_above(g)));
        json_object_object_add(o, "pdf_max", tradeoff_num(a.pdf_max));
        json_object_object_add(o, "mirror_max_rel_dev",
                               g->mirror ? tradeoff_num(a.mirror_dev) : NULL);
        return o;
}

int stability_measure(struct json_object **ret)
{
        struct json_object *doc = json_object_new_object();
        struct json_object *params = json_object_new_array(), *geo = json_object_new_array();
        struct json_object *ns = json_object_new_array();

        for (size_t i = 0; i < PARAM_CASES; i++)
                json_object_array_add(params, param_row(&param_cases[i]));
        for (size_t i = 0; i < GEO_CASES; i++)
                json_object_array_add(geo, geo_row(&geo_cases[i]));
        for (size_t i = 0; i < EVAL_N_COUNT; i++)
                json_object_array_add(ns, json_object_new_double(eval_n[i]));
        json_object_object_add(doc, "params", params);
        json_object_object_add(doc, "geometry_n", ns);
        json_object_object_add(doc, "geometry", geo);
        *ret = doc;
        return 0;
}
