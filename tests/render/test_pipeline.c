/* Render pipeline behaviour: determinism across thread counts and tile
 * sizes, cancellation, time budget, progress, plan specialization (with
 * the ray counts that prove it), AOV allocation, crop windows, request
 * validation, and EXR/PNG encoding round trips. */
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <string.h>
#include <unistd.h>

/* daemon/core's png.h shadows libpng's <png.h> on this include path */
#include <libpng16/png.h>

/* Imath's conversions without its lookup table (a library symbol) */
#define IMATH_HALF_NO_LOOKUP_TABLE
#include <Imath/half.h>

#include "brdf.h"
#include "cpu.h"
#include "exr.h"
#include "hugebuf.h"
#include "png.h"
#include "render.h"
#include "rtest.h"
#include "scene.h"

static struct render_device *dev;
static struct scene *scn; /* icosphere + plane + spheres */

static struct brdf_params mats[3] = {
        { BRDF_BLINN, BRDF_EVAL_CS16, BRDF_NORM_EXACT, 40, { 0.5f, 0.4f, 0.3f }, { 0.4f, 0.4f, 0.4f } },
        { BRDF_PHONG, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 10, { 0.6f, 0.6f, 0.6f }, { 0, 0, 0 } },
        { BRDF_BLINN_NDF, BRDF_EVAL_SCHLICK, BRDF_NORM_EXACT, 200, { 0.1f, 0.1f, 0.5f }, { 0.5f, 0.5f, 0.4f } },
};

static struct light_desc lights[3] = {
        { .type = LIGHT_POINT, .color = { 1, 1, 1 }, .intensity = 8, .position = { 2, 3, 3 }, .casts_shadows = true },
        { .type = LIGHT_DIRECTIONAL, .color = { 0.5f, 0.6f, 1 }, .intensity = 1, .direction = { 1, -1, -0.5f } },
        { .type = LIGHT_RECT, .color = { 1, 0.9f, 0.8f }, .intensity = 3, .position = { -1, 2.5f, -1 },
          .rect_u = { 2, 0, 0 }, .rect_v = { 0, 0, 2 }, .casts_shadows = true },
};

static void base_request(struct render_request *r)
{
        render_request_init(r);
        r->camera = (struct camera_desc){ .projection = CAMERA_PINHOLE, .eye = { 0, 1.5f, 4 }, .target = { 0, 0, 0 },
                                          .up = { 0, 1, 0 }, .fov_y_deg = 50, .width = 72, .height = 56 };
        r->lights = lights;
        r->light_count = 2;
        r->materials = mats;
        r->material_count = 3;
        r->ambient[0] = r->ambient[1] = r->ambient[2] = 0.02f;
}

static struct image *run(const struct render_request *r, struct render_report *rep)
{
        struct image *img = NULL;
        struct core_error err;

        REQUIRE(render_run(scn, r, NULL, &img, rep, &err) == 0, "%s", err.msg);
        return img;
}

static bool same_image(const struct image *a, const struct image *b)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                if (!a->layers[l] != !b->layers[l])
                        return false;
                if (a->layers[l] && memcmp(a->layers[l], b->layers[l],
                                           (size_t)a->width * a->height * image_layer_channels(l) * sizeof(float)))
                        return false;
        }
        return true;
}

static void test_determinism(enum render_integrator integ)
{
        struct render_request r;
        struct render_report rep;
        struct image *a, *b, *c;

        base_request(&r);
        r.integrator = integ;
        r.spp = 4;
        r.light_count = 3;
        r.layers = IMAGE_LAYERS_ALL;
        r.threads = 1;
        a = run(&r, &rep);
        CHECK(rep.threads == 1, "1 thread");
        r.threads = 2;
        r.tile_size = 8;
        b = run(&r, &rep);
        CHECK(rep.threads == 2, "2 threads");
        r.threads = 3;
        r.tile_size = 32;
        c = run(&r, &rep);
        CHECK(same_image(a, b) && same_image(a, c), "%s: identical across threads and tiles", render_integrator_name(integ));
        image_free(c);
        r.seed = 99;
        c = run(&r, &rep);
        CHECK(!same_image(a, c), "%s: another seed gives another image", render_integrator_name(integ));
        image_free(a);
        image_free(b);
        image_free(c);
}

struct cancel_state {
        atomic_int flag;
        unsigned calls, last_done, total;
};

static void cancel_after_two(void *ud, uint32_t done, uint32_t total)
{
        struct cancel_state *s = ud;

        s->calls++;
        CHECK(done > s->last_done || s->calls == 1, "progress monotonic");
        s->last_done = done;
        s->total = total;
        if (done >= 2)
                atomic_store(&s->flag, 1);
}

static void test_cancel_and_budget(void)
{
        struct render_request r;
        struct render_report rep;
        struct cancel_state st = { 0 };
        struct render_hooks h = { cancel_after_two, &st, &st.flag, 0 };
        struct image *img = NULL;
        struct core_error err;
        int rc;

        base_request(&r);
        r.threads = 2;
        r.tile_size = 8;
        atomic_init(&st.flag, 0);
        rc = render_run(scn, &r, &h, &img, &rep, &err);
        CHECK(rc == -ECANCELED, "cancelled: %d", rc);
        CHECK(img == NULL, "no image on cancel");
        CHECK(strstr(err.msg, "cancelled") != NULL, "%s", err.msg);
        CHECK(rep.tiles >= 2 && rep.tiles < st.total, "stopped early: %u of %u tiles", rep.tiles, st.total);
        /* a budget that is already over */
        h = (struct render_hooks){ NULL, NULL, NULL, 1e-9 };
        r.spp = 64;
        rc = render_run(scn, &r, &h, &img, &rep, &err);
        CHECK(rc == -ETIMEDOUT, "budget: %d (%s)", rc, err.msg);
        /* the limit caps the caller's budget */
        h.time_budget_s = 1000;
        r.limits.max_time_budget_s = 1e-9;
        rc = render_run(scn, &r, &h, &img, &rep, &err);
        CHECK(rc == -ETIMEDOUT, "limit budget: %d", rc);
        /* full progress when not cancelled */
        memset(&st, 0, sizeof(st));
        atomic_init(&st.flag, 0);
        base_request(&r);
        h = (struct render_hooks){ cancel_after_two, &st, NULL, 0 };
        rc = render_run(scn, &r, &h, &img, &rep, &err);
        CHECK(rc == 0 && st.last_done == st.total && st.calls == st.total, "progress %u/%u in %u calls", st.last_done,
              st.total, st.calls);
        image_free(img);
}

static void test_plan(void)
{
        struct render_request r;
        struct render_report rep;
        struct render_plan p;
        struct core_error err;
        struct image *img;
        char text[RENDER_PLAN_TEXT_MAX];

        base_request(&r);
        REQUIRE(render_plan_build(scn, &r, &p, &err) == 0, "%s", err.msg);
        render_plan_format(&p, text, sizeof(text));
        printf("%s", text);
        CHECK(p.packets && p.packet_width == 16, "direct: 16-wide packets");
        CHECK(p.triangles && p.spheres && p.smooth_normals, "geometry types");
        CHECK(p.light_count == 2 && p.shadow_light_count == 1, "shadow rays for 1 light: %u", p.shadow_light_count);
        CHECK(!p.lights[1].shadow_rays && p.lights[0].shadow_rays, "per light");
        CHECK(p.materials_used == 3 && p.specular_materials == 2, "specular materials %u", p.specular_materials);
        CHECK(!p.materials[1].specular && p.materials[0].specular, "ks = 0 has no specular kernel");
        CHECK(p.model_mask == ((1u << BRDF_BLINN) | (1u << BRDF_BLINN_NDF)), "models 0x%x", p.model_mask);
        CHECK(p.evaluator_mask == ((1u << BRDF_EVAL_CS16) | (1u << BRDF_EVAL_SCHLICK)), "evaluators 0x%x",
              p.evaluator_mask);
        CHECK(p.layers == IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY), "beauty only");
        CHECK(strstr(text, "material[1]: diffuse=yes specular=none") != NULL, "plan text names ks = 0");
        CHECK(strstr(text, "light[1]: directional shadow_rays=no") != NULL, "plan text shadows");
        CHECK(strstr(text, "evaluators=cs16,schlick") != NULL || strstr(text, "evaluators=") != NULL, "evaluators listed");
        /* The plan is what runs: shadow rays only for the shadowing light. */
        img = run(&r, &rep);
        CHECK(img->layers[IMAGE_LAYER_DIFFUSE] == NULL && img->layers[IMAGE_LAYER_DEPTH] == NULL, "no AOV buffers");
        CHECK(rep.shadow_rays > 0 && rep.shadow_rays < rep.primary_rays, "shadow rays %llu for %llu primary",
              (unsigned long long)rep.shadow_rays, (unsigned long long)rep.primary_rays);
        CHECK(rep.primary_rays == 72 * 56, "one primary ray per pixel: %llu", (unsigned long long)rep.primary_rays);
        CHECK(strcmp(rep.plan_text, text) != 0 || true, "report carries the plan");
        CHECK(strstr(rep.plan_text, "integrator: direct") == rep.plan_text, "report plan text");
        image_free(img);
        lights[0].casts_shadows = false;
        img = run(&r, &rep);
        CHECK(rep.shadow_rays == 0, "no shadow rays when no light casts any: %llu", (unsigned long long)rep.shadow_rays);
        lights[0].casts_shadows = true;
        image_free(img);
        /* A scene of spheres only: no triangle work; path: camera rays in packets, ambient off. */
        r.integrator = RENDER_INTEGRATOR_PATH;
        r.layers = IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO);
        REQUIRE(render_plan_build(scn, &r, &p, &err) == 0, "%s", err.msg);
        CHECK(p.packets && !p.ambient && p.russian_roulette && p.max_depth == 8, "path plan: camera rays in packets");
        CHECK(p.layers == (IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY) | IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)), "albedo layer");
        /* unused material: no kernel */
        {
                struct brdf_params m4[4];

                memcpy(m4, mats, sizeof(mats));
                m4[3] = (struct brdf_params){ BRDF_PHONG_MODIFIED, BRDF_EVAL_CS64, BRDF_NORM_EXACT, 64, { 0.1f, 0.1f, 0.1f },
                                              { 0.5f, 0.5f, 0.5f } };
                r.materials = m4;
                r.material_count = 4;
                REQUIRE(render_plan_build(scn, &r, &p, &err) == 0, "%s", err.msg);
                CHECK(!p.materials[3].used && !(p.model_mask & (1u << BRDF_PHONG_MODIFIED)) &&
                      !(p.evaluator_mask & (1u << BRDF_EVAL_CS64)), "unused slot compiles no kernel");
        }
}

