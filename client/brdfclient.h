/* libbrdfclient: talk to brdfd over its Unix socket.
 *
 * For workstation applications and for brdfctl. One struct brdfc_conn is one
 * connection; it is not thread safe (use one connection per thread). Every
 * function returns 0 or a negative errno; on failure the connection's last
 * error (brdfc_last_error) holds the code and a message naming what is wrong,
 * and ret_ outputs are untouched. Codes (the daemon's ErrorCode in
 * brdfc_error.daemon_code): -ENOENT / -ECONNREFUSED no daemon at the socket,
 * -EACCES not allowed, -EPROTO protocol violation, -EINVAL a field is wrong,
 * -E2BIG a limit, -ESRCH unknown scene/request, -EBUSY queue full,
 * -ECANCELED cancelled, -ETIME the render's time budget ran out,
 * -ETIMEDOUT no reply in time, -ESHUTDOWN daemon draining, -EIO daemon
 * internal error, -ECONNRESET the daemon went away.
 *
 * Typical use:
 *     struct brdfc_conn *c;
 *     struct brdfc_upload_info up;
 *     if (brdfc_connect(path, "myapp", &c, &err) < 0) ...
 *     brdfc_upload(c, &scene, &up);
 *     brdfc_render(c, up.scene_id, &view, on_progress, ud, &result);
 *     ... result.exr, result.exr_size ...
 *     brdfc_result_free(&result);
 *     brdfc_close(c);
 */
#ifndef BRDFCLIENT_H
#define BRDFCLIENT_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define BRDFC_DEFAULT_SOCKET "/run/brdfd/brdfd.sock"
#define BRDFC_NAME_MAX 32
#define BRDFC_MSG_MAX 256
#define BRDFC_SCENE_ID_MAX 72

struct brdfc_error {
        int code;        /* negative errno, 0 if none */
        int daemon_code; /* brdfd.v1.ErrorCode when the daemon said so, else 0 */
        char field[64];  /* the field or limit the daemon named, may be "" */
        char msg[BRDFC_MSG_MAX];
};

/* --- scene description (geometry: what brdfc_upload sends) ------------- */

struct brdfc_mesh {
        float *positions;  /* 3 * n_vertices */
        float *normals;    /* 3 * n_vertices, unit length (NULL: flat shading) */
        uint32_t *indices; /* 3 * n_triangles, counter-clockwise = front */
        uint32_t n_vertices;
        uint32_t n_triangles;
        uint32_t material; /* index into brdfc_view.materials */
        /* Protocol v1.2: 3 * n_vertices r g b, each in [0, 1], that
         * multiply the material's kd (NULL: none). At the end, so code
         * written before compiles unchanged (a zeroed struct has none);
         * sizeof changes: rebuild against this header. */
        float *colors;
        /* Protocol v1.3: vertex k is at origin + positions[k], in double
         * (MeshHeader.origin): a mesh far from zero (patient space) keeps
         * float32 precision relative to its own centre. All zero (what a
         * zeroed struct holds): positions are world coordinates and
         * nothing is sent. At the end, so code written before compiles
         * unchanged; sizeof changes: rebuild against this header. A
         * non-zero origin to a daemon without HelloReply.limits.mesh_origin
         * is refused before sending (-ENOTSUP, field meshes.origin). */
        double origin[3];
};

struct brdfc_sphere {
        double center[3];
        double radius;
        uint32_t material;
};

struct brdfc_scene {
        struct brdfc_mesh *meshes;
        uint32_t n_meshes;
        struct brdfc_sphere *spheres;
        uint32_t n_spheres;
};

/* --- lighting model and view (what brdfc_render sends with a scene id) --- */

