/* Tone-mapped 8-bit sRGB PNG preview of the beauty layer (libpng).
 *
 * Pixel = sRGB_OETF(tonemap(exposure * linear)), alpha from the beauty
 * layer. The preview is for looking at, the EXR is the result. */
#ifndef BRDFD_CORE_PNG_H
#define BRDFD_CORE_PNG_H

#include <stddef.h>
#include <stdint.h>

#include "error.h"
#include "image.h"

enum png_preview_tonemap {
        PNG_TONEMAP_CLAMP,    /* clamp to [0, 1]: shows where energy exceeds 1 */
        PNG_TONEMAP_REINHARD, /* x / (1 + x) */
};

struct png_preview_options {
        float exposure_stops; /* linear values are scaled by 2^exposure_stops */
        enum png_preview_tonemap tonemap;
        int layer;            /* enum image_layer to show (RGB of it); beauty by default */
};

void png_preview_options_default(struct png_preview_options *opts);

/* Encodes the preview to a malloc'd buffer (freed by the caller). */
int png_write_preview(const struct image *img, const struct png_preview_options *opts,
                      void **ret_buf, size_t *ret_len, struct core_error *err);
/* The preview's pixels without the PNG around them: 8-bit sRGB RGB, rows
 * top first, exactly the values png_write_preview encodes, alpha dropped
 * (where a camera ray missed, the colour the PNG stores under alpha 0:
 * black, or the environment's radiance). For the DICOM
 * Secondary Capture, which must show what the PNG shows. *ret_px is
 * malloc'd (at least width * height * 3 bytes). */
int png_preview_rgb8(const struct image *img, const struct png_preview_options *opts, uint8_t **ret_px,
                     struct core_error *err);
/* Same, written atomically to path (temporary file, fsync, rename). */
int png_write_preview_path(const struct image *img, const struct png_preview_options *opts,
                           const char *path, struct core_error *err);

#endif
