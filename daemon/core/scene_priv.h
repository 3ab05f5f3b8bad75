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
};

/* The occlusion filter function of every geometry (render_opacity.c):
 * shadow transmittance through translucent surfaces for the rays traced
 * with the renderer's transmit context; any other ray's hit is accepted
 * untouched. */
void scene_occluded_filter(const struct RTCFilterFunctionNArguments *args);

#endif
