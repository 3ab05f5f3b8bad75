/* tradeoff: the measuring program behind bench/report (issue 9).
 *
 * Three measurements, each printed as one JSON document on stdout that
 * bench/report turns into docs/report.md:
 *   lobe       per model x evaluator x n: ns per evaluation (scalar and
 *              batched), max lobe error against cos^n, and the
 *              normalization residual under every normalization;
 *   stability  the BRDF API at the extremes (n near 0 and at the limit,
 *              cosines of exactly 1/0/negative, L = -V, grazing, zero,
 *              unnormalized, NaN/Inf vectors): the inputs and what came out;
 *   render     the client's demo scenes rendered in-process per evaluator x
 *              normalization x integrator: time and image error against the
 *              exact reference.
 * The program measures and reports; it derives nothing. The rules that turn
 * the figures into recommendations live in bench/report. */
#ifndef BRDFD_BENCH_TRADEOFF_H
#define BRDFD_BENCH_TRADEOFF_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include <json-c/json.h>

#define TRADEOFF_MAX_N      64
#define TRADEOFF_MAX_SCENES 16

struct lobe_opts {
        double n[TRADEOFF_MAX_N];
        size_t n_count;
        double time_ms; /* per timing round; the best of 3 rounds counts */
        size_t points;  /* shading points per timed pass */
};

struct render_opts {
        const char *scenes[TRADEOFF_MAX_SCENES];
        size_t scene_count;
        uint32_t max_width; /* frames wider than this are scaled down */
        uint32_t spp_direct, spp_path, max_depth;
        uint64_t seed;
        uint32_t reps;          /* timed repetitions (direct); the fastest counts */
        uint32_t reps_path;     /* the same for the path integrator */
        uint32_t threads;       /* 0: all CPUs */
        const char *images_dir; /* PNG previews of the references, or NULL */
};

/* Monotonic clock in seconds. */
double tradeoff_now(void);
/* CPU time in seconds of clock (CLOCK_THREAD_CPUTIME_ID,
 * CLOCK_PROCESS_CPUTIME_ID): on a machine shared with other work it counts
 * what this program computed, not the time others held the cores. */
double tradeoff_cpu_now(int clock);

/* A JSON number, or null when x is not finite (JSON has no NaN). */
struct json_object *tradeoff_num(double x);

int lobe_measure(const struct lobe_opts *o, struct json_object **ret);
int stability_measure(struct json_object **ret);
int render_measure(const struct render_opts *o, struct json_object **ret);

#endif
