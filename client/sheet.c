/* The contact sheet's drawing (sheet.h): cairo, text by its
 * FreeType/fontconfig backend. Built only as the module brdfctl-sheet.so
 * (client/modules.c loads it for the first --sheet). */
#include "sheet.h"

#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cairo.h>

struct sheet {
        cairo_surface_t *surface;
        cairo_t *cr;
        uint32_t cols, rows, cell_w, cell_h, band_h;
        double font_px;
};

static void sheet_free(struct sheet *s);

static struct sheet *sheet_create(const struct sheet_size *z)
{
        struct sheet *s = calloc(1, sizeof(*s));

        if (!s)
                return NULL;
        s->cols = z->cols, s->rows = z->rows, s->cell_w = z->cell_w, s->cell_h = z->cell_h, s->band_h = z->band_h;
        s->font_px = z->font_px;
        s->surface = cairo_image_surface_create(CAIRO_FORMAT_RGB24, (int)z->width, (int)z->height);
        s->cr = cairo_create(s->surface);
        if (cairo_status(s->cr) != CAIRO_STATUS_SUCCESS) {
                sheet_free(s);
                return NULL;
        }
        cairo_set_source_rgb(s->cr, 0.12, 0.12, 0.13);
        cairo_paint(s->cr);
        return s;
}

static void sheet_free(struct sheet *s)
{
        if (!s)
                return;
        if (s->cr)
                cairo_destroy(s->cr);
        if (s->surface)
                cairo_surface_destroy(s->surface);
        free(s);
}

struct png_src {
        const unsigned char *data;
        size_t len, pos;
};

static cairo_status_t png_read(void *closure, unsigned char *out, unsigned int len)
{
        struct png_src *src = closure;

        if (src->len - src->pos < len)
                return CAIRO_STATUS_READ_ERROR;
        memcpy(out, src->data + src->pos, len);
        src->pos += len;
        return CAIRO_STATUS_SUCCESS;
}

/* One line of text centred in [x, x + w), shrunk to fit the width (down
 * to 6 px; beyond that it is cut at the cell's edges, never drawn over a
 * neighbour). */
static void centred_text(cairo_t *cr, const char *text, double x, double y, double w, double px, bool bold)
{
        cairo_text_extents_t te;

        cairo_save(cr);
        cairo_rectangle(cr, x, y - 2.0 * px, w, 4.0 * px);
        cairo_clip(cr);

        cairo_select_font_face(cr, "DejaVu Sans", CAIRO_FONT_SLANT_NORMAL,
                               bold ? CAIRO_FONT_WEIGHT_BOLD : CAIRO_FONT_WEIGHT_NORMAL);
        cairo_set_font_size(cr, px);
        cairo_text_extents(cr, text, &te);
        if (te.x_advance > w - 4 && te.x_advance > 0) {
                cairo_set_font_size(cr, fmax(6.0, px * (w - 4) / te.x_advance));
                cairo_text_extents(cr, text, &te);
        }
        cairo_move_to(cr, x + fmax(0.0, (w - te.x_advance) / 2.0), y);
        cairo_show_text(cr, text);
        cairo_restore(cr);
}

static int sheet_add(struct sheet *s, size_t index, const void *png, size_t png_len, const char *name,
              const char *model, char *msg, size_t msg_size)
{
        struct png_src src = { png, png_len, 0 };
        cairo_surface_t *img = cairo_image_surface_create_from_png_stream(png_read, &src);
        double x0 = SHEET_GAP + (double)(index % s->cols) * (s->cell_w + SHEET_GAP);
        double y0 = SHEET_GAP + (double)(index / s->cols) * (s->cell_h + s->band_h + SHEET_GAP);
        int w, h;

        if (cairo_surface_status(img) != CAIRO_STATUS_SUCCESS) {
                snprintf(msg, msg_size, "contact sheet: %s: %s", name,
                         cairo_status_to_string(cairo_surface_status(img)));
                cairo_surface_destroy(img);
                return -EIO;
        }
        w = cairo_image_surface_get_width(img);
        h = cairo_image_surface_get_height(img);
        cairo_set_source_surface(s->cr, img, x0 + (s->cell_w - (uint32_t)w) / 2.0,
                                 y0 + (s->cell_h - (uint32_t)h) / 2.0);
        cairo_paint(s->cr);
        cairo_surface_destroy(img);
        cairo_set_source_rgb(s->cr, 0.95, 0.95, 0.95);
        centred_text(s->cr, name, x0, y0 + s->cell_h + s->font_px * 1.25, s->cell_w, s->font_px, true);
        cairo_set_source_rgb(s->cr, 0.75, 0.78, 0.82);
        centred_text(s->cr, model, x0, y0 + s->cell_h + s->font_px * 2.55, s->cell_w, s->font_px * 0.85,
                     false);
        if (cairo_status(s->cr) != CAIRO_STATUS_SUCCESS) {
                snprintf(msg, msg_size, "contact sheet: %s", cairo_status_to_string(cairo_status(s->cr)));
                return -EIO;
        }
        return 0;
}

struct membuf {
        unsigned char *data;
        size_t len, cap;
};

static cairo_status_t png_write(void *closure, const unsigned char *data, unsigned int len)
{
        struct membuf *b = closure;

        if (b->cap - b->len < len) {
                size_t cap = b->cap ? b->cap * 2 : 1 << 16;
                unsigned char *d;

                while (cap - b->len < len)
                        cap *= 2;
                d = realloc(b->data, cap);
                if (!d)
                        return CAIRO_STATUS_NO_MEMORY;
                b->data = d;
                b->cap = cap;
        }
        memcpy(b->data + b->len, data, len);
        b->len += len;
        return CAIRO_STATUS_SUCCESS;
}

static int sheet_png(struct sheet *s, void **ret, size_t *ret_len, char *msg, size_t msg_size)
{
        struct membuf b = { 0 };
        cairo_status_t st;

        cairo_surface_flush(s->surface);
        st = cairo_surface_write_to_png_stream(s->surface, png_write, &b);
        if (st != CAIRO_STATUS_SUCCESS) {
                free(b.data);
                snprintf(msg, msg_size, "contact sheet: %s", cairo_status_to_string(st));
                return -EIO;
        }
        *ret = b.data;
        *ret_len = b.len;
        return 0;
}

__attribute__((visibility("default"))) const struct sheet_module brdfctl_sheet_module = {
        sheet_create, sheet_add, sheet_png, sheet_free,
};
