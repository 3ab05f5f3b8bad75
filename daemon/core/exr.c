/* OpenEXR writer on OpenEXRCore: one scanline part, every image layer as
 * channels, written through a custom write_fn into a growable memory
 * buffer (files and fds are written from that buffer, so the same bytes go
 * everywhere and a failed encode never leaves a partial file). */
#include "exr.h"

#include <errno.h>
#include <float.h>
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <pthread.h>
#include <stdatomic.h>
#include <sys/mman.h>
#include <unistd.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#include <isa-l/igzip_lib.h>
#include <libdeflate.h>
#include <openexr.h>
#include <zlib.h>
#define IMATH_HALF_NO_LOOKUP_TABLE /* only float->half is used: no table symbol needed */
#include <Imath/half.h>

#include "atomicfile.h"
#include "cpu.h"
#include "exr_deflate.h"
#include "hugebuf.h"

static const char *const compression_names[EXR_OUT_COMPRESSION_COUNT] = {
        "none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a", "dwaa", "dwab",
};

/* Our enum mirrors OpenEXR's; the table keeps the mapping explicit. */
static const exr_compression_t compression_map[EXR_OUT_COMPRESSION_COUNT] = {
        EXR_COMPRESSION_NONE, EXR_COMPRESSION_RLE, EXR_COMPRESSION_ZIPS,
        EXR_COMPRESSION_ZIP, EXR_COMPRESSION_PIZ, EXR_COMPRESSION_PXR24,
        EXR_COMPRESSION_B44, EXR_COMPRESSION_B44A, EXR_COMPRESSION_DWAA,
        EXR_COMPRESSION_DWAB,
};

/* Largest finite half: values beyond become +-inf when converted. */
#define BRDFD_HALF_MAX 65504.0f

void exr_write_options_default(struct exr_write_options *opts)
{
        memset(opts, 0, sizeof(*opts));
        opts->pixel = EXR_OUT_FLOAT;
        opts->compression = EXR_OUT_COMPRESSION_ZIP;
}

const char *exr_deflate_name(enum exr_deflate_impl d)
{
        switch (d) {
        case EXR_DEFLATE_AUTO: return "auto";
        case EXR_DEFLATE_ISAL: return "isa-l";
        case EXR_DEFLATE_LIBDEFLATE: return "libdeflate";
        case EXR_DEFLATE_ZLIB: return "zlib";
        case EXR_DEFLATE_ISAL_SAMPLED: return "isa-l-sampled";
        case EXR_DEFLATE_RUNS: return "runs";
        }
        return "unknown";
}

const char *exr_out_compression_name(enum exr_out_compression c)
{
        return (unsigned)c < EXR_OUT_COMPRESSION_COUNT ? compression_names[c] : "unknown";
}

uint64_t exr_half_clamped_count(const struct image *img)
{
        uint64_t n = 0;

        for (int l = 0; l < IMAGE_LAYER_COUNT; l++) {
                const float *p = img->layers[l];
                size_t count = (size_t)img->width * img->height * image_layer_channels((enum image_layer)l);

                for (size_t i = 0; p && i < count; i++)
                        n += fabsf(p[i]) > BRDFD_HALF_MAX && isfinite(p[i]);
        }
        return n;
}

bool exr_out_compression_supported(enum exr_out_compression c)
{
#if OPENEXR_VERSION_MAJOR > 3 || (OPENEXR_VERSION_MAJOR == 3 && OPENEXR_VERSION_MINOR >= 2)
        return (unsigned)c < EXR_OUT_COMPRESSION_COUNT;
#else
        return (unsigned)c < EXR_OUT_COMPRESSION_COUNT && c != EXR_OUT_COMPRESSION_DWAA &&
               c != EXR_OUT_COMPRESSION_DWAB;
#endif
}

int exr_out_compression_from_name(const char *name, enum exr_out_compression *ret)
{
        for (unsigned i = 0; name && i < EXR_OUT_COMPRESSION_COUNT; i++) {
                if (strcmp(name, compression_names[i]) == 0) {
                        *ret = (enum exr_out_compression)i;
                        return 0;
                }
        }
        return -EINVAL;
}

/* --- memory stream ----------------------------------------------------------- */

struct membuf {
        unsigned char *data;
        size_t len, cap;
        bool kept;                    /* data is a hugebuf of capacity cap */
        bool external;                /* data is the caller's (exr_encode_into): never grown or freed */
        int failed;                   /* -ENOMEM from a write */
        char msg[CORE_ERROR_MSG_MAX]; /* last OpenEXR error message */
};

/* pwrite semantics: OpenEXR seeks back to fill the chunk offset table. */
static int64_t mem_write(exr_const_context_t ctxt, void *userdata, const void *buf,
                         uint64_t sz, uint64_t offset, exr_stream_error_func_ptr_t error_cb)
{
        struct membuf *m = userdata;
        size_t end;

        if (__builtin_add_overflow((size_t)offset, (size_t)sz, &end))
                goto fail;
        if (end > m->cap && m->external) {
                m->failed = -ENOSPC;
                return error_cb(ctxt, EXR_ERR_OUT_OF_MEMORY, "file larger than the %zu byte buffer", m->cap);
        }
        if (end > m->cap) {
                size_t cap = m->cap ? m->cap : 65536;
                unsigned char *d;

                while (cap < end)
                        cap *= 2;
                d = realloc(m->data, cap);
                if (!d)
                        goto fail;
                m->data = d;
                m->cap = cap;
                m->kept = false; /* no longer hugebuf's: freed, not kept */
        }
        /* A write past the end leaves a gap (the chunk table is written
         * last): zero it, so no byte of the file is uninitialized. */
        if (offset > m->len)
                memset(m->data + m->len, 0, (size_t)offset - m->len);
        memcpy(m->data + offset, buf, sz);
        if (end > m->len)
                m->len = end;
        return (int64_t)sz;
fail:
        m->failed = -ENOMEM;
        return error_cb(ctxt, EXR_ERR_OUT_OF_MEMORY, "out of memory for %zu bytes", (size_t)sz);
}

/* Reserves what the file will take uncompressed (pixels + per-chunk
 * headers + offset table + header room), so an uncompressed image is
 * written with no reallocation and its pages are touched once. With
 * keep (exr_encode_buffer), a buffer of 2 MiB and more comes from the
 * kept huge-page buffers (hugebuf.h) and goes back there on
 * exr_buffer_release: the next file of that size is written into pages
 * that are mapped and backed already (on this VM a fresh 16.8 MB
 * buffer whose pages had been free for a second cost 12-34 ms of
 * refaults, against 3 ms for the whole float/none encode). */
size_t exr_encode_bound(const struct image *img, const struct exr_write_options *o)
{
        size_t chans = 0, bytes;

        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++)
                chans += img->layers[l] ? image_layer_channels(l) : 0;
        if (__builtin_mul_overflow((size_t)img->width * img->height, chans * (o->pixel == EXR_OUT_HALF ? 2 : 4), &bytes))
                return 0;
        bytes += (size_t)img->height * 16 + 65536 + 64 * o->attr_count;
        for (size_t i = 0; i < o->attr_count; i++)
                bytes += o->attrs[i].kind == EXR_HDR_STRING ? strlen(o->attrs[i].s) : 0;
        return bytes;
}

static int membuf_reserve(struct membuf *m, const struct image *img, const struct exr_write_options *o, bool keep)
{
        size_t bytes = exr_encode_bound(img, o);

        if (bytes == 0)
                return -ENOMEM;
        if (m->external)
                return 0;
        if (keep && bytes >= HUGEBUF_MIN) {
                m->data = hugebuf_alloc(bytes, &m->cap);
                m->kept = m->data != NULL;
                return m->data ? 0 : -ENOMEM;
        }
        /* On transparent huge pages where the kernel allows (2 MiB
         * aligned, madvise'd): a fresh 16.8 MB buffer is then 9 page
         * faults instead of 4100, which in the daemon (the buffer is
         * freed by the reply path, so glibc maps a new one each time)
         * cost more than the encoding itself. free() releases it. */
        if (bytes >= ((size_t)2 << 20)) {
                size_t rounded = (bytes + ((size_t)2 << 20) - 1) & ~(((size_t)2 << 20) - 1);
                void *p;

                if (posix_memalign(&p, (size_t)2 << 20, rounded) != 0)
                        return -ENOMEM;
                madvise(p, rounded, MADV_HUGEPAGE); /* a hint: failure is harmless */
                m->data = p;
                m->cap = rounded;
                return 0;
        }
        m->data = malloc(bytes);
        if (!m->data)
                return -ENOMEM;
        m->cap = bytes;
        return 0;
}

static void membuf_free(struct membuf *m)
{
        if (m->external)
                ;
        else if (m->kept)
                hugebuf_free(m->data, m->cap);
        else
                free(m->data);
        m->data = NULL;
}

/* Gives back what a compressed file did not use (a few MB at most). */
static void membuf_trim(struct membuf *m)
{
        unsigned char *d;

        if (m->external || m->len == 0 || m->cap - m->len < 65536)
                return;
        d = realloc(m->data, m->len);
        if (d) {
                m->data = d;
                m->cap = m->len;
        }
}

static void on_exr_error(exr_const_context_t ctxt, exr_result_t code, const char *msg)
{
        void *ud = NULL;

        if (exr_get_user_data(ctxt, &ud) == EXR_ERR_SUCCESS && ud)
                snprintf(((struct membuf *)ud)->msg, sizeof(((struct membuf *)ud)->msg),
                         "%s", msg);
}

/* --- validation ------------------------------------------------------------------ */

