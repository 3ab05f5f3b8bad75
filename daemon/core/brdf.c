/* BRDF core: names, material validation and set-up, scalar evaluation.
 * Normalization is in brdf_norm.c, batched kernels in brdf_batch.c,
 * sampling in brdf_sample.c, quadrature in brdf_quad.c. */
#include "brdf.h"

#include <errno.h>
#include <math.h>
#include <string.h>

#include "brdf_internal.h"

static const char *const model_names[] = {
        "phong", "phong-modified", "blinn", "blinn-modified", "blinn-ndf",
        "blinn-heightfield", NULL,
};
static const char *const evaluator_names[] = {
        "exact", "cs16-paper", "cs16", "cs4", "cs8", "cs32", "cs64", "cs128",
        "cs256", "schlick", NULL,
};
static const char *const normalization_names[] = {
        "none", "analytic", "paper", "exact", NULL,
};

_Static_assert(sizeof(model_names) / sizeof(model_names[0]) == BRDF_MODEL_COUNT + 1,
               "model names");
_Static_assert(sizeof(evaluator_names) / sizeof(evaluator_names[0]) ==
                       BRDF_EVALUATOR_COUNT + 1,
               "evaluator names");
_Static_assert(sizeof(normalization_names) / sizeof(normalization_names[0]) ==
                       BRDF_NORMALIZATION_COUNT + 1,
               "normalization names");

const char *brdf_model_name(enum brdf_model m)
{
        return (unsigned)m < BRDF_MODEL_COUNT ? model_names[m] : NULL;
}

const char *brdf_evaluator_name(enum brdf_evaluator e)
{
        return (unsigned)e < BRDF_EVALUATOR_COUNT ? evaluator_names[e] : NULL;
}

const char *brdf_normalization_name(enum brdf_normalization z)
{
        return (unsigned)z < BRDF_NORMALIZATION_COUNT ? normalization_names[z] : NULL;
}

static int lookup(const char *const *names, const char *name)
{
        if (!name)
                return -1;
        for (int i = 0; names[i]; i++)
                if (strcmp(names[i], name) == 0)
                        return i;
        return -1;
}

int brdf_model_from_name(const char *name, enum brdf_model *ret)
{
        int i = lookup(model_names, name);

        if (i < 0)
                return -EINVAL;
        *ret = (enum brdf_model)i;
        return 0;
}

int brdf_evaluator_from_name(const char *name, enum brdf_evaluator *ret)
{
        int i = lookup(evaluator_names, name);

        if (i < 0)
                return -EINVAL;
        *ret = (enum brdf_evaluator)i;
        return 0;
}

int brdf_normalization_from_name(const char *name, enum brdf_normalization *ret)
{
        int i = lookup(normalization_names, name);

        if (i < 0)
                return -EINVAL;
        *ret = (enum brdf_normalization)i;
        return 0;
}

const char *const *brdf_model_names(void)
{
        return model_names;
}

const char *const *brdf_evaluator_names(void)
{
        return evaluator_names;
}

const char *const *brdf_normalization_names(void)
{
        return normalization_names;
}

/* k of the cs_k evaluators; 0 for the others. */
static int evaluator_k(enum brdf_evaluator e)
{
        switch (e) {
        case BRDF_EVAL_CS4:
                return 4;
        case BRDF_EVAL_CS8:
                return 8;
        case BRDF_EVAL_CS16:
        case BRDF_EVAL_CS16_PAPER:
                return 16;
        case BRDF_EVAL_CS32:
                return 32;
        case BRDF_EVAL_CS64:
                return 64;
        case BRDF_EVAL_CS128:
                return 128;
        case BRDF_EVAL_CS256:
                return 256;
        default:
                return 0;
        }
}

enum brdf_kind brdf_material_kind(const struct brdf_material *m, int *ret_log2k)
{
        *ret_log2k = 0;
        if (m->k == 0)
                return BRDF_KIND_POW;
        if (m->k < 0)
                return BRDF_KIND_SCHLICK;
        if (m->p.evaluator == BRDF_EVAL_CS16_PAPER)
                return BRDF_KIND_PAPER16;
        for (int k = m->k; k > 1; k >>= 1)
                (*ret_log2k)++;
        return BRDF_KIND_CS;
}

/* Everything but validation: kind, k, coef, sampling constants, kernel.
 * brdf_coef() uses it on an unvalidated parameter set. */
