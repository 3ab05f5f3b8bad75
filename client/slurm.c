/* brdfctl batch --slurm: a job list over a Slurm job array (docs/batch.md).
 *
 * The submitting brdfctl checks the whole job list (nothing is submitted
 * for a list with an error), estimates each job's cost from its scene
 * file (pixels x spp x integrator, without importing meshes), leaves out
 * the jobs whose outputs exist, and deals the rest into shards by cost
 * (longest job first to the least loaded shard). A submission is a folder
 * RUN/sub-N with one shard file per array task, the sbatch script and,
 * once submitted, the array's job id. Each array task runs this brdfctl
 * again (--slurm-task RUN/sub-N): it starts a private brdfd on a socket in
 * its temporary directory with the task's CPUs as workers (or uses the
 * node's system brdfd when --socket is given), renders its shard with the
 * local batch's workers, appends one journal line per finished job to
 * RUN/sub-N/journal-K.jsonl and stops the daemon. --wait follows the
 * array with squeue and merges the journals into one report.
 *
 * Resumability comes from the outputs themselves, as in the local batch:
 * they are written atomically, so an existing output is complete, and a
 * re-submission shards only the jobs whose outputs are missing. The
 * journals say what happened (errors, reports); the disk says what is
 * done. */
#include <ctype.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <limits.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <spawn.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "batch.h"
#include "scenefile.h"

extern char **environ;

#define SLURM_MAX_SHARDS 1000u     /* Slurm's default MaxArraySize is 1001 */
#define SLURM_DEFAULT_SHARDS 8u
#define SLURM_CMD_TIMEOUT_MS 120000
#define SLURM_CMD_MAX_OUTPUT (4u << 20)
#define SLURM_SQUEUE_GRACE_S 300   /* squeue may fail this long (controller restart) */
#define SLURM_DAEMON_START_MS 120000
#define SLURM_DAEMON_STOP_MS 60000

struct slurm_args {
        bool submit, dry_run, wait, force;
        const char *task_dir; /* --slurm-task */
        const char *run_dir, *brdfd, *brdfd_config;
        char *brdfd_config_abs; /* brdfd_config made absolute for the script */
        unsigned shards;
        int parallel;         /* 0: not given */
        unsigned poll_s;
        char **sbatch;        /* the arguments for sbatch */
        int n_sbatch;
        const char *job_file;
};

/* --- small helpers ------------------------------------------------------------ */

static int64_t now_usec(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

static void sleep_ms(unsigned ms)
{
        /* Short steps so that SIGINT is seen at once (nanosleep's EINTR). */
        while (ms > 0 && !interrupted()) {
                unsigned step = ms < 100 ? ms : 100;
                struct timespec ts = { .tv_sec = 0, .tv_nsec = (long)step * 1000000L };

                nanosleep(&ts, NULL);
                ms -= step;
        }
}

static char *abs_path(const char *p)
{
        char cwd[PATH_MAX], *s;

        if (p[0] == '/')
                return strdup(p);
        if (!getcwd(cwd, sizeof(cwd)))
                return NULL;
        if (asprintf(&s, "%s/%s", cwd, p) < 0)
                return NULL;
        return s;
}

static char *dir_of(const char *path)
{
        char *d = strdup(path), *slash;

        if (!d)
                return NULL;
        slash = strrchr(d, '/');
        if (slash)
                slash[slash == d ? 1 : 0] = '\0';
        else
                d[0] = '\0';
        return d;
}

/* 'it''s' quoting for the sbatch script. */
static void shell_quote(FILE *f, const char *s)
{
        fputc('\'', f);
        for (; *s; s++) {
                if (*s == '\'')
                        fputs("'\\''", f);
                else
                        fputc(*s, f);
        }
        fputc('\'', f);
}

static char *read_small_file(const char *path, size_t max)
{
        FILE *f = fopen(path, "re");
        char *buf;
        size_t n;

        if (!f)
                return NULL;
        buf = malloc(max + 1);
        if (!buf) {
                fclose(f);
                return NULL;
        }
        n = fread(buf, 1, max, f);
        fclose(f);
        buf[n] = '\0';
        return buf;
}

static int write_file(const char *path, const char *text, mode_t mode)
{
        int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, mode);
        size_t len = strlen(text), off = 0;

        if (fd < 0)
                return -errno;
        while (off < len) {
                ssize_t w = write(fd, text + off, len - off);

                if (w < 0 && errno == EINTR)
                        continue;
                if (w < 0) {
                        int e = -errno;

                        close(fd);
                        return e;
                }
                off += (size_t)w;
        }
        if (fsync(fd) < 0 || close(fd) < 0)
                return -errno;
        return 0;
}

/* This executable's path, written into the sbatch script. */
static int self_path(char *buf, size_t size)
{
        ssize_t n = readlink("/proc/self/exe", buf, size - 1);

        if (n <= 0 || (size_t)n >= size - 1 || strstr(buf, " (deleted)"))
                return -ENOENT;
        buf[n] = '\0';
        return 0;
}

/* --- running Slurm's commands ------------------------------------------------- */

struct cmd_out {
        char *out, *err;
        int status; /* exit status, or 128 + signal */
};

static void cmd_out_free(struct cmd_out *c)
{
        free(c->out);
        free(c->err);
        c->out = c->err = NULL;
}

static int drain_fd(int fd, char **buf, size_t *len)
{
        char tmp[4096];
        ssize_t n = read(fd, tmp, sizeof(tmp));

        if (n <= 0)
                return n < 0 && (errno == EINTR || errno == EAGAIN) ? 1 : 0;
        if (*len + (size_t)n <= SLURM_CMD_MAX_OUTPUT) {
                char *nb = realloc(*buf, *len + (size_t)n + 1);

                if (!nb)
                        return -ENOMEM;
                memcpy(nb + *len, tmp, (size_t)n);
                *len += (size_t)n;
                nb[*len] = '\0';
                *buf = nb;
        }
        return 1;
}

/* Runs argv (found in PATH) with its output captured; -ENOENT when the
 * program is not installed, -ETIMEDOUT (killed) past the limit. */
