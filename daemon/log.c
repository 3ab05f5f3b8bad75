#include "log.h"

#include <errno.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

/* Written by the main thread (setup, SIGHUP), read by workers. */
static atomic_int log_level = LOG_INFO;
static bool log_journal;

static const char *const level_names[] = {
        [LOG_EMERG] = "emerg", [LOG_ALERT] = "alert", [LOG_CRIT] = "crit",
        [LOG_ERR] = "err",     [LOG_WARNING] = "warning", [LOG_NOTICE] = "notice",
        [LOG_INFO] = "info",   [LOG_DEBUG] = "debug",
};

/* JOURNAL_STREAM is "device:inode" of the stream systemd connected to our
 * stderr; only when it still is stderr do we emit <N> prefixes (a child
 * with redirected stderr must not). */
static bool stderr_is_journal(void)
{
        const char *e = getenv("JOURNAL_STREAM");
        unsigned long long dev, ino;
        struct stat st;

        if (!e || sscanf(e, "%llu:%llu", &dev, &ino) != 2)
                return false;
        if (fstat(2, &st) < 0)
                return false;
        return (unsigned long long)st.st_dev == dev && (unsigned long long)st.st_ino == ino;
}

void log_setup(void)
{
        log_journal = stderr_is_journal();
}

bool log_to_journal(void)
{
        return log_journal;
}

void log_set_level(int level)
{
        atomic_store(&log_level, level);
}

int log_get_level(void)
{
        return atomic_load(&log_level);
}

int log_level_from_name(const char *name, int *ret)
{
        for (int i = 0; i <= LOG_DEBUG; i++)
                if (strcmp(name, level_names[i]) == 0) {
                        *ret = i;
                        return 0;
                }
        if (strcmp(name, "error") == 0)
                *ret = LOG_ERR;
        else if (strcmp(name, "warn") == 0)
                *ret = LOG_WARNING;
        else
                return -EINVAL;
        return 0;
}

const char *log_level_name(int level)
{
        return level >= 0 && level <= LOG_DEBUG ? level_names[level] : "unknown";
}

void log_msg(int level, const char *fmt, ...)
{
        char line[1024];
        va_list ap;
        int n;

        if (level > atomic_load(&log_level))
                return;
        if (log_journal)
                n = snprintf(line, sizeof(line), "<%d>", level);
        else
                n = snprintf(line, sizeof(line), "brdfd[%s]: ", log_level_name(level));
        va_start(ap, fmt);
        vsnprintf(line + n, sizeof(line) - (size_t)n, fmt, ap);
        va_end(ap);
        /* One fputs per line: stdio locks the stream, so lines from worker
         * threads do not interleave. */
        flockfile(stderr);
        fputs(line, stderr);
        fputc('\n', stderr);
        funlockfile(stderr);
}