static int check_options(const struct image *img, const struct exr_write_options *o,
                         struct core_error *err)
{
        if (!img || !img->layers[IMAGE_LAYER_BEAUTY])
                return core_error_set(err, -EINVAL, "image: missing beauty layer");
        if (img->width == 0 || img->height == 0 || img->width > INT32_MAX ||
            img->height > INT32_MAX ||
            (uint64_t)img->x0 + img->width > img->full_width ||
            (uint64_t)img->y0 + img->height > img->full_height)
                return core_error_set(err, -EINVAL, "image: data window %ux%u+%u+%u outside %ux%u",
                                      img->width, img->height, img->x0, img->y0,
                                      img->full_width, img->full_height);
        if (o->pixel != EXR_OUT_HALF && o->pixel != EXR_OUT_FLOAT)
                return core_error_set(err, -EINVAL, "exr.pixel: unknown type %d", (int)o->pixel);
        if ((unsigned)o->compression >= EXR_OUT_COMPRESSION_COUNT)
                return core_error_set(err, -EINVAL, "exr.compression: unknown %d",
                                      (int)o->compression);
        /* OpenEXRCore 3.1 has no DWA encoder in C (EXR_ERR_FEATURE_NOT_IMPLEMENTED):
         * refuse up front instead of failing after the header. */
        if (!exr_out_compression_supported(o->compression))
                return core_error_set(err, -ENOTSUP, "exr.compression: %s is not implemented by OpenEXRCore %s",
                                      compression_names[o->compression], OPENEXR_VERSION_STRING);
        if (o->deflate != EXR_DEFLATE_AUTO && o->deflate != EXR_DEFLATE_ISAL && o->deflate != EXR_DEFLATE_LIBDEFLATE &&
            o->deflate != EXR_DEFLATE_ZLIB && o->deflate != EXR_DEFLATE_ISAL_SAMPLED && o->deflate != EXR_DEFLATE_RUNS)
                return core_error_set(err, -EINVAL, "exr.deflate: unknown %d", (int)o->deflate);
        {
                int max = o->deflate == EXR_DEFLATE_ZLIB ? 9 : o->deflate == EXR_DEFLATE_ISAL ? ISAL_DEF_MAX_LEVEL :
                          o->deflate == EXR_DEFLATE_ISAL_SAMPLED || o->deflate == EXR_DEFLATE_RUNS ||
                                          o->deflate == EXR_DEFLATE_AUTO
                                  ? 0
                                  : 12;

                if (o->level < 0 || o->level > max)
                        return core_error_set(err, -EINVAL, "exr.level: %d outside 0..%d for %s", o->level, max,
                                              exr_deflate_name(o->deflate));
        }
        if (o->attr_count > EXR_MAX_ATTRS || (o->attr_count && !o->attrs))
                return core_error_set(err, -EINVAL, "exr.attrs: %zu attributes (max %d)",
                                      o->attr_count, EXR_MAX_ATTRS);
        for (size_t i = 0; i < o->attr_count; i++) {
                const struct exr_header_attr *a = &o->attrs[i];
                size_t n = a->name ? strnlen(a->name, EXR_ATTR_NAME_MAX + 1) : 0;

                if (n == 0 || n > EXR_ATTR_NAME_MAX)
                        return core_error_set(err, -EINVAL, "exr.attrs[%zu].name: empty or too long", i);
                if (a->kind == EXR_HDR_STRING && !a->s)
                        return core_error_set(err, -EINVAL, "exr.attrs[%zu].s: NULL", i);
                if (a->kind == EXR_HDR_DOUBLE && !isfinite(a->d))
                        return core_error_set(err, -EINVAL, "exr.attrs[%zu].d: not finite", i);
                if (a->kind > EXR_HDR_DOUBLE)
                        return core_error_set(err, -EINVAL, "exr.attrs[%zu].kind: unknown", i);
        }
        return 0;
}

/* --- header ------------------------------------------------------------------------ */

static int exr_fail(struct core_error *err, const struct membuf *m, exr_result_t rv,
                    const char *what)
{
        int code = rv == EXR_ERR_OUT_OF_MEMORY || m->failed ? -ENOMEM : -EIO;

        return core_error_set(err, code, "exr: %s: %s%s%s", what, exr_get_error_code_as_string(rv),
                              m->msg[0] ? ": " : "", m->msg);
}

static int define_header(exr_context_t ctx, const struct image *img,
                         const struct exr_write_options *o, const struct membuf *m,
                         struct core_error *err)
{
        exr_attr_box2i_t disp, data;
        exr_attr_v2f_t swc = { .x = 0.0f, .y = 0.0f };
        exr_pixel_type_t pt = o->pixel == EXR_OUT_HALF ? EXR_PIXEL_HALF : EXR_PIXEL_FLOAT;
        exr_result_t rv;
        int part;

        disp.min.x = 0;
        disp.min.y = 0;
        disp.max.x = (int32_t)img->full_width - 1;
        disp.max.y = (int32_t)img->full_height - 1;
        data.min.x = (int32_t)img->x0;
        data.min.y = (int32_t)img->y0;
        data.max.x = (int32_t)(img->x0 + img->width) - 1;
        data.max.y = (int32_t)(img->y0 + img->height) - 1;
        rv = exr_add_part(ctx, NULL, EXR_STORAGE_SCANLINE, &part);
        if (rv == EXR_ERR_SUCCESS)
                rv = exr_initialize_required_attr(ctx, part, &disp, &data, 1.0f, &swc, 1.0f,
                                                  EXR_LINEORDER_INCREASING_Y,
                                                  compression_map[o->compression]);
        /* For OpenEXRCore's own deflate (EXR_DEFLATE_ZLIB): zlib level 4
         * instead of OpenEXRCore 3.1's default (zlib's 6): measured on the
         * 1024x1024 benchmark beauty image, half/zip encodes 4.7x faster
         * for a 4.6 % larger file (docs/render.md); pixels are the same
         * (lossless). Our compress_fn (libdeflate) ignores it. */
        if (rv == EXR_ERR_SUCCESS && o->deflate == EXR_DEFLATE_ZLIB &&
            (o->compression == EXR_OUT_COMPRESSION_ZIP || o->compression == EXR_OUT_COMPRESSION_ZIPS))
                rv = exr_set_zip_compression_level(ctx, part, o->level ? o->level : EXR_ZIP_LEVEL);
        if (rv != EXR_ERR_SUCCESS)
                return exr_fail(err, m, rv, "header");
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                if (!img->layers[l])
                        continue;
                for (unsigned c = 0; c < image_layer_channels(l); c++) {
                        /* Depth and normals are data, not colour: linear for lossy codecs. */
                        exr_perceptual_treatment_t pc = l >= IMAGE_LAYER_NORMAL ?
                                EXR_PERCEPTUALLY_LINEAR : EXR_PERCEPTUALLY_LOGARITHMIC;

                        rv = exr_add_channel(ctx, part, image_channel_name(l, c), pt, pc, 1, 1);
                        if (rv != EXR_ERR_SUCCESS)
                                return exr_fail(err, m, rv, image_channel_name(l, c));
                }
        }
        for (size_t i = 0; i < o->attr_count; i++) {
                const struct exr_header_attr *a = &o->attrs[i];

                if (a->kind == EXR_HDR_STRING)
                        rv = exr_attr_set_string(ctx, part, a->name, a->s);
                else if (a->kind == EXR_HDR_INT)
                        rv = exr_attr_set_int(ctx, part, a->name, a->i);
                else
                        rv = exr_attr_set_double(ctx, part, a->name, a->d);
                if (rv != EXR_ERR_SUCCESS) {
                        exr_fail(err, m, rv, "attribute");
                        return core_error_prefix(err, "exr.attrs[%zu] (%s)", i, a->name);
                }
        }
        rv = exr_write_header(ctx);
        return rv == EXR_ERR_SUCCESS ? 0 : exr_fail(err, m, rv, "write header");
}

/* --- pixels ------------------------------------------------------------------------- */

/* Source pointer of a channel by its EXR name (the file sorts channels by
 * name, so the pipeline's order is not ours). */
static const float *channel_source(const struct image *img, const char *name, unsigned *stride)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                if (!img->layers[l])
                        continue;
                for (unsigned c = 0; c < image_layer_channels(l); c++) {
                        if (strcmp(image_channel_name(l, c), name) == 0) {
                                *stride = image_layer_channels(l);
                                return img->layers[l] + c;
                        }
                }
        }
        return NULL;
}

/* --- packing -------------------------------------------------------------------------- */

/* Our own convert_and_pack_fn for the encode pipeline. OpenEXRCore's
 * generic packer goes value by value through a type switch for
 * interleaved sources; ours transposes a line of one channel at a time
 * (the source line is in L1), and for half output clamps to +-BRDFD_HALF_MAX
 * (so no value becomes inf in the file) and converts 8 values per
 * instruction with F16C where the CPU has it. The conversion is Imath's
 * imath_float_to_half (the one OpenEXR uses: round to nearest even, with
 * denormals) or the F16C instruction with the same rounding, which gives
 * the same bits (tested over a sample of all float bit patterns). */

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define EXR_HAVE_F16C_PATH 1

__attribute__((target("avx,f16c"))) static void floats_to_half_f16c(const float *src, uint16_t *dst, size_t n)
{
        size_t i = 0;

        for (; i + 8 <= n; i += 8)
                _mm_storeu_si128((__m128i *)(void *)(dst + i),
                                 _mm256_cvtps_ph(_mm256_loadu_ps(src + i), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC));
        for (; i < n; i++)
                dst[i] = imath_float_to_half(src[i]);
}

/* Clamps to +-BRDFD_HALF_MAX (NaN gives -max, as clamp_half) and
 * converts 8 pixels of 4 interleaved floats at a time: the four channels
 * of one RGBA-like layer go to dst[0..3] (channel k of the source pixel
 * to dst[k]). Lanes: v_k holds pixels k and k + 4; a 4x4 transpose per
 * 128-bit lane gives channel k of pixels 0..7 in order. */
