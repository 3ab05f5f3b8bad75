/* Service counters shared by the daemon (which updates them), the Stats and
 * Health replies, and the Modbus TCP status registers (which read them).
 *
 * Lock-free: every field is a C11 atomic updated with relaxed ordering, so
 * the Modbus thread can read a snapshot at any time without taking a lock
 * the event loop might hold. A snapshot is not one instant across fields;
 * monitoring does not need that. */
#ifndef BRDFD_HEALTH_STATS_H
#define BRDFD_HEALTH_STATS_H

#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>

enum brdfd_status {
        BRDFD_STATUS_STARTING = 0,
        BRDFD_STATUS_SERVING = 1,  /* healthy */
        BRDFD_STATUS_DEGRADED = 2, /* serving, but e.g. queue full or cache over budget */
        BRDFD_STATUS_DRAINING = 3, /* SIGTERM received, finishing in-flight work */
};

/* Upper bounds (seconds) of the render duration histogram's buckets; a
 * last bucket, +Inf, takes the rest (metrics.c). */
#define STATS_RENDER_BUCKETS 11
extern const double stats_render_bucket_s[STATS_RENDER_BUCKETS];

/* What a request was, for brdfd_requests_total{kind, result} (metrics.c):
 * the request an answer (reply or Error) ends. Upload is the whole upload
 * (Begin, chunks, End); "other" an envelope with no request body (before
 * Hello, an unknown type, a reply type sent to the daemon). */
enum stats_kind {
        STATS_KIND_OTHER, /* 0: what a zeroed connection answers */
        STATS_KIND_HELLO,
        STATS_KIND_UPLOAD,
        STATS_KIND_RENDER,
        STATS_KIND_COMPARE,
        STATS_KIND_CANCEL,
        STATS_KIND_DROP,
        STATS_KIND_STATS,
        STATS_KIND_HEALTH,
        STATS_KINDS
};
extern const char *const stats_kind_names[STATS_KINDS];

struct brdfd_stats {
        atomic_int status;              /* enum brdfd_status */
        atomic_uint_fast64_t start_usec; /* CLOCK_MONOTONIC at start */
        atomic_uint_fast64_t requests_served;
        atomic_uint_fast64_t requests_failed;
        /* the same by kind: [kind][0] answered, [kind][1] failed */
        atomic_uint_fast64_t requests_by_kind[STATS_KINDS][2];
        atomic_uint_fast32_t queue_depth;
        atomic_uint_fast32_t active_renders;
        atomic_uint_fast32_t clients;
        atomic_uint_fast64_t cache_bytes;
        atomic_uint_fast32_t cache_scenes;
        atomic_uint_fast64_t renders_done;
        atomic_uint_fast64_t last_render_usec;
        atomic_uint_fast64_t total_render_usec;
        /* CLOCK_MONOTONIC of the event loop's last iteration (stats_loop_tick):
         * the Modbus thread reads its age to see a stalled loop. */
        atomic_uint_fast64_t loop_tick_usec;
        atomic_uint_fast64_t upload_bytes; /* arrays of uploads in progress */
        /* peers refused at accept (allow-lists, max_clients, max_clients_per_uid)
         * plus connections closed because a reload revoked their access */
        atomic_uint_fast64_t peers_refused;
        /* renders by duration: [i] counts those <= stats_render_bucket_s[i]
         * and > the bound before; [STATS_RENDER_BUCKETS] the rest */
        atomic_uint_fast64_t render_buckets[STATS_RENDER_BUCKETS + 1];
};

struct brdfd_stats_snapshot {
        enum brdfd_status status;
        uint64_t uptime_sec;
        uint64_t requests_served, requests_failed;
        uint64_t requests_by_kind[STATS_KINDS][2]; /* [kind][0 ok, 1 error] */
        uint32_t queue_depth, active_renders, clients;
        uint64_t cache_bytes;
        uint32_t cache_scenes;
        uint64_t renders_done;
        uint64_t last_render_usec, mean_render_usec;
        uint64_t loop_age_sec; /* seconds since stats_loop_tick() (or stats_init()) */
        uint64_t upload_bytes;
        uint64_t peers_refused;
        uint64_t total_render_usec;
        uint64_t render_buckets[STATS_RENDER_BUCKETS + 1]; /* not cumulative */
};

uint64_t stats_now_usec(void); /* CLOCK_MONOTONIC */
void stats_init(struct brdfd_stats *s);
void stats_set_status(struct brdfd_stats *s, enum brdfd_status st);
void stats_request_done(struct brdfd_stats *s, enum stats_kind kind, bool ok);
void stats_render_done(struct brdfd_stats *s, uint64_t usec);
void stats_set_queue(struct brdfd_stats *s, uint32_t queue_depth, uint32_t active_renders);
void stats_set_clients(struct brdfd_stats *s, uint32_t clients);
void stats_set_cache(struct brdfd_stats *s, uint64_t bytes, uint32_t scenes);
/* The event loop calls this once per iteration (it runs at least every tick). */
void stats_loop_tick(struct brdfd_stats *s, uint64_t now_usec);
void stats_set_uploads(struct brdfd_stats *s, uint64_t bytes);
void stats_peer_refused(struct brdfd_stats *s);
void stats_snapshot(const struct brdfd_stats *s, struct brdfd_stats_snapshot *ret);
const char *stats_status_name(enum brdfd_status st);

#endif
