/* sd_notify helpers: the datagrams they send are read from a NOTIFY_SOCKET
 * this test owns, and compared with the sd_notify(3) protocol text
 * ("READY=1", "STATUS=...", "WATCHDOG=1", newline-separated). The watchdog
 * rate limit is driven with explicit timestamps; socket activation with
 * a listening socket placed at fd 3 as systemd does (sd_listen_fds(3)). */
#include "notify.h"

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include "check.h"

static int notify_fd = -1;

static void notify_socket_open(char *dir)
{
        struct sockaddr_un a = { .sun_family = AF_UNIX };

        if (!mkdtemp(dir)) {
                perror("mkdtemp");
                exit(2);
        }
        snprintf(a.sun_path, sizeof(a.sun_path), "%s/notify", dir);
        notify_fd = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
        if (notify_fd < 0 || bind(notify_fd, (struct sockaddr *)&a, sizeof(a)) < 0) {
                perror("notify socket");
                exit(2);
        }
        setenv("NOTIFY_SOCKET", a.sun_path, 1);
}

/* The next datagram, or "" when none arrives within 2 s. */
static const char *next_message(void)
{
        static char buf[4096];
        struct pollfd p = { .fd = notify_fd, .events = POLLIN };
        ssize_t n;

        buf[0] = '\0';
        if (poll(&p, 1, 2000) != 1)
                return buf;
        n = recv(notify_fd, buf, sizeof(buf) - 1, 0);
        buf[n > 0 ? n : 0] = '\0';
        return buf;
}

static bool no_message(void)
{
        struct pollfd p = { .fd = notify_fd, .events = POLLIN };

        return poll(&p, 1, 0) == 0;
}

#define CHECK_MSG(expect)                                                           \
        do {                                                                        \
                const char *m_ = next_message();                                    \
                if (strcmp(m_, expect) != 0) {                                      \
                        fprintf(stderr, "%s:%d: expected \"%s\", got \"%s\"\n",     \
                                __FILE__, __LINE__, expect, m_);                    \
                        failures++;                                                 \
                }                                                                   \
        } while (0)

static void test_messages(void)
{
        CHECK_EQ(notify_ready("serving on /run/brdfd/brdfd.sock"), 0);
        CHECK_MSG("READY=1\nSTATUS=serving on /run/brdfd/brdfd.sock");
        CHECK_EQ(notify_ready(NULL), 0);
        CHECK_MSG("READY=1");
        CHECK_EQ(notify_status("queue %d/%d", 3, 64), 0);
        CHECK_MSG("STATUS=queue 3/64");
        CHECK_EQ(notify_reloading("reloading config"), 0);
        CHECK_MSG("RELOADING=1\nSTATUS=reloading config");
        CHECK_EQ(notify_stopping("draining 2 renders"), 0);
        CHECK_MSG("STOPPING=1\nSTATUS=draining 2 renders");
        CHECK_EQ(notify_stopping(NULL), 0);
        CHECK_MSG("STOPPING=1");
}

static void test_watchdog(void)
{
        struct notify_watchdog wd;
        char pid[32];
        const uint64_t t = 1000000000; /* any CLOCK_MONOTONIC-like origin */

        snprintf(pid, sizeof(pid), "%d", (int)getpid());
        setenv("WATCHDOG_PID", pid, 1);
        setenv("WATCHDOG_USEC", "400000", 1);
        CHECK_EQ(notify_watchdog_init(&wd), 0);
        CHECK(notify_watchdog_enabled(&wd));
        CHECK_EQ(wd.interval_usec, 400000);
        CHECK_EQ(notify_watchdog_timeout_ms(&wd, t), 0); /* first one due now */

        /* Not healthy: nothing is sent, however late. */
        CHECK_EQ(notify_watchdog_keepalive(&wd, false, t), 0);
        CHECK(no_message());
        CHECK_EQ(notify_watchdog_keepalive(&wd, true, t), 1);
        CHECK_MSG("WATCHDOG=1");
        /* At most every interval/2 = 200 ms. */
        CHECK_EQ(notify_watchdog_timeout_ms(&wd, t), 200);
        CHECK_EQ(notify_watchdog_timeout_ms(&wd, t + 150500), 50); /* 49.5 ms, rounded up */
        CHECK_EQ(notify_watchdog_keepalive(&wd, true, t + 199999), 0);
        CHECK(no_message());
        CHECK_EQ(notify_watchdog_keepalive(&wd, false, t + 300000), 0);
        CHECK(no_message());
        CHECK_EQ(notify_watchdog_timeout_ms(&wd, t + 300000), 0);
        CHECK_EQ(notify_watchdog_keepalive(&wd, true, t + 300000), 1);
        CHECK_MSG("WATCHDOG=1");
        CHECK_EQ(notify_watchdog_keepalive(&wd, true, t + 400000), 0);
        CHECK(no_message());

        /* WATCHDOG_PID names another process: not ours, disabled. */
        setenv("WATCHDOG_PID", "1", 1);
        CHECK_EQ(notify_watchdog_init(&wd), 0);
        CHECK(!notify_watchdog_enabled(&wd));
        CHECK_EQ(notify_watchdog_timeout_ms(&wd, t), -1);
        CHECK_EQ(notify_watchdog_keepalive(&wd, true, t), 0);
        CHECK(no_message());

        /* Garbage interval: an error, and the watchdog stays off. */
        setenv("WATCHDOG_PID", pid, 1);
        setenv("WATCHDOG_USEC", "soon", 1);
        CHECK(notify_watchdog_init(&wd) < 0);
        CHECK(!notify_watchdog_enabled(&wd));
        unsetenv("WATCHDOG_USEC");
        unsetenv("WATCHDOG_PID");
        CHECK_EQ(notify_watchdog_init(&wd), 0);
        CHECK(!notify_watchdog_enabled(&wd));
}

