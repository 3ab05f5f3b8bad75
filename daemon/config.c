/* Table-driven configuration parser; see config.h. */
#include "config.h"

#include <ctype.h>
#include <errno.h>
#include <grp.h>
#include <inttypes.h>
#include <pwd.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "brdf.h"
#include "frame.h"
#include "log.h"
#include "metrics.h"
#include "modbus.h"

enum key_type { K_U32, K_U64, K_STR, K_BOOL, K_MODE, K_LEVEL };

struct key {
        const char *name;
        enum key_type type;
        size_t off;
        size_t size;        /* K_STR: buffer size */
        uint64_t min, max;  /* K_U32/K_U64 */
};

#define U32(n, lo, hi) { #n, K_U32, offsetof(struct brdfd_config, n), 0, lo, hi }
#define U64(n, lo, hi) { #n, K_U64, offsetof(struct brdfd_config, n), 0, lo, hi }
#define STR(n) { #n, K_STR, offsetof(struct brdfd_config, n), sizeof(((struct brdfd_config *)0)->n), 0, 0 }

static const struct key keys[] = {
        STR(socket_path),
        { "socket_mode", K_MODE, offsetof(struct brdfd_config, socket_mode), 0, 0, 0777 },
        STR(allow_users),
        STR(allow_groups),
        STR(scene_share_groups),
        { "log_level", K_LEVEL, offsetof(struct brdfd_config, log_level),
          sizeof(((struct brdfd_config *)0)->log_level), 0, 0 },
        STR(embree_config),
        STR(default_evaluator),
        STR(default_normalization),
        U32(workers, 1, 64),
        U32(render_threads, 0, 1024),
        U32(max_clients, 1, 65536),
        U32(max_clients_per_uid, 1, 65536),
        U32(max_frame_bytes, 4096, FRAME_MAX_CEILING),
        U32(image_chunk_bytes, 1024, FRAME_MAX_CEILING),
        U64(max_output_bytes, 65536, UINT64_C(1) << 34),
        U32(read_timeout_ms, 10, 3600000),
        U32(hello_timeout_ms, 100, 600000),
        U32(idle_timeout_ms, 0, UINT32_MAX),
        U32(upload_timeout_ms, 1000, 3600000),
        U32(drain_grace_ms, 0, 3600000),
        U64(max_triangles, 1, UINT64_C(1) << 32),
        U64(max_vertices, 3, UINT64_C(1) << 32),
        U32(max_meshes, 1, 1u << 20),
        U32(max_spheres, 0, 1u << 24),
        U32(max_width, 1, 65536),
        U32(max_height, 1, 65536),
        U32(max_spp, 1, 1u << 20),
        U32(max_depth, 1, 1024),
        U32(max_layers, 1, 256),
        U32(max_time_budget_ms, 1, 86400000),
        U32(max_materials, 1, 256),
        U32(max_lights, 1, 64),
        U32(max_clip_planes, 1, 6),
        U32(preview_min_interval_ms, 0, 60000),
        U32(max_preview_frames, 1, 40),
        U32(max_queue, 1, 1u << 16),
        U32(max_queue_per_client, 1, 1u << 16),
        U32(max_chunk_elements, 1024, 1u << 24),
        U64(cache_budget_mb, 1, UINT64_C(1) << 20),
        U64(max_upload_mb, 1, UINT64_C(1) << 20),
        U64(upload_budget_mb, 1, UINT64_C(1) << 20),
        U64(shared_image_budget_mb, 0, UINT64_C(1) << 20),
        { "modbus_enabled", K_BOOL, offsetof(struct brdfd_config, modbus_enabled), 0, 0, 0 },
        STR(modbus_listen),
        U32(modbus_max_clients, 1, 64),
        U32(modbus_max_clients_per_peer, 1, 64),
        U32(modbus_max_requests_per_s, 1, 1000),
        { "metrics_enabled", K_BOOL, offsetof(struct brdfd_config, metrics_enabled), 0, 0, 0 },
        STR(metrics_listen),
};

