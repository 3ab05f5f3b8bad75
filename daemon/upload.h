/* Scene uploads: a header with the counts (checked against the limits
 * before any geometry arrives), chunks appended in order per array, and
 * the end, which checks completeness and computes the content address
 * (SHA-256 of the canonical geometry, proto/PROTOCOL.md, GNU Nettle). The
 * arrays grow as chunks arrive, so memory follows what the client really
 * sent, never the counts it announced. */
#ifndef BRDFD_UPLOAD_H
#define BRDFD_UPLOAD_H

#include <stdbool.h>
#include <stdint.h>

#include "cache.h"
#include "config.h"
#include "frame.h"
#include "scene.h"

struct upload_mesh {
        uint32_t vertex_count, triangle_count, material;
        bool has_normals, has_colors;
        bool has_origin;                    /* MeshHeader.origin set and non-zero (v1.3) */
        double origin[3];                   /* vertex = origin + position, in double */
        float *positions, *normals, *colors; /* colors: r g b in [0, 1] (v1.2), NULL without */
        uint32_t *indices;
        uint64_t n_pos, n_nrm, n_idx, n_col;         /* elements received */
        uint64_t cap_pos, cap_nrm, cap_idx, cap_col; /* elements allocated */
};

struct upload_sphere {
        double c[3], r;
        uint32_t material;
};

struct upload {
        struct upload_mesh *meshes;
        uint32_t n_meshes;
        struct upload_sphere *spheres;
        uint32_t n_spheres;
        uint64_t bytes;                 /* allocated so far */
        uint64_t *account;              /* all uploads' bytes (upload_account) */
        char expected[SCENE_ID_HEX];    /* optional, from Begin */
        uint8_t id[SCENE_ID_BYTES];     /* computed by upload_finish */
};

/* Error reporting: code is a Brdfd__V1__ErrorCode, field the path/limit. */
struct upload_error {
        int code;
        char field[64];
        char msg[256];
};

/* Fills err (code, field, printf-style message) and returns -EINVAL, so
 * that validation code can `return upload_error_set(err, ...)`. */
int upload_error_set(struct upload_error *err, int code, const char *field, const char *fmt, ...)
        __attribute__((format(printf, 4, 5)));

int upload_begin(const Brdfd__V1__UploadSceneBegin *b, const struct brdfd_config *cfg,
                 struct upload **ret, struct upload_error *err);
/* Counts u's arrays in *total (the daemon's in-flight upload bytes) from
 * now until upload_free; upload_chunk then refuses to grow past
 * upload_budget_mb in all, as it refuses max_upload_mb for u alone. */
void upload_account(struct upload *u, uint64_t *total);
int upload_chunk(struct upload *u, const Brdfd__V1__UploadSceneChunk *ch,
                 const struct brdfd_config *cfg, struct upload_error *err);
/* Checks completeness, index ranges, finite coordinates, colours in
 * [0, 1]; computes u->id. */
int upload_finish(struct upload *u, struct upload_error *err);
void upload_free(struct upload *u);
/* SHA-256 of what UploadSceneBegin announced (mesh counts, has_normals,
 * has_colors, materials, spheres): what a claimed expected_scene_id is checked
 * against before the transfer is skipped. */
void upload_header_digest(const struct upload *u, uint8_t ret[SCENE_ID_BYTES]);

/* The scene's origin: the centre of the bounds of all its geometry (mesh
 * vertices at origin + position, spheres with their radii), in double.
 * Everything the render core sees in float (BVH, camera, lights, clip
 * geometry) is relative to it, so precision depends on the scene's size,
 * not on its distance from zero (docs/render.md "Patient-space precision"). */
void upload_scene_origin(const struct upload *u, double ret[3]);

/* The upload (or inline arrays) as a scene description relative to
 * origin (upload_scene_origin, kept in desc.origin): vertices at the
 * mesh's origin + position - origin and sphere centres - origin, computed
 * in double, then made float into *ret_positions (a transient copy of all
 * positions, 12 bytes a vertex, for the build). The sphere sets are
 * grouped by material into *ret_sets / *ret_floats. The caller frees
 * *ret_meshes, *ret_sets, *ret_floats and *ret_positions. */
int upload_scene_desc(const struct upload *u, const double origin[3], struct scene_desc *desc,
                      struct scene_mesh_desc **ret_meshes, struct scene_spheres_desc **ret_sets,
                      float **ret_floats, float **ret_positions);
int spheres_group(const struct upload_sphere *sp, uint32_t n, const double origin[3],
                  struct scene_spheres_desc **ret_sets, uint32_t *ret_n_sets, float **ret_floats);

/* Limits for scene_create from the configuration. */
void upload_scene_limits(const struct brdfd_config *cfg, struct scene_limits *lim);

#endif