__attribute__((target("avx,f16c"))) static uint64_t pack4_half_f16c(const float *src, size_t w, uint16_t *const dst[4])
{
        const __m256 lo = _mm256_set1_ps(-BRDFD_HALF_MAX), hi = _mm256_set1_ps(BRDFD_HALF_MAX);
        const __m256 absmask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
        const __m256 inf = _mm256_set1_ps(INFINITY);
        uint64_t clamped = 0;
        size_t x = 0;

        for (; x + 8 <= w; x += 8) {
                const float *p = src + 4 * x;
                /* 16 KiB ahead (a 1024-wide row): the render's streaming
                 * stores leave the beauty in memory, and the packing
                 * waited on its loads (docs/render.md "Encoding, eighth
                 * round"); a prefetch never faults past the image's end */
                _mm_prefetch((const char *)(const void *)(p + 4096), _MM_HINT_T0);
                _mm_prefetch((const char *)(const void *)(p + 4112), _MM_HINT_T0);
                __m256 r0 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p)), _mm_loadu_ps(p + 16), 1);
                __m256 r1 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p + 4)), _mm_loadu_ps(p + 20), 1);
                __m256 r2 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p + 8)), _mm_loadu_ps(p + 24), 1);
                __m256 r3 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p + 12)), _mm_loadu_ps(p + 28), 1);
                __m256 t0 = _mm256_unpacklo_ps(r0, r1), t1 = _mm256_unpackhi_ps(r0, r1);
                __m256 t2 = _mm256_unpacklo_ps(r2, r3), t3 = _mm256_unpackhi_ps(r2, r3);
                __m256 c[4];

                c[0] = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0));
                c[1] = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2));
                c[2] = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0));
                c[3] = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
                for (int k = 0; k < 4; k++) {
                        /* max(v, lo) is v > lo ? v : lo (NaN: lo); min(v, hi) is v < hi ? v : hi */
                        __m256 v = _mm256_min_ps(_mm256_max_ps(c[k], lo), hi);
                        /* finite beyond +-max (ordered compares: NaN is neither) */
                        __m256 a = _mm256_and_ps(c[k], absmask);

                        clamped += (uint64_t)__builtin_popcount((unsigned)_mm256_movemask_ps(
                                _mm256_and_ps(_mm256_cmp_ps(a, hi, _CMP_GT_OQ), _mm256_cmp_ps(a, inf, _CMP_LT_OQ))));
                        _mm_storeu_si128((__m128i *)(void *)(dst[k] + x),
                                         _mm256_cvtps_ph(v, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC));
                }
        }
        for (; x < w; x++) {
                for (int k = 0; k < 4; k++) {
                        float v = src[4 * x + (size_t)k];

                        clamped += fabsf(v) > BRDFD_HALF_MAX && fabsf(v) < INFINITY;
                        v = v > -BRDFD_HALF_MAX ? v : -BRDFD_HALF_MAX;
                        dst[k][x] = imath_float_to_half(v < BRDFD_HALF_MAX ? v : BRDFD_HALF_MAX);
                }
        }
        return clamped;
}

#endif

void exr_floats_to_half(const float *src, uint16_t *dst, size_t n)
{
#ifdef EXR_HAVE_F16C_PATH
        if (cpu_f16c()) {
                floats_to_half_f16c(src, dst, n);
                return;
        }
#endif
        for (size_t i = 0; i < n; i++)
                dst[i] = imath_float_to_half(src[i]);
}

/* fminf(fmaxf(v, -max), max) without the libm calls GCC keeps for them
 * (their NaN rules): comparisons become maxss/minss. NaN gives -max,
 * as fmaxf did. */
static inline float clamp_half(float v)
{
        v = v > -BRDFD_HALF_MAX ? v : -BRDFD_HALF_MAX;
        return v < BRDFD_HALF_MAX ? v : BRDFD_HALF_MAX;
}

/* Lines of up to this many values are converted through a stack buffer;
 * wider images go in pieces. */
#define PACK_SPAN 1024

/* Half channels taken 4 at a time from one layer of 4 interleaved
 * floats (the beauty layer's R, G, B, A: in the file A, B, G, R, maybe
 * with other layers' channels between): group[c] = -1 for a channel
 * packed on its own, else c is the group's channel 0 and member[c][k]
 * the pipeline index of source channel k; skip[c] for channels 1..3. */
#define PACK_MAX_CHANNELS 64

struct pack_groups {
        int8_t lead[PACK_MAX_CHANNELS];      /* 1: packs the group at member[c] */
        int8_t skip[PACK_MAX_CHANNELS];      /* 1: packed by its group's lead */
        int8_t member[PACK_MAX_CHANNELS][4];
};

#ifdef EXR_HAVE_F16C_PATH
static void find_pack_groups(const exr_encode_pipeline_t *pipe, struct pack_groups *g)
{
        int n = pipe->channel_count;

        memset(g, 0, sizeof(*g));
        for (int c = 0; c < n; c++) {
                const exr_coding_channel_info_t *a = &pipe->channels[c];
                int found = 1;

                if (a->bytes_per_element != 2 || a->user_pixel_stride != 4 * (int32_t)sizeof(float) || g->skip[c])
                        continue;
                g->member[c][0] = (int8_t)c;
                for (int k = 1; k < 4; k++) {
                        for (int d = 0; d < n; d++) {
                                const exr_coding_channel_info_t *b = &pipe->channels[d];

                                if (d != c && b->bytes_per_element == 2 && b->user_pixel_stride == a->user_pixel_stride &&
                                    b->user_line_stride == a->user_line_stride && b->width == a->width &&
                                    b->encode_from_ptr == a->encode_from_ptr + (size_t)k * sizeof(float)) {
                                        g->member[c][k] = (int8_t)d;
                                        found++;
                                        break;
                                }
                        }
                }
                if (found == 4) {
                        g->lead[c] = 1;
                        for (int k = 1; k < 4; k++)
                                g->skip[g->member[c][k]] = 1;
                }
        }
}
#endif

/* What a pipeline's encoding_user_data points at: our ZIP compressor
 * (NULL: OpenEXRCore's codec) and the half values this pipeline's packer
 * clamped (exr_write_options.half_clamped). */
struct zipper;
struct coder {
        struct zipper *zip;
        uint64_t clamped;
        /* ISA-L level 0: the Huffman table of this encode (sampled from
         * the image, sample_table), or NULL for ISA-L's default table */
        const struct isal_hufftables *table;
        /* not NULL: the pipeline only samples (hist_compress) */
        struct isal_huff_histogram *hist;
};

static exr_result_t pack_chunk(exr_encode_pipeline_t *pipe)
{
        struct coder *cd = pipe->encoding_user_data;
        uint64_t clamped = 0;
        uint8_t *out = pipe->packed_buffer;
        size_t offset[PACK_MAX_CHANNELS + 1];
        struct pack_groups g;
        bool grouped = false;

#ifdef EXR_HAVE_F16C_PATH
        /* Every channel's offset in a packed line, for the grouped path. */
        if (pipe->channel_count <= PACK_MAX_CHANNELS && cpu_f16c()) {
                offset[0] = 0;
                for (int c = 0; c < pipe->channel_count; c++)
                        offset[c + 1] = offset[c] + (size_t)pipe->channels[c].width * pipe->channels[c].bytes_per_element;
                find_pack_groups(pipe, &g);
                for (int c = 0; c < pipe->channel_count; c++)
                        grouped = grouped || g.lead[c];
        }
#endif
        for (int32_t y = 0; y < pipe->chunk.height; y++) {
                uint8_t *line_out = out;

                for (int c = 0; c < pipe->channel_count; c++) {
                        const exr_coding_channel_info_t *ch = &pipe->channels[c];
                        const uint8_t *line = ch->encode_from_ptr + (size_t)y * (size_t)ch->user_line_stride;
                        size_t stride = (size_t)ch->user_pixel_stride / sizeof(float), w = (size_t)ch->width;

#ifdef EXR_HAVE_F16C_PATH
                        if (grouped && g.skip[c]) {
                                out += w * 2;
                                continue;
                        }
                        if (grouped && g.lead[c]) {
                                uint16_t *dst[4];

                                for (int k = 0; k < 4; k++)
                                        dst[k] = (uint16_t *)(void *)(line_out + offset[g.member[c][k]]);
                                clamped += pack4_half_f16c((const float *)(const void *)line, w, dst);
                                out += w * 2;
                                continue;
                        }
#else
                        (void)line_out;
                        (void)offset;
                        (void)g;
                        (void)grouped;
#endif

                        if (ch->bytes_per_element == 4) {
                                const float *src = (const float *)(const void *)line;
                                float *dst = (float *)(void *)out;

                                for (size_t x = 0; x < w; x++)
                                        dst[x] = src[x * stride];
                                out += w * 4;
                                continue;
                        }
                        for (size_t x0 = 0; x0 < w; x0 += PACK_SPAN) {
                                float tmp[PACK_SPAN];
                                size_t n = w - x0 < PACK_SPAN ? w - x0 : PACK_SPAN;
                                const float *src = (const float *)(const void *)line + x0 * stride;

                                for (size_t x = 0; x < n; x++) {
                                        float v = src[x * stride];

                                        clamped += fabsf(v) > BRDFD_HALF_MAX && fabsf(v) < INFINITY;
                                        tmp[x] = clamp_half(v);
                                }
                                exr_floats_to_half(tmp, (uint16_t *)(void *)(out + 2 * x0), n);
                        }
                        out += w * 2;
                }
        }
        pipe->packed_bytes = (uint64_t)(out - (uint8_t *)pipe->packed_buffer);
        if (cd)
                cd->clamped += clamped;
        return EXR_ERR_SUCCESS;
}

