/* Opacity per material (issue 15.1): translucent surfaces composited
 * front to back, shadows through them, determinism, furnace, bad input.
 *
 *  1. Spheres under a directional light (no shadow rays), orthographic
 *     camera, every model: a sphere of opacity a in front of an opaque
 *     one, a in {0, 0.25, 1}, and three nested translucent spheres of
 *     different colours around an opaque core. The expectation is written
 *     here, independently of the renderer: every ray/sphere crossing
 *     (both roots of each sphere), sorted by distance, each shaded as an
 *     opaque surface (ambient kd + E (kd N.L / pi + ks fcos), N turned
 *     towards the viewer) and composited front to back,
 *         C = sum_i a_i prod_{j<i} (1 - a_j) L_i,  A = sum_i a_i prod_{j<i} (1 - a_j),
 *     up to the first opaque one; also with max_layers = 1 (the second
 *     surface takes the remaining weight: the documented truncation).
 *  2. Shadow through a translucent quad: the lit plane behind it is
 *     exactly (1 - a) of the unshadowed value (direct packets, single
 *     rays, path at depth 1).
 *  2b. Shadow through a stack of K translucent quads of two alternating
 *     opacities (0.1, 0.05): the plane is lit by exactly the product of
 *     the (1 - a), formed front to back as written here, for K = 20 (the
 *     occlusion filter's recorded hits) and K = 40 (more than the
 *     filter's 32 per ray: the re-launch), direct packets, single rays
 *     and path; with max_layers 16 the ray is blocked (0) and counted in
 *     layers_truncated.
 *  3. Determinism: nested translucent icospheres with shadows: shuffled
 *     triangle order, 1/2/3 threads and tiles of 8/16/32 give the same
 *     bits; a render whose opacities are all 1 is bit-identical to one
 *     without an opacity array and plans no translucency.
 *  4. Furnace: a translucent white sphere in a uniform environment stays
 *     <= 1 + noise (path).
 *  5. Bad input: NaN, < 0, > 1 opacity, max_layers 0 or too large: named
 *     errors. */
#include <errno.h>
#include <math.h>
#include <string.h>

#include "brdf.h"
#include "render.h"
#include "rtest.h"
#include "spec_oracle.h"
#include "scene.h"

static struct render_device *dev;

/* --- 1. spheres, composited ------------------------------------------------------- */

#define W 64
#define MAXS 4

struct sph_scene {
        unsigned count;
        double c[MAXS][3], r[MAXS];
        struct brdf_params p[MAXS];
        float opacity[MAXS];
        double E[3], wi[3], ambient[3], half;
        uint32_t max_layers;
};

struct crossing {
        double t;
        unsigned s;
};

static int by_t(const void *a, const void *b)
{
        double x = ((const struct crossing *)a)->t, y = ((const struct crossing *)b)->t;

        return x < y ? -1 : x > y;
}

/* Expected RGBA of pixel (x, y); false near a silhouette (hit or miss is
 * rounding there). */
static bool expect_px(const struct sph_scene *sc, int x, int y, double out[4])
{
        double sx = (2.0 * (x + 0.5) / W - 1) * sc->half, sy = (1 - 2.0 * (y + 0.5) / W) * sc->half;
        double o[3] = { sx, sy, 5 }, d[3] = { 0, 0, -1 }, V[3] = { 0, 0, 1 }, w = 1;
        struct crossing cr[2 * MAXS];
        unsigned n = 0;

        memset(out, 0, 4 * sizeof(double));
        for (unsigned s = 0; s < sc->count; s++) {
                double oc[3] = { o[0] - sc->c[s][0], o[1] - sc->c[s][1], o[2] - sc->c[s][2] };
                double b = dot(oc, d), q = dot(oc, oc) - sc->r[s] * sc->r[s], disc = b * b - q;
                double rho = sqrt(oc[0] * oc[0] + oc[1] * oc[1]);

                if (fabs(rho - sc->r[s]) < 3e-3 * sc->r[s] + 2e-3)
                        return false;
                if (disc <= 0)
                        continue;
                cr[n++] = (struct crossing){ -b - sqrt(disc), s };
                cr[n++] = (struct crossing){ -b + sqrt(disc), s };
        }
        qsort(cr, n, sizeof(cr[0]), by_t);
        for (unsigned i = 0; i < n && w > 0; i++) {
                const struct brdf_params *p = &sc->p[cr[i].s];
                double P[3], N[3], a = sc->opacity[cr[i].s], nl, fs;

                for (int k = 0; k < 3; k++)
                        P[k] = o[k] + cr[i].t * d[k];
                for (int k = 0; k < 3; k++)
                        N[k] = (P[k] - sc->c[cr[i].s][k]) / sc->r[cr[i].s];
                if (dot(N, V) < 0)
                        for (int k = 0; k < 3; k++)
                                N[k] = -N[k];
                if (i >= sc->max_layers)
                        a = 1; /* truncation: this surface takes the rest */
                nl = dot(N, sc->wi);
                fs = spec_fcos(p->model, p->n, N, V, sc->wi);
                for (int k = 0; k < 3; k++)
                        out[k] += w * a * (sc->ambient[k] * p->kd[k] + sc->E[k] * (p->kd[k] * fmax(0, nl) / M_PI +
                                                                                  p->ks[k] * fs));
                out[3] += w * a;
                w *= 1 - a;
        }
        return true;
}

static struct scene *sph_build(const struct sph_scene *sc)
{
        float sp[MAXS][4];
        struct scene_spheres_desc sd[MAXS];
        struct scene_desc d = { .sphere_sets = sd, .sphere_set_count = sc->count };
        struct scene *s;
        struct core_error err;

        for (unsigned i = 0; i < sc->count; i++) {
                for (int k = 0; k < 3; k++)
                        sp[i][k] = (float)sc->c[i][k];
                sp[i][3] = (float)sc->r[i];
                sd[i] = (struct scene_spheres_desc){ sp[i], 1, i };
        }
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        return s;
}

static void sph_request(const struct sph_scene *sc, struct render_request *req, struct light_desc *light)
{
        render_request_init(req);
        req->camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 }, .up = { 0, 1, 0 },
                                            .ortho_height = (float)(2 * sc->half), .width = W, .height = W };
        *light = (struct light_desc){ .type = LIGHT_DIRECTIONAL, .color = { 1, 0.8f, 0.6f }, .intensity = 2,
                                      .casts_shadows = false };
        for (int k = 0; k < 3; k++)
                light->direction[k] = (float)-sc->wi[k];
        req->lights = light;
        req->light_count = 1;
        req->materials = sc->p;
        req->material_count = sc->count;
        req->opacity = sc->opacity;
        req->limits.max_layers = sc->max_layers;
        for (int k = 0; k < 3; k++)
                req->ambient[k] = (float)sc->ambient[k];
}

