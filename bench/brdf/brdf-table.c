/* brdf-table: the BRDF core's figures, measured where it runs.
 *
 *   brdf-table [--json] [--n N] [--n-min A] [--n-max B] [--plots DIR] [--quick]
 *
 * Prints the paper's Table 1 next to the exact coefficients; then, for every
 * model x evaluator x normalization: coef at --n, the energy residual
 * max_res = max |2 pi coef Int - 1| over n = A..B (Int: the evaluated
 * lobe's defining integral, by quadrature), the lobe error max |Delta| =
 * max |cos^n t - g(cos t)| over t in [0, pi/2] and n = A..B, the largest
 * directional albedo over 31 incidence angles at --n (quadrature), and ns
 * per evaluation (brdf_eval_cos scalar; brdf_eval_cos_batch). Then a lobe-
 * only benchmark: powf, a vectorized polynomial pow and the cs_k kernels on
 * arrays of cosines. --json emits the per-row table as a JSON array
 * (json-c). --plots DIR writes the paper's figures as PNG: cos^n against
 * cs_16 (n = 128), Delta(t, n), res(n). */
#include <errno.h>
#include <getopt.h>
#include <json-c/json.h>
#include <math.h>
/* libpng itself: "png.h" would find the render core's png.h first. */
#include <libpng16/png.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include "brdf.h"

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

struct opts {
        bool json, quick;
        double n, n_min, n_max;
        const char *plots;
};