/* --- ZIP/ZIPS through libdeflate --------------------------------------------------- */

/* OpenEXRCore 3.1's ZIP compressor (internal_zip.c) reorders the packed
 * bytes (those at even offsets, then those at odd offsets), replaces
 * each byte after the first by its difference to the previous one plus
 * 128, and deflates the result with zlib's compress2, a byte at a time
 * in scalar loops; a chunk whose stream would be larger than the packed
 * bytes is stored as they are. Ours (the compress_fn of every ZIP/ZIPS
 * pipeline unless EXR_DEFLATE_ZLIB) does the same two steps 16 bytes
 * per instruction and deflates with libdeflate into the zlib format
 * (RFC 1950, what OpenEXR's reader inflates with zlib's uncompress): the
 * decoded bytes, hence the pixels, are the same; the stream is another
 * (libdeflate's parser). A stream that is not smaller than the packed
 * bytes is stored raw (OpenEXRCore stores raw only when larger, and its
 * reader takes a chunk of exactly the packed size as raw). */

struct zipper {
        enum exr_deflate_impl impl;           /* EXR_DEFLATE_ISAL, _LIBDEFLATE or _RUNS */
        struct libdeflate_compressor *c;      /* libdeflate */
        struct exr_runs *runs;                /* EXR_DEFLATE_RUNS (exr_deflate.c) */
        int isal_level;                       /* ISA-L: 0..ISAL_DEF_MAX_LEVEL */
        struct isal_zstream *isal;            /* ISA-L's stream (82 KB: not on the stack) */
        uint8_t *isal_buf;                    /* ISA-L's hash tables for levels >= 1 */
        uint32_t isal_buf_size;
        uint8_t *scratch;
        size_t cap;
        int level;                            /* resolved level (cache key, with impl) */
};

/* The head of ISA-L's level buffer that holds its hash table: the
 * level's required size (igzip_lib.h: 4 KiB for the tables before the
 * hash plus the hash) and 4 KiB of margin (those tables are 4.7 KB in
 * ISA-L 2.30's igzip_level_buf_structs.h). ISA-L resets only the part of
 * the hash its input's size selects (hash_mask shrinks for inputs under
 * 2x the table), but its level-1 body reads past that part (memcheck:
 * conditional jumps on isal_buf's uninitialised bytes in
 * icf_body_lazyhash1_fillgreedy_greedy), so the bytes of a chunk
 * depended on what the buffer held: the same image deflated to other
 * valid bytes from one encode to the next (render_pipeline's "other
 * bytes than the first encode", 7 runs in 12). Zeroed before each
 * chunk (24 KiB at level 1: about 1 us, against tens of us per chunk),
 * each chunk's bytes depend on the chunk alone. */
_Static_assert(ISAL_DEF_LVL1_REQ + 4096 <= ISAL_DEF_LVL1_DEFAULT && ISAL_DEF_LVL2_REQ + 4096 <= ISAL_DEF_LVL2_DEFAULT &&
                       ISAL_DEF_LVL3_REQ + 4096 <= ISAL_DEF_LVL3_DEFAULT,
               "the zeroed head fits the level buffer isal_level_buf_size allocates");

static uint32_t isal_level_reset_size(int level)
{
        switch (level) {
        case 1: return ISAL_DEF_LVL1_REQ + 4096;
        case 2: return ISAL_DEF_LVL2_REQ + 4096;
        case 3: return ISAL_DEF_LVL3_REQ + 4096;
        default: return 0;
        }
}

/* ISA-L's recommended working memory per level (igzip_lib.h). */
static uint32_t isal_level_buf_size(int level)
{
        switch (level) {
        case 1: return ISAL_DEF_LVL1_DEFAULT;
        case 2: return ISAL_DEF_LVL2_DEFAULT;
        case 3: return ISAL_DEF_LVL3_DEFAULT;
        default: return 0;
        }
}

static int zipper_init(struct zipper *z, enum exr_deflate_impl impl, int level)
{
        memset(z, 0, sizeof(*z));
        z->impl = impl;
        if (impl == EXR_DEFLATE_LIBDEFLATE) {
                z->level = level;
                z->c = libdeflate_alloc_compressor(z->level);
                return z->c ? 0 : -ENOMEM;
        }
        if (impl == EXR_DEFLATE_RUNS) {
                z->runs = exr_runs_new();
                return z->runs ? 0 : -ENOMEM;
        }
        z->isal_level = level;
        z->level = z->isal_level;
        z->isal = malloc(sizeof(*z->isal));
        if (!z->isal)
                return -ENOMEM;
        z->isal_buf_size = isal_level_buf_size(z->isal_level);
        if (z->isal_buf_size) {
                z->isal_buf = malloc(z->isal_buf_size);
                if (!z->isal_buf)
                        return -ENOMEM;
        }
        return 0;
}

static void zipper_free(struct zipper *z)
{
        if (z->c)
                libdeflate_free_compressor(z->c);
        exr_runs_free(z->runs);
        free(z->isal);
        free(z->isal_buf);
        free(z->scratch);
        memset(z, 0, sizeof(*z));
}

/* Compressors kept between encodes: the ISA-L stream (82 KB), its level
 * buffer (276 KB at level 1, 340 KB at most), libdeflate's compressor
 * (201 KB at level 1, 656 KB at levels 2-9; those of levels 10-12 take
 * 8.6 MB and are not kept), our deflate's state (exr_deflate.c: 230 KB
 * of tokens and masks and a stream buffer of up to 1 MiB, 1.75x the
 * chunk) and the reorder scratch (one chunk's packed
 * bytes) would otherwise be allocated and freed by every encoder thread
 * of every encode. At most EXR_ZIPPER_CACHE of them are kept, each with
 * a scratch of at most EXR_ZIPPER_SCRATCH_MAX bytes (a larger one is
 * freed when the zipper is given back): at most 8 x (476 KB + 2 MiB),
 * about 20.6 MB, with ours (8 x (656 KB + 1 MiB), 13.4 MB, with
 * libdeflate; 8 x (82 + 340 KB + 1 MiB) for ISA-L); the daemon's 2 encoder threads on a 1024-wide
 * float image keep 2 x (82 + 276 + 256) KB, about 1.2 MB (ISA-L), on a
 * half one 2 x (476 + 230 + 128) KB (ours; the second token array is
 * touched only by blocks that take the second pass).
 * Nothing of a zipper's state reaches the next chunk (the ISA-L stream is
 * zeroed per chunk, libdeflate's compressor and ours keep no history, the
 * scratch is written before it is read), so the bytes of a file do not depend on
 * which zipper encoded which chunk. */
#define EXR_ZIPPER_CACHE 8
#define EXR_ZIPPER_SCRATCH_MAX ((size_t)1 << 20)

static pthread_mutex_t zipper_cache_lock = PTHREAD_MUTEX_INITIALIZER;
static struct zipper zipper_cache[EXR_ZIPPER_CACHE];
static unsigned zipper_cache_n;

static int zipper_get(struct zipper *z, enum exr_deflate_impl impl, int level)
{
        int want = level; /* resolved: libdeflate 1..12, ISA-L 0..3 */

        pthread_mutex_lock(&zipper_cache_lock);
        for (unsigned k = 0; k < zipper_cache_n; k++) {
                if (zipper_cache[k].impl == impl && zipper_cache[k].level == want) {
                        *z = zipper_cache[k];
                        zipper_cache[k] = zipper_cache[--zipper_cache_n];
                        memset(&zipper_cache[zipper_cache_n], 0, sizeof(*z));
                        pthread_mutex_unlock(&zipper_cache_lock);
                        return 0;
                }
        }
        pthread_mutex_unlock(&zipper_cache_lock);
        if (zipper_init(z, impl, level) < 0) {
                zipper_free(z);
                return -ENOMEM;
        }
        return 0;
}

/* Gives z back to the cache (or frees it when the cache is full). */
static void zipper_put(struct zipper *z)
{
        if ((!z->c && !z->isal && !z->runs) || /* never set up (or set up failed half way) */
            (z->impl == EXR_DEFLATE_LIBDEFLATE && z->level >= 10)) { /* 8.6 MB: not kept */
                zipper_free(z);
                return;
        }
        if (z->cap > EXR_ZIPPER_SCRATCH_MAX) {
                free(z->scratch);
                z->scratch = NULL;
                z->cap = 0;
        }
        pthread_mutex_lock(&zipper_cache_lock);
        if (zipper_cache_n < EXR_ZIPPER_CACHE) {
                zipper_cache[zipper_cache_n++] = *z;
                memset(z, 0, sizeof(*z));
        }
        pthread_mutex_unlock(&zipper_cache_lock);
        zipper_free(z); /* nothing when it went to the cache */
}

/* At exit: the cache is freed, so leak checkers see no reachable blocks. */
__attribute__((destructor)) static void zipper_cache_release(void)
{
        pthread_mutex_lock(&zipper_cache_lock);
        while (zipper_cache_n > 0)
                zipper_free(&zipper_cache[--zipper_cache_n]);
        pthread_mutex_unlock(&zipper_cache_lock);
}

/* Deflates in[0..n) as one zlib stream (RFC 1950) into out[0..cap):
 * its size, or 0 when it does not fit. */
