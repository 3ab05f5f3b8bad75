/* The render plan: validation of a request against a scene and the
 * decisions that make the renderer do only what the scene requires. */
#include <errno.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "render_priv.h"

static const char *const integrator_names[] = { "direct", "path" };

const char *render_integrator_name(enum render_integrator i)
{
        return (unsigned)i <= RENDER_INTEGRATOR_PATH ? integrator_names[i] : "unknown";
}

void render_limits_default(struct render_limits *l)
{
        l->max_width = 16384;
        l->max_height = 16384;
        l->max_pixels = 64ull << 20;
        l->max_spp = 65536;
        l->max_depth = 64;
        l->max_lights = RENDER_MAX_LIGHTS;
        l->max_materials = RENDER_MAX_MATERIALS;
        l->max_threads = 256;
        l->max_clip_planes = RENDER_MAX_CLIP_PLANES;
        l->max_time_budget_s = 0;
        l->max_memory_bytes = 4ull << 30;
        l->max_layers = RENDER_DEFAULT_LAYERS;
}

void render_request_init(struct render_request *r)
{
        memset(r, 0, sizeof(*r));
        r->camera.projection = CAMERA_PINHOLE;
        r->camera.eye[2] = 5.0f;
        r->camera.up[1] = 1.0f;
        r->camera.fov_y_deg = 45.0f;
        r->camera.ortho_height = 2.0f;
        r->camera.width = 256;
        r->camera.height = 256;
        r->integrator = RENDER_INTEGRATOR_DIRECT;
        r->spp = 1;
        r->max_depth = 8;
        r->russian_roulette = true;
        r->layers = IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY);
        render_limits_default(&r->limits);
}

static int check_sampling(const struct render_request *r, struct core_error *err)
{
        const struct render_limits *l = &r->limits;

        if (r->integrator != RENDER_INTEGRATOR_DIRECT && r->integrator != RENDER_INTEGRATOR_PATH)
                return core_error_set(err, -EINVAL, "integrator: unknown value %d", (int)r->integrator);
        if (r->spp == 0 || r->spp > l->max_spp)
                return core_error_set(err, r->spp ? -E2BIG : -EINVAL, "spp: %u not in [1, max_spp %u]",
                                      r->spp, l->max_spp);
        if (r->integrator == RENDER_INTEGRATOR_PATH && (r->max_depth == 0 || r->max_depth > l->max_depth))
                return core_error_set(err, r->max_depth ? -E2BIG : -EINVAL,
                                      "max_depth: %u not in [1, max_depth limit %u]", r->max_depth, l->max_depth);
        if (r->threads > l->max_threads)
                return core_error_set(err, -E2BIG, "threads: %u exceeds max_threads %u", r->threads, l->max_threads);
        if (r->tile_size && (r->tile_size % 4 || r->tile_size < 4 || r->tile_size > 256))
                return core_error_set(err, -EINVAL, "tile_size: %u must be a multiple of 4 in [4, 256]", r->tile_size);
        if (r->layers & ~IMAGE_LAYERS_ALL)
                return core_error_set(err, -EINVAL, "layers: unknown bits 0x%x", r->layers & ~IMAGE_LAYERS_ALL);
        for (unsigned k = 0; k < 3; k++) {
                if (!isfinite(r->ambient[k]) || r->ambient[k] < 0)
                        return core_error_set(err, -EINVAL, "ambient[%u]: must be finite and >= 0", k);
        }
        if (l->max_layers == 0 || l->max_layers > RENDER_MAX_LAYERS)
                return core_error_set(err, -EINVAL, "limits.max_layers: %u not in [1, %u]", l->max_layers,
                                      RENDER_MAX_LAYERS);
        if (l->max_time_budget_s < 0 || !isfinite(l->max_time_budget_s))
                return core_error_set(err, -EINVAL, "limits.max_time_budget_s: must be finite and >= 0");
        return 0;
}

