/* The audit trail: one record per request that touches a scene or an image
 * (upload, render, compare, drop, cancel) and per refused peer, at the
 * default log level, so that "who rendered what, and when" can be answered
 * without debug logging (docs/operations.md, "Audit trail").
 *
 * Under systemd (stderr is the journal stream, log.c) each record is one
 * structured journal entry (sd_journal_send) with a fixed MESSAGE_ID per
 * event kind and BRDFD_* fields; otherwise it is one line on stderr,
 * "brdfd[audit]: KEY=value KEY=value ...", with the same keys. Records
 * never hold image content, scene geometry or file paths: only ids,
 * credentials, the result and timings. */
#ifndef BRDFD_AUDIT_H
#define BRDFD_AUDIT_H

#include <stdint.h>
#include <sys/types.h>

struct conn;
struct job;

enum audit_event {
        AUDIT_UPLOAD,
        AUDIT_RENDER,
        AUDIT_COMPARE,
        AUDIT_DROP,
        AUDIT_CANCEL,
        AUDIT_PEER_REFUSED, /* at accept: allow-lists, max_clients(_per_uid) */
        AUDIT_PEER_REVOKED, /* open connection closed by a reload's allow-lists */
        AUDIT_EVENT_COUNT,
};

/* The result of a request whose connection went away before its reply. */
#define AUDIT_DISCONNECTED (-1)
/* A Drop or Cancel answered normally that found nothing of the caller's. */
#define AUDIT_NOT_FOUND (-2)

/* code: 0 for success, a Brdfd__V1__ErrorCode, AUDIT_DISCONNECTED or
 * AUDIT_NOT_FOUND.
 * scene_hex: the scene id (64 hex digits) or NULL when none is known
 * (an inline scene, or a request refused before its id was parsed).
 * usec: from receipt of the request to this result. */
void audit_request(const struct conn *c, enum audit_event ev, uint64_t request_id,
                   const char *scene_hex, int code, uint64_t usec);
/* A job's result; the event, the scene and the time come from the job. */
void audit_job(const struct job *j, int code);
/* A refused or revoked peer: code is the error it was sent, reason names
 * the setting ("allow_users", "max_clients", "max_clients_per_uid"). */
void audit_peer(enum audit_event ev, uint64_t conn_id, pid_t pid, uid_t uid, gid_t gid,
                int code, const char *reason);
/* The peer's /proc/<pid>/comm into out (at least 16 bytes); "" if gone. */
void audit_read_comm(pid_t pid, char *out, size_t size);

const char *audit_event_name(enum audit_event ev);
const char *audit_message_id(enum audit_event ev);

#endif