static void material_setup(struct brdf_material *m, const struct brdf_params *p)
{
        int k = evaluator_k(p->evaluator), log2k;
        enum brdf_kind kind;
        double n = p->n;

        memset(m, 0, sizeof(*m));
        m->p = *p;
        m->n_f = (float)n;
        if (p->evaluator == BRDF_EVAL_SCHLICK) {
                m->k = -1;
        } else if (p->evaluator == BRDF_EVAL_CS16_PAPER) {
                /* As published, for every n (see brdf.h). */
                m->k = 16;
                /* 1 - cos t = 2 sin^2(t/2), no cancellation. */
                double h = sin(0.5 * fmin(6.0 / sqrt(n), BRDF_PI / 2));

                m->omc_cut = (float)(2 * h * h);
        } else if (k > 0) {
                /* n < k: cs_k has no zero on [0, pi/2] and fits badly
                 * (max |Delta| 0.33 for cs16 over n in [1, 16)). Use
                 * k' = the largest power of two <= n, at least 4, whose
                 * zero lies in the hemisphere and whose error is that of
                 * cs_k' (max |Delta| 0.039 over n in [4, k), exact at
                 * n = k'); below n = 4, where even cs_2 errs by 0.25, use
                 * exact pow. Measured in docs/brdf.md. */
                while (k > 4 && k > n)
                        k >>= 1;
                m->k = n >= k ? k : 0;
        }
        if (m->k > 0)
                m->n_over_k = (float)(n / m->k);
        m->coef = brdf_coef_of(m);
        m->coef_f = (float)m->coef;
        m->lobe_int = brdf_lobe_moment(m, 0, 0.0);
        /* kind first: it sets log2k (argument evaluation order is unspecified) */
        kind = brdf_material_kind(m, &log2k);
        m->batch = brdf_batch_select(p->model, kind, log2k);
}

static float luminance(const float c[3])
{
        return 0.2126f * c[0] + 0.7152f * c[1] + 0.0722f * c[2];
}

static int check_color(const float c[3], const char *name, struct core_error *err)
{
        for (int i = 0; i < 3; i++)
                if (!isfinite(c[i]) || c[i] < 0.f)
                        return core_error_set(err, -EINVAL,
                                              "%s[%d]: must be finite and >= 0, got %g",
                                              name, i, (double)c[i]);
        return 0;
}

static int check_params(const struct brdf_params *p, struct core_error *err)
{
        int r;

        if ((unsigned)p->model >= BRDF_MODEL_COUNT)
                return core_error_set(err, -EINVAL, "model: unknown value %d", (int)p->model);
        if ((unsigned)p->evaluator >= BRDF_EVALUATOR_COUNT)
                return core_error_set(err, -EINVAL, "evaluator: unknown value %d",
                                      (int)p->evaluator);
        if ((unsigned)p->normalization >= BRDF_NORMALIZATION_COUNT)
                return core_error_set(err, -EINVAL, "normalization: unknown value %d",
                                      (int)p->normalization);
        if (!isfinite(p->n))
                return core_error_set(err, -EINVAL, "n: must be a finite number, got %g", p->n);
        if (!(p->n > 0))
                return core_error_set(err, -EINVAL, "n: must be > 0, got %g", p->n);
        if (p->n > BRDF_N_MAX)
                return core_error_set(err, -EINVAL, "n: must be <= %g, got %g", BRDF_N_MAX,
                                      p->n);
        r = check_color(p->kd, "kd", err);
        if (r < 0)
                return r;
        r = check_color(p->ks, "ks", err);
        if (r < 0)
                return r;
        /* The normalized rows reflect kd + ks * (albedo ~ 1) at V = N: a sum
         * above 1 creates energy. NONE is the classic model, not conserving
         * anyway, so it is left to the caller. 1e-6 absorbs float rounding
         * of values like 0.3 + 0.7. */
        if (p->normalization == BRDF_NORM_NONE)
                return 0;
        for (int i = 0; i < 3; i++) {
                double s = (double)p->kd[i] + (double)p->ks[i];

                if (s > 1.0 + 1e-6)
                        return core_error_set(err, -EINVAL,
                                              "kd+ks: channel %d sum %g exceeds 1 "
                                              "(energy conservation)",
                                              i, s);
        }
        return 0;
}

int brdf_material_init(struct brdf_material *ret, const struct brdf_params *p,
                       struct core_error *err)
{
        struct brdf_material m;
        float ld, ls;
        int r;

        if (!ret || !p)
                return core_error_set(err, -EINVAL, "material: NULL argument");
        r = check_params(p, err);
        if (r < 0)
                return r;
        material_setup(&m, p);
        if (!isfinite(m.coef) || !(m.coef > 0))
                return core_error_set(err, -EINVAL, "n: coef(n) not finite for n = %g", p->n);
        m.has_diffuse = p->kd[0] > 0.f || p->kd[1] > 0.f || p->kd[2] > 0.f;
        m.has_specular = p->ks[0] > 0.f || p->ks[1] > 0.f || p->ks[2] > 0.f;
        ld = luminance(p->kd);
        ls = luminance(p->ks);
        m.w_specular = (ld + ls > 0.f) ? ls / (ld + ls) : 0.f;
        if (!m.has_specular)
                m.w_specular = 0.f;
        else if (!m.has_diffuse)
                m.w_specular = 1.f;
        *ret = m;
        return 0;
}

