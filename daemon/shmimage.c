/* Shared image buffers (v1.4, PROTOCOL.md "Shared images"): one memfd per
 * connection that asked for shared images, created on the first image
 * that needs it (or a larger one), kept mapped and reused. Sealed against
 * shrinking and growing before the client gets it, so the client, which
 * receives a read-write descriptor, can neither truncate it under the
 * daemon's writes (SIGBUS) nor change its size; F_SEAL_SEAL, so it cannot
 * add seals either. */
#include <errno.h>
#include <fcntl.h>
#include <linux/falloc.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <unistd.h>

#include "server.h"

int shm_image_new(struct server *s, size_t size, struct shm_image **ret)
{
        uint64_t budget = s->cfg.shared_image_budget_mb << 20;
        uint64_t had = atomic_fetch_add(&s->shm_bytes, size);
        struct shm_image *b = NULL;
        int r;

        if (had + size > budget) {
                r = -ENOSPC;
                goto fail;
        }
        b = calloc(1, sizeof(*b));
        if (!b) {
                r = -ENOMEM;
                goto fail;
        }
        b->pass_fd = -1;
        b->fd = memfd_create("brdfd-image", MFD_CLOEXEC | MFD_ALLOW_SEALING);
        if (b->fd < 0) {
                r = -errno;
                goto fail;
        }
        /* the client's copy now, while a failure can still mean chunks */
        b->pass_fd = fcntl(b->fd, F_DUPFD_CLOEXEC, 0);
        if (b->pass_fd < 0 || ftruncate(b->fd, (off_t)size) < 0 ||
            fcntl(b->fd, F_ADD_SEALS, F_SEAL_SHRINK | F_SEAL_GROW | F_SEAL_SEAL) < 0) {
                r = -errno;
                goto fail;
        }
        /* populated now: the pages are the encoder's to write, once */
        b->map = mmap(NULL, size, PROT_READ | PROT_WRITE, MAP_SHARED | MAP_POPULATE, b->fd, 0);
        if (b->map == MAP_FAILED) {
                b->map = NULL;
                r = -errno;
                goto fail;
        }
        b->size = size;
        *ret = b;
        return 0;
fail:
        if (b && b->pass_fd >= 0)
                close(b->pass_fd);
        if (b && b->fd >= 0)
                close(b->fd);
        free(b);
        atomic_fetch_sub(&s->shm_bytes, size);
        return r;
}

void shm_image_free(struct server *s, struct shm_image *b)
{
        if (!b)
                return;
        /* The client may keep its descriptor or mapping after the
         * connection is gone: the pages go now (the seals allow a hole, not
         * a smaller size), so what a client keeps costs the daemon nothing
         * and reconnecting cannot pile buffers up. */
        if (b->sent)
                fallocate(b->fd, FALLOC_FL_PUNCH_HOLE | FALLOC_FL_KEEP_SIZE, 0, (off_t)b->size);
        munmap(b->map, b->size);
        if (b->pass_fd >= 0)
                close(b->pass_fd);
        close(b->fd);
        atomic_fetch_sub(&s->shm_bytes, b->size);
        free(b);
}
