#include "render_job.h"

#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "atomicfile.h"
#include "coverage.h"
#include "dicom.h"
#include "frames.h"
#include "mesh.h"
#include "meshcache.h"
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
        { "dicom", required_argument, NULL, OPT_DICOM },
        { "dicom-like", required_argument, NULL, OPT_DICOM_LIKE },
        { "patient-id", required_argument, NULL, OPT_PATIENT_ID },
        { "patient-name", required_argument, NULL, OPT_PATIENT_NAME },
        { "send", no_argument, NULL, OPT_SEND },
        PACS_LONG_OPTIONS,
        { "view", required_argument, NULL, OPT_VIEW },
        { "orbit", required_argument, NULL, OPT_ORBIT },
        { "sheet", required_argument, NULL, OPT_SHEET },
        { "sheet-columns", required_argument, NULL, OPT_SHEET_COLUMNS },
        { "progressive", no_argument, NULL, OPT_PROGRESSIVE },
        { "png-every", required_argument, NULL, OPT_PNG_EVERY },
        { "every-spp", required_argument, NULL, OPT_EVERY_SPP },
        { "every-ms", required_argument, NULL, OPT_EVERY_MS },
        { "first-pass-scale", required_argument, NULL, OPT_FIRST_PASS_SCALE },
        { NULL, 0, NULL, 0 },
};

static long preview_path_check(const char *p);

void render_args_init(struct render_args *a)
{
        memset(a, 0, sizeof(*a));
        pacs_args_init(&a->pacs);
}

int render_dicom_check(const struct opts *o, const char *cmd, const struct render_args *a)
{
        struct core_error err = { 0 };
        const char *needs = a->dicom_like ? "--dicom-like" : a->patient_id ? "--patient-id"
                            : a->patient_name ? "--patient-name" : a->send ? "--send" : NULL;

        if (!a->dicom) {
                if (needs) {
                        say_error(o, cmd, "%s: only with --dicom FILE.dcm", needs);
                        return EXIT_USAGE;
                }
                if (a->pacs.address) {
                        say_error(o, cmd, "--pacs: only with --dicom FILE.dcm --send");
                        return EXIT_USAGE;
                }
                return EXIT_OK;
        }
        /* An image without a patient cannot be filed in a PACS. */
        if (!a->dicom_like && !a->patient_id) {
                say_error(o, cmd, "--dicom: the image needs a patient: give --dicom-like REF.dcm (a file of the study) or --patient-id ID");
                return EXIT_USAGE;
        }
        if (a->dicom_like && (a->patient_id || a->patient_name)) {
                say_error(o, cmd, "--dicom-like gives the patient: --patient-id and --patient-name are for an image without a reference");
                return EXIT_USAGE;
        }
        if (a->patient_id && (!a->patient_id[0] || dicom_check_lo("--patient-id", a->patient_id, DICOM_LO_MAX, &err) < 0)) {
                say_error(o, cmd, "%s", a->patient_id[0] ? err.msg : "--patient-id: must not be empty");
                return EXIT_USAGE;
        }
        if (a->patient_name && dicom_check_lo("--patient-name", a->patient_name, DICOM_PN_MAX, &err) < 0) {
                say_error(o, cmd, "%s", err.msg);
                return EXIT_USAGE;
        }
        if (a->send) {
                if (pacs_check(o, cmd, &a->pacs) < 0)
                        return EXIT_USAGE;
        } else if (a->pacs.address) {
                say_error(o, cmd, "--pacs: only with --send");
                return EXIT_USAGE;
        }
        if (a->dicom_like && dicom_check_like(a->dicom_like, &err) < 0) {
                say_error(o, cmd, "%s", err.msg);
                return EXIT_BAD_SCENE;
        }
        return EXIT_OK;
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
        case OPT_DICOM:
                a->dicom = arg;
                return 1;
        case OPT_DICOM_LIKE:
                a->dicom_like = arg;
                return 1;
        case OPT_PATIENT_ID:
                a->patient_id = arg;
                return 1;
        case OPT_PATIENT_NAME:
                a->patient_name = arg;
                return 1;
        case OPT_SEND:
                a->send = true;
                return 1;
        case OPT_VIEW:
                if (!arg[0]) {
                        say_error(o, cmd, "--view: must name a view of the scene, got \"\"");
                        return -1;
                }
                a->view = arg;
                return 1;
        case OPT_ORBIT:
                return parse_u32(o, cmd, "--orbit", arg, 1, ORBIT_MAX, &a->orbit) < 0 ? -1 : 1;
        case OPT_SHEET:
                a->sheet = arg;
                return 1;
        case OPT_SHEET_COLUMNS:
                return parse_u32(o, cmd, "--sheet-columns", arg, 1, SHEET_COLUMNS_MAX, &a->sheet_columns) < 0 ? -1
                                                                                                       : 1;
        case OPT_PROGRESSIVE:
                a->progressive = true;
                return 1;
        case OPT_PNG_EVERY:
                if (preview_path_check(arg) == -1) {
                        say_error(o, cmd, "--png-every: \"%s\": at most one %%d or %%0Nd (N 1..9), no other %%", arg);
                        return -1;
                }
                a->png_every = arg;
                a->progressive = true;
                return 1;
        case OPT_EVERY_SPP:
                a->progressive = true;
                return parse_u32(o, cmd, "--every-spp", arg, 1, 1u << 20, &a->every_spp) < 0 ? -1 : 1;
        case OPT_EVERY_MS:
                a->progressive = true;
                return parse_u32(o, cmd, "--every-ms", arg, 0, 3600000, &a->every_ms) < 0 ? -1 : 1;
        case OPT_FIRST_PASS_SCALE:
                a->progressive = true;
                return parse_u32(o, cmd, "--first-pass-scale", arg, 1, 16, &a->first_pass_scale) < 0 ? -1 : 1;
        default:
                return pacs_option(o, cmd, &a->pacs, c, arg);
        }
}