void config_init(struct brdfd_config *cfg)
{
        memset(cfg, 0, sizeof(*cfg));
        snprintf(cfg->socket_path, sizeof(cfg->socket_path), "%s", CONFIG_DEFAULT_SOCKET);
        cfg->socket_mode = 0660;
        snprintf(cfg->log_level, sizeof(cfg->log_level), "info");
        snprintf(cfg->default_evaluator, sizeof(cfg->default_evaluator), "exact");
        snprintf(cfg->default_normalization, sizeof(cfg->default_normalization), "exact");
        cfg->workers = 2;
        cfg->render_threads = 0;
        cfg->max_clients = 256;
        cfg->max_clients_per_uid = 64;
        cfg->max_frame_bytes = FRAME_MAX_DEFAULT;
        cfg->image_chunk_bytes = 1u << 20;
        cfg->max_output_bytes = 16u << 20;
        cfg->read_timeout_ms = 10000;
        cfg->hello_timeout_ms = 5000;
        cfg->idle_timeout_ms = 300000;
        cfg->upload_timeout_ms = 300000;
        cfg->drain_grace_ms = 10000;
        cfg->max_triangles = 4000000;
        cfg->max_vertices = 4000000;
        cfg->max_meshes = 4096;
        cfg->max_spheres = 65536;
        cfg->max_width = 4096;
        cfg->max_height = 4096;
        cfg->max_spp = 4096;
        cfg->max_depth = 16;
        cfg->max_layers = 16;
        cfg->max_time_budget_ms = 600000;
        cfg->max_materials = 256;
        cfg->max_lights = 64;
        cfg->max_clip_planes = 6;
        cfg->preview_min_interval_ms = 10;
        cfg->max_preview_frames = 16;
        cfg->max_queue = 64;
        cfg->max_queue_per_client = 8;
        cfg->max_chunk_elements = 1000000; /* 4 MB of floats: fits a 4 MiB frame */
        cfg->cache_budget_mb = 1024;
        cfg->max_upload_mb = 256;
        cfg->upload_budget_mb = 512;
        cfg->shared_image_budget_mb = 256;
        cfg->modbus_enabled = false;
        snprintf(cfg->modbus_listen, sizeof(cfg->modbus_listen), "127.0.0.1:1502");
        cfg->modbus_max_clients = 8;
        cfg->modbus_max_clients_per_peer = 4;
        cfg->modbus_max_requests_per_s = 20;
        cfg->metrics_enabled = false;
        snprintf(cfg->metrics_listen, sizeof(cfg->metrics_listen), "127.0.0.1:9464");
}

void config_modbus(const struct brdfd_config *cfg, struct modbus_config *ret)
{
        modbus_config_init(ret);
        snprintf(ret->listen, sizeof(ret->listen), "%s", cfg->modbus_listen);
        ret->max_clients = cfg->modbus_max_clients;
        ret->max_clients_per_peer = cfg->modbus_max_clients_per_peer;
        ret->max_requests_per_s = cfg->modbus_max_requests_per_s;
        ret->protocol_version = BRDFD_PROTOCOL_VERSION;
}

static const struct key *key_find(const char *name)
{
        for (size_t i = 0; i < sizeof(keys) / sizeof(keys[0]); i++)
                if (strcmp(keys[i].name, name) == 0)
                        return &keys[i];
        return NULL;
}

static int parse_u64(const char *s, int base, uint64_t *ret)
{
        unsigned long long v;
        char *end;

        if (!*s || *s == '-' || isspace((unsigned char)*s))
                return -EINVAL;
        errno = 0;
        v = strtoull(s, &end, base);
        if (errno || *end)
                return -EINVAL;
        *ret = v;
        return 0;
}

static int set_number(struct brdfd_config *cfg, const struct key *k, const char *value,
                      struct core_error *err)
{
        uint64_t v;

        if (parse_u64(value, k->type == K_MODE ? 8 : 10, &v) < 0)
                return core_error_set(err, -EINVAL, "%s: not a%s number: \"%s\"", k->name,
                                      k->type == K_MODE ? "n octal" : " non-negative", value);
        if (v < k->min || v > k->max)
                return core_error_set(err, -EINVAL, "%s: must be %" PRIu64 "..%" PRIu64
                                      ", got %" PRIu64, k->name, k->min, k->max, v);
        if (k->type == K_U64)
                *(uint64_t *)((char *)cfg + k->off) = v;
        else
                *(uint32_t *)((char *)cfg + k->off) = (uint32_t)v;
        return 0;
}

int config_set(struct brdfd_config *cfg, const char *key, const char *value,
               struct core_error *err)
{
        const struct key *k = key_find(key);
        int level;

