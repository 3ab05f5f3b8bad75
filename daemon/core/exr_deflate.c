/* A deflate encoder specialised to EXR's ZIP chunks (exr_deflate.h).
 *
 * What OpenEXR deflates is the reordered, predicted bytes of a chunk:
 * the low bytes of every value, then the high bytes, each replaced by
 * its difference to the previous byte plus 128 (exr.c
 * zip_reorder_predict). On rendered images the matches worth having
 * there are long runs of one byte (flat background, linear ramps:
 * distance 1) and repeats of the channel before and the row above (the
 * caller's distances: one channel line and one scanline of the byte
 * plane; for float also 2); the rest is short-range
 * residuals with a skewed histogram, which Huffman codes well as
 * literals. So this encoder's first pass finds only matches of RUNS_MIN
 * (16) bytes or more at those distances: equality bit masks of a whole
 * block (64 bytes an AVX-512BW compare, or four SSE2 ones), their runs
 * of 16 by three doublings, the longest candidate taken greedily. Where
 * that leaves few but costly literals with many short repeats at
 * distances 2-4 among them (smooth shading: the low bytes' deltas repeat
 * in periods of 2-4), a second pass (short_pass) adds those distances
 * with matches of SHORT_MIN (4) bytes and keeps whichever plan is
 * smaller. Literals and
 * matches are Huffman-coded with one dynamic table per block (a block
 * per byte plane and at most 64 KiB of input) from the block's counts
 * (every eighth byte position's literal sampled in large blocks), lengths limited by
 * halving the weights; a block whose estimate is not below a stored
 * block's is stored. No hash table and no state between calls: the
 * bytes depend on the input alone. Why it exists (ISA-L level 1 took
 * 0.37 of the render, this 0.23-0.24) and what it costs in bytes:
 * docs/render.md "Encoding, sixth round" and "seventh round".
 *
 * The stream is standard: zlib header 78 01, dynamic (or stored)
 * deflate blocks, Adler-32 of the input (the caller's, or ISA-L's
 * isal_adler32). */
#include "exr_deflate.h"

#include "cpu.h"

#include <isa-l/igzip_lib.h>
#include <pthread.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>
#define RUNS_AVX512 1
#endif

#define RUNS_MIN 16            /* shortest match taken (deflate allows 3): docs/render.md "Encoding, sixth round" */
#define RUNS_MAX 258
#define RUNS_BLOCK 65536       /* input bytes per block at most */
#define RUNS_SAMPLE 8          /* one byte position in 8 counts for the Huffman table (count_lits) */
#define RUNS_SAMPLE_MIN 32768  /* in blocks of this many bytes and more */
#define RUNS_WINDOW 32768
#define NLITLEN 286
#define NDIST 30
#define NPRE 19
#define MAXBITS 15
#define LIT_MAXBITS 14         /* literal/length codes: four literals a 64-bit store (write_dynamic) */
#define PRE_MAXBITS 7
#define TOK_CAP (RUNS_BLOCK / 3 + 16)

struct tok {
        uint32_t lits; /* literals before the match */
        uint16_t len;  /* match length (0: none, the block's tail) */
        uint16_t cand; /* the candidate: its index in struct cands */
};

#define MASK_WORDS (RUNS_BLOCK / 64 + 16)
#define NSHORT 3 /* the short distances 2, 3, 4 (short_pass) */
#define SHORT_MIN 4     /* shortest match at the short distances */
#define SHORT_SAMPLE 8  /* short_pass looks at every 8th word of the masks first */
#define NCAND (1 + EXR_RUNS_MAX_DIST + NSHORT) /* match distances tried: 1, the caller's, the short ones */

/* The match distances of a call: d[0] = 1, then the caller's (the channel
 * line, the row, for float 2: the first pass's, nlong in all), then those
 * of 2, 3, 4 not among them (the second pass adds them); distances beyond
 * the window and repeats are left out. */
struct cands {
        size_t d[NCAND];
        unsigned sym[NCAND];
        unsigned n;         /* d[0..n) are used (some may be 0) */
        unsigned nlong;     /* d[0..nlong): the first pass's */
};

struct exr_runs {
        struct tok tok[2][TOK_CAP]; /* the first pass's and the second's (short_pass) */
        uint32_t h[256];   /* sampled literal counts (count_lits) */
        uint8_t *buf;      /* the stream is written here, then copied out */
        size_t bufcap;
        /* bit b of word w: the block's byte 64 w + b equals the one a
         * candidate's distance before it; zero past the block's end */
        uint64_t e[NCAND][MASK_WORDS];
        uint64_t st[NCAND][MASK_WORDS]; /* bit b of word w: a match of the candidate's shortest length starts at 64 w + b */
        uint64_t any[MASK_WORDS];       /* the union of st[] */
};

struct exr_runs *exr_runs_new(void)
{
        return calloc(1, sizeof(struct exr_runs));
}

void exr_runs_free(struct exr_runs *r)
{
        if (r)
                free(r->buf);
        free(r);
}

/* --- static tables ---------------------------------------------------------------------- */

static const uint16_t len_base[29] = { 3,  4,  5,  6,  7,  8,  9,  10, 11,  13,  15,  17,  19,  23, 27,
                                       31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258 };
static const uint8_t len_extra[29] = { 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0 };
static const uint16_t dist_base[30] = { 1,   2,   3,   4,   5,   7,    9,    13,   17,   25,   33,   49,   65,    97,    129,
                                        193, 257, 385, 513, 769, 1025, 1537, 2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577 };
static const uint8_t dist_extra[30] = { 0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13 };
static const uint8_t pre_order[NPRE] = { 16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15 };

