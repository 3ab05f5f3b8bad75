/* batch: a JSON-lines job list, N jobs at a time, resumable.
 *
 * Each line is one job {"scene": ..., "out": ..., ...}. Jobs are taken in
 * order by -j worker threads, each with its own connection (the daemon
 * serves connections round-robin, so N connections are N queue slots). A
 * job whose outputs exist is skipped unless --force: outputs are written
 * atomically, so an existing output is a complete one, and rerunning an
 * interrupted batch does exactly the jobs that had not finished. One
 * failing job (bad scene, daemon error, unwritable output) is recorded and
 * the others go on. */
#include <errno.h>
#include <getopt.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "brdfctl.h"
#include "batch.h"
#include "volume.h"

static char *resolve(const char *dir, const char *p)
{
        char *s;

        if (p[0] == '/' || !dir[0])
                return strdup(p);
        if (asprintf(&s, "%s/%s", dir, p) < 0)
                return NULL;
        return s;
}

__attribute__((format(printf, 4, 5))) static void job_error(struct job *j, const char *file, int exit_code,
                                                            const char *fmt, ...)
{
        size_t n;
        va_list ap;

        j->status = JOB_FAILED;
        j->res.exit = exit_code;
        j->res.code = -EINVAL;
        (void)file; /* the report names file:line for every failure */
        n = 0;
        va_start(ap, fmt);
        vsnprintf(j->res.msg + n, sizeof(j->res.msg) - n, fmt, ap);
        va_end(ap);
}

static const char *str_field(struct json_object *o, const char *key, bool *bad)
{
        struct json_object *v;

        if (!json_object_object_get_ex(o, key, &v))
                return NULL;
        if (!json_object_is_type(v, json_type_string) || !json_object_get_string(v)[0]) {
                *bad = true;
                return NULL;
        }
        return json_object_get_string(v);
}

static bool uint_field(struct json_object *o, const char *key, uint64_t min, uint64_t max, uint64_t *ret,
                       bool *bad)
{
        struct json_object *v;
        int64_t x;

        if (!json_object_object_get_ex(o, key, &v))
                return false;
        x = json_object_get_int64(v);
        if (!json_object_is_type(v, json_type_int) || x < 0 || (uint64_t)x < min || (uint64_t)x > max) {
                *bad = true;
                return false;
        }
        *ret = (uint64_t)x;
        return true;
}

