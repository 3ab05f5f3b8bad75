/* lobe: speed, lobe error and normalization residual per model x
 * evaluator x n, through the public BRDF API (brdf.h) only.
 *
 * Speed: the fcos factors of a fixed set of shading points, scalar
 * (brdf_eval_cos per point) and batched (brdf_eval_cos_batch over SoA
 * arrays), timed in rounds of at least time_ms of thread CPU time; the
 * fastest of three rounds counts, because on a shared machine
 * interference (cache, frequency) only ever adds time. Half of the points
 * lie near the mirror direction so that the lobe code is not skipped by the
 * "below the horizon" early outs.
 *
 * Lobe error: max over the polar angle t in [0, pi/2] of
 * |g(cos t) - cos^n t|, g the evaluator's lobe (brdf_lobe, double), on a
 * grid that is dense over the lobe's width (~1/sqrt(n)) and covers the
 * tail uniformly. The reference cos^n is computed here with pow(), not
 * taken from the core. Also the relative L1 error over the hemisphere,
 * Int |g - cos^n| sin t dt / Int cos^n sin t dt, with the exact
 * denominator 1 / (n + 1). And the same max error of the lobe the
 * renderer sees: through brdf_eval_cos in float (float_lobe_error).
 *
 * Residual: brdf_norm_integral() - 1, the paper's res(n) with its sign
 * (2 pi coef Int(n) - 1; 0 when the normalization is exact). */
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "brdf.h"
#include "tradeoff.h"

#define ROUNDS    3
#define GRID_CORE 8192
#define GRID_TAIL 4096

struct points {
        size_t count;
        float *aos_n, *aos_v, *aos_l; /* 3 * count each */
        float *soa[9];                /* N x y z, V x y z, L x y z */
        float *out_d, *out_s;
};

static uint64_t rng_state = 0x9e3779b97f4a7c15ull;

static double rnd(void)
{
        /* xorshift64*: deterministic, good enough for picking directions */
        rng_state ^= rng_state >> 12;
        rng_state ^= rng_state << 25;
        rng_state ^= rng_state >> 27;
        return (double)((rng_state * 2685821657736338717ull) >> 11) * 0x1.0p-53;
}

static void unit(double v[3])
{
        double l = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);

        for (int k = 0; k < 3; k++)
                v[k] /= l;
}

/* A direction in the upper hemisphere around +z, at most max_t from it. */
static void hemi(double max_t, double v[3])
{
        double t = max_t * rnd(), p = 2 * M_PI * rnd();

        v[0] = sin(t) * cos(p);
        v[1] = sin(t) * sin(p);
        v[2] = cos(t);
}

static void one_point(size_t i, struct points *pt)
{
        double N[3], V[3], L[3], R[3], d, tilt = 0.3 * rnd();

        /* N tilted a little off +z so no axis is special; V in the upper
         * hemisphere of N; L near the mirror of V for even i. */
        N[0] = sin(tilt);
        N[1] = 0;
        N[2] = cos(tilt);
        hemi(1.4, V);
        V[0] += N[0];
        unit(V);
        d = N[0] * V[0] + N[1] * V[1] + N[2] * V[2];
        for (int k = 0; k < 3; k++)
                R[k] = 2 * d * N[k] - V[k];
        if (i % 2 == 0) {
                hemi(0.2, L);
                for (int k = 0; k < 3; k++)
                        L[k] = R[k] + (L[k] - (k == 2 ? 1 : 0));
        } else {
                hemi(1.5, L);
        }
        unit(L);
        for (int k = 0; k < 3; k++) {
                pt->aos_n[3 * i + k] = (float)N[k];
                pt->aos_v[3 * i + k] = (float)V[k];
                pt->aos_l[3 * i + k] = (float)L[k];
                pt->soa[k][i] = (float)N[k];
                pt->soa[3 + k][i] = (float)V[k];
                pt->soa[6 + k][i] = (float)L[k];
        }
}

static void points_free(struct points *pt)
{
        free(pt->aos_n);
        free(pt->aos_v);
        free(pt->aos_l);
        for (int k = 0; k < 9; k++)
                free(pt->soa[k]);
        free(pt->out_d);
        free(pt->out_s);
}

static int points_new(size_t count, struct points *pt)
{
        bool ok;

        memset(pt, 0, sizeof(*pt));
        pt->count = count;
        pt->aos_n = malloc(3 * count * sizeof(float));
        pt->aos_v = malloc(3 * count * sizeof(float));
        pt->aos_l = malloc(3 * count * sizeof(float));
        pt->out_d = malloc(count * sizeof(float));
        pt->out_s = malloc(count * sizeof(float));
        ok = pt->aos_n && pt->aos_v && pt->aos_l && pt->out_d && pt->out_s;
        for (int k = 0; k < 9; k++) {
                pt->soa[k] = malloc(count * sizeof(float));
                ok = ok && pt->soa[k];
        }
        if (!ok) {
                points_free(pt);
                return -ENOMEM;
        }
        for (size_t i = 0; i < count; i++)
                one_point(i, pt);
        return 0;
}

