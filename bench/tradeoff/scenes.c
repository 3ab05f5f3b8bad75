/* render: the demo scenes rendered in-process, per integrator x evaluator x
 * normalization, against the exact reference.
 *
 * Scenes are the client's JSON scene files (the *.json files of client/demo, the format
 * of docs/scene-format.md), loaded with the client's own loader so the
 * report renders what `brdfctl render` would send. The view is turned into
 * a render request the way the daemon does it (daemon/job.c: a light's
 * "intensity" is its colour, shadows on, the view's ambient), then the
 * evaluator and normalization of every material are overridden.
 *
 * Reference: evaluator exact (powf) with the analytic normalization, at
 * the same camera, samples and seed. Equal seeds give every configuration
 * the same random numbers per pixel and sample, so in the path integrator
 * the difference to the reference is the evaluator's (plus the noise its
 * different importance-sampling distribution brings); the same reference
 * at seed + 1 gives the Monte Carlo noise floor to read that against.
 *
 * Error metrics over the beauty RGB of every pixel (a = image, b = ref):
 *   rel_rmse  sqrt(sum (a - b)^2 / sum b^2)
 *   max_abs   max |a - b|
 *   psnr_db   20 log10(max b / rmse), rmse = sqrt(mean (a - b)^2)
 * Time: render_report.total_seconds (plan + trace, wall clock) and the
 * process CPU time meanwhile (all render threads), each the smallest over
 * the reps: on a shared machine the CPU time is the steadier of the two. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "brdf.h"
#include "brdfclient.h"
#include "png.h"
#include "render.h"
#include "scene.h"
#include "scenefile.h"
#include "tradeoff.h"

struct loaded {
        char name[128];
        struct scene_file *sf;
        struct scene *scene;
        struct scene_stats stats;
        struct light_desc lights[RENDER_MAX_LIGHTS];
        struct brdf_params materials[RENDER_MAX_MATERIALS];
        uint32_t light_count, material_count;
};

struct metrics {
        double rel_rmse, max_abs, psnr_db, rmse;
        uint64_t nonfinite_pixels;
};

static void scene_name(const char *path, char *buf, size_t len)
{
        const char *b = strrchr(path, '/');
        char *dot;

        snprintf(buf, len, "%s", b ? b + 1 : path);
        dot = strrchr(buf, '.');
        if (dot && strcmp(dot, ".json") == 0)
                *dot = 0;
}

/* One sphere set per material slot that has spheres (a set has one slot). */
static int build_spheres(const struct brdfc_scene *s, struct scene_spheres_desc *sets, float *xyzr,
                         uint32_t *ret_count)
{
        uint32_t nsets = 0, used = 0;

        for (uint32_t mat = 0; mat < RENDER_MAX_MATERIALS && used < s->n_spheres; mat++) {
                uint32_t first = used;

                for (uint32_t i = 0; i < s->n_spheres; i++) {
                        const struct brdfc_sphere *sp = &s->spheres[i];

                        if (sp->material != mat)
                                continue;
                        for (int k = 0; k < 3; k++)
                                xyzr[4 * used + k] = (float)sp->center[k];
                        xyzr[4 * used + 3] = (float)sp->radius;
                        used++;
                }
                if (used > first) {
                        sets[nsets].spheres = xyzr + 4 * first;
                        sets[nsets].count = used - first;
                        sets[nsets].material = mat;
                        nsets++;
                }
        }
        if (used < s->n_spheres)
                return -EINVAL; /* a sphere names a slot beyond RENDER_MAX_MATERIALS */
        *ret_count = nsets;
        return 0;
}

