/* A small epoll event loop in the style of Redis' ae.c: file events with a
 * callback per fd, and one periodic tick for timeouts. Single-threaded:
 * every callback runs on the loop's thread. */
#ifndef BRDFD_LOOP_H
#define BRDFD_LOOP_H

#include <stdbool.h>
#include <stdint.h>

struct loop;

#define LOOP_READ 1u
#define LOOP_WRITE 2u

/* events: LOOP_READ/LOOP_WRITE that fired; hangups and errors are reported
 * as LOOP_READ so the read path sees EOF or the error. */
typedef void (*loop_file_fn)(struct loop *l, int fd, unsigned events, void *data);
typedef void (*loop_tick_fn)(struct loop *l, void *data);
/* Returns the longest the loop may sleep (ms, -1 = forever) before it must
 * run again (e.g. the watchdog). */
typedef int (*loop_before_sleep_fn)(struct loop *l, void *data);

int loop_new(struct loop **ret);
void loop_free(struct loop *l);

/* Registers fd (at most one registration per fd). */
int loop_add(struct loop *l, int fd, unsigned mask, loop_file_fn fn, void *data);
int loop_mod(struct loop *l, int fd, unsigned mask, loop_file_fn fn, void *data);
void loop_del(struct loop *l, int fd);

/* Calls fn every interval_ms (approximately; at least that far apart). */
void loop_set_tick(struct loop *l, unsigned interval_ms, loop_tick_fn fn, void *data);
void loop_set_before_sleep(struct loop *l, loop_before_sleep_fn fn, void *data);

/* Runs until loop_stop(). Returns 0 or a negative errno from epoll_wait. */
int loop_run(struct loop *l);
void loop_stop(struct loop *l);

uint64_t loop_now_usec(void);

#endif
