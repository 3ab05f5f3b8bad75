/* brdfd: the rendering daemon. Option parsing, configuration (file +
 * overrides, reloaded on SIGHUP), signals through a signalfd in the event
 * loop, systemd notification, drain on SIGTERM. */
#include <errno.h>
#include <getopt.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/signalfd.h>
#include <unistd.h>

#include "job.h"
#include "listen.h"
#include "log.h"
#include "metrics.h"
#include "modbus.h"
#include "server.h"

#ifndef BRDFD_VERSION
#define BRDFD_VERSION "unknown"
#endif

#define TICK_MS 100
/* After the drain grace period the cancelled jobs' replies get this long
 * to be read before the daemon exits. */
#define DRAIN_EXIT_MS 2000u
/* Beyond grace + exit, for the cleanup (joining workers, freeing). */
#define DRAIN_MARGIN_MS 5000u

static void usage(FILE *f)
{
        fprintf(f,
                "Usage: brdfd [OPTIONS]\n"
                "Rendering daemon for energy-normalized Phong/Blinn-Phong BRDFs.\n\n"
                "  -c, --config PATH     configuration file (default " CONFIG_DEFAULT_PATH ";\n"
                "                        a missing default file is not an error)\n"
                "  -s, --socket PATH     listen on PATH (standalone mode; default " CONFIG_DEFAULT_SOCKET ")\n"
                "                        ignored when systemd passes a socket (socket activation)\n"
                "  -l, --log-level LVL   err, warning, notice, info, debug\n"
                "  -w, --workers N       renders at once\n"
                "  -o, --set KEY=VALUE   override any configuration key (repeatable)\n"
                "      --print-config    print the effective configuration and exit\n"
                "  -h, --help            this help\n"
                "  -V, --version         version\n\n"
                "Signals: SIGTERM/SIGINT drain and exit, SIGHUP reloads the configuration.\n"
                "Protocol: proto/PROTOCOL.md. Configuration keys: docs/daemon.md.\n");
}

/* Builds the configuration: defaults, file, overrides (in this order, so
 * the command line wins), then the cross checks. */
static int load_config(struct server *s, struct brdfd_config *out, struct core_error *err)
{
        struct brdfd_config cfg;
        int r;

        config_init(&cfg);
        r = config_load(&cfg, s->config_path, !s->config_required, err);
        if (r < 0)
                return r;
        for (int i = 0; i < s->n_overrides; i++) {
                r = config_set_pair(&cfg, s->overrides[i], err);
                if (r < 0)
                        return core_error_prefix(err, "command line");
        }
        r = config_finish(&cfg, err);
        if (r < 0)
                return r;
        *out = cfg;
        return 0;
}

/* Descriptors the daemon needs besides its client connections: stdio, the
 * listening socket, epoll, signalfd, the pool's eventfd, the journal,
 * lingering refusals (bounded separately: see conn_linger) and slack for
 * libraries; plus Modbus' listener and clients when enabled. */
#define NOFILE_BASE 32u
#define NOFILE_MIN_CLIENTS 8u

/* Descriptors for `clients` connections: one socket each, and for the
 * v1.4 shared image buffers two each (the memfd, and the copy for the
 * client until it has been passed: shm_image_new makes both). A
 * connection holds at most one buffer, and a running render orphaned by
 * its closed connection keeps its own until its worker returns, so there
 * are at most clients + workers buffers, and at most
 * shared_image_budget_mb of them (each is at least 1 MiB). Lingering
 * refusals are not counted (at most 64, LINGER_MAX: accept waits when
 * they use up the limit, conn_accept). */
static uint64_t nofile_need(const struct brdfd_config *cfg, uint64_t base, uint64_t clients, unsigned workers)
{
        uint64_t buffers = clients + workers;

        if (buffers > cfg->shared_image_budget_mb)
                buffers = cfg->shared_image_budget_mb;
        return base + clients + 2 * buffers;
}

/* max_clients against RLIMIT_NOFILE (nofile_need): the soft limit is
 * raised as far as the hard limit allows; if max_clients still does not
 * fit, it is lowered to the most that fits, with a warning (a service
 * that keeps serving fewer clients beats one that refuses to start, and
 * accept() running out of descriptors would be worse: see conn_accept).
 * Fewer than NOFILE_MIN_CLIENTS is an error. workers: the running pool's
 * (a reload does not change it). */
