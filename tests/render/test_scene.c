/* Scene validation: every rejection names the element, degenerate
 * primitives are dropped and counted, limits are enforced, and a built
 * scene reports what it holds. */
#include <errno.h>
#include <math.h>
#include <string.h>

#include "rtest.h"
#include "scene.h"

static struct render_device *dev;

static int build(const struct scene_desc *d, const struct scene_limits *l, struct scene_stats *st,
                 struct core_error *err)
{
        struct scene *s = NULL;
        int r;

        core_error_clear(err);
        r = scene_create(dev, d, l, &s, st, err);
        if (r == 0) {
                CHECK(s != NULL, "scene returned");
                scene_free(s);
        } else {
                CHECK(s == NULL, "ret untouched on failure");
        }
        return r;
}

static void test_index_out_of_range(void)
{
        float pos[900 * 3] = { 0 };
        uint32_t idx[60] = { 0 };
        struct scene_mesh_desc m[2] = { 0 };
        struct scene_desc d = { .meshes = m, .mesh_count = 2 };
        struct core_error err;

        for (unsigned i = 0; i < 900; i++) {
                pos[3 * i] = (float)i;
                pos[3 * i + 1] = (float)(i % 7);
        }
        for (unsigned i = 0; i < 60; i++)
                idx[i] = i;
        idx[37] = 912;
        m[0] = (struct scene_mesh_desc){ pos, idx, NULL, 900, 1, 0, NULL };
        m[1] = (struct scene_mesh_desc){ pos, idx, NULL, 900, 20, 0, NULL };
        CHECK(build(&d, NULL, NULL, &err) == -EINVAL, "rejected");
        CHECK(strcmp(err.msg, "meshes[1].indices[37]: 912 out of range (vertex_count 900)") == 0, "msg: %s", err.msg);
}

static void test_nan_and_limits(void)
{
        float pos[9] = { 0, 0, 0, 1, 0, 0, 0, 1, 0 };
        uint32_t idx[3] = { 0, 1, 2 };
        float sph[8] = { 0, 0, 0, 1, 5, 0, 0, NAN };
        struct scene_mesh_desc m = { pos, idx, NULL, 3, 1, 0, NULL };
        struct scene_spheres_desc s = { sph, 2, 0 };
        struct scene_desc d = { .meshes = &m, .mesh_count = 1 };
        struct scene_limits l;
        struct core_error err;

        pos[4] = INFINITY;
        CHECK(build(&d, NULL, NULL, &err) == -EINVAL, "inf rejected");
        CHECK(strcmp(err.msg, "meshes[0].positions[4]: not finite") == 0, "msg: %s", err.msg);
        pos[4] = 0;
        d.sphere_sets = &s;
        d.sphere_set_count = 1;
        CHECK(build(&d, NULL, NULL, &err) == -EINVAL, "nan radius rejected");
        CHECK(strcmp(err.msg, "sphere_sets[0].spheres[1].radius: not finite") == 0, "msg: %s", err.msg);
        sph[7] = 1;
        scene_limits_default(&l);
        l.max_spheres = 1;
        CHECK(build(&d, &l, NULL, &err) == -E2BIG, "sphere limit");
        CHECK(strstr(err.msg, "max_spheres 1") != NULL, "msg: %s", err.msg);
        scene_limits_default(&l);
        l.max_abs_coordinate = 2;
        CHECK(build(&d, &l, NULL, &err) == -E2BIG, "coordinate limit");
        CHECK(strstr(err.msg, "sphere_sets[0].spheres[1].x") != NULL, "msg: %s", err.msg);
        scene_limits_default(&l);
        l.max_material_slot = 0;
        m.material = 1;
        CHECK(build(&d, &l, NULL, &err) == -E2BIG, "material slot limit");
        CHECK(strstr(err.msg, "meshes[0].material") != NULL, "msg: %s", err.msg);
        m.material = 0;
        scene_limits_default(&l);
        l.max_memory_bytes = 100;
        CHECK(build(&d, &l, NULL, &err) == -E2BIG, "memory limit");
        CHECK(strstr(err.msg, "max_memory_bytes") != NULL, "msg: %s", err.msg);
}