/* Not under systemd: every helper is a successful no-op. */
static void test_without_systemd(void)
{
        struct notify_watchdog wd;

        unsetenv("NOTIFY_SOCKET");
        CHECK_EQ(notify_ready("x"), 0);
        CHECK_EQ(notify_status("y"), 0);
        CHECK_EQ(notify_stopping("z"), 0);
        CHECK_EQ(notify_watchdog_init(&wd), 0);
        CHECK_EQ(notify_watchdog_keepalive(&wd, true, 1), 0);
        CHECK(no_message());
}

static void set_listen_env(const char *n)
{
        char pid[32];

        snprintf(pid, sizeof(pid), "%d", (int)getpid());
        setenv("LISTEN_PID", pid, 1);
        setenv("LISTEN_FDS", n, 1);
}

/* Puts a unix stream socket at fd 3 (listening or not). */
static void socket_at_3(const char *dir, bool listening)
{
        struct sockaddr_un a = { .sun_family = AF_UNIX };
        int s = socket(AF_UNIX, SOCK_STREAM, 0);

        snprintf(a.sun_path, sizeof(a.sun_path), "%s/listen%d", dir, listening);
        CHECK(s >= 0);
        if (listening)
                CHECK(bind(s, (struct sockaddr *)&a, sizeof(a)) == 0 && listen(s, 4) == 0);
        CHECK(dup2(s, 3) == 3);
        close(s);
}

static void test_listen_fd(const char *dir)
{
        struct core_error err = { 0 };
        /* Keep whatever fds 3 and 4 were (a test runner's, perhaps). */
        int saved = fcntl(3, F_DUPFD_CLOEXEC, 10), saved4 = fcntl(4, F_DUPFD_CLOEXEC, 10);
        int fd = -7;

        unsetenv("LISTEN_FDS");
        unsetenv("LISTEN_PID");
        CHECK_EQ(notify_listen_fd(&fd, &err), -ENOENT);
        CHECK_EQ(fd, -7);

        socket_at_3(dir, true);
        set_listen_env("1");
        CHECK_EQ(notify_listen_fd(&fd, &err), 0);
        CHECK_EQ(fd, 3);
        CHECK(getenv("LISTEN_FDS") == NULL); /* not passed on */
        CHECK(fcntl(3, F_GETFD) & FD_CLOEXEC);

        fd = -7;
        socket_at_3(dir, false);
        set_listen_env("1");
        CHECK_EQ(notify_listen_fd(&fd, &err), -EINVAL);
        CHECK(strstr(err.msg, "LISTEN_FDS") && strstr(err.msg, "listening"));
        CHECK_EQ(fd, -7);

        /* Two sockets (fds 3 and 4): one is expected. */
        CHECK(dup2(3, 4) == 4);
        set_listen_env("2");
        CHECK_EQ(notify_listen_fd(&fd, &err), -EINVAL);
        CHECK(strstr(err.msg, "exactly 1"));
        close(4);

        /* LISTEN_PID of another process: not for us. */
        setenv("LISTEN_PID", "1", 1);
        setenv("LISTEN_FDS", "1", 1);
        CHECK_EQ(notify_listen_fd(&fd, &err), -ENOENT);

        close(3);
        if (saved >= 0) {
                dup2(saved, 3);
                close(saved);
        }
        if (saved4 >= 0) {
                dup2(saved4, 4);
                close(saved4);
        }
}

int main(void)
{
        char dir[] = "/tmp/brdfd-notify-XXXXXX";
        char path[sizeof(dir) + 32];

        notify_socket_open(dir);
        test_messages();
        test_watchdog();
        test_without_systemd();
        test_listen_fd(dir);

        close(notify_fd);
        snprintf(path, sizeof(path), "%s/notify", dir);
        unlink(path);
        snprintf(path, sizeof(path), "%s/listen1", dir);
        unlink(path);
        rmdir(dir);
        return check_report();
}
