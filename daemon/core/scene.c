/* Scene validation and the Embree scene.
 *
 * Validation runs over the caller's arrays before anything is allocated,
 * so a bad request costs no memory; then kept primitives are copied
 * straight into Embree-owned buffers (rtcSetNewGeometryBuffer: Embree pads
 * them as its SIMD loads require) and the scene is committed once. */
#include "scene.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "scene_priv.h"
#include "validate.h"

/* --- device ------------------------------------------------------------------ */

static void on_embree_error(void *user, enum RTCError code, const char *str)
{
        struct render_device *dev = user;

        pthread_mutex_lock(&dev->lock);
        snprintf(dev->last_error, sizeof(dev->last_error), "embree error %d: %s", (int)code,
                 str ? str : "");
        pthread_mutex_unlock(&dev->lock);
}

static bool on_embree_memory(void *user, ssize_t bytes, bool post)
{
        struct render_device *dev = user;

        atomic_fetch_add(&dev->embree_bytes, (long long)bytes);
        return true;
}

static int embree_fail(struct render_device *dev, struct core_error *err, int code,
                       const char *what)
{
        char msg[CORE_ERROR_MSG_MAX];

        pthread_mutex_lock(&dev->lock);
        snprintf(msg, sizeof(msg), "%s", dev->last_error[0] ? dev->last_error : "unknown error");
        pthread_mutex_unlock(&dev->lock);
        return core_error_set(err, code, "%s: %s", what, msg);
}

int render_device_new(const char *embree_config, struct render_device **ret,
                      struct core_error *err)
{
        struct render_device *dev = calloc(1, sizeof(*dev));

        if (!dev)
                return core_error_set(err, -ENOMEM, "render device: out of memory");
        pthread_mutex_init(&dev->lock, NULL);
        dev->rtc = rtcNewDevice(embree_config);
        if (!dev->rtc) {
                int code = rtcGetDeviceError(NULL);

                pthread_mutex_destroy(&dev->lock);
                free(dev);
                return core_error_set(err, -EINVAL, "embree_config: rtcNewDevice(\"%s\") failed (error %d)",
                                      embree_config ? embree_config : "", code);
        }
        rtcSetDeviceErrorFunction(dev->rtc, on_embree_error, dev);
        rtcSetDeviceMemoryMonitorFunction(dev->rtc, on_embree_memory, dev);
        if (!rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_TRIANGLE_GEOMETRY_SUPPORTED) ||
            !rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_POINT_GEOMETRY_SUPPORTED)) {
                rtcReleaseDevice(dev->rtc);
                pthread_mutex_destroy(&dev->lock);
                free(dev);
                return core_error_set(err, -ENOTSUP, "embree: built without triangle or point geometry");
        }
        dev->packet_width = rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED) ? 16 :
                            rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED) ? 8 :
                            rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED) ? 4 : 1;
        snprintf(dev->describe, sizeof(dev->describe),
                 "Embree %ld.%ld.%ld, native packets ray4=%ld ray8=%ld ray16=%ld, tasking %ld",
                 (long)rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_VERSION_MAJOR),
                 (long)rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_VERSION_MINOR),
                 (long)rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_VERSION_PATCH),
                 (long)rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED),
                 (long)rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED),
                 (long)rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED),
                 (long)rtcGetDeviceProperty(dev->rtc, RTC_DEVICE_PROPERTY_TASKING_SYSTEM));
        *ret = dev;
        return 0;
}

void render_device_free(struct render_device *dev)
{
        if (!dev)
                return;
        rtcReleaseDevice(dev->rtc);
        pthread_mutex_destroy(&dev->lock);
        free(dev);
}

const char *render_device_describe(const struct render_device *dev)
{
        return dev->describe;
}

unsigned render_device_packet_width(const struct render_device *dev)
{
        return dev->packet_width;
}

/* --- limits and validation ---------------------------------------------------- */

void scene_limits_default(struct scene_limits *l)
{
        l->max_meshes = 4096;
        l->max_sphere_sets = 4096;
        l->max_triangles = 20u * 1000 * 1000;
        l->max_vertices = 20u * 1000 * 1000;
        l->max_spheres = 20u * 1000 * 1000;
        l->max_material_slot = 255;
        l->max_abs_coordinate = LIM_MAX_ABS_COORDINATE; /* fixed: brdfctl checks it too */
        l->max_memory_bytes = 8ull << 30;
}

/* A description's totals (NULL arrays count as empty). */
struct desc_totals {
        uint64_t verts, tris, spheres, smooth, colored;
};

static struct desc_totals desc_totals(const struct scene_desc *d)
{
        struct desc_totals t = { 0, 0, 0, 0, 0 };

        for (uint32_t i = 0; d->meshes && i < d->mesh_count; i++) {
                t.verts += d->meshes[i].vertex_count;
                t.tris += d->meshes[i].triangle_count;
                if (d->meshes[i].normals)
                        t.smooth += d->meshes[i].vertex_count;
                if (d->meshes[i].colors)
                        t.colored += d->meshes[i].vertex_count;
        }
        for (uint32_t i = 0; d->sphere_sets && i < d->sphere_set_count; i++)
                t.spheres += d->sphere_sets[i].count;
        return t;
}