/* --png-every PATH: at most one %d or %0Nd, no other '%'. Returns the
 * offset of the '%' (or -2 when there is none), -1 if PATH is not valid. */
static long preview_path_check(const char *p)
{
        long at = -2;

        for (const char *q = p; *q; q++) {
                if (*q != '%')
                        continue;
                if (at != -2)
                        return -1;
                at = q - p;
                if (q[1] == '0' && q[2] >= '1' && q[2] <= '9' && q[3] == 'd')
                        q += 3;
                else if (q[1] == 'd')
                        q += 1;
                else
                        return -1;
        }
        return at;
}

/* The file of preview `seq`: PATH itself, or its %d / %0Nd replaced. */
static int preview_path(const char *p, uint32_t seq, char *buf, size_t size)
{
        long at = preview_path_check(p);
        int width = 0, n;
        const char *rest;

        if (at == -1)
                return -EINVAL;
        if (at == -2)
                n = snprintf(buf, size, "%s", p);
        else {
                rest = p + at + 2;
                if (p[at + 1] == '0') {
                        width = p[at + 2] - '0';
                        rest = p + at + 4;
                }
                n = snprintf(buf, size, "%.*s%0*u%s", (int)at, p, width, seq, rest);
        }
        return n < 0 || (size_t)n >= size ? -ENAMETOOLONG : 0;
}

struct preview_sink {
        struct progress *progress;
        const char *pattern;
        uint32_t frames, last_spp, last_w, last_h;
        bool last_final;
        char path[4096];
        struct core_error err;
        int ret;
};

/* Writes each preview atomically (a viewer polling the file never sees a
 * partial PNG); a failure cancels the render. */
static int preview_write(const struct brdfc_preview *f, void *userdata)
{
        struct preview_sink *sk = userdata;
        int r = 0;

        sk->frames++;
        sk->last_spp = f->spp;
        sk->last_w = f->width;
        sk->last_h = f->height;
        sk->last_final = f->final;
        if (!sk->pattern)
                return 0;
        r = preview_path(sk->pattern, f->sequence, sk->path, sizeof(sk->path));
        if (r < 0) {
                sk->ret = core_error_set(&sk->err, r, "--png-every: the name of preview %u is too long", f->sequence);
                return 1;
        }
        r = write_file_atomic(sk->path, f->png, f->png_size, &sk->err);
        if (r < 0) {
                sk->ret = r;
                return 1;
        }
        return 0;
}