static int run_cmd(char *const argv[], struct cmd_out *ret)
{
        posix_spawn_file_actions_t fa;
        int po[2] = { -1, -1 }, pe[2] = { -1, -1 }, r, wst;
        size_t lo = 0, le = 0;
        int64_t deadline = now_usec() + (int64_t)SLURM_CMD_TIMEOUT_MS * 1000;
        bool killed = false;
        pid_t pid;

        memset(ret, 0, sizeof(*ret));
        if (pipe2(po, O_CLOEXEC) < 0 || pipe2(pe, O_CLOEXEC) < 0) {
                r = -errno;
                goto fail;
        }
        posix_spawn_file_actions_init(&fa);
        posix_spawn_file_actions_addopen(&fa, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
        posix_spawn_file_actions_adddup2(&fa, po[1], STDOUT_FILENO);
        posix_spawn_file_actions_adddup2(&fa, pe[1], STDERR_FILENO);
        r = -posix_spawnp(&pid, argv[0], &fa, NULL, argv, environ);
        posix_spawn_file_actions_destroy(&fa);
        close(po[1]);
        close(pe[1]);
        po[1] = pe[1] = -1;
        if (r < 0)
                goto fail;
        ret->out = calloc(1, 1);
        ret->err = calloc(1, 1);
        for (int open_fds = 2; open_fds > 0;) {
                struct pollfd p[2] = { { .fd = po[0], .events = POLLIN }, { .fd = pe[0], .events = POLLIN } };
                int64_t left = (deadline - now_usec()) / 1000;

                if (left <= 0 && !killed) {
                        kill(pid, SIGKILL);
                        killed = true;
                }
                if (poll(p, 2, left > 0 ? (int)(left < 1000 ? left : 1000) : 1000) < 0 && errno != EINTR)
                        break;
                for (int i = 0; i < 2; i++) {
                        if (p[i].fd < 0 || !(p[i].revents & (POLLIN | POLLHUP | POLLERR)))
                                continue;
                        if (drain_fd(p[i].fd, i ? &ret->err : &ret->out, i ? &le : &lo) <= 0) {
                                close(p[i].fd);
                                if (i)
                                        pe[0] = -1;
                                else
                                        po[0] = -1;
                                open_fds--;
                        }
                }
        }
        while (waitpid(pid, &wst, 0) < 0 && errno == EINTR)
                ;
        ret->status = WIFEXITED(wst) ? WEXITSTATUS(wst) : 128 + WTERMSIG(wst);
        r = killed ? -ETIMEDOUT : (!ret->out || !ret->err) ? -ENOMEM : 0;
fail:
        for (int i = 0; i < 2; i++) {
                if (po[i] >= 0)
                        close(po[i]);
                if (pe[i] >= 0)
                        close(pe[i]);
        }
        if (r < 0)
                cmd_out_free(ret);
        return r;
}

/* The command's stderr on one line, for a message. */
static const char *one_line(char *s)
{
        size_t n;

        if (!s)
                return "";
        for (char *p = s; *p; p++)
                if (*p == '\n')
                        *p = ' ';
        n = strlen(s);
        while (n && s[n - 1] == ' ')
                s[--n] = '\0';
        return s;
}

static int say_cmd_failed(const struct opts *o, const char *what, int r, struct cmd_out *c)
{
        if (r == -ENOENT)
                say_error(o, "batch", "%s: not found in PATH (Slurm's client commands must be installed "
                          "where brdfctl batch --slurm runs)", what);
        else if (r == -ETIMEDOUT)
                say_error(o, "batch", "%s: no answer within %d s (killed)", what, SLURM_CMD_TIMEOUT_MS / 1000);
        else if (r < 0)
                say_error(o, "batch", "%s: cannot run: %s", what, strerror(-r));
        else
                say_error(o, "batch", "%s failed (exit %d): %s", what, c->status,
                          c->err && c->err[0] ? one_line(c->err) : "no message");
        return EXIT_SLURM;
}

/* --- options -------------------------------------------------------------------- */

enum {
        OPT_SLURM = 3000, OPT_SLURM_TASK, OPT_DRY_RUN, OPT_WAIT, OPT_SHARDS, OPT_RUN_DIR, OPT_BRDFD,
        OPT_BRDFD_CONFIG, OPT_POLL
};

static const struct option slurm_own[] = {
        { "jobs", required_argument, NULL, 'j' },
        { "force", no_argument, NULL, 'f' },
        { "slurm", no_argument, NULL, OPT_SLURM },
        { "slurm-task", required_argument, NULL, OPT_SLURM_TASK },
        { "dry-run", no_argument, NULL, OPT_DRY_RUN },
        { "wait", no_argument, NULL, OPT_WAIT },
        { "shards", required_argument, NULL, OPT_SHARDS },
        { "run-dir", required_argument, NULL, OPT_RUN_DIR },
        { "brdfd", required_argument, NULL, OPT_BRDFD },
        { "brdfd-config", required_argument, NULL, OPT_BRDFD_CONFIG },
        { "poll", required_argument, NULL, OPT_POLL },
        { NULL, 0, NULL, 0 },
};

/* brdfctl's own options and whether they take a value, for telling them
 * from sbatch's after --slurm. */
static int own_option(const char *a)
{
        static const char *const with_value[] = { "--jobs", "--slurm-task", "--shards", "--run-dir", "--brdfd",
                                                  "--brdfd-config", "--poll", "--socket", "--timeout", NULL };
        static const char *const flags[] = { "--force", "--slurm", "--dry-run", "--wait", "--json",
                                             "--no-progress", "--help", "-f", "-h", NULL };

        for (size_t i = 0; with_value[i]; i++) {
                size_t n = strlen(with_value[i]);

                if (strncmp(a, with_value[i], n) == 0 && (a[n] == '\0' || a[n] == '='))
                        return a[n] == '=' ? 1 : 2;
        }
        for (size_t i = 0; flags[i]; i++)
                if (strcmp(a, flags[i]) == 0)
                        return 1;
        if (strncmp(a, "-j", 2) == 0)
                return a[2] ? 1 : 2;
        return 0;
}

bool batch_wants_slurm(int argc, char **argv)
{
        static const char *const only[] = { "--slurm", "--slurm-task", "--dry-run", "--wait", "--shards",
                                            "--run-dir", "--brdfd", "--brdfd-config", "--poll", NULL };

        for (int i = 1; i < argc && strcmp(argv[i], "--") != 0; i++)
                for (size_t k = 0; only[k]; k++) {
                        size_t n = strlen(only[k]);

                        if (strncmp(argv[i], only[k], n) == 0 && (argv[i][n] == '\0' || argv[i][n] == '='))
                                return true;
                }
        return false;
}

/* sbatch options brdfctl sets itself. */
static int check_sbatch_arg(const struct opts *o, const char *a)
{
        static const char *const refused[] = { "--array", "-a", "--wrap", "--parsable", "-W", NULL };

        for (size_t i = 0; refused[i]; i++) {
                size_t n = strlen(refused[i]);

                if (strncmp(a, refused[i], n) == 0 &&
                    (a[n] == '\0' || a[n] == '=' || (refused[i][1] != '-' && a[n] != '\0'))) {
                        say_error(o, "batch", "sbatch option %s: brdfctl sets it (the array from --shards, "
                                  "the waiting with --wait)", a);
                        return -EINVAL;
                }
        }
        return 0;
}

/* Splits argv: before --slurm everything is brdfctl's; after it, brdfctl's
 * own options are still recognized and the rest goes to sbatch ("--"
 * passes everything after it to sbatch). */
static int split_args(const struct opts *o, int argc, char **argv, char ***ret_mine, int *ret_n_mine,
                      struct slurm_args *s)
{
        char **mine = calloc((size_t)argc + 1, sizeof(char *));
        int n = 0;
        bool after = false;

        s->sbatch = calloc((size_t)argc + 1, sizeof(char *));
        if (!mine || !s->sbatch) {
                free(mine);
                return -ENOMEM;
        }
        for (int i = 0; i < argc; i++) {
                int k = i == 0 ? 1 : own_option(argv[i]);

                if (!after) {
                        after = strcmp(argv[i], "--slurm") == 0;
                        mine[n++] = argv[i];
                        continue;
                }
                if (strcmp(argv[i], "--") == 0) {
                        while (++i < argc)
                                s->sbatch[s->n_sbatch++] = argv[i];
                        break;
                }
                if (k == 0) {
                        if (check_sbatch_arg(o, argv[i]) < 0) {
                                free(mine);
                                return -EINVAL;
                        }
                        s->sbatch[s->n_sbatch++] = argv[i];
                        continue;
                }
                mine[n++] = argv[i];
                if (k == 2 && i + 1 < argc)
                        mine[n++] = argv[++i];
        }
        *ret_mine = mine;
        *ret_n_mine = n;
        return 0;
}

static int parse_uint_opt(const struct opts *o, const char *name, const char *arg, uint64_t lo, uint64_t hi,
                          uint64_t *ret)
{
        if (arg_uint(arg, lo, hi, ret) < 0) {
                say_error(o, "batch", "%s: must be %llu..%llu, got \"%s\"", name, (unsigned long long)lo,
                          (unsigned long long)hi, arg);
                return -EINVAL;
        }
        return 0;
}

static int parse_slurm_opts(struct opts *o, int argc, char **argv, struct slurm_args *s, int *ret_exit)
{
        int c, ex = EXIT_OK;
        uint64_t v;

        while ((c = common_getopt(o, argc, argv, "j:f", slurm_own, &ex)) != -1) {
                switch (c) {
                case 'h':
                        *ret_exit = EXIT_OK;
                        return 1;
                case 'f': s->force = true; break;
                case OPT_SLURM: s->submit = true; break;
                case OPT_DRY_RUN: s->dry_run = true; break;
                case OPT_WAIT: s->wait = true; break;
                case OPT_SLURM_TASK: s->task_dir = optarg; break;
                case OPT_RUN_DIR: s->run_dir = optarg; break;
                case OPT_BRDFD: s->brdfd = optarg; break;
                case OPT_BRDFD_CONFIG: s->brdfd_config = optarg; break;
                case 'j':
                        if (parse_uint_opt(o, "-j", optarg, 1, BATCH_MAX_PARALLEL, &v) < 0)
                                goto usage;
                        s->parallel = (int)v;
                        break;
                case OPT_SHARDS:
                        if (parse_uint_opt(o, "--shards", optarg, 1, SLURM_MAX_SHARDS, &v) < 0)
                                goto usage;
                        s->shards = (unsigned)v;
                        break;
                case OPT_POLL:
                        if (parse_uint_opt(o, "--poll", optarg, 1, 3600, &v) < 0)
                                goto usage;
                        s->poll_s = (unsigned)v;
                        break;
                default:
                        *ret_exit = ex ? ex : EXIT_USAGE;
                        return -1;
                }
        }
        if (s->task_dir) {
                if (s->submit || s->dry_run || s->wait || argc - optind != 0) {
                        say_error(o, "batch", "--slurm-task DIR runs one array task and takes no job file "
                                  "or other Slurm option (it is what the sbatch script runs)");
                        goto usage;
                }
                return 0;
        }
        if (!s->submit) {
                say_error(o, "batch", "--dry-run, --wait, --shards, --run-dir, --brdfd, --brdfd-config and "
                          "--poll need --slurm");
                goto usage;
        }
        if (argc - optind != 1) {
                say_error(o, "batch", "expected one job file before --slurm (the arguments after --slurm "
                          "that are not brdfctl's go to sbatch)");
                goto usage;
        }
        s->job_file = argv[optind];
        if (strcmp(s->job_file, "-") == 0) {
                say_error(o, "batch", "--slurm needs the job list in a file (the array's tasks read it on "
                          "the shared file system), not standard input");
                goto usage;
        }
        return 0;
usage:
        *ret_exit = EXIT_USAGE;
        return -1;
}

/* --- the job list, costs and shards ------------------------------------------- */

static int read_job_file(const struct opts *o, const char *path, struct batch *b)
{
        char *absf = abs_path(path), *dir = absf ? dir_of(absf) : NULL;
        FILE *f = fopen(path, "re");
        int r;

        if (!f) {
                r = -errno;
                say_error(o, "batch", "%s: %s", path, strerror(-r));
                free(dir);
                free(absf);
                return r;
        }
        if (!dir) {
                fclose(f);
                free(absf);
                say_error(o, "batch", "out of memory");
                return -ENOMEM;
        }
        r = batch_read_jobs(b, f, dir);
        fclose(f);
        free(dir);
        free(absf);
        return r;
}

static int cmp_scene(const void *a, const void *b)
{
        const struct job *x = *(const struct job *const *)a, *y = *(const struct job *const *)b;

        return strcmp(x->scene, y->scene);
}

static double view_cost(const struct brdfc_view *v, const struct job *j)
{
        double w = j->args.width ? j->args.width : v->camera.width;
        double h = j->args.height ? j->args.height : v->camera.height;
        double spp = j->args.spp ? j->args.spp : v->spp;
        /* A path sample traces up to max_depth bounces, each a ray and a
         * light sample; a direct sample one ray and its light samples. */
        double integ = strcmp(v->integrator, "path") == 0 ? 1.0 + v->max_depth : 1.0;

        return w * h * spp * integ;
}

/* Every line must parse and every scene file must load (without its
 * meshes, which only have to exist): errors are printed, none submitted. */
static int check_and_cost(const struct opts *o, struct batch *b)
{
        struct job **by_scene = calloc(b->n_jobs + 1, sizeof(*by_scene));
        size_t m = 0, bad = 0;

        if (!by_scene)
                return -ENOMEM;
        for (size_t i = 0; i < b->n_jobs; i++)
                if (b->jobs[i].status != JOB_FAILED)
                        by_scene[m++] = &b->jobs[i];
        qsort(by_scene, m, sizeof(*by_scene), cmp_scene);
        for (size_t i = 0; i < m;) {
                struct core_error err = { 0 };
                struct scene_file *sf = NULL;
                size_t k = i;
                int r = scene_file_load_view(by_scene[i]->scene, &sf, &err);

                while (k < m && strcmp(by_scene[k]->scene, by_scene[i]->scene) == 0) {
                        if (r < 0) {
                                by_scene[k]->status = JOB_FAILED;
                                snprintf(by_scene[k]->res.msg, sizeof(by_scene[k]->res.msg), "%s", err.msg);
                        } else {
                                by_scene[k]->cost = view_cost(&sf->view, by_scene[k]);
                        }
                        k++;
                }
                if (sf)
                        scene_file_free(sf);
                i = k;
        }
        free(by_scene);
        for (size_t i = 0; i < b->n_jobs; i++)
                if (b->jobs[i].status == JOB_FAILED) {
                        say_error(o, "batch", "%s:%u: %s", b->file, b->jobs[i].line, b->jobs[i].res.msg);
                        bad++;
                }
        if (b->n_jobs == 0) {
                say_error(o, "batch", "%s: no jobs in the list", b->file);
                return -EINVAL;
        }
        if (bad) {
                say_error(o, "batch", "%s: %zu of %zu jobs have errors: nothing submitted", b->file, bad,
                          b->n_jobs);
                return -EINVAL;
        }
        return 0;
}

static int cmp_cost_desc(const void *a, const void *b)
{
        const struct job *x = *(const struct job *const *)a, *y = *(const struct job *const *)b;

        if (x->cost != y->cost)
                return x->cost < y->cost ? 1 : -1;
        return x->line < y->line ? -1 : x->line > y->line;
}

struct plan {
        unsigned n_shards;
        double *load;       /* per shard */
        unsigned *count;    /* jobs per shard */
        size_t n_pending, n_complete;
};

/* Longest processing time first: each job, the costliest first, goes to
 * the shard with the least cost so far (within 4/3 of the best split). */
static int make_plan(struct batch *b, unsigned want, bool force, struct plan *p)
{
        struct job **pend = calloc(b->n_jobs + 1, sizeof(*pend));

        memset(p, 0, sizeof(*p));
        if (!pend)
                return -ENOMEM;
        for (size_t i = 0; i < b->n_jobs; i++) {
                struct job *j = &b->jobs[i];

                j->shard = -1;
                if (!force && batch_outputs_exist(j)) {
                        j->status = JOB_SKIPPED;
                        p->n_complete++;
                } else {
                        pend[p->n_pending++] = j;
                }
        }
        p->n_shards = p->n_pending < want ? (unsigned)p->n_pending : want;
        p->load = calloc(p->n_shards + 1, sizeof(double));
        p->count = calloc(p->n_shards + 1, sizeof(unsigned));
        if (!p->load || !p->count) {
                free(pend);
                return -ENOMEM;
        }
        qsort(pend, p->n_pending, sizeof(*pend), cmp_cost_desc);
        for (size_t i = 0; i < p->n_pending; i++) {
                unsigned best = 0;

                for (unsigned k = 1; k < p->n_shards; k++)
                        if (p->load[k] < p->load[best])
                                best = k;
                pend[i]->shard = (int)best;
                p->load[best] += pend[i]->cost;
                p->count[best]++;
        }
        free(pend);
        return 0;
}

static void plan_free(struct plan *p)
{
        free(p->load);
        free(p->count);
}

/* --- the submission folder and script ----------------------------------------- */

static unsigned latest_submission(const char *run_dir)
{
        DIR *d = opendir(run_dir);
        struct dirent *e;
        unsigned best = 0;

        if (!d)
                return 0;
        while ((e = readdir(d))) {
                unsigned n;
                char tail;

                if (sscanf(e->d_name, "sub-%u%c", &n, &tail) == 1 && n > best)
                        best = n;
        }
        closedir(d);
        return best;
}

static char *sub_path(const char *run_dir, unsigned n, const char *file)
{
        char *s;

        if (asprintf(&s, "%s/sub-%u%s%s", run_dir, n, file ? "/" : "", file ? file : "") < 0)
                return NULL;
        return s;
}

static char *make_script(const struct batch *b, const struct slurm_args *s, const struct plan *p,
                         const char *sub, const char *self, const char *brdfd, const struct opts *o)
{
        char *text = NULL;
        size_t len = 0;
        FILE *f = open_memstream(&text, &len);

        if (!f)
                return NULL;
        fprintf(f, "#!/bin/bash\n");
        fprintf(f, "#SBATCH --job-name=brdfctl-batch\n");
        fprintf(f, "#SBATCH --array=0-%u\n", p->n_shards - 1);
        fprintf(f, "#SBATCH --output=%s/task-%%a.log\n", sub);
        fprintf(f, "#SBATCH --open-mode=append\n");
        fprintf(f, "# brdfctl batch --slurm: %s, %zu jobs to render, %zu of %zu complete before,\n",
                b->file, p->n_pending, p->n_complete, b->n_jobs);
        fprintf(f, "# in %u shards balanced by estimated cost (pixels x spp x integrator):\n", p->n_shards);
        for (unsigned k = 0; k < p->n_shards; k++)
                fprintf(f, "#   shard %u (%s/shard-%u.jsonl): %u jobs, cost %.4g\n", k, sub, k, p->count[k],
                        p->load[k]);
        fprintf(f, "# Each task renders its shard with %s,\n",
                o->socket ? "the node's brdfd at the socket below" : "a private brdfd on a socket in its $TMPDIR");
        fprintf(f, "# writing outputs atomically and %s/journal-$SLURM_ARRAY_TASK_ID.jsonl.\n", sub);
        fputs("exec ", f);
        shell_quote(f, self);
        fputs(" batch --no-progress --slurm-task ", f);
        shell_quote(f, sub);
        if (o->socket) {
                fputs(" --socket ", f);
                shell_quote(f, o->socket);
        } else {
                fputs(" --brdfd ", f);
                shell_quote(f, brdfd);
        }
        if (s->brdfd_config && !o->socket) {
                fputs(" --brdfd-config ", f);
                shell_quote(f, s->brdfd_config);
        }
        if (s->parallel)
                fprintf(f, " -j %d", s->parallel);
        if (s->force)
                fputs(" --force", f);
        if (o->timeout_ms > 0)
                fprintf(f, " --timeout %d", o->timeout_ms);
        fputc('\n', f);
        if (fclose(f) != 0) {
                free(text);
                return NULL;
        }
        return text;
}

static int write_shards(const struct batch *b, const struct plan *p, const char *sub)
{
        int r = 0;

        for (unsigned k = 0; k < p->n_shards && r == 0; k++) {
                char *path, *text = NULL;
                size_t len = 0;
                FILE *f = open_memstream(&text, &len);

                if (!f)
                        return -ENOMEM;
                for (size_t i = 0; i < b->n_jobs; i++) {
                        const struct job *j = &b->jobs[i];

                        if (j->shard != (int)k)
                                continue;
                        json_object_object_add(j->src, "line", json_object_new_int64(j->line));
                        fprintf(f, "%s\n", json_object_to_json_string_ext(j->src, JSON_C_TO_STRING_PLAIN |
                                                                                     JSON_C_TO_STRING_NOSLASHESCAPE));
                }
                if (fclose(f) != 0) {
                        free(text);
                        return -ENOMEM;
                }
                path = NULL;
                if (asprintf(&path, "%s/shard-%u.jsonl", sub, k) < 0)
                        r = -ENOMEM;
                else
                        r = write_file(path, text, 0666);
                free(path);
                free(text);
        }
        return r;
}

static void remove_sub(const char *sub)
{
        DIR *d = opendir(sub);
        struct dirent *e;

        if (d) {
                while ((e = readdir(d)))
                        if (e->d_name[0] != '.')
                                unlinkat(dirfd(d), e->d_name, 0);
                closedir(d);
        }
        rmdir(sub);
}

static int find_brdfd(const struct slurm_args *s, const char *self, char **ret)
{
        const char *path = getenv("PATH");
        char *dir = dir_of(self), *cand = NULL, *list = NULL, *save = NULL;
        char *tries[2] = { NULL, NULL };

        if (s->brdfd) {
                *ret = abs_path(s->brdfd);
                free(dir);
                return *ret && access(*ret, X_OK) == 0 ? 0 : -ENOENT;
        }
        /* Installed side by side (PREFIX/bin/brdfctl, PREFIX/sbin/brdfd),
         * then PATH and the sbin folders a user's PATH often lacks. */
        if (dir && asprintf(&tries[0], "%s/../sbin/brdfd", dir) < 0)
                tries[0] = NULL;
        if (asprintf(&list, "%s:/usr/local/sbin:/usr/sbin", path ? path : "/usr/bin") < 0)
                list = NULL;
        free(dir);
        for (int i = 0; i < 1; i++)
                if (tries[i] && access(tries[i], X_OK) == 0) {
                        *ret = realpath(tries[i], NULL);
                        free(tries[i]);
                        free(list);
                        return *ret ? 0 : -ENOMEM;
                }
        free(tries[0]);
        for (char *t = list ? strtok_r(list, ":", &save) : NULL; t; t = strtok_r(NULL, ":", &save)) {
                if (asprintf(&cand, "%s/brdfd", t) < 0)
                        break;
                if (t[0] == '/' && access(cand, X_OK) == 0) {
                        free(list);
                        *ret = cand;
                        return 0;
                }
                free(cand);
        }
        free(list);
        return -ENOENT;
}

/* --- the active array check --------------------------------------------------- */

/* 1 when array job jobid still has tasks queued or running, 0 when not,
 * negative when squeue cannot tell. */
static int array_active(const char *jobid, struct cmd_out *c)
{
        char fmt[] = "%i";
        char *argv[] = { (char *)"squeue", (char *)"-h", (char *)"-j", (char *)jobid, (char *)"-o", fmt, NULL };
        int r = run_cmd(argv, c);

        if (r < 0)
                return r;
        if (c->status != 0)
                /* A finished job that left the controller's memory. */
                return c->err && strstr(c->err, "Invalid job id") ? 0 : -EIO;
        for (const char *p = c->out; *p; p++)
                if (*p != ' ' && *p != '\n')
                        return 1;
        return 0;
}

static char *read_jobid(const char *run_dir, unsigned sub)
{
        char *path = sub_path(run_dir, sub, "jobid"), *id;

        if (!path)
                return NULL;
        id = read_small_file(path, 64);
        free(path);
        if (id)
                id[strspn(id, "0123456789")] = '\0';
        if (id && !id[0]) {
                free(id);
                id = NULL;
        }
        return id;
}

/* --- following the array and merging the journals ----------------------------- */

struct shard_state {
        unsigned jobs;         /* in its shard file */
        unsigned ok, failed, skipped;
        bool started, ended;
        char state[32];        /* Slurm's, from squeue or scontrol */
        char host[64];
        int64_t startup_usec;
        int exit_code;
        char printed[256];
};

static struct job *job_by_line(struct batch *b, unsigned line)
{
        size_t lo = 0, hi = b->n_jobs;

        while (lo < hi) {
                size_t mid = (lo + hi) / 2;

                if (b->jobs[mid].line < line)
                        lo = mid + 1;
                else
                        hi = mid;
        }
        return lo < b->n_jobs && b->jobs[lo].line == line ? &b->jobs[lo] : NULL;
}

static const char *jstr(struct json_object *o, const char *key)
{
        struct json_object *v;

        return json_object_object_get_ex(o, key, &v) && json_object_is_type(v, json_type_string)
               ? json_object_get_string(v) : NULL;
}

static int64_t jint(struct json_object *o, const char *key, int64_t dflt)
{
        struct json_object *v;

        return json_object_object_get_ex(o, key, &v) && json_object_is_type(v, json_type_int)
               ? json_object_get_int64(v) : dflt;
}

/* Calls fn for each JSON object line of path (a journal or shard file). */
static void each_line(const char *path, void (*fn)(struct json_object *, void *), void *ud)
{
        FILE *f = fopen(path, "re");
        char *line = NULL;
        size_t cap = 0;

        if (!f)
                return;
        while (getline(&line, &cap, f) > 0) {
                struct json_object *o = json_tokener_parse(line);

                /* A task killed mid-write leaves at most a partial last line. */
                if (o && json_object_is_type(o, json_type_object))
                        fn(o, ud);
                json_object_put(o);
        }
        free(line);
        fclose(f);
}

struct merge {
        struct batch *b;
        struct shard_state *sh;
        unsigned k;
        struct json_object **entry; /* per job: its journal line, or NULL */
        bool collect;
};

static void shard_line(struct json_object *o, void *ud)
{
        struct merge *m = ud;
        struct job *j = job_by_line(m->b, (unsigned)jint(o, "line", 0));

        m->sh[m->k].jobs++;
        if (j && m->collect)
                j->shard = (int)m->k;
}

static void journal_line(struct json_object *o, void *ud)
{
        struct merge *m = ud;
        struct shard_state *s = &m->sh[m->k];
        const char *ev = jstr(o, "event"), *st;

        if (!ev)
                return;
        if (strcmp(ev, "start") == 0) {
                /* A requeued task starts again: its counts start over, the
                 * outputs it finished stay (they are skipped). */
                s->started = true;
                s->ended = false;
                s->ok = s->failed = s->skipped = 0;
                snprintf(s->host, sizeof(s->host), "%s", jstr(o, "host") ? jstr(o, "host") : "?");
        } else if (strcmp(ev, "ready") == 0) {
                s->startup_usec = jint(o, "startup_usec", -1);
        } else if (strcmp(ev, "end") == 0) {
                s->ended = true;
                s->exit_code = (int)jint(o, "exit_code", -1);
        } else if (strcmp(ev, "job") == 0 && (st = jstr(o, "status"))) {
                struct job *j = job_by_line(m->b, (unsigned)jint(o, "line", 0));

                s->ok += strcmp(st, "ok") == 0;
                s->failed += strcmp(st, "failed") == 0;
                s->skipped += strcmp(st, "skipped") == 0;
                if (j && m->collect && j->shard == (int)m->k) {
                        size_t i = (size_t)(j - m->b->jobs);

                        json_object_put(m->entry[i]);
                        m->entry[i] = json_object_get(o);
                }
        }
}

static void read_journals(struct merge *m, const char *sub, unsigned n_shards)
{
        for (unsigned k = 0; k < n_shards; k++) {
                char *path = NULL;
                struct shard_state *s = &m->sh[k];

                s->ok = s->failed = s->skipped = 0;
                s->started = s->ended = false;
                m->k = k;
                if (asprintf(&path, "%s/journal-%u.jsonl", sub, k) >= 0)
                        each_line(path, journal_line, m);
                free(path);
        }
}

/* squeue: the state of each task still queued or running ("" for the
 * others). Returns 0, or negative when squeue failed. */
static int poll_squeue(const char *jobid, struct shard_state *sh, unsigned n, unsigned *ret_active)
{
        char fmt[] = "%K %T";
        char *argv[] = { (char *)"squeue", (char *)"-h", (char *)"-r", (char *)"-j", (char *)jobid,
                         (char *)"-o", fmt, NULL };
        struct cmd_out c;
        int r = run_cmd(argv, &c);
        char *save = NULL;

        if (r < 0)
                return r;
        if (c.status != 0) {
                bool gone = c.err && strstr(c.err, "Invalid job id");

                cmd_out_free(&c);
                if (!gone)
                        return -EIO;
        }
        for (unsigned k = 0; k < n; k++)
                sh[k].state[0] = '\0';
        *ret_active = 0;
        for (char *l = c.out ? strtok_r(c.out, "\n", &save) : NULL; l; l = strtok_r(NULL, "\n", &save)) {
                unsigned k;
                char st[32];

                if (sscanf(l, "%u %31s", &k, st) == 2 && k < n) {
                        snprintf(sh[k].state, sizeof(sh[k].state), "%s", st);
                        (*ret_active)++;
                }
        }
        cmd_out_free(&c);
        return 0;
}

/* After the array: Slurm's final state of the tasks that did not end
 * normally (CANCELLED, TIMEOUT, NODE_FAIL), while the controller still
 * remembers them (MinJobAge). */
static void final_states(const char *jobid, struct shard_state *sh, unsigned n)
{
        char *argv[] = { (char *)"scontrol", (char *)"show", (char *)"job", (char *)"-o", (char *)jobid, NULL };
        struct cmd_out c;
        char *save = NULL;

        if (run_cmd(argv, &c) < 0)
                return;
        for (char *l = c.out ? strtok_r(c.out, "\n", &save) : NULL; l; l = strtok_r(NULL, "\n", &save)) {
                const char *t = strstr(l, " ArrayTaskId="), *st = strstr(l, " JobState=");
                unsigned k;

                if (t && st && sscanf(t, " ArrayTaskId=%u", &k) == 1 && k < n)
                        sscanf(st, " JobState=%31s", sh[k].state);
        }
        cmd_out_free(&c);
}

/* "running on node7": Slurm's RUNNING in a sentence. */
static const char *lower(char *buf, const char *s, size_t size)
{
        size_t i = 0;

        for (; s[i] && i + 1 < size; i++)
                buf[i] = (char)tolower((unsigned char)s[i]);
        buf[i] = '\0';
        return buf;
}

static void print_progress(const char *jobid, struct shard_state *sh, unsigned n, bool final)
{
        for (unsigned k = 0; k < n; k++) {
                struct shard_state *s = &sh[k];
                unsigned done = s->ok + s->failed + s->skipped;
                char line[sizeof(s->printed)];
                char st[sizeof(s->state)];

                if (s->ended && s->exit_code == EXIT_INTERRUPTED && !final)
                        snprintf(line, sizeof(line), "stopped by a signal: %u of %u jobs done", done, s->jobs);
                else if (s->ended && s->exit_code != EXIT_INTERRUPTED)
                        snprintf(line, sizeof(line), "finished: %u ok, %u skipped, %u failed", s->ok, s->skipped,
                                 s->failed);
                else if (s->state[0] && strcmp(s->state, "PENDING") == 0)
                        snprintf(line, sizeof(line), "pending");
                else if (s->state[0] && !final && !s->started)
                        snprintf(line, sizeof(line), "%s, starting", lower(st, s->state, sizeof(st)));
                else if (s->state[0] && !final)
                        snprintf(line, sizeof(line), "%s on %s, %u of %u jobs done", lower(st, s->state, sizeof(st)),
                                 s->host, done, s->jobs);
                else if (!final)
                        continue; /* between squeue and the journal's last line */
                else
                        snprintf(line, sizeof(line), "ended early (%s): %u of %u jobs done, %u not run",
                                 s->state[0] ? s->state : "killed", done, s->jobs,
                                 s->jobs > done ? s->jobs - done : 0);
                if (strcmp(line, s->printed) == 0)
                        continue;
                snprintf(s->printed, sizeof(s->printed), "%s", line);
                fprintf(stderr, "batch: shard %u/%u (job %s_%u): %s\n", k + 1, n, jobid, k, line);
        }
        fflush(stderr);
}

/* Follows the array until no task is queued or running. */
static int follow(const struct opts *o, const char *jobid, struct merge *m, const char *sub, unsigned n,
                  unsigned poll_s)
{
        int64_t failing_since = 0;

        for (;;) {
                unsigned active = 0;
                int r = poll_squeue(jobid, m->sh, n, &active);

                if (r < 0) {
                        int64_t t = now_usec();

                        if (!failing_since)
                                failing_since = t;
                        if (t - failing_since > (int64_t)SLURM_SQUEUE_GRACE_S * 1000000) {
                                say_error(o, "batch", "squeue has failed for %d s: cannot follow array job %s "
                                          "(it may still run; brdfctl batch ... --slurm --wait follows it again)",
                                          SLURM_SQUEUE_GRACE_S, jobid);
                                return EXIT_SLURM;
                        }
                } else {
                        failing_since = 0;
                }
                read_journals(m, sub, n);
                if (r == 0 && active == 0)
                        return EXIT_OK;
                print_progress(jobid, m->sh, n, false);
                sleep_ms(poll_s * 1000);
                if (interrupted()) {
                        say_error(o, "batch", "interrupted by %s: stopped waiting; array job %s goes on "
                                  "(scancel %s stops it; brdfctl batch ... --slurm --wait follows it again)",
                                  interrupt_name(), jobid, jobid);
                        return EXIT_INTERRUPTED;
                }
        }
}

static struct json_object *merged_entry(struct merge *m, size_t i)
{
        struct job *j = &m->b->jobs[i];
        struct json_object *e;

        if (m->entry[i]) {
                e = json_object_new_object();
                json_object_object_foreach(m->entry[i], key, val)
                        if (strcmp(key, "event") != 0)
                                json_object_object_add(e, key, json_object_get(val));
                const char *st = jstr(e, "status");
                j->status = !st ? JOB_PENDING : strcmp(st, "ok") == 0 ? JOB_OK : strcmp(st, "skipped") == 0
                            ? JOB_SKIPPED : strcmp(st, "failed") == 0 ? JOB_FAILED : JOB_PENDING;
                if (j->status == JOB_FAILED) {
                        struct json_object *err;

                        if (json_object_object_get_ex(e, "error", &err)) {
                                snprintf(j->res.msg, sizeof(j->res.msg), "%s",
                                         jstr(err, "message") ? jstr(err, "message") : "failed");
                                j->res.exit = (int)jint(err, "exit_code", EXIT_FAILED);
                        }
                }
        } else {
                /* No journal line: the disk decides. An output that exists
                 * is complete (atomic writes): rendered by this array if
                 * the job was in a shard, before it if not. */
                if (j->status != JOB_FAILED)
                        j->status = batch_outputs_exist(j) ? (j->shard >= 0 ? JOB_OK : JOB_SKIPPED) : JOB_PENDING;
                e = batch_job_json(j);
        }
        json_object_object_add(e, "shard", j->shard >= 0 ? json_object_new_int(j->shard) : NULL);
        return e;
}

static struct json_object *shard_json(const struct shard_state *s, unsigned k)
{
        struct json_object *o = json_object_new_object();

        json_object_object_add(o, "index", json_object_new_int((int)k));
        json_object_object_add(o, "jobs", json_object_new_int((int)s->jobs));
        /* A task stopped by scancel or its time limit may still end
         * cleanly (SIGTERM: exit 130), with jobs not run. */
        json_object_object_add(o, "state", json_object_new_string(s->ended && s->exit_code != EXIT_INTERRUPTED
                                                                  ? "finished" : "ended-early"));
        json_object_object_add(o, "slurm_state", s->state[0] ? json_object_new_string(s->state) : NULL);
        json_object_object_add(o, "host", s->started ? json_object_new_string(s->host) : NULL);
        json_object_object_add(o, "ok", json_object_new_int((int)s->ok));
        json_object_object_add(o, "skipped", json_object_new_int((int)s->skipped));
        json_object_object_add(o, "failed", json_object_new_int((int)s->failed));
        json_object_object_add(o, "startup_usec", s->startup_usec > 0 ? json_object_new_int64(s->startup_usec)
                                                                        : NULL);
        return o;
}

/* One report for the whole job list, in its order: what the journals say,
 * and the disk where they say nothing. */
static int merged_report(const struct opts *o, struct merge *m, const char *jobid, const char *sub,
                         unsigned n)
{
        struct batch *b = m->b;
        size_t cnt[4] = { 0 }, unreachable = 0;
        struct json_object *arr = json_object_new_array(), *shards = json_object_new_array();
        int ex;

        for (size_t i = 0; i < b->n_jobs; i++) {
                struct json_object *e = merged_entry(m, i);
                const struct job *j = &b->jobs[i];

                cnt[j->status]++;
                if (j->status == JOB_FAILED) {
                        say_error(o, "batch", "%s:%u%s%s: %s", b->file, j->line, j->id ? " " : "",
                                  j->id ? j->id : "", j->res.msg);
                        unreachable += j->res.exit == EXIT_UNREACHABLE;
                }
                json_object_array_add(arr, e);
        }
        for (unsigned k = 0; k < n; k++)
                json_object_array_add(shards, shard_json(&m->sh[k], k));
        bool all_ok = cnt[JOB_FAILED] == 0 && cnt[JOB_PENDING] == 0;
        ex = all_ok ? EXIT_OK : (unreachable && unreachable == cnt[JOB_FAILED] && !cnt[JOB_PENDING])
                 ? EXIT_UNREACHABLE : EXIT_FAILED;
        fprintf(stderr, "batch: %s%s%s%zu jobs: %zu ok, %zu skipped, %zu failed, %zu not run%s\n",
                jobid ? "array job " : "", jobid ? jobid : "", jobid ? ": " : "", b->n_jobs, cnt[JOB_OK], cnt[JOB_SKIPPED], cnt[JOB_FAILED], cnt[JOB_PENDING],
                cnt[JOB_PENDING] ? " (submitting again renders what is missing)" : "");
        mark_reported();
        if (o->json) {
                struct json_object *j = json_object_new_object(), *s = json_object_new_object(),
                                   *sl = json_object_new_object();

                json_object_object_add(j, "ok", json_object_new_boolean(all_ok));
                json_object_object_add(j, "command", json_object_new_string("batch"));
                json_object_object_add(j, "jobs", arr);
                json_object_object_add(s, "total", json_object_new_uint64(b->n_jobs));
                json_object_object_add(s, "ok", json_object_new_uint64(cnt[JOB_OK]));
                json_object_object_add(s, "skipped", json_object_new_uint64(cnt[JOB_SKIPPED]));
                json_object_object_add(s, "failed", json_object_new_uint64(cnt[JOB_FAILED]));
                json_object_object_add(s, "not_run", json_object_new_uint64(cnt[JOB_PENDING]));
                json_object_object_add(s, "exit_code", json_object_new_int(ex));
                json_object_object_add(j, "summary", s);
                json_object_object_add(sl, "job_id", jobid ? json_object_new_string(jobid) : NULL);
                json_object_object_add(sl, "submission", sub ? json_object_new_string(sub) : NULL);
                json_object_object_add(sl, "shards", shards);
                json_object_object_add(j, "slurm", sl);
                print_json(j);
        } else {
                json_object_put(arr);
                json_object_put(shards);
        }
        return ex;
}

/* --wait: follow submission sub_n of the run folder (jobid NULL: none to
 * follow), then report. */
static int wait_and_merge(const struct opts *o, const struct slurm_args *s, struct batch *b,
                          const char *run_dir, unsigned sub_n, const char *jobid)
{
        char *sub = jobid ? sub_path(run_dir, sub_n, NULL) : strdup(run_dir);
        struct merge m = { .b = b };
        unsigned n = 0;
        int ex;

        if (!sub)
                return EXIT_FAILED;
        for (; jobid; n++) {
                char *p = NULL;
                bool there;

                if (asprintf(&p, "%s/shard-%u.jsonl", sub, n) < 0)
                        break;
                there = access(p, F_OK) == 0;
                free(p);
                if (!there)
                        break;
        }
        m.sh = calloc(n + 1, sizeof(*m.sh));
        m.entry = calloc(b->n_jobs + 1, sizeof(*m.entry));
        if (!m.sh || !m.entry) {
                free(m.sh);
                free(m.entry);
                free(sub);
                return EXIT_FAILED;
        }
        for (size_t i = 0; i < b->n_jobs; i++)
                b->jobs[i].shard = -1;
        m.collect = true;
        for (unsigned k = 0; k < n; k++) {
                char *p = NULL;

                m.k = k;
                if (asprintf(&p, "%s/shard-%u.jsonl", sub, k) >= 0)
                        each_line(p, shard_line, &m);
                free(p);
        }
        catch_signals();
        ex = jobid ? follow(o, jobid, &m, sub, n, s->poll_s ? s->poll_s : 10) : EXIT_OK;
        if (ex == EXIT_OK && jobid) {
                final_states(jobid, m.sh, n);
                read_journals(&m, sub, n);
                print_progress(jobid, m.sh, n, true);
        }
        if (ex == EXIT_OK)
                ex = merged_report(o, &m, jobid, jobid ? sub : NULL, n);
        for (size_t i = 0; i < b->n_jobs; i++)
                json_object_put(m.entry[i]);
        free(m.entry);
        free(m.sh);
        free(sub);
        return ex;
}

/* --- submitting ----------------------------------------------------------------- */

static int print_dry_run(const struct opts *o, const char *script, const char *sub, const struct plan *p,
                         const struct batch *b)
{
        if (!o->json) {
                fputs(script, stdout);
                return EXIT_OK;
        }
        struct json_object *j = json_object_new_object(), *arr = json_object_new_array();

        for (unsigned k = 0; k < p->n_shards; k++) {
                struct json_object *s = json_object_new_object(), *lines = json_object_new_array();

                for (size_t i = 0; i < b->n_jobs; i++)
                        if (b->jobs[i].shard == (int)k)
                                json_object_array_add(lines, json_object_new_int((int)b->jobs[i].line));
                json_object_object_add(s, "index", json_object_new_int((int)k));
                json_object_object_add(s, "lines", lines);
                json_object_object_add(s, "cost", json_object_new_double(p->load[k]));
                json_object_array_add(arr, s);
        }
        json_object_object_add(j, "ok", json_object_new_boolean(1));
        json_object_object_add(j, "command", json_object_new_string("batch"));
        json_object_object_add(j, "dry_run", json_object_new_boolean(1));
        json_object_object_add(j, "submission", json_object_new_string(sub));
        json_object_object_add(j, "total", json_object_new_uint64(b->n_jobs));
        json_object_object_add(j, "to_render", json_object_new_uint64(p->n_pending));
        json_object_object_add(j, "complete", json_object_new_uint64(p->n_complete));
        json_object_object_add(j, "shards", arr);
        json_object_object_add(j, "script", json_object_new_string(script));
        print_json(j);
        return EXIT_OK;
}

static int print_submitted(const struct opts *o, const char *jobid, const char *sub, const struct plan *p)
{
        if (!o->json) {
                printf("%s\n", jobid);
                fflush(stdout);
                return EXIT_OK;
        }
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "ok", json_object_new_boolean(1));
        json_object_object_add(j, "command", json_object_new_string("batch"));
        json_object_object_add(j, "job_id", json_object_new_string(jobid));
        json_object_object_add(j, "submission", json_object_new_string(sub));
        json_object_object_add(j, "shards", json_object_new_int((int)p->n_shards));
        json_object_object_add(j, "to_render", json_object_new_uint64(p->n_pending));
        json_object_object_add(j, "complete", json_object_new_uint64(p->n_complete));
        print_json(j);
        return EXIT_OK;
}

