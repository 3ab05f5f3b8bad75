/* Decoding the daemon's EXR in memory, for the PNG preview.
 *
 * The protocol returns one OpenEXR file; the preview needs its pixels. The
 * daemon could send a PNG as well, but the EXR is the result and a preview
 * made from it shows exactly what was saved. libbrdfclient's decoder
 * (brdfc_exr_info / brdfc_exr_decode, OpenEXRCore underneath) reads every
 * channel; the beauty channels R G B A are picked out into the render
 * core's image layout, and png.h tone-maps. */
#include "exrread.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "brdfclient.h"

/* Where name sits in R G B A, or -1. */
static int beauty_slot(const char *name)
{
        static const char *const names[] = { "R", "G", "B", "A" };

        for (int i = 0; i < 4; i++)
                if (strcmp(name, names[i]) == 0)
                        return i;
        return -1;
}

int preview_decode_exr(const void *data, size_t size, struct image **ret, struct core_error *err)
{
        struct brdfc_exr_info *info = calloc(1, sizeof(*info));
        struct brdfc_error e = { 0 };
        struct image *img = NULL;
        float *all = NULL;
        int slot[BRDFC_EXR_MAX_CHANNELS];
        size_t n, nc;
        int r;

        if (!info)
                return core_error_set(err, -ENOMEM, "out of memory for the preview");
        r = brdfc_exr_info(data, size, info, &e);
        if (r < 0)
                goto fail;
        r = image_new(info->width, info->height, 0, &img, err);
        if (r < 0)
                goto out;
        n = (size_t)info->width * info->height;
        nc = info->n_channels;
        all = malloc(n * nc * sizeof(float));
        if (!all) {
                r = core_error_set(err, -ENOMEM, "out of memory for the preview");
                goto out;
        }
        r = brdfc_exr_decode(data, size, all, n * nc, NULL, 0, 1, &e);
        if (r < 0)
                goto fail;
        for (size_t c = 0; c < nc; c++)
                slot[c] = beauty_slot(info->channels[c].name);
        {
                float *rgba = img->layers[IMAGE_LAYER_BEAUTY];

                /* A = 1 where the file has no alpha channel. */
                for (size_t i = 0; i < n; i++) {
                        rgba[4 * i + 0] = rgba[4 * i + 1] = rgba[4 * i + 2] = 0.0f;
                        rgba[4 * i + 3] = 1.0f;
                        for (size_t c = 0; c < nc; c++)
                                if (slot[c] >= 0)
                                        rgba[4 * i + slot[c]] = all[i * nc + c];
                }
        }
        *ret = img;
        img = NULL;
        goto out;
fail:
        r = core_error_set(err, r, "%s", e.msg);
out:
        image_free(img);
        free(all);
        free(info);
        return r;
}