static int sink_progress(double fraction, uint32_t done, uint32_t total, uint32_t queue_pos, void *userdata)
{
        struct preview_sink *sk = userdata;

        return progress_cb(fraction, done, total, queue_pos, sk->progress);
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

/* How the scene's mesh files were imported (docs/brdfctl.md "Mesh
 * cache"): files by mesh-cache outcome. */
static struct json_object *mesh_cache_json(const struct scene_file *sf)
{
        struct json_object *j = json_object_new_object();

        for (int k = MESH_CACHE_OFF; k <= MESH_CACHE_CORRUPT; k++)
                json_object_object_add(j, mesh_cache_outcome_name((enum mesh_cache_outcome)k),
                                       json_object_new_uint64(sf->mesh_cache[k]));
        return j;
}

static struct json_object *vec3_json(const double v[3])
{
        struct json_object *a = json_object_new_array();

        for (int k = 0; k < 3; k++)
                json_object_array_add(a, json_object_new_double(v[k]));
        return a;
}

/* The surfaces brdfctl extracted from the scene's volumes: which mesh,
 * material and label each is, its triangles and bounds in patient space. */
static struct json_object *volumes_json(const struct scene_file *sf)
{
        struct json_object *arr = json_object_new_array();

        for (uint32_t i = 0; i < sf->volumes_n; i++) {
                const struct scene_volume_surface *v = &sf->volumes[i];
                const struct brdfc_mesh *m = &sf->scene.meshes[v->mesh];
                struct json_object *j = json_object_new_object();
                double lo[3], hi[3];

                mesh_bounds(m, lo, hi);
                json_object_object_add(j, "volume", json_object_new_uint64(v->volume));
                json_object_object_add(j, "surface", json_object_new_string(sf->mesh_paths[v->mesh]));
                json_object_object_add(j, "label", json_object_new_int64(v->label));
                json_object_object_add(j, "name", json_object_new_string(v->name));
                json_object_object_add(j, "mesh", json_object_new_uint64(v->mesh));
                json_object_object_add(j, "material", json_object_new_uint64(m->material));
                json_object_object_add(j, "triangles", json_object_new_uint64(m->n_triangles));
                json_object_object_add(j, "extracted_triangles", json_object_new_uint64(v->extracted_triangles));
                json_object_object_add(j, "bounds_min", vec3_json(lo));
                json_object_object_add(j, "bounds_max", vec3_json(hi));
                json_object_object_add(j, "seconds", json_object_new_double(v->seconds));
                json_object_array_add(arr, j);
        }
        return arr;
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

/* "phong-modified+blinn": the scene's lighting models, each once. */
static void models_of(const struct scene_file *sf, char *buf, size_t size)
{
        size_t used = 0;

        buf[0] = '\0';
        for (uint32_t i = 0; i < sf->view.n_materials; i++) {
                const char *m = sf->view.materials[i].model;
                bool seen = false;

                for (uint32_t k = 0; k < i && !seen; k++)
                        seen = strcmp(sf->view.materials[k].model, m) == 0;
                if (!seen && used < size)
                        used += (size_t)snprintf(buf + used, size - used, "%s%s", used ? "+" : "", m);
        }
}

/* SeriesDescription (64 characters) names the lighting model and the
 * settings a reader compares first; ImageComments has all of them. */
static void dicom_describe(const struct render_args *a, const struct scene_file *sf, const char *server,
                           char *desc, size_t desc_size, char *comments, size_t comments_size)
{
        const struct brdfc_view *v = &sf->view;
        const char *ev = v->evaluator[0] ? v->evaluator : "default";
        const char *norm = v->normalization[0] ? v->normalization : "default";
        char models[256];

        models_of(sf, models, sizeof(models));
        /* The daemon's default shading is not named in the description. */
        if (v->evaluator[0] || v->normalization[0])
                snprintf(desc, desc_size, "brdfd %s %s:%s %u spp", models, ev, norm, v->spp);
        else
                snprintf(desc, desc_size, "brdfd %s %u spp", models, v->spp);
        snprintf(comments, comments_size,
                 "Rendering (not an acquired image) by brdfd %s, brdfctl %s. Lighting model: %s (%u materials), "
                 "evaluator %s, normalization %s, integrator %s, %u samples per pixel, max depth %u, seed %llu, "
                 "%u lights; 8-bit sRGB like the PNG preview: exposure %+g stops, tone mapping clamp. Scene %s.",
                 server, BRDFC_VERSION, models, v->n_materials, ev, norm, v->integrator[0] ? v->integrator : "default",
                 v->spp, v->max_depth, (unsigned long long)v->seed, v->n_lights, a->exposure, a->scene);
}

static struct json_object *dicom_json(const struct dicom_output *d, const struct render_args *a, bool sent)
{
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "path", json_object_new_string(d->path));
        json_object_object_add(j, "sop_class_uid", json_object_new_string(d->ids.sop_class_uid));
        json_object_object_add(j, "patient_id", json_object_new_string(d->ids.patient_id));
        json_object_object_add(j, "study_instance_uid", json_object_new_string(d->ids.study_uid));
        json_object_object_add(j, "series_instance_uid", json_object_new_string(d->ids.series_uid));
        json_object_object_add(j, "sop_instance_uid", json_object_new_string(d->ids.sop_uid));
        json_object_object_add(j, "series_description", json_object_new_string(d->sc.series_description));
        json_object_object_add(j, "sent", json_object_new_boolean(sent));
        if (sent) {
                json_object_object_add(j, "pacs", json_object_new_string(a->pacs.address));
                json_object_object_add(j, "called_aet", json_object_new_string(a->pacs.called_aet));
        }
        return j;
}

static int fail_from_conn(struct job_result *r, struct brdfc_conn *c)
{
        const struct brdfc_error *e = brdfc_last_error(c);

        job_fail(r, exit_of_error(e->code), e->code, "%s", e->msg);
        return r->exit;
}

/* One frame, the outputs named exactly as given: a scene without views,
 * --view NAME, or a scene with one view. sf->view is the frame's. */
static void render_one(const struct opts *o, struct brdfc_conn *c, const struct render_args *a,
                       struct scene_file *sf, struct progress *progress, struct job_result *ret)
{
        struct core_error err = { 0 };
        struct brdfc_upload_info up;
        struct brdfc_result res = { 0 };
        struct dicom_output dcm = { 0 };
        char *exr = NULL, *png = NULL, **warnings = NULL;
        char desc[512], comments[4096], software[2 * BRDFC_NAME_MAX + 32];
        struct preview_sink sink = { .progress = progress };
        int r;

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
        r = outputs_check(exr, png, a->dicom, &err);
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
        if (a->progressive) {
                struct brdfc_progressive pg = {
                        .every_spp = a->every_spp,
                        .every_ms = a->every_ms,
                        .first_pass_scale = a->first_pass_scale,
                };

                sink.pattern = a->png_every;
                r = brdfc_render_progressive(c, up.scene_id, &sf->view, &pg, preview_write, progress ? sink_progress : NULL,
                                             &sink, &res);
        } else {
                r = brdfc_render(c, up.scene_id, &sf->view, progress ? progress_cb : NULL, progress, &res);
        }
        if (progress)
                progress_end(progress);
        if (r < 0 && sink.ret < 0) {
                job_fail(ret, EXIT_OUTPUT, sink.ret, "%s", sink.err.msg);
                goto out;
        }
        if (r < 0) {
                fail_from_conn(ret, c);
                goto out;
        }
        if (a->dicom) {
                dicom_describe(a, sf, brdfc_capabilities(c)->server_version, desc, sizeof(desc), comments,
                               sizeof(comments));
                snprintf(software, sizeof(software), "brdfd %s, brdfctl %s", brdfc_capabilities(c)->server_version,
                         BRDFC_VERSION);
                dcm.path = a->dicom;
                dcm.sc.like = a->dicom_like;
                dcm.sc.patient_id = a->patient_id;
                dcm.sc.patient_name = a->patient_name;
                dcm.sc.series_description = desc;
                dcm.sc.comments = comments;
                dcm.sc.software = software;
                /* brdfctl draws no text into the pixels. */
                dcm.sc.burned_in_annotation = false;
        }
        r = write_outputs(&res, exr, png, a->dicom ? &dcm : NULL, a->exposure, &err);
        if (r < 0) {
                job_fail(ret, EXIT_OUTPUT, r, "%s", err.msg);
                goto out;
        }
        if (a->dicom && a->send) {
                struct dicom_send_result sent;

                /* The image is written: a send that fails leaves it there
                 * for brdfctl send, and says so. */
                ret->exit = pacs_send(o, "render", &a->pacs, a->dicom, &sent, ret->msg, sizeof(ret->msg));
                if (ret->exit != EXIT_OK) {
                        ret->code = -EIO;
                        goto out;
                }
        }
        ret->json = result_json(a, &up, &res, exr, png);
        if (ret->json)
                json_object_object_add(ret->json, "mesh_cache", mesh_cache_json(sf));
        if (ret->json && a->progressive) {
                struct json_object *pj = json_object_new_object();

                json_object_object_add(pj, "frames", json_object_new_uint64(sink.frames));
                json_object_object_add(pj, "last_spp", json_object_new_uint64(sink.last_spp));
                json_object_object_add(pj, "last_final", json_object_new_boolean(sink.last_final));
                json_object_object_add(pj, "png_every", a->png_every ? json_object_new_string(a->png_every) : NULL);
                json_object_object_add(ret->json, "progressive", pj);
        }
        if (ret->json && a->dicom)
                json_object_object_add(ret->json, "dicom", dicom_json(&dcm, a, a->send));
        if (ret->json && sf->volumes_n)
                json_object_object_add(ret->json, "volumes", volumes_json(sf));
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

/* The scene name for a tile without a view: the file's stem. */
static void scene_stem(const char *path, char *buf, size_t size)
{
        const char *base = strrchr(path, '/');
        const char *dot;

        base = base ? base + 1 : path;
        dot = strrchr(base, '.');
        snprintf(buf, size, "%.*s", (int)(dot && dot > base ? (size_t)(dot - base) : strlen(base)), base);
}

struct frames_run {
        const struct render_args *a;
        struct scene_file *sf;
        const struct frame_plan *plan;
        char **paths;          /* per frame: exr, png (or NULL); then the sheet */
        struct outset *set;
        struct sheet *sheet;
        struct json_object *frames_json;
        uint8_t *rgb;          /* --dicom: every frame's pixels, for one multi-frame image */
        size_t frame_bytes;
        char models[256];      /* the frames' lighting models, each once */
        char frame_text[2048]; /* "label: model, ..." */
        char desc[512];        /* the DICOM SeriesDescription */
};

static struct json_object *frame_json(const struct frames_run *fr, size_t i, const struct brdfc_result *res,
                                      const char *model)
{
        const struct frame *f = &fr->plan->frames[i];
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "view", f->view >= 0 ? json_object_new_string(fr->sf->views[f->view].name) : NULL);
        json_object_object_add(j, "orbit_index", json_object_new_uint64(f->orbit_index));
        json_object_object_add(j, "orbit_deg", json_object_new_double(f->orbit_deg));
        json_object_object_add(j, "model", json_object_new_string(model));
        json_object_object_add(j, "exr", json_object_new_string(fr->paths[2 * i]));
        json_object_object_add(j, "png", fr->paths[2 * i + 1] ? json_object_new_string(fr->paths[2 * i + 1]) : NULL);
        json_object_object_add(j, "width", json_object_new_uint64(res->width));
        json_object_object_add(j, "height", json_object_new_uint64(res->height));
        json_object_object_add(j, "exr_bytes", json_object_new_uint64(res->exr_size));
        json_object_object_add(j, "report", report_json(&res->report));
        return j;
}

/* Renders frame i on the uploaded scene and puts its files into the set. */
static int render_frame(struct brdfc_conn *c, struct frames_run *fr, size_t i, const char *scene_id,
                        struct progress *progress, struct job_result *ret)
{
        const struct frame *f = &fr->plan->frames[i];
        struct brdfc_result res = { 0 };
        struct brdfc_material *mats = NULL;
        struct brdfc_light light;
        struct brdfc_view v;
        struct core_error err = { 0 };
        char model[256], name[SCENE_VIEW_NAME_MAX + 32];
        void *png = NULL;
        size_t png_len = 0;
        int r;

        if (frame_view(fr->sf, f, &v, &mats, &light) < 0) {
                job_fail(ret, EXIT_FAILED, -ENOMEM, "out of memory");
                return -1;
        }
        frame_model_text(fr->sf, &v, model, sizeof(model));
        if (interrupted()) {
                job_fail(ret, EXIT_INTERRUPTED, -ECANCELED, "interrupted by %s before frame %zu of %zu",
                         interrupt_name(), i + 1, fr->plan->n);
                goto fail;
        }
        r = brdfc_render(c, scene_id, &v, progress ? progress_cb : NULL, progress, &res);
        if (progress)
                progress_end(progress);
        if (r < 0) {
                fail_from_conn(ret, c);
                snprintf(ret->msg + strlen(ret->msg), sizeof(ret->msg) - strlen(ret->msg), " (frame %s)",
                         fr->paths[2 * i]);
                goto fail;
        }
        r = outset_write(fr->set, 2 * i, res.exr, res.exr_size, &err);
        if (r == 0 && (fr->paths[2 * i + 1] || fr->sheet))
                r = preview_png(&res, fr->a->exposure, &png, &png_len, &err);
        if (r == 0 && fr->paths[2 * i + 1])
                r = outset_write(fr->set, 2 * i + 1, png, png_len, &err);
        if (fr->rgb) {
                size_t n = strlen(fr->frame_text), m = strlen(fr->models);

                snprintf(fr->frame_text + n, sizeof(fr->frame_text) - n, "%s%s: %s", n ? ", " : "",
                         f->label[0] ? f->label : "scene", model);
                if (!strstr(fr->models, model))
                        snprintf(fr->models + m, sizeof(fr->models) - m, "%s%s", m ? "+" : "", model);
        }
        if (r == 0 && fr->rgb)
                r = preview_rgb(&res, fr->a->exposure, fr->rgb + i * fr->frame_bytes, v.camera.width, v.camera.height,
                                &err);
        if (r < 0) {
                job_fail(ret, EXIT_OUTPUT, r, "%s", err.msg);
                goto fail;
        }
        if (fr->sheet) {
                if (f->view >= 0)
                        snprintf(name, sizeof(name), "%s", fr->sf->views[f->view].name);
                else
                        scene_stem(fr->a->scene, name, sizeof(name));
                if (fr->plan->frames[fr->plan->n - 1].orbit_index > 0 || f->orbit_index > 0)
                        snprintf(name + strlen(name), sizeof(name) - strlen(name), " %g\u00b0", f->orbit_deg);
                r = sheet_add(fr->sheet, i, png, png_len, name, model, ret->msg, sizeof(ret->msg));
                if (r < 0) {
                        ret->exit = EXIT_OUTPUT;
                        ret->code = r;
                        goto fail;
                }
        }
        json_object_array_add(fr->frames_json, frame_json(fr, i, &res, model));
        free(png);
        free(mats);
        brdfc_result_free(&res);
        return 0;
fail:
        free(png);
        free(mats);
        brdfc_result_free(&res);
        return -1;
}

/* Every frame in one Multi-frame True Color SC image, into the set's last
 * slot. The frames carry no text: BurnedInAnnotation NO (the contact
 * sheet's labels are in the sheet's PNG only). */
static int frames_dicom(struct brdfc_conn *c, struct frames_run *fr, struct dicom_output *dcm,
                        struct job_result *ret)
{
        const struct frame_plan *plan = fr->plan;
        struct core_error err = { 0 };
        char unused[512], comments[4096], software[2 * BRDFC_NAME_MAX + 32];
        const struct brdfc_view *v = &fr->sf->view;
        void *buf = NULL;
        size_t len = 0;
        int r;

        /* The scene's description, then each frame's own model (a view
         * may set one). */
        dicom_describe(fr->a, fr->sf, brdfc_capabilities(c)->server_version, unused, sizeof(unused), comments,
                       sizeof(comments));
        snprintf(comments + strlen(comments), sizeof(comments) - strlen(comments), " %zu frames: %s.", plan->n,
                 fr->frame_text);
        if (v->evaluator[0] || v->normalization[0])
                snprintf(fr->desc, sizeof(fr->desc), "brdfd %zu views %s; %s:%s %u spp", plan->n, fr->models,
                         v->evaluator[0] ? v->evaluator : "default",
                         v->normalization[0] ? v->normalization : "default", v->spp);
        else
                snprintf(fr->desc, sizeof(fr->desc), "brdfd %zu views %s; %u spp", plan->n, fr->models, v->spp);
        snprintf(software, sizeof(software), "brdfd %s, brdfctl %s", brdfc_capabilities(c)->server_version,
                 BRDFC_VERSION);
        dcm->path = fr->a->dicom;
        dcm->sc = (struct dicom_sc){
                .width = plan->frames[0].camera.width, .height = plan->frames[0].camera.height,
                .n_frames = (uint32_t)plan->n, .rgb = fr->rgb, .like = fr->a->dicom_like,
                .patient_id = fr->a->patient_id, .patient_name = fr->a->patient_name,
                .series_description = fr->desc, .comments = comments, .software = software,
                .burned_in_annotation = false,
        };
        r = dicom_sc_encode(&dcm->sc, &buf, &len, &dcm->ids, &err);
        dcm->sc.comments = dcm->sc.software = NULL; /* this function's */
        dcm->sc.rgb = NULL;
        if (r == 0)
                r = outset_write(fr->set, 2 * plan->n + 1, buf, len, &err);
        free(buf);
        if (r < 0) {
                job_fail(ret, EXIT_OUTPUT, r, "%s: %s", fr->a->dicom, err.msg);
                return -1;
        }
        return 0;
}

/* Output names of every frame (brdfctl.md, "Several frames"). */
static int frame_paths(struct frames_run *fr, const char *exr, const char *png)
{
        size_t n = fr->plan->n;

        fr->paths = calloc(2 * n + 2, sizeof(char *));
        if (!fr->paths)
                return -ENOMEM;
        for (size_t i = 0; i < n; i++) {
                const char *label = fr->plan->frames[i].label;
                bool plain = n == 1 || !label[0];

                fr->paths[2 * i] = plain ? strdup(exr) : frame_path(exr, label);
                if (!fr->paths[2 * i])
                        return -ENOMEM;
                if (png && !(fr->paths[2 * i + 1] = plain ? strdup(png) : frame_path(png, label)))
                        return -ENOMEM;
        }
        if (fr->a->sheet && !(fr->paths[2 * n] = strdup(fr->a->sheet)))
                return -ENOMEM;
        if (fr->a->dicom && !(fr->paths[2 * n + 1] = strdup(fr->a->dicom)))
                return -ENOMEM;
        return 0;
}

static void frames_run_free(struct frames_run *fr)
{
        for (size_t i = 0; fr->paths && i < 2 * fr->plan->n + 2; i++)
                free(fr->paths[i]);
        free(fr->paths);
        free(fr->rgb);
        outset_free(fr->set);
        sheet_free(fr->sheet);
        json_object_put(fr->frames_json);
}

/* Coverage warnings for each view's first frame (an orbit's others see
 * the same objects from around them). */
static int frames_warn(struct scene_file *sf, const struct frame_plan *plan, const char *scene,
                       struct json_object *arr)
{
        struct brdfc_camera saved = sf->view.camera;
        int r = 0;

        for (size_t i = 0; i < plan->n && r == 0; i++) {
                char **w = NULL;

                if (plan->frames[i].orbit_index)
                        continue;
                sf->view.camera = plan->frames[i].camera;
                r = coverage_warnings(sf, &w);
                for (size_t k = 0; r == 0 && w && w[k]; k++) {
                        char msg[CORE_ERROR_MSG_MAX + 64];

                        snprintf(msg, sizeof(msg), "%s%s%s", plan->frames[i].label,
                                 plan->frames[i].label[0] ? ": " : "", w[k]);
                        fprintf(stderr, "brdfctl: warning: %s: %s\n", scene, msg);
                        json_object_array_add(arr, json_object_new_string(msg));
                }
                coverage_free(w);
        }
        sf->view.camera = saved;
        return r;
}

static void render_frames(struct brdfc_conn *c, const struct render_args *a, struct scene_file *sf,
                          const struct frame_plan *plan, struct progress *progress, struct job_result *ret)
{
        struct frames_run fr = { .a = a, .sf = sf, .plan = plan };
        struct dicom_output dcm = { 0 };
        struct core_error err = { 0 };
        struct brdfc_upload_info up;
        struct json_object *warnings = json_object_new_array();
        char *exr = NULL, *png = NULL;
        int r;

        fr.frames_json = json_object_new_array();
        r = resolve_outputs(a, sf, &exr, &png);
        if (r == -EDESTADDRREQ) {
                job_fail(ret, EXIT_USAGE, r, "%s: a pipe, and the scene names no output.exr: give --out FILE.exr",
                         a->scene);
                goto out;
        }
        if (r < 0 || frame_paths(&fr, exr, png) < 0) {
                job_fail(ret, EXIT_FAILED, -ENOMEM, "out of memory");
                goto out;
        }
        if (a->sheet && sheet_check(plan, a->sheet_columns, ret->msg, sizeof(ret->msg)) < 0) {
                ret->exit = EXIT_USAGE;
                ret->code = -E2BIG;
                goto out;
        }
        r = scene_file_check_caps(sf, brdfc_capabilities(c), &err);
        if (r < 0) {
                job_fail(ret, EXIT_BAD_SCENE, r, "%s", err.msg);
                goto out;
        }
        if (frames_warn(sf, plan, a->scene, warnings) < 0) {
                job_fail(ret, EXIT_FAILED, -ENOMEM, "out of memory");
                goto out;
        }
        /* Every target is checked (and its directory held) before the
         * upload: no render is spent on a set that cannot be written. */
        r = outset_open((const char *const *)fr.paths, 2 * plan->n + 2, &fr.set, &err);
        if (r < 0) {
                job_fail(ret, EXIT_OUTPUT, r, "%s", err.msg);
                goto out;
        }
        if (a->dicom) {
                fr.frame_bytes = (size_t)plan->frames[0].camera.width * plan->frames[0].camera.height * 3;
                if (!(fr.rgb = malloc(fr.frame_bytes * plan->n))) {
                        job_fail(ret, EXIT_FAILED, -ENOMEM, "--dicom: out of memory for %zu frames", plan->n);
                        goto out;
                }
        }
        if (a->sheet) {
                char msg[sizeof(ret->msg) - 64];

                r = sheet_new(plan, a->sheet_columns, &fr.sheet, msg, sizeof(msg));
                if (r < 0) {
                        job_fail(ret, EXIT_FAILED, r, "%s", msg);
                        goto out;
                }
        }
        if (interrupted()) {
                job_fail(ret, EXIT_INTERRUPTED, -ECANCELED, "interrupted by %s before the upload", interrupt_name());
                goto out;
        }
        /* One upload; every frame is a render request on its scene id. */
        if (brdfc_upload(c, &sf->scene, &up) < 0) {
                fail_from_conn(ret, c);
                goto out;
        }
        for (size_t i = 0; i < plan->n; i++)
                if (render_frame(c, &fr, i, up.scene_id, progress, ret) < 0)
                        goto out;
        if (fr.sheet) {
                void *data;
                size_t len;

                if (sheet_png(fr.sheet, &data, &len, ret->msg, sizeof(ret->msg)) < 0) {
                        ret->exit = EXIT_OUTPUT;
                        ret->code = -EIO;
                        goto out;
                }
                r = outset_write(fr.set, 2 * plan->n, data, len, &err);
                free(data);
                if (r < 0) {
                        job_fail(ret, EXIT_OUTPUT, r, "%s", err.msg);
                        goto out;
                }
        }
        if (a->dicom && frames_dicom(c, &fr, &dcm, ret) < 0)
                goto out;
        r = outset_commit(fr.set, &err);
        if (r < 0) {
                job_fail(ret, EXIT_OUTPUT, r, "%s", err.msg);
                goto out;
        }
        if (a->dicom && a->send) {
                struct dicom_send_result sent;

                ret->exit = pacs_send(NULL, "render", &a->pacs, a->dicom, &sent, ret->msg, sizeof(ret->msg));
                if (ret->exit != EXIT_OK) {
                        ret->code = -EIO;
                        goto out;
                }
        }
        ret->json = json_object_new_object();
        json_object_object_add(ret->json, "ok", json_object_new_boolean(1));
        json_object_object_add(ret->json, "scene", json_object_new_string(a->scene));
        json_object_object_add(ret->json, "scene_id", json_object_new_string(up.scene_id));
        json_object_object_add(ret->json, "upload", upload_json(&up));
        json_object_object_add(ret->json, "mesh_cache", mesh_cache_json(sf));
        json_object_object_add(ret->json, "frames", fr.frames_json);
        fr.frames_json = NULL;
        json_object_object_add(ret->json, "sheet", a->sheet ? json_object_new_string(a->sheet) : NULL);
        json_object_object_add(ret->json, "warnings", warnings);
        warnings = NULL;
        if (a->dicom)
                json_object_object_add(ret->json, "dicom", dicom_json(&dcm, a, a->send));
out:
        json_object_put(warnings);
        frames_run_free(&fr);
        free(exr);
        free(png);
}

void run_render_loaded(const struct opts *o, struct brdfc_conn *c, const struct render_args *a,
                       struct scene_file *sf, struct progress *progress, struct job_result *ret)
{
        struct brdfc_material *mats = NULL;
        struct brdfc_view saved;
        struct brdfc_light light;
        struct frame_plan plan;
        int r;

        (void)o;
        memset(ret, 0, sizeof(*ret));
        if (render_apply_overrides(a, sf, ret) < 0)
                return;
        /* Names and sizes against the daemon's, with the scene's own JSON
         * paths (views[i].model, not the materials a view's model fills). */
        {
                struct core_error err = { 0 };

                r = scene_file_check_caps(sf, brdfc_capabilities(c), &err);
                if (r < 0) {
                        job_fail(ret, EXIT_BAD_SCENE, r, "%s", err.msg);
                        return;
                }
        }
        r = frame_plan_build(sf, a, &plan, ret->msg, sizeof(ret->msg));
        if (r < 0) {
                ret->exit = r == -ENOMEM ? EXIT_FAILED : EXIT_USAGE;
                ret->code = r;
                return;
        }
        if (a->progressive && (plan.n > 1 || a->sheet)) {
                job_fail(ret, EXIT_USAGE, -EINVAL,
                         "--progressive: previews of one frame only (this is %zu frames%s: give --view NAME, no --orbit)",
                         plan.n, a->sheet ? " and a --sheet" : "");
                frame_plan_free(&plan);
                return;
        }
        if (plan.n > 1 || a->sheet) {
                /* Several frames: one Multi-frame True Color SC image of
                 * them all (docs/brdfctl.md), which needs one size. */
                for (size_t i = 1; a->dicom && i < plan.n; i++)
                        if (plan.frames[i].camera.width != plan.frames[0].camera.width ||
                            plan.frames[i].camera.height != plan.frames[0].camera.height) {
                                job_fail(ret, EXIT_USAGE, -EINVAL,
                                         "--dicom: frame %s is %ux%u, frame %s %ux%u: one multi-frame DICOM image needs one size (give --size or --view NAME)",
                                         plan.frames[i].label, plan.frames[i].camera.width, plan.frames[i].camera.height,
                                         plan.frames[0].label, plan.frames[0].camera.width, plan.frames[0].camera.height);
                                frame_plan_free(&plan);
                                return;
                        }
                render_frames(c, a, sf, &plan, progress, ret);
                frame_plan_free(&plan);
                return;
        }
        /* One frame: the scene's view becomes the frame's for as long as
         * it renders (scene_file_free frees the scene's own arrays). */
        saved = sf->view;
        if (frame_view(sf, &plan.frames[0], &sf->view, &mats, &light) < 0)
                job_fail(ret, EXIT_FAILED, -ENOMEM, "out of memory");
        else
                render_one(o, c, a, sf, progress, ret);
        sf->view = saved;
        free(mats);
        frame_plan_free(&plan);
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