/* Renders and compares every pixel; returns the report. */
static void sph_check(const struct sph_scene *sc, enum render_integrator integ, bool packets, const char *what,
                      struct render_report *rep)
{
        struct render_request req;
        struct light_desc light;
        struct scene *s = sph_build(sc);
        struct image *img = NULL;
        struct core_error err;
        unsigned bad = 0, px = 0;
        double peak = 0, maxerr = 0;

        sph_request(sc, &req, &light);
        req.integrator = integ;
        req.max_depth = 1;
        req.no_packets = !packets;
        req.threads = 2;
        if (integ == RENDER_INTEGRATOR_PATH) {
                REQUIRE(sc->ambient[0] == 0, "path has no ambient term");
                req.spp = 1;
        }
        REQUIRE(render_run(s, &req, NULL, &img, rep, &err) == 0, "%s: %s", what, err.msg);
        CHECK(rep->nonfinite_samples == 0, "%s: non-finite samples", what);
        for (int y = 0; y < W; y++)
                for (int x = 0; x < W; x++) {
                        double e[4];

                        if (expect_px(sc, x, y, e))
                                for (int k = 0; k < 3; k++)
                                        peak = fmax(peak, e[k]);
                }
        for (int y = 0; y < W; y++) {
                for (int x = 0; x < W; x++) {
                        const float *g = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                        double e[4];

                        if (!expect_px(sc, x, y, e))
                                continue;
                        px++;
                        for (int k = 0; k < 4; k++) {
                                double err1 = fabs(g[k] - e[k]), tol = k < 3 ? 1e-4 * fabs(e[k]) + 2e-6 * peak : 1e-6;

                                maxerr = fmax(maxerr, err1 / (peak > 0 ? peak : 1));
                                if (err1 > tol && bad++ < 5)
                                        fprintf(stderr, "  %s ch %d at (%d,%d): got %.9g want %.9g\n", what, k, x, y,
                                                (double)g[k], e[k]);
                        }
                }
        }
        printf("%-44s %4u px, max err %.2g of peak %.3g, bad %u, truncated %llu\n", what, px, maxerr, peak, bad,
               (unsigned long long)rep->layers_truncated);
        CHECK(bad == 0, "%s: %u values off", what, bad);
        CHECK(px > 3000, "%s: enough pixels (%u)", what, px);
        image_free(img);
        scene_free(s);
}

static void sph_common(struct sph_scene *sc, enum brdf_model model, bool ambient)
{
        double d[3] = { 0.3, 0.5, 1 };

        normalize(d);
        memcpy(sc->wi, d, sizeof(d));
        sc->E[0] = 2.0;
        sc->E[1] = 1.6;
        sc->E[2] = 1.2;
        for (int k = 0; k < 3; k++)
                sc->ambient[k] = ambient ? 0.05 - 0.01 * k : 0;
        sc->half = 1.25;
        sc->max_layers = RENDER_DEFAULT_LAYERS;
        for (unsigned i = 0; i < MAXS; i++)
                sc->p[i] = (struct brdf_params){ model, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 20,
                                                 { 0.3f, 0.2f, 0.1f }, { 0.6f, 0.6f, 0.6f } };
}

static void test_front_back(void)
{
        static const float alphas[] = { 0.0f, 0.25f, 1.0f };
        struct render_report rep;
        char what[96];

        for (int m = 0; m < BRDF_MODEL_COUNT; m++) {
                for (unsigned ai = 0; ai < 3; ai++) {
                        struct sph_scene sc = { .count = 2 };

                        sph_common(&sc, (enum brdf_model)m, true);
                        /* front: r 0.5 at z 1.5, green-ish; back: opaque unit sphere */
                        sc.c[0][0] = 0.2;
                        sc.c[0][2] = 1.5;
                        sc.r[0] = 0.5;
                        sc.r[1] = 1.0;
                        sc.p[0].kd[0] = 0.1f;
                        sc.p[0].kd[1] = 0.5f;
                        sc.p[0].kd[2] = 0.2f;
                        sc.p[0].ks[0] = sc.p[0].ks[1] = sc.p[0].ks[2] = 0.3f;
                        sc.opacity[0] = alphas[ai];
                        sc.opacity[1] = 1.0f;
                        snprintf(what, sizeof(what), "front/back %s a=%.2f direct", brdf_model_name((enum brdf_model)m),
                                 (double)alphas[ai]);
                        sph_check(&sc, RENDER_INTEGRATOR_DIRECT, true, what, &rep);
                        CHECK(rep.layers_truncated == 0, "%s: no truncation", what);
                        if (alphas[ai] == 0.25f && m == BRDF_BLINN) {
                                snprintf(what, sizeof(what), "front/back blinn a=0.25 direct single rays");
                                sph_check(&sc, RENDER_INTEGRATOR_DIRECT, false, what, &rep);
                        }
                }
        }
}

static void test_nested(void)
{
        struct render_report rep;
        struct sph_scene sc = { .count = 4 };
        static const float kd[4][3] = { { 0.6f, 0.1f, 0.1f }, { 0.1f, 0.6f, 0.1f }, { 0.1f, 0.1f, 0.6f },
                                        { 0.5f, 0.5f, 0.4f } };

        sph_common(&sc, BRDF_BLINN, true);
        for (unsigned i = 0; i < 4; i++) {
                sc.r[i] = 1.2 - 0.3 * i; /* 1.2, 0.9, 0.6 translucent; 0.3 opaque core */
                sc.c[i][0] = 0.05 * i;   /* off-centre: silhouettes apart */
                memcpy(sc.p[i].kd, kd[i], sizeof(kd[i]));
                sc.p[i].ks[0] = sc.p[i].ks[1] = sc.p[i].ks[2] = 0.35f;
                sc.opacity[i] = i == 3 ? 1.0f : 0.2f + 0.15f * (float)i;
        }
        sc.half = 1.3;
        sph_check(&sc, RENDER_INTEGRATOR_DIRECT, true, "nested 3 translucent + core, direct", &rep);
        CHECK(rep.layers_truncated == 0, "nested: no truncation");
        /* The order matters: swapped colours give another image, so the
         * check above pins front-to-back order. Truncation: max_layers 1. */
        sc.max_layers = 1;
        sph_check(&sc, RENDER_INTEGRATOR_DIRECT, true, "nested, max_layers 1 (truncated)", &rep);
        CHECK(rep.layers_truncated > 1000, "truncated rays counted: %llu", (unsigned long long)rep.layers_truncated);
        /* path, depth 1, no ambient: stochastic pass-through, so compare
         * a many-sample mean elsewhere; here the fully opaque and fully
         * clear cases, which are deterministic. */
        sph_common(&sc, BRDF_PHONG, false);
        for (unsigned i = 0; i < 4; i++)
                sc.opacity[i] = i == 3 ? 1.0f : 0.0f;
        sph_check(&sc, RENDER_INTEGRATOR_PATH, true, "nested, opacity 0 shells, path", &rep);
}

