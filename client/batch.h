/* batch internals shared by the local batch (cmd_batch.c) and its Slurm
 * mode (slurm.c): the parsed job list, the worker pool, the report. */
#ifndef BRDFCTL_BATCH_H
#define BRDFCTL_BATCH_H

#include <pthread.h>
#include <stdbool.h>
#include <stddef.h>

#include <json-c/json.h>

#include "brdfctl.h"
#include "render_job.h"

#define BATCH_MAX_JOBS 100000u
#define BATCH_MAX_LINE (64u << 10)
#define BATCH_MAX_PARALLEL 64

enum job_status { JOB_PENDING, JOB_OK, JOB_SKIPPED, JOB_FAILED };

struct job {
        unsigned line;     /* in the user's job file (a shard file carries it as "line") */
        char *id;
        char *scene, *out, *png; /* resolved against the job file's directory */
        struct render_args args;
        enum job_status status;
        struct job_result res;
        struct json_object *src; /* the line's object with resolved paths (Slurm shards) */
        int shard;         /* Slurm: the shard it was given to, -1 none */
        double cost;       /* Slurm: estimated cost (pixels x spp x integrator) */
};

struct batch;
struct worker_arg {
        struct batch *b;
        int slot; /* cancel_on_signal_slot() */
};

struct batch {
        const struct opts *o;
        const char *file;
        struct job *jobs;
        size_t n_jobs, next, done;
        bool force;
        bool shard_file;   /* lines carry "line" (a Slurm shard file) */
        pthread_mutex_t lock;
        /* Called under lock when a job ends (ok, skipped, failed): the
         * Slurm task's journal. */
        void (*on_job)(struct batch *b, const struct job *j);
        void *ud;
};

/* Reads the job list (f, paths relative to dir); a bad line becomes a
 * failed job with its reason, a list too long is an error (printed). */
int batch_read_jobs(struct batch *b, FILE *f, const char *dir);
/* Runs the pending jobs with parallel connections; prints the report and
 * returns the exit code. */
int batch_run(struct batch *b, int parallel);
/* The job's entry in the --json report. */
struct json_object *batch_job_json(const struct job *j);
const char *batch_status_name(enum job_status s);
bool batch_outputs_exist(const struct job *j);
void batch_free(struct batch *b);

/* brdfctl batch --slurm / --slurm-task (slurm.c); argv as cmd_batch got it. */
int cmd_batch_slurm(struct opts *o, int argc, char **argv);
bool batch_wants_slurm(int argc, char **argv);

#endif
