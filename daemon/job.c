#include "job.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "brdf.h"
#include "exr.h"
#include "log.h"
#include "preview.h"
#include "validate.h"

#define E_LIMIT BRDFD__V1__ERROR_CODE__ERROR_LIMIT
#define E_ARG BRDFD__V1__ERROR_CODE__ERROR_INVALID_ARGUMENT


void job_render_free(struct job_render *r)
{
        free(r->lights);
        free(r->materials);
        free(r->opacity);
        free(r->light_pos);
        r->light_pos = NULL;
        r->lights = NULL;
        r->materials = NULL;
        r->opacity = NULL;
}

static bool finite3(double a, double b, double c)
{
        return isfinite(a) && isfinite(b) && isfinite(c);
}

static int get_vec(const Brdfd__V1__Vec3 *v, float out[3])
{
        if (!v)
                return 0;
        if (!finite3(v->x, v->y, v->z))
                return -EINVAL;
        out[0] = (float)v->x;
        out[1] = (float)v->y;
        out[2] = (float)v->z;
        return 0;
}

/* A point the render core gets relative to the scene's origin: kept in
 * double (job_rebase), and in float as the world value meanwhile. */
static int get_point(const Brdfd__V1__Vec3 *v, double out[3], float fout[3])
{
        if (!v) {
                for (int k = 0; k < 3; k++)
                        out[k] = fout[k]; /* the default */
                return 0;
        }
        if (!finite3(v->x, v->y, v->z))
                return -EINVAL;
        out[0] = v->x;
        out[1] = v->y;
        out[2] = v->z;
        return get_vec(v, fout);
}

void job_rebase(struct job_render *r, const double o[3])
{
        struct camera_desc *c = &r->req.camera;

        for (int k = 0; k < 3; k++) {
                c->eye[k] = (float)(r->eye[k] - o[k]);
                c->target[k] = (float)(r->look_at[k] - o[k]);
                r->clip_box.min[k] = (float)(r->box_min[k] - o[k]);
                r->clip_box.max[k] = (float)(r->box_max[k] - o[k]);
                /* min <= max was checked in world floats (as brdfctl does);
                 * doubles that were equal there may now be an ulp apart. */
                if (r->clip_box.min[k] > r->clip_box.max[k])
                        r->clip_box.min[k] = r->clip_box.max[k];
        }
        for (uint32_t i = 0; i < r->req.light_count; i++)
                for (int k = 0; k < 3; k++)
                        r->lights[i].position[k] = (float)(r->light_pos[i][k] - o[k]);
        for (uint32_t i = 0; i < r->req.clip_plane_count; i++)
                for (int k = 0; k < 3; k++)
                        r->clip_planes[i].point[k] = (float)(r->clip_point[i][k] - o[k]);
}

static int get_color(const Brdfd__V1__Color *c, float out[3])
{
        if (!c) {
                out[0] = out[1] = out[2] = 0;
                return 0;
        }
        if (!finite3(c->r, c->g, c->b) || c->r < 0 || c->g < 0 || c->b < 0)
                return -EINVAL;
        out[0] = (float)c->r;
        out[1] = (float)c->g;
        out[2] = (float)c->b;
        return 0;
}

int job_prepare_shading(const Brdfd__V1__Shading *sh, const char *prefix,
                        const struct brdfd_config *cfg, int *ret_eval, int *ret_norm,
                        struct upload_error *err)
{
        const char *ev = sh && sh->evaluator && sh->evaluator[0] ? sh->evaluator
                                                                 : cfg->default_evaluator;
        const char *nz = sh && sh->normalization && sh->normalization[0] ? sh->normalization
                                                                         : cfg->default_normalization;
        enum brdf_evaluator e;
        enum brdf_normalization z;
        char field[64];

        if (brdf_evaluator_from_name(ev, &e) < 0) {
                snprintf(field, sizeof(field), "%s.evaluator", prefix);
                return upload_error_set(err, E_ARG, field, "%s: unknown evaluator \"%s\" (see HelloReply.evaluators)",
                            field, ev);
        }
        if (brdf_normalization_from_name(nz, &z) < 0) {
                snprintf(field, sizeof(field), "%s.normalization", prefix);
                return upload_error_set(err, E_ARG, field,
                            "%s: unknown normalization \"%s\" (see HelloReply.normalizations)", field, nz);
        }
        *ret_eval = (int)e;
        *ret_norm = (int)z;
        return 0;
}

/* Material.transparency (v1.2) = 1 - opacity; unset (0) is opaque, so
 * the opacity array exists only once some material is translucent. */
static int prepare_opacity(struct job_render *r, const Brdfd__V1__Material *m, size_t i, size_t n,
                           const char *field, struct upload_error *err)
{
        double t = m->transparency;

        if (!isfinite(t) || t < 0 || t > 1)
                return upload_error_set(err, E_ARG, "render.materials.transparency",
                            "%s.transparency: must be in [0, 1] (1 - opacity), got %g", field, t);
        if (t == 0)
                return 0;
        if (!r->opacity) {
                r->opacity = malloc(n * sizeof(*r->opacity));
                if (!r->opacity)
                        return -ENOMEM;
                for (size_t k = 0; k < n; k++)
                        r->opacity[k] = 1.0f;
        }
        r->opacity[i] = (float)(1.0 - t);
        return 0;
}

static int prepare_materials(struct job_render *r, const Brdfd__V1__RenderRequest *rr,
                             const char *prefix, const struct brdfd_config *cfg, int ev, int nz,
                             struct upload_error *err)
{
        char field[96];
        int ret;