/* The path integrator with translucency passes through a surface with
 * probability 1 - a: per pixel an unbiased estimate of the composite.
 * Two seeds give the noise (sigma of a pixel of their mean); the mean
 * image is compared with the closed form: the whole image within 4 sigma
 * of its mean, and at most 5 % of the pixels beyond 4 sigma. */
static void test_path_mean(void)
{
        struct sph_scene sc = { .count = 2 };
        struct render_request req;
        struct light_desc light;
        struct image *img[2];
        struct scene *s;
        struct core_error err;
        double sum_d2 = 0, sum_err = 0;
        unsigned n = 0, far = 0;

        sph_common(&sc, BRDF_BLINN, false);
        sc.c[0][0] = 0.2;
        sc.c[0][2] = 1.5;
        sc.r[0] = 0.5;
        sc.r[1] = 1.0;
        sc.p[0].kd[1] = 0.4f;
        sc.opacity[0] = 0.3f; /* not 0.5: pass and stay must not be interchangeable */
        sc.opacity[1] = 1.0f;
        s = sph_build(&sc);
        for (int k = 0; k < 2; k++) {
                sph_request(&sc, &req, &light);
                req.integrator = RENDER_INTEGRATOR_PATH;
                req.max_depth = 1;
                req.spp = 64;
                req.seed = 100 + (uint64_t)k;
                REQUIRE(render_run(s, &req, NULL, &img[k], NULL, &err) == 0, "%s", err.msg);
        }
        /* jittered samples: compare away from every silhouette only */
        for (int y = 0; y < W; y++) {
                for (int x = 0; x < W; x++) {
                        const float *a = image_pixel(img[0], IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                        const float *b = image_pixel(img[1], IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                        double e[4], e2[4];
                        bool ok = expect_px(&sc, x, y, e);

                        /* the pixel's corners must see the same surfaces */
                        for (int dy = -1; ok && dy <= 1; dy += 2)
                                for (int dx = -1; ok && dx <= 1; dx += 2)
                                        ok = expect_px(&sc, x + dx, y + dy, e2) && fabs(e2[3] - e[3]) < 1e-9;
                        if (!ok)
                                continue;
                        n++;
                        sum_d2 += (double)(a[1] - b[1]) * (a[1] - b[1]);
                        sum_err += 0.5 * (a[1] + b[1]) - e[1];
                }
        }
        {
                double sigma = sqrt(sum_d2 / n / 2) / M_SQRT2; /* one pixel of the mean */

                for (int y = 0; y < W; y++)
                        for (int x = 0; x < W; x++) {
                                const float *a = image_pixel(img[0], IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                const float *b = image_pixel(img[1], IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                double e[4], e2[4];
                                bool ok = expect_px(&sc, x, y, e);

                                for (int dy = -1; ok && dy <= 1; dy += 2)
                                        for (int dx = -1; ok && dx <= 1; dx += 2)
                                                ok = expect_px(&sc, x + dx, y + dy, e2) && fabs(e2[3] - e[3]) < 1e-9;
                                if (ok && fabs(0.5 * (a[1] + b[1]) - e[1]) > 4 * sigma + 1e-4)
                                        far++;
                        }
                printf("path, a=0.3 front/back, 64 spp x 2 seeds: %u px, sigma %.4f, mean error %.2g (4 sigma/sqrt(n) %.2g), beyond 4 sigma %u\n",
                       n, sigma, sum_err / n, 4 * sigma / sqrt(n), far);
                CHECK(n > 2000, "path mean: enough pixels (%u)", n);
                CHECK(fabs(sum_err / n) <= 4 * sigma / sqrt(n) + 1e-5, "path mean: biased by %.3g (sigma %.3g)",
                      sum_err / n, sigma);
                /* (sigma is the image's mean noise: the pixels behind the
                 * translucent sphere are noisier, so this bound is loose) */
                CHECK(far <= n / 20, "path mean: %u of %u pixels beyond 4 sigma", far, n);
                CHECK(sigma > 0, "path: the pass-through is stochastic");
        }
        image_free(img[0]);
        image_free(img[1]);
        scene_free(s);
}

/* --- 2. shadow through a translucent quad --------------------------------------- */

static void test_shadow(void)
{
        struct rmesh plane, quad;
        struct scene_mesh_desc md[2];
        struct scene_desc d = { .meshes = md, .mesh_count = 2 };
        struct scene *s;
        struct core_error err;
        struct brdf_params p[2];
        struct light_desc light = { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = 3,
                                    .direction = { 1, 0, -1 }, .casts_shadows = true };
        static const float alphas[] = { 0.25f, 0.5f, 0.9f, 1.0f };

        rmesh_plane(3, 0, &plane);
        rmesh_plane(0.3f, 1, &quad);
        md[0] = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 0, NULL };
        md[1] = (struct scene_mesh_desc){ quad.pos, quad.idx, NULL, quad.nv, quad.nt, 1, NULL };
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        for (int i = 0; i < 2; i++)
                p[i] = (struct brdf_params){ BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 30,
                                             { 0.5f, 0.4f, 0.3f }, { 0.2f, 0.2f, 0.2f } };
        for (int mode = 0; mode < 3; mode++) {
                for (unsigned ai = 0; ai < 4; ai++) {
                        float op[2] = { 1.0f, alphas[ai] };
                        struct render_request req;
                        struct image *img = NULL;
                        unsigned n = 0, bad = 0;
                        /* the shadow of the quad on the plane: x in [0.7, 1.3], y in [-0.3, 0.3] */
                        double lit = 3.0 * M_SQRT1_2 / M_PI, want;

                        render_request_init(&req);
                        req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 1, 0, 5 }, .target = { 1, 0, 0 },
                                                           .up = { 0, 1, 0 }, .ortho_height = 1, .width = 32,
                                                           .height = 32 };
                        req.lights = &light;
                        req.light_count = 1;
                        req.materials = p;
                        req.material_count = 2;
                        req.opacity = op;
                        req.integrator = mode == 2 ? RENDER_INTEGRATOR_PATH : RENDER_INTEGRATOR_DIRECT;
                        req.max_depth = 1;
                        req.no_packets = mode == 1;
                        REQUIRE(render_run(s, &req, NULL, &img, NULL, &err) == 0, "%s", err.msg);
                        for (int y = 0; y < 32; y++) {
                                for (int x = 0; x < 32; x++) {
                                        double wx = 1 + ((x + 0.5) / 32 - 0.5), wy = -((y + 0.5) / 32 - 0.5);
                                        bool in = fabs(wx - 1) < 0.29 && fabs(wy) < 0.29;
                                        bool out = fabs(wx - 1) > 0.31 || fabs(wy) > 0.31;
                                        const float *g = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                        double V[3] = { 0, 0, 1 }, L[3] = { -M_SQRT1_2, 0, M_SQRT1_2 }, N[3] = { 0, 0, 1 };

                                        if (!in && !out)
                                                continue;
                                        n++;
                                        /* kd N.L / pi + ks fcos, times E = 3, times T in the shadow */
                                        want = (in ? 1.0 - alphas[ai] : 1.0) *
                                               (p[0].kd[0] * lit + p[0].ks[0] * 3.0 * spec_fcos(BRDF_BLINN, 30, N, V, L));
                                        if (fabs(g[0] - want) > 1e-5 * lit && bad++ < 4)
                                                fprintf(stderr, "  shadow mode %d a=%.2f (%d,%d) %s: got %.9g want %.9g\n",
                                                        mode, (double)alphas[ai], x, y, in ? "in" : "out", (double)g[0],
                                                        want);
                                }
                        }
                        printf("shadow through quad a=%.2f %-13s: %u px, bad %u\n", (double)alphas[ai],
                               mode == 0 ? "direct" : mode == 1 ? "direct single" : "path", n, bad);
                        CHECK(bad == 0 && n > 900, "shadow a=%.2f mode %d: %u bad of %u", (double)alphas[ai], mode, bad,
                              n);
                        image_free(img);
                }
        }
        scene_free(s);
        rmesh_free(&plane);
        rmesh_free(&quad);
}

/* --- 2a'. sparse shadow packets ---------------------------------------------------- */

/* The direct integrator traces a block's shadow rays towards a light as
 * one 16-lane packet, or one by one when at most 6 lanes are lit
 * (render_opacity.c TRANSMIT_SINGLE_MAX). Crops of 1, 4, 6 and 9 pixels
 * in the shadow of a translucent quad (one block each: 1, 4 and 6 lanes
 * single rays, 9 a packet) give the closed form (1 - a) x lit and the
 * same bits as the full frame, whose blocks there are full packets. */
static void test_shadow_sparse(void)
{
        static const uint32_t crops[][2] = { { 1, 1 }, { 2, 2 }, { 2, 3 }, { 3, 3 } };
        struct rmesh plane, quad;
        struct scene_mesh_desc md[2];
        struct scene_desc d = { .meshes = md, .mesh_count = 2 };
        struct scene *s;
        struct core_error err;
        struct brdf_params p[2];
        struct light_desc light = { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = 3,
                                    .direction = { 1, 0, -1 }, .casts_shadows = true };
        float op[2] = { 1.0f, 0.4f };
        double lit = 3.0 * M_SQRT1_2 / M_PI, want;
        double V[3] = { 0, 0, 1 }, L[3] = { -M_SQRT1_2, 0, M_SQRT1_2 }, N[3] = { 0, 0, 1 };
        struct render_request req;
        struct image *full = NULL;

        rmesh_plane(3, 0, &plane);
        rmesh_plane(0.3f, 1, &quad);
        md[0] = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 0, NULL };
        md[1] = (struct scene_mesh_desc){ quad.pos, quad.idx, NULL, quad.nv, quad.nt, 1, NULL };
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        for (int i = 0; i < 2; i++)
                p[i] = (struct brdf_params){ BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 30,
                                             { 0.5f, 0.4f, 0.3f }, { 0.2f, 0.2f, 0.2f } };
        want = (1.0 - op[1]) * (p[0].kd[0] * lit + p[0].ks[0] * 3.0 * spec_fcos(BRDF_BLINN, 30, N, V, L));
        render_request_init(&req);
        req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 1, 0, 5 }, .target = { 1, 0, 0 },
                                           .up = { 0, 1, 0 }, .ortho_height = 1, .width = 32, .height = 32 };
        req.lights = &light;
        req.light_count = 1;
        req.materials = p;
        req.material_count = 2;
        req.opacity = op;
        REQUIRE(render_run(s, &req, NULL, &full, NULL, &err) == 0, "%s", err.msg);
        for (unsigned ci = 0; ci < sizeof(crops) / sizeof(crops[0]); ci++) {
                struct image *img = NULL;
                unsigned n = 0, bad = 0, diff = 0;

                /* pixels 13.. 15 of 32: world x 0.92-0.98, y 0.02-0.08, inside the shadow */
                req.camera.crop = true;
                req.camera.crop_x0 = 13;
                req.camera.crop_y0 = 13;
                req.camera.crop_x1 = 13 + crops[ci][0];
                req.camera.crop_y1 = 13 + crops[ci][1];
                REQUIRE(render_run(s, &req, NULL, &img, NULL, &err) == 0, "%s", err.msg);
                for (uint32_t y = 0; y < img->height; y++) {
                        for (uint32_t x = 0; x < img->width; x++) {
                                const float *g = image_pixel(img, IMAGE_LAYER_BEAUTY, x, y);
                                const float *f = image_pixel(full, IMAGE_LAYER_BEAUTY, 13 + x, 13 + y);

                                n++;
                                if (fabs(g[0] - want) > 1e-5 * lit && bad++ < 4)
                                        fprintf(stderr, "  sparse %ux%u (%u,%u): got %.9g want %.9g\n", crops[ci][0],
                                                crops[ci][1], x, y, (double)g[0], want);
                                diff += memcmp(g, f, 4 * sizeof(float)) != 0;
                        }
                }
                printf("shadow through quad, crop %ux%u (%u lanes): %u px, bad %u, bits differ from the full frame %u\n",
                       crops[ci][0], crops[ci][1], crops[ci][0] * crops[ci][1], n, bad, diff);
                CHECK(n == crops[ci][0] * crops[ci][1] && bad == 0 && diff == 0, "sparse %ux%u: %u bad, %u differ of %u",
                      crops[ci][0], crops[ci][1], bad, diff, n);
                image_free(img);
        }
        image_free(full);
        scene_free(s);
        rmesh_free(&plane);
        rmesh_free(&quad);
}

