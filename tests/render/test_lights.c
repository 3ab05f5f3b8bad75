/* Every light type against an independent expectation, on a plane z = 0
 * seen from above by an orthographic camera (pixel (x, y) -> world point
 * P = ((2(x+.5)/W - 1) h, (1 - 2(y+.5)/H) h, 0), V = N = +z):
 *
 *  spot         closed form: I smoothstep(cos) cos / d^2 (f cos), exact;
 *  environment  direct, diffuse only, no shadows: cosine-sampled light and
 *               a Lambertian lobe give kd * L with zero variance;
 *  rect         direct and path (max_depth 1: light sampling + BRDF
 *               sampling combined by MIS) against a 96x96 midpoint
 *               quadrature over the rectangle in double, within 6x the
 *               measured Monte Carlo error (two seeds, 3x3 pooled), for a diffuse and
 *               a glossy (modified Phong, exact pow) material. */
#include <math.h>
#include <string.h>

#include "brdf.h"
#include "render.h"
#include "rtest.h"
#include "scene.h"

#define RES 24
#define HALF 1.5

static struct render_device *dev;
static struct scene *plane;

static void request(struct render_request *r, const struct light_desc *l, const struct brdf_params *m)
{
        render_request_init(r);
        r->camera = (struct camera_desc){ .projection = CAMERA_ORTHOGRAPHIC, .eye = { 0, 0, 5 }, .up = { 0, 1, 0 },
                                          .ortho_height = 2 * HALF, .width = RES, .height = RES };
        r->lights = l;
        r->light_count = 1;
        r->materials = m;
        r->material_count = 1;
}

static struct image *render(const struct render_request *r)
{
        struct image *img;
        struct core_error err;

        REQUIRE(render_run(plane, r, NULL, &img, NULL, &err) == 0, "%s", err.msg);
        return img;
}

static void pixel_point(int x, int y, double P[3])
{
        P[0] = (2.0 * (x + 0.5) / RES - 1) * HALF;
        P[1] = (1 - 2.0 * (y + 0.5) / RES) * HALF;
        P[2] = 0;
}

static void test_spot(void)
{
        struct light_desc l = { .type = LIGHT_SPOT, .color = { 1, 0.5f, 0.25f }, .intensity = 4, .position = { 0.2f, -0.1f, 1.2f },
                                .direction = { 0, 0, -1 }, .spot_inner_deg = 20, .spot_outer_deg = 35, .casts_shadows = true };
        struct brdf_params m = { BRDF_PHONG, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 10, { 0.7f, 0.7f, 0.7f }, { 0, 0, 0 } };
        struct render_request r;
        struct image *img;
        double ci = cos(20 * M_PI / 180), co = cos(35 * M_PI / 180), maxrel = 0;
        unsigned bad = 0, lit = 0, dark = 0;

        request(&r, &l, &m);
        img = render(&r);
        for (int y = 0; y < RES; y++)
                for (int x = 0; x < RES; x++) {
                        double P[3], d[3], d2, c, t, fall, want;
                        float got = image_pixel(img, IMAGE_LAYER_BEAUTY, x, y)[0];

                        pixel_point(x, y, P);
                        for (int k = 0; k < 3; k++)
                                d[k] = (double)l.position[k] - P[k];
                        d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                        c = d[2] / sqrt(d2); /* angle to the spot axis (0,0,-1) = angle to +z here */
                        t = (c - co) / (ci - co);
                        fall = c <= co ? 0 : c >= ci ? 1 : t * t * (3 - 2 * t);
                        want = 4.0 * fall * c / d2 * 0.7 / M_PI;
                        lit += want > 0;
                        dark += want == 0;
                        if (want > 0.01)
                                maxrel = fmax(maxrel, fabs(got - want) / want);
                        if (fabs(got - want) > 1e-4 * want + 1e-6 && bad++ < 3)
                                fprintf(stderr, "  spot (%d,%d): %.7g vs %.7g\n", x, y, (double)got, want);
                }
        printf("spot: %u lit, %u dark pixels, max rel err %.3g\n", lit, dark, maxrel);
        CHECK(bad == 0 && lit > 50 && dark > 50, "spot closed form (%u bad)", bad);
        image_free(img);
}

