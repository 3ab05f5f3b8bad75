/* Our deflate for EXR's ZIP chunks (daemon/core/exr_deflate.c), called
 * directly: every stream it writes is inflated by zlib (what OpenEXR's
 * reader uses) to exactly its input; it never writes past its buffer;
 * it gives up (0: the caller stores the chunk raw) only when the stream
 * would not fit; the same input gives the same bytes. Inputs: empty and
 * 1-byte, sizes around every boundary of its parser (64-byte mask words,
 * the 16-byte shortest match, 258-byte matches, 64 KiB blocks, 65535-byte
 * stored blocks), long runs, repeats at the line and row distances and
 * near them, random (incompressible: stored blocks or raw), skewed
 * histograms that need length-limited codes (Fibonacci frequencies),
 * random mixtures (real images: test_pipeline's test_exr_deflate and
 * exr_tools.sh decode whole files written with it). */
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <zlib.h>

#include "cpu.h"
#include "exr_deflate.h"
#include "rtest.h"

#define GUARD 64
#define MAXN (300 * 1024)

static uint64_t rs = 0x9e3779b97f4a7c15ull;

static uint64_t rnd(void)
{
        rs ^= rs << 13;
        rs ^= rs >> 7;
        rs ^= rs << 17;
        return rs;
}

static struct exr_runs *ctx;
static uint8_t *out, *back, *out2;
static long streams, raw_results;

/* Deflates in[0..n) with cap bytes and checks everything promised;
 * returns the stream's size (0: gave up). */
static size_t check_one(const uint8_t *in, size_t n, size_t half, size_t line, size_t row, size_t cap, const char *what)
{
        size_t got, got2, dist[2] = { line, row };
        uint32_t ad;

        memset(out, 0xa5, cap + GUARD);
        got = exr_runs_deflate(ctx, in, n, half, dist, 2, NULL, out, cap);
        for (size_t k = cap; k < cap + GUARD; k++) {
                if (out[k] != 0xa5) {
                        CHECK(false, "%s: n %zu cap %zu: byte %zu past the buffer written", what, n, cap, k);
                        break;
                }
        }
        CHECK(got <= cap, "%s: %zu bytes returned, cap %zu", what, got, cap);
        /* the baseline paths (cpu.h: SSE2 masks, scalar literal writer)
         * give the same bytes as the AVX-512 ones (VBMI: literal spans of
         * 16 and more, up to 64 a step) */
        cpu_force_baseline(true);
        got2 = exr_runs_deflate(ctx, in, n, half, dist, 2, NULL, out2, cap);
        cpu_force_baseline(false);
        CHECK(got2 == got && (got == 0 || memcmp(out2, out, got) == 0),
              "%s: n %zu cap %zu: %zu bytes with the baseline paths, %zu with AVX-512's, or other bytes", what, n, cap,
              got2, got);
        if (n == 0)
                CHECK(got == 0, "%s: an empty input gave %zu bytes", what, got);
        if (got) {
                uLongf bl = MAXN + 1;
                int z = uncompress(back, &bl, out, (uLong)got);

                CHECK(z == Z_OK && bl == n && memcmp(back, in, n) == 0,
                      "%s: n %zu half %zu line %zu row %zu: zlib %d, %lu bytes back, or other bytes", what, n, half, line, row, z,
                      (unsigned long)bl);
                streams++;
                /* the same input, the same bytes (nothing of the last call stays) */
                /* the same bytes again, and with the caller's Adler-32 */
                ad = (uint32_t)adler32(adler32(0, NULL, 0), in, (uInt)n);
                got2 = exr_runs_deflate(ctx, in, n, half, dist, 2, NULL, out2, cap);
                CHECK(got2 == got && memcmp(out2, out, got) == 0, "%s: n %zu: another call gave other bytes", what, n);
                got2 = exr_runs_deflate(ctx, in, n, half, dist, 2, &ad, out2, cap);
                CHECK(got2 == got && memcmp(out2, out, got) == 0, "%s: n %zu: the caller's adler32 gave other bytes", what, n);
                ad ^= 1;
                got2 = exr_runs_deflate(ctx, in, n, half, dist, 2, &ad, out2, cap);
                CHECK(got2 == got && memcmp(out2, out, got - 1) == 0 && out2[got - 1] != out[got - 1],
                      "%s: n %zu: the caller's adler32 is not the one written", what, n);
        } else {
                raw_results++;
        }
        return got;
}

/* With a generous buffer a stream always fits (stored blocks cost 5
 * bytes per 64 KiB); with cap = n - 1 (what exr.c passes) it may not. */
