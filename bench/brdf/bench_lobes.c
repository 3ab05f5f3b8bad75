/* Lobe-only benchmark: g(c) over an array of cosines, for
 *   powf (libm, scalar: glibc's powf does not vectorize without
 *   -ffast-math), a vectorizable polynomial pow (exp2(n log2 c), written
 *   here as the fastest exact-ish pow to beat; its error is measured and
 *   printed), the cs_k kernels (k squarings) and Schlick.
 * Same compile set-up as the library's kernels (target_clones on x86-64). */
#if defined(__GNUC__) && !defined(__clang__)
/* As in daemon/core/brdf_batch.c: let the selects and run-time-count
 * loops vectorize at the project's -O2. */
#pragma GCC optimize("no-trapping-math", "vect-cost-model=dynamic")
#endif

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define CLONES
#endif

double bench_lobes(double n, int reps, FILE *out);

enum { COUNT = 4096 };

static double now_ns(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static inline float f_of(uint32_t u)
{
        float f;

        memcpy(&f, &u, sizeof(f));
        return f;
}

static inline uint32_t u_of(float f)
{
        uint32_t u;

        memcpy(&u, &f, sizeof(u));
        return u;
}

/* log2 for x > 0 normal: exponent + atanh series of the mantissa around 1
 * (t = (m-1)/(m+1), |t| <= 0.172, 5 odd terms: truncation < 1e-9). */
static inline float log2_poly(float x)
{
        uint32_t b = u_of(x);
        float e = (float)((int)(b >> 23) - 127), m = f_of((b & 0x7fffffu) | 0x3f800000u);
        float big = m > 1.41421356f ? 1.f : 0.f, t, t2, p;

        m = big > 0.f ? 0.5f * m : m;
        e += big;
        t = (m - 1.f) / (m + 1.f);
        t2 = t * t;
        p = 1.f / 9.f;
        p = p * t2 + 1.f / 7.f;
        p = p * t2 + 1.f / 5.f;
        p = p * t2 + 1.f / 3.f;
        p = p * t2 + 1.f;
        return e + 2.885390082f * t * p; /* 2 / ln 2 */
}

/* 2^y for y <= 0: round to nearest integer i, 2^f by degree-7 Taylor on
 * |f| <= 0.5 (truncation < 6e-9), scale by building 2^i's exponent bits. */
static inline float exp2_poly(float y)
{
        float yc = y > -126.f ? y : -126.f, r = (yc + 12582912.f) - 12582912.f;
        float f = (yc - r) * 0.693147181f, p;
        int i = (int)r;

        p = 1.f / 5040.f;
        p = p * f + 1.f / 720.f;
        p = p * f + 1.f / 120.f;
        p = p * f + 1.f / 24.f;
        p = p * f + 1.f / 6.f;
        p = p * f + 0.5f;
        p = p * f + 1.f;
        p = p * f + 1.f;
        return y > -126.f ? p * f_of((uint32_t)(i + 127) << 23) : 0.f;
}

CLONES static void k_powf(const float *restrict c, float *restrict o, float n)
{
        for (int i = 0; i < COUNT; i++)
                o[i] = c[i] > 0.f ? powf(c[i], n) : 0.f;
}

CLONES static void k_polypow(const float *restrict c, float *restrict o, float n)
{
        for (int i = 0; i < COUNT; i++) {
                float x = c[i] > 1e-30f ? c[i] : 1e-30f;

                o[i] = c[i] > 0.f ? exp2_poly(n * log2_poly(x)) : 0.f;
        }
}

#define KCS(name, M)                                                                  \
        CLONES static void name(const float *restrict c, float *restrict o, float n) \
        {                                                                             \
                const float nk = n / (float)(1 << (M));                               \
                for (int i = 0; i < COUNT; i++) {                                     \
                        float u = 1.f - nk * (1.f - c[i]);                            \
                        u = u > 0.f ? u : 0.f;                                        \
                        for (int j = 0; j < (M); j++)                                 \
                                u *= u;                                               \
                        o[i] = u;                                                     \
                }                                                                     \
        }
KCS(k_cs4, 2)
KCS(k_cs8, 3)
KCS(k_cs16, 4)
KCS(k_cs32, 5)
KCS(k_cs64, 6)
KCS(k_cs128, 7)
KCS(k_cs256, 8)

CLONES static void k_schlick(const float *restrict c, float *restrict o, float n)
{
        for (int i = 0; i < COUNT; i++) {
                float x = c[i] > 0.f ? c[i] : 0.f;

                o[i] = x > 0.f ? x / (n - n * x + x) : 0.f;
        }
}

typedef void (*kfn)(const float *restrict, float *restrict, float);

static volatile float sink;

static double time_k(kfn f, const float *c, float *o, float n, int reps)
{
        double best = 1e300;

        for (int r = 0; r < 5; r++) {
                double t0 = now_ns();

                for (int k = 0; k < reps; k++)
                        f(c, o, n);
                sink = o[reps % COUNT];
                best = fmin(best, (now_ns() - t0) / ((double)reps * COUNT));
        }
        return best;
}

/* Prints ns per lobe evaluation; returns batched cs_16's speed-up over
 * scalar powf. */
double bench_lobes(double n, int reps, FILE *out)
{
        static float c[COUNT], o[COUNT];
        static const struct {
                const char *name;
                kfn f;
        } ks[] = {
                { "powf (libm, scalar)", k_powf }, { "poly pow (vectorized)", k_polypow },
                { "cs4", k_cs4 },   { "cs8", k_cs8 },     { "cs16", k_cs16 },
                { "cs32", k_cs32 }, { "cs64", k_cs64 },   { "cs128", k_cs128 },
                { "cs256", k_cs256 }, { "schlick", k_schlick },
        };
        double t[sizeof(ks) / sizeof(ks[0])], perr = 0;
        uint64_t s = 7;

        /* cosines across the lobe: 1 - c up to 6/n */
        for (int i = 0; i < COUNT; i++) {
                s = s * 6364136223846793005ull + 1442695040888963407ull;
                c[i] = (float)(1 - 6.0 / n * ((double)(s >> 11) * 0x1p-53));
        }
        k_polypow(c, o, (float)n);
        for (int i = 0; i < COUNT; i++) {
                double want = pow((double)c[i], n);

                if (want > 1e-30)
                        perr = fmax(perr, fabs(o[i] - want) / want);
        }
        for (size_t k = 0; k < sizeof(ks) / sizeof(ks[0]); k++)
                t[k] = time_k(ks[k].f, c, o, (float)n, reps);
        for (size_t k = 0; k < sizeof(ks) / sizeof(ks[0]); k++)
                fprintf(out, "  %-24s %7.3f ns/eval  (x%.1f vs powf)\n", ks[k].name, t[k], t[0] / t[k]);
        fprintf(out, "  poly pow max relative error vs double pow on these inputs: %.3g\n", perr);
        fprintf(out, "  cs16: x%.1f faster than scalar powf, x%.2f vs poly pow\n", t[0] / t[4],
                t[1] / t[4]);
        return t[0] / t[4];
}