        if (rr->n_materials == 0)
                return upload_error_set(err, E_ARG, "render.materials", "%s.materials: at least one material is required",
                            prefix);
        if (rr->n_materials > cfg->max_materials)
                return upload_error_set(err, E_LIMIT, "max_materials",
                            "%s.materials: %zu materials exceed max_materials = %u", prefix,
                            rr->n_materials, cfg->max_materials);
        r->materials = calloc(rr->n_materials, sizeof(*r->materials));
        if (!r->materials)
                return -ENOMEM;
        for (size_t i = 0; i < rr->n_materials; i++) {
                const Brdfd__V1__Material *m = rr->materials[i];
                struct brdf_params *p = &r->materials[i];
                struct brdf_material probe;
                struct core_error cerr = { 0 };
                enum brdf_model model;

                snprintf(field, sizeof(field), "%s.materials[%zu]", prefix, i);
                if (!m->model || brdf_model_from_name(m->model, &model) < 0)
                        return upload_error_set(err, E_ARG, "render.materials.model",
                                    "%s.model: unknown model \"%s\" (see HelloReply.models)", field,
                                    m->model ? m->model : "");
                p->model = model;
                p->evaluator = ev;
                p->normalization = nz;
                p->n = m->n;
                if (!isfinite(m->n) || !(m->n > 0) || m->n > BRDF_N_MAX)
                        return upload_error_set(err, E_ARG, "render.materials.n",
                                    "%s.n: must be in (0, %g] (max_exponent), got %g", field,
                                    BRDF_N_MAX, m->n);
                if (get_color(m->kd, p->kd) < 0)
                        return upload_error_set(err, E_ARG, "render.materials.kd",
                                    "%s.kd: colours must be finite and >= 0", field);
                if (get_color(m->ks, p->ks) < 0)
                        return upload_error_set(err, E_ARG, "render.materials.ks",
                                    "%s.ks: colours must be finite and >= 0", field);
                /* The ambient term is ambient * kd: the Lambert lobe lit by a
                 * uniform ambient radiance, inside the kd + ks <= 1 energy
                 * bound. A separate ka would break that bound, so one that
                 * would change the image is refused rather than ignored. */
                if (m->ka && (m->ka->r != 0 || m->ka->g != 0 || m->ka->b != 0))
                        return upload_error_set(err, E_ARG, "render.materials.ka",
                                    "%s.ka: not supported, leave it unset or 0 (the ambient term is render.ambient * kd)",
                                    field);
                if (brdf_material_init(&probe, p, &cerr) < 0)
                        return upload_error_set(err, E_ARG, "render.materials", "%s.%s", field, cerr.msg);
                ret = prepare_opacity(r, m, i, rr->n_materials, field, err);
                if (ret < 0)
                        return ret;
        }
        r->req.materials = r->materials;
        r->req.opacity = r->opacity;
        r->req.material_count = (uint32_t)rr->n_materials;
        return 0;
}

/* The Material indices of a clip list as bits (empty: all materials). */
static int clip_material_bits(const uint32_t *idx, size_t n, size_t n_materials, const char *field,
                              const char *err_field, uint64_t words[RENDER_MATERIAL_WORDS], struct upload_error *err)
{
        memset(words, 0, sizeof(uint64_t) * RENDER_MATERIAL_WORDS);
        for (size_t m = 0; n == 0 && m < n_materials; m++)
                words[m / 64] |= UINT64_C(1) << (m % 64);
        for (size_t i = 0; i < n; i++) {
                if (idx[i] >= n_materials)
                        return upload_error_set(err, E_ARG, err_field,
                                    "%s.materials[%zu]: material %u does not exist (%zu materials)", field, i,
                                    idx[i], n_materials);
                words[idx[i] / 64] |= UINT64_C(1) << (idx[i] % 64);
        }
        return 0;
}

static int prepare_clip_box(struct job_render *r, const Brdfd__V1__ClipBox *cb, const char *prefix,
                            struct upload_error *err)
{
        struct render_clip_box *b = &r->clip_box;
        char field[64];

        if (!cb)
                return 0;
        snprintf(field, sizeof(field), "%s.clip_box", prefix);
        if (!cb->min || !cb->max)
                return upload_error_set(err, E_ARG, "render.clip_box", "%s.%s: required", field,
                            cb->min ? "max" : "min");
        if (get_point(cb->min, r->box_min, b->min) < 0 || get_point(cb->max, r->box_max, b->max) < 0)
                return upload_error_set(err, E_ARG, "render.clip_box", "%s: coordinates must be finite", field);
        for (int k = 0; k < 3; k++) {
                if (b->min[k] > b->max[k])
                        return upload_error_set(err, E_ARG, "render.clip_box.min",
                                    "%s.min.%c: %g is greater than max.%c %g", field, "xyz"[k], r->box_min[k],
                                    "xyz"[k], r->box_max[k]);
        }
        r->req.clip_box = b;
        return clip_material_bits(cb->materials, cb->n_materials, r->req.material_count, field,
                                  "render.clip_box.materials", b->materials, err);
}

/* Clip planes, box and cap colours (v1.2), checked by the rules brdfctl
 * applies before upload, so a mistake is named before the job is queued. */
static int prepare_clip(struct job_render *r, const Brdfd__V1__RenderRequest *rr, const char *prefix,
                        const struct brdfd_config *cfg, struct upload_error *err)
{
        char field[64], why[160];
        int ret;

        if (rr->n_clip_planes > cfg->max_clip_planes)
                return upload_error_set(err, E_LIMIT, "max_clip_planes",
                            "%s.clip_planes: %zu planes exceed max_clip_planes = %u", prefix, rr->n_clip_planes,
                            cfg->max_clip_planes);
        for (size_t i = 0; i < rr->n_clip_planes; i++) {
                const Brdfd__V1__ClipPlane *cp = rr->clip_planes[i];
                struct render_clip_plane *p = &r->clip_planes[i];
                double n[3];

                snprintf(field, sizeof(field), "%s.clip_planes[%zu]", prefix, i);
                if (!cp->normal)
                        return upload_error_set(err, E_ARG, "render.clip_planes.normal", "%s.normal: required", field);
                n[0] = cp->normal->x;
                n[1] = cp->normal->y;
                n[2] = cp->normal->z;
                if (lim_check_direction(n, why, sizeof(why)) < 0)
                        return upload_error_set(err, E_ARG, "render.clip_planes.normal", "%s.normal: %s", field, why);
                if (get_point(cp->point, r->clip_point[i], p->point) < 0 || get_vec(cp->normal, p->normal) < 0)
                        return upload_error_set(err, E_ARG, "render.clip_planes.point", "%s.point: not finite", field);
                ret = clip_material_bits(cp->materials, cp->n_materials, r->req.material_count, field,
                                         "render.clip_planes.materials", p->materials, err);
                if (ret < 0)
                        return ret;
        }
        r->req.clip_planes = r->clip_planes;
        r->req.clip_plane_count = (uint32_t)rr->n_clip_planes;
        r->req.limits.max_clip_planes = cfg->max_clip_planes;
        ret = prepare_clip_box(r, rr->clip_box, prefix, err);
        if (ret < 0)
                return ret;
        for (size_t m = 0; m < rr->n_materials; m++) {
                const Brdfd__V1__Color *c = rr->materials[m]->cap_color;

                if (!c)
                        continue;
                if (!finite3(c->r, c->g, c->b) || c->r < 0 || c->g < 0 || c->b < 0 || c->r > 1 || c->g > 1 ||
                    c->b > 1)
                        return upload_error_set(err, E_ARG, "render.materials.cap_color",
                                    "%s.materials[%zu].cap_color: each channel must be in [0, 1]", prefix, m);
        }
        for (size_t m = 0; m < rr->n_materials; m++) {
                const Brdfd__V1__Color *c = rr->materials[m]->cap_color;

                r->cap_colors[3 * m] = c ? (float)c->r : r->materials[m].kd[0];
                r->cap_colors[3 * m + 1] = c ? (float)c->g : r->materials[m].kd[1];
                r->cap_colors[3 * m + 2] = c ? (float)c->b : r->materials[m].kd[2];
        }
        r->req.cap_colors = r->cap_colors;
        return 0;
}

