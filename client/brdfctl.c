/* brdfctl: the command-line client of brdfd.
 *
 * Unix conventions: quiet on success, errors on stderr naming what is wrong,
 * --json machine output on stdout for every subcommand, stable exit codes,
 * a progress bar only when stderr is a terminal, NO_COLOR respected. */
#include "brdfctl.h"

#include <errno.h>
#include <getopt.h>
#include <limits.h>
#include <malloc.h>
#include <pthread.h>
#include <signal.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

#include "mesh.h"
#include "meshcache.h"
#include "volume.h"
#include "scenefile.h"

static const char usage_text[] =
        "usage: brdfctl [--socket PATH] [--json] [--timeout MS] [--no-progress]\n"
        "               [--cache-max SIZE | --no-cache] COMMAND [ARGS]\n"
        "       brdfctl --version | --help | COMMAND --help\n"
        "\n"
        "Client of brdfd, the energy-normalized Phong/Blinn-Phong rendering daemon.\n"
        "\n"
        "commands:\n"
        "  render SCENE.json [--out F.exr] [--png F.png]   render a scene (or its views) to OpenEXR\n"
        "  upload SCENE.json                  upload the geometry, print its scene id\n"
        "  compare SCENE.json --a EV[:NORM] --b EV[:NORM]  difference of two shadings\n"
        "  health                             daemon status (exit 5 unless serving)\n"
        "  stats                              daemon counters\n"
        "  models                             models, evaluators, normalizations, limits\n"
        "  cancel REQUEST_ID                  cancel a request (of this connection only)\n"
        "  batch JOBS.jsonl [-j N] [--slurm]  a job list, resumable, here or on Slurm\n"
        "  demo --out F.exr [--png F.png]     the six models on a femur, a labelled sheet\n"
        "  export [--check] SCENE.json        the scene as protocol frames on stdout\n"
        "  export --mesh [--smooth] MESHFILE  one imported mesh as protocol frames\n"
        "  send --pacs HOST:PORT --called-aet AE FILE.dcm  C-STORE a DICOM file to a PACS\n"
        "\n"
        "options (also after COMMAND):\n"
        "  --socket PATH   daemon socket (default $BRDFD_SOCKET, else " BRDFC_DEFAULT_SOCKET ")\n"
        "  --json          machine-readable output on stdout\n"
        "  --timeout MS    bound on each phase: connect, Hello, every reply (default 60000);\n"
        "                  a stopped or hung daemon gives exit 3 within about MS\n"
        "  --no-progress   no progress bar (shown only when stderr is a terminal)\n"
        "  --cache-max SIZE  bound on the mesh cache in $XDG_CACHE_HOME/brdfd (default\n"
        "                  $BRDFCTL_CACHE_MAX, else 256M; K, M, G suffixes; 0 = no cache)\n"
        "  --no-cache      import every mesh file, neither read nor write the cache\n"
        "\n"
        "exit codes: 0 ok, 1 request failed, 2 usage, 3 daemon unreachable,\n"
        "            4 bad scene, mesh or DICOM file, 5 daemon degraded (health),\n"
        "            6 output not written, 7 PACS unreachable or silent (send),\n"
        "            8 association rejected, 9 AE title not recognised by the PACS,\n"
        "            10 not stored by the PACS, 11 Slurm failed or refused (batch --slurm),\n"
        "            130 interrupted.\n"
        "See docs/brdfctl.md, docs/batch.md and docs/scene-format.md.\n";

/* brdfctl never fails silently: every failing exit has said why on
 * stderr and, with --json, printed a JSON document. These record what was
 * said; main() checks them when a command returns non-zero, so a path that
 * forgot to report is caught there instead of exiting quietly. */
static atomic_bool reported, json_printed;
static pthread_mutex_t last_lock = PTHREAD_MUTEX_INITIALIZER;
static char last_msg[CORE_ERROR_MSG_MAX + 256];

#define NO_MESSAGE "failed without a message (a bug in brdfctl or libbrdfclient: please report the command line)"

void mark_reported(void)
{
        atomic_store(&reported, true);
}

