/* The shadow terminator on smooth-shaded coarse meshes (issue 4).
 *
 * A coarse icosphere (80 and 320 triangles) with exact unit-sphere vertex
 * normals, diffuse only, one directional light from the side, orthographic
 * camera. The expected value of every pixel is computed here, independently
 * of the renderer: the test casts the pixel's camera ray against the
 * triangle list itself (Moller-Trumbore in double), interpolates the vertex
 * normals with the barycentrics and takes kd/pi * E * max(0, N.L).
 *
 *  A. a lone convex sphere: every pixel with N.L > 0.05 must get at least
 *     half of its Lambert value (the old offset along Ng sent the shadow
 *     ray into the mesh where Ng.L < 0 < N.L: black facets). The path
 *     integrator with 3 bounces must add nothing (a convex object cannot
 *     light itself): continuation rays must not leak. One sample per
 *     pixel: the camera ray goes through the pixel centre, where the
 *     expectation is computed.
 *  B. real occlusion survives the self-skip: a quad between the light and
 *     the sphere's upper half (y > 0) shadows it completely, both as a
 *     separate flat mesh and as extra triangles of the sphere's own mesh.
 *  C. a smooth bowl shadows its own inner wall (light 30 deg above the
 *     rim): shadowed where the analytic shadow ray leaves the bowl's
 *     sphere well below the rim, lit where it leaves well above it.
 *  D. the self-skip alone: one flat triangle whose vertex normals are all
 *     tilted 60 deg, lit from 11 deg below its plane (N.L > 0 > Ng.L).
 *     The lifted origin does not clear the facet's own plane there: with
 *     the lift but without skipping the hit primitive (measured by
 *     disabling the skip), 934 of its 3864 pixels went black in `direct`.
 *     (The code before the fix passes this one: its origin below the
 *     facet sees nothing. Cases A-C are the ones it fails.) */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "brdf.h"
#include "render.h"
#include "rtest.h"
#include "scene.h"

#define W 96
#define H 96
#define HALF 1.25 /* ortho_height / 2 */

static struct render_device *dev;

static double dot(const double a[3], const double b[3])
{
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void normalize(double v[3])
{
        double l = sqrt(dot(v, v));

        for (int k = 0; k < 3; k++)
                v[k] /= l;
}

/* What the test's own ray cast found under a pixel. */
struct px_hit {
        bool hit;
        double P[3], N[3]; /* N: interpolated, unit, towards the camera */
};

/* Closest hit of the ray (ox, oy, 5) + t (0, 0, -1) over all triangles. */
static struct px_hit cast(const struct rmesh *m, double ox, double oy)
{
        struct px_hit h = { .hit = false };
        double best = INFINITY, o[3] = { ox, oy, 5 }, d[3] = { 0, 0, -1 };

        for (uint32_t t = 0; t < m->nt; t++) {
                const float *p[3];
                double e1[3], e2[3], pv[3], tv[3], qv[3], det, u, v, tt;

                for (int i = 0; i < 3; i++)
                        p[i] = m->pos + 3 * (size_t)m->idx[3 * t + i];
                for (int k = 0; k < 3; k++) {
                        e1[k] = (double)p[1][k] - p[0][k];
                        e2[k] = (double)p[2][k] - p[0][k];
                        tv[k] = o[k] - p[0][k];
                }
                pv[0] = d[1] * e2[2] - d[2] * e2[1];
                pv[1] = d[2] * e2[0] - d[0] * e2[2];
                pv[2] = d[0] * e2[1] - d[1] * e2[0];
                det = dot(e1, pv);
                if (fabs(det) < 1e-14)
                        continue;
                u = dot(tv, pv) / det;
                qv[0] = tv[1] * e1[2] - tv[2] * e1[1];
                qv[1] = tv[2] * e1[0] - tv[0] * e1[2];
                qv[2] = tv[0] * e1[1] - tv[1] * e1[0];
                v = dot(d, qv) / det;
                tt = dot(e2, qv) / det;
                if (u < 0 || v < 0 || u + v > 1 || tt <= 0 || tt >= best)
                        continue;
                best = tt;
                h.hit = true;
                for (int k = 0; k < 3; k++) {
                        const float *n0 = m->nrm + 3 * (size_t)m->idx[3 * t];
                        const float *n1 = m->nrm + 3 * (size_t)m->idx[3 * t + 1];
                        const float *n2 = m->nrm + 3 * (size_t)m->idx[3 * t + 2];

                        h.P[k] = o[k] + tt * d[k];
                        h.N[k] = (1 - u - v) * n0[k] + u * n1[k] + v * n2[k];
                }
        }
        if (h.hit) {
                normalize(h.N);
                if (h.N[2] < 0) /* two-sided shading: towards the camera */
                        for (int k = 0; k < 3; k++)
                                h.N[k] = -h.N[k];
        }
        return h;
}

struct setup {
        double wi[3];   /* towards the light */
        double E;       /* irradiance (grey) */
        double kd;
        enum render_integrator integ;
        uint32_t depth, spp;
        bool no_packets;
};

static struct image *render(const struct scene *s, const struct setup *st)
{
        struct light_desc light = { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = (float)st->E,
                                    .casts_shadows = true };
        struct brdf_params mat = { BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 20,
                                   { (float)st->kd, (float)st->kd, (float)st->kd }, { 0, 0, 0 } };
        struct render_request req;
        struct render_report rep;
        struct image *img = NULL;
        struct core_error err;

        for (int k = 0; k < 3; k++)
                light.direction[k] = (float)-st->wi[k];
        render_request_init(&req);
        req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 }, .up = { 0, 1, 0 },
                                           .ortho_height = (float)(2 * HALF), .width = W, .height = H };
        req.lights = &light;
        req.light_count = 1;
        req.materials = &mat;
        req.material_count = 1;
        req.integrator = st->integ;
        req.max_depth = st->depth;
        req.spp = st->spp;
        req.russian_roulette = false;
        req.no_packets = st->no_packets;
        req.threads = 2;
        REQUIRE(render_run(s, &req, NULL, &img, &rep, &err) == 0, "render: %s", err.msg);
        CHECK(rep.nonfinite_samples == 0, "non-finite samples %llu", (unsigned long long)rep.nonfinite_samples);
        return img;
}