static uint8_t len_sym[RUNS_MAX + 1]; /* match length -> length symbol - 257 */
static uint8_t rev8[256];
static pthread_once_t tables_once = PTHREAD_ONCE_INIT;

static void tables_init(void)
{
        for (unsigned s = 0; s < 29; s++) {
                unsigned top = s == 28 ? 258 : (unsigned)len_base[s] + (1u << len_extra[s]) - 1;

                for (unsigned l = len_base[s]; l <= top && l <= RUNS_MAX; l++)
                        len_sym[l] = (uint8_t)s;
        }
        len_sym[258] = 28;
        for (unsigned b = 0; b < 256; b++) {
                unsigned v = 0;

                for (unsigned k = 0; k < 8; k++)
                        v |= ((b >> k) & 1u) << (7 - k);
                rev8[b] = (uint8_t)v;
        }
}

static unsigned dist_sym(unsigned d)
{
        unsigned s = 0;

        while (s + 1 < NDIST && dist_base[s + 1] <= d)
                s++;
        return s;
}

/* --- Huffman codes ---------------------------------------------------------------------- */

/* Sorts the nonzero freq[0..nsym) into key[] (freq << 9 | symbol),
 * ascending by freq, then symbol: two stable counting passes of 9 bits
 * over the symbols in order (freq < 2^18). Returns the count. */
static int sort_keys(const uint32_t *freq, unsigned nsym, uint32_t *key)
{
        uint32_t tmp[NLITLEN];
        unsigned c0[513] = { 0 }, c1[513] = { 0 };
        int k = 0;

        if (nsym <= 32) { /* distance and precode tables: insertion sort */
                for (unsigned s = 0; s < nsym; s++) {
                        if (freq[s]) {
                                uint32_t v = (freq[s] << 9) | s;
                                int j = k++;

                                while (j > 0 && key[j - 1] > v) {
                                        key[j] = key[j - 1];
                                        j--;
                                }
                                key[j] = v;
                        }
                }
                return k;
        }
        for (unsigned s = 0; s < nsym; s++)
                if (freq[s]) {
                        tmp[k++] = (freq[s] << 9) | s;
                        c0[((freq[s]) & 511u) + 1]++;
                        c1[((freq[s] >> 9) & 511u) + 1]++;
                }
        for (unsigned b = 1; b < 513; b++) {
                c0[b] += c0[b - 1];
                c1[b] += c1[b - 1];
        }
        {
                uint32_t mid[NLITLEN];

                for (int j = 0; j < k; j++)
                        mid[c0[(tmp[j] >> 9) & 511u]++] = tmp[j];
                for (int j = 0; j < k; j++)
                        key[c1[(mid[j] >> 18) & 511u]++] = mid[j];
        }
        return k;
}

/* Moffat and Katajainen's in-place minimum-redundancy code lengths: a[0..n)
 * ascending weights in, code lengths out (a[0] the longest), n >= 2. */
static void mk_lengths(uint32_t *a, int n)
{
        int root = 0, leaf = 2, next, avbl, used, dpth;

        a[0] += a[1];
        for (next = 1; next < n - 1; next++) {
                if (leaf >= n || a[root] < a[leaf]) {
                        a[next] = a[root];
                        a[root++] = (uint32_t)next;
                } else {
                        a[next] = a[leaf++];
                }
                if (leaf >= n || (root < next && a[root] < a[leaf])) {
                        a[next] += a[root];
                        a[root++] = (uint32_t)next;
                } else {
                        a[next] += a[leaf++];
                }
        }
        a[n - 2] = 0;
        for (next = n - 3; next >= 0; next--)
                a[next] = a[a[next]] + 1;
        avbl = 1;
        used = dpth = 0;
        root = n - 2;
        next = n - 1;
        while (avbl > 0) {
                while (root >= 0 && (int)a[root] == dpth) {
                        used++;
                        root--;
                }
                while (avbl > used) {
                        a[next--] = (uint32_t)dpth;
                        avbl--;
                }
                avbl = 2 * used;
                dpth++;
                used = 0;
        }
}

static uint16_t reverse_bits(unsigned code, unsigned len)
{
        unsigned v = ((unsigned)rev8[code & 0xff] << 8) | rev8[(code >> 8) & 0xff];

        return (uint16_t)(v >> (16 - len));
}

/* Code lengths (at most maxbits) and bit-reversed canonical codes of
 * freq[0..nsym) (freq < 2^22, nsym <= 512); a complete code of at least
 * two symbols (unused ones get length 0). */
static void huff_build(const uint32_t *freq, unsigned nsym, unsigned maxbits, uint8_t *lens, uint16_t *codes)
{
        uint32_t key[NLITLEN], a[NLITLEN];
        unsigned bl_count[MAXBITS + 2] = { 0 }, next_code[MAXBITS + 2];
        int k;

        memset(lens, 0, nsym);
        k = sort_keys(freq, nsym, key);
        if (k <= 1) {
                unsigned s = k ? key[0] & 511u : 0;

                lens[s] = 1;
                lens[s == 0 ? 1 : 0] = 1;
        } else {
                unsigned longest;

                for (int j = 0; j < k; j++)
                        a[j] = key[j] >> 9;
                /* Too long a code: halve the weights (monotone, so the
                 * order stays) until it fits; all weights 1 give depth
                 * ceil(log2 k) <= 9. MK's codes are complete. */
                for (;;) {
                        uint32_t w[NLITLEN];

                        memcpy(w, a, (size_t)k * sizeof(w[0]));
                        mk_lengths(w, k);
                        longest = w[0];
                        if (longest <= maxbits) {
                                memcpy(a, w, (size_t)k * sizeof(w[0]));
                                break;
                        }
                        for (int j = 0; j < k; j++)
                                a[j] = (a[j] >> 1) | 1u;
                }
                /* a[j] is non-increasing: the rarest symbols get the longest codes */
                for (int j = 0; j < k; j++)
                        lens[key[j] & 511u] = (uint8_t)a[j];
        }
        memset(bl_count, 0, sizeof(bl_count));
        for (unsigned s = 0; s < nsym; s++)
                bl_count[lens[s]]++;
        bl_count[0] = 0;
        next_code[0] = 0;
        for (unsigned l = 1, code = 0; l <= maxbits + 1; l++) {
                code = (code + bl_count[l - 1]) << 1;
                next_code[l] = code;
        }
        for (unsigned s = 0; s < nsym; s++)
                codes[s] = lens[s] ? reverse_bits(next_code[lens[s]]++, lens[s]) : 0;
}

