/* Internals shared by the brdf*.c files: the float lobe and model formulas
 * (one definition for the scalar and the batched paths, so they agree) and
 * the double helpers of normalization and quadrature. Not a public API. */
#ifndef BRDFD_CORE_BRDF_INTERNAL_H
#define BRDFD_CORE_BRDF_INTERNAL_H

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "brdf.h"

#define BRDF_PI 3.14159265358979323846
#define BRDF_INV_PI_F 0.318309886183790672f

/* The helpers below are the kernels' loop bodies: they must inline for the
 * loops to vectorize, and GCC's -O2 limits refuse some (brdf_pow_f). */
#if defined(__GNUC__)
#define BRDF_INLINE static inline __attribute__((always_inline))
#else
#define BRDF_INLINE static inline
#endif

/* Lobe kinds the kernels are specialized for (derived from evaluator+n). */
enum brdf_kind {
        BRDF_KIND_POW,          /* powf */
        BRDF_KIND_PAPER16,      /* cs_16 as published, cut at cos_cut */
        BRDF_KIND_CS,           /* cs_k, k = 2^m, m = 0..8 (k in material) */
        BRDF_KIND_SCHLICK,
};

/* x > 0 ? x : 0, with NaN -> 0; compiles to a vector max. */
BRDF_INLINE float brdf_pos(float x)
{
        return x > 0.f ? x : 0.f;
}

BRDF_INLINE float brdf_clamp01(float x)
{
        x = x > 0.f ? x : 0.f;
        return x < 1.f ? x : 1.f;
}

/* The lobes take x = 1 - c, not c: near c = 1, where a lobe of n = 1e6
 * lives (x ~ 1e-6), c in float has lost almost all its digits, while x
 * computed as |R - V|^2 / 2 or |N - H|^2 / 2 keeps ~1e-4 relative
 * accuracy, so the lobe keeps it too (n x enters the exponent). Every lobe
 * is 0 for x >= 1 (c <= 0) and for NaN. */
BRDF_INLINE float brdf_cs_f(float x, float n_over_k, int m)
{
        float u = brdf_pos(1.f - n_over_k * x);

        /* Straight-line squarings (m is a constant in every kernel): a loop
         * here is not unrolled before vectorization and blocks it. */
        u = m > 0 ? u * u : u;
        u = m > 1 ? u * u : u;
        u = m > 2 ? u * u : u;
        u = m > 3 ? u * u : u;
        u = m > 4 ? u * u : u;
        u = m > 5 ? u * u : u;
        u = m > 6 ? u * u : u;
        u = m > 7 ? u * u : u;
        return x < 1.f ? u : 0.f;
}

BRDF_INLINE float brdf_paper16_f(float x, float n_over_16, float omc_cut)
{
        float u = 1.f - n_over_16 * x;

        u *= u;
        u *= u;
        u *= u;
        u *= u;
        return (x < 1.f && x <= omc_cut) ? u : 0.f;
}

BRDF_INLINE float brdf_schlick_f(float x, float n)
{
        /* c / (n (1 - c) + c) = c / (n x + c) > 0 for 0 < c <= 1. */
        float c = 1.f - x;

        return x < 1.f ? c / (n * x + c) : 0.f;
}

BRDF_INLINE float brdf_bits_f(uint32_t u)
{
        float f;

        memcpy(&f, &u, sizeof(f));
        return f;
}

BRDF_INLINE uint32_t brdf_f_bits(float f)
{
        uint32_t u;

        memcpy(&u, &f, sizeof(u));
        return u;
}

/* log(1 - x) for x in [0, 1), branch-free so it vectorizes (libm's
 * log1pf/expf are calls that do not). x < 1/2: log(1-x) = -2 atanh(t),
 * t = x / (2 - x) <= 1/3, odd series to t^17 (truncation < 4e-9 relative);
 * x >= 1/2: 1 - x is exact (Sterbenz), log via exponent + atanh series of
 * the mantissa reduced to [sqrt(1/2), sqrt(2)). */
BRDF_INLINE float brdf_log1m_f(float x)
{
        float t = x / (2.f - x), t2 = t * t, p, c, e, mm, big, tm, tm2, q;
        uint32_t b;

        p = 1.f / 17.f;
        p = p * t2 + 1.f / 15.f;
        p = p * t2 + 1.f / 13.f;
        p = p * t2 + 1.f / 11.f;
        p = p * t2 + 1.f / 9.f;
        p = p * t2 + 1.f / 7.f;
        p = p * t2 + 1.f / 5.f;
        p = p * t2 + 1.f / 3.f;
        p = p * t2 + 1.f;
        c = 1.f - x;
        c = c > 1e-37f ? c : 1e-37f;
        b = brdf_f_bits(c);
        e = (float)((int)(b >> 23) - 127);
        mm = brdf_bits_f((b & 0x7fffffu) | 0x3f800000u);
        big = mm > 1.41421356f ? 1.f : 0.f;
        mm = big > 0.f ? 0.5f * mm : mm;
        e += big;
        tm = (mm - 1.f) / (mm + 1.f);
        tm2 = tm * tm;
        q = 1.f / 9.f;
        q = q * tm2 + 1.f / 7.f;
        q = q * tm2 + 1.f / 5.f;
        q = q * tm2 + 1.f / 3.f;
        q = q * tm2 + 1.f;
        p = -2.f * t * p;
        q = 0.693147181f * e + 2.f * tm * q;
        return x < 0.5f ? p : q;
}

