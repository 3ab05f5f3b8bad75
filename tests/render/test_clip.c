/* Clip planes, the clip box and caps (issue 15, items 2 and 3), against
 * closed forms written here from docs/render.md ("Clipping"), not from the
 * renderer's code:
 *
 *  - a unit sphere (Embree sphere and a closed icosphere mesh) cut by the
 *    plane z = 0 (z > 0 removed), seen from +z by an orthographic camera:
 *    every pixel inside the unit disk is the cap, a plane z = 0 with normal
 *    +z and the cap colour (ambient * cap + E cap max(0, N.L) / pi, depth
 *    5), lit although the light's shadow rays cross the removed half;
 *    direct (packets and single rays) and path (depth 1);
 *  - from an oblique view no hit point lies in z > 0 (depth layer);
 *  - the same plane applied to another material leaves the sphere whole
 *    (bit-identical to the render without the plane), while the other
 *    material's sphere is capped;
 *  - a floor under a sphere that a plane (or box) removes entirely is lit
 *    everywhere (the removed sphere casts no shadow), for one clip set and
 *    per-material sets; without the plane the shadow is there;
 *  - a box keeps its inside;
 *  - an icosphere with a hole cut by the plane: finite, bounded values for
 *    both integrators (written as clip_hole.exr for iinfo --stats);
 *  - bad input: zero and NaN normals, too many planes, min > max, an
 *    unknown material slot, a cap colour out of [0, 1]: named errors. */
#include <errno.h>
#include <math.h>
#include <string.h>

#include "brdf.h"
#include "exr.h"
#include "render.h"
#include "rtest.h"
#include "scene.h"
#include "render_clip.h"
#include "scene_priv.h"

static struct render_device *dev;

static const float L_DIR[3] = { 0.3f, 0.5f, 1.0f }; /* towards the light (normalized below) */
static const float KD[3] = { 0.3f, 0.2f, 0.1f }, CAP[3] = { 0.7f, 0.5f, 0.2f }, AMB[3] = { 0.05f, 0.04f, 0.03f };
static const float E[3] = { 2.0f, 1.6f, 1.2f };

static struct scene *make_scene(const struct scene_desc *d)
{
        struct scene_limits lim;
        struct scene *s = NULL;
        struct core_error err;

        scene_limits_default(&lim);
        REQUIRE(scene_create(dev, d, &lim, &s, NULL, &err) == 0, "scene: %s", err.msg);
        return s;
}

static struct scene *sphere_scene(uint32_t n, const float *xyzr, const uint32_t *mats)
{
        struct scene_spheres_desc sd[4];
        struct scene_desc d = { .sphere_sets = sd, .sphere_set_count = n };

        for (uint32_t i = 0; i < n; i++)
                sd[i] = (struct scene_spheres_desc){ .spheres = xyzr + 4 * i, .count = 1, .material = mats[i] };
        return make_scene(&d);
}

static struct scene *mesh_scene(const struct rmesh *m)
{
        struct scene_mesh_desc md = { .positions = m->pos, .indices = m->idx, .normals = m->nrm,
                                      .vertex_count = m->nv, .triangle_count = m->nt };
        struct scene_desc d = { .meshes = &md, .mesh_count = 1 };

        return make_scene(&d);
}

struct setup {
        struct render_request req;
        struct light_desc light;
        struct brdf_params mats[3];
        float caps[9];
        struct render_clip_plane plane;
        struct render_clip_box box;
};

static void setup_init(struct setup *u, enum render_integrator integ, uint32_t nmat)
{
        double l = sqrt((double)L_DIR[0] * L_DIR[0] + L_DIR[1] * L_DIR[1] + L_DIR[2] * L_DIR[2]);

        memset(u, 0, sizeof(*u));
        render_request_init(&u->req);
        u->req.camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 },
                                              .up = { 0, 1, 0 }, .ortho_height = 2.5f, .width = 64, .height = 64 };
        u->light = (struct light_desc){ .type = LIGHT_DIRECTIONAL, .color = { 1, 1, 1 }, .casts_shadows = true };
        u->light.intensity = 1.0f;
        for (int k = 0; k < 3; k++) {
                u->light.color[k] = E[k];
                u->light.direction[k] = (float)(-L_DIR[k] / l);
        }
        for (uint32_t i = 0; i < nmat; i++) {
                u->mats[i] = (struct brdf_params){ BRDF_BLINN, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 20,
                                                   { KD[0], KD[1], KD[2] }, { 0.6f, 0.6f, 0.6f } };
                memcpy(u->caps + 3 * i, CAP, sizeof(CAP));
        }
        u->req.lights = &u->light;
        u->req.light_count = 1;
        u->req.materials = u->mats;
        u->req.material_count = nmat;
        u->req.cap_colors = u->caps;
        u->req.integrator = integ;
        u->req.max_depth = 1;
        u->req.layers = IMAGE_LAYER_BIT(IMAGE_LAYER_DEPTH) | IMAGE_LAYER_BIT(IMAGE_LAYER_NORMAL);
        if (integ == RENDER_INTEGRATOR_DIRECT)
                memcpy(u->req.ambient, AMB, sizeof(AMB));
        /* z = 0, z > 0 cut away, for material 0 */
        u->plane = (struct render_clip_plane){ .point = { 0, 0, 0 }, .normal = { 0, 0, 2 } };
        u->plane.materials[0] = 1;
}

static struct image *render(const struct scene *s, const struct render_request *req)
{
        struct image *img = NULL;
        struct render_report rep;
        struct core_error err;

        REQUIRE(render_run(s, req, NULL, &img, &rep, &err) == 0, "render: %s", err.msg);
        CHECK(rep.nonfinite_samples == 0, "non-finite samples %llu", (unsigned long long)rep.nonfinite_samples);
        return img;
}

/* Screen position of pixel (x, y) of the 64x64 ortho frame of height 2.5. */
static void film(int x, int y, double *sx, double *sy)
{
        *sx = (2.0 * (x + 0.5) / 64 - 1) * 1.25;
        *sy = (1 - 2.0 * (y + 0.5) / 64) * 1.25;
}

/* The cap: a Lambertian plane z = 0, normal +z, albedo CAP. */
static void cap_expect(bool ambient, double out[3])
{
        double l = sqrt((double)L_DIR[0] * L_DIR[0] + L_DIR[1] * L_DIR[1] + L_DIR[2] * L_DIR[2]);
        double nl = L_DIR[2] / l;

        for (int k = 0; k < 3; k++)
                out[k] = (ambient ? (double)AMB[k] * CAP[k] : 0.0) + E[k] * CAP[k] * nl / M_PI;
}

static void check_cap_image(const struct image *img, bool ambient, double skip_ring, const char *what)
{
        double want[3];
        unsigned bad = 0, n = 0;

        cap_expect(ambient, want);
        for (int y = 0; y < 64; y++) {
                for (int x = 0; x < 64; x++) {
                        const float *px = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                        const float *z = image_pixel(img, IMAGE_LAYER_DEPTH, (uint32_t)x, (uint32_t)y);
                        const float *nn = image_pixel(img, IMAGE_LAYER_NORMAL, (uint32_t)x, (uint32_t)y);
                        double sx, sy, r;
                        bool ok = true;

                        film(x, y, &sx, &sy);
                        r = sqrt(sx * sx + sy * sy);
                        if (fabs(r - 1) < skip_ring)
                                continue; /* the cap's rim: hit or miss is rounding (and facets) */
                        n++;
                        if (r > 1) {
                                ok = px[3] == 0.0f && px[0] == 0.0f;
                        } else {
                                for (int k = 0; k < 3; k++)
                                        ok = ok && fabs(px[k] - want[k]) <= 1e-5 * want[k] + 1e-7;
                                ok = ok && px[3] == 1.0f && fabs(z[0] - 5.0) < 1e-5 && fabs(nn[2] - 1.0) < 1e-6;
                        }
                        if (!ok && bad++ < 5)
                                fprintf(stderr, "  %s (%d,%d) r=%.3f: got %g %g %g a=%g z=%g, want %g %g %g\n", what,
                                        x, y, r, (double)px[0], (double)px[1], (double)px[2], (double)px[3],
                                        (double)z[0], want[0], want[1], want[2]);
                }
        }
        printf("cap %-34s: %u px compared, bad %u\n", what, n, bad);
        CHECK(bad == 0, "%s: %u pixels off the cap's closed form", what, bad);
}