static double pixel_x(int x)
{
        return (2.0 * (x + 0.5) / W - 1) * HALF;
}

static double pixel_y(int y)
{
        return (1 - 2.0 * (y + 0.5) / H) * HALF;
}

/* Classification of a pixel by the test: which pixels it checks and how. */
enum px_class { PX_SKIP, PX_LIT, PX_SHADOWED };
typedef enum px_class (*classify_fn)(const struct px_hit *h, const double wi[3], void *ud);

struct tally {
        unsigned lit, dark, shadowed, leaked, over;
        double min_ratio, max_ratio, max_shadow;
};

static struct tally check_image(const struct image *img, const struct rmesh *geo, const struct setup *st,
                                classify_fn cls, void *ud)
{
        struct tally t = { .min_ratio = INFINITY, .max_ratio = 0, .max_shadow = 0 };

        for (int y = 0; y < H; y++) {
                for (int x = 0; x < W; x++) {
                        struct px_hit h = cast(geo, pixel_x(x), pixel_y(y));
                        const float *px = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                        enum px_class c;
                        double want, ratio;

                        if (!h.hit || px[3] != 1.0f)
                                continue; /* silhouette: hit or miss is rounding */
                        c = cls(&h, st->wi, ud);
                        if (c == PX_SHADOWED) {
                                t.shadowed++;
                                t.max_shadow = fmax(t.max_shadow, px[0]);
                                if (px[0] > 1e-6f)
                                        t.leaked++;
                                continue;
                        }
                        if (c != PX_LIT)
                                continue;
                        want = st->kd / M_PI * st->E * dot(h.N, st->wi);
                        ratio = px[0] / want;
                        t.lit++;
                        t.min_ratio = fmin(t.min_ratio, ratio);
                        t.max_ratio = fmax(t.max_ratio, ratio);
                        if (ratio < 0.5)
                                t.dark++;
                        if (ratio > 1.01)
                                t.over++;
                }
        }
        return t;
}

static void report(const char *name, const struct tally *t)
{
        printf("%-34s lit px %5u: dark (< 50%% Lambert) %4u, ratio min %.4f max %.4f, over 1%% %u; "
               "shadowed px %5u: leaked %u (max %.3g)\n",
               name, t->lit, t->dark, t->min_ratio, t->max_ratio, t->over, t->shadowed, t->leaked, t->max_shadow);
}

/* --- A: lone sphere ------------------------------------------------------------------- */