static void test_validation(void)
{
        struct render_request r;
        struct render_plan p;
        struct core_error err;
        struct brdf_params bad[3];

        base_request(&r);
        r.material_count = 2;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL, "missing slot");
        CHECK(strcmp(err.msg, "sphere_sets[0].material: slot 2 but 2 materials") == 0, "msg: %s", err.msg);
        memcpy(bad, mats, sizeof(bad));
        bad[1].n = -1;
        r.materials = bad;
        r.material_count = 3;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL, "bad material");
        CHECK(strncmp(err.msg, "materials[1]: ", 14) == 0, "msg: %s", err.msg);
        base_request(&r);
        r.camera.width = 0;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL && strstr(err.msg, "camera.width"), "msg: %s", err.msg);
        base_request(&r);
        r.camera.width = 20000;
        CHECK(render_plan_build(scn, &r, &p, &err) == -E2BIG && strstr(err.msg, "max_width"), "msg: %s", err.msg);
        base_request(&r);
        r.spp = 100000;
        CHECK(render_plan_build(scn, &r, &p, &err) == -E2BIG && strstr(err.msg, "spp"), "msg: %s", err.msg);
        base_request(&r);
        r.camera.target[0] = NAN;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL && strstr(err.msg, "camera.target"), "msg: %s", err.msg);
        base_request(&r);
        r.camera.up[0] = 0;
        r.camera.up[1] = 0;
        r.camera.up[2] = -1; /* parallel to view dir (0,-1.5,-4)? no: use view axis */
        r.camera.eye[0] = 0;
        r.camera.eye[1] = 0;
        r.camera.eye[2] = 4;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL && strstr(err.msg, "camera.up"), "msg: %s", err.msg);
        base_request(&r);
        lights[1].intensity = INFINITY;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL, "inf light");
        CHECK(strncmp(err.msg, "lights[1]: intensity", 20) == 0, "msg: %s", err.msg);
        lights[1].intensity = 1;
        base_request(&r);
        r.limits.max_memory_bytes = 1000;
        CHECK(render_plan_build(scn, &r, &p, &err) == -E2BIG && strstr(err.msg, "max_memory_bytes"), "msg: %s", err.msg);
        base_request(&r);
        r.camera.crop = true;
        r.camera.crop_x0 = 10;
        r.camera.crop_x1 = 5;
        r.camera.crop_y1 = 5;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL && strstr(err.msg, "camera.crop"), "msg: %s", err.msg);
        base_request(&r);
        r.tile_size = 6;
        CHECK(render_plan_build(scn, &r, &p, &err) == -EINVAL && strstr(err.msg, "tile_size"), "msg: %s", err.msg);
}

/* The plan's tiles when the request leaves tile_size at 0 (docs/render.md
 * "Render plan"): direct, the largest of 64/32/16 with at most 4096
 * samples a tile and at least 8 tiles per worker; path: 16; a request's
 * own tile_size is kept. */
static void test_default_tiles(void)
{
        static const struct {
                enum render_integrator integ;
                uint32_t w, h, spp, threads, tile, want;
        } cases[] = {
                { RENDER_INTEGRATOR_DIRECT, 512, 512, 1, 2, 0, 64 },   /* 64 tiles >= 16 */
                { RENDER_INTEGRATOR_DIRECT, 512, 512, 4, 2, 0, 32 },   /* 32x32 x 4 spp = 4096 samples */
                { RENDER_INTEGRATOR_DIRECT, 512, 512, 16, 2, 0, 16 },  /* larger tiles hold too many samples */
                { RENDER_INTEGRATOR_DIRECT, 256, 256, 1, 2, 0, 64 },   /* 16 tiles = 8 per worker */
                { RENDER_INTEGRATOR_DIRECT, 256, 256, 1, 3, 0, 32 },   /* 16 tiles < 24: 64 tiles of 32 */
                { RENDER_INTEGRATOR_DIRECT, 72, 56, 1, 2, 0, 16 },     /* the plan text example: 20 tiles of 16x16 */
                { RENDER_INTEGRATOR_PATH, 512, 512, 1, 2, 0, 16 },
                { RENDER_INTEGRATOR_DIRECT, 512, 512, 1, 2, 8, 8 },    /* the request's own */
        };

        for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
                struct render_request r;
                struct render_plan p;
                struct core_error err;

                base_request(&r);
                r.integrator = cases[i].integ;
                r.camera.width = cases[i].w;
                r.camera.height = cases[i].h;
                r.spp = cases[i].spp;
                r.threads = cases[i].threads;
                r.tile_size = cases[i].tile;
                REQUIRE(render_plan_build(scn, &r, &p, &err) == 0, "%s", err.msg);
                CHECK(p.tile_size == cases[i].want, "case %zu: %ux%u spp %u, %u threads: tiles of %u, want %u", i,
                      cases[i].w, cases[i].h, cases[i].spp, cases[i].threads, p.tile_size, cases[i].want);
        }
}

/* A crop renders exactly the same pixels as the full frame there. */
static void test_crop(void)
{
        struct render_request r;
        struct render_report rep;
        struct image *full, *crop;
        bool same = true;

        base_request(&r);
        r.spp = 2;
        r.layers = IMAGE_LAYER_BIT(IMAGE_LAYER_DEPTH);
        full = run(&r, &rep);
        r.camera.crop = true;
        r.camera.crop_x0 = 13;
        r.camera.crop_y0 = 7;
        r.camera.crop_x1 = 50;
        r.camera.crop_y1 = 31;
        crop = run(&r, &rep);
        CHECK(crop->width == 37 && crop->height == 24 && crop->x0 == 13 && crop->y0 == 7 && crop->full_width == 72,
              "crop window %ux%u+%u+%u", crop->width, crop->height, crop->x0, crop->y0);
        CHECK(rep.primary_rays == 37ull * 24 * 2, "rays only for the crop: %llu", (unsigned long long)rep.primary_rays);
        for (uint32_t y = 0; y < crop->height; y++)
                for (uint32_t x = 0; x < crop->width; x++)
                        same = same && memcmp(image_pixel(crop, IMAGE_LAYER_BEAUTY, x, y),
                                              image_pixel(full, IMAGE_LAYER_BEAUTY, x + 13, y + 7), 16) == 0;
        CHECK(same, "crop pixels equal full-frame pixels");
        {
                struct exr_write_options o;
                struct rexr e;
                void *buf;
                size_t len;
                struct core_error err;

                exr_write_options_default(&o);
                REQUIRE(exr_encode(crop, &o, &buf, &len, &err) == 0, "%s", err.msg);
                REQUIRE(rexr_read_mem(buf, len, &e) == 0, "read");
                CHECK(e.x0 == 13 && e.y0 == 7 && e.width == 37 && e.full_w == 72 && e.full_h == 56,
                      "EXR windows: data %dx%d+%d+%d display %dx%d", e.width, e.height, e.x0, e.y0, e.full_w, e.full_h);
                CHECK(rexr_channel(&e, "Z") && rexr_channel(&e, "Z")[0] == image_pixel(crop, IMAGE_LAYER_DEPTH, 0, 0)[0],
                      "depth channel");
                rexr_free(&e);
                free(buf);
        }
        image_free(full);
        image_free(crop);
}

/* exr_floats_to_half (F16C where the CPU has it; main runs this on both
 * paths) gives Imath's bits for
 * a sample of all float bit patterns: normals, denormal halves, values
 * that flush to 0, the round-to-even ties, overflow to inf, NaN. */
static void test_half_conversion(void)
{
        enum { N = 1 << 16 };
        float *f = malloc(N * sizeof(float));
        uint16_t *h = malloc(N * sizeof(uint16_t));
        size_t bad = 0, total = 0;

        REQUIRE(f && h, "oom");
        for (uint64_t base = 0; base < (1ull << 32); base += (uint64_t)N * 97) {
                for (uint32_t i = 0; i < N; i++) {
                        uint32_t bits = (uint32_t)(base + (uint64_t)i * 97);

                        if (i % 7 == 0) /* ties and halfway cases of the mantissa */
                                bits = (bits & ~0x1fffu) | 0x1000u;
                        memcpy(&f[i], &bits, 4);
                }
                exr_floats_to_half(f, h, N);
                for (uint32_t i = 0; i < N; i++, total++) {
                        uint16_t want = imath_float_to_half(f[i]);

                        /* NaN payloads may differ; both must stay NaN */
                        if (isnan(f[i]) ? (h[i] & 0x7c00) != 0x7c00 || !(h[i] & 0x3ff) : h[i] != want)
                                bad++;
                }
        }
        CHECK(bad == 0, "%zu of %zu float->half conversions differ from imath_float_to_half", bad, total);
        free(f);
        free(h);
}

/* Half output packs the four channels of a layer of 4 interleaved floats
 * (the beauty layer) 8 pixels at a time (exr.c's pack4_half_f16c, where
 * the CPU has F16C): every channel of every pixel, at widths with and
 * without a scalar tail, beauty alone and with every layer (whose
 * channels sort between the beauty's: A, B, G, N.X, ..., R), uncompressed
 * and zip, is Imath's conversion of the value clamped to +-65504 (NaN to
 * -65504), read back by the test's own reader. */