static void to_double3(const float in[3], double out[3])
{
        for (int k = 0; k < 3; k++)
                out[k] = in[k];
}

/* Direction, cone and rect edges by the rules brdfctl applies before
 * upload (proto/validate.c), so the error comes before the job is queued
 * and names the light. */
static int check_light(const struct light_desc *d, size_t i, const char *prefix,
                       struct upload_error *err)
{
        const char *f = "";
        double a[3], b[3];
        char why[160];

        if (d->type == LIGHT_DIRECTIONAL || d->type == LIGHT_SPOT) {
                to_double3(d->direction, a);
                if (lim_check_direction(a, why, sizeof(why)) < 0)
                        return upload_error_set(err, E_ARG, "render.lights.direction",
                                    "%s.lights[%zu].direction: %s", prefix, i, why);
        }
        if (d->type == LIGHT_SPOT && lim_check_spot(d->spot_inner_deg, d->spot_outer_deg, &f, why, sizeof(why)) < 0)
                return upload_error_set(err, E_ARG, "render.lights.spot_inner_deg",
                            "%s.lights[%zu].spot_%s_deg: %s", prefix, i, f, why);
        if (d->type == LIGHT_RECT) {
                to_double3(d->rect_u, a);
                to_double3(d->rect_v, b);
                if (lim_check_rect(a, b, &f, why, sizeof(why)) < 0)
                        return upload_error_set(err, E_ARG, "render.lights.rect_u",
                                    "%s.lights[%zu].rect_%s: %s", prefix, i, f, why);
        }
        return 0;
}

static int prepare_lights(struct job_render *r, const Brdfd__V1__RenderRequest *rr,
                          const char *prefix, const struct brdfd_config *cfg,
                          struct upload_error *err)
{
        int r2;

        if (rr->n_lights > cfg->max_lights)
                return upload_error_set(err, E_LIMIT, "max_lights",
                            "%s.lights: %zu lights exceed max_lights = %u", prefix, rr->n_lights,
                            cfg->max_lights);
        r->lights = calloc(rr->n_lights ? rr->n_lights : 1, sizeof(*r->lights));
        r->light_pos = calloc(rr->n_lights ? rr->n_lights : 1, sizeof(*r->light_pos));
        if (!r->lights || !r->light_pos)
                return -ENOMEM;
        for (size_t i = 0; i < rr->n_lights; i++) {
                const Brdfd__V1__Light *l = rr->lights[i];
                struct light_desc *d = &r->lights[i];

                switch (l->kind) {
                case BRDFD__V1__LIGHT_KIND__LIGHT_POINT:
                        d->type = LIGHT_POINT;
                        break;
                case BRDFD__V1__LIGHT_KIND__LIGHT_DIRECTIONAL:
                        d->type = LIGHT_DIRECTIONAL;
                        break;
                case BRDFD__V1__LIGHT_KIND__LIGHT_SPOT:
                        d->type = LIGHT_SPOT;
                        break;
                case BRDFD__V1__LIGHT_KIND__LIGHT_RECT:
                        d->type = LIGHT_RECT;
                        break;
                case BRDFD__V1__LIGHT_KIND__LIGHT_ENVIRONMENT:
                        d->type = LIGHT_ENVIRONMENT;
                        break;
                default:
                        return upload_error_set(err, E_ARG, "render.lights.kind",
                                    "%s.lights[%zu].kind: unknown LightKind %d (LIGHT_POINT = 1 .. LIGHT_ENVIRONMENT = 5)",
                                    prefix, i, (int)l->kind);
                }
                if (!isfinite(l->spot_inner_deg) || !isfinite(l->spot_outer_deg))
                        return upload_error_set(err, E_ARG, "render.lights.spot_inner_deg",
                                    "%s.lights[%zu].spot_inner_deg/spot_outer_deg: not finite", prefix, i);
                /* Ranges (inner <= outer < 90, non-degenerate rect):
                 * check_light below, the same rules as the render core. */
                d->spot_inner_deg = (float)l->spot_inner_deg;
                d->spot_outer_deg = (float)l->spot_outer_deg;
                if (get_point(l->position, r->light_pos[i], d->position) < 0 ||
                    get_vec(l->direction, d->direction) < 0 ||
                    get_vec(l->rect_u, d->rect_u) < 0 || get_vec(l->rect_v, d->rect_v) < 0 ||
                    get_color(l->intensity, d->color) < 0)
                        return upload_error_set(err, E_ARG, "render.lights",
                                    "%s.lights[%zu]: position/direction/intensity must be finite (intensity >= 0)",
                                    prefix, i);
                if ((d->type == LIGHT_DIRECTIONAL || d->type == LIGHT_SPOT) && !l->direction)
                        return upload_error_set(err, E_ARG, "render.lights.direction",
                                    "%s.lights[%zu].direction: required for LIGHT_DIRECTIONAL and LIGHT_SPOT",
                                    prefix, i);
                r2 = check_light(d, i, prefix, err);
                if (r2 < 0)
                        return r2;
                d->intensity = 1.0f;
                d->casts_shadows = !l->no_shadows;
        }
        r->req.lights = r->lights;
        r->req.light_count = (uint32_t)rr->n_lights;
        return 0;
}

