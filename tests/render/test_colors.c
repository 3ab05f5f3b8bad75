/* Per-vertex colours (issue 15.4): they multiply kd.
 *
 *  1. A quad of two triangles with a colour per vertex under a directional
 *     light (no shadow rays), orthographic camera, every model: each pixel
 *     is  ambient kd c + E (kd c N.L / pi + ks fcos)  with c the colours
 *     blended with the barycentrics of the pixel's point in its triangle,
 *     both computed here in double (independently of the renderer), within
 *     1e-4; direct packets, single rays and path at depth 1. The albedo
 *     AOV of the coloured quad differs from the uncoloured one's by exactly
 *     kd (c - 1).
 *  2. Colours of 1 everywhere render bit-identical to no colours (direct,
 *     both ray modes, path with bounces, every layer), and an uncoloured
 *     mesh beside a coloured one keeps its bits.
 *  3. Bad input: NaN, < 0, > 1 colours are named errors of scene_create;
 *     colours count in the scene's memory. */
#include <errno.h>
#include <math.h>
#include <string.h>

#include "brdf.h"
#include "render.h"
#include "rtest.h"
#include "spec_oracle.h"
#include "scene.h"

static struct render_device *dev;

#define W 64
#define HALF 1.25 /* half the ortho height: the quad [-1, 1]^2 and a margin */

/* The quad: corners counter-clockwise from (-1, -1), triangles (0 1 2)
 * and (0 2 3); a colour per corner. */
static const float quad_pos[12] = { -1, -1, 0, 1, -1, 0, 1, 1, 0, -1, 1, 0 };
static const uint32_t quad_idx[6] = { 0, 1, 2, 0, 2, 3 };
static const float quad_col[12] = { 1, 0, 0, 0, 1, 0.25f, 0.2f, 0.4f, 1, 0.9f, 0.9f, 0.1f };
static const float ones[12] = { 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1 };

static struct scene *quad_scene(const float *colors)
{
        struct scene_mesh_desc md = { .positions = quad_pos, .indices = quad_idx, .vertex_count = 4,
                                      .triangle_count = 2, .material = 0, .colors = colors };
        struct scene_desc d = { .meshes = &md, .mesh_count = 1 };
        struct scene *s;
        struct core_error err;

        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        return s;
}

/* The expected colour at (x, y) of the quad: the barycentrics of the
 * point in the triangle that holds it (in double), blending the corners'. */
static void expect_color(double x, double y, double c[3])
{
        const unsigned *t = x >= y ? (const unsigned[]){ 0, 1, 2 } : (const unsigned[]){ 0, 2, 3 };
        double px[3], py[3], b[3], area;

        for (int i = 0; i < 3; i++) {
                px[i] = quad_pos[3 * t[i]];
                py[i] = quad_pos[3 * t[i] + 1];
        }
        area = (px[1] - px[0]) * (py[2] - py[0]) - (px[2] - px[0]) * (py[1] - py[0]);
        b[1] = ((x - px[0]) * (py[2] - py[0]) - (px[2] - px[0]) * (y - py[0])) / area;
        b[2] = ((px[1] - px[0]) * (y - py[0]) - (x - px[0]) * (py[1] - py[0])) / area;
        b[0] = 1 - b[1] - b[2];
        for (int k = 0; k < 3; k++)
                c[k] = b[0] * quad_col[3 * t[0] + k] + b[1] * quad_col[3 * t[1] + k] + b[2] * quad_col[3 * t[2] + k];
}

struct setup {
        struct brdf_params p;
        double wi[3], E[3], ambient[3];
};

static void request(const struct setup *su, struct render_request *req, struct light_desc *light)
{
        render_request_init(req);
        req->camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 }, .up = { 0, 1, 0 },
                                            .ortho_height = (float)(2 * HALF), .width = W, .height = W };
        *light = (struct light_desc){ .type = LIGHT_DIRECTIONAL, .color = { 1, 0.8f, 0.6f }, .intensity = 2,
                                      .casts_shadows = false };
        for (int k = 0; k < 3; k++)
                light->direction[k] = (float)-su->wi[k];
        req->lights = light;
        req->light_count = 1;
        req->materials = &su->p;
        req->material_count = 1;
        req->threads = 2;
        req->max_depth = 1;
        for (int k = 0; k < 3; k++)
                req->ambient[k] = (float)su->ambient[k];
}