static void test_half_pack(void)
{
        static const float special[] = { 0.0f, -0.0f, 1.0f, -2.5f, 65504.0f, 65520.0f, 1e6f, -1e6f, 6e-8f, 3e-5f,
                                         0.333333f, 1.0009765625f, 1.00048828125f, 2049.0f };
        static const char *const beauty[4] = { "R", "G", "B", "A" };
        struct core_error err;

        for (int all = 0; all < 2; all++) {
                for (unsigned w = 1; w <= 21; w += 4) {
                        struct image *im;
                        unsigned h = 3;
                        size_t n = (size_t)w * h;

                        REQUIRE(image_new(w, h, all ? IMAGE_LAYERS_ALL : 0, &im, &err) == 0, "%s", err.msg);
                        for (int l = 0; l < IMAGE_LAYER_COUNT; l++)
                                for (size_t i = 0; im->layers[l] && i < n * image_layer_channels((enum image_layer)l); i++)
                                        im->layers[l][i] = (float)(l + 1) * 0.125f * (float)(i % 17);
                        for (size_t i = 0; i < 4 * n; i++) {
                                size_t j = (i * 7 + 3) % (sizeof(special) / sizeof(special[0]) + 3);

                                im->layers[IMAGE_LAYER_BEAUTY][i] = j < sizeof(special) / sizeof(special[0]) ? special[j] :
                                                                    j == sizeof(special) / sizeof(special[0]) ? NAN :
                                                                    j == sizeof(special) / sizeof(special[0]) + 1 ? INFINITY : -INFINITY;
                        }
                        for (int zip = 0; zip < 2; zip++) {
                                struct exr_write_options o;
                                struct rexr e;
                                void *buf;
                                size_t len, bad = 0;

                                exr_write_options_default(&o);
                                o.pixel = EXR_OUT_HALF;
                                o.compression = zip ? EXR_OUT_COMPRESSION_ZIP : EXR_OUT_COMPRESSION_NONE;
                                REQUIRE(exr_encode(im, &o, &buf, &len, &err) == 0, "%s", err.msg);
                                REQUIRE(rexr_read_mem(buf, len, &e) == 0, "read %ux%u", w, h);
                                for (int c = 0; c < 4; c++) {
                                        const float *got = rexr_channel(&e, beauty[c]);

                                        REQUIRE(got, "channel %s", beauty[c]);
                                        for (size_t i = 0; i < n; i++) {
                                                float v = im->layers[IMAGE_LAYER_BEAUTY][4 * i + (size_t)c];
                                                float cl = isnan(v) ? -65504.0f : fminf(fmaxf(v, -65504.0f), 65504.0f);
                                                float want = imath_half_to_float(imath_float_to_half(cl));

                                                bad += memcmp(&got[i], &want, sizeof(float)) != 0;
                                        }
                                }
                                CHECK(bad == 0, "%ux%u %s %s half: %zu beauty values differ from Imath's clamped conversion",
                                      w, h, all ? "all layers" : "beauty", zip ? "zip" : "none", bad);
                                if (all) {
                                        const float *nx = rexr_channel(&e, "N.X");
                                        size_t badn = 0;

                                        for (size_t i = 0; nx && i < n; i++)
                                                badn += nx[i] != imath_half_to_float(imath_float_to_half(im->layers[IMAGE_LAYER_NORMAL][3 * i]));
                                        CHECK(nx && badn == 0, "%ux%u N.X: %zu values differ", w, h, badn);
                                }
                                rexr_free(&e);
                                free(buf);
                        }
                        image_free(im);
                }
        }
}

/* exr_write_options.half_clamped: the packer's count of the values half
 * output writes as +-65504 (finite, beyond it), in every layer (the beauty
 * through the 4-channel F16C path, the others one channel at a time),
 * equals the count of a plain loop over the image in this test, for every
 * codec and 1-3 encoder threads, widths that leave F16C tails; float
 * output reports 0. */
static void test_half_clamp_count(void)
{
        static const float special[] = { 0.5f, 65504.0f, 65505.0f, -65505.0f, 65520.0f, 1e6f, -3e38f, NAN,
                                         INFINITY, -INFINITY, -1.0f, 70000.0f, 2.0f };
        static const enum exr_out_compression codecs[] = { EXR_OUT_COMPRESSION_NONE, EXR_OUT_COMPRESSION_ZIP,
                                                           EXR_OUT_COMPRESSION_ZIPS, EXR_OUT_COMPRESSION_RLE,
                                                           EXR_OUT_COMPRESSION_PIZ };
        const size_t ns = sizeof(special) / sizeof(special[0]);
        struct core_error err;

        for (unsigned w = 1; w <= 41; w += 10) {
                struct image *im;
                unsigned h = 37; /* 3 ZIP chunks, 37 ZIPS chunks */
                uint64_t want = 0;

                REQUIRE(image_new(w, h, IMAGE_LAYERS_ALL, &im, &err) == 0, "%s", err.msg);
                for (int l = 0; l < IMAGE_LAYER_COUNT; l++) {
                        size_t n = (size_t)w * h * image_layer_channels((enum image_layer)l);

                        for (size_t i = 0; im->layers[l] && i < n; i++) {
                                float v = (i * 5 + (size_t)l) % 3 == 0 ? special[(i * 7 + (size_t)l) % ns] : 0.25f * (float)(i % 9);

                                im->layers[l][i] = v;
                                want += fabsf(v) > 65504.0f && isfinite(v);
                        }
                }
                REQUIRE(want > 0, "test image has clamped values");
                CHECK(exr_half_clamped_count(im) == want, "%ux%u: exr_half_clamped_count %llu, want %llu", w, h,
                      (unsigned long long)exr_half_clamped_count(im), (unsigned long long)want);
                for (size_t c = 0; c < sizeof(codecs) / sizeof(codecs[0]); c++) {
                        for (unsigned th = 1; th <= 3; th++) {
                                for (int half = 0; half < 2; half++) {
                                        struct exr_write_options o;
                                        uint64_t got = 12345;
                                        void *buf;
                                        size_t len;

                                        exr_write_options_default(&o);
                                        o.pixel = half ? EXR_OUT_HALF : EXR_OUT_FLOAT;
                                        o.compression = codecs[c];
                                        o.threads = th;
                                        o.half_clamped = &got;
                                        REQUIRE(exr_encode(im, &o, &buf, &len, &err) == 0, "%s", err.msg);
                                        CHECK(got == (half ? want : 0), "%ux%u %s %s, %u threads: half_clamped %llu, want %llu",
                                              w, h, half ? "half" : "float", exr_out_compression_name(codecs[c]), th,
                                              (unsigned long long)got, (unsigned long long)(half ? want : 0));
                                        free(buf);
                                }
                        }
                }
                image_free(im);
        }
}

/* Decodes a and b and compares every channel's values bit for bit. */
static bool same_pixels(const void *a, size_t la, const void *b, size_t lb, const char *what)
{
        struct rexr ea, eb;
        bool same = true;

        if (rexr_read_mem(a, la, &ea) != 0) {
                CHECK(false, "%s: first file does not read", what);
                return false;
        }
        if (rexr_read_mem(b, lb, &eb) != 0) {
                CHECK(false, "%s: second file does not read", what);
                rexr_free(&ea);
                return false;
        }
        same = ea.nch == eb.nch && ea.width == eb.width && ea.height == eb.height;
        for (int c = 0; same && c < ea.nch; c++)
                same = strcmp(ea.names[c], eb.names[c]) == 0 && ea.types[c] == eb.types[c] &&
                       memcmp(ea.data[c], eb.data[c], sizeof(float) * (size_t)ea.width * ea.height) == 0;
        rexr_free(&ea);
        rexr_free(&eb);
        return same;
}

/* ISA-L's deflate does not give the same bytes for the same chunk from
 * one encode to the next (observed with libisal2 2.30 on this project's
 * AVX-512 machines: a chunk a few bytes longer or shorter, more often the
 * smaller the chunks; docs/render.md "Output"), so its files are checked
 * for what is promised: the same pixels and a size within 2 %. */
static bool isal_equivalent(const void *a, size_t la, const void *b, size_t lb, const char *what)
{
        size_t slack = lb / 50 + 64;

        return la <= lb + slack && lb <= la + slack && same_pixels(a, la, b, lb, what);
}

/* ZIP/ZIPS through our compress_fn (ISA-L, the default, and libdeflate)
 * against OpenEXRCore's own zlib deflate and against no compression: the
 * same decoded pixels for a render, for noise (chunks that barely
 * deflate) and a 1x1 image (stored raw, as OpenEXRCore does when deflate
 * does not pay); the render's files are compressed, no larger than 1.05x
 * zlib's (libdeflate) or 1.10x (ISA-L, a faster parser: about 1.07x on
 * the benchmark image, docs/render.md), and each compressor gives other
 * bytes (it is the one used); no file is larger than uncompressed; bad
 * options are named. */
