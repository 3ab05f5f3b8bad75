/* brdfctl export: a scene file (or one mesh file) in the protocol's own
 * terms, for programs that want brdfctl's scene-file validation and mesh
 * import without a second copy of them (the Python client's Scene.load and
 * Mesh.from_file). The frames are those brdfctl would send the daemon
 * (brdfc_export); nothing is sent unless --check asks for the daemon's
 * handshake to check names and limits, as render does before an upload. */
#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "brdfctl.h"
#include "mesh.h"
#include "meshcache.h"
#include "scenefile.h"

enum { OPT_MESH = 0x300, OPT_SMOOTH, OPT_CHECK };

static const struct option export_options[] = {
        { "mesh", no_argument, NULL, OPT_MESH },
        { "smooth", no_argument, NULL, OPT_SMOOTH },
        { "check", no_argument, NULL, OPT_CHECK },
        { NULL, 0, NULL, 0 },
};

static const char usage[] =
        "usage: brdfctl export [--check] SCENE.json > FRAMES\n"
        "       brdfctl export --mesh [--smooth] MESHFILE > FRAMES\n"
        "Loads and validates the scene file (imports its meshes), or imports one\n"
        "mesh file, and writes to stdout the frames brdfctl would send brdfd:\n"
        "UploadSceneBegin, the chunks, UploadSceneEnd and (for a scene file) the\n"
        "RenderRequest, each a 4-byte big-endian length and an Envelope\n"
        "(PROTOCOL.md). --check also connects and checks the scene against the\n"
        "daemon's handshake (names, limits), as render does. Exit 4: bad scene or\n"
        "mesh. stdout must not be a terminal; --json is not taken (stdout is the\n"
        "export).\n";

static int export_mesh(const struct opts *o, const char *path, bool smooth)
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
        return EXIT_OK;
}

static int export_scene(const struct opts *o, const char *path, bool check)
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
        scene_file_free(sf);
        if (r < 0) {
                say_error(o, "export", "%s", werr.msg);
                return EXIT_OUTPUT;
        }
        return EXIT_OK;
}

int cmd_export(struct opts *o, int argc, char **argv)
{
        bool mesh = false, smooth = false, check = false;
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
        return mesh ? export_mesh(o, argv[optind], smooth) : export_scene(o, argv[optind], check);
}