/* --- bit writer ------------------------------------------------------------------------- */

struct bw {
        uint64_t acc;
        unsigned n;  /* bits in acc, < 8 after bw_flush */
        uint8_t *p;
};

static inline void bw_put(struct bw *w, uint64_t v, unsigned k)
{
        w->acc |= v << w->n;
        w->n += k;
}

/* Writes the whole bytes of acc (8-byte store: p[0..8) must be writable). */
static inline void bw_flush(struct bw *w)
{
        memcpy(w->p, &w->acc, 8);
        w->p += w->n >> 3;
        w->acc >>= w->n & ~7u;
        w->n &= 7;
}

/* --- parsing ---------------------------------------------------------------------------- */

#if defined(__SSE2__)
/* Bit k: a[k] == b[k], k = 0..63. */
static inline uint64_t eq64(const uint8_t *a, const uint8_t *b)
{
        uint64_t m = 0;

        for (int q = 0; q < 4; q++) {
                __m128i x = _mm_loadu_si128((const __m128i *)(const void *)(a + 16 * q));
                __m128i y = _mm_loadu_si128((const __m128i *)(const void *)(b + 16 * q));

                m |= (uint64_t)(uint16_t)_mm_movemask_epi8(_mm_cmpeq_epi8(x, y)) << (16 * q);
        }
        return m;
}
#endif

/* The literals of in[a, b) at positions that are multiples of step
 * (a power of 2) count: every step-th byte of the block, wherever the
 * spans between matches fall, so short spans are not over-counted. In
 * blocks of RUNS_SAMPLE_MIN bytes and more the Huffman table is built
 * from every RUNS_SAMPLE-th (parse scales the counts and gives every byte
 * value a code): an eighth of the work of an exact count, for 0.5-2 %
 * more bytes at every 4th (docs/render.md "Encoding, sixth round") and
 * 1.1-1.2 % more again at every 8th, which saves 4 % of the deflate's
 * CPU ("seventh round"); smaller blocks (ZIPS chunks, narrow images)
 * count every literal (step 1). */
static inline void count_lits(uint32_t *h, const uint8_t *in, size_t a, size_t b, size_t step)
{
        for (size_t k = (a + step - 1) & ~(step - 1); k < b; k += step)
                h[in[k]]++;
}

struct block_stats {
        uint32_t lit[NLITLEN];
        uint32_t dist[NDIST];
        const struct cands *cd;
        const struct tok *tok;
        size_t ntok;
};

/* Adds the match of length len (RUNS_MIN.., any length) at candidate cand
 * after lits literals, split into deflate matches of 3..258. */
static inline size_t add_match(struct tok *t, size_t nt, uint32_t lits, size_t len, unsigned cand, struct block_stats *bs)
{
        while (len > 0) {
                size_t m = len > RUNS_MAX ? RUNS_MAX : len;

                if (len - m > 0 && len - m < 3)
                        m = len - 3;
                t[nt].lits = lits;
                t[nt].len = (uint16_t)m;
                t[nt].cand = (uint16_t)cand;
                bs->lit[257 + len_sym[m]]++;
                bs->dist[bs->cd->sym[cand]]++;
                nt++;
                lits = 0;
                len -= m;
        }
        return nt;
}

/* The equality bits of in[base, base + cnt) (cnt <= 64) against the
 * bytes d before them (0 where there is none). */
static uint64_t eq_word(const uint8_t *in, size_t base, size_t cnt, size_t d)
{
        uint64_t m = 0;

#if defined(__SSE2__)
        if (cnt == 64 && base >= d)
                return eq64(in + base, in + base - d);
#endif
        for (size_t b = 0; b < cnt; b++)
                if (base + b >= d && in[base + b] == in[base + b - d])
                        m |= (uint64_t)1 << b;
        return m;
}

static void eq_masks(uint64_t *e, const uint8_t *in, size_t start, size_t len, size_t d)
{
        size_t nw = (len + 63) / 64;

        for (size_t w = 0; w < nw; w++) {
                size_t base = start + 64 * w, cnt = len - 64 * w > 64 ? 64 : len - 64 * w;

                e[w] = d && base + cnt > d ? eq_word(in, base, cnt, d) : 0;
        }
        for (size_t w = nw; w < ((nw + 7) & ~(size_t)7) + 2; w++)
                e[w] = 0;
}

#if defined(RUNS_AVX512)
/* AVX-512BW with the OS's ZMM state (cpu.c; valgrind's CPU has none, and
 * BRDFD_CPU_BASELINE=1 turns it off: the SSE2 path). */
static bool cpu_has_avx512bw(void)
{
        return cpu_avx512bw();
}

