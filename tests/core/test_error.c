/* core_error: messages are formatted, prefixed and truncated safely. */
#include "error.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>

static int failures;

#define CHECK(cond)                                                                 \
        do {                                                                        \
                if (!(cond)) {                                                      \
                        fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__,      \
                                __LINE__, #cond);                                   \
                        failures++;                                                 \
                }                                                                   \
        } while (0)

int main(void)
{
        struct core_error err;
        char big[3000];

        core_error_clear(&err);
        CHECK(err.code == 0 && err.msg[0] == '\0');

        CHECK(core_error_set(&err, -EINVAL, "n: must be > 0, got %g", -1.0) == -EINVAL);
        CHECK(err.code == -EINVAL);
        CHECK(strcmp(err.msg, "n: must be > 0, got -1") == 0);

        CHECK(core_error_prefix(&err, "materials[%d]", 2) == -EINVAL);
        CHECK(strcmp(err.msg, "materials[2]: n: must be > 0, got -1") == 0);

        /* Too long: the head and the reason at the end survive (issue
         * 13.8: a long path used to push the reason out). */
        memset(big, 'x', sizeof(big) - 1);
        big[sizeof(big) - 1] = '\0';
        core_error_set(&err, -E2BIG, "%s: cannot create: %s", big, "No space left on device");
        CHECK(strlen(err.msg) == CORE_ERROR_MSG_MAX - 1);
        CHECK(strncmp(err.msg, "xxx", 3) == 0 && strstr(err.msg, "...") != NULL);
        CHECK(strcmp(err.msg + strlen(err.msg) - strlen(": cannot create: No space left on device"),
                     ": cannot create: No space left on device") == 0);
        core_error_prefix(&err, "p");
        CHECK(strlen(err.msg) == CORE_ERROR_MSG_MAX - 1 && strncmp(err.msg, "p: x", 4) == 0);
        CHECK(strstr(err.msg, "No space left on device") != NULL);
        /* A message that fits is kept whole. */
        memset(big, 'y', 900);
        big[900] = '\0';
        core_error_set(&err, -EIO, "%s: %s", big, "Input/output error");
        CHECK(strlen(err.msg) == 900 + strlen(": Input/output error") && strstr(err.msg, "...") == NULL);

        CHECK(core_error_set(NULL, -ENOMEM, "ignored") == -ENOMEM);

        if (failures)
                fprintf(stderr, "%d check(s) failed\n", failures);
        return failures ? 1 : 0;
}
