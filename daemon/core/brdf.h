/* BRDF core: the six energy-normalized specular lobes of the paper's
 * Table 1 (docs/brdf.md, ../shared/reference/paper-notes.md), each combined
 * with Lambertian diffuse:
 *
 *      f(V, L) = kd / pi + ks * coef(n) * lobe(V, L)
 *
 * No global state: a struct brdf_material holds everything, computed once
 * by brdf_material_init() (coef(n) in double) and is then read-only, so any
 * number of threads may evaluate or sample it concurrently.
 *
 * Vectors: N (unit normal), V (unit, surface to viewer), L (unit, surface to
 * light), all in the same (world) space. R = 2 (N.L) N - L is the mirror of
 * L, H = (L + V) / |L + V| the half vector. Inputs need not be exactly unit
 * length (they are renormalized where it matters); zero, NaN or Inf vectors
 * give 0. Every output is finite and >= 0.
 *
 * Two quantities are returned, and it matters which one a caller wants:
 *   f       the BRDF value (brdf_eval), without the cos(theta_i) factor;
 *   fcos    f * max(0, N.L) (brdf_eval_cos, brdf_eval_cos_batch, samples),
 *           the factor that multiplies incident radiance. Integrators should
 *           use fcos: for the RDF rows (below) f itself contains 1 / (N.L),
 *           so fcos is bounded where f is not (f is computed with N.L
 *           clamped to >= BRDF_MIN_COS and is only for tests/inspection).
 * Both come as two scalar factors, diffuse and specular, that multiply kd
 * and ks per channel: f_rgb = kd * diffuse + ks * specular. diffuse is
 * 1/pi (f) or max(0, N.L)/pi (fcos).
 *
 * The models, with c the cosine the lobe is a function of and the integral
 * coef(n) satisfies (g = the evaluated cos^n approximation, see evaluators):
 *
 *  BRDF_PHONG            (RDF)  c = R.V, fcos = coef g(c).
 *                        Int over the hemisphere around R of g(cos t) dw = 1/coef
 *                        i.e. 2 pi coef Int_0^1 g(c) dc = 1 (albedo at V = N).
 *                        f = coef g / (N.L): not reciprocal.
 *  BRDF_PHONG_MODIFIED   (RDF)  c = R.V, f = coef g(c), fcos = f (N.L).
 *                        2 pi coef Int_0^1 g(c) c dc = 1 (albedo at V = N).
 *                        Reciprocal.
 *  BRDF_BLINN            (RDF)  c = N.H, fcos = coef g(c).
 *                        With V = N (the paper's "light along N", by
 *                        duality): c = cos(t/2), t = angle(N, L),
 *                        2 pi coef Int_0^(pi/2) g(cos(t/2)) sin t dt = 1.
 *                        f = coef g / (N.L): not reciprocal.
 *  BRDF_BLINN_MODIFIED   (RDF)  c = N.H, f = coef g(c), fcos = f (N.L).
 *                        2 pi coef Int_0^(pi/2) g(cos(t/2)) cos t sin t dt = 1.
 *                        Reciprocal.
 *  BRDF_BLINN_NDF        c = N.H; D(H) = coef g(N.H) is a density of half
 *                        vectors: 2 pi coef Int_0^1 g(c) dc = 1 (Int D dw_h = 1).
 *                        As a BRDF: the reflection of V about H drawn from D,
 *                        fcos = D(H) / (4 V.H) (the Jacobian dw_h/dw_l), so
 *                        albedo = the share of D reflected above the horizon
 *                        <= 1 by construction. Not reciprocal.
 *  BRDF_BLINN_HEIGHTFIELD c = N.H; D(H) = coef g(N.H) is a heightfield's
 *                        microfacet distribution: Int D (N.H) dw_h = 1, i.e.
 *                        2 pi coef Int_0^1 g(c) c dc = 1. As a BRDF: the
 *                        Blinn-Phong microfacet form with F = 1 and the
 *                        implicit G = (N.L)(N.V): f = D(H) / 4,
 *                        fcos = f (N.L). Reciprocal.
 * All models: 0 unless N.L > 0 and N.V > 0 (and R.V > 0, N.H > 0).
 */
#ifndef BRDFD_CORE_BRDF_H
#define BRDFD_CORE_BRDF_H

#include <stdbool.h>
#include <stddef.h>

#include "error.h"

enum brdf_model {
        BRDF_PHONG,
        BRDF_PHONG_MODIFIED,
        BRDF_BLINN,
        BRDF_BLINN_MODIFIED,
        BRDF_BLINN_NDF,
        BRDF_BLINN_HEIGHTFIELD,
        BRDF_MODEL_COUNT
};