static int prepare_camera(struct job_render *r, const Brdfd__V1__Camera *c, const char *prefix,
                          const struct brdfd_config *cfg, struct upload_error *err)
{
        struct camera_desc *d = &r->req.camera;
        double eye[3], at[3], up[3];
        const char *fname = "";
        char why[160];

        if (!c)
                return upload_error_set(err, E_ARG, "render.camera", "%s.camera: required", prefix);
        if (c->width == 0)
                return upload_error_set(err, E_ARG, "render.camera.width",
                            "%s.camera.width: must be > 0, got 0", prefix);
        if (c->height == 0)
                return upload_error_set(err, E_ARG, "render.camera.height",
                            "%s.camera.height: must be > 0, got 0", prefix);
        if (c->width > cfg->max_width)
                return upload_error_set(err, E_LIMIT, "max_width",
                            "%s.camera.width: %u exceeds max_width = %u", prefix, c->width,
                            cfg->max_width);
        if (c->height > cfg->max_height)
                return upload_error_set(err, E_LIMIT, "max_height",
                            "%s.camera.height: %u exceeds max_height = %u", prefix, c->height,
                            cfg->max_height);
        /* The range announced in HelloReply.limits.max_fov_deg. */
        if (lim_check_fov(c->fov_deg, why, sizeof(why)) < 0)
                return upload_error_set(err, E_ARG, "render.camera.fov_deg", "%s.camera.fov_deg: %s (max_fov_deg)",
                            prefix, why);
        d->projection = CAMERA_PINHOLE;
        d->up[0] = 0, d->up[1] = 1, d->up[2] = 0;
        if (get_point(c->eye, r->eye, d->eye) < 0 || get_point(c->look_at, r->look_at, d->target) < 0 ||
            get_vec(c->up, d->up) < 0)
                return upload_error_set(err, E_ARG, "render.camera.eye",
                            "%s.camera: eye/look_at/up must be finite", prefix);
        /* The rules brdfctl applies before upload (proto/validate.c), on
         * the values as the core will see them. */
        for (int k = 0; k < 3; k++) {
                eye[k] = d->eye[k];
                at[k] = d->target[k];
                up[k] = d->up[k];
        }
        if (lim_check_camera(eye, at, up, &fname, why, sizeof(why)) < 0) {
                char field[48];

                snprintf(field, sizeof(field), "render.camera.%s", fname);
                return upload_error_set(err, E_ARG, field, "%s.camera.%s: %s", prefix, fname, why);
        }
        d->fov_y_deg = (float)c->fov_deg;
        d->width = c->width;
        d->height = c->height;
        return 0;
}

static int prepare_integrator(struct job_render *r, const Brdfd__V1__Integrator *in,
                              const char *prefix, const struct brdfd_config *cfg,
                              struct upload_error *err)
{
        const char *name = in && in->name && in->name[0] ? in->name : "direct";

        if (strcmp(name, render_integrator_name(RENDER_INTEGRATOR_DIRECT)) == 0)
                r->req.integrator = RENDER_INTEGRATOR_DIRECT;
        else if (strcmp(name, render_integrator_name(RENDER_INTEGRATOR_PATH)) == 0)
                r->req.integrator = RENDER_INTEGRATOR_PATH;
        else
                return upload_error_set(err, E_ARG, "render.integrator.name",
                            "%s.integrator.name: unknown integrator \"%s\"", prefix, name);
        r->req.spp = in && in->spp ? in->spp : 1;
        if (r->req.spp > cfg->max_spp)
                return upload_error_set(err, E_LIMIT, "max_spp", "%s.integrator.spp: %u exceeds max_spp = %u",
                            prefix, r->req.spp, cfg->max_spp);
        if (in && in->max_depth) {
                if (in->max_depth > cfg->max_depth)
                        return upload_error_set(err, E_LIMIT, "max_depth",
                                    "%s.integrator.max_depth: %u exceeds max_depth = %u", prefix,
                                    in->max_depth, cfg->max_depth);
                r->req.max_depth = in->max_depth;
        }
        if (r->req.max_depth > cfg->max_depth)
                r->req.max_depth = cfg->max_depth;
        r->req.seed = in ? in->seed : 0;
        return 0;
}

static int prepare_output(struct job_render *r, const Brdfd__V1__Output *o, const char *prefix,
                          struct upload_error *err)
{
        exr_write_options_default(&r->exr);
        /* PixelFormat 0 is half: the same with no Output message at all
         * (many protobuf libraries do not send an empty sub-message). */
        r->exr.pixel = EXR_OUT_HALF;
        r->req.layers = IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY);
        if (!o)
                return 0;
        for (size_t i = 0; i < o->n_layers; i++) {
                int found = -1;

                for (int l = 0; l < IMAGE_LAYER_COUNT; l++)
                        if (strcmp(o->layers[i], image_layer_name((enum image_layer)l)) == 0 ||
                            (l == IMAGE_LAYER_BEAUTY && strcmp(o->layers[i], "rgb") == 0))
                                found = l;
                if (found < 0)
                        return upload_error_set(err, E_ARG, "render.output.layers",
                                    "%s.output.layers[%zu]: unknown layer \"%s\" (see HelloReply.layers)",
                                    prefix, i, o->layers[i]);
                r->req.layers |= IMAGE_LAYER_BIT(found);
        }
        switch (o->format) {
        case BRDFD__V1__PIXEL_FORMAT__PIXEL_HALF:
                r->exr.pixel = EXR_OUT_HALF;
                break;
        case BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT:
                r->exr.pixel = EXR_OUT_FLOAT;
                break;
        default:
                return upload_error_set(err, E_ARG, "render.output.format",
                            "%s.output.format: unknown PixelFormat %d (PIXEL_HALF = 0, PIXEL_FLOAT = 1)",
                            prefix, (int)o->format);
        }
        if (o->compression && o->compression[0] &&
            (exr_out_compression_from_name(o->compression, &r->exr.compression) < 0 ||
             !exr_out_compression_supported(r->exr.compression)))
                return upload_error_set(err, E_ARG, "render.output.compression",
                            "%s.output.compression: %s \"%s\" (see HelloReply.compressions)", prefix,
                            exr_out_compression_from_name(o->compression, &r->exr.compression) < 0
                                    ? "unknown"
                                    : "not implemented by this OpenEXRCore:",
                            o->compression);
        return 0;
}

/* Copies an inline scene into an upload (the envelope is freed once the
 * handler returns; the worker builds from the copy). */