/* Parses one job line; a bad line becomes a failed job with the reason. */
static void parse_job(struct batch *b, const char *dir, const char *text, struct job *j)
{
        static const char *const keys[] = { "id", "scene", "out", "png", "spp", "width", "height", "seed",
                                            "evaluator", "normalization", "view", "line", NULL };
        struct json_tokener *tok = json_tokener_new_ex(8);
        struct json_object *o;
        const char *s;
        bool bad = false;
        uint64_t v;

        render_args_init(&j->args);
        /* One job, one frame: a scene with several views needs "view". */
        j->args.single_frame = true;
        json_tokener_set_flags(tok, JSON_TOKENER_STRICT);
        o = json_tokener_parse_ex(tok, text, (int)strlen(text));
        if (!o || json_tokener_get_error(tok) != json_tokener_success ||
            json_tokener_get_parse_end(tok) != strlen(text)) {
                job_error(j, b->file, EXIT_USAGE, "not a JSON object on one line");
                goto out;
        }
        if (!json_object_is_type(o, json_type_object)) {
                job_error(j, b->file, EXIT_USAGE, "a job must be a JSON object");
                goto out;
        }
        json_object_object_foreach(o, key, val) {
                bool ok = false;

                (void)val;
                for (size_t i = 0; keys[i] && !ok; i++)
                        ok = strcmp(keys[i], key) == 0 && (b->shard_file || strcmp(key, "line") != 0);
                if (!ok) {
                        job_error(j, b->file, EXIT_USAGE, "%s: unknown key", key);
                        goto out;
                }
        }
#define FIELD_ERROR(k) do { job_error(j, b->file, EXIT_USAGE, "%s: wrong type or value", (k)); goto out; } while (0)
        if ((s = str_field(o, "id", &bad)))
                j->id = strdup(s);
        if (bad)
                FIELD_ERROR("id");
        if (!(s = str_field(o, "scene", &bad)))
                FIELD_ERROR("scene");
        j->scene = resolve(dir, s);
        if (!(s = str_field(o, "out", &bad)))
                FIELD_ERROR("out");
        j->out = resolve(dir, s);
        if ((s = str_field(o, "png", &bad)))
                j->png = resolve(dir, s);
        if (bad)
                FIELD_ERROR("png");
        if (b->shard_file && uint_field(o, "line", 1, UINT32_MAX, &v, &bad))
                j->line = (unsigned)v;
        if (bad)
                FIELD_ERROR("line");
        if (uint_field(o, "spp", 1, 1u << 20, &v, &bad))
                j->args.spp = (uint32_t)v;
        if (bad)
                FIELD_ERROR("spp");
        uint64_t w = 0, h = 0;
        uint_field(o, "width", 1, 16384, &w, &bad);
        uint_field(o, "height", 1, 16384, &h, &bad);
        if (bad || (w == 0) != (h == 0))
                FIELD_ERROR("width/height");
        j->args.width = (uint32_t)w;
        j->args.height = (uint32_t)h;
        if (uint_field(o, "seed", 0, INT64_MAX, &v, &bad)) {
                j->args.seed = v;
                j->args.seed_set = true;
        }
        if (bad)
                FIELD_ERROR("seed");
        if ((s = str_field(o, "evaluator", &bad)))
                j->args.evaluator = strdup(s);
        if (bad)
                FIELD_ERROR("evaluator");
        if ((s = str_field(o, "normalization", &bad)))
                j->args.normalization = strdup(s);
        if (bad)
                FIELD_ERROR("normalization");
        if ((s = str_field(o, "view", &bad)) && s[0])
                j->args.view = strdup(s);
        if (bad || (s && !s[0]))
                FIELD_ERROR("view");
#undef FIELD_ERROR
        if (!j->scene || !j->out || (json_object_object_get_ex(o, "png", NULL) && !j->png)) {
                job_error(j, b->file, EXIT_FAILED, "out of memory");
                goto out;
        }
        j->args.scene = j->scene;
        j->args.out = j->out;
        j->args.png = j->png;
        /* The Slurm shard files carry the job with its paths resolved, so
         * a task finds them whatever its working directory. */
        json_object_object_add(o, "scene", json_object_new_string(j->scene));
        json_object_object_add(o, "out", json_object_new_string(j->out));
        if (j->png)
                json_object_object_add(o, "png", json_object_new_string(j->png));
        j->src = json_object_get(o);
out:
        json_object_put(o);
        json_tokener_free(tok);
}

static bool blank(const char *s)
{
        while (*s == ' ' || *s == '\t' || *s == '\r' || *s == '\n')
                s++;
        return *s == '\0' || *s == '#';
}

int batch_read_jobs(struct batch *b, FILE *f, const char *dir)
{
        char *line = NULL;
        size_t cap = 0, alloc = 0;
        ssize_t n;
        unsigned lineno = 0;

        while ((n = getline(&line, &cap, f)) >= 0) {
                lineno++;
                if (blank(line))
                        continue;
                if (b->n_jobs >= BATCH_MAX_JOBS) {
                        say_error(b->o, "batch", "%s:%u: more than %u jobs", b->file, lineno, BATCH_MAX_JOBS);
                        free(line);
                        return -E2BIG;
                }
                if (b->n_jobs == alloc) {
                        size_t na = alloc ? 2 * alloc : 16;
                        struct job *nj = realloc(b->jobs, na * sizeof(*nj));

                        if (!nj) {
                                say_error(b->o, "batch", "%s:%u: out of memory", b->file, lineno);
                                free(line);
                                return -ENOMEM;
                        }
                        b->jobs = nj;
                        alloc = na;
                }
                struct job *j = &b->jobs[b->n_jobs++];
                memset(j, 0, sizeof(*j));
                j->line = lineno;
                j->shard = -1;
                if ((size_t)n > BATCH_MAX_LINE)
                        job_error(j, b->file, EXIT_USAGE, "line longer than 64 KiB");
                else
                        parse_job(b, dir, line, j);
        }
        free(line);
        return 0;
}

