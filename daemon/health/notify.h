/* systemd service notification (sd_notify) and watchdog helpers.
 *
 * All of them are no-ops returning 0 when the daemon does not run under
 * systemd (NOTIFY_SOCKET unset), so the main loop calls them
 * unconditionally.
 *
 * Watchdog contract (brdfd.service has WatchdogSec=): the main loop calls
 * notify_watchdog_keepalive() once per loop iteration, passing healthy =
 * true only when that iteration really served (the loop woke, handled its
 * events and its worker pool/queue is making progress). The helper sends
 * WATCHDOG=1 at most once per interval/2. It must never be called from a
 * separate timer thread: a keepalive that keeps coming while the loop is
 * stuck defeats the watchdog. notify_watchdog_timeout_ms() tells the loop
 * the longest it may sleep in poll()/epoll_wait() before the next
 * keepalive is due. */
#ifndef BRDFD_HEALTH_NOTIFY_H
#define BRDFD_HEALTH_NOTIFY_H

#include <stdbool.h>
#include <stdint.h>

#include "error.h"

struct notify_watchdog {
        uint64_t interval_usec; /* WATCHDOG_USEC, 0 when the watchdog is off */
        uint64_t last_usec;     /* CLOCK_MONOTONIC of the last WATCHDOG=1 */
};

/* Reads the watchdog interval (sd_watchdog_enabled(), which also checks
 * WATCHDOG_PID). Disabled watchdog -> interval_usec = 0, returns 0.
 * Invalid WATCHDOG_USEC -> negative errno, wd set to disabled. */
int notify_watchdog_init(struct notify_watchdog *wd);

static inline bool notify_watchdog_enabled(const struct notify_watchdog *wd)
{
        return wd->interval_usec != 0;
}

/* Sends WATCHDOG=1 when healthy and at least interval/2 has passed since
 * the last one (now_usec: CLOCK_MONOTONIC, e.g. stats_now_usec()).
 * Returns 1 when sent, 0 when not due, not healthy or disabled, negative
 * errno from sd_notify on failure. */
int notify_watchdog_keepalive(struct notify_watchdog *wd, bool healthy, uint64_t now_usec);

/* Milliseconds until the next keepalive is due (>= 0, rounded up), or -1
 * when the watchdog is disabled: a poll() timeout to combine with the
 * loop's own. */
int notify_watchdog_timeout_ms(const struct notify_watchdog *wd, uint64_t now_usec);

/* READY=1 with STATUS=status (status may be NULL). */
int notify_ready(const char *status);

/* STATUS=... (printf style). */
int notify_status(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* RELOADING=1 with STATUS; follow with notify_ready() when the reload is done. */
int notify_reloading(const char *status);

/* STOPPING=1 with STATUS (status may be NULL). */
int notify_stopping(const char *status);

/* STOPPING=1 with EXTEND_TIMEOUT_USEC=extend_usec and STATUS: systemd
 * (>= 236) waits at least extend_usec from now before its stop time-out
 * (TimeoutStopSec=) kills the service, so a long drain is not cut short. */
int notify_stopping_extend(const char *status, uint64_t extend_usec);

/* Socket activation: when systemd (or systemd-socket-activate) passed
 * exactly one listening AF_UNIX stream socket, stores it in *ret_fd and
 * returns 0. -ENOENT when no socket was passed (not activated: the caller
 * binds its own), -EINVAL when more than one or not a listening AF_UNIX
 * stream socket (err says which). Unsets LISTEN_FDS/LISTEN_PID so children
 * never inherit them. */
int notify_listen_fd(int *ret_fd, struct core_error *err);

#endif
