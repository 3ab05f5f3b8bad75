#include "render_job.h"

#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "coverage.h"
#include "scenefile.h"

const struct option render_long_options[] = {
        { "out", required_argument, NULL, 'o' },
        { "png", required_argument, NULL, OPT_PNG },
        { "preview", no_argument, NULL, 'p' },
        { "exposure", required_argument, NULL, OPT_EXPOSURE },
        { "spp", required_argument, NULL, OPT_SPP },
        { "size", required_argument, NULL, OPT_SIZE },
        { "evaluator", required_argument, NULL, OPT_EVALUATOR },
        { "normalization", required_argument, NULL, OPT_NORMALIZATION },
        { "seed", required_argument, NULL, OPT_SEED },
        { NULL, 0, NULL, 0 },
};

void render_args_init(struct render_args *a)
{
        memset(a, 0, sizeof(*a));
}

int arg_uint(const char *arg, uint64_t lo, uint64_t hi, uint64_t *ret)
{
        unsigned long long v;
        char *end;

        if (!arg[0] || strspn(arg, "0123456789") != strlen(arg))
                return -EINVAL;
        errno = 0;
        v = strtoull(arg, &end, 10);
        if (errno || *end || v < lo || v > hi)
                return -EINVAL;
        *ret = v;
        return 0;
}

int arg_double(const char *arg, double lo, double hi, double *ret)
{
        char *end;
        double v;

        errno = 0;
        v = strtod(arg, &end);
        /* !(v >= lo && v <= hi) is also true for NaN; ERANGE is overflow
         * (an underflow to 0 or a denormal is a fine small number). */
        if (end == arg || *end || !isfinite(v) || !(v >= lo && v <= hi) || (errno == ERANGE && fabs(v) > 1))
                return -EINVAL;
        *ret = v;
        return 0;
}

static int parse_u32(const struct opts *o, const char *cmd, const char *what, const char *arg,
                     uint32_t lo, uint32_t hi, uint32_t *ret)
{
        uint64_t v;

        if (arg_uint(arg, lo, hi, &v) < 0) {
                say_error(o, cmd, "%s: must be an integer in %u..%u, got \"%s\"", what, lo, hi, arg);
                return -1;
        }
        *ret = (uint32_t)v;
        return 0;
}

int render_option(const struct opts *o, const char *cmd, struct render_args *a, int c, const char *arg)
{
        switch (c) {
        case 'o':
                a->out = arg;
                return 1;
        case OPT_PNG:
                a->png = arg;
                return 1;
        case 'p':
                a->preview = true;
                return 1;
        case OPT_EXPOSURE:
                if (arg_double(arg, -32, 32, &a->exposure) < 0) {
                        say_error(o, cmd, "--exposure: must be a number of stops in -32..32, got \"%s\"", arg);
                        return -1;
                }
                return 1;
        case OPT_SPP:
                return parse_u32(o, cmd, "--spp", arg, 1, SCENE_MAX_SPP, &a->spp) < 0 ? -1 : 1;
        case OPT_SIZE: {
                char w[16];
                const char *x = strchr(arg, 'x');

                if (!x || x == arg || (size_t)(x - arg) >= sizeof(w)) {
                        say_error(o, cmd, "--size: must be WIDTHxHEIGHT, got \"%s\"", arg);
                        return -1;
                }
                memcpy(w, arg, (size_t)(x - arg));
                w[x - arg] = '\0';
                if (parse_u32(o, cmd, "--size width", w, 1, SCENE_MAX_SIZE, &a->width) < 0 ||
                    parse_u32(o, cmd, "--size height", x + 1, 1, SCENE_MAX_SIZE, &a->height) < 0)
                        return -1;
                return 1;
        }
        case OPT_EVALUATOR:
                a->evaluator = arg;
                return 1;
        case OPT_NORMALIZATION:
                a->normalization = arg;
                return 1;
        case OPT_SEED:
                /* The scene file's range (integrator.seed). */
                if (arg_uint(arg, 0, INT64_MAX, &a->seed) < 0) {
                        say_error(o, cmd, "--seed: must be an integer in 0..%lld, got \"%s\"",
                                  (long long)INT64_MAX, arg);
                        return -1;
                }
                a->seed_set = true;
                return 1;
        default:
                return 0;
        }
}

__attribute__((format(printf, 4, 5))) static void job_fail(struct job_result *r, int exit_code, int code,
                                                           const char *fmt, ...)
{
        va_list ap;

        r->exit = exit_code;
        r->code = code;
        va_start(ap, fmt);
        vsnprintf(r->msg, sizeof(r->msg), fmt, ap);
        va_end(ap);
}

