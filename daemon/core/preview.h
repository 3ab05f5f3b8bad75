/* Fast 8-bit previews of the beauty layer for progressive renders
 * (PROTOCOL.md "Progressive frames"): sRGB RGB PNG written with zlib
 * directly, at a fast level and the RLE strategy, rows filtered with
 * "Sub". The sRGB transfer comes from a lookup table on the float's top
 * bits instead of powf per channel, so a 512x512 frame costs about a
 * millisecond to tone-map. Pixels: clamp to [0, 1] then the sRGB OETF,
 * alpha dropped, as png_preview_rgb8 with the default options (within
 * one level: the table's buckets are 2^-10 wide in relative terms). */
#ifndef BRDFD_CORE_PREVIEW_H
#define BRDFD_CORE_PREVIEW_H

#include <stddef.h>
#include <stdint.h>

#include "error.h"
#include "image.h"

#define PREVIEW_PNG_LEVEL 1 /* zlib level of the previews */

/* The most bytes preview_png_encode can write for a width x height image
 * (zlib's compressBound of the filtered rows plus the PNG chunks). */
uint64_t preview_png_bound(uint32_t width, uint32_t height);

/* 8-bit sRGB of one linear value (clamped to [0, 1]; NaN -> 0). */
uint8_t preview_srgb8(float x);

/* Encodes the beauty layer to a malloc'd PNG (zlib level `level`, 0..9).
 * 0 or a negative errno; err names the failure. */
int preview_png_encode(const struct image *img, int level, void **ret_buf, size_t *ret_len,
                       struct core_error *err);

#endif
