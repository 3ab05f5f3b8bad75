/* Integration (issue 12.15): every request gets exactly one terminal
 * reply, however renders, cancels, disconnects and a drain interleave.
 *
 * Worker threads, each with its own connections, run many rounds of short
 * pipelined requests (renders with and without image, compares, invalid
 * renders) with Cancels of earlier ids thrown in, and now and then drop
 * the connection mid-stream. On every connection that stays, each request
 * must end with exactly one terminal frame (RenderDone, CompareReply,
 * CancelReply or Error), nothing may arrive for it afterwards, and a
 * Cancel's answer must agree with the target's end: found -> the target
 * ends after it with ERROR_CANCELLED; not found -> the target had ended
 * before it. Then a drain: SIGTERM while renders run on several
 * connections; each still gets one terminal reply before its connection
 * closes, and the daemon exits 0 (LeakSanitizer, or ThreadSanitizer in a
 * -Db_sanitize=thread build, has its say in that status). Nothing here
 * depends on speed: which of the allowed outcomes happens varies. */
#include <errno.h>
#include <pthread.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

enum { THREADS = 4, ROUNDS = 40, MAX_REQ = 16 };

static struct daemon_proc D;
static char scene_id[65];
static pthread_mutex_t fail_lock = PTHREAD_MUTEX_INITIALIZER;
static int failures;
static unsigned long long terminals_seen, cancels_found, disconnects;

#define FAIL(...)                                                          \
        do {                                                               \
                pthread_mutex_lock(&fail_lock);                            \
                failures++;                                                \
                fprintf(stderr, "%s:%d: ", __FILE__, __LINE__);            \
                fprintf(stderr, __VA_ARGS__);                              \
                fputc('\n', stderr);                                       \
                pthread_mutex_unlock(&fail_lock);                          \
        } while (0)

enum kind { K_RENDER, K_NOIMAGE, K_COMPARE, K_INVALID, K_CANCEL };

struct req {
        uint64_t id;
        enum kind kind;
        uint64_t target;  /* K_CANCEL */
        bool done;        /* terminal frame seen */
        int end_code;     /* Error code of the terminal frame, 0 if none */
        unsigned seq;     /* order of the terminal frame on the connection */
        int found;        /* K_CANCEL: CancelReply.found */
};

static unsigned rnd(unsigned *s)
{
        *s = *s * 1103515245u + 12345u;
        return (*s >> 16) & 0x7fff;
}

static void send_env(int fd, uint64_t id, int body, void *msg)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = body;
        env.hello = msg;
        tc_send(fd, &env);
}

static void send_request(int fd, struct req *q, unsigned *seed)
{
        struct tc_render t;
        unsigned w = 8 + rnd(seed) % 24, h = 8 + rnd(seed) % 24;

        tc_render_init(&t, scene_id, rnd(seed) % 2 ? "blinn-ndf" : "phong", 1 + rnd(seed) % 60, w, h);
        t.integ.spp = 1 + rnd(seed) % 4;
        if (rnd(seed) % 3 == 0)
                t.integ.name = "path";
        if (rnd(seed) % 2)
                t.out.compression = "zip";
        switch (q->kind) {
        case K_NOIMAGE:
                t.rr.no_image = true;
                /* fall through */
        case K_RENDER:
                tc_send_render(fd, q->id, &t);
                break;
        case K_INVALID:
                t.cam.width = 0;
                tc_send_render(fd, q->id, &t);
                break;
        case K_COMPARE: {
                Brdfd__V1__CompareRequest cr = BRDFD__V1__COMPARE_REQUEST__INIT;
                Brdfd__V1__Shading a = BRDFD__V1__SHADING__INIT, b = BRDFD__V1__SHADING__INIT;

                a.evaluator = "exact";
                b.evaluator = "cs16";
                cr.render = &t.rr;
                cr.a = &a;
                cr.b = &b;
                send_env(fd, q->id, B(COMPARE), &cr);
                break;
        }
        case K_CANCEL: {
                Brdfd__V1__Cancel c = BRDFD__V1__CANCEL__INIT;

                c.target_request_id = q->target;
                send_env(fd, q->id, B(CANCEL), &c);
                break;
        }
        }
}

static struct req *find(struct req *rq, int n, uint64_t id)
{
        for (int i = 0; i < n; i++)
                if (rq[i].id == id)
                        return &rq[i];
        return NULL;
}

static bool terminal_for(const struct req *q, int body)
{
        if (body == B(ERROR))
                return true;
        switch (q->kind) {
        case K_RENDER:
        case K_NOIMAGE:
        case K_INVALID:
                return body == B(RENDER_DONE);
        case K_COMPARE:
                return body == B(COMPARE_REPLY);
        case K_CANCEL:
                return body == B(CANCEL_REPLY);
        }
        return false;
}

