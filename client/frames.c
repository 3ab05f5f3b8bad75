/* Several frames of one uploaded scene: the scene's named views, orbits
 * around the up axis, and the contact sheet that shows them side by side
 * with their names (docs/brdfctl.md, "Views, orbits and contact sheets").
 *
 * The geometry is uploaded once; every frame is one RenderRequest on the
 * cached scene id with its own camera (and, for a view with "model", its
 * own lighting model). Frames go to temporary files as they arrive and
 * are renamed into place together with the sheet only when the last one
 * is complete, so an interrupted or failed run leaves every old file as it
 * was, like any single output. */
#include "frames.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "scenefile.h"

/* --- the plan ------------------------------------------------------------------------ */

/* Rodrigues: v rotated by deg about the unit axis k (counter-clockwise
 * seen from the tip of k). */
static void rotate_about(const double v[3], const double k[3], double deg, double out[3])
{
        double t = deg * M_PI / 180.0, c = cos(t), s = sin(t);
        double kv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
        double kxv[3] = { k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0] };

        for (int i = 0; i < 3; i++)
                out[i] = v[i] * c + kxv[i] * s + k[i] * kv * (1.0 - c);
}

/* The camera of orbit frame i of n: the eye turned by 360 i / n degrees
 * about the axis through look_at along up; look_at and up stay. */
static void orbit_camera(const struct brdfc_camera *c, uint32_t i, uint32_t n, struct brdfc_camera *out)
{
        double k[3], d[3], l;

        *out = *c;
        if (i == 0)
                return;
        l = sqrt(c->up[0] * c->up[0] + c->up[1] * c->up[1] + c->up[2] * c->up[2]);
        for (int a = 0; a < 3; a++) {
                k[a] = c->up[a] / l;
                d[a] = c->eye[a] - c->look_at[a];
        }
        rotate_about(d, k, 360.0 * i / n, out->eye);
        for (int a = 0; a < 3; a++)
                out->eye[a] += c->look_at[a];
}

static int add_frames(struct frame_plan *p, const struct scene_file *sf, int view, uint32_t orbit,
                      const struct render_args *a)
{
        const struct scene_view *v = view >= 0 ? &sf->views[view] : NULL;
        struct brdfc_camera base = v ? v->camera : sf->view.camera;
        uint32_t digits = 3;

        if (a->width) {
                base.width = a->width;
                base.height = a->height;
        }
        for (uint32_t m = 1000; m < orbit; m *= 10)
                digits++;
        for (uint32_t i = 0; i < orbit; i++) {
                struct frame *f = &p->frames[p->n++];

                memset(f, 0, sizeof(*f));
                f->view = view;
                f->orbit_index = i;
                f->orbit_deg = orbit > 1 ? 360.0 * i / orbit : 0.0;
                orbit_camera(&base, i, orbit, &f->camera);
                if (orbit > 1)
                        snprintf(f->label, sizeof(f->label), "%s%s%0*u", v ? v->name : "", v ? "-" : "",
                                 (int)digits, i);
                else
                        snprintf(f->label, sizeof(f->label), "%s", v ? v->name : "");
        }
        return 0;
}