/* sbatch --parsable prints "JOBID" or "JOBID;CLUSTER". */
static int sbatch_submit(const struct opts *o, const struct slurm_args *s, const char *script_path,
                         char **ret_jobid)
{
        char **argv = calloc((size_t)s->n_sbatch + 4, sizeof(char *));
        struct cmd_out c;
        int n = 0, r;
        size_t len;

        if (!argv)
                return EXIT_FAILED;
        argv[n++] = (char *)"sbatch";
        argv[n++] = (char *)"--parsable";
        for (int i = 0; i < s->n_sbatch; i++)
                argv[n++] = s->sbatch[i];
        argv[n++] = (char *)script_path;
        r = run_cmd(argv, &c);
        free(argv);
        if (r < 0 || c.status != 0) {
                say_cmd_failed(o, "sbatch", r, &c);
                say_error(o, "batch", "the submission was refused: nothing was submitted");
                cmd_out_free(&c);
                return EXIT_SLURM;
        }
        len = strspn(c.out, "0123456789");
        if (len == 0 || len > 20) {
                say_error(o, "batch", "sbatch printed no job id (\"%s\")", one_line(c.out));
                cmd_out_free(&c);
                return EXIT_SLURM;
        }
        c.out[len] = '\0';
        *ret_jobid = strdup(c.out);
        cmd_out_free(&c);
        return *ret_jobid ? EXIT_OK : EXIT_FAILED;
}