void say_error(const struct opts *o, const char *cmd, const char *fmt, ...)
{
        struct core_error fit = { 0 };
        char *full = NULL;
        const char *msg;
        va_list ap;

        /* stderr gets the whole message, however long (a path near
         * PATH_MAX); the copy kept for --json is cut in the middle if it
         * must be, never at its end, where the reason is (issue 13.8). */
        va_start(ap, fmt);
        if (vasprintf(&full, fmt, ap) < 0)
                full = NULL;
        va_end(ap);
        msg = full && full[0] ? full : NO_MESSAGE;
        fprintf(stderr, "%s%s%s%s\n", o->color ? "\033[1;31mbrdfctl\033[0m: " : "brdfctl: ", cmd ? cmd : "",
                cmd ? ": " : "", msg);
        core_error_set(&fit, 0, "%s", msg);
        pthread_mutex_lock(&last_lock);
        memcpy(last_msg, fit.msg, sizeof(fit.msg));
        pthread_mutex_unlock(&last_lock);
        free(full);
        mark_reported();
}

/* What main() does when a command ends: a failure that was not reported
 * (on stderr, and as JSON with --json) is reported now. */
static int finish_command(const struct opts *o, const char *cmd, int ex)
{
        char msg[sizeof(last_msg)];

        if (ex == EXIT_OK)
                return ex;
        if (!atomic_load(&reported))
                say_error(o, cmd, "exit %d: %s", ex, NO_MESSAGE);
        if (o->json && !atomic_load(&json_printed)) {
                pthread_mutex_lock(&last_lock);
                memcpy(msg, last_msg, sizeof(msg));
                pthread_mutex_unlock(&last_lock);
                print_json_error(cmd ? cmd : "brdfctl", ex, ex == EXIT_USAGE ? -EINVAL : 0, msg);
        }
        return ex;
}

int exit_of_error(int code)
{
        switch (-code) {
        case ENOENT:
        case ECONNREFUSED:
        case ECONNRESET:
        case EPIPE:
        case ENOTSOCK:
        case ENAMETOOLONG:
        case ETIMEDOUT:
        case EACCES:
                return EXIT_UNREACHABLE;
        case ECANCELED:
                return interrupted() ? EXIT_INTERRUPTED : EXIT_FAILED;
        default:
                return EXIT_FAILED;
        }
}

void print_json(struct json_object *j)
{
        puts(json_object_to_json_string_ext(j, JSON_C_TO_STRING_PRETTY | JSON_C_TO_STRING_NOSLASHESCAPE));
        fflush(stdout);
        json_object_put(j);
        atomic_store(&json_printed, true);
        mark_reported();
}

void print_json_error(const char *cmd, int exit_code, int code, const char *msg)
{
        struct json_object *j = json_object_new_object(), *e = json_object_new_object();

        json_object_object_add(j, "ok", json_object_new_boolean(0));
        json_object_object_add(j, "command", json_object_new_string(cmd));
        json_object_object_add(e, "exit_code", json_object_new_int(exit_code));
        json_object_object_add(e, "errno", json_object_new_int(-code));
        json_object_object_add(e, "message", json_object_new_string(msg && msg[0] ? msg : NO_MESSAGE));
        json_object_object_add(j, "error", e);
        print_json(j);
}

struct brdfc_conn *connect_or_say(const struct opts *o, const char *cmd, int *ret_exit)
{
        struct brdfc_error err = { 0 };
        struct brdfc_conn *c;
        int r = brdfc_connect_timeout(o->socket, "brdfctl", o->timeout_ms, &c, &err);

        if (r < 0) {
                *ret_exit = exit_of_error(r);
                say_error(o, cmd, "%s", err.msg);
                if (o->json)
                        print_json_error(cmd, *ret_exit, r, err.msg);
                return NULL;
        }
        if (o->timeout_ms > 0)
                brdfc_set_timeout(c, o->timeout_ms);
        return c;
}

