/* Closed-form images: scenes whose every pixel is known analytically,
 * rendered, written to a float EXR, read back with OpenEXRCore and
 * compared pixel by pixel with the formula, for every model (exact pow,
 * analytic normalization). The formulas below are written from the paper's
 * Table 1 and docs/render.md, independently of the BRDF core's code.
 *
 *  A. a unit sphere (Embree sphere point) under a directional light with
 *     shadow rays on, orthographic camera, ambient term;
 *  B. a plane under a point light seen by a pinhole camera (non-square).
 *
 * Tolerance: |got - want| <= 1e-4 |want| + 2e-6 peak. The absolute floor
 * covers terminator pixels where N.L ~ 1e-3 and the float hit point's
 * rounding (~1e-7) alone is a 1e-4 relative change. */
#include <errno.h>
#include <math.h>
#include <string.h>

#include "brdf.h"
#include "exr.h"
#include "render.h"
#include "rtest.h"
#include "spec_oracle.h"
#include "scene.h"

static struct render_device *dev;

struct expect {
        bool hit;
        double rgb[3], diffuse[3], specular[3], N[3], depth;
};

struct compare {
        double max_rel, peak;
        unsigned pixels, bad, skipped;
};

static void cmp_px(struct compare *c, double got, double want, const char *what, int x, int y)
{
        double err = fabs(got - want);

        if (fabs(want) > 0.01 * c->peak && err / fabs(want) > c->max_rel)
                c->max_rel = err / fabs(want);
        if (err > 1e-4 * fabs(want) + 2e-6 * c->peak) {
                if (c->bad++ < 5)
                        fprintf(stderr, "  %s at (%d,%d): got %.9g want %.9g\n", what, x, y, got, want);
        }
}

static void compare_image(const struct rexr *e, struct expect *(*fn)(int, int, void *), void *ud,
                          struct compare *c)
{
        const float *R = rexr_channel(e, "R"), *G = rexr_channel(e, "G"), *B = rexr_channel(e, "B");
        const float *A = rexr_channel(e, "A"), *Z = rexr_channel(e, "Z");
        const float *dR = rexr_channel(e, "diffuse.R"), *sG = rexr_channel(e, "specular.G");
        const float *NX = rexr_channel(e, "N.X"), *NZ = rexr_channel(e, "N.Z");

        REQUIRE(R && G && B && A && Z && dR && sG && NX && NZ, "channels present");
        for (int y = 0; y < e->height; y++) {
                for (int x = 0; x < e->width; x++) {
                        size_t i = (size_t)y * e->width + x;
                        struct expect *w = fn(x, y, ud);

                        if (!w) {
                                c->skipped++;
                                continue;
                        }
                        c->pixels++;
                        cmp_px(c, R[i], w->rgb[0], "R", x, y);
                        cmp_px(c, G[i], w->rgb[1], "G", x, y);
                        cmp_px(c, B[i], w->rgb[2], "B", x, y);
                        cmp_px(c, dR[i], w->diffuse[0], "diffuse.R", x, y);
                        cmp_px(c, sG[i], w->specular[1], "specular.G", x, y);
                        if (A[i] != (w->hit ? 1.0f : 0.0f) && c->bad++ < 5)
                                fprintf(stderr, "  A at (%d,%d): %g\n", x, y, (double)A[i]);
                        if (w->hit && (fabs(Z[i] - w->depth) > 1e-5 * w->depth ||
                                       fabs(NX[i] - w->N[0]) > 1e-5 || fabs(NZ[i] - w->N[2]) > 1e-5) &&
                            c->bad++ < 5)
                                fprintf(stderr, "  Z/N at (%d,%d): %g vs %g\n", x, y, (double)Z[i], w->depth);
                }
        }
}

/* --- scene A: sphere, directional light, orthographic ------------------------------- */

struct scene_a {
        int w, h;
        double half, E[3], wi[3], ambient[3], n;
        struct brdf_params p;
        struct expect out;
};

