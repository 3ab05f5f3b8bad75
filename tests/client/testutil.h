/* Minimal test helpers for tests/client: checks that count failures and
 * keep going, and temporary files. */
#ifndef BRDFD_TESTS_CLIENT_TESTUTIL_H
#define BRDFD_TESTS_CLIENT_TESTUTIL_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static int test_failures;

#define CHECK(cond, ...)                                                                 \
        do {                                                                             \
                if (!(cond)) {                                                           \
                        test_failures++;                                                 \
                        fprintf(stderr, "%s:%d: CHECK(%s) failed: ", __FILE__, __LINE__, #cond); \
                        fprintf(stderr, __VA_ARGS__);                                    \
                        fputc('\n', stderr);                                             \
                }                                                                        \
        } while (0)

#define CHECK_NEAR(a, b, tol)                                                            \
        CHECK(fabs((double)(a) - (double)(b)) <= (tol), "%s = %.9g, expected %.9g (tol %g)", #a, \
              (double)(a), (double)(b), (double)(tol))

/* Message contains needle. */
#define CHECK_MSG(msg, needle) CHECK(strstr((msg), (needle)) != NULL, "message \"%s\" lacks \"%s\"", (msg), (needle))

static char test_dir[256];

static inline void test_dir_init(void)
{
        snprintf(test_dir, sizeof(test_dir), "/tmp/brdfctl-test-XXXXXX");
        if (!mkdtemp(test_dir)) {
                perror("mkdtemp");
                exit(1);
        }
}

static inline void test_dir_cleanup(void)
{
        char cmd[300];

        snprintf(cmd, sizeof(cmd), "rm -rf '%s'", test_dir);
        if (system(cmd) != 0)
                fprintf(stderr, "cleanup of %s failed\n", test_dir);
}

/* Writes len bytes (len 0: strlen) to test_dir/name; returns the path. */
static inline const char *write_tmp(const char *name, const void *data, size_t len)
{
        static char paths[8][512];
        static int next;
        char *p = paths[next++ % 8];
        FILE *f;

        snprintf(p, 512, "%s/%s", test_dir, name);
        f = fopen(p, "wb");
        if (!f) {
                perror(p);
                exit(1);
        }
        if (!len)
                len = strlen(data);
        if (fwrite(data, 1, len, f) != len) {
                perror(p);
                exit(1);
        }
        fclose(f);
        return p;
}

#endif
