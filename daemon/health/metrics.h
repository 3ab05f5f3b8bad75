/* The metrics endpoint: GET /metrics in the Prometheus text exposition
 * format 0.0.4 (what Prometheus, OpenMetrics scrapers and Debian 12's
 * promtool all read; promtool 2.42 rejects OpenMetrics' "info" type) over
 * HTTP, served by GNU libmicrohttpd in its own thread. It reads the same
 * lock-free counters as the Modbus server (stats.h) and never touches the
 * event loop, so a slow or hostile scraper cannot delay rendering; MHD's
 * connection limits, timeout and per-connection memory bound what one
 * can hold. Off by default; binds to loopback by default. */
#ifndef BRDFD_HEALTH_METRICS_H
#define BRDFD_HEALTH_METRICS_H

#include <stdbool.h>
#include <stdint.h>

#include "error.h"
#include "stats.h"

#define METRICS_MAX_CONNECTIONS 16 /* all scrapers together */
#define METRICS_MAX_PER_IP 8
#define METRICS_TIMEOUT_S 5        /* an idle or slow connection is closed */
#define METRICS_MEMORY_BYTES 16384 /* per connection: a request's headers must fit */

struct metrics_server;

/* Build information exported as brdfd_build_info. */
struct metrics_info {
        const char *version;
        unsigned protocol_version;
};

/* Binds listen ("A.B.C.D:PORT" / "[v6]:PORT"; port 0: any) and starts
 * the server thread; err names metrics_listen on failure. */
int metrics_server_start(const char *listen, struct brdfd_stats *stats,
                         const struct metrics_info *info, struct metrics_server **ret,
                         struct core_error *err);
/* The bound port. */
uint16_t metrics_server_port(const struct metrics_server *m);
/* Checks listen without binding. */
int metrics_listen_check(const char *listen, struct core_error *err);
void metrics_server_stop(struct metrics_server *m); /* NULL: no-op */
/* The exposition text for a snapshot into buf; returns its length, or
 * -ENOBUFS when size is too small. */
int metrics_format(const struct brdfd_stats_snapshot *snap, const struct metrics_info *info,
                   char *buf, size_t size);

#endif
