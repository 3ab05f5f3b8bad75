/* render-bench: figures for the renderer (docs/render.md explains them).
 *
 *   render-bench [--section primary|floor|encode|evaluators|opacity|clip|scaling|direct|layers|path|floor-primary|all] [--frames N]
 *                [--size W H] [--threads N] [--mesh FILE.off]
 *                [--write-obj FILE] [--view ex ey ez tx ty tz fov]
 *                [--path-spp N]
 *
 * `floor` renders each configuration alternately with its floor (floor.c:
 * the same rays traced by Embree alone, only t written, same tiles and
 * threads) and prints the render's rays/s as a ratio of the floor's, then
 * the 1 -> 2 thread speed-up of both.
 *
 * Every figure is measured: each configuration is rendered once to warm
 * up and then --frames times; the table gives the mean (and min) frame
 * time and rays per second over the rendering (render_run's trace time).
 * Meshes: Debian libcgal-demo sample data (/usr/share/doc/libcgal-dev/data.tar.gz) (bunny00.off, 75408 triangles,
 * for the comparison with Embree's viewer; femur.off, 7798 triangles,
 * subdivided for the triangle-count series), normalized to [-1, 1], extracted
 * to $BENCH_DATA_DIR (default /tmp/brdfd-bench-data). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <sys/resource.h>

#include "brdf.h"
#include "exr.h"
#include "floor.h"
#include "render.h"
#include "render_clip.h"
#include "rtest.h"
#include "scene.h"
#include "scene_priv.h"

struct opts {
        const char *section;
        unsigned frames, width, height, threads;
        const char *mesh, *write_obj;
        float eye[3], target[3], fov;
        float up[3];
        unsigned path_spp;
};

static struct render_device *dev;

static double now_s(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int load_mesh(const char *path_or_name, struct rmesh *m)
{
        char buf[1024];
        int r;

        if (strchr(path_or_name, '/'))
                snprintf(buf, sizeof(buf), "%s", path_or_name);
        else if (rmesh_cgal_path(path_or_name, getenv("BENCH_DATA_DIR") ? getenv("BENCH_DATA_DIR") : "/tmp/brdfd-bench-data",
                                 buf, sizeof(buf)) < 0)
                return -ENOENT;
        r = rmesh_read_off(buf, m);
        if (r == 0)
                rmesh_normalize(m);
        return r;
}

static struct scene *make_scene(const struct rmesh *m, double *build_s)
{
        struct scene_mesh_desc md = { m->pos, m->idx, m->nrm, m->nv, m->nt, 0, NULL };
        struct scene_desc d = { .meshes = &md, .mesh_count = 1, .quality = SCENE_BUILD_MEDIUM };
        struct scene_stats st;
        struct scene *s;
        struct core_error err;

        if (scene_create(dev, &d, NULL, &s, &st, &err) < 0) {
                fprintf(stderr, "scene: %s\n", err.msg);
                exit(1);
        }
        if (build_s)
                *build_s = st.build_seconds;
        return s;
}

static struct brdf_params material(enum brdf_evaluator ev, double n)
{
        return (struct brdf_params){ BRDF_BLINN, ev, BRDF_NORM_EXACT, n, { 0.5f, 0.45f, 0.4f }, { 0.45f, 0.45f, 0.45f } };
}

static struct light_desc lights[3] = {
        { .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .intensity = 2.5f, .direction = { -0.3f, -0.6f, -0.7f } },
        { .type = LIGHT_POINT, .color = { 1, 0.9f, 0.8f }, .intensity = 12, .position = { -2, 3, 3 } },
        { .type = LIGHT_ENVIRONMENT, .color = { 0.3f, 0.35f, 0.4f }, .intensity = 1 },
};

static void base_request(const struct opts *o, struct render_request *r, const struct brdf_params *mat)
{
        render_request_init(r);
        r->camera = (struct camera_desc){ .projection = CAMERA_PINHOLE, .fov_y_deg = o->fov,
                                          .width = o->width, .height = o->height };
        memcpy(r->camera.up, o->up, sizeof(o->up));
        memcpy(r->camera.eye, o->eye, sizeof(o->eye));
        memcpy(r->camera.target, o->target, sizeof(o->target));
        r->lights = lights;
        r->light_count = 1;
        r->materials = mat;
        r->material_count = 1;
        r->threads = o->threads;
        r->seed = 1;
        if (getenv("BENCH_TILE"))
                r->tile_size = (uint32_t)atoi(getenv("BENCH_TILE")); /* A/B of tile sizes (0: the default) */
        if (getenv("BENCH_HASH") && !strcmp(getenv("BENCH_HASH"), "all"))
                r->layers = IMAGE_LAYERS_ALL; /* hash the AOVs too */
}

struct result {
        double mean_s, min_s;
        double cpu_s;          /* process CPU seconds per frame (all threads) */
        uint64_t rays, primary;
        double coverage;
        struct image *last;
};

/* FNV-1a over every layer's bits of an image: BENCH_HASH=1 prints it for
 * the last frame of each measured configuration, so two builds can be
 * checked for bit-identical images. */
static unsigned long long image_hash(const struct image *img)
{
        unsigned long long h = 1469598103934665603ull;

        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                const unsigned char *p = (const unsigned char *)img->layers[l];
                size_t n = img->layers[l] ? (size_t)img->width * img->height * image_layer_channels(l) * sizeof(float) : 0;

                for (size_t i = 0; i < n; i++)
                        h = (h ^ p[i]) * 1099511628211ull;
        }
        return h;
}

/* Renders warm-up + frames; keeps the last image when keep. */
static struct result measure(const struct scene *s, const struct render_request *r, unsigned frames, bool keep)
{
        struct result res = { 0, INFINITY, 0, 0, 0, 0, NULL };

        for (unsigned f = 0; f <= frames; f++) {
                struct image *img;
                struct render_report rep;
                struct core_error err;
                struct timespec c0, c1;
                int rc;

                clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c0);
                rc = render_run(s, r, NULL, &img, &rep, &err);
                clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
                if (f > 0)
                        res.cpu_s += ((double)(c1.tv_sec - c0.tv_sec) + 1e-9 * (double)(c1.tv_nsec - c0.tv_nsec)) / frames;
                if (rc < 0) {
                        fprintf(stderr, "render: %s\n", err.msg);
                        exit(1);
                }
                if (f > 0) {
                        res.mean_s += rep.trace_seconds / frames;
                        res.min_s = fmin(res.min_s, rep.trace_seconds);
                }
                res.rays = rep.rays_total;
                res.primary = rep.primary_rays;
                if (f == frames) {
                        size_t n = (size_t)img->width * img->height, hit = 0;

                        for (size_t i = 0; i < n; i++)
                                hit += img->layers[IMAGE_LAYER_BEAUTY][4 * i + 3] > 0;
                        res.coverage = (double)hit / n;
                }
                if (f == frames && getenv("BENCH_HASH"))
                        printf("  image hash %016llx (rays %llu)\n", image_hash(img), (unsigned long long)rep.rays_total);
                if (keep && f == frames)
                        res.last = img;
                else
                        image_free(img);
        }
        return res;
}

static void print_row(const char *what, const struct result *r, bool primary_only)
{
        double rays = primary_only ? (double)r->primary : (double)r->rays;

        printf("  %-46s %8.2f ms (min %7.2f) %7.2f Mrays/s | cpu %8.2f ms %7.2f Mrays/cpu-s  (%s rays/frame %llu)\n",
               what, 1e3 * r->mean_s, 1e3 * r->min_s, rays / r->mean_s * 1e-6, 1e3 * r->cpu_s, rays / r->cpu_s * 1e-6,
               primary_only ? "primary" : "all", (unsigned long long)(primary_only ? r->primary : r->rays));
}

