#include "metrics.h"

#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <microhttpd.h>

#include "error_set.h"
#include "modbus.h"

struct metrics_server {
        struct MHD_Daemon *mhd;
        struct brdfd_stats *stats;
        struct metrics_info info;
        uint16_t port;
};

struct out {
        char *buf;
        size_t size, len;
        bool full;
};

__attribute__((format(printf, 2, 3))) static void put(struct out *o, const char *fmt, ...)
{
        va_list ap;
        int n;

        if (o->full)
                return;
        va_start(ap, fmt);
        n = vsnprintf(o->buf + o->len, o->size - o->len, fmt, ap);
        va_end(ap);
        if (n < 0 || (size_t)n >= o->size - o->len)
                o->full = true;
        else
                o->len += (size_t)n;
}

static void metric(struct out *o, const char *name, const char *type, const char *help)
{
        put(o, "# HELP %s %s\n# TYPE %s %s\n", name, help, name, type);
}

int metrics_format(const struct brdfd_stats_snapshot *s, const struct metrics_info *info,
                   char *buf, size_t size)
{
        struct out o = { .buf = buf, .size = size };
        uint64_t cum = 0;

        metric(&o, "brdfd_build_info", "gauge", "brdfd version and control protocol version (always 1)");
        put(&o, "brdfd_build_info{version=\"%s\",protocol=\"%u\"} 1\n", info->version,
            info->protocol_version);
        metric(&o, "brdfd_status", "gauge",
               "0 starting, 1 serving, 2 degraded, 3 draining (as Modbus register 0)");
        put(&o, "brdfd_status %d\n", (int)s->status);
        metric(&o, "brdfd_uptime_seconds", "gauge", "seconds since the daemon started");
        put(&o, "brdfd_uptime_seconds %llu\n", (unsigned long long)s->uptime_sec);
        metric(&o, "brdfd_requests_total", "counter",
               "requests answered, by kind and result (summed over kinds: Stats requests_served, requests_failed)");
        for (int k = 0; k < STATS_KINDS; k++) {
                put(&o, "brdfd_requests_total{kind=\"%s\",result=\"ok\"} %llu\n", stats_kind_names[k],
                    (unsigned long long)s->requests_by_kind[k][0]);
                put(&o, "brdfd_requests_total{kind=\"%s\",result=\"error\"} %llu\n", stats_kind_names[k],
                    (unsigned long long)s->requests_by_kind[k][1]);
        }
        metric(&o, "brdfd_queue_depth", "gauge", "render jobs waiting");
        put(&o, "brdfd_queue_depth %u\n", s->queue_depth);
        metric(&o, "brdfd_active_renders", "gauge", "render jobs running");
        put(&o, "brdfd_active_renders %u\n", s->active_renders);
        metric(&o, "brdfd_clients", "gauge", "connections on the control socket");
        put(&o, "brdfd_clients %u\n", s->clients);
        metric(&o, "brdfd_cache_bytes", "gauge", "bytes held by the scene cache");
        put(&o, "brdfd_cache_bytes %llu\n", (unsigned long long)s->cache_bytes);
        metric(&o, "brdfd_cache_scenes", "gauge", "scenes in the cache");
        put(&o, "brdfd_cache_scenes %u\n", s->cache_scenes);
        metric(&o, "brdfd_upload_bytes", "gauge", "bytes held by scene uploads in progress");
        put(&o, "brdfd_upload_bytes %llu\n", (unsigned long long)s->upload_bytes);
        metric(&o, "brdfd_peers_refused_total", "counter",
               "peers refused at accept or revoked by a reload");
        put(&o, "brdfd_peers_refused_total %llu\n", (unsigned long long)s->peers_refused);
        metric(&o, "brdfd_loop_age_seconds", "gauge",
               "seconds since the event loop last completed an iteration");
        put(&o, "brdfd_loop_age_seconds %llu\n", (unsigned long long)s->loop_age_sec);
        metric(&o, "brdfd_render_seconds", "histogram", "render durations (a compare counts its two renders as one)");
        for (int i = 0; i <= STATS_RENDER_BUCKETS; i++) {
                cum += s->render_buckets[i];
                if (i < STATS_RENDER_BUCKETS)
                        put(&o, "brdfd_render_seconds_bucket{le=\"%g\"} %llu\n", stats_render_bucket_s[i],
                            (unsigned long long)cum);
                else
                        put(&o, "brdfd_render_seconds_bucket{le=\"+Inf\"} %llu\n", (unsigned long long)cum);
        }
        /* The count is the buckets' total, so the histogram is consistent
         * even when a render finishes between two reads. */
        put(&o, "brdfd_render_seconds_count %llu\n", (unsigned long long)cum);
        put(&o, "brdfd_render_seconds_sum %.6f\n", (double)s->total_render_usec / 1e6);
        return o.full ? -ENOBUFS : (int)o.len;
}