/* Bytes a scene will need: our copies plus Embree's BVH. The BVH figure
 * is an upper estimate measured on Embree 3.13 (about 1.5 nodes of 64-128
 * bytes per primitive at medium quality, more with spatial splits). */
static uint64_t memory_estimate(const struct desc_totals *t, enum scene_build_quality q)
{
        uint64_t bvh_per_prim = q == SCENE_BUILD_HIGH ? 192 : 128;

        return t->verts * 16 + t->tris * 12 + t->smooth * 12 + t->colored * 12 + t->spheres * 16 +
               (t->tris + t->spheres) * bvh_per_prim;
}

uint64_t scene_memory_estimate(const struct scene_desc *d)
{
        const struct desc_totals t = desc_totals(d);

        return memory_estimate(&t, d->quality);
}

static bool finite_within(float v, double max_abs)
{
        return isfinite(v) && fabs((double)v) <= max_abs;
}

static int check_position(const float *p, uint32_t k, double max_abs, const char *what,
                          uint32_t i, struct core_error *err)
{
        for (unsigned c = 0; c < 3; c++) {
                if (!isfinite(p[c]))
                        return core_error_set(err, -EINVAL, "%s[%u].%s[%u]: not finite", what, i,
                                              "positions", 3 * k + c);
                if (!finite_within(p[c], max_abs))
                        return core_error_set(err, -E2BIG, "%s[%u].%s[%u]: |%g| exceeds max_abs_coordinate %g",
                                              what, i, "positions", 3 * k + c, (double)p[c], max_abs);
        }
        return 0;
}

static int check_mesh(const struct scene_mesh_desc *m, uint32_t i, const struct scene_limits *l,
                      struct core_error *err)
{
        int r;

        if (m->triangle_count == 0)
                return 0; /* an empty mesh is allowed and costs nothing */
        if (!m->positions || !m->indices)
                return core_error_set(err, -EINVAL, "meshes[%u].%s: NULL", i,
                                      m->positions ? "indices" : "positions");
        if (m->material > l->max_material_slot)
                return core_error_set(err, -E2BIG, "meshes[%u].material: %u exceeds max_material_slot %u",
                                      i, m->material, l->max_material_slot);
        for (uint32_t k = 0; k < m->vertex_count; k++) {
                r = check_position(m->positions + 3 * (size_t)k, k, l->max_abs_coordinate, "meshes", i, err);
                if (r < 0)
                        return r;
                if (m->colors) {
                        const float *c = m->colors + 3 * (size_t)k;

                        for (unsigned j = 0; j < 3; j++)
                                if (!(c[j] >= 0.0f && c[j] <= 1.0f))
                                        return core_error_set(err, -EINVAL, "meshes[%u].colors[%u]: %g is not in [0, 1]",
                                                              i, 3 * k + j, (double)c[j]);
                }
                if (m->normals) {
                        const float *n = m->normals + 3 * (size_t)k;
                        double len2 = (double)n[0] * n[0] + (double)n[1] * n[1] + (double)n[2] * n[2];

                        if (!isfinite(n[0]) || !isfinite(n[1]) || !isfinite(n[2]) || !(len2 > 1e-20))
                                return core_error_set(err, -EINVAL, "meshes[%u].normals[%u]: %s", i, 3 * k,
                                                      isfinite(len2) ? "zero length" : "not finite");
                }
        }
        for (uint64_t j = 0; j < 3ull * m->triangle_count; j++) {
                if (m->indices[j] >= m->vertex_count)
                        return core_error_set(err, -EINVAL,
                                              "meshes[%u].indices[%llu]: %u out of range (vertex_count %u)",
                                              i, (unsigned long long)j, m->indices[j], m->vertex_count);
        }
        return 0;
}

/* Zero-area triangles (repeated index, collinear corners) cannot be hit
 * reliably and have no normal: they are dropped. The rule lives in
 * proto/validate.c so that brdfctl can refuse a mesh of nothing else
 * before uploading it. */
static bool triangle_degenerate(const float *pos, const uint32_t *t)
{
        return lim_triangle_degenerate(pos, t);
}

static int check_spheres(const struct scene_spheres_desc *s, uint32_t i, const struct scene_limits *l,
                         struct core_error *err)
{
        if (s->count == 0)
                return 0;
        if (!s->spheres)
                return core_error_set(err, -EINVAL, "sphere_sets[%u].spheres: NULL", i);
        if (s->material > l->max_material_slot)
                return core_error_set(err, -E2BIG, "sphere_sets[%u].material: %u exceeds max_material_slot %u",
                                      i, s->material, l->max_material_slot);
        for (uint32_t k = 0; k < s->count; k++) {
                const float *p = s->spheres + 4 * (size_t)k;
                static const char *const field[4] = { "x", "y", "z", "radius" };

                for (unsigned c = 0; c < 4; c++) {
                        if (!isfinite(p[c]))
                                return core_error_set(err, -EINVAL, "sphere_sets[%u].spheres[%u].%s: not finite",
                                                      i, k, field[c]);
                        if (!finite_within(p[c], l->max_abs_coordinate))
                                return core_error_set(err, -E2BIG,
                                                      "sphere_sets[%u].spheres[%u].%s: |%g| exceeds max_abs_coordinate %g",
                                                      i, k, field[c], (double)p[c], l->max_abs_coordinate);
                }
        }
        return 0;
}