__attribute__((target("avx512f,avx512bw"))) static void eq_masks_avx512(uint64_t *e, const uint8_t *in, size_t start,
                                                                        size_t len, size_t d)
{
        size_t nw = (len + 63) / 64;

        for (size_t w = 0; w < nw; w++) {
                size_t base = start + 64 * w, cnt = len - 64 * w > 64 ? 64 : len - 64 * w;

                if (d == 0)
                        e[w] = 0;
                else if (cnt == 64 && base >= d)
                        e[w] = _mm512_cmpeq_epi8_mask(_mm512_loadu_si512((const void *)(in + base)),
                                                      _mm512_loadu_si512((const void *)(in + base - d)));
                else
                        e[w] = base + cnt > d ? eq_word(in, base, cnt, d) : 0;
        }
        for (size_t w = nw; w < ((nw + 7) & ~(size_t)7) + 2; w++)
                e[w] = 0;
}
#endif

/* Bit b of st[w]: mn (2..16, a power of 2) set bits of e start at
 * 64 w + b, for every word of e[0..nw) (e is 0 from e[nw] on): runs of
 * 2, then doublings, a pass each over the whole array (vectorised by the
 * compiler; in place, ascending: st[w + 1] is still the last pass's);
 * any[w] |= st[w]. */
static inline __attribute__((always_inline)) void starts_body(uint64_t *restrict st, uint64_t *restrict any,
                                                              const uint64_t *restrict e, size_t nw, unsigned mn)
{
        size_t nv = (nw + 7) & ~(size_t)7;

        for (size_t w = nw; w < nv + 2; w++)
                st[w] = 0;
        for (size_t w = 0; w < nv; w++)
                st[w] = e[w] & ((e[w] >> 1) | (e[w + 1] << 63));
        for (unsigned k = 2; k < mn; k *= 2)
                for (size_t w = 0; w < nv; w++)
                        st[w] &= (st[w] >> k) | (st[w + 1] << (64 - k));
        for (size_t w = 0; w < nv; w++)
                any[w] |= st[w];
}

static void starts_all(uint64_t *restrict st, uint64_t *restrict any, const uint64_t *restrict e, size_t nw, unsigned mn)
{
        starts_body(st, any, e, nw, mn);
}

#if defined(RUNS_AVX512)
__attribute__((target("avx512f,avx512bw"))) static void starts_all_avx512(uint64_t *restrict st, uint64_t *restrict any,
                                                                          const uint64_t *restrict e, size_t nw,
                                                                          unsigned mn)
{
        starts_body(st, any, e, nw, mn);
}
#endif

/* The number of set bits from bit j on (e ends with a zero word). */
static inline size_t ones_from(const uint64_t *e, size_t j)
{
        size_t w = j >> 6, b = j & 63, n;
        uint64_t x = ~e[w] >> b;

        if (x)
                return (size_t)__builtin_ctzll(x);
        n = 64 - b;
        while (e[++w] == ~(uint64_t)0)
                n += 64;
        return n + (size_t)__builtin_ctzll(~e[w]);
}

/* The masks of candidates [c0, c1) for in[start, start + len); their
 * starts are added to r->any. */
static void masks(struct exr_runs *r, const uint8_t *in, size_t start, size_t len, const struct cands *cd, unsigned c0,
                  unsigned c1, unsigned mn)
{
        size_t nw = (len + 63) / 64;

        for (unsigned c = c0; c < c1; c++) {
#if defined(RUNS_AVX512)
                if (cpu_has_avx512bw()) {
                        eq_masks_avx512(r->e[c], in, start, len, cd->d[c]);
                        starts_all_avx512(r->st[c], r->any, r->e[c], nw, mn);
                        continue;
                }
#endif
                eq_masks(r->e[c], in, start, len, cd->d[c]);
                starts_all(r->st[c], r->any, r->e[c], nw, mn);
        }
}

/* Tokens (into t) and histograms of in[start, start + len) (len <=
 * RUNS_BLOCK) with candidates [0, nc), whose masks r->e, r->st and
 * r->any hold; matches may reach back before start, never past the end.
 * Returns the literal count. */
static size_t parse(struct exr_runs *r, struct tok *t, const uint8_t *in, size_t start, size_t len, unsigned nc,
                    struct block_stats *bs)
{
        size_t nt = 0, i = 0, lit0 = 0, nw = (len + 63) / 64, nlit = 0;
        size_t step = len >= RUNS_SAMPLE_MIN ? RUNS_SAMPLE : 1;

        memset(r->h, 0, sizeof(r->h));
        while (i < len) {
                size_t w = i >> 6, j, jb, ml = 0;
                uint64_t sm = r->any[w] & (~(uint64_t)0 << (i & 63));
                unsigned cand = 0;

                while (!sm) {
                        if (++w >= nw)
                                goto tail;
                        sm = r->any[w];
                }
                jb = (size_t)__builtin_ctzll(sm);
                j = 64 * w + jb;
                for (unsigned c = 0; c < nc; c++) {
                        if ((r->st[c][w] >> jb) & 1) {
                                size_t l = ones_from(r->e[c], j);

                                if (l > ml) {
                                        ml = l;
                                        cand = c;
                                }
                        }
                }
                if (ml == 0) { /* a start of a candidate not used in this pass */
                        i = j + 1;
                        continue;
                }
                count_lits(r->h, in + start, lit0, j, step);
                nlit += j - lit0;
                nt = add_match(t, nt, (uint32_t)(j - lit0), ml, cand, bs);
                i = lit0 = j + ml;
        }
tail:
        if (lit0 < len) {
                count_lits(r->h, in + start, lit0, len, step);
                nlit += len - lit0;
                t[nt].lits = (uint32_t)(len - lit0);
                t[nt].len = 0;
                t[nt].cand = 0;
                nt++;
        }
        for (unsigned b = 0; b < 256; b++) /* sampled: + 1, so a literal the sample missed has a code */
                bs->lit[b] += step > 1 ? r->h[b] * (uint32_t)step + 1 : r->h[b];
        bs->lit[256]++;
        bs->ntok = nt;
        bs->tok = t;
        return nlit;
}

