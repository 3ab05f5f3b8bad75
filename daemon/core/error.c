#include "error.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Copies s into dst (CORE_ERROR_MSG_MAX bytes). A message that does not
 * fit loses the middle, marked "...": its head says what failed and its
 * tail why ("/very/long/...name.exr: cannot create: Permission denied"),
 * so the reason is never what is cut. */
static void store(char dst[CORE_ERROR_MSG_MAX], const char *s, size_t len)
{
        static const char dots[] = "...";
        const size_t max = CORE_ERROR_MSG_MAX - 1, head = max / 4, tail = max - head - (sizeof(dots) - 1);

        if (len <= max) {
                memmove(dst, s, len);
                dst[len] = '\0';
                return;
        }
        memmove(dst, s, head);
        memcpy(dst + head, dots, sizeof(dots) - 1);
        memmove(dst + head + sizeof(dots) - 1, s + len - tail, tail);
        dst[max] = '\0';
}

__attribute__((format(printf, 2, 0), nonnull(1, 2))) static void vstore(char dst[CORE_ERROR_MSG_MAX], const char *fmt,
                                                             va_list ap)
{
        char buf[CORE_ERROR_MSG_MAX], *big;
        va_list aq;
        int n;

        va_copy(aq, ap);
        n = vsnprintf(buf, sizeof(buf), fmt, aq);
        va_end(aq);
        if (n < 0)
                n = 0;
        if ((size_t)n < sizeof(buf)) {
                memcpy(dst, buf, (size_t)n + 1);
                return;
        }
        /* Too long: format it whole on the heap, then cut the middle. */
        big = malloc((size_t)n + 1);
        if (!big) {
                store(dst, buf, strlen(buf));
                return;
        }
        vsnprintf(big, (size_t)n + 1, fmt, ap);
        store(dst, big, (size_t)n);
        free(big);
}

int core_error_set(struct core_error *err, int code, const char *fmt, ...)
{
        va_list ap;

        if (!err)
                return code;
        err->code = code;
        va_start(ap, fmt);
        vstore(err->msg, fmt, ap);
        va_end(ap);
        return code;
}

int core_error_prefix(struct core_error *err, const char *fmt, ...)
{
        char old[CORE_ERROR_MSG_MAX], pre[CORE_ERROR_MSG_MAX + 2];
        size_t len;
        va_list ap;

        if (!err)
                return 0;
        memcpy(old, err->msg, sizeof(old));
        old[sizeof(old) - 1] = '\0';
        va_start(ap, fmt);
        vstore(pre, fmt, ap);
        va_end(ap);
        len = strlen(pre);
        memcpy(pre + len, ": ", 3);
        /* "prefix: old message", the middle cut if it is too long. */
        core_error_set(err, err->code, "%s%s", pre, old);
        return err->code;
}

void core_error_clear(struct core_error *err)
{
        if (!err)
                return;
        err->code = 0;
        err->msg[0] = '\0';
}
