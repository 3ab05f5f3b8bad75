/* The listening socket: inherited from systemd (socket activation,
 * sd_listen_fds through notify_listen_fd) or bound at a path in standalone
 * mode, after removing a stale socket file safely. */
#ifndef BRDFD_LISTEN_H
#define BRDFD_LISTEN_H

#include <stdbool.h>
#include <sys/types.h>

#include "error.h"

/* Returns the fd; *ret_activated tells whether systemd passed it. */
int listen_open(const char *path, mode_t mode, bool *ret_activated, int *ret_fd,
                struct core_error *err);
/* Removes path if it is still our socket (standalone mode). */
void listen_close(int fd, const char *path, bool activated);

#endif