/* --- blocks ----------------------------------------------------------------------------- */

struct dyn {
        uint8_t llen[NLITLEN], dlen[NDIST], plen[NPRE];
        uint16_t lcode[NLITLEN], dcode[NDIST], pcode[NPRE];
        uint16_t items[NLITLEN + NDIST]; /* precode symbol | extra << 5 */
        unsigned nitems, hlit, hdist, hclen;
        uint64_t bits; /* the whole block, header included */
};

static const uint8_t pre_extra_bits[NPRE] = { 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 3, 7 };

static void plan_dynamic(const struct block_stats *bs, struct dyn *d)
{
        uint8_t all[NLITLEN + NDIST];
        uint32_t pfreq[NPRE] = { 0 };
        unsigned total, i = 0, n = 0;
        uint64_t bits = 3 + 5 + 5 + 4;

        huff_build(bs->lit, NLITLEN, LIT_MAXBITS, d->llen, d->lcode);
        huff_build(bs->dist, NDIST, MAXBITS, d->dlen, d->dcode);
        d->hlit = NLITLEN;
        while (d->hlit > 257 && d->llen[d->hlit - 1] == 0)
                d->hlit--;
        d->hdist = NDIST;
        while (d->hdist > 1 && d->dlen[d->hdist - 1] == 0)
                d->hdist--;
        memcpy(all, d->llen, d->hlit);
        memcpy(all + d->hlit, d->dlen, d->hdist);
        total = d->hlit + d->hdist;
        while (i < total) {
                unsigned v = all[i], run = 1;

                while (i + run < total && all[i + run] == v)
                        run++;
                i += run;
                if (v == 0) {
                        while (run >= 11) {
                                unsigned c = run > 138 ? 138 : run;

                                d->items[n++] = (uint16_t)(18 | (c - 11) << 5);
                                run -= c;
                        }
                        if (run >= 3) {
                                d->items[n++] = (uint16_t)(17 | (run - 3) << 5);
                                run = 0;
                        }
                } else {
                        d->items[n++] = (uint16_t)v;
                        run--;
                        while (run >= 3) {
                                unsigned c = run > 6 ? 6 : run;

                                d->items[n++] = (uint16_t)(16 | (c - 3) << 5);
                                run -= c;
                        }
                }
                while (run-- > 0)
                        d->items[n++] = (uint16_t)v;
        }
        d->nitems = n;
        for (unsigned k = 0; k < n; k++)
                pfreq[d->items[k] & 31]++;
        huff_build(pfreq, NPRE, PRE_MAXBITS, d->plen, d->pcode);
        d->hclen = NPRE;
        while (d->hclen > 4 && d->plen[pre_order[d->hclen - 1]] == 0)
                d->hclen--;
        bits += 3 * (uint64_t)d->hclen;
        for (unsigned s = 0; s < NPRE; s++)
                bits += (uint64_t)pfreq[s] * (d->plen[s] + pre_extra_bits[s]);
        for (unsigned s = 0; s < NLITLEN; s++)
                bits += (uint64_t)bs->lit[s] * (d->llen[s] + (s >= 257 ? len_extra[s - 257] : 0));
        for (unsigned s = 0; s < NDIST; s++)
                bits += (uint64_t)bs->dist[s] * (d->dlen[s] + dist_extra[s]);
        d->bits = bits;
}

#if defined(RUNS_AVX512)
/* The 256-entry byte table tb[0..256) (four vectors) at the bytes of idx:
 * vpermt2b picks from entries 0-127 and 128-255, bit 7 chooses. */
__attribute__((target("avx512f,avx512bw,avx512vbmi"))) static inline __m512i lut256(const __m512i *tb, __m512i idx)
{
        return _mm512_mask_blend_epi8(_mm512_movepi8_mask(idx), _mm512_permutex2var_epi8(tb[0], idx, tb[1]),
                                      _mm512_permutex2var_epi8(tb[2], idx, tb[3]));
}

/* Codes of 4 literals joined (at most 4 x LIT_MAXBITS = 56 bits) in
 * each 64-bit lane, in order, from 32 16-bit codes and lengths: pairs
 * joined in 32-bit lanes, then in 64-bit ones. */
__attribute__((target("avx512f,avx512bw,avx512vbmi"))) static inline void join4(__m512i code16, __m512i len16,
                                                                                __m512i *v, __m512i *n)
{
        const __m512i lo16 = _mm512_set1_epi32(0xffff), lo32 = _mm512_set1_epi64(0xffffffff);
        __m512i ne = _mm512_and_si512(len16, lo16);
        __m512i v32 = _mm512_or_si512(_mm512_and_si512(code16, lo16), _mm512_sllv_epi32(_mm512_srli_epi32(code16, 16), ne));
        __m512i n32 = _mm512_add_epi32(ne, _mm512_srli_epi32(len16, 16));
        __m512i me = _mm512_and_si512(n32, lo32);

        *v = _mm512_or_si512(_mm512_and_si512(v32, lo32), _mm512_sllv_epi64(_mm512_srli_epi64(v32, 32), me));
        *n = _mm512_add_epi64(me, _mm512_srli_epi64(n32, 32));
}

#endif

/* The literals s[0..c) (at most 14 bits each) and a flush. Four a
 * store: 56 bits and the 7 left over fit the 64-bit writer; the pairs
 * are joined first, so the shift chain is per four. */