static void section_primary(const struct opts *o, const struct scene *s, uint32_t tris)
{
        struct brdf_params cs16 = material(BRDF_EVAL_CS16, 64), exact = material(BRDF_EVAL_EXACT, 64);
        struct render_request r;
        struct result res;

        printf("primary: %u triangles, %ux%u, %u threads (0 = all), view eye (%g %g %g) target (%g %g %g) fov %g\n", tris,
               o->width, o->height, o->threads, (double)o->eye[0], (double)o->eye[1], (double)o->eye[2],
               (double)o->target[0], (double)o->target[1], (double)o->target[2], (double)o->fov);
        base_request(o, &r, &cs16);
        res = measure(s, &r, o->frames, false);
        printf("  coverage %.1f%% of pixels hit the mesh\n", 100 * res.coverage);
        print_row("direct, 1 light, no shadows, cs16, packets", &res, true);
        printf("BENCH_RENDER_MRAYPS_CS16 %.4f\n", (double)res.primary / res.mean_s * 1e-6);
        base_request(o, &r, &exact);
        res = measure(s, &r, o->frames, false);
        print_row("direct, 1 light, no shadows, exact pow, packets", &res, true);
        printf("BENCH_RENDER_MRAYPS_EXACT %.4f\n", (double)res.primary / res.mean_s * 1e-6);
        base_request(o, &r, &cs16);
        r.no_packets = true;
        res = measure(s, &r, o->frames, false);
        print_row("direct, 1 light, no shadows, cs16, single rays", &res, true);
        base_request(o, &r, &cs16);
        lights[0].casts_shadows = lights[1].casts_shadows = true;
        r.light_count = 2;
        res = measure(s, &r, o->frames, false);
        print_row("direct, 2 lights with shadows, cs16", &res, false);
        r.integrator = RENDER_INTEGRATOR_PATH;
        r.light_count = 3;
        lights[2].casts_shadows = true;
        r.spp = 4;
        r.max_depth = 4;
        res = measure(s, &r, o->frames, false);
        print_row("path, 3 lights (env), 4 spp, depth 4, cs16", &res, false);
        lights[0].casts_shadows = lights[1].casts_shadows = lights[2].casts_shadows = false;
}


static int cmp_double(const void *a, const void *b)
{
        double x = *(const double *)a, y = *(const double *)b;

        return x < y ? -1 : x > y;
}

/* Minor page faults of the process so far (first touches of fresh pages). */
static long minflt_now(void)
{
        struct rusage ru;

        return getrusage(RUSAGE_SELF, &ru) == 0 ? ru.ru_minflt : 0;
}

