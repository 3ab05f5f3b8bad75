/* A deflate encoder for EXR's predicted ZIP bytes (exr_deflate.c): runs
 * (distance-1 matches) and repeats at the caller's distances (the
 * channel line before, the row above), 16 bytes and longer, greedy, no
 * hash table; in blocks that the first pass leaves with many short
 * periodic repeats, a second pass with matches of 4 bytes and more at
 * distances 2-4; one dynamic Huffman block per byte plane (at most 64 KiB
 * of input a block) or a stored block where that is smaller. Writes a standard zlib stream
 * (RFC 1950/1951) that zlib's inflate, hence OpenEXR's reader, decodes.
 * docs/render.md "Encoding, sixth round" and "seventh round" say why it
 * exists and what it costs in bytes. */
#ifndef BRDFD_CORE_EXR_DEFLATE_H
#define BRDFD_CORE_EXR_DEFLATE_H

#include <stddef.h>
#include <stdint.h>

struct exr_runs; /* token scratch, kept between chunks */

struct exr_runs *exr_runs_new(void);
void exr_runs_free(struct exr_runs *r);

/* Deflates in[0..n) as one zlib stream into out[0..cap): its size, or 0
 * when it does not fit in cap bytes, n == 0 or memory runs out (the
 * stream is written into r's buffer, then copied: nothing is written
 * past out + size).
 * half: where the second byte plane starts (a block boundary; 0 or >= n:
 * none). dist[0..ndist): the match distances tried besides runs
 * (distance 1), at most EXR_RUNS_MAX_DIST (more are ignored; 0, 1,
 * repeats and distances over 32768 are skipped), e.g. one channel line
 * and one scanline of a byte plane. adler32: the Adler-32 of in[0..n) when the caller has
 * it (exr.c computes it as it writes the bytes), NULL: computed here. */
#define EXR_RUNS_MAX_DIST 3
size_t exr_runs_deflate(struct exr_runs *r, const uint8_t *in, size_t n, size_t half, const size_t *dist,
                        unsigned ndist, const uint32_t *adler32, uint8_t *out, size_t cap);

#endif
