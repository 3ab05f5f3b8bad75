/* The renderer: cameras, lights, render plan, `direct` and `path`
 * integrators over tiles on a worker pool.
 *
 * A render request is everything that is not geometry (the lighting
 * model): camera, lights, ambient term, materials per slot, integrator and
 * sampling settings, AOV layers, limits. Before tracing, render_run derives
 * a render plan from the scene and the request (which lights need shadow
 * rays, which materials have a specular lobe, which BRDF kernels, which AOV
 * buffers, which geometry types) and executes only that.
 *
 * Radiometry (all values linear, per color channel):
 *   point        intensity * color  [W/sr]; irradiance I cos / d^2
 *   spot         as point, times a smoothstep from the outer to the inner cone
 *   directional  intensity * color  = irradiance on a surface facing it
 *   rect         intensity * color  = emitted radiance, one-sided (u x v side)
 *   environment  intensity * color  = constant radiance from every direction
 * Outgoing radiance = f_r * irradiance with f_r from the BRDF core, plus
 * ambient * k_d in the direct integrator (the paper's I_a k_a with k_a = k_d).
 *
 * Determinism: every sample's random numbers come from (seed, pixel, sample,
 * dimension), so an image depends on the seed only, never on the thread
 * count or the tile order. */
#ifndef BRDFD_CORE_RENDER_H
#define BRDFD_CORE_RENDER_H

#include <stdatomic.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "error.h"
#include "exr.h"
#include "image.h"
#include "scene.h"

struct brdf_params; /* brdf.h */

/* --- camera ------------------------------------------------------------------ */

enum camera_projection {
        CAMERA_PINHOLE,
        CAMERA_ORTHOGRAPHIC,
};

struct camera_desc {
        enum camera_projection projection;
        float eye[3], target[3], up[3]; /* look-at */
        float fov_y_deg;                /* pinhole: vertical field of view, (0, 180) */
        float ortho_height;             /* orthographic: world height of the frame, > 0 */
        uint32_t width, height;         /* full frame in pixels */
        bool crop;                      /* render only [crop_x0, crop_x1) x [crop_y0, crop_y1) */
        uint32_t crop_x0, crop_y0, crop_x1, crop_y1;
};

/* --- lights -------------------------------------------------------------------- */

enum light_type {
        LIGHT_POINT,
        LIGHT_DIRECTIONAL,
        LIGHT_SPOT,
        LIGHT_RECT,
        LIGHT_ENVIRONMENT,
        LIGHT_TYPE_COUNT,
};

struct light_desc {
        enum light_type type;
        float color[3];
        float intensity;
        bool casts_shadows;
        float position[3];   /* point, spot; rect: one corner */
        float direction[3];  /* directional, spot: the direction light travels */
        float spot_inner_deg, spot_outer_deg; /* spot: cone half-angles, inner <= outer < 90 */
        float rect_u[3], rect_v[3];           /* rect: edges from the corner; emits towards u x v */
};

const char *light_type_name(enum light_type t);

/* --- request ---------------------------------------------------------------------- */

enum render_integrator {
        RENDER_INTEGRATOR_DIRECT, /* ambient + per light diffuse + specular (+ shadow rays) */
        RENDER_INTEGRATOR_PATH,   /* path tracing: next-event estimation + MIS */
};

const char *render_integrator_name(enum render_integrator i);

struct render_limits {
        uint32_t max_width, max_height;
        uint64_t max_pixels;
        uint32_t max_spp;
        uint32_t max_depth;
        uint32_t max_lights;
        uint32_t max_materials;
        uint32_t max_threads;
        uint32_t max_clip_planes;  /* at most RENDER_MAX_CLIP_PLANES */
        double max_time_budget_s;  /* 0: no limit */
        uint64_t max_memory_bytes; /* image + per-thread buffers */
        /* Translucent surfaces one ray composites (camera rays and path
         * continuations: the next surface takes the remaining weight as if
         * opaque; shadow rays: blocked past them). Counted in
         * render_report.layers_truncated. 1 .. RENDER_MAX_LAYERS. */
        uint32_t max_layers;
};

void render_limits_default(struct render_limits *limits);