static double cpu_now(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Render and floor of one configuration, frames alternated (the order
 * flips every frame) so both see the same load. */
struct pair {
        double r_min, r_med, r_cpu, f_min, f_med, f_cpu; /* seconds per frame */
        uint64_t r_rays, f_rays;
};

static struct pair measure_pair(const struct scene *s, const struct render_request *r, enum floor_kind kind,
                                unsigned frames)
{
        struct pair p = { 0 };
        double *rt = calloc(frames, sizeof(double)), *ft = calloc(frames, sizeof(double));

        for (unsigned f = 0; f <= frames; f++) {
                for (int which = 0; which < 2; which++) {
                        bool do_render = (which == 0) == (f % 2 == 0);
                        double c0 = cpu_now(), c1;

                        if (do_render) {
                                struct image *img;
                                struct render_report rep;
                                struct core_error err;

                                if (render_run(s, r, NULL, &img, &rep, &err) < 0) {
                                        fprintf(stderr, "render: %s\n", err.msg);
                                        exit(1);
                                }
                                c1 = cpu_now();
                                image_free(img);
                                p.r_rays = rep.rays_total;
                                if (f > 0) {
                                        rt[f - 1] = rep.trace_seconds;
                                        p.r_cpu += (c1 - c0) / frames;
                                }
                        } else {
                                struct floor_result fr;

                                if (floor_run(s, r, kind, &fr) < 0) {
                                        fprintf(stderr, "floor: failed\n");
                                        exit(1);
                                }
                                c1 = cpu_now();
                                p.f_rays = fr.rays;
                                if (f > 0) {
                                        ft[f - 1] = fr.seconds;
                                        p.f_cpu += (c1 - c0) / frames;
                                }
                        }
                }
        }
        qsort(rt, frames, sizeof(double), cmp_double);
        qsort(ft, frames, sizeof(double), cmp_double);
        p.r_min = rt[0];
        p.f_min = ft[0];
        p.r_med = frames % 2 ? rt[frames / 2] : 0.5 * (rt[frames / 2 - 1] + rt[frames / 2]);
        p.f_med = frames % 2 ? ft[frames / 2] : 0.5 * (ft[frames / 2 - 1] + ft[frames / 2]);
        free(rt);
        free(ft);
        return p;
}

static const char *const floor_names[3] = { "primary", "primary+shadow", "path (incoherent)" };

/* One line: render and floor Mrays/s (from the min frame), ratio by min,
 * median and CPU time. */
static void print_pair(const char *what, const struct pair *p, enum floor_kind kind, double target)
{
        double rm = (double)p->r_rays / p->r_min, fm = (double)p->f_rays / p->f_min;
        double rmed = (double)p->r_rays / p->r_med, fmed = (double)p->f_rays / p->f_med;
        double rc = (double)p->r_rays / p->r_cpu, fc = (double)p->f_rays / p->f_cpu;

        printf("  %-44s render %7.2f ms %7.2f Mrays/s | floor[%s] %7.2f ms %7.2f Mrays/s | ratio min %.3f med %.3f cpu %.3f"
               " (target %.2f)\n",
               what, 1e3 * p->r_min, 1e-6 * rm, floor_names[kind], 1e3 * p->f_min, 1e-6 * fm, rm / fm, rmed / fmed,
               rc / fc, target);
        printf("  %-44s rays/frame render %llu floor %llu; cpu ms render %.2f floor %.2f\n", "",
               (unsigned long long)p->r_rays, (unsigned long long)p->f_rays, 1e3 * p->r_cpu, 1e3 * p->f_cpu);
}

static void section_floor(const struct opts *o, const struct scene *s, uint32_t tris)
{
        struct brdf_params cs16 = material(BRDF_EVAL_CS16, 64);
        struct render_request r;
        struct pair p, p1, p2;

        printf("floor: %u triangles, %ux%u, %u threads (0 = all), view eye (%g %g %g) target (%g %g %g) fov %g, %u frames\n",
               tris, o->width, o->height, o->threads, (double)o->eye[0], (double)o->eye[1], (double)o->eye[2],
               (double)o->target[0], (double)o->target[1], (double)o->target[2], (double)o->fov, o->frames);
        if (getenv("BENCH_FLOOR_DIRECT_ONLY") && !strcmp(getenv("BENCH_FLOOR_DIRECT_ONLY"), "layers"))
                goto layers; /* the all-layers configuration alone (profiles) */
        base_request(o, &r, &cs16);
        p = measure_pair(s, &r, FLOOR_PRIMARY, o->frames);
        print_pair("direct, 1 light, no shadows, beauty", &p, FLOOR_PRIMARY, 0.85);
        printf("BENCH_FLOOR_RATIO_PRIMARY %.4f\n", ((double)p.r_rays / p.r_min) / ((double)p.f_rays / p.f_min));
        if (getenv("BENCH_FLOOR_DIRECT_ONLY") && !strcmp(getenv("BENCH_FLOOR_DIRECT_ONLY"), "beauty"))
                return; /* the beauty configuration alone (profiles) */
        lights[0].casts_shadows = lights[1].casts_shadows = true;
        r.light_count = 2;
        p = measure_pair(s, &r, FLOOR_SHADOW, o->frames);
        print_pair("direct, 2 lights with shadows, beauty", &p, FLOOR_SHADOW, 0.8);
        lights[0].casts_shadows = lights[1].casts_shadows = false;
layers:
        base_request(o, &r, &cs16);
        r.layers = IMAGE_LAYERS_ALL;
        p = measure_pair(s, &r, FLOOR_PRIMARY, o->frames);
        print_pair("direct, 1 light, no shadows, all 6 layers", &p, FLOOR_PRIMARY, 0.7);
        if (getenv("BENCH_FLOOR_DIRECT_ONLY"))
                return; /* the three direct configurations alone (quick A/B runs) */
        base_request(o, &r, &cs16);
        lights[0].casts_shadows = lights[1].casts_shadows = lights[2].casts_shadows = true;
        r.integrator = RENDER_INTEGRATOR_PATH;
        r.light_count = 3;
        r.spp = o->path_spp;
        r.max_depth = 4;
        {
                char what[64];

                snprintf(what, sizeof(what), "path, 3 lights (env), %u spp, depth 4", r.spp);
                p = measure_pair(s, &r, FLOOR_PATH, o->frames);
                print_pair(what, &p, FLOOR_PATH, 0.6);
        }
        lights[0].casts_shadows = lights[1].casts_shadows = lights[2].casts_shadows = false;
        printf("floor: 1 -> 2 threads (wall speed-up from the min frame, same run)\n");
        for (int cfg = 0; cfg < 2; cfg++) {
                enum floor_kind kind = cfg ? FLOOR_PATH : FLOOR_PRIMARY;

                base_request(o, &r, &cs16);
                if (cfg) {
                        lights[0].casts_shadows = lights[1].casts_shadows = lights[2].casts_shadows = true;
                        r.integrator = RENDER_INTEGRATOR_PATH;
                        r.light_count = 3;
                        r.spp = o->path_spp;
                        r.max_depth = 4;
                }
                r.threads = 1;
                p1 = measure_pair(s, &r, kind, o->frames);
                r.threads = 2;
                p2 = measure_pair(s, &r, kind, o->frames);
                printf("  %-44s render %.2f -> %.2f ms (x%.2f) | floor %.2f -> %.2f ms (x%.2f) | render/floor scaling %.3f\n",
                       cfg ? "path" : "direct, 1 light, no shadows", 1e3 * p1.r_min, 1e3 * p2.r_min, p1.r_min / p2.r_min,
                       1e3 * p1.f_min, 1e3 * p2.f_min, p1.f_min / p2.f_min,
                       (p1.r_min / p2.r_min) / (p1.f_min / p2.f_min));
                lights[0].casts_shadows = lights[1].casts_shadows = lights[2].casts_shadows = false;
        }
}

/* EXR encoding of the beauty image against its render (direct, 1 light,
 * no shadows, 1 spp), both timed alternately in this run. */
static void section_encode(const struct opts *o, const struct scene *s)
{
        /* zip rows: the default (half: our deflate, exr_deflate.c; float:
         * ISA-L), our compress_fn with ISA-L, ISA-L sampled, our deflate
         * and libdeflate named, and OpenEXRCore's own zlib deflate (level
         * 4), same pixels. */
        static const struct {
                enum exr_out_pixel px;
                enum exr_out_compression c;
                enum exr_deflate_impl d;
                const char *name;
        } cfg[] = {
                { EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_NONE, EXR_DEFLATE_AUTO, "float/none" },
                { EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_AUTO, "half/zip" }, /* the default: runs */
                { EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_ISAL, "half/zip isa-l" },
                { EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_ISAL_SAMPLED, "half/zip sampled" },
                { EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_LIBDEFLATE, "half/zip libdeflate" },
                { EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_ZLIB, "half/zip zlib" },
                { EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_AUTO, "float/zip" }, /* the default: ISA-L */
                { EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_RUNS, "float/zip runs" },
                { EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_LIBDEFLATE, "float/zip libdeflate" },
                { EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_ZIP, EXR_DEFLATE_ZLIB, "float/zip zlib" },
                { EXR_OUT_HALF, EXR_OUT_COMPRESSION_NONE, EXR_DEFLATE_AUTO, "half/none" },
        };
        const int ncfg = (int)(sizeof(cfg) / sizeof(cfg[0]));
        /* BENCH_ZIP_LEVEL: the deflate level of the zip rows (0: each
         * implementation's default, EXR_DEFLATE_LEVEL / EXR_ZIP_LEVEL). */
        const char *lv = getenv("BENCH_ZIP_LEVEL");
        int level = lv ? atoi(lv) : 0;
        struct brdf_params m = material(BRDF_EVAL_CS16, 64);
        struct render_request r;
        double *rt = calloc(o->frames, sizeof(double)), *et = calloc(o->frames, sizeof(double));
        double rcpu, ecpu;

        base_request(o, &r, &m);
        printf("encode: beauty %ux%u, %u threads (0 = all), render = direct 1 light no shadows 1 spp\n", o->width, o->height,
               o->threads);
        for (int k = 0; k < ncfg; k++) {
                size_t bytes = 0;

                long rflt = 0, eflt = 0;

                rcpu = ecpu = 0;

                /* BENCH_ENCODE_ONLY=NAME: that row alone (for profiles). */
                if (getenv("BENCH_ENCODE_ONLY") && strcmp(getenv("BENCH_ENCODE_ONLY"), cfg[k].name) != 0)
                        continue;

                for (unsigned f = 0; f <= o->frames; f++) {
                        struct image *img;
                        struct render_report rep;
                        struct core_error err;
                        struct exr_write_options eo;
                        double t0, t1, c0 = cpu_now(), c1, c2;
                        long p0 = minflt_now(), p1, p2;
                        struct exr_buffer buf = { 0 };

                        if (render_run(s, &r, NULL, &img, &rep, &err) < 0) {
                                fprintf(stderr, "render: %s\n", err.msg);
                                exit(1);
                        }
                        exr_write_options_default(&eo);
                        eo.pixel = cfg[k].px;
                        eo.compression = cfg[k].c;
                        eo.deflate = cfg[k].d;
                        eo.level = cfg[k].c == EXR_OUT_COMPRESSION_ZIP && cfg[k].d != EXR_DEFLATE_ISAL_SAMPLED && cfg[k].d != EXR_DEFLATE_RUNS &&
                                           cfg[k].d != EXR_DEFLATE_AUTO
                                   ? level
                                   : 0;
#ifdef EXR_MAX_THREADS
                        eo.threads = o->threads;
#endif
                        p1 = minflt_now();
                        c1 = cpu_now();
                        t0 = now_s();
                        /* as the daemon encodes: into a kept output buffer */
                        if (exr_encode_buffer(img, &eo, &buf, &err) < 0) {
                                fprintf(stderr, "encode: %s\n", err.msg);
                                exit(1);
                        }
                        t1 = now_s();
                        bytes = buf.len;
                        c2 = cpu_now();
                        p2 = minflt_now();
                        if (f == o->frames && getenv("BENCH_HASH")) { /* the file's bytes, FNV-1a: old vs new build */
                                unsigned long long h = 1469598103934665603ull;

                                for (size_t q = 0; q < buf.len; q++)
                                        h = (h ^ ((const unsigned char *)buf.data)[q]) * 1099511628211ull;
                                printf("  %-20s file hash %016llx\n", cfg[k].name, h);
                        }
                        if (f > 0) {
                                rcpu += c1 - c0;
                                ecpu += c2 - c1;
                                rflt += p1 - p0;
                                eflt += p2 - p1;
                        }
                        exr_buffer_release(&buf);
                        image_free(img);
                        if (f > 0) {
                                rt[f - 1] = rep.total_seconds;
                                et[f - 1] = t1 - t0;
                        }
                }
                qsort(rt, o->frames, sizeof(double), cmp_double);
                qsort(et, o->frames, sizeof(double), cmp_double);
                printf("  %-20s %9zu bytes  encode min %7.2f med %7.2f ms (%7.1f MB/s of file) | render min %7.2f med %7.2f ms"
                       " | encode/render min %.3f med %.3f cpu %.3f (target 0.25) | cpu ms per encode %.2f, per render %.2f | page faults per encode %ld, per render %ld\n",
                       cfg[k].name, bytes, 1e3 * et[0], 1e3 * et[o->frames / 2], 1e-6 * (double)bytes / et[0], 1e3 * rt[0],
                       1e3 * rt[o->frames / 2], et[0] / rt[0], et[o->frames / 2] / rt[o->frames / 2], ecpu / rcpu,
                       1e3 * ecpu / o->frames, 1e3 * rcpu / o->frames,
                       eflt / (long)o->frames, rflt / (long)o->frames);
        }
        free(rt);
        free(et);
}

static void section_evaluators(const struct opts *o, const struct scene *s)
{
        static const double ns[2] = { 64, 512 };

        printf("evaluators: blinn, exact normalization per evaluator, 2 lights (no shadows), %ux%u; error vs exact pow\n",
               o->width, o->height);
        for (int ni = 0; ni < 2; ni++) {
                struct brdf_params ref = material(BRDF_EVAL_EXACT, ns[ni]);
                struct render_request r;
                struct result exact;

                base_request(o, &r, &ref);
                r.light_count = 2;
                exact = measure(s, &r, o->frames, true);
                for (int e = 0; e < BRDF_EVALUATOR_COUNT; e++) {
                        struct brdf_params m = material((enum brdf_evaluator)e, ns[ni]);
                        struct result res;
                        double se = 0, ss = 0, maxabs = 0;
                        size_t n = (size_t)o->width * o->height;

                        r.materials = &m;
                        res = measure(s, &r, o->frames, true);
                        for (size_t i = 0; i < n; i++)
                                for (int k = 0; k < 3; k++) {
                                        double a = res.last->layers[IMAGE_LAYER_BEAUTY][4 * i + k];
                                        double b = exact.last->layers[IMAGE_LAYER_BEAUTY][4 * i + k];

                                        se += (a - b) * (a - b);
                                        ss += b * b;
                                        maxabs = fmax(maxabs, fabs(a - b));
                                }
                        printf("  n=%-4g %-11s %8.2f ms (min %7.2f) cpu %7.2f ms (%5.3f x exact)  rel RMSE %.3e  max abs %.3e\n",
                               ns[ni], brdf_evaluator_name((enum brdf_evaluator)e), 1e3 * res.mean_s, 1e3 * res.min_s,
                               1e3 * res.cpu_s, res.cpu_s / exact.cpu_s, sqrt(se / ss), maxabs);
                        image_free(res.last);
                }
                image_free(exact.last);
        }
}

/* Issue 15.1: a layered scene (three translucent shells, the femur scaled
 * by 1.08, 1.16 and 1.24 about its centre, opacity 0.3, over the opaque
 * femur) against the same scene all opaque, direct integrator, two lights
 * with shadow rays; frames alternate between the configurations. */
static void section_opacity(const struct opts *o)
{
        static const float scales[4] = { 1.0f, 1.08f, 1.16f, 1.24f };
        struct rmesh fem[4];
        struct scene_mesh_desc md[4];
        struct scene_desc d = { .meshes = md, .mesh_count = 4, .quality = SCENE_BUILD_MEDIUM };
        struct brdf_params mats[4];
        float op[4] = { 1.0f, 0.3f, 0.3f, 0.3f }, ones[4] = { 1, 1, 1, 1 };
        struct light_desc l2[2] = { lights[0], lights[1] };
        struct render_request r;
        struct result lay = { 0, INFINITY, 0, 0, 0, 0, NULL }, opq = lay, one = lay;
        double lay_ms[64], opq_ms[64];
        unsigned rounds = o->frames < 64 ? o->frames : 64;
        struct scene *s;
        struct core_error err;

        for (unsigned i = 0; i < 4; i++) {
                if (load_mesh("femur.off", &fem[i]) < 0) {
                        printf("opacity: femur.off not available, skipped\n");
                        return;
                }
                for (uint32_t v = 0; v < 3 * fem[i].nv; v++)
                        fem[i].pos[v] *= scales[i];
                md[i] = (struct scene_mesh_desc){ fem[i].pos, fem[i].idx, NULL, fem[i].nv, fem[i].nt, i, NULL };
                mats[i] = material(BRDF_EVAL_CS16, 64);
        }
        mats[1].kd[0] = 0.55f; /* skin-like shells */
        mats[2].kd[1] = 0.3f;
        /* Variants of the scene, to see what the ratio depends on (not
         * the goal's figure): BENCH_OPACITY_SHELLS=N (1-3) keeps the N
         * innermost shells; BENCH_OPACITY_OPEN=1 keeps of each shell only
         * the triangles that face the eye (outward normal, by the sign
         * of the mesh's volume), so a camera ray over the bone crosses
         * one surface per shell instead of up to two. */
        if (getenv("BENCH_OPACITY_SHELLS")) {
                long n = strtol(getenv("BENCH_OPACITY_SHELLS"), NULL, 10);

                d.mesh_count = n >= 1 && n <= 3 ? 1 + (size_t)n : 4;
        }
        if (getenv("BENCH_OPACITY_OPEN")) {
                for (unsigned i = 1; i < 4; i++) {
                        const float *p = fem[i].pos;
                        double vol = 0;
                        uint32_t kept = 0;

                        for (uint32_t t = 0; t < fem[i].nt; t++) {
                                const float *a = p + 3 * fem[i].idx[3 * t], *b = p + 3 * fem[i].idx[3 * t + 1],
                                            *c = p + 3 * fem[i].idx[3 * t + 2];

                                vol += (double)a[0] * (b[1] * c[2] - b[2] * c[1]) - (double)a[1] * (b[0] * c[2] - b[2] * c[0]) +
                                       (double)a[2] * (b[0] * c[1] - b[1] * c[0]);
                        }
                        for (uint32_t t = 0; t < fem[i].nt; t++) {
                                const uint32_t *tri = fem[i].idx + 3 * t;
                                const float *a = p + 3 * tri[0], *b = p + 3 * tri[1], *c = p + 3 * tri[2];
                                float e1[3], e2[3], n[3], dot = 0;

                                for (unsigned k = 0; k < 3; k++) {
                                        e1[k] = b[k] - a[k];
                                        e2[k] = c[k] - a[k];
                                }
                                n[0] = e1[1] * e2[2] - e1[2] * e2[1];
                                n[1] = e1[2] * e2[0] - e1[0] * e2[2];
                                n[2] = e1[0] * e2[1] - e1[1] * e2[0];
                                for (unsigned k = 0; k < 3; k++)
                                        dot += n[k] * (o->eye[k] - a[k]);
                                if ((vol > 0) == (dot > 0)) {
                                        memmove(fem[i].idx + 3 * kept, tri, 3 * sizeof(uint32_t));
                                        kept++;
                                }
                        }
                        fem[i].nt = kept;
                        md[i].triangle_count = kept;
                }
        }
        if (scene_create(dev, &d, NULL, &s, NULL, &err) < 0) {
                fprintf(stderr, "scene: %s\n", err.msg);
                exit(1);
        }
        l2[0].casts_shadows = !getenv("BENCH_NO_SHADOWS");
        l2[1].casts_shadows = !getenv("BENCH_NO_SHADOWS");
        base_request(o, &r, mats);
        r.lights = l2;
        r.light_count = 2;
        r.material_count = 4;
        {
                uint32_t tris = 0;

                for (unsigned i = 0; i < d.mesh_count; i++)
                        tris += fem[i].nt;
                printf("opacity (femur + %u translucent shells%s a=0.3, %u triangles, direct, 2 lights with shadows, %ux%u, %u threads, "
                       "%u rounds):\n",
                       (unsigned)d.mesh_count - 1, getenv("BENCH_OPACITY_OPEN") ? " (open: eye side only)" : "", tris,
                       o->width, o->height, o->threads, rounds);
        }
        /* BENCH_OPACITY_ONLY=layered|opaque: that row alone, for
         * profiles (the other rows and the mechanism comparison are
         * skipped). */
        if (getenv("BENCH_OPACITY_ONLY")) {
                bool layered = !strcmp(getenv("BENCH_OPACITY_ONLY"), "layered");
                struct result x;

                r.opacity = layered ? op : NULL;
                x = measure(s, &r, rounds, false);
                print_row(layered ? "layered (3 translucent shells)" : "all opaque (opacity NULL)", &x, false);
                scene_free(s);
                for (unsigned i = 0; i < 4; i++)
                        rmesh_free(&fem[i]);
                return;
        }
        for (unsigned k = 0; k < rounds; k++) {
                struct result x;

                r.opacity = op;
                x = measure(s, &r, 1, false);
                lay_ms[k] = 1e3 * x.min_s;
                lay.min_s = fmin(lay.min_s, x.min_s);
                lay.mean_s += x.mean_s / rounds;
                lay.cpu_s += x.cpu_s / rounds;
                lay.rays = x.rays;
                lay.primary = x.primary;
                r.opacity = NULL;
                x = measure(s, &r, 1, false);
                opq_ms[k] = 1e3 * x.min_s;
                opq.min_s = fmin(opq.min_s, x.min_s);
                opq.mean_s += x.mean_s / rounds;
                opq.cpu_s += x.cpu_s / rounds;
                opq.rays = x.rays;
                opq.primary = x.primary;
                r.opacity = ones; /* all opaque through the array: the same code as NULL */
                x = measure(s, &r, 1, false);
                one.min_s = fmin(one.min_s, x.min_s);
                one.mean_s += x.mean_s / rounds;
                one.cpu_s += x.cpu_s / rounds;
                one.rays = x.rays;
                one.primary = x.primary;
        }
        qsort(lay_ms, rounds, sizeof(double), cmp_double);
        qsort(opq_ms, rounds, sizeof(double), cmp_double);
        print_row("layered (3 translucent shells)", &lay, false);
        print_row("all opaque (opacity NULL)", &opq, false);
        print_row("all opaque (opacity 1 everywhere)", &one, false);
        printf("  layered / opaque: fastest frame %.2fx, median frame %.2fx, cpu %.2fx (goal <= 2.5x); rays %.2fx\n",
               lay.min_s / opq.min_s, lay_ms[rounds / 2] / opq_ms[rounds / 2], lay.cpu_s / opq.cpu_s,
               (double)lay.rays / (double)opq.rays);
        printf("  opacity 1 everywhere / NULL: fastest frame %.3fx, cpu %.3fx (same code path)\n", one.min_s / opq.min_s,
               one.cpu_s / opq.cpu_s);
        {
                struct opacity_mech om;

                if (opacity_mech_compare(s, op, &r.camera, l2[0].direction, rounds, &om) == 0)
                        printf("  mechanism, camera + one shadow ray per pixel, Embree only, 1 thread: relaunch past hits (tnear) %.2f ms, "
                               "context filter functions %.2f ms: filter / relaunch %.2fx; relaunch %.1f rtcIntersect16 per block; "
                               "max transmittance difference %.2g\n",
                               1e3 * om.relaunch_s, 1e3 * om.filter_s, om.filter_s / om.relaunch_s, om.queries_per_block,
                               om.max_diff);
        }
        scene_free(s);
        for (unsigned i = 0; i < 4; i++)
                rmesh_free(&fem[i]);
}

/* How the next render of r traces per-material sets (its plan text):
 * the clip variant, the material sub-scenes or the full scene. */
static const char *how(const struct scene *s, const struct render_request *r)
{
        struct image *img;
        struct render_report rep;
        struct core_error err;
        const char *h;

        if (render_run(s, r, NULL, &img, &rep, &err) < 0) {
                fprintf(stderr, "render: %s\n", err.msg);
                exit(1);
        }
        image_free(img);
        h = strstr(rep.plan_text, "clip variant") ? "clip variant" : strstr(rep.plan_text, "sub-scenes") ? "material sub-scenes" : "full scene";
        return h;
}

/* Issue 15.2/15.3: the cost of clipping with caps. The opacity section's
 * scene (femur + 3 shells), layered (shells a = 0.3) and all opaque, each
 * rendered without clipping, with one plane through the centre facing the
 * camera that cuts every material (one clip set: each ray's interval is
 * clipped, caps on all four closed meshes), and with per-material sets
 * (the plane cuts the shells, a box cuts the femur: hits of the other
 * material are skipped by re-launching); frames of all configurations
 * alternate. */
static void accumulate(struct result *acc, const struct result *x, unsigned rounds)
{
        acc->min_s = fmin(acc->min_s, x->min_s);
        acc->mean_s += x->mean_s / rounds;
        acc->cpu_s += x->cpu_s / rounds;
        acc->rays = x->rays;
        acc->primary = x->primary;
}

static void section_clip(const struct opts *o)
{
        static const float scales[4] = { 1.0f, 1.08f, 1.16f, 1.24f };
        enum { NOCLIP, ONESET, PERMAT, NCONF };
        static const char *const conf_name[NCONF] = { "no clipping", "plane, all materials (one set)",
                                                      "plane on shells + box on femur" };
        struct rmesh fem[4];
        struct scene_mesh_desc md[4];
        struct scene_desc d = { .meshes = md, .mesh_count = 4, .quality = SCENE_BUILD_MEDIUM };
        struct brdf_params mats[4];
        float op[4] = { 1.0f, 0.3f, 0.3f, 0.3f };
        struct light_desc l2[2] = { lights[0], lights[1] };
        struct render_clip_plane plane_all, plane_shells[4];
        unsigned nsp = 1;
        struct render_clip_box box_femur;
        struct render_request r;
        struct result res[2][NCONF];
        double later_cpu[2][NCONF] = { { 0 } }; /* CPU per frame of rounds 2.. */
        const char *permat_how[2] = { "", "" };
        unsigned rounds = o->frames < 64 ? o->frames : 64;
        struct scene *s;
        struct core_error err;

        for (unsigned i = 0; i < 4; i++) {
                if (load_mesh("femur.off", &fem[i]) < 0) {
                        printf("clip: femur.off not available, skipped\n");
                        return;
                }
                for (uint32_t v = 0; v < 3 * fem[i].nv; v++)
                        fem[i].pos[v] *= scales[i];
                md[i] = (struct scene_mesh_desc){ fem[i].pos, fem[i].idx, NULL, fem[i].nv, fem[i].nt, i, NULL };
                mats[i] = material(BRDF_EVAL_CS16, 64);
        }
        mats[1].kd[0] = 0.55f;
        mats[2].kd[1] = 0.3f;
        if (scene_create(dev, &d, NULL, &s, NULL, &err) < 0) {
                fprintf(stderr, "scene: %s\n", err.msg);
                exit(1);
        }
        memset(&plane_all, 0, sizeof(plane_all));
        plane_all.normal[2] = 1.0f; /* z > 0 (towards the camera) is cut away */
        plane_all.materials[0] = 0xf;
        plane_shells[0] = plane_all;
        plane_shells[0].materials[0] = 0xe;
        /* BENCH_CLIP_SPLIT=1: each shell also cut by a plane of its own
         * that cuts nothing (x > 10): the same image, but four clip
         * masks instead of two (four material sub-scenes, not two) */
        if (getenv("BENCH_CLIP_SPLIT") && atoi(getenv("BENCH_CLIP_SPLIT"))) {
                for (unsigned k = 1; k < 4; k++) {
                        memset(&plane_shells[k], 0, sizeof(plane_shells[k]));
                        plane_shells[k].point[0] = 10.0f;
                        plane_shells[k].normal[0] = 1.0f;
                        plane_shells[k].materials[0] = 1u << k;
                }
                nsp = 4;
        }
        memset(&box_femur, 0, sizeof(box_femur));
        for (unsigned k = 0; k < 3; k++) {
                box_femur.min[k] = -2.0f;
                box_femur.max[k] = 2.0f;
        }
        box_femur.max[1] = 0.2f; /* the femur above y = 0.2 is cut away */
        box_femur.materials[0] = 0x1;
        l2[0].casts_shadows = true;
        l2[1].casts_shadows = true;
        base_request(o, &r, mats);
        r.lights = l2;
        r.light_count = 2;
        r.material_count = 4;
        for (unsigned a = 0; a < 2; a++)
                for (unsigned c = 0; c < NCONF; c++)
                        res[a][c] = (struct result){ 0, INFINITY, 0, 0, 0, 0, NULL };
        printf("clip (femur + 3 shells, %u triangles, direct, 2 lights with shadows, %ux%u, %u threads, %u rounds, "
               "all configurations alternated):\n",
               4 * fem[0].nt, o->width, o->height, o->threads, rounds);
        /* BENCH_CLIP_DRAG=A (A 0 opaque / 1 layered): per-material sets
         * with the box moved every frame (a new clip state each time, as
         * a dragged cut gives), alone, for profiles; BENCH_HASH prints
         * the last frame's hash. */
        if (getenv("BENCH_CLIP_DRAG")) {
                unsigned a = (unsigned)atoi(getenv("BENCH_CLIP_DRAG")) != 0;
                double cpu = 0;

                r.opacity = a ? op : NULL;
                r.clip_planes = plane_shells;
                r.clip_plane_count = nsp;
                r.clip_box = &box_femur;
                for (unsigned k = 0; k <= rounds; k++) {
                        struct image *img;
                        struct render_report rep;
                        struct timespec c0, c1;

                        box_femur.max[1] = 0.2f + 1e-3f * (float)(k + 1);
                        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c0);
                        if (render_run(s, &r, NULL, &img, &rep, &err) < 0) {
                                fprintf(stderr, "render: %s\n", err.msg);
                                exit(1);
                        }
                        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
                        if (k > 0)
                                cpu += ((double)(c1.tv_sec - c0.tv_sec) + 1e-9 * (double)(c1.tv_nsec - c0.tv_nsec)) /
                                       rounds;
                        if (k == rounds && getenv("BENCH_HASH"))
                                printf("  image hash %016llx (rays %llu)\n", image_hash(img),
                                       (unsigned long long)rep.rays_total);
                        image_free(img);
                }
                printf("  %s, per-material sets, a new clip state every frame: cpu %.2f ms per frame\n",
                       a ? "layered" : "opaque", 1e3 * cpu);
                scene_free(s);
                for (unsigned i = 0; i < 4; i++)
                        rmesh_free(&fem[i]);
                return;
        }
        /* BENCH_CLIP_ONLY=A,C (A 0 opaque / 1 layered, C 0..2 the
         * configuration): that one alone, for profiles. */
        if (getenv("BENCH_CLIP_ONLY")) {
                unsigned a = 0, c = 0;
                struct result x;
                char what[96];

                if (sscanf(getenv("BENCH_CLIP_ONLY"), "%u,%u", &a, &c) != 2 || a > 1 || c >= NCONF) {
                        fprintf(stderr, "BENCH_CLIP_ONLY: A,C with A 0 or 1 and C 0..%d\n", NCONF - 1);
                        exit(2);
                }
                r.opacity = a ? op : NULL;
                r.clip_planes = c == ONESET ? &plane_all : c == PERMAT ? plane_shells : NULL;
                r.clip_plane_count = c == NOCLIP ? 0 : c == PERMAT ? nsp : 1;
                r.clip_box = c == PERMAT ? &box_femur : NULL;
                x = measure(s, &r, rounds, false);
                snprintf(what, sizeof(what), "%s, %s", a ? "layered" : "opaque", conf_name[c]);
                print_row(what, &x, false);
                scene_free(s);
                for (unsigned i = 0; i < 4; i++)
                        rmesh_free(&fem[i]);
                return;
        }
        /* The opaque per-material state's renders before the rounds
         * (with the warm-up of round 1, CLIP_VARIANT_SUBS_RENDER - 1 of
         * them through the material sub-scenes), so round 1 builds its
         * clip variant and rounds 2.. trace it, as the layered one's
         * (built on its 2nd render) */
        r.opacity = NULL;
        r.clip_planes = plane_shells;
        r.clip_plane_count = nsp;
        r.clip_box = &box_femur;
        for (unsigned k = 0; k + 2 < CLIP_VARIANT_SUBS_RENDER; k++) {
                struct image *img;
                struct render_report rep;

                if (render_run(s, &r, NULL, &img, &rep, &err) < 0) {
                        fprintf(stderr, "render: %s\n", err.msg);
                        exit(1);
                }
                image_free(img);
        }
        for (unsigned k = 0; k < rounds; k++) {
                for (unsigned a = 0; a < 2; a++) {
                        for (unsigned c = 0; c < NCONF; c++) {
                                struct result x;

                                r.opacity = a ? op : NULL;
                                r.clip_planes = c == ONESET ? &plane_all : c == PERMAT ? plane_shells : NULL;
                                r.clip_plane_count = c == NOCLIP ? 0 : c == PERMAT ? nsp : 1;
                                r.clip_box = c == PERMAT ? &box_femur : NULL;
                                x = measure(s, &r, 1, false);
                                if (c == PERMAT && k + 1 == rounds)
                                        permat_how[a] = how(s, &r);
                                accumulate(&res[a][c], &x, rounds);
                                if (k > 0)
                                        later_cpu[a][c] += x.cpu_s / (rounds - 1);
                        }
                }
        }
        for (unsigned a = 0; a < 2; a++) {
                for (unsigned c = 0; c < NCONF; c++) {
                        char what[96];

                        snprintf(what, sizeof(what), "%s, %s", a ? "layered" : "opaque", conf_name[c]);
                        print_row(what, &res[a][c], false);
                }
                for (unsigned c = 1; c < NCONF; c++)
                        printf("  %s: %s / no clipping: fastest frame %.3fx, cpu %.3fx (goal <= 1.15x)\n",
                               a ? "layered" : "opaque", conf_name[c], res[a][c].min_s / res[a][NOCLIP].min_s,
                               res[a][c].cpu_s / res[a][NOCLIP].cpu_s);
                /* Round 1's per-material frame is its state's second
                 * render, which builds the clip variant (the warm-up
                 * render was the first): the later rounds trace it. */
                if (rounds > 1)
                        printf("  %s: %s / no clipping, rounds 2-%u (the same state; %s): cpu %.3fx (%.2f / %.2f ms)\n",
                               a ? "layered" : "opaque", conf_name[PERMAT], rounds, permat_how[a],
                               later_cpu[a][PERMAT] / later_cpu[a][NOCLIP], 1e3 * later_cpu[a][PERMAT],
                               1e3 * later_cpu[a][NOCLIP]);
        }
        /* Opaque per-material sets are traced through the scene's
         * material sub-scenes up to a clip state's 7th render and on its
         * clip variant from its 8th on (render_clip.h
         * CLIP_VARIANT_SUBS_RENDER: built then, cached on the scene), so
         * the rows above (every frame the same state) trace the variant
         * from round 2 on. Here the box moves every round (a new state,
         * as when a user drags it), opaque: an unclipped frame, the
         * state's first render, its second (both through the
         * sub-scenes), its 3rd-7th (not timed) and its 8th (builds the
         * variant, in the plan), alternated; process CPU per frame
         * (plan + trace) and the 8th's plan time. */
        {
                double cpu[4] = { 0, 0, 0, 0 }, plan = 0;
                const char *eighth = "";

                for (unsigned k = 0; k < rounds; k++) {
                        for (unsigned c = 0; c < 4 + CLIP_VARIANT_SUBS_RENDER - 3; c++) {
                                struct image *img;
                                struct render_report rep;
                                struct timespec c0, c1;
                                const unsigned slot = c < 3 ? c : c + 1 == 4 + CLIP_VARIANT_SUBS_RENDER - 3 ? 3 : 4;

                                r.opacity = NULL;
                                r.clip_planes = c ? plane_shells : NULL;
                                r.clip_plane_count = c ? nsp : 0;
                                box_femur.max[1] = 0.2f + 1e-3f * (float)(k + 1);
                                r.clip_box = c ? &box_femur : NULL;
                                clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c0);
                                if (render_run(s, &r, NULL, &img, &rep, &err) < 0) {
                                        fprintf(stderr, "render: %s\n", err.msg);
                                        exit(1);
                                }
                                clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
                                if (slot < 4)
                                        cpu[slot] += ((double)(c1.tv_sec - c0.tv_sec) +
                                                      1e-9 * (double)(c1.tv_nsec - c0.tv_nsec)) /
                                                     rounds;
                                if (slot == 3) {
                                        plan += rep.plan_seconds / rounds;
                                        eighth = strstr(rep.plan_text, "clip variant") ? "builds the variant"
                                                                                       : "material sub-scenes";
                                }
                                /* BENCH_HASH: the last round's first,
                                 * second and 8th render of its state */
                                if (slot > 0 && slot < 4 && k + 1 == rounds && getenv("BENCH_HASH"))
                                        printf("  image hash %016llx (a new state's %s render, rays %llu)\n",
                                               image_hash(img), slot == 1 ? "first" : slot == 2 ? "second" : "8th",
                                               (unsigned long long)rep.rays_total);
                                image_free(img);
                        }
                }
                box_femur.max[1] = 0.2f;
                printf("  opaque, per-material sets, a new clip state every round (cpu per frame, no clipping %.2f ms): "
                       "its first render %.2f ms, %.3fx; its second %.2f ms, %.3fx; its %uth (%s, "
                       "plan %.2f ms wall) %.2f ms, %.3fx\n",
                       1e3 * cpu[0], 1e3 * cpu[1], cpu[1] / cpu[0], 1e3 * cpu[2], cpu[2] / cpu[0],
                       CLIP_VARIANT_SUBS_RENDER, eighth, 1e3 * plan, 1e3 * cpu[3], cpu[3] / cpu[0]);
                if (s->subs)
                        printf("  material sub-scenes: %u, built once in %.2f ms wall, %.2f MiB (the scene: %.2f MiB)\n",
                               s->subs->count, 1e3 * s->subs->build_seconds, (double)s->subs->memory_bytes / 1048576.0,
                               (double)s->stats.memory_bytes / 1048576.0);
        }
        scene_free(s);
        for (unsigned i = 0; i < 4; i++)
                rmesh_free(&fem[i]);
}

