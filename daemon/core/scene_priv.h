/* Scene internals shared by scene.c and the renderer (not for the daemon). */
#ifndef BRDFD_CORE_SCENE_PRIV_H
#define BRDFD_CORE_SCENE_PRIV_H

#include <pthread.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>

#include <embree3/rtcore.h>

#include "scene.h"

struct render_device {
        RTCDevice rtc;
        unsigned packet_width;
        char describe[256];
        /* Embree reports errors through a callback; the message of the
         * last one is kept here (under lock) for core_error. */
        pthread_mutex_t lock;
        char last_error[CORE_ERROR_MSG_MAX];
        /* Bytes Embree holds (memory monitor callback). */
        atomic_llong embree_bytes;
};

enum scene_geom_kind {
        SCENE_GEOM_TRIANGLES,
        SCENE_GEOM_SPHERES,
};

/* One Embree geometry, indexed by its geomID. */
struct scene_geom {
        enum scene_geom_kind kind;
        uint32_t material;
        uint32_t source;         /* index in desc.meshes or desc.sphere_sets */
        const uint32_t *indices; /* triangles: kept (compacted) indices */
        const float *positions;  /* triangles: Embree's vertex buffer (shadow-terminator offset) */
        float *normals;          /* triangles: unit per-vertex normals or NULL */
        float *colors;           /* triangles: r g b in [0, 1] per vertex, or NULL */
        uint32_t prim_count;
        uint32_t vertex_count;
};

struct scene {
        atomic_int refs;
        struct render_device *dev;
        RTCScene rtc;
        struct scene_geom *geoms;
        uint32_t geom_count;
        /* Distance scale for ray offsets (shadow and bounce rays start a
         * little off the surface to avoid self-intersection). */
        float ray_eps;
        struct scene_stats stats;
        enum scene_build_quality quality;
        /* Per-material clipping (render_clip.c clip_variant_get): the
         * culled copy of this scene for the last per-material clip state
         * rendered (one reference held here, NULL when none), the key it
         * was made for, under variant_lock. A variant borrows its base's
         * geoms array and vertex/index buffers (borrowed_geoms); it lives
         * no longer than the render that uses it and the base's cache, so
         * its base outlives it (render_run's caller holds the base). */
        pthread_mutex_t variant_lock;
        struct scene *variant;
        void *variant_key, *seen_key; /* seen_key: the last state rendered once, without a variant */
        size_t variant_key_len, seen_key_len;
        unsigned seen_count; /* renders of the seen_key state without a variant */
        bool borrowed_geoms;
        /* A variant: triangles culled (wholly on the removed side of one
         * of their material's half-spaces) and kept, per its key. */
        uint64_t variant_culled, variant_kept;
        /* Per-material sub-scenes (scene_material_subscenes): the last
         * grouping built (one reference held here), under variant_lock;
         * each immutable once published. */
        struct scene_subscenes *subs;
        /* The memory of the variant and the sub-scenes held here (their
         * measured bytes), changed under variant_lock, read by the
         * daemon's cache without it (scene_extra_bytes). */
        atomic_ullong extra_bytes;
};

/* One Embree scene per group of the scene's geometries whose material
 * slots have the same clip mask (the base scene's own RTCGeometry
 * objects, attached by the same geomID, so hits carry the IDs the
 * renderer looks everything up by). */
#define SCENE_SUBSCENES_MAX 16
struct scene_subscene {
        RTCScene rtc;
        uint32_t material;  /* a material slot of the group (they share the mask) */
        float lo[3], hi[3]; /* rtcGetSceneBounds */
};
struct scene_subscenes {
        atomic_int refs;
        uint32_t count;
        uint32_t *key;         /* per geometry: its sub-scene (the grouping) */
        uint64_t memory_bytes; /* what Embree allocated for them (device memory monitor), and ours */
        double build_seconds;
        struct scene_subscene s[SCENE_SUBSCENES_MAX];
};

/* The scene's sub-scenes for the grouping of its geometries by
 * mask[material slot] (equal masks, one group), built when the grouping
 * differs from the last one built (kept on the scene until it is freed
 * or another grouping is built: moving a clip plane keeps the grouping);
 * a new reference in *ret (scene_subscenes_free), NULL when there would
 * be more than SCENE_SUBSCENES_MAX groups, or when they are not built
 * yet and !may_build (the renderer then traces the whole scene). */
int scene_material_subscenes(const struct scene *s, const uint16_t *mask, bool may_build,
                             struct scene_subscenes **ret, struct core_error *err);
void scene_subscenes_free(struct scene_subscenes *ss);

/* The occlusion filter function of every geometry (render_opacity.c):
 * shadow transmittance through translucent surfaces for the rays traced
 * with the renderer's transmit context; any other ray's hit is accepted
 * untouched. */
void scene_occluded_filter(const struct RTCFilterFunctionNArguments *args);

/* The scene as a per-material clip state sees it (render_run, plan.clip
 * with per-material sets): count half-spaces n[i] . x > d[i] cut away,
 * mask[slot] the half-spaces of each material slot. Every triangle that
 * lies wholly on the removed side of one of its material's half-spaces
 * (by a margin, 1e-3 of the scene's extent) is left out of the BVH;
 * everything else keeps its geometry and primitive IDs, so the renderer's
 * per-hit clip tests stay the definition of what is kept and the images
 * are those of the full scene. Built on a clip state's request after
 * `after` earlier ones (SCENE_VARIANT_LAZY, e.g. after = 1: its second;
 * EAGER: its first; CACHED: never, only a cached variant is returned),
 * since a build costs about a frame's CPU or more (render-bench --section
 * clip): before that the requests of the state (the last state asked
 * for) are only counted, *ret = NULL, and the render traces the full
 * scene. Cached: one variant
 * per scene, the last built state's, reused while the key (the
 * half-spaces and each geometry's mask) is the same. A new reference in
 * *ret (scene_free). */
enum scene_variant_build {
        SCENE_VARIANT_LAZY,
        SCENE_VARIANT_EAGER,
        SCENE_VARIANT_CACHED,
};
int scene_clip_variant(const struct scene *s, uint32_t count, const float (*n)[3], const float *d,
                       const uint16_t *mask, enum scene_variant_build mode, unsigned after, struct scene **ret,
                       struct core_error *err);

#endif
