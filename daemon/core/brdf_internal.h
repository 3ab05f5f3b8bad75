/* Internals shared by the brdf*.c files: the float lobe and model formulas
 * (one definition for the scalar and the batched paths, so they agree) and
 * the double helpers of normalization and quadrature. Not a public API. */
#ifndef BRDFD_CORE_BRDF_INTERNAL_H
#define BRDFD_CORE_BRDF_INTERNAL_H

#include <math.h>

#include "brdf.h"

#define BRDF_PI 3.14159265358979323846
#define BRDF_INV_PI_F 0.318309886183790672f

/* Lobe kinds the kernels are specialized for (derived from evaluator+n). */
enum brdf_kind {
        BRDF_KIND_POW,          /* powf */
        BRDF_KIND_PAPER16,      /* cs_16 as published, cut at cos_cut */
        BRDF_KIND_CS,           /* cs_k, k = 2^m, m = 0..8 (k in material) */
        BRDF_KIND_SCHLICK,
};

/* x > 0 ? x : 0, with NaN -> 0; compiles to a vector max. */
static inline float brdf_pos(float x)
{
        return x > 0.f ? x : 0.f;
}

static inline float brdf_clamp01(float x)
{
        x = x > 0.f ? x : 0.f;
        return x < 1.f ? x : 1.f;
}

/* cs_k with k = 2^m squarings; c already clamped to [0, 1]. */
static inline float brdf_cs_f(float c, float n_over_k, int m)
{
        float u = brdf_pos(n_over_k * (c - 1.f) + 1.f);
        for (int i = 0; i < m; i++)
                u *= u;
        return c > 0.f ? u : 0.f;
}

static inline float brdf_paper16_f(float c, float n_over_16, float cos_cut)
{
        float u = n_over_16 * (c - 1.f) + 1.f;
        u *= u;
        u *= u;
        u *= u;
        u *= u;
        return (c > 0.f && c >= cos_cut) ? u : 0.f;
}

static inline float brdf_schlick_f(float c, float n)
{
        /* c / (n (1 - c) + c): denominator >= min(n, 1) * c > 0 for c > 0. */
        float d = n * (1.f - c) + c;
        return c > 0.f ? c / d : 0.f;
}

/* Geometry of one shading point from the dot products (unit vectors):
 * nl = N.L, nv = N.V, lv = L.V. Returns the specular fcos factor without
 * coef for model, given the lobe value g of the cosine it computes.
 * Split in two: brdf_model_cos() gives the cosine the lobe needs, and
 * brdf_model_fcos() the rest, so the lobe evaluation sits between them. */
static inline float brdf_model_cos(enum brdf_model model, float nl, float nv,
                                   float lv, float *ret_vh)
{
        float c, h2, inv;

        switch (model) {
        case BRDF_PHONG:
        case BRDF_PHONG_MODIFIED:
                /* R.V = 2 (N.L)(N.V) - L.V */
                *ret_vh = 0.f;
                return 2.f * nl * nv - lv;
        default:
                /* |L+V|^2 = 2 + 2 L.V; N.H = (nl + nv) / |L+V|,
                 * V.H = |L+V| / 2. */
                h2 = 2.f + 2.f * lv;
                h2 = h2 > 1e-12f ? h2 : 1e-12f;
                inv = 1.f / sqrtf(h2);
                c = (nl + nv) * inv;
                *ret_vh = 0.5f * h2 * inv;
                return h2 > 1e-12f ? c : 0.f;
        }
}

static inline float brdf_model_fcos(enum brdf_model model, float g, float nl,
                                    float nv, float vh)
{
        float r;

        switch (model) {
        case BRDF_PHONG:
        case BRDF_BLINN:
                r = g;
                break;
        case BRDF_PHONG_MODIFIED:
        case BRDF_BLINN_MODIFIED:
                r = g * nl;
                break;
        case BRDF_BLINN_NDF:
                r = vh > 1e-8f ? g / (4.f * vh) : 0.f;
                break;
        case BRDF_BLINN_HEIGHTFIELD:
        default:
                r = 0.25f * g * nl;
                break;
        }
        return (nl > 0.f && nv > 0.f) ? r : 0.f;
}

/* Which kernel (kind, m) a material uses. */
enum brdf_kind brdf_material_kind(const struct brdf_material *m, int *ret_log2k);
brdf_batch_fn brdf_batch_select(enum brdf_model model, enum brdf_kind kind,
                                int log2k);

/* coef(n) of a set-up material (brdf_norm.c). */
double brdf_coef_of(const struct brdf_material *m);

/* Moments M_j = Int_a^1 g(c) c^j dc of the evaluated lobe, in double;
 * j in 0..3, a in [0, 1). */
double brdf_lobe_moment(const struct brdf_material *m, int j, double a);

/* Adaptive Gauss-Kronrod (7-15) of f over [a, b] with breakpoints. */
typedef double (*brdf_quad_fn)(double x, void *ctx);
double brdf_quad(brdf_quad_fn f, void *ctx, double a, double b, double rel_tol);
double brdf_quad_breaks(brdf_quad_fn f, void *ctx, const double *pts, int npts,
                        double rel_tol);

/* The model's normalization integral Int(n) (coef * 2 pi * Int = 1) from
 * moments. */
double brdf_model_integral(const struct brdf_material *m);

/* Break points in c where the lobe has a kink or its scale (c = 1 - j/n). */
int brdf_lobe_breaks(const struct brdf_material *m, double lo, double *pts, int max);

#endif