static void check_model(enum brdf_model model, enum render_integrator integ, bool packets)
{
        struct setup su = { .p = { .model = model, .evaluator = BRDF_EVAL_EXACT, .normalization = BRDF_NORM_ANALYTIC,
                                   .n = 20, .kd = { 0.6f, 0.5f, 0.4f }, .ks = { 0.3f, 0.3f, 0.3f } } };
        const double N[3] = { 0, 0, 1 }, V[3] = { 0, 0, 1 };
        struct scene *s = quad_scene(quad_col), *plain = quad_scene(NULL);
        struct image *img = NULL, *ref = NULL;
        struct render_request req;
        struct render_report rep;
        struct light_desc light;
        struct core_error err;
        unsigned bad = 0, px = 0;
        double maxerr = 0, spec;
        char what[96];

        snprintf(what, sizeof(what), "%s %s%s", brdf_model_name(model),
                 integ == RENDER_INTEGRATOR_PATH ? "path" : "direct", packets ? "" : " single rays");
        su.wi[0] = 0.3, su.wi[1] = 0.5, su.wi[2] = 1;
        normalize(su.wi);
        su.E[0] = 2, su.E[1] = 1.6, su.E[2] = 1.2; /* color * intensity, in float exactly */
        if (integ == RENDER_INTEGRATOR_DIRECT)
                su.ambient[0] = 0.05, su.ambient[1] = 0.1, su.ambient[2] = 0.15;
        spec = spec_fcos(model, su.p.n, N, V, su.wi);
        request(&su, &req, &light);
        req.integrator = integ;
        req.no_packets = !packets;
        req.layers = IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO);
        REQUIRE(render_run(s, &req, NULL, &img, &rep, &err) == 0, "%s: %s", what, err.msg);
        REQUIRE(render_run(plain, &req, NULL, &ref, NULL, &err) == 0, "%s: %s", what, err.msg);
        CHECK(rep.nonfinite_samples == 0, "%s: non-finite samples", what);
        CHECK(strstr(rep.plan_text, "vertex_colors=yes") != NULL, "%s: plan says colours:\n%s", what, rep.plan_text);
        for (int y = 0; y < W; y++) {
                for (int x = 0; x < W; x++) {
                        double sx = (2.0 * (x + 0.5) / W - 1) * HALF, sy = (1 - 2.0 * (y + 0.5) / W) * HALF, c[3];
                        const float *g = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                        const float *a = image_pixel(img, IMAGE_LAYER_ALBEDO, (uint32_t)x, (uint32_t)y);
                        const float *a0 = image_pixel(ref, IMAGE_LAYER_ALBEDO, (uint32_t)x, (uint32_t)y);

                        /* off the quad's edges, where hit or miss is rounding */
                        if (fabs(sx) > 1 - 2 * HALF / W || fabs(sy) > 1 - 2 * HALF / W)
                                continue;
                        px++;
                        expect_color(sx, sy, c);
                        for (int k = 0; k < 3; k++) {
                                double kd = su.p.kd[k], e = su.ambient[k] * kd * c[k] +
                                                            su.E[k] * (kd * c[k] * dot(N, su.wi) / M_PI + su.p.ks[k] * spec);
                                double ea = a0[k] + kd * (c[k] - 1), e1 = fabs(g[k] - e), e2 = fabs(a[k] - ea);

                                maxerr = fmax(maxerr, e1 / e);
                                if ((e1 > 1e-4 * e || e2 > 1e-5) && bad++ < 5)
                                        fprintf(stderr, "  %s ch %d at (%d,%d): got %.9g want %.9g, albedo %.9g want %.9g\n",
                                                what, k, x, y, (double)g[k], e, (double)a[k], ea);
                        }
                        CHECK(g[3] == 1.0f, "%s: alpha at (%d,%d)", what, x, y);
                }
        }
        printf("%-40s %4u px, max rel err %.2g, bad %u\n", what, px, maxerr, bad);
        CHECK(bad == 0, "%s: %u values off", what, bad);
        CHECK(px > 2000, "%s: enough pixels (%u)", what, px);
        image_free(img);
        image_free(ref);
        scene_free(s);
        scene_free(plain);
}

