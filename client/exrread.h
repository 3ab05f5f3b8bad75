/* Decodes an OpenEXR file held in memory (what brdfd sends) into a render
 * core struct image with the beauty layer (R G B A as float; A = 1 when the
 * file has none), for the PNG preview. Scanline files only (brdfd writes
 * scanlines). */
#ifndef BRDFCTL_EXRREAD_H
#define BRDFCTL_EXRREAD_H

#include <stddef.h>

#include "error.h"
#include "image.h"

int preview_decode_exr(const void *data, size_t size, struct image **ret, struct core_error *err);

#endif