static int check_nofile(struct brdfd_config *cfg, unsigned workers, struct core_error *err)
{
        uint64_t base = NOFILE_BASE + (cfg->modbus_enabled ? cfg->modbus_max_clients + 1u : 0u);
        uint64_t need = nofile_need(cfg, base, cfg->max_clients, workers);
        uint64_t lo = 0, hi = cfg->max_clients;
        struct rlimit rl;

        if (getrlimit(RLIMIT_NOFILE, &rl) < 0)
                return 0;
        if (rl.rlim_cur != RLIM_INFINITY && rl.rlim_cur < need &&
            (rl.rlim_max == RLIM_INFINITY || rl.rlim_max > rl.rlim_cur)) {
                struct rlimit up = rl;

                up.rlim_cur = rl.rlim_max == RLIM_INFINITY || rl.rlim_max > need ? need : rl.rlim_max;
                if (setrlimit(RLIMIT_NOFILE, &up) == 0)
                        rl = up;
        }
        if (rl.rlim_cur == RLIM_INFINITY || rl.rlim_cur >= need)
                return 0;
        if (rl.rlim_cur < nofile_need(cfg, base, NOFILE_MIN_CLIENTS, workers))
                return core_error_set(err, -EMFILE,
                                      "max_clients: RLIMIT_NOFILE = %llu leaves room for fewer than %u clients (needs %llu for the daemon itself and %llu for %u clients with shared image buffers); raise LimitNOFILE=",
                                      (unsigned long long)rl.rlim_cur, NOFILE_MIN_CLIENTS, (unsigned long long)base,
                                      (unsigned long long)(nofile_need(cfg, base, NOFILE_MIN_CLIENTS, workers) - base),
                                      NOFILE_MIN_CLIENTS);
        /* the most clients that fit: nofile_need grows with clients */
        while (lo < hi) {
                uint64_t mid = lo + (hi - lo + 1) / 2;

                if (nofile_need(cfg, base, mid, workers) <= rl.rlim_cur)
                        lo = mid;
                else
                        hi = mid - 1;
        }
        log_warning("max_clients = %u needs about %llu file descriptors (%llu for the daemon, one per client, two per shared image buffer: shared_image_budget_mb = %llu) but RLIMIT_NOFILE is %llu: serving at most %llu clients (raise LimitNOFILE= or lower max_clients)",
                    cfg->max_clients, (unsigned long long)need, (unsigned long long)base,
                    (unsigned long long)cfg->shared_image_budget_mb, (unsigned long long)rl.rlim_cur,
                    (unsigned long long)lo);
        cfg->max_clients = (uint32_t)lo;
        return 0;
}

static void apply_log_level(const struct brdfd_config *cfg)
{
        int lvl;

        if (log_level_from_name(cfg->log_level, &lvl) == 0)
                log_set_level(lvl);
}

/* The STATUS= line: state and the counters, then the note of the last
 * reload if it failed (kept until a reload succeeds). */
static void status_line(const struct server *s, char *buf, size_t size)
{
        snprintf(buf, size, "%s: %u clients, %u queued, %u running, %u scenes cached%s%s",
                 s->draining ? "draining" : "serving", s->n_conns, s->queued_total, s->running,
                 s->cache.count, s->status_note[0] ? "; " : "", s->status_note);
}

/* READY=1 after a reload carries the full STATUS= line, and update_status()
 * compares against it: systemd shows the detail at once, not only after
 * the next counter change. */
static void ready_with_status(struct server *s)
{
        status_line(s, s->status_last, sizeof(s->status_last));
        notify_ready(s->status_last);
}

/* Modbus from cfg's modbus_* keys: started, stopped, rebound or given new
 * limits so that what runs matches cfg. On failure what ran before still
 * runs (err names the key) and the caller keeps its configuration. */
static const struct metrics_info metrics_info = {
        .version = BRDFD_VERSION, .protocol_version = BRDFD_PROTOCOL_VERSION,
};

/* The metrics endpoint for cfg: started, stopped, or rebound when
 * metrics_listen changed; on failure the old endpoint stays (or comes
 * back on its address) and err names metrics_listen. */