/* How cos^n(c) is evaluated (g above).
 *  EXACT       c^n, computed as e^(n log(1 - x)) with x = 1 - c by
 *              branch-free polynomials (vectorizes; ~2e-6 relative,
 *              measured in tests/brdf). Every float lobe takes x = 1 - c
 *              (from |R - V|^2 / 2 or |N - H|^2 / 2), which keeps its digits
 *              where c ~ 1 (n up to 1e6).
 *  CS16_PAPER  the paper's cs_16 as published: ((n/16)(c-1)+1)^16 for
 *              t = acos(c) <= min(6/sqrt(n), pi/2), 0 beyond; the base is
 *              NOT clamped, so between its zero acos(1-16/n) ~ 5.657/sqrt(n)
 *              and 6/sqrt(n) the lobe grows again (the paper's error). Kept
 *              as published for every n (the comparison baseline).
 *  CS16, CS4..CS256  cs_k = max(0, (n/k)(c-1)+1)^k by log2(k) squarings.
 *              For n < k the base has no zero on [0, pi/2] and cs_k is a
 *              poor fit; the material then uses k' = the largest power of
 *              two <= n, at least 4 (cs_k' is exact at n = k'), and exact
 *              pow for n < 4. brdf_material.k holds the k actually used
 *              (0 = pow, -1 = Schlick).
 *  SCHLICK     c / (n - n c + c). */
enum brdf_evaluator {
        BRDF_EVAL_EXACT,
        BRDF_EVAL_CS16_PAPER,
        BRDF_EVAL_CS16,
        BRDF_EVAL_CS4,
        BRDF_EVAL_CS8,
        BRDF_EVAL_CS32,
        BRDF_EVAL_CS64,
        BRDF_EVAL_CS128,
        BRDF_EVAL_CS256,
        BRDF_EVAL_SCHLICK,
        BRDF_EVALUATOR_COUNT
};

/* coef(n).
 *  NONE      coef = 1 (classic, unnormalized; for comparison).
 *  ANALYTIC  the closed form for exact cos^n (Table 1, middle column),
 *            whatever the evaluator.
 *  PAPER     the paper's fitted coefficients for cs_16 (right column).
 *  EXACT     1 / (the model's defining integral of the chosen evaluator),
 *            closed form for cs_k (polynomial) and exact pow; for every n. */
enum brdf_normalization {
        BRDF_NORM_NONE,
        BRDF_NORM_ANALYTIC,
        BRDF_NORM_PAPER,
        BRDF_NORM_EXACT,
        BRDF_NORMALIZATION_COUNT
};

enum brdf_lobe {
        BRDF_LOBE_NONE,         /* sample failed / absorbed */
        BRDF_LOBE_DIFFUSE,
        BRDF_LOBE_SPECULAR,
};

/* Limits on client-controlled parameters. */
#define BRDF_N_MAX 1e6
/* f (not fcos) of the RDF rows divides by max(N.L, BRDF_MIN_COS). */
#define BRDF_MIN_COS 1e-6f

struct brdf_params {
        enum brdf_model model;
        enum brdf_evaluator evaluator;
        enum brdf_normalization normalization;
        double n;       /* exponent, 0 < n <= BRDF_N_MAX */
        float kd[3];    /* diffuse albedo per channel, >= 0 */
        float ks[3];    /* specular weight per channel, >= 0 */
};

struct brdf_material;
/* Batched kernel: fcos factors of count shading points (SoA). */
typedef void (*brdf_batch_fn)(const struct brdf_material *m, size_t count,
                              const float *const N[3], const float *const V[3],
                              const float *const L[3], float *ret_diffuse,
                              float *ret_specular);

/* Fill by brdf_material_init(); read-only afterwards. */
struct brdf_material {
        struct brdf_params p;
        double coef;            /* coef(n), in double */
        float coef_f;           /* coef(n) rounded to float (hot path) */
        float n_f;              /* n as float */
        int k;                  /* cs_k actually used; 0 = pow; -1 Schlick */
        float n_over_k;         /* n / k for cs_k */
        float omc_cut;          /* CS16_PAPER: 1 - cos(min(6/sqrt(n), pi/2)) */
        double lobe_int;        /* Int_0^1 g(c) dc (sampling normalizer) */
        bool has_diffuse;       /* kd != 0 */
        bool has_specular;      /* ks != 0: else no specular work at all */
        float w_specular;       /* probability of sampling the specular lobe */
        brdf_batch_fn batch;    /* kernel specialized for (model, evaluator, k) */
};

struct brdf_sample {
        float L[3];             /* sampled direction (unit) */
        float pdf;              /* solid-angle pdf of L under the material
                                   sampler (mixture), == brdf_pdf() */
        float diffuse;          /* fcos factors at L (multiply kd, ks) */
        float specular;
        float weight[3];        /* (kd diffuse + ks specular) / pdf, 0 if pdf 0 */
        enum brdf_lobe lobe;    /* which lobe drew L */
};

