/* Logging to stderr with syslog levels. Under systemd (JOURNAL_STREAM set
 * and pointing at our stderr) each line starts with "<N>" so journald
 * records the level; otherwise a level word is printed. */
#ifndef BRDFD_LOG_H
#define BRDFD_LOG_H

#include <stdbool.h>
#include <syslog.h>

void log_setup(void);
/* Whether stderr is the journal stream (JOURNAL_STREAM, see log_setup). */
bool log_to_journal(void);
void log_set_level(int level);
int log_get_level(void);
/* "err", "warning", "notice", "info", "debug" (and the syslog aliases
 * "error", "warn") -> LOG_*; -EINVAL for an unknown name. */
int log_level_from_name(const char *name, int *ret);
const char *log_level_name(int level);

void log_msg(int level, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

#define log_err(...) log_msg(LOG_ERR, __VA_ARGS__)
#define log_warning(...) log_msg(LOG_WARNING, __VA_ARGS__)
#define log_notice(...) log_msg(LOG_NOTICE, __VA_ARGS__)
#define log_info(...) log_msg(LOG_INFO, __VA_ARGS__)
#define log_debug(...) log_msg(LOG_DEBUG, __VA_ARGS__)

#endif