/* Creates RUN/sub-N with the next free N (mkdir is atomic: two submitters
 * get two folders). */
static int new_submission(const char *run_dir, unsigned *ret_n)
{
        unsigned n = latest_submission(run_dir) + 1;

        if (mkdir(run_dir, 0777) < 0 && errno != EEXIST)
                return -errno;
        for (;; n++) {
                char *p = sub_path(run_dir, n, NULL);
                int r;

                if (!p)
                        return -ENOMEM;
                r = mkdir(p, 0777) < 0 ? -errno : 0;
                free(p);
                if (r == 0) {
                        *ret_n = n;
                        return 0;
                }
                if (r != -EEXIST)
                        return r;
        }
}

static int submit_plan(const struct opts *o, const struct slurm_args *s, struct batch *b, struct plan *p,
                       const char *run_dir, const char *self, const char *brdfd, unsigned *ret_sub,
                       char **ret_jobid)
{
        char *sub = NULL, *script = NULL, *spath = NULL, *jpath = NULL;
        unsigned n = 0; /* set by new_submission(); GCC -O2 without sanitizers cannot tell */
        int r = new_submission(run_dir, &n), ex = EXIT_FAILED;

        if (r < 0) {
                say_error(o, "batch", "%s: cannot create the submission folder: %s", run_dir, strerror(-r));
                return EXIT_OUTPUT;
        }
        sub = sub_path(run_dir, n, NULL);
        spath = sub_path(run_dir, n, "batch.sh");
        jpath = sub_path(run_dir, n, "jobid");
        script = sub ? make_script(b, s, p, sub, self, brdfd, o) : NULL;
        if (!sub || !spath || !jpath || !script)
                goto out;
        r = write_shards(b, p, sub);
        if (r == 0)
                r = write_file(spath, script, 0777);
        if (r < 0) {
                say_error(o, "batch", "%s: %s", sub, strerror(-r));
                ex = EXIT_OUTPUT;
                goto out;
        }
        ex = sbatch_submit(o, s, spath, ret_jobid);
        if (ex != EXIT_OK)
                goto out;
        r = write_file(jpath, *ret_jobid, 0666);
        if (r < 0) {
                say_error(o, "batch", "array job %s submitted, but %s: %s (brdfctl cannot tell it is running: "
                          "scancel it before submitting again)", *ret_jobid, jpath, strerror(-r));
                ex = EXIT_OUTPUT;
        }
        *ret_sub = n;
out:
        if (ex != EXIT_OK && !(ret_jobid && *ret_jobid) && sub)
                remove_sub(sub); /* nothing submitted: nothing left behind */
        free(sub);
        free(script);
        free(spath);
        free(jpath);
        return ex;
}