static void test_cap_sphere(void)
{
        const float sph[4] = { 0, 0, 0, 1 };
        const uint32_t m0 = 0;
        struct scene *s = sphere_scene(1, sph, &m0);
        struct rmesh ico;
        struct scene *sm;
        struct setup u;

        for (int integ = 0; integ < 2; integ++) {
                for (int packets = 0; packets < 2; packets++) {
                        struct image *img;
                        char what[64];

                        if (integ == RENDER_INTEGRATOR_PATH && packets)
                                continue;
                        setup_init(&u, (enum render_integrator)integ, 1);
                        u.req.no_packets = !packets;
                        u.req.clip_planes = &u.plane;
                        u.req.clip_plane_count = 1;
                        img = render(s, &u.req);
                        snprintf(what, sizeof(what), "sphere %s %s", render_integrator_name(u.req.integrator),
                                 packets ? "packets" : "single");
                        check_cap_image(img, integ == RENDER_INTEGRATOR_DIRECT, 2e-3, what);
                        image_free(img);
                }
        }
        /* A closed mesh: its cross-section is a polygon inside the disk. */
        rmesh_icosphere(4, 1.0f, &ico);
        sm = mesh_scene(&ico);
        for (int integ = 0; integ < 2; integ++) {
                struct image *img;

                setup_init(&u, (enum render_integrator)integ, 1);
                u.req.clip_planes = &u.plane;
                u.req.clip_plane_count = 1;
                img = render(sm, &u.req);
                check_cap_image(img, integ == RENDER_INTEGRATOR_DIRECT, 0.03,
                                integ ? "icosphere path" : "icosphere direct");
                image_free(img);
        }
        /* Without a cap colour the cap takes kd. */
        {
                struct image *img;
                const float *px;
                double l = sqrt((double)L_DIR[0] * L_DIR[0] + L_DIR[1] * L_DIR[1] + L_DIR[2] * L_DIR[2]);

                setup_init(&u, RENDER_INTEGRATOR_DIRECT, 1);
                u.req.cap_colors = NULL;
                u.req.clip_planes = &u.plane;
                u.req.clip_plane_count = 1;
                img = render(s, &u.req);
                px = image_pixel(img, IMAGE_LAYER_BEAUTY, 32, 32);
                for (int k = 0; k < 3; k++) {
                        double want = (double)AMB[k] * KD[k] + E[k] * KD[k] * (L_DIR[2] / l) / M_PI;

                        CHECK(fabs(px[k] - want) <= 1e-5 * want, "default cap colour = kd: ch %d got %g want %g", k,
                              (double)px[k], want);
                }
                image_free(img);
        }
        scene_free(sm);
        rmesh_free(&ico);
        scene_free(s);
}