static struct expect *expect_a(int x, int y, void *ud)
{
        struct scene_a *a = ud;
        double sx = (2.0 * (x + 0.5) / a->w - 1) * a->half, sy = (1 - 2.0 * (y + 0.5) / a->h) * a->half;
        double r2 = sx * sx + sy * sy, V[3] = { 0, 0, 1 }, nl, fs;
        struct expect *o = &a->out;

        memset(o, 0, sizeof(*o));
        if (fabs(sqrt(r2) - 1) < 2e-3)
                return NULL; /* silhouette: hit or miss is rounding */
        if (r2 >= 1)
                return o;
        o->hit = true;
        o->N[0] = sx;
        o->N[1] = sy;
        o->N[2] = sqrt(1 - r2);
        o->depth = 5 - o->N[2];
        nl = dot(o->N, a->wi);
        fs = spec_fcos(a->p.model, a->n, o->N, V, a->wi);
        for (int k = 0; k < 3; k++) {
                o->diffuse[k] = a->E[k] * a->p.kd[k] * fmax(0, nl) / M_PI;
                o->specular[k] = a->E[k] * a->p.ks[k] * fs;
                o->rgb[k] = a->ambient[k] * a->p.kd[k] + o->diffuse[k] + o->specular[k];
        }
        return o;
}

static const uint32_t all_layers = IMAGE_LAYER_BIT(IMAGE_LAYER_DIFFUSE) | IMAGE_LAYER_BIT(IMAGE_LAYER_SPECULAR) |
                                   IMAGE_LAYER_BIT(IMAGE_LAYER_NORMAL) | IMAGE_LAYER_BIT(IMAGE_LAYER_DEPTH);

static void render_to_exr(const struct scene *s, const struct render_request *req, const char *path,
                          struct rexr *e)
{
        struct image *img = NULL;
        struct render_report rep;
        struct exr_write_options o;
        struct core_error err;

        REQUIRE(render_run(s, req, NULL, &img, &rep, &err) == 0, "render: %s", err.msg);
        CHECK(rep.nonfinite_samples == 0, "non-finite samples %llu", (unsigned long long)rep.nonfinite_samples);
        exr_write_options_default(&o);
        o.compression = EXR_OUT_COMPRESSION_ZIP;
        REQUIRE(exr_write_path_atomic(img, &o, path, &err) == 0, "exr: %s", err.msg);
        image_free(img);
        REQUIRE(rexr_read(path, e) == 0, "read back %s", path);
}