int conn_failed(const struct opts *o, const char *cmd, struct brdfc_conn *c)
{
        const struct brdfc_error *e = brdfc_last_error(c);
        int code = e->code < 0 ? e->code : -EPROTO;
        int ex = exit_of_error(code);
        char msg[sizeof(e->msg) + 96];

        /* A library error with no text still says what it was. */
        if (e->msg[0])
                snprintf(msg, sizeof(msg), "%s", e->msg);
        else
                snprintf(msg, sizeof(msg), "libbrdfclient failed with no message (%s)", strerror(-code));
        say_error(o, cmd, "%s", msg);
        if (o->json)
                print_json_error(cmd, ex, code, msg);
        return ex;
}

int load_scene_or_say(const struct opts *o, const char *cmd, const char *path, struct scene_file **ret)
{
        struct core_error err = { 0 };
        int r;

        catch_signals();
        r = scene_file_load(path, ret, &err);
        if (interrupted()) {
                if (r == 0)
                        scene_file_free(*ret);
                return say_interrupted(o, cmd, r < 0 ? err.msg : path);
        }
        if (r < 0) {
                say_error(o, cmd, "%s", err.msg);
                if (o->json)
                        print_json_error(cmd, EXIT_BAD_SCENE, r, err.msg);
                return EXIT_BAD_SCENE;
        }
        return 0;
}

int upload_scene(const struct opts *o, const char *cmd, struct brdfc_conn *c,
                 const struct scene_file *sf, struct brdfc_upload_info *ret, int *ret_exit)
{
        struct core_error err = { 0 };
        int r = scene_file_check_caps(sf, brdfc_capabilities(c), &err);

        if (r < 0) {
                say_error(o, cmd, "%s", err.msg);
                if (o->json)
                        print_json_error(cmd, EXIT_BAD_SCENE, r, err.msg);
                *ret_exit = EXIT_BAD_SCENE;
                return r;
        }
        r = brdfc_upload(c, &sf->scene, ret);
        if (r < 0)
                *ret_exit = conn_failed(o, cmd, c);
        return r;
}

/* --- signals --------------------------------------------------------------------
 * SIGINT/SIGTERM are caught from the moment a command starts on a scene
 * file: the handler only records the signal and asks the watched
 * connections to cancel; the code that waits (a mesh import, a piped scene
 * file, a render) notices within 100 ms, kills what it started and returns,
 * so brdfctl ends with exit 130, a message and, with --json, a document. */

#define SIG_SLOTS (1 + 64) /* render's connection, and one per batch worker */

static struct brdfc_conn *volatile sig_conns[SIG_SLOTS];
static volatile sig_atomic_t sig_seen;

static void on_signal(int sig)
{
        /* A second one: whatever brdfctl waits for (a hung daemon's Hello
         * or upload reply cannot be cancelled), it ends now, by the signal;
         * an importer child dies with it (PR_SET_PDEATHSIG). */
        if (sig_seen) {
                signal(sig, SIG_DFL);
                raise(sig);
                return;
        }
        sig_seen = sig;
        for (int i = 0; i < SIG_SLOTS; i++)
                if (sig_conns[i])
                        brdfc_request_cancel(sig_conns[i]);
}

void catch_signals(void)
{
        static bool installed;
        struct sigaction sa = { .sa_handler = on_signal };

        if (installed)
                return;
        /* No SA_RESTART: a blocking call returns EINTR and its loop looks
         * at the flag. */
        sigemptyset(&sa.sa_mask);
        sigaction(SIGINT, &sa, NULL);
        sigaction(SIGTERM, &sa, NULL);
        installed = true;
}

void cancel_on_signal_slot(int slot, struct brdfc_conn *c)
{
        if (slot < 0 || slot >= SIG_SLOTS)
                return;
        sig_conns[slot] = c;
        catch_signals();
        /* A signal that came before the connection was watched. */
        if (c && sig_seen)
                brdfc_request_cancel(c);
}

void cancel_on_signal(struct brdfc_conn *c)
{
        cancel_on_signal_slot(0, c);
}

bool interrupted(void)
{
        return sig_seen != 0;
}

const char *interrupt_name(void)
{
        return sig_seen == SIGTERM ? "SIGTERM" : "SIGINT";
}