static int prepare_inline(struct job *j, const Brdfd__V1__InlineScene *is, const char *prefix,
                          const struct brdfd_config *cfg, struct upload_error *err)
{
        Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
        Brdfd__V1__MeshHeader *hdrs = NULL, **hp = NULL;
        struct upload *u = NULL;
        int r = -ENOMEM;

        if (is->n_meshes > cfg->max_meshes)
                return upload_error_set(err, E_LIMIT, "max_meshes", "%s.inline_scene.meshes: %zu exceed max_meshes = %u",
                            prefix, is->n_meshes, cfg->max_meshes);
        hdrs = calloc(is->n_meshes + 1, sizeof(*hdrs));
        hp = calloc(is->n_meshes + 1, sizeof(*hp));
        if (!hdrs || !hp)
                goto out;
        for (size_t i = 0; i < is->n_meshes; i++) {
                const Brdfd__V1__InlineMesh *m = is->meshes[i];

                brdfd__v1__mesh_header__init(&hdrs[i]);
                if (m->n_positions % 3 || m->n_indices % 3 ||
                    (m->n_normals && m->n_normals != m->n_positions)) {
                        r = upload_error_set(err, E_ARG, "render.inline_scene.meshes",
                                 "%s.inline_scene.meshes[%zu]: positions/indices not multiples of 3 or normals count != positions",
                                 prefix, i);
                        goto out;
                }
                if (m->n_colors && m->n_colors != m->n_positions) {
                        r = upload_error_set(err, E_ARG, "render.inline_scene.meshes.colors",
                                 "%s.inline_scene.meshes[%zu].colors: %zu floats, want 0 or 3 per vertex (%zu)",
                                 prefix, i, m->n_colors, m->n_positions);
                        goto out;
                }
                hdrs[i].vertex_count = (uint32_t)(m->n_positions / 3);
                hdrs[i].triangle_count = (uint32_t)(m->n_indices / 3);
                hdrs[i].has_normals = m->n_normals > 0;
                hdrs[i].has_colors = m->n_colors > 0;
                hdrs[i].material = m->material;
                hdrs[i].origin = m->origin; /* v1.3; checked by upload_begin */
                hp[i] = &hdrs[i];
        }
        b.n_meshes = is->n_meshes;
        b.meshes = hp;
        b.n_spheres = is->n_spheres;
        b.spheres = is->spheres;
        r = upload_begin(&b, cfg, &u, err);
        if (r < 0)
                goto out;
        for (size_t i = 0; i < is->n_meshes && r == 0; i++) {
                struct upload_mesh *m = &u->meshes[i];
                const Brdfd__V1__InlineMesh *im = is->meshes[i];

                m->positions = malloc(im->n_positions * sizeof(float));
                m->indices = malloc(im->n_indices * sizeof(uint32_t));
                m->normals = im->n_normals ? malloc(im->n_normals * sizeof(float)) : NULL;
                m->colors = im->n_colors ? malloc(im->n_colors * sizeof(float)) : NULL;
                if (!m->positions || !m->indices || (im->n_normals && !m->normals) ||
                    (im->n_colors && !m->colors)) {
                        r = -ENOMEM;
                        break;
                }
                memcpy(m->positions, im->positions, im->n_positions * sizeof(float));
                memcpy(m->indices, im->indices, im->n_indices * sizeof(uint32_t));
                if (im->n_normals)
                        memcpy(m->normals, im->normals, im->n_normals * sizeof(float));
                m->n_pos = m->cap_pos = im->n_positions;
                m->n_idx = m->cap_idx = im->n_indices;
                m->n_nrm = m->cap_nrm = im->n_normals;
                if (im->n_colors)
                        memcpy(m->colors, im->colors, im->n_colors * sizeof(float));
                m->n_col = m->cap_col = im->n_colors;
        }
        if (r == 0)
                r = upload_finish(u, err);
        if (r == 0) {
                j->upload = u;
                u = NULL;
        }
out:
        if (r < 0 && err->msg[0] && strncmp(err->msg, prefix, strlen(prefix)) != 0) {
                char tmp[sizeof(err->msg)];

                snprintf(tmp, sizeof(tmp), "%.40s.inline_scene: %.200s", prefix, err->msg);
                memcpy(err->msg, tmp, sizeof(tmp));
        }
        upload_free(u);
        free(hdrs);
        free(hp);
        return r;
}

/* RenderRequest.progressive (v1.3): the pass schedule, checked against the
 * limits (PROTOCOL.md "Progressive frames"). Needs camera and spp. */
static int prepare_progressive(struct job *j, const Brdfd__V1__RenderRequest *rr, const char *prefix,
                               const struct brdfd_config *cfg, struct upload_error *err)
{
        const Brdfd__V1__Progressive *p = rr->progressive;
        struct job_progressive *g = &j->r.prog;
        uint32_t n = j->r.req.spp, k, scale, w = j->r.req.camera.width, h = j->r.req.camera.height;
        uint64_t bound;

        j->r.supersede = rr->supersede;
        if (!p)
                return 0;
        if (j->kind == JOB_COMPARE)
                return upload_error_set(err, E_ARG, "render.progressive",
                            "%s.progressive: not supported for Compare (only Render streams previews)", prefix);
        if (p->format && p->format[0] && strcmp(p->format, "png") != 0)
                return upload_error_set(err, E_ARG, "render.progressive.format",
                            "%s.progressive.format: \"%.32s\" is not supported (formats: png)", prefix, p->format);
        if (p->every_ms && p->every_ms < cfg->preview_min_interval_ms)
                return upload_error_set(err, E_LIMIT, "preview_min_interval_ms",
                            "%s.progressive.every_ms: %u is below preview_min_interval_ms = %u", prefix,
                            p->every_ms, cfg->preview_min_interval_ms);
        if (p->first_pass_scale > 16)
                return upload_error_set(err, E_ARG, "render.progressive.first_pass_scale",
                            "%s.progressive.first_pass_scale: %u not in 0..16 (0: 4, 1: no low-resolution pass)",
                            prefix, p->first_pass_scale);
        /* A preview travels whole in one frame. */
        bound = preview_png_bound(w, h) + 256;
        if (bound > cfg->max_frame_bytes)
                return upload_error_set(err, E_LIMIT, "max_frame_bytes",
                            "%s.progressive: a %ux%u preview can take %llu bytes, more than max_frame_bytes = %u (a preview is one frame)",
                            prefix, w, h, (unsigned long long)bound, cfg->max_frame_bytes);
        scale = p->first_pass_scale ? p->first_pass_scale : 4;
        k = p->every_spp ? p->every_spp : 1;
        if (k > n)
                k = n;
        g->on = true;
        g->every_ms = p->every_ms;
        g->n_passes = 0;
        if (scale > 1 && (w >= 2 * scale || h >= 2 * scale))
                g->passes[g->n_passes++] = (struct job_pass){ .spp = k, .scale = scale };
        for (uint64_t s = k; s < n && g->n_passes < JOB_MAX_PASSES - 1; s *= 2)
                g->passes[g->n_passes++] = (struct job_pass){ .spp = (uint32_t)s, .scale = 1 };
        g->passes[g->n_passes++] = (struct job_pass){ .spp = n, .scale = 1 };
        if (g->n_passes > cfg->max_preview_frames)
                return upload_error_set(err, E_LIMIT, "max_preview_frames",
                            "%s.progressive: %u frames (spp %u from every_spp %u, doubling, plus a first pass) exceed max_preview_frames = %u",
                            prefix, g->n_passes, n, k, cfg->max_preview_frames);
        return 0;
}

