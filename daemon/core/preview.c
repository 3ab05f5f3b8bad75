/* Fast PNG previews: preview.h. The PNG is built by hand (signature,
 * IHDR, one IDAT, IEND; CRCs and deflate from zlib) because libpng's
 * simplified writer has no compression level and its full API costs a
 * setjmp per image for nothing we need. */
#include "preview.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <zlib.h>

/* Index: the float's bits >> LUT_SHIFT over [0, 1]; 1.0f is 0x3f800000. */
#define LUT_SHIFT 13
#define LUT_N ((0x3f800000u >> LUT_SHIFT) + 1)

static uint8_t lut[LUT_N];
static pthread_once_t lut_once = PTHREAD_ONCE_INIT;

static float srgb_oetf(float x)
{
        return x <= 0.0031308f ? 12.92f * x : 1.055f * powf(x, 1.0f / 2.4f) - 0.055f;
}

static void lut_init(void)
{
        for (uint32_t i = 0; i < LUT_N; i++) {
                /* the middle of the bucket */
                uint32_t bits = (i << LUT_SHIFT) + (1u << (LUT_SHIFT - 1));
                float x, y;

                memcpy(&x, &bits, sizeof(x));
                if (x > 1.0f)
                        x = 1.0f;
                y = srgb_oetf(x);
                lut[i] = y >= 1.0f ? 255 : (uint8_t)lrintf(y * 255.0f);
        }
        lut[0] = 0;
}

static inline uint8_t srgb8(float x)
{
        uint32_t bits;

        if (!(x > 0.0f)) /* also NaN */
                return 0;
        if (x >= 1.0f)
                return 255;
        memcpy(&bits, &x, sizeof(bits));
        return lut[bits >> LUT_SHIFT];
}

uint8_t preview_srgb8(float x)
{
        pthread_once(&lut_once, lut_init);
        return srgb8(x);
}

uint64_t preview_png_bound(uint32_t width, uint32_t height)
{
        uint64_t raw = ((uint64_t)width * 3 + 1) * height;

        /* compressBound() for any level and strategy, plus signature (8),
         * IHDR (25), IDAT framing (12), IEND (12) */
        return raw + (raw >> 12) + (raw >> 14) + (raw >> 25) + 13 + 8 + 25 + 12 + 12;
}

static void put32(uint8_t *p, uint32_t v)
{
        p[0] = (uint8_t)(v >> 24);
        p[1] = (uint8_t)(v >> 16);
        p[2] = (uint8_t)(v >> 8);
        p[3] = (uint8_t)v;
}

/* Chunk at p: length, type, data (already in place after the type), CRC. */
static size_t finish_chunk(uint8_t *p, const char type[4], uint32_t len)
{
        put32(p, len);
        memcpy(p + 4, type, 4);
        put32(p + 8 + len, (uint32_t)crc32(0, p + 4, len + 4));
        return 12 + (size_t)len;
}

int preview_png_encode(const struct image *img, int level, void **ret_buf, size_t *ret_len,
                       struct core_error *err)
{
        static const uint8_t sig[8] = { 0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n' };
        const float *src;
        uint32_t w, h;
        size_t stride, raw_len, cap, off;
        uint8_t *raw = NULL, *out = NULL;
        z_stream zs;
        int zr;

        if (!img || img->width == 0 || img->height == 0 || !img->layers[IMAGE_LAYER_BEAUTY] ||
            img->width > (1u << 24) || img->height > (1u << 24))
                return core_error_set(err, -EINVAL, "preview: empty or oversized image");
        if (level < 0 || level > 9)
                return core_error_set(err, -EINVAL, "preview: zlib level %d not in 0..9", level);
        pthread_once(&lut_once, lut_init);
        w = img->width;
        h = img->height;
        src = img->layers[IMAGE_LAYER_BEAUTY];
        stride = (size_t)w * 3 + 1;
        raw_len = stride * h;
        cap = (size_t)preview_png_bound(w, h);
        raw = malloc(raw_len);
        out = malloc(cap);
        if (!raw || !out) {
                free(raw);
                free(out);
                return core_error_set(err, -ENOMEM, "preview: out of memory for %ux%u", w, h);
        }
        /* Rows with filter Sub (1): each byte minus the one 3 to its left. */
        for (uint32_t y = 0; y < h; y++) {
                uint8_t *row = raw + y * stride;
                const float *px = src + (size_t)y * w * 4;
                uint8_t prev[3] = { 0, 0, 0 };

                row[0] = 1;
                for (uint32_t x = 0; x < w; x++)
                        for (unsigned c = 0; c < 3; c++) {
                                uint8_t v = srgb8(px[4 * x + c]);

                                row[1 + 3 * x + c] = (uint8_t)(v - prev[c]);
                                prev[c] = v;
                        }
        }
        memcpy(out, sig, 8);
        off = 8;
        put32(out + off + 8, w);
        put32(out + off + 12, h);
        out[off + 16] = 8; /* bit depth */
        out[off + 17] = 2; /* colour type RGB */
        out[off + 18] = 0;
        out[off + 19] = 0;
        out[off + 20] = 0;
        off += finish_chunk(out + off, "IHDR", 13);
        memset(&zs, 0, sizeof(zs));
        zr = deflateInit2(&zs, level, Z_DEFLATED, 15, 8, Z_RLE);
        if (zr != Z_OK) {
                free(raw);
                free(out);
                return core_error_set(err, -ENOMEM, "preview: deflateInit2 failed (%d)", zr);
        }
        zs.next_in = raw;
        zs.avail_in = (uInt)raw_len;
        zs.next_out = out + off + 8;
        zs.avail_out = (uInt)(cap - off - 8 - 4 - 12);
        zr = deflate(&zs, Z_FINISH);
        deflateEnd(&zs);
        free(raw);
        if (zr != Z_STREAM_END) {
                free(out);
                return core_error_set(err, -EIO, "preview: deflate did not finish (%d)", zr);
        }
        off += finish_chunk(out + off, "IDAT", (uint32_t)zs.total_out);
        off += finish_chunk(out + off, "IEND", 0);
        *ret_buf = out;
        *ret_len = off;
        return 0;
}