static volatile float sink;

static double time_scalar_pass(const struct brdf_material *m, const struct points *pt)
{
        float acc = 0;

        for (size_t i = 0; i < pt->count; i++) {
                float d, s;

                brdf_eval_cos(m, pt->aos_n + 3 * i, pt->aos_v + 3 * i, pt->aos_l + 3 * i, &d, &s);
                acc += d + s;
        }
        sink = acc;
        return (double)pt->count;
}

static double time_batch_pass(const struct brdf_material *m, const struct points *pt)
{
        const float *const N[3] = {pt->soa[0], pt->soa[1], pt->soa[2]};
        const float *const V[3] = {pt->soa[3], pt->soa[4], pt->soa[5]};
        const float *const L[3] = {pt->soa[6], pt->soa[7], pt->soa[8]};

        brdf_eval_cos_batch(m, pt->count, N, V, L, pt->out_d, pt->out_s);
        sink = pt->out_s[pt->count / 2] + pt->out_d[0];
        return (double)pt->count;
}

typedef double (*pass_fn)(const struct brdf_material *m, const struct points *pt);

/* Nanoseconds per evaluation: fastest of ROUNDS rounds of >= time_ms of
 * this thread's CPU time (preemption by other work does not count). */
static double ns_per_eval(pass_fn pass, const struct brdf_material *m, const struct points *pt,
                          double time_ms)
{
        double best = INFINITY;

        pass(m, pt); /* warm the caches and the branch predictor */
        for (int r = 0; r < ROUNDS; r++) {
                double evals = 0, t0 = tradeoff_cpu_now(CLOCK_THREAD_CPUTIME_ID), dt;

                do {
                        evals += pass(m, pt);
                        dt = tradeoff_cpu_now(CLOCK_THREAD_CPUTIME_ID) - t0;
                } while (dt * 1e3 < time_ms);
                if (dt * 1e9 / evals < best)
                        best = dt * 1e9 / evals;
        }
        return best;
}

struct lobe_err {
        double max_abs;  /* max |g - cos^n| */
        double t_at_max; /* where (radians) */
        double rel_l1;   /* Int |g - cos^n| sin t dt / Int cos^n sin t dt */
};

static double err_at(const struct brdf_material *m, double n, double t)
{
        double c = cos(t);

        return fabs(brdf_lobe(m, c) - pow(c, n));
}

/* Trapezoid over [a, b] with steps intervals, keeping the max. */
static double err_span(const struct brdf_material *m, double n, double a, double b, int steps,
                       struct lobe_err *e)
{
        double h = (b - a) / steps, sum = 0, prev = err_at(m, n, a) * sin(a);

        for (int i = 0; i <= steps; i++) {
                double t = a + h * i, d = err_at(m, n, t), w = d * sin(t);

                if (d > e->max_abs) {
                        e->max_abs = d;
                        e->t_at_max = t;
                }
                if (i > 0)
                        sum += 0.5 * h * (prev + w);
                prev = w;
        }
        return sum;
}

static struct lobe_err lobe_error(const struct brdf_material *m, double n)
{
        struct lobe_err e = {0, 0, 0};
        double w = fmin(M_PI / 2, 16 / sqrt(n)), l1;

        l1 = err_span(m, n, 0, w, GRID_CORE, &e);
        if (w < M_PI / 2)
                l1 += err_span(m, n, w, M_PI / 2, GRID_TAIL, &e);
        e.rel_l1 = l1 * (n + 1); /* Int_0^(pi/2) cos^n t sin t dt = 1/(n+1) */
        return e;
}

/* The lobe as the renderer gets it: through brdf_eval_cos in float, for
 * the Phong row (fcos = coef g(R.V), nothing else), with L at angle a from
 * N and V at angle t from the mirror direction R in the plane of
 * incidence. The float dot products and the float lobe both count; the
 * reference is cos(t)^n in double at the t the vectors were built from.
 * Two sweeps: a = 30 degrees (a generic R, t up to 60 degrees) and a = 0
 * (R = N, t up to the horizon, for the tails of broad lobes). */
static double float_err_at(const struct brdf_material *m, double a, double t)
{
        const float N[3] = {0, 0, 1};
        float L[3] = {(float)sin(a), 0, (float)cos(a)};
        float V[3] = {(float)-sin(a + t), 0, (float)cos(a + t)};
        float d, s;

        brdf_eval_cos(m, N, V, L, &d, &s);
        return fabs((double)s / m->coef - pow(cos(t), m->p.n));
}

static double float_sweep(const struct brdf_material *m, double a)
{
        double top = M_PI / 2 - a - 1e-6, w = fmin(top, 16 / sqrt(m->p.n)), e = 0;

        for (int i = 0; i <= GRID_CORE; i++)
                e = fmax(e, float_err_at(m, a, w * i / GRID_CORE));
        for (int i = 1; w < top && i <= GRID_TAIL; i++)
                e = fmax(e, float_err_at(m, a, w + (top - w) * i / GRID_TAIL));
        return e;
}