int job_prepare_render(struct job *j, const Brdfd__V1__RenderRequest *rr, const char *prefix,
                       const struct brdfd_config *cfg, struct upload_error *err)
{
        struct job_render *r = &j->r;
        int ev, nz, ret;

        render_request_init(&r->req);
        r->req.threads = cfg->render_threads;
        r->req.limits.max_width = cfg->max_width;
        r->req.limits.max_height = cfg->max_height;
        r->req.limits.max_spp = cfg->max_spp;
        r->req.limits.max_depth = cfg->max_depth;
        r->req.limits.max_layers = cfg->max_layers;
        r->req.limits.max_lights = cfg->max_lights;
        r->req.limits.max_materials = cfg->max_materials;
        r->req.limits.max_time_budget_s = cfg->max_time_budget_ms / 1000.0;
        if (rr->time_budget_ms > cfg->max_time_budget_ms)
                return upload_error_set(err, E_LIMIT, "max_time_budget_ms",
                            "%s.time_budget_ms: %u exceeds max_time_budget_ms = %u", prefix,
                            rr->time_budget_ms, cfg->max_time_budget_ms);
        r->time_budget_s = (rr->time_budget_ms ? rr->time_budget_ms : cfg->max_time_budget_ms) / 1000.0;
        r->no_image = rr->no_image;
        r->shared_image = rr->shared_image;
        ret = job_prepare_shading(rr->shading, "render.shading", cfg, &ev, &nz, err);
        if (ret == 0)
                ret = prepare_materials(r, rr, prefix, cfg, ev, nz, err);
        if (ret == 0)
                ret = prepare_lights(r, rr, prefix, cfg, err);
        if (ret == 0)
                ret = prepare_camera(r, rr->camera, prefix, cfg, err);
        if (ret == 0)
                ret = prepare_integrator(r, rr->integrator, prefix, cfg, err);
        if (ret == 0)
                ret = prepare_output(r, rr->output, prefix, err);
        if (ret == 0)
                ret = prepare_clip(r, rr, prefix, cfg, err);
        if (ret == 0)
                ret = prepare_progressive(j, rr, prefix, cfg, err);
        if (ret == 0 && get_color(rr->ambient, r->req.ambient) < 0)
                ret = upload_error_set(err, E_ARG, "render.ambient", "%s.ambient: must be finite and >= 0", prefix);
        if (ret == 0 && rr->scene_case == BRDFD__V1__RENDER_REQUEST__SCENE_INLINE_SCENE)
                ret = prepare_inline(j, rr->inline_scene, prefix, cfg, err);
        return ret;
}

/* ---- worker side ------------------------------------------------------------ */

static void on_progress(void *userdata, uint32_t done, uint32_t total)
{
        struct job *j = userdata;
        uint64_t now = loop_now_usec();

        atomic_store(&j->tiles_done, done);
        atomic_store(&j->tiles_total, total);
        /* Wake the loop at most 10 times a second per job. */
        if (now - atomic_load(&j->progress_usec) >= 100000 || done == total) {
                atomic_store(&j->progress_usec, now);
                sched_wake(&j->srv->sched);
        }
}

static void set_result_error(struct job *j, int ret, const struct core_error *cerr)
{
        struct job_result *res = &j->res;

        res->ret = ret;
        switch (ret) {
        case -ECANCELED:
                res->code = j->cancel_code ? j->cancel_code : BRDFD__V1__ERROR_CODE__ERROR_CANCELLED;
                snprintf(res->field, sizeof(res->field), "request_id");
                snprintf(res->err.msg, sizeof(res->err.msg), "%s",
                         res->code == BRDFD__V1__ERROR_CODE__ERROR_SHUTTING_DOWN
                                 ? "render cancelled: the daemon is shutting down"
                                 : "render cancelled");
                return;
        case -ETIMEDOUT:
                res->code = BRDFD__V1__ERROR_CODE__ERROR_TIMEOUT;
                snprintf(res->field, sizeof(res->field), "time_budget_ms");
                snprintf(res->err.msg, sizeof(res->err.msg),
                         "render.time_budget_ms: render ran past its time budget of %.0f ms",
                         j->r.time_budget_s * 1000.0);
                return;
        case -ENOMEM:
                res->code = BRDFD__V1__ERROR_CODE__ERROR_INTERNAL;
                break;
        case -E2BIG:
        case -EFBIG:
                res->code = BRDFD__V1__ERROR_CODE__ERROR_LIMIT;
                break;
        default:
                res->code = BRDFD__V1__ERROR_CODE__ERROR_INVALID_ARGUMENT;
        }
        snprintf(res->field, sizeof(res->field), "render");
        snprintf(res->err.msg, sizeof(res->err.msg), "render: %.200s",
                 cerr && cerr->msg[0] ? cerr->msg : strerror(-ret));
}

/* Builds the upload's scene. A scene whose estimated memory (scene_memory_estimate,
 * the render core's own check) passes cache_budget_mb is refused here,
 * naming the configured key and its unit, with *ret_over_budget set (the
 * core would name its derived max_memory_bytes, which no client can find:
 * docs/reliability-findings.md #2). */
static int build_scene(const struct upload *u, const struct brdfd_config *cfg,
                       struct render_device *dev, struct scene **ret, bool *ret_over_budget,
                       struct core_error *err)
{
        struct scene_mesh_desc *md = NULL;
        struct scene_spheres_desc *sets = NULL;
        struct scene_limits lim;
        struct scene_desc desc;
        float *fl = NULL, *pos = NULL;
        double origin[3];
        uint64_t need;
        int r;

        *ret_over_budget = false;
        upload_scene_origin(u, origin);
        r = upload_scene_desc(u, origin, &desc, &md, &sets, &fl, &pos);
        if (r < 0)
                return r;
        upload_scene_limits(cfg, &lim);
        need = scene_memory_estimate(&desc);
        if (need > lim.max_memory_bytes) {
                *ret_over_budget = true;
                r = core_error_set(err, -E2BIG,
                                   "scene needs about %llu bytes (%.1f MiB, estimated with its BVH), more than cache_budget_mb = %llu",
                                   (unsigned long long)need, (double)need / (1 << 20),
                                   (unsigned long long)cfg->cache_budget_mb);
        } else {
                r = scene_create(dev, &desc, &lim, ret, NULL, err);
        }
        free(md);
        free(sets);
        free(fl);
        free(pos);
        return r;
}