struct brdfc_material {
        char model[BRDFC_NAME_MAX]; /* one of brdfc_caps.models */
        double n;                   /* specular exponent, > 0 */
        double kd[3];               /* Lambert diffuse albedo */
        double ks[3];               /* specular albedo */
        double ka[3];               /* not supported: keep 0 (the daemon refuses a
                                     * non-zero ka; ambient light is ambient * kd) */
        /* Scene format / protocol v1.2: 1 - opacity, in [0, 1]. 0 (what a
         * zeroed struct holds): opaque. At the end, so code written before
         * compiles unchanged; it changes sizeof(struct brdfc_material), the
         * stride of brdfc_view.materials: rebuild against this header. */
        double transparency;
        /* Protocol v1.2 (at the end: code written before compiles
         * unchanged; sizeof changes, rebuild against this header). */
        int has_cap_color;          /* non-zero: cap_color is sent, else caps take kd */
        double cap_color[3];        /* where a clip plane cuts this material, in [0, 1] */
};

/* v1.2 clipping, world space. A plane cuts away the open half-space its
 * normal points into; the box keeps what is inside [min, max]. Each
 * applies to the listed material indices, n_materials = 0: all. */
#define BRDFC_MAX_CLIP_PLANES 6
#define BRDFC_MAX_CLIP_MATERIALS 256

struct brdfc_clip_plane {
        double point[3];
        double normal[3]; /* any non-zero length */
        uint32_t n_materials;
        uint32_t materials[BRDFC_MAX_CLIP_MATERIALS];
};

struct brdfc_clip_box {
        double min[3], max[3];
        uint32_t n_materials;
        uint32_t materials[BRDFC_MAX_CLIP_MATERIALS];
};

/* Radiometry (daemon/core/render.h): point and spot intensity [W/sr],
 * directional irradiance, rect emitted radiance (one-sided, towards u x v),
 * environment constant radiance; all in `intensity`. */
enum brdfc_light_type {
        BRDFC_LIGHT_POINT = 1,
        BRDFC_LIGHT_DIRECTIONAL = 2,
        BRDFC_LIGHT_SPOT = 3,        /* added with protocol v1.1 */
        BRDFC_LIGHT_RECT = 4,        /* v1.1 */
        BRDFC_LIGHT_ENVIRONMENT = 5, /* v1.1 */
};

/* The fields after intensity came with protocol v1.1, at the end so that code
 * written before compiles unchanged; zero (calloc/memset or a designated
 * initializer) means "not used" and shadows on. They change
 * sizeof(struct brdfc_light), the stride of brdfc_view.lights: a binary
 * built against the older header must be rebuilt. */
struct brdfc_light {
        enum brdfc_light_type type;
        double position[3];  /* point, spot; rect: one corner */
        double direction[3]; /* directional, spot: the direction the light travels */
        double intensity[3];
        double spot_inner_deg, spot_outer_deg; /* spot half-angles, 0 <= inner <= outer < 90 */
        double rect_u[3], rect_v[3];           /* rect: edges from the corner */
        int no_shadows;                        /* non-zero: no shadow rays for this light */
};

struct brdfc_camera {
        double eye[3], look_at[3], up[3];
        double fov_deg; /* vertical field of view, (0, brdfc_limits.max_fov_deg = 179] */
        uint32_t width, height;
};

#define BRDFC_MAX_LAYERS 8

struct brdfc_view {
        struct brdfc_material *materials;
        uint32_t n_materials;
        struct brdfc_light *lights;
        uint32_t n_lights;
        struct brdfc_camera camera;
        double ambient[3];
        char integrator[BRDFC_NAME_MAX];    /* "direct", "path" */
        uint32_t spp;
        uint32_t max_depth;
        uint64_t seed;
        char evaluator[BRDFC_NAME_MAX];     /* "" = the daemon's default */
        char normalization[BRDFC_NAME_MAX]; /* "" = the daemon's default */
        char layers[BRDFC_MAX_LAYERS][BRDFC_NAME_MAX]; /* "" ends the list; none = "beauty" */
        int pixel_float;                    /* 0: half (the default), 1: float */
        char compression[BRDFC_NAME_MAX];   /* "" = "zip" */
        uint32_t time_budget_ms;            /* 0 = the daemon's maximum */
        /* v1.2 (at the end, as above) */
        const struct brdfc_clip_plane *clip_planes; /* n_clip_planes, at most max_clip_planes */
        uint32_t n_clip_planes;
        const struct brdfc_clip_box *clip_box;      /* NULL: no box */
};