static void test_sphere(const struct scene *s, enum brdf_model model, enum render_integrator integ)
{
        struct scene_a a = { .w = 64, .h = 64, .half = 1.25, .E = { 2.0, 1.6, 1.2 }, .ambient = { 0.05, 0.04, 0.03 },
                             .n = 20 };
        struct light_desc light = { .type = LIGHT_DIRECTIONAL, .color = { 1, 0.8f, 0.6f }, .intensity = 2,
                                    .casts_shadows = true };
        struct render_request req;
        struct compare c = { .peak = 0 };
        struct rexr e;
        char path[256];
        double d[3] = { 0.3, 0.5, 1 };

        normalize(d);
        for (int k = 0; k < 3; k++) {
                a.wi[k] = (float)d[k];
                light.direction[k] = (float)-d[k];
                a.wi[k] = -(double)light.direction[k];
        }
        normalize(a.wi);
        a.p = (struct brdf_params){ model, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 20, { 0.3f, 0.2f, 0.1f },
                                    { 0.6f, 0.6f, 0.6f } };
        render_request_init(&req);
        req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 }, .up = { 0, 1, 0 },
                                           .ortho_height = 2.5f, .width = 64, .height = 64 };
        req.lights = &light;
        req.light_count = 1;
        req.materials = &a.p;
        req.material_count = 1;
        req.integrator = integ;
        req.max_depth = 1;
        req.layers = all_layers;
        if (integ == RENDER_INTEGRATOR_DIRECT) {
                for (int k = 0; k < 3; k++)
                        req.ambient[k] = (float)a.ambient[k];
        } else {
                memset(a.ambient, 0, sizeof(a.ambient));
        }
        for (int k = 0; k < 3; k++)
                a.E[k] = (double)light.color[k] * light.intensity;
        a.ambient[0] = req.ambient[0];
        a.ambient[1] = req.ambient[1];
        a.ambient[2] = req.ambient[2];
        snprintf(path, sizeof(path), "closed_sphere_%s_%s.exr", brdf_model_name(model), render_integrator_name(integ));
        render_to_exr(s, &req, path, &e);
        CHECK(e.width == 64 && e.height == 64, "size %dx%d", e.width, e.height);
        /* peak: the brightest expected value */
        for (int y = 0; y < a.h; y++)
                for (int x = 0; x < a.w; x++) {
                        struct expect *w = expect_a(x, y, &a);

                        for (int k = 0; w && k < 3; k++)
                                c.peak = fmax(c.peak, w->rgb[k]);
                }
        compare_image(&e, expect_a, &a, &c);
        printf("sphere %-18s %-6s: %u px compared, %u skipped (silhouette), max rel err %.3g (px > 1%% of peak %.3g), bad %u\n",
               brdf_model_name(model), render_integrator_name(integ), c.pixels, c.skipped, c.max_rel, c.peak, c.bad);
        CHECK(c.bad == 0, "%s: %u pixels off", path, c.bad);
        CHECK(c.pixels > 2500, "enough pixels compared");
        rexr_free(&e);
}

/* --- scene B: plane, point light, pinhole ------------------------------------------- */

struct scene_b {
        int w, h;
        double eye[3], fwd[3], right[3], up[3], tan_half, aspect, light[3], I, n;
        struct brdf_params p;
        struct expect out;
};

static struct expect *expect_b(int x, int y, void *ud)
{
        struct scene_b *b = ud;
        double sx = (2.0 * (x + 0.5) / b->w - 1) * b->tan_half * b->aspect;
        double sy = (1 - 2.0 * (y + 0.5) / b->h) * b->tan_half, d[3], P[3], L[3], V[3], t, d2, fs, nl;
        struct expect *o = &b->out;

        memset(o, 0, sizeof(*o));
        for (int k = 0; k < 3; k++)
                d[k] = b->fwd[k] + sx * b->right[k] + sy * b->up[k];
        normalize(d);
        if (d[2] >= 0)
                return o;
        t = -b->eye[2] / d[2];
        for (int k = 0; k < 3; k++)
                P[k] = b->eye[k] + t * d[k];
        if (fabs(P[0]) > 4.99 || fabs(P[1]) > 4.99)
                return fabs(P[0]) > 5.01 || fabs(P[1]) > 5.01 ? o : NULL;
        o->hit = true;
        o->depth = t;
        o->N[2] = 1;
        for (int k = 0; k < 3; k++) {
                L[k] = b->light[k] - P[k];
                V[k] = -d[k];
        }
        d2 = dot(L, L);
        normalize(L);
        nl = L[2];
        fs = spec_fcos(b->p.model, b->n, o->N, V, L);
        for (int k = 0; k < 3; k++) {
                o->diffuse[k] = b->I / d2 * b->p.kd[k] * fmax(0, nl) / M_PI;
                o->specular[k] = b->I / d2 * b->p.ks[k] * fs;
                o->rgb[k] = o->diffuse[k] + o->specular[k];
        }
        return o;
}