static int check_totals(const struct scene_desc *d, const struct scene_limits *l,
                        struct core_error *err)
{
        struct desc_totals t;
        uint64_t verts, tris, spheres, mem;

        if (d->mesh_count > l->max_meshes)
                return core_error_set(err, -E2BIG, "meshes: %u exceed max_meshes %u", d->mesh_count, l->max_meshes);
        if (d->sphere_set_count > l->max_sphere_sets)
                return core_error_set(err, -E2BIG, "sphere_sets: %u exceed max_sphere_sets %u",
                                      d->sphere_set_count, l->max_sphere_sets);
        if ((d->mesh_count && !d->meshes) || (d->sphere_set_count && !d->sphere_sets))
                return core_error_set(err, -EINVAL, "%s: NULL with a non-zero count",
                                      d->mesh_count && !d->meshes ? "meshes" : "sphere_sets");
        if ((unsigned)d->quality > SCENE_BUILD_HIGH)
                return core_error_set(err, -EINVAL, "quality: unknown value %d", (int)d->quality);
        t = desc_totals(d);
        verts = t.verts;
        tris = t.tris;
        spheres = t.spheres;
        if (tris > l->max_triangles)
                return core_error_set(err, -E2BIG, "meshes: %llu triangles exceed max_triangles %llu",
                                      (unsigned long long)tris, (unsigned long long)l->max_triangles);
        if (verts > l->max_vertices)
                return core_error_set(err, -E2BIG, "meshes: %llu vertices exceed max_vertices %llu",
                                      (unsigned long long)verts, (unsigned long long)l->max_vertices);
        if (spheres > l->max_spheres)
                return core_error_set(err, -E2BIG, "sphere_sets: %llu spheres exceed max_spheres %llu",
                                      (unsigned long long)spheres, (unsigned long long)l->max_spheres);
        mem = memory_estimate(&t, d->quality);
        if (mem > l->max_memory_bytes)
                return core_error_set(err, -E2BIG, "scene: needs about %llu bytes, exceeds max_memory_bytes %llu",
                                      (unsigned long long)mem, (unsigned long long)l->max_memory_bytes);
        if (tris == 0 && spheres == 0)
                return core_error_set(err, -EINVAL, "scene: empty (no triangles or spheres)");
        return 0;
}

static int validate(const struct scene_desc *d, const struct scene_limits *l, struct core_error *err)
{
        int r = check_totals(d, l, err);

        for (uint32_t i = 0; r == 0 && i < d->mesh_count; i++)
                r = check_mesh(&d->meshes[i], i, l, err);
        for (uint32_t i = 0; r == 0 && i < d->sphere_set_count; i++)
                r = check_spheres(&d->sphere_sets[i], i, l, err);
        return r;
}

/* --- building --------------------------------------------------------------------- */

static const enum RTCBuildQuality quality_map[] = {
        RTC_BUILD_QUALITY_LOW, RTC_BUILD_QUALITY_MEDIUM, RTC_BUILD_QUALITY_HIGH,
};

static int add_mesh(struct scene *s, const struct scene_mesh_desc *m, uint32_t src,
                    enum scene_build_quality q, struct core_error *err)
{
        struct scene_geom info = { .kind = SCENE_GEOM_TRIANGLES, .material = m->material, .source = src };
        uint32_t kept = 0, *idx;
        float *pos;
        RTCGeometry g;