/* --- 2b. shadow through a stack of translucent quads ------------------------------ */

static void test_shadow_stack(void)
{
        static const unsigned ks[] = { 20, 40 };

        for (unsigned ki = 0; ki < 2; ki++) {
                unsigned K = ks[ki];
                struct rmesh plane, quad[40];
                struct scene_mesh_desc md[41];
                struct scene_desc d = { .meshes = md, .mesh_count = K + 1 };
                struct scene *s;
                struct core_error err;
                struct brdf_params p[3];
                struct light_desc light = { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = 3,
                                            .direction = { 1, 0, -1 }, .casts_shadows = true };
                float op[3] = { 1.0f, 0.1f, 0.05f }, T = 1.0f;
                float ztop = 1.0f + 0.005f * (float)(K - 1);

                rmesh_plane(3, 0, &plane);
                md[0] = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 0, NULL };
                for (unsigned k = 0; k < K; k++) {
                        rmesh_plane(0.3f, 1.0f + 0.005f * (float)k, &quad[k]);
                        md[k + 1] = (struct scene_mesh_desc){ quad[k].pos, quad[k].idx, NULL, quad[k].nv, quad[k].nt,
                                                              1 + k % 2, NULL };
                        /* front to back from the plane: k = 0 first */
                        T *= 1.0f - op[1 + k % 2];
                }
                REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
                for (int i = 0; i < 3; i++)
                        p[i] = (struct brdf_params){ BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 30,
                                                     { 0.5f, 0.4f, 0.3f }, { 0.2f, 0.2f, 0.2f } };
                for (int mode = 0; mode < 4; mode++) {
                        struct render_request req;
                        struct render_report rep;
                        struct image *img = NULL;
                        unsigned n = 0, bad = 0;
                        double lit = 3.0 * M_SQRT1_2 / M_PI, want, Tw = mode == 3 ? 0.0 : (double)T;

                        render_request_init(&req);
                        req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 1, 0, 5 },
                                                           .target = { 1, 0, 0 }, .up = { 0, 1, 0 },
                                                           .ortho_height = 1, .width = 32, .height = 32 };
                        req.lights = &light;
                        req.light_count = 1;
                        req.materials = p;
                        req.material_count = 3;
                        req.opacity = op;
                        req.integrator = mode == 2 ? RENDER_INTEGRATOR_PATH : RENDER_INTEGRATOR_DIRECT;
                        req.max_depth = 1;
                        req.no_packets = mode == 1;
                        req.limits.max_layers = mode == 3 ? 16 : 64;
                        REQUIRE(render_run(s, &req, NULL, &img, &rep, &err) == 0, "%s", err.msg);
                        for (int y = 0; y < 32; y++) {
                                for (int x = 0; x < 32; x++) {
                                        /* in every quad's shadow: x - z_k in [-0.3, 0.3] for all k */
                                        double wx = 1 + ((x + 0.5) / 32 - 0.5), wy = -((y + 0.5) / 32 - 0.5);
                                        bool in = wx > ztop - 0.29 && wx < 1.29 && fabs(wy) < 0.29;
                                        bool out = wx > ztop + 0.31 || fabs(wy) > 0.31;
                                        const float *g = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                        double V[3] = { 0, 0, 1 }, L[3] = { -M_SQRT1_2, 0, M_SQRT1_2 }, N[3] = { 0, 0, 1 };

                                        if (!in && !out)
                                                continue;
                                        n++;
                                        want = (in ? Tw : 1.0) *
                                               (p[0].kd[0] * lit + p[0].ks[0] * 3.0 * spec_fcos(BRDF_BLINN, 30, N, V, L));
                                        if (fabs(g[0] - want) > 1e-5 * lit && bad++ < 4)
                                                fprintf(stderr, "  stack K=%u mode %d (%d,%d) %s: got %.9g want %.9g\n", K,
                                                        mode, x, y, in ? "in" : "out", (double)g[0], want);
                                }
                        }
                        printf("shadow through %u quads %-22s: T %.6f, %u px, bad %u, truncated %llu\n", K,
                               mode == 0 ? "direct" : mode == 1 ? "direct single" : mode == 2 ? "path" :
                                                                                   "direct max_layers 16",
                               (double)T, n, bad, (unsigned long long)rep.layers_truncated);
                        CHECK(bad == 0 && n > 300, "stack K=%u mode %d: %u bad of %u", K, mode, bad, n);
                        CHECK(mode == 3 ? rep.layers_truncated > 0 : rep.layers_truncated == 0,
                              "stack K=%u mode %d: layers_truncated %llu", K, mode,
                              (unsigned long long)rep.layers_truncated);
                        image_free(img);
                }
                scene_free(s);
                rmesh_free(&plane);
                for (unsigned k = 0; k < K; k++)
                        rmesh_free(&quad[k]);
        }
}