static int build_geometry(struct render_device *dev, struct loaded *ld, struct core_error *err)
{
        const struct brdfc_scene *s = &ld->sf->scene;
        struct scene_mesh_desc *meshes = calloc(s->n_meshes + 1, sizeof(*meshes));
        struct scene_spheres_desc *sets = calloc(s->n_spheres + 1, sizeof(*sets));
        float *xyzr = calloc(4 * (size_t)s->n_spheres + 1, sizeof(float));
        struct scene_desc desc = {.quality = SCENE_BUILD_MEDIUM};
        struct scene_limits limits;
        uint32_t nsets = 0;
        int r = -ENOMEM;

        if (meshes && sets && xyzr) {
                for (uint32_t i = 0; i < s->n_meshes; i++) {
                        meshes[i].positions = s->meshes[i].positions;
                        meshes[i].indices = s->meshes[i].indices;
                        meshes[i].normals = s->meshes[i].normals;
                        meshes[i].vertex_count = s->meshes[i].n_vertices;
                        meshes[i].triangle_count = s->meshes[i].n_triangles;
                        meshes[i].material = s->meshes[i].material;
                }
                r = build_spheres(s, sets, xyzr, &nsets);
                if (r < 0)
                        core_error_set(err, r, "spheres: material slot out of range");
        } else {
                core_error_set(err, r, "out of memory");
        }
        if (r == 0) {
                desc.meshes = meshes;
                desc.mesh_count = s->n_meshes;
                desc.sphere_sets = sets;
                desc.sphere_set_count = nsets;
                scene_limits_default(&limits);
                r = scene_create(dev, &desc, &limits, &ld->scene, &ld->stats, err);
        }
        free(meshes);
        free(sets);
        free(xyzr);
        return r;
}

static int light_type_of(enum brdfc_light_type t, enum light_type *ret)
{
        switch (t) {
        case BRDFC_LIGHT_POINT:
                *ret = LIGHT_POINT;
                return 0;
        case BRDFC_LIGHT_DIRECTIONAL:
                *ret = LIGHT_DIRECTIONAL;
                return 0;
        case BRDFC_LIGHT_SPOT:
                *ret = LIGHT_SPOT;
                return 0;
        case BRDFC_LIGHT_RECT:
                *ret = LIGHT_RECT;
                return 0;
        case BRDFC_LIGHT_ENVIRONMENT:
                *ret = LIGHT_ENVIRONMENT;
                return 0;
        }
        return -EINVAL;
}

/* Lights and materials as daemon/job.c builds them from a request. */
static int build_view(struct loaded *ld, struct core_error *err)
{
        const struct brdfc_view *v = &ld->sf->view;

        if (v->n_lights > RENDER_MAX_LIGHTS || v->n_materials > RENDER_MAX_MATERIALS)
                return core_error_set(err, -E2BIG, "%s: too many lights or materials", ld->name);
        for (uint32_t i = 0; i < v->n_lights; i++) {
                struct light_desc *d = &ld->lights[i];

                const struct brdfc_light *l = &v->lights[i];

                memset(d, 0, sizeof(*d));
                if (light_type_of(l->type, &d->type) < 0)
                        return core_error_set(err, -EINVAL, "%s: lights[%u].type: unknown value %d",
                                              ld->name, i, (int)l->type);
                for (int k = 0; k < 3; k++) {
                        d->position[k] = (float)l->position[k];
                        d->direction[k] = (float)l->direction[k];
                        d->color[k] = (float)l->intensity[k];
                        d->rect_u[k] = (float)l->rect_u[k];
                        d->rect_v[k] = (float)l->rect_v[k];
                }
                d->spot_inner_deg = (float)l->spot_inner_deg;
                d->spot_outer_deg = (float)l->spot_outer_deg;
                d->intensity = 1.0f;
                d->casts_shadows = !l->no_shadows;
        }
        for (uint32_t i = 0; i < v->n_materials; i++) {
                struct brdf_params *p = &ld->materials[i];
                enum brdf_model model;

                if (brdf_model_from_name(v->materials[i].model, &model) < 0)
                        return core_error_set(err, -EINVAL,
                                              "%s: materials[%u].model: unknown \"%s\"", ld->name,
                                              i, v->materials[i].model);
                memset(p, 0, sizeof(*p));
                p->model = model;
                p->n = v->materials[i].n;
                for (int k = 0; k < 3; k++) {
                        p->kd[k] = (float)v->materials[i].kd[k];
                        p->ks[k] = (float)v->materials[i].ks[k];
                }
        }
        ld->light_count = v->n_lights;
        ld->material_count = v->n_materials;
        return 0;
}

static int scene_load(struct render_device *dev, const char *path, struct loaded *ld,
                      struct core_error *err)
{
        int r;

        memset(ld, 0, sizeof(*ld));
        scene_name(path, ld->name, sizeof(ld->name));
        r = scene_file_load(path, &ld->sf, err);
        if (r == 0)
                r = build_view(ld, err);
        if (r == 0)
                r = build_geometry(dev, ld, err);
        if (r < 0 && ld->sf) {
                scene_file_free(ld->sf);
                ld->sf = NULL;
        }
        return r;
}

static void scene_unload(struct loaded *ld)
{
        if (ld->scene)
                scene_free(ld->scene);
        if (ld->sf)
                scene_file_free(ld->sf);
}

