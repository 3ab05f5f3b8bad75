#include "hugebuf.h"

#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <sys/mman.h>

static struct {
        pthread_mutex_t lock;
        void *buf[HUGEBUF_SLOTS];
        size_t size[HUGEBUF_SLOTS];
        uint64_t stamp[HUGEBUF_SLOTS]; /* when freed: the oldest is dropped first */
        uint64_t clock;
        size_t bytes;
} kept = { .lock = PTHREAD_MUTEX_INITIALIZER };

size_t hugebuf_rounded(size_t bytes)
{
        if (bytes > SIZE_MAX - HUGEBUF_MIN)
                return 0;
        return (bytes + HUGEBUF_MIN - 1) / HUGEBUF_MIN * HUGEBUF_MIN;
}

void *hugebuf_alloc(size_t bytes, size_t *ret_cap)
{
        size_t rounded = hugebuf_rounded(bytes < HUGEBUF_MIN ? HUGEBUF_MIN : bytes);
        void *p = NULL;
        int best = -1;

        if (rounded == 0)
                return NULL;
        pthread_mutex_lock(&kept.lock);
        for (int i = 0; i < HUGEBUF_SLOTS; i++)
                if (kept.buf[i] && kept.size[i] == rounded && (best < 0 || kept.stamp[i] > kept.stamp[best]))
                        best = i;
        if (best >= 0) {
                p = kept.buf[best];
                kept.buf[best] = NULL;
                kept.bytes -= rounded;
        }
        pthread_mutex_unlock(&kept.lock);
        if (!p) {
                if (posix_memalign(&p, HUGEBUF_MIN, rounded) != 0)
                        return NULL;
                madvise(p, rounded, MADV_HUGEPAGE); /* a hint: failure is harmless */
        }
        *ret_cap = rounded;
        return p;
}

void hugebuf_free(void *p, size_t cap)
{
        void *drop[HUGEBUF_SLOTS];
        int ndrop = 0;

        if (!p)
                return;
        pthread_mutex_lock(&kept.lock);
        if (cap >= HUGEBUF_MIN && cap <= HUGEBUF_CACHE_BYTES) {
                int slot = -1;

                /* Room: the least recently freed buffers go first. */
                for (;;) {
                        int oldest = -1;

                        slot = -1;
                        for (int i = 0; i < HUGEBUF_SLOTS && slot < 0; i++)
                                if (!kept.buf[i])
                                        slot = i;
                        if (slot >= 0 && kept.bytes + cap <= HUGEBUF_CACHE_BYTES)
                                break;
                        for (int i = 0; i < HUGEBUF_SLOTS; i++)
                                if (kept.buf[i] && (oldest < 0 || kept.stamp[i] < kept.stamp[oldest]))
                                        oldest = i;
                        if (oldest < 0)
                                break; /* unreachable: cap <= the bound */
                        drop[ndrop++] = kept.buf[oldest];
                        kept.bytes -= kept.size[oldest];
                        kept.buf[oldest] = NULL;
                }
                if (slot >= 0 && kept.bytes + cap <= HUGEBUF_CACHE_BYTES) {
                        kept.buf[slot] = p;
                        kept.size[slot] = cap;
                        kept.stamp[slot] = ++kept.clock;
                        kept.bytes += cap;
                        p = NULL;
                }
        }
        pthread_mutex_unlock(&kept.lock);
        for (int i = 0; i < ndrop; i++)
                free(drop[i]);
        free(p);
}

size_t hugebuf_kept_bytes(void)
{
        size_t b;

        pthread_mutex_lock(&kept.lock);
        b = kept.bytes;
        pthread_mutex_unlock(&kept.lock);
        return b;
}

void hugebuf_drop_all(void)
{
        void *drop[HUGEBUF_SLOTS];
        int n = 0;

        pthread_mutex_lock(&kept.lock);
        for (int i = 0; i < HUGEBUF_SLOTS; i++) {
                if (kept.buf[i])
                        drop[n++] = kept.buf[i];
                kept.buf[i] = NULL;
        }
        kept.bytes = 0;
        pthread_mutex_unlock(&kept.lock);
        for (int i = 0; i < n; i++)
                free(drop[i]);
}

/* At exit: leak checkers see no reachable blocks. */
__attribute__((destructor)) static void hugebuf_release_at_exit(void)
{
        hugebuf_drop_all();
}
