/* Writing whole files so that readers never see a partial one. */
#ifndef BRDFD_CORE_ATOMICFILE_H
#define BRDFD_CORE_ATOMICFILE_H

#include <stddef.h>

#include "error.h"

/* Writes all len bytes to fd, retrying short writes and EINTR. */
int write_all_fd(int fd, const void *buf, size_t len, struct core_error *err);

/* Creates a temporary file beside path (same directory, so rename is
 * atomic), writes buf, fsyncs it, renames it over path and fsyncs the
 * directory. On failure the temporary file is removed and path untouched. */
int write_file_atomic(const char *path, const void *buf, size_t len, struct core_error *err);

#endif
