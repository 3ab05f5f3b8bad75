/* Issue 19, audit trail: every request that touches a scene or an image
 * and every refused peer leaves one audit record at the default log level.
 *
 * The daemon runs with stderr on a file (no journal stream), so this test
 * reads the stderr form, "brdfd[audit]: KEY=value ...": the journal form
 * (sd_journal_send under systemd) carries the same keys but is not read
 * back here. The expected MESSAGE_IDs are read from docs/operations.md,
 * so the records and the documented list must agree.
 *
 * usage: test_audit BRDFD docs/operations.md (as root: other uids connect) */
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tclient.h"

#define B(x) BRDFD__V1__ENVELOPE__BODY_##x
#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x

static const char *doc_path;

/* One record: its KEY=value pairs. */
struct rec {
        char keys[24][24];
        char vals[24][80];
        int n;
};

static const char *get(const struct rec *r, const char *key)
{
        for (int i = 0; i < r->n; i++)
                if (strcmp(r->keys[i], key) == 0)
                        return r->vals[i];
        return NULL;
}

/* "" for a missing key (or record), where a value is compared or printed. */
static const char *get_or_empty(const struct rec *r, const char *key)
{
        const char *v = r ? get(r, key) : NULL;

        return v ? v : "";
}

static int parse_records(const char *path, struct rec *out, int max)
{
        FILE *f = fopen(path, "r");
        char line[2048];
        int n = 0;

        if (!f)
                return -errno;
        while (n < max && fgets(line, sizeof(line), f)) {
                char *p = strstr(line, "brdfd[audit]: "), *save = NULL, *tok;

                if (!p)
                        continue;
                CHECK(strchr(p, '/') == NULL, "an audit line holds no path: %s", p);
                out[n].n = 0;
                for (tok = strtok_r(p + 14, " \n", &save); tok && out[n].n < 24;
                     tok = strtok_r(NULL, " \n", &save)) {
                        char *eq = strchr(tok, '=');

                        if (!eq)
                                continue;
                        *eq = '\0';
                        snprintf(out[n].keys[out[n].n], sizeof(out[n].keys[0]), "%s", tok);
                        snprintf(out[n].vals[out[n].n], sizeof(out[n].vals[0]), "%s", eq + 1);
                        out[n].n++;
                }
                n++;
        }
        fclose(f);
        return n;
}

/* The MESSAGE_ID the operations doc lists for an event: its table row is
 * "| `event` | `32 hex digits` | ...". */
static bool doc_message_id(const char *event, char out[33])
{
        FILE *f = fopen(doc_path, "r");
        char line[1024], want[64];
        bool found = false;

        if (!f)
                return false;
        snprintf(want, sizeof(want), "| `%s` | `", event);
        while (!found && fgets(line, sizeof(line), f)) {
                char *p = strstr(line, want);

                if (p && strlen(p + strlen(want)) >= 32) {
                        memcpy(out, p + strlen(want), 32);
                        out[32] = '\0';
                        found = true;
                }
        }
        fclose(f);
        return found;
}

/* The record of event with BRDFD_<key> = value, or NULL. */
static const struct rec *find(const struct rec *r, int n, const char *event, const char *key,
                              const char *value)
{
        for (int i = 0; i < n; i++) {
                const char *e = get(&r[i], "BRDFD_EVENT"), *v = get(&r[i], key);

                if (e && v && strcmp(e, event) == 0 && strcmp(v, value) == 0)
                        return &r[i];
        }
        return NULL;
}

static void expect(const struct rec *r, int n, const char *event, const char *id,
                   const char *result, const char *scene, const char *uid)
{
        const struct rec *x = find(r, n, event, "BRDFD_REQUEST_ID", id);
        char mid[33];
        const char *v;

        CHECK(x != NULL, "a %s record for request %s", event, id);
        if (!x)
                return;
        CHECK(doc_message_id(event, mid), "docs/operations.md lists a MESSAGE_ID for %s", event);
        v = get(x, "MESSAGE_ID");
        CHECK(v && strcmp(v, mid) == 0, "%s: MESSAGE_ID %s, documented %s", event, v ? v : "-", mid);
        v = get(x, "BRDFD_RESULT");
        CHECK(v && strcmp(v, result) == 0, "%s %s: result %s, want %s", event, id, v ? v : "-", result);
        v = get(x, "BRDFD_SCENE_ID");
        CHECK(v && strcmp(v, scene ? scene : "-") == 0, "%s %s: scene %s, want %s", event, id,
              v ? v : "-", scene ? scene : "-");
        v = get(x, "BRDFD_PEER_UID");
        CHECK(v && strcmp(v, uid) == 0, "%s %s: uid %s, want %s", event, id, v ? v : "-", uid);
        v = get(x, "BRDFD_REQUEST");
        CHECK(v && strcmp(v, event) == 0, "%s %s: BRDFD_REQUEST %s", event, id, v ? v : "-");
        CHECK(get(x, "BRDFD_USEC") && get(x, "BRDFD_PEER_PID") && get(x, "BRDFD_PEER_COMM"),
              "%s %s: USEC, PEER_PID, PEER_COMM present", event, id);
}

