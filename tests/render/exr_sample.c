/* Writes the EXR files that exr_tools.sh checks with the reference tools:
 *   float.exr  all layers, float, zip, render attributes (seed 1)
 *   half.exr   the same render, half, piz
 *   seed2.exr  another seed, float (must differ)
 *   zip-zlib.exr, half-zip.exr, half-zip-zlib.exr, half-zips.exr, half-zips-zlib.exr,
 *   zip-libdeflate.exr, half-zip-libdeflate.exr, half-zips-libdeflate.exr,
 *   zip-runs.exr, half-zip-runs.exr, half-zips-runs.exr:
 *              the seed-1 render deflated by our compress_fn with ISA-L
 *              (named: float.exr, half-zip.exr, half-zips.exr; the default
 *              for float output), with
 *              libdeflate and with our own deflate (exr_deflate.c: the
 *              default for half output), and by
 *              OpenEXRCore's own (zlib): the same pixels, other bytes
 *   smooth-runs.exr, smooth-zlib.exr: a noise-free shaded grey sphere
 *              (320x288, beauty, half zip) deflated by our own deflate,
 *              whose second pass (short repeats at distances 2-4) takes
 *              some of its blocks (measured: 3 of 36), and by zlib
 *   preview.png
 * Scene: a smooth icosphere on a plane under a point light, path traced. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "brdf.h"
#include "exr.h"
#include "png.h"
#include "render.h"
#include "rtest.h"
#include "scene.h"

static void write_with(const struct scene *s, struct render_request *req, const char *dir, const char *name,
                       enum exr_out_pixel px, enum exr_out_compression c, enum exr_deflate_impl deflate)
{
        struct image *img;
        struct render_report rep;
        struct core_error err;
        struct exr_header_attr attrs[RENDER_EXR_ATTRS];
        struct exr_write_options o;
        char strbuf[1024], path[512];

        REQUIRE(render_run(s, req, NULL, &img, &rep, &err) == 0, "%s", err.msg);
        exr_write_options_default(&o);
        o.pixel = px;
        o.compression = c;
        o.deflate = deflate;
        o.attrs = attrs;
        o.attr_count = render_exr_attributes(req, &rep, attrs, RENDER_EXR_ATTRS, strbuf, sizeof(strbuf));
        snprintf(path, sizeof(path), "%s/%s", dir, name);
        REQUIRE(exr_write_path_atomic(img, &o, path, &err) == 0, "%s", err.msg);
        snprintf(path, sizeof(path), "%s/preview.png", dir);
        REQUIRE(png_write_preview_path(img, NULL, path, &err) == 0, "%s", err.msg);
        image_free(img);
}

static void write(const struct scene *s, struct render_request *req, const char *dir, const char *name,
                  enum exr_out_pixel px, enum exr_out_compression c)
{
        write_with(s, req, dir, name, px, c, EXR_DEFLATE_ISAL);
}

/* test_pipeline.c's test_exr_smooth image (grey): a Lambert sphere filling
 * most of the frame, alpha 0 outside. */
static void write_smooth(const char *dir, const char *name, enum exr_deflate_impl deflate)
{
        const uint32_t w = 320, h = 288;
        struct image *im;
        struct core_error err;
        struct exr_write_options o;
        char path[512];

        im = rtest_smooth_sphere(w, h, (const float[3]){ 0.7f, 0.7f, 0.7f });
        exr_write_options_default(&o);
        o.pixel = EXR_OUT_HALF;
        o.compression = EXR_OUT_COMPRESSION_ZIP;
        o.deflate = deflate;
        snprintf(path, sizeof(path), "%s/%s", dir, name);
        REQUIRE(exr_write_path_atomic(im, &o, path, &err) == 0, "%s", err.msg);
        image_free(im);
}

int main(int argc, char **argv)
{
        struct render_device *dev;
        struct scene *s;
        struct core_error err;
        struct rmesh ico, plane;
        struct scene_mesh_desc md[2];
        struct scene_desc d = { .meshes = md, .mesh_count = 2 };
        struct brdf_params mats[2] = {
                { BRDF_BLINN_HEIGHTFIELD, BRDF_EVAL_CS16, BRDF_NORM_EXACT, 60, { 0.5f, 0.3f, 0.2f }, { 0.4f, 0.4f, 0.4f } },
                { BRDF_PHONG, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 5, { 0.7f, 0.7f, 0.7f }, { 0.1f, 0.1f, 0.1f } },
        };
        struct light_desc light = { .type = LIGHT_POINT, .color = { 1, 1, 1 }, .intensity = 10,
                                    .position = { 1, 3, 2 }, .casts_shadows = true };
        struct render_request req;

        REQUIRE(argc == 2, "usage: exr_sample DIR");
        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        rmesh_icosphere(3, 1, &ico);
        rmesh_plane(3, -1, &plane);
        md[0] = (struct scene_mesh_desc){ ico.pos, ico.idx, ico.nrm, ico.nv, ico.nt, 0, NULL };
        md[1] = (struct scene_mesh_desc){ plane.pos, plane.idx, NULL, plane.nv, plane.nt, 1, NULL };
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        render_request_init(&req);
        req.camera = (struct camera_desc){ .projection = CAMERA_PINHOLE, .eye = { 0, 1, 6 }, .up = { 0, 1, 0 },
                                           .fov_y_deg = 40, .width = 64, .height = 48 };
        req.lights = &light;
        req.light_count = 1;
        req.materials = mats;
        req.material_count = 2;
        req.integrator = RENDER_INTEGRATOR_PATH;
        req.spp = 16;
        req.max_depth = 4;
        req.seed = 1;
        req.layers = IMAGE_LAYERS_ALL;
        write(s, &req, argv[1], "float.exr", EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP);
        write(s, &req, argv[1], "half.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_PIZ);
        write_with(s, &req, argv[1], "zip-zlib.exr", EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_ZLIB);
        write(s, &req, argv[1], "half-zip.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP);
        write_with(s, &req, argv[1], "half-zip-zlib.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_ZLIB);
        write(s, &req, argv[1], "half-zips.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIPS);
        write_with(s, &req, argv[1], "half-zips-zlib.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIPS, EXR_DEFLATE_ZLIB);
        write_with(s, &req, argv[1], "zip-libdeflate.exr", EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_LIBDEFLATE);
        write_with(s, &req, argv[1], "half-zip-libdeflate.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_LIBDEFLATE);
        write_with(s, &req, argv[1], "half-zips-libdeflate.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIPS, EXR_DEFLATE_LIBDEFLATE);
        write_with(s, &req, argv[1], "zip-runs.exr", EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_RUNS);
        write_with(s, &req, argv[1], "half-zip-runs.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_RUNS);
        write_with(s, &req, argv[1], "half-zips-runs.exr", EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIPS, EXR_DEFLATE_RUNS);
        req.seed = 2;
        write(s, &req, argv[1], "seed2.exr", EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP);
        write_smooth(argv[1], "smooth-runs.exr", EXR_DEFLATE_RUNS);
        write_smooth(argv[1], "smooth-zlib.exr", EXR_DEFLATE_ZLIB);
        scene_free(s);
        rmesh_free(&ico);
        rmesh_free(&plane);
        render_device_free(dev);
        return rtest_failures ? 1 : 0;
}
