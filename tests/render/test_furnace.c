/* Furnace tests (path integrator, constant white environment of radiance
 * 1, every light shadowed).
 *
 *  1. Convex: a sphere with a white energy-normalized material. Every
 *     reflected ray escapes, so pixel = albedo(cos_o) exactly, where the
 *     directional albedo comes from the BRDF core's quadrature. Checked
 *     pixel by pixel within Monte Carlo error, and never above 1.
 *  2. Non-convex: a bowl that sees itself (many bounces count): stays <= 1.
 *  3. The unnormalized classic lobes (coef = 1) on the sphere: reflected
 *     energy changes with n, gain at small n, loss at large n, while the
 *     normalized lobes stay at ~1 for every n; a comparison image
 *     (furnace_comparison.png / .exr) shows both rows.
 *
 * Monte Carlo error is measured, not assumed: each case is rendered with
 * two seeds, sigma_pixel = rms(a - b) / sqrt(2), and the mean of the two
 * is compared with tolerance 5 sigma / sqrt(2) (+ 2e-3 for the albedo
 * table interpolation of the expectation). */
#include <math.h>
#include <string.h>

#include "brdf.h"
#include "exr.h"
#include "png.h"
#include "render.h"
#include "rtest.h"
#include "scene.h"

#define RES 32

static struct render_device *dev;

static void furnace_request(struct render_request *req, const struct brdf_params *p, const struct light_desc *env,
                            uint32_t spp, uint64_t seed)
{
        render_request_init(req);
        req->camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 }, .up = { 0, 1, 0 },
                                            .ortho_height = 2.2f, .width = RES, .height = RES };
        req->lights = env;
        req->light_count = 1;
        req->materials = p;
        req->material_count = 1;
        req->integrator = RENDER_INTEGRATOR_PATH;
        req->spp = spp;
        req->max_depth = 16;
        req->seed = seed;
}

static struct image *render(const struct scene *s, const struct render_request *req)
{
        struct image *img = NULL;
        struct render_report rep;
        struct core_error err;

        REQUIRE(render_run(s, req, NULL, &img, &rep, &err) == 0, "%s", err.msg);
        CHECK(rep.nonfinite_samples == 0, "non-finite samples: %llu", (unsigned long long)rep.nonfinite_samples);
        return img;
}

/* Renders twice (two seeds); returns the mean image in *ret and sigma of
 * one pixel of the mean (hit pixels only). */
static double render_pair(const struct scene *s, const struct brdf_params *p, const struct light_desc *env,
                          uint32_t spp, struct image **ret)
{
        struct render_request req;
        struct image *a, *b;
        double ss = 0;
        unsigned n = 0;

        furnace_request(&req, p, env, spp, 1);
        a = render(s, &req);
        req.seed = 2;
        b = render(s, &req);
        for (size_t i = 0; i < (size_t)RES * RES; i++) {
                float *pa = a->layers[IMAGE_LAYER_BEAUTY] + 4 * i, *pb = b->layers[IMAGE_LAYER_BEAUTY] + 4 * i;

                if (pa[3] == 0)
                        continue;
                ss += (double)(pa[0] - pb[0]) * (pa[0] - pb[0]);
                n++;
                for (int k = 0; k < 4; k++)
                        pa[k] = 0.5f * (pa[k] + pb[k]);
        }
        image_free(b);
        *ret = a;
        /* var(a - b) = 2 var_1; var(mean) = var_1 / 2 */
        return n ? sqrt(ss / n / 2) / sqrt(2) : 0;
}