struct config {
        enum render_integrator integrator;
        int evaluator, normalization;
        uint64_t seed;
};

static void make_request(const struct loaded *ld, const struct render_opts *o,
                         const struct config *c, struct brdf_params *mats,
                         struct render_request *req)
{
        const struct brdfc_view *v = &ld->sf->view;
        uint32_t w = v->camera.width, h = v->camera.height;

        render_request_init(req);
        if (w > o->max_width) { /* keep the aspect ratio, at least 1 pixel high */
                h = (uint32_t)((uint64_t)h * o->max_width / w);
                h = h ? h : 1;
                w = o->max_width;
        }
        for (int k = 0; k < 3; k++) {
                req->camera.eye[k] = (float)v->camera.eye[k];
                req->camera.target[k] = (float)v->camera.look_at[k];
                req->camera.up[k] = (float)v->camera.up[k];
                req->ambient[k] = (float)v->ambient[k];
        }
        req->camera.fov_y_deg = (float)v->camera.fov_deg;
        req->camera.width = w;
        req->camera.height = h;
        for (uint32_t i = 0; i < ld->material_count; i++) {
                mats[i] = ld->materials[i];
                mats[i].evaluator = (enum brdf_evaluator)c->evaluator;
                mats[i].normalization = (enum brdf_normalization)c->normalization;
        }
        req->materials = mats;
        req->material_count = ld->material_count;
        req->lights = ld->lights;
        req->light_count = ld->light_count;
        req->integrator = c->integrator;
        req->spp = c->integrator == RENDER_INTEGRATOR_PATH ? o->spp_path : o->spp_direct;
        req->max_depth = o->max_depth;
        req->russian_roulette = false; /* equal path lengths for every configuration */
        req->seed = c->seed;
        req->threads = o->threads;
}

struct timing {
        double wall_s; /* render_report.total_seconds: plan + trace */
        double cpu_s;  /* CPU time of all threads of this process meanwhile */
};

/* Renders c reps times; *ret_image is the last image, *ret_t the fastest
 * wall and the smallest CPU time (each over the reps). */
static int render_timed(const struct loaded *ld, const struct render_opts *o,
                        const struct config *c, uint32_t reps, struct image **ret_image,
                        struct timing *ret_t, struct core_error *err)
{
        struct brdf_params mats[RENDER_MAX_MATERIALS];
        struct render_request req;
        struct render_report rep;
        struct image *img = NULL;
        struct timing best = {INFINITY, INFINITY};

        make_request(ld, o, c, mats, &req);
        for (uint32_t i = 0; i < reps; i++) {
                double cpu0;
                int r;

                if (img)
                        image_free(img);
                img = NULL;
                cpu0 = tradeoff_cpu_now(CLOCK_PROCESS_CPUTIME_ID);
                r = render_run(ld->scene, &req, NULL, &img, &rep, err);
                if (r < 0)
                        return r;
                best.cpu_s = fmin(best.cpu_s, tradeoff_cpu_now(CLOCK_PROCESS_CPUTIME_ID) - cpu0);
                best.wall_s = fmin(best.wall_s, rep.total_seconds);
        }
        *ret_image = img;
        *ret_t = best;
        return 0;
}

static struct metrics compare(const struct image *a, const struct image *b)
{
        struct metrics m = {0, 0, 0, 0, 0};
        size_t px = (size_t)a->width * a->height;
        double sse = 0, ref2 = 0, peak = 0;

        for (size_t i = 0; i < px; i++) {
                for (int k = 0; k < 3; k++) {
                        double x = a->layers[IMAGE_LAYER_BEAUTY][4 * i + k];
                        double y = b->layers[IMAGE_LAYER_BEAUTY][4 * i + k];

                        if (!isfinite(x)) {
                                m.nonfinite_pixels++;
                                continue;
                        }
                        sse += (x - y) * (x - y);
                        ref2 += y * y;
                        peak = fmax(peak, y);
                        m.max_abs = fmax(m.max_abs, fabs(x - y));
                }
        }
        m.rmse = sqrt(sse / (3.0 * (double)px));
        m.rel_rmse = ref2 > 0 ? sqrt(sse / ref2) : NAN;
        m.psnr_db = m.rmse > 0 ? 20 * log10(peak / m.rmse) : INFINITY;
        return m;
}

