/* Fuzz target 2: scene JSON files (client/scenefile.c over json-c, and the
 * mesh imports a scene file asks for).
 *
 * scene_file_parse() gets the input as the text of "fuzz.json" whose
 * directory holds two tiny meshes (tri.obj, quad.stl), so seeds that name
 * them reach the import and transform code. The seed corpus has complete
 * scenes; the fuzzer mutates keys, numbers and nesting.
 *
 * Invariants of an accepted scene (what the loader promises brdfctl and
 * the daemon): at least one mesh or sphere; every mesh passes
 * mesh_validate(); every material index in range of the materials; the
 * camera's size, field of view and spp within the file limits; every
 * number finite. A rejected scene says why, naming the file. */
#include <errno.h>
#include <math.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "harness.h"
#include "mesh.h"
#include "scenefile.h"

static char dir[256];
static char obj_path[320], stl_path[320];

static const char tri_obj[] = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
static const char quad_stl[] =
        "solid q\n"
        "facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 1 1 0\nendloop\nendfacet\n"
        "facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\n"
        "endsolid q\n";

static void cleanup(void)
{
        unlink(obj_path);
        unlink(stl_path);
        rmdir(dir);
}

static void put(const char *path, const char *text)
{
        FILE *f = fopen(path, "w");

        if (!f || fputs(text, f) < 0 || fclose(f) != 0) {
                perror(path);
                abort();
        }
}

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
        const char *base = access("/dev/shm", W_OK) == 0 ? "/dev/shm" : "/tmp";

        snprintf(dir, sizeof(dir), "%s/brdfd-fuzz-scene-XXXXXX", base);
        if (!mkdtemp(dir)) {
                perror("mkdtemp");
                abort();
        }
        snprintf(obj_path, sizeof(obj_path), "%s/tri.obj", dir);
        snprintf(stl_path, sizeof(stl_path), "%s/quad.stl", dir);
        put(obj_path, tri_obj);
        put(stl_path, quad_stl);
        atexit(cleanup);
        return 0;
}

static bool finite3(const double v[3])
{
        return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]);
}

static void check_view(const struct brdfc_view *v)
{
        const struct brdfc_camera *c = &v->camera;

        FUZZ_CHECK(v->n_materials >= 1 && v->n_materials <= SCENE_MAX_MATERIALS, "%u materials",
                   v->n_materials);
        FUZZ_CHECK(v->n_lights <= SCENE_MAX_LIGHTS, "%u lights", v->n_lights);
        FUZZ_CHECK(c->width >= 1 && c->width <= SCENE_MAX_SIZE && c->height >= 1 &&
                           c->height <= SCENE_MAX_SIZE,
                   "camera %ux%u", c->width, c->height);
        FUZZ_CHECK(c->fov_deg > 0 && c->fov_deg < 180, "fov %g", c->fov_deg);
        FUZZ_CHECK(finite3(c->eye) && finite3(c->look_at) && finite3(c->up), "camera not finite");
        FUZZ_CHECK(c->eye[0] != c->look_at[0] || c->eye[1] != c->look_at[1] ||
                           c->eye[2] != c->look_at[2],
                   "eye == look_at accepted");
        FUZZ_CHECK(v->spp >= 1 && v->spp <= SCENE_MAX_SPP, "spp %u", v->spp);
        FUZZ_CHECK(finite3(v->ambient), "ambient not finite");
        for (uint32_t i = 0; i < v->n_materials; i++) {
                const struct brdfc_material *m = &v->materials[i];

                FUZZ_CHECK(isfinite(m->n) && m->n > 0 && m->n <= SCENE_N_MAX, "materials[%u].n = %g",
                           i, m->n);
                FUZZ_CHECK(finite3(m->kd) && finite3(m->ks) && finite3(m->ka),
                           "materials[%u] colour not finite", i);
                FUZZ_CHECK(memchr(m->model, '\0', sizeof(m->model)) != NULL, "model not terminated");
        }
        for (uint32_t i = 0; i < v->n_lights; i++)
                FUZZ_CHECK(finite3(v->lights[i].position) && finite3(v->lights[i].direction) &&
                                   finite3(v->lights[i].intensity),
                           "lights[%u] not finite", i);
}

static void check_scene(const struct scene_file *sf)
{
        const struct brdfc_scene *s = &sf->scene;
        uint32_t nmat = sf->view.n_materials;

        FUZZ_CHECK(s->n_meshes + s->n_spheres > 0, "a scene without geometry was accepted");
        FUZZ_CHECK(s->n_meshes <= SCENE_MAX_MESHES && s->n_spheres <= SCENE_MAX_SPHERES,
                   "%u meshes, %u spheres", s->n_meshes, s->n_spheres);
        for (uint32_t i = 0; i < s->n_meshes; i++) {
                struct core_error err = { 0 };

                FUZZ_CHECK(mesh_validate(&s->meshes[i], "mesh", &err) == 0,
                           "meshes[%u] accepted but invalid: %s", i, err.msg);
                FUZZ_CHECK(s->meshes[i].material < nmat, "meshes[%u].material %u of %u", i,
                           s->meshes[i].material, nmat);
        }
        for (uint32_t i = 0; i < s->n_spheres; i++) {
                const struct brdfc_sphere *sp = &s->spheres[i];

                FUZZ_CHECK(finite3(sp->center) && isfinite(sp->radius) && sp->radius > 0,
                           "spheres[%u] accepted with radius %g", i, sp->radius);
                FUZZ_CHECK(sp->material < nmat, "spheres[%u].material %u of %u", i, sp->material,
                           nmat);
        }
        check_view(&sf->view);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
        struct core_error err = { 0 };
        struct scene_file *sf = NULL;
        int r;

        r = scene_file_parse((const char *)data, size, "fuzz.json", dir, &sf, &err);
        if (r == 0) {
                FUZZ_CHECK(sf != NULL, "success without a scene");
                check_scene(sf);
                scene_file_free(sf);
                return 0;
        }
        FUZZ_CHECK(r < 0, "scene_file_parse returned %d", r);
        FUZZ_CHECK(sf == NULL, "scene returned on failure");
        FUZZ_CHECK(strncmp(err.msg, "fuzz.json", 9) == 0 || r == -ENOMEM,
                   "error does not name the file: \"%s\"", err.msg);
        return 0;
}