static void test_degenerate_and_empty(void)
{
        /* 0: good, 1: repeated index, 2: collinear corners, 3: good */
        float pos[15] = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 2, 0, 0, 1, 1, 1 };
        uint32_t idx[12] = { 0, 1, 2, 1, 1, 2, 0, 1, 3, 0, 2, 4 };
        float sph[8] = { 0, 0, 0, 0, 3, 3, 3, 0.5f };
        struct scene_mesh_desc m = { pos, idx, NULL, 5, 4, 2, NULL };
        struct scene_spheres_desc s = { sph, 2, 0 };
        struct scene_desc d = { .meshes = &m, .mesh_count = 1, .sphere_sets = &s, .sphere_set_count = 1 };
        struct scene_stats st;
        struct core_error err;

        CHECK(build(&d, NULL, &st, &err) == 0, "built: %s", err.msg);
        CHECK(st.triangles == 2 && st.triangles_degenerate == 2, "kept %llu dropped %llu",
              (unsigned long long)st.triangles, (unsigned long long)st.triangles_degenerate);
        CHECK(st.spheres == 1 && st.spheres_degenerate == 1, "spheres %llu/%llu",
              (unsigned long long)st.spheres, (unsigned long long)st.spheres_degenerate);
        CHECK(st.material_slots == 3, "slots %u", st.material_slots);
        /* bounds: triangles span [0,1]^3 (vertex 4 = (1,1,1)), sphere at 3 +- 0.5 */
        CHECK(fabsf(st.bounds_max[0] - 3.5f) < 1e-5f && fabsf(st.bounds_min[0]) < 1e-5f, "bounds x %g..%g",
              (double)st.bounds_min[0], (double)st.bounds_max[0]);
        CHECK(st.memory_bytes > 0, "memory reported");
        m.triangle_count = 1;
        idx[0] = idx[1];
        s.count = 1;
        CHECK(build(&d, NULL, NULL, &err) == -EINVAL, "all degenerate");
        CHECK(strstr(err.msg, "scene: empty") != NULL, "msg: %s", err.msg);
        d.mesh_count = 0;
        d.sphere_set_count = 0;
        CHECK(build(&d, NULL, NULL, &err) == -EINVAL, "empty");
        CHECK(strcmp(err.msg, "scene: empty (no triangles or spheres)") == 0, "msg: %s", err.msg);
}

static void test_refcount_and_normals(void)
{
        float pos[9] = { 0, 0, 0, 1, 0, 0, 0, 1, 0 }, nrm[9] = { 0, 0, 2, 0, 0, 1, 0, 0, 0 };
        uint32_t idx[3] = { 0, 1, 2 };
        struct scene_mesh_desc m = { pos, idx, nrm, 3, 1, 0, NULL };
        struct scene_desc d = { .meshes = &m, .mesh_count = 1, .quality = SCENE_BUILD_HIGH };
        struct scene *s = NULL;
        struct core_error err;

        CHECK(build(&d, NULL, NULL, &err) == -EINVAL, "zero normal");
        CHECK(strcmp(err.msg, "meshes[0].normals[6]: zero length") == 0, "msg: %s", err.msg);
        nrm[8] = 1;
        REQUIRE(scene_create(dev, &d, NULL, &s, NULL, &err) == 0, "%s", err.msg);
        CHECK(scene_get_stats(s)->smooth_meshes == 1, "smooth");
        CHECK(scene_ref(s) == s, "ref");
        scene_free(s);
        CHECK(scene_memory_bytes(s) > 0, "still alive after one unref");
        scene_free(s);
}

int main(void)
{
        struct core_error err;

        REQUIRE(render_device_new(NULL, &dev, &err) == 0, "%s", err.msg);
        printf("%s\n", render_device_describe(dev));
        test_index_out_of_range();
        test_nan_and_limits();
        test_degenerate_and_empty();
        test_refcount_and_normals();
        render_device_free(dev);
        printf("%s\n", rtest_failures ? "FAIL" : "ok");
        return rtest_failures ? 1 : 0;
}
