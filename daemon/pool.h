/* Worker pool: N threads take jobs handed over by the event loop and hand
 * them back finished through a done list and an eventfd the loop polls.
 * The loop decides what runs (queue.c: fairness, limits); the pool only
 * runs what it is given, so it never holds more jobs than it has idle
 * workers. */
#ifndef BRDFD_POOL_H
#define BRDFD_POOL_H

#include <pthread.h>
#include <stdbool.h>

struct job;

typedef void (*sched_run_fn)(struct job *j);

struct sched {
        pthread_mutex_t lock;
        pthread_cond_t cond;
        pthread_t *threads;
        unsigned n_threads;
        bool stop;
        struct job *todo_head, *todo_tail; /* linked by job->done_next */
        struct job *done;                  /* LIFO, reversed on take */
        int efd;                           /* eventfd: done or progress */
        sched_run_fn run;
};

int sched_start(struct sched *s, unsigned n, sched_run_fn run);
void sched_stop(struct sched *s);      /* joins; jobs still todo are left */
void sched_submit(struct sched *s, struct job *j);
/* Takes every finished job, oldest first. Clears the eventfd. */
struct job *sched_take_done(struct sched *s);
/* Wakes the loop (progress). Thread-safe. */
void sched_wake(struct sched *s);

#endif