static size_t check_caps(const uint8_t *in, size_t n, size_t half, size_t line, size_t row, const char *what)
{
        size_t big = n + n / 8 + 64, got = check_one(in, n, half, line, row, big, what);

        if (n > 0)
                CHECK(got > 0, "%s: n %zu did not fit %zu bytes", what, n, big);
        if (n > 1)
                check_one(in, n, half, line, row, n - 1, what);
        if (got > 16) { /* just too small: 0, never a partial stream */
                CHECK(check_one(in, n, half, line, row, got - 1, what) == 0, "%s: n %zu fit in fewer bytes than it took", what, n);
                CHECK(check_one(in, n, half, line, row, got, what) == got, "%s: n %zu: a buffer of its size changed the stream", what, n);
        }
        return got;
}

static void fill(uint8_t *b, size_t n, int kind, size_t line)
{
        for (size_t i = 0; i < n; i++) {
                switch (kind) {
                case 0: b[i] = (uint8_t)rnd(); break;                                        /* random */
                case 1: b[i] = (rnd() % 24 == 0 || i == 0) ? (uint8_t)rnd() : b[i - 1]; break; /* runs */
                case 2: b[i] = (uint8_t)(128 + (int)(rnd() % 5) - 2); break;                  /* residuals */
                case 3: b[i] = 0x80; break;                                                   /* one run */
                case 4:                                                                       /* line repeats */
                        b[i] = (line && i >= line && rnd() % 40) ? b[i - line] : (uint8_t)(128 + rnd() % 7);
                        break;
                case 5: b[i] = (i / 15) % 2 ? 7 : (uint8_t)rnd(); break; /* runs of 15: one short of a match */
                case 6: b[i] = (i / 16) % 2 ? 7 : (uint8_t)rnd(); break; /* runs of 16: just a match */
                case 8: /* periodic residuals (smooth shading): periods 2-4 for 8-40 bytes */
                        if (i < 4 || rnd() % 24 == 0)
                                b[i] = (uint8_t)(0x80 + rnd() % 4);
                        else
                                b[i] = b[i - 2 - (i / 40) % 3];
                        break;
                default: b[i] = (uint8_t)((i % 259) ? b[i - 1] : rnd()); break;               /* runs near 258 */
                }
        }
}

static void test_sizes(uint8_t *in)
{
        static const size_t sizes[] = { 0,    1,    2,     3,     15,    16,    17,    31,    32,    33,     63,
                                        64,   65,   127,   128,   129,   257,   258,   259,   260,   261,    1023,
                                        1024, 1025, 4095,  4096,  4097,  32767, 32768, 32769, 65534, 65535,  65536,
                                        65537, 65551, 131071, 131072, 131073, 196608, 262145 };

        for (size_t k = 0; k < sizeof(sizes) / sizeof(sizes[0]); k++) {
                size_t n = sizes[k];

                for (int kind = 0; kind < 8; kind++) {
                        char what[64];

                        fill(in, n, kind, 1024);
                        snprintf(what, sizeof(what), "size %zu kind %d", n, kind);
                        check_caps(in, n, (n + 1) / 2, 1024, 4096, what);
                        check_one(in, n, 0, 0, 0, n + 64, what);     /* one plane, runs only */
                        check_one(in, n, n / 3, 1, 1, n + 64, what); /* line = row = 1: runs only */
                }
        }
        /* one byte: never smaller than itself, so never worth a stream at cap 0..1 */
        in[0] = 42;
        CHECK(exr_runs_deflate(ctx, in, 1, 1, NULL, 0, NULL, out, 0) == 0, "1 byte, cap 0: a stream");
        CHECK(exr_runs_deflate(ctx, in, 0, 0, NULL, 0, NULL, out, 64) == 0, "0 bytes: a stream");
}

/* Long runs and exact repeats: matches of every length up to 258 and
 * runs split into them, at the edges of blocks; the stream is small. */
static void test_runs(uint8_t *in)
{
        size_t got;

        memset(in, 0x80, 262144);
        got = check_caps(in, 262144, 131072, 1024, 4096, "one run of 256 KiB");
        CHECK(got > 0 && got < 1200, "one run of 256 KiB: %zu bytes", got);
        for (size_t run = 14; run <= 300; run++) {
                size_t n = 0;

                while (n + run + 1 < 40000) {
                        memset(in + n, (int)(rnd() & 0xff), run);
                        n += run;
                        in[n++] = (uint8_t)rnd();
                }
                check_one(in, n, n / 2, 0, 0, n + 64, "runs of one length");
        }
        /* repeats at the line distance and one byte off it */
        for (size_t line = 2; line <= 40000; line = line * 3 + 1) {
                size_t n = 3 * line + 5000 < MAXN ? 3 * line + 5000 : MAXN;

                fill(in, n, 4, line);
                check_caps(in, n, (n + 1) / 2, line, 4 * line, "line repeats");
                check_one(in, n, (n + 1) / 2, line + 1, line - 1, n + 64, "line repeats, other distances");
        }
}

