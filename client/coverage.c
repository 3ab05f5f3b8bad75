#include "coverage.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mesh.h"

struct warn_list {
        char **msgs;
        size_t n;
        int r;
};

static void add(struct warn_list *w, const char *fmt, ...)
{
        char buf[512], **grown;
        va_list ap;

        if (w->r < 0)
                return;
        va_start(ap, fmt);
        vsnprintf(buf, sizeof(buf), fmt, ap);
        va_end(ap);
        grown = realloc(w->msgs, sizeof(*grown) * (w->n + 2));
        if (!grown || !(grown[w->n] = strdup(buf))) {
                if (grown)
                        w->msgs = grown;
                w->r = -ENOMEM;
                return;
        }
        w->msgs = grown;
        w->msgs[++w->n] = NULL;
}

struct view {
        double eye[3], fwd[3], right[3], up[3];
        double tan_v, tan_h; /* half-angle tangents */
        double px_per_tan;   /* pixels per unit of tangent, vertically */
};

static double dot3(const double a[3], const double b[3])
{
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void unit3(double v[3])
{
        double l = sqrt(dot3(v, v));

        if (l > 0)
                v[0] /= l, v[1] /= l, v[2] /= l;
}

static void make_view(const struct brdfc_camera *c, struct view *v)
{
        for (int k = 0; k < 3; k++) {
                v->eye[k] = c->eye[k];
                v->fwd[k] = c->look_at[k] - c->eye[k];
        }
        unit3(v->fwd);
        v->right[0] = v->fwd[1] * c->up[2] - v->fwd[2] * c->up[1];
        v->right[1] = v->fwd[2] * c->up[0] - v->fwd[0] * c->up[2];
        v->right[2] = v->fwd[0] * c->up[1] - v->fwd[1] * c->up[0];
        unit3(v->right);
        v->up[0] = v->right[1] * v->fwd[2] - v->right[2] * v->fwd[1];
        v->up[1] = v->right[2] * v->fwd[0] - v->right[0] * v->fwd[2];
        v->up[2] = v->right[0] * v->fwd[1] - v->right[1] * v->fwd[0];
        v->tan_v = tan(0.5 * c->fov_deg * M_PI / 180.0);
        v->tan_h = v->tan_v * c->width / c->height;
        v->px_per_tan = 0.5 * c->height / v->tan_v;
}

enum sight { SIGHT_VISIBLE, SIGHT_OUTSIDE, SIGHT_SUBPIXEL };

/* Where a bounding sphere lands: entirely outside the view frustum, in it
 * but under a pixel across (*px its diameter in pixels), or visible. A
 * sphere around the eye counts as visible. */
static enum sight sight_of(const struct view *v, const double c[3], double r, double *px)
{
        double d[3] = {c[0] - v->eye[0], c[1] - v->eye[1], c[2] - v->eye[2]};
        double z = dot3(d, v->fwd), x = dot3(d, v->right), y = dot3(d, v->up);

        *px = INFINITY;
        if (dot3(d, d) <= r * r)
                return SIGHT_VISIBLE;
        /* Outside a side plane of the frustum by more than r: the plane
         * through the eye with slope tan, distance (|x| - z tan) cos. */
        if (z + r <= 0 || (fabs(x) - z * v->tan_h) / sqrt(1 + v->tan_h * v->tan_h) >= r ||
            (fabs(y) - z * v->tan_v) / sqrt(1 + v->tan_v * v->tan_v) >= r)
                return SIGHT_OUTSIDE;
        if (z <= r)
                return SIGHT_VISIBLE;
        *px = 2 * r / z * v->px_per_tan;
        return *px < 1.0 ? SIGHT_SUBPIXEL : SIGHT_VISIBLE;
}

static const char *base_name(const char *path)
{
        const char *s = path ? strrchr(path, '/') : NULL;

        return s ? s + 1 : path ? path : "";
}

/* One object: a warning when it is too small to show, its sight. */
static enum sight check_object(struct warn_list *w, const struct view *v, const char *what,
                               const double c[3], double r)
{
        double px;
        enum sight s;

        if (2 * r < COVERAGE_MIN_SIZE) {
                add(w,
                    "%s: %.3g across after placement, below %g, where single-precision ray tracing "
                    "stops resolving it: it may show as nothing or black (check scale, fit, "
                    "radius)",
                    what, 2 * r, COVERAGE_MIN_SIZE);
                return SIGHT_SUBPIXEL;
        }
        s = sight_of(v, c, r, &px);
        if (s == SIGHT_SUBPIXEL)
                add(w,
                    "%s: about %.3g pixels across in this view, less than one: it covers no pixel "
                    "(check scale, fit, radius, camera)",
                    what, px);
        return s;
}

int coverage_warnings(const struct scene_file *sf, char ***msgs)
{
        struct warn_list w = {0};
        struct view v;
        size_t n_objects = 0, n_visible = 0;
        char what[320];

        make_view(&sf->view.camera, &v);
        for (uint32_t i = 0; i < sf->scene.n_meshes; i++) {
                const struct brdfc_mesh *m = &sf->scene.meshes[i];
                double lo[3], hi[3], c[3], r = 0;

                if (m->n_vertices == 0)
                        continue;
                mesh_bounds(m, lo, hi);
                for (int k = 0; k < 3; k++) {
                        c[k] = 0.5 * (lo[k] + hi[k]);
                        r += 0.25 * (hi[k] - lo[k]) * (hi[k] - lo[k]);
                }
                snprintf(what, sizeof(what), "meshes[%u] (%.256s)", i,
                         base_name(sf->mesh_paths ? sf->mesh_paths[i] : NULL));
                n_objects++;
                n_visible += check_object(&w, &v, what, c, sqrt(r)) == SIGHT_VISIBLE;
        }
        for (uint32_t i = 0; i < sf->scene.n_spheres; i++) {
                const struct brdfc_sphere *s = &sf->scene.spheres[i];

                snprintf(what, sizeof(what), "spheres[%u]", i);
                n_objects++;
                n_visible += check_object(&w, &v, what, s->center, s->radius) == SIGHT_VISIBLE;
        }
        if (n_objects > 0 && n_visible == 0)
                add(&w, "no object of the scene covers a pixel: the image will be empty");
        if (w.r < 0) {
                coverage_free(w.msgs);
                return w.r;
        }
        *msgs = w.msgs;
        return (int)w.n;
}

void coverage_free(char **msgs)
{
        for (size_t i = 0; msgs && msgs[i]; i++)
                free(msgs[i]);
        free(msgs);
}