static int apply_metrics(struct server *s, const struct brdfd_config *cfg, struct core_error *err)
{
        struct metrics_server *old = s->metrics, *m = NULL;
        struct core_error e2 = { 0 };
        int r;

        if (!cfg->metrics_enabled) {
                if (old)
                        log_notice("metrics: stopped (metrics_enabled = false)");
                metrics_server_stop(old);
                s->metrics = NULL;
                return 0;
        }
        if (old && modbus_listen_equal(cfg->metrics_listen, s->cfg.metrics_listen))
                return 0;
        r = metrics_server_start(cfg->metrics_listen, &s->stats, &metrics_info, &m, err);
        if (r < 0 && old) {
                /* Perhaps the new address overlaps the old one. */
                metrics_server_stop(old);
                s->metrics = old = NULL;
                r = metrics_server_start(cfg->metrics_listen, &s->stats, &metrics_info, &m, err);
                if (r < 0 && metrics_server_start(s->cfg.metrics_listen, &s->stats, &metrics_info,
                                                  &old, &e2) < 0)
                        log_err("metrics: cannot return to %s: %s", s->cfg.metrics_listen, e2.msg);
                if (r < 0)
                        s->metrics = old;
        }
        if (r < 0)
                return r;
        metrics_server_stop(old);
        s->metrics = m;
        log_notice("metrics: serving OpenMetrics on http://%s/metrics", cfg->metrics_listen);
        return 0;
}

static int apply_modbus(struct server *s, const struct brdfd_config *cfg, struct core_error *err)
{
        struct modbus_server *old = s->modbus, *m = NULL;
        struct modbus_config mc, oldmc;
        int r;

        if (!cfg->modbus_enabled) {
                if (old)
                        log_notice("modbus: stopped (modbus_enabled = false)");
                modbus_server_stop(old);
                s->modbus = NULL;
                return 0;
        }
        config_modbus(cfg, &mc);
        if (old && modbus_listen_equal(cfg->modbus_listen, s->cfg.modbus_listen))
                return modbus_server_set_limits(old, &mc, err);
        r = modbus_server_start(&mc, &s->stats, &m, err);
        if (r == -EADDRINUSE && old) {
                /* The new address overlaps the old one (e.g. 0.0.0.0 and
                 * 127.0.0.1 on one port): free it, and come back on the old
                 * address if the new one still cannot be had. */
                modbus_server_stop(old);
                s->modbus = old = NULL;
                r = modbus_server_start(&mc, &s->stats, &m, err);
                if (r < 0) {
                        struct core_error e2 = { 0 };

                        config_modbus(&s->cfg, &oldmc);
                        if (modbus_server_start(&oldmc, &s->stats, &old, &e2) < 0)
                                log_err("modbus: cannot return to %s: %s", oldmc.listen, e2.msg);
                        s->modbus = old;
                }
        }
        if (r < 0)
                return r;
        modbus_server_stop(old);
        s->modbus = m;
        log_notice("modbus: serving status registers on %s", cfg->modbus_listen);
        return 0;
}

/* SIGHUP: everything but the socket, the worker count and the Embree
 * configuration takes effect at once (those need a restart: logged),
 * Modbus included (rebound, started or stopped). A bad file, or a Modbus
 * address that cannot be bound, keeps the old configuration as a whole. */
static void reload(struct server *s)
{
        struct core_error err = { 0 };
        struct brdfd_config cfg;
        unsigned revoked;

        notify_reloading("reloading configuration");
        if (load_config(s, &cfg, &err) < 0 || check_nofile(&cfg, s->cfg.workers, &err) < 0 ||
            apply_modbus(s, &cfg, &err) < 0 || apply_metrics(s, &cfg, &err) < 0) {
                log_err("reload: %s; keeping the current configuration", err.msg);
                snprintf(s->status_note, sizeof(s->status_note), "last reload failed: %.200s", err.msg);
                ready_with_status(s);
                return;
        }
        s->status_note[0] = '\0';
        if (strcmp(cfg.socket_path, s->cfg.socket_path) != 0 || cfg.workers != s->cfg.workers ||
            strcmp(cfg.embree_config, s->cfg.embree_config) != 0 ||
            cfg.max_frame_bytes != s->cfg.max_frame_bytes)
                log_warning("reload: socket_path, workers, embree_config and max_frame_bytes change on restart only");
        strcpy(cfg.socket_path, s->cfg.socket_path);
        cfg.workers = s->cfg.workers;
        cfg.max_frame_bytes = s->cfg.max_frame_bytes;
        strcpy(cfg.embree_config, s->cfg.embree_config);
        s->cfg = cfg;
        apply_log_level(&s->cfg);
        cache_set_budget(&s->cache, s->cfg.cache_budget_mb << 20);
        /* An allow-list is a promise about who renders now, not only about
         * who may connect next. */
        revoked = conns_revoke_disallowed(s);
        if (revoked)
                log_notice("reload: closed %u connection(s) whose peer is no longer allowed",
                           revoked);
        server_update_stats(s);
        log_notice("configuration reloaded from %s", s->config_path);
        ready_with_status(s);
}