struct brdfc_report {
        uint64_t queue_usec, scene_usec, render_usec, encode_usec, total_usec;
        uint64_t rays, samples, nonfinite_samples, image_bytes;
        /* Half-float output: values beyond +-65504 written as +-65504 (0 from a
         * daemon before protocol v1.2). */
        uint64_t half_clamped_values;
        /* Rays that met more than limits.max_layers translucent surfaces
         * (truncated there, docs/render.md "Opacity"; v1.2). */
        uint64_t layers_truncated;
        /* v1.3 progressive renders: previews sent, and dropped because the
         * client read too slowly (a newer one replaced them). */
        uint64_t frames_sent, frames_dropped;
};

struct brdfc_result {
        void *exr; /* the image: one OpenEXR file in memory, malloc'ed */
        size_t exr_size;
        uint32_t width, height;
        struct brdfc_report report;
};

struct brdfc_compare {
        uint64_t usec_a, usec_b;
        double rmse, max_abs, psnr_db;
        struct brdfc_report report_a, report_b;
};

/* Progress callback: fraction in [0, 1], tiles done of total, and the queue
 * position (> 0 while queued). Return non-zero to cancel the render
 * (brdfc_render then returns -ECANCELED). */
typedef int (*brdfc_progress_fn)(double fraction, uint32_t tiles_done, uint32_t tiles_total,
                                 uint32_t queue_position, void *userdata);

/* --- what the daemon reports ------------------------------------------- */

struct brdfc_limits {
        uint32_t max_frame_bytes;
        uint64_t max_triangles, max_vertices;
        uint32_t max_meshes, max_spheres;
        uint32_t max_width, max_height, max_spp, max_depth;
        uint32_t max_time_budget_ms;
        uint32_t max_materials, max_lights;
        uint32_t max_queue, max_queue_per_client;
        uint32_t max_chunk_elements, image_chunk_bytes;
        /* Added with the full HelloReply.limits (0 from a daemon that does
         * not send them: treat 0 as "unknown"). */
        uint64_t cache_budget_mb;  /* scene cache budget */
        uint64_t max_output_bytes; /* replies buffered per connection */
        uint32_t read_timeout_ms;  /* a partial frame held longer closes the connection */
        uint32_t idle_timeout_ms;  /* 0 = never */
        uint32_t max_clients;      /* connections at once */
        uint32_t drain_grace_ms;
        /* Fixed validation ranges of the daemon. */
        double max_abs_coordinate; /* |x|, |y|, |z| of vertices, sphere centres, radii */
        double max_fov_deg;        /* camera fov_deg in (0, max_fov_deg] */
        double max_exponent;       /* material n in (0, max_exponent] */
        double max_spot_deg;       /* spot angles: 0 <= inner <= outer < max_spot_deg */
        uint32_t max_clients_per_uid, hello_timeout_ms, upload_timeout_ms;
        uint64_t max_upload_mb, upload_budget_mb; /* one upload / all uploads in progress */
        uint32_t max_layers;       /* v1.2: translucent surfaces one ray composites (0: unknown) */
        uint32_t max_clip_planes; /* v1.2; 0: the daemon has no clipping */
        uint32_t mesh_origin;     /* v1.3: 1 if the daemon places meshes by brdfc_mesh.origin */
};

#define BRDFC_CAPS_MAX 32