static int render_once(struct job *j, const struct scene *sc, struct image **ret_img,
                       struct render_report *rep, uint64_t *ret_usec, struct core_error *err)
{
        struct render_hooks hooks = {
                .progress = on_progress,
                .userdata = j,
                .cancel = &j->cancel,
                .time_budget_s = j->r.time_budget_s,
        };
        uint64_t t0 = loop_now_usec();
        int r = render_run(sc, &j->r.req, &hooks, ret_img, rep, err);

        *ret_usec = loop_now_usec() - t0;
        return r;
}

static void set_shading(struct job_render *r, int ev, int nz)
{
        for (uint32_t i = 0; i < r->req.material_count; i++) {
                r->materials[i].evaluator = (enum brdf_evaluator)ev;
                r->materials[i].normalization = (enum brdf_normalization)nz;
        }
}

void job_compare_images(const struct image *a, const struct image *b, double *ret_rmse,
                        double *ret_max_abs, double *ret_psnr)
{
        const float *pa = a->layers[IMAGE_LAYER_BEAUTY], *pb = b->layers[IMAGE_LAYER_BEAUTY];
        size_t n = (size_t)a->width * a->height;
        double sum = 0, max_abs = 0, peak = 0;

        for (size_t i = 0; i < n; i++)
                for (int c = 0; c < 3; c++) {
                        double va = pa[4 * i + c], vb = pb[4 * i + c];
                        double d = fabs(va - vb);

                        sum += d * d;
                        if (d > max_abs)
                                max_abs = d;
                        if (va > peak)
                                peak = va;
                }
        *ret_rmse = n ? sqrt(sum / (3.0 * (double)n)) : 0;
        *ret_max_abs = max_abs;
        if (*ret_rmse == 0 || peak == 0)
                *ret_psnr = 999;
        else
                *ret_psnr = fmin(999, 20 * log10(peak / *ret_rmse));
}

static void run_build(struct job *j)
{
        struct core_error err = { 0 };
        uint64_t t0 = loop_now_usec();
        bool over_budget;
        int r = build_scene(j->upload, &j->srv->cfg, j->srv->dev, &j->res.scene, &over_budget, &err);

        j->res.build_usec = loop_now_usec() - t0;
        if (r < 0) {
                set_result_error(j, r, &err);
                snprintf(j->res.field, sizeof(j->res.field), "%s", over_budget ? "cache_budget_mb" : "upload_end");
                snprintf(j->res.err.msg, sizeof(j->res.err.msg), "upload_end: %.200s",
                         err.msg[0] ? err.msg : strerror(-r));
        }
}

/* The EXR carries the render settings (model, evaluator, normalization,
 * spp, time, plan ...) as header attributes, so a file says how it was
 * made wherever it ends up. */
/* Shared images (v1.4): the job's shared buffer (lent by the connection
 * at dispatch) made at least need bytes: a new one when there is none or
 * it is too small and shared_image_budget_mb allows. False: the image
 * goes the usual way (chunks). */
static bool shm_reserve(struct job *j, size_t need)
{
        /* whole MiB, so that images a little larger reuse it */
        size_t size = (need + ((size_t)1 << 20) - 1) & ~(((size_t)1 << 20) - 1);
        struct shm_image *b = NULL;
        int r;

        if (need == 0)
                return false;
        if (j->shm && j->shm->size >= need)
                return true;
        if (!j->shm_may_create) /* SHM_MAX_PASSES buffers passed already */
                return false;
        if (j->shm) { /* too small: its memory goes before the new one counts */
                shm_image_free(j->srv, j->shm);
                j->shm = NULL;
        }
        r = shm_image_new(j->srv, size, &b);
        if (r < 0) {
                log_debug("request %llu: no shared buffer of %zu bytes (%s): image in chunks",
                          (unsigned long long)j->request_id, size, strerror(-r));
                return false;
        }
        j->shm = b;
        return true;
}

/* An uncompressed file is encoded straight into the shared buffer (its
 * size is known up front: exr_encode_bound), so it never crosses the
 * socket and is never copied. Returns 1 when it is there (res.shared), 0
 * when the image goes the usual way, < 0 on an encode error. */
static int encode_shared(struct job *j, const struct image *img, const struct exr_write_options *opts,
                         struct core_error *err)
{
        size_t len = 0;
        int r;

        if (!shm_reserve(j, exr_encode_bound(img, opts)))
                return 0;
        r = exr_encode_into(img, opts, j->shm->map, j->shm->size, &len, err);
        if (r == -ENOSPC)
                return 0;
        if (r < 0)
                return r;
        j->res.shared = true;
        j->res.image_len = len;
        return 1;
}

static int encode_with_settings(struct job *j, const struct image *img, struct exr_buffer *ret,
                                uint64_t *ret_clamped, struct core_error *err)
{
        struct exr_header_attr attrs[RENDER_EXR_ATTRS];
        struct exr_write_options opts = j->r.exr;
        char strbuf[2048];
        int r;

        opts.attrs = attrs;
        opts.threads = j->r.req.threads; /* render_threads encode compressed chunks too */
        /* Half output: the clamped values are counted by the packer as it
         * converts (not by a second pass over every layer after the encode). */
        opts.half_clamped = ret_clamped;
        opts.attr_count = render_exr_attributes(&j->r.req, &j->res.report, attrs, RENDER_EXR_ATTRS,
                                                strbuf, sizeof(strbuf));
        if (j->shm_claim && opts.compression == EXR_OUT_COMPRESSION_NONE) {
                r = encode_shared(j, img, &opts, err);
                if (r != 0)
                        return r < 0 ? r : 0;
        }
        r = exr_encode_buffer(img, &opts, ret, err);
        /* A compressed file's size is known only now: one of more than a
         * chunk is copied into the shared buffer (one copy, where the
         * socket takes two); a smaller one goes in chunks, cheaply. */
        if (r == 0 && j->shm_claim && ret->len > j->srv->cfg.image_chunk_bytes && shm_reserve(j, ret->len)) {
                memcpy(j->shm->map, ret->data, ret->len);
                j->res.shared = true;
                j->res.image_len = ret->len;
                exr_buffer_release(ret);
        }
        return r;
}