        if (!k)
                return core_error_set(err, -ENOENT, "%s: unknown key", key);
        switch (k->type) {
        case K_U32:
        case K_U64:
        case K_MODE:
                return set_number(cfg, k, value, err);
        case K_BOOL:
                if (strcmp(value, "true") == 0 || strcmp(value, "yes") == 0 || strcmp(value, "1") == 0)
                        *(bool *)((char *)cfg + k->off) = true;
                else if (strcmp(value, "false") == 0 || strcmp(value, "no") == 0 ||
                         strcmp(value, "0") == 0)
                        *(bool *)((char *)cfg + k->off) = false;
                else
                        return core_error_set(err, -EINVAL, "%s: must be true or false, got \"%s\"",
                                              k->name, value);
                return 0;
        case K_LEVEL:
                if (log_level_from_name(value, &level) < 0)
                        return core_error_set(err, -EINVAL,
                                              "%s: must be err, warning, notice, info or debug, got \"%s\"",
                                              k->name, value);
                __attribute__((fallthrough)); /* stored as text */
        case K_STR:
                if (strlen(value) >= k->size)
                        return core_error_set(err, -EINVAL, "%s: longer than %zu bytes", k->name,
                                              k->size - 1);
                memcpy((char *)cfg + k->off, value, strlen(value) + 1);
                return 0;
        }
        return -EINVAL;
}

static char *strip(char *s)
{
        char *e;

        while (isspace((unsigned char)*s))
                s++;
        e = s + strlen(s);
        while (e > s && isspace((unsigned char)e[-1]))
                *--e = '\0';
        return s;
}

int config_set_pair(struct brdfd_config *cfg, const char *pair, struct core_error *err)
{
        char buf[CONFIG_STR_MAX + 64];
        char *eq;

        if (strlen(pair) >= sizeof(buf))
                return core_error_set(err, -EINVAL, "%.40s...: too long", pair);
        memcpy(buf, pair, strlen(pair) + 1);
        eq = strchr(buf, '=');
        if (!eq)
                return core_error_set(err, -EINVAL, "%s: expected key=value", pair);
        *eq = '\0';
        return config_set(cfg, strip(buf), strip(eq + 1), err);
}

int config_load(struct brdfd_config *cfg, const char *path, bool missing_ok,
                struct core_error *err)
{
        struct brdfd_config tmp = *cfg;
        char line[1024];
        unsigned lineno = 0;
        FILE *f;
        int r = 0;

        f = fopen(path, "re");
        if (!f) {
                if (errno == ENOENT && missing_ok)
                        return 0;
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        }
        while (fgets(line, sizeof(line), f)) {
                char *s, *hash;

                lineno++;
                if (!strchr(line, '\n') && !feof(f)) {
                        r = core_error_set(err, -EINVAL, "%s:%u: line too long", path, lineno);
                        break;
                }
                hash = strchr(line, '#');
                if (hash)
                        *hash = '\0';
                s = strip(line);
                if (!*s)
                        continue;
                r = config_set_pair(&tmp, s, err);
                if (r < 0) {
                        core_error_prefix(err, "%s:%u", path, lineno);
                        break;
                }
        }
        fclose(f);
        if (r == 0)
                *cfg = tmp;
        return r;
}

static int add_id(unsigned *n, unsigned max, uint32_t *arr, uint32_t id)
{
        for (unsigned i = 0; i < *n; i++)
                if (arr[i] == id)
                        return 0;
        if (*n >= max)
                return -E2BIG;
        arr[(*n)++] = id;
        return 0;
}

/* Resolves "name,123,other" into ids through getpwnam/getgrnam. */
static int resolve_list(const char *key, const char *list, bool users, uint32_t *arr,
                        unsigned *n, struct core_error *err)
{
        char buf[CONFIG_STR_MAX], *save = NULL, *tok;

        snprintf(buf, sizeof(buf), "%s", list);
        for (tok = strtok_r(buf, ", \t", &save); tok; tok = strtok_r(NULL, ", \t", &save)) {
                uint64_t v;
                uint32_t id;

                if (parse_u64(tok, 10, &v) == 0 && v < UINT32_MAX) {
                        id = (uint32_t)v;
                } else if (users) {
                        struct passwd *pw = getpwnam(tok);

                        if (!pw)
                                return core_error_set(err, -EINVAL, "%s: unknown user \"%s\"", key, tok);
                        id = pw->pw_uid;
                } else {
                        struct group *gr = getgrnam(tok);

                        if (!gr)
                                return core_error_set(err, -EINVAL, "%s: unknown group \"%s\"", key, tok);
                        id = gr->gr_gid;
                }
                if (add_id(n, CONFIG_MAX_IDS, arr, id) < 0)
                        return core_error_set(err, -EINVAL, "%s: more than %d entries", key,
                                              CONFIG_MAX_IDS);
        }
        return 0;
}

