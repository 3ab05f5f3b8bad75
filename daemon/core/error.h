/* Error reporting for the render core.
 *
 * Convention (systemd style): functions return 0 or a negative errno; on
 * failure they fill *err (when not NULL) with a message that names what is
 * wrong, e.g. "materials[2].n: must be > 0, got -1". Output parameters
 * (ret_*) are left untouched on failure. */
#ifndef BRDFD_CORE_ERROR_H
#define BRDFD_CORE_ERROR_H

#include <stddef.h>

/* Room for a message naming a long path (PATH_MAX is 4096, but paths
 * people type fit); one that does not fit loses its middle, never its end
 * (the reason). */
#define CORE_ERROR_MSG_MAX 1024

struct core_error {
        int code; /* negative errno, 0 when no error was recorded */
        char msg[CORE_ERROR_MSG_MAX];
};

/* Records code and a printf-style message in err (if not NULL) and returns
 * code, so callers can write `return core_error_set(err, -EINVAL, ...)`.
 * A message longer than the buffer keeps its beginning and its end with
 * "..." between: the reason at the end is never cut off. */
int core_error_set(struct core_error *err, int code, const char *fmt, ...)
        __attribute__((format(printf, 3, 4)));

/* Prefixes the message already in err with "prefix: " (for nesting context
 * such as "meshes[3]"), returns err->code. */
int core_error_prefix(struct core_error *err, const char *fmt, ...)
        __attribute__((format(printf, 2, 3)));

void core_error_clear(struct core_error *err);

#endif