/* STATUS= for systemctl status when it changed. */
static void update_status_now(struct server *s)
{
        char now[sizeof(s->status_last)];

        status_line(s, now, sizeof(now));
        if (strcmp(now, s->status_last) != 0) {
                notify_status("%s", now);
                memcpy(s->status_last, now, sizeof(now));
        }
}

/* At most once a second (the tick is 100 ms). */
static void update_status(struct server *s)
{
        if (++s->ticks % 10 == 0)
                update_status_now(s);
}

static void start_drain(struct server *s)
{
        if (s->draining)
                return;
        s->draining = true;
        s->drain_deadline_usec = loop_now_usec() + (uint64_t)s->cfg.drain_grace_ms * 1000u;
        log_notice("draining: %u running, %u queued; grace %u ms", s->running, s->queued_total,
                   s->cfg.drain_grace_ms);
        /* The socket stays open while draining: a monitor must be able to
         * tell "stopping" from "dead", so new connections are still
         * accepted and answered Hello, Health ("draining") and Stats; any
         * work gets ERROR_SHUTTING_DOWN (handlers.c). It closes when the
         * loop ends. The stop time-out is extended to the grace period plus
         * the 2 s the replies get plus a margin, so systemd's
         * TimeoutStopSec= never kills a drain the configuration allows. */
        server_update_stats(s);
        notify_stopping_extend("draining",
                               ((uint64_t)s->cfg.drain_grace_ms + DRAIN_EXIT_MS + DRAIN_MARGIN_MS) * 1000u);
        update_status_now(s);
}

/* Past the grace period every job still queued or running is cancelled
 * with ERROR_SHUTTING_DOWN. */
static void drain_cancel_all(struct server *s)
{
        for (struct conn *c = s->conns; c; c = c->next) {
                struct job *j = c->jobs;

                while (j) {
                        struct job *next = j->conn_next;

                        if (j->state != JOB_SENDING)
                                job_cancel(j, BRDFD__V1__ERROR_CODE__ERROR_SHUTTING_DOWN);
                        j = next;
                }
        }
        s->drain_cancelled = true;
}

static bool drain_done(struct server *s)
{
        for (struct conn *c = s->conns; c; c = c->next)
                if (c->jobs || conn_out_pending(c) > 0)
                        return false;
        return s->running == 0;
}


static void on_tick(struct loop *l, void *data)
{
        struct server *s = data;
        uint64_t now = loop_now_usec();

        conns_tick(s);
        update_status(s);
        if (!s->draining)
                return;
        if (!s->drain_cancelled && now >= s->drain_deadline_usec) {
                log_notice("drain grace period over: cancelling %u running, %u queued", s->running,
                           s->queued_total);
                drain_cancel_all(s);
                /* Give the replies a moment to be read, then go. */
                s->exit_deadline_usec = now + DRAIN_EXIT_MS * 1000u;
        }
        if (drain_done(s) || (s->exit_deadline_usec && now >= s->exit_deadline_usec && s->running == 0))
                loop_stop(l);
}

static void on_signal(struct loop *l, int fd, unsigned events, void *data)
{
        struct server *s = data;
        struct signalfd_siginfo si;

        while (read(fd, &si, sizeof(si)) == sizeof(si)) {
                switch (si.ssi_signo) {
                case SIGHUP:
                        reload(s);
                        break;
                case SIGTERM:
                case SIGINT:
                        if (s->draining) {
                                log_notice("second signal: cancelling everything now");
                                s->drain_deadline_usec = 0;
                        }
                        start_drain(s);
                        break;
                }
        }
        if (s->draining)
                on_tick(l, s);
}