int config_finish(struct brdfd_config *cfg, struct core_error *err)
{
        enum brdf_evaluator ev;
        enum brdf_normalization nz;
        struct modbus_config mc;
        int r;

        if (cfg->image_chunk_bytes + 256 > cfg->max_frame_bytes)
                return core_error_set(err, -EINVAL,
                                      "image_chunk_bytes: %u does not fit max_frame_bytes %u (needs 256 bytes headroom)",
                                      cfg->image_chunk_bytes, cfg->max_frame_bytes);
        if (cfg->max_output_bytes < (uint64_t)cfg->max_frame_bytes * 2)
                return core_error_set(err, -EINVAL,
                                      "max_output_bytes: must be at least 2 * max_frame_bytes");
        if ((uint64_t)cfg->max_chunk_elements * 4 + 64 > cfg->max_frame_bytes)
                return core_error_set(err, -EINVAL,
                                      "max_chunk_elements: %u elements (4 bytes each) do not fit max_frame_bytes = %u",
                                      cfg->max_chunk_elements, cfg->max_frame_bytes);
        if (cfg->max_queue_per_client > cfg->max_queue)
                return core_error_set(err, -EINVAL, "max_queue_per_client: exceeds max_queue");
        if (cfg->max_upload_mb > cfg->upload_budget_mb)
                return core_error_set(err, -EINVAL,
                                      "max_upload_mb: %llu exceeds upload_budget_mb = %llu",
                                      (unsigned long long)cfg->max_upload_mb,
                                      (unsigned long long)cfg->upload_budget_mb);
        if (cfg->socket_path[0] != '/')
                return core_error_set(err, -EINVAL, "socket_path: must be absolute, got \"%s\"",
                                      cfg->socket_path);
        /* Checked even when Modbus is off: a bad address is a mistake
         * whether or not it is used yet, and enabling it later by a reload
         * must not be the first time anyone hears about it. */
        config_modbus(cfg, &mc);
        r = modbus_config_check(&mc, err);
        if (r < 0)
                return r;
        r = metrics_listen_check(cfg->metrics_listen, err); /* likewise */
        if (r < 0)
                return r;
        if (brdf_evaluator_from_name(cfg->default_evaluator, &ev) < 0)
                return core_error_set(err, -EINVAL, "default_evaluator: unknown \"%s\"",
                                      cfg->default_evaluator);
        if (brdf_normalization_from_name(cfg->default_normalization, &nz) < 0)
                return core_error_set(err, -EINVAL, "default_normalization: unknown \"%s\"",
                                      cfg->default_normalization);
        cfg->n_uids = cfg->n_gids = 0;
        add_id(&cfg->n_uids, CONFIG_MAX_IDS, cfg->uids, 0);
        add_id(&cfg->n_uids, CONFIG_MAX_IDS, cfg->uids, getuid());
        r = resolve_list("allow_users", cfg->allow_users, true, cfg->uids, &cfg->n_uids, err);
        if (r < 0)
                return r;
        r = resolve_list("allow_groups", cfg->allow_groups, false, cfg->gids, &cfg->n_gids, err);
        if (r < 0)
                return r;
        cfg->n_share_gids = 0;
        return resolve_list("scene_share_groups", cfg->scene_share_groups, false, cfg->share_gids,
                            &cfg->n_share_gids, err);
}

void config_print(const struct brdfd_config *cfg, void *file)
{
        FILE *f = file;

        for (size_t i = 0; i < sizeof(keys) / sizeof(keys[0]); i++) {
                const struct key *k = &keys[i];
                const char *p = (const char *)cfg + k->off;

                switch (k->type) {
                case K_U32:
                        fprintf(f, "%s = %" PRIu32 "\n", k->name, *(const uint32_t *)p);
                        break;
                case K_U64:
                        fprintf(f, "%s = %" PRIu64 "\n", k->name, *(const uint64_t *)p);
                        break;
                case K_MODE:
                        fprintf(f, "%s = %04" PRIo32 "\n", k->name, *(const uint32_t *)p);
                        break;
                case K_BOOL:
                        fprintf(f, "%s = %s\n", k->name, *(const bool *)p ? "true" : "false");
                        break;
                case K_STR:
                case K_LEVEL:
                        fprintf(f, "%s = %s\n", k->name, p);
                        break;
                }
        }
}
