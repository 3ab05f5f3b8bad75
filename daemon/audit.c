#include "audit.h"

#include <ctype.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include <systemd/sd-journal.h>

#include "brdfd.pb-c.h"
#include "log.h"
#include "server.h"
#include "upload.h"

/* Fixed for ever (generated once with systemd-id128 new): journalctl
 * MESSAGE_ID=... selects one kind of record; docs/operations.md lists them. */
static const char *const message_ids[AUDIT_EVENT_COUNT] = {
        [AUDIT_UPLOAD] = "2fb5cb3b7d194270a52a4a055d1145fe",
        [AUDIT_RENDER] = "fe076b80633d45979c4f4ee4db66d317",
        [AUDIT_COMPARE] = "b8caddfb1e57482081db7c75762d2f0b",
        [AUDIT_DROP] = "03e55c1af0e74bd8853a20402317196e",
        [AUDIT_CANCEL] = "6a4796a40bea4a7b9b4ea15f81a72fdc",
        [AUDIT_PEER_REFUSED] = "509b26355bfc4ac581e67978874bbde7",
        [AUDIT_PEER_REVOKED] = "69b2bbc624a743028aec41de8551a48b",
};

static const char *const event_names[AUDIT_EVENT_COUNT] = {
        [AUDIT_UPLOAD] = "upload",   [AUDIT_RENDER] = "render",
        [AUDIT_COMPARE] = "compare", [AUDIT_DROP] = "drop",
        [AUDIT_CANCEL] = "cancel",   [AUDIT_PEER_REFUSED] = "peer_refused",
        [AUDIT_PEER_REVOKED] = "peer_revoked",
};

const char *audit_event_name(enum audit_event ev)
{
        return ev < AUDIT_EVENT_COUNT ? event_names[ev] : "unknown";
}

const char *audit_message_id(enum audit_event ev)
{
        return ev < AUDIT_EVENT_COUNT ? message_ids[ev] : "";
}

static const char *result_name(int code)
{
        const ProtobufCEnumValue *v;

        if (code == 0)
                return "ok";
        if (code == AUDIT_DISCONNECTED)
                return "disconnected";
        if (code == AUDIT_NOT_FOUND)
                return "not_found";
        v = protobuf_c_enum_descriptor_get_value(&brdfd__v1__error_code__descriptor, code);
        return v ? v->name : "ERROR_UNKNOWN";
}

void audit_read_comm(pid_t pid, char *out, size_t size)
{
        char path[64];
        ssize_t n = -1;
        int fd;

        snprintf(path, sizeof(path), "/proc/%d/comm", (int)pid);
        fd = open(path, O_RDONLY | O_CLOEXEC);
        if (fd >= 0) {
                n = read(fd, out, size - 1);
                close(fd);
        }
        if (n < 0)
                n = 0;
        while (n > 0 && out[n - 1] == '\n')
                n--;
        out[n] = '\0';
}

/* One record. In the stderr line every value is a number, a fixed name, a
 * hex id or the comm made safe, so "split on spaces, then on the first ="
 * parses it. */
struct record {
        enum audit_event ev;
        uint64_t conn_id, request_id, usec;
        pid_t pid;
        uid_t uid;
        gid_t gid;
        const char *comm, *scene, *result, *reason;
};

static void safe_comm(const char *in, char *out, size_t size)
{
        size_t i = 0;

        for (; in[i] && i + 1 < size; i++) {
                unsigned char ch = (unsigned char)in[i];

                out[i] = isalnum(ch) || strchr("._-+:@", ch) ? (char)ch : '_';
        }
        out[i] = '\0';
}