static int plan_lights(struct render_ctx *ctx, struct core_error *err)
{
        const struct render_request *r = ctx->req;
        struct render_plan *p = &ctx->plan;

        if (r->light_count > r->limits.max_lights || r->light_count > RENDER_MAX_LIGHTS)
                return core_error_set(err, -E2BIG, "lights: %u exceed max_lights %u", r->light_count,
                                      r->limits.max_lights < RENDER_MAX_LIGHTS ? r->limits.max_lights : RENDER_MAX_LIGHTS);
        if (r->light_count && !r->lights)
                return core_error_set(err, -EINVAL, "lights: NULL with light_count %u", r->light_count);
        for (uint32_t i = 0; i < r->light_count; i++) {
                struct light *l = &ctx->lights[i];
                int rc = light_init(&r->lights[i], l, err);

                if (rc < 0)
                        return core_error_prefix(err, "lights[%u]", i);
                p->lights[i].type = l->type;
                p->lights[i].delta = l->type != LIGHT_RECT && l->type != LIGHT_ENVIRONMENT;
                /* A light of zero power needs no shadow ray at all. */
                p->lights[i].shadow_rays = l->shadows && (l->rgb[0] > 0 || l->rgb[1] > 0 || l->rgb[2] > 0);
                p->shadow_light_count += p->lights[i].shadow_rays;
                /* A light without shadows is reached by light sampling alone. */
                if (r->integrator == RENDER_INTEGRATOR_PATH && !p->lights[i].delta && p->lights[i].shadow_rays)
                        p->mis_lights = true;
                if (l->type == LIGHT_ENVIRONMENT) {
                        p->environment = true;
                        ctx->has_env = true;
                        for (unsigned k = 0; k < 3; k++)
                                ctx->env[k] += l->rgb[k];
                }
        }
        p->light_count = r->light_count;
        return 0;
}

static int plan_materials(struct render_ctx *ctx, struct core_error *err)
{
        const struct render_request *r = ctx->req;
        const struct scene *s = ctx->scene;
        struct render_plan *p = &ctx->plan;

        if (r->material_count > r->limits.max_materials || r->material_count > RENDER_MAX_MATERIALS)
                return core_error_set(err, -E2BIG, "materials: %u exceed max_materials %u", r->material_count,
                                      r->limits.max_materials);
        if (r->material_count && !r->materials)
                return core_error_set(err, -EINVAL, "materials: NULL with material_count %u", r->material_count);
        for (uint32_t g = 0; g < s->geom_count; g++) {
                const struct scene_geom *sg = &s->geoms[g];

                if (sg->material >= r->material_count)
                        return core_error_set(err, -EINVAL, "%s[%u].material: slot %u but %u materials",
                                              sg->kind == SCENE_GEOM_TRIANGLES ? "meshes" : "sphere_sets",
                                              sg->source, sg->material, r->material_count);
                p->materials[sg->material].used = true;
        }
        /* With clipping, slots material_count + m hold the caps' materials
         * (render_clip.c). */
        ctx->mats = calloc((r->material_count ? r->material_count : 1) *
                                   (r->clip_plane_count || r->clip_box ? 2 : 1),
                           sizeof(*ctx->mats));
        if (!ctx->mats)
                return core_error_set(err, -ENOMEM, "materials: out of memory");
        p->material_count = r->material_count;
        for (uint32_t i = 0; i < r->material_count; i++) {
                struct render_plan_material *pm = &p->materials[i];

                if (brdf_material_init(&ctx->mats[i], &r->materials[i], err) < 0)
                        return core_error_prefix(err, "materials[%u]", i);
                pm->diffuse = ctx->mats[i].has_diffuse;
                pm->specular = ctx->mats[i].has_specular;
                pm->model = (int)r->materials[i].model;
                pm->evaluator = (int)r->materials[i].evaluator;
                pm->normalization = (int)r->materials[i].normalization;
                pm->n = r->materials[i].n;
                pm->opacity = 1.0f;
                if (r->opacity) {
                        float a = r->opacity[i];

                        /* (!(a >= 0) also catches NaN) */
                        if (!(a >= 0.0f) || !(a <= 1.0f))
                                return core_error_set(err, -EINVAL, "materials[%u].opacity: must be in [0, 1], got %g",
                                                      i, (double)a);
                        pm->opacity = a;
                }
                if (!pm->used)
                        continue;
                p->materials_used++;
                p->translucent_materials += pm->opacity < 1.0f;
                if (pm->specular) {
                        p->specular_materials++;
                        /* Kernels exist only for the lobes the scene uses. */
                        p->model_mask |= 1u << pm->model;
                        p->evaluator_mask |= 1u << pm->evaluator;
                }
        }
        p->max_layers = r->limits.max_layers;
        /* Model only what the scene requires: all-opaque renders keep no
         * opacity table and take the opaque code paths unchanged. */
        if (p->translucent_materials == 0)
                return 0;
        ctx->opacity = malloc((r->material_count ? r->material_count : 1) * sizeof(float));
        if (!ctx->opacity)
                return core_error_set(err, -ENOMEM, "materials: out of memory");
        for (uint32_t i = 0; i < r->material_count; i++)
                ctx->opacity[i] = p->materials[i].opacity;
        return 0;
}