int say_interrupted(const struct opts *o, const char *cmd, const char *what)
{
        char msg[CORE_ERROR_MSG_MAX + 64];

        snprintf(msg, sizeof(msg), "interrupted by %s%s%s", interrupt_name(), what && *what ? ": " : "",
                 what ? what : "");
        say_error(o, cmd, "%s", msg);
        if (o->json)
                print_json_error(cmd, EXIT_INTERRUPTED, -ECANCELED, msg);
        return EXIT_INTERRUPTED;
}

/* --- options -------------------------------------------------------------------- */

enum { OPT_SOCKET = 1000, OPT_JSON, OPT_TIMEOUT, OPT_NO_PROGRESS, OPT_CACHE_MAX, OPT_NO_CACHE };

static const struct option common_options[] = {
        { "socket", required_argument, NULL, OPT_SOCKET },
        { "json", no_argument, NULL, OPT_JSON },
        { "timeout", required_argument, NULL, OPT_TIMEOUT },
        { "no-progress", no_argument, NULL, OPT_NO_PROGRESS },
        { "cache-max", required_argument, NULL, OPT_CACHE_MAX },
        { "no-cache", no_argument, NULL, OPT_NO_CACHE },
        { "help", no_argument, NULL, 'h' },
};

#define N_COMMON (sizeof(common_options) / sizeof(common_options[0]))

static int parse_timeout(struct opts *o, const char *arg)
{
        uint64_t v;

        if (arg_uint(arg, 1, 86400000, &v) < 0) {
                say_error(o, NULL, "--timeout: must be 1..86400000 milliseconds, got \"%s\"", arg);
                return -1;
        }
        o->timeout_ms = (int)v;
        return 0;
}

static int parse_cache_max(struct opts *o, const char *arg)
{
        uint64_t v;

        if (mesh_cache_parse_size(arg, &v) < 0) {
                say_error(o, NULL, "--cache-max: must be a size in bytes (K, M, G suffixes; 0 = no cache), got \"%s\"",
                          arg);
                return -1;
        }
        mesh_cache_configure(NULL, v);
        return 0;
}

/* Handles a common option; returns 1 if it was one, 0 if not, -1 on error. */
static int common_option(struct opts *o, int c, const char *arg)
{
        switch (c) {
        case OPT_SOCKET:
                o->socket = arg;
                return 1;
        case OPT_JSON:
                o->json = true;
                return 1;
        case OPT_TIMEOUT:
                return parse_timeout(o, arg) < 0 ? -1 : 1;
        case OPT_NO_PROGRESS:
                o->progress = false;
                return 1;
        case OPT_CACHE_MAX:
                return parse_cache_max(o, arg) < 0 ? -1 : 1;
        case OPT_NO_CACHE:
                mesh_cache_configure(NULL, 0);
                return 1;
        default:
                return 0;
        }
}

int common_getopt(struct opts *o, int argc, char **argv, const char *shortopts,
                  const struct option *own, int *ret_exit)
{
        /* Room for every command's own options: a table that did not fit
         * used to lose its last options silently ("unknown option"). */
        struct option all[96];
        size_t n = 0;
        char so[64];

        for (; own && own[n].name && n < 96 - N_COMMON - 1; n++)
                all[n] = own[n];
        memcpy(all + n, common_options, sizeof(common_options));
        memset(&all[n + N_COMMON], 0, sizeof(all[0]));
        /* GNU getopt permutes, so options may follow operands (brdfctl
         * render scene.json --out x.exr); the leading ':' reports a missing
         * argument as ':' rather than printing getopt's own message. */
        snprintf(so, sizeof(so), ":%sh", shortopts ? shortopts : "");
        for (;;) {
                int c = getopt_long(argc, argv, so, all, NULL);
                int r;

                if (c == -1 || c == 'h')
                        return c;
                r = common_option(o, c, optarg);
                if (r < 0) {
                        *ret_exit = EXIT_USAGE;
                        return '?';
                }
                if (r > 0)
                        continue;
                if (c == '?' || c == ':') {
                        say_error(o, argv[0], "%s: %s", c == ':' ? "missing argument for" : "unknown option",
                                  argv[optind - 1]);
                        *ret_exit = EXIT_USAGE;
                        return '?';
                }
                return c;
        }
}