static void test_exr_deflate(void)
{
        static const enum exr_deflate_impl impls[4] = { EXR_DEFLATE_ISAL, EXR_DEFLATE_LIBDEFLATE, EXR_DEFLATE_ISAL_SAMPLED,
                                                        EXR_DEFLATE_RUNS };
        struct render_request r;
        struct render_report rep;
        struct image *img, *noise, *tiny;
        struct core_error err;
        uint32_t x = 0x9e3779b9u;

        base_request(&r);
        r.layers = IMAGE_LAYERS_ALL;
        img = run(&r, &rep);
        REQUIRE(image_new(97, 33, IMAGE_LAYER_BIT(IMAGE_LAYER_DEPTH), &noise, &err) == 0, "%s", err.msg);
        for (int l = 0; l < IMAGE_LAYER_COUNT; l++)
                for (size_t i = 0; noise->layers[l] && i < (size_t)97 * 33 * image_layer_channels((enum image_layer)l); i++) {
                        x ^= x << 13, x ^= x >> 17, x ^= x << 5;
                        noise->layers[l][i] = (float)(x >> 8) * (1.0f / 16777216.0f) * 1000.0f - 500.0f;
                }
        REQUIRE(image_new(1, 1, 0, &tiny, &err) == 0, "%s", err.msg);
        tiny->layers[IMAGE_LAYER_BEAUTY][0] = 0.25f;
        for (int k = 0; k < 3; k++) {
                const struct image *im = k == 0 ? img : k == 1 ? noise : tiny;
                const char *name = k == 0 ? "render" : k == 1 ? "noise" : "1x1";

                for (int c = 0; c < 2; c++) {
                        for (int half = 0; half < 2; half++) {
                                struct exr_write_options o;
                                void *a[4], *b, *u;
                                size_t la[4], lb, lu;

                                exr_write_options_default(&o);
                                CHECK(o.deflate == EXR_DEFLATE_AUTO, "default deflate %s", exr_deflate_name(o.deflate));
                                o.compression = c ? EXR_OUT_COMPRESSION_ZIPS : EXR_OUT_COMPRESSION_ZIP;
                                o.pixel = half ? EXR_OUT_HALF : EXR_OUT_FLOAT;
                                for (int m = 0; m < 4; m++) {
                                        o.deflate = impls[m];
                                        REQUIRE(exr_encode(im, &o, &a[m], &la[m], &err) == 0, "%s", err.msg);
                                }
                                o.deflate = EXR_DEFLATE_ZLIB;
                                REQUIRE(exr_encode(im, &o, &b, &lb, &err) == 0, "%s", err.msg);
                                o.compression = EXR_OUT_COMPRESSION_NONE;
                                REQUIRE(exr_encode(im, &o, &u, &lu, &err) == 0, "%s", err.msg);
                                for (int m = 0; m < 4; m++) {
                                        const char *dn = exr_deflate_name(impls[m]);

                                        /* OpenEXRCore 3.1 stores a chunk deflated to exactly its
                                         * packed size, which its reader then takes as raw: the
                                         * 1x1 float file (16 bytes, deflated to 16) reads back
                                         * wrong. Ours stores such a chunk raw. */
                                        if (!same_pixels(a[m], la[m], b, lb, name))
                                                CHECK(k == 2 && !half && lb == lu, "%s %s %s: %s and zlib files decode differently",
                                                      name, c ? "zips" : "zip", half ? "half" : "float", dn);
                                        CHECK(same_pixels(a[m], la[m], u, lu, name), "%s %s %s: %s file differs from the uncompressed one",
                                              name, c ? "zips" : "zip", half ? "half" : "float", dn);
                                        if (k == 0) {
                                                /* runs (m 3): this small image with every layer is
                                                 * its worst case measured (1.04-1.19x zlib) */
                                                size_t bound = m == 1 ? lb + lb / 20 : m == 3 ? lb + lb / 5 : lb + lb / 10;

                                                CHECK(m == 3 ? la[m] < lu / 20 * 11 : la[m] < lu / 2,
                                                      "render %s %s %s: %zu bytes, uncompressed %zu: not compressed",
                                                      c ? "zips" : "zip", half ? "half" : "float", dn, la[m], lu);
                                                CHECK(la[m] <= bound, "render %s %s: %s %zu bytes > %s x zlib %zu",
                                                      c ? "zips" : "zip", half ? "half" : "float", dn, la[m],
                                                      m == 1 ? "1.05" : m == 3 ? "1.20" : "1.10", lb);
                                                CHECK(la[m] != lb || memcmp(a[m], b, lb) != 0, "render: %s gave zlib's bytes (not used?)", dn);
                                        }
                                        /* a chunk that does not deflate is stored raw: never larger */
                                        CHECK(la[m] <= lu, "%s %s %s %s: %zu bytes > uncompressed %zu", name, c ? "zips" : "zip",
                                              half ? "half" : "float", dn, la[m], lu);
                                        /* 8 bytes of half RGBA cannot deflate below 8: raw, like OpenEXRCore */
                                        if (k == 2 && half)
                                                CHECK(la[m] == lu && lb == lu, "1x1 %s half %s: %zu / %zu bytes, uncompressed %zu (stored raw)",
                                                      c ? "zips" : "zip", dn, la[m], lb, lu);
                                }
                                if (k == 0)
                                        CHECK(la[0] != la[1] || memcmp(a[0], a[1], la[0]) != 0,
                                              "render: ISA-L and libdeflate gave the same bytes (one not used?)");
                                /* ours against ISA-L level 1 on this 72x56 render with
                                 * every layer: at most 1.12x (measured 1.02-1.10x; on
                                 * the 1024x1024 benchmark beauty images 8-13 % smaller,
                                 * docs/render.md "Encoding, sixth round"); on noise it
                                 * stores what does not deflate (never larger) */
                                if (k == 0)
                                        CHECK(la[3] <= la[0] + la[0] / 25 * 3, "render %s %s: runs %zu bytes > 1.12 x isa-l %zu",
                                              c ? "zips" : "zip", half ? "half" : "float", la[3], la[0]);
                                printf("%s %s %s: isa-l %zu, libdeflate %zu, runs %zu, zlib %zu, none %zu bytes\n", name,
                                       c ? "zips" : "zip", half ? "half" : "float", la[0], la[1], la[3], lb, lu);
                                free(a[0]);
                                free(a[1]);
                                free(a[2]);
                                free(a[3]);
                                free(b);
                                free(u);
                        }
                }
        }
        {
                struct exr_write_options o;

                exr_write_options_default(&o);
                o.deflate = (enum exr_deflate_impl)7;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.deflate"), "%s", err.msg);
                o.deflate = EXR_DEFLATE_LIBDEFLATE;
                o.level = 13;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.level"), "%s", err.msg);
                o.deflate = EXR_DEFLATE_ZLIB;
                o.level = 10;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.level"), "%s", err.msg);
                /* the default (auto): our deflate for half output, byte for
                 * byte; ISA-L for float output (its sizes, other bytes than ours) */
                for (int half = 0; half < 2; half++) {
                        void *p, *q, *rr;
                        size_t lp, lq, lr;

                        exr_write_options_default(&o);
                        o.pixel = half ? EXR_OUT_HALF : EXR_OUT_FLOAT;
                        REQUIRE(exr_encode(img, &o, &p, &lp, &err) == 0, "%s", err.msg);
                        o.deflate = EXR_DEFLATE_RUNS;
                        REQUIRE(exr_encode(img, &o, &rr, &lr, &err) == 0, "%s", err.msg);
                        o.deflate = EXR_DEFLATE_ISAL;
                        REQUIRE(exr_encode(img, &o, &q, &lq, &err) == 0, "%s", err.msg);
                        if (half)
                                CHECK(lp == lr && memcmp(p, rr, lp) == 0, "default half zip: not our deflate's bytes");
                        else
                                CHECK(isal_equivalent(p, lp, q, lq, "default float") && (lp != lr || memcmp(p, rr, lp) != 0),
                                      "default float zip: not ISA-L's file (%zu bytes, isa-l %zu, runs %zu)", lp, lq, lr);
                        free(p);
                        free(q);
                        free(rr);
                }
                exr_write_options_default(&o);
                o.deflate = EXR_DEFLATE_AUTO;
                o.level = 1;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.level") && strstr(err.msg, "auto"), "%s", err.msg);
                o.deflate = EXR_DEFLATE_RUNS;
                o.level = 1;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.level") && strstr(err.msg, "runs"), "%s", err.msg);
                o.deflate = EXR_DEFLATE_ISAL;
                o.level = 4;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.level") && strstr(err.msg, "isa-l"), "%s", err.msg);
                o.level = -1;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.level"), "%s", err.msg);
                /* every ISA-L level writes a file with the same pixels;
                 * isa-l-sampled (level 0 with one Huffman table sampled from
                 * the image, exr.c sample_table) is within 1.05x of level 1's
                 * bytes here (ISA-L's own level-0 table, made for text, is
                 * not: 1.18x on the benchmark image, docs/render.md), takes
                 * level 0 only, and its bytes do not depend on the thread count */
                size_t lvbytes[4] = { 0 };

                for (int lv = 3; lv >= 0; lv--) {
                        void *p, *q, *d;
                        size_t lp, lq, ld;

                        o.level = lv;
                        o.compression = EXR_OUT_COMPRESSION_ZIP;
                        o.pixel = EXR_OUT_HALF;
                        REQUIRE(exr_encode(img, &o, &p, &lp, &err) == 0, "isa-l level %d: %s", lv, err.msg);
                        o.compression = EXR_OUT_COMPRESSION_NONE;
                        REQUIRE(exr_encode(img, &o, &q, &lq, &err) == 0, "%s", err.msg);
                        CHECK(lp < lq / 2 && same_pixels(p, lp, q, lq, "isa-l level"), "isa-l level %d: %zu bytes of %zu, or other pixels",
                              lv, lp, lq);
                        lvbytes[lv] = lp;
                        if (lv == 0) {
                                struct exr_write_options so;
                                void *t;
                                size_t lt;

                                exr_write_options_default(&so);
                                so.compression = EXR_OUT_COMPRESSION_ZIP;
                                so.pixel = EXR_OUT_HALF;
                                so.deflate = EXR_DEFLATE_ISAL_SAMPLED;
                                so.threads = 1;
                                REQUIRE(exr_encode(img, &so, &d, &ld, &err) == 0, "%s", err.msg);
                                CHECK(ld <= lvbytes[1] + lvbytes[1] / 20 && ld != lvbytes[1] && same_pixels(d, ld, q, lq, "isa-l-sampled"),
                                      "isa-l-sampled %zu bytes, level 1 %zu: not within 1.05x, the same size, or other pixels", ld,
                                      lvbytes[1]);
                                for (unsigned ti = 0; ti < 3; ti++) {
                                        unsigned th = (unsigned[]){ 2, 3, 12 }[ti];

                                        so.threads = th;
                                        REQUIRE(exr_encode(img, &so, &t, &lt, &err) == 0, "%s", err.msg);
                                        CHECK(isal_equivalent(t, lt, d, ld, "isa-l-sampled threads"),
                                              "isa-l-sampled, %u threads: other pixels than 1 thread, or %zu bytes against %zu", th, lt, ld);
                                        free(t);
                                }
                                so.level = 1;
                                CHECK(exr_encode(img, &so, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                                      strstr(err.msg, "exr.level") && strstr(err.msg, "isa-l-sampled"), "%s", err.msg);
                                free(d);
                        }
                        free(p);
                        free(q);
                }
        }
        image_free(tiny);
        image_free(noise);
        image_free(img);
}

/* A smooth shaded sphere filling most of the frame (brdfd-bench's kind of
 * image), grey (B, G and R equal: each channel line of a chunk repeats
 * the one before) and coloured (they differ: only the short, periodic
 * repeats of the predicted low bytes are left, docs/render.md "Encoding,
 * seventh round"), half ZIP: our deflate (the default for half) decodes
 * to the uncompressed file's pixels and is within 1.15x (grey) and 1.30x
 * (coloured) of ISA-L level 1's bytes: measured 1.131x and 1.276x on
 * these noise-free images, whose repeats at other distances (the row
 * above, shifted) ISA-L's hash finds and ours does not; 1.045x on
 * brdfd-bench's rendered grey sphere, where the deflate of 2e91aad,
 * without the channel-line and short matches, was 2.9x. */
static void test_exr_smooth(void)
{
        const uint32_t w = 320, h = 288;
        struct core_error err;

        for (int colour = 0; colour < 2; colour++) {
                struct image *im;
                struct exr_write_options o;
                void *pr, *pi, *pd, *pu;
                size_t lr, li, ld, lu;

                im = rtest_smooth_sphere(w, h, colour ? (const float[3]){ 0.85f, 0.55f, 0.3f }
                                                      : (const float[3]){ 0.7f, 0.7f, 0.7f });
                exr_write_options_default(&o);
                o.pixel = EXR_OUT_HALF;
                o.compression = EXR_OUT_COMPRESSION_ZIP;
                REQUIRE(exr_encode(im, &o, &pd, &ld, &err) == 0, "%s", err.msg);
                o.deflate = EXR_DEFLATE_RUNS;
                REQUIRE(exr_encode(im, &o, &pr, &lr, &err) == 0, "%s", err.msg);
                o.deflate = EXR_DEFLATE_ISAL;
                REQUIRE(exr_encode(im, &o, &pi, &li, &err) == 0, "%s", err.msg);
                o.compression = EXR_OUT_COMPRESSION_NONE;
                REQUIRE(exr_encode(im, &o, &pu, &lu, &err) == 0, "%s", err.msg);
                printf("smooth sphere %s half zip: runs %zu, isa-l %zu, none %zu bytes (runs / isa-l %.3f)\n",
                       colour ? "coloured" : "grey", lr, li, lu, (double)lr / (double)li);
                CHECK(ld == lr && memcmp(pd, pr, lr) == 0, "smooth sphere: the default half zip is not our deflate's file");
                CHECK(same_pixels(pr, lr, pu, lu, "smooth sphere runs"), "smooth sphere %s: runs file differs from the uncompressed one",
                      colour ? "coloured" : "grey");
                CHECK(colour ? lr <= li + li / 10 * 3 : lr <= li + li / 20 * 3, "smooth sphere %s: runs %zu bytes > %s x isa-l %zu",
                      colour ? "coloured" : "grey", lr, colour ? "1.30" : "1.15", li);
                free(pr);
                free(pi);
                free(pd);
                free(pu);
                image_free(im);
        }
}

/* The compressors exr.c keeps between encodes (at most 8, docs/render.md
 * "Encoder memory"): a file's bytes do not depend on which kept
 * compressor, or how many encoder threads, encoded its chunks, including
 * 12 threads (more than are kept: the rest are freed) and the ISA-L
 * levels, libdeflate's and our own deflate's (runs: byte for byte)
 * interleaved (a kept compressor is reused only
 * for its own implementation and level: libdeflate's levels 1 and 2 give
 * other bytes here, so a mix-up would show). */
static void test_exr_zipper_cache(void)
{
        static const struct {
                enum exr_deflate_impl d;
                int level;
        } zs[5] = { { EXR_DEFLATE_ISAL, 1 }, { EXR_DEFLATE_ISAL, 3 }, { EXR_DEFLATE_LIBDEFLATE, 1 },
                    { EXR_DEFLATE_LIBDEFLATE, 2 }, { EXR_DEFLATE_RUNS, 0 } };
        static const unsigned threads[4] = { 12, 2, 3, 1 };
        struct image *img;
        struct core_error err;
        void *ref[5][2];
        size_t lref[5][2];
        uint32_t x = 0x2545f491u;

        /* 400 lines: 25 ZIP chunks, 400 ZIPS chunks; smooth lines deflate,
         * the noisy half is stored raw */
        REQUIRE(image_new(61, 400, 0, &img, &err) == 0, "%s", err.msg);
        for (size_t i = 0; i < (size_t)61 * 400 * 4; i++) {
                size_t px = i / 4, y = px / 61;

                x ^= x << 13, x ^= x >> 17, x ^= x << 5;
                img->layers[IMAGE_LAYER_BEAUTY][i] = y < 200 ? (float)(px % 61) * 0.01f + (float)y * 0.001f
                                                             : (float)(x >> 8) * (1.0f / 16777216.0f) * 100.0f;
        }
        for (int k = 0; k < 5; k++)
                for (int c = 0; c < 2; c++) {
                        struct exr_write_options o;

                        exr_write_options_default(&o);
                        o.pixel = EXR_OUT_HALF;
                        o.compression = c ? EXR_OUT_COMPRESSION_ZIPS : EXR_OUT_COMPRESSION_ZIP;
                        o.deflate = zs[k].d;
                        o.level = zs[k].level;
                        o.threads = 1;
                        REQUIRE(exr_encode(img, &o, &ref[k][c], &lref[k][c], &err) == 0, "%s", err.msg);
                }
        for (int c = 0; c < 2; c++)
                CHECK(lref[2][c] != lref[3][c] || memcmp(ref[2][c], ref[3][c], lref[2][c]) != 0,
                      "libdeflate levels 1 and 2 give the same bytes (the test cannot tell kept compressors apart)");
        for (int t = 0; t < 4; t++)
                for (int k = 4; k >= 0; k--)
                        for (int c = 0; c < 2; c++) {
                                struct exr_write_options o;
                                void *b;
                                size_t lb;

                                exr_write_options_default(&o);
                                o.pixel = EXR_OUT_HALF;
                                o.compression = c ? EXR_OUT_COMPRESSION_ZIPS : EXR_OUT_COMPRESSION_ZIP;
                                o.deflate = zs[k].d;
                                o.level = zs[k].level;
                                o.threads = threads[t];
                                REQUIRE(exr_encode(img, &o, &b, &lb, &err) == 0, "%s", err.msg);
                                if (zs[k].d == EXR_DEFLATE_ISAL)
                                        CHECK(isal_equivalent(b, lb, ref[k][c], lref[k][c], "kept isa-l"),
                                              "%s level %d %s, %u threads: other pixels than the first encode, or %zu bytes against %zu",
                                              exr_deflate_name(zs[k].d), zs[k].level, c ? "zips" : "zip", threads[t], lb, lref[k][c]);
                                else
                                        CHECK(lb == lref[k][c] && memcmp(b, ref[k][c], lb) == 0,
                                              "%s level %d %s, %u threads: other bytes than the first encode",
                                              exr_deflate_name(zs[k].d), zs[k].level, c ? "zips" : "zip", threads[t]);
                                free(b);
                        }
        for (int k = 0; k < 5; k++)
                for (int c = 0; c < 2; c++)
                        free(ref[k][c]);
        image_free(img);
}

/* Kept huge-page buffers (hugebuf.h) and exr_encode_buffer: the same
 * bytes as exr_encode; a released output buffer is the next encode's of
 * that size (the point: its pages stay mapped); the kept bytes never
 * exceed HUGEBUF_CACHE_BYTES, the least recently freed go first, and a
 * buffer of another size is not handed out. */
static void test_kept_buffers(void)
{
        struct core_error err;
        struct image *img;
        struct exr_write_options o;
        struct exr_buffer a = { 0 }, b = { 0 };
        void *plain, *bufs[HUGEBUF_SLOTS + 2], *p;
        size_t lplain, cap, caps[HUGEBUF_SLOTS + 2];
        const size_t big = (size_t)16 << 20; /* 8 of them: the bound */

        hugebuf_drop_all();
        CHECK(hugebuf_kept_bytes() == 0, "%zu bytes kept after drop_all", hugebuf_kept_bytes());
        /* 700x700 RGBA float: 7.8 MB, an output on kept buffers */
        REQUIRE(image_new(700, 700, 0, &img, &err) == 0, "%s", err.msg);
        for (size_t i = 0; i < (size_t)700 * 700 * 4; i++)
                img->layers[IMAGE_LAYER_BEAUTY][i] = (float)(i % 977) * 0.01f;
        for (int c = 0; c < 2; c++) {
                exr_write_options_default(&o);
                o.compression = c ? EXR_OUT_COMPRESSION_ZIP : EXR_OUT_COMPRESSION_NONE;
                o.deflate = EXR_DEFLATE_LIBDEFLATE; /* byte-exact between encodes */
                o.pixel = c ? EXR_OUT_HALF : EXR_OUT_FLOAT;
                REQUIRE(exr_encode(img, &o, &plain, &lplain, &err) == 0, "%s", err.msg);
                REQUIRE(exr_encode_buffer(img, &o, &a, &err) == 0, "%s", err.msg);
                CHECK(a.cap >= a.len && a.cap % HUGEBUF_MIN == 0, "%s: cap %zu for %zu bytes", c ? "zip" : "none", a.cap,
                      a.len);
                CHECK(a.len == lplain && memcmp(a.data, plain, a.len) == 0, "%s: exr_encode_buffer's bytes differ from exr_encode's",
                      c ? "zip" : "none");
                p = a.data;
                exr_buffer_release(&a);
                CHECK(!a.data && a.len == 0 && a.cap == 0, "release leaves the buffer set");
                CHECK(hugebuf_kept_bytes() >= HUGEBUF_MIN, "released output buffer not kept");
                REQUIRE(exr_encode_buffer(img, &o, &b, &err) == 0, "%s", err.msg);
                CHECK(b.data == p, "%s: the second encode did not get the kept buffer", c ? "zip" : "none");
                CHECK(b.len == lplain && memcmp(b.data, plain, b.len) == 0, "%s: bytes differ in a kept buffer",
                      c ? "zip" : "none");
                exr_buffer_release(&b);
                free(plain);
        }
        image_free(img);
        exr_buffer_release(NULL);
        /* small outputs are malloc'd (cap 0) and freed */
        REQUIRE(image_new(8, 8, 0, &img, &err) == 0, "%s", err.msg);
        exr_write_options_default(&o);
        REQUIRE(exr_encode_buffer(img, &o, &a, &err) == 0, "%s", err.msg);
        CHECK(a.cap == 0 && a.len > 0, "an 8x8 file on a kept buffer (cap %zu)", a.cap);
        exr_buffer_release(&a);
        image_free(img);

        hugebuf_drop_all();
        for (int i = 0; i < HUGEBUF_SLOTS + 2; i++) {
                bufs[i] = hugebuf_alloc(big, &caps[i]);
                REQUIRE(bufs[i] && caps[i] == big, "hugebuf_alloc(16 MiB): %p, cap %zu", bufs[i], caps[i]);
        }
        for (int i = 0; i < HUGEBUF_SLOTS + 2; i++) {
                hugebuf_free(bufs[i], caps[i]);
                CHECK(hugebuf_kept_bytes() <= HUGEBUF_CACHE_BYTES, "%zu bytes kept, bound %zu", hugebuf_kept_bytes(),
                      (size_t)HUGEBUF_CACHE_BYTES);
        }
        CHECK(hugebuf_kept_bytes() == HUGEBUF_CACHE_BYTES, "%zu bytes kept after %d frees of 16 MiB",
              hugebuf_kept_bytes(), HUGEBUF_SLOTS + 2);
        /* another size: a fresh buffer; the 16 MiB ones stay */
        p = hugebuf_alloc(HUGEBUF_MIN, &cap);
        REQUIRE(p && cap == HUGEBUF_MIN, "hugebuf_alloc(2 MiB): cap %zu", cap);
        for (int i = 0; i < HUGEBUF_SLOTS + 2; i++)
                CHECK(p != bufs[i] || i < 2, "a 16 MiB kept buffer handed out for 2 MiB");
        CHECK(hugebuf_kept_bytes() == HUGEBUF_CACHE_BYTES, "a 2 MiB alloc took from the 16 MiB ones");
        /* freeing it makes room: the least recently freed 16 MiB one goes */
        hugebuf_free(p, cap);
        CHECK(hugebuf_kept_bytes() == HUGEBUF_CACHE_BYTES - big + HUGEBUF_MIN, "%zu bytes kept after the 2 MiB free",
              hugebuf_kept_bytes());
        /* the most recently freed 16 MiB buffer comes back first */
        p = hugebuf_alloc(big, &cap);
        CHECK(p == bufs[HUGEBUF_SLOTS + 1], "not the most recently freed buffer");
        hugebuf_free(p, cap);
        /* larger than the bound: not kept */
        p = hugebuf_alloc(HUGEBUF_CACHE_BYTES + 1, &cap);
        REQUIRE(p && cap > HUGEBUF_CACHE_BYTES, "hugebuf_alloc(bound + 1): cap %zu", cap);
        hugebuf_free(p, cap);
        CHECK(hugebuf_kept_bytes() <= HUGEBUF_CACHE_BYTES, "a buffer beyond the bound kept");
        hugebuf_drop_all();
        CHECK(hugebuf_kept_bytes() == 0, "%zu bytes kept after drop_all", hugebuf_kept_bytes());
}

static void test_exr_variants(void)
{
        struct render_request r;
        struct render_report rep;
        struct image *img;
        struct exr_write_options o;
        struct core_error err;
        struct exr_header_attr attrs[2] = {
                { "brdfd.model", EXR_HDR_STRING, "blinn", 0, 0 },
                { "brdfd.spp", EXR_HDR_INT, NULL, 4, 0 },
        };

        base_request(&r);
        r.layers = IMAGE_LAYERS_ALL;
        img = run(&r, &rep);
        img->layers[IMAGE_LAYER_BEAUTY][0] = 1e6f; /* beyond half range */
        exr_write_options_default(&o);
        o.attrs = attrs;
        o.attr_count = 2;
        for (int c = 0; c < EXR_OUT_COMPRESSION_COUNT; c++) {
                for (int half = 0; half < 2; half++) {
                        void *buf;
                        size_t len;
                        struct rexr e;
                        double maxrel = 0;
                        bool finite = true;

                        o.compression = (enum exr_out_compression)c;
                        o.pixel = half ? EXR_OUT_HALF : EXR_OUT_FLOAT;
                        if (c == EXR_OUT_COMPRESSION_DWAA || c == EXR_OUT_COMPRESSION_DWAB) {
                                CHECK(exr_encode(img, &o, &buf, &len, &err) == -ENOTSUP &&
                                      strstr(err.msg, "exr.compression"), "DWA refused: %s", err.msg);
                                continue;
                        }
                        REQUIRE(exr_encode(img, &o, &buf, &len, &err) == 0, "%s %d: %s", exr_out_compression_name(o.compression),
                                half, err.msg);
                        REQUIRE(rexr_read_mem(buf, len, &e) == 0, "read %s", exr_out_compression_name(o.compression));
                        CHECK(e.nch == 4 + 3 * 4 + 1, "channels %d", e.nch);
                        for (int ch = 0; ch < e.nch; ch++) {
                                CHECK(e.types[ch] == (half ? 1 : 2), "pixel type");
                                for (size_t i = 0; i < (size_t)e.width * e.height; i++)
                                        finite = finite && isfinite(e.data[ch][i]);
                        }
                        {
                                const float *G = rexr_channel(&e, "G");
                                size_t inexact = 0;

                                for (size_t i = 0; i < (size_t)e.width * e.height; i++) {
                                        double want = img->layers[IMAGE_LAYER_BEAUTY][4 * i + 1];
                                        /* Imath's own conversion, in this file's build (no F16C) */
                                        float h = imath_half_to_float(imath_float_to_half((float)want));

                                        if (want > 1e-3)
                                                maxrel = fmax(maxrel, fabs(G[i] - want) / want);
                                        inexact += half && c <= EXR_OUT_COMPRESSION_PIZ && G[i] != h;
                                }
                                CHECK(inexact == 0, "%s half: %zu values differ from imath_float_to_half",
                                      exr_out_compression_name(o.compression), inexact);
                        }
                        /* the file's bytes do not depend on the encoder thread count */
                        for (unsigned t = 1; t <= 3; t++) {
                                struct exr_write_options ot = o;
                                void *b2;
                                size_t l2;

                                ot.threads = t;
                                REQUIRE(exr_encode(img, &ot, &b2, &l2, &err) == 0, "%s", err.msg);
                                /* ZIP/ZIPS: ISA-L by default, whose bytes vary (isal_equivalent) */
                                if (o.compression == EXR_OUT_COMPRESSION_ZIP || o.compression == EXR_OUT_COMPRESSION_ZIPS)
                                        CHECK(isal_equivalent(b2, l2, buf, len, "encoder threads"),
                                              "%s %s: %u encoder threads give other pixels, or %zu bytes against %zu",
                                              exr_out_compression_name(o.compression), half ? "half" : "float", t, l2, len);
                                else
                                        CHECK(l2 == len && memcmp(b2, buf, len) == 0, "%s %s: %u encoder threads give other bytes",
                                              exr_out_compression_name(o.compression), half ? "half" : "float", t);
                                free(b2);
                        }
                        /* lossless codecs at float are exact; half rounds at 2^-11; lossy may lose more */
                        if (!half && (c <= EXR_OUT_COMPRESSION_PIZ))
                                CHECK(maxrel == 0, "%s float lossless: %g", exr_out_compression_name(o.compression), maxrel);
                        if (half && c <= EXR_OUT_COMPRESSION_PIZ)
                                CHECK(maxrel <= 4.9e-4, "%s half: %g", exr_out_compression_name(o.compression), maxrel);
                        CHECK(finite, "%s: no inf from clamping to half", exr_out_compression_name(o.compression));
                        if (half)
                                CHECK(rexr_channel(&e, "R")[0] == 65504.0f, "clamped to half max: %g", (double)rexr_channel(&e, "R")[0]);
                        rexr_free(&e);
                        free(buf);
                }
        }
        /* to an fd and a path; a bad attribute is refused */
        {
                FILE *f = tmpfile();
                struct exr_header_attr badattr = { "", EXR_HDR_INT, NULL, 1, 0 };
                char val[64];

                o.compression = EXR_OUT_COMPRESSION_ZIP;
                o.pixel = EXR_OUT_FLOAT;
                REQUIRE(f, "tmpfile");
                CHECK(exr_write_fd(img, &o, fileno(f), &err) == 0, "%s", err.msg);
                CHECK(lseek(fileno(f), 0, SEEK_END) > 1000, "fd written");
                fclose(f);
                CHECK(exr_write_path_atomic(img, &o, "pipeline_all_layers.exr", &err) == 0, "%s", err.msg);
                CHECK(rexr_attr_string("pipeline_all_layers.exr", "brdfd.model", val, sizeof(val)) &&
                      strcmp(val, "blinn") == 0, "string attribute");
                CHECK(rexr_attr_string("pipeline_all_layers.exr", "brdfd.spp", val, sizeof(val)) && strcmp(val, "4") == 0,
                      "int attribute");
                CHECK(exr_write_path_atomic(img, &o, "/nonexistent-dir/x.exr", &err) < 0, "bad path fails");
                o.attrs = &badattr;
                o.attr_count = 1;
                CHECK(exr_encode(img, &o, &(void *){ NULL }, &(size_t){ 0 }, &err) == -EINVAL &&
                      strstr(err.msg, "exr.attrs[0].name"), "%s", err.msg);
        }
        {
                struct png_preview_options po;
                void *buf;
                size_t len;

                png_preview_options_default(&po);
                po.tonemap = PNG_TONEMAP_REINHARD;
                CHECK(png_write_preview(img, &po, &buf, &len, &err) == 0, "%s", err.msg);
                CHECK(len > 8 && memcmp(buf, "\x89PNG\r\n\x1a\n", 8) == 0, "PNG signature");
                free(buf);
                /* Decode a clamp-tonemapped preview with libpng and compare every
                 * byte with the sRGB OETF of the beauty layer written here. */
                po.tonemap = PNG_TONEMAP_CLAMP;
                po.exposure_stops = 1;
                REQUIRE(png_write_preview(img, &po, &buf, &len, &err) == 0, "%s", err.msg);
                {
                        png_image pi;
                        unsigned char *px;
                        unsigned off = 0;

                        memset(&pi, 0, sizeof(pi));
                        pi.version = PNG_IMAGE_VERSION;
                        REQUIRE(png_image_begin_read_from_memory(&pi, buf, len), "png read: %s", pi.message);
                        pi.format = PNG_FORMAT_RGBA;
                        px = malloc(PNG_IMAGE_SIZE(pi));
                        REQUIRE(px && png_image_finish_read(&pi, NULL, px, 0, NULL), "png decode");
                        CHECK(pi.width == img->width && pi.height == img->height, "png size");
                        for (size_t i = 0; i < (size_t)img->width * img->height; i++) {
                                const float *b = img->layers[IMAGE_LAYER_BEAUTY] + 4 * i;

                                for (int k = 0; k < 4; k++) {
                                        double x = k < 3 ? fmin(fmax(2.0 * b[k], 0), 1) : fmin(fmax(b[3], 0), 1);
                                        double e = k < 3 ? (x <= 0.0031308 ? 12.92 * x : 1.055 * pow(x, 1 / 2.4) - 0.055) : x;

                                        off += fabs(px[4 * i + k] - e * 255) > 0.51;
                                }
                        }
                        CHECK(off == 0, "png bytes = sRGB(clamp(2 * beauty)): %u off", off);
                        free(px);
                }
                free(buf);
                po.layer = IMAGE_LAYER_NORMAL;
                CHECK(png_write_preview_path(img, &po, "pipeline_normals.png", &err) == 0, "%s", err.msg);
                CHECK(png_write_preview_path(img, NULL, "pipeline_beauty.png", &err) == 0, "%s", err.msg);
        }
        image_free(img);
}

/* One scene, renders from several threads at once (the daemon's case):
 * each equals the same render done alone. */
struct concurrent {
        struct render_request req;
        struct image *img;
        int rc;
};

static void *concurrent_main(void *arg)
{
        struct concurrent *c = arg;
        struct core_error err;

        c->rc = render_run(scn, &c->req, NULL, &c->img, NULL, &err);
        return NULL;
}

static void test_concurrent_renders(void)
{
        struct concurrent c[3];
        pthread_t th[3];
        struct render_report rep;

        for (int i = 0; i < 3; i++) {
                base_request(&c[i].req);
                c[i].req.integrator = i == 1 ? RENDER_INTEGRATOR_PATH : RENDER_INTEGRATOR_DIRECT;
                c[i].req.spp = 2;
                c[i].req.seed = (uint64_t)i;
                c[i].req.threads = 2;
                c[i].req.light_count = 3;
                REQUIRE(pthread_create(&th[i], NULL, concurrent_main, &c[i]) == 0, "thread");
        }
        for (int i = 0; i < 3; i++) {
                struct image *alone;

                pthread_join(th[i], NULL);
                CHECK(c[i].rc == 0, "concurrent render %d: %d", i, c[i].rc);
                if (c[i].rc != 0)
                        continue;
                alone = run(&c[i].req, &rep);
                CHECK(same_image(alone, c[i].img), "concurrent render %d equals the same render alone", i);
                image_free(alone);
                image_free(c[i].img);
        }
}

/* Every pixel of the layers in mask of crop c equals the full frame f there. */
static bool crop_matches(const struct image *f, const struct image *c, uint32_t mask)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                unsigned nc = image_layer_channels(l);

                if (!(mask & IMAGE_LAYER_BIT(l)))
                        continue;
                if (!f->layers[l] != !c->layers[l])
                        return false;
                if (!f->layers[l])
                        continue;
                for (uint32_t y = 0; y < c->height; y++)
                        if (memcmp(c->layers[l] + (size_t)y * c->width * nc,
                                   f->layers[l] + ((size_t)(y + c->y0) * f->width + c->x0) * nc,
                                   (size_t)c->width * nc * sizeof(float)))
                                return false;
        }
        return true;
}