/* Names (wire/JSON): NULL for an out-of-range enum. */
const char *brdf_model_name(enum brdf_model m);
const char *brdf_evaluator_name(enum brdf_evaluator e);
const char *brdf_normalization_name(enum brdf_normalization z);
/* Returns 0 and sets *ret, or -EINVAL (ret untouched). */
int brdf_model_from_name(const char *name, enum brdf_model *ret);
int brdf_evaluator_from_name(const char *name, enum brdf_evaluator *ret);
int brdf_normalization_from_name(const char *name, enum brdf_normalization *ret);
/* NULL-terminated static lists of all names, in enum order. */
const char *const *brdf_model_names(void);
const char *const *brdf_evaluator_names(void);
const char *const *brdf_normalization_names(void);

/* Validates p (error names the parameter: "n: must be > 0, got -1",
 * "kd+ks: channel 0 sum 1.2 exceeds 1 ...", "model: unknown value 9") and
 * precomputes coef(n). kd + ks > 1 in a channel is rejected (it breaks
 * energy conservation for every normalized row at V = N); with
 * normalization NONE the sum is not checked (classic, not conserving).
 * Returns 0 or -EINVAL; *ret untouched on failure. */
int brdf_material_init(struct brdf_material *ret, const struct brdf_params *p,
                       struct core_error *err);

/* coef(n) for a (model, evaluator, normalization) without a material; n > 0.
 * Returns NaN for invalid input. Used by brdf-table and the tests. */
double brdf_coef(enum brdf_model model, enum brdf_evaluator ev,
                 enum brdf_normalization z, double n);

/* The evaluated lobe g(c) in double precision semantics of the material's
 * evaluator (c clamped to [-1, 1]; 0 for c <= 0). */
double brdf_lobe(const struct brdf_material *m, double c);

static inline bool brdf_has_specular(const struct brdf_material *m)
{
        return m->has_specular;
}
static inline bool brdf_has_diffuse(const struct brdf_material *m)
{
        return m->has_diffuse;
}

/* f factors (no cos). */
void brdf_eval(const struct brdf_material *m, const float N[3], const float V[3],
               const float L[3], float *ret_diffuse, float *ret_specular);
/* fcos factors: f * max(0, N.L). */
void brdf_eval_cos(const struct brdf_material *m, const float N[3],
                   const float V[3], const float L[3], float *ret_diffuse,
                   float *ret_specular);
/* fcos factors of count points of ONE material; arrays SoA: N[0][i] is the
 * x of point i's normal. Equal to brdf_eval_cos per point (within float
 * rounding). N, V, L should be unit (not renormalized here, for speed:
 * the renderer's vectors are unit); non-finite or non-unit input still
 * yields finite, >= 0 output. Outputs may not alias inputs. */
static inline void brdf_eval_cos_batch(const struct brdf_material *m, size_t count,
                                       const float *const N[3],
                                       const float *const V[3],
                                       const float *const L[3],
                                       float *ret_diffuse, float *ret_specular)
{
        m->batch(m, count, N, V, L, ret_diffuse, ret_specular);
}

/* Importance sampling. u1 picks the lobe (diffuse vs specular, by
 * w_specular), u2, u3 in [0,1) the direction. Diffuse: cosine-weighted
 * hemisphere. Specular: the lobe's own shape g (inverse CDF in c; Schlick
 * by its envelope 1/(1 + (n-1)(1-c)), see brdf_sample.c), around R_v = reflect(V) (Phong rows) or as H
 * around N (Blinn rows, L = reflect(V, H)). Returns 0, or -EDOM when no
 * direction could be drawn (V below the surface, invalid vectors, a drawn
 * H facing away from V): then *ret is all 0 with lobe NONE. A drawn L below the horizon is returned with
 * its pdf and f = 0 (absorbed). */
int brdf_sample(const struct brdf_material *m, const float N[3], const float V[3],
                float u1, float u2, float u3, struct brdf_sample *ret);
/* Solid-angle pdf of brdf_sample drawing L (mixture of both lobes). */
float brdf_pdf(const struct brdf_material *m, const float N[3], const float V[3],
               const float L[3]);
/* Pdf of the specular lobe sampler alone (double, for tests). */
double brdf_pdf_specular(const struct brdf_material *m, const double N[3],
                         const double V[3], const double L[3]);

/* Directional albedo Int f(V, L) (N.L) dw_L at cos(theta_V) = cos_theta_o,
 * by adaptive Gauss-Kronrod quadrature in double (relative accuracy ~1e-10).
 *   brdf_albedo_specular: of the specular factor alone (ks = 1, kd = 0).
 *   brdf_albedo: the largest over the channels of kd + ks * specular. */
double brdf_albedo_specular(const struct brdf_material *m, double cos_theta_o);
double brdf_albedo(const struct brdf_material *m, double cos_theta_o);

/* The model's defining integral (the row's condition) times coef, by
 * quadrature in double: 1 when the normalization is exact for the
 * evaluator. */
double brdf_norm_integral(const struct brdf_material *m);

#endif