/* The specular directional albedo table of a lobe (ks = 1) depends on
 * the lobe alone (model, evaluator, normalization, n; kd and ks only
 * scale it), and its 65 quadratures cost more than shading a 1024x1024
 * frame's albedo layer. The last ALBEDO_CACHE_SLOTS lobes' tables are
 * kept process-wide (like image.c's layer cache), so a repeated render
 * with the albedo layer computes nothing: the same values, bit for bit. */
#define ALBEDO_CACHE_SLOTS 16

struct albedo_entry {
        bool used;
        enum brdf_model model;
        enum brdf_evaluator evaluator;
        enum brdf_normalization normalization;
        double n;
        double a[ALBEDO_TABLE_N];
};

static struct {
        pthread_mutex_t lock;
        unsigned next;
        struct albedo_entry e[ALBEDO_CACHE_SLOTS];
} albedo_cache = { .lock = PTHREAD_MUTEX_INITIALIZER };

static bool albedo_key_eq(const struct albedo_entry *e, const struct brdf_params *p)
{
        return e->used && e->model == p->model && e->evaluator == p->evaluator &&
               e->normalization == p->normalization && e->n == p->n;
}

/* a[i]: specular albedo of bm at cos_o = i / (ALBEDO_TABLE_N - 1). */
static void specular_albedo_table(const struct brdf_material *bm, double a[ALBEDO_TABLE_N])
{
        struct albedo_entry e = { .used = true, .model = bm->p.model, .evaluator = bm->p.evaluator,
                                  .normalization = bm->p.normalization, .n = bm->p.n };
        bool found = false;

        pthread_mutex_lock(&albedo_cache.lock);
        for (unsigned i = 0; i < ALBEDO_CACHE_SLOTS && !found; i++) {
                if (albedo_key_eq(&albedo_cache.e[i], &bm->p)) {
                        memcpy(a, albedo_cache.e[i].a, sizeof(e.a));
                        found = true;
                }
        }
        pthread_mutex_unlock(&albedo_cache.lock);
        if (found)
                return;
        for (unsigned i = 0; i < ALBEDO_TABLE_N; i++) {
                double c = (double)i / (ALBEDO_TABLE_N - 1);

                e.a[i] = c > 0 ? brdf_albedo_specular(bm, c) : 0.0;
        }
        memcpy(a, e.a, sizeof(e.a));
        pthread_mutex_lock(&albedo_cache.lock);
        albedo_cache.e[albedo_cache.next] = e;
        albedo_cache.next = (albedo_cache.next + 1) % ALBEDO_CACHE_SLOTS;
        pthread_mutex_unlock(&albedo_cache.lock);
}

/* Albedo AOV: kd + ks * specular directional albedo, tabulated once per
 * used material by the BRDF core's quadrature (only when asked for). */