static struct json_object *row(const struct config *c, const struct timing *t,
                               const struct metrics *m)
{
        struct json_object *o = json_object_new_object();

        json_object_object_add(o, "integrator",
                               json_object_new_string(render_integrator_name(c->integrator)));
        json_object_object_add(o, "evaluator",
                               json_object_new_string(brdf_evaluator_name(c->evaluator)));
        json_object_object_add(o, "normalization",
                               json_object_new_string(brdf_normalization_name(c->normalization)));
        json_object_object_add(o, "status", json_object_new_string("ok"));
        json_object_object_add(o, "seconds", tradeoff_num(t->wall_s));
        json_object_object_add(o, "cpu_seconds", tradeoff_num(t->cpu_s));
        json_object_object_add(o, "rel_rmse", tradeoff_num(m->rel_rmse));
        json_object_object_add(o, "max_abs", tradeoff_num(m->max_abs));
        json_object_object_add(o, "psnr_db", tradeoff_num(m->psnr_db));
        json_object_object_add(o, "nonfinite_pixels",
                               json_object_new_int64((int64_t)m->nonfinite_pixels));
        return o;
}

static struct json_object *rejected_row(const struct config *c, const struct core_error *err)
{
        struct json_object *o = json_object_new_object();

        json_object_object_add(o, "integrator",
                               json_object_new_string(render_integrator_name(c->integrator)));
        json_object_object_add(o, "evaluator",
                               json_object_new_string(brdf_evaluator_name(c->evaluator)));
        json_object_object_add(o, "normalization",
                               json_object_new_string(brdf_normalization_name(c->normalization)));
        json_object_object_add(o, "status", json_object_new_string("rejected"));
        json_object_object_add(o, "error", json_object_new_string(err->msg));
        return o;
}

static void preview(const struct render_opts *o, const struct loaded *ld, const struct config *c,
                    const char *what, const struct image *img)
{
        struct png_preview_options po;
        struct core_error err = {0};
        char path[1024];

        if (!o->images_dir)
                return;
        png_preview_options_default(&po);
        snprintf(path, sizeof(path), "%s/%s-%s-%s.png", o->images_dir, ld->name,
                 render_integrator_name(c->integrator), what);
        if (png_write_preview_path(img, &po, path, &err) < 0)
                fprintf(stderr, "tradeoff: %s: %s\n", path, err.msg);
}

/* Every evaluator x normalization of one integrator against its reference. */
static int one_integrator(const struct loaded *ld, const struct render_opts *o,
                          enum render_integrator integ, struct json_object *rows,
                          struct json_object *refs, struct core_error *err)
{
        struct config c = {integ, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, o->seed};
        bool path = integ == RENDER_INTEGRATOR_PATH;
        uint32_t reps = path ? o->reps_path : o->reps;
        struct image *ref = NULL, *img = NULL;
        struct json_object *r_o = json_object_new_object();
        struct timing t_ref, t;
        int r;

        /* One untimed render first: the first one pays for thread start-up,
         * page faults and Embree's lazy set-up, which is not the evaluator. */
        r = render_timed(ld, o, &c, 1, &ref, &t_ref, err);
        if (r == 0) {
                image_free(ref);
                ref = NULL;
                r = render_timed(ld, o, &c, reps, &ref, &t_ref, err);
        }
        if (r < 0) {
                json_object_put(r_o);
                return r;
        }
        preview(o, ld, &c, "reference", ref);
        json_object_object_add(r_o, "integrator",
                               json_object_new_string(render_integrator_name(integ)));
        json_object_object_add(r_o, "seconds", tradeoff_num(t_ref.wall_s));
        json_object_object_add(r_o, "cpu_seconds", tradeoff_num(t_ref.cpu_s));
        json_object_object_add(r_o, "width", json_object_new_int((int)ref->width));
        json_object_object_add(r_o, "height", json_object_new_int((int)ref->height));
        json_object_object_add(r_o, "spp",
                               json_object_new_int((int)(path ? o->spp_path : o->spp_direct)));
        if (path) {
                /* The noise floor: the reference against itself at another seed. */
                struct config cn = c;
                struct metrics m;

                cn.seed = o->seed + 1;
                r = render_timed(ld, o, &cn, 1, &img, &t, err);
                if (r == 0) {
                        m = compare(img, ref);
                        json_object_object_add(r_o, "noise_rel_rmse", tradeoff_num(m.rel_rmse));
                        json_object_object_add(r_o, "noise_max_abs", tradeoff_num(m.max_abs));
                        json_object_object_add(r_o, "noise_psnr_db", tradeoff_num(m.psnr_db));
                        image_free(img);
                        img = NULL;
                }
        }
        json_object_array_add(refs, r_o);
        for (int ev = 0; ev < BRDF_EVALUATOR_COUNT && r == 0; ev++) {
                for (int z = 0; z < BRDF_NORMALIZATION_COUNT && r == 0; z++) {
                        struct metrics m;

                        if (ev == BRDF_EVAL_EXACT && z == BRDF_NORM_ANALYTIC)
                                continue; /* the reference itself */
                        c.evaluator = ev;
                        c.normalization = z;
                        r = render_timed(ld, o, &c, reps, &img, &t, err);
                        if (r == -EINVAL) {
                                /* A combination the core refuses is a row too. */
                                json_object_array_add(rows, rejected_row(&c, err));
                                core_error_clear(err);
                                r = 0;
                                continue;
                        }
                        if (r < 0)
                                break;
                        m = compare(img, ref);
                        json_object_array_add(rows, row(&c, &t, &m));
                        if (ev == BRDF_EVAL_CS16_PAPER && z == BRDF_NORM_PAPER)
                                preview(o, ld, &c, "cs16_paper-paper", img);
                        image_free(img);
                        img = NULL;
                }
        }
        image_free(ref);
        return r;
}