/* Global options before the command; returns the index of the command. */
static int parse_global(struct opts *o, int argc, char **argv, int *ret_exit)
{
        int i = 1;

        while (i < argc && argv[i][0] == '-') {
                const char *a = argv[i];

                if (strcmp(a, "--version") == 0) {
                        printf("brdfctl %s (libbrdfclient %s, protocol 1)\n", BRDFC_VERSION, brdfc_version());
                        *ret_exit = EXIT_OK;
                        return -1;
                }
                if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
                        fputs(usage_text, stdout);
                        *ret_exit = EXIT_OK;
                        return -1;
                }
                if (strcmp(a, "--json") == 0)
                        o->json = true;
                else if (strcmp(a, "--no-progress") == 0)
                        o->progress = false;
                else if (strcmp(a, "--no-cache") == 0)
                        mesh_cache_configure(NULL, 0);
                else if ((strcmp(a, "--socket") == 0 || strcmp(a, "--timeout") == 0 || strcmp(a, "--cache-max") == 0) &&
                         i + 1 < argc) {
                        if (a[2] == 's')
                                o->socket = argv[i + 1];
                        else if (a[2] == 'c') {
                                if (parse_cache_max(o, argv[i + 1]) < 0)
                                        break;
                        } else if (parse_timeout(o, argv[i + 1]) < 0)
                                break;
                        i++;
                } else if (strncmp(a, "--cache-max=", 12) == 0) {
                        if (parse_cache_max(o, a + 12) < 0)
                                break;
                } else if (strncmp(a, "--socket=", 9) == 0)
                        o->socket = a + 9;
                else if (strncmp(a, "--timeout=", 10) == 0) {
                        if (parse_timeout(o, a + 10) < 0)
                                break;
                } else if (strcmp(a, "--socket") == 0 || strcmp(a, "--timeout") == 0 || strcmp(a, "--cache-max") == 0) {
                        say_error(o, NULL, "%s: missing argument", a);
                        *ret_exit = EXIT_USAGE;
                        return -1;
                } else {
                        say_error(o, NULL, "unknown option %s (see brdfctl --help)", a);
                        *ret_exit = EXIT_USAGE;
                        return -1;
                }
                i++;
        }
        if (i < argc && argv[i][0] == '-') {
                *ret_exit = EXIT_USAGE;
                return -1;
        }
        if (i >= argc) {
                fputs(usage_text, stderr);
                *ret_exit = EXIT_USAGE;
                return -1;
        }
        return i;
}

/* This executable, for the importer helper. The resolved path rather than
 * /proc/self/exe itself: under valgrind (--trace-children) /proc/self/exe
 * is valgrind's tool, while readlink gives the program's own path. */
static const char *self_exe(void)
{
        static char path[PATH_MAX];
        ssize_t n = readlink("/proc/self/exe", path, sizeof(path) - 1);

        if (n <= 0 || (size_t)n >= sizeof(path) - 1)
                return "/proc/self/exe";
        path[n] = '\0';
        /* Replaced or removed since it started (an upgrade): only the
         * kernel's link still leads to the code that runs. */
        if (strstr(path, " (deleted)"))
                return "/proc/self/exe";
        return path;
}

/* The heap on transparent huge pages (docs/brdfctl.md "Measured"): a warm
 * render touches about 2 MB of fresh memory (the scene's placed arrays,
 * the image read from the socket), and where the first touch of a 4 KiB
 * page is slow (8-20 us in a VM: 400 of them were a third of a warm
 * render's CPU time) a few 2 MiB pages cost far less. So the main arena
 * starts at a 2 MiB boundary, grows 16 MiB at a time, keeps allocations
 * below 16 MiB in the heap (glibc would mmap them in 4 KiB pages) and is
 * advised MADV_HUGEPAGE, for the kernel to back it with huge pages when
 * it has them (THP "madvise" or "always"; "never" ignores it). Only the
 * memory brdfctl touches is backed. Nothing here is needed for
 * correctness: under a sanitizer or valgrind (their own malloc; brk does
 * not move) it does nothing. */