static int build_albedo(struct render_ctx *ctx, struct core_error *err)
{
        uint32_t n = ctx->plan.material_count, slots = ctx->plan.clip ? 2 * n : n;

        ctx->albedo = calloc((size_t)(slots ? slots : 1) * ALBEDO_TABLE_N * 3, sizeof(float));
        if (!ctx->albedo)
                return core_error_set(err, -ENOMEM, "albedo layer: out of memory");
        for (uint32_t m = 0; m < slots; m++) {
                const struct brdf_material *bm = &ctx->mats[m];

                double spec[ALBEDO_TABLE_N] = { 0 };

                if (!ctx->plan.materials[m % (n ? n : 1)].used)
                        continue;
                if (bm->has_specular)
                        specular_albedo_table(bm, spec);
                for (unsigned i = 0; i < ALBEDO_TABLE_N; i++) {
                        double a = spec[i];

                        for (unsigned k = 0; k < 3; k++)
                                ctx->albedo[((size_t)m * ALBEDO_TABLE_N + i) * 3 + k] =
                                        (float)(bm->p.kd[k] + bm->p.ks[k] * a);
                }
        }
        return 0;
}

static unsigned online_cpus(void)
{
        long n = sysconf(_SC_NPROCESSORS_ONLN);

        return n > 0 ? (unsigned)n : 1;
}

/* The tile side when the request leaves it to us. Every tile costs a
 * fetch of the tile counter, which waits for the worker's streaming
 * stores of the previous tile to drain, plus its set-up and strip
 * flushes: a direct render at 1 spp in 16x16 tiles spent more on that than
 * on shading its AOV layers (femur, docs/render.md view, 512x512, 1
 * thread: all layers 2.97-3.00 ms a frame in 16x16 tiles, 2.54 in 64x64;
 * beauty 2.27-2.29 against 2.10-2.12). So a direct render takes the
 * largest of 64, 32 and 16 for which a tile holds at most 4096 samples
 * (cancellation, budgets and progress stay as fine-grained as a 64x64
 * tile at 1 spp) and the frame still has at least 8 tiles per worker
 * (load balance). The path integrator keeps 16: its samples cost tens
 * of times more. The image is the same whatever the tiles (tested). */
static uint32_t default_tile_size(const struct render_request *r, const struct render_plan *p)
{
        if (r->integrator != RENDER_INTEGRATOR_DIRECT)
                return 16;
        for (uint32_t side = 64; side > 16; side /= 2) {
                uint64_t tiles = (uint64_t)((p->width + side - 1) / side) * ((p->height + side - 1) / side);

                if ((uint64_t)side * side * p->spp <= 4096 && tiles >= 8ull * p->threads)
                        return side;
        }
        return 16;
}


static void plan_frame(struct render_ctx *ctx)
{
        const struct render_request *r = ctx->req;
        const struct scene *s = ctx->scene;
        struct render_plan *p = &ctx->plan;
        const struct camera_desc *c = &r->camera;

        p->integrator = r->integrator;
        p->projection = c->projection;
        p->full_width = c->width;
        p->full_height = c->height;
        p->x0 = c->crop ? c->crop_x0 : 0;
        p->y0 = c->crop ? c->crop_y0 : 0;
        p->width = (c->crop ? c->crop_x1 : c->width) - p->x0;
        p->height = (c->crop ? c->crop_y1 : c->height) - p->y0;
        p->spp = r->spp;
        p->max_depth = r->integrator == RENDER_INTEGRATOR_PATH ? r->max_depth : 1;
        p->russian_roulette = r->integrator == RENDER_INTEGRATOR_PATH && r->russian_roulette;
        p->threads = r->threads ? r->threads : online_cpus();
        if (p->threads > r->limits.max_threads)
                p->threads = r->limits.max_threads;
        p->tile_size = r->tile_size ? r->tile_size : default_tile_size(r, p);
        ctx->tiles_x = (p->width + p->tile_size - 1) / p->tile_size;
        ctx->tiles_y = (p->height + p->tile_size - 1) / p->tile_size;
        p->tiles = ctx->tiles_x * ctx->tiles_y;
        if (p->threads > p->tiles)
                p->threads = p->tiles;
        p->layers = r->layers | IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY);
        /* Coherent primary rays in 4x4 packets (the path tracer's camera
         * rays too; its later rays diverge and go one by one). */
        p->packet_width = render_device_packet_width(s->dev);
        p->packets = !r->no_packets && p->packet_width >= 16;
        if (!p->packets)
                p->packet_width = 1;
        else
                p->packet_width = 16;
        p->triangles = s->stats.triangles > 0;
        p->spheres = s->stats.spheres > 0;
        p->smooth_normals = s->stats.smooth_meshes > 0;
        p->vertex_colors = s->stats.colored_meshes > 0;
        p->ambient = r->integrator == RENDER_INTEGRATOR_DIRECT &&
                     (r->ambient[0] > 0 || r->ambient[1] > 0 || r->ambient[2] > 0);
        p->memory_bytes = image_memory_estimate(p->width, p->height, p->layers) +
                          (uint64_t)p->threads * 64 * 1024 +
                          ((p->layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)) ?
                                   (uint64_t)r->material_count * ALBEDO_TABLE_N * 12 *
                                           (r->clip_plane_count || r->clip_box ? 2 : 1) : 0);
}