#define RENDER_MAX_LIGHTS 64
#define RENDER_MAX_MATERIALS 256
#define RENDER_MAX_LAYERS 256
#define RENDER_DEFAULT_LAYERS 16
#define RENDER_MAX_CLIP_PLANES 6
#define RENDER_MATERIAL_WORDS (RENDER_MAX_MATERIALS / 64)

/* Clipping (world space). A plane removes the open half-space its normal
 * points into: x is cut away where normal . (x - point) > 0. A box keeps
 * what is inside [min, max] (faces included) and removes the rest. Each
 * applies only to the material slots whose bit is set in `materials`
 * (bit m of word m / 64). Where a plane cuts a closed mesh the cut is
 * capped: the cross-section is drawn as a Lambertian surface of the
 * material's cap colour with the plane's normal (render_clip.h). */
struct render_clip_plane {
        float point[3];
        float normal[3];   /* any non-zero length; towards the removed side */
        uint64_t materials[RENDER_MATERIAL_WORDS];
};

struct render_clip_box {
        float min[3], max[3]; /* min <= max per axis */
        uint64_t materials[RENDER_MATERIAL_WORDS];
};

struct render_request {
        struct camera_desc camera;
        const struct light_desc *lights;
        uint32_t light_count;
        float ambient[3];                    /* direct integrator only */
        const struct brdf_params *materials; /* indexed by mesh/sphere material slot */
        uint32_t material_count;
        /* Opacity per material slot, material_count values in [0, 1]; NULL
         * (or every used slot 1): all opaque, and the renderer takes the
         * opaque code path unchanged. A ray continues through a surface of
         * opacity a with weight 1 - a (no refraction). */
        const float *opacity;
        enum render_integrator integrator;
        uint32_t spp;                        /* samples per pixel, >= 1 */
        uint32_t max_depth;                  /* path: bounces, >= 1 */
        bool russian_roulette;               /* path: after 3 bounces */
        uint64_t seed;
        uint32_t threads;                    /* 0: all online CPUs */
        uint32_t tile_size;                  /* 0: chosen by the plan (render_plan.c default_tile_size); a multiple of 4 in [4, 256] */
        uint32_t layers;                     /* IMAGE_LAYER_BIT()s; beauty always */
        bool no_packets;                     /* force rtcIntersect1 for primary rays (benchmarks) */
        const struct render_clip_plane *clip_planes; /* clip_plane_count of them */
        uint32_t clip_plane_count;
        const struct render_clip_box *clip_box;      /* NULL: no box */
        /* Cap colour per material slot (3 floats each, in [0, 1]) or NULL:
         * every cap takes its material's kd. */
        const float *cap_colors;
        struct render_limits limits;
};

/* Defaults: pinhole 45 deg 256x256 looking down -z, no lights, direct, 1 spp,
 * max_depth 8, russian roulette on, seed 0, all threads, beauty only,
 * default limits. */
void render_request_init(struct render_request *req);

/* --- plan -------------------------------------------------------------------------- */

struct render_plan_material {
        bool used;          /* some geometry of the scene names this slot */
        bool diffuse;       /* kd != 0 */
        bool specular;      /* ks != 0: specular kernel runs */
        int model;          /* enum brdf_model */
        int evaluator;      /* enum brdf_evaluator */
        int normalization;  /* enum brdf_normalization */
        double n;
        float opacity;      /* 1 = opaque */
};

struct render_plan_light {
        enum light_type type;
        bool shadow_rays;   /* casts_shadows and a shadow ray can be blocked */
        bool delta;         /* point/directional/spot: not hit by rays */
};

