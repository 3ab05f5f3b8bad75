#include "atomicfile.h"

#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

int write_all_fd(int fd, const void *buf, size_t len, struct core_error *err)
{
        const char *p = buf;

        while (len > 0) {
                ssize_t n = write(fd, p, len);

                if (n < 0) {
                        if (errno == EINTR)
                                continue;
                        return core_error_set(err, -errno, "write: %s", strerror(errno));
                }
                p += n;
                len -= (size_t)n;
        }
        return 0;
}

/* fsync of the directory makes the rename itself durable. */
static int fsync_dir_of(const char *path, struct core_error *err)
{
        char *copy = strdup(path);
        int fd, r = 0;

        if (!copy)
                return core_error_set(err, -ENOMEM, "out of memory");
        fd = open(dirname(copy), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
        if (fd < 0 || fsync(fd) < 0)
                r = core_error_set(err, -errno, "%s: fsync of directory: %s", path, strerror(errno));
        if (fd >= 0)
                close(fd);
        free(copy);
        return r;
}

int write_file_atomic(const char *path, const void *buf, size_t len, struct core_error *err)
{
        char tmp[4096];
        int fd, r;

        if (!path || !*path)
                return core_error_set(err, -EINVAL, "path: empty");
        if ((size_t)snprintf(tmp, sizeof(tmp), "%s.tmpXXXXXX", path) >= sizeof(tmp))
                return core_error_set(err, -ENAMETOOLONG, "path: too long");
        fd = mkostemp(tmp, O_CLOEXEC);
        if (fd < 0)
                return core_error_set(err, -errno, "%s: cannot create temporary file: %s",
                                      path, strerror(errno));
        r = write_all_fd(fd, buf, len, err);
        if (r == 0 && fchmod(fd, 0644) < 0)
                r = core_error_set(err, -errno, "%s: fchmod: %s", tmp, strerror(errno));
        if (r == 0 && fsync(fd) < 0)
                r = core_error_set(err, -errno, "%s: fsync: %s", tmp, strerror(errno));
        if (close(fd) < 0 && r == 0)
                r = core_error_set(err, -errno, "%s: close: %s", tmp, strerror(errno));
        if (r == 0 && rename(tmp, path) < 0)
                r = core_error_set(err, -errno, "%s: rename: %s", path, strerror(errno));
        if (r < 0) {
                unlink(tmp);
                return r;
        }
        return fsync_dir_of(path, err);
}