/* --- 2c. camera rays through a stack of translucent quads ------------------------- */

/* Unshadowed value of a surface facing the camera and the light (both
 * along +z): E (kd / pi + ks fcos). */
static double flat_lit(const struct brdf_params *p, double E)
{
        double N[3] = { 0, 0, 1 };

        return E * (p->kd[0] / M_PI + p->ks[0] * spec_fcos(p->model, p->n, N, N, N));
}

/* K quads of alternating materials 1, 2 (opacity 0.1, 0.05) at
 * z = 1 + 0.005 k over an opaque plane at z = 0: more than the hits a
 * camera ray's traversal writes down (LAYER_HITS, 8), so its layers come
 * from more than one traversal. Each pixel inside the quads is the
 * front-to-back composite formed here; with max_layers 16 the 17th
 * surface takes the rest; with a clip plane x > 0 on material 2 the
 * quads of material 2 are gone on that side (a per-material clip set: one
 * traversal skips them). Plus a translucent quad with an opaque one
 * closer than the scene's ray_eps behind it: the ray goes on past both,
 * as the closest-hit re-launch from t + ray_eps does. */
static void test_camera_stack(void)
{
        static const unsigned ks[] = { 12, 20 };

        for (unsigned ki = 0; ki < 2; ki++) {
                unsigned K = ks[ki];
                struct rmesh plane, quad[20];
                struct scene_mesh_desc md[21];
                struct scene_desc d = { .meshes = md, .mesh_count = K + 1 };
                struct scene *s;
                struct core_error err;
                struct brdf_params p[3];
                struct light_desc light = { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = 2,
                                            .direction = { 0, 0, -1 }, .casts_shadows = false };
                float op[3] = { 1.0f, 0.1f, 0.05f };
                struct render_clip_plane cut = { .point = { 0, 0, 0 }, .normal = { 1, 0, 0 } };

                rmesh_plane(3, 0, &plane);
                md[0] = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 0, NULL };
                for (unsigned k = 0; k < K; k++) {
                        rmesh_plane(0.3f, 1.0f + 0.005f * (float)k, &quad[k]);
                        md[k + 1] = (struct scene_mesh_desc){ quad[k].pos, quad[k].idx, NULL, quad[k].nv, quad[k].nt,
                                                              1 + k % 2, NULL };
                }
                REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
                for (int i = 0; i < 3; i++)
                        p[i] = (struct brdf_params){ BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 30,
                                                     { 0.5f - 0.15f * (float)i, 0.4f, 0.3f }, { 0.2f, 0.2f, 0.2f } };
                cut.materials[0] = 1u << 2;
                for (int mode = 0; mode < 8; mode++) {
                        bool single = mode & 1, trunc = mode >= 2 && mode < 4, clip = mode >= 4 && mode < 6;
                        bool see_through = mode >= 6; /* the plane translucent too: nothing opaque behind */
                        struct render_request req;
                        struct render_report rep;
                        struct image *img = NULL;
                        unsigned n = 0, bad = 0, ntrunc = 0;

                        render_request_init(&req);
                        req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 },
                                                           .up = { 0, 1, 0 }, .ortho_height = 1, .width = 32,
                                                           .height = 32 };
                        req.lights = &light;
                        req.light_count = 1;
                        req.materials = p;
                        req.material_count = 3;
                        op[0] = see_through ? 0.5f : 1.0f;
                        req.opacity = op;
                        req.no_packets = single;
                        req.limits.max_layers = trunc ? 16 : 64;
                        req.clip_planes = clip ? &cut : NULL;
                        req.clip_plane_count = clip ? 1 : 0;
                        REQUIRE(render_run(s, &req, NULL, &img, &rep, &err) == 0, "%s", err.msg);
                        for (int y = 0; y < 32; y++) {
                                for (int x = 0; x < 32; x++) {
                                        double wx = (x + 0.5) / 32 - 0.5, wy = -((y + 0.5) / 32 - 0.5);
                                        bool in = fabs(wx) < 0.29 && fabs(wy) < 0.29;
                                        bool out = fabs(wx) > 0.31 || fabs(wy) > 0.31;
                                        const float *g = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                        double want = 0, alpha = 0, w = 1;
                                        unsigned layer = 0;

                                        /* every pixel whose ray crosses the quads (centres are
                                         * 0.297 or 0.328 from the axis) is truncated once */
                                        ntrunc += trunc && K > 16 && fabs(wx) < 0.3 && fabs(wy) < 0.3;
                                        if (!in && !out)
                                                continue;
                                        n++;
                                        for (int k = (int)K - 1; in && k >= 0 && w > 0; k--) {
                                                unsigned m = 1 + (unsigned)k % 2;
                                                double a = op[m];

                                                if (clip && m == 2 && wx > 0)
                                                        continue; /* cut away */
                                                if (layer++ >= req.limits.max_layers)
                                                        a = 1; /* truncation: this one takes the rest */
                                                want += w * a * flat_lit(&p[m], 2);
                                                alpha += w * a;
                                                w *= 1 - a;
                                        }
                                        want += w * op[0] * flat_lit(&p[0], 2);
                                        alpha += w * op[0]; /* the rest sees the background, 0 */
                                        if ((fabs(g[0] - want) > 1e-5 * want || fabs(g[3] - alpha) > 1e-5) && bad++ < 4)
                                                fprintf(stderr, "  camera stack K=%u mode %d (%d,%d) %s: got %.9g %.9g want %.9g %.9g\n",
                                                        K, mode, x, y, in ? "in" : "out", (double)g[0], (double)g[3], want,
                                                        alpha);
                                }
                        }
                        printf("camera ray through %u quads, %-13s %-14s: %u px, bad %u, truncated %llu\n", K,
                               single ? "single rays" : "packets",
                               trunc ? "max_layers 16" : clip ? "clip material 2" : see_through ? "plane a=0.5" : "",
                               n, bad, (unsigned long long)rep.layers_truncated);
                        CHECK(bad == 0 && n > 700, "camera stack K=%u mode %d: %u bad of %u", K, mode, bad, n);
                        CHECK(rep.layers_truncated == ntrunc, "camera stack K=%u mode %d: layers_truncated %llu, want %u",
                              K, mode, (unsigned long long)rep.layers_truncated, ntrunc);
                        image_free(img);
                }
                scene_free(s);
                rmesh_free(&plane);
                for (unsigned k = 0; k < K; k++)
                        rmesh_free(&quad[k]);
        }
        {
                /* ray_eps = 2e-5 * 3 (the plane's extent) = 6e-5: the opaque
                 * quad 2e-5 behind the translucent one is passed over */
                struct rmesh plane, front, close;
                struct scene_mesh_desc md[3];
                struct scene_desc d = { .meshes = md, .mesh_count = 3 };
                struct scene *s;
                struct core_error err;
                struct brdf_params p[3];
                struct light_desc light = { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = 2,
                                            .direction = { 0, 0, -1 }, .casts_shadows = false };
                float op[3] = { 1.0f, 0.4f, 1.0f };

                rmesh_plane(3, 0, &plane);
                rmesh_plane(0.3f, 1.0f, &front);
                rmesh_plane(0.3f, 1.0f - 2e-5f, &close);
                md[0] = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 0, NULL };
                md[1] = (struct scene_mesh_desc){ front.pos, front.idx, NULL, front.nv, front.nt, 1, NULL };
                md[2] = (struct scene_mesh_desc){ close.pos, close.idx, NULL, close.nv, close.nt, 2, NULL };
                REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
                for (int i = 0; i < 3; i++)
                        p[i] = (struct brdf_params){ BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 30,
                                                     { 0.2f + 0.2f * (float)i, 0.4f, 0.3f }, { 0.2f, 0.2f, 0.2f } };
                for (int single = 0; single < 2; single++) {
                        struct render_request req;
                        struct image *img = NULL;
                        unsigned n = 0, bad = 0;
                        double want = 0.4 * flat_lit(&p[1], 2) + 0.6 * flat_lit(&p[0], 2);

                        render_request_init(&req);
                        req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 },
                                                           .up = { 0, 1, 0 }, .ortho_height = 1, .width = 32,
                                                           .height = 32 };
                        req.lights = &light;
                        req.light_count = 1;
                        req.materials = p;
                        req.material_count = 3;
                        req.opacity = op;
                        req.no_packets = single;
                        REQUIRE(render_run(s, &req, NULL, &img, NULL, &err) == 0, "%s", err.msg);
                        for (int y = 0; y < 32; y++) {
                                for (int x = 0; x < 32; x++) {
                                        double wx = (x + 0.5) / 32 - 0.5, wy = -((y + 0.5) / 32 - 0.5);
                                        const float *g = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);

                                        if (!(fabs(wx) < 0.29 && fabs(wy) < 0.29))
                                                continue;
                                        n++;
                                        if (fabs(g[0] - want) > 1e-5 * want && bad++ < 4)
                                                fprintf(stderr, "  within ray_eps %s (%d,%d): got %.9g want %.9g\n",
                                                        single ? "single" : "packets", x, y, (double)g[0], want);
                                }
                        }
                        printf("opaque quad within ray_eps behind a translucent one, %s: %u px, bad %u\n",
                               single ? "single rays" : "packets", n, bad);
                        CHECK(bad == 0 && n > 300, "within ray_eps %d: %u bad of %u", single, bad, n);
                        image_free(img);
                }
                scene_free(s);
                rmesh_free(&plane);
                rmesh_free(&front);
                rmesh_free(&close);
        }
}