static void section_scaling(const struct opts *o, const struct rmesh *bunny)
{
        static const unsigned sizes[4] = { 256, 512, 1024, 2048 };
        struct brdf_params m = material(BRDF_EVAL_CS16, 64);
        struct render_request r;
        struct result res;
        struct scene *s = make_scene(bunny, NULL);
        struct rmesh fem;

        printf("scaling with resolution (bunny %u triangles, cs16, 1 light, no shadows, %u threads):\n", bunny->nt,
               o->threads);
        for (int i = 0; i < 4; i++) {
                struct opts oo = *o;
                char what[64];

                oo.width = oo.height = sizes[i];
                base_request(&oo, &r, &m);
                res = measure(s, &r, i == 3 ? 1 : o->frames, false);
                snprintf(what, sizeof(what), "%ux%u", sizes[i], sizes[i]);
                print_row(what, &res, true);
        }
        printf("scaling with threads (%ux%u):\n", o->width, o->height);
        for (unsigned t = 1; t <= 2; t++) {
                char what[64];

                base_request(o, &r, &m);
                r.threads = t;
                res = measure(s, &r, o->frames, false);
                snprintf(what, sizeof(what), "direct, %u thread%s", t, t > 1 ? "s" : "");
                print_row(what, &res, true);
                r.integrator = RENDER_INTEGRATOR_PATH;
                r.spp = 2;
                r.max_depth = 3;
                r.light_count = 3;
                res = measure(s, &r, o->frames, false);
                snprintf(what, sizeof(what), "path 2 spp depth 3, %u thread%s", t, t > 1 ? "s" : "");
                print_row(what, &res, false);
        }
        scene_free(s);
        printf("scaling with triangle count (femur.off subdivided; bunny00 x16; %ux%u, cs16, 1 light):\n", o->width,
               o->height);
        if (load_mesh("femur.off", &fem) < 0) {
                printf("  femur.off unavailable (libcgal-demo data), skipped\n");
                return;
        }
        /* The femur is long and thin: look along its shortest axis with the
         * longest one across the frame, so it covers a fair share of it. */
        struct opts femur_view = *o;
        {
                float lo[3] = { INFINITY, INFINITY, INFINITY }, hi[3] = { -INFINITY, -INFINITY, -INFINITY };
                int ax[3] = { 0, 1, 2 };

                for (uint32_t i = 0; i < fem.nv; i++)
                        for (int k = 0; k < 3; k++) {
                                lo[k] = fminf(lo[k], fem.pos[3 * i + k]);
                                hi[k] = fmaxf(hi[k], fem.pos[3 * i + k]);
                        }
                for (int a = 0; a < 3; a++) /* sort axes by extent, longest first */
                        for (int b = a + 1; b < 3; b++)
                                if (hi[ax[b]] - lo[ax[b]] > hi[ax[a]] - lo[ax[a]]) {
                                        int t = ax[a];

                                        ax[a] = ax[b];
                                        ax[b] = t;
                                }
                memset(femur_view.eye, 0, sizeof(femur_view.eye));
                memset(femur_view.up, 0, sizeof(femur_view.up));
                memset(femur_view.target, 0, sizeof(femur_view.target));
                femur_view.eye[ax[2]] = 2.9f;
                femur_view.eye[ax[1]] = 0.3f;
                femur_view.up[ax[1]] = 1;
        }
        for (int level = 0; level < 5; level++) {
                struct rmesh *mesh = &fem, big = { 0 };
                double build;
                char what[96];

                if (level == 4) { /* ~1.2M: bunny subdivided twice */
                        big.pos = malloc(3 * sizeof(float) * bunny->nv);
                        big.idx = malloc(3 * sizeof(uint32_t) * bunny->nt);
                        memcpy(big.pos, bunny->pos, 3 * sizeof(float) * bunny->nv);
                        memcpy(big.idx, bunny->idx, 3 * sizeof(uint32_t) * bunny->nt);
                        big.nv = bunny->nv;
                        big.nt = bunny->nt;
                        rmesh_subdivide(&big);
                        rmesh_subdivide(&big);
                        mesh = &big;
                } else if (level > 0) {
                        rmesh_subdivide(&fem);
                }
                s = make_scene(mesh, &build);
                base_request(level == 4 ? o : &femur_view, &r, &m);
                res = measure(s, &r, o->frames, false);
                snprintf(what, sizeof(what), "%s %8u tris (build %6.1f ms, %4.1f%% hit)", level == 4 ? "bunny" : "femur",
                         mesh->nt, 1e3 * build, 100 * res.coverage);
                print_row(what, &res, true);
                scene_free(s);
                rmesh_free(&big);
        }
        rmesh_free(&fem);
}

