/* Helpers shared by the brdf tests: checks, a deterministic RNG and an
 * integrator of their own (composite Gauss-Legendre on a graded mesh in the
 * angle t), independent of the library's Gauss-Kronrod in the cosine. */
#ifndef BRDFD_TESTS_BRDF_TEST_H
#define BRDFD_TESTS_BRDF_TEST_H

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "brdf.h"

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

static int test_failures;

#define CHECK(cond, ...)                                                        \
        do {                                                                    \
                if (!(cond)) {                                                  \
                        test_failures++;                                        \
                        fprintf(stderr, "FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond); \
                        fprintf(stderr, __VA_ARGS__);                           \
                        fputc('\n', stderr);                                    \
                }                                                               \
        } while (0)

static inline int test_exit(const char *name)
{
        if (test_failures) {
                fprintf(stderr, "%s: %d failure(s)\n", name, test_failures);
                return 1;
        }
        printf("%s: ok\n", name);
        return 0;
}

/* splitmix64: deterministic, so a failure reproduces. */
struct rng {
        uint64_t s;
};

static inline uint64_t rng_u64(struct rng *r)
{
        uint64_t z = (r->s += 0x9e3779b97f4a7c15ull);

        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
        return z ^ (z >> 31);
}

/* [0, 1) as float (24 bits) and double (53 bits). */
static inline float rng_f(struct rng *r)
{
        return (float)(rng_u64(r) >> 40) * 0x1p-24f;
}

static inline double rng_d(struct rng *r)
{
        return (double)(rng_u64(r) >> 11) * 0x1p-53;
}

static inline int make_material(struct brdf_material *m, int model, int ev, int norm,
                                double n, float kd, float ks)
{
        struct brdf_params p = {
                .model = (enum brdf_model)model,
                .evaluator = (enum brdf_evaluator)ev,
                .normalization = (enum brdf_normalization)norm,
                .n = n,
                .kd = { kd, kd, kd },
                .ks = { ks, ks, ks },
        };
        struct core_error err = { 0 };
        int r = brdf_material_init(m, &p, &err);

        if (r < 0)
                fprintf(stderr, "material init: %s\n", err.msg);
        return r;
}

/* 20-point Gauss-Legendre on [-1, 1] (Abramowitz & Stegun 25.4.30). */
static const double gl20_x[10] = {
        0.0765265211334973, 0.2277858511416451, 0.3737060887154195,
        0.5108670019508271, 0.6360536807265150, 0.7463319064601508,
        0.8391169718222188, 0.9122344282513259, 0.9639719272779138,
        0.9931285991850949,
};
static const double gl20_w[10] = {
        0.1527533871307258, 0.1491729864726037, 0.1420961093183820,
        0.1316886384491766, 0.1181945319615184, 0.1019301198172404,
        0.0832767415767048, 0.0626720483341091, 0.0406014298003869,
        0.0176140071391521,
};

typedef double (*tfn)(double t, void *ctx);

static inline double gl20(tfn f, void *ctx, double a, double b)
{
        double m = 0.5 * (a + b), h = 0.5 * (b - a), s = 0;

        for (int i = 0; i < 10; i++)
                s += gl20_w[i] * (f(m - h * gl20_x[i], ctx) + f(m + h * gl20_x[i], ctx));
        return s * h;
}

static int cmp_d(const void *a, const void *b)
{
        double x = *(const double *)a, y = *(const double *)b;

        return (x > y) - (x < y);
}

/* Int_0^tmax f(t) dt on panels graded geometrically (ratio 2^(1/4)) from
 * w/64 up, w the lobe's angular width, plus the given extra breakpoints
 * (cut-offs, kinks); each panel 20-point Gauss-Legendre, each split in 4. */
static inline double integrate_t(tfn f, void *ctx, double w, double tmax,
                                 const double *extra, int nextra)
{
        double pts[512], sum = 0;
        int np = 0;

        pts[np++] = 0;
        for (double t = w / 64; t < tmax && np < 400; t *= 1.189207115)
                pts[np++] = t;
        for (int i = 0; i < nextra; i++)
                if (extra[i] > 0 && extra[i] < tmax)
                        pts[np++] = extra[i];
        pts[np++] = tmax;
        qsort(pts, np, sizeof(pts[0]), cmp_d);
        for (int i = 0; i + 1 < np; i++) {
                double a = pts[i], h = (pts[i + 1] - a) / 4;

                for (int j = 0; j < 4 && h > 0; j++)
                        sum += gl20(f, ctx, a + j * h, a + (j + 1) * h);
        }
        return sum;
}

/* The angles t where a lobe of this material has kinks (cut-off of cs_k,
 * 6/sqrt(n) of the paper), in the lobe's own angle; scale = 2 for the
 * Blinn RDF rows, whose lobe angle is t/2. */
static inline int lobe_kinks(const struct brdf_material *m, double scale, double *out)
{
        int k = 0;

        if (m->p.evaluator == BRDF_EVAL_CS16_PAPER)
                out[k++] = scale * fmin(6 / sqrt(m->p.n), M_PI / 2);
        if (m->k > 0 && m->k <= m->p.n)
                out[k++] = scale * acos(1 - m->k / m->p.n);
        return k;
}

#endif