int render_ctx_init(struct render_ctx *ctx, const struct scene *scene, const struct render_request *req,
                    struct core_error *err)
{
        int r;

        memset(ctx, 0, sizeof(*ctx));
#ifdef CAMERA_HAVE_PACKET16
        ctx->avx512 = cpu_avx512f();
#endif
        ctx->scene = scene;
        ctx->req = req;
        if (!scene || !req)
                return core_error_set(err, -EINVAL, "render: NULL scene or request");
        r = check_sampling(req, err);
        if (r == 0)
                r = camera_init(&req->camera, &req->limits, &ctx->cam, err);
        if (r < 0)
                return r;
        plan_frame(ctx);
        if (ctx->plan.memory_bytes > req->limits.max_memory_bytes)
                return core_error_set(err, -E2BIG, "render: needs %llu bytes, exceeds max_memory_bytes %llu",
                                      (unsigned long long)ctx->plan.memory_bytes,
                                      (unsigned long long)req->limits.max_memory_bytes);
        r = plan_lights(ctx, err);
        if (r == 0)
                r = plan_materials(ctx, err);
        if (r == 0)
                r = render_clip_plan(ctx, err);
        if (r == 0 && (ctx->plan.layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)))
                r = build_albedo(ctx, err);
        return r;
}

void render_ctx_release(struct render_ctx *ctx)
{
        scene_free(ctx->variant);
        ctx->variant = NULL;
        scene_subscenes_free(ctx->subs);
        ctx->subs = NULL;
        free(ctx->mats);
        free(ctx->albedo);
        free(ctx->opacity);
        ctx->opacity = NULL;
        ctx->mats = NULL;
        ctx->albedo = NULL;
}

int render_plan_build(const struct scene *scene, const struct render_request *req,
                      struct render_plan *ret, struct core_error *err)
{
        struct render_ctx *ctx = malloc(sizeof(*ctx));
        int r;

        if (!ctx)
                return core_error_set(err, -ENOMEM, "render plan: out of memory");
        r = render_ctx_init(ctx, scene, req, err);
        if (r == 0)
                *ret = ctx->plan;
        render_ctx_release(ctx);
        free(ctx);
        return r;
}

/* --- formatting ----------------------------------------------------------------- */

struct outbuf {
        char *buf;
        size_t len, used;
};

__attribute__((format(printf, 2, 3))) static void out(struct outbuf *o, const char *fmt, ...)
{
        va_list ap;
        int n;

        va_start(ap, fmt);
        n = vsnprintf(o->used < o->len ? o->buf + o->used : NULL,
                      o->used < o->len ? o->len - o->used : 0, fmt, ap);
        va_end(ap);
        if (n > 0)
                o->used += (size_t)n;
}

static void format_mask(struct outbuf *o, uint32_t mask, unsigned count, const char *(*name)(unsigned))
{
        bool first = true;

        for (unsigned i = 0; i < count; i++) {
                if (mask & (1u << i)) {
                        out(o, "%s%s", first ? "" : ",", name(i));
                        first = false;
                }
        }
        if (first)
                out(o, "none");
}

static const char *model_name_u(unsigned i)
{
        return brdf_model_name((enum brdf_model)i);
}

static const char *evaluator_name_u(unsigned i)
{
        return brdf_evaluator_name((enum brdf_evaluator)i);
}

static const char *layer_name_u(unsigned i)
{
        return image_layer_name((enum image_layer)i);
}

