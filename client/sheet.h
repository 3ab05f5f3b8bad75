/* The contact sheet's drawing (client/sheet.c, cairo with its FreeType
 * backend): built only as the module brdfctl-sheet.so, which brdfctl loads
 * on the first sheet (client/modules.c), so a render without --sheet
 * starts without cairo's libraries (pixman, fontconfig, freetype, X11,
 * xcb). The layout is computed by frames.c (sheet_layout). */
#ifndef BRDFCTL_SHEET_H
#define BRDFCTL_SHEET_H

#include <stddef.h>
#include <stdint.h>

#define SHEET_GAP 8 /* pixels between tiles and around them */

struct sheet_size {
        uint32_t cols, rows, cell_w, cell_h, band_h;
        double font_px;
        uint64_t width, height;
};

struct sheet;

/* What brdfctl-sheet.so exports: a dark sheet of z's size (NULL: out of
 * memory), frame index's preview PNG drawn into its cell with name and
 * model under it, the sheet as a PNG (malloc'ed), and free. */
struct sheet_module {
        struct sheet *(*create)(const struct sheet_size *z);
        int (*add)(struct sheet *s, size_t index, const void *png, size_t png_len, const char *name,
                   const char *model, char *msg, size_t msg_size);
        int (*png)(struct sheet *s, void **ret, size_t *ret_len, char *msg, size_t msg_size);
        void (*free)(struct sheet *s);
};
#define SHEET_MODULE_SYMBOL "brdfctl_sheet_module"

#endif