void preview_frame_free(struct preview_frame *f)
{
        if (f) {
                free(f->data);
                free(f);
        }
}

/* Hands a frame to the loop: it replaces one the loop has not taken yet
 * (the client reads slowly; frames_dropped). */
static void post_preview(struct job *j, struct preview_frame *f)
{
        struct preview_frame *old;

        pthread_mutex_lock(&j->preview_lock);
        old = j->preview;
        j->preview = f;
        if (old)
                j->frames_dropped++;
        pthread_mutex_unlock(&j->preview_lock);
        preview_frame_free(old);
        sched_wake(&j->srv->sched);
}

static void encode_preview(struct job *j, const struct image *img, const struct job_pass *p, uint32_t seq,
                           bool final, uint64_t usec)
{
        struct core_error err = { 0 };
        struct preview_frame *f = calloc(1, sizeof(*f));
        void *buf = NULL;
        size_t len = 0;

        if (!f)
                return;
        if (preview_png_encode(img, PREVIEW_PNG_LEVEL, &buf, &len, &err) < 0) {
                log_warning("request %llu: preview not encoded: %s", (unsigned long long)j->request_id, err.msg);
                free(f);
                return;
        }
        f->sequence = seq;
        f->spp = p->spp;
        f->width = img->width;
        f->height = img->height;
        f->scale = p->scale;
        f->final = final;
        f->render_usec = usec;
        f->data = buf;
        f->len = len;
        post_preview(j, f);
}

/* The passes of a progressive render (PROTOCOL.md "Progressive frames"),
 * each a complete render_run; the last one is the request itself, so the
 * result is bit-identical to a render without progressive. On success
 * *ret_img is the last pass's image. */
static int render_progressive(struct job *j, const struct scene *sc, struct image **ret_img,
                              struct core_error *err)
{
        const struct job_progressive *g = &j->r.prog;
        uint64_t t0 = loop_now_usec(), last_frame = 0;
        double budget = j->r.time_budget_s;
        uint32_t seq = 0;
        int r = 0;

        for (uint32_t i = 0; i < g->n_passes && r == 0; i++) {
                const struct job_pass *p = &g->passes[i];
                struct render_request req = j->r.req;
                struct render_hooks hooks = {
                        .progress = on_progress,
                        .userdata = j,
                        .cancel = &j->cancel,
                };
                bool final = i + 1 == g->n_passes;
                struct image *img = NULL;
                double left = budget - (double)(loop_now_usec() - t0) * 1e-6;
                uint64_t now;

                if (left <= 0)
                        return -ETIMEDOUT;
                hooks.time_budget_s = left;
                req.spp = p->spp;
                if (p->scale > 1) {
                        req.camera.width = (req.camera.width + p->scale - 1) / p->scale;
                        req.camera.height = (req.camera.height + p->scale - 1) / p->scale;
                }
                atomic_store(&j->tiles_done, 0);
                r = render_run(sc, &req, &hooks, &img, &j->res.report, err);
                if (r < 0)
                        break;
                now = loop_now_usec();
                if (final || g->every_ms == 0 || seq == 0 || now - last_frame >= (uint64_t)g->every_ms * 1000) {
                        encode_preview(j, img, p, ++seq, final, now - t0);
                        last_frame = now;
                }
                if (final)
                        *ret_img = img;
                else
                        image_free(img);
                /* Cancelled while encoding: stop before the next pass. */
                if (!final && atomic_load(&j->cancel))
                        r = -ECANCELED;
        }
        return r;
}

static void run_render(struct job *j)
{
        struct core_error err = { 0 };
        struct scene *own = NULL;
        const struct scene *sc = j->scene;
        struct image *img = NULL, *img_b = NULL;
        uint64_t t0;
        struct exr_buffer out = { 0 };
        int r = 0;

        bool over_budget = false;

        if (!sc) {
                t0 = loop_now_usec();
                r = build_scene(j->upload, &j->srv->cfg, j->srv->dev, &own, &over_budget, &err);
                j->res.scene_usec = loop_now_usec() - t0;
                sc = own;
        }
        /* The request in the scene's coordinates (inline scenes: known only now). */
        if (r == 0)
                job_rebase(&j->r, scene_get_stats(sc)->origin);
        if (r == 0 && j->kind == JOB_COMPARE) {
                r = render_once(j, sc, &img, &j->res.report, &j->res.usec_a, &err);
                if (r == 0) {
                        set_shading(&j->r, j->r.evaluator_b, j->r.normalization_b);
                        atomic_store(&j->tiles_done, 0);
                        r = render_once(j, sc, &img_b, &j->res.report_b, &j->res.usec_b, &err);
                }
                if (r == 0)
                        job_compare_images(img, img_b, &j->res.rmse, &j->res.max_abs,
                                           &j->res.psnr_db);
        } else if (r == 0) {
                if (j->r.prog.on) {
                        t0 = loop_now_usec();
                        r = render_progressive(j, sc, &img, &err);
                        j->res.render_usec = loop_now_usec() - t0;
                } else {
                        r = render_once(j, sc, &img, &j->res.report, &j->res.render_usec, &err);
                }
                /* A progressive render with no_image: the previews are all
                 * the client wants, the EXR is not even encoded. */
                if (r == 0 && j->r.prog.on && j->r.no_image) {
                        j->res.width = img->width;
                        j->res.height = img->height;
                } else if (r == 0) {
                        t0 = loop_now_usec();
                        r = encode_with_settings(j, img, &out, &j->res.half_clamped, &err);
                        j->res.encode_usec = loop_now_usec() - t0;
                }
                if (r == 0 && !j->res.shared) {
                        j->res.image = out.data;
                        j->res.image_len = out.len;
                        j->res.image_cap = out.cap;
                }
                if (r == 0) {
                        j->res.width = img->width;
                        j->res.height = img->height;
                }
        }
        if (r < 0)
                set_result_error(j, r, &err);
        if (r < 0 && over_budget) /* an inline scene: the same budget as an upload's */
                snprintf(j->res.field, sizeof(j->res.field), "cache_budget_mb");
        image_free(img);
        image_free(img_b);
        if (own)
                scene_free(own);
}

void job_run(struct job *j)
{
        j->t_start = loop_now_usec();
        if (atomic_load(&j->cancel)) {
                set_result_error(j, -ECANCELED, NULL);
        } else if (j->kind == JOB_BUILD) {
                run_build(j);
        } else {
                run_render(j);
        }
        j->t_end = loop_now_usec();
}