/* --- 3. determinism ----------------------------------------------------------- */

struct nested_mesh {
        struct rmesh m[3];
        struct scene_mesh_desc md[3];
};

static struct scene *nested_build(struct nested_mesh *nm, unsigned shuffle_seed)
{
        struct scene_desc d = { .meshes = nm->md, .mesh_count = 3 };
        struct scene *s;
        struct core_error err;

        for (unsigned i = 0; i < 3; i++) {
                struct rmesh *m = &nm->m[i];

                rmesh_icosphere(3, 1.0f - 0.3f * (float)i, m);
                if (shuffle_seed) {
                        uint64_t st = shuffle_seed * 0x9E3779B97F4A7C15ull + i;

                        for (uint32_t t = m->nt - 1; t > 0; t--) {
                                uint32_t j, tmp[3];

                                st = st * 6364136223846793005ull + 1442695040888963407ull;
                                j = (uint32_t)((st >> 33) % (t + 1));
                                memcpy(tmp, m->idx + 3 * t, sizeof(tmp));
                                memcpy(m->idx + 3 * t, m->idx + 3 * j, sizeof(tmp));
                                memcpy(m->idx + 3 * j, tmp, sizeof(tmp));
                        }
                }
                nm->md[i] = (struct scene_mesh_desc){ m->pos, m->idx, i == 1 ? m->nrm : NULL, m->nv, m->nt, i, NULL };
        }
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        return s;
}