static void heap_on_huge_pages(void)
{
        const uintptr_t huge = (uintptr_t)2 << 20;
        static void *first; /* kept: the heap's first 2 MiB, see below */
        uintptr_t lo = (uintptr_t)sbrk(0), hi;

        if (lo == (uintptr_t)-1)
                return;
        if (lo & (huge - 1))
                (void)sbrk((intptr_t)(huge - (lo & (huge - 1))));
        lo = (uintptr_t)sbrk(0);
        mallopt(M_MMAP_THRESHOLD, 16 << 20);
        mallopt(M_TRIM_THRESHOLD, 64 << 20);
        mallopt(M_TOP_PAD, 16 << 20);
        /* The heap grows now, by this and 16 MiB. malloc writes chunk
         * headers into the first 2 MiB before the advice below (a 4 KiB
         * page there keeps those 2 MiB off huge pages), so that part is
         * one chunk, never used (two of its pages are touched) but for
         * its last 64 KiB: a command that allocates little stays on 4
         * KiB pages there, a render goes on into huge pages. */
        first = malloc(huge - (64 << 10));
        hi = (uintptr_t)sbrk(0);
        if (!first || hi == (uintptr_t)-1 || hi < lo + huge + huge) {
                free(first); /* not glibc's heap (a sanitizer, valgrind) */
                first = NULL;
                return;
        }
        (void)madvise((void *)(lo + huge), (hi & ~(huge - 1)) - (lo + huge), MADV_HUGEPAGE);
}

static const struct {
        const char *name;
        int (*fn)(struct opts *, int, char **);
} commands[] = {
        { "render", cmd_render }, { "upload", cmd_upload }, { "compare", cmd_compare },
        { "health", cmd_health }, { "stats", cmd_stats },   { "models", cmd_models },
        { "cancel", cmd_cancel }, { "batch", cmd_batch },   { "demo", cmd_demo },
        { "export", cmd_export },
        { "send", cmd_send },
};

int main(int argc, char **argv)
{
        const char *nc = getenv("NO_COLOR");
        struct opts o = {
                .progress = isatty(STDERR_FILENO),
                .color = isatty(STDERR_FILENO) && !(nc && nc[0]),
        };
        int ex = EXIT_USAGE, i;

        heap_on_huge_pages();
        /* The mesh importer process (client/mesh.c) is this executable in
         * another mode, so it needs no installed path of its own. */
        if (argc >= 2 && strcmp(argv[1], MESH_IMPORT_HELPER_ARG) == 0)
                return mesh_import_helper_main(argc, argv);
        mesh_import_set_helper(self_exe());
        mesh_import_set_cancel(interrupted);
        /* The mesh cache: on unless BRDFCTL_CACHE_MAX=0, --no-cache or
         * --cache-max 0 (docs/brdfctl.md "Mesh cache"). */
        {
                struct core_error cerr = { 0 };

                if (mesh_cache_configure_env(&cerr) < 0)
                        fprintf(stderr, "brdfctl: warning: %s; using the default, 256M\n", cerr.msg);
        }
        /* A daemon that goes away mid-write must be an error, not a kill. */
        signal(SIGPIPE, SIG_IGN);
        i = parse_global(&o, argc, argv, &ex);
        if (i < 0)
                return finish_command(&o, NULL, ex);
        /* Surface extraction from volumes shows its own progress line
         * (batch turns it off: its jobs share one status line). */
        volume_set_progress(o.progress && isatty(STDERR_FILENO));
        for (size_t k = 0; k < sizeof(commands) / sizeof(commands[0]); k++)
                if (strcmp(argv[i], commands[k].name) == 0) {
                        optind = 1;
                        ex = commands[k].fn(&o, argc - i, argv + i);
                        return finish_command(&o, commands[k].name, ex);
                }
        say_error(&o, NULL, "unknown command \"%s\" (see brdfctl --help)", argv[i]);
        return finish_command(&o, NULL, EXIT_USAGE);
}