static int slurm_submit(struct opts *o, struct slurm_args *s)
{
        struct batch b = { .o = o, .file = s->job_file, .lock = PTHREAD_MUTEX_INITIALIZER };
        char self[PATH_MAX], *run_dir = NULL, *brdfd = NULL, *jobid = NULL, *script = NULL;
        struct plan p = { 0 };
        unsigned last, sub_n = 0;
        int ex = EXIT_FAILED, r;

        if (self_path(self, sizeof(self)) < 0) {
                say_error(o, "batch", "cannot find brdfctl's own path for the sbatch script");
                return EXIT_FAILED;
        }
        r = read_job_file(o, s->job_file, &b);
        if (r == -ENOENT || r == -EACCES || r == -EISDIR) {
                batch_free(&b);
                return EXIT_USAGE;
        }
        if (r < 0 || check_and_cost(o, &b) < 0) {
                ex = r == -ENOMEM ? EXIT_FAILED : EXIT_BAD_SCENE;
                goto out;
        }
        if (!o->socket && find_brdfd(s, self, &brdfd) < 0) {
                say_error(o, "batch", "%s: no brdfd to start in the array's tasks (give --brdfd PATH, or "
                          "--socket PATH for the nodes' system brdfd)", s->brdfd ? s->brdfd : "brdfd");
                ex = EXIT_USAGE;
                goto out;
        }
        if (s->brdfd_config && s->brdfd_config[0] != '/') {
                s->brdfd_config_abs = abs_path(s->brdfd_config);
                if (!s->brdfd_config_abs)
                        goto out;
                s->brdfd_config = s->brdfd_config_abs;
        }
        if (asprintf(&run_dir, "%s%s", s->run_dir ? s->run_dir : s->job_file, s->run_dir ? "" : ".slurm") < 0)
                goto out;
        {
                char *a = abs_path(run_dir);

                free(run_dir);
                run_dir = a;
        }
        if (!run_dir || make_plan(&b, s->shards ? s->shards : SLURM_DEFAULT_SHARDS, s->force, &p) < 0)
                goto out;
        last = latest_submission(run_dir);
        if (!s->dry_run && last && (jobid = read_jobid(run_dir, last))) {
                struct cmd_out c;
                int a = array_active(jobid, &c);

                if (a < 0) {
                        ex = say_cmd_failed(o, "squeue", a == -EIO ? 0 : a, &c);
                        say_error(o, "batch", "cannot tell whether array job %s of this job list still runs: "
                                  "nothing submitted", jobid);
                        cmd_out_free(&c);
                        goto out;
                }
                cmd_out_free(&c);
                if (a > 0) {
                        /* Idempotent: the same list submitted twice is one array. */
                        say_error(o, "batch", "array job %s of this job list is still queued or running: nothing "
                                  "submitted (%s; scancel %s to replace it)", jobid,
                                  s->wait ? "following it" : "--wait follows it", jobid);
                        ex = s->wait ? wait_and_merge(o, s, &b, run_dir, last, jobid) : EXIT_OK;
                        goto out;
                }
                free(jobid);
                jobid = NULL;
        }
        if (p.n_pending == 0) {
                say_error(o, "batch", "all %zu jobs of %s are complete: nothing to submit", b.n_jobs, b.file);
                if (!s->wait && !o->json)
                        ex = EXIT_OK;
                else
                        ex = wait_and_merge(o, s, &b, run_dir, 0, NULL);
                goto out;
        }
        if (s->dry_run) {
                char *sub = sub_path(run_dir, last + 1, NULL);

                script = sub ? make_script(&b, s, &p, sub, self, brdfd, o) : NULL;
                ex = script ? print_dry_run(o, script, sub, &p, &b) : EXIT_FAILED;
                free(sub);
                goto out;
        }
        ex = submit_plan(o, s, &b, &p, run_dir, self, brdfd, &sub_n, &jobid);
        if (ex == EXIT_OK && s->wait) {
                fprintf(stderr, "batch: submitted array job %s: %zu jobs in %u shards (%zu complete before)\n",
                        jobid, p.n_pending, p.n_shards, p.n_complete);
                ex = wait_and_merge(o, s, &b, run_dir, sub_n, jobid);
        } else if (ex == EXIT_OK) {
                char *sub = sub_path(run_dir, sub_n, NULL);

                ex = print_submitted(o, jobid, sub ? sub : run_dir, &p);
                free(sub);
        }
out:
        plan_free(&p);
        batch_free(&b);
        free(run_dir);
        free(brdfd);
        free(jobid);
        free(script);
        return ex;
}