static void test_environment(void)
{
        struct light_desc l = { .type = LIGHT_ENVIRONMENT, .color = { 0.5f, 1, 2 }, .intensity = 1.5f };
        struct brdf_params m = { BRDF_PHONG, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 10, { 0.8f, 0.6f, 0.4f }, { 0, 0, 0 } };
        struct render_request r;
        struct image *img;
        unsigned bad = 0;

        request(&r, &l, &m);
        r.spp = 3;
        img = render(&r);
        for (size_t i = 0; i < (size_t)RES * RES; i++)
                for (int k = 0; k < 3; k++) {
                        double want = (double)m.kd[k] * l.color[k] * l.intensity;

                        if (fabs(img->layers[IMAGE_LAYER_BEAUTY][4 * i + k] - want) > 1e-5 * want)
                                bad++;
                }
        printf("environment: kd * L on every pixel, %u off\n", bad);
        CHECK(bad == 0, "environment: %u values off", bad);
        image_free(img);
}

/* Specular fcos of modified Phong, exact pow, analytic coefficient. */
static double phong_mod_fcos(double n, const double N[3], const double V[3], const double L[3])
{
        double nl = N[0] * L[0] + N[1] * L[1] + N[2] * L[2], R[3], rv;

        if (nl <= 0)
                return 0;
        for (int k = 0; k < 3; k++)
                R[k] = 2 * nl * N[k] - L[k];
        rv = R[0] * V[0] + R[1] * V[1] + R[2] * V[2];
        return rv > 0 ? (n + 2) / (2 * M_PI) * pow(rv, n) * nl : 0;
}

/* Expected radiance at P: integral over the rect of Le * (kd nl/pi + ks
 * fcos) * cos_l / d^2 dA, 96x96 midpoint rule. */
static double rect_expect(const struct light_desc *l, const struct brdf_params *m, const double P[3])
{
        const int n = 96;
        double area, nrm[3], sum = 0, N[3] = { 0, 0, 1 }, V[3] = { 0, 0, 1 };

        nrm[0] = (double)l->rect_u[1] * l->rect_v[2] - (double)l->rect_u[2] * l->rect_v[1];
        nrm[1] = (double)l->rect_u[2] * l->rect_v[0] - (double)l->rect_u[0] * l->rect_v[2];
        nrm[2] = (double)l->rect_u[0] * l->rect_v[1] - (double)l->rect_u[1] * l->rect_v[0];
        area = sqrt(nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]);
        for (int k = 0; k < 3; k++)
                nrm[k] /= area;
        for (int i = 0; i < n; i++)
                for (int j = 0; j < n; j++) {
                        double s = (i + 0.5) / n, t = (j + 0.5) / n, d[3], d2, L[3], cl, f;

                        for (int k = 0; k < 3; k++)
                                d[k] = l->position[k] + s * l->rect_u[k] + t * l->rect_v[k] - P[k];
                        d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                        for (int k = 0; k < 3; k++)
                                L[k] = d[k] / sqrt(d2);
                        cl = -(L[0] * nrm[0] + L[1] * nrm[1] + L[2] * nrm[2]);
                        if (cl <= 0 || L[2] <= 0)
                                continue;
                        f = m->kd[0] * L[2] / M_PI + m->ks[0] * phong_mod_fcos(m->n, N, V, L);
                        sum += f * cl / d2;
                }
        return sum * area / (n * n) * l->intensity * l->color[0];
}

