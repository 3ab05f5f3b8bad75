/* JSON scene files (docs/scene-format.md, docs/scene.schema.json).
 *
 * A scene file says what to render: meshes by path (imported here with
 * assimp, relative to the scene file), spheres, materials, camera, lights,
 * integrator, shading and outputs, every field with a default. Loading
 * gives the geometry (struct brdfc_scene) and the view (struct brdfc_view)
 * the client library sends. Errors name the file and the line:column (JSON
 * syntax) or the JSON path (values): "scene.json: materials[2].n: must be
 * > 0, got -1". */
#ifndef BRDFCTL_SCENEFILE_H
#define BRDFCTL_SCENEFILE_H

#include <stdbool.h>
#include <stddef.h>

#include "brdfclient.h"
#include "error.h"
#include "validate.h"

/* Limits on what a scene file may ask for. The daemon's fixed limits and
 * rules come from proto/validate.h (the same code brdfd runs), its
 * configurable ones from HelloReply (scene_file_check_caps), so a scene
 * brdfd would refuse is refused here, before any upload. */
#define SCENE_FILE_MAX_BYTES (16u << 20)
/* A scene file that is a pipe or FIFO must reach its end within this. */
#define SCENE_PIPE_TIME_LIMIT_MS 30000u
#define SCENE_MAX_DEPTH 32
#define SCENE_MAX_MESHES 4096u
#define SCENE_MAX_SPHERES 65536u
#define SCENE_MAX_MATERIALS 256u
#define SCENE_MAX_LIGHTS 64u
#define SCENE_MAX_SIZE 16384u
#define SCENE_MAX_SPP (1u << 20)
#define SCENE_MAX_DEPTH_BOUNCES 1024u
#define SCENE_N_MAX 1e6
#define SCENE_MAX_COORD LIM_MAX_ABS_COORDINATE /* positions, after placement too */
#define SCENE_MAX_VALUE 1e9 /* colours, intensities, radiance */
#define SCENE_MAX_VIEWS 64u
#define SCENE_VIEW_NAME_MAX 32u /* characters: the name goes into file names */

/* A named view (scene-format.md, "Views"): a camera and, optionally, the
 * lighting model of every material for this view. */
struct scene_view {
        char name[SCENE_VIEW_NAME_MAX + 1];
        struct brdfc_camera camera; /* the scene's, with the view's keys */
        char model[BRDFC_NAME_MAX]; /* "" keeps each material's model */
        /* "clip" (v1.2): when has_clip, these replace the scene's clip
         * state in this view (no planes and no box: nothing clipped). */
        bool has_clip, has_clip_box;
        uint32_t n_clip_planes;
        struct brdfc_clip_plane clip_planes[BRDFC_MAX_CLIP_PLANES];
        struct brdfc_clip_box clip_box;
};

#define SCENE_MAX_VOLUMES 64u
#define SCENE_MAX_VOLUME_SURFACES 4096u

/* One surface extracted from a volume (a label, or the threshold's). */
struct scene_volume_surface {
        uint32_t volume;    /* index in "volumes" */
        int64_t label;      /* 0 for a threshold surface */
        char name[128];     /* from the colour table, "" without */
        uint32_t mesh;      /* index in scene.meshes */
        uint32_t extracted_triangles; /* before decimation */
        double seconds;     /* the volume's reading and extraction time */
};

struct scene_file {
        char *name;     /* the path as given, for messages */
        struct brdfc_scene scene;
        struct brdfc_view view;
        char **mesh_paths; /* resolved, per mesh */
        char **material_names; /* per material, "" when unnamed */
        char *out_exr;  /* resolved against the scene directory, or NULL */
        char *out_png;
        bool camera_auto; /* eye was not given: framed from the bounds */
        bool light_auto;  /* no lights key: one camera-relative default light */
        struct scene_view *views; /* NULL when the scene has none */
        uint32_t n_views;
        /* "clip" (v1.2): view.clip_planes / view.clip_box point here */
        struct brdfc_clip_plane clip_planes[BRDFC_MAX_CLIP_PLANES];
        struct brdfc_clip_box clip_box;
        struct scene_volume_surface *volumes; /* the surfaces of "volumes", in mesh order */
        uint32_t volumes_n;
        /* Imports by mesh-cache outcome (enum mesh_cache_outcome: off, hit,
         * miss, stale, corrupt); a file used again in the scene is not
         * counted again. */
        uint32_t mesh_cache[5];
        /* SHA-256 of the text scene_file_load read (a regular file; not
         * for a pipe or scene_file_parse): for brdfctl export --inputs. */
        uint8_t text_sha256[32];
        bool text_hashed;
        /* Index arrays shared by several meshes of one file (placements
         * change positions and normals, never indices): owned here, not
         * by the meshes that point to them (scene_file_free). */
        uint32_t **shared_indices;
        uint32_t n_shared_indices;
};

/* Reads, parses, validates path and imports its meshes. */
int scene_file_load(const char *path, struct scene_file **ret, struct core_error *err);

/* The same without importing the meshes (each mesh file must exist and be
 * readable; scene.meshes hold no geometry): the view (size, spp,
 * integrator), for estimating a job's cost before it is sent anywhere. */
int scene_file_load_view(const char *path, struct scene_file **ret, struct core_error *err);

/* The same from memory: name is used in messages, dir resolves relative
 * paths (NULL: the current directory). */
int scene_file_parse(const char *text, size_t len, const char *name, const char *dir,
                     struct scene_file **ret, struct core_error *err);

/* Checks the names the scene uses (models, evaluator, normalization,
 * integrator, layers, compression) and its sizes against what the daemon
 * announced, so a typo is reported with its JSON path. */
int scene_file_check_caps(const struct scene_file *sf, const struct brdfc_caps *caps,
                          struct core_error *err);

void scene_file_free(struct scene_file *sf);

/* Index of the view called name, or -ENOENT. */
int scene_file_find_view(const struct scene_file *sf, const char *name);

/* The default light for a camera (the scene without "lights"). */
void scene_file_default_light(const struct brdfc_camera *cam, struct brdfc_light *l);

/* 1-based line and column of byte offset in text. */
void text_line_col(const char *text, size_t len, size_t offset, unsigned *ret_line,
                   unsigned *ret_col);

#endif