static inline void put_lits(struct bw *w, const uint8_t *s, size_t c, const uint32_t *lt)
{
        while (c >= 4) {
                uint32_t e0 = lt[s[0]], e1 = lt[s[1]], e2 = lt[s[2]], e3 = lt[s[3]];
                unsigned n01 = (e0 >> 16) + (e1 >> 16), n23 = (e2 >> 16) + (e3 >> 16);
                uint64_t v01 = (e0 & 0xffffu) | (uint64_t)(e1 & 0xffffu) << (e0 >> 16);
                uint64_t v23 = (e2 & 0xffffu) | (uint64_t)(e3 & 0xffffu) << (e2 >> 16);

                bw_put(w, v01 | v23 << n01, n01 + n23);
                bw_flush(w);
                s += 4;
                c -= 4;
        }
        while (c > 0) {
                uint32_t e = lt[s[0]];

                bw_put(w, e & 0xffffu, e >> 16);
                s++;
                c--;
        }
        bw_flush(w);
}

/* The match of token t (len > 0): length code, extra bits, distance. */
static inline void put_match(struct bw *w, const struct tok *t, const struct dyn *d, const uint64_t *mbits,
                             const unsigned *mnbits)
{
        unsigned ls = len_sym[t->len];

        bw_put(w, d->lcode[257 + ls], d->llen[257 + ls]);
        bw_put(w, (uint64_t)(t->len - len_base[ls]), len_extra[ls]);
        bw_put(w, mbits[t->cand], mnbits[t->cand]);
        bw_flush(w);
}

/* The block's tokens over its bytes s (literals coded by lt: code |
 * length << 16; matches by d and the candidates' distance bits). */
static void write_tokens(struct bw *wout, const struct block_stats *bs, const struct dyn *d, const uint8_t *s,
                         const uint32_t *lt, const uint64_t *mbits, const unsigned *mnbits)
{
        struct bw wl = *wout; /* in locals: see write_dynamic */

        for (size_t k = 0; k < bs->ntok; k++) {
                const struct tok *t = &bs->tok[k];

                put_lits(&wl, s, t->lits, lt);
                s += t->lits;
                if (t->len) {
                        put_match(&wl, t, d, mbits, mnbits);
                        s += t->len;
                }
        }
        *wout = wl;
}

#if defined(RUNS_AVX512)
/* write_tokens with AVX-512 VBMI (cpu_avx512vbmi) for literal spans of
 * 16 and more: up to 64 literals a step (a masked load, whole fours),
 * each one's code low and high byte and length looked up in byte tables
 * (lut256), joined four to a 64-bit value (join4), each value put and
 * flushed as put_lits puts four: the same bits (test_exr_runs and
 * render_pipeline test_baseline_isa compare). The rest as write_tokens. */
__attribute__((target("avx512f,avx512bw,avx512vbmi"))) static void
write_tokens_vbmi(struct bw *wout, const struct block_stats *bs, const struct dyn *d, const uint8_t *s,
                  const uint32_t *lt, const uint64_t *mbits, const unsigned *mnbits)
{
        uint8_t tabs[3][256];
        __m512i tlo[4], thi[4], tln[4];
        struct bw wl = *wout;

        for (unsigned b = 0; b < 256; b++) {
                tabs[0][b] = (uint8_t)d->lcode[b];
                tabs[1][b] = (uint8_t)(d->lcode[b] >> 8);
                tabs[2][b] = d->llen[b];
        }
        for (int q = 0; q < 4; q++) {
                tlo[q] = _mm512_loadu_si512((const void *)(tabs[0] + 64 * q));
                thi[q] = _mm512_loadu_si512((const void *)(tabs[1] + 64 * q));
                tln[q] = _mm512_loadu_si512((const void *)(tabs[2] + 64 * q));
        }
        for (size_t k = 0; k < bs->ntok; k++) {
                const struct tok *t = &bs->tok[k];
                size_t c = t->lits;

                while (c >= 16) {
                        size_t m = c >= 64 ? 64 : c & ~(size_t)3;
                        __mmask64 km = m == 64 ? ~(__mmask64)0 : ((__mmask64)1 << m) - 1;
                        __m512i x = _mm512_maskz_loadu_epi8(km, (const void *)s);
                        __m512i cl = lut256(tlo, x), ch = lut256(thi, x), ln = lut256(tln, x);
                        uint64_t vv[16], nn[16];

                        for (int hf = 0; hf < 2; hf++) {
                                __m256i l8 = hf ? _mm512_extracti64x4_epi64(cl, 1) : _mm512_castsi512_si256(cl);
                                __m256i h8 = hf ? _mm512_extracti64x4_epi64(ch, 1) : _mm512_castsi512_si256(ch);
                                __m256i n8 = hf ? _mm512_extracti64x4_epi64(ln, 1) : _mm512_castsi512_si256(ln);
                                __m512i code16 = _mm512_or_si512(_mm512_cvtepu8_epi16(l8),
                                                                 _mm512_slli_epi16(_mm512_cvtepu8_epi16(h8), 8));
                                __m512i v, n;

                                join4(code16, _mm512_cvtepu8_epi16(n8), &v, &n);
                                _mm512_storeu_si512((void *)(vv + 8 * hf), v);
                                _mm512_storeu_si512((void *)(nn + 8 * hf), n);
                        }
                        for (size_t q = 0; q < m / 4; q++) {
                                bw_put(&wl, vv[q], (unsigned)nn[q]);
                                bw_flush(&wl);
                        }
                        s += m;
                        c -= m;
                }
                put_lits(&wl, s, c, lt);
                s += c;
                if (t->len) {
                        put_match(&wl, t, d, mbits, mnbits);
                        s += t->len;
                }
        }
        *wout = wl;
}
#endif