static int set_name(char *dst, size_t size, const char *src, const char *what, struct job_result *r)
{
        if (strlen(src) >= size) {
                job_fail(r, EXIT_USAGE, -EINVAL, "%s: \"%s\" is too long", what, src);
                return -1;
        }
        memcpy(dst, src, strlen(src) + 1);
        return 0;
}

int render_apply_overrides(const struct render_args *a, struct scene_file *sf, struct job_result *r)
{
        struct brdfc_view *v = &sf->view;

        if (a->spp)
                v->spp = a->spp;
        if (a->width) {
                v->camera.width = a->width;
                v->camera.height = a->height;
        }
        if (a->seed_set)
                v->seed = a->seed;
        if (a->evaluator && set_name(v->evaluator, sizeof(v->evaluator), a->evaluator, "--evaluator", r) < 0)
                return -1;
        if (a->normalization &&
            set_name(v->normalization, sizeof(v->normalization), a->normalization, "--normalization", r) < 0)
                return -1;
        return 0;
}

/* <dir>/<stem>.<ext> of path */
static char *replace_ext(const char *path, const char *ext)
{
        const char *slash = strrchr(path, '/'), *dot = strrchr(path, '.');
        size_t stem = dot && (!slash || dot > slash) ? (size_t)(dot - path) : strlen(path);
        char *s = malloc(stem + strlen(ext) + 2);

        if (s)
                sprintf(s, "%.*s.%s", (int)stem, path, ext);
        return s;
}

/* The EXR path: --out, else the scene's output.exr, else <stem>.exr in
 * the current directory. The PNG: --png, else beside the EXR with
 * --preview, else the scene's output.png, else none. */
static int resolve_outputs(const struct render_args *a, const struct scene_file *sf, char **ret_exr,
                           char **ret_png)
{
        char *exr, *png = NULL;

        if (a->out)
                exr = strdup(a->out);
        else if (sf->out_exr)
                exr = strdup(sf->out_exr);
        else {
                const char *base = strrchr(a->scene, '/');
                struct stat st;

                /* A piped scene (<(jq ...) is /dev/fd/63) has no name to
                 * take: "63.exr" would surprise everyone. */
                if (stat(a->scene, &st) == 0 && S_ISFIFO(st.st_mode))
                        return -EDESTADDRREQ;
                exr = replace_ext(base ? base + 1 : a->scene, "exr");
        }
        if (!exr)
                return -ENOMEM;
        if (a->png)
                png = strdup(a->png);
        else if (a->preview)
                png = replace_ext(exr, "png");
        else if (sf->out_png && !a->out)
                png = strdup(sf->out_png);
        if ((a->png || a->preview) && !png) {
                free(exr);
                return -ENOMEM;
        }
        *ret_exr = exr;
        *ret_png = png;
        return 0;
}

static struct json_object *upload_json(const struct brdfc_upload_info *u)
{
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "scene_id", json_object_new_string(u->scene_id));
        json_object_object_add(j, "already_present", json_object_new_boolean(u->already_present));
        json_object_object_add(j, "skipped_transfer", json_object_new_boolean(u->skipped_transfer));
        json_object_object_add(j, "triangles", json_object_new_uint64(u->triangles));
        json_object_object_add(j, "bytes", json_object_new_uint64(u->bytes));
        json_object_object_add(j, "build_usec", json_object_new_uint64(u->build_usec));
        return j;
}

static struct json_object *result_json(const struct render_args *a, const struct brdfc_upload_info *up,
                                       const struct brdfc_result *res, const char *exr, const char *png)
{
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "ok", json_object_new_boolean(1));
        json_object_object_add(j, "scene", json_object_new_string(a->scene));
        json_object_object_add(j, "scene_id", json_object_new_string(up->scene_id));
        json_object_object_add(j, "exr", json_object_new_string(exr));
        json_object_object_add(j, "png", png ? json_object_new_string(png) : NULL);
        json_object_object_add(j, "width", json_object_new_uint64(res->width));
        json_object_object_add(j, "height", json_object_new_uint64(res->height));
        json_object_object_add(j, "exr_bytes", json_object_new_uint64(res->exr_size));
        json_object_object_add(j, "upload", upload_json(up));
        json_object_object_add(j, "report", report_json(&res->report));
        return j;
}

/* A half-float EXR holds at most 65504: say how many values were clamped
 * (the image is still written; output.format "float" keeps them). */
static void warn_clamped(const struct brdfc_result *res, const char *exr, struct job_result *ret)
{
        struct json_object *w;

        if (!res->report.half_clamped_values)
                return;
        snprintf(ret->warning, sizeof(ret->warning),
                 "%s: %llu channel values beyond the half-float maximum 65504 were written as 65504 (output.format \"float\" keeps them)",
                 exr, (unsigned long long)res->report.half_clamped_values);
        /* On stderr in both modes, like the coverage warnings. */
        fprintf(stderr, "brdfctl: warning: %s\n", ret->warning);
        if (!ret->json)
                return;
        /* One "warnings" array with the scene's coverage warnings. */
        if (!json_object_object_get_ex(ret->json, "warnings", &w)) {
                w = json_object_new_array();
                json_object_object_add(ret->json, "warnings", w);
        }
        json_object_array_add(w, json_object_new_string(ret->warning));
}