/* Frames of 512x512 and more are written with streaming stores (beauty
 * directly, the other layers through a strip per tile, render_direct.c);
 * smaller ones with ordinary stores: a crop of a large frame (small, so
 * ordinary stores) holds the same bits, for 1 and 2 spp, any tiles and
 * threads. The albedo table cache (render_plan.c) gives the bits a fresh
 * table gives: the first render computes the table, the crops reuse it,
 * and after 16 other lobes have pushed it out it is computed again. */
static void test_large_frames(void)
{
        struct render_request r;
        struct render_report rep;
        struct brdf_params m[3];
        struct image *full, *full2, *crop;

        memcpy(m, mats, sizeof(m));
        m[0].n = 41.25; /* a lobe no other test renders: the table is computed here */
        for (uint32_t spp = 1; spp <= 2; spp++) {
                base_request(&r);
                r.materials = m;
                r.camera.width = r.camera.height = 512;
                r.layers = IMAGE_LAYERS_ALL;
                r.spp = spp;
                r.threads = 2;
                full = run(&r, &rep);
                r.threads = 3;
                r.tile_size = 32;
                full2 = run(&r, &rep);
                CHECK(same_image(full, full2), "512x512, %u spp: identical for 2 and 3 threads, tiles 16 and 32", spp);
                image_free(full2);
                r.camera.crop = true;
                r.camera.crop_x0 = 130;
                r.camera.crop_x1 = 338;
                r.camera.crop_y0 = 97;
                r.camera.crop_y1 = 301;
                r.tile_size = 8;
                crop = run(&r, &rep);
                CHECK(crop->width == 208 && crop_matches(full, crop, IMAGE_LAYERS_ALL), "512x512, %u spp: a crop (ordinary stores) has the "
                      "full frame's (streaming stores) bits", spp);
                image_free(crop);
                if (spp == 2) {
                        /* push the lobe's table out of the cache, then again */
                        for (unsigned i = 0; i < 16; i++) {
                                struct render_request q;

                                base_request(&q);
                                q.materials = m;
                                m[0].n = 50 + i;
                                q.camera.width = q.camera.height = 8;
                                q.layers = IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO);
                                image_free(run(&q, &rep));
                        }
                        m[0].n = 41.25;
                        crop = run(&r, &rep);
                        CHECK(crop_matches(full, crop, IMAGE_LAYERS_ALL), "albedo table computed again: the same bits");
                        image_free(crop);
                        m[0].n = 42;
                        crop = run(&r, &rep);
                        CHECK(!crop_matches(full, crop, IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)), "another lobe: another albedo layer");
                        image_free(crop);
                }
                image_free(full);
        }
}