static void nested_free(struct nested_mesh *nm)
{
        for (unsigned i = 0; i < 3; i++)
                rmesh_free(&nm->m[i]);
}

static struct image *nested_render(const struct scene *s, enum render_integrator integ, uint32_t threads,
                                   uint32_t tile, const float *op, struct render_plan *plan)
{
        struct brdf_params p[3];
        struct light_desc l[2] = {
                { .type = LIGHT_POINT, .color = { 1, 1, 1 }, .intensity = 20, .position = { 2, 3, 4 }, .casts_shadows = true },
                { .type = LIGHT_RECT, .color = { 1, 0.9f, 0.8f }, .intensity = 2, .position = { -2, 2, 2 },
                  .rect_u = { 1, 0, 0 }, .rect_v = { 0, 0, 1 }, .casts_shadows = true },
        };
        struct render_request req;
        struct image *img = NULL;
        struct core_error err;

        for (int i = 0; i < 3; i++)
                p[i] = (struct brdf_params){ (enum brdf_model)i, BRDF_EVAL_CS16, BRDF_NORM_EXACT, 40,
                                             { 0.2f + 0.2f * i, 0.3f, 0.5f - 0.1f * i }, { 0.3f, 0.3f, 0.3f } };
        render_request_init(&req);
        req.camera = (struct camera_desc){ .projection = CAMERA_PINHOLE, .eye = { 0.3f, 0.4f, 3.5f }, .up = { 0, 1, 0 },
                                           .fov_y_deg = 40, .width = 60, .height = 52 };
        req.lights = l;
        req.light_count = 2;
        req.materials = p;
        req.material_count = 3;
        req.opacity = op;
        req.integrator = integ;
        req.spp = 2;
        req.max_depth = 3;
        req.ambient[0] = req.ambient[1] = req.ambient[2] = 0.03f;
        req.threads = threads;
        req.tile_size = tile;
        req.seed = 7;
        req.layers = IMAGE_LAYERS_ALL;
        if (plan)
                REQUIRE(render_plan_build(s, &req, plan, &err) == 0, "%s", err.msg);
        REQUIRE(render_run(s, &req, NULL, &img, NULL, &err) == 0, "%s", err.msg);
        return img;
}

static bool same_bits(const struct image *a, const struct image *b)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                size_t n;

                if (!a->layers[l] != !b->layers[l])
                        return false;
                if (!a->layers[l])
                        continue;
                n = (size_t)a->width * a->height * image_layer_channels((enum image_layer)l) * sizeof(float);
                if (memcmp(a->layers[l], b->layers[l], n) != 0)
                        return false;
        }
        return true;
}