double brdf_coef(enum brdf_model model, enum brdf_evaluator ev,
                 enum brdf_normalization z, double n)
{
        struct brdf_params p = {
                .model = model, .evaluator = ev, .normalization = z, .n = n,
        };
        struct brdf_material m;

        if (check_params(&p, NULL) < 0)
                return NAN;
        material_setup(&m, &p);
        return m.coef;
}

double brdf_lobe(const struct brdf_material *m, double c)
{
        double n = m->p.n, u;

        if (!(c > 0))
                return 0;
        if (c > 1)
                c = 1;
        switch (m->k) {
        case 0:
                return pow(c, n);
        case -1:
                return c / (n * (1 - c) + c);
        default:
                u = (n / m->k) * (c - 1) + 1;
                if (m->p.evaluator == BRDF_EVAL_CS16_PAPER) {
                        if (c < cos(fmin(6.0 / sqrt(n), BRDF_PI / 2)))
                                return 0;
                } else if (u <= 0) {
                        return 0;
                }
                for (int k = m->k; k > 1; k >>= 1)
                        u *= u;
                return u;
        }
}

/* The float lobe of x = 1 - c, as the kernels compute it. */
static float lobe_f(const struct brdf_material *m, float x)
{
        int log2k;

        switch (brdf_material_kind(m, &log2k)) {
        case BRDF_KIND_POW:
                return brdf_pow_f(x, m->n_f);
        case BRDF_KIND_PAPER16:
                return brdf_paper16_f(x, m->n_over_k, m->omc_cut);
        case BRDF_KIND_SCHLICK:
                return brdf_schlick_f(x, m->n_f);
        case BRDF_KIND_CS:
        default:
                return brdf_cs_f(x, m->n_over_k, log2k);
        }
}

/* Unit copy of a; 0 (all zero) when a is zero, tiny, NaN or Inf. */
static int unit3(const float a[3], float r[3])
{
        double l2 = (double)a[0] * a[0] + (double)a[1] * a[1] + (double)a[2] * a[2];
        double inv;

        if (!isfinite(l2) || l2 < 1e-30) {
                r[0] = r[1] = r[2] = 0.f;
                return -1;
        }
        inv = 1.0 / sqrt(l2);
        for (int i = 0; i < 3; i++)
                r[i] = (float)(a[i] * inv);
        return 0;
}

/* fcos factors from unit vectors; *ret_nl gets N.L. */
static void eval_unit(const struct brdf_material *m, const float n[3], const float v[3],
                      const float l[3], float *ret_diffuse, float *ret_specular,
                      float *ret_nl)
{
        float nl, nv, vh, x, g;

        x = brdf_geom(m->p.model, n[0], n[1], n[2], v[0], v[1], v[2], l[0], l[1], l[2],
                      &nl, &nv, &vh);
        *ret_nl = nl;
        *ret_diffuse = (nl > 0.f && nv > 0.f) ? nl * BRDF_INV_PI_F : 0.f;
        *ret_specular = 0.f;
        if (!(nl > 0.f && nv > 0.f) || !m->has_specular)
                return;
        g = lobe_f(m, x);
        *ret_specular = m->coef_f * brdf_model_fcos(m->p.model, g, nl, nv, vh);
}

void brdf_eval_cos(const struct brdf_material *m, const float N[3], const float V[3],
                   const float L[3], float *ret_diffuse, float *ret_specular)
{
        float n[3], v[3], l[3], nl;

        if (unit3(N, n) < 0 || unit3(V, v) < 0 || unit3(L, l) < 0) {
                *ret_diffuse = *ret_specular = 0.f;
                return;
        }
        eval_unit(m, n, v, l, ret_diffuse, ret_specular, &nl);
}

void brdf_eval(const struct brdf_material *m, const float N[3], const float V[3],
               const float L[3], float *ret_diffuse, float *ret_specular)
{
        float n[3], v[3], l[3], nl, d, s;

        if (unit3(N, n) < 0 || unit3(V, v) < 0 || unit3(L, l) < 0) {
                *ret_diffuse = *ret_specular = 0.f;
                return;
        }
        eval_unit(m, n, v, l, &d, &s, &nl);
        /* f = fcos / (N.L); clamped divisor keeps f finite at grazing L
         * (see BRDF_MIN_COS in brdf.h). */
        nl = nl > BRDF_MIN_COS ? nl : BRDF_MIN_COS;
        *ret_diffuse = d > 0.f ? BRDF_INV_PI_F : 0.f;
        *ret_specular = s / nl;
}