static void write_dynamic(struct bw *wout, const struct block_stats *bs, const struct dyn *d,
                          const uint8_t *in, size_t start, bool final)
{
        /* the writer in locals: its stores through p could alias *wout,
         * which would keep acc, n and p in memory */
        struct bw wl = *wout, *w = &wl;
        uint32_t lt[256];
        uint64_t mbits[NCAND];
        unsigned mnbits[NCAND];

        bw_put(w, final ? 1u : 0u, 1);
        bw_put(w, 2, 2);
        bw_put(w, d->hlit - 257, 5);
        bw_put(w, d->hdist - 1, 5);
        bw_put(w, d->hclen - 4, 4);
        bw_flush(w);
        for (unsigned k = 0; k < d->hclen; k++) {
                bw_put(w, d->plen[pre_order[k]], 3);
                if (k % 4 == 3)
                        bw_flush(w);
        }
        bw_flush(w);
        for (unsigned k = 0; k < d->nitems; k++) {
                unsigned sym = d->items[k] & 31u;

                bw_put(w, d->pcode[sym], d->plen[sym]);
                bw_put(w, (uint64_t)(d->items[k] >> 5), pre_extra_bits[sym]);
                bw_flush(w);
        }
        for (unsigned b = 0; b < 256; b++)
                lt[b] = d->lcode[b] | (uint32_t)d->llen[b] << 16;
        for (unsigned c = 0; c < NCAND; c++) {
                unsigned ds = bs->cd->sym[c];
                size_t dist = bs->cd->d[c];

                mbits[c] = 0;
                mnbits[c] = 0;
                if (c < bs->cd->n && dist) {
                        mbits[c] = d->dcode[ds] | (uint64_t)(dist - dist_base[ds]) << d->dlen[ds];
                        mnbits[c] = d->dlen[ds] + dist_extra[ds];
                }
        }
#if defined(RUNS_AVX512)
        if (cpu_avx512vbmi())
                write_tokens_vbmi(w, bs, d, in + start, lt, mbits, mnbits);
        else
#endif
                write_tokens(w, bs, d, in + start, lt, mbits, mnbits);
        bw_put(w, d->lcode[256], d->llen[256]);
        bw_flush(w);
        *wout = wl;
}

/* The second pass of a block (docs/render.md "Encoding, seventh
 * round"): where the first (runs, the caller's distances, 16 bytes and
 * more) left few literals (nlit < len / 4) that cost something (at least
 * len / 100 bytes by the first plan's code), the short distances' masks
 * are made, and where they start matches of SHORT_MIN bytes not covered
 * by a first-pass candidate's equal bytes at >= 0.0015 len positions
 * (counted in every SHORT_SAMPLE-th word: the periodic residuals of
 * smooth shading, e.g. 82 82 82 81 repeated), the block is parsed again
 * with every candidate; its plan replaces the first's (true) where it
 * estimates fewer bits. Measured: brdfd-bench's rendered grey sphere
 * goes from 1.15x to 1.045x ISA-L level 1's bytes (the pass kept in 38 of
 * its 128 blocks); on render-bench's image it runs in 1 block of 128. */
static bool short_pass(struct exr_runs *r, const uint8_t *in, size_t start, size_t len, const struct cands *cd,
                       size_t nlit, const struct block_stats *bs, const struct dyn *d, struct block_stats *bs2,
                       struct dyn *d2)
{
        uint64_t lbits = 0;
        size_t sc = 0, nw = (len + 63) / 64;

        if (4 * nlit >= len)
                return false;
        for (unsigned q = 0; q < 256; q++)
                lbits += (uint64_t)bs->lit[q] * d->llen[q];
        if (100 * lbits < 8 * (uint64_t)len)
                return false;
        /* every SHORT_SAMPLE-th word: the short distances' starts of
         * SHORT_MIN (4) equal bytes inside the word where no first-pass
         * candidate's byte is equal */
        for (size_t w = 0; w < nw; w += SHORT_SAMPLE) {
                uint64_t o = 0, lg = 0;
                size_t base = start + 64 * w, cnt = len - 64 * w > 64 ? 64 : len - 64 * w;

                for (unsigned c = cd->nlong; c < cd->n; c++) {
                        uint64_t m = base >= cd->d[c] ? eq_word(in, base, cnt, cd->d[c]) : 0;

                        m &= m >> 1;
                        o |= m & (m >> 2);
                }
                for (unsigned c = 0; c < cd->nlong; c++)
                        lg |= r->e[c][w];
                sc += (size_t)__builtin_popcountll(o & ~lg);
        }
        sc *= SHORT_SAMPLE;
        if (2000 * sc < 3 * len)
                return false;
        masks(r, in, start, len, cd, cd->nlong, cd->n, SHORT_MIN);
        memset(bs2, 0, sizeof(*bs2));
        bs2->cd = cd;
        (void)parse(r, r->tok[1], in, start, len, cd->n, bs2);
        plan_dynamic(bs2, d2);
        return d2->bits < d->bits;
}

/* Stored blocks of in[start, end): header bits, byte alignment, LEN/NLEN. */
static uint64_t stored_bits(size_t len)
{
        size_t pieces = len / 65535 + (len % 65535 != 0);

        return (uint64_t)pieces * (3 + 7 + 32) + 8 * (uint64_t)len;
}