static void test_determinism(void)
{
        static const float op[3] = { 0.3f, 0.5f, 1.0f }, ones[3] = { 1, 1, 1 };
        struct nested_mesh a, b;
        struct scene *sa = nested_build(&a, 0), *sb = nested_build(&b, 12345);
        struct render_plan plan;

        for (int integ = 0; integ < 2; integ++) {
                struct image *ref = nested_render(sa, (enum render_integrator)integ, 1, 16, op, &plan);
                struct image *x;
                double sum = 0, sum_opaque = 0;

                CHECK(plan.translucent_materials == 2, "2 translucent materials planned, got %u",
                      plan.translucent_materials);
                x = nested_render(sb, (enum render_integrator)integ, 1, 16, op, NULL);
                CHECK(same_bits(ref, x), "%s: shuffled triangle order changes bits", render_integrator_name(integ));
                image_free(x);
                for (uint32_t th = 2; th <= 3; th++) {
                        static const uint32_t tiles[] = { 8, 16, 32 };

                        for (unsigned ti = 0; ti < 3; ti++) {
                                x = nested_render(sb, (enum render_integrator)integ, th, tiles[ti], op, NULL);
                                CHECK(same_bits(ref, x), "%s: %u threads, tile %u change bits",
                                      render_integrator_name(integ), th, tiles[ti]);
                                image_free(x);
                        }
                }
                /* all opaque: the plan has no translucency and the image is
                 * the one without an opacity array, bit for bit */
                x = nested_render(sa, (enum render_integrator)integ, 2, 16, ones, &plan);
                CHECK(plan.translucent_materials == 0, "all opaque: translucent_materials %u",
                      plan.translucent_materials);
                {
                        struct image *y = nested_render(sa, (enum render_integrator)integ, 2, 16, NULL, NULL);

                        CHECK(same_bits(x, y), "%s: opacity 1 everywhere differs from no opacity",
                              render_integrator_name(integ));
                        for (size_t i = 0; i < (size_t)x->width * x->height; i++) {
                                sum += ref->layers[IMAGE_LAYER_BEAUTY][4 * i + 3];
                                sum_opaque += y->layers[IMAGE_LAYER_BEAUTY][4 * i + 3];
                        }
                        image_free(y);
                }
                /* the translucent outer shells let the background through
                 * only where the opaque core is not: alpha drops, not vanishes */
                CHECK(sum < sum_opaque && sum > 0.3 * sum_opaque, "%s: alpha sum %.1f vs opaque %.1f",
                      render_integrator_name(integ), sum, sum_opaque);
                printf("determinism %-6s: shuffled, 1-3 threads, tiles 8/16/32 bit-identical; alpha %.1f vs opaque %.1f\n",
                       render_integrator_name(integ), sum, sum_opaque);
                image_free(x);
                image_free(ref);
        }
        scene_free(sa);
        scene_free(sb);
        nested_free(&a);
        nested_free(&b);
}

/* --- 4. furnace ---------------------------------------------------------------- */

static void test_furnace(void)
{
        float sphere[4] = { 0, 0, 0, 1 }, op = 0.4f;
        struct scene_spheres_desc sd = { sphere, 1, 0 };
        struct scene_desc d = { .sphere_sets = &sd, .sphere_set_count = 1 };
        struct brdf_params p = { BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_EXACT, 20, { 0.7f, 0.7f, 0.7f },
                                 { 0.3f, 0.3f, 0.3f } };
        struct light_desc env = { .type = LIGHT_ENVIRONMENT, .color = { 1, 1, 1 }, .intensity = 1, .casts_shadows = true };
        struct render_request req;
        struct image *img[2];
        struct scene *s;
        struct core_error err;
        double maxv = 0, sd2 = 0, mean = 0;
        unsigned n = 0;

        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        for (int k = 0; k < 2; k++) {
                render_request_init(&req);
                req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 },
                                                   .up = { 0, 1, 0 }, .ortho_height = 2.2f, .width = 24, .height = 24 };
                req.lights = &env;
                req.light_count = 1;
                req.materials = &p;
                req.material_count = 1;
                req.opacity = &op;
                req.integrator = RENDER_INTEGRATOR_PATH;
                req.spp = 64;
                req.max_depth = 16;
                req.seed = 11 + (uint64_t)k;
                REQUIRE(render_run(s, &req, NULL, &img[k], NULL, &err) == 0, "%s", err.msg);
        }
        for (size_t i = 0; i < 24 * 24; i++) {
                double a = img[0]->layers[IMAGE_LAYER_BEAUTY][4 * i], b = img[1]->layers[IMAGE_LAYER_BEAUTY][4 * i];

                sd2 += (a - b) * (a - b);
                maxv = fmax(maxv, 0.5 * (a + b));
                mean += 0.5 * (a + b);
                n++;
        }
        sd2 = sqrt(sd2 / n / 2) / M_SQRT2; /* sigma of one pixel of the mean */
        printf("furnace, translucent white sphere (a=0.4): mean %.4f, max %.4f, sigma %.4f\n", mean / n, maxv, sd2);
        CHECK(maxv <= 1 + 5 * sd2 + 1e-3, "translucent sphere brighter than the environment: %.4f", maxv);
        CHECK(mean / n > 0.9, "energy lost: mean %.4f", mean / n);
        image_free(img[0]);
        image_free(img[1]);
        scene_free(s);
}

/* --- 5. bad input ------------------------------------------------------------------ */

static void test_bad_input(void)
{
        float sphere[4] = { 0, 0, 0, 1 };
        struct scene_spheres_desc sd = { sphere, 1, 0 };
        struct scene_desc d = { .sphere_sets = &sd, .sphere_set_count = 1 };
        struct brdf_params p[2] = { { BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_EXACT, 20, { 0.5f, 0.5f, 0.5f }, { 0 } },
                                    { BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_EXACT, 20, { 0.5f, 0.5f, 0.5f }, { 0 } } };
        const float bad[] = { NAN, -0.01f, 1.01f, INFINITY };
        struct render_request req;
        struct render_plan plan;
        struct scene *s;
        struct core_error err;

        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        for (unsigned i = 0; i < 4; i++) {
                /* slot 1 is unused by the scene and still checked */
                float op[2] = { 0.5f, bad[i] };

                render_request_init(&req);
                req.materials = p;
                req.material_count = 2;
                req.opacity = op;
                memset(&err, 0, sizeof(err));
                CHECK(render_plan_build(s, &req, &plan, &err) == -EINVAL && strstr(err.msg, "materials[1].opacity"),
                      "opacity %g: %s", (double)bad[i], err.msg);
        }
        render_request_init(&req);
        req.materials = p;
        req.material_count = 1;
        req.limits.max_layers = 0;
        CHECK(render_plan_build(s, &req, &plan, &err) == -EINVAL && strstr(err.msg, "limits.max_layers"), "%s", err.msg);
        req.limits.max_layers = RENDER_MAX_LAYERS + 1;
        CHECK(render_plan_build(s, &req, &plan, &err) == -EINVAL && strstr(err.msg, "limits.max_layers"), "%s", err.msg);
        printf("bad input: %s\n", err.msg);
        scene_free(s);
}

int main(void)
{
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        test_bad_input();
        test_front_back();
        test_nested();
        test_path_mean();
        test_shadow();
        test_shadow_sparse();
        test_shadow_stack();
        test_camera_stack();
        test_determinism();
        test_furnace();
        render_device_free(dev);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