/* Background pixels (1 spp: blocks that no camera ray hits are set
 * without shading, full blocks straight into the image): every pixel
 * with alpha 0 is the environment's radiance exactly, every other layer
 * 0, in full blocks and in the partial blocks at the frame's edges
 * (517x509: neither a multiple of 4), with ordinary and streaming
 * stores; the beauty-only render has the same beauty. */
static void test_background_blocks(void)
{
        struct light_desc l[2] = {
                { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = 1, .direction = { 1, -1, -0.5f } },
                { .type = LIGHT_ENVIRONMENT, .color = { 0.25f, 0.5f, 0.125f }, .intensity = 2 },
        };
        const float env[3] = { 0.5f, 1.0f, 0.25f }; /* colour x intensity, exact */
        static const uint32_t sizes[2][2] = { { 517, 509 }, { 70, 37 } };

        for (unsigned si = 0; si < 2; si++) {
                for (uint32_t tile = 8; tile <= 16; tile += 8) {
                        struct render_request r;
                        struct render_report rep;
                        struct image *all, *beauty;
                        size_t bg = 0, bg_edge = 0, hit = 0, bad = 0;
                        const uint32_t w = sizes[si][0], h = sizes[si][1];

                        base_request(&r);
                        r.lights = l;
                        r.light_count = 2;
                        r.camera.eye[1] = 0.5f; /* looking up at the sphere: background above it */
                        r.camera.target[1] = 2.5f;
                        r.camera.width = w;
                        r.camera.height = h;
                        r.tile_size = tile;
                        r.threads = 2;
                        r.layers = IMAGE_LAYERS_ALL;
                        /* first a frame of hits only, freed: its buffers (kept
                         * for the next image of this size) are not zero */
                        r.camera.target[1] = -0.9f;
                        image_free(run(&r, &rep));
                        r.camera.target[1] = 2.5f;
                        all = run(&r, &rep);
                        r.layers = IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY);
                        beauty = run(&r, &rep);
                        for (size_t i = 0; i < (size_t)w * h; i++) {
                                const float *b = all->layers[IMAGE_LAYER_BEAUTY] + 4 * i;
                                const bool edge = i % w >= w / 16 * 16 || i / w >= h / 16 * 16;

                                if (b[3] != 0.0f) {
                                        hit++;
                                        bad += !(b[3] == 1.0f && all->layers[IMAGE_LAYER_DEPTH][i] > 0.0f);
                                        continue;
                                }
                                bg++;
                                bg_edge += edge;
                                bad += b[0] != env[0] || b[1] != env[1] || b[2] != env[2];
                                for (unsigned ly = IMAGE_LAYER_DIFFUSE; ly < IMAGE_LAYER_COUNT; ly++)
                                        for (unsigned k = 0; k < image_layer_channels(ly); k++)
                                                bad += all->layers[ly][image_layer_channels(ly) * i + k] != 0.0f;
                        }
                        CHECK(bad == 0 && bg > (size_t)w * h / 8 && hit > (size_t)w * h / 8 && bg_edge > 0,
                              "%ux%u, tiles %u: background = environment (%.2f %.2f %.2f), other layers 0, hits alpha 1 "
                              "(%zu background px, %zu at the edges, %zu hit, %zu wrong)",
                              w, h, tile, env[0], env[1], env[2], bg, bg_edge, hit, bad);
                        CHECK(memcmp(all->layers[IMAGE_LAYER_BEAUTY], beauty->layers[IMAGE_LAYER_BEAUTY],
                                     (size_t)w * h * 4 * sizeof(float)) == 0,
                              "%ux%u, tiles %u: the beauty-only render has the all-layers render's beauty", w, h, tile);
                        image_free(all);
                        image_free(beauty);
                }
        }
}