/* Reads until every request has its terminal frame; checks each frame. */
static void collect(int fd, struct req *rq, int n, int tno, int round)
{
        unsigned seq = 0;
        int left = n;

        while (left > 0) {
                Env *e = tc_recv(fd);
                struct req *q;

                if (!e) {
                        for (int i = 0; i < n; i++)
                                if (!rq[i].done)
                                        FAIL("thread %d round %d: request %llu (kind %d) got no terminal reply (connection closed or 120 s of silence)",
                                             tno, round, (unsigned long long)rq[i].id, rq[i].kind);
                        return;
                }
                q = find(rq, n, e->request_id);
                if (!q) {
                        FAIL("thread %d round %d: frame %s for unknown request %llu", tno, round,
                             frame_body_name(e->body_case), (unsigned long long)e->request_id);
                } else if (q->done) {
                        FAIL("thread %d round %d: %s for request %llu after its terminal reply", tno, round,
                             frame_body_name(e->body_case), (unsigned long long)q->id);
                } else if (terminal_for(q, e->body_case)) {
                        q->done = true;
                        q->seq = seq++;
                        q->end_code = e->body_case == B(ERROR) ? (int)e->error->code : 0;
                        if (e->body_case == B(CANCEL_REPLY))
                                q->found = e->cancel_reply->found;
                        left--;
                } else if (q->kind == K_CANCEL || (q->kind == K_COMPARE && e->body_case != B(PROGRESS)) ||
                           (q->kind == K_NOIMAGE && e->body_case != B(PROGRESS))) {
                        FAIL("thread %d round %d: unexpected %s for request %llu (kind %d)", tno, round,
                             frame_body_name(e->body_case), (unsigned long long)q->id, q->kind);
                }
                frame_envelope_free(e);
        }
}

static void check_round(struct req *rq, int n, int tno, int round)
{
        for (int i = 0; i < n; i++) {
                const struct req *q = &rq[i], *t;

                if (q->kind == K_INVALID && q->end_code != EC(INVALID_ARGUMENT))
                        FAIL("thread %d round %d: invalid render %llu ended with code %d", tno, round,
                             (unsigned long long)q->id, q->end_code);
                if (q->kind != K_CANCEL || !q->done)
                        continue;
                t = find(rq, n, q->target);
                if (!t || !t->done)
                        continue;
                if (q->found && (t->seq < q->seq || t->end_code != EC(CANCELLED)))
                        FAIL("thread %d round %d: Cancel %llu found %llu, which then ended with code %d %s the CancelReply",
                             tno, round, (unsigned long long)q->id, (unsigned long long)t->id, t->end_code,
                             t->seq < q->seq ? "before" : "after");
                if (!q->found && t->seq > q->seq)
                        FAIL("thread %d round %d: Cancel %llu did not find %llu, which was still running (ended after)",
                             tno, round, (unsigned long long)q->id, (unsigned long long)t->id);
                if (q->found) {
                        pthread_mutex_lock(&fail_lock);
                        cancels_found++;
                        pthread_mutex_unlock(&fail_lock);
                }
        }
        pthread_mutex_lock(&fail_lock);
        terminals_seen += (unsigned)n;
        pthread_mutex_unlock(&fail_lock);
}

/* After the last terminal: nothing else may come before a fresh reply. */
static void check_quiet(int fd, int tno, int round)
{
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
        Env *e;

        send_env(fd, 9000, B(STATS), &st);
        e = tc_recv(fd);
        if (!e || e->request_id != 9000 || e->body_case != B(STATS_REPLY))
                FAIL("thread %d round %d: after every terminal reply, got %s for %llu before the Stats reply", tno,
                     round, e ? frame_body_name(e->body_case) : "nothing", e ? (unsigned long long)e->request_id : 0ull);
        frame_envelope_free(e);
}

static void *worker(void *arg)
{
        int tno = (int)(intptr_t)arg;
        unsigned seed = 7919u * (unsigned)(tno + 1);

        for (int round = 0; round < ROUNDS; round++) {
                struct req rq[MAX_REQ];
                int n = 0, fd = tc_connect(D.sock);
                bool drop = rnd(&seed) % 6 == 0;

                if (fd < 0 || !tc_hello(fd)) {
                        FAIL("thread %d round %d: connect/hello", tno, round);
                        if (fd >= 0)
                                close(fd);
                        continue;
                }
                for (int k = 0, want = 2 + (int)(rnd(&seed) % 7); k < want && n < MAX_REQ - 1; k++) {
                        unsigned r = rnd(&seed) % 10;
                        struct req *q = &rq[n++];

                        memset(q, 0, sizeof(*q));
                        q->id = 100 + (uint64_t)k;
                        q->kind = r < 5 ? K_RENDER : r < 7 ? K_NOIMAGE : r < 9 ? K_COMPARE : K_INVALID;
                        send_request(fd, q, &seed);
                        if (rnd(&seed) % 3 == 0) {
                                struct req *c = &rq[n++];

                                memset(c, 0, sizeof(*c));
                                c->id = 500 + (uint64_t)k;
                                c->kind = K_CANCEL;
                                c->target = 100 + rnd(&seed) % (unsigned)(k + 1);
                                send_request(fd, c, &seed);
                        }
                }
                if (drop) {
                        /* Read a few frames, then vanish mid-stream. */
                        for (unsigned f = rnd(&seed) % 6; f > 0; f--)
                                frame_envelope_free(tc_recv(fd));
                        close(fd);
                        pthread_mutex_lock(&fail_lock);
                        disconnects++;
                        pthread_mutex_unlock(&fail_lock);
                        continue;
                }
                collect(fd, rq, n, tno, round);
                check_round(rq, n, tno, round);
                check_quiet(fd, tno, round);
                close(fd);
        }
        return NULL;
}