static int fail_from_conn(struct job_result *r, struct brdfc_conn *c)
{
        const struct brdfc_error *e = brdfc_last_error(c);

        job_fail(r, exit_of_error(e->code), e->code, "%s", e->msg);
        return r->exit;
}

void run_render_loaded(const struct opts *o, struct brdfc_conn *c, const struct render_args *a,
                       struct scene_file *sf, struct progress *progress, struct job_result *ret)
{
        struct core_error err = { 0 };
        struct brdfc_upload_info up;
        struct brdfc_result res = { 0 };
        char *exr = NULL, *png = NULL, **warnings = NULL;
        int r;

        (void)o;
        memset(ret, 0, sizeof(*ret));
        if (render_apply_overrides(a, sf, ret) < 0)
                goto out;
        r = resolve_outputs(a, sf, &exr, &png);
        if (r == -EDESTADDRREQ) {
                job_fail(ret, EXIT_USAGE, r, "%s: a pipe, and the scene names no output.exr: give --out FILE.exr",
                         a->scene);
                goto out;
        }
        if (r < 0) {
                job_fail(ret, EXIT_FAILED, -ENOMEM, "out of memory");
                goto out;
        }
        r = scene_file_check_caps(sf, brdfc_capabilities(c), &err);
        if (r < 0) {
                job_fail(ret, EXIT_BAD_SCENE, r, "%s", err.msg);
                goto out;
        }
        /* Objects that will not show (#13.4): warned before the upload,
         * on stderr and in the --json result. */
        if (coverage_warnings(sf, &warnings) < 0) {
                job_fail(ret, EXIT_FAILED, -ENOMEM, "out of memory");
                goto out;
        }
        for (size_t i = 0; warnings && warnings[i]; i++)
                fprintf(stderr, "brdfctl: warning: %s: %s\n", a->scene, warnings[i]);
        /* A target that can never be written fails now, not after the
         * render (write_outputs checks again). */
        r = outputs_check(exr, png, &err);
        if (r < 0) {
                job_fail(ret, EXIT_OUTPUT, r, "%s", err.msg);
                goto out;
        }
        if (interrupted()) {
                job_fail(ret, EXIT_INTERRUPTED, -ECANCELED, "interrupted by %s before the upload", interrupt_name());
                goto out;
        }
        if (brdfc_upload(c, &sf->scene, &up) < 0) {
                fail_from_conn(ret, c);
                goto out;
        }
        if (interrupted()) {
                job_fail(ret, EXIT_INTERRUPTED, -ECANCELED, "interrupted by %s before the render", interrupt_name());
                goto out;
        }
        r = brdfc_render(c, up.scene_id, &sf->view, progress ? progress_cb : NULL, progress, &res);
        if (progress)
                progress_end(progress);
        if (r < 0) {
                fail_from_conn(ret, c);
                goto out;
        }
        r = write_outputs(&res, exr, png, a->exposure, &err);
        if (r < 0) {
                job_fail(ret, EXIT_OUTPUT, r, "%s", err.msg);
                goto out;
        }
        ret->json = result_json(a, &up, &res, exr, png);
        if (ret->json) {
                struct json_object *arr = json_object_new_array();

                for (size_t i = 0; warnings && warnings[i]; i++)
                        json_object_array_add(arr, json_object_new_string(warnings[i]));
                json_object_object_add(ret->json, "warnings", arr);
        }
        warn_clamped(&res, exr, ret);
out:
        coverage_free(warnings);
        brdfc_result_free(&res);
        free(exr);
        free(png);
}

void run_render(const struct opts *o, struct brdfc_conn *c, const struct render_args *a,
                struct progress *progress, struct job_result *ret)
{
        struct core_error err = { 0 };
        struct scene_file *sf = NULL;
        int r;

        memset(ret, 0, sizeof(*ret));
        r = scene_file_load(a->scene, &sf, &err);
        if (r < 0 && interrupted()) {
                job_fail(ret, EXIT_INTERRUPTED, -ECANCELED, "interrupted by %s: %s", interrupt_name(), err.msg);
                return;
        }
        if (r < 0) {
                job_fail(ret, EXIT_BAD_SCENE, r, "%s", err.msg);
                return;
        }
        run_render_loaded(o, c, a, sf, progress, ret);
        scene_file_free(sf);
}