static size_t zipper_deflate(struct zipper *z, const uint8_t *in, size_t n, uint8_t *out, size_t cap,
                             const struct isal_hufftables *table, const size_t *dist, unsigned ndist,
                             uint32_t adler)
{
        struct isal_zstream *s = z->isal;

        if (z->impl == EXR_DEFLATE_LIBDEFLATE)
                return libdeflate_zlib_compress(z->c, in, n, out, cap);
        if (z->impl == EXR_DEFLATE_RUNS) /* writes nothing past out + cap */
                return exr_runs_deflate(z->runs, in, n, (n + 1) / 2, dist, ndist, &adler, out, cap);
        if (n > UINT32_MAX || cap > UINT32_MAX)
                return 0; /* a chunk of 4 GiB: raw */
        /* isal_deflate_stateless_init leaves parts of the stream's
         * internal state as they were, which ISA-L then reads (valgrind:
         * "uninitialised value", created by a stream on the stack) but
         * whose values do not reach the output. Zeroing the whole stream
         * for every chunk (82 KB, in L2) makes that explicit: each chunk's
         * stream depends on the chunk alone. (ISA-L's bytes still vary
         * from one encode to the next, for a reason not found: see
         * docs/render.md "Output"; the pixels never do.) */
        memset(s, 0, sizeof(*s));
        if (z->isal_buf)
                memset(z->isal_buf, 0, isal_level_reset_size(z->isal_level));
        isal_deflate_stateless_init(s);
        s->level = (uint32_t)z->isal_level;
        s->level_buf = z->isal_buf;
        s->level_buf_size = z->isal_buf_size;
        if (z->isal_level == 0 && table)
                s->hufftables = (struct isal_hufftables *)(uintptr_t)table; /* read only */
        s->gzip_flag = IGZIP_ZLIB;
        s->flush = NO_FLUSH;
        s->end_of_stream = 1;
        s->next_in = (uint8_t *)(uintptr_t)in; /* ISA-L's API is not const; it only reads */
        s->avail_in = (uint32_t)n;
        s->next_out = out;
        s->avail_out = (uint32_t)cap;
        /* STATELESS_OVERFLOW when the stream does not fit; anything else
         * but COMP_OK would be a bad setup: raw either way. */
        return isal_deflate_stateless(s) == COMP_OK && s->avail_in == 0 ? s->total_out : 0;
}

/* Adler-32 (RFC 1950) of a byte stream fed 16 bytes at a time from SSE2
 * registers (and single bytes): zip_reorder_predict computes the
 * checksum of what it writes, so our deflate need not read the chunk
 * again for it. Per 16-byte vector v: s1 += sum(v) and s2 += 16 s1 +
 * sum((16 - i) v[i]); folded into the scalar (a, b) mod 65521 every
 * ADL_FOLD vectors (lane sums stay below 2^32: 2040 x 1024^2 / 2). */
#define ADL_MOD 65521u
#define ADL_FOLD 1024

struct adl {
        uint32_t a, b;
#if defined(__SSE2__)
        __m128i v1, v2, vp; /* sum of bytes, weighted sums, sum of the earlier vectors' v1 */
        unsigned cnt;
#endif
};

static void adl_init(struct adl *s)
{
        memset(s, 0, sizeof(*s));
        s->a = 1;
}

#if defined(__SSE2__)
static uint64_t hsum32(__m128i v)
{
        uint32_t x[4];

        _mm_storeu_si128((__m128i *)(void *)x, v);
        return (uint64_t)x[0] + x[1] + x[2] + x[3];
}

static void adl_fold(struct adl *s)
{
        uint64_t n = 16 * (uint64_t)s->cnt;

        s->b = (uint32_t)((s->b + n * s->a + 16 * hsum32(s->vp) + hsum32(s->v2)) % ADL_MOD);
        s->a = (uint32_t)((s->a + hsum32(s->v1)) % ADL_MOD);
        s->v1 = s->v2 = s->vp = _mm_setzero_si128();
        s->cnt = 0;
}

static inline void adl_add16(struct adl *s, __m128i v)
{
        const __m128i z = _mm_setzero_si128();
        const __m128i wlo = _mm_setr_epi16(16, 15, 14, 13, 12, 11, 10, 9), whi = _mm_setr_epi16(8, 7, 6, 5, 4, 3, 2, 1);

        s->vp = _mm_add_epi32(s->vp, s->v1);
        s->v1 = _mm_add_epi32(s->v1, _mm_sad_epu8(v, z));
        s->v2 = _mm_add_epi32(s->v2, _mm_add_epi32(_mm_madd_epi16(_mm_unpacklo_epi8(v, z), wlo),
                                                   _mm_madd_epi16(_mm_unpackhi_epi8(v, z), whi)));
        if (++s->cnt == ADL_FOLD)
                adl_fold(s);
}
#endif

static inline void adl_add1(struct adl *s, uint8_t c)
{
#if defined(__SSE2__)
        if (s->cnt)
                adl_fold(s);
#endif
        s->a = (s->a + c) % ADL_MOD;
        s->b = (s->b + s->a) % ADL_MOD;
}

static uint32_t adl_value(struct adl *s)
{
#if defined(__SSE2__)
        if (s->cnt)
                adl_fold(s);
#endif
        return s->b << 16 | s->a;
}

#if defined(__x86_64__) && defined(__GNUC__)
#define EXR_HAVE_VBMI_PATH 1
/* Sums of a 64-bit-lane vector. */
__attribute__((target("avx512f,avx512bw,avx512vbmi"))) static uint64_t hsum64_512(__m512i v)
{
        return (uint64_t)_mm512_reduce_add_epi64(v);
}

/* zip_reorder_predict's loop, 128 bytes of raw a step with AVX-512 VBMI
 * (cpu_avx512vbmi): vpermt2b takes the even (odd) bytes of two vectors
 * and shifts each plane's vector by one byte with the last byte of the
 * step before; Adler-32 of each plane as in the SSE2 loop with 64 lanes
 * (s2 += 64 s1 + sum((64 - i) v[i]): vpmaddubsw, vpmaddwd), folded into
 * s->a, s->b every ADL_FOLD vectors and at the end. Does the steps of
 * raw[0..n) while 128 bytes remain, with plo/phi the bytes before t1[0]
 * and t2[0]; returns the bytes done. Same bytes and sums as the SSE2
 * and scalar loops (render_pipeline test_baseline_isa). */
__attribute__((target("avx512f,avx512bw,avx512vbmi"))) static size_t
reorder_predict_vbmi(const uint8_t *raw, uint8_t *t1, uint8_t *t2, size_t n, uint8_t plo, uint8_t phi,
                     struct adl *s1, struct adl *s2)
{
        const __m512i even = _mm512_set_epi8(126, 124, 122, 120, 118, 116, 114, 112, 110, 108, 106, 104, 102, 100, 98,
                                             96, 94, 92, 90, 88, 86, 84, 82, 80, 78, 76, 74, 72, 70, 68, 66, 64, 62, 60,
                                             58, 56, 54, 52, 50, 48, 46, 44, 42, 40, 38, 36, 34, 32, 30, 28, 26, 24, 22,
                                             20, 18, 16, 14, 12, 10, 8, 6, 4, 2, 0);
        const __m512i one = _mm512_set1_epi8(1);
        const __m512i odd = _mm512_add_epi8(even, one);
        /* byte j: 63 + j (j = 0: the last step's byte 63, else this step's j - 1) */
        const __m512i prev = _mm512_add_epi8(_mm512_set_epi8(63, 62, 61, 60, 59, 58, 57, 56, 55, 54, 53, 52, 51, 50,
                                                             49, 48, 47, 46, 45, 44, 43, 42, 41, 40, 39, 38, 37, 36,
                                                             35, 34, 33, 32, 31, 30, 29, 28, 27, 26, 25, 24, 23, 22,
                                                             21, 20, 19, 18, 17, 16, 15, 14, 13, 12, 11, 10, 9, 8, 7,
                                                             6, 5, 4, 3, 2, 1, 0),
                                            _mm512_set1_epi8(63));
        const __m512i weights = _mm512_set_epi8(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
                                                22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39,
                                                40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57,
                                                58, 59, 60, 61, 62, 63, 64);
        const __m512i ones16 = _mm512_set1_epi16(1), bias = _mm512_set1_epi8((char)0x80), z = _mm512_setzero_si512();
        __m512i last_l = _mm512_set1_epi8((char)plo), last_h = _mm512_set1_epi8((char)phi);
        __m512i v1[2], v2[2], vp[2];
        struct adl *s[2] = { s1, s2 };
        size_t i = 0;
        unsigned cnt = 0;

        for (int k = 0; k < 2; k++)
                v1[k] = v2[k] = vp[k] = z;
        for (; i + 128 <= n; i += 128) {
                __m512i a = _mm512_loadu_si512((const void *)(raw + i));
                __m512i b = _mm512_loadu_si512((const void *)(raw + i + 64));
                __m512i l = _mm512_permutex2var_epi8(a, even, b), hh = _mm512_permutex2var_epi8(a, odd, b);
                __m512i o[2];

                o[0] = _mm512_add_epi8(_mm512_sub_epi8(l, _mm512_permutex2var_epi8(last_l, prev, l)), bias);
                o[1] = _mm512_add_epi8(_mm512_sub_epi8(hh, _mm512_permutex2var_epi8(last_h, prev, hh)), bias);
                _mm512_storeu_si512((void *)(t1 + i / 2), o[0]);
                _mm512_storeu_si512((void *)(t2 + i / 2), o[1]);
                for (int k = 0; k < 2; k++) {
                        vp[k] = _mm512_add_epi64(vp[k], v1[k]);
                        v1[k] = _mm512_add_epi64(v1[k], _mm512_sad_epu8(o[k], z));
                        v2[k] = _mm512_add_epi32(v2[k], _mm512_madd_epi16(_mm512_maddubs_epi16(o[k], weights), ones16));
                }
                last_l = l;
                last_h = hh;
                if (++cnt == ADL_FOLD || i + 256 > n) {
                        for (int k = 0; k < 2; k++) {
                                uint32_t w2[16];
                                uint64_t sv2 = 0;

                                _mm512_storeu_si512((void *)w2, v2[k]);
                                for (int q = 0; q < 16; q++)
                                        sv2 += w2[q];
                                s[k]->b = (uint32_t)((s[k]->b + 64 * (uint64_t)cnt * s[k]->a +
                                                      64 * (hsum64_512(vp[k]) % ADL_MOD) + sv2) %
                                                     ADL_MOD);
                                s[k]->a = (uint32_t)((s[k]->a + hsum64_512(v1[k])) % ADL_MOD);
                                v1[k] = v2[k] = vp[k] = z;
                        }
                        cnt = 0;
                }
        }
        return i;
}
#endif

