/* Scene files: every kind of mistake gets a message naming the file and the
 * line:column or the JSON path; defaults; placement; auto-framing against
 * its closed form. */
#include <errno.h>
#include <math.h>
#include <sys/stat.h>

#include "mesh.h"
#include "scenefile.h"
#include "testutil.h"

static int parse(const char *text, struct scene_file **sf, struct core_error *err)
{
        core_error_clear(err);
        *sf = NULL;
        return scene_file_parse(text, strlen(text), "scene.json", test_dir, sf, err);
}

/* Expects text to be rejected with a message containing each needle. */
static void expect_error(const char *text, const char *needle1, const char *needle2)
{
        struct core_error err;
        struct scene_file *sf;
        int r = parse(text, &sf, &err);

        CHECK(r < 0, "accepted: %s", text);
        if (r == 0) {
                scene_file_free(sf);
                return;
        }
        CHECK(err.code == r, "err.code %d, returned %d", err.code, r);
        CHECK_MSG(err.msg, "scene.json");
        CHECK_MSG(err.msg, needle1);
        if (needle2)
                CHECK_MSG(err.msg, needle2);
}

static void test_line_col(void)
{
        const char t[] = "ab\ncd\n\nx";
        unsigned l, c;

        text_line_col(t, sizeof(t) - 1, 0, &l, &c);
        CHECK(l == 1 && c == 1, "%u:%u", l, c);
        text_line_col(t, sizeof(t) - 1, 4, &l, &c);
        CHECK(l == 2 && c == 2, "%u:%u", l, c);
        text_line_col(t, sizeof(t) - 1, 7, &l, &c);
        CHECK(l == 4 && c == 1, "%u:%u", l, c);
}

static void test_syntax(void)
{
        /* The missing comma is before "radius" on line 3, column 25. */
        expect_error("{\n  \"spheres\": [\n    {\"center\": [0, 0, 0] \"radius\": 1}\n  ]\n}\n", "scene.json:3:", NULL);
        /* Strict JSON: no trailing comma, no comments. */
        expect_error("{\"spheres\": [{\"radius\": 1},]}", "scene.json:1:", NULL);
        expect_error("{\n// comment\n\"spheres\": []}", "scene.json:2:", NULL);
        expect_error("{\"spheres\": [{\"radius\": 1}]}\n\n  x", "scene.json:3:3", "after the end");
        expect_error("{\"spheres\": [", "unexpected end of file", NULL);
        expect_error("", "unexpected end of file", NULL);
        expect_error("[1, 2]", "must be an object", NULL);
        /* Nesting deeper than the tokener's limit. */
        char deep[200];
        memset(deep, '[', 100);
        memset(deep + 100, ']', 99);
        deep[199] = '\0';
        expect_error(deep, "scene.json:1:", NULL);
}

static void test_line_column_exact(void)
{
        struct core_error err;
        struct scene_file *sf;

        /* json-c stops at the unexpected character: the quote of "radius". */
        parse("{\n  \"spheres\": [\n    {\"center\": [0, 0, 0] \"radius\": 1}\n  ]\n}\n", &sf, &err);
        CHECK_MSG(err.msg, "scene.json:3:26");
}