static enum MHD_Result answer(void *cls, struct MHD_Connection *conn, const char *url,
                              const char *method, const char *version, const char *upload_data,
                              size_t *upload_data_size, void **con_cls)
{
        static const char not_found[] = "not found: the metrics are at /metrics\n";
        static const char bad_method[] = "method not allowed: GET /metrics\n";
        struct metrics_server *m = cls;
        struct brdfd_stats_snapshot snap;
        struct MHD_Response *resp;
        enum MHD_Result ret;
        char buf[8192];
        unsigned status = MHD_HTTP_OK;
        int n;

        (void)version;
        (void)upload_data;
        (void)con_cls;
        if (*upload_data_size) {
                *upload_data_size = 0; /* a body is read and ignored */
                return MHD_YES;
        }
        if (strcmp(method, "GET") != 0 && strcmp(method, "HEAD") != 0) {
                status = MHD_HTTP_METHOD_NOT_ALLOWED;
                resp = MHD_create_response_from_buffer(sizeof(bad_method) - 1, (void *)bad_method,
                                                       MHD_RESPMEM_PERSISTENT);
        } else if (strcmp(url, "/metrics") != 0) {
                status = MHD_HTTP_NOT_FOUND;
                resp = MHD_create_response_from_buffer(sizeof(not_found) - 1, (void *)not_found,
                                                       MHD_RESPMEM_PERSISTENT);
        } else {
                stats_snapshot(m->stats, &snap);
                n = metrics_format(&snap, &m->info, buf, sizeof(buf));
                if (n < 0)
                        return MHD_NO;
                resp = MHD_create_response_from_buffer((size_t)n, buf, MHD_RESPMEM_MUST_COPY);
        }
        if (!resp)
                return MHD_NO;
        MHD_add_response_header(resp, "Content-Type",
                                status == MHD_HTTP_OK
                                        ? "text/plain; version=0.0.4; charset=utf-8"
                                        : "text/plain; charset=utf-8");
        ret = MHD_queue_response(conn, status, resp);
        MHD_destroy_response(resp);
        return ret;
}

int metrics_listen_check(const char *listen, struct core_error *err)
{
        struct sockaddr_storage ss;
        socklen_t len;

        return health_parse_listen("metrics_listen", listen, &ss, &len, err);
}

int metrics_server_start(const char *listen, struct brdfd_stats *stats,
                         const struct metrics_info *info, struct metrics_server **ret,
                         struct core_error *err)
{
        struct sockaddr_storage ss;
        struct metrics_server *m;
        const union MHD_DaemonInfo *di;
        socklen_t len;
        unsigned flags = MHD_USE_INTERNAL_POLLING_THREAD | MHD_USE_POLL | MHD_USE_ERROR_LOG;
        int r;

        r = health_parse_listen("metrics_listen", listen, &ss, &len, err);
        if (r < 0)
                return r;
        m = calloc(1, sizeof(*m));
        if (!m)
                return health_error_set(err, -ENOMEM, "metrics: out of memory");
        m->stats = stats;
        m->info = *info;
        if (ss.ss_family == AF_INET6)
                flags |= MHD_USE_IPv6;
        m->mhd = MHD_start_daemon(flags, 0, NULL, NULL, answer, m,
                                  MHD_OPTION_SOCK_ADDR, (struct sockaddr *)&ss,
                                  MHD_OPTION_CONNECTION_LIMIT, (unsigned)METRICS_MAX_CONNECTIONS,
                                  MHD_OPTION_PER_IP_CONNECTION_LIMIT, (unsigned)METRICS_MAX_PER_IP,
                                  MHD_OPTION_CONNECTION_TIMEOUT, (unsigned)METRICS_TIMEOUT_S,
                                  MHD_OPTION_CONNECTION_MEMORY_LIMIT, (size_t)METRICS_MEMORY_BYTES,
                                  MHD_OPTION_LISTEN_BACKLOG_SIZE, 16u, MHD_OPTION_END);
        if (!m->mhd) {
                free(m);
                return health_error_set(err, -EADDRINUSE,
                                        "metrics_listen: cannot listen on %s (in use, or not an address of this host)",
                                        listen);
        }
        di = MHD_get_daemon_info(m->mhd, MHD_DAEMON_INFO_BIND_PORT);
        m->port = di ? di->port : 0;
        *ret = m;
        return 0;
}

uint16_t metrics_server_port(const struct metrics_server *m)
{
        return m->port;
}

void metrics_server_stop(struct metrics_server *m)
{
        if (!m)
                return;
        MHD_stop_daemon(m->mhd);
        free(m);
}