static const struct rec *expect_peer(const struct rec *r, int n, const char *event,
                                     const char *reason, const char *result, const char *uid)
{
        const struct rec *x = find(r, n, event, "BRDFD_REASON", reason);
        char mid[33];
        const char *v;

        CHECK(x != NULL, "a %s record for %s", event, reason);
        if (!x)
                return NULL;
        CHECK(doc_message_id(event, mid) && get(x, "MESSAGE_ID") && strcmp(get(x, "MESSAGE_ID"), mid) == 0,
              "%s: MESSAGE_ID as documented", event);
        v = get(x, "BRDFD_RESULT");
        CHECK(v && strcmp(v, result) == 0, "%s: result %s, want %s", event, v ? v : "-", result);
        v = get(x, "BRDFD_PEER_UID");
        CHECK(v && strcmp(v, uid) == 0, "%s: uid %s, want %s", event, v ? v : "-", uid);
        return x;
}

static Env *request(int fd, uint64_t id, int body, void *msg, int reply)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = body;
        env.hello = msg; /* any member of the body union */
        if (tc_send(fd, &env) < 0)
                return NULL;
        return tc_expect(fd, id, reply);
}

int main(int argc, char **argv)
{
        static struct rec recs[64];
        Brdfd__V1__DropScene ds = BRDFD__V1__DROP_SCENE__INIT;
        Brdfd__V1__Cancel cn = BRDFD__V1__CANCEL__INIT;
        Brdfd__V1__StatsRequest sr = BRDFD__V1__STATS_REQUEST__INIT;
        Brdfd__V1__HealthRequest hr = BRDFD__V1__HEALTH_REQUEST__INIT;
        struct daemon_proc d;
        struct tc_render t;
        struct tc_mesh m;
        char sid[80] = "", uid0[16], pid0[16];
        size_t len;
        uint8_t *img;
        Env *r;
        int fd, fd2, fd3, nob, other, n;

        tc_init(argc, argv);
        if (argc < 3) {
                fprintf(stderr, "usage: test_audit BRDFD OPERATIONS.md\n");
                return 2;
        }
        doc_path = argv[2];
        if (geteuid() != 0) {
                printf("skip: needs root (peers of other uids)\n");
                return 77;
        }
        signal(SIGPIPE, SIG_IGN);
        CHECK(daemon_start(&d, "socket_mode = 0666\nallow_users = 0,65534\nmax_clients_per_uid = 2\n",
                           NULL) == 0, "start");
        fd = tc_connect(d.sock);
        CHECK(fd >= 0 && tc_hello(fd), "hello");
        tc_mesh_sphere(&m, 500, 1);
        r = tc_upload(fd, 10, &m, 4096);
        CHECK(r != NULL, "upload");
        if (r)
                snprintf(sid, sizeof(sid), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_render_init(&t, sid, "phong", 20, 8, 8);
        tc_send_render(fd, 11, &t);
        img = tc_collect_image(fd, 11, &len, NULL);
        CHECK(img != NULL, "render 11");
        free(img);
        tc_render_init(&t, "0000000000000000000000000000000000000000000000000000000000000000",
                       "phong", 20, 8, 8);
        tc_send_render(fd, 12, &t);
        CHECK(tc_expect_error(fd, 12, EC(NOT_FOUND), "not cached"), "render 12 not found");
        ds.scene_id = sid;
        r = request(fd, 13, B(DROP_SCENE), &ds, B(DROP_SCENE_REPLY));
        CHECK(r && r->drop_scene_reply->dropped, "drop 13");
        frame_envelope_free(r);
        r = request(fd, 14, B(DROP_SCENE), &ds, B(DROP_SCENE_REPLY));
        CHECK(r && !r->drop_scene_reply->dropped, "drop 14: nothing left");
        frame_envelope_free(r);
        cn.target_request_id = 999;
        r = request(fd, 15, B(CANCEL), &cn, B(CANCEL_REPLY));
        CHECK(r && !r->cancel_reply->found, "cancel 15 of nothing");
        frame_envelope_free(r);

        /* Refusals: a uid over max_clients_per_uid, one not in allow_users. */
        fd2 = tc_connect(d.sock);
        CHECK(fd2 >= 0 && tc_hello(fd2), "second connection of uid 0");
        fd3 = tc_connect(d.sock);
        CHECK(fd3 >= 0 && tc_expect_error(fd3, 0, EC(BUSY), "max_clients_per_uid"),
              "third connection of uid 0 refused");
        other = tc_connect_as(d.sock, 65533, 65533, NULL, 0);
        CHECK(other >= 0 && tc_expect_error(other, 0, EC(PERMISSION), NULL),
              "uid 65533 refused by allow_users");
        /* A reload that takes 65534 off the allow-list revokes it. */
        nob = tc_connect_as(d.sock, 65534, 65534, NULL, 0);
        CHECK(nob >= 0 && tc_hello(nob), "uid 65534 allowed");
        daemon_write_conf(&d, "socket_mode = 0666\nallow_users = 0\nmax_clients_per_uid = 2\n");
        kill(d.pid, SIGHUP);
        CHECK(daemon_wait_notify(&d, "READY=1", 30000) == 0, "READY=1 after reload");
        CHECK(nob >= 0 && tc_expect_error(nob, 0, EC(PERMISSION), "revoked"), "uid 65534 revoked");

        r = request(fd, 16, B(STATS), &sr, B(STATS_REPLY));
        CHECK(r && r->stats_reply->peers_refused == 3, "Stats peers_refused %llu, want 3",
              r ? (unsigned long long)r->stats_reply->peers_refused : 0ull);
        frame_envelope_free(r);
        r = request(fd, 17, B(HEALTH), &hr, B(HEALTH_REPLY));
        CHECK(r && r->health_reply->peers_refused == 3, "Health peers_refused");
        frame_envelope_free(r);
        close(fd);
        close(fd2);
        close(fd3);
        close(other);
        close(nob);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "clean exit");

        n = parse_records(d.log, recs, 64);
        CHECK(n > 0, "audit records in the daemon's stderr: %d", n);
        snprintf(uid0, sizeof(uid0), "%u", 0u);
        expect(recs, n, "upload", "10", "ok", sid, uid0);
        expect(recs, n, "render", "11", "ok", sid, uid0);
        expect(recs, n, "render", "12", "ERROR_NOT_FOUND", NULL, uid0);
        expect(recs, n, "drop", "13", "ok", sid, uid0);
        expect(recs, n, "drop", "14", "not_found", sid, uid0);
        expect(recs, n, "cancel", "999", "not_found", NULL, uid0);
        {
                const struct rec *x = find(recs, n, "render", "BRDFD_REQUEST_ID", "11");

                snprintf(pid0, sizeof(pid0), "%d", (int)getpid());
                CHECK(x && strcmp(get_or_empty(x, "BRDFD_PEER_PID"), pid0) == 0, "render 11: our pid %s", pid0);
                /* What the kernel calls us: "test_audit", or valgrind's
                 * tool name when scripts/valgrind.sh runs us under memcheck. */
                char comm[32] = "test_audit";
                FILE *cf = fopen("/proc/self/comm", "r");

                if (cf) {
                        if (fgets(comm, sizeof(comm), cf))
                                comm[strcspn(comm, "\n")] = 0;
                        fclose(cf);
                }
                CHECK(x && strcmp(get_or_empty(x, "BRDFD_PEER_COMM"), comm) == 0,
                      "render 11: comm %s, got \"%s\"", comm, get_or_empty(x, "BRDFD_PEER_COMM"));
                CHECK(x && strtoull(get_or_empty(x, "BRDFD_USEC"), NULL, 10) > 0, "render 11: usec > 0");
        }
        expect_peer(recs, n, "peer_refused", "max_clients_per_uid", "ERROR_BUSY", "0");
        expect_peer(recs, n, "peer_refused", "allow_users", "ERROR_PERMISSION", "65533");
        expect_peer(recs, n, "peer_revoked", "allow_users", "ERROR_PERMISSION", "65534");
        if (tc_failures)
                daemon_dump_log(&d);
        daemon_cleanup(&d);
        tc_mesh_free(&m);
        printf("%d failure(s)\n", tc_failures);
        return tc_failures ? 1 : 0;
}