static void test_values(void)
{
        expect_error("{\"spheres\": [{}], \"camera\": {\"fvo\": 30}}", "camera.fvo", "unknown key");
        expect_error("{\"spheres\": [{}], \"materials\": [{}, {\"n\": -1}]}", "materials[1].n", "must be > 0, got -1");
        expect_error("{\"spheres\": [{}], \"materials\": [{\"n\": \"high\"}]}", "materials[0].n", "must be a number, got string");
        expect_error("{\"spheres\": [{}], \"materials\": [{\"kd\": [1, 2]}]}", "materials[0].kd", "array of 3 numbers");
        expect_error("{\"spheres\": [{}], \"materials\": [{\"ks\": -0.1}]}", "materials[0].ks", ">= 0");
        expect_error("{\"spheres\": [{}], \"materials\": [{\"kd\": 0.7, \"ks\": 0.5}]}", "materials[0]", "exceeds 1");
        expect_error("{\"spheres\": [{}], \"materials\": [{\"name\": \"a\"}, {\"name\": \"a\"}]}", "materials[1]",
                     "already used");
        expect_error("{\"spheres\": [{\"material\": \"bone\"}]}", "spheres[0].material", "no material named \"bone\"");
        expect_error("{\"spheres\": [{\"material\": 3}]}", "spheres[0].material", "out of range");
        expect_error("{\"spheres\": [{\"radius\": 0}]}", "spheres[0].radius", "must be > 0");
        expect_error("{\"spheres\": [{\"center\": [0, 1e300, 0]}]}", "spheres[0].center", "exceeds");
        expect_error("{\"spheres\": [{}], \"camera\": {\"width\": 0}}", "camera.width", "must be in 1..16384");
        expect_error("{\"spheres\": [{}], \"camera\": {\"width\": 2.5}}", "camera.width", "must be an integer");
        expect_error("{\"spheres\": [{}], \"camera\": {\"fov\": 180}}", "camera.fov", "<= 179");
        expect_error("{\"spheres\": [{}], \"camera\": {\"eye\": [1, 1, 1], \"look_at\": [1, 1, 1]}}", "camera.look_at",
                     "must differ");
        expect_error("{\"spheres\": [{}], \"camera\": {\"up\": [0, 0, 0]}}", "camera.up", "zero vector");
        expect_error("{\"spheres\": [{}], \"lights\": [{\"type\": \"point\"}]}", "lights[0].position", "missing");
        expect_error("{\"spheres\": [{}], \"lights\": [{\"type\": \"laser\", \"position\": [0, 0, 0]}]}", "lights[0].type",
                     "unknown light type \"laser\"");
        expect_error("{\"spheres\": [{}], \"lights\": {}}", "lights", "must be an array, got object");
        /* json-c asserts on array calls on an object: checked before (fuzz finding 9). */
        expect_error("{\"spheres\": [{}], \"materials\": {}}", "materials", "must be an array, got object");
        expect_error("{\"spheres\": [{}], \"materials\": 3}", "materials", "must be an array, got int");
        expect_error("{\"spheres\": [{}], \"integrator\": {\"spp\": 0}}", "integrator.spp", "must be in 1..");
        expect_error("{\"spheres\": [{}], \"output\": {\"format\": \"int\"}}", "output.format", "\"half\" or \"float\"");
        expect_error("{\"spheres\": [{}], \"output\": {\"exr\": \"\"}}", "output.exr", "must not be empty");
        expect_error("{\"spheres\": [{}], \"materials\": [{\"opacity\": 1.01}]}", "materials[0].opacity",
                     "must be <= 1, got 1.01");
        expect_error("{\"spheres\": [{}], \"version\": 2}", "version", "unknown format version 2 (brdfctl reads 1 and 1.2)");
        expect_error("{\"spheres\": [{}], \"version\": 1.1}", "version", "unknown format version 1.1");
        expect_error("{\"spheres\": [{}], \"views\": [{\"name\": \"a\"}, {\"name\": \"a\"}]}", "views[1].name", "\"a\" already used by views[0]");
        expect_error("{\"meshes\": [{}]}", "meshes[0]", "path: missing");
        expect_error("{\"meshes\": [{\"path\": \"nope.stl\"}]}", "meshes[0].path", "No such file");
        expect_error("{\"meshes\": [{\"path\": \"m.obj\", \"scale\": [1, 0, 1]}]}", "meshes[0].scale", "must not be 0");
        expect_error("{\"meshes\": [{\"path\": \"m.obj\", \"rotate\": {\"axis\": [0, 0, 0], \"degrees\": 9}}]}",
                     "meshes[0].rotate.axis", "zero vector");
        expect_error("{}", "no geometry", NULL);
        expect_error("{\"spheres\": []}", "no geometry", NULL);
        /* A broken mesh names the scene path and the mesh file. */
        write_tmp("bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n", 0);
        expect_error("{\"meshes\": [{\"path\": \"bad.off\"}]}", "meshes[0].path", "bad.off");
}

