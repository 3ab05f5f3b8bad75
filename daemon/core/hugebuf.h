/* Large buffers on transparent huge pages, and the freed ones kept for
 * the next buffer of the same size (process-wide, bounded).
 *
 * Why keep them: on this project's VM a page the process frees goes back
 * to the kernel, which reports free memory to the host (free page
 * reporting, blocks of 8 MiB); the host drops it, and the next first
 * touch of that memory is refaulted by the host, seen in the guest as
 * CPU time: a fresh 18 MiB buffer took 0.6-1.3 ms to fill when its pages
 * had just been freed, 12-34 ms when they had been free for a second or
 * more (docs/render.md "Kept buffers"). A kept buffer stays mapped and
 * backed. */
#ifndef BRDFD_CORE_HUGEBUF_H
#define BRDFD_CORE_HUGEBUF_H

#include <stdbool.h>
#include <stddef.h>

/* Buffers of at least this many bytes go on huge pages and are kept. */
#define HUGEBUF_MIN ((size_t)2 << 20)
/* At most this many bytes in at most HUGEBUF_SLOTS buffers are kept
 * (freed ones beyond are given back to the system; when a freed buffer
 * does not fit, the least recently freed ones are dropped first). */
#define HUGEBUF_CACHE_BYTES ((size_t)128 << 20)
#define HUGEBUF_SLOTS 8

/* bytes rounded up to whole huge pages. */
size_t hugebuf_rounded(size_t bytes);
/* A buffer of at least bytes (>= HUGEBUF_MIN): a kept one of the same
 * rounded size, else a fresh one, 2 MiB aligned, MADV_HUGEPAGE. Its
 * capacity, hugebuf_rounded(bytes), goes to *ret_cap. Contents undefined.
 * NULL when out of memory. */
void *hugebuf_alloc(size_t bytes, size_t *ret_cap);
/* Gives back a buffer of hugebuf_alloc (cap as returned): kept for the
 * next buffer of that size, or freed. NULL is ignored. */
void hugebuf_free(void *p, size_t cap);
/* Bytes kept now (for tests and reports). */
size_t hugebuf_kept_bytes(void);
/* Frees every kept buffer (tests; a caller under memory pressure). */
void hugebuf_drop_all(void);

#endif