int frame_plan_build(const struct scene_file *sf, const struct render_args *a, struct frame_plan *p,
                     char *msg, size_t msg_size)
{
        uint32_t orbit = a->orbit ? a->orbit : 1, n_views = sf->n_views ? sf->n_views : 1;
        int only = -1;
        uint64_t total;

        memset(p, 0, sizeof(*p));
        if (a->view) {
                if (!sf->n_views) {
                        snprintf(msg, msg_size, "--view %s: %s has no views (scene-format.md, \"Views\")", a->view,
                                 sf->name);
                        return -ENOENT;
                }
                only = scene_file_find_view(sf, a->view);
                if (only < 0) {
                        size_t k = (size_t)snprintf(msg, msg_size, "--view %s: no such view in %s (views:", a->view,
                                                    sf->name);

                        for (uint32_t i = 0; i < sf->n_views && k < msg_size; i++)
                                k += (size_t)snprintf(msg + k, msg_size - k, " %s", sf->views[i].name);
                        if (k < msg_size)
                                snprintf(msg + k, msg_size - k, ")");
                        return -ENOENT;
                }
                n_views = 1;
        }
        total = (uint64_t)n_views * orbit;
        if (total > FRAMES_MAX) {
                snprintf(msg, msg_size, "%u views x --orbit %u = %llu frames, more than the limit of %u", n_views,
                         orbit, (unsigned long long)total, FRAMES_MAX);
                return -E2BIG;
        }
        if (a->single_frame && total > 1) {
                snprintf(msg, msg_size, "%s has %u views: give the job a \"view\" (one frame per job)", sf->name,
                         sf->n_views);
                return -EINVAL;
        }
        p->frames = calloc((size_t)total, sizeof(*p->frames));
        if (!p->frames) {
                snprintf(msg, msg_size, "out of memory");
                return -ENOMEM;
        }
        if (only >= 0 || !sf->n_views)
                add_frames(p, sf, only, orbit, a);
        else
                for (uint32_t i = 0; i < sf->n_views; i++)
                        add_frames(p, sf, (int)i, orbit, a);
        return 0;
}

void frame_plan_free(struct frame_plan *p)
{
        free(p->frames);
        p->frames = NULL;
        p->n = 0;
}

int frame_view(const struct scene_file *sf, const struct frame *f, struct brdfc_view *v,
               struct brdfc_material **ret_mats, struct brdfc_light *light)
{
        const struct scene_view *sv = f->view >= 0 ? &sf->views[f->view] : NULL;

        *v = sf->view;
        *ret_mats = NULL;
        v->camera = f->camera;
        if (sv && sv->has_clip) {
                v->clip_planes = sv->n_clip_planes ? sv->clip_planes : NULL;
                v->n_clip_planes = sv->n_clip_planes;
                v->clip_box = sv->has_clip_box ? &sv->clip_box : NULL;
        }
        if (sv && sv->model[0]) {
                struct brdfc_material *m = calloc(sf->view.n_materials, sizeof(*m));

                if (!m)
                        return -ENOMEM;
                memcpy(m, sf->view.materials, sf->view.n_materials * sizeof(*m));
                for (uint32_t i = 0; i < sf->view.n_materials; i++)
                        memcpy(m[i].model, sv->model, sizeof(m[i].model));
                v->materials = m;
                *ret_mats = m;
        }
        if (sf->light_auto) {
                scene_file_default_light(&v->camera, light);
                v->lights = light;
                v->n_lights = 1;
        }
        return 0;
}

/* <stem>-<label><ext>: the label goes before the extension of the last
 * component ("out/femur.exr" -> "out/femur-lateral.exr"). */
char *frame_path(const char *path, const char *label)
{
        const char *slash = strrchr(path, '/'), *dot = strrchr(path, '.');
        size_t stem = dot && dot > (slash ? slash + 1 : path) ? (size_t)(dot - path) : strlen(path);
        char *s;

        if (asprintf(&s, "%.*s-%s%s", (int)stem, path, label, path + stem) < 0)
                return NULL;
        return s;
}

/* --- the label under a tile ---------------------------------------------------------- */

static bool model_used(const struct scene_file *sf, uint32_t mat)
{
        for (uint32_t i = 0; i < sf->scene.n_meshes; i++)
                if (sf->scene.meshes[i].material == mat)
                        return true;
        for (uint32_t i = 0; i < sf->scene.n_spheres; i++)
                if (sf->scene.spheres[i].material == mat)
                        return true;
        return false;
}

/* The lighting model of a frame: the distinct models of the materials its
 * geometry uses (after the view's "model"), their exponents, and the
 * shading when the scene or the command line chose one. */