static int one_scene(struct render_device *dev, const char *path, const struct render_opts *o,
                     struct json_object *scenes, struct core_error *err)
{
        struct loaded *ld = malloc(sizeof(*ld));
        struct json_object *s, *rows, *refs, *mats;
        int r;

        if (!ld)
                return -ENOMEM;
        r = scene_load(dev, path, ld, err);
        if (r < 0) {
                free(ld);
                return r;
        }
        s = json_object_new_object();
        rows = json_object_new_array();
        refs = json_object_new_array();
        mats = json_object_new_array();
        for (uint32_t i = 0; i < ld->material_count; i++) {
                struct json_object *m = json_object_new_object();

                json_object_object_add(
                    m, "model", json_object_new_string(brdf_model_name(ld->materials[i].model)));
                json_object_object_add(m, "n", json_object_new_double(ld->materials[i].n));
                json_object_array_add(mats, m);
        }
        json_object_object_add(s, "name", json_object_new_string(ld->name));
        json_object_object_add(s, "path", json_object_new_string(path));
        json_object_object_add(s, "triangles", json_object_new_int64((int64_t)ld->stats.triangles));
        json_object_object_add(s, "spheres", json_object_new_int64((int64_t)ld->stats.spheres));
        json_object_object_add(s, "lights", json_object_new_int((int)ld->light_count));
        json_object_object_add(s, "materials", mats);
        r = one_integrator(ld, o, RENDER_INTEGRATOR_DIRECT, rows, refs, err);
        if (r == 0)
                r = one_integrator(ld, o, RENDER_INTEGRATOR_PATH, rows, refs, err);
        json_object_object_add(s, "references", refs);
        json_object_object_add(s, "rows", rows);
        json_object_array_add(scenes, s);
        scene_unload(ld);
        free(ld);
        return r;
}

int render_measure(const struct render_opts *o, struct json_object **ret)
{
        struct render_device *dev = NULL;
        struct core_error err = {0};
        struct json_object *doc, *scenes;
        int r;

        r = render_device_new(NULL, &dev, &err);
        if (r < 0) {
                fprintf(stderr, "tradeoff: %s\n", err.msg);
                return r;
        }
        doc = json_object_new_object();
        scenes = json_object_new_array();
        json_object_object_add(doc, "device", json_object_new_string(render_device_describe(dev)));
        json_object_object_add(doc, "seed", json_object_new_int64((int64_t)o->seed));
        json_object_object_add(doc, "max_depth", json_object_new_int((int)o->max_depth));
        json_object_object_add(doc, "reps", json_object_new_int((int)o->reps));
        json_object_object_add(doc, "reps_path", json_object_new_int((int)o->reps_path));
        json_object_object_add(doc, "scenes", scenes);
        for (size_t i = 0; i < o->scene_count && r == 0; i++) {
                r = one_scene(dev, o->scenes[i], o, scenes, &err);
                if (r < 0)
                        fprintf(stderr, "tradeoff: %s: %s\n", o->scenes[i], err.msg);
        }
        render_device_free(dev);
        if (r < 0) {
                json_object_put(doc);
                return r;
        }
        *ret = doc;
        return 0;
}