/* --- one array task ------------------------------------------------------------- */

struct task {
        int journal;           /* fd, O_APPEND */
        pid_t daemon;          /* private brdfd, 0 none */
        char tmp[256];         /* its folder */
        char sock[PATH_MAX];
        unsigned workers;
};

static void journal_write(struct task *t, struct json_object *o)
{
        char *line = NULL;

        if (t->journal < 0 || asprintf(&line, "%s\n", json_object_to_json_string_ext(
                                           o, JSON_C_TO_STRING_PLAIN | JSON_C_TO_STRING_NOSLASHESCAPE)) < 0)
                return;
        /* One write per line with O_APPEND: a line is whole or, if the task
         * is killed in the middle, the last and partial one. */
        if (write(t->journal, line, strlen(line)) < 0)
                fprintf(stderr, "brdfctl: batch: journal: %s\n", strerror(errno));
        free(line);
}

static void on_job_done(struct batch *b, const struct job *j)
{
        struct json_object *o = batch_job_json(j);

        json_object_object_add(o, "event", json_object_new_string("job"));
        journal_write(b->ud, o);
        json_object_put(o);
}

/* The CPUs Slurm gave the task. */
static unsigned task_cpus(void)
{
        const char *v = getenv("SLURM_CPUS_PER_TASK");
        cpu_set_t set;
        unsigned long n;

        if (!v || !*v)
                v = getenv("SLURM_JOB_CPUS_PER_NODE"); /* "4" or "4(x2)" */
        if (v && (n = strtoul(v, NULL, 10)) >= 1 && n <= 4096)
                return (unsigned)n;
        if (sched_getaffinity(0, sizeof(set), &set) == 0 && CPU_COUNT(&set) > 0)
                return (unsigned)CPU_COUNT(&set);
        return 1;
}

