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

#include <openexr.h>

#include "atomicfile.h"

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
#define HALF_MAX 65504.0f

void exr_write_options_default(struct exr_write_options *opts)
{
        memset(opts, 0, sizeof(*opts));
        opts->pixel = EXR_OUT_FLOAT;
        opts->compression = EXR_OUT_COMPRESSION_ZIP;
}

const char *exr_out_compression_name(enum exr_out_compression c)
{
        return (unsigned)c < EXR_OUT_COMPRESSION_COUNT ? compression_names[c] : "unknown";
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
        if (end > m->cap) {
                size_t cap = m->cap ? m->cap : 65536;
                unsigned char *d;

                while (cap < end)
                        cap *= 2;
                d = realloc(m->data, cap);
                if (!d)
                        goto fail;
                memset(d + m->cap, 0, cap - m->cap);
                m->data = d;
                m->cap = cap;
        }
        memcpy(m->data + offset, buf, sz);
        if (end > m->len)
                m->len = end;
        return (int64_t)sz;
fail:
        m->failed = -ENOMEM;
        return error_cb(ctxt, EXR_ERR_OUT_OF_MEMORY, "out of memory for %zu bytes", (size_t)sz);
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
        if (o->compression == EXR_OUT_COMPRESSION_DWAA || o->compression == EXR_OUT_COMPRESSION_DWAB)
                return core_error_set(err, -ENOTSUP, "exr.compression: %s is not implemented by OpenEXRCore %s",
                                      compression_names[o->compression], OPENEXR_VERSION_STRING);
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

/* Half output: clamps to the finite half range first, so no value becomes
 * inf in the file (the renderer guarantees finite floats already). */
static float *clamped_copy(const struct image *img, unsigned layer)
{
        size_t n = (size_t)img->width * img->height * image_layer_channels(layer);
        float *dst = malloc(n * sizeof(float));

        if (!dst)
                return NULL;
        for (size_t i = 0; i < n; i++)
                dst[i] = fminf(fmaxf(img->layers[layer][i], -HALF_MAX), HALF_MAX);
        return dst;
}

static int write_chunks(exr_context_t ctx, const struct image *src, const struct membuf *m,
                        struct core_error *err)
{
        exr_encode_pipeline_t pipe = { 0 };
        exr_chunk_info_t ci;
        exr_result_t rv = EXR_ERR_SUCCESS;
        int32_t lines;
        bool inited = false;

        rv = exr_get_scanlines_per_chunk(ctx, 0, &lines);
        if (rv != EXR_ERR_SUCCESS)
                return exr_fail(err, m, rv, "scanlines per chunk");
        for (uint32_t y = 0; y < src->height; y += (uint32_t)lines) {
                rv = exr_write_scanline_chunk_info(ctx, 0, (int)(src->y0 + y), &ci);
                if (rv != EXR_ERR_SUCCESS)
                        break;
                rv = inited ? exr_encoding_update(ctx, 0, &ci, &pipe) :
                              exr_encoding_initialize(ctx, 0, &ci, &pipe);
                if (rv != EXR_ERR_SUCCESS)
                        break;
                for (int c = 0; c < pipe.channel_count; c++) {
                        exr_coding_channel_info_t *ch = &pipe.channels[c];
                        unsigned stride = 0;
                        const float *p = channel_source(src, ch->channel_name, &stride);

                        if (!p) {
                                rv = EXR_ERR_INVALID_ARGUMENT;
                                break;
                        }
                        ch->user_data_type = EXR_PIXEL_FLOAT;
                        ch->user_bytes_per_element = 4;
                        ch->user_pixel_stride = (int32_t)(stride * sizeof(float));
                        ch->user_line_stride = (int32_t)(stride * sizeof(float) * src->width);
                        ch->encode_from_ptr = (const uint8_t *)(p + (size_t)y * src->width * stride);
                }
                if (rv != EXR_ERR_SUCCESS)
                        break;
                if (!inited) {
                        rv = exr_encoding_choose_default_routines(ctx, 0, &pipe);
                        if (rv != EXR_ERR_SUCCESS)
                                break;
                        inited = true;
                }
                rv = exr_encoding_run(ctx, 0, &pipe);
                if (rv != EXR_ERR_SUCCESS)
                        break;
        }
        if (inited || pipe.channels)
                exr_encoding_destroy(ctx, &pipe);
        return rv == EXR_ERR_SUCCESS ? 0 : exr_fail(err, m, rv, "pixels");
}

/* For half output, a view of img whose layers are clamped copies. */
static int half_view(const struct image *img, struct image *view)
{
        *view = *img;
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                if (!img->layers[l])
                        continue;
                view->layers[l] = clamped_copy(img, l);
                if (!view->layers[l])
                        return -ENOMEM;
        }
        return 0;
}

static void half_view_free(struct image *view)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++)
                free(view->layers[l]);
}

int exr_encode(const struct image *img, const struct exr_write_options *opts,
               void **ret_buf, size_t *ret_len, struct core_error *err)
{
        exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
        struct exr_write_options defaults;
        struct membuf m = { 0 };
        struct image view = { 0 };
        exr_context_t ctx = NULL;
        exr_result_t rv;
        int r;

        if (!opts) {
                exr_write_options_default(&defaults);
                opts = &defaults;
        }
        r = check_options(img, opts, err);
        if (r < 0)
                return r;
        if (opts->pixel == EXR_OUT_HALF && half_view(img, &view) < 0) {
                half_view_free(&view);
                return core_error_set(err, -ENOMEM, "exr: out of memory");
        }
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
                r = write_chunks(ctx, opts->pixel == EXR_OUT_HALF ? &view : img, &m, err);
        /* exr_finish writes the chunk offset table. */
        rv = exr_finish(&ctx);
        if (r == 0 && rv != EXR_ERR_SUCCESS)
                r = exr_fail(err, &m, rv, "finish");
        if (r == 0 && m.failed)
                r = core_error_set(err, m.failed, "exr: out of memory");
out:
        if (opts->pixel == EXR_OUT_HALF)
                half_view_free(&view);
        if (r < 0) {
                free(m.data);
                return r;
        }
        *ret_buf = m.data;
        *ret_len = m.len;
        return 0;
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