/* --- 2. colours of 1, and uncoloured meshes, keep their bits ----------------------- */

static struct scene *pair_scene(const float *colors_a, const float *colors_b)
{
        static float pos_b[12];
        struct scene_mesh_desc md[2] = {
                { .positions = quad_pos, .indices = quad_idx, .vertex_count = 4, .triangle_count = 2, .material = 0,
                  .colors = colors_a },
                { .positions = pos_b, .indices = quad_idx, .vertex_count = 4, .triangle_count = 2, .material = 1,
                  .colors = colors_b },
        };
        struct scene_desc d = { .meshes = md, .mesh_count = 2 };
        struct scene *s;
        struct core_error err;

        /* the second quad tilted behind and beside the first: it is lit
         * at another angle and sees bounces off the first */
        for (int v = 0; v < 4; v++) {
                pos_b[3 * v] = quad_pos[3 * v] * 0.8f + 1.2f;
                pos_b[3 * v + 1] = quad_pos[3 * v + 1];
                pos_b[3 * v + 2] = quad_pos[3 * v] * 0.6f - 0.4f;
        }
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        return s;
}

static struct image *render_pair(struct scene *s, enum render_integrator integ, bool packets)
{
        struct brdf_params p[2] = {
                { .model = BRDF_BLINN, .evaluator = BRDF_EVAL_CS16, .normalization = BRDF_NORM_ANALYTIC, .n = 30,
                  .kd = { 0.6f, 0.5f, 0.4f }, .ks = { 0.3f, 0.3f, 0.3f } },
                { .model = BRDF_PHONG, .evaluator = BRDF_EVAL_EXACT, .normalization = BRDF_NORM_ANALYTIC, .n = 8,
                  .kd = { 0.3f, 0.6f, 0.2f }, .ks = { 0.2f, 0.2f, 0.2f } },
        };
        struct light_desc l[2] = {
                { .type = LIGHT_POINT, .position = { 1, 2, 3 }, .color = { 1, 1, 1 }, .intensity = 20,
                  .casts_shadows = true },
                { .type = LIGHT_RECT, .position = { -2, -1, 4 }, .rect_u = { 1, 0, 0 }, .rect_v = { 0, -1, 0 },
                  .color = { 1, 0.9f, 0.8f }, .intensity = 3, .casts_shadows = true },
        };
        struct render_request req;
        struct image *img = NULL;
        struct core_error err;

        render_request_init(&req);
        req.camera = (struct camera_desc){ .projection = CAMERA_PINHOLE, .eye = { 0.4f, 0.2f, 4 }, .target = { 0.4f, 0, 0 },
                                           .up = { 0, 1, 0 }, .fov_y_deg = 60, .width = 48, .height = 40 };
        req.lights = l;
        req.light_count = 2;
        req.materials = p;
        req.material_count = 2;
        req.integrator = integ;
        req.no_packets = !packets;
        req.spp = 2;
        req.max_depth = 3;
        req.seed = 11;
        req.threads = 2;
        req.layers = IMAGE_LAYERS_ALL;
        if (integ == RENDER_INTEGRATOR_DIRECT)
                req.ambient[0] = req.ambient[1] = req.ambient[2] = 0.04f;
        REQUIRE(render_run(s, &req, NULL, &img, NULL, &err) == 0, "%s", err.msg);
        return img;
}

static bool same_layers(const struct image *a, const struct image *b)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                size_t n = (size_t)a->width * a->height * image_layer_channels((enum image_layer)l) * sizeof(float);

                if (!a->layers[l] != !b->layers[l] || (a->layers[l] && memcmp(a->layers[l], b->layers[l], n) != 0))
                        return false;
        }
        return true;
}

