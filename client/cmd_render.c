/* render, upload, compare, demo: the subcommands that send a scene file. */
#include <errno.h>
#include <getopt.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "brdfctl.h"
#include "render_job.h"
#include "scenefile.h"

static int finish_job(const struct opts *o, const char *cmd, struct job_result *r)
{
        if (r->exit != EXIT_OK) {
                say_error(o, cmd, "%s", r->msg);
                if (o->json)
                        print_json_error(cmd, r->exit, r->code, r->msg);
                return r->exit;
        }
        if (o->json) {
                json_object_object_add(r->json, "command", json_object_new_string(cmd));
                print_json(r->json);
        } else {
                json_object_put(r->json);
        }
        return EXIT_OK;
}

static int render_common(struct opts *o, const char *cmd, struct render_args *a)
{
        struct scene_file *sf;
        struct job_result r;
        struct progress p;
        struct brdfc_conn *c;
        int ex;

        /* Scene errors come before connection errors: a bad file is the
         * user's to fix whether or not a daemon runs. */
        ex = load_scene_or_say(o, cmd, a->scene, &sf);
        if (ex)
                return ex;
        c = connect_or_say(o, cmd, &ex);
        if (!c) {
                scene_file_free(sf);
                return ex;
        }
        cancel_on_signal(c);
        progress_init(&p, o, cmd);
        run_render_loaded(o, c, a, sf, &p, &r);
        cancel_on_signal(NULL);
        brdfc_close(c);
        scene_file_free(sf);
        return finish_job(o, cmd, &r);
}

