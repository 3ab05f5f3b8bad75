#include "pool.h"

#include <errno.h>
#include <signal.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <unistd.h>

#include "server.h"

void sched_wake(struct sched *s)
{
        uint64_t one = 1;

        /* EAGAIN means the counter is already non-zero: the loop will wake. */
        if (write(s->efd, &one, sizeof(one)) < 0)
                return;
}

static void *worker_main(void *arg)
{
        struct sched *s = arg;

        pthread_mutex_lock(&s->lock);
        for (;;) {
                struct job *j;

                while (!s->stop && !s->todo_head)
                        pthread_cond_wait(&s->cond, &s->lock);
                if (s->stop)
                        break;
                j = s->todo_head;
                s->todo_head = j->done_next;
                if (!s->todo_head)
                        s->todo_tail = NULL;
                pthread_mutex_unlock(&s->lock);

                s->run(j);

                pthread_mutex_lock(&s->lock);
                j->done_next = s->done;
                s->done = j;
                sched_wake(s);
        }
        pthread_mutex_unlock(&s->lock);
        return NULL;
}

int sched_start(struct sched *s, unsigned n, sched_run_fn run)
{
        sigset_t all, old;
        int r = 0;

        memset(s, 0, sizeof(*s));
        s->run = run;
        s->efd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
        if (s->efd < 0)
                return -errno;
        s->threads = calloc(n, sizeof(*s->threads));
        if (!s->threads) {
                close(s->efd);
                return -ENOMEM;
        }
        pthread_mutex_init(&s->lock, NULL);
        pthread_cond_init(&s->cond, NULL);
        /* Workers never take signals: the loop reads them from a signalfd. */
        sigfillset(&all);
        pthread_sigmask(SIG_BLOCK, &all, &old);
        for (unsigned i = 0; i < n; i++) {
                r = -pthread_create(&s->threads[i], NULL, worker_main, s);
                if (r < 0)
                        break;
                s->n_threads++;
        }
        pthread_sigmask(SIG_SETMASK, &old, NULL);
        if (r < 0)
                sched_stop(s);
        return r;
}

void sched_stop(struct sched *s)
{
        if (!s->threads)
                return;
        pthread_mutex_lock(&s->lock);
        s->stop = true;
        pthread_cond_broadcast(&s->cond);
        pthread_mutex_unlock(&s->lock);
        for (unsigned i = 0; i < s->n_threads; i++)
                pthread_join(s->threads[i], NULL);
        free(s->threads);
        s->threads = NULL;
        close(s->efd);
        s->efd = -1;
        pthread_cond_destroy(&s->cond);
        pthread_mutex_destroy(&s->lock);
}

void sched_submit(struct sched *s, struct job *j)
{
        pthread_mutex_lock(&s->lock);
        j->done_next = NULL;
        if (s->todo_tail)
                s->todo_tail->done_next = j;
        else
                s->todo_head = j;
        s->todo_tail = j;
        pthread_cond_signal(&s->cond);
        pthread_mutex_unlock(&s->lock);
}

struct job *sched_take_done(struct sched *s)
{
        struct job *list, *rev = NULL;
        uint64_t v;

        if (read(s->efd, &v, sizeof(v)) < 0 && errno != EAGAIN)
                return NULL;
        pthread_mutex_lock(&s->lock);
        list = s->done;
        s->done = NULL;
        pthread_mutex_unlock(&s->lock);
        while (list) {
                struct job *n = list->done_next;

                list->done_next = rev;
                rev = list;
                list = n;
        }
        return rev;
}