static void on_done(struct loop *l, int fd, unsigned events, void *data)
{
        struct server *s = data;

        queue_on_done(s);
        if (s->draining)
                on_tick(l, s);
}

static int before_sleep(struct loop *l, void *data)
{
        struct server *s = data;
        uint64_t now = loop_now_usec();

        /* The loop got here: it is serving. The Modbus thread reads the
         * age of this stamp to see a stalled loop. */
        stats_loop_tick(&s->stats, now);
        notify_watchdog_keepalive(&s->wd, true, now);
        return notify_watchdog_timeout_ms(&s->wd, now);
}

static int setup_signals(void)
{
        sigset_t set;

        sigemptyset(&set);
        sigaddset(&set, SIGTERM);
        sigaddset(&set, SIGINT);
        sigaddset(&set, SIGHUP);
        /* Blocked before any thread exists, so every thread inherits it. */
        if (sigprocmask(SIG_BLOCK, &set, NULL) < 0)
                return -errno;
        signal(SIGPIPE, SIG_IGN);
        return signalfd(-1, &set, SFD_NONBLOCK | SFD_CLOEXEC);
}

/* Modbus TCP status registers (daemon/health), when enabled. If they
 * cannot be served the start fails (docs/operations.md, "Modbus"): the
 * configuration asks for a monitored service, and a service whose
 * building-management link is dark must not report READY=1. */
static int start_modbus(struct server *s)
{
        struct modbus_config mc;
        struct core_error err = { 0 };
        struct modbus_server *m = NULL;

        if (!s->cfg.modbus_enabled)
                return 0;
        config_modbus(&s->cfg, &mc);
        if (modbus_server_start(&mc, &s->stats, &m, &err) < 0) {
                log_err("%s; not starting: modbus_enabled = true and the status registers cannot be served",
                        err.msg);
                return -1;
        }
        s->modbus = m;
        log_info("modbus: serving status registers on %s", s->cfg.modbus_listen);
        return 0;
}

/* Like Modbus: an endpoint the configuration asks for must be served. */
static int start_metrics(struct server *s)
{
        struct core_error err = { 0 };

        if (!s->cfg.metrics_enabled)
                return 0;
        if (apply_metrics(s, &s->cfg, &err) < 0) {
                log_err("%s; not starting: metrics_enabled = true and the endpoint cannot be served",
                        err.msg);
                return -1;
        }
        return 0;
}

static int server_run(struct server *s)
{
        struct core_error err = { 0 };
        int r;

        s->listen_fd = s->sig_fd = -1;
        stats_init(&s->stats);
        s->sig_fd = setup_signals();
        if (s->sig_fd < 0) {
                log_err("signalfd: %s", strerror(-s->sig_fd));
                return 1;
        }
        r = listen_open(s->cfg.socket_path, (mode_t)s->cfg.socket_mode, &s->listen_activated,
                        &s->listen_fd, &err);
        if (r < 0) {
                log_err("%s", err.msg);
                return 1;
        }
        r = render_device_new(s->cfg.embree_config[0] ? s->cfg.embree_config : NULL, &s->dev, &err);
        if (r < 0) {
                log_err("embree: %s", err.msg);
                return 1;
        }
        log_info("%s", render_device_describe(s->dev));
        cache_init(&s->cache, s->cfg.cache_budget_mb << 20);
        r = sched_start(&s->sched, s->cfg.workers, job_run);
        if (r < 0) {
                log_err("workers: %s", strerror(-r));
                return 1;
        }
        notify_watchdog_init(&s->wd);
        if (loop_new(&s->loop) < 0 ||
            loop_add(s->loop, s->listen_fd, LOOP_READ, conn_listen_event, s) < 0 ||
            loop_add(s->loop, s->sig_fd, LOOP_READ, on_signal, s) < 0 ||
            loop_add(s->loop, s->sched.efd, LOOP_READ, on_done, s) < 0) {
                log_err("event loop setup failed");
                return 1;
        }
        loop_set_tick(s->loop, TICK_MS, on_tick, s);
        loop_set_before_sleep(s->loop, before_sleep, s);
        stats_loop_tick(&s->stats, loop_now_usec());
        if (start_modbus(s) < 0 || start_metrics(s) < 0)
                return 1;
        server_update_stats(s);
        ready_with_status(s);
        log_notice("brdfd %s ready: %u workers, cache %llu MiB", BRDFD_VERSION, s->cfg.workers,
                   (unsigned long long)s->cfg.cache_budget_mb);
        r = loop_run(s->loop);
        if (r < 0)
                log_err("event loop: %s", strerror(-r));
        log_notice("shutting down");
        return r < 0 ? 1 : 0;
}