/* e^y for y <= 0, branch-free: 2^(y log2 e) with the integer part put into
 * the exponent bits and 2^f, |f| <= 1/2, by a degree-7 Taylor polynomial of
 * e^(f ln 2) (truncation < 6e-9); 0 below 2^-126 (the lobe's peak is 1). */
BRDF_INLINE float brdf_exp_f(float y)
{
        float z = y * 1.44269504f, zc = z > -126.f ? z : -126.f;
        float r = (zc + 12582912.f) - 12582912.f, f = (zc - r) * 0.693147181f, p;
        int i = (int)r;

        p = 1.f / 5040.f;
        p = p * f + 1.f / 720.f;
        p = p * f + 1.f / 120.f;
        p = p * f + 1.f / 24.f;
        p = p * f + 1.f / 6.f;
        p = p * f + 0.5f;
        p = p * f + 1.f;
        p = p * f + 1.f;
        p *= brdf_bits_f((uint32_t)(i + 127) << 23);
        return z > -126.f ? p : 0.f;
}

/* The exact evaluator: (1 - x)^n = e^(n log(1 - x)), vectorizable, about
 * 1e-6 relative (tests/brdf/test_brdf_props.c measures it against pow in
 * double); x in float keeps the digits c = 1 - x would lose near c = 1. */
BRDF_INLINE float brdf_pow_f(float x, float n)
{
        float xc = brdf_clamp01(x), v;

        xc = xc < 1.f ? xc : 0.f;
        v = brdf_exp_f(n * brdf_log1m_f(xc)); /* always, then select */
        return x < 1.f ? v : 0.f;
}

/* 1/sqrt(a) for normal a > 0: the classic bit-level first guess and three
 * Newton steps (relative error 1.7e-3 -> 4.6e-6 -> 3e-11, i.e. float
 * rounding). Not 1.f / sqrtf(a): under the default -fmath-errno GCC keeps a
 * call to sqrtf for the errno case, which blocks vectorization, and
 * -fno-math-errno cannot be set per function. */
BRDF_INLINE float brdf_rsqrt(float a)
{
        uint32_t b;
        float y;

        memcpy(&b, &a, sizeof(b));
        b = 0x5f3759dfu - (b >> 1);
        memcpy(&y, &b, sizeof(y));
        y = y * (1.5f - 0.5f * a * y * y);
        y = y * (1.5f - 0.5f * a * y * y);
        y = y * (1.5f - 0.5f * a * y * y);
        return y;
}

/* Geometry of one shading point (unit vectors, components). Returns
 * x = 1 - c for the cosine the model's lobe is a function of (R.V for the
 * Phong rows, N.H for the Blinn rows); sets N.L, N.V and V.H. */
BRDF_INLINE float brdf_geom(enum brdf_model model, float nx, float ny, float nz,
                              float vx, float vy, float vz, float lx, float ly,
                              float lz, float *ret_nl, float *ret_nv, float *ret_vh)
{
        float nl = nx * lx + ny * ly + nz * lz, nv = nx * vx + ny * vy + nz * vz;
        float dx, dy, dz, hx, hy, hz, h2, inv;

        *ret_nl = nl;
        *ret_nv = nv;
        switch (model) {
        case BRDF_PHONG:
        case BRDF_PHONG_MODIFIED:
                /* R - V = 2 (N.L) N - L - V; 1 - R.V = |R - V|^2 / 2 */
                dx = 2.f * nl * nx - lx - vx;
                dy = 2.f * nl * ny - ly - vy;
                dz = 2.f * nl * nz - lz - vz;
                *ret_vh = 0.f;
                return 0.5f * (dx * dx + dy * dy + dz * dz);
        default:
                hx = lx + vx;
                hy = ly + vy;
                hz = lz + vz;
                h2 = hx * hx + hy * hy + hz * hz;
                /* L = -V: no half vector, no reflection. The division is
                 * unconditional (on a safe value) so the loop has no
                 * control flow and vectorizes. */
                inv = brdf_rsqrt(h2 > 1e-12f ? h2 : 1.f);
                inv = h2 > 1e-12f ? inv : 0.f;
                dx = nx - hx * inv;
                dy = ny - hy * inv;
                dz = nz - hz * inv;
                *ret_vh = 0.5f * h2 * inv; /* V.H = |L+V| / 2 */
                return h2 > 1e-12f ? 0.5f * (dx * dx + dy * dy + dz * dz) : 2.f;
        }
}

/* The specular fcos factor without coef, from the lobe value g. */
BRDF_INLINE float brdf_model_fcos(enum brdf_model model, float g, float nl,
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
                r = g / (4.f * (vh > 1e-8f ? vh : 1.f));
                r = vh > 1e-8f ? r : 0.f;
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
