/* Scene model (geometry only) and the process-wide Embree device.
 *
 * A scene is built once from caller arrays (which are copied), validated,
 * committed as ONE Embree scene and then immutable: it is reused unchanged
 * by renders with different cameras, lights and materials, and may be
 * rendered from several threads at once. Lighting and materials are not
 * part of the scene; each mesh or sphere set only names a material slot
 * that a render request fills. */
#ifndef BRDFD_CORE_SCENE_H
#define BRDFD_CORE_SCENE_H

#include <stddef.h>
#include <stdint.h>

#include "error.h"

/* --- the Embree device (one per process) ---------------------------------- */

struct render_device;

/* embree_config: Embree's rtcNewDevice configuration string or NULL
 * (e.g. "threads=1,isa=avx2"). Embree errors are reported through err. */
int render_device_new(const char *embree_config, struct render_device **ret,
                      struct core_error *err);
void render_device_free(struct render_device *dev);
/* Human-readable description: Embree version, ISA compiled in, SIMD widths. */
const char *render_device_describe(const struct render_device *dev);
/* Widest ray packet (4, 8 or 16) this Embree build supports natively. */
unsigned render_device_packet_width(const struct render_device *dev);

/* --- scene description (input) -------------------------------------------- */

enum scene_build_quality {
        SCENE_BUILD_LOW,    /* fastest build (RTC_BUILD_QUALITY_LOW) */
        SCENE_BUILD_MEDIUM, /* the default */
        SCENE_BUILD_HIGH,   /* slower build (spatial splits), faster traversal */
};

struct scene_mesh_desc {
        const float *positions;   /* 3 * vertex_count: x y z */
        const uint32_t *indices;  /* 3 * triangle_count, counter-clockwise = front */
        const float *normals;     /* optional 3 * vertex_count, smooth shading */
        uint32_t vertex_count;
        uint32_t triangle_count;
        uint32_t material;        /* slot in render_request.materials */
        /* optional 3 * vertex_count r g b, each in [0, 1]: per-vertex
         * colours that multiply the material's kd (interpolated with the
         * hit's barycentrics). Only meshes that have them store them. */
        const float *colors;
};

struct scene_spheres_desc {
        const float *spheres;     /* 4 * count: x y z radius */
        uint32_t count;
        uint32_t material;
};

struct scene_desc {
        const struct scene_mesh_desc *meshes;
        uint32_t mesh_count;
        const struct scene_spheres_desc *sphere_sets;
        uint32_t sphere_set_count;
        enum scene_build_quality quality;
        /* Where this scene's zero lies in the caller's world (the daemon
         * rebases every scene to the centre of its bounds: docs/render.md
         * "Patient-space precision"). Kept in scene_stats.origin for the
         * caller, who must express render requests relative to it; the
         * core itself never adds it. */
        double origin[3];
};

/* Limits on everything a client controls; each violation names the limit. */
struct scene_limits {
        uint32_t max_meshes;
        uint32_t max_sphere_sets;
        uint64_t max_triangles;    /* total over all meshes, before dropping */
        uint64_t max_vertices;     /* total */
        uint64_t max_spheres;      /* total */
        uint32_t max_material_slot;
        double max_abs_coordinate; /* |x|, |y|, |z| and radius */
        uint64_t max_memory_bytes; /* copies + Embree's BVH (estimated up front) */
};

void scene_limits_default(struct scene_limits *limits);
/* The bytes a scene built from d will need (our copies and Embree's BVH,
 * estimated from the counts): what scene_create checks against
 * max_memory_bytes, for a caller that names its own budget. */
uint64_t scene_memory_estimate(const struct scene_desc *d);

/* --- the built scene -------------------------------------------------------- */

struct scene_stats {
        uint32_t meshes;
        uint32_t sphere_sets;
        uint64_t vertices;
        uint64_t triangles;                  /* kept */
        uint64_t triangles_degenerate;       /* dropped: zero area or repeated index */
        uint64_t spheres;                    /* kept */
        uint64_t spheres_degenerate;         /* dropped: radius <= 0 */
        uint32_t material_slots;             /* highest slot used + 1 */
        uint32_t smooth_meshes;              /* meshes with per-vertex normals */
        uint32_t colored_meshes;             /* meshes with per-vertex colours */
        float bounds_min[3], bounds_max[3];  /* of all kept geometry, scene coordinates */
        double origin[3];                    /* scene_desc.origin */
        uint64_t memory_bytes;               /* our copies + Embree's scene */
        double build_seconds;
};

struct scene;

/* Validates desc against limits, copies what it needs (the caller's arrays
 * may be freed on return), builds and commits the Embree scene. Errors
 * name the element, e.g.
 *   "meshes[1].indices[37]: 912 out of range (vertex_count 900)"
 *   "sphere_sets[0].spheres[4].radius: not finite"
 *   "scene: empty (no triangles or spheres left)"
 * ret_stats may be NULL. */
int scene_create(struct render_device *dev, const struct scene_desc *desc,
                 const struct scene_limits *limits, struct scene **ret,
                 struct scene_stats *ret_stats, struct core_error *err);

/* Scenes are reference counted (atomically): a cache may drop its reference
 * while a render still holds one. scene_free drops one reference. */
struct scene *scene_ref(struct scene *scene);
void scene_free(struct scene *scene);

size_t scene_memory_bytes(const struct scene *scene);
/* What renders have built on the scene since and it holds for the next
 * one: its clip variant and its material sub-scenes (docs/render.md
 * "Clipping"), in bytes measured when they were built; 0 when none. Any
 * thread. The daemon's cache charges them to the scene. */
uint64_t scene_extra_bytes(const struct scene *scene);
/* Drops the scene's own references to them (a render holding one keeps
 * its copy until it ends); the next render that needs one builds it
 * again. Returns the bytes released. */
uint64_t scene_release_extras(struct scene *scene);
const struct scene_stats *scene_get_stats(const struct scene *scene);

#endif