/* t = OpenEXR's reordered and predicted raw[0..n) (n >= 1): the bytes
 * at even offsets (t1), then those at odd offsets (t2), each replaced by
 * its difference to the one before it in that order, plus 128; t[0]
 * stays. One forward pass, 32 bytes of raw a step: the byte before each
 * of t1's 16 comes from the previous step (a byte shift with carry; 128
 * before t1[0], so t[0] comes out as raw[0]), and the one before t2[0]
 * is t1's last original byte, raw[2 (h - 1)]. With AVX-512 VBMI the
 * steps are 128 bytes (reorder_predict_vbmi: a fifth of the SSE2 loop's
 * CPU, docs/render.md "Encoding, eighth round"), then SSE2 and scalar
 * for the rest. Returns the Adler-32 of
 * t[0..n): t1's and t2's, combined (zlib's adler32_combine). */
static uint32_t zip_reorder_predict(const uint8_t *raw, uint8_t *t, size_t n)
{
        size_t h = (n + 1) / 2, i = 0;
        uint8_t *t1 = t, *t2 = t + h;
        uint8_t plo = 128, phi = raw[2 * (h - 1)];
        struct adl s1, s2;

        adl_init(&s1);
        adl_init(&s2);
#if defined(EXR_HAVE_VBMI_PATH)
        if (n >= 128 && cpu_avx512vbmi()) {
                i = reorder_predict_vbmi(raw, t1, t2, n, plo, phi, &s1, &s2);
                plo = raw[i - 2];
                phi = raw[i - 1];
        }
#endif
#if defined(__SSE2__)
        if (n - i >= 32) {
                const __m128i lo = _mm_set1_epi16(0x00ff), bias = _mm_set1_epi8((char)0x80);
                __m128i last_l = _mm_slli_si128(_mm_cvtsi32_si128(plo), 15);
                __m128i last_h = _mm_slli_si128(_mm_cvtsi32_si128(phi), 15);

                for (; i + 32 <= n; i += 32) {
                        __m128i a = _mm_loadu_si128((const __m128i *)(const void *)(raw + i));
                        __m128i b = _mm_loadu_si128((const __m128i *)(const void *)(raw + i + 16));
                        __m128i l = _mm_packus_epi16(_mm_and_si128(a, lo), _mm_and_si128(b, lo));
                        __m128i hh = _mm_packus_epi16(_mm_srli_epi16(a, 8), _mm_srli_epi16(b, 8));
                        __m128i pl = _mm_or_si128(_mm_slli_si128(l, 1), _mm_srli_si128(last_l, 15));
                        __m128i ph = _mm_or_si128(_mm_slli_si128(hh, 1), _mm_srli_si128(last_h, 15));
                        __m128i ol = _mm_add_epi8(_mm_sub_epi8(l, pl), bias), oh = _mm_add_epi8(_mm_sub_epi8(hh, ph), bias);

                        _mm_storeu_si128((__m128i *)(void *)(t1 + i / 2), ol);
                        _mm_storeu_si128((__m128i *)(void *)(t2 + i / 2), oh);
                        adl_add16(&s1, ol);
                        adl_add16(&s2, oh);
                        last_l = l;
                        last_h = hh;
                }
                plo = raw[i - 2];
                phi = raw[i - 1];
        }
#endif
        for (; i + 1 < n; i += 2) {
                t1[i / 2] = (uint8_t)(raw[i] - plo + 128);
                t2[i / 2] = (uint8_t)(raw[i + 1] - phi + 128);
                adl_add1(&s1, t1[i / 2]);
                adl_add1(&s2, t2[i / 2]);
                plo = raw[i];
                phi = raw[i + 1];
        }
        if (i < n) {
                t1[i / 2] = (uint8_t)(raw[i] - plo + 128);
                adl_add1(&s1, t1[i / 2]);
        }
        return (uint32_t)adler32_combine(adl_value(&s1), adl_value(&s2), (z_off_t)(n - h));
}

/* Zeroed bytes after a chunk's input in the scratch buffer: ISA-L's
 * vector loads read past the end of its input (up to a 64-byte load), and
 * what it finds there must not change which matches it tries. */
#define ZIP_INPUT_PAD 64

/* z's scratch for a chunk of n bytes and the zeroed pad after it. */
static int zipper_scratch(struct zipper *z, size_t n)
{
        if (z->cap < n + ZIP_INPUT_PAD) {
                uint8_t *p = realloc(z->scratch, n + ZIP_INPUT_PAD);

                if (!p)
                        return -ENOMEM;
                z->scratch = p;
                z->cap = n + ZIP_INPUT_PAD;
        }
        memset(z->scratch + n, 0, ZIP_INPUT_PAD);
        return 0;
}

static exr_result_t zip_compress(exr_encode_pipeline_t *pipe)
{
        const struct coder *cd = pipe->encoding_user_data;
        struct zipper *z = cd ? cd->zip : NULL;
        size_t n = (size_t)pipe->packed_bytes, got = 0;

        size_t dist[EXR_RUNS_MAX_DIST];
        unsigned ndist = 0;
        uint32_t adler;

        if (!z || (z->impl == EXR_DEFLATE_LIBDEFLATE && !z->c) || (z->impl == EXR_DEFLATE_RUNS && !z->runs))
                return EXR_ERR_INVALID_ARGUMENT;
        if (zipper_scratch(z, n) < 0)
                return EXR_ERR_OUT_OF_MEMORY;
        /* The context's allocator is malloc/free (OpenEXRCore's default):
         * the pipeline keeps this buffer for its next chunk and frees it. */
        if (!pipe->compressed_buffer || pipe->compressed_alloc_size < n) {
                free(pipe->compressed_buffer);
                pipe->compressed_alloc_size = 0;
                pipe->compressed_buffer = malloc(n);
                if (!pipe->compressed_buffer)
                        return EXR_ERR_OUT_OF_MEMORY;
                pipe->compressed_alloc_size = n;
        }
        /* The match distances our deflate tries besides runs (and its
         * own short ones, 2-4): one channel line of a byte plane (the
         * channel before: width values, split in two by the reorder;
         * equal channels, e.g. a grey material's B, G and R, repeat it
         * whole), one scanline (the row above: the lines of every
         * channel; every channel has the file's one pixel type), and for
         * float output 2 (a plane holds two bytes of each value).
         * Measured: docs/render.md "Encoding, sixth round" and "seventh
         * round". */
        if (z->impl == EXR_DEFLATE_RUNS && pipe->channel_count > 0) {
                size_t bpe = (size_t)pipe->channels[0].bytes_per_element;
                size_t line = (size_t)pipe->chunk.width * bpe / 2;

                dist[ndist++] = line;
                dist[ndist++] = line * (size_t)pipe->channel_count;
                if (bpe == 4)
                        dist[ndist++] = 2;
        }
        adler = zip_reorder_predict(pipe->packed_buffer, z->scratch, n);
        if (n > 1)
                got = zipper_deflate(z, z->scratch, n, pipe->compressed_buffer, n - 1, cd->table, dist, ndist, adler);
        if (got == 0) { /* did not fit in fewer bytes: raw */
                memcpy(pipe->compressed_buffer, pipe->packed_buffer, n);
                got = n;
        }
        pipe->compressed_bytes = got;
        return EXR_ERR_SUCCESS;
}

/* The compress_fn of a sampling pipeline (sample_table): the chunk's
 * reordered, predicted bytes go into the histogram (the middle half of
 * each of the two byte planes), nothing is written. */
static exr_result_t hist_compress(exr_encode_pipeline_t *pipe)
{
        const struct coder *cd = pipe->encoding_user_data;
        struct zipper *z = cd->zip;
        size_t n = (size_t)pipe->packed_bytes, half = (n + 1) / 2, q = half / 4;

        if (zipper_scratch(z, n) < 0)
                return EXR_ERR_OUT_OF_MEMORY;
        if (n > INT32_MAX)
                return EXR_ERR_SUCCESS; /* not sampled */
        (void)zip_reorder_predict(pipe->packed_buffer, z->scratch, n);
        if (n < 64) {
                isal_update_histogram(z->scratch, (int)n, cd->hist);
        } else {
                isal_update_histogram(z->scratch + q, (int)(half / 2), cd->hist);
                isal_update_histogram(z->scratch + half + q, (int)((n - half) / 2), cd->hist);
        }
        pipe->compressed_bytes = 0;
        return EXR_ERR_SUCCESS;
}

/* --- chunks ---------------------------------------------------------------------------- */

