/* Outputs and progress: the files a render leaves behind, and what the user
 * sees while it runs. */
#include <errno.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include "atomicfile.h"
#include "brdfctl.h"
#include "exrread.h"
#include "png.h"

/* The EXR is written exactly as brdfd encoded it (temporary file in the
 * same directory, fsync, rename, fsync of the directory: the render core's
 * write_file_atomic), so a crash at any point leaves the old file or the
 * new one. Nothing is written before the whole image has arrived: a daemon
 * that dies mid-render leaves no trace. The PNG comes from decoding that
 * same EXR. */
int write_outputs(const struct brdfc_result *res, const char *exr_path, const char *png_path,
                  double exposure, struct core_error *err)
{
        struct png_preview_options po;
        struct image *img = NULL;
        int r;

        r = write_file_atomic(exr_path, res->exr, res->exr_size, err);
        if (r < 0)
                return core_error_prefix(err, "%s", exr_path);
        if (!png_path)
                return 0;
        r = preview_decode_exr(res->exr, res->exr_size, &img, err);
        if (r < 0)
                return core_error_prefix(err, "%s: preview", png_path);
        png_preview_options_default(&po);
        po.exposure_stops = (float)exposure;
        r = png_write_preview_path(img, &po, png_path, err);
        image_free(img);
        if (r < 0)
                return core_error_prefix(err, "%s", png_path);
        return 0;
}

struct json_object *report_json(const struct brdfc_report *r)
{
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "queue_usec", json_object_new_uint64(r->queue_usec));
        json_object_object_add(j, "scene_usec", json_object_new_uint64(r->scene_usec));
        json_object_object_add(j, "render_usec", json_object_new_uint64(r->render_usec));
        json_object_object_add(j, "encode_usec", json_object_new_uint64(r->encode_usec));
        json_object_object_add(j, "total_usec", json_object_new_uint64(r->total_usec));
        json_object_object_add(j, "rays", json_object_new_uint64(r->rays));
        json_object_object_add(j, "samples", json_object_new_uint64(r->samples));
        json_object_object_add(j, "nonfinite_samples", json_object_new_uint64(r->nonfinite_samples));
        json_object_object_add(j, "image_bytes", json_object_new_uint64(r->image_bytes));
        return j;
}

/* --- progress bar ------------------------------------------------------------------ */

#define BAR_WIDTH 30

void progress_init(struct progress *p, const struct opts *o, const char *label)
{
        p->on = o->progress && isatty(STDERR_FILENO);
        p->color = o->color;
        p->label = label;
        p->last_pct = -1;
}

int progress_cb(double fraction, uint32_t done, uint32_t total, uint32_t queue, void *ud)
{
        struct progress *p = ud;
        char bar[BAR_WIDTH + 1];
        int pct, fill;

        /* Ctrl-C: returning non-zero makes the library cancel the render. */
        if (interrupted())
                return 1;
        if (!p->on)
                return 0;
        if (queue > 0) {
                fprintf(stderr, "\r\033[K%s: queued (position %u)", p->label, queue);
                return 0;
        }
        if (!(fraction >= 0))
                fraction = 0;
        if (fraction > 1)
                fraction = 1;
        pct = (int)(fraction * 100.0 + 0.5);
        if (pct == p->last_pct)
                return 0;
        p->last_pct = pct;
        fill = (int)(fraction * BAR_WIDTH + 0.5);
        memset(bar, '#', (size_t)fill);
        memset(bar + fill, '.', (size_t)(BAR_WIDTH - fill));
        bar[BAR_WIDTH] = '\0';
        fprintf(stderr, "\r\033[K%s: %s[%s]%s %3d%% (%u/%u tiles)", p->label, p->color ? "\033[32m" : "", bar,
                p->color ? "\033[0m" : "", pct, done, total);
        return 0;
}

void progress_end(struct progress *p)
{
        if (p->on && p->last_pct >= 0)
                fputs("\r\033[K", stderr);
        p->last_pct = -1;
}