static void test_plane(const struct scene *s, enum brdf_model model)
{
        struct scene_b b = { .w = 48, .h = 40, .eye = { 0.3, -2, 3 }, .light = { 0.5, 0.5, 1.5 }, .I = 3, .n = 50 };
        struct light_desc light = { .type = LIGHT_POINT, .color = { 1, 1, 1 }, .intensity = 3,
                                    .position = { 0.5f, 0.5f, 1.5f }, .casts_shadows = true };
        double upv[3] = { 0, 0, 1 };
        struct render_request req;
        struct compare c = { 0 };
        struct rexr e;
        char path[256];

        for (int k = 0; k < 3; k++)
                b.fwd[k] = -b.eye[k];
        normalize(b.fwd);
        /* right = fwd x up, up' = right x fwd (camera.h's convention) */
        b.right[0] = b.fwd[1] * upv[2] - b.fwd[2] * upv[1];
        b.right[1] = b.fwd[2] * upv[0] - b.fwd[0] * upv[2];
        b.right[2] = b.fwd[0] * upv[1] - b.fwd[1] * upv[0];
        normalize(b.right);
        b.up[0] = b.right[1] * b.fwd[2] - b.right[2] * b.fwd[1];
        b.up[1] = b.right[2] * b.fwd[0] - b.right[0] * b.fwd[2];
        b.up[2] = b.right[0] * b.fwd[1] - b.right[1] * b.fwd[0];
        b.tan_half = tan(30 * M_PI / 180);
        b.aspect = (double)b.w / b.h;
        b.p = (struct brdf_params){ model, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 50, { 0.4f, 0.3f, 0.2f },
                                    { 0.5f, 0.5f, 0.5f } };
        render_request_init(&req);
        req.camera = (struct camera_desc){ .projection = CAMERA_PINHOLE, .eye = { 0.3f, -2, 3 }, .up = { 0, 0, 1 },
                                           .fov_y_deg = 60, .width = 48, .height = 40 };
        req.lights = &light;
        req.light_count = 1;
        req.materials = &b.p;
        req.material_count = 1;
        req.layers = all_layers;
        req.threads = 2;
        snprintf(path, sizeof(path), "closed_plane_%s.exr", brdf_model_name(model));
        render_to_exr(s, &req, path, &e);
        for (int y = 0; y < b.h; y++)
                for (int x = 0; x < b.w; x++) {
                        struct expect *w = expect_b(x, y, &b);

                        for (int k = 0; w && k < 3; k++)
                                c.peak = fmax(c.peak, w->rgb[k]);
                }
        compare_image(&e, expect_b, &b, &c);
        printf("plane  %-18s direct: %u px compared, max rel err %.3g, bad %u\n", brdf_model_name(model), c.pixels,
               c.max_rel, c.bad);
        CHECK(c.bad == 0, "%s: %u pixels off", path, c.bad);
        CHECK(c.pixels > 1500, "enough pixels compared (%u)", c.pixels);
        rexr_free(&e);
}

int main(void)
{
        float sphere[4] = { 0, 0, 0, 1 };
        struct scene_spheres_desc sd = { sphere, 1, 0 };
        struct scene_desc dsph = { .sphere_sets = &sd, .sphere_set_count = 1 };
        struct rmesh plane;
        struct scene_mesh_desc md;
        struct scene_desc dpl = { .meshes = &md, .mesh_count = 1 };
        struct scene *ssph, *spl;
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        REQUIRE(scene_create(dev, &dsph, NULL, &ssph, NULL, &err) == 0, "%s", err.msg);
        rmesh_plane(5, 0, &plane);
        md = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 0, NULL };
        REQUIRE(scene_create(dev, &dpl, NULL, &spl, NULL, &err) == 0, "%s", err.msg);
        for (int m = 0; m < BRDF_MODEL_COUNT; m++) {
                test_sphere(ssph, (enum brdf_model)m, RENDER_INTEGRATOR_DIRECT);
                test_plane(spl, (enum brdf_model)m);
        }
        /* The path tracer with one bounce and a delta light is the same formula. */
        test_sphere(ssph, BRDF_BLINN_HEIGHTFIELD, RENDER_INTEGRATOR_PATH);
        test_sphere(ssph, BRDF_PHONG, RENDER_INTEGRATOR_PATH);
        scene_free(ssph);
        scene_free(spl);
        rmesh_free(&plane);
        render_device_free(dev);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