/* Points the pipeline's channels at the source lines of chunk (first line y). */
static exr_result_t bind_channels(exr_encode_pipeline_t *pipe, const struct image *src, uint32_t y)
{
        for (int c = 0; c < pipe->channel_count; c++) {
                exr_coding_channel_info_t *ch = &pipe->channels[c];
                unsigned stride = 0;
                const float *p = channel_source(src, ch->channel_name, &stride);

                if (!p)
                        return EXR_ERR_INVALID_ARGUMENT;
                ch->user_data_type = EXR_PIXEL_FLOAT;
                ch->user_bytes_per_element = 4;
                ch->user_pixel_stride = (int32_t)(stride * sizeof(float));
                ch->user_line_stride = (int32_t)(stride * sizeof(float) * src->width);
                ch->encode_from_ptr = (const uint8_t *)(p + (size_t)y * src->width * stride);
        }
        return EXR_ERR_SUCCESS;
}

/* Packs (and compresses) chunk ci of src in pipe, set up on first use;
 * zip (not NULL) replaces OpenEXRCore's ZIP compressor by ours.
 * With write false the result stays in pipe->compressed_buffer /
 * compressed_bytes (for the ordered writer); else it is written. */
static exr_result_t encode_chunk(exr_const_context_t ctx, exr_encode_pipeline_t *pipe, bool *inited,
                                 const exr_chunk_info_t *ci, const struct image *src, bool write,
                                 struct coder *cd)
{
        exr_result_t rv = *inited ? exr_encoding_update(ctx, 0, ci, pipe) : exr_encoding_initialize(ctx, 0, ci, pipe);

        if (rv == EXR_ERR_SUCCESS)
                rv = bind_channels(pipe, src, (uint32_t)(ci->start_y - (int32_t)src->y0));
        if (rv == EXR_ERR_SUCCESS && !*inited) {
                rv = exr_encoding_choose_default_routines(ctx, 0, pipe);
                *inited = rv == EXR_ERR_SUCCESS;
        }
        if (rv != EXR_ERR_SUCCESS)
                return rv;
        pipe->convert_and_pack_fn = pack_chunk;
        pipe->encoding_user_data = cd;
        if (cd->zip)
                pipe->compress_fn = cd->hist ? hist_compress : zip_compress;
        if (!write) {
                pipe->yield_until_ready_fn = NULL;
                pipe->write_fn = NULL;
        }
        return exr_encoding_run(ctx, 0, pipe);
}

/* Parallel encoding: workers take chunks from a counter, each with its
 * own pipeline (OpenEXRCore encodes chunk by chunk; packing and
 * compression touch only the pipeline), and hand the encoded bytes to the
 * ordered writer: OpenEXR wants the chunks of an increasing-y file in
 * order, so whoever finishes the next chunk to be written writes it and
 * every finished one after it, under the lock. The file's bytes do not
 * depend on the thread count. */
struct chunk_out {
        void *buf;      /* a copy of a chunk encoded ahead of the writer */
        uint64_t bytes;
        bool done;
};

struct encoder {
        exr_context_t ctx;
        bool ours;                 /* our ZIP compressor (impl, level), else OpenEXRCore's */
        enum exr_deflate_impl impl;
        int level;
        const struct image *src;
        const exr_chunk_info_t *ci;
        struct chunk_out *out;
        uint32_t chunks;
        atomic_uint next;
        pthread_mutex_t lock;
        uint32_t next_write;
        exr_result_t rv;
        uint64_t clamped;          /* half values clamped, summed over the encoders */
        const struct isal_hufftables *table; /* ISA-L level 0: this encode's table */
};

static void write_ready(struct encoder *e)
{
        while (e->next_write < e->chunks && e->out[e->next_write].done) {
                struct chunk_out *o = &e->out[e->next_write];

                if (e->rv == EXR_ERR_SUCCESS)
                        e->rv = exr_write_scanline_chunk(e->ctx, 0, e->ci[e->next_write].start_y, o->buf, o->bytes);
                free(o->buf);
                o->buf = NULL;
                e->next_write++;
        }
}

static void *encoder_main(void *arg)
{
        struct encoder *e = arg;
        exr_encode_pipeline_t pipe = { 0 };
        bool inited = false;
        exr_result_t rv = EXR_ERR_SUCCESS;
        struct zipper zip = { 0 };
        struct coder cd = { .zip = e->ours ? &zip : NULL, .table = e->table };

        if (e->ours && zipper_get(&zip, e->impl, e->level) < 0)
                rv = EXR_ERR_OUT_OF_MEMORY;
        for (;;) {
                uint32_t i = atomic_fetch_add(&e->next, 1);
                void *buf = NULL;
                uint64_t bytes = 0;

                if (i >= e->chunks)
                        break;
                if (rv == EXR_ERR_SUCCESS)
                        rv = encode_chunk(e->ctx, &pipe, &inited, &e->ci[i], e->src, false, &cd);
                if (rv == EXR_ERR_SUCCESS) {
                        buf = pipe.compressed_buffer;
                        bytes = pipe.compressed_bytes;
                }
                pthread_mutex_lock(&e->lock);
                if (rv != EXR_ERR_SUCCESS && e->rv == EXR_ERR_SUCCESS)
                        e->rv = rv;
                if (rv == EXR_ERR_SUCCESS && i == e->next_write) {
                        /* The next chunk of the file: written from the
                         * pipeline's own buffer, which stays with the
                         * pipeline for the next chunk (no buffer per chunk). */
                        if (e->rv == EXR_ERR_SUCCESS)
                                e->rv = exr_write_scanline_chunk(e->ctx, 0, e->ci[i].start_y, buf, bytes);
                        e->next_write++;
                } else {
                        /* Ahead of the writer: a copy of the encoded bytes
                         * (about 19 KB for a half/zip chunk) waits for it. */
                        void *copy = NULL;

                        if (rv == EXR_ERR_SUCCESS) {
                                copy = malloc(bytes ? bytes : 1);
                                if (copy)
                                        memcpy(copy, buf, bytes);
                                else if (e->rv == EXR_ERR_SUCCESS)
                                        e->rv = EXR_ERR_OUT_OF_MEMORY;
                        }
                        e->out[i].buf = copy;
                        e->out[i].bytes = bytes;
                }
                e->out[i].done = true;
                write_ready(e);
                pthread_mutex_unlock(&e->lock);
        }
        if (inited || pipe.channels)
                exr_encoding_destroy(e->ctx, &pipe);
        zipper_put(&zip);
        pthread_mutex_lock(&e->lock);
        e->clamped += cd.clamped;
        pthread_mutex_unlock(&e->lock);
        return NULL;
}

static unsigned online_cpus(void)
{
        long n = sysconf(_SC_NPROCESSORS_ONLN);

        return n > 0 ? (unsigned)n : 1;
}

static exr_result_t write_chunks_parallel(exr_context_t ctx, const struct image *src, exr_chunk_info_t *ci,
                                          uint32_t chunks, unsigned threads, bool ours,
                                          enum exr_deflate_impl impl, int level,
                                          const struct isal_hufftables *table, uint64_t *ret_clamped)
{
        struct encoder e = { .ctx = ctx, .src = src, .ci = ci, .chunks = chunks, .ours = ours,
                             .impl = impl, .level = level, .table = table };
        pthread_t th[EXR_MAX_THREADS];
        unsigned started = 0;

        e.out = calloc(chunks, sizeof(*e.out));
        if (!e.out)
                return EXR_ERR_OUT_OF_MEMORY;
        atomic_init(&e.next, 0);
        pthread_mutex_init(&e.lock, NULL);
        for (unsigned t = 1; t < threads; t++) {
                if (pthread_create(&th[t], NULL, encoder_main, &e) != 0)
                        break; /* fewer encoders, same bytes */
                started = t;
        }
        encoder_main(&e); /* the calling thread encodes too */
        for (unsigned t = 1; t <= started; t++)
                pthread_join(th[t], NULL);
        for (uint32_t i = 0; i < chunks; i++)
                free(e.out[i].buf); /* left only after an error */
        pthread_mutex_destroy(&e.lock);
        free(e.out);
        *ret_clamped = e.clamped;
        return e.rv;
}

/* EXR_DEFLATE_ISAL_SAMPLED. ISA-L level 0 deflates in one pass with a
 * Huffman table given up front; its default table (made for text) costs
 * the benchmark image 18 % more bytes than level 1's per-chunk tables.
 * So a sampled encode first builds one table from a sample of its own
 * image: up to
 * EXR_SAMPLE_CHUNKS chunks evenly spaced (enough for about
 * EXR_SAMPLE_BYTES of packed data), each packed, reordered and predicted
 * as for deflating, the middle half of each byte plane counted
 * (isal_update_histogram). Every chunk is then deflated with that table
 * (written into each chunk's stream, as any dynamic Huffman block): the
 * file's bytes depend on the image alone, not on the thread count.
 * Level 0's parse still loses on large flat areas (the daemon bench's
 * sphere: 19 % more bytes than level 1), so it is not the default;
 * docs/render.md "Encoding, fourth round" has the measured trade. */
#define EXR_SAMPLE_BYTES ((size_t)512 << 10)
#define EXR_SAMPLE_CHUNKS 64
/* Chunks of fewer packed bytes (ZIPS lines, narrow ZIP images) are
 * deflated at level 1 instead: each chunk's stream carries the whole
 * table (codes for every symbol, about 100 bytes), which costs small
 * chunks more than level 1's tables fitted to each chunk (ZIPS of the
 * 72x56 test render with every layer: 1.13x zlib's bytes with the
 * sampled table, within 1.10x at level 1). */
#define EXR_SAMPLE_MIN_CHUNK ((uint64_t)32 << 10)