/* Oblique orthographic views: no hit point in z > 0 (depth along the ray). */
static void test_no_leak(void)
{
        const float sph[4] = { 0, 0, 0, 1 };
        const uint32_t m0 = 0;
        struct scene *s = sphere_scene(1, sph, &m0);
        struct rmesh ico;
        struct scene *sm;
        const float eyes[3][3] = { { 3, 2, 4 }, { -4, 1, 2 }, { 5, 0.001f, 0 } };

        rmesh_icosphere(3, 1.0f, &ico);
        sm = mesh_scene(&ico);
        for (int which = 0; which < 2; which++) {
                for (int e = 0; e < 3; e++) {
                        struct setup u;
                        struct image *img;
                        double f[3], up[3] = { 0, 1, 0 }, r[3], uu[3], l;
                        unsigned hits = 0, leaks = 0, lit_removed = 0;

                        setup_init(&u, RENDER_INTEGRATOR_DIRECT, 1);
                        memcpy(u.req.camera.eye, eyes[e], sizeof(eyes[e]));
                        u.req.clip_planes = &u.plane;
                        u.req.clip_plane_count = 1;
                        img = render(which ? sm : s, &u.req);
                        l = sqrt((double)eyes[e][0] * eyes[e][0] + eyes[e][1] * eyes[e][1] + eyes[e][2] * eyes[e][2]);
                        for (int k = 0; k < 3; k++)
                                f[k] = -eyes[e][k] / l;
                        r[0] = f[1] * up[2] - f[2] * up[1];
                        r[1] = f[2] * up[0] - f[0] * up[2];
                        r[2] = f[0] * up[1] - f[1] * up[0];
                        l = sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
                        for (int k = 0; k < 3; k++)
                                r[k] /= l;
                        uu[0] = r[1] * f[2] - r[2] * f[1];
                        uu[1] = r[2] * f[0] - r[0] * f[2];
                        uu[2] = r[0] * f[1] - r[1] * f[0];
                        for (int y = 0; y < 64; y++) {
                                for (int x = 0; x < 64; x++) {
                                        const float *px = image_pixel(img, IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                        const float *z = image_pixel(img, IMAGE_LAYER_DEPTH, (uint32_t)x, (uint32_t)y);
                                        double sx, sy, P[3];

                                        film(x, y, &sx, &sy);
                                        for (int k = 0; k < 3; k++)
                                                P[k] = eyes[e][k] + sx * r[k] + sy * uu[k] + z[0] * f[k];
                                        if (px[3] == 0.0f) {
                                                /* a miss: nothing may be lit there */
                                                lit_removed += px[0] != 0.0f || px[1] != 0.0f || px[2] != 0.0f;
                                                continue;
                                        }
                                        hits++;
                                        if (P[2] > 1e-4 && leaks++ < 3)
                                                fprintf(stderr, "  leak: eye %d pixel (%d,%d) hit at z = %g\n", e, x, y,
                                                        P[2]);
                                }
                        }
                        printf("no leak %s eye %d: %u hits, %u in z > 0, %u lit misses\n", which ? "mesh" : "sphere", e,
                               hits, leaks, lit_removed);
                        CHECK(hits > 300, "the kept half is seen (%u hits)", hits);
                        CHECK(leaks == 0 && lit_removed == 0, "%u hits on the removed side, %u lit misses", leaks,
                              lit_removed);
                        image_free(img);
                }
        }
        scene_free(sm);
        rmesh_free(&ico);
        scene_free(s);
}

/* A plane of material 1 leaves the sphere of material 0 whole. */
static void test_other_material(void)
{
        const float sph[8] = { -1.2f, 0, 0, 1, 1.2f, 0, 0, 1 };
        const uint32_t mats[2] = { 0, 1 };
        struct scene *s = sphere_scene(2, sph, mats);
        struct image *ref, *img;
        struct setup u;
        unsigned same = 0, differ_left = 0, differ_right = 0;

        setup_init(&u, RENDER_INTEGRATOR_DIRECT, 2);
        u.req.camera.ortho_height = 5.0f;
        u.req.camera.width = 128;
        ref = render(s, &u.req);
        u.plane.materials[0] = 2; /* material 1 only */
        u.req.clip_planes = &u.plane;
        u.req.clip_plane_count = 1;
        img = render(s, &u.req);
        for (uint32_t y = 0; y < 64; y++) {
                for (uint32_t x = 0; x < 128; x++) {
                        const float *a = image_pixel(ref, IMAGE_LAYER_BEAUTY, x, y);
                        const float *b = image_pixel(img, IMAGE_LAYER_BEAUTY, x, y);
                        bool eq = memcmp(a, b, 4 * sizeof(float)) == 0;

                        if (x < 64)
                                differ_left += !eq;
                        else
                                differ_right += !eq && a[3] == 1.0f;
                        same += eq;
                }
        }
        printf("other material: left sphere %u pixels differ, right sphere %u differ\n", differ_left, differ_right);
        CHECK(differ_left == 0, "the sphere of material 0 is not whole: %u pixels differ", differ_left);
        CHECK(differ_right > 500, "the sphere of material 1 is cut (%u pixels differ)", differ_right);
        {
                /* centre of the right sphere: its cap */
                const float *px = image_pixel(img, IMAGE_LAYER_BEAUTY, 79, 31); /* x = 1.2 */
                double want[3];

                cap_expect(true, want);
                for (int k = 0; k < 3; k++)
                        CHECK(fabs(px[k] - want[k]) <= 1e-5 * want[k], "right sphere's cap ch %d: %g vs %g", k,
                              (double)px[k], want[k]);
        }
        image_free(ref);
        image_free(img);
        scene_free(s);
}

/* A floor (material 0) under a sphere (material 1) that the clipping
 * removes: lit everywhere as the bare floor is. */
static void test_shadow(void)
{
        struct rmesh floor;
        const float sph[4] = { 0, 0, 1.0f, 0.5f };
        struct scene_spheres_desc sd = { .spheres = sph, .count = 1, .material = 1 };
        struct scene_mesh_desc md;
        struct scene_desc d;
        struct scene *s;
        double want[3], l = sqrt((double)L_DIR[0] * L_DIR[0] + L_DIR[1] * L_DIR[1] + L_DIR[2] * L_DIR[2]);

        rmesh_plane(3.0f, 0.0f, &floor);
        md = (struct scene_mesh_desc){ .positions = floor.pos, .indices = floor.idx, .vertex_count = floor.nv,
                                       .triangle_count = floor.nt, .material = 0 };
        d = (struct scene_desc){ .meshes = &md, .mesh_count = 1, .sphere_sets = &sd, .sphere_set_count = 1 };
        s = make_scene(&d);
        for (int k = 0; k < 3; k++)
                want[k] = E[k] * KD[k] * (L_DIR[2] / l) / M_PI; /* ks lobe checked below: V = +z */
        for (int mode = 0; mode < 5; mode++) {
                struct setup u;
                struct image *img;
                unsigned dark = 0;
                float ref[3] = { 0, 0, 0 };

                setup_init(&u, mode == 4 ? RENDER_INTEGRATOR_PATH : RENDER_INTEGRATOR_DIRECT, 2);
                memset(u.req.ambient, 0, sizeof(u.req.ambient));
                u.req.camera.ortho_height = 4.0f;
                for (int i = 0; i < 2; i++)
                        u.mats[i].ks[0] = u.mats[i].ks[1] = u.mats[i].ks[2] = 0.0f;
                /* 0: no clipping (the shadow is there); 1: z > 0.3 cut for
                 * both materials (one set); 2: the same plane for the sphere
                 * only (per-material sets); 3: a box around the floor, for
                 * both; 4: as 2, path integrator */
                u.plane = (struct render_clip_plane){ .point = { 0, 0, 0.3f }, .normal = { 0, 0, 1 } };
                u.plane.materials[0] = mode == 1 ? 3 : 2;
                u.box = (struct render_clip_box){ .min = { -3, -3, -0.1f }, .max = { 3, 3, 0.2f } };
                u.box.materials[0] = 3;
                if (mode == 1 || mode == 2 || mode == 4) {
                        u.req.clip_planes = &u.plane;
                        u.req.clip_plane_count = 1;
                }
                if (mode == 3)
                        u.req.clip_box = &u.box;
                img = render(s, &u.req);
                for (uint32_t y = 0; y < 64; y++) {
                        for (uint32_t x = 0; x < 64; x++) {
                                const float *px = image_pixel(img, IMAGE_LAYER_BEAUTY, x, y);

                                if (x == 0 && y == 0)
                                        memcpy(ref, px, sizeof(ref));
                                if (fabs(px[0] - want[0]) > 1e-5 * want[0])
                                        dark++;
                        }
                }
                printf("shadow mode %d: %u of 4096 floor pixels not at the lit value %g (corner %g)\n", mode, dark,
                       want[0], (double)ref[0]);
                if (mode == 0)
                        CHECK(dark > 100, "without clipping the sphere shadows the floor (%u pixels)", dark);
                else
                        CHECK(dark == 0, "mode %d: %u floor pixels shadowed by clipped geometry", mode, dark);
                image_free(img);
        }
        scene_free(s);
        rmesh_free(&floor);
}

/* An icosphere with a hole (a cap of triangles removed around +y) cut by
 * z = 0: bounded, finite values everywhere, both integrators. */
static void test_hole(const char *outdir)
{
        struct rmesh m;
        uint32_t kept = 0;
        struct scene *s;

        rmesh_icosphere(3, 1.0f, &m);
        for (uint32_t t = 0; t < m.nt; t++) {
                const uint32_t *tri = m.idx + 3 * t;
                float cy = (m.pos[3 * tri[0] + 1] + m.pos[3 * tri[1] + 1] + m.pos[3 * tri[2] + 1]) / 3;

                if (cy > 0.6f)
                        continue;
                memmove(m.idx + 3 * kept, tri, 3 * sizeof(uint32_t));
                kept++;
        }
        CHECK(kept < m.nt && kept > m.nt / 2, "a hole: %u of %u triangles kept", kept, m.nt);
        m.nt = kept;
        s = mesh_scene(&m);
        for (int integ = 0; integ < 2; integ++) {
                struct setup u;
                struct image *img;
                struct render_report rep;
                struct core_error err;
                double mx = 0, bound = 0;
                unsigned bad = 0, caps = 0;
                struct light_desc env = { .type = LIGHT_ENVIRONMENT, .color = { 0.2f, 0.2f, 0.2f }, .intensity = 1,
                                          .casts_shadows = true };
                struct light_desc ls[2];

                setup_init(&u, (enum render_integrator)integ, 1);
                ls[0] = u.light;
                ls[1] = env;
                u.req.lights = ls;
                u.req.light_count = 2;
                u.req.camera.eye[0] = 0.5f;
                u.req.camera.eye[1] = 3.0f; /* looking into the hole and at the cut */
                u.req.spp = 4;
                u.req.max_depth = 4;
                u.req.clip_planes = &u.plane;
                u.req.clip_plane_count = 1;
                REQUIRE(render_run(s, &u.req, NULL, &img, &rep, &err) == 0, "render: %s", err.msg);
                CHECK(rep.nonfinite_samples == 0, "hole %d: %llu non-finite samples", integ,
                      (unsigned long long)rep.nonfinite_samples);
                /* Bound: ambient + direct light + the environment on a white
                 * surface, generously (energy conservation: kd + ks <= 1). */
                for (int k = 0; k < 3; k++)
                        bound = fmax(bound, AMB[k] + E[k] + 0.2 * 2);
                for (uint32_t y = 0; y < 64; y++) {
                        for (uint32_t x = 0; x < 64; x++) {
                                const float *px = image_pixel(img, IMAGE_LAYER_BEAUTY, x, y);
                                const float *nn = image_pixel(img, IMAGE_LAYER_NORMAL, x, y);

                                for (int k = 0; k < 4; k++) {
                                        if (!isfinite(px[k]) || px[k] < 0 || px[k] > bound)
                                                bad++;
                                        mx = fmax(mx, px[k]);
                                }
                                caps += px[3] == 1.0f && fabsf(nn[2]) > 0.999f;
                        }
                }
                printf("hole %s: max %g (bound %g), %u bad values, %u cap-facing pixels\n",
                       render_integrator_name(u.req.integrator), mx, bound, bad, caps);
                CHECK(bad == 0, "hole %d: %u values not finite or out of [0, %g]", integ, bad, bound);
                CHECK(caps > 50, "hole %d: the cut is capped (%u)", integ, caps);
                if (outdir && integ == 1) {
                        struct exr_write_options o;
                        char path[512];

                        exr_write_options_default(&o);
                        o.pixel = EXR_OUT_FLOAT;
                        snprintf(path, sizeof(path), "%s/clip_hole.exr", outdir);
                        REQUIRE(exr_write_path_atomic(img, &o, path, &err) == 0, "exr: %s", err.msg);
                }
                image_free(img);
        }
        scene_free(s);
        rmesh_free(&m);
}

static void expect_error(const struct scene *s, const struct render_request *req, int code, const char *needle)
{
        struct image *img = NULL;
        struct core_error err = { 0 };
        int r = render_run(s, req, NULL, &img, NULL, &err);

        CHECK(r == code && strstr(err.msg, needle), "want %d \"%s\", got %d \"%s\"", code, needle, r, err.msg);
        CHECK(img == NULL, "no image on error");
        image_free(img);
}

static void test_bad_input(void)
{
        const float sph[4] = { 0, 0, 0, 1 };
        const uint32_t m0 = 0;
        struct scene *s = sphere_scene(1, sph, &m0);
        struct render_clip_plane planes[7];
        struct setup u;

        setup_init(&u, RENDER_INTEGRATOR_DIRECT, 1);
        for (int i = 0; i < 7; i++)
                planes[i] = u.plane;
        u.req.clip_planes = planes;
        u.req.clip_plane_count = 7;
        expect_error(s, &u.req, -E2BIG, "clip_planes: 7 exceed max_clip_planes 6");
        u.req.clip_plane_count = 3;
        u.req.limits.max_clip_planes = 2;
        expect_error(s, &u.req, -E2BIG, "clip_planes: 3 exceed max_clip_planes 2");
        u.req.limits.max_clip_planes = 6;
        planes[1].normal[0] = planes[1].normal[1] = planes[1].normal[2] = 0;
        expect_error(s, &u.req, -EINVAL, "clip_planes[1].normal: zero length");
        planes[1].normal[2] = NAN;
        expect_error(s, &u.req, -EINVAL, "clip_planes[1].normal: not finite");
        planes[1] = u.plane;
        planes[2].materials[0] = 1u << 3;
        expect_error(s, &u.req, -EINVAL, "clip_planes[2].materials: slot 3 but 1 materials");
        planes[2].materials[0] = 0;
        expect_error(s, &u.req, -EINVAL, "clip_planes[2].materials: names no material");
        planes[2] = u.plane;
        u.req.clip_plane_count = 0;
        u.box = (struct render_clip_box){ .min = { -1, 2, -1 }, .max = { 1, 1, 1 } };
        u.box.materials[0] = 1;
        u.req.clip_box = &u.box;
        expect_error(s, &u.req, -EINVAL, "clip_box.min[1]: 2 > clip_box.max[1] 1");
        u.box.min[1] = -1;
        u.caps[1] = 1.5f;
        expect_error(s, &u.req, -EINVAL, "materials[0].cap_color[1]: must be in [0, 1], got 1.5");
        u.caps[1] = NAN;
        expect_error(s, &u.req, -EINVAL, "materials[0].cap_color[1]");
        scene_free(s);
}

/* --- per-material clip variants (scene_priv.h scene_clip_variant) ----------------------- */

/* Two meshes facing the camera (+z): material 0 at z = 0, cut by the
 * plane x > 0.1; material 1 at z = -0.5, cut by a box that keeps
 * |x|, |y| <= 0.6. Each mesh has one triangle wholly on the removed side
 * (A, D), one straddling its cut (B, E) and one wholly kept (C, F). */
static const float VAR_TRI[2][3][3][2] = {
        { { { 0.3f, 0.3f }, { 1.1f, 0.3f }, { 0.7f, 1.0f } },      /* A: x >= 0.3, removed */
          { { -0.4f, -0.3f }, { 0.6f, -0.3f }, { 0.1f, 0.25f } },  /* B: straddles x = 0.1 */
          { { -1.1f, 0.3f }, { -0.3f, 0.3f }, { -0.7f, 1.0f } } }, /* C: x <= -0.3, kept */
        { { { -1.1f, -1.15f }, { -0.7f, -1.15f }, { -0.9f, -0.7f } }, /* D: x < -0.6, removed */
          { { 0.2f, -1.1f }, { 0.9f, -1.1f }, { 0.55f, -0.45f } },    /* E: straddles y = -0.6, x = 0.6 */
          { { -0.5f, -0.5f }, { -0.1f, -0.5f }, { -0.3f, -0.1f } } }, /* F: inside, kept */
};
static const float VAR_Z[2] = { 0.0f, -0.5f };

static bool var_kept(unsigned m, double x, double y, double margin)
{
        if (m == 0)
                return x < 0.1 - margin;
        return fabs(x) < 0.6 - margin && fabs(y) < 0.6 - margin;
}

static bool var_removed(unsigned m, double x, double y, double margin)
{
        if (m == 0)
                return x > 0.1 + margin;
        return fabs(x) > 0.6 + margin || fabs(y) > 0.6 + margin;
}

/* Signed distances of (x, y) to the three edges of a counter-clockwise
 * triangle (positive inside). */
static double tri_inside(const float t[3][2], double x, double y)
{
        double dmin = INFINITY;

        for (int k = 0; k < 3; k++) {
                const float *a = t[k], *b = t[(k + 1) % 3];
                double ex = b[0] - a[0], ey = b[1] - a[1], len = sqrt(ex * ex + ey * ey);
                double dist = (ex * (y - a[1]) - ey * (x - a[0])) / len;

                dmin = fmin(dmin, dist);
        }
        return dmin;
}

static void test_variant(void)
{
        float pos[2][9 * 3];
        uint32_t idx[9] = { 0, 1, 2, 3, 4, 5, 6, 7, 8 };
        struct scene_mesh_desc md[2];
        struct scene_desc d = { .meshes = md, .mesh_count = 2 };
        struct scene *s, *v, *v2, *v3;
        struct core_error err;
        /* the same cuts as the request below, written as half-spaces here */
        const float n[7][3] = { { 1, 0, 0 }, { -1, 0, 0 }, { 1, 0, 0 }, { 0, -1, 0 }, { 0, 1, 0 }, { 0, 0, -1 }, { 0, 0, 1 } };
        const float dd[7] = { 0.1f, 0.6f, 0.6f, 0.6f, 0.6f, 1.0f, 1.0f };
        uint16_t mask[RENDER_MAX_MATERIALS] = { 0x1, 0x7e };
        struct setup u;
        struct image *img[4];
        unsigned covered = 0, empty = 0;

        for (unsigned m = 0; m < 2; m++) {
                for (unsigned t = 0; t < 3; t++)
                        for (unsigned k = 0; k < 3; k++) {
                                pos[m][9 * t + 3 * k + 0] = VAR_TRI[m][t][k][0];
                                pos[m][9 * t + 3 * k + 1] = VAR_TRI[m][t][k][1];
                                pos[m][9 * t + 3 * k + 2] = VAR_Z[m];
                        }
                md[m] = (struct scene_mesh_desc){ .positions = pos[m], .indices = idx, .vertex_count = 9,
                                                  .triangle_count = 3, .material = m };
        }
        s = make_scene(&d);

        /* The variant: A and D out of the BVH, B C E F in it with their
         * own geometry and primitive IDs. */
        REQUIRE(scene_clip_variant(s, 7, n, dd, mask, SCENE_VARIANT_EAGER, 1, &v, &err) == 0, "variant: %s", err.msg);
        CHECK(v->variant_culled == 2 && v->variant_kept == 4, "variant: %llu culled, %llu kept (want 2, 4)",
              (unsigned long long)v->variant_culled, (unsigned long long)v->variant_kept);
        for (unsigned m = 0; m < 2; m++) {
                for (unsigned t = 0; t < 3; t++) {
                        struct RTCIntersectContext ic;
                        struct RTCRayHit rh;
                        bool culled = t == 0;

                        memset(&rh, 0, sizeof(rh));
                        rh.ray.org_x = (VAR_TRI[m][t][0][0] + VAR_TRI[m][t][1][0] + VAR_TRI[m][t][2][0]) / 3.0f;
                        rh.ray.org_y = (VAR_TRI[m][t][0][1] + VAR_TRI[m][t][1][1] + VAR_TRI[m][t][2][1]) / 3.0f;
                        rh.ray.org_z = 5.0f;
                        rh.ray.dir_z = -1.0f;
                        rh.ray.tfar = INFINITY;
                        rh.ray.mask = 0xffffffffu;
                        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
                        rtcInitIntersectContext(&ic);
                        rtcIntersect1(v->rtc, &ic, &rh);
                        if (culled)
                                CHECK(rh.hit.geomID == RTC_INVALID_GEOMETRY_ID, "variant: triangle %u of mesh %u still hit",
                                      t, m);
                        else
                                CHECK(rh.hit.geomID == m && rh.hit.primID == t,
                                      "variant: triangle %u of mesh %u: hit geom %u prim %u", t, m, rh.hit.geomID,
                                      rh.hit.primID);
                }
        }
        /* cached per clip state: the same key gives the same variant, another key a new one */
        REQUIRE(scene_clip_variant(s, 7, n, dd, mask, SCENE_VARIANT_LAZY, 1, &v2, &err) == 0, "variant: %s", err.msg);
        CHECK(v2 == v, "variant: not reused for the same clip state");
        mask[1] = 0;
        REQUIRE(scene_clip_variant(s, 7, n, dd, mask, SCENE_VARIANT_EAGER, 1, &v3, &err) == 0, "variant: %s", err.msg);
        CHECK(v3 != v && v3->variant_culled == 1 && v3->variant_kept == 5, "variant of another state: %llu culled",
              (unsigned long long)v3->variant_culled);
        /* the scene holds the last variant only, and counts its bytes */
        CHECK(scene_extra_bytes(s) == v3->stats.memory_bytes && v3->stats.memory_bytes > sizeof(struct scene) &&
                      v3->stats.memory_bytes < (16u << 20),
              "variant: scene's extra bytes %llu, the variant's %llu", (unsigned long long)scene_extra_bytes(s),
              (unsigned long long)v3->stats.memory_bytes);
        scene_free(v);
        scene_free(v2);
        scene_free(v3);
        /* not eager (renders): built on a state's second request */
        mask[0] = 0;
        mask[1] = 0x7e;
        REQUIRE(scene_clip_variant(s, 7, n, dd, mask, SCENE_VARIANT_LAZY, 1, &v, &err) == 0, "variant: %s", err.msg);
        CHECK(v == NULL, "variant: built on a state's first request");
        REQUIRE(scene_clip_variant(s, 7, n, dd, mask, SCENE_VARIANT_LAZY, 1, &v, &err) == 0, "variant: %s", err.msg);
        CHECK(v && v->variant_culled == 1 && v->variant_kept == 5, "variant: not built on the second request");
        scene_free(v);
        /* after = 3: built on the 4th request of a state; a request of
         * another state in between starts its count again */
        mask[1] = 0x3e;
        for (unsigned k = 0; k < 6; k++) {
                const bool other = k == 1, want = k == 5;

                mask[0] = other ? 0x1 : 0;
                REQUIRE(scene_clip_variant(s, 7, n, dd, mask, SCENE_VARIANT_LAZY, 3, &v, &err) == 0, "variant: %s",
                        err.msg);
                CHECK((v != NULL) == want, "variant, after 3, request %u: %s", k, v ? "built" : "not built");
                scene_free(v);
        }
        mask[0] = 0x1;
        mask[1] = 0x7e;

        /* Rendered with the same cuts as a request (plane on material 0,
         * box on material 1): a pixel is covered exactly where its centre
         * lies in a triangle at a point its material keeps (formed here in
         * double); pixels within 0.02 of an edge or a cut are not judged.
         * The first render of this state traces the full scene (its hits
         * rejected per hit), the later ones its variant: the first (1
         * thread, tiles of 16) and the second (2 threads, tiles of 8) give
         * the same bits. Then single rays and path on the variant. */
        setup_init(&u, RENDER_INTEGRATOR_DIRECT, 2);
        u.plane = (struct render_clip_plane){ .point = { 0.1f, 0, 0 }, .normal = { 3, 0, 0 } };
        u.plane.materials[0] = 1;
        u.box = (struct render_clip_box){ .min = { -0.6f, -0.6f, -1 }, .max = { 0.6f, 0.6f, 1 } };
        u.box.materials[0] = 2;
        u.req.clip_planes = &u.plane;
        u.req.clip_plane_count = 1;
        u.req.clip_box = &u.box;
        u.req.threads = 1;
        {
                struct render_report rep;
                /* a third mesh, material 2, its own plane (x > 10, cutting
                 * nothing), outside the view and behind the others: three
                 * masks, three sub-scenes */
                static const float far_pos[9] = { 3.0f, 0, -5.0f, 3.5f, 0, -5.0f, 3.2f, 0.5f, -5.0f };
                static const uint32_t far_idx[3] = { 0, 1, 2 };
                struct scene_mesh_desc md3[3] = { md[0], md[1],
                                                  { .positions = far_pos, .indices = far_idx, .vertex_count = 3,
                                                    .triangle_count = 1, .material = 2 } };
                struct scene_desc d3 = { .meshes = md3, .mesh_count = 3 };
                struct scene *s3 = make_scene(&d3);
                struct render_clip_plane planes[2] = { u.plane, { .point = { 10, 0, 0 }, .normal = { 1, 0, 0 } } };

                /* the state's first render: single rays on the full scene */
                u.req.no_packets = true;
                REQUIRE(render_run(s, &u.req, NULL, &img[2], &rep, &err) == 0, "render: %s", err.msg);
                CHECK(!strstr(rep.plan_text, "clip variant") && !strstr(rep.plan_text, "sub-scenes"),
                      "variant: single rays, first render:\n%s", rep.plan_text);
                u.req.no_packets = false;
                /* packets: the 2 material sub-scenes (CLIP_SUBS_ALONE), no
                 * variant on any render, the same bits at 1 and 2 threads */
                REQUIRE(render_run(s, &u.req, NULL, &img[0], &rep, &err) == 0, "render: %s", err.msg);
                CHECK(!strstr(rep.plan_text, "clip variant") &&
                      strstr(rep.plan_text, "per-material sets through 2 material sub-scenes"),
                      "variant: used on the state's second render:\n%s", rep.plan_text);
                u.req.threads = 2;
                u.req.tile_size = 8;
                for (unsigned k = 3; k <= CLIP_VARIANT_SUBS_RENDER + 1; k++) {
                        REQUIRE(render_run(s, &u.req, NULL, &img[1], &rep, &err) == 0, "render: %s", err.msg);
                        CHECK(!strstr(rep.plan_text, "clip variant") && strstr(rep.plan_text, "2 material sub-scenes"),
                              "variant: 2 sub-scenes, the state's render %u:\n%s", k, rep.plan_text);
                        CHECK(memcmp(img[0]->layers[IMAGE_LAYER_BEAUTY], img[1]->layers[IMAGE_LAYER_BEAUTY],
                                     4 * sizeof(float) * 64 * 64) == 0,
                              "variant: sub-scenes, 1 and 2 threads differ");
                        image_free(img[1]);
                }
                /* three sub-scenes: the variant from the state's 8th
                 * render on (CLIP_VARIANT_SUBS_RENDER) */
                planes[1].materials[0] = 4;
                u.mats[2] = u.mats[0];
                memcpy(u.caps + 6, CAP, sizeof(CAP));
                u.req.material_count = 3;
                u.req.clip_planes = planes;
                u.req.clip_plane_count = 2;
                for (unsigned k = 1; k <= CLIP_VARIANT_SUBS_RENDER; k++) {
                        REQUIRE(render_run(s3, &u.req, NULL, &img[1], &rep, &err) == 0, "render: %s", err.msg);
                        if (k == CLIP_VARIANT_SUBS_RENDER)
                                break;
                        CHECK(!strstr(rep.plan_text, "clip variant") && strstr(rep.plan_text, "3 material sub-scenes"),
                              "variant: 3 sub-scenes, the state's render %u:\n%s", k, rep.plan_text);
                        CHECK(memcmp(img[0]->layers[IMAGE_LAYER_BEAUTY], img[1]->layers[IMAGE_LAYER_BEAUTY],
                                     4 * sizeof(float) * 64 * 64) == 0,
                              "variant: 2 and 3 sub-scenes differ");
                        image_free(img[1]);
                }
                CHECK(strstr(rep.plan_text, "clip variant: 2 of 7 triangles culled") && !strstr(rep.plan_text, "sub-scenes"),
                      "variant: not used on the state's render %u:\n%s", CLIP_VARIANT_SUBS_RENDER, rep.plan_text);
                /* What the renders built is charged to the scene (the
                 * daemon's cache counts it): its 3 sub-scenes and the
                 * variant, each measured when built; released, none is
                 * left and the next render builds what it needs again,
                 * with the same bits. */
                {
                        uint64_t extra = scene_extra_bytes(s3);
                        struct image *again;

                        CHECK(extra > 2 * sizeof(struct scene) && extra < (16u << 20),
                              "variant: extra bytes %llu after sub-scenes and a variant", (unsigned long long)extra);
                        CHECK(scene_release_extras(s3) == extra && scene_extra_bytes(s3) == 0,
                              "variant: released %llu bytes, %llu left", (unsigned long long)extra,
                              (unsigned long long)scene_extra_bytes(s3));
                        REQUIRE(render_run(s3, &u.req, NULL, &again, &rep, &err) == 0, "render: %s", err.msg);
                        /* (the state was rendered 8 times: its variant) */
                        CHECK(strstr(rep.plan_text, "clip variant: 2 of 7") && scene_extra_bytes(s3) > 0,
                              "variant: after the release, the variant not built again (%llu bytes):\n%s",
                              (unsigned long long)scene_extra_bytes(s3), rep.plan_text);
                        CHECK(memcmp(img[1]->layers[IMAGE_LAYER_BEAUTY], again->layers[IMAGE_LAYER_BEAUTY],
                                     4 * sizeof(float) * 64 * 64) == 0,
                              "variant: sub-scenes built again after the release give other bits");
                        image_free(again);
                }
                u.req.integrator = RENDER_INTEGRATOR_PATH;
                img[3] = render(s3, &u.req);
                scene_free(s3);
        }

        CHECK(memcmp(img[0]->layers[IMAGE_LAYER_BEAUTY], img[1]->layers[IMAGE_LAYER_BEAUTY],
                     4 * sizeof(float) * 64 * 64) == 0,
              "variant: the sub-scenes (1 thread) and the variant (2 threads) differ");
        for (int y = 0; y < 64; y++) {
                for (int x = 0; x < 64; x++) {
                        double sx, sy, want_z = NAN;
                        bool judge = true;

                        film(x, y, &sx, &sy);
                        for (unsigned m = 0; m < 2 && judge; m++) {
                                for (unsigned t = 0; t < 3 && judge; t++) {
                                        double in = tri_inside(VAR_TRI[m][t], sx, sy);

                                        if (fabs(in) < 0.02)
                                                judge = false;
                                        else if (in > 0 && !var_kept(m, sx, sy, 0.02) && !var_removed(m, sx, sy, 0.02))
                                                judge = false;
                                        else if (in > 0 && var_kept(m, sx, sy, 0.02) && isnan(want_z))
                                                want_z = 5.0 - VAR_Z[m];
                                }
                        }
                        if (!judge)
                                continue;
                        covered += !isnan(want_z);
                        empty += isnan(want_z);
                        for (unsigned i = 0; i < 4; i++) {
                                const float *px = image_pixel(img[i], IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                const float *z = image_pixel(img[i], IMAGE_LAYER_DEPTH, (uint32_t)x, (uint32_t)y);

                                CHECK(px[3] == (isnan(want_z) ? 0.0f : 1.0f), "variant img %u (%d, %d): alpha %g, want %s", i,
                                      x, y, (double)px[3], isnan(want_z) ? "0" : "1");
                                if (!isnan(want_z))
                                        CHECK(fabs(z[0] - want_z) < 1e-5, "variant img %u (%d, %d): depth %g, want %g", i, x,
                                              y, (double)z[0], want_z);
                        }
                }
        }
        printf("variant: %u covered and %u empty pixels judged\n", covered, empty);
        CHECK(covered > 200 && empty > 1500, "variant: %u covered, %u empty pixels judged", covered, empty);
        for (unsigned i = 0; i < 4; i++)
                image_free(img[i]);
        scene_free(s);
}

/* A render with a time budget builds a clip variant only when
 * CLIP_VARIANT_BUILD_S_PER_PRIM per primitive is at most a tenth of the
 * budget (render_clip.h): a 20480-triangle icosphere (material 0, cut by
 * a plane) beside a quad (material 1): 41 ms estimated, so a 0.3 s
 * budget never builds; an unbudgeted render of the same state does, and
 * a budgeted one then uses the cached variant. The images are the same
 * bits every time. */
static void test_variant_budget(void)
{
        struct rmesh ico;
        float quad[12] = { 1.2f, -0.5f, 0, 2.2f, -0.5f, 0, 2.2f, 0.5f, 0, 1.2f, 0.5f, 0 };
        uint32_t qidx[6] = { 0, 1, 2, 0, 2, 3 };
        struct scene_mesh_desc md[2];
        struct scene_desc d = { .meshes = md, .mesh_count = 2 };
        struct scene *s;
        struct setup u;
        struct image *ref = NULL;
        struct core_error err;
        static const struct {
                double budget;
                bool variant;
        } step[4] = { { 0.3, false }, { 0.3, false }, { 0, true }, { 0.3, true } };

        rmesh_icosphere(5, 1.0f, &ico);
        md[0] = (struct scene_mesh_desc){ .positions = ico.pos, .indices = ico.idx, .vertex_count = ico.nv,
                                          .triangle_count = ico.nt, .material = 0 };
        md[1] = (struct scene_mesh_desc){ .positions = quad, .indices = qidx, .vertex_count = 4, .triangle_count = 2,
                                          .material = 1 };
        s = make_scene(&d);
        setup_init(&u, RENDER_INTEGRATOR_DIRECT, 2);
        u.req.camera.ortho_height = 5.0f;
        u.req.no_packets = true; /* no sub-scenes: a variant from a state's 2nd render on */
        u.req.clip_planes = &u.plane; /* z > 0 on material 0 only: per-material sets */
        u.req.clip_plane_count = 1;
        for (unsigned k = 0; k < 4; k++) {
                struct render_report rep;
                struct image *img = NULL;

                u.req.limits.max_time_budget_s = step[k].budget;
                REQUIRE(render_run(s, &u.req, NULL, &img, &rep, &err) == 0, "render %u: %s", k, err.msg);
                CHECK((strstr(rep.plan_text, "clip variant:") != NULL) == step[k].variant,
                      "budget %g, render %u: clip variant %s, want %s", step[k].budget, k,
                      strstr(rep.plan_text, "clip variant:") ? "used" : "not used", step[k].variant ? "used" : "not");
                if (!ref) {
                        ref = img;
                        continue;
                }
                CHECK(memcmp(ref->layers[IMAGE_LAYER_BEAUTY], img->layers[IMAGE_LAYER_BEAUTY],
                             4 * sizeof(float) * 64 * 64) == 0,
                      "budget %g, render %u: other bits than the first render", step[k].budget, k);
                image_free(img);
        }
        /* Packets (the material sub-scenes, whose build is about one of
         * the scene's BVH): the same rule for them: with the budget the
         * full scene (its filtered query), unbudgeted they are built,
         * budgeted again used; the same bits each time. */
        image_free(ref);
        ref = NULL;
        u.req.no_packets = false;
        for (unsigned k = 0; k < 3; k++) {
                static const double budget[3] = { 0.3, 0, 0.3 };
                struct render_report rep;
                struct image *img = NULL;

                u.req.limits.max_time_budget_s = budget[k];
                REQUIRE(render_run(s, &u.req, NULL, &img, &rep, &err) == 0, "render %u: %s", k, err.msg);
                CHECK((strstr(rep.plan_text, "sub-scenes") != NULL) == (k > 0), "budget %g, packets %u: sub-scenes %s",
                      budget[k], k, strstr(rep.plan_text, "sub-scenes") ? "used" : "not used");
                if (!ref) {
                        ref = img;
                        continue;
                }
                CHECK(memcmp(ref->layers[IMAGE_LAYER_BEAUTY], img->layers[IMAGE_LAYER_BEAUTY],
                             4 * sizeof(float) * 64 * 64) == 0,
                      "budget %g, packets %u: other bits than the full scene's", budget[k], k);
                image_free(img);
        }
        image_free(ref);
        scene_free(s);
        rmesh_free(&ico);
}

/* clip_interval_wide, clip_wide_ranges16 (SSE and AVX-512) and
 * clip_rays16: against clip_kept itself, the per-hit test that decides
 * what is kept. Random rays and half-spaces (seeded), and for each
 * half-space the distances around its crossing t0 = -s0 / dn (formed
 * in double here) within +-128 ulps, where rounding decides: every t
 * that clip_kept keeps lies in the widened interval [lo, hi] (also for
 * a box, six half-spaces at once). clip_rays16 gives clip_ray_init's
 * bits. With the widening taken out (tried: hi = t0, lo = t0 as
 * clip_interval rounds them) this fails. */
static void test_wide_interval(void)
{
        uint64_t seed = 0x9e3779b97f4a7c15ull;
        unsigned judged = 0, kept_edge = 0;

        for (unsigned trial = 0; trial < 200; trial++) {
                struct clip_set cs;
                float org[3][16], dir[3][16], s0[CLIP_MAX][16], dn[CLIP_MAX][16], lo[16], hi[16], tnear[16];
                const float *const o[3] = { org[0], org[1], org[2] }, *const w[3] = { dir[0], dir[1], dir[2] };
                int valid[16];
                uint16_t mask;

                memset(&cs, 0, sizeof(cs));
                cs.count = 7;
                for (uint32_t p = 0; p < cs.count; p++) {
                        double nn[3], len = 0;

                        for (unsigned k = 0; k < 3; k++) {
                                seed = seed * 6364136223846793005ull + 1442695040888963407ull;
                                nn[k] = (double)(seed >> 11) * 0x1p-53 * 2.0 - 1.0;
                                /* some axis-aligned ones, as a box's */
                                if (p >= 1 && k != (p - 1) / 2)
                                        nn[k] = trial % 2 ? 0.0 : nn[k];
                                len += nn[k] * nn[k];
                        }
                        len = sqrt(len);
                        for (unsigned k = 0; k < 3; k++)
                                cs.n[p][k] = (float)(nn[k] / len);
                        seed = seed * 6364136223846793005ull + 1442695040888963407ull;
                        cs.d[p] = (float)(((double)(seed >> 11) * 0x1p-53 - 0.5) * 4.0);
                }
                mask = trial % 3 == 0 ? 0x1 : trial % 3 == 1 ? 0x7e : 0x7f;
                for (unsigned i = 0; i < 16; i++) {
                        double dd[3], len = 0;

                        for (unsigned k = 0; k < 3; k++) {
                                seed = seed * 6364136223846793005ull + 1442695040888963407ull;
                                org[k][i] = (float)(((double)(seed >> 11) * 0x1p-53 - 0.5) * 20.0);
                                seed = seed * 6364136223846793005ull + 1442695040888963407ull;
                                dd[k] = (double)(seed >> 11) * 0x1p-53 * 2.0 - 1.0;
                                len += dd[k] * dd[k];
                        }
                        for (unsigned k = 0; k < 3; k++)
                                dir[k][i] = (float)(dd[k] / sqrt(len));
                        tnear[i] = 0.0f;
                        valid[i] = -1;
                }
                for (unsigned impl = 0; impl < 3; impl++) {
                        if (impl == 2 && !__builtin_cpu_supports("avx512f"))
                                continue;
                        if (impl == 2) {
                                clip_rays16_avx512(&cs, o, w, s0, dn);
                                (void)clip_wide_ranges16_avx512((const float(*)[16])s0, (const float(*)[16])dn, mask,
                                                                tnear, valid, lo, hi);
                        } else {
                                clip_rays16(&cs, o, w, s0, dn);
                                (void)clip_wide_ranges16((const float(*)[16])s0, (const float(*)[16])dn, mask, tnear,
                                                         valid, lo, hi);
                        }
                        for (unsigned i = 0; i < 16; i++) {
                                const float oi[3] = { org[0][i], org[1][i], org[2][i] };
                                const float wi[3] = { dir[0][i], dir[1][i], dir[2][i] };
                                struct clip_ray cr;
                                float slo, shi;

                                clip_ray_init(&cs, oi, wi, &cr);
                                for (uint32_t p = 0; p < cs.count; p++)
                                        CHECK(memcmp(&cr.s0[p], &s0[p][i], 4) == 0 && memcmp(&cr.dn[p], &dn[p][i], 4) == 0,
                                              "clip_rays16 (impl %u) lane %u half-space %u: not clip_ray_init's bits", impl,
                                              i, p);
                                if (impl == 0) {
                                        clip_interval_wide(&cr, mask, &slo, &shi);
                                        slo = slo > 0.0f ? slo : 0.0f;
                                } else {
                                        slo = lo[i];
                                        shi = hi[i];
                                }
                                for (uint32_t p = 0; p < cs.count; p++) {
                                        double t0;

                                        if (!(mask >> p & 1u) || cr.dn[p] == 0.0f)
                                                continue;
                                        t0 = -(double)cr.s0[p] / (double)cr.dn[p];
                                        if (!(t0 > 0.0))
                                                continue;
                                        float tdown = (float)t0, tup = (float)t0;

                                        for (int k = 0; k < 2 * 129; k++) {
                                                float t;

                                                /* k even: 0, -1, -2 ... ulps from t0; odd: +1, +2 ... */
                                                if (k % 2 == 0) {
                                                        t = tdown;
                                                        tdown = nextafterf(tdown, 0.0f);
                                                } else {
                                                        tup = nextafterf(tup, INFINITY);
                                                        t = tup;
                                                }
                                                judged++;
                                                if (!clip_kept(&cr, mask, t))
                                                        continue;
                                                kept_edge++;
                                                CHECK(t >= slo && t <= shi,
                                                      "impl %u, trial %u lane %u: kept t %.9g outside [%.9g, %.9g]", impl,
                                                      trial, i, (double)t, (double)slo, (double)shi);
                                        }
                                }
                        }
                }
        }
        printf("wide interval: %u distances judged, %u kept\n", judged, kept_edge);
        CHECK(kept_edge > 1000, "wide interval: only %u kept distances judged", kept_edge);
}

/* Per-material sets with a pinhole camera (the sub-scenes' film
 * rectangles, render_clip.c clip_subscenes): sphere A (material 0, cut
 * above y = 0.1 by the box), sphere B (material 1, cut by the plane
 * z > 0), and sphere C (material 0) beside the eye, its bounds partly
 * behind it (the whole film). A pixel is covered exactly where its ray
 * (formed here in double) meets a sphere at a point its material keeps,
 * and where the first such point is a front one, its depth is that
 * distance; pixels within a margin of a silhouette or a cut are not
 * judged. Packets (sub-scenes) and single rays (full scene), 1 and 2
 * threads; then with 17 materials the same image bits, through 3
 * sub-scenes (15 of them share a mask) and, with 17 masks (more groups
 * than SCENE_SUBSCENES_MAX), the full scene. */
static void test_subscenes_pinhole(void)
{
        static const double C[3][4] = { { -0.6, 0.0, 0.0, 0.5 }, { 0.7, 0.2, 0.0, 0.6 }, { 1.2, -0.3, 4.4, 0.5 } };
        static const uint32_t M[3] = { 0, 1, 0 };
        float sph[3][4];
        struct scene_spheres_desc sd[18];
        struct scene_desc d = { .sphere_sets = sd, .sphere_set_count = 3 };
        struct scene *s, *s17;
        struct setup u;
        struct image *img[3];
        struct render_report rep;
        struct core_error err;
        struct brdf_params mats17[17];
        float caps17[51];
        const float far_sph[4] = { 0, 0, -50, 0.1f };
        unsigned covered = 0, judged = 0;
        double fw[3] = { 0, 0, -1 }, rt[3] = { 1, 0, 0 }, up[3] = { 0, 1, 0 };
        const double th = tan(0.5 * 30.0 * M_PI / 180.0);

        for (unsigned i = 0; i < 3; i++) {
                for (unsigned k = 0; k < 4; k++)
                        sph[i][k] = (float)C[i][k];
                sd[i] = (struct scene_spheres_desc){ .spheres = sph[i], .count = 1, .material = M[i] };
        }
        s = make_scene(&d);
        setup_init(&u, RENDER_INTEGRATOR_DIRECT, 2);
        u.req.camera = (struct camera_desc){ .projection = CAMERA_PINHOLE, .eye = { 0, 0, 5 }, .target = { 0, 0, 0 },
                                             .up = { 0, 1, 0 }, .fov_y_deg = 30.0f, .width = 64, .height = 64 };
        u.plane.materials[0] = 2; /* z > 0 on material 1 */
        u.box = (struct render_clip_box){ .min = { -10, -10, -10 }, .max = { 10, 0.1f, 10 } };
        u.box.materials[0] = 1; /* y > 0.1 on material 0 */
        u.req.clip_planes = &u.plane;
        u.req.clip_plane_count = 1;
        u.req.clip_box = &u.box;
        u.req.threads = 1;
        REQUIRE(render_run(s, &u.req, NULL, &img[0], &rep, &err) == 0, "render: %s", err.msg);
        CHECK(strstr(rep.plan_text, "through 2 material sub-scenes") != NULL, "pinhole: no sub-scenes:\n%s", rep.plan_text);
        u.req.threads = 2;
        u.req.clip_box = &u.box; /* (a later render of the same state: still the sub-scenes) */
        img[1] = render(s, &u.req);
        u.req.no_packets = true;
        img[2] = render(s, &u.req);
        u.req.no_packets = false;
        CHECK(memcmp(img[0]->layers[IMAGE_LAYER_BEAUTY], img[1]->layers[IMAGE_LAYER_BEAUTY],
                     4 * sizeof(float) * 64 * 64) == 0,
              "pinhole: sub-scenes, 1 and 2 threads differ");
        for (int y = 0; y < 64; y++) {
                for (int x = 0; x < 64; x++) {
                        double sx = (2.0 * (x + 0.5) / 64 - 1) * th, sy = (1 - 2.0 * (y + 0.5) / 64) * th;
                        double dir[3], len = 0, best = INFINITY;
                        bool judge = true, front = false;

                        for (unsigned k = 0; k < 3; k++) {
                                dir[k] = fw[k] + sx * rt[k] + sy * up[k];
                                len += dir[k] * dir[k];
                        }
                        for (unsigned k = 0; k < 3; k++)
                                dir[k] /= sqrt(len);
                        for (unsigned i = 0; i < 3 && judge; i++) {
                                double oc[3] = { 0 - C[i][0], 0 - C[i][1], 5 - C[i][2] }, b = 0, c = -C[i][3] * C[i][3], disc;

                                for (unsigned k = 0; k < 3; k++) {
                                        b += oc[k] * dir[k];
                                        c += oc[k] * oc[k];
                                }
                                disc = b * b - c;
                                if (fabs(disc) < 2e-3 * C[i][3] * C[i][3]) {
                                        judge = false;
                                        break;
                                }
                                if (disc < 0)
                                        continue;
                                for (int r = 0; r < 2; r++) {
                                        double t = -b + (r ? 1 : -1) * sqrt(disc), p[3], cut;

                                        if (t <= 0)
                                                continue;
                                        for (unsigned k = 0; k < 3; k++)
                                                p[k] = dir[k] * t + (k == 2 ? 5.0 : 0.0);
                                        cut = M[i] == 0 ? p[1] - 0.1 : p[2];
                                        if (fabs(cut) < 0.02) {
                                                judge = false;
                                                break;
                                        }
                                        if (cut < 0 && t < best) {
                                                best = t;
                                                front = r == 0;
                                        }
                                }
                        }
                        if (!judge)
                                continue;
                        judged++;
                        covered += isfinite(best);
                        for (unsigned i = 0; i < 3; i++) {
                                const float *px = image_pixel(img[i], IMAGE_LAYER_BEAUTY, (uint32_t)x, (uint32_t)y);
                                const float *z = image_pixel(img[i], IMAGE_LAYER_DEPTH, (uint32_t)x, (uint32_t)y);

                                CHECK(px[3] == (isfinite(best) ? 1.0f : 0.0f), "pinhole img %u (%d, %d): alpha %g, want %d", i,
                                      x, y, (double)px[3], isfinite(best));
                                if (isfinite(best) && front)
                                        CHECK(fabs(z[0] - best) < 1e-4, "pinhole img %u (%d, %d): depth %g, want %g", i, x, y,
                                              (double)z[0], best);
                        }
                }
        }
        printf("pinhole sub-scenes: %u pixels judged, %u covered\n", judged, covered);
        CHECK(judged > 3500 && covered > 500, "pinhole: %u judged, %u covered", judged, covered);
        /* 17 materials (a far sphere for each of slots 2..16): unclipped,
         * one group with one sub-scene (3 in all), the same bits; then
         * each of them cut by its own subset of four far planes (x > 51
         * .. 54, which cut nothing): 17 masks, more groups than
         * SCENE_SUBSCENES_MAX, so no sub-scenes, the full scene's
         * filtered query, the same bits */
        for (unsigned m = 2; m < 17; m++)
                sd[1 + m] = (struct scene_spheres_desc){ .spheres = far_sph, .count = 1, .material = m };
        d.sphere_set_count = 18;
        s17 = make_scene(&d);
        for (unsigned m = 0; m < 17; m++) {
                mats17[m] = u.mats[m < 2 ? m : 0];
                memcpy(caps17 + 3 * m, CAP, sizeof(CAP));
        }
        u.req.materials = mats17;
        u.req.material_count = 17;
        u.req.cap_colors = caps17;
        for (unsigned pass = 0; pass < 2; pass++) {
                struct render_clip_plane planes[5];
                struct image *i17;

                planes[0] = u.plane;
                for (unsigned k = 1; k < 5; k++) {
                        planes[k] = (struct render_clip_plane){ .point = { 50.0f + (float)k, 0, 0 }, .normal = { 1, 0, 0 } };
                        for (unsigned m = 2; m < 17; m++)
                                if ((m - 1) >> (k - 1) & 1u)
                                        planes[k].materials[0] |= 1ull << m;
                }
                u.req.clip_planes = planes;
                u.req.clip_plane_count = pass ? 5 : 1;
                REQUIRE(render_run(s17, &u.req, NULL, &i17, &rep, &err) == 0, "render: %s", err.msg);
                if (pass)
                        CHECK(strstr(rep.plan_text, "sub-scenes") == NULL, "17 masks: sub-scenes used:\n%s",
                              rep.plan_text);
                else
                        CHECK(strstr(rep.plan_text, "through 3 material sub-scenes") != NULL,
                              "17 materials, 3 masks: not 3 sub-scenes:\n%s", rep.plan_text);
                CHECK(memcmp(img[0]->layers[IMAGE_LAYER_BEAUTY], i17->layers[IMAGE_LAYER_BEAUTY],
                             4 * sizeof(float) * 64 * 64) == 0,
                      "17 materials (%s) and 2 (sub-scenes): other bits", pass ? "full scene" : "3 sub-scenes");
                image_free(i17);
        }
        for (unsigned i = 0; i < 3; i++)
                image_free(img[i]);
        scene_free(s);
        scene_free(s17);
}

int main(int argc, char **argv)
{
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "device: %s", err.msg);
        test_cap_sphere();
        test_no_leak();
        test_other_material();
        test_shadow();
        test_variant();
        test_variant_budget();
        test_wide_interval();
        test_subscenes_pinhole();
        test_hole(argc > 1 ? argv[1] : NULL);
        test_bad_input();
        render_device_free(dev);
        printf("%s (%d failures)\n", rtest_failures ? "FAIL" : "ok", rtest_failures);
        return rtest_failures ? 1 : 0;
}
