#include "loop.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <time.h>
#include <unistd.h>

#define LOOP_BATCH 64

/* One registration. Kept in a heap object that epoll_event.data points at,
 * so callbacks need no fd-indexed table. Deleted registrations are parked
 * on a list and freed after the current batch: an event later in the same
 * batch may still point at them. */
struct reg {
        int fd;
        unsigned mask;
        bool dead;
        loop_file_fn fn;
        void *data;
        struct reg *next; /* all live registrations / dead list */
};

struct loop {
        int epfd;
        bool stop;
        struct reg *regs;
        struct reg *dead;
        unsigned tick_ms;
        uint64_t next_tick;
        loop_tick_fn tick_fn;
        void *tick_data;
        loop_before_sleep_fn before_sleep;
        void *before_sleep_data;
};

uint64_t loop_now_usec(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

int loop_new(struct loop **ret)
{
        struct loop *l = calloc(1, sizeof(*l));

        if (!l)
                return -ENOMEM;
        l->epfd = epoll_create1(EPOLL_CLOEXEC);
        if (l->epfd < 0) {
                int r = -errno;

                free(l);
                return r;
        }
        *ret = l;
        return 0;
}

static void free_list(struct reg *r)
{
        while (r) {
                struct reg *n = r->next;

                free(r);
                r = n;
        }
}

void loop_free(struct loop *l)
{
        if (!l)
                return;
        free_list(l->regs);
        free_list(l->dead);
        close(l->epfd);
        free(l);
}

static struct reg *reg_find(struct loop *l, int fd)
{
        for (struct reg *r = l->regs; r; r = r->next)
                if (r->fd == fd)
                        return r;
        return NULL;
}

static uint32_t to_epoll(unsigned mask)
{
        return (mask & LOOP_READ ? EPOLLIN : 0) | (mask & LOOP_WRITE ? EPOLLOUT : 0);
}

int loop_add(struct loop *l, int fd, unsigned mask, loop_file_fn fn, void *data)
{
        struct epoll_event ev = { 0 };
        struct reg *r = calloc(1, sizeof(*r));

        if (!r)
                return -ENOMEM;
        r->fd = fd;
        r->mask = mask;
        r->fn = fn;
        r->data = data;
        ev.events = to_epoll(mask);
        ev.data.ptr = r;
        if (epoll_ctl(l->epfd, EPOLL_CTL_ADD, fd, &ev) < 0) {
                int e = -errno;

                free(r);
                return e;
        }
        r->next = l->regs;
        l->regs = r;
        return 0;
}

int loop_mod(struct loop *l, int fd, unsigned mask, loop_file_fn fn, void *data)
{
        struct epoll_event ev = { 0 };
        struct reg *r = reg_find(l, fd);

        if (!r)
                return -ENOENT;
        if (r->mask != mask) {
                ev.events = to_epoll(mask);
                ev.data.ptr = r;
                if (epoll_ctl(l->epfd, EPOLL_CTL_MOD, fd, &ev) < 0)
                        return -errno;
        }
        r->mask = mask;
        r->fn = fn;
        r->data = data;
        return 0;
}

void loop_del(struct loop *l, int fd)
{
        struct reg **pp = &l->regs;

        while (*pp && (*pp)->fd != fd)
                pp = &(*pp)->next;
        if (!*pp)
                return;
        struct reg *r = *pp;

        *pp = r->next;
        epoll_ctl(l->epfd, EPOLL_CTL_DEL, fd, NULL);
        r->dead = true;
        r->next = l->dead;
        l->dead = r;
}

void loop_set_tick(struct loop *l, unsigned interval_ms, loop_tick_fn fn, void *data)
{
        l->tick_ms = interval_ms;
        l->tick_fn = fn;
        l->tick_data = data;
        l->next_tick = loop_now_usec() + (uint64_t)interval_ms * 1000u;
}

void loop_set_before_sleep(struct loop *l, loop_before_sleep_fn fn, void *data)
{
        l->before_sleep = fn;
        l->before_sleep_data = data;
}

void loop_stop(struct loop *l)
{
        l->stop = true;
}

static int sleep_ms(struct loop *l)
{
        int t = -1;

        if (l->tick_fn) {
                uint64_t now = loop_now_usec();

                t = l->next_tick <= now ? 0 : (int)((l->next_tick - now + 999) / 1000);
        }
        if (l->before_sleep) {
                int b = l->before_sleep(l, l->before_sleep_data);

                if (b >= 0 && (t < 0 || b < t))
                        t = b;
        }
        return t;
}

int loop_run(struct loop *l)
{
        struct epoll_event evs[LOOP_BATCH];

        l->stop = false;
        while (!l->stop) {
                int n = epoll_wait(l->epfd, evs, LOOP_BATCH, sleep_ms(l));

                if (n < 0) {
                        if (errno == EINTR)
                                continue;
                        return -errno;
                }
                for (int i = 0; i < n && !l->stop; i++) {
                        struct reg *r = evs[i].data.ptr;
                        unsigned m = 0;

                        if (r->dead)
                                continue;
                        if (evs[i].events & (EPOLLIN | EPOLLHUP | EPOLLERR))
                                m |= LOOP_READ;
                        if (evs[i].events & EPOLLOUT)
                                m |= LOOP_WRITE;
                        r->fn(l, r->fd, m, r->data);
                }
                free_list(l->dead);
                l->dead = NULL;
                if (l->tick_fn && loop_now_usec() >= l->next_tick) {
                        l->next_tick = loop_now_usec() + (uint64_t)l->tick_ms * 1000u;
                        l->tick_fn(l, l->tick_data);
                }
        }
        return 0;
}