static void check_identity(void)
{
        struct scene *plain = pair_scene(NULL, NULL), *unit = pair_scene(ones, ones), *mixed = pair_scene(ones, NULL);
        struct scene *colored = pair_scene(quad_col, NULL);

        for (int mode = 0; mode < 3; mode++) {
                enum render_integrator integ = mode == 2 ? RENDER_INTEGRATOR_PATH : RENDER_INTEGRATOR_DIRECT;
                struct image *a = render_pair(plain, integ, mode != 1);
                struct image *b = render_pair(unit, integ, mode != 1);
                struct image *c = render_pair(mixed, integ, mode != 1);
                struct image *d = render_pair(colored, integ, mode != 1);

                CHECK(same_layers(a, b), "mode %d: colours of 1 change bits", mode);
                CHECK(same_layers(a, c), "mode %d: colours of 1 on one mesh change bits", mode);
                CHECK(!same_layers(a, d), "mode %d: real colours change nothing", mode);
                image_free(a);
                image_free(b);
                image_free(c);
                image_free(d);
        }
        printf("colours of 1 == no colours, bit for bit (direct packets, single rays, path)\n");
        scene_free(plain);
        scene_free(unit);
        scene_free(mixed);
        scene_free(colored);
}

/* --- 3. bad input -------------------------------------------------------------------- */

static void check_bad(void)
{
        const float bad_values[3] = { NAN, -0.25f, 1.5f };
        const char *want[3] = { "meshes[0].colors[7]: nan is not in [0, 1]", "meshes[0].colors[7]: -0.25 is not in [0, 1]",
                                "meshes[0].colors[7]: 1.5 is not in [0, 1]" };
        struct scene_stats st_plain, st_col;
        struct scene *s;
        struct core_error err;

        for (int i = 0; i < 3; i++) {
                float c[12];
                struct scene_mesh_desc md = { .positions = quad_pos, .indices = quad_idx, .vertex_count = 4,
                                              .triangle_count = 2, .colors = c };
                struct scene_desc d = { .meshes = &md, .mesh_count = 1 };

                memcpy(c, quad_col, sizeof(c));
                c[7] = bad_values[i];
                s = NULL;
                CHECK(scene_create(dev, &d, NULL, &s, NULL, &err) == -EINVAL && !s, "bad colour %d accepted", i);
                CHECK(strcmp(err.msg, want[i]) == 0, "msg: %s", err.msg);
        }
        {
                struct scene_mesh_desc md = { .positions = quad_pos, .indices = quad_idx, .vertex_count = 4,
                                              .triangle_count = 2 };
                struct scene_desc d = { .meshes = &md, .mesh_count = 1 };

                REQUIRE(scene_create(dev, &d, NULL, &s, &st_plain, &err) == 0, "%s", err.msg);
                scene_free(s);
                md.colors = quad_col;
                REQUIRE(scene_create(dev, &d, NULL, &s, &st_col, &err) == 0, "%s", err.msg);
                scene_free(s);
                CHECK(st_col.colored_meshes == 1 && st_plain.colored_meshes == 0, "colored_meshes %u %u",
                      st_col.colored_meshes, st_plain.colored_meshes);
                CHECK(st_col.memory_bytes >= st_plain.memory_bytes + 48, "colours not counted: %llu vs %llu",
                      (unsigned long long)st_col.memory_bytes, (unsigned long long)st_plain.memory_bytes);
        }
}

int main(void)
{
        struct core_error err;
        static const enum brdf_model models[] = { BRDF_PHONG, BRDF_PHONG_MODIFIED, BRDF_BLINN,
                                                  BRDF_BLINN_MODIFIED, BRDF_BLINN_NDF, BRDF_BLINN_HEIGHTFIELD };

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        for (size_t m = 0; m < sizeof(models) / sizeof(models[0]); m++) {
                check_model(models[m], RENDER_INTEGRATOR_DIRECT, true);
                check_model(models[m], RENDER_INTEGRATOR_DIRECT, false);
                check_model(models[m], RENDER_INTEGRATOR_PATH, true);
        }
        check_identity();
        check_bad();
        render_device_free(dev);
        if (rtest_failures)
                fprintf(stderr, "%d failures\n", rtest_failures);
        return rtest_failures ? 1 : 0;
}
