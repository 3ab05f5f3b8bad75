/* brdfctl export: a scene file (or one mesh file) in the protocol's own
 * terms, for programs that want brdfctl's scene-file validation and mesh
 * import without a second copy of them (the Python client's Scene.load and
 * Mesh.from_file). The frames are those brdfctl would send the daemon
 * (brdfc_export); nothing is sent unless --check asks for the daemon's
 * handshake to check names and limits, as render does before an upload. */
#include <errno.h>
#include <getopt.h>
#include <json-c/json.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "brdfctl.h"
#include "mesh.h"
#include "meshcache.h"
#include "scenefile.h"

enum { OPT_MESH = 0x300, OPT_SMOOTH, OPT_CHECK, OPT_INPUTS };

static const struct option export_options[] = {
        { "mesh", no_argument, NULL, OPT_MESH },
        { "smooth", no_argument, NULL, OPT_SMOOTH },
        { "check", no_argument, NULL, OPT_CHECK },
        { "inputs", required_argument, NULL, OPT_INPUTS },
        { NULL, 0, NULL, 0 },
};

static const char usage[] =
        "usage: brdfctl export [--check] [--inputs FILE] SCENE.json > FRAMES\n"
        "       brdfctl export --mesh [--smooth] [--inputs FILE] MESHFILE > FRAMES\n"
        "Loads and validates the scene file (imports its meshes), or imports one\n"
        "mesh file, and writes to stdout the frames brdfctl would send brdfd:\n"
        "UploadSceneBegin, the chunks, UploadSceneEnd and (for a scene file) the\n"
        "RenderRequest, each a 4-byte big-endian length and an Envelope\n"
        "(PROTOCOL.md). --check also connects and checks the scene against the\n"
        "daemon's handshake (names, limits), as render does. Exit 4: bad scene or\n"
        "mesh. stdout must not be a terminal; --json is not taken (stdout is the\n"
        "export). --inputs writes to FILE, after the export, a JSON object naming\n"
        "the files it was made from with the SHA-256 of the content read, and\n"
        "whether that list is complete (every mesh vouched for by the mesh cache).\n";

static json_object *input_entry(const char *path, const uint8_t sha[32])
{
        json_object *e = json_object_new_object();
        char hex[65];

        for (int i = 0; i < 32; i++)
                snprintf(hex + 2 * i, 3, "%02x", sha[i]);
        json_object_object_add(e, "path", json_object_new_string(path));
        json_object_object_add(e, "sha256", json_object_new_string(hex));
        return e;
}

/* --inputs FILE: {"complete": bool, "files": [{"path", "sha256"}...]},
 * the scene file first (docs/brdfctl.md "export"). */
static int write_inputs(const struct opts *o, const char *file, const struct scene_file *sf)
{
        const struct mesh_input *in;
        bool complete;
        size_t n = mesh_cache_logged(&in, &complete);
        json_object *j = json_object_new_object(), *files = json_object_new_array();
        FILE *f;
        int bad;

        if (sf && sf->text_hashed)
                json_object_array_add(files, input_entry(sf->name, sf->text_sha256));
        else if (sf)
                complete = false; /* a pipe: nothing to check again */
        for (size_t i = 0; i < n; i++)
                json_object_array_add(files, input_entry(in[i].path, in[i].sha256));
        json_object_object_add(j, "complete", json_object_new_boolean(complete));
        json_object_object_add(j, "files", files);
        f = fopen(file, "w");
        bad = !f || fputs(json_object_to_json_string_ext(j, JSON_C_TO_STRING_PLAIN | JSON_C_TO_STRING_NOSLASHESCAPE), f) < 0 ||
              fputc('\n', f) < 0;
        if (f && fclose(f) != 0)
                bad = 1;
        json_object_put(j);
        if (bad) {
                say_error(o, "export", "--inputs %s: %s", file, strerror(errno));
                return EXIT_OUTPUT;
        }
        return EXIT_OK;
}