struct brdfc_caps {
        uint32_t protocol_version;
        char server_version[BRDFC_NAME_MAX];
        char models[BRDFC_CAPS_MAX][BRDFC_NAME_MAX];
        uint32_t n_models;
        char evaluators[BRDFC_CAPS_MAX][BRDFC_NAME_MAX];
        uint32_t n_evaluators;
        char normalizations[BRDFC_CAPS_MAX][BRDFC_NAME_MAX];
        uint32_t n_normalizations;
        char integrators[BRDFC_CAPS_MAX][BRDFC_NAME_MAX];
        uint32_t n_integrators;
        char layers[BRDFC_CAPS_MAX][BRDFC_NAME_MAX];
        uint32_t n_layers;
        char compressions[BRDFC_CAPS_MAX][BRDFC_NAME_MAX];
        uint32_t n_compressions;
        struct brdfc_limits limits;
};

struct brdfc_health {
        char status[BRDFC_NAME_MAX]; /* "starting", "serving", "degraded", "draining" */
        uint64_t uptime_sec;
        char detail[BRDFC_MSG_MAX];
};

struct brdfc_stats {
        uint64_t uptime_sec;
        uint64_t requests_served, requests_failed;
        uint32_t queue_depth, active_renders, clients;
        uint64_t cache_bytes, cache_budget_bytes, cache_evictions;
        uint32_t cache_scenes;
        uint64_t renders_done;
        uint64_t last_render_usec, mean_render_usec;
        uint64_t upload_bytes, upload_budget_bytes; /* uploads in progress */
        /* Peers refused at accept or revoked by a reload since start (0
         * from a daemon before it counted them). At the end: it changes
         * sizeof(struct brdfc_stats), so a binary built against the older
         * header must be rebuilt. */
        uint64_t peers_refused;
};

struct brdfc_upload_info {
        char scene_id[BRDFC_SCENE_ID_MAX];
        int already_present; /* the daemon had this geometry cached */
        int skipped_transfer; /* ... and knew it from the id: no array was sent */
        uint64_t triangles, bytes;
        uint32_t build_usec;
};

struct brdfc_conn;

/* Connects to the daemon's socket (NULL: $BRDFD_SOCKET, then the default)
 * and says Hello. err (may be NULL) receives why it failed: there is no
 * connection to ask. -ENOENT / -ECONNREFUSED: no daemon there. */
int brdfc_connect(const char *socket_path, const char *client_name, struct brdfc_conn **ret,
                  struct brdfc_error *err);
/* The same, with every phase (connect, Hello, each later reply) bounded by
 * timeout_ms (<= 0: the default, 60000): a stopped or hung daemon gives
 * -ETIMEDOUT within about timeout_ms. A daemon that refuses the connection
 * (allow_users, max_clients, ...) gives its reason in err, never a bare
 * EPIPE/ECONNRESET. */
int brdfc_connect_timeout(const char *socket_path, const char *client_name, int timeout_ms,
                          struct brdfc_conn **ret, struct brdfc_error *err);
void brdfc_close(struct brdfc_conn *c);

/* The error of the last failed call on c. */
const struct brdfc_error *brdfc_last_error(const struct brdfc_conn *c);

/* Timeout in milliseconds for each reply (default 60000). A render or
 * compare may be silent for longer (queued, slow tiles): after timeout_ms
 * without a frame the library sends a Health probe, and only a daemon that
 * does not answer it within another timeout_ms fails the call (-ETIMEDOUT);
 * a queued render otherwise waits as long as the daemon is alive. */
void brdfc_set_timeout(struct brdfc_conn *c, int timeout_ms);

/* What the daemon said in its HelloReply (valid until brdfc_close). */
const struct brdfc_caps *brdfc_capabilities(const struct brdfc_conn *c);
/* v1.4 shared images (proto/PROTOCOL.md "Shared images"), off by default:
 * on, the connection asks the daemon (a second Hello with a descriptor
 * probe) to put each later brdfc_render / brdfc_render_progressive image
 * into a buffer shared with this process instead of sending it in chunks;
 * the result is still a copy the caller owns. The buffer's fresh pages
 * cost the first such image about 20-40 ms for 16.8 MB (docs/daemon.md),
 * later ones skip the socket: for a client that renders many large
 * images on one connection. Returns 1 when the daemon offers it, 0 when
 * not (a daemon before v1.4, a channel that drops descriptors such as an
 * SSH-forwarded socket: chunks as before), < 0 on error; on = 0 turns it
 * off again. */