static enum px_class cls_sphere(const struct px_hit *h, const double wi[3], void *ud)
{
        (void)ud;
        return dot(h->N, wi) > 0.05 ? PX_LIT : PX_SKIP;
}

static struct scene *make_scene(const struct rmesh *m, const struct rmesh *extra)
{
        struct scene_mesh_desc md[2] = {
                { m->pos, m->idx, m->nrm, m->nv, m->nt, 0, NULL },
        };
        struct scene_desc d = { .meshes = md, .mesh_count = 1 };
        struct scene *s;
        struct core_error err;

        if (extra) {
                md[1] = (struct scene_mesh_desc){ extra->pos, extra->idx, extra->nrm, extra->nv, extra->nt, 0, NULL };
                d.mesh_count = 2;
        }
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        return s;
}

static void test_sphere(unsigned levels)
{
        struct rmesh m;
        struct setup st = { .E = 3, .kd = 0.8, .spp = 1, .depth = 1 };
        struct scene *s;
        char name[96];
        static const struct { enum render_integrator integ; bool no_packets; uint32_t depth, spp; } runs[] = {
                { RENDER_INTEGRATOR_DIRECT, false, 1, 1 },
                { RENDER_INTEGRATOR_DIRECT, true, 1, 1 },
                { RENDER_INTEGRATOR_PATH, false, 1, 1 },
                { RENDER_INTEGRATOR_PATH, false, 3, 1 }, /* 1 spp: pixel centres, as the expectation */
        };

        rmesh_icosphere(levels, 1.0f, &m);
        s = make_scene(&m, NULL);
        st.wi[0] = 1;
        st.wi[1] = 0.3;
        st.wi[2] = 0.25;
        normalize(st.wi);
        for (size_t r = 0; r < sizeof(runs) / sizeof(runs[0]); r++) {
                struct image *img;
                struct tally t;

                st.integ = runs[r].integ;
                st.no_packets = runs[r].no_packets;
                st.depth = runs[r].depth;
                st.spp = runs[r].spp;
                img = render(s, &st);
                t = check_image(img, &m, &st, cls_sphere, NULL);
                snprintf(name, sizeof(name), "A sphere %u tris %s%s d%u", m.nt, render_integrator_name(st.integ),
                         st.no_packets ? " single" : "", st.depth);
                report(name, &t);
                CHECK(t.lit > 1500, "%s: enough lit pixels (%u)", name, t.lit);
                CHECK(t.dark == 0, "%s: %u lit pixels darker than 50%% of Lambert (min ratio %.4f)", name, t.dark,
                      t.min_ratio);
                /* Diffuse only, convex: nothing can add light (bounces must not leak). */
                CHECK(t.over == 0, "%s: %u pixels above Lambert by > 1%% (max ratio %.4f)", name, t.over,
                      t.max_ratio);
                image_free(img);
        }
        scene_free(s);
        rmesh_free(&m);
}

/* --- B: occluder quad over the upper half ------------------------------------------- */

/* Quad in the plane through 3 wi perpendicular to wi, y in [0, 3], the
 * other axis in [-3, 3]: blocks exactly the points with y > 0. */
static void make_quad(const double wi[3], bool with_normals, struct rmesh *q)
{
        double e2[3] = { -wi[2], 0, wi[0] };
        static const uint32_t idx[6] = { 0, 1, 2, 0, 2, 3 };
        double c[4][2] = { { 0, -3 }, { 3, -3 }, { 3, 3 }, { 0, 3 } };

        normalize(e2);
        q->pos = malloc(12 * sizeof(float));
        q->idx = malloc(sizeof(idx));
        REQUIRE(q->pos && q->idx, "oom");
        memcpy(q->idx, idx, sizeof(idx));
        for (int i = 0; i < 4; i++) {
                q->pos[3 * i + 0] = (float)(3 * wi[0] + c[i][1] * e2[0]);
                q->pos[3 * i + 1] = (float)c[i][0];
                q->pos[3 * i + 2] = (float)(3 * wi[2] + c[i][1] * e2[2]);
        }
        q->nrm = NULL;
        if (with_normals) {
                q->nrm = malloc(12 * sizeof(float));
                REQUIRE(q->nrm, "oom");
                for (int i = 0; i < 12; i++)
                        q->nrm[i] = (float)-wi[i % 3];
        }
        q->nv = 4;
        q->nt = 2;
}