static void test_convex(const struct scene *s, enum brdf_model model, enum brdf_evaluator ev, double n)
{
        struct light_desc env = { .type = LIGHT_ENVIRONMENT, .color = { 1, 1, 1 }, .intensity = 1, .casts_shadows = true };
        struct brdf_params p = { model, ev, BRDF_NORM_EXACT, n, { 0.2f, 0.2f, 0.2f }, { 0.8f, 0.8f, 0.8f } };
        struct brdf_material m;
        struct core_error err;
        struct image *img;
        double sigma, maxdev = 0, sumdev = 0, maxv = 0, tol;
        unsigned px = 0, bad = 0;

        REQUIRE(brdf_material_init(&m, &p, &err) == 0, "%s", err.msg);
        sigma = render_pair(s, &p, &env, 128, &img);
        tol = 5 * sigma + 2e-3;
        for (int y = 0; y < RES; y++) {
                for (int x = 0; x < RES; x++) {
                        double sx = (2.0 * (x + 0.5) / RES - 1) * 1.1, sy = (1 - 2.0 * (y + 0.5) / RES) * 1.1;
                        double got = image_pixel(img, IMAGE_LAYER_BEAUTY, x, y)[0], want = 0;

                        /* Samples are jittered over the pixel: skip pixels whose
                         * footprint leaves the sphere and average the albedo over
                         * a 4x4 grid of the footprint. */
                        if (sqrt(sx * sx + sy * sy) + 1.6 * 1.1 / RES > 1)
                                continue;
                        for (int j = 0; j < 16; j++) {
                                double qx = sx + ((j & 3) + 0.5 - 2) / 4 * 2.2 / RES;
                                double qy = sy + ((j >> 2) + 0.5 - 2) / 4 * 2.2 / RES;

                                want += brdf_albedo(&m, sqrt(1 - qx * qx - qy * qy)) / 16;
                        }
                        px++;
                        maxdev = fmax(maxdev, fabs(got - want));
                        sumdev += got - want;
                        maxv = fmax(maxv, got);
                        if (fabs(got - want) > tol && bad++ < 3)
                                fprintf(stderr, "  (%d,%d) got %.5f want albedo %.5f\n", x, y, got, want);
                }
        }
        printf("furnace sphere %-18s %-8s n=%-5g: %u px, sigma %.4f, max |px - albedo| %.4f, mean %.5f, max px %.4f\n",
               brdf_model_name(model), brdf_evaluator_name(ev), n, px, sigma, maxdev, sumdev / px, maxv);
        CHECK(bad == 0, "%u pixels beyond %.4f of the albedo", bad, tol);
        CHECK(fabs(sumdev / px) < 5 * sigma / sqrt(px) + 2e-3, "mean deviation %.5f", sumdev / px);
        CHECK(maxv <= 1 + tol, "brighter than the environment: %.4f", maxv);
        CHECK(sigma > 0 && sigma < 0.05, "noise measured: %.4f", sigma);
        image_free(img);
}

static void test_bowl(const struct scene *s, enum brdf_model model)
{
        struct light_desc env = { .type = LIGHT_ENVIRONMENT, .color = { 1, 1, 1 }, .intensity = 1, .casts_shadows = true };
        struct brdf_params p = { model, BRDF_EVAL_CS16, BRDF_NORM_EXACT, 8, { 0.3f, 0.3f, 0.3f }, { 0.7f, 0.7f, 0.7f } };
        struct render_request req;
        struct image *img;
        double sigma, maxv = 0, mean = 0;
        unsigned px = 0;

        sigma = render_pair(s, &p, &env, 128, &img);
        furnace_request(&req, &p, &env, 1, 1);
        for (size_t i = 0; i < (size_t)RES * RES; i++) {
                const float *q = img->layers[IMAGE_LAYER_BEAUTY] + 4 * i;

                if (q[3] < 1)
                        continue;
                maxv = fmax(maxv, q[0]);
                mean += q[0];
                px++;
        }
        mean /= px;
        printf("furnace bowl   %-18s: %u px, sigma %.4f, mean %.4f, max %.4f\n", brdf_model_name(model), px, sigma,
               mean, maxv);
        CHECK(px > 200, "bowl visible");
        CHECK(maxv <= 1 + 5 * sigma + 1e-3, "bowl exceeds the environment: %.4f (sigma %.4f)", maxv, sigma);
        CHECK(mean <= 1, "mean %.4f", mean);
        /* Inside the bowl light bounces several times: the image must not be
         * just the single-bounce albedo (depth matters): render with depth 1
         * and compare the mean. */
        {
                struct image *one;
                double mean1 = 0;

                req.spp = 128;
                req.max_depth = 1;
                one = render(s, &req);
                for (size_t i = 0; i < (size_t)RES * RES; i++) {
                        const float *q = one->layers[IMAGE_LAYER_BEAUTY] + 4 * i;

                        if (q[3] >= 1)
                                mean1 += q[0];
                }
                mean1 /= px;
                printf("                  depth 1 mean %.4f < depth 16 mean %.4f\n", mean1, mean);
                CHECK(mean1 < mean - 0.02, "multiple bounces add energy inside the bowl");
                image_free(one);
        }
        image_free(img);
}

