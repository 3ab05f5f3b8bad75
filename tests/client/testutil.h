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

/* Binary STL of the octahedron with corners +-x, +-y, +-z: 8 facets, each
 * with its outward facet normal times nscale (0: zero normals), as an STL
 * exporter writes it (every corner repeated per facet). */
static inline const char *write_octahedron_stl(const char *name, float nscale)
{
        static unsigned char buf[84 + 50 * 8];
        size_t len = 84;

        memset(buf, 0, sizeof(buf));
        memcpy(buf, "octahedron by tests/client", 26);
        buf[80] = 8;
        for (int s = 0; s < 8; s++, len += 50) {
                float sx = s & 1 ? -1.0f : 1.0f, sy = s & 2 ? -1.0f : 1.0f, sz = s & 4 ? -1.0f : 1.0f;
                float c = nscale * 0.57735026919f; /* 1/sqrt(3) */
                float t[12] = { sx * c, sy * c, sz * c, sx, 0, 0, 0, sy, 0, 0, 0, sz };

                /* Counter-clockwise seen from outside: (sx,0,0), (0,sy,0),
                 * (0,0,sz) has normal sx sy sz (sx, sy, sz), so an odd
                 * number of negative signs swaps two corners. */
                if (sx * sy * sz < 0) {
                        t[3] = 0, t[4] = sy, t[5] = 0;
                        t[6] = sx, t[7] = 0, t[8] = 0;
                }
                memcpy(buf + len, t, sizeof(t));
        }
        return write_tmp(name, buf, len);
}

#endif
