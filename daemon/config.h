/* brdfd configuration: /etc/brdfd/brdfd.conf (simple "key = value" lines,
 * '#' comments) with command-line overrides ("--set key=value" and the
 * dedicated options). Every key, its default and range are in the table in
 * config.c and documented in docs/daemon.md and brdfd.conf.example. */
#ifndef BRDFD_CONFIG_H
#define BRDFD_CONFIG_H

#include <stdbool.h>
#include <stdint.h>
#include <sys/types.h>

#include "error.h"

#define CONFIG_DEFAULT_PATH "/etc/brdfd/brdfd.conf"
#define CONFIG_DEFAULT_SOCKET "/run/brdfd/brdfd.sock"
#define CONFIG_STR_MAX 256
#define CONFIG_MAX_IDS 32
#define CONFIG_MAX_OVERRIDES 64

struct brdfd_config {
        char socket_path[CONFIG_STR_MAX];
        uint32_t socket_mode;
        char allow_users[CONFIG_STR_MAX];  /* comma-separated names or uids; "" = own uid */
        char allow_groups[CONFIG_STR_MAX]; /* comma-separated names or gids */
        char scene_share_groups[CONFIG_STR_MAX]; /* groups whose members share scenes; "" = private */
        char log_level[16];
        char embree_config[CONFIG_STR_MAX];
        char default_evaluator[32];
        char default_normalization[32];

        uint32_t workers;          /* renders at once */
        uint32_t render_threads;   /* threads per render, 0 = all CPUs */
        uint32_t max_clients;
        uint32_t max_clients_per_uid; /* connections of one peer uid */
        uint32_t max_frame_bytes;
        uint32_t image_chunk_bytes;
        uint64_t max_output_bytes; /* per connection, backpressure */
        uint64_t shared_image_budget_mb; /* v1.4 shared image buffers, all connections; 0: off */
        uint32_t read_timeout_ms;  /* partial frame held longer -> close */
        uint32_t hello_timeout_ms; /* no Hello by then -> error, close */
        uint32_t idle_timeout_ms;  /* nothing in flight for so long -> close; 0 = never */
        uint32_t upload_timeout_ms; /* Begin to End at most */
        uint32_t drain_grace_ms;

        uint64_t max_triangles, max_vertices;
        uint32_t max_meshes, max_spheres;
        uint32_t max_width, max_height, max_spp, max_depth;
        uint32_t max_layers;  /* translucent surfaces per ray (render_limits.max_layers) */
        uint32_t max_time_budget_ms;
        uint32_t max_materials, max_lights;
        uint32_t preview_min_interval_ms; /* Progressive.every_ms, when not 0, at least this */
        uint32_t max_preview_frames;      /* PreviewFrames one progressive render may send */
        uint32_t max_clip_planes;        /* RenderRequest.clip_planes, 1..6 */
        uint32_t max_queue, max_queue_per_client;
        uint32_t max_chunk_elements;
        uint64_t cache_budget_mb;
        uint64_t max_upload_mb;    /* arrays of one upload in progress */
        uint64_t upload_budget_mb; /* arrays of all uploads in progress */

        bool modbus_enabled;
        char modbus_listen[64];
        uint32_t modbus_max_clients;
        uint32_t modbus_max_clients_per_peer;
        uint32_t modbus_max_requests_per_s;

        bool metrics_enabled;      /* the OpenMetrics HTTP endpoint */
        char metrics_listen[64];

        /* Resolved from allow_users / allow_groups by config_resolve_ids(). */
        uid_t uids[CONFIG_MAX_IDS];
        unsigned n_uids;
        gid_t gids[CONFIG_MAX_IDS];
        unsigned n_gids;
        gid_t share_gids[CONFIG_MAX_IDS]; /* from scene_share_groups */
        unsigned n_share_gids;
};

void config_init(struct brdfd_config *cfg);

/* Sets one key from its text value; err names the key ("max_spp: must be
 * 1..65536, got 0"). -EINVAL, -ENOENT for an unknown key. */
int config_set(struct brdfd_config *cfg, const char *key, const char *value,
               struct core_error *err);

/* Parses "key=value" (an override). */
int config_set_pair(struct brdfd_config *cfg, const char *pair, struct core_error *err);

/* Reads a config file. missing_ok: a missing file leaves cfg as is.
 * Errors carry "path:line: key: ...". */
int config_load(struct brdfd_config *cfg, const char *path, bool missing_ok,
                struct core_error *err);

/* Cross-field checks and name resolution (users/groups, evaluator names);
 * fills uids/gids. The daemon's own uid and root are always allowed. */
int config_finish(struct brdfd_config *cfg, struct core_error *err);

struct modbus_config;
/* The Modbus server's configuration from cfg's modbus_* keys. */
void config_modbus(const struct brdfd_config *cfg, struct modbus_config *ret);

/* Prints every key = value (for --help / --print-config). */
void config_print(const struct brdfd_config *cfg, void *file);

#endif