/* Unnormalized vs normalized Phong on the sphere for several n. */
static void test_unnormalized(const struct scene *s)
{
        static const double ns[4] = { 1, 8, 100, 1000 };
        struct light_desc env = { .type = LIGHT_ENVIRONMENT, .color = { 1, 1, 1 }, .intensity = 1, .casts_shadows = true };
        struct image *cmp;
        struct core_error err;
        struct exr_write_options eo;
        double center[2][4];

        REQUIRE(image_new(4 * RES, 2 * RES, 0, &cmp, &err) == 0, "%s", err.msg);
        for (int row = 0; row < 2; row++) {
                for (int i = 0; i < 4; i++) {
                        struct brdf_params p = { BRDF_PHONG, BRDF_EVAL_EXACT, row ? BRDF_NORM_NONE : BRDF_NORM_EXACT,
                                                 ns[i], { 0, 0, 0 }, { 1, 1, 1 } };
                        struct render_request req;
                        struct brdf_material m;
                        struct image *img;
                        double sum = 0, want = 0;
                        unsigned n = 0;

                        REQUIRE(brdf_material_init(&m, &p, &err) == 0, "%s", err.msg);
                        furnace_request(&req, &p, &env, 64, 7);
                        img = render(s, &req);
                        /* central disc: cos_o > 0.9 */
                        for (int y = 0; y < RES; y++)
                                for (int x = 0; x < RES; x++) {
                                        double sx = (2.0 * (x + 0.5) / RES - 1) * 1.1, sy = (1 - 2.0 * (y + 0.5) / RES) * 1.1;

                                        memcpy(image_pixel(cmp, IMAGE_LAYER_BEAUTY, (uint32_t)(i * RES + x), (uint32_t)(row * RES + y)),
                                               image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y), 4 * sizeof(float));
                                        if (sx * sx + sy * sy > 0.19)
                                                continue;
                                        sum += image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y)[0];
                                        want += brdf_albedo(&m, sqrt(1 - sx * sx - sy * sy));
                                        n++;
                                }
                        center[row][i] = sum / n;
                        printf("furnace phong %-12s n=%-5g: centre mean %.4f (albedo %.4f)\n",
                               row ? "unnormalized" : "normalized", ns[i], sum / n, want / n);
                        CHECK(fabs(sum / n - want / n) < 0.03 * fmax(1, want / n), "matches albedo");
                        image_free(img);
                }
        }
        for (int i = 0; i < 4; i++)
                CHECK(fabs(center[0][i] - 1) < 0.05, "normalized n=%g reflects ~all: %.4f", ns[i], center[0][i]);
        CHECK(center[1][0] > 2.0, "unnormalized n=1 gains energy: %.3f", center[1][0]);
        CHECK(center[1][3] < 0.05, "unnormalized n=1000 loses energy: %.4f", center[1][3]);
        for (int i = 1; i < 4; i++)
                CHECK(center[1][i] < center[1][i - 1], "unnormalized energy falls with n");
        exr_write_options_default(&eo);
        CHECK(exr_write_path_atomic(cmp, &eo, "furnace_comparison.exr", &err) == 0, "%s", err.msg);
        {
                /* Reinhard x/(1+x): the environment (1) is mid grey, gain (> 1)
                 * brighter, loss darker; clamping would hide the gain. */
                struct png_preview_options po;

                png_preview_options_default(&po);
                po.tonemap = PNG_TONEMAP_REINHARD;
                CHECK(png_write_preview_path(cmp, &po, "furnace_comparison.png", &err) == 0, "%s", err.msg);
        }
        image_free(cmp);
}