void frame_model_text(const struct scene_file *sf, const struct brdfc_view *v, char *buf, size_t size)
{
        const char *seen[8];
        size_t n_seen = 0, k = 0;
        double n_first = -1;
        bool same_n = true, more = false;

        buf[0] = '\0';
        for (uint32_t i = 0; i < v->n_materials; i++) {
                const char *m = v->materials[i].model[0] ? v->materials[i].model : "phong-modified";
                bool dup = false;

                if (!model_used(sf, i))
                        continue;
                if (n_first < 0)
                        n_first = v->materials[i].n;
                else if (v->materials[i].n != n_first)
                        same_n = false;
                for (size_t j = 0; j < n_seen && !dup; j++)
                        dup = strcmp(seen[j], m) == 0;
                if (dup)
                        continue;
                if (n_seen == sizeof(seen) / sizeof(seen[0])) {
                        more = true;
                        continue;
                }
                seen[n_seen++] = m;
        }
        for (size_t j = 0; j < n_seen && k < size; j++)
                k += (size_t)snprintf(buf + k, size - k, "%s%s", j ? ", " : "", seen[j]);
        if (more && k < size)
                k += (size_t)snprintf(buf + k, size - k, ", ...");
        if (n_first >= 0 && k < size)
                k += (size_t)(same_n ? snprintf(buf + k, size - k, ", n = %g", n_first)
                                     : snprintf(buf + k, size - k, ", several n"));
        if ((v->evaluator[0] || v->normalization[0]) && k < size)
                snprintf(buf + k, size - k, " (%s%s%s)", v->evaluator[0] ? v->evaluator : "exact",
                         v->normalization[0] ? "/" : "", v->normalization);
}

/* --- the contact sheet (drawn by client/sheet.c, loaded as a module) ---------------- */

#define SHEET_MAX_SIDE 16384u

void sheet_layout(const struct frame_plan *p, uint32_t columns, struct sheet_size *ret)
{
        uint32_t cw = 1, ch = 1;

        for (size_t i = 0; i < p->n; i++) {
                if (p->frames[i].camera.width > cw)
                        cw = p->frames[i].camera.width;
                if (p->frames[i].camera.height > ch)
                        ch = p->frames[i].camera.height;
        }
        ret->cols = columns ? columns : p->n <= 8 ? (uint32_t)p->n : (uint32_t)ceil(sqrt((double)p->n));
        if (ret->cols > p->n)
                ret->cols = (uint32_t)p->n;
        ret->rows = (uint32_t)((p->n + ret->cols - 1) / ret->cols);
        ret->cell_w = cw;
        ret->cell_h = ch;
        /* Two lines under each tile, sized for the tile's width. */
        ret->font_px = fmin(24.0, fmax(11.0, fmin(cw, 720u) / 20.0));
        ret->band_h = (uint32_t)ceil(ret->font_px * 3.0);
        ret->width = (uint64_t)ret->cols * (cw + SHEET_GAP) + SHEET_GAP;
        ret->height = (uint64_t)ret->rows * (ch + ret->band_h + SHEET_GAP) + SHEET_GAP;
}

int sheet_check(const struct frame_plan *p, uint32_t columns, char *msg, size_t msg_size)
{
        struct sheet_size z;

        if (p->n > SHEET_MAX_TILES) {
                snprintf(msg, msg_size, "--sheet: %zu frames, more than the %u a contact sheet holds", p->n,
                         SHEET_MAX_TILES);
                return -E2BIG;
        }
        sheet_layout(p, columns, &z);
        if (z.width > SHEET_MAX_SIDE || z.height > SHEET_MAX_SIDE) {
                snprintf(msg, msg_size, "--sheet: %llux%llu pixels (%u x %u tiles of %ux%u), more than %ux%u",
                         (unsigned long long)z.width, (unsigned long long)z.height, z.cols, z.rows, z.cell_w,
                         z.cell_h, SHEET_MAX_SIDE, SHEET_MAX_SIDE);
                return -E2BIG;
        }
        return 0;
}