/* Issue 13.13: what json-c lets through is refused with the JSON path. */
static void test_strict(void)
{
        struct core_error err;
        struct scene_file *sf;
        int r;

        /* The error for -1 says the range ends at 2^63-1: 2^63 and 2^64
         * must be refused too (json-c clamps the first, saturates the
         * second). */
        expect_error("{\"spheres\": [{}], \"integrator\": {\"seed\": -1}}", "integrator.seed",
                     "must be in 0..9223372036854775807, got -1");
        expect_error("{\"spheres\": [{}], \"integrator\": {\"seed\": 9223372036854775808}}", "integrator.seed",
                     "must be in 0..9223372036854775807, got 9223372036854775808");
        expect_error("{\"spheres\": [{}], \"integrator\": {\"seed\": 18446744073709551616}}",
                     "scene.json:1:42: integrator.seed", "out of range (more than 64 bits)");
        r = parse("{\"spheres\": [{}], \"integrator\": {\"seed\": 9223372036854775807}}", &sf, &err);
        CHECK(r == 0, "2^63-1: %s", err.msg);
        if (r == 0) {
                CHECK(sf->view.seed == 9223372036854775807ull, "seed %llu", (unsigned long long)sf->view.seed);
                scene_file_free(sf);
        }
        /* smooth is a boolean like every other flag. */
        write_tmp("s.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 0);
        expect_error("{\"meshes\": [{\"path\": \"s.obj\", \"smooth\": 1}]}", "meshes[0].smooth",
                     "must be true or false, got int");
        expect_error("{\"meshes\": [{\"path\": \"s.obj\", \"smooth\": 0.5}]}", "meshes[0].smooth",
                     "must be true or false, got double");
        expect_error("{\"meshes\": [{\"path\": \"s.obj\", \"smooth\": null}]}", "meshes[0].smooth",
                     "must be true or false, got null");
        /* "32." is not JSON (json-c takes it as 32.0). */
        expect_error("{\"spheres\": [{}], \"camera\": {\"fov\": 32.}}", "scene.json:1:37: camera.fov",
                     "not a JSON number");
        expect_error("{\"spheres\": [{\"center\": [0, 1., 0]}]}", "spheres[0].center[1]", "not a JSON number");
        /* Duplicate keys: json-c keeps the last silently. */
        expect_error("{\"spheres\": [{}], \"camera\": {\"fov\": 30,\n \"fov\": 60}}", "scene.json:2:2: camera.fov",
                     "duplicate key (first at line 1, column 30");
        expect_error("{\"spheres\": [{\"radius\": 1}, {\"radius\": 1, \"radius\": 2}]}", "spheres[1].radius",
                     "duplicate key");
        expect_error("{\"spheres\": [{}], \"spheres\": [{}]}", "scene.json:1:19: spheres", "duplicate key");
        /* json-c takes single-quoted keys; JSON does not (and a double
         * quote inside one once made the strict scan read past the text:
         * tests/fuzz/regress/scene/single-quoted-key). A single-quoted
         * value json-c refuses itself ("unexpected character"). */
        expect_error("{'spheres': [{}]}", "scene.json:1:2", "a single-quoted string (JSON strings take double quotes)");
        expect_error("{'\"\\\\':1}", "scene.json:1:2", "single-quoted string");
        /* The same key spelt with an escape is the same key. */
        expect_error("{\"spheres\": [{}], \"camera\": {\"fov\": 30, \"f\\u006fv\": 60}}", "camera.fov",
                     "duplicate key");
        /* The same key in sibling objects, or a key-like string value, is fine. */
        r = parse("{\"spheres\": [{\"radius\": 1}, {\"radius\": 2}], \"description\": \"radius\","
                  " \"materials\": [{\"name\": \"name\"}]}", &sf, &err);
        CHECK(r == 0, "siblings: %s", err.msg);
        if (r == 0)
                scene_file_free(sf);
}

/* Issue 13.15: numbers in messages show the difference from the limit. */
static void test_message_digits(void)
{
        expect_error("{\"spheres\": [{}], \"materials\": [{\"n\": 1000000.0001}]}", "materials[0].n",
                     "must be <= 1000000, got 1000000.0001");
        expect_error("{\"spheres\": [{}], \"materials\": [{\"kd\": 0.6, \"ks\": 0.4000001}]}", "materials[0]",
                     "kd + ks = 1.0000001 in channel 0 exceeds 1");
        expect_error("{\"spheres\": [{}], \"lights\": [{\"type\": \"spot\", \"position\": [0, 0, 1], "
                     "\"direction\": [0, 0, -1], \"outer_deg\": 89.99999}, {\"type\": \"spot\", \"position\": [0, 0, 1], "
                     "\"direction\": [0, 0, -1], \"outer_deg\": 90.0000001}]}",
                     "lights[1].outer_deg", "got 90.0000001");
        expect_error("{\"spheres\": [{\"center\": [20000000, 0, 0]}]}", "spheres[0].center",
                     "|20000000| exceeds 10000000");
}

/* One light in an otherwise valid scene; returns it through *sf. */
static int parse_light_json(const char *light, struct scene_file **sf, struct core_error *err)
{
        char text[1024];

        snprintf(text, sizeof(text), "{\"spheres\": [{}], \"lights\": [{\"type\": \"point\", \"position\": [0, 0, 9]}, %s]}",
                 light);
        return parse(text, sf, err);
}

static void expect_light_error(const char *light, const char *needle1, const char *needle2)
{
        char text[1024];

        snprintf(text, sizeof(text), "{\"spheres\": [{}], \"lights\": [{\"type\": \"point\", \"position\": [0, 0, 9]}, %s]}",
                 light);
        expect_error(text, needle1, needle2);
}

/* Issue 13.12: the daemon's rules (proto/validate.h, the code brdfd runs)
 * refuse here, before upload, what brdfd would refuse after it. */
static void test_shared_rules(void)
{
        struct core_error err;
        struct scene_file *sf;
        int r;

        /* fov: the documented (0, 179] is the daemon's range. */
        r = parse("{\"spheres\": [{}], \"camera\": {\"fov\": 179}}", &sf, &err);
        CHECK(r == 0, "fov 179: %s", err.msg);
        if (r == 0)
                scene_file_free(sf);
        expect_error("{\"spheres\": [{}], \"camera\": {\"fov\": 1e-50}}", "camera.fov", "(0 in single precision)");
        /* Coordinates: brdfd's max_abs_coordinate, not 1e9. */
        expect_error("{\"spheres\": [{\"center\": [0, -1.5e7, 0]}]}", "spheres[0].center",
                     "|-15000000| exceeds 10000000 (brdfd's max_abs_coordinate)");
        expect_error("{\"spheres\": [{\"radius\": 2e7}]}", "spheres[0].radius", "must be <= 10000000, got 20000000");
        expect_error("{\"spheres\": [{\"radius\": 1e-50}]}", "spheres[0].radius", "0 in single precision");
        write_tmp("m.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 0);
        /* Placed in double (brdfc_mesh.origin): the vertex is 9999999.9 + 1 exactly. */
        expect_error("{\"meshes\": [{\"path\": \"m.obj\", \"fit\": 1, \"translate\": [9999999.9, 0, 0]}]}",
                     "meshes[0].path: ", "m.obj: after placement, vertex 1: |10000000.9| exceeds max_abs_coordinate 10000000");
        /* Only zero-area triangles: the daemon drops them all; the file is named. */
        write_tmp("flat.off", "OFF\n4 2 0\n0 0 0\n1 0 0\n2 0 0\n3 0 0\n3 0 1 2\n3 1 2 3\n", 0);
        expect_error("{\"meshes\": [{\"path\": \"flat.off\"}]}", "meshes[0].path: ",
                     "flat.off: all 2 triangles are degenerate");
        /* A direction that is 0 in float cannot be normalized. */
        expect_light_error("{\"type\": \"directional\", \"direction\": [1e-300, 0, 0]}", "lights[1].direction",
                           "length 1e-300 is 0 in single precision");
        expect_light_error("{\"type\": \"spot\", \"position\": [0, 0, 1], \"direction\": [0, 1e-46, 0], \"outer_deg\": 30}",
                           "lights[1].direction", "0 in single precision");
        /* Spot cone in float: 89.99999999 is 90. */
        expect_light_error("{\"type\": \"spot\", \"position\": [0, 0, 1], \"direction\": [0, 0, -1], "
                           "\"outer_deg\": 89.99999999}",
                           "lights[1].outer_deg", "got 89.99999999 (90 in single precision)");
        /* Tiny perpendicular edges: an area that underflows, not "parallel". */
        expect_light_error("{\"type\": \"rect\", \"corner\": [0, 0, 0], \"u\": [1e-25, 0, 0], \"v\": [0, 1e-25, 0]}",
                           "lights[1].v: the area |u x v| = 1e-50 is 0 in single precision", NULL);
        /* Camera: an eye straight above the target with the default up. */
        expect_error("{\"spheres\": [{}], \"camera\": {\"eye\": [0, 10, 0], \"look_at\": [0, 0, 0]}}",
                     "camera.up: [0, 1, 0] is parallel to the view direction", NULL);
        expect_error("{\"spheres\": [{}], \"camera\": {\"eye\": [0, 1e-50, 0], \"look_at\": [0, 0, 0]}}",
                     "camera.look_at: must differ from eye (they are equal in single precision)", NULL);
        /* Auto-framing looks from +z, slightly above: an up along it is named too. */
        expect_error("{\"spheres\": [{}], \"camera\": {\"up\": [0, 0.25, 1]}}", "camera.up", "auto-framing");
        r = parse("{\"spheres\": [{}], \"camera\": {\"eye\": [0, 10, 0], \"look_at\": [0, 0, 0], \"up\": [0, 0, -1]}}",
                  &sf, &err);
        CHECK(r == 0, "eye above with up -z: %s", err.msg);
        if (r == 0)
                scene_file_free(sf);
}

static bool eq3(const double a[3], double x, double y, double z)
{
        return a[0] == x && a[1] == y && a[2] == z;
}

/* Each kind with every key: the values land in the struct brdfc_light
 * fields the library sends (lights[1]: lights[0] is a plain point). */
static void test_light_kinds(void)
{
        struct core_error err;
        struct scene_file *sf;
        const struct brdfc_light *l;
        int r;

        r = parse_light_json("{\"type\": \"spot\", \"position\": [1, 2, 3], \"direction\": [0, 0, -1], "
                             "\"inner_deg\": 20, \"outer_deg\": 30, \"intensity\": [4, 5, 6]}", &sf, &err);
        CHECK(r == 0, "spot: %s", err.msg);
        if (r == 0) {
                CHECK(sf->view.n_lights == 2, "%u lights", sf->view.n_lights);
                l = &sf->view.lights[1];
                CHECK(l->type == BRDFC_LIGHT_SPOT, "type %d", l->type);
                CHECK(eq3(l->position, 1, 2, 3) && eq3(l->direction, 0, 0, -1), "spot position/direction");
                CHECK(l->spot_inner_deg == 20 && l->spot_outer_deg == 30, "cone %g %g", l->spot_inner_deg,
                      l->spot_outer_deg);
                CHECK(eq3(l->intensity, 4, 5, 6), "spot intensity");
                CHECK(!l->no_shadows && !sf->view.lights[0].no_shadows, "shadows default on");
                scene_file_free(sf);
        }
        /* inner_deg defaults to outer_deg (hard edge); a number is grey. */
        r = parse_light_json("{\"type\": \"spot\", \"position\": [0, 0, 1], \"direction\": [0, 1, 0], "
                             "\"outer_deg\": 45, \"intensity\": 2, \"shadows\": false}", &sf, &err);
        CHECK(r == 0, "spot defaults: %s", err.msg);
        if (r == 0) {
                l = &sf->view.lights[1];
                CHECK(l->spot_inner_deg == 45 && l->spot_outer_deg == 45, "cone %g %g", l->spot_inner_deg,
                      l->spot_outer_deg);
                CHECK(eq3(l->intensity, 2, 2, 2), "grey intensity");
                CHECK(l->no_shadows, "shadows false -> no_shadows");
                scene_file_free(sf);
        }
        r = parse_light_json("{\"type\": \"rect\", \"corner\": [-1, 2, -1], \"u\": [2, 0, 0], \"v\": [0, 0, 2], "
                             "\"radiance\": [1, 0.5, 0.25], \"shadows\": true}", &sf, &err);
        CHECK(r == 0, "rect: %s", err.msg);
        if (r == 0) {
                l = &sf->view.lights[1];
                CHECK(l->type == BRDFC_LIGHT_RECT, "type %d", l->type);
                CHECK(eq3(l->position, -1, 2, -1) && eq3(l->rect_u, 2, 0, 0) && eq3(l->rect_v, 0, 0, 2),
                      "rect corner/edges");
                CHECK(eq3(l->intensity, 1, 0.5, 0.25) && !l->no_shadows, "rect radiance");
                scene_file_free(sf);
        }
        r = parse_light_json("{\"type\": \"rect\", \"corner\": [0, 0, 0], \"u\": [1, 0, 0], \"v\": [0, 1, 0], "
                             "\"intensity\": 3}", &sf, &err);
        CHECK(r == 0, "rect intensity: %s", err.msg);
        if (r == 0) {
                CHECK(eq3(sf->view.lights[1].intensity, 3, 3, 3), "rect intensity synonym");
                scene_file_free(sf);
        }
        r = parse_light_json("{\"type\": \"environment\", \"radiance\": 0.5}", &sf, &err);
        CHECK(r == 0, "environment: %s", err.msg);
        if (r == 0) {
                l = &sf->view.lights[1];
                CHECK(l->type == BRDFC_LIGHT_ENVIRONMENT && eq3(l->intensity, 0.5, 0.5, 0.5), "environment");
                scene_file_free(sf);
        }
        r = parse_light_json("{\"type\": \"environment\"}", &sf, &err);
        CHECK(r == 0, "environment default: %s", err.msg);
        if (r == 0) {
                CHECK(eq3(sf->view.lights[1].intensity, 1, 1, 1), "environment default radiance 1");
                scene_file_free(sf);
        }
        r = parse_light_json("{\"type\": \"directional\", \"direction\": [0, -1, 0], \"shadows\": false}", &sf,
                             &err);
        CHECK(r == 0, "directional: %s", err.msg);
        if (r == 0) {
                CHECK(sf->view.lights[1].no_shadows && eq3(sf->view.lights[1].direction, 0, -1, 0),
                      "directional no_shadows");
                scene_file_free(sf);
        }
}

/* Every mistake names lights[1] and the key. */
static void test_light_errors(void)
{
        static const char spot[] = "\"type\": \"spot\", \"position\": [0, 0, 1], \"direction\": [0, 0, -1]";
        char t[512];

        snprintf(t, sizeof(t), "{%s, \"inner_deg\": 20, \"outer_deg\": 95}", spot);
        expect_light_error(t, "lights[1].outer_deg: must be in [inner_deg, 90), got 95", NULL);
        snprintf(t, sizeof(t), "{%s, \"inner_deg\": 20, \"outer_deg\": 10}", spot);
        expect_light_error(t, "lights[1].outer_deg: must be in [inner_deg, 90), got 10 (inner_deg 20)", NULL);
        snprintf(t, sizeof(t), "{%s, \"outer_deg\": 90}", spot);
        expect_light_error(t, "lights[1].outer_deg", "got 90");
        snprintf(t, sizeof(t), "{%s, \"inner_deg\": -1, \"outer_deg\": 30}", spot);
        expect_light_error(t, "lights[1].inner_deg", "must be in [0, 90), got -1");
        snprintf(t, sizeof(t), "{%s}", spot);
        expect_light_error(t, "lights[1].outer_deg", "missing");
        snprintf(t, sizeof(t), "{%s, \"outer_deg\": \"wide\"}", spot);
        expect_light_error(t, "lights[1].outer_deg", "must be a number, got string");
        expect_light_error("{\"type\": \"spot\", \"direction\": [0, 0, -1], \"outer_deg\": 30}", "lights[1].position",
                           "missing");
        expect_light_error("{\"type\": \"spot\", \"position\": [0, 0, 1], \"outer_deg\": 30}", "lights[1].direction",
                           "missing");
        expect_light_error("{\"type\": \"spot\", \"position\": [0, 0, 1], \"direction\": [0, 0, 0], \"outer_deg\": 30}",
                           "lights[1].direction", "zero vector");
        snprintf(t, sizeof(t), "{%s, \"outer_deg\": 30, \"intensity\": -1}", spot);
        expect_light_error(t, "lights[1].intensity", "must be >= 0");
        expect_light_error("{\"type\": \"rect\", \"u\": [1, 0, 0], \"v\": [0, 1, 0]}", "lights[1].corner", "missing");
        expect_light_error("{\"type\": \"rect\", \"corner\": [0, 0, 0], \"v\": [0, 1, 0]}", "lights[1].u", "missing");
        expect_light_error("{\"type\": \"rect\", \"corner\": [0, 0, 0], \"u\": [1, 0, 0]}", "lights[1].v", "missing");
        expect_light_error("{\"type\": \"rect\", \"corner\": [0, 0, 0], \"u\": [0, 0, 0], \"v\": [0, 1, 0]}",
                           "lights[1].u", "zero vector");
        expect_light_error("{\"type\": \"rect\", \"corner\": [0, 0, 0], \"u\": [1, 0, 0], \"v\": [-2, 0, 0]}",
                           "lights[1].v", "parallel to u");
        expect_light_error("{\"type\": \"rect\", \"corner\": [0, 0, 0], \"u\": [1, 0, 0], \"v\": [0, 1, 0], "
                           "\"radiance\": 1, \"intensity\": 1}",
                           "lights[1].intensity", "not both");
        expect_light_error("{\"type\": \"environment\", \"radiance\": [1, -0.5, 1]}", "lights[1].radiance",
                           "must be >= 0");
        expect_light_error("{\"type\": \"environment\", \"radiance\": [1, 1]}", "lights[1].radiance", "array of 3");
        expect_light_error("{\"type\": \"environment\", \"position\": [0, 0, 0]}", "lights[1].position",
                           "not used by type \"environment\"");
        expect_light_error("{\"type\": \"point\", \"position\": [0, 0, 0], \"inner_deg\": 3}", "lights[1].inner_deg",
                           "not used by type \"point\"");
        expect_light_error("{\"type\": \"point\", \"position\": [0, 0, 0], \"radiance\": 3}", "lights[1].radiance",
                           "not used by type \"point\"");
        expect_light_error("{\"type\": \"point\", \"position\": [0, 0, 0], \"shadow\": false}", "lights[1].shadow",
                           "unknown key");
        expect_light_error("{\"type\": \"point\", \"position\": [0, 0, 0], \"shadows\": 0}", "lights[1].shadows",
                           "must be true or false, got int");
        expect_light_error("{\"type\": \"directional\", \"direction\": [0, 0, 0]}", "lights[1].direction",
                           "zero vector");
        expect_light_error("{\"type\": 5}", "lights[1].type", "must be a string");
}

static void test_defaults(void)
{
        struct core_error err;
        struct scene_file *sf;
        int r = parse("{\"spheres\": [{\"center\": [1, 2, 3], \"radius\": 2}]}", &sf, &err);

        CHECK(r == 0, "%s", err.msg);
        if (r < 0)
                return;
        const struct brdfc_view *v = &sf->view;
        CHECK(v->camera.width == 640 && v->camera.height == 480, "%ux%u", v->camera.width, v->camera.height);
        CHECK(v->spp == 16 && strcmp(v->integrator, "direct") == 0, "spp %u integrator %s", v->spp, v->integrator);
        CHECK(v->n_materials == 1 && v->n_lights == 1, "%u materials %u lights", v->n_materials, v->n_lights);
        CHECK(v->lights[0].type == BRDFC_LIGHT_DIRECTIONAL, "default light type %d", v->lights[0].type);
        CHECK(v->materials[0].kd[0] + v->materials[0].ks[0] <= 1.0, "default material breaks energy");
        CHECK(sf->camera_auto, "camera not auto");
        /* Auto-framing: look at the box centre from distance
         * 1.1 * r / sin(h), r = half diagonal of the sphere's box
         * (sqrt(3) * 2), h = half the vertical fov (40 deg; width > height). */
        double r_b = sqrt(3.0) * 2.0, h = 20.0 * M_PI / 180.0;
        double d = 0;
        for (int k = 0; k < 3; k++)
                d += (v->camera.eye[k] - v->camera.look_at[k]) * (v->camera.eye[k] - v->camera.look_at[k]);
        CHECK_NEAR(sqrt(d), 1.1 * r_b / sin(h), 1e-9);
        CHECK_NEAR(v->camera.look_at[0], 1.0, 1e-12);
        CHECK_NEAR(v->camera.look_at[1], 2.0, 1e-12);
        CHECK_NEAR(v->camera.look_at[2], 3.0, 1e-12);
        CHECK(sf->out_exr == NULL && sf->out_png == NULL, "outputs without output section");
        scene_file_free(sf);

        /* normalization "none" lifts the kd + ks <= 1 rule (classic model). */
        r = parse("{\"spheres\": [{}], \"shading\": {\"normalization\": \"none\"}, \"materials\": [{\"kd\": 0.7, \"ks\": 0.5}]}",
                  &sf, &err);
        CHECK(r == 0, "%s", err.msg);
        scene_file_free(sf);
}

/* A 2 x 4 x 6 box at (10, 10, 10) as OBJ: center + fit 1 scales it by 1/6,
 * rotate 90 deg about z swaps x and y extents, translate moves it. */
static void test_placement(void)
{
        static const char box[] =
                "v 10 10 10\nv 12 10 10\nv 12 14 10\nv 10 14 10\nv 10 10 16\nv 12 10 16\nv 12 14 16\nv 10 14 16\n"
                "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n";
        struct core_error err;
        struct scene_file *sf;
        double lo[3], hi[3];
        int r;

        write_tmp("m.obj", box, 0);
        r = parse("{\"meshes\": [{\"path\": \"m.obj\", \"center\": true, \"fit\": 1,"
                  " \"rotate\": {\"axis\": [0, 0, 1], \"degrees\": 90}, \"translate\": [1, 2, 3]}],"
                  " \"output\": {\"exr\": \"out/x.exr\", \"png\": \"/abs/x.png\"}}",
                  &sf, &err);
        CHECK(r == 0, "%s", err.msg);
        if (r < 0)
                return;
        CHECK(sf->scene.n_meshes == 1 && sf->scene.meshes[0].n_triangles == 12, "mesh not imported");
        mesh_bounds(&sf->scene.meshes[0], lo, hi);
        /* extents after fit: x 2/6, y 4/6, z 1; rotated: x 4/6, y 2/6 */
        CHECK_NEAR(lo[0], 1.0 - 2.0 / 6.0, 1e-6);
        CHECK_NEAR(hi[0], 1.0 + 2.0 / 6.0, 1e-6);
        CHECK_NEAR(lo[1], 2.0 - 1.0 / 6.0, 1e-6);
        CHECK_NEAR(hi[1], 2.0 + 1.0 / 6.0, 1e-6);
        CHECK_NEAR(lo[2], 2.5, 1e-6);
        CHECK_NEAR(hi[2], 3.5, 1e-6);
        char want[600];
        snprintf(want, sizeof(want), "%s/out/x.exr", test_dir);
        CHECK(sf->out_exr && strcmp(sf->out_exr, want) == 0, "out_exr %s", sf->out_exr);
        CHECK(sf->out_png && strcmp(sf->out_png, "/abs/x.png") == 0, "out_png %s", sf->out_png);
        scene_file_free(sf);
}

/* "smooth": true on an STL with facet normals (#13.2): the corners that
 * STL repeats per facet are welded (24 -> 6 for the octahedron) and every
 * normal is the average of its faces' (by symmetry the corner's
 * direction); without it the facet normals stay. It works on a file with
 * non-unit normals too (#13.3). Placement follows the smoothing. */
static void test_smooth_stl(void)
{
        static const char *const scenes[] = {
                "{\"meshes\": [{\"path\": \"oct.stl\"}]}",
                "{\"meshes\": [{\"path\": \"oct.stl\", \"smooth\": true}]}",
                "{\"meshes\": [{\"path\": \"oct100.stl\", \"smooth\": true, \"scale\": 2}]}",
        };
        struct core_error err;
        struct scene_file *sf;

        write_octahedron_stl("oct.stl", 1.0f);
        write_octahedron_stl("oct100.stl", 100.0f);
        for (int i = 0; i < 3; i++) {
                const struct brdfc_mesh *m;
                double scale = i == 2 ? 2.0 : 1.0;

                CHECK(parse(scenes[i], &sf, &err) == 0, "%s: %s", scenes[i], err.msg);
                if (!sf)
                        continue;
                m = &sf->scene.meshes[0];
                CHECK(m->n_triangles == 8, "%s: %u triangles", scenes[i], m->n_triangles);
                CHECK(m->n_vertices == (i == 0 ? 24u : 6u), "%s: %u vertices", scenes[i], m->n_vertices);
                for (uint32_t v = 0; v < m->n_vertices; v++)
                        for (int k = 0; k < 3; k++) {
                                float n = m->normals[3 * v + k], p = m->positions[3 * v + k];

                                if (i == 0)
                                        CHECK_NEAR(fabsf(n), 1.0 / sqrt(3.0), 1e-6);
                                else
                                        CHECK_NEAR(n, p / scale, 1e-6);
                        }
                scene_file_free(sf);
        }
}

static void test_caps(void)
{
        struct brdfc_caps caps;
        struct core_error err;
        struct scene_file *sf;
        int r;

        memset(&caps, 0, sizeof(caps));
        strcpy(caps.models[caps.n_models++], "phong");
        strcpy(caps.models[caps.n_models++], "blinn");
        strcpy(caps.integrators[caps.n_integrators++], "direct");
        caps.limits.max_width = 1024;
        caps.limits.max_height = 1024;
        r = parse("{\"spheres\": [{}], \"materials\": [{\"model\": \"phong\"}, {\"model\": \"blin\"}]}", &sf, &err);
        CHECK(r == 0, "%s", err.msg);
        if (r == 0) {
                CHECK(scene_file_check_caps(sf, &caps, &err) < 0, "unknown model accepted");
                CHECK_MSG(err.msg, "scene.json: materials[1].model: unknown model \"blin\"");
                CHECK_MSG(err.msg, "phong, blinn");
                scene_file_free(sf);
        }
        r = parse("{\"spheres\": [{}], \"materials\": [{\"model\": \"blinn\"}], \"camera\": {\"width\": 2048}}", &sf, &err);
        CHECK(r == 0, "%s", err.msg);
        if (r == 0) {
                CHECK(scene_file_check_caps(sf, &caps, &err) < 0, "width over the limit accepted");
                CHECK_MSG(err.msg, "camera.width: 2048 exceeds brdfd's max_width = 1024");
                scene_file_free(sf);
        }
        /* The configured geometry limits from HelloReply, the mesh named. */
        write_tmp("t.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", 0);
        caps.limits.max_triangles = 3;
        caps.limits.max_spheres = 1;
        r = parse("{\"meshes\": [{\"path\": \"t.obj\"}, {\"path\": \"t.obj\"}], \"materials\": [{\"model\": \"blinn\"}]}",
                  &sf, &err);
        CHECK(r == 0, "%s", err.msg);
        if (r == 0) {
                CHECK(scene_file_check_caps(sf, &caps, &err) == -E2BIG, "max_triangles not checked");
                CHECK_MSG(err.msg, "scene.json: meshes[1].path: ");
                CHECK_MSG(err.msg, "t.obj: 2 triangles bring the scene to 4, more than brdfd's max_triangles = 3");
                scene_file_free(sf);
        }
        r = parse("{\"spheres\": [{}, {}], \"time_budget_ms\": 5000, \"materials\": [{\"model\": \"blinn\"}]}", &sf,
                  &err);
        CHECK(r == 0, "%s", err.msg);
        if (r == 0) {
                CHECK(scene_file_check_caps(sf, &caps, &err) == -E2BIG, "max_spheres not checked");
                CHECK_MSG(err.msg, "spheres: 2 exceed brdfd's max_spheres = 1");
                caps.limits.max_spheres = 0;
                caps.limits.max_time_budget_ms = 1000;
                CHECK(scene_file_check_caps(sf, &caps, &err) == -E2BIG, "max_time_budget_ms not checked");
                CHECK_MSG(err.msg, "time_budget_ms: 5000 exceeds brdfd's max_time_budget_ms = 1000");
                scene_file_free(sf);
        }
}

static void test_demo_scene(const char *path)
{
        struct core_error err;
        struct scene_file *sf;
        int r = scene_file_load(path, &sf, &err);

        CHECK(r == 0, "%s", err.msg);
        if (r < 0)
                return;
        CHECK(sf->scene.n_meshes == 6 && sf->view.n_materials == 6, "%u meshes %u materials", sf->scene.n_meshes,
              sf->view.n_materials);
        /* Six distinct models, one per mesh, left to right. */
        for (uint32_t i = 0; i < sf->scene.n_meshes; i++) {
                CHECK(sf->scene.meshes[i].material == i, "mesh %u material %u", i, sf->scene.meshes[i].material);
                for (uint32_t j = 0; j < i; j++)
                        CHECK(strcmp(sf->view.materials[i].model, sf->view.materials[j].model) != 0, "model repeated");
                if (i > 0) {
                        double lo0[3], hi0[3], lo1[3], hi1[3];

                        mesh_bounds(&sf->scene.meshes[i - 1], lo0, hi0);
                        mesh_bounds(&sf->scene.meshes[i], lo1, hi1);
                        CHECK(hi0[0] < lo1[0], "femurs %u and %u overlap", i - 1, i);
                }
        }
        scene_file_free(sf);
}

/* Lines in path (the helper script below writes one per import). */
static int count_lines(const char *path)
{
        FILE *f = fopen(path, "r");
        int n = 0, ch;

        if (!f)
                return 0;
        while ((ch = fgetc(f)) != EOF)
                n += ch == '\n';
        fclose(f);
        return n;
}

/* A file referenced by several meshes is imported once per scene (per
 * "smooth"): the importer helper is a script that counts its runs and then
 * is brdfctl's importer mode. Three meshes of one file, one smoothed: two
 * imports; the copies equal what an import of their own gives. */
static void test_import_once(const char *brdfctl)
{
        char script[300], counter[300], text[600];
        struct scene_file *sf = NULL, *one = NULL;
        struct core_error err;
        FILE *f;

        write_octahedron_stl("once.stl", 1.0f);
        snprintf(counter, sizeof(counter), "%s/imports.txt", test_dir);
        snprintf(script, sizeof(script), "%s/count-imports.sh", test_dir);
        f = fopen(script, "w");
        CHECK(f != NULL, "%s", script);
        if (!f)
                return;
        fprintf(f, "#!/bin/sh\necho \"$3\" >>'%s'\nexec '%s' \"$@\"\n", counter, brdfctl);
        fclose(f);
        CHECK(chmod(script, 0755) == 0, "chmod %s", script);
        mesh_import_set_helper(script);
        snprintf(text, sizeof(text),
                 "{\"meshes\": [{\"path\": \"once.stl\", \"translate\": [1, 0, 0]},"
                 " {\"path\": \"%s/once.stl\", \"translate\": [1, 0, 0]},"
                 " {\"path\": \"once.stl\", \"smooth\": true}]}", test_dir);
        CHECK(parse(text, &sf, &err) == 0, "three meshes of one file: %s", err.msg);
        CHECK(count_lines(counter) == 2, "%d imports for one file twice and once smoothed, want 2",
              count_lines(counter));
        CHECK(parse("{\"meshes\": [{\"path\": \"once.stl\", \"smooth\": true}]}", &one, &err) == 0,
              "one mesh: %s", err.msg);
        CHECK(count_lines(counter) == 3, "a new scene imports again: %d", count_lines(counter));
        if (sf && one && sf->scene.n_meshes == 3) {
                const struct brdfc_mesh *a = &sf->scene.meshes[0], *b = &sf->scene.meshes[1],
                                        *c = &sf->scene.meshes[2], *d = &one->scene.meshes[0];

                CHECK(a->n_vertices == 24 && b->n_vertices == 24 &&
                              memcmp(a->positions, b->positions, sizeof(float) * 3 * 24) == 0 &&
                              memcmp(a->normals, b->normals, sizeof(float) * 3 * 24) == 0 &&
                              memcmp(a->indices, b->indices, sizeof(uint32_t) * 3 * 8) == 0,
                      "the copy differs from the first mesh of the file");
                CHECK(c->n_vertices == 6 && d->n_vertices == 6 &&
                              memcmp(c->positions, d->positions, sizeof(float) * 3 * 6) == 0 &&
                              memcmp(c->normals, d->normals, sizeof(float) * 3 * 6) == 0,
                      "the smoothed mesh differs from a smoothed import of its own");
        }
        scene_file_free(sf);
        scene_file_free(one);
        mesh_import_set_helper(NULL);
}

int main(int argc, char **argv)
{
        test_dir_init();
        test_line_col();
        test_syntax();
        test_line_column_exact();
        test_values();
        test_strict();
        test_message_digits();
        test_defaults();
        test_light_kinds();
        test_light_errors();
        test_shared_rules();
        test_placement();
        test_smooth_stl();
        test_caps();
        if (argc > 1)
                test_demo_scene(argv[1]);
        if (argc > 2)
                test_import_once(argv[2]);
        test_dir_cleanup();
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