/* A real biomedical mesh (libcgal-demo's femur.off, 7798 triangles; the
 * test is skipped without it): bounded in the furnace like the bowl. */
static void test_femur(void)
{
        struct light_desc env = { .type = LIGHT_ENVIRONMENT, .color = { 1, 1, 1 }, .intensity = 1, .casts_shadows = true };
        struct brdf_params p = { BRDF_BLINN, BRDF_EVAL_CS16, BRDF_NORM_EXACT, 20, { 0.4f, 0.4f, 0.4f }, { 0.6f, 0.6f, 0.6f } };
        struct scene_mesh_desc md;
        struct scene_desc d = { .meshes = &md, .mesh_count = 1 };
        struct scene_stats st;
        struct scene *s;
        struct rmesh m;
        struct core_error err;
        struct image *img;
        char path[512];
        double sigma, maxv = 0;
        unsigned px = 0;

        if (rmesh_cgal_path("femur.off", "cgal-data", path, sizeof(path)) < 0 || rmesh_read_off(path, &m) < 0) {
                printf("furnace femur: femur.off unavailable (libcgal-demo), skipped\n");
                return;
        }
        rmesh_normalize(&m);
        md = (struct scene_mesh_desc){ m.pos, m.idx, NULL, m.nv, m.nt, 0, NULL };
        REQUIRE(scene_create(dev, &d, NULL, &s, &st, &err) == 0, "%s", err.msg);
        sigma = render_pair(s, &p, &env, 64, &img);
        for (size_t i = 0; i < (size_t)RES * RES; i++) {
                const float *q = img->layers[IMAGE_LAYER_BEAUTY] + 4 * i;

                if (q[3] < 1)
                        continue;
                maxv = fmax(maxv, q[0]);
                px++;
        }
        printf("furnace femur  %u triangles (%llu degenerate dropped): %u px, sigma %.4f, max %.4f\n", m.nt,
               (unsigned long long)st.triangles_degenerate, px, sigma, maxv);
        CHECK(px > 20, "femur visible");
        CHECK(maxv <= 1 + 5 * sigma + 1e-3, "femur exceeds the environment: %.4f", maxv);
        image_free(img);
        scene_free(s);
        rmesh_free(&m);
}

int main(void)
{
        float sphere[4] = { 0, 0, 0, 1 };
        struct scene_spheres_desc sd = { sphere, 1, 0 };
        struct scene_desc dsph = { .sphere_sets = &sd, .sphere_set_count = 1 };
        struct rmesh bowl;
        struct scene_mesh_desc md;
        struct scene_desc dbowl = { .meshes = &md, .mesh_count = 1 };
        struct scene *ssph, *sbowl;
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        REQUIRE(scene_create(dev, &dsph, NULL, &ssph, NULL, &err) == 0, "%s", err.msg);
        rmesh_bowl(48, 1.0f, 0.05f, &bowl);
        md = (struct scene_mesh_desc){ bowl.pos, bowl.idx, NULL, bowl.nv, bowl.nt, 0, NULL };
        REQUIRE(scene_create(dev, &dbowl, NULL, &sbowl, NULL, &err) == 0, "%s", err.msg);
        for (int m = 0; m < BRDF_MODEL_COUNT; m++)
                test_convex(ssph, (enum brdf_model)m, BRDF_EVAL_EXACT, 30);
        test_convex(ssph, BRDF_BLINN, BRDF_EVAL_CS16, 100);
        test_convex(ssph, BRDF_PHONG_MODIFIED, BRDF_EVAL_CS16, 4);
        test_bowl(sbowl, BRDF_BLINN_HEIGHTFIELD);
        test_bowl(sbowl, BRDF_PHONG);
        test_unnormalized(ssph);
        test_femur();
        scene_free(ssph);
        scene_free(sbowl);
        rmesh_free(&bowl);
        render_device_free(dev);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