static bool exists(const char *path)
{
        struct stat st;

        return path && stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

bool batch_outputs_exist(const struct job *j)
{
        return exists(j->out) && (!j->png || exists(j->png));
}

/* One worker: takes jobs in order, keeps one connection (reconnecting
 * after a failed one). */
static void *worker(void *ud)
{
        struct worker_arg *w = ud;
        struct batch *b = w->b;
        struct brdfc_conn *c = NULL;

        for (;;) {
                struct job *j = NULL;

                pthread_mutex_lock(&b->lock);
                while (b->next < b->n_jobs && !interrupted()) {
                        struct job *k = &b->jobs[b->next++];

                        if (k->status != JOB_PENDING)
                                continue;
                        if (!b->force && batch_outputs_exist(k)) {
                                k->status = JOB_SKIPPED;
                                if (b->on_job)
                                        b->on_job(b, k);
                                continue;
                        }
                        j = k;
                        break;
                }
                pthread_mutex_unlock(&b->lock);
                if (!j)
                        break;
                if (!c) {
                        struct brdfc_error err = { 0 };
                        int r = brdfc_connect_timeout(b->o->socket, "brdfctl-batch", b->o->timeout_ms,
                                                        &c, &err);

                        if (r < 0) {
                                j->status = JOB_FAILED;
                                j->res.exit = exit_of_error(r);
                                j->res.code = r;
                                snprintf(j->res.msg, sizeof(j->res.msg), "%s", err.msg);
                                c = NULL;
                                pthread_mutex_lock(&b->lock);
                                if (b->on_job)
                                        b->on_job(b, j);
                                pthread_mutex_unlock(&b->lock);
                                continue;
                        }
                        if (b->o->timeout_ms > 0)
                                brdfc_set_timeout(c, b->o->timeout_ms);
                        cancel_on_signal_slot(w->slot, c);
                }
                struct progress p = { .on = false };
                run_render(b->o, c, &j->args, &p, &j->res);
                /* A job stopped by SIGINT/SIGTERM wrote nothing and runs on
                 * the next run: it is not-run, not failed. */
                /* A job that failed as the signal came (an importer killed
                 * by the same SIGTERM) is not-run too: the next run
                 * retries it, where a report of "failed" would be false. */
                j->status = j->res.exit == EXIT_OK ? JOB_OK
                            : j->res.exit == EXIT_INTERRUPTED || interrupted() ? JOB_PENDING : JOB_FAILED;
                if (j->res.exit == EXIT_UNREACHABLE) {
                        cancel_on_signal_slot(w->slot, NULL);
                        brdfc_close(c);
                        c = NULL;
                }
                pthread_mutex_lock(&b->lock);
                b->done++;
                if (b->on_job && j->status != JOB_PENDING)
                        b->on_job(b, j);
                if (b->o->progress && isatty(STDERR_FILENO))
                        fprintf(stderr, "\r\033[Kbatch: %zu of %zu jobs rendered", b->done, b->n_jobs);
                pthread_mutex_unlock(&b->lock);
        }
        cancel_on_signal_slot(w->slot, NULL);
        brdfc_close(c);
        return NULL;
}

const char *batch_status_name(enum job_status s)
{
        static const char *const names[] = { "not-run", "ok", "skipped", "failed" };

        return names[s];
}

struct json_object *batch_job_json(const struct job *j)
{
        struct json_object *o = json_object_new_object();

        json_object_object_add(o, "line", json_object_new_int((int)j->line));
        json_object_object_add(o, "id", j->id ? json_object_new_string(j->id) : NULL);
        json_object_object_add(o, "status", json_object_new_string(batch_status_name(j->status)));
        json_object_object_add(o, "scene", j->scene ? json_object_new_string(j->scene) : NULL);
        json_object_object_add(o, "out", j->out ? json_object_new_string(j->out) : NULL);
        json_object_object_add(o, "png", j->png ? json_object_new_string(j->png) : NULL);
        if (j->status == JOB_FAILED) {
                struct json_object *e = json_object_new_object();

                json_object_object_add(e, "exit_code", json_object_new_int(j->res.exit));
                json_object_object_add(e, "errno", json_object_new_int(-j->res.code));
                json_object_object_add(e, "message", json_object_new_string(j->res.msg));
                json_object_object_add(o, "error", e);
        }
        if (j->status == JOB_OK && j->res.json) {
                struct json_object *v;

                if (json_object_object_get_ex(j->res.json, "scene_id", &v))
                        json_object_object_add(o, "scene_id", json_object_get(v));
                if (json_object_object_get_ex(j->res.json, "upload", &v))
                        json_object_object_add(o, "upload", json_object_get(v));
                if (json_object_object_get_ex(j->res.json, "report", &v))
                        json_object_object_add(o, "report", json_object_get(v));
                if (json_object_object_get_ex(j->res.json, "warnings", &v))
                        json_object_object_add(o, "warnings", json_object_get(v));
        }
        return o;
}

static int report(struct batch *b)
{
        size_t n[4] = { 0 }, unreachable = 0;
        struct json_object *arr = b->o->json ? json_object_new_array() : NULL;
        int ex;

        if (b->o->progress && isatty(STDERR_FILENO) && b->done)
                fputs("\r\033[K", stderr);
        for (size_t i = 0; i < b->n_jobs; i++) {
                const struct job *j = &b->jobs[i];

                n[j->status]++;
                if (j->status == JOB_FAILED) {
                        say_error(b->o, "batch", "%s:%u%s%s: %s", b->file, j->line, j->id ? " " : "",
                                  j->id ? j->id : "", j->res.msg);
                        unreachable += j->res.exit == EXIT_UNREACHABLE;
                }
                if (arr)
                        json_object_array_add(arr, batch_job_json(j));
        }
        bool all_ok = n[JOB_FAILED] == 0 && n[JOB_PENDING] == 0;
        if (interrupted())
                say_error(b->o, "batch", "interrupted by %s: %zu jobs not run (running the batch again resumes)",
                          interrupt_name(), n[JOB_PENDING]);
        ex = all_ok ? EXIT_OK : interrupted() ? EXIT_INTERRUPTED
                 : (unreachable && unreachable == n[JOB_FAILED]) ? EXIT_UNREACHABLE : EXIT_FAILED;
        if (arr) {
                struct json_object *j = json_object_new_object(), *s = json_object_new_object();

                json_object_object_add(j, "ok", json_object_new_boolean(all_ok));
                json_object_object_add(j, "command", json_object_new_string("batch"));
                json_object_object_add(j, "jobs", arr);
                json_object_object_add(s, "total", json_object_new_uint64(b->n_jobs));
                json_object_object_add(s, "ok", json_object_new_uint64(n[JOB_OK]));
                json_object_object_add(s, "skipped", json_object_new_uint64(n[JOB_SKIPPED]));
                json_object_object_add(s, "failed", json_object_new_uint64(n[JOB_FAILED]));
                json_object_object_add(s, "not_run", json_object_new_uint64(n[JOB_PENDING]));
                json_object_object_add(s, "exit_code", json_object_new_int(ex));
                json_object_object_add(j, "summary", s);
                print_json(j);
        } else if (!all_ok) {
                fprintf(stderr, "batch: %zu jobs: %zu ok, %zu skipped, %zu failed, %zu not run\n", b->n_jobs,
                        n[JOB_OK], n[JOB_SKIPPED], n[JOB_FAILED], n[JOB_PENDING]);
                mark_reported();
        }
        return ex;
}

void batch_free(struct batch *b)
{
        for (size_t i = 0; i < b->n_jobs; i++) {
                struct job *j = &b->jobs[i];

                free(j->id);
                free(j->scene);
                free(j->out);
                free(j->png);
                free((char *)j->args.evaluator);
                free((char *)j->args.normalization);
                free((char *)j->args.view);
                json_object_put(j->res.json);
                json_object_put(j->src);
        }
        free(b->jobs);
}

int batch_run(struct batch *b, int parallel)
{
        pthread_t th[BATCH_MAX_PARALLEL];
        struct worker_arg wa[BATCH_MAX_PARALLEL];
        int started = 0;

        catch_signals();
        if ((size_t)parallel > b->n_jobs)
                parallel = b->n_jobs ? (int)b->n_jobs : 1;
        for (int i = 0; i < parallel; i++) {
                wa[started] = (struct worker_arg){ .b = b, .slot = 1 + started };
                if (pthread_create(&th[started], NULL, worker, &wa[started]) == 0)
                        started++;
        }
        if (started == 0) {
                wa[0] = (struct worker_arg){ .b = b, .slot = 1 };
                worker(&wa[0]);
        }
        for (int i = 0; i < started; i++)
                pthread_join(th[i], NULL);
        return report(b);
}

int cmd_batch(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl batch [-j N] [--force] [--json] JOBS.jsonl\n"
                "       brdfctl batch [OPTIONS] JOBS.jsonl --slurm [--dry-run] [--wait] [SBATCH OPTIONS]\n"
                "Runs one render per line of JOBS.jsonl, e.g.\n"
                "  {\"scene\": \"femur.json\", \"out\": \"femur-64.exr\", \"png\": \"femur-64.png\", \"spp\": 64}\n"
                "keys: scene, out (required), png, id, spp, width, height, seed, evaluator,\n"
                "normalization; paths relative to the job file. Blank lines and lines\n"
                "starting with # are ignored.\n"
                "  -j, --jobs N   renders in flight at once (1..64, default 2; a Slurm task:\n"
                "                 its CPU count)\n"
                "  -f, --force    also run jobs whose outputs exist (default: skip them,\n"
                "                 so an interrupted batch resumes where it stopped)\n"
                "Slurm (docs/batch.md): the jobs whose outputs are missing, in shards balanced\n"
                "by cost (pixels x spp x integrator), one array task per shard; arguments after\n"
                "--slurm that are not brdfctl's go to sbatch (after --: all of them).\n"
                "  --slurm              submit a job array with sbatch; print its job id\n"
                "  --dry-run            print the sbatch script instead (nothing submitted)\n"
                "  --wait               follow the array (a line per shard), then report on all jobs\n"
                "  --shards N           array tasks (1..1000, default 8, at most one per job)\n"
                "  --run-dir DIR        shard lists, journals, task logs (default JOBS.jsonl.slurm)\n"
                "  --brdfd PATH         brdfd each task starts on a private socket (default: beside\n"
                "                       brdfctl, else PATH, /usr/local/sbin, /usr/sbin)\n"
                "  --brdfd-config FILE  its configuration (default: built-in defaults)\n"
                "  --socket PATH        use the brdfd at PATH on each node instead\n"
                "  --poll SECONDS       squeue interval for --wait (1..3600, default 10)\n"
                "  --slurm-task DIR     run one array task (what the sbatch script runs)\n"
                "Exit 0 when every job succeeded or was skipped, 1 when one failed or was not run\n"
                "(3 when all failures were an unreachable daemon, 130 when interrupted); --slurm:\n"
                "2 usage, 4 a bad job list or scene (nothing submitted), 11 sbatch or squeue\n"
                "missing or failing, the submission refused (nothing submitted).\n";
        static const struct option own[] = {
                { "jobs", required_argument, NULL, 'j' },
                { "force", no_argument, NULL, 'f' },
                { NULL, 0, NULL, 0 },
        };
        struct batch b = { .o = o, .lock = PTHREAD_MUTEX_INITIALIZER };
        int ex = EXIT_OK, c, parallel = 2;
        char *dir, *slash;
        FILE *f;

        if (batch_wants_slurm(argc, argv))
                return cmd_batch_slurm(o, argc, argv);
        volume_set_progress(false); /* the batch's status line is the progress */
        while ((c = common_getopt(o, argc, argv, "j:f", own, &ex)) != -1) {
                if (c == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                if (c == 'f') {
                        b.force = true;
                } else if (c == 'j') {
                        uint64_t v;

                        if (arg_uint(optarg, 1, BATCH_MAX_PARALLEL, &v) < 0) {
                                say_error(o, "batch", "-j: must be 1..%d, got \"%s\"", BATCH_MAX_PARALLEL, optarg);
                                return EXIT_USAGE;
                        }
                        parallel = (int)v;
                } else {
                        return ex ? ex : EXIT_USAGE;
                }
        }
        if (argc - optind != 1) {
                say_error(o, "batch", "expected one job file (see brdfctl batch --help)");
                return EXIT_USAGE;
        }
        b.file = argv[optind];
        f = strcmp(b.file, "-") == 0 ? stdin : fopen(b.file, "re");
        if (!f) {
                say_error(o, "batch", "%s: %s", b.file, strerror(errno));
                return EXIT_USAGE;
        }
        dir = strdup(strcmp(b.file, "-") == 0 ? "" : b.file);
        if (!dir) {
                if (f != stdin)
                        fclose(f);
                say_error(o, "batch", "out of memory");
                return EXIT_FAILED;
        }
        slash = strrchr(dir, '/');
        if (slash)
                slash[slash == dir ? 1 : 0] = '\0';
        else
                dir[0] = '\0';
        int r = batch_read_jobs(&b, f, dir);
        if (f != stdin)
                fclose(f);
        free(dir);
        ex = r < 0 ? EXIT_FAILED : batch_run(&b, parallel);
        batch_free(&b);
        return ex;
}