static int export_mesh(const struct opts *o, const char *path, bool smooth, const char *inputs)
{
        struct core_error err = { 0 };
        struct brdfc_error werr = { 0 };
        struct brdfc_mesh m = { 0 };
        struct brdfc_scene s = { .meshes = &m, .n_meshes = 1 };
        int r;

        const struct mesh_import_opts io = { .smooth = smooth };

        catch_signals();
        /* Through the mesh cache, as a scene file's meshes. */
        r = mesh_import_cached(path, &io, &m, NULL, &err);
        if (r == 0) {
                /* A scene file's mesh always goes through its placement,
                 * identity or not, which renormalizes the normals: the same
                 * here, so this mesh is the scene file's to the bit. */
                static const double identity[9] = { 1, 0, 0, 0, 1, 0, 0, 0, 1 }, zero[3] = { 0, 0, 0 };

                r = mesh_transform(&m, identity, zero);
                if (r == 0)
                        r = mesh_validate(&m, path, &err);
                else
                        core_error_set(&err, r, "%s: out of memory", path);
        }
        if (interrupted()) {
                mesh_free(&m);
                return say_interrupted(o, "export", r < 0 ? err.msg : path);
        }
        if (r < 0) {
                say_error(o, "export", "%s", err.msg);
                mesh_free(&m);
                return EXIT_BAD_SCENE;
        }
        r = brdfc_export(STDOUT_FILENO, &s, NULL, &werr);
        mesh_free(&m);
        if (r < 0) {
                say_error(o, "export", "%s", werr.msg);
                return EXIT_OUTPUT;
        }
        return inputs ? write_inputs(o, inputs, NULL) : EXIT_OK;
}

static int export_scene(const struct opts *o, const char *path, bool check, const char *inputs)
{
        struct brdfc_error werr = { 0 };
        struct scene_file *sf;
        int ex, r;

        ex = load_scene_or_say(o, "export", path, &sf);
        if (ex)
                return ex;
        if (check) {
                struct core_error err = { 0 };
                struct brdfc_conn *c = connect_or_say(o, "export", &ex);

                if (!c) {
                        scene_file_free(sf);
                        return ex;
                }
                r = scene_file_check_caps(sf, brdfc_capabilities(c), &err);
                brdfc_close(c);
                if (r < 0) {
                        say_error(o, "export", "%s", err.msg);
                        scene_file_free(sf);
                        return EXIT_BAD_SCENE;
                }
        }
        r = brdfc_export(STDOUT_FILENO, &sf->scene, &sf->view, &werr);
        if (r < 0) {
                say_error(o, "export", "%s", werr.msg);
                scene_file_free(sf);
                return EXIT_OUTPUT;
        }
        ex = inputs ? write_inputs(o, inputs, sf) : EXIT_OK;
        scene_file_free(sf);
        return ex;
}

int cmd_export(struct opts *o, int argc, char **argv)
{
        bool mesh = false, smooth = false, check = false;
        const char *inputs = NULL;
        int ex = EXIT_OK, opt;

        while ((opt = common_getopt(o, argc, argv, "", export_options, &ex)) != -1) {
                if (opt == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                if (opt == OPT_MESH)
                        mesh = true;
                else if (opt == OPT_SMOOTH)
                        smooth = true;
                else if (opt == OPT_CHECK)
                        check = true;
                else if (opt == OPT_INPUTS)
                        inputs = optarg;
                else
                        return ex ? ex : EXIT_USAGE;
        }
        if (argc - optind != 1) {
                say_error(o, "export", "expected one %s (see brdfctl export --help)",
                          mesh ? "mesh file" : "scene file");
                return EXIT_USAGE;
        }
        if (o->json) {
                /* A JSON document on stdout would be mixed with the frames. */
                o->json = false;
                say_error(o, "export", "--json is not taken: stdout is the export");
                return EXIT_USAGE;
        }
        if (smooth && !mesh) {
                say_error(o, "export", "--smooth goes with --mesh (a scene file says \"smooth\" per mesh)");
                return EXIT_USAGE;
        }
        if (check && mesh) {
                say_error(o, "export", "--check goes with a scene file, not --mesh");
                return EXIT_USAGE;
        }
        if (isatty(STDOUT_FILENO)) {
                say_error(o, "export", "stdout is a terminal: redirect it to a file or a pipe");
                return EXIT_USAGE;
        }
        mesh_cache_log_inputs(inputs != NULL);
        ex = mesh ? export_mesh(o, argv[optind], smooth, inputs) : export_scene(o, argv[optind], check, inputs);
        mesh_cache_log_inputs(false);
        return ex;
}