static int start_daemon(const struct opts *o, const struct slurm_args *s, struct task *t)
{
        const char *base = getenv("TMPDIR");
        char workers[16];
        pid_t pid;

        /* sun_path holds 108 bytes. */
        if (!base || base[0] != '/' || strlen(base) > 80)
                base = "/tmp";
        snprintf(t->tmp, sizeof(t->tmp), "%s/brdfctl-task.XXXXXX", base);
        if (!mkdtemp(t->tmp)) {
                say_error(o, "batch", "%s: %s", t->tmp, strerror(errno));
                return -errno;
        }
        snprintf(t->sock, sizeof(t->sock), "%s/brdfd.sock", t->tmp);
        snprintf(workers, sizeof(workers), "%u", t->workers);
        pid_t parent = getpid();
        pid = fork();
        if (pid < 0) {
                say_error(o, "batch", "fork: %s", strerror(errno));
                return -errno;
        }
        if (pid == 0) {
                const char *argv[] = { s->brdfd, "--config", s->brdfd_config ? s->brdfd_config : "/dev/null",
                                       "--socket", t->sock, "--workers", workers, "--set", "render_threads=1",
                                       NULL };

                /* The daemon never outlives its task, even a killed one. */
                prctl(PR_SET_PDEATHSIG, SIGTERM);
                if (getppid() != parent)
                        _exit(1);
                signal(SIGPIPE, SIG_DFL);
                execv(s->brdfd, (char *const *)argv);
                fprintf(stderr, "brdfctl: batch: %s: %s\n", s->brdfd, strerror(errno));
                _exit(127);
        }
        t->daemon = pid;
        return 0;
}