/* Frequencies in a Fibonacci sequence give an optimal code far deeper
 * than deflate's 15 bits: the lengths must be limited, the code still
 * complete (zlib refuses incomplete literal/length codes). */
static void test_deep_codes(uint8_t *in)
{
        size_t n = 0, f0 = 1, f1 = 1;

        for (int sym = 0; sym < 24; sym++) {
                for (size_t k = 0; k < f0 && n < MAXN; k++)
                        in[n++] = (uint8_t)sym;
                size_t f2 = f0 + f1;
                f0 = f1;
                f1 = f2;
        }
        for (size_t i = n - 1; i > 0; i--) { /* shuffle: no runs of 16 */
                size_t j = (size_t)(rnd() % (i + 1));
                uint8_t t = in[i];

                in[i] = in[j];
                in[j] = t;
        }
        for (size_t len = 1000; len <= n; len = len * 2 + 7) {
                size_t got = check_caps(in, len, len, 0, 0, "fibonacci");

                CHECK(got > 0 && got < len, "fibonacci %zu bytes: %zu", len, got);
        }
}

/* Short repeats (exr_deflate.c short_pass): blocks that are mostly runs
 * with stretches of periodic residuals (periods 2-4, what smooth shading
 * leaves after the predictor) take matches of 4 bytes and more at
 * distances 2-4: the streams inflate to their input and are no larger
 * than zlib level 1's (a hash matcher, which finds them too; measured
 * 0.49-0.55x); with a third of every 2 KiB periodic the first pass leaves
 * too many literals for the second (1.43x zlib's, measured; not pinned)
 * and blocks of nothing but periodic residuals still round-trip. */
static void test_short(uint8_t *in)
{
        for (size_t per = 6; per <= 12; per += 3) { /* a periodic stretch of 1/per of every 2 KiB, then a run */
                size_t n = 0, got, zl;
                uLongf zcap = 2 * MAXN;

                while (n + 2048 <= 131072) {
                        size_t p = 2048 / per;

                        fill(in + n, p, 8, 0);
                        memset(in + n + p, (int)(0x80 + rnd() % 3), 2048 - p);
                        n += 2048;
                }
                got = check_caps(in, n, n / 2, 1024, 4096, "short repeats");
                CHECK(compress2(out2, &zcap, in, n, 1) == Z_OK, "zlib compress2");
                zl = zcap;
                printf("short repeats 1/%zu periodic: %zu bytes, zlib level 1 %zu (%.3f)\n", per, got, zl, (double)got / (double)zl);
                CHECK(got > 0 && got <= zl, "short repeats 1/%zu: %zu bytes > zlib level 1's %zu", per, got, zl);
        }
        fill(in, 100000, 8, 0);
        check_caps(in, 100000, 50000, 1024, 4096, "periodic residuals only");
}

/* Random mixtures: segments of every kind, random split points,
 * distances and buffers. */
static void test_random(uint8_t *in, int iters)
{
        for (int it = 0; it < iters; it++) {
                size_t n = (size_t)(rnd() % (it % 8 == 0 ? MAXN : 5000));
                size_t line = rnd() % 3 ? 1 + rnd() % 4096 : rnd() % 40000, row = rnd() % 2 ? line * (1 + rnd() % 4) : rnd() % 40000;
                size_t cap = rnd() % 3 ? n + 64 : (size_t)(rnd() % (n + 64));

                for (size_t i = 0; i < n;) {
                        size_t seg = 1 + rnd() % 3000;

                        if (seg > n - i)
                                seg = n - i;
                        fill(in + i, seg, (int)(rnd() % 9), line);
                        i += seg;
                }
                check_one(in, n, rnd() % 2 ? (n + 1) / 2 : (size_t)(rnd() % (n + 1)), line, row, cap, "random mixture");
        }
}

int main(int argc, char **argv)
{
        uint8_t *in = malloc(MAXN + GUARD);

        out = malloc(2 * MAXN + GUARD);
        out2 = malloc(2 * MAXN + GUARD);
        back = malloc(MAXN + 1);
        ctx = exr_runs_new();
        REQUIRE(in && out && out2 && back && ctx, "out of memory");
        test_sizes(in);
        test_runs(in);
        test_deep_codes(in);
        test_short(in);
        test_random(in, argc > 1 ? atoi(argv[1]) : 400);
        printf("%ld streams inflated by zlib, %ld gave up (raw)\n", streams, raw_results);
        CHECK(streams > 1000 && raw_results > 10, "too few streams (%ld) or raw results (%ld) to mean anything", streams,
              raw_results);
        exr_runs_free(ctx);
        free(in);
        free(out);
        free(out2);
        free(back);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