int cmd_render(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl render [OPTIONS] SCENE.json\n"
                "Imports the scene's meshes, uploads the scene, renders it and writes the\n"
                "OpenEXR atomically (temporary files renamed into place only when every\n"
                "output is complete: never a partial file). Targets must be regular files\n"
                "or new (devices, FIFOs, the same file twice: exit 6); symbolic links are\n"
                "followed; an existing file keeps its mode and owner, a new one gets\n"
                "0666 & ~umask. SCENE.json may be a pipe (<(jq ...)).\n"
                "  -o, --out FILE.exr     output (default: the scene's output.exr, else\n"
                "                         SCENE.exr in the current directory)\n"
                "      --png FILE.png     also a tone-mapped sRGB preview\n"
                "  -p, --preview          the preview beside the EXR (same name, .png)\n"
                "      --exposure STOPS   preview exposure in -32..32 (default 0)\n"
                "      --spp N            samples per pixel (overrides the scene)\n"
                "      --size WxH         image size (overrides the scene)\n"
                "      --evaluator NAME   cos^n evaluator (brdfctl models lists them)\n"
                "      --normalization NAME\n"
                "      --seed N           0..2^63-1\n"
                "      --view NAME        only this view of the scene's \"views\" (default: all)\n"
                "      --orbit N          N frames around the camera's up axis (1..360), one\n"
                "                         upload for all\n"
                "      --sheet FILE.png   contact sheet: every frame, its name and lighting\n"
                "                         model written under it\n"
                "      --sheet-columns N  tiles per row (1..64; default: all in one row up\n"
                "                         to 8, else a square)\n"
                "DICOM (docs/brdfctl.md, \"Clinical use\"):\n"
                "      --dicom FILE.dcm   also the PNG's pixels as a DICOM Secondary Capture\n"
                "      --dicom-like REF.dcm  patient and study copied from REF (any file of\n"
                "                         the study); new series and instance\n"
                "      --patient-id ID    without a reference: the patient (required), in a\n"
                "      --patient-name PN  new study\n"
                "      --send             C-STORE the DICOM file (kept if that fails) with\n"
                "      --pacs HOST:PORT --called-aet AE [--aet AE] [--pacs-timeout S]\n"
                "                         as brdfctl send (exit 7..10: see brdfctl --help)\n"
                "Progressive previews (one frame only; docs/brdfctl.md):\n"
                "      --progressive      a preview after each pass (1/4 size, then 1, 2, 4 ... spp)\n"
                "      --png-every PATH   write each preview to PATH atomically: replaced, or\n"
                "                         numbered with %d / %0Nd (prev-%03d.png)\n"
                "      --every-spp N      spp of the first pass, doubled each pass (default 1)\n"
                "      --every-ms MS      at least MS between previews\n"
                "      --first-pass-scale K  first pass at 1/K size (1..16, 1: none; default 4)\n"
                "With several frames (views, --orbit) each file is named STEM-LABEL.EXT from\n"
                "--out/--png (femur.exr -> femur-lateral.exr, femur-lateral-090.exr), and\n"
                "all of them (and the sheet) are renamed into place only when every frame\n"
                "is complete. An unknown --view, or too many frames: exit 2.\n"
                "Numeric values are checked before any work (exit 2). Objects that cannot\n"
                "show (under a pixel or 1e-9 across, or none in view) are warned about on\n"
                "stderr and in --json \"warnings\"; the render still runs.\n"
                "  --json, --socket PATH, --timeout MS, --no-progress: see brdfctl --help\n";
        struct render_args a;
        int ex = EXIT_OK, c;

        render_args_init(&a);
        while ((c = common_getopt(o, argc, argv, RENDER_SHORT_OPTIONS, render_long_options, &ex)) != -1) {
                if (c == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                int r = c == '?' ? -1 : render_option(o, "render", &a, c, optarg);
                if (r <= 0)
                        return ex ? ex : EXIT_USAGE;
        }
        if (argc - optind != 1) {
                say_error(o, "render", "expected one scene file (see brdfctl render --help)");
                return EXIT_USAGE;
        }
        a.scene = argv[optind];
        ex = render_dicom_check(o, "render", &a);
        if (ex != EXIT_OK)
                return ex;
        return render_common(o, "render", &a);
}

int cmd_upload(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl upload [--json] SCENE.json\n"
                "Imports and uploads the scene's geometry; prints the scene id (the same\n"
                "geometry always gets the same id and is stored once).\n";
        struct brdfc_upload_info up;
        struct scene_file *sf;
        struct brdfc_conn *c;
        int ex = EXIT_OK, opt;

        while ((opt = common_getopt(o, argc, argv, "", NULL, &ex)) != -1) {
                if (opt == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                return ex ? ex : EXIT_USAGE;
        }
        if (argc - optind != 1) {
                say_error(o, "upload", "expected one scene file (see brdfctl upload --help)");
                return EXIT_USAGE;
        }
        ex = load_scene_or_say(o, "upload", argv[optind], &sf);
        if (ex)
                return ex;
        c = connect_or_say(o, "upload", &ex);
        if (c && upload_scene(o, "upload", c, sf, &up, &ex) == 0) {
                if (o->json) {
                        struct json_object *j = json_object_new_object();

                        json_object_object_add(j, "ok", json_object_new_boolean(1));
                        json_object_object_add(j, "command", json_object_new_string("upload"));
                        json_object_object_add(j, "scene", json_object_new_string(argv[optind]));
                        json_object_object_add(j, "scene_id", json_object_new_string(up.scene_id));
                        json_object_object_add(j, "already_present", json_object_new_boolean(up.already_present));
                        json_object_object_add(j, "skipped_transfer", json_object_new_boolean(up.skipped_transfer));
                        json_object_object_add(j, "triangles", json_object_new_uint64(up.triangles));
                        json_object_object_add(j, "bytes", json_object_new_uint64(up.bytes));
                        json_object_object_add(j, "build_usec", json_object_new_uint64(up.build_usec));
                        print_json(j);
                } else {
                        puts(up.scene_id);
                }
                ex = EXIT_OK;
        }
        brdfc_close(c);
        scene_file_free(sf);
        return ex;
}

/* "EVALUATOR[:NORMALIZATION]" */
static int split_shading(const struct opts *o, const char *what, const char *arg, char ev[BRDFC_NAME_MAX],
                         char norm[BRDFC_NAME_MAX])
{
        const char *colon = strchr(arg, ':');
        size_t n = colon ? (size_t)(colon - arg) : strlen(arg);

        if (n >= BRDFC_NAME_MAX || (colon && strlen(colon + 1) >= BRDFC_NAME_MAX) || (n == 0 && !colon)) {
                say_error(o, "compare", "%s: must be EVALUATOR[:NORMALIZATION], got \"%s\"", what, arg);
                return -1;
        }
        memcpy(ev, arg, n);
        ev[n] = '\0';
        snprintf(norm, BRDFC_NAME_MAX, "%s", colon ? colon + 1 : "");
        return 0;
}

static struct json_object *shading_json(const char *ev, const char *norm, uint64_t usec,
                                        const struct brdfc_report *rep)
{
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "evaluator", json_object_new_string(ev));
        json_object_object_add(j, "normalization", json_object_new_string(norm));
        json_object_object_add(j, "usec", json_object_new_uint64(usec));
        json_object_object_add(j, "report", report_json(rep));
        return j;
}

static int compare_run(struct opts *o, const struct render_args *ra, const char *ea, const char *na,
                       const char *eb, const char *nb)
{
        const char *scene = ra->scene;
        struct job_result jr;
        struct brdfc_upload_info up;
        struct brdfc_compare cmp;
        struct scene_file *sf;
        struct progress p;
        struct brdfc_conn *c;
        int ex;

        ex = load_scene_or_say(o, "compare", scene, &sf);
        if (ex)
                return ex;
        if (render_apply_overrides(ra, sf, &jr) < 0) {
                say_error(o, "compare", "%s", jr.msg);
                scene_file_free(sf);
                return EXIT_USAGE;
        }
        c = connect_or_say(o, "compare", &ex);
        if (!c || upload_scene(o, "compare", c, sf, &up, &ex) < 0)
                goto out;
        cancel_on_signal(c);
        progress_init(&p, o, "compare");
        if (brdfc_compare(c, up.scene_id, &sf->view, ea, na, eb, nb, progress_cb, &p, &cmp) < 0) {
                progress_end(&p);
                ex = conn_failed(o, "compare", c);
                goto out;
        }
        progress_end(&p);
        ex = EXIT_OK;
        if (o->json) {
                struct json_object *j = json_object_new_object();

                json_object_object_add(j, "ok", json_object_new_boolean(1));
                json_object_object_add(j, "command", json_object_new_string("compare"));
                json_object_object_add(j, "scene", json_object_new_string(scene));
                json_object_object_add(j, "scene_id", json_object_new_string(up.scene_id));
                json_object_object_add(j, "rmse", json_object_new_double(cmp.rmse));
                json_object_object_add(j, "max_abs", json_object_new_double(cmp.max_abs));
                json_object_object_add(j, "psnr_db", json_object_new_double(cmp.psnr_db));
                json_object_object_add(j, "a", shading_json(ea, na, cmp.usec_a, &cmp.report_a));
                json_object_object_add(j, "b", shading_json(eb, nb, cmp.usec_b, &cmp.report_b));
                print_json(j);
        } else {
                printf("rmse %.6g  max_abs %.6g  psnr %.2f dB  a %.3f ms  b %.3f ms\n", cmp.rmse, cmp.max_abs,
                       cmp.psnr_db, cmp.usec_a / 1000.0, cmp.usec_b / 1000.0);
        }
out:
        cancel_on_signal(NULL);
        brdfc_close(c);
        scene_file_free(sf);
        return ex;
}

int cmd_compare(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl compare [--json] SCENE.json --a EVALUATOR[:NORM] --b EVALUATOR[:NORM]\n"
                "Renders the scene under two shadings in the daemon and prints RMSE,\n"
                "max |a-b|, PSNR (against the peak of a) and both render times.\n"
                "  --spp N, --size WxH, --seed N override the scene, as for render.\n"
                "Example: brdfctl compare femur.json --a exact:analytic --b cs16:paper\n";
        static const struct option own[] = {
                { "a", required_argument, NULL, 'a' },
                { "b", required_argument, NULL, 'b' },
                { "spp", required_argument, NULL, OPT_SPP },
                { "size", required_argument, NULL, OPT_SIZE },
                { "seed", required_argument, NULL, OPT_SEED },
                { NULL, 0, NULL, 0 },
        };
        struct render_args ra;
        char ea[BRDFC_NAME_MAX] = "", na[BRDFC_NAME_MAX] = "", eb[BRDFC_NAME_MAX] = "", nb[BRDFC_NAME_MAX] = "";
        bool has_a = false, has_b = false;
        int ex = EXIT_OK, c;

        render_args_init(&ra);
        while ((c = common_getopt(o, argc, argv, "a:b:", own, &ex)) != -1) {
                if (c == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                if (c == 'a' && split_shading(o, "--a", optarg, ea, na) == 0)
                        has_a = true;
                else if (c == 'b' && split_shading(o, "--b", optarg, eb, nb) == 0)
                        has_b = true;
                else if (c == '?' || c == 'a' || c == 'b' || render_option(o, "compare", &ra, c, optarg) <= 0)
                        return ex ? ex : EXIT_USAGE;
        }
        if (argc - optind != 1 || !has_a || !has_b) {
                say_error(o, "compare", "expected SCENE.json, --a and --b (see brdfctl compare --help)");
                return EXIT_USAGE;
        }
        ra.scene = argv[optind];
        return compare_run(o, &ra, ea, na, eb, nb);
}

/* The bundled demo: $BRDFCTL_DEMO_DIR, the installed copy, or the source
 * tree this brdfctl was built from. */
static const char *demo_scene(void)
{
        static char path[4096];
        const char *dirs[] = { getenv("BRDFCTL_DEMO_DIR"), BRDFCTL_DEMO_INSTALLED, BRDFCTL_DEMO_SOURCE };

        for (size_t i = 0; i < sizeof(dirs) / sizeof(dirs[0]); i++) {
                if (!dirs[i] || !dirs[i][0])
                        continue;
                snprintf(path, sizeof(path), "%s/femur-six-views.json", dirs[i]);
                if (access(path, R_OK) == 0)
                        return path;
        }
        return NULL;
}

int cmd_demo(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl demo [--out FILE.exr] [--png FILE.png] [--sheet FILE.png] [OPTIONS]\n"
                "Renders the bundled demo: a human femur (CGAL data, CC0) under the paper's\n"
                "six models, one view each: phong, phong-modified, blinn, blinn-modified,\n"
                "blinn-ndf, blinn-heightfield (one upload, six renders), and a contact\n"
                "sheet with each view's name and model written under it.\n"
                "  -o, --out FILE.exr   frames FILE-MODEL.exr (default demo.exr: demo-phong.exr, ...)\n"
                "      --png FILE.png   tone-mapped previews FILE-MODEL.png; -p beside the EXRs\n"
                "      --sheet FILE.png the labelled contact sheet (default: STEM-sheet.png\n"
                "                       beside --out, demo-sheet.png)\n"
                "      --view NAME      only this model's view (then no sheet unless --sheet)\n"
                "      --scene          print the path of the demo scene file and exit\n"
                "  and render's --spp, --size, --evaluator, --normalization, --exposure,\n"
                "  --seed, --orbit, --sheet-columns.\n";
        static const struct option own[] = {
                { "out", required_argument, NULL, 'o' },
                { "png", required_argument, NULL, OPT_PNG },
                { "preview", no_argument, NULL, 'p' },
                { "exposure", required_argument, NULL, OPT_EXPOSURE },
                { "spp", required_argument, NULL, OPT_SPP },
                { "size", required_argument, NULL, OPT_SIZE },
                { "evaluator", required_argument, NULL, OPT_EVALUATOR },
                { "normalization", required_argument, NULL, OPT_NORMALIZATION },
                { "seed", required_argument, NULL, OPT_SEED },
                { "view", required_argument, NULL, OPT_VIEW },
                { "orbit", required_argument, NULL, OPT_ORBIT },
                { "sheet", required_argument, NULL, OPT_SHEET },
                { "sheet-columns", required_argument, NULL, OPT_SHEET_COLUMNS },
                { "scene", no_argument, NULL, 's' },
                { NULL, 0, NULL, 0 },
        };
        struct render_args a;
        bool print_scene = false;
        char *sheet = NULL;
        int ex = EXIT_OK, c;

        render_args_init(&a);
        while ((c = common_getopt(o, argc, argv, RENDER_SHORT_OPTIONS, own, &ex)) != -1) {
                if (c == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                if (c == 's') {
                        print_scene = true;
                        continue;
                }
                int r = c == '?' ? -1 : render_option(o, "demo", &a, c, optarg);
                if (r <= 0)
                        return ex ? ex : EXIT_USAGE;
        }
        if (argc != optind) {
                say_error(o, "demo", "takes no operands (see brdfctl demo --help)");
                return EXIT_USAGE;
        }
        a.scene = demo_scene();
        if (!a.scene) {
                say_error(o, "demo", "demo scene femur-six-views.json not found (set BRDFCTL_DEMO_DIR)");
                return EXIT_BAD_SCENE;
        }
        if (print_scene) {
                puts(a.scene);
                return EXIT_OK;
        }
        if (!a.out)
                a.out = "demo.exr";
        /* The labelled sheet is the point of the demo: on by default
         * (not for one --view, which is one frame). */
        if (!a.sheet && !a.view) {
                const char *slash = strrchr(a.out, '/'), *dot = strrchr(a.out, '.');
                size_t stem = dot && dot > (slash ? slash + 1 : a.out) ? (size_t)(dot - a.out) : strlen(a.out);

                if (asprintf(&sheet, "%.*s-sheet.png", (int)stem, a.out) < 0) {
                        say_error(o, "demo", "out of memory");
                        return EXIT_FAILED;
                }
                a.sheet = sheet;
        }
        ex = render_common(o, "demo", &a);
        free(sheet);
        return ex;
}