struct render_plan {
        enum render_integrator integrator;
        enum camera_projection projection;
        uint32_t full_width, full_height;
        uint32_t x0, y0, width, height;     /* rendered window */
        uint32_t spp, max_depth;
        bool russian_roulette;
        uint32_t threads, tile_size, tiles;
        uint32_t layers;                    /* AOV buffers allocated */
        bool packets;                       /* primary rays in packets */
        unsigned packet_width;              /* 16 (rtcIntersect16 on 4x4 blocks), 8, 4, or 1 */
        bool triangles, spheres, smooth_normals; /* geometry types present */
        bool vertex_colors;                 /* a mesh has per-vertex colours (multiply kd) */
        bool clip;                          /* some used material is clipped (render_clip.h) */
        bool clip_uniform;                  /* every used material is clipped alike: the ray
                                               interval is clipped, no re-launch */
        uint32_t clip_planes;               /* half-spaces: planes + 6 for a box */
        bool clip_variant;                  /* per-material sets traced on the scene's clip variant
                                               (render_clip.h render_clip_variant; set by render_run) */
        uint64_t clip_culled, clip_triangles; /* clip_variant: triangles left out of its BVH, of all */
        uint32_t clip_subscenes;            /* per-material sets traced through the scene's material
                                               sub-scenes (render_clip.h): how many, else 0 */
        bool ambient;                       /* ambient term evaluated */
        uint32_t light_count, shadow_light_count;
        bool environment;                   /* an environment light exists */
        bool mis_lights;                    /* path: area/environment lights reached by both
                                               light and BRDF sampling (MIS) */
        struct render_plan_light lights[RENDER_MAX_LIGHTS];
        uint32_t material_count, materials_used, specular_materials;
        uint32_t translucent_materials;     /* used slots with opacity < 1: 0 = opaque path */
        uint32_t max_layers;
        struct render_plan_material materials[RENDER_MAX_MATERIALS];
        uint32_t model_mask, evaluator_mask; /* bits (1 << enum) of the kernels compiled in */
        uint64_t memory_bytes;              /* image + per-thread scratch */
};

/* Validates the request against the scene and its limits and derives the
 * plan. Errors name the field: "camera.width: 0 ...", "lights[2].intensity:
 * not finite", "materials[1].n: ...", "meshes[0].material: slot 3 but 2
 * materials". */
int render_plan_build(const struct scene *scene, const struct render_request *req,
                      struct render_plan *ret, struct core_error *err);
/* Multi-line text, snprintf semantics: returns the length it needs. */
size_t render_plan_format(const struct render_plan *plan, char *buf, size_t len);

/* --- running ------------------------------------------------------------------------- */

struct render_hooks {
        /* Called from worker threads (serialized by a mutex) after each tile. */
        void (*progress)(void *userdata, uint32_t tiles_done, uint32_t tiles_total);
        void *userdata;
        /* Set to non-zero by the caller to cancel: checked before every tile,
         * render_run then returns -ECANCELED. May be NULL. */
        const atomic_int *cancel;
        /* Wall-clock budget in seconds (0: none); exceeded -> -ETIMEDOUT. */
        double time_budget_s;
};

#define RENDER_PLAN_TEXT_MAX 4096

struct render_report {
        char plan_text[RENDER_PLAN_TEXT_MAX];
        double plan_seconds, trace_seconds, total_seconds;
        uint64_t primary_rays, shadow_rays, secondary_rays, rays_total;
        uint64_t samples;
        uint64_t nonfinite_samples;  /* NaN/Inf samples replaced by 0 */
        uint64_t layers_truncated;   /* rays that met more than max_layers translucent surfaces */
        uint64_t memory_bytes;       /* image + scratch actually allocated */
        uint32_t threads, tiles;
};

/* Renders. On success *ret_image holds the layers of the plan (free with
 * image_free). ret_report may be NULL; it is filled on failure too (partial
 * figures). hooks may be NULL. */
int render_run(const struct scene *scene, const struct render_request *req,
               const struct render_hooks *hooks, struct image **ret_image,
               struct render_report *ret_report, struct core_error *err);

/* EXR header attributes that describe a finished render, for
 * exr_write_options.attrs: brdfd.integrator, brdfd.model, brdfd.evaluator,
 * brdfd.normalization, brdfd.n (comma-separated, one per material slot),
 * brdfd.spp, brdfd.max_depth, brdfd.seed, brdfd.render_seconds, brdfd.rays,
 * brdfd.nonfinite_samples, brdfd.plan. String values live in strbuf (and
 * rep): keep both alive while the attributes are used. Returns how many
 * attributes were written to out (at most max; RENDER_EXR_ATTRS is enough). */
#define RENDER_EXR_ATTRS 12
size_t render_exr_attributes(const struct render_request *req, const struct render_report *rep,
                             struct exr_header_attr *out, size_t max, char *strbuf, size_t strbuf_len);

#endif
