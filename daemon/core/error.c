#include "error.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

int core_error_set(struct core_error *err, int code, const char *fmt, ...)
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

int core_error_prefix(struct core_error *err, const char *fmt, ...)
{
        char buf[CORE_ERROR_MSG_MAX];
        size_t len, rest;
        va_list ap;

        if (!err)
                return 0;
        va_start(ap, fmt);
        vsnprintf(buf, sizeof(buf), fmt, ap);
        va_end(ap);
        /* buf = prefix ": " old message, truncated to the buffer. */
        len = strlen(buf);
        if (len + 2 < sizeof(buf)) {
                memcpy(buf + len, ": ", 2);
                len += 2;
                rest = strnlen(err->msg, sizeof(err->msg));
                if (rest > sizeof(buf) - 1 - len)
                        rest = sizeof(buf) - 1 - len;
                memcpy(buf + len, err->msg, rest);
                len += rest;
        }
        buf[len] = '\0';
        memcpy(err->msg, buf, len + 1);
        return err->code;
}

void core_error_clear(struct core_error *err)
{
        if (!err)
                return;
        err->code = 0;
        err->msg[0] = '\0';
}
