/* Batched evaluation: one kernel per (model, lobe kind, k), selected once
 * per material (brdf_material.batch), so a call does only the work of the
 * material's own lobe and evaluator. Each kernel is a branch-free loop over
 * SoA arrays that GCC vectorizes (selects instead of branches, brdf_pos()
 * instead of fmaxf, k squarings unrolled at compile time). On x86-64 each
 * kernel is compiled for AVX-512, AVX2 and baseline and picked at load time
 * by the dynamic loader (target_clones + ifunc), so the default build stays
 * portable; the CI machine is the same kind as the development machine. */
#if defined(__GNUC__) && !defined(__clang__)
/* The kernels need two things the project-wide -O2 does not give:
 *  - -fno-trapping-math: with trapping math GCC will not turn the float
 *    comparisons of the selects (x > 0 ? x : 0) into vector masks, since an
 *    ordered compare may raise FE_INVALID on NaN; the render core never
 *    reads FP exception flags, so nothing observable changes;
 *  - the dynamic vectorizer cost model (-O2 in GCC 12 uses "very cheap",
 *    which refuses any loop that needs an epilogue, i.e. every loop over a
 *    run-time count).
 * (sqrtf is avoided: see brdf_rsqrt().)
 * Set here (before the inline helpers are seen) rather than in meson so
 * the flags travel with the code they are for. */
#pragma GCC optimize("no-trapping-math", "vect-cost-model=dynamic")
#endif

#include <float.h>

#include "brdf_internal.h"

/* Not under ThreadSanitizer: the ifunc resolvers run before its runtime is
 * up, and the instrumented resolver crashes the process at load time. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && \
        !defined(BRDF_NO_CLONES) && !defined(__SANITIZE_THREAD__)
#define BRDF_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define BRDF_CLONES
#endif

/* "No loop-carried dependences": GCC's ivdep, clang's assume_safety. */
#if defined(__clang__)
#define BRDF_IVDEP _Pragma("clang loop vectorize(assume_safety)")
#elif defined(__GNUC__)
#define BRDF_IVDEP _Pragma("GCC ivdep")
#else
#define BRDF_IVDEP
#endif

/* Non-finite (from non-finite or huge input) -> 0. */
static inline float finite_pos(float x)
{
        return (x > 0.f && x <= FLT_MAX) ? x : 0.f;
}

#define KERNEL(name, MODEL, LOBE)                                                    \
        BRDF_CLONES static void name(const struct brdf_material *m, size_t count,    \
                                     const float *const N[3], const float *const V[3], \
                                     const float *const L[3], float *ret_d,           \
                                     float *ret_s)                                    \
        {                                                                            \
                const float *restrict nx = N[0], *restrict ny = N[1],                \
                                      *restrict nz = N[2];                           \
                const float *restrict vx = V[0], *restrict vy = V[1],                \
                                      *restrict vz = V[2];                           \
                const float *restrict lx = L[0], *restrict ly = L[1],                \
                                      *restrict lz = L[2];                           \
                float *restrict od = ret_d, *restrict os = ret_s;                    \
                const float coef = m->coef_f, nk = m->n_over_k, nf = m->n_f;        \
                const float cut = m->omc_cut;                                        \
                (void)nk;                                                            \
                (void)nf;                                                            \
                (void)cut;                                                           \
                /* ivdep: the outputs never alias the inputs (documented); GCC \
                 * does not apply restrict to these locals and would need 11-way \
                 * alias checks otherwise. */                                       \
                BRDF_IVDEP for (size_t i = 0; i < count; i++) {                      \
                        float nl, nv, vh, x, g;                                      \
                        x = brdf_geom(MODEL, nx[i], ny[i], nz[i], vx[i], vy[i],      \
                                      vz[i], lx[i], ly[i], lz[i], &nl, &nv, &vh);    \
                        g = LOBE;                                                    \
                        os[i] = finite_pos(coef *                                    \
                                           brdf_model_fcos(MODEL, g, nl, nv, vh));   \
                        od[i] = (nv > 0.f) ? finite_pos(nl * BRDF_INV_PI_F) : 0.f;   \
                }                                                                    \
        }

#define LOBE_POW brdf_pow_f(x, nf)
#define LOBE_PAPER brdf_paper16_f(x, nk, cut)
#define LOBE_SCHLICK brdf_schlick_f(x, nf)
#define LOBE_CS(M) brdf_cs_f(x, nk, M)

#define KERNELS(prefix, MODEL)                                  \
        KERNEL(prefix##_pow, MODEL, LOBE_POW)                   \
        KERNEL(prefix##_paper, MODEL, LOBE_PAPER)               \
        KERNEL(prefix##_schlick, MODEL, LOBE_SCHLICK)           \
        KERNEL(prefix##_cs0, MODEL, LOBE_CS(0))                 \
        KERNEL(prefix##_cs1, MODEL, LOBE_CS(1))                 \
        KERNEL(prefix##_cs2, MODEL, LOBE_CS(2))                 \
        KERNEL(prefix##_cs3, MODEL, LOBE_CS(3))                 \
        KERNEL(prefix##_cs4, MODEL, LOBE_CS(4))                 \
        KERNEL(prefix##_cs5, MODEL, LOBE_CS(5))                 \
        KERNEL(prefix##_cs6, MODEL, LOBE_CS(6))                 \
        KERNEL(prefix##_cs7, MODEL, LOBE_CS(7))                 \
        KERNEL(prefix##_cs8, MODEL, LOBE_CS(8))

#define ROW(prefix)                                                             \
        {                                                                       \
                prefix##_pow, prefix##_paper, prefix##_schlick, prefix##_cs0,   \
                        prefix##_cs1, prefix##_cs2, prefix##_cs3, prefix##_cs4, \
                        prefix##_cs5, prefix##_cs6, prefix##_cs7, prefix##_cs8, \
        }

KERNELS(phong, BRDF_PHONG)
KERNELS(phongm, BRDF_PHONG_MODIFIED)
KERNELS(blinn, BRDF_BLINN)
KERNELS(blinnm, BRDF_BLINN_MODIFIED)
KERNELS(ndf, BRDF_BLINN_NDF)
KERNELS(hf, BRDF_BLINN_HEIGHTFIELD)

static const brdf_batch_fn table[BRDF_MODEL_COUNT][12] = {
        ROW(phong), ROW(phongm), ROW(blinn), ROW(blinnm), ROW(ndf), ROW(hf),
};

brdf_batch_fn brdf_batch_select(enum brdf_model model, enum brdf_kind kind, int log2k)
{
        int col;

        if ((unsigned)model >= BRDF_MODEL_COUNT)
                model = BRDF_PHONG;
        switch (kind) {
        case BRDF_KIND_POW:
                col = 0;
                break;
        case BRDF_KIND_PAPER16:
                col = 1;
                break;
        case BRDF_KIND_SCHLICK:
                col = 2;
                break;
        case BRDF_KIND_CS:
        default:
                col = 3 + (log2k < 0 ? 0 : log2k > 8 ? 8 : log2k);
                break;
        }
        return table[model][col];
}