static void emit_stderr(const struct record *r)
{
        char comm[64], line[768];

        safe_comm(r->comm, comm, sizeof(comm));
        snprintf(line, sizeof(line),
                 "brdfd[audit]: MESSAGE_ID=%s BRDFD_EVENT=%s BRDFD_CONN=%llu BRDFD_REQUEST=%s "
                 "BRDFD_REQUEST_ID=%llu BRDFD_PEER_UID=%u BRDFD_PEER_GID=%u BRDFD_PEER_PID=%d "
                 "BRDFD_PEER_COMM=%s BRDFD_SCENE_ID=%s BRDFD_RESULT=%s BRDFD_REASON=%s BRDFD_USEC=%llu",
                 message_ids[r->ev], event_names[r->ev], (unsigned long long)r->conn_id,
                 event_names[r->ev], (unsigned long long)r->request_id, (unsigned)r->uid,
                 (unsigned)r->gid, (int)r->pid, comm[0] ? comm : "-", r->scene ? r->scene : "-",
                 r->result, r->reason ? r->reason : "-", (unsigned long long)r->usec);
        flockfile(stderr);
        fputs(line, stderr);
        fputc('\n', stderr);
        funlockfile(stderr);
}

static void emit(const struct record *r)
{
        char msg[256];

        snprintf(msg, sizeof(msg), "audit: %s by uid %u pid %d (%s)%s%s: %s%s%s",
                 event_names[r->ev], (unsigned)r->uid, (int)r->pid, r->comm,
                 r->scene ? " scene " : "", r->scene ? r->scene : "", r->result,
                 r->reason ? ", " : "", r->reason ? r->reason : "");
        /* The journal only when stderr is the journal stream: then the
         * entry replaces the line; a failed send still leaves the line. */
        if (log_to_journal() &&
            sd_journal_send("MESSAGE=%s", msg, "MESSAGE_ID=%s", message_ids[r->ev],
                            "PRIORITY=%d", LOG_INFO, "SYSLOG_IDENTIFIER=brdfd",
                            "BRDFD_EVENT=%s", event_names[r->ev],
                            "BRDFD_REQUEST=%s", event_names[r->ev],
                            "BRDFD_CONN=%llu", (unsigned long long)r->conn_id,
                            "BRDFD_REQUEST_ID=%llu", (unsigned long long)r->request_id,
                            "BRDFD_PEER_UID=%u", (unsigned)r->uid,
                            "BRDFD_PEER_GID=%u", (unsigned)r->gid,
                            "BRDFD_PEER_PID=%d", (int)r->pid,
                            "BRDFD_PEER_COMM=%s", r->comm,
                            "BRDFD_SCENE_ID=%s", r->scene ? r->scene : "",
                            "BRDFD_RESULT=%s", r->result,
                            "BRDFD_REASON=%s", r->reason ? r->reason : "",
                            "BRDFD_USEC=%llu", (unsigned long long)r->usec, NULL) == 0)
                return;
        emit_stderr(r);
}

void audit_request(const struct conn *c, enum audit_event ev, uint64_t request_id,
                   const char *scene_hex, int code, uint64_t usec)
{
        struct record r = {
                .ev = ev, .conn_id = c->id, .request_id = request_id, .usec = usec,
                .pid = c->pid, .uid = c->uid, .gid = c->gid, .comm = c->comm,
                .scene = scene_hex, .result = result_name(code),
        };

        emit(&r);
}

void audit_job(const struct job *j, int code)
{
        char hex[SCENE_ID_HEX];
        const char *scene = NULL;
        enum audit_event ev = j->kind == JOB_BUILD ? AUDIT_UPLOAD
                              : j->kind == JOB_COMPARE ? AUDIT_COMPARE : AUDIT_RENDER;
        uint64_t now = loop_now_usec();

        if (!j->conn)
                return; /* recorded when its connection went (conn_drop_jobs) */
        if (j->kind == JOB_BUILD && j->upload) {
                cache_format_id(j->upload->id, hex);
                scene = hex;
        } else if (j->pin) {
                scene = j->pin->hex;
        }
        audit_request(j->conn, ev, j->request_id, scene, code,
                      now > j->t_accept ? now - j->t_accept : 0);
}

void audit_peer(enum audit_event ev, uint64_t conn_id, pid_t pid, uid_t uid, gid_t gid,
                int code, const char *reason)
{
        char comm[32];
        struct record r = {
                .ev = ev, .conn_id = conn_id, .pid = pid, .uid = uid, .gid = gid,
                .comm = comm, .result = result_name(code),
                .reason = reason,
        };

        audit_read_comm(pid, comm, sizeof(comm));
        emit(&r);
}