static double float_lobe_error(int ev, double n)
{
        struct brdf_params p = {
                .model = BRDF_PHONG,
                .evaluator = (enum brdf_evaluator)ev,
                .normalization = BRDF_NORM_EXACT,
                .n = n,
                .ks = {1, 1, 1},
        };
        struct brdf_material m;

        if (brdf_material_init(&m, &p, NULL) < 0)
                return NAN;
        return fmax(float_sweep(&m, M_PI / 6), float_sweep(&m, 0));
}

static struct brdf_params params(int model, int ev, int z, double n)
{
        struct brdf_params p = {
            .model = (enum brdf_model)model,
            .evaluator = (enum brdf_evaluator)ev,
            .normalization = (enum brdf_normalization)z,
            .n = n,
            .kd = {0.3f, 0.3f, 0.3f},
            .ks = {0.5f, 0.5f, 0.5f},
        };
        return p;
}

static struct json_object *norm_entry(int model, int ev, int z, double n)
{
        struct brdf_params p = params(model, ev, z, n);
        struct brdf_material m;
        struct core_error err = {0};
        struct json_object *o = json_object_new_object();

        if (brdf_material_init(&m, &p, &err) < 0) {
                json_object_object_add(o, "status", json_object_new_string("rejected"));
                json_object_object_add(o, "error", json_object_new_string(err.msg));
                return o;
        }
        json_object_object_add(o, "status", json_object_new_string("ok"));
        json_object_object_add(o, "coef", tradeoff_num(m.coef));
        json_object_object_add(o, "residual", tradeoff_num(brdf_norm_integral(&m) - 1));
        return o;
}

static int one_row(int model, int ev, double n, const struct lobe_opts *o, const struct points *pt,
                   struct json_object *rows)
{
        struct brdf_params p = params(model, ev, BRDF_NORM_EXACT, n);
        struct brdf_material m;
        struct core_error err = {0};
        struct json_object *row = json_object_new_object(), *norms = json_object_new_object();
        struct lobe_err e;

        json_object_object_add(row, "model", json_object_new_string(brdf_model_name(model)));
        json_object_object_add(row, "evaluator", json_object_new_string(brdf_evaluator_name(ev)));
        json_object_object_add(row, "n", json_object_new_double(n));
        if (brdf_material_init(&m, &p, &err) < 0) {
                /* A rejected row is still a row: the report shows why. */
                json_object_object_add(row, "status", json_object_new_string("rejected"));
                json_object_object_add(row, "error", json_object_new_string(err.msg));
                json_object_put(norms);
                json_object_array_add(rows, row);
                return 0;
        }
        e = lobe_error(&m, n);
        json_object_object_add(row, "status", json_object_new_string("ok"));
        json_object_object_add(row, "k", json_object_new_int(m.k));
        json_object_object_add(row, "ns_scalar",
                               tradeoff_num(ns_per_eval(time_scalar_pass, &m, pt, o->time_ms)));
        json_object_object_add(row, "ns_batched",
                               tradeoff_num(ns_per_eval(time_batch_pass, &m, pt, o->time_ms)));
        json_object_object_add(row, "max_lobe_error", tradeoff_num(e.max_abs));
        json_object_object_add(row, "t_at_max_error", tradeoff_num(e.t_at_max));
        json_object_object_add(row, "max_float_lobe_error", tradeoff_num(float_lobe_error(ev, n)));
        json_object_object_add(row, "rel_l1_lobe_error", tradeoff_num(e.rel_l1));
        for (int z = 0; z < BRDF_NORMALIZATION_COUNT; z++)
                json_object_object_add(norms, brdf_normalization_name(z),
                                       norm_entry(model, ev, z, n));
        json_object_object_add(row, "normalization", norms);
        json_object_array_add(rows, row);
        return 0;
}

int lobe_measure(const struct lobe_opts *o, struct json_object **ret)
{
        struct points pt;
        struct json_object *doc, *rows;
        int r;

        r = points_new(o->points, &pt);
        if (r < 0)
                return r;
        doc = json_object_new_object();
        rows = json_object_new_array();
        json_object_object_add(doc, "points", json_object_new_int64((int64_t)o->points));
        json_object_object_add(doc, "time_ms_per_round", json_object_new_double(o->time_ms));
        json_object_object_add(doc, "rounds", json_object_new_int(ROUNDS));
        for (int model = 0; model < BRDF_MODEL_COUNT && r == 0; model++)
                for (int ev = 0; ev < BRDF_EVALUATOR_COUNT && r == 0; ev++)
                        for (size_t i = 0; i < o->n_count && r == 0; i++)
                                r = one_row(model, ev, o->n[i], o, &pt, rows);
        json_object_object_add(doc, "rows", rows);
        points_free(&pt);
        if (r < 0) {
                json_object_put(doc);
                return r;
        }
        *ret = doc;
        return 0;
}
