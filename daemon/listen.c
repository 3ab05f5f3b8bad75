#include "listen.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include "log.h"
#include "notify.h"

static int fill_addr(const char *path, struct sockaddr_un *sa, struct core_error *err)
{
        memset(sa, 0, sizeof(*sa));
        sa->sun_family = AF_UNIX;
        if (strlen(path) >= sizeof(sa->sun_path))
                return core_error_set(err, -ENAMETOOLONG, "socket_path: longer than %zu bytes",
                                      sizeof(sa->sun_path) - 1);
        memcpy(sa->sun_path, path, strlen(path) + 1);
        return 0;
}

/* A socket file is stale when it is a socket and connecting to it is
 * refused: nobody is listening. Anything else (a regular file, a live
 * daemon) is left alone and reported. */
static int remove_stale(const char *path, const struct sockaddr_un *sa, struct core_error *err)
{
        struct stat st;
        int fd, r;

        if (lstat(path, &st) < 0)
                return errno == ENOENT ? 0 : core_error_set(err, -errno, "socket_path: %s: %s", path,
                                                            strerror(errno));
        if (!S_ISSOCK(st.st_mode))
                return core_error_set(err, -EEXIST, "socket_path: %s exists and is not a socket", path);
        fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
        if (fd < 0)
                return core_error_set(err, -errno, "socket: %s", strerror(errno));
        r = connect(fd, (const struct sockaddr *)sa, sizeof(*sa));
        close(fd);
        if (r == 0)
                return core_error_set(err, -EADDRINUSE,
                                      "socket_path: %s: another daemon is listening there", path);
        if (errno != ECONNREFUSED)
                return core_error_set(err, -errno, "socket_path: %s: %s", path, strerror(errno));
        log_notice("removing stale socket %s", path);
        if (unlink(path) < 0 && errno != ENOENT)
                return core_error_set(err, -errno, "socket_path: unlink %s: %s", path, strerror(errno));
        return 0;
}

/* Binds and listens at `at`, with at most `mode` from the start (umask):
 * no window where the socket is wider. */
static int bind_listen(int fd, const char *at, mode_t mode)
{
        struct sockaddr_un sa;
        mode_t old;
        int r;

        memset(&sa, 0, sizeof(sa));
        sa.sun_family = AF_UNIX;
        memcpy(sa.sun_path, at, strlen(at) + 1);
        old = umask(~mode & 0777);
        r = bind(fd, (const struct sockaddr *)&sa, sizeof(sa));
        umask(old);
        if (r < 0 || chmod(at, mode) < 0 || listen(fd, 128) < 0)
                return -errno;
        return 0;
}

/* The socket is bound and listening under a temporary name first, then
 * linked to path: a client never finds the file before it accepts
 * connections (between bind and listen a connect gets ECONNREFUSED, so a
 * script waiting for the file would race), and link() fails rather than
 * replaces when another daemon got there first. A path too long for the
 * temporary name is bound directly. */
static int bind_path(const char *path, mode_t mode, int *ret_fd, struct core_error *err)
{
        struct sockaddr_un sa;
        char tmp[sizeof(sa.sun_path)];
        int fd, r;

        r = fill_addr(path, &sa, err);
        if (r < 0)
                return r;
        r = remove_stale(path, &sa, err);
        if (r < 0)
                return r;
        fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
        if (fd < 0)
                return core_error_set(err, -errno, "socket: %s", strerror(errno));
        r = snprintf(tmp, sizeof(tmp), "%s.%d", path, (int)getpid());
        if (r > 0 && (size_t)r < sizeof(tmp)) {
                unlink(tmp); /* a leftover of a crashed daemon with our pid */
                r = bind_listen(fd, tmp, mode);
                if (r == 0 && link(tmp, path) < 0)
                        r = -errno;
                unlink(tmp);
        } else {
                r = bind_listen(fd, path, mode);
        }
        if (r < 0) {
                r = core_error_set(err, r, "socket_path: %s: %s", path, strerror(-r));
                close(fd);
                return r;
        }
        *ret_fd = fd;
        return 0;
}

int listen_open(const char *path, mode_t mode, bool *ret_activated, int *ret_fd,
                struct core_error *err)
{
        int fd, r;

        r = notify_listen_fd(&fd, err);
        if (r == 0) {
                int fl = fcntl(fd, F_GETFL);

                if (fl < 0 || fcntl(fd, F_SETFL, fl | O_NONBLOCK) < 0 ||
                    fcntl(fd, F_SETFD, FD_CLOEXEC) < 0)
                        return core_error_set(err, -errno, "listen fd: %s", strerror(errno));
                log_info("using the socket passed by systemd (fd %d)", fd);
                *ret_activated = true;
                *ret_fd = fd;
                return 0;
        }
        if (r != -ENOENT)
                return r;
        core_error_clear(err);
        r = bind_path(path, mode, &fd, err);
        if (r < 0)
                return r;
        log_info("listening on %s (mode %04o)", path, (unsigned)mode);
        *ret_activated = false;
        *ret_fd = fd;
        return 0;
}

void listen_close(int fd, const char *path, bool activated)
{
        struct stat st;

        if (fd < 0)
                return;
        /* systemd owns an activated socket's file; ours goes, if it is
         * still a socket. */
        if (!activated && lstat(path, &st) == 0 && S_ISSOCK(st.st_mode))
                unlink(path);
        close(fd);
}