/* Appends b's triangles to a (same mesh, one geometry). */
static void merge(struct rmesh *a, const struct rmesh *b)
{
        uint32_t nv = a->nv + b->nv, nt = a->nt + b->nt;

        a->pos = realloc(a->pos, 3 * sizeof(float) * nv);
        a->nrm = realloc(a->nrm, 3 * sizeof(float) * nv);
        a->idx = realloc(a->idx, 3 * sizeof(uint32_t) * nt);
        REQUIRE(a->pos && a->nrm && a->idx, "oom");
        memcpy(a->pos + 3 * a->nv, b->pos, 3 * sizeof(float) * b->nv);
        memcpy(a->nrm + 3 * a->nv, b->nrm, 3 * sizeof(float) * b->nv);
        for (uint32_t i = 0; i < 3 * b->nt; i++)
                a->idx[3 * a->nt + i] = b->idx[i] + a->nv;
        a->nv = nv;
        a->nt = nt;
}

static enum px_class cls_occluded(const struct px_hit *h, const double wi[3], void *ud)
{
        (void)ud;
        if (!(dot(h->N, wi) > 0.05) || fabs(h->P[1]) < 0.03)
                return PX_SKIP;
        return h->P[1] > 0 ? PX_SHADOWED : PX_LIT;
}

static void test_occluder(bool same_mesh)
{
        struct rmesh m, q;
        struct setup st = { .E = 3, .kd = 0.8, .spp = 1, .depth = 1 };
        struct scene *s;
        static const struct { enum render_integrator integ; bool no_packets; } runs[] = {
                { RENDER_INTEGRATOR_DIRECT, false },
                { RENDER_INTEGRATOR_DIRECT, true },
                { RENDER_INTEGRATOR_PATH, false },
        };

        st.wi[0] = 1;
        st.wi[2] = 0.25;
        normalize(st.wi);
        rmesh_icosphere(2, 1.0f, &m);
        make_quad(st.wi, same_mesh, &q);
        if (same_mesh)
                merge(&m, &q);
        s = make_scene(&m, same_mesh ? NULL : &q);
        for (size_t r = 0; r < sizeof(runs) / sizeof(runs[0]); r++) {
                struct image *img;
                struct tally t;
                char name[96];

                st.integ = runs[r].integ;
                st.no_packets = runs[r].no_packets;
                img = render(s, &st);
                t = check_image(img, &m, &st, cls_occluded, NULL);
                snprintf(name, sizeof(name), "B occluder %s %s%s", same_mesh ? "same mesh" : "own mesh",
                         render_integrator_name(st.integ), st.no_packets ? " single" : "");
                report(name, &t);
                CHECK(t.shadowed > 1000 && t.lit > 1000, "%s: enough pixels (%u shadowed, %u lit)", name,
                      t.shadowed, t.lit);
                CHECK(t.leaked == 0, "%s: %u pixels behind the occluder are lit (max %.3g)", name, t.leaked,
                      t.max_shadow);
                CHECK(t.dark == 0, "%s: %u unoccluded pixels darker than 50%% of Lambert", name, t.dark);
                image_free(img);
        }
        scene_free(s);
        rmesh_free(&m);
        rmesh_free(&q);
}

/* --- C: bowl shadowing itself ---------------------------------------------------------- */

/* Where the shadow ray of an inner-wall point leaves the sphere of radius
 * r: below the rim plane (z < 0) it runs into the bowl's wall. */
static enum px_class cls_bowl(const struct px_hit *h, const double wi[3], void *ud)
{
        double r = *(const double *)ud, pw = dot(h->P, wi), pp = dot(h->P, h->P), t, qz;

        if (!(dot(h->N, wi) > 0.05) || h->P[2] > -0.1)
                return PX_SKIP; /* only the inner wall, away from the rim */
        t = -pw + sqrt(pw * pw - (pp - r * r));
        qz = h->P[2] + t * wi[2];
        if (qz < -0.15)
                return PX_SHADOWED;
        return qz > 0.15 ? PX_LIT : PX_SKIP;
}