static void write_obj(const struct rmesh *m, const char *path)
{
        FILE *f = fopen(path, "w");

        if (!f) {
                perror(path);
                exit(1);
        }
        for (uint32_t i = 0; i < m->nv; i++)
                fprintf(f, "v %.9g %.9g %.9g\n", (double)m->pos[3 * i], (double)m->pos[3 * i + 1], (double)m->pos[3 * i + 2]);
        for (uint32_t i = 0; i < m->nt; i++)
                fprintf(f, "f %u %u %u\n", m->idx[3 * i] + 1, m->idx[3 * i + 1] + 1, m->idx[3 * i + 2] + 1);
        fclose(f);
}

static void parse(int argc, char **argv, struct opts *o)
{
        for (int i = 1; i < argc; i++) {
                const char *a = argv[i];

                if (!strcmp(a, "--section") && i + 1 < argc)
                        o->section = argv[++i];
                else if (!strcmp(a, "--frames") && i + 1 < argc)
                        o->frames = (unsigned)atoi(argv[++i]);
                else if (!strcmp(a, "--threads") && i + 1 < argc)
                        o->threads = (unsigned)atoi(argv[++i]);
                else if (!strcmp(a, "--size") && i + 2 < argc) {
                        o->width = (unsigned)atoi(argv[++i]);
                        o->height = (unsigned)atoi(argv[++i]);
                } else if (!strcmp(a, "--mesh") && i + 1 < argc)
                        o->mesh = argv[++i];
                else if (!strcmp(a, "--path-spp") && i + 1 < argc)
                        o->path_spp = (unsigned)atoi(argv[++i]);
                else if (!strcmp(a, "--write-obj") && i + 1 < argc)
                        o->write_obj = argv[++i];
                else if (!strcmp(a, "--view") && i + 7 < argc) {
                        for (int k = 0; k < 3; k++)
                                o->eye[k] = strtof(argv[++i], NULL);
                        for (int k = 0; k < 3; k++)
                                o->target[k] = strtof(argv[++i], NULL);
                        o->fov = strtof(argv[++i], NULL);
                } else {
                        fprintf(stderr, "usage: render-bench [--section primary|floor|encode|evaluators|opacity|clip|scaling|direct|layers|path|floor-primary|all] [--frames N] "
                                        "[--size W H] [--threads N] [--mesh FILE.off] [--write-obj FILE] "
                                        "[--view ex ey ez tx ty tz fov] [--path-spp N]\n");
                        exit(2);
                }
        }
        if (o->frames == 0 || o->width == 0 || o->height == 0 || o->path_spp == 0) {
                fprintf(stderr, "render-bench: frames and size must be > 0\n");
                exit(2);
        }
}