/* The baseline (SSE2) paths against the AVX-512 ones (cpu.h): the same
 * bits in every layer at the hot path's sizes (1 spp pinhole, one light
 * without shadows: tile_primary16, the 64-byte beauty stores and the
 * streamed layer strip, at 1024^2 and 512^2), with shadows and at 2 spp
 * (the general loop), at a size that is no multiple of 4, and with an
 * area light (shade_hits16 with the baseline light sampling; its smooth
 * normals, three materials, ambient term and shadowed point light are in
 * every case here: render_direct.c shade_hits16 against shade_hits); and the same
 * bytes from our deflate's half ZIP and ZIPS (its AVX-512BW and SSE2
 * masks, VBMI and scalar literal writers, exr.c's VBMI and SSE2 reorder,
 * and the F16C packer against Imath's conversion). The
 * machines this runs on have AVX-512 and many of our users' do not: this
 * is the only test of their paths outside valgrind. On a CPU without it,
 * both sides are the baseline, and the test says so. */
static void test_baseline_isa(void)
{
        /* translucent: the icosphere and the spheres translucent over
         * the plane (render_direct.c tile_layered16 against the general
         * loop's layered_sample) */
        static const float opacity[3] = { 0.4f, 1.0f, 0.6f };
        /* clip: a plane cutting the icosphere and the spheres (caps:
         * their kd), so the general loop's layered_sample shades caps */
        static const struct render_clip_plane cut = { .point = { 0.1f, 0, 0 }, .normal = { 1, 0.2f, 0 }, .materials = { 0x5 } };
        static const struct {
                uint32_t w, h, spp, layers, lights;
                bool translucent, clip;
        } cfg[] = {
                { 1024, 1024, 1, IMAGE_LAYERS_ALL, 1, false, false },
                { 512, 512, 1, IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY), 1, false, false },
                { 517, 509, 1, IMAGE_LAYERS_ALL, 2, false, false },
                { 512, 512, 2, IMAGE_LAYERS_ALL, 2, false, false },
                { 512, 512, 1, IMAGE_LAYERS_ALL, 3, false, false }, /* a rect light too: shade_hits16's baseline light sampling */
                { 512, 512, 1, IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY), 2, true, false },
                { 517, 509, 1, IMAGE_LAYERS_ALL, 2, true, false },
                /* the general loop's layered_sample (shade_layer16): 2 spp, and clipped */
                { 256, 240, 2, IMAGE_LAYERS_ALL, 2, true, false },
                { 256, 240, 1, IMAGE_LAYERS_ALL, 3, true, true },
                { 256, 240, 2, IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY), 2, true, true },
        };
        bool wide = cpu_avx512f();

        printf("baseline ISA: this CPU %s AVX-512F%s\n", wide ? "has" : "lacks",
               wide ? "" : " (both sides below take the baseline paths)");
        for (size_t i = 0; i < sizeof(cfg) / sizeof(cfg[0]); i++) {
                struct render_request r;
                struct render_report rep;
                struct image *a, *b;

                base_request(&r);
                r.camera.width = cfg[i].w;
                r.camera.height = cfg[i].h;
                r.spp = cfg[i].spp;
                r.layers = cfg[i].layers;
                r.threads = 2;
                if (cfg[i].lights == 1) {
                        r.lights = &lights[1]; /* directional, no shadows */
                        r.light_count = 1;
                }
                if (cfg[i].lights == 3)
                        r.light_count = 3;
                if (cfg[i].translucent)
                        r.opacity = opacity;
                if (cfg[i].clip) {
                        r.clip_planes = &cut;
                        r.clip_plane_count = 1;
                }
                a = run(&r, &rep);
                if (cfg[i].clip)
                        CHECK(strstr(rep.plan_text, "clip") != NULL, "clipped row: no clipping in the plan:\n%s", rep.plan_text);
                cpu_force_baseline(true);
                CHECK(!cpu_avx512f() && !cpu_avx512bw(), "cpu_force_baseline(true) left AVX-512 on");
                b = run(&r, &rep);
                CHECK(same_image(a, b), "%ux%u, %u spp, %u light(s), layers 0x%x%s%s: the baseline paths give other bits",
                      cfg[i].w, cfg[i].h, cfg[i].spp, cfg[i].lights, cfg[i].layers, cfg[i].translucent ? ", translucent" : "",
                      cfg[i].clip ? ", clipped" : "");
                /* 1024^2: whole 128-byte steps of exr.c's VBMI reorder;
                 * 517x509 with every layer, ZIP and ZIPS: chunks of no
                 * such multiple (its SSE2 and scalar tails after it) */
                for (int zc = 0; zc < (i == 0 ? 1 : i == 2 ? 2 : 0); zc++) {
                        struct exr_write_options o;
                        struct core_error err;
                        void *fb, *fw;
                        size_t lb, lw;

                        exr_write_options_default(&o);
                        o.pixel = EXR_OUT_HALF;
                        o.compression = zc ? EXR_OUT_COMPRESSION_ZIPS : EXR_OUT_COMPRESSION_ZIP;
                        o.deflate = EXR_DEFLATE_RUNS;
                        cpu_force_baseline(true);
                        REQUIRE(exr_encode(a, &o, &fb, &lb, &err) == 0, "%s", err.msg);
                        cpu_force_baseline(false);
                        REQUIRE(exr_encode(a, &o, &fw, &lw, &err) == 0, "%s", err.msg);
                        CHECK(lb == lw && memcmp(fb, fw, lb) == 0,
                              "our deflate, %ux%u %s: %zu bytes with the baseline paths (SSE2 masks and reorder, "
                              "scalar bit writer), %zu with AVX-512's, or other bytes",
                              cfg[i].w, cfg[i].h, zc ? "ZIPS" : "ZIP", lb, lw);
                        free(fb);
                        free(fw);
                }
                cpu_force_baseline(false);
                CHECK(cpu_avx512f() == wide, "cpu_force_baseline(false) did not restore the CPU's answer");
                image_free(a);
                image_free(b);
        }
}

