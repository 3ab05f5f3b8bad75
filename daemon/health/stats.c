#include "stats.h"

#include <time.h>

const double stats_render_bucket_s[STATS_RENDER_BUCKETS] = {
        0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60,
};

const char *const stats_kind_names[STATS_KINDS] = {
        [STATS_KIND_HELLO] = "hello",   [STATS_KIND_UPLOAD] = "upload", [STATS_KIND_RENDER] = "render",
        [STATS_KIND_COMPARE] = "compare", [STATS_KIND_CANCEL] = "cancel", [STATS_KIND_DROP] = "drop",
        [STATS_KIND_STATS] = "stats",   [STATS_KIND_HEALTH] = "health", [STATS_KIND_OTHER] = "other",
};

uint64_t stats_now_usec(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

void stats_init(struct brdfd_stats *s)
{
        atomic_init(&s->status, BRDFD_STATUS_STARTING);
        atomic_init(&s->start_usec, stats_now_usec());
        atomic_init(&s->requests_served, 0);
        atomic_init(&s->requests_failed, 0);
        for (int k = 0; k < STATS_KINDS; k++) {
                atomic_init(&s->requests_by_kind[k][0], 0);
                atomic_init(&s->requests_by_kind[k][1], 0);
        }
        atomic_init(&s->queue_depth, 0);
        atomic_init(&s->active_renders, 0);
        atomic_init(&s->clients, 0);
        atomic_init(&s->cache_bytes, 0);
        atomic_init(&s->cache_scenes, 0);
        atomic_init(&s->renders_done, 0);
        atomic_init(&s->last_render_usec, 0);
        atomic_init(&s->total_render_usec, 0);
        atomic_init(&s->loop_tick_usec, stats_now_usec());
        atomic_init(&s->upload_bytes, 0);
        atomic_init(&s->peers_refused, 0);
        for (int i = 0; i <= STATS_RENDER_BUCKETS; i++)
                atomic_init(&s->render_buckets[i], 0);
}

void stats_set_status(struct brdfd_stats *s, enum brdfd_status st)
{
        atomic_store_explicit(&s->status, (int)st, memory_order_relaxed);
}

void stats_request_done(struct brdfd_stats *s, enum stats_kind kind, bool ok)
{
        if ((unsigned)kind >= STATS_KINDS)
                kind = STATS_KIND_OTHER;
        atomic_fetch_add_explicit(ok ? &s->requests_served : &s->requests_failed, 1,
                                  memory_order_relaxed);
        atomic_fetch_add_explicit(&s->requests_by_kind[kind][ok ? 0 : 1], 1, memory_order_relaxed);
}

void stats_render_done(struct brdfd_stats *s, uint64_t usec)
{
        atomic_store_explicit(&s->last_render_usec, usec, memory_order_relaxed);
        atomic_fetch_add_explicit(&s->total_render_usec, usec, memory_order_relaxed);
        atomic_fetch_add_explicit(&s->renders_done, 1, memory_order_relaxed);
        int b = 0;

        while (b < STATS_RENDER_BUCKETS && (double)usec / 1e6 > stats_render_bucket_s[b])
                b++;
        atomic_fetch_add_explicit(&s->render_buckets[b], 1, memory_order_relaxed);
}

void stats_set_queue(struct brdfd_stats *s, uint32_t queue_depth, uint32_t active_renders)
{
        atomic_store_explicit(&s->queue_depth, queue_depth, memory_order_relaxed);
        atomic_store_explicit(&s->active_renders, active_renders, memory_order_relaxed);
}

void stats_set_clients(struct brdfd_stats *s, uint32_t clients)
{
        atomic_store_explicit(&s->clients, clients, memory_order_relaxed);
}

void stats_set_cache(struct brdfd_stats *s, uint64_t bytes, uint32_t scenes)
{
        atomic_store_explicit(&s->cache_bytes, bytes, memory_order_relaxed);
        atomic_store_explicit(&s->cache_scenes, scenes, memory_order_relaxed);
}

void stats_loop_tick(struct brdfd_stats *s, uint64_t now_usec)
{
        atomic_store_explicit(&s->loop_tick_usec, now_usec, memory_order_relaxed);
}

void stats_set_uploads(struct brdfd_stats *s, uint64_t bytes)
{
        atomic_store_explicit(&s->upload_bytes, bytes, memory_order_relaxed);
}

void stats_peer_refused(struct brdfd_stats *s)
{
        atomic_fetch_add_explicit(&s->peers_refused, 1, memory_order_relaxed);
}

void stats_snapshot(const struct brdfd_stats *s, struct brdfd_stats_snapshot *ret)
{
        /* The atomics are read through a non-const pointer: C11's atomic_load
         * takes a const-qualified pointer only from C17 on in some libcs. */
        struct brdfd_stats *m = (struct brdfd_stats *)s;
        uint64_t done, total, tick, now = stats_now_usec();

        ret->status = (enum brdfd_status)atomic_load_explicit(&m->status, memory_order_relaxed);
        ret->uptime_sec = (now - atomic_load_explicit(&m->start_usec, memory_order_relaxed)) / 1000000u;
        ret->requests_served = atomic_load_explicit(&m->requests_served, memory_order_relaxed);
        ret->requests_failed = atomic_load_explicit(&m->requests_failed, memory_order_relaxed);
        for (int k = 0; k < STATS_KINDS; k++)
                for (int r = 0; r < 2; r++)
                        ret->requests_by_kind[k][r] =
                                atomic_load_explicit(&m->requests_by_kind[k][r], memory_order_relaxed);
        ret->queue_depth = (uint32_t)atomic_load_explicit(&m->queue_depth, memory_order_relaxed);
        ret->active_renders = (uint32_t)atomic_load_explicit(&m->active_renders, memory_order_relaxed);
        ret->clients = (uint32_t)atomic_load_explicit(&m->clients, memory_order_relaxed);
        ret->cache_bytes = atomic_load_explicit(&m->cache_bytes, memory_order_relaxed);
        ret->cache_scenes = (uint32_t)atomic_load_explicit(&m->cache_scenes, memory_order_relaxed);
        done = atomic_load_explicit(&m->renders_done, memory_order_relaxed);
        total = atomic_load_explicit(&m->total_render_usec, memory_order_relaxed);
        ret->renders_done = done;
        ret->last_render_usec = atomic_load_explicit(&m->last_render_usec, memory_order_relaxed);
        ret->mean_render_usec = done ? total / done : 0;
        tick = atomic_load_explicit(&m->loop_tick_usec, memory_order_relaxed);
        /* The loop's clock reading may be a little newer than ours. */
        ret->loop_age_sec = now > tick ? (now - tick) / 1000000u : 0;
        ret->upload_bytes = atomic_load_explicit(&m->upload_bytes, memory_order_relaxed);
        ret->peers_refused = atomic_load_explicit(&m->peers_refused, memory_order_relaxed);
        ret->total_render_usec = total;
        for (int i = 0; i <= STATS_RENDER_BUCKETS; i++)
                ret->render_buckets[i] = atomic_load_explicit(&m->render_buckets[i], memory_order_relaxed);
}

const char *stats_status_name(enum brdfd_status st)
{
        switch (st) {
        case BRDFD_STATUS_STARTING:
                return "starting";
        case BRDFD_STATUS_SERVING:
                return "serving";
        case BRDFD_STATUS_DEGRADED:
                return "degraded";
        case BRDFD_STATUS_DRAINING:
                return "draining";
        }
        return "unknown";
}