/* Waits until the daemon answers a Hello. */
static int wait_daemon(const struct opts *o, struct task *t)
{
        int64_t deadline = now_usec() + (int64_t)SLURM_DAEMON_START_MS * 1000;

        while (now_usec() < deadline && !interrupted()) {
                struct brdfc_error err = { 0 };
                struct brdfc_conn *c;
                int st;

                if (brdfc_connect_timeout(t->sock, "brdfctl-slurm-task", 5000, &c, &err) == 0) {
                        brdfc_close(c);
                        return 0;
                }
                if (t->daemon && waitpid(t->daemon, &st, WNOHANG) == t->daemon) {
                        t->daemon = 0;
                        say_error(o, "batch", "brdfd exited (status %d) before it answered on %s",
                                  WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st), t->sock);
                        return -ECHILD;
                }
                if (!t->daemon) {
                        say_error(o, "batch", "%s: %s", t->sock, err.msg);
                        return -ECONNREFUSED;
                }
                sleep_ms(50);
        }
        say_error(o, "batch", "brdfd on %s did not answer within %d s", t->sock, SLURM_DAEMON_START_MS / 1000);
        return -ETIMEDOUT;
}

static void stop_daemon(struct task *t)
{
        int64_t deadline = now_usec() + (int64_t)SLURM_DAEMON_STOP_MS * 1000;
        int st;

        if (t->daemon > 0) {
                kill(t->daemon, SIGTERM);
                while (waitpid(t->daemon, &st, WNOHANG) == 0 && now_usec() < deadline) {
                        struct timespec ts = { .tv_sec = 0, .tv_nsec = 50000000L };

                        nanosleep(&ts, NULL);
                }
                if (kill(t->daemon, 0) == 0) {
                        kill(t->daemon, SIGKILL);
                        waitpid(t->daemon, &st, 0);
                }
                t->daemon = 0;
        }
        if (t->tmp[0]) {
                unlink(t->sock);
                rmdir(t->tmp);
        }
}

static struct json_object *event(const char *name)
{
        struct json_object *o = json_object_new_object();
        struct timespec ts;

        clock_gettime(CLOCK_REALTIME, &ts);
        json_object_object_add(o, "event", json_object_new_string(name));
        json_object_object_add(o, "time", json_object_new_double((double)ts.tv_sec + ts.tv_nsec * 1e-9));
        return o;
}

static int slurm_task(struct opts *o, struct slurm_args *s)
{
        const char *id = getenv("SLURM_ARRAY_TASK_ID");
        struct batch b = { .o = o, .lock = PTHREAD_MUTEX_INITIALIZER, .shard_file = true, .force = s->force };
        struct task t = { .journal = -1 };
        char *shard = NULL, *journal = NULL, host[64] = "";
        uint64_t k;
        int ex = EXIT_FAILED, r;
        FILE *f;

        if (!id || arg_uint(id, 0, SLURM_MAX_SHARDS - 1, &k) < 0) {
                say_error(o, "batch", "--slurm-task: SLURM_ARRAY_TASK_ID is %s%s%s: run by the sbatch script of "
                          "brdfctl batch --slurm only", id ? "\"" : "unset", id ? id : "", id ? "\"" : "");
                return EXIT_USAGE;
        }
        if (!o->socket && !s->brdfd) {
                say_error(o, "batch", "--slurm-task needs --brdfd PATH or --socket PATH");
                return EXIT_USAGE;
        }
        if (asprintf(&shard, "%s/shard-%u.jsonl", s->task_dir, (unsigned)k) < 0 ||
            asprintf(&journal, "%s/journal-%u.jsonl", s->task_dir, (unsigned)k) < 0)
                return EXIT_FAILED;
        b.file = shard;
        f = fopen(shard, "re");
        if (!f) {
                say_error(o, "batch", "%s: %s", shard, strerror(errno));
                ex = EXIT_USAGE;
                goto out;
        }
        r = batch_read_jobs(&b, f, "");
        fclose(f);
        if (r < 0)
                goto out;
        t.journal = open(journal, O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC, 0666);
        if (t.journal < 0) {
                say_error(o, "batch", "%s: %s", journal, strerror(errno));
                ex = EXIT_OUTPUT;
                goto out;
        }
        gethostname(host, sizeof(host) - 1);
        t.workers = task_cpus();
        catch_signals();
        int64_t t0 = now_usec();
        if (!o->socket) {
                r = start_daemon(o, s, &t);
                o->socket = t.sock;
        } else {
                snprintf(t.sock, sizeof(t.sock), "%s", o->socket);
                r = 0;
        }
        struct json_object *ev = event("start");
        json_object_object_add(ev, "host", json_object_new_string(host));
        json_object_object_add(ev, "job_id", getenv("SLURM_JOB_ID") ? json_object_new_string(getenv("SLURM_JOB_ID"))
                                                                    : NULL);
        json_object_object_add(ev, "task", json_object_new_int((int)k));
        json_object_object_add(ev, "jobs", json_object_new_int((int)b.n_jobs));
        json_object_object_add(ev, "daemon", json_object_new_string(t.daemon ? "private" : "system"));
        json_object_object_add(ev, "daemon_pid", t.daemon ? json_object_new_int(t.daemon) : NULL);
        json_object_object_add(ev, "workers", t.daemon ? json_object_new_int((int)t.workers) : NULL);
        json_object_object_add(ev, "cpus", json_object_new_int((int)t.workers));
        journal_write(&t, ev);
        json_object_put(ev);
        if (r == 0)
                r = wait_daemon(o, &t);
        if (r < 0) {
                ex = interrupted() ? EXIT_INTERRUPTED : EXIT_UNREACHABLE;
                goto end;
        }
        ev = event("ready");
        json_object_object_add(ev, "startup_usec", json_object_new_int64(now_usec() - t0));
        journal_write(&t, ev);
        json_object_put(ev);
        b.on_job = on_job_done;
        b.ud = &t;
        /* Enough connections to keep every worker busy. */
        ex = batch_run(&b, s->parallel ? s->parallel : (int)t.workers);
end:
        ev = event("end");
        json_object_object_add(ev, "exit_code", json_object_new_int(ex));
        journal_write(&t, ev);
        json_object_put(ev);
out:
        stop_daemon(&t);
        if (t.journal >= 0)
                close(t.journal);
        batch_free(&b);
        free(shard);
        free(journal);
        return ex;
}

/* --- entry ---------------------------------------------------------------------- */

int cmd_batch_slurm(struct opts *o, int argc, char **argv)
{
        struct slurm_args s = { 0 };
        char **mine = NULL;
        int n = 0, ex = EXIT_USAGE, r;

        if (split_args(o, argc, argv, &mine, &n, &s) < 0) {
                free(s.sbatch);
                return EXIT_USAGE;
        }
        r = parse_slurm_opts(o, n, mine, &s, &ex);
        if (r > 0) {
                char *help[] = { argv[0], (char *)"--help", NULL };

                free(mine);
                free(s.sbatch);
                optind = 1;
                return cmd_batch(o, 2, help);
        }
        if (r == 0)
                ex = s.task_dir ? slurm_task(o, &s) : slurm_submit(o, &s);
        free(mine);
        free(s.sbatch);
        free(s.brdfd_config_abs);
        return ex;
}
