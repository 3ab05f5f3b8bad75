/* sd_notify wrappers and the watchdog keepalive; see notify.h for the
 * contract the main loop follows. */
#include "notify.h"
#include "error_set.h"

#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <systemd/sd-daemon.h>

int notify_watchdog_init(struct notify_watchdog *wd)
{
        uint64_t usec = 0;
        int r;

        wd->interval_usec = 0;
        wd->last_usec = 0;
        /* unset_environment = 0: the daemon forks no children, and keeping
         * the variables lets a re-exec read them again. */
        r = sd_watchdog_enabled(0, &usec);
        if (r < 0)
                return r;
        if (r > 0)
                wd->interval_usec = usec;
        return 0;
}

int notify_watchdog_keepalive(struct notify_watchdog *wd, bool healthy, uint64_t now_usec)
{
        int r;

        if (!wd->interval_usec || !healthy)
                return 0;
        /* The first keepalive goes out at once (last_usec == 0); after
         * that at most every interval/2, which leaves the other half of
         * the interval as slack for a loaded machine. */
        if (wd->last_usec && now_usec - wd->last_usec < wd->interval_usec / 2)
                return 0;
        r = sd_notify(0, "WATCHDOG=1");
        if (r < 0)
                return r;
        wd->last_usec = now_usec;
        return 1;
}

int notify_watchdog_timeout_ms(const struct notify_watchdog *wd, uint64_t now_usec)
{
        uint64_t due, left;

        if (!wd->interval_usec)
                return -1;
        if (!wd->last_usec)
                return 0;
        due = wd->last_usec + wd->interval_usec / 2;
        if (now_usec >= due)
                return 0;
        left = (due - now_usec + 999) / 1000;
        return left > INT32_MAX ? INT32_MAX : (int)left;
}

/* sd_notify() returns > 0 when sent, 0 when NOTIFY_SOCKET is unset. */
static int send_state(const char *state, const char *status)
{
        int r;

        if (status)
                r = sd_notifyf(0, "%s\nSTATUS=%s", state, status);
        else
                r = sd_notify(0, state);
        return r < 0 ? r : 0;
}

int notify_ready(const char *status)
{
        return send_state("READY=1", status);
}

int notify_status(const char *fmt, ...)
{
        char buf[512];
        va_list ap;
        int r;

        va_start(ap, fmt);
        vsnprintf(buf, sizeof(buf), fmt, ap);
        va_end(ap);
        r = sd_notifyf(0, "STATUS=%s", buf);
        return r < 0 ? r : 0;
}

int notify_reloading(const char *status)
{
        return send_state("RELOADING=1", status);
}

int notify_stopping(const char *status)
{
        return send_state("STOPPING=1", status);
}

int notify_stopping_extend(const char *status, uint64_t extend_usec)
{
        int r = sd_notifyf(0, "STOPPING=1\nEXTEND_TIMEOUT_USEC=%llu\nSTATUS=%s",
                           (unsigned long long)extend_usec, status);

        return r < 0 ? r : 0;
}

int notify_listen_fd(int *ret_fd, struct core_error *err)
{
        int n, fd = SD_LISTEN_FDS_START, r;

        n = sd_listen_fds(1);
        if (n < 0)
                return health_error_set(err, n, "LISTEN_FDS: invalid (%d)", n);
        if (n == 0)
                return -ENOENT;
        if (n > 1)
                return health_error_set(err, -EINVAL,
                                      "LISTEN_FDS: expected exactly 1 socket, got %d", n);
        r = sd_is_socket_unix(fd, SOCK_STREAM, 1, NULL, 0);
        if (r < 0)
                return health_error_set(err, r, "LISTEN_FDS: fd %d: cannot inspect", fd);
        if (r == 0)
                return health_error_set(err, -EINVAL,
                                      "LISTEN_FDS: fd %d is not a listening AF_UNIX stream socket",
                                      fd);
        *ret_fd = fd;
        return 0;
}