int brdfc_set_shared_images(struct brdfc_conn *c, int on);

int brdfc_health(struct brdfc_conn *c, struct brdfc_health *ret);
int brdfc_stats(struct brdfc_conn *c, struct brdfc_stats *ret);

/* Uploads the geometry in chunks; ret receives the scene id (content
 * addressed: the same geometry gives the same id and is stored once). The
 * id is computed here first (PROTOCOL.md "Scene id") and offered to the
 * daemon, so geometry it already holds is not sent again. */
int brdfc_upload(struct brdfc_conn *c, const struct brdfc_scene *scene,
                 struct brdfc_upload_info *ret);

/* Renders a cached scene; blocks until the image has arrived, calling
 * progress (may be NULL) as the daemon reports it. */
int brdfc_render(struct brdfc_conn *c, const char *scene_id, const struct brdfc_view *view,
                 brdfc_progress_fn progress, void *userdata, struct brdfc_result *ret);

/* --- progressive frames (protocol v1.3, PROTOCOL.md "Progressive frames") --- */

struct brdfc_progressive {
        uint32_t every_spp;        /* spp of the first pass, doubled each pass; 0: 1 */
        uint32_t every_ms;         /* at least this long between frames; 0: every pass */
        uint32_t first_pass_scale; /* 0: 4 (a first pass at 1/4 size); 1: none; 2..16 */
        int previews_only;         /* non-zero: no EXR (RenderRequest.no_image); the result
                                    * then has exr = NULL, only the report */
        int supersede;             /* non-zero: cancels the other renders of this connection */
};

/* One preview: a complete 8-bit sRGB PNG (data valid during the callback
 * only). sequence counts the frames the daemon produced; a gap is a frame
 * it dropped because the client read slowly. */
struct brdfc_preview {
        uint32_t sequence, spp, width, height;
        uint32_t scale;            /* 1: full size; k: 1/k of the width and height */
        int final;                 /* the result's preview; the EXR (if any) follows */
        uint64_t render_usec;      /* since the render started */
        const void *png;
        size_t png_size;
};

/* Return non-zero to cancel the render (it then returns -ECANCELED). */
typedef int (*brdfc_preview_fn)(const struct brdfc_preview *frame, void *userdata);

/* brdfc_render with previews: on_frame (not NULL) is called for each
 * PreviewFrame, in order, from the calling thread. */
int brdfc_render_progressive(struct brdfc_conn *c, const char *scene_id, const struct brdfc_view *view,
                             const struct brdfc_progressive *prog, brdfc_preview_fn on_frame,
                             brdfc_progress_fn progress, void *userdata, struct brdfc_result *ret);

/* Renders scene_id under two shadings (evaluator/normalization pairs) and
 * returns the difference the daemon measured. */
int brdfc_compare(struct brdfc_conn *c, const char *scene_id, const struct brdfc_view *view,
                  const char *evaluator_a, const char *normalization_a,
                  const char *evaluator_b, const char *normalization_b,
                  brdfc_progress_fn progress, void *userdata, struct brdfc_compare *ret);

/* Asks for the render in progress on c to stop. Safe to call from another
 * thread or a signal handler: it only sets a flag that the render loop
 * checks at least every 100 ms, then sends Cancel. */
void brdfc_request_cancel(struct brdfc_conn *c);

/* Sends Cancel{target_request_id}; *ret_found says whether the daemon knew
 * the request. The daemon only cancels requests of the same connection. */
int brdfc_cancel(struct brdfc_conn *c, uint64_t request_id, int *ret_found);

