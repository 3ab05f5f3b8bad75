/* tradeoff: command line. One subcommand per measurement, JSON on stdout.
 *
 *   tradeoff lobe [--n LIST] [--time-ms T] [--points P]
 *   tradeoff stability
 *   tradeoff render [--max-width W] [--spp-direct S] [--spp-path S]
 *                   [--max-depth D] [--seed X] [--reps R] [--reps-path R] [--threads T]
 *                   [--images DIR] SCENE.json...
 *
 * Every option is checked against a limit and a bad one is named in the
 * message: this is a benchmark, but it still must not run for an hour
 * because of a typo. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "tradeoff.h"

double tradeoff_now(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

double tradeoff_cpu_now(int clock)
{
        struct timespec ts;

        if (clock_gettime(clock, &ts) < 0)
                return tradeoff_now();
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

struct json_object *tradeoff_num(double x)
{
        return isfinite(x) ? json_object_new_double(x) : NULL;
}

static int usage(void)
{
        fprintf(stderr, "usage: tradeoff lobe [--n LIST] [--time-ms T] [--points P]\n"
                        "       tradeoff stability\n"
                        "       tradeoff render [--max-width W] [--spp-direct S] [--spp-path S] "
                        "[--max-depth D]\n"
                        "                       [--seed X] [--reps R] [--reps-path R] [--threads "
                        "T] [--images DIR]\n"
                        "                       SCENE.json...\n");
        return 2;
}

static int parse_double(const char *opt, const char *s, double lo, double hi, double *ret)
{
        char *end;
        double v;

        errno = 0;
        v = strtod(s, &end);
        if (errno || end == s || *end || !(v >= lo && v <= hi)) {
                fprintf(stderr, "tradeoff: %s: \"%s\" is not a number in [%g, %g]\n", opt, s, lo,
                        hi);
                return -EINVAL;
        }
        *ret = v;
        return 0;
}

static int parse_u32(const char *opt, const char *s, double lo, double hi, uint32_t *ret)
{
        double v;
        int r = parse_double(opt, s, lo, hi, &v);

        if (r == 0 && v != floor(v)) {
                fprintf(stderr, "tradeoff: %s: \"%s\" is not an integer\n", opt, s);
                r = -EINVAL;
        }
        if (r == 0)
                *ret = (uint32_t)v;
        return r;
}

/* "1,16,1e6": up to TRADEOFF_MAX_N exponents in (0, 1e6]. */
static int parse_n_list(const char *s, struct lobe_opts *o)
{
        char buf[1024], *save = NULL, *tok;
        size_t count = 0;

        if (strlen(s) >= sizeof(buf)) {
                fprintf(stderr, "tradeoff: --n: list too long\n");
                return -EINVAL;
        }
        snprintf(buf, sizeof(buf), "%s", s);
        for (tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
                if (count == TRADEOFF_MAX_N) {
                        fprintf(stderr, "tradeoff: --n: more than %d values\n", TRADEOFF_MAX_N);
                        return -E2BIG;
                }
                if (parse_double("--n", tok, 1e-9, 1e6, &o->n[count]) < 0)
                        return -EINVAL;
                count++;
        }
        if (!count) {
                fprintf(stderr, "tradeoff: --n: empty list\n");
                return -EINVAL;
        }
        o->n_count = count;
        return 0;
}

static int print_doc(struct json_object *doc)
{
        const char *text = json_object_to_json_string_ext(doc, JSON_C_TO_STRING_PRETTY |
                                                                   JSON_C_TO_STRING_NOSLASHESCAPE);
        int r = puts(text) < 0 || fflush(stdout) != 0 ? -EIO : 0;

        json_object_put(doc);
        return r;
}