static void format_materials(struct outbuf *o, const struct render_plan *p)
{
        for (uint32_t i = 0; i < p->material_count; i++) {
                const struct render_plan_material *m = &p->materials[i];
                const char *mn = brdf_model_name((enum brdf_model)m->model);
                const char *en = brdf_evaluator_name((enum brdf_evaluator)m->evaluator);
                const char *zn = brdf_normalization_name((enum brdf_normalization)m->normalization);

                if (!m->used) {
                        out(o, "material[%u]: unused\n", i);
                        continue;
                }
                out(o, "material[%u]: diffuse=%s specular=", i, m->diffuse ? "yes" : "no");
                if (m->specular)
                        out(o, "%s/%s/%s n=%g", mn ? mn : "?", en ? en : "?", zn ? zn : "?", m->n);
                else
                        out(o, "none");
                if (m->opacity < 1.0f)
                        out(o, " opacity=%g", (double)m->opacity);
                out(o, "\n");
        }
}

size_t render_plan_format(const struct render_plan *p, char *buf, size_t len)
{
        struct outbuf o = { buf, len, 0 };

        if (buf && len)
                buf[0] = '\0';
        out(&o, "integrator: %s", render_integrator_name(p->integrator));
        if (p->integrator == RENDER_INTEGRATOR_PATH)
                out(&o, " max_depth=%u russian_roulette=%s mis=%s", p->max_depth, p->russian_roulette ? "on" : "off",
                    p->mis_lights ? "yes" : "no");
        out(&o, "\ncamera: %s %ux%u window %ux%u+%u+%u spp=%u\n",
            p->projection == CAMERA_PINHOLE ? "pinhole" : "orthographic", p->full_width, p->full_height,
            p->width, p->height, p->x0, p->y0, p->spp);
        out(&o, "geometry: triangles=%s spheres=%s smooth_normals=%s vertex_colors=%s\n", p->triangles ? "yes" : "no",
            p->spheres ? "yes" : "no", p->smooth_normals ? "yes" : "no", p->vertex_colors ? "yes" : "no");
        out(&o, "primary rays: %s\n", p->packets ? "packets of 16 (rtcIntersect16, 4x4 blocks)" : "single (rtcIntersect1)");
        out(&o, "workers: %u threads, %u tiles of %ux%u\n", p->threads, p->tiles, p->tile_size, p->tile_size);
        out(&o, "ambient: %s\n", p->ambient ? "yes" : "no");
        if (p->clip)
                out(&o, "clip: %u half-spaces, %s, caps\n", p->clip_planes,
                    p->clip_uniform ? "one set (ray interval clipped)" : "per material (cut hits rejected per hit)");
        if (p->clip_subscenes)
                out(&o, "clip: per-material sets through %u material sub-scenes\n", p->clip_subscenes);
        if (p->clip_variant)
                out(&o, "clip variant: %llu of %llu triangles culled (wholly on a removed side)\n",
                    (unsigned long long)p->clip_culled, (unsigned long long)p->clip_triangles);
        out(&o, "lights: %u, shadow rays for %u\n", p->light_count, p->shadow_light_count);
        for (uint32_t i = 0; i < p->light_count; i++)
                out(&o, "light[%u]: %s shadow_rays=%s\n", i, light_type_name(p->lights[i].type),
                    p->lights[i].shadow_rays ? "yes" : "no");
        out(&o, "materials: %u, used %u, with specular %u\n", p->material_count, p->materials_used,
            p->specular_materials);
        format_materials(&o, p);
        if (p->translucent_materials)
                out(&o, "translucent: %u materials, up to %u layers per ray (front to back, rtcIntersect past each hit)\n",
                    p->translucent_materials, p->max_layers);
        out(&o, "specular kernels: models=");
        format_mask(&o, p->model_mask, BRDF_MODEL_COUNT, model_name_u);
        out(&o, " evaluators=");
        format_mask(&o, p->evaluator_mask, BRDF_EVALUATOR_COUNT, evaluator_name_u);
        out(&o, "\nlayers: ");
        format_mask(&o, p->layers, IMAGE_LAYER_COUNT, layer_name_u);
        out(&o, "\nmemory: %llu bytes\n", (unsigned long long)p->memory_bytes);
        return o.used;
}