/* Removes a scene from the daemon's cache. */
int brdfc_drop_scene(struct brdfc_conn *c, const char *scene_id, int *ret_dropped);

void brdfc_result_free(struct brdfc_result *r);

/* The content-addressed id of scene's geometry (lowercase hex SHA-256 of
 * PROTOCOL.md's canonical form; 65 bytes with the NUL). */
void brdfc_scene_id(const struct brdfc_scene *scene, char ret[65]);
/* 1 if m->origin is not all zero (then it is sent and hashed). */
int brdfc_mesh_has_origin(const struct brdfc_mesh *m);

/* The defaults of the scene format (docs/scene-format.md). */
void brdfc_view_defaults(struct brdfc_view *v);
void brdfc_material_defaults(struct brdfc_material *m);

/* Writes to fd (a file or pipe) the frames brdfc_upload and brdfc_render
 * would send for scene and view, framed as on the socket
 * (proto/PROTOCOL.md): UploadSceneBegin with expected_scene_id, the
 * chunks of every array (at most 4 MiB frames), UploadSceneEnd (request
 * id 1), then, unless view is NULL, the RenderRequest for that scene id
 * (request id 2). No Hello, nothing is read: a scene in the protocol's own
 * terms for another program (brdfctl export, the Python client). A failed
 * write gives its negative errno and message in err (may be NULL); a pipe
 * closed by its reader raises SIGPIPE unless the caller ignores it. */
int brdfc_export(int fd, const struct brdfc_scene *scene, const struct brdfc_view *view,
                 struct brdfc_error *err);

/* --- EXR decoding (BRDFCLIENT_0.2) ------------------------------------ */

/* The image brdfd sends (brdfc_result.exr) decoded by OpenEXRCore straight
 * into one float array the caller allocates (the Python client's numpy
 * array): brdfc_exr_info for the size and channels, then brdfc_exr_decode.
 * Single-part scanline files with unsubsampled channels (every file brdfd
 * writes: half or float, any compression it offers); uint channels are
 * converted to float by value. Bad or truncated bytes give -EINVAL (-ENOTSUP
 * for a valid file of another kind) and a message in err (may be NULL),
 * never a read outside data or out. No connection needed. */
#define BRDFC_EXR_MAX_CHANNELS 64
enum brdfc_exr_type { BRDFC_EXR_UINT = 0, BRDFC_EXR_HALF = 1, BRDFC_EXR_FLOAT = 2 };

struct brdfc_exr_channel {
        char name[256];  /* as in the file, e.g. "R", "N.X", "diffuse.G" */
        int32_t type;    /* enum brdfc_exr_type: the file's storage */
};

struct brdfc_exr_info {
        uint32_t width, height;   /* the data window's size */
        int32_t x, y;             /* the data window's origin */
        int32_t compression;      /* OpenEXR's code: 0 none, 1 rle, 2 zips, 3 zip, 4 piz, ... */
        uint32_t lines_per_chunk;
        uint32_t n_channels;      /* channels[0 .. n_channels - 1], in the file's order */
        struct brdfc_exr_channel channels[BRDFC_EXR_MAX_CHANNELS];
};

int brdfc_exr_info(const void *data, size_t size, struct brdfc_exr_info *ret, struct brdfc_error *err);

/* Decodes every pixel into out, row-major height x width x n_channels
 * floats (out_floats must be exactly that product, or -EINVAL before any
 * decoding). order NULL: channels in the file's order; else out's channel
 * k is the file's channel order[k] (n_order = n_channels, a permutation).
 * threads > 1: the chunks are decoded on 2 threads. On failure out's
 * content is unspecified. */
int brdfc_exr_decode(const void *data, size_t size, float *out, size_t out_floats, const uint32_t *order,
                     uint32_t n_order, int threads, struct brdfc_error *err);

/* "0.1.0" */
const char *brdfc_version(void);

#ifdef __cplusplus
}
#endif

#endif