static void write_stored(struct bw *w, const uint8_t *in, size_t start, size_t end, bool final)
{
        while (start < end) {
                size_t m = end - start > 65535 ? 65535 : end - start;
                bool last = final && start + m == end;

                bw_put(w, last ? 1u : 0u, 1);
                bw_put(w, 0, 2);
                bw_flush(w);
                if (w->n) { /* to the next byte (its bits are already stored) */
                        w->p++;
                        w->acc = 0;
                        w->n = 0;
                }
                w->p[0] = (uint8_t)(m & 0xff);
                w->p[1] = (uint8_t)(m >> 8);
                w->p[2] = (uint8_t)(~m & 0xff);
                w->p[3] = (uint8_t)((~m >> 8) & 0xff);
                memcpy(w->p + 4, in + start, m);
                w->p += 4 + m;
                start += m;
        }
}

static size_t runs_deflate(struct exr_runs *r, const uint8_t *in, size_t n, size_t half, const size_t *dist,
                           unsigned ndist, const uint32_t *adler32, uint8_t *out, size_t cap)
{
        struct cands cd = { .d = { 1 }, .n = 1 };
        struct bw w;
        struct block_stats bs, bs2;
        struct dyn d, d2;
        size_t bounds[4], nb = 0, used, need;
        uint32_t adler;

        if (n == 0 || cap < 2 + 4 + 1)
                return 0;
        /* The most a stream can take: 14 bits a literal, a stored block's
         * 5 bytes or a dynamic block's header (at most about 600 bytes)
         * per block, 8 bytes for the last 8-byte store. */
        need = n / 4 * 7 + 7 + (n / RUNS_BLOCK + 3) * 1024;
        if (r->bufcap < need) {
                free(r->buf);
                r->bufcap = 0;
                r->buf = malloc(need);
                if (!r->buf)
                        return 0;
                r->bufcap = need;
        }
        pthread_once(&tables_once, tables_init);
        for (unsigned k = 0; k < ndist && k < EXR_RUNS_MAX_DIST; k++) {
                bool dup = dist[k] <= 1 || dist[k] > RUNS_WINDOW;

                for (unsigned c = 0; c < cd.n; c++)
                        dup = dup || cd.d[c] == dist[k];
                if (!dup)
                        cd.d[cd.n++] = dist[k];
        }
        cd.nlong = cd.n;
        for (unsigned k = 2; k < 2 + NSHORT; k++) {
                bool dup = false;

                for (unsigned c = 0; c < cd.n; c++)
                        dup = dup || cd.d[c] == k;
                if (!dup)
                        cd.d[cd.n++] = k;
        }
        for (unsigned c = 0; c < cd.n; c++) {
                cd.sym[c] = dist_sym((unsigned)cd.d[c]);
        }

        bounds[nb++] = 0;
        if (half > 0 && half < n)
                bounds[nb++] = half;
        bounds[nb++] = n;
        w.acc = 0;
        w.n = 0;
        w.p = r->buf + 2;
        r->buf[0] = 0x78; /* deflate, 32 KiB window */
        r->buf[1] = 0x01; /* fastest, no dictionary; 0x7801 % 31 == 0 */
        for (size_t p = 0; p + 1 < nb; p++) {
                for (size_t s0 = bounds[p]; s0 < bounds[p + 1];) {
                        size_t e0 = bounds[p + 1] - s0 > RUNS_BLOCK ? s0 + RUNS_BLOCK : bounds[p + 1];
                        bool final = e0 == n;
                        size_t nlit;

                        memset(&bs, 0, sizeof(bs));
                        bs.cd = &cd;
                        memset(r->any, 0, sizeof(r->any));
                        masks(r, in, s0, e0 - s0, &cd, 0, cd.nlong, RUNS_MIN);
                        nlit = parse(r, r->tok[0], in, s0, e0 - s0, cd.nlong, &bs);
                        plan_dynamic(&bs, &d);
                        if (cd.n > cd.nlong && short_pass(r, in, s0, e0 - s0, &cd, nlit, &bs, &d, &bs2, &d2)) {
                                bs = bs2;
                                d = d2;
                        }
                        /* the estimate from the sampled counts decides */
                        if (d.bits < stored_bits(e0 - s0))
                                write_dynamic(&w, &bs, &d, in, s0, final);
                        else
                                write_stored(&w, in, s0, e0, final);
                        s0 = e0;
                        /* no stream fits once this much is written */
                        if ((size_t)(w.p - r->buf) + 4 > cap)
                                return 0;
                }
        }
        if (w.n) { /* the last partial byte (already stored by bw_flush) */
                w.p++;
                w.n = 0;
        }
        used = (size_t)(w.p - r->buf);
        if (used + 4 > cap)
                return 0;
        adler = adler32 ? *adler32 : isal_adler32(1, in, n);
        w.p[0] = (uint8_t)(adler >> 24);
        w.p[1] = (uint8_t)(adler >> 16);
        w.p[2] = (uint8_t)(adler >> 8);
        w.p[3] = (uint8_t)adler;
        memcpy(out, r->buf, used + 4);
        return used + 4;
}

/* The stream buffer is kept for the next call up to this size (a chunk of
 * up to about 590 KB of input); a larger one goes back after the call. */
#define RUNS_KEEP_MAX ((size_t)1 << 20)

size_t exr_runs_deflate(struct exr_runs *r, const uint8_t *in, size_t n, size_t half, const size_t *dist,
                        unsigned ndist, const uint32_t *adler32, uint8_t *out, size_t cap)
{
        size_t got;

        if (!r)
                return 0;
        got = runs_deflate(r, in, n, half, dist, ndist, adler32, out, cap);
        if (r->bufcap > RUNS_KEEP_MAX) {
                free(r->buf);
                r->buf = NULL;
                r->bufcap = 0;
        }
        return got;
}