static double now_ns(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static int mat(struct brdf_material *m, int mo, int ev, int z, double n)
{
        struct brdf_params p = {
                .model = (enum brdf_model)mo, .evaluator = (enum brdf_evaluator)ev,
                .normalization = (enum brdf_normalization)z, .n = n,
                .kd = { 0.2f, 0.2f, 0.2f }, .ks = { 0.8f, 0.8f, 0.8f },
        };

        return brdf_material_init(m, &p, NULL);
}

static const char *coef_formula(int mo, int z)
{
        static const char *analytic[] = {
                "(n+1)/(2pi)", "(n+2)/(2pi)", "(n+2)/(4pi(2-2^(-n/2)))",
                "(n+2)(n+4)/(8pi(2^(-n/2)+n))", "(n+1)/(2pi)", "(n+2)/(2pi)",
        };
        static const char *paper[] = {
                "1.063n/(2pi)", "(1.063n+1)/(2pi)", "(1.068n+0.96)/(8pi)",
                "(1.027n+4.8)/(8pi)", "1.063n/(2pi)", "(1.063n+1)/(2pi)",
        };

        switch (z) {
        case BRDF_NORM_NONE:
                return "1";
        case BRDF_NORM_ANALYTIC:
                return analytic[mo];
        case BRDF_NORM_PAPER:
                return paper[mo];
        default:
                return "1/(2pi Int), closed form";
        }
}

/* --- figures ------------------------------------------------------------ */

/* max over n of |2 pi coef Int - 1| for the four normalizations at once:
 * Int by quadrature (brdf_norm_integral of the unnormalized lobe, in the
 * paper's variable t), not from the closed form the exact coef uses, so
 * the exact row's residual is a measurement, not 0 by construction. */
static void max_res(int mo, int ev, const struct opts *o, double ret[BRDF_NORMALIZATION_COUNT])
{
        double step = o->quick ? 7 : 1;

        for (int z = 0; z < BRDF_NORMALIZATION_COUNT; z++)
                ret[z] = 0;
        for (double n = o->n_min; n <= o->n_max; n += step) {
                struct brdf_material m;
                double d0;

                if (mat(&m, mo, ev, BRDF_NORM_NONE, n) < 0)
                        continue;
                d0 = brdf_norm_integral(&m); /* coef = 1 */
                for (int z = 0; z < BRDF_NORMALIZATION_COUNT; z++) {
                        double c = brdf_coef((enum brdf_model)mo, (enum brdf_evaluator)ev,
                                             (enum brdf_normalization)z, n);

                        ret[z] = fmax(ret[z], fabs(c * d0 - 1));
                }
        }
}

static double max_delta(int ev, const struct opts *o)
{
        double worst = 0, step = o->quick ? 7 : 1;
        int steps = o->quick ? 2000 : 8000;

        for (double n = o->n_min; n <= o->n_max; n += step) {
                struct brdf_material m;

                mat(&m, BRDF_PHONG, ev, BRDF_NORM_NONE, n);
                for (int i = 0; i <= steps; i++) {
                        double c = cos((M_PI / 2) * i / steps);

                        worst = fmax(worst, fabs(pow(c, n) - brdf_lobe(&m, c)));
                }
        }
        return worst;
}

static double max_albedo(const struct brdf_material *m)
{
        double best = 0;

        for (int j = 0; j <= 30; j++) {
                double th = j < 30 ? j * (M_PI / 2) / 30 : acos(1e-3);

                best = fmax(best, brdf_albedo_specular(m, cos(th)));
        }
        return best;
}

/* --- timing ---------------------------------------------------------------- */

enum { NPTS = 4096 };

struct points {
        float v[9][NPTS]; /* N xyz, V xyz, L xyz */
        float out[2][NPTS];
};

/* Unit N, V in the upper hemisphere, L within a few lobe widths of the
 * mirror direction (so the lobe is evaluated, not skipped), per n. */
static void make_points(struct points *p, double n, uint64_t seed)
{
        for (int i = 0; i < NPTS; i++) {
                double r[5], v[3], l[3], w = 3 / sqrt(n), len;

                for (int k = 0; k < 5; k++) {
                        seed = seed * 6364136223846793005ull + 1442695040888963407ull;
                        r[k] = (double)(seed >> 11) * 0x1p-53;
                }
                v[0] = sqrt(r[0]) * cos(2 * M_PI * r[1]);
                v[1] = sqrt(r[0]) * sin(2 * M_PI * r[1]);
                v[2] = sqrt(1 - r[0]);
                l[0] = -v[0] + w * (r[2] - 0.5);
                l[1] = -v[1] + w * (r[3] - 0.5);
                l[2] = v[2] + w * (r[4] - 0.5);
                len = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
                p->v[0][i] = 0, p->v[1][i] = 0, p->v[2][i] = 1;
                for (int k = 0; k < 3; k++) {
                        p->v[3 + k][i] = (float)v[k];
                        p->v[6 + k][i] = (float)(l[k] / len);
                }
        }
}

static volatile float sink;

/* Best of 5 runs, ns per point. */
static double time_scalar(const struct brdf_material *m, struct points *p, int reps)
{
        double best = 1e300;

        for (int r = 0; r < 5; r++) {
                double t0 = now_ns();
                float acc = 0;

                for (int k = 0; k < reps; k++)
                        for (int i = 0; i < NPTS; i++) {
                                float N[3] = { p->v[0][i], p->v[1][i], p->v[2][i] };
                                float V[3] = { p->v[3][i], p->v[4][i], p->v[5][i] };
                                float L[3] = { p->v[6][i], p->v[7][i], p->v[8][i] };
                                float d, s;

                                brdf_eval_cos(m, N, V, L, &d, &s);
                                acc += s;
                        }
                sink = acc;
                best = fmin(best, (now_ns() - t0) / ((double)reps * NPTS));
        }
        return best;
}

static double time_batch(const struct brdf_material *m, struct points *p, int reps)
{
        const float *N[3] = { p->v[0], p->v[1], p->v[2] };
        const float *V[3] = { p->v[3], p->v[4], p->v[5] };
        const float *L[3] = { p->v[6], p->v[7], p->v[8] };
        double best = 1e300;

        for (int r = 0; r < 5; r++) {
                double t0 = now_ns();

                for (int k = 0; k < reps; k++)
                        brdf_eval_cos_batch(m, NPTS, N, V, L, p->out[0], p->out[1]);
                sink = p->out[1][reps % NPTS];
                best = fmin(best, (now_ns() - t0) / ((double)reps * NPTS));
        }
        return best;
}

/* --- lobe-only kernels (bench_lobes.c) ----------------------------------- */

double bench_lobes(double n, int reps, FILE *out);

/* --- PNG plots ----------------------------------------------------------- */

struct canvas {
        int w, h;
        uint8_t *px; /* RGB */
        double x0, x1, y0, y1;
};

static void plot_pixel(struct canvas *c, int x, int y, const uint8_t rgb[3])
{
        if (x < 0 || y < 0 || x >= c->w || y >= c->h)
                return;
        memcpy(c->px + 3 * ((size_t)y * c->w + x), rgb, 3);
}

static void plot_line_px(struct canvas *c, int x0, int y0, int x1, int y1, const uint8_t rgb[3])
{
        int dx = abs(x1 - x0), dy = -abs(y1 - y0), sx = x0 < x1 ? 1 : -1, sy = y0 < y1 ? 1 : -1;
        int e = dx + dy;

        for (int guard = 0; guard < 100000; guard++) {
                plot_pixel(c, x0, y0, rgb);
                plot_pixel(c, x0, y0 + 1, rgb); /* 2 px thick */
                if (x0 == x1 && y0 == y1)
                        break;
                int e2 = 2 * e;

                if (e2 >= dy)
                        e += dy, x0 += sx;
                if (e2 <= dx)
                        e += dx, y0 += sy;
        }
}

enum { MARGIN = 40 };

static int to_px(const struct canvas *c, double x, double y, int *px, int *py)
{
        double fx = (x - c->x0) / (c->x1 - c->x0), fy = (y - c->y0) / (c->y1 - c->y0);

        if (!isfinite(fx) || !isfinite(fy))
                return -1;
        *px = MARGIN + (int)lround(fx * (c->w - 2 * MARGIN));
        *py = c->h - MARGIN - (int)lround(fy * (c->h - 2 * MARGIN));
        return 0;
}

static void plot_polyline(struct canvas *c, const double *x, const double *y, int n,
                          const uint8_t rgb[3])
{
        int px0 = 0, py0 = 0, px, py;
        bool have = false;

        for (int i = 0; i < n; i++) {
                if (to_px(c, x[i], y[i], &px, &py) < 0) {
                        have = false;
                        continue;
                }
                if (have)
                        plot_line_px(c, px0, py0, px, py, rgb);
                px0 = px, py0 = py, have = true;
        }
}

static struct canvas *canvas_new(double x0, double x1, double y0, double y1)
{
        static const uint8_t black[3] = { 0, 0, 0 }, grey[3] = { 200, 200, 200 };
        struct canvas *c = calloc(1, sizeof(*c));
        int ax, ay, bx, by;

        if (!c)
                return NULL;
        *c = (struct canvas){ .w = 800, .h = 500, .x0 = x0, .x1 = x1, .y0 = y0, .y1 = y1 };
        c->px = malloc((size_t)c->w * c->h * 3);
        if (!c->px) {
                free(c);
                return NULL;
        }
        memset(c->px, 255, (size_t)c->w * c->h * 3);
        /* grid: 10 divisions; axes: x at y = 0 (or bottom), y at left */
        for (int i = 0; i <= 10; i++) {
                to_px(c, x0 + (x1 - x0) * i / 10, y0, &ax, &ay);
                to_px(c, x0 + (x1 - x0) * i / 10, y1, &bx, &by);
                plot_line_px(c, ax, ay, bx, by, grey);
                to_px(c, x0, y0 + (y1 - y0) * i / 10, &ax, &ay);
                to_px(c, x1, y0 + (y1 - y0) * i / 10, &bx, &by);
                plot_line_px(c, ax, ay, bx, by, grey);
        }
        to_px(c, x0, y0 < 0 && y1 > 0 ? 0 : y0, &ax, &ay);
        to_px(c, x1, y0 < 0 && y1 > 0 ? 0 : y0, &bx, &by);
        plot_line_px(c, ax, ay, bx, by, black);
        to_px(c, x0, y0, &ax, &ay);
        to_px(c, x0, y1, &bx, &by);
        plot_line_px(c, ax, ay, bx, by, black);
        return c;
}

static int canvas_write(struct canvas *c, const char *dir, const char *name)
{
        char path[4096];
        png_image img;
        int ok;

        snprintf(path, sizeof(path), "%s/%s", dir, name);
        memset(&img, 0, sizeof(img));
        img.version = PNG_IMAGE_VERSION;
        img.width = (png_uint_32)c->w;
        img.height = (png_uint_32)c->h;
        img.format = PNG_FORMAT_RGB;
        ok = png_image_write_to_file(&img, path, 0, c->px, 0, NULL);
        png_image_free(&img);
        free(c->px);
        free(c);
        if (!ok) {
                fprintf(stderr, "brdf-table: writing %s failed\n", path);
                return -EIO;
        }
        fprintf(stderr, "wrote %s\n", path);
        return 0;
}

static const uint8_t palette[6][3] = {
        { 220, 30, 30 }, { 30, 90, 220 }, { 20, 160, 60 },
        { 200, 120, 0 }, { 140, 40, 180 }, { 0, 160, 170 },
};

enum { PTS = 800 };

static int write_plots(const char *dir, const struct opts *o)
{
        static double x[PTS], y[PTS];
        struct brdf_material m;
        struct canvas *c;
        int r;

        if (mkdir(dir, 0755) < 0 && errno != EEXIST) {
                fprintf(stderr, "brdf-table: mkdir %s: %s\n", dir, strerror(errno));
                return -errno;
        }
        /* 1: cos^128 t (red) and cs_16 (blue), t in [0, 0.6] */
        if (!(c = canvas_new(0, 0.6, 0, 1)))
                return -ENOMEM;
        mat(&m, BRDF_PHONG, BRDF_EVAL_CS16_PAPER, BRDF_NORM_NONE, 128);
        for (int i = 0; i < PTS; i++) {
                x[i] = 0.6 * i / (PTS - 1);
                y[i] = pow(cos(x[i]), 128);
        }
        plot_polyline(c, x, y, PTS, palette[0]);
        for (int i = 0; i < PTS; i++)
                y[i] = brdf_lobe(&m, cos(x[i]));
        plot_polyline(c, x, y, PTS, palette[1]);
        if ((r = canvas_write(c, dir, "cosn-vs-cs16-n128.png")) < 0)
                return r;
        /* 2: Delta(t, n) for n = 16, 64, 256, 1024 */
        if (!(c = canvas_new(0, 1.6, -0.005, 0.02)))
                return -ENOMEM;
        for (int k = 0; k < 4; k++) {
                double n = 16 << (2 * k);

                mat(&m, BRDF_PHONG, BRDF_EVAL_CS16_PAPER, BRDF_NORM_NONE, n);
                for (int i = 0; i < PTS; i++) {
                        x[i] = 1.6 * i / (PTS - 1);
                        y[i] = pow(cos(x[i]), n) - brdf_lobe(&m, cos(x[i]));
                }
                plot_polyline(c, x, y, PTS, palette[k]);
        }
        if ((r = canvas_write(c, dir, "delta-t-n.png")) < 0)
                return r;
        /* 3: res(n) of the paper's fit, n = n_min..n_max, per row (log y:
         * log10 res from -7 to -1) */
        if (!(c = canvas_new(o->n_min, o->n_max, -7, -1)))
                return -ENOMEM;
        for (int mo = 0; mo < 4; mo++) {
                int cnt = 0;

                for (int i = 0; i < PTS; i++) {
                        double n = o->n_min + (o->n_max - o->n_min) * i / (PTS - 1);
                        double ce = brdf_coef((enum brdf_model)mo, BRDF_EVAL_CS16_PAPER, BRDF_NORM_EXACT, n);
                        double cp = brdf_coef((enum brdf_model)mo, BRDF_EVAL_CS16_PAPER, BRDF_NORM_PAPER, n);

                        x[cnt] = n;
                        y[cnt++] = log10(fmax(fabs(cp / ce - 1), 1e-7));
                }
                plot_polyline(c, x, y, cnt, palette[mo]);
        }
        return canvas_write(c, dir, "res-n.png");
}

/* --- main ---------------------------------------------------------------- */

static void print_table1(double n)
{
        printf("Table 1 at n = %g: coef(n), exact cos^n (analytic) | paper's cs_16 fit | exact for cs_16\n", n);
        for (int mo = 0; mo < BRDF_MODEL_COUNT; mo++) {
                double a = brdf_coef((enum brdf_model)mo, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, n);
                double e = brdf_coef((enum brdf_model)mo, BRDF_EVAL_EXACT, BRDF_NORM_EXACT, n);
                double p = brdf_coef((enum brdf_model)mo, BRDF_EVAL_CS16_PAPER, BRDF_NORM_PAPER, n);
                double x = brdf_coef((enum brdf_model)mo, BRDF_EVAL_CS16_PAPER, BRDF_NORM_EXACT, n);

                printf("  %-18s %-30s %12.6f (exact %12.6f) | %-20s %12.6f | %12.6f\n",
                       brdf_model_name((enum brdf_model)mo), coef_formula(mo, BRDF_NORM_ANALYTIC), a, e,
                       coef_formula(mo, BRDF_NORM_PAPER), p, x);
        }
}

static void usage(void)
{
        fprintf(stderr, "usage: brdf-table [--json] [--n N] [--n-min A] [--n-max B] [--plots DIR] [--quick]\n");
}

static int parse(int argc, char **argv, struct opts *o)
{
        static const struct option lo[] = {
                { "json", no_argument, 0, 'j' },       { "n", required_argument, 0, 'n' },
                { "n-min", required_argument, 0, 'a' }, { "n-max", required_argument, 0, 'b' },
                { "plots", required_argument, 0, 'p' }, { "quick", no_argument, 0, 'q' },
                { "help", no_argument, 0, 'h' },       { 0, 0, 0, 0 },
        };
        int c;

        *o = (struct opts){ .n = 128, .n_min = 16, .n_max = 1024 };
        while ((c = getopt_long(argc, argv, "", lo, NULL)) != -1) {
                char *end = NULL;

                switch (c) {
                case 'j':
                        o->json = true;
                        break;
                case 'q':
                        o->quick = true;
                        break;
                case 'p':
                        o->plots = optarg;
                        break;
                case 'n':
                case 'a':
                case 'b': {
                        double v = strtod(optarg, &end);

                        if (!end || *end || !(v > 0) || v > BRDF_N_MAX) {
                                fprintf(stderr, "brdf-table: --%s: must be a number in (0, 1e6], got '%s'\n",
                                        c == 'n' ? "n" : c == 'a' ? "n-min" : "n-max", optarg);
                                return -EINVAL;
                        }
                        *(c == 'n' ? &o->n : c == 'a' ? &o->n_min : &o->n_max) = v;
                        break;
                }
                default:
                        usage();
                        return -EINVAL;
                }
        }
        if (o->n_min > o->n_max) {
                fprintf(stderr, "brdf-table: --n-min %g > --n-max %g\n", o->n_min, o->n_max);
                return -EINVAL;
        }
        return 0;
}

int main(int argc, char **argv)
{
        static struct points pts;
        struct opts o;
        json_object *arr;
        double delta[BRDF_EVALUATOR_COUNT], ts[BRDF_MODEL_COUNT][BRDF_EVALUATOR_COUNT],
                tb[BRDF_MODEL_COUNT][BRDF_EVALUATOR_COUNT];
        int reps;
        FILE *txt;

        if (parse(argc, argv, &o) < 0)
                return 2;
        /* With --json the JSON goes to stdout alone, the text to stderr. */
        txt = o.json ? stderr : stdout;
        reps = o.quick ? 20 : 100;
        if (!o.json)
                print_table1(o.n);
        for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++)
                delta[ev] = max_delta(ev, &o);
        make_points(&pts, o.n, 42);
        for (int mo = 0; mo < BRDF_MODEL_COUNT; mo++)
                for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++) {
                        struct brdf_material m;

                        mat(&m, mo, ev, BRDF_NORM_EXACT, o.n);
                        ts[mo][ev] = time_scalar(&m, &pts, reps / 4 + 1);
                        tb[mo][ev] = time_batch(&m, &pts, reps);
                }
        arr = json_object_new_array();
        fprintf(txt, "\n%-18s %-10s %-8s %12s %10s %10s %10s %8s %8s\n", "model", "evaluator", "norm",
                "coef(n)", "max_res", "max|Delta|", "max_alb", "ns/scal", "ns/batch");
        for (int mo = 0; mo < BRDF_MODEL_COUNT; mo++)
                for (int ev = 0; ev < BRDF_EVALUATOR_COUNT; ev++) {
                        double resz[BRDF_NORMALIZATION_COUNT];

                        max_res(mo, ev, &o, resz);
                        for (int z = 0; z < BRDF_NORMALIZATION_COUNT; z++) {
                                struct brdf_material m;
                                json_object *row = json_object_new_object();
                                double res = resz[z], alb;

                                mat(&m, mo, ev, z, o.n);
                                alb = max_albedo(&m);
                                fprintf(txt, "%-18s %-10s %-8s %12.6g %10.3g %10.3g %10.6f %8.2f %8.2f\n",
                                        brdf_model_name((enum brdf_model)mo),
                                        brdf_evaluator_name((enum brdf_evaluator)ev),
                                        brdf_normalization_name((enum brdf_normalization)z), m.coef, res,
                                        delta[ev], alb, ts[mo][ev], tb[mo][ev]);
                                json_object_object_add(row, "model", json_object_new_string(brdf_model_name((enum brdf_model)mo)));
                                json_object_object_add(row, "evaluator", json_object_new_string(brdf_evaluator_name((enum brdf_evaluator)ev)));
                                json_object_object_add(row, "normalization", json_object_new_string(brdf_normalization_name((enum brdf_normalization)z)));
                                json_object_object_add(row, "coef_formula", json_object_new_string(coef_formula(mo, z)));
                                json_object_object_add(row, "n", json_object_new_double(o.n));
                                json_object_object_add(row, "coef", json_object_new_double(m.coef));
                                json_object_object_add(row, "k_used", json_object_new_int(m.k));
                                json_object_object_add(row, "n_min", json_object_new_double(o.n_min));
                                json_object_object_add(row, "n_max", json_object_new_double(o.n_max));
                                json_object_object_add(row, "max_res", json_object_new_double(res));
                                json_object_object_add(row, "max_abs_delta", json_object_new_double(delta[ev]));
                                json_object_object_add(row, "max_albedo", json_object_new_double(alb));
                                json_object_object_add(row, "ns_per_eval_scalar", json_object_new_double(ts[mo][ev]));
                                json_object_object_add(row, "ns_per_eval_batched", json_object_new_double(tb[mo][ev]));
                                json_object_array_add(arr, row);
                        }
                }
        fprintf(txt, "\nlobe only (arrays of %d cosines, n = %g):\n", NPTS, o.n);
        bench_lobes(o.n, reps * 4, txt);
        if (o.json)
                printf("%s\n", json_object_to_json_string_ext(arr, JSON_C_TO_STRING_PRETTY));
        json_object_put(arr);
        if (o.plots && write_plots(o.plots, &o) < 0)
                return 1;
        return 0;
}