        for (uint32_t t = 0; t < m->triangle_count; t++)
                kept += !triangle_degenerate(m->positions, m->indices + 3 * (size_t)t);
        s->stats.triangles_degenerate += m->triangle_count - kept;
        if (kept == 0)
                return 0;
        g = rtcNewGeometry(s->dev->rtc, RTC_GEOMETRY_TYPE_TRIANGLE);
        if (!g)
                return embree_fail(s->dev, err, -ENOMEM, "embree: new triangle geometry");
        rtcSetGeometryBuildQuality(g, quality_map[q]);
        rtcSetGeometryOccludedFilterFunction(g, scene_occluded_filter);
        pos = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                      3 * sizeof(float), m->vertex_count);
        idx = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                      3 * sizeof(uint32_t), kept);
        if (!pos || !idx) {
                rtcReleaseGeometry(g);
                return embree_fail(s->dev, err, -ENOMEM, "embree: geometry buffer");
        }
        memcpy(pos, m->positions, 3 * sizeof(float) * (size_t)m->vertex_count);
        for (uint32_t t = 0, o = 0; t < m->triangle_count; t++) {
                if (triangle_degenerate(m->positions, m->indices + 3 * (size_t)t))
                        continue;
                memcpy(idx + 3 * (size_t)o++, m->indices + 3 * (size_t)t, 3 * sizeof(uint32_t));
        }
        if (m->normals) {
                info.normals = malloc(3 * sizeof(float) * (size_t)m->vertex_count);
                if (!info.normals) {
                        rtcReleaseGeometry(g);
                        return core_error_set(err, -ENOMEM, "meshes[%u].normals: out of memory", src);
                }
                for (uint32_t k = 0; k < m->vertex_count; k++) {
                        const float *n = m->normals + 3 * (size_t)k;
                        float inv = (float)(1.0 / sqrt((double)n[0] * n[0] + (double)n[1] * n[1] +
                                                       (double)n[2] * n[2]));

                        for (unsigned c = 0; c < 3; c++)
                                info.normals[3 * (size_t)k + c] = n[c] * inv;
                }
                s->stats.smooth_meshes++;
        }
        if (m->colors) {
                info.colors = malloc(3 * sizeof(float) * (size_t)m->vertex_count);
                if (!info.colors) {
                        free(info.normals);
                        rtcReleaseGeometry(g);
                        return core_error_set(err, -ENOMEM, "meshes[%u].colors: out of memory", src);
                }
                memcpy(info.colors, m->colors, 3 * sizeof(float) * (size_t)m->vertex_count);
                s->stats.colored_meshes++;
        }
        info.indices = idx;
        info.positions = pos;
        info.prim_count = kept;
        s->stats.triangles += kept;
        s->stats.vertices += m->vertex_count;
        s->stats.meshes++;
        if (m->material + 1 > s->stats.material_slots)
                s->stats.material_slots = m->material + 1;
        info.vertex_count = m->vertex_count;
        rtcCommitGeometry(g);
        rtcAttachGeometryByID(s->rtc, g, s->geom_count);
        rtcReleaseGeometry(g);
        /* Stored before the error check so scene_destroy frees the normals
         * and colours. */
        s->geoms[s->geom_count++] = info;
        if (rtcGetDeviceError(s->dev->rtc) != RTC_ERROR_NONE)
                return embree_fail(s->dev, err, -ENOMEM, "embree: attach triangles");
        return 0;
}

static int add_spheres(struct scene *s, const struct scene_spheres_desc *d, uint32_t src,
                       enum scene_build_quality q, struct core_error *err)
{
        struct scene_geom info = { .kind = SCENE_GEOM_SPHERES, .material = d->material, .source = src };
        uint32_t kept = 0;
        float *buf;
        RTCGeometry g;

        for (uint32_t k = 0; k < d->count; k++)
                kept += d->spheres[4 * (size_t)k + 3] > 0.0f;
        s->stats.spheres_degenerate += d->count - kept;
        if (kept == 0)
                return 0;
        g = rtcNewGeometry(s->dev->rtc, RTC_GEOMETRY_TYPE_SPHERE_POINT);
        if (!g)
                return embree_fail(s->dev, err, -ENOMEM, "embree: new sphere geometry");
        rtcSetGeometryBuildQuality(g, quality_map[q]);
        rtcSetGeometryOccludedFilterFunction(g, scene_occluded_filter);
        buf = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT4,
                                      4 * sizeof(float), kept);
        if (!buf) {
                rtcReleaseGeometry(g);
                return embree_fail(s->dev, err, -ENOMEM, "embree: sphere buffer");
        }
        for (uint32_t k = 0, o = 0; k < d->count; k++) {
                if (d->spheres[4 * (size_t)k + 3] > 0.0f)
                        memcpy(buf + 4 * (size_t)o++, d->spheres + 4 * (size_t)k, 4 * sizeof(float));
        }
        info.prim_count = kept;
        s->stats.spheres += kept;
        s->stats.sphere_sets++;
        if (d->material + 1 > s->stats.material_slots)
                s->stats.material_slots = d->material + 1;
        rtcCommitGeometry(g);
        rtcAttachGeometryByID(s->rtc, g, s->geom_count);
        rtcReleaseGeometry(g);
        if (rtcGetDeviceError(s->dev->rtc) != RTC_ERROR_NONE)
                return embree_fail(s->dev, err, -ENOMEM, "embree: attach spheres");
        s->geoms[s->geom_count++] = info;
        return 0;
}