static void server_cleanup(struct server *s)
{
        while (s->conns)
                conn_close(s->conns, "shutdown");
        conns_free_lingering(s);
        /* Orphaned running jobs were cancelled; wait for them and free. */
        while (s->running > 0 && s->sched.threads) {
                queue_on_done(s);
                if (s->running > 0)
                        usleep(10000); /* shutdown only: workers return within a tile */
        }
        sched_stop(&s->sched);
        if (s->modbus)
                modbus_server_stop(s->modbus);
        metrics_server_stop(s->metrics);
        cache_clear(&s->cache);
        listen_close(s->listen_fd, s->cfg.socket_path, s->listen_activated);
        if (s->sig_fd >= 0)
                close(s->sig_fd);
        loop_free(s->loop);
        render_device_free(s->dev);
}

int main(int argc, char **argv)
{
        static const struct option opts[] = {
                { "config", required_argument, NULL, 'c' },
                { "socket", required_argument, NULL, 's' },
                { "log-level", required_argument, NULL, 'l' },
                { "workers", required_argument, NULL, 'w' },
                { "set", required_argument, NULL, 'o' },
                { "print-config", no_argument, NULL, 'P' },
                { "help", no_argument, NULL, 'h' },
                { "version", no_argument, NULL, 'V' },
                { NULL, 0, NULL, 0 },
        };
        static struct server srv;
        struct core_error err = { 0 };
        char *ov[CONFIG_MAX_OVERRIDES];
        char bufs[CONFIG_MAX_OVERRIDES][CONFIG_STR_MAX + 32];
        bool print = false;
        int c, rc;

        log_setup();
        srv.config_path = CONFIG_DEFAULT_PATH;
        while ((c = getopt_long(argc, argv, "c:s:l:w:o:hV", opts, NULL)) != -1) {
                const char *key = NULL;

                switch (c) {
                case 'c':
                        srv.config_path = optarg;
                        srv.config_required = true;
                        continue;
                case 'P':
                        print = true;
                        continue;
                case 'h':
                        usage(stdout);
                        return 0;
                case 'V':
                        printf("brdfd %s (protocol %u)\n", BRDFD_VERSION, BRDFD_PROTOCOL_VERSION);
                        return 0;
                case 's':
                        key = "socket_path";
                        break;
                case 'l':
                        key = "log_level";
                        break;
                case 'w':
                        key = "workers";
                        break;
                case 'o':
                        break;
                default:
                        usage(stderr);
                        return 2;
                }
                if (srv.n_overrides >= CONFIG_MAX_OVERRIDES) {
                        fprintf(stderr, "brdfd: too many overrides (max %d)\n", CONFIG_MAX_OVERRIDES);
                        return 2;
                }
                if (key)
                        snprintf(bufs[srv.n_overrides], sizeof(bufs[0]), "%s=%s", key, optarg);
                else
                        snprintf(bufs[srv.n_overrides], sizeof(bufs[0]), "%s", optarg);
                ov[srv.n_overrides] = bufs[srv.n_overrides];
                srv.n_overrides++;
        }
        if (optind < argc) {
                fprintf(stderr, "brdfd: unexpected argument \"%s\"\n", argv[optind]);
                return 2;
        }
        srv.overrides = ov;
        if (load_config(&srv, &srv.cfg, &err) < 0) {
                fprintf(stderr, "brdfd: configuration: %s\n", err.msg);
                return 2;
        }
        apply_log_level(&srv.cfg);
        if (print) {
                config_print(&srv.cfg, stdout);
                return 0;
        }
        if (check_nofile(&srv.cfg, srv.cfg.workers, &err) < 0) {
                fprintf(stderr, "brdfd: configuration: %s\n", err.msg);
                return 2;
        }
        rc = server_run(&srv);
        notify_stopping("exiting");
        server_cleanup(&srv);
        return rc;
}