/* SIGTERM with renders running and queued on several connections: each
 * request still ends with exactly one terminal frame, then EOF. */
static void drain_phase(void)
{
        enum { CONNS = 3, PER = 2 };
        int fds[CONNS];
        struct tc_render t;

        for (int i = 0; i < CONNS; i++) {
                fds[i] = tc_connect(D.sock);
                if (fds[i] < 0 || !tc_hello(fds[i]))
                        FAIL("drain: connect %d", i);
                for (int k = 0; k < PER; k++) {
                        tc_render_init(&t, scene_id, "phong", 20, 256, 256);
                        t.integ.name = "path";
                        t.integ.spp = 32;
                        tc_send_render(fds[i], 10 + (uint64_t)k, &t);
                }
        }
        /* Every request accepted (a Progress each) before the signal. */
        for (int i = 0; i < CONNS; i++)
                for (int k = 0; k < PER; k++) {
                        Env *e = tc_expect(fds[i], 10 + (uint64_t)k, B(PROGRESS));

                        if (!e)
                                FAIL("drain: no progress for %d/%d", i, k);
                        frame_envelope_free(e);
                }
        kill(D.pid, SIGTERM);
        for (int i = 0; i < CONNS; i++) {
                int ends[PER] = { 0 };
                Env *e;

                while ((e = tc_recv(fds[i]))) {
                        uint64_t k = e->request_id - 10;

                        if (k >= PER) {
                                FAIL("drain: frame for unknown id %llu", (unsigned long long)e->request_id);
                        } else if (e->body_case == B(RENDER_DONE) || e->body_case == B(ERROR)) {
                                if (e->body_case == B(ERROR) && e->error->code != EC(SHUTTING_DOWN) &&
                                    e->error->code != EC(CANCELLED))
                                        FAIL("drain: request %llu ended with code %d: %s",
                                             (unsigned long long)e->request_id, e->error->code, e->error->message);
                                ends[k]++;
                        } else if (ends[k]) {
                                FAIL("drain: %s after the terminal reply", frame_body_name(e->body_case));
                        }
                        frame_envelope_free(e);
                }
                for (int k = 0; k < PER; k++)
                        if (ends[k] != 1)
                                FAIL("drain: connection %d request %d got %d terminal replies, wanted exactly 1", i, k,
                                     ends[k]);
                close(fds[i]);
        }
}

int main(int argc, char **argv)
{
        pthread_t th[THREADS];
        struct tc_mesh m;
        int fd, st;
        Env *r;

        tc_init(argc, argv);
        if (daemon_start(&D, "workers = 2\nmax_queue_per_client = 16\ndrain_grace_ms = 300\n", NULL) < 0) {
                daemon_cleanup(&D);
                return 1;
        }
        fd = tc_connect(D.sock);
        tc_mesh_sphere(&m, 200, 0.8f);
        r = fd >= 0 && tc_hello(fd) ? tc_upload(fd, 2, &m, 4096) : NULL;
        if (r)
                snprintf(scene_id, sizeof(scene_id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_mesh_free(&m);
        if (!scene_id[0])
                FAIL("upload");
        for (int i = 0; scene_id[0] && i < THREADS; i++)
                pthread_create(&th[i], NULL, worker, (void *)(intptr_t)i);
        for (int i = 0; scene_id[0] && i < THREADS; i++)
                pthread_join(th[i], NULL);
        fprintf(stderr, "stress: %llu requests checked, %llu cancels found their target, %llu disconnects mid-stream\n",
                terminals_seen, cancels_found, disconnects);
        if (fd >= 0)
                close(fd);
        if (scene_id[0])
                drain_phase();
        st = daemon_stop(&D, SIGTERM, 120000);
        if (st != 0)
                FAIL("daemon exit status %d (a sanitizer report, or a hang)", st);
        tc_failures += failures;
        daemon_cleanup(&D);
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