static double now_seconds(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void subscenes_free(struct scene_subscenes *ss)
{
        for (uint32_t k = 0; ss && k < ss->count; k++)
                if (ss->s[k].rtc)
                        rtcReleaseScene(ss->s[k].rtc);
        if (ss)
                free(ss->key);
        free(ss);
}

static void scene_destroy(struct scene *s)
{
        scene_subscenes_free(s->subs);
        if (s->variant)
                scene_free(s->variant);
        free(s->variant_key);
        free(s->seen_key);
        pthread_mutex_destroy(&s->variant_lock);
        if (s->rtc)
                rtcReleaseScene(s->rtc);
        if (s->borrowed_geoms) {
                free(s);
                return;
        }
        for (uint32_t i = 0; s->geoms && i < s->geom_count; i++) {
                free(s->geoms[i].normals);
                free(s->geoms[i].colors);
        }
        free(s->geoms);
        free(s);
}

static void finish_stats(struct scene *s, long long bytes_before)
{
        struct RTCBounds b;
        float extent = 0.0f;

        rtcGetSceneBounds(s->rtc, &b);
        s->stats.bounds_min[0] = b.lower_x;
        s->stats.bounds_min[1] = b.lower_y;
        s->stats.bounds_min[2] = b.lower_z;
        s->stats.bounds_max[0] = b.upper_x;
        s->stats.bounds_max[1] = b.upper_y;
        s->stats.bounds_max[2] = b.upper_z;
        for (unsigned c = 0; c < 3; c++) {
                extent = fmaxf(extent, fabsf(s->stats.bounds_min[c]));
                extent = fmaxf(extent, fabsf(s->stats.bounds_max[c]));
        }
        /* Float spacing near the scene's largest coordinate, with margin. */
        s->ray_eps = fmaxf(extent, 1e-3f) * 2e-5f;
        /* Embree's allocations during the build (buffers + BVH), measured by
         * the device's memory monitor; concurrent builds on the same device
         * make this approximate. */
        long long delta = atomic_load(&s->dev->embree_bytes) - bytes_before;

        s->stats.memory_bytes = sizeof(*s) + s->geom_count * sizeof(*s->geoms) +
                                (delta > 0 ? (uint64_t)delta : 0);
        for (uint32_t i = 0; i < s->geom_count; i++) {
                if (s->geoms[i].normals)
                        s->stats.memory_bytes += 12ull * s->geoms[i].vertex_count;
                if (s->geoms[i].colors)
                        s->stats.memory_bytes += 12ull * s->geoms[i].vertex_count;
        }
}

int scene_create(struct render_device *dev, const struct scene_desc *desc,
                 const struct scene_limits *limits, struct scene **ret,
                 struct scene_stats *ret_stats, struct core_error *err)
{
        struct scene_limits defaults;
        struct scene *s;
        double t0 = now_seconds();
        long long bytes_before;
        int r;

        if (!dev || !desc || !ret)
                return core_error_set(err, -EINVAL, "scene: NULL argument");
        if (!limits) {
                scene_limits_default(&defaults);
                limits = &defaults;
        }
        r = validate(desc, limits, err);
        if (r < 0)
                return r;
        s = calloc(1, sizeof(*s));
        if (s)
                s->geoms = calloc((size_t)desc->mesh_count + desc->sphere_set_count + 1, sizeof(*s->geoms));
        if (!s || !s->geoms) {
                free(s);
                return core_error_set(err, -ENOMEM, "scene: out of memory");
        }
        atomic_init(&s->refs, 1);
        atomic_init(&s->extra_bytes, 0);
        s->dev = dev;
        s->quality = desc->quality;
        pthread_mutex_init(&s->variant_lock, NULL);
        for (unsigned c = 0; c < 3; c++)
                s->stats.origin[c] = desc->origin[c];
        bytes_before = atomic_load(&dev->embree_bytes);
        s->rtc = rtcNewScene(dev->rtc);
        if (!s->rtc) {
                scene_destroy(s);
                return embree_fail(dev, err, -ENOMEM, "embree: new scene");
        }
        rtcSetSceneBuildQuality(s->rtc, quality_map[desc->quality]);
        for (uint32_t i = 0; r == 0 && i < desc->mesh_count; i++)
                r = add_mesh(s, &desc->meshes[i], i, desc->quality, err);
        for (uint32_t i = 0; r == 0 && i < desc->sphere_set_count; i++)
                r = add_spheres(s, &desc->sphere_sets[i], i, desc->quality, err);
        if (r == 0 && s->geom_count == 0)
                r = core_error_set(err, -EINVAL, "scene: empty (all %llu triangles and %llu spheres degenerate)",
                                   (unsigned long long)s->stats.triangles_degenerate,
                                   (unsigned long long)s->stats.spheres_degenerate);
        /* Context filter functions: rays leaving smooth meshes skip their
         * own primitive (render_priv.h, skip_context), camera rays of
         * translucent or per-material clipped renders collect their
         * layers in one traversal (isect_filter). Every scene: the flag
         * only allows them (Embree asserts it when a query brings one);
         * the kernels that check filters are Embree's choice already,
         * since every geometry has an occlusion filter
         * (accels_select(hasFilterFunction()) in Embree 3.13.5), and a
         * query without a context filter runs exactly as before. */
        if (r == 0)
                rtcSetSceneFlags(s->rtc, rtcGetSceneFlags(s->rtc) | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
        if (r == 0) {
                rtcCommitScene(s->rtc);
                if (rtcGetDeviceError(dev->rtc) != RTC_ERROR_NONE)
                        r = embree_fail(dev, err, -ENOMEM, "embree: commit scene");
        }
        if (r < 0) {
                scene_destroy(s);
                return r;
        }
        finish_stats(s, bytes_before);
        s->stats.build_seconds = now_seconds() - t0;
        if (ret_stats)
                *ret_stats = s->stats;
        *ret = s;
        return 0;
}

struct scene *scene_ref(struct scene *s)
{
        if (s)
                atomic_fetch_add(&s->refs, 1);
        return s;
}

void scene_free(struct scene *s)
{
        if (s && atomic_fetch_sub(&s->refs, 1) == 1)
                scene_destroy(s);
}

size_t scene_memory_bytes(const struct scene *s)
{
        return s ? (size_t)s->stats.memory_bytes : 0;
}

uint64_t scene_extra_bytes(const struct scene *s)
{
        return s ? atomic_load(&((struct scene *)s)->extra_bytes) : 0;
}

uint64_t scene_release_extras(struct scene *s)
{
        struct scene *v;
        struct scene_subscenes *ss;
        uint64_t bytes;

        if (!s)
                return 0;
        pthread_mutex_lock(&s->variant_lock);
        v = s->variant;
        ss = s->subs;
        s->variant = NULL;
        s->subs = NULL;
        free(s->variant_key);
        s->variant_key = NULL;
        s->variant_key_len = 0;
        bytes = atomic_exchange(&s->extra_bytes, 0);
        pthread_mutex_unlock(&s->variant_lock);
        scene_free(v);
        scene_subscenes_free(ss);
        return bytes;
}

const struct scene_stats *scene_get_stats(const struct scene *s)
{
        return &s->stats;
}

/* --- per-material clip variants --------------------------------------------------------- */

/* Whether triangle tri of geometry g lies wholly on the removed side of
 * one of mask's half-spaces (n . x > d), by more than margin at each
 * corner: every point of it is then cut away, whatever rounding the
 * per-hit test (render_clip.h clip_kept, on o + t w) brings. */
static bool triangle_culled(const float *pos, const uint32_t *tri, uint32_t count, const float (*n)[3],
                            const float *d, uint16_t mask, double margin)
{
        for (uint32_t i = 0; i < count; i++) {
                bool out = true;

                if (!(mask >> i & 1u))
                        continue;
                for (unsigned k = 0; k < 3 && out; k++) {
                        const float *v = pos + 3 * (size_t)tri[k];

                        out = (double)n[i][0] * v[0] + (double)n[i][1] * v[1] + (double)n[i][2] * v[2] - d[i] >
                              margin;
                }
                if (out)
                        return true;
        }
        return false;
}

static int variant_build(const struct scene *s, uint32_t count, const float (*n)[3], const float *d,
                         const uint16_t *mask, struct scene **ret, struct core_error *err)
{
        struct scene *v = calloc(1, sizeof(*v));
        long long bytes_before = atomic_load(&s->dev->embree_bytes);
        float extent = 0.0f;
        double margin;
        int r = 0;

        if (!v)
                return core_error_set(err, -ENOMEM, "clip variant: out of memory");
        atomic_init(&v->refs, 1);
        atomic_init(&v->extra_bytes, 0);
        v->dev = s->dev;
        v->geoms = s->geoms;
        v->geom_count = s->geom_count;
        v->ray_eps = s->ray_eps;
        v->stats = s->stats;
        v->quality = s->quality;
        v->borrowed_geoms = true;
        pthread_mutex_init(&v->variant_lock, NULL);
        for (unsigned c = 0; c < 3; c++) {
                extent = fmaxf(extent, fabsf(s->stats.bounds_min[c]));
                extent = fmaxf(extent, fabsf(s->stats.bounds_max[c]));
        }
        /* 1e-3 of the scene's largest coordinate (50 ray_eps): the per-hit
         * test's rounding on o + t w stays far below that for any camera
         * closer than ~10^3 scene sizes. */
        margin = 1e-3 * fmax((double)extent, 1e-3);
        v->rtc = rtcNewScene(s->dev->rtc);
        if (!v->rtc) {
                scene_free(v);
                return embree_fail(s->dev, err, -ENOMEM, "clip variant: new scene");
        }
        rtcSetSceneBuildQuality(v->rtc, quality_map[s->quality]);
        for (uint32_t g = 0; r == 0 && g < s->geom_count; g++) {
                const struct scene_geom *sg = &s->geoms[g];
                uint16_t m = mask[sg->material];
                RTCGeometry base = rtcGetGeometry(s->rtc, g), ng;
                uint32_t culled = 0, *idx;

                if (m && sg->kind == SCENE_GEOM_TRIANGLES) {
                        for (uint32_t t = 0; t < sg->prim_count; t++)
                                culled += triangle_culled(sg->positions, sg->indices + 3 * (size_t)t, count, n, d, m,
                                                          margin);
                }
                v->variant_culled += culled;
                v->variant_kept += sg->kind == SCENE_GEOM_TRIANGLES ? sg->prim_count - culled : 0;
                if (culled == 0) {
                        /* nothing to take out: the base's own geometry */
                        rtcAttachGeometryByID(v->rtc, base, g);
                        continue;
                }
                if (culled == sg->prim_count)
                        continue; /* all of it cut away: no geometry with this ID */
                ng = rtcNewGeometry(s->dev->rtc, RTC_GEOMETRY_TYPE_TRIANGLE);
                if (!ng) {
                        r = embree_fail(s->dev, err, -ENOMEM, "clip variant: new triangle geometry");
                        break;
                }
                rtcSetGeometryBuildQuality(ng, quality_map[s->quality]);
                rtcSetGeometryOccludedFilterFunction(ng, scene_occluded_filter);
                /* The base's vertex buffer (Embree-padded), the same
                 * primitive IDs: a culled triangle's indices are out of
                 * range, which Embree's builders skip (TriangleMesh::valid),
                 * so every other triangle keeps its primID and all that
                 * the renderer looks up by (geomID, primID) holds. */
                rtcSetSharedGeometryBuffer(ng, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, sg->positions, 0,
                                           3 * sizeof(float), sg->vertex_count);
                idx = rtcSetNewGeometryBuffer(ng, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(uint32_t),
                                              sg->prim_count);
                if (!idx) {
                        rtcReleaseGeometry(ng);
                        r = embree_fail(s->dev, err, -ENOMEM, "clip variant: index buffer");
                        break;
                }
                for (uint32_t t = 0; t < sg->prim_count; t++) {
                        const uint32_t *tri = sg->indices + 3 * (size_t)t;
                        bool out = triangle_culled(sg->positions, tri, count, n, d, m, margin);

                        for (unsigned k = 0; k < 3; k++)
                                idx[3 * (size_t)t + k] = out ? UINT32_MAX : tri[k];
                }
                rtcCommitGeometry(ng);
                rtcAttachGeometryByID(v->rtc, ng, g);
                rtcReleaseGeometry(ng);
                if (rtcGetDeviceError(s->dev->rtc) != RTC_ERROR_NONE)
                        r = embree_fail(s->dev, err, -ENOMEM, "clip variant: attach triangles");
        }
        if (r == 0) {
                rtcSetSceneFlags(v->rtc, rtcGetSceneFlags(v->rtc) | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
                rtcCommitScene(v->rtc);
                if (rtcGetDeviceError(s->dev->rtc) != RTC_ERROR_NONE)
                        r = embree_fail(s->dev, err, -ENOMEM, "clip variant: commit scene");
        }
        if (r < 0) {
                scene_free(v);
                return r;
        }
        {
                /* its own: Embree's index buffers and BVH (the device's
                 * memory monitor, approximate under concurrent builds as
                 * finish_stats says); the geometry is the base's */
                long long delta = atomic_load(&s->dev->embree_bytes) - bytes_before;

                v->stats.memory_bytes = sizeof(*v) + (delta > 0 ? (uint64_t)delta : 0);
        }
        *ret = v;
        return 0;
}

int scene_clip_variant(const struct scene *cs, uint32_t count, const float (*n)[3], const float *d,
                       const uint16_t *mask, enum scene_variant_build mode, unsigned after, struct scene **ret,
                       struct core_error *err)
{
        struct scene *s = (struct scene *)cs, *v = NULL, *old = NULL;
        size_t len = sizeof(count) + count * (sizeof(n[0]) + sizeof(d[0])) + s->geom_count * sizeof(uint16_t);
        unsigned char *key = malloc(len), *p = key;
        int r;

        if (!key)
                return core_error_set(err, -ENOMEM, "clip variant: out of memory");
        memcpy(p, &count, sizeof(count));
        p += sizeof(count);
        memcpy(p, n, count * sizeof(n[0]));
        p += count * sizeof(n[0]);
        memcpy(p, d, count * sizeof(d[0]));
        p += count * sizeof(d[0]);
        for (uint32_t g = 0; g < s->geom_count; g++, p += sizeof(uint16_t))
                memcpy(p, &mask[s->geoms[g].material], sizeof(uint16_t));
        *ret = NULL;
        pthread_mutex_lock(&s->variant_lock);
        if (s->variant && s->variant_key_len == len && !memcmp(s->variant_key, key, len)) {
                v = scene_ref(s->variant);
        } else if (mode != SCENE_VARIANT_EAGER &&
                   !(s->seen_key && s->seen_key_len == len && !memcmp(s->seen_key, key, len) &&
                     s->seen_count >= after)) {
                /* A clip state rendered fewer than `after` times before:
                 * not worth a BVH build yet (a plane being dragged gives
                 * a new state per frame); counted, so a later render of
                 * it builds. */
                if (s->seen_key && s->seen_key_len == len && !memcmp(s->seen_key, key, len)) {
                        free(key);
                        s->seen_count++;
                } else {
                        free(s->seen_key);
                        s->seen_key = key;
                        s->seen_key_len = len;
                        s->seen_count = 1;
                }
                pthread_mutex_unlock(&s->variant_lock);
                return 0;
        } else if (mode == SCENE_VARIANT_CACHED) {
                pthread_mutex_unlock(&s->variant_lock);
                free(key);
                return 0;
        }
        pthread_mutex_unlock(&s->variant_lock);
        if (v) {
                free(key);
                *ret = v;
                return 0;
        }
        /* Built outside the lock: renders of other clip states go on. */
        r = variant_build(s, count, n, d, mask, &v, err);
        if (r < 0) {
                free(key);
                return r;
        }
        pthread_mutex_lock(&s->variant_lock);
        old = s->variant;
        free(s->variant_key);
        s->variant = scene_ref(v);
        s->variant_key = key;
        s->variant_key_len = len;
        atomic_fetch_add(&s->extra_bytes, v->stats.memory_bytes);
        if (old)
                atomic_fetch_sub(&s->extra_bytes, old->stats.memory_bytes);
        pthread_mutex_unlock(&s->variant_lock);
        scene_free(old);
        *ret = v;
        return 0;
}

/* --- per-material sub-scenes ------------------------------------------------------------ */

void scene_subscenes_free(struct scene_subscenes *ss)
{
        if (ss && atomic_fetch_sub(&ss->refs, 1) == 1)
                subscenes_free(ss);
}

/* The grouping of the scene's geometries by their material's clip mask:
 * key[g] = the sub-scene of geometry g (groups numbered in the order of
 * their first geometry); returns the number of groups. */
static uint32_t subscenes_key(const struct scene *s, const uint16_t *mask, uint32_t *key)
{
        uint32_t n = 0;

        for (uint32_t g = 0; g < s->geom_count; g++) {
                uint32_t h;

                for (h = 0; h < g && mask[s->geoms[h].material] != mask[s->geoms[g].material]; h++)
                        ;
                key[g] = h < g ? key[h] : n++;
        }
        return n;
}

static int subscenes_build(const struct scene *s, uint32_t count, uint32_t *key, struct scene_subscenes **ret,
                           struct core_error *err)
{
        struct scene_subscenes *ss = calloc(1, sizeof(*ss));
        long long bytes_before = atomic_load(&s->dev->embree_bytes);
        double t0 = now_seconds();
        int r = 0;

        if (!ss) {
                free(key);
                return core_error_set(err, -ENOMEM, "material sub-scenes: out of memory");
        }
        atomic_init(&ss->refs, 1);
        ss->key = key;
        ss->count = count;
        for (uint32_t k = 0; k < count; k++) {
                ss->s[k].rtc = rtcNewScene(s->dev->rtc);
                if (!ss->s[k].rtc) {
                        r = embree_fail(s->dev, err, -ENOMEM, "material sub-scenes: new scene");
                        break;
                }
                rtcSetSceneBuildQuality(ss->s[k].rtc, quality_map[s->quality]);
                rtcSetSceneFlags(ss->s[k].rtc, rtcGetSceneFlags(ss->s[k].rtc) | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
        }
        for (uint32_t g = 0; r == 0 && g < s->geom_count; g++) {
                ss->s[key[g]].material = s->geoms[g].material; /* (any of the group's: one mask) */
                rtcAttachGeometryByID(ss->s[key[g]].rtc, rtcGetGeometry(s->rtc, g), g);
                if (rtcGetDeviceError(s->dev->rtc) != RTC_ERROR_NONE)
                        r = embree_fail(s->dev, err, -ENOMEM, "material sub-scenes: attach");
        }
        for (uint32_t k = 0; r == 0 && k < ss->count; k++) {
                struct RTCBounds b;

                rtcCommitScene(ss->s[k].rtc);
                if (rtcGetDeviceError(s->dev->rtc) != RTC_ERROR_NONE) {
                        r = embree_fail(s->dev, err, -ENOMEM, "material sub-scenes: commit");
                        break;
                }
                rtcGetSceneBounds(ss->s[k].rtc, &b);
                ss->s[k].lo[0] = b.lower_x;
                ss->s[k].lo[1] = b.lower_y;
                ss->s[k].lo[2] = b.lower_z;
                ss->s[k].hi[0] = b.upper_x;
                ss->s[k].hi[1] = b.upper_y;
                ss->s[k].hi[2] = b.upper_z;
        }
        if (r < 0) {
                subscenes_free(ss);
                return r;
        }
        {
                long long delta = atomic_load(&s->dev->embree_bytes) - bytes_before;

                ss->memory_bytes = sizeof(*ss) + s->geom_count * sizeof(*key) + (delta > 0 ? (uint64_t)delta : 0);
        }
        ss->build_seconds = now_seconds() - t0;
        *ret = ss;
        return 0;
}

int scene_material_subscenes(const struct scene *cs, const uint16_t *mask, bool may_build,
                             struct scene_subscenes **ret, struct core_error *err)
{
        struct scene *s = (struct scene *)cs;
        struct scene_subscenes *ss = NULL, *old = NULL;
        uint32_t *key = malloc((s->geom_count ? s->geom_count : 1) * sizeof(*key)), n;
        int r = 0;

        *ret = NULL;
        if (!key)
                return core_error_set(err, -ENOMEM, "material sub-scenes: out of memory");
        n = subscenes_key(s, mask, key);
        if (n > SCENE_SUBSCENES_MAX) {
                free(key); /* too many groups: the whole scene is traced */
                return 0;
        }
        pthread_mutex_lock(&s->variant_lock);
        /* built under the lock (renders of this scene wait for it), once
         * per grouping: a plane being dragged keeps it */
        if (s->subs && !memcmp(s->subs->key, key, s->geom_count * sizeof(*key))) {
                free(key);
                ss = s->subs;
        } else if (!may_build) {
                free(key);
        } else {
                r = subscenes_build(s, n, key, &ss, err);
                if (r == 0) {
                        old = s->subs;
                        s->subs = ss;
                        atomic_fetch_add(&s->extra_bytes, ss->memory_bytes);
                        if (old)
                                atomic_fetch_sub(&s->extra_bytes, old->memory_bytes);
                }
        }
        if (ss)
                atomic_fetch_add(&ss->refs, 1);
        pthread_mutex_unlock(&s->variant_lock);
        scene_subscenes_free(old);
        *ret = ss;
        return r;
}