static void test_rect(enum render_integrator integ, const struct brdf_params *m)
{
        struct light_desc l = { .type = LIGHT_RECT, .color = { 1, 1, 1 }, .intensity = 2, .position = { -0.6f, 0.4f, 0.8f },
                                .rect_u = { 1.2f, 0, 0 }, .rect_v = { 0, -0.8f, 0 }, .casts_shadows = true };
        struct render_request r;
        struct image *a, *b;
        double ss = 0, sigma, sumdev = 0, maxdev = 0;
        unsigned bad = 0, n = RES * RES;

        request(&r, &l, m);
        r.integrator = integ;
        r.max_depth = 1;
        r.spp = 256;
        r.seed = 1;
        a = render(&r);
        r.seed = 2;
        b = render(&r);
        /* Monte Carlo error per pixel: (a - b)^2 / 2 estimates the variance of
         * one render; pooled over the 3x3 neighbourhood (noise varies slowly)
         * and divided by 2 for the mean of a and b. */
        for (size_t i = 0; i < n; i++) {
                double d = (double)a->layers[IMAGE_LAYER_BEAUTY][4 * i] - b->layers[IMAGE_LAYER_BEAUTY][4 * i];

                ss += d * d;
        }
        sigma = sqrt(ss / n / 2) / sqrt(2);
        for (int y = 0; y < RES; y++)
                for (int x = 0; x < RES; x++) {
                        double P[3], want, got, v = 0, sp;
                        int cnt = 0;

                        for (int dy = -1; dy <= 1; dy++)
                                for (int dx = -1; dx <= 1; dx++) {
                                        int xx = x + dx, yy = y + dy;
                                        double d;

                                        if (xx < 0 || yy < 0 || xx >= RES || yy >= RES)
                                                continue;
                                        d = (double)image_pixel(a, IMAGE_LAYER_BEAUTY, xx, yy)[0] -
                                            image_pixel(b, IMAGE_LAYER_BEAUTY, xx, yy)[0];
                                        v += d * d / 2;
                                        cnt++;
                                }
                        sp = sqrt(v / cnt / 2);
                        pixel_point(x, y, P);
                        want = rect_expect(&l, m, P);
                        got = 0.5 * (image_pixel(a, IMAGE_LAYER_BEAUTY, x, y)[0] + image_pixel(b, IMAGE_LAYER_BEAUTY, x, y)[0]);
                        sumdev += got - want;
                        maxdev = fmax(maxdev, fabs(got - want));
                        if (fabs(got - want) > 6 * sp + 1e-3 * want + 1e-5 && bad++ < 3)
                                fprintf(stderr, "  rect (%d,%d): %.5f vs %.5f (pixel sigma %.5f)\n", x, y, got, want, sp);
                }
        printf("rect %-6s ks=%.1f: sigma %.5f, max |dev| %.5f, mean dev %.6f\n", render_integrator_name(integ),
               (double)m->ks[0], sigma, maxdev, sumdev / n);
        CHECK(bad == 0, "rect %s: %u pixels beyond 6 sigma", render_integrator_name(integ), bad);
        CHECK(fabs(sumdev / n) < 5 * sigma / sqrt(n) + 1e-4, "rect %s: mean deviation %.6f", render_integrator_name(integ),
              sumdev / n);
        image_free(a);
        image_free(b);
}

int main(void)
{
        struct brdf_params diffuse = { BRDF_PHONG_MODIFIED, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 30, { 0.8f, 0.8f, 0.8f },
                                       { 0, 0, 0 } };
        struct brdf_params glossy = { BRDF_PHONG_MODIFIED, BRDF_EVAL_EXACT, BRDF_NORM_ANALYTIC, 30, { 0.3f, 0.3f, 0.3f },
                                      { 0.6f, 0.6f, 0.6f } };
        struct rmesh pl;
        struct scene_mesh_desc md;
        struct scene_desc d = { .meshes = &md, .mesh_count = 1 };
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        rmesh_plane(4, 0, &pl);
        md = (struct scene_mesh_desc){ pl.pos, pl.idx, NULL, pl.nv, pl.nt, 0, NULL };
        REQUIRE(scene_create(dev, &d, NULL, &plane, NULL, &err) == 0, "%s", err.msg);
        test_spot();
        test_environment();
        test_rect(RENDER_INTEGRATOR_DIRECT, &diffuse);
        test_rect(RENDER_INTEGRATOR_PATH, &diffuse);
        test_rect(RENDER_INTEGRATOR_DIRECT, &glossy);
        test_rect(RENDER_INTEGRATOR_PATH, &glossy);
        scene_free(plane);
        rmesh_free(&pl);
        render_device_free(dev);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