static exr_result_t sample_table(exr_const_context_t ctx, const struct image *src, const exr_chunk_info_t *ci,
                                 uint32_t chunks, struct isal_hufftables *table)
{
        exr_encode_pipeline_t pipe = { 0 };
        struct isal_huff_histogram *hist = calloc(1, sizeof(*hist));
        struct zipper zip = { 0 };
        struct coder cd = { .zip = &zip, .hist = hist };
        uint64_t per = ci[0].unpacked_size ? ci[0].unpacked_size : 1;
        uint32_t k = (uint32_t)((EXR_SAMPLE_BYTES + per - 1) / per);
        exr_result_t rv = hist ? EXR_ERR_SUCCESS : EXR_ERR_OUT_OF_MEMORY;
        bool inited = false;

        /* a kept compressor for its scratch (the chunk's predicted bytes) */
        if (rv == EXR_ERR_SUCCESS && zipper_get(&zip, EXR_DEFLATE_ISAL, 0) < 0)
                rv = EXR_ERR_OUT_OF_MEMORY;
        if (k > chunks)
                k = chunks;
        if (k > EXR_SAMPLE_CHUNKS)
                k = EXR_SAMPLE_CHUNKS;
        if (k < 1)
                k = 1;
        for (uint32_t j = 0; j < k && rv == EXR_ERR_SUCCESS; j++)
                rv = encode_chunk(ctx, &pipe, &inited, &ci[(uint64_t)(2 * j + 1) * chunks / (2 * k)], src, false, &cd);
        if (inited || pipe.channels)
                exr_encoding_destroy(ctx, &pipe);
        if (rv == EXR_ERR_SUCCESS && isal_create_hufftables(table, hist) != 0)
                rv = EXR_ERR_INVALID_ARGUMENT;
        zipper_put(&zip);
        free(hist);
        return rv;
}

static int write_chunks(exr_context_t ctx, const struct image *src, const struct exr_write_options *o,
                        const struct membuf *m, uint64_t *ret_clamped, struct core_error *err)
{
        exr_encode_pipeline_t pipe = { 0 };
        exr_chunk_info_t *ci;
        exr_result_t rv = EXR_ERR_SUCCESS;
        int32_t lines;
        uint32_t chunks;
        unsigned threads = o->threads ? o->threads : online_cpus();
        bool inited = false;
        /* auto: ours for half output, ISA-L level 1 for float (exr.h) */
        enum exr_deflate_impl want = o->deflate != EXR_DEFLATE_AUTO ? o->deflate :
                                     o->pixel == EXR_OUT_HALF ? EXR_DEFLATE_RUNS : EXR_DEFLATE_ISAL;
        bool ours = want != EXR_DEFLATE_ZLIB && (o->compression == EXR_OUT_COMPRESSION_ZIP ||
                                                             o->compression == EXR_OUT_COMPRESSION_ZIPS);
        struct zipper zip = { 0 };
        struct coder cd = { .zip = ours ? &zip : NULL };
        struct isal_hufftables *table = NULL;
        /* our compressor: ISA-L (sampled: at level 0) or libdeflate, its level resolved */
        enum exr_deflate_impl impl = want == EXR_DEFLATE_ISAL_SAMPLED ? EXR_DEFLATE_ISAL : want;
        int level = want == EXR_DEFLATE_ISAL_SAMPLED || want == EXR_DEFLATE_RUNS ? 0 : o->level ? o->level :
                    impl == EXR_DEFLATE_LIBDEFLATE ? EXR_DEFLATE_LEVEL : EXR_ISAL_LEVEL;

        rv = exr_get_scanlines_per_chunk(ctx, 0, &lines);
        if (rv != EXR_ERR_SUCCESS)
                return exr_fail(err, m, rv, "scanlines per chunk");
        chunks = (src->height + (uint32_t)lines - 1) / (uint32_t)lines;
        ci = calloc(chunks, sizeof(*ci));
        if (!ci)
                return core_error_set(err, -ENOMEM, "exr: out of memory for %u chunks", chunks);
        for (uint32_t i = 0; i < chunks && rv == EXR_ERR_SUCCESS; i++)
                rv = exr_write_scanline_chunk_info(ctx, 0, (int)(src->y0 + i * (uint32_t)lines), &ci[i]);
        if (rv == EXR_ERR_SUCCESS && ours && want == EXR_DEFLATE_ISAL_SAMPLED) {
                if (ci[0].unpacked_size < EXR_SAMPLE_MIN_CHUNK) {
                        level = 1;
                } else {
                        table = malloc(sizeof(*table));
                        rv = table ? sample_table(ctx, src, ci, chunks, table) : EXR_ERR_OUT_OF_MEMORY;
                        cd.table = table;
                }
        }
        if (threads > EXR_MAX_THREADS)
                threads = EXR_MAX_THREADS;
        if (threads > chunks)
                threads = chunks;
        /* Uncompressed chunks cost a transposition and a copy: no threads. */
        if (rv == EXR_ERR_SUCCESS && (threads > 1 && o->compression != EXR_OUT_COMPRESSION_NONE)) {
                rv = write_chunks_parallel(ctx, src, ci, chunks, threads, ours, impl, level, table, ret_clamped);
        } else if (rv == EXR_ERR_SUCCESS) {
                if (ours && zipper_get(&zip, impl, level) < 0)
                        rv = EXR_ERR_OUT_OF_MEMORY;
                for (uint32_t i = 0; i < chunks && rv == EXR_ERR_SUCCESS; i++)
                        rv = encode_chunk(ctx, &pipe, &inited, &ci[i], src, true, &cd);
                if (inited || pipe.channels)
                        exr_encoding_destroy(ctx, &pipe);
                zipper_put(&zip);
                *ret_clamped = cd.clamped;
        }
        free(ci);
        free(table);
        return rv == EXR_ERR_SUCCESS ? 0 : exr_fail(err, m, rv, "pixels");
}

static int encode(const struct image *img, const struct exr_write_options *opts, bool keep, struct membuf *ret,
                  struct core_error *err)
{
        exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
        struct exr_write_options defaults;
        struct membuf m = *ret; /* empty, or the caller's buffer (external) */
        exr_context_t ctx = NULL;
        exr_result_t rv;
        uint64_t clamped = 0;
        int r;

        if (!opts) {
                exr_write_options_default(&defaults);
                opts = &defaults;
        }
        r = check_options(img, opts, err);
        if (r < 0)
                return r;
        r = membuf_reserve(&m, img, opts, keep);
        if (r == 0 && m.external && m.cap < exr_encode_bound(img, opts))
                return core_error_set(err, -ENOSPC, "exr: %ux%u needs up to %zu bytes, the buffer has %zu",
                                      img->width, img->height, exr_encode_bound(img, opts), m.cap);
        if (r < 0)
                return core_error_set(err, r, "exr: out of memory for %ux%u", img->width, img->height);
        init.user_data = &m;
        init.write_fn = mem_write;
        init.error_handler_fn = on_exr_error;
        rv = exr_start_write(&ctx, "memory", EXR_WRITE_FILE_DIRECTLY, &init);
        if (rv != EXR_ERR_SUCCESS) {
                r = exr_fail(err, &m, rv, "start");
                goto out;
        }
        r = define_header(ctx, img, opts, &m, err);
        if (r == 0)
                r = write_chunks(ctx, img, opts, &m, &clamped, err);
        /* exr_finish writes the chunk offset table. */
        rv = exr_finish(&ctx);
        if (r == 0 && rv != EXR_ERR_SUCCESS)
                r = exr_fail(err, &m, rv, "finish");
        if (r == 0 && m.failed)
                r = core_error_set(err, m.failed, m.failed == -ENOSPC ? "exr: file larger than the buffer"
                                                                     : "exr: out of memory");
out:
        if (r < 0) {
                membuf_free(&m);
                return r;
        }
        /* A kept buffer keeps its capacity (it goes back whole); the
         * pages a compressed file did not touch cost no memory. */
        if (!m.kept)
                membuf_trim(&m);
        if (opts->half_clamped)
                *opts->half_clamped = opts->pixel == EXR_OUT_HALF ? clamped : 0;
        *ret = m;
        return 0;
}

int exr_encode(const struct image *img, const struct exr_write_options *opts,
               void **ret_buf, size_t *ret_len, struct core_error *err)
{
        struct membuf m = { 0 };
        int r = encode(img, opts, false, &m, err);

        if (r < 0)
                return r;
        *ret_buf = m.data;
        *ret_len = m.len;
        return 0;
}

int exr_encode_buffer(const struct image *img, const struct exr_write_options *opts, struct exr_buffer *out,
                      struct core_error *err)
{
        struct membuf m = { 0 };
        int r = encode(img, opts, true, &m, err);

        if (r < 0)
                return r;
        out->data = m.data;
        out->len = m.len;
        out->cap = m.kept ? m.cap : 0;
        return 0;
}

int exr_encode_into(const struct image *img, const struct exr_write_options *opts, void *buf, size_t cap,
                    size_t *ret_len, struct core_error *err)
{
        struct membuf m = { .data = buf, .cap = cap, .external = true };
        int r = encode(img, opts, false, &m, err);

        if (r < 0)
                return r;
        *ret_len = m.len;
        return 0;
}

void exr_buffer_release(struct exr_buffer *b)
{
        if (!b)
                return;
        if (b->cap)
                hugebuf_free(b->data, b->cap);
        else
                free(b->data);
        b->data = NULL;
        b->len = b->cap = 0;
}

int exr_write_fd(const struct image *img, const struct exr_write_options *opts, int fd,
                 struct core_error *err)
{
        void *buf;
        size_t len;
        int r = exr_encode(img, opts, &buf, &len, err);

        if (r < 0)
                return r;
        r = write_all_fd(fd, buf, len, err);
        free(buf);
        return r;
}

int exr_write_path_atomic(const struct image *img, const struct exr_write_options *opts,
                          const char *path, struct core_error *err)
{
        void *buf;
        size_t len;
        int r = exr_encode(img, opts, &buf, &len, err);

        if (r < 0)
                return r;
        r = write_file_atomic(path, buf, len, err);
        free(buf);
        return r;
}