static int cmd_lobe(int argc, char **argv)
{
        struct lobe_opts o = {.time_ms = 2, .points = 4096};
        struct json_object *doc;
        uint32_t points = 4096;
        int r =
            parse_n_list("1,2,4,8,16,32,64,128,256,512,1024,4096,16384,65536,262144,1000000", &o);

        for (int i = 2; i < argc && r == 0; i += 2) {
                if (i + 1 >= argc)
                        return usage();
                if (!strcmp(argv[i], "--n"))
                        r = parse_n_list(argv[i + 1], &o);
                else if (!strcmp(argv[i], "--time-ms"))
                        r = parse_double("--time-ms", argv[i + 1], 0.01, 1000, &o.time_ms);
                else if (!strcmp(argv[i], "--points"))
                        r = parse_u32("--points", argv[i + 1], 16, 1 << 20, &points);
                else
                        return usage();
        }
        if (r < 0)
                return 2;
        o.points = points;
        r = lobe_measure(&o, &doc);
        if (r < 0) {
                fprintf(stderr, "tradeoff lobe: %s\n", strerror(-r));
                return 1;
        }
        return print_doc(doc) < 0;
}

static int render_option(const char *opt, const char *val, struct render_opts *o)
{
        double seed;

        if (!strcmp(opt, "--max-width"))
                return parse_u32(opt, val, 8, 4096, &o->max_width);
        if (!strcmp(opt, "--spp-direct"))
                return parse_u32(opt, val, 1, 1024, &o->spp_direct);
        if (!strcmp(opt, "--spp-path"))
                return parse_u32(opt, val, 1, 4096, &o->spp_path);
        if (!strcmp(opt, "--max-depth"))
                return parse_u32(opt, val, 1, 64, &o->max_depth);
        if (!strcmp(opt, "--reps"))
                return parse_u32(opt, val, 1, 100, &o->reps);
        if (!strcmp(opt, "--reps-path"))
                return parse_u32(opt, val, 1, 100, &o->reps_path);
        if (!strcmp(opt, "--threads"))
                return parse_u32(opt, val, 0, 256, &o->threads);
        if (!strcmp(opt, "--seed")) {
                int r = parse_double(opt, val, 0, 9007199254740992.0, &seed);

                if (r == 0)
                        o->seed = (uint64_t)seed;
                return r;
        }
        if (!strcmp(opt, "--images")) {
                o->images_dir = val;
                return 0;
        }
        fprintf(stderr, "tradeoff render: unknown option %s\n", opt);
        return -EINVAL;
}

static int cmd_render(int argc, char **argv)
{
        struct render_opts o = {
            .max_width = 256,
            .spp_direct = 4,
            .spp_path = 16,
            .max_depth = 4,
            .seed = 1,
            .reps = 3,
            .reps_path = 1,
            .threads = 0,
        };
        struct json_object *doc;
        int r;

        for (int i = 2; i < argc; i++) {
                if (!strncmp(argv[i], "--", 2)) {
                        if (i + 1 >= argc)
                                return usage();
                        if (render_option(argv[i], argv[i + 1], &o) < 0)
                                return 2;
                        i++;
                } else if (o.scene_count == TRADEOFF_MAX_SCENES) {
                        fprintf(stderr, "tradeoff render: more than %d scenes\n",
                                TRADEOFF_MAX_SCENES);
                        return 2;
                } else {
                        o.scenes[o.scene_count++] = argv[i];
                }
        }
        if (!o.scene_count)
                return usage();
        r = render_measure(&o, &doc);
        if (r < 0)
                return 1;
        return print_doc(doc) < 0;
}

int main(int argc, char **argv)
{
        struct json_object *doc;

        if (argc < 2)
                return usage();
        if (!strcmp(argv[1], "lobe"))
                return cmd_lobe(argc, argv);
        if (!strcmp(argv[1], "render"))
                return cmd_render(argc, argv);
        if (!strcmp(argv[1], "stability") && argc == 2) {
                if (stability_measure(&doc) < 0)
                        return 1;
                return print_doc(doc) < 0;
        }
        return usage();
}