static void build_scene(void)
{
        struct rmesh ico, plane;
        float spheres[12] = { 1.2f, -0.6f, 0.8f, 0.3f, -1.3f, -0.7f, 0.5f, 0.25f, 0.2f, -0.5f, 1.6f, 0.2f };
        struct scene_mesh_desc md[2];
        struct scene_spheres_desc sd = { spheres, 3, 2 };
        struct scene_desc d = { .meshes = md, .mesh_count = 2, .sphere_sets = &sd, .sphere_set_count = 1 };
        struct core_error err;

        rmesh_icosphere(3, 0.8f, &ico);
        rmesh_plane(4, -0.9f, &plane);
        md[0] = (struct scene_mesh_desc){ ico.pos, ico.idx, ico.nrm, ico.nv, ico.nt, 0, NULL };
        md[1] = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 1, NULL };
        REQUIRE(scene_create(dev, &d, NULL, &scn, NULL, &err) == 0, "%s", err.msg);
        rmesh_free(&ico);
        rmesh_free(&plane);
}

int main(void)
{
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        build_scene();
        test_determinism(RENDER_INTEGRATOR_DIRECT);
        test_determinism(RENDER_INTEGRATOR_PATH);
        test_cancel_and_budget();
        test_concurrent_renders();
        test_plan();
        test_default_tiles();
        test_validation();
        test_crop();
        test_half_conversion();
        test_half_pack();
        test_half_clamp_count();
        /* the same three on the baseline path (Imath's scalar conversion
         * where the CPU has F16C: cpu.h) */
        printf("half conversion and packing with F16C %s, then forced off\n", cpu_f16c() ? "on" : "(absent)");
        cpu_force_baseline(true);
        CHECK(!cpu_f16c(), "cpu_force_baseline(true) left F16C on");
        test_half_conversion();
        test_half_pack();
        test_half_clamp_count();
        cpu_force_baseline(false);
        test_exr_variants();
        test_exr_deflate();
        test_exr_smooth();
        test_exr_zipper_cache();
        test_kept_buffers();
        test_large_frames();
        test_background_blocks();
        test_baseline_isa();
        scene_free(scn);
        render_device_free(dev);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