int main(int argc, char **argv)
{
        struct opts o = { "all", 5, 512, 512, 0, "bunny00.off", NULL, { 0.6f, 0.4f, 3.0f }, { 0, 0, 0 }, 40, { 0, 1, 0 }, 1 };
        struct core_error err;
        struct rmesh bunny;
        struct scene *s;
        double build, t0 = now_s();

        parse(argc, argv, &o);
        if (render_device_new(NULL, &dev, &err) < 0) {
                fprintf(stderr, "%s\n", err.msg);
                return 1;
        }
        if (load_mesh(o.mesh, &bunny) < 0) {
                fprintf(stderr, "render-bench: cannot read %s (install libcgal-demo for its sample data, or pass --mesh)\n",
                        o.mesh);
                return 77;
        }
        printf("device: %s\n", render_device_describe(dev));
        if (o.write_obj) {
                write_obj(&bunny, o.write_obj);
                printf("wrote %s (%u vertices, %u triangles)\n", o.write_obj, bunny.nv, bunny.nt);
                if (!strcmp(o.section, "none")) {
                        rmesh_free(&bunny);
                        render_device_free(dev);
                        return 0;
                }
        }
        s = make_scene(&bunny, &build);
        printf("mesh %s: %u triangles, BVH build %.1f ms\n", o.mesh, bunny.nt, 1e3 * build);
        if (!strcmp(o.section, "primary") || !strcmp(o.section, "all"))
                section_primary(&o, s, bunny.nt);
        if (!strcmp(o.section, "floor") || !strcmp(o.section, "all"))
                section_floor(&o, s, bunny.nt);
        if (!strcmp(o.section, "encode") || !strcmp(o.section, "all"))
                section_encode(&o, s);
        if (!strcmp(o.section, "direct")) { /* the hot path alone, for profiling */
                struct brdf_params m = material(BRDF_EVAL_CS16, 64);
                struct render_request r;
                struct result res;

                base_request(&o, &r, &m);
                res = measure(s, &r, o.frames, false);
                print_row("direct, 1 light, no shadows, cs16, packets", &res, true);
        }
        if (!strcmp(o.section, "floor-primary")) { /* the primary floor alone, for perf */
                struct brdf_params m = material(BRDF_EVAL_CS16, 64);
                struct render_request r;
                double best = INFINITY, c0 = cpu_now();

                base_request(&o, &r, &m);
                for (unsigned f = 0; f < o.frames; f++) {
                        struct floor_result fr;

                        if (floor_run(s, &r, FLOOR_PRIMARY, &fr) < 0)
                                return 1;
                        best = fr.seconds < best ? fr.seconds : best;
                }
                printf("  floor[primary] alone: min %.3f ms, cpu %.3f ms per frame\n", 1e3 * best,
                       1e3 * (cpu_now() - c0) / o.frames);
        }
        if (!strcmp(o.section, "layers")) { /* the all-AOV configuration of --section floor alone */
                struct brdf_params m = material(BRDF_EVAL_CS16, 64);
                struct render_request r;
                struct result res;

                base_request(&o, &r, &m);
                r.layers = IMAGE_LAYERS_ALL;
                res = measure(s, &r, o.frames, false);
                print_row("direct, 1 light, no shadows, all 6 layers", &res, true);
        }
        if (!strcmp(o.section, "path")) { /* the path configuration of --section floor alone */
                struct brdf_params m = material(BRDF_EVAL_CS16, 64);
                struct render_request r;
                struct result res;

                base_request(&o, &r, &m);
                lights[0].casts_shadows = lights[1].casts_shadows = lights[2].casts_shadows = true;
                r.integrator = RENDER_INTEGRATOR_PATH;
                r.light_count = 3;
                r.spp = o.path_spp;
                r.max_depth = 4;
                res = measure(s, &r, o.frames, false);
                print_row("path, 3 lights (env), depth 4, cs16", &res, false);
                lights[0].casts_shadows = lights[1].casts_shadows = lights[2].casts_shadows = false;
        }
        if (!strcmp(o.section, "evaluators") || !strcmp(o.section, "all"))
                section_evaluators(&o, s);
        if (!strcmp(o.section, "opacity") || !strcmp(o.section, "all"))
                section_opacity(&o);
        if (!strcmp(o.section, "clip") || !strcmp(o.section, "all"))
                section_clip(&o);
        scene_free(s);
        if (!strcmp(o.section, "scaling") || !strcmp(o.section, "all"))
                section_scaling(&o, &bunny);
        rmesh_free(&bunny);
        render_device_free(dev);
        printf("total %.1f s\n", now_s() - t0);
        return 0;
}
