/* Decoding the daemon's EXR in memory, for the PNG preview.
 *
 * The protocol returns one OpenEXR file; the preview needs its pixels. The
 * daemon could send a PNG as well, but the EXR is the result and a preview
 * made from it shows exactly what was saved. OpenEXRCore reads from memory
 * through a read callback; we decode the beauty channels R G B A to float,
 * straight into the render core's image layout, and let png.h tone-map. */
#include "exrread.h"

#include <errno.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

#include <openexr.h>

struct membuf {
        const uint8_t *data;
        size_t size;
};

static int64_t mem_read(exr_const_context_t ctxt, void *ud, void *buf, uint64_t sz, uint64_t off,
                        exr_stream_error_func_ptr_t error_cb)
{
        const struct membuf *m = ud;

        (void)ctxt;
        (void)error_cb;
        if (off >= m->size)
                return 0;
        if (sz > m->size - off)
                sz = m->size - off;
        memcpy(buf, m->data + off, sz);
        return (int64_t)sz;
}

static int64_t mem_size(exr_const_context_t ctxt, void *ud)
{
        (void)ctxt;
        return (int64_t)((const struct membuf *)ud)->size;
}

/* Errors come back as codes and become our message; OpenEXRCore's default
 * handler would also print them to stderr. */
static void quiet_handler(exr_const_context_t ctxt, exr_result_t code, const char *msg)
{
        (void)ctxt;
        (void)code;
        (void)msg;
}

static int channel_slot(const char *name)
{
        static const char *const names[] = { "R", "G", "B", "A" };

        for (int i = 0; i < 4; i++)
                if (strcmp(name, names[i]) == 0)
                        return i;
        return -1;
}

/* Decodes into four planes (R G B A), each width x height floats. Planar,
 * not straight into the interleaved image: OpenEXRCore 3.1's specialised
 * four-channel interleaving unpackers write the channels in file order
 * (A B G R) whatever the pointers say. */
static int decode_chunks(exr_context_t ctx, const exr_attr_box2i_t *dw, float *planes,
                         struct core_error *err)
{
        exr_decode_pipeline_t dec = EXR_DECODE_PIPELINE_INITIALIZER;
        int32_t width = dw->max.x - dw->min.x + 1, lines;
        size_t plane = (size_t)width * (size_t)(dw->max.y - dw->min.y + 1);
        exr_result_t rv = exr_get_scanlines_per_chunk(ctx, 0, &lines);
        bool init = false;

        for (int32_t y = dw->min.y; rv == EXR_ERR_SUCCESS && y <= dw->max.y; y += lines) {
                exr_chunk_info_t ci;

                rv = exr_read_scanline_chunk_info(ctx, 0, y, &ci);
                if (rv != EXR_ERR_SUCCESS)
                        break;
                rv = init ? exr_decoding_update(ctx, 0, &ci, &dec) : exr_decoding_initialize(ctx, 0, &ci, &dec);
                if (rv != EXR_ERR_SUCCESS)
                        break;
                init = true;
                for (int16_t c = 0; c < dec.channel_count; c++) {
                        exr_coding_channel_info_t *ch = &dec.channels[c];
                        int slot = channel_slot(ch->channel_name);

                        ch->decode_to_ptr = slot < 0 ? NULL
                                                     : (uint8_t *)(planes + slot * plane +
                                                                   (size_t)(ci.start_y - dw->min.y) * width);
                        ch->user_pixel_stride = sizeof(float);
                        ch->user_line_stride = width * (int32_t)sizeof(float);
                        ch->user_data_type = EXR_PIXEL_FLOAT;
                        ch->user_bytes_per_element = sizeof(float);
                }
                rv = exr_decoding_choose_default_routines(ctx, 0, &dec);
                if (rv == EXR_ERR_SUCCESS)
                        rv = exr_decoding_run(ctx, 0, &dec);
        }
        if (init)
                exr_decoding_destroy(ctx, &dec);
        if (rv != EXR_ERR_SUCCESS)
                return core_error_set(err, -EINVAL, "decoding EXR pixels: %s", exr_get_default_error_message(rv));
        return 0;
}

static void interleave(const float *planes, size_t n, float *rgba)
{
        for (size_t i = 0; i < n; i++)
                for (int c = 0; c < 4; c++)
                        rgba[4 * i + c] = planes[c * n + i];
}

/* A = 1 where the file has no alpha channel (planes start zeroed). */
static void fill_alpha(float *alpha, size_t n)
{
        for (size_t i = 0; i < n; i++)
                alpha[i] = 1.0f;
}

static bool has_alpha(exr_context_t ctx)
{
        const exr_attr_chlist_t *chl = NULL;

        if (exr_get_channels(ctx, 0, &chl) != EXR_ERR_SUCCESS || !chl)
                return false;
        for (int i = 0; i < chl->num_channels; i++)
                if (strcmp(chl->entries[i].name.str, "A") == 0)
                        return true;
        return false;
}

int preview_decode_exr(const void *data, size_t size, struct image **ret, struct core_error *err)
{
        struct membuf mb = { .data = data, .size = size };
        exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
        exr_context_t ctx = NULL;
        exr_attr_box2i_t dw;
        exr_storage_t storage;
        struct image *img = NULL;
        int r;

        init.user_data = &mb;
        init.read_fn = mem_read;
        init.size_fn = mem_size;
        init.error_handler_fn = quiet_handler;
        if (exr_start_read(&ctx, "<brdfd image>", &init) != EXR_ERR_SUCCESS)
                return core_error_set(err, -EINVAL, "the image is not a readable OpenEXR file");
        if (exr_get_storage(ctx, 0, &storage) != EXR_ERR_SUCCESS || storage != EXR_STORAGE_SCANLINE) {
                r = core_error_set(err, -EINVAL, "the EXR is not a scanline image");
                goto out;
        }
        if (exr_get_data_window(ctx, 0, &dw) != EXR_ERR_SUCCESS || dw.max.x < dw.min.x ||
            dw.max.y < dw.min.y || dw.max.x - dw.min.x >= 65536 || dw.max.y - dw.min.y >= 65536) {
                r = core_error_set(err, -EINVAL, "the EXR has an unusable data window");
                goto out;
        }
        r = image_new((uint32_t)(dw.max.x - dw.min.x + 1), (uint32_t)(dw.max.y - dw.min.y + 1), 0, &img, err);
        if (r < 0)
                goto out;
        size_t n = (size_t)img->width * img->height;
        float *planes = calloc(4 * n, sizeof(float));
        if (!planes) {
                image_free(img);
                r = core_error_set(err, -ENOMEM, "out of memory for the preview");
                goto out;
        }
        if (!has_alpha(ctx))
                fill_alpha(planes + 3 * n, n);
        r = decode_chunks(ctx, &dw, planes, err);
        if (r == 0)
                interleave(planes, n, img->layers[IMAGE_LAYER_BEAUTY]);
        free(planes);
        if (r < 0) {
                image_free(img);
                goto out;
        }
        *ret = img;
out:
        exr_finish(&ctx);
        return r;
}
