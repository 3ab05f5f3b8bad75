/* Fills a struct core_error (daemon/core/error.h) without linking the
 * render core: health is linked alone by its tests and the fuzz harness,
 * and must not drag Embree and OpenEXR in for one printf. Same semantics
 * as core_error_set(): returns code, NULL err is allowed, the message is
 * truncated to fit. */
#ifndef BRDFD_HEALTH_ERROR_SET_H
#define BRDFD_HEALTH_ERROR_SET_H

#include <stdarg.h>
#include <stdio.h>

#include "error.h"

static inline int health_error_set(struct core_error *err, int code, const char *fmt, ...)
        __attribute__((format(printf, 3, 4)));

static inline int health_error_set(struct core_error *err, int code, const char *fmt, ...)
{
        va_list ap;

        if (!err)
                return code;
        err->code = code;
        va_start(ap, fmt);
        vsnprintf(err->msg, sizeof(err->msg), fmt, ap);
        va_end(ap);
        return code;
}

#endif