static void test_bowl(void)
{
        struct rmesh m;
        struct setup st = { .E = 3, .kd = 0.8, .spp = 1, .depth = 1 };
        struct scene *s;
        double r = 1.0;
        static const struct { enum render_integrator integ; bool no_packets; } runs[] = {
                { RENDER_INTEGRATOR_DIRECT, false },
                { RENDER_INTEGRATOR_DIRECT, true },
                { RENDER_INTEGRATOR_PATH, false },
        };

        rmesh_bowl(16, (float)r, 0.05f, &m);
        m.nrm = malloc(3 * sizeof(float) * m.nv);
        REQUIRE(m.nrm, "oom");
        for (uint32_t i = 0; i < m.nv; i++) { /* radial: smooth walls */
                double p[3] = { m.pos[3 * i], m.pos[3 * i + 1], m.pos[3 * i + 2] };

                normalize(p);
                for (int k = 0; k < 3; k++)
                        m.nrm[3 * i + k] = (float)p[k];
        }
        st.wi[0] = -cos(M_PI / 6);
        st.wi[2] = sin(M_PI / 6);
        s = make_scene(&m, NULL);
        for (size_t i = 0; i < sizeof(runs) / sizeof(runs[0]); i++) {
                struct image *img;
                struct tally t;
                char name[96];

                st.integ = runs[i].integ;
                st.no_packets = runs[i].no_packets;
                img = render(s, &st);
                t = check_image(img, &m, &st, cls_bowl, &r);
                snprintf(name, sizeof(name), "C bowl %u tris %s%s", m.nt, render_integrator_name(st.integ),
                         st.no_packets ? " single" : "");
                report(name, &t);
                CHECK(t.shadowed > 500 && t.lit > 300, "%s: enough pixels (%u shadowed, %u lit)", name, t.shadowed,
                      t.lit);
                CHECK(t.leaked == 0, "%s: %u self-shadowed pixels are lit (max %.3g)", name, t.leaked, t.max_shadow);
                CHECK(t.dark == 0, "%s: %u lit pixels darker than 50%% of Lambert (min ratio %.4f)", name, t.dark,
                      t.min_ratio);
                image_free(img);
        }
        scene_free(s);
        rmesh_free(&m);
}

/* --- D: tilted normals on one triangle ------------------------------------------------- */

static void test_tilted(void)
{
        static const float pos[9] = { -1.2f, -1.1f, 0, 1.2f, -1.1f, 0, 0, 1.1f, 0 };
        static const uint32_t idx[3] = { 0, 1, 2 };
        const float a = (float)(M_PI / 3);
        float nrm[9];
        struct rmesh m = { .nv = 3, .nt = 1 };
        struct setup st = { .E = 3, .kd = 0.8, .spp = 1, .depth = 1 };
        struct scene *s;
        static const struct { enum render_integrator integ; bool no_packets; } runs[] = {
                { RENDER_INTEGRATOR_DIRECT, false },
                { RENDER_INTEGRATOR_DIRECT, true },
                { RENDER_INTEGRATOR_PATH, false },
        };

        for (int i = 0; i < 3; i++) {
                nrm[3 * i] = sinf(a);
                nrm[3 * i + 1] = 0;
                nrm[3 * i + 2] = cosf(a);
        }
        m.pos = (float *)pos;
        m.idx = (uint32_t *)idx;
        m.nrm = nrm;
        st.wi[0] = 1;
        st.wi[2] = -0.2;
        normalize(st.wi);
        s = make_scene(&m, NULL);
        for (size_t i = 0; i < sizeof(runs) / sizeof(runs[0]); i++) {
                struct image *img;
                struct tally t;
                char name[96];

                st.integ = runs[i].integ;
                st.no_packets = runs[i].no_packets;
                img = render(s, &st);
                t = check_image(img, &m, &st, cls_sphere, NULL);
                snprintf(name, sizeof(name), "D tilted normals %s%s", render_integrator_name(st.integ),
                         st.no_packets ? " single" : "");
                report(name, &t);
                CHECK(t.lit > 1500, "%s: enough lit pixels (%u)", name, t.lit);
                CHECK(t.dark == 0, "%s: %u pixels darker than 50%% of Lambert (min ratio %.4f)", name, t.dark,
                      t.min_ratio);
                CHECK(t.over == 0, "%s: %u pixels above Lambert by > 1%%", name, t.over);
                image_free(img);
        }
        scene_free(s);
}

int main(void)
{
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        test_sphere(1);
        test_sphere(2);
        test_occluder(false);
        test_occluder(true);
        test_bowl();
        test_tilted();
        render_device_free(dev);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
