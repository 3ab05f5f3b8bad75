/* Daemon benchmarks: prints figures, asserts nothing.
 *
 *   1. Hello round trip over the Unix socket: p50/p99/max of N requests
 *      (default 10000) on one connection, one at a time.
 *   2. A 1024x1024 render end to end through the daemon (request sent ->
 *      last image byte received) against the same render in-process
 *      (render_run + exr_encode_buffer on the same scene and request), in
 *      alternated pairs (bench_render: the median of the pairs' ratios,
 *      the same with the render phase taken out, the pairs no other work
 *      disturbed, the render phase's spread).
 *   3. A cached ~1M-triangle scene re-rendered with a new lighting model
 *      against upload + first render of the same scene (BVH built once).
 *
 * Usage: brdfd-bench PATH/TO/brdfd [--hellos N] [--size S] [--tris N] [--reps R]
 *                    [--formats float|half|both] [--client shared|tc|lean] [--gap-ms MS]
 * (--hellos 0 / --tris 0 skip benchmarks 1 / 3; --formats picks the
 * output formats of benchmark 2: float/none, half/zip or both; --client
 * shared (default) asks for v1.4 shared images, tc for inline chunks,
 * lean receives chunks as a lean client would, see lean_collect; --gap-ms
 * idles that long before each pair of benchmark 2; BENCH_PAIRS=1 prints
 * every pair.)
 * Build without sanitizers for meaningful figures (buildtype=release). */
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>

#include "brdf.h"
#include "exr.h"
#include "render.h"
#include "scene.h"
#include "tclient.h"

/* --reps: at most this many (benchmark 2: pairs). */
#define BENCH_MAX_REPS 64

static int cmp_u64(const void *a, const void *b)
{
        uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;

        return x < y ? -1 : x > y;
}

static double pct(const uint64_t *v, size_t n, double p)
{
        size_t i = (size_t)ceil(p * (double)n) - 1;

        return (double)v[i > n - 1 ? n - 1 : i];
}

static double median(double *v, int n)
{
        for (int i = 1; i < n; i++)
                for (int k = i; k > 0 && v[k - 1] > v[k]; k--) {
                        double t = v[k];

                        v[k] = v[k - 1];
                        v[k - 1] = t;
                }
        return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

static void bench_hello(const char *sock, unsigned n)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        uint64_t *lat = calloc(n, sizeof(*lat));
        uint8_t *buf;
        size_t len;
        int fd = tc_connect(sock);

        if (fd < 0 || !tc_hello(fd)) {
                fprintf(stderr, "hello bench: cannot connect\n");
                return;
        }
        h.protocol_version = 1;
        env.request_id = 7;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO;
        env.hello = &h;
        frame_encode(&env, FRAME_MAX_DEFAULT, &buf, &len);
        for (unsigned i = 0; i < 200; i++) { /* warm-up */
                tc_send_raw(fd, buf, len);
                frame_envelope_free(tc_recv(fd));
        }
        for (unsigned i = 0; i < n; i++) {
                uint64_t t0 = tc_now_usec();
                Env *r;

                tc_send_raw(fd, buf, len);
                r = tc_recv(fd);
                lat[i] = tc_now_usec() - t0;
                if (!r || r->body_case != BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY) {
                        fprintf(stderr, "hello bench: bad reply at %u\n", i);
                        frame_envelope_free(r);
                        break;
                }
                frame_envelope_free(r);
        }
        qsort(lat, n, sizeof(*lat), cmp_u64);
        printf("hello round trip (%u requests, 1 connection): p50 %.0f us, p99 %.0f us, max %.0f us\n",
               n, pct(lat, n, 0.50), pct(lat, n, 0.99), pct(lat, n, 1.0));
        free(buf);
        free(lat);
        close(fd);
}

/* The render both paths do: the tc_render defaults (camera at +z looking
 * at the origin, one point light, one phong material), at size x size. */
static void inprocess_request(struct render_request *req, struct light_desc *light,
                              struct brdf_params *mat, const char *model, unsigned size)
{
        enum brdf_model m = BRDF_PHONG;

        brdf_model_from_name(model, &m);
        render_request_init(req);
        memset(light, 0, sizeof(*light));
        light->type = LIGHT_POINT;
        light->position[0] = 0.5f, light->position[1] = 0.5f, light->position[2] = 3;
        light->color[0] = light->color[1] = light->color[2] = 10;
        light->intensity = 1;
        light->casts_shadows = true;
        memset(mat, 0, sizeof(*mat));
        mat->model = m;
        mat->evaluator = BRDF_EVAL_EXACT;
        mat->normalization = BRDF_NORM_EXACT;
        mat->n = 40;
        mat->kd[0] = mat->kd[1] = mat->kd[2] = 0.5f;
        mat->ks[0] = mat->ks[1] = mat->ks[2] = 0.4f;
        req->camera.projection = CAMERA_PINHOLE;
        req->camera.eye[2] = 4;
        req->camera.up[1] = 1;
        req->camera.fov_y_deg = 40;
        req->camera.width = size;
        req->camera.height = size;
        req->lights = light;
        req->light_count = 1;
        req->materials = mat;
        req->material_count = 1;
        req->ambient[0] = req->ambient[1] = req->ambient[2] = 0.05f;
        req->integrator = RENDER_INTEGRATOR_DIRECT;
        req->spp = 1;
        req->limits.max_width = req->limits.max_height = 8192;
}

/* Output format of both paths: float/none (largest transfer) or half/zip. */
static bool fmt_half;

/* In-process split of the last inprocess_once: render and encode (wall
 * and CPU time of the process, all threads), and the minor page faults
 * of each (a fresh multi-MB buffer costs one per 4 KiB page where no
 * huge page is to be had). */
static double last_inproc_render, last_inproc_encode, last_inproc_rflt, last_inproc_eflt, last_inproc_rcpu,
        last_inproc_cpu;

static long minflt_now(void)
{
        struct rusage ru;

        getrusage(RUSAGE_SELF, &ru);
        return ru.ru_minflt;
}

static double cpu_usec(clockid_t id)
{
        struct timespec ts;

        if (clock_gettime(id, &ts) != 0)
                return 0;
        return (double)ts.tv_sec * 1e6 + (double)ts.tv_nsec * 1e-3;
}

static double inprocess_once(struct scene *sc, unsigned size)
{
        struct render_request req;
        struct light_desc light;
        struct brdf_params mat;
        struct exr_write_options opts;
        struct core_error err = { 0 };
        struct image *img = NULL;
        struct exr_buffer out = { 0 };
        uint64_t t0, t1;
        double c0, c1;
        long f0, f1;
        int r;

        inprocess_request(&req, &light, &mat, "phong", size);
        exr_write_options_default(&opts);
        opts.pixel = fmt_half ? EXR_OUT_HALF : EXR_OUT_FLOAT;
        opts.compression = fmt_half ? EXR_OUT_COMPRESSION_ZIP : EXR_OUT_COMPRESSION_NONE;
        f0 = minflt_now();
        c0 = cpu_usec(CLOCK_PROCESS_CPUTIME_ID);
        t0 = tc_now_usec();
        r = render_run(sc, &req, NULL, &img, NULL, &err);
        t1 = tc_now_usec();
        c1 = cpu_usec(CLOCK_PROCESS_CPUTIME_ID);
        f1 = minflt_now();
        /* as the daemon encodes: into a kept buffer (exr_encode_buffer) */
        if (r == 0)
                r = exr_encode_buffer(img, &opts, &out, &err);
        last_inproc_render = (double)(t1 - t0);
        last_inproc_encode = (double)(tc_now_usec() - t1);
        last_inproc_rcpu = c1 - c0;
        last_inproc_rflt = (double)(f1 - f0);
        last_inproc_eflt = (double)(minflt_now() - f1);
        if (r < 0)
                fprintf(stderr, "in-process render: %s\n", err.msg);
        image_free(img);
        exr_buffer_release(&out);
        t0 = tc_now_usec() - t0;
        last_inproc_cpu = cpu_usec(CLOCK_PROCESS_CPUTIME_ID) - c0;
        return (double)t0;
}

/* Microseconds this machine has had a task waiting for a CPU (PSI,
 * /proc/pressure/cpu "some" total), or -1 without PSI: a pair during
 * which it grows ran beside other work. */
static double psi_cpu_usec(void)
{
        char buf[256];
        const char *p;
        double v = -1;
        FILE *f = fopen("/proc/pressure/cpu", "r");
        size_t n;

        if (!f)
                return -1;
        n = fread(buf, 1, sizeof(buf) - 1, f);
        fclose(f);
        buf[n] = 0;
        p = strstr(buf, "total=");
        if (p)
                v = strtod(p + 6, NULL);
        return v;
}

/* The daemon's minor page faults so far (/proc/PID/stat field 10), or -1. */
static long proc_minflt(pid_t pid)
{
        char path[64], buf[1024];
        const char *p;
        long v = -1;
        FILE *f;
        size_t n;

        snprintf(path, sizeof(path), "/proc/%ld/stat", (long)pid);
        f = fopen(path, "r");
        if (!f)
                return -1;
        n = fread(buf, 1, sizeof(buf) - 1, f);
        fclose(f);
        buf[n] = 0;
        p = strrchr(buf, ')'); /* comm may hold spaces */
        /* after ") ": state ppid pgrp session tty_nr tpgid flags minflt */
        if (p && sscanf(p + 2, "%*c %*d %*d %*d %*d %*d %*u %ld", &v) != 1)
                v = -1;
        return v;
}

/* Daemon-side figures of the last render, for the breakdown. */
static Brdfd__V1__RenderReport last_report;

/* --client lean: the receive path of a client that reads each frame into
 * one reused buffer and copies an ImageChunk's bytes straight into the
 * image (its own scan of the protobuf wire format), instead of the test
 * client's (a malloc per frame, protobuf-c's unpack, which copies the
 * bytes, then a copy into the image): how much of end to end is the
 * client's. Other frames go through frame_decode. */
static bool lean_client;
/* --client shared (the default): the test client asks for shared images
 * (v1.4) and reads the image where the daemon wrote it; --client tc: the
 * test client with inline chunks, as before v1.4. */
static bool shared_client = true;
static bool touch_image;
static unsigned shared_images_seen;

static bool read_full(int fd, void *buf, size_t n)
{
        uint8_t *p = buf;

        while (n > 0) {
                ssize_t r = read(fd, p, n);

                if (r < 0 && errno == EINTR)
                        continue;
                if (r <= 0)
                        return false;
                p += r;
                n -= (size_t)r;
        }
        return true;
}

static uint64_t pb_varint(const uint8_t **p, const uint8_t *end, bool *ok)
{
        uint64_t v = 0;

        for (int sh = 0; sh < 64 && *p < end; sh += 7) {
                uint8_t b = *(*p)++;

                v |= (uint64_t)(b & 0x7f) << sh;
                if (!(b & 0x80))
                        return v;
        }
        *ok = false;
        return 0;
}

/* Field f (length-delimited) of the message in [p, end), or NULL; a
 * varint field v1 (field 1) is returned in *ret_v1. */
static const uint8_t *pb_find(const uint8_t *p, const uint8_t *end, unsigned f, size_t *ret_len, uint64_t *ret_v1)
{
        const uint8_t *found = NULL;
        bool ok = true;

        while (ok && p < end) {
                uint64_t key = pb_varint(&p, end, &ok), v, l;

                switch (key & 7) {
                case 0:
                        v = pb_varint(&p, end, &ok);
                        if ((key >> 3) == 1 && ret_v1)
                                *ret_v1 = v;
                        break;
                case 2:
                        l = pb_varint(&p, end, &ok);
                        if (!ok || l > (uint64_t)(end - p))
                                return NULL;
                        if ((key >> 3) == f) {
                                found = p;
                                *ret_len = (size_t)l;
                        }
                        p += l;
                        break;
                case 1:
                        p += 8;
                        break;
                case 5:
                        p += 4;
                        break;
                default:
                        return NULL;
                }
        }
        return ok && p == end ? found : NULL;
}

static uint8_t *lean_collect(int fd, uint64_t id, size_t *ret_len, Brdfd__V1__RenderReport *ret_report)
{
        static uint8_t *buf;
        static size_t cap;
        uint8_t *img = NULL;
        size_t total = 0, have = 0;

        for (;;) {
                uint8_t hdr[FRAME_HEADER_BYTES];
                uint32_t n;
                const uint8_t *ch, *data;
                size_t clen = 0, dlen = 0;
                uint64_t rid = 0, off = 0;
                Env *e;

                if (!read_full(fd, hdr, sizeof(hdr)))
                        break;
                n = frame_get_header(hdr);
                if (n > FRAME_MAX_CEILING)
                        break;
                if (n > cap) {
                        uint8_t *nb = realloc(buf, n);

                        if (!nb)
                                break;
                        buf = nb;
                        cap = n;
                }
                if (!read_full(fd, buf, n))
                        break;
                ch = pb_find(buf, buf + n, 44, &clen, &rid); /* Envelope.image_chunk */
                if (ch && rid == id && img) {
                        data = pb_find(ch, ch + clen, 2, &dlen, &off); /* ImageChunk.data, .offset */
                        if (!data || off != have || dlen > total - have)
                                break;
                        memcpy(img + have, data, dlen);
                        have += dlen;
                        continue;
                }
                e = frame_decode(buf, n);
                if (!e)
                        break;
                if (e->request_id == id && e->body_case == BRDFD__V1__ENVELOPE__BODY_IMAGE_HEADER) {
                        total = e->image_header->total_bytes;
                        free(img);
                        img = malloc(total ? total : 1);
                } else if (e->request_id == id && e->body_case == BRDFD__V1__ENVELOPE__BODY_RENDER_DONE) {
                        if (e->render_done->report) {
                                *ret_report = *e->render_done->report;
                                ret_report->base.unknown_fields = NULL;
                                ret_report->base.n_unknown_fields = 0;
                        }
                        frame_envelope_free(e);
                        if (!img || have != total)
                                break;
                        *ret_len = have;
                        return img;
                } else if (e->request_id == id && e->body_case == BRDFD__V1__ENVELOPE__BODY_ERROR) {
                        fprintf(stderr, "render %llu: error: %s\n", (unsigned long long)id, e->error->message);
                        frame_envelope_free(e);
                        break;
                }
                frame_envelope_free(e);
        }
        free(img);
        return NULL;
}

static double daemon_once(int fd, const char *scene_id, const char *model, unsigned size, uint64_t id,
                          size_t *ret_len)
{
        struct tc_render t;
        uint8_t *img;
        uint64_t t0;
        size_t len = 0;

        tc_render_init(&t, scene_id, model, 40, size, size);
        t.shading.evaluator = "exact";
        t.shading.normalization = "exact";
        if (fmt_half) {
                t.out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_HALF;
                t.out.compression = "zip";
        }
        t.rr.shared_image = shared_client;
        t0 = tc_now_usec();
        tc_send_render(fd, id, &t);
        if (shared_client) {
                struct tc_image_info info;
                const uint8_t *v = tc_collect_image_view(fd, id, &len, &last_report, &info, &img);

                /* BENCH_TOUCH=1: read the whole image once (a byte per
                 * 4 KiB page) before the clock stops, as a client that
                 * uses it would; the in-process side wrote all of it. */
                if (v && touch_image) {
                        volatile uint8_t sink = 0;

                        for (size_t k = 0; k < len; k += 4096)
                                sink ^= v[k];
                        (void)sink;
                }
                t0 = tc_now_usec() - t0;
                shared_images_seen += v && info.shared;
                free(img);
                if (ret_len)
                        *ret_len = len;
                return v ? (double)t0 : -1;
        }
        img = lean_client ? lean_collect(fd, id, &len, &last_report)
                          : tc_collect_image_report(fd, id, &len, NULL, &last_report);
        t0 = tc_now_usec() - t0;
        free(img);
        if (ret_len)
                *ret_len = len;
        return img ? (double)t0 : -1;
}

static int build_local(struct render_device *dev, const struct tc_mesh *m, struct scene **ret)
{
        struct scene_mesh_desc md = { .positions = m->pos, .indices = m->idx,
                                      .vertex_count = m->nv, .triangle_count = m->nt };
        struct scene_desc desc = { .meshes = &md, .mesh_count = 1, .quality = SCENE_BUILD_MEDIUM };
        struct scene_limits lim;
        struct core_error err = { 0 };
        int r;

        scene_limits_default(&lim);
        lim.max_triangles = lim.max_vertices = 1ull << 26;
        lim.max_memory_bytes = 1ull << 34;
        r = scene_create(dev, &desc, &lim, ret, NULL, &err);
        if (r < 0)
                fprintf(stderr, "scene_create: %s\n", err.msg);
        return r;
}

/* Figures of a set of values: median and range. */
struct spread {
        double med, lo, hi;
};

static struct spread spread_of(const double *v, int n)
{
        double tmp[BENCH_MAX_REPS];
        struct spread s;

        memcpy(tmp, v, (size_t)n * sizeof(*v));
        s.med = median(tmp, n);
        s.lo = tmp[0];
        s.hi = tmp[n - 1];
        return s;
}

/* Per-pair detail lines (BENCH_PAIRS=1 in the environment). */
static bool print_pairs;
/* --gap-ms: idle time before each pair (an interactive user's pace: on
 * this VM, memory freed for a second or more is refaulted by the host
 * on its next first touch, hugebuf.h). */
static unsigned gap_ms;

/* Benchmark 2. The request is sent to the daemon and run in-process
 * alternately, in pairs, the order flipped from pair to pair (daemon
 * first, then in-process first, ...), so drift and the effect of going
 * second hit both sides alike. The figure is the median of the pairs'
 * ratios (daemon end to end / in-process render + encode), with their
 * range: each ratio compares two requests a few ms apart, where a ratio
 * of two medians compares the two sides' luck over the whole run. The
 * render phase of both sides is printed with its range (wall and CPU
 * time: CPU time over wall time shows whether a slow render ran slower
 * or ran less), and the daemon's CPU time and minor page faults per
 * request (its process CPU clock and /proc/PID/stat). */
static void bench_render(const struct daemon_proc *d, unsigned size, int reps)
{
        struct render_device *dev = NULL;
        struct core_error err = { 0 };
        struct scene *sc = NULL;
        struct tc_mesh m;
        double td[BENCH_MAX_REPS], tl[BENCH_MAX_REPS], tr[BENCH_MAX_REPS], te[BENCH_MAX_REPS],
                tq[BENCH_MAX_REPS], tt[BENCH_MAX_REPS], tx[BENCH_MAX_REPS], lr[BENCH_MAX_REPS],
                le[BENCH_MAX_REPS], lrf[BENCH_MAX_REPS], lef[BENCH_MAX_REPS], ratio[BENCH_MAX_REPS],
                rratio[BENCH_MAX_REPS], lrc[BENCH_MAX_REPS], lc[BENCH_MAX_REPS], dc[BENCH_MAX_REPS],
                dflt[BENCH_MAX_REPS], stall[BENCH_MAX_REPS], qratio[BENCH_MAX_REPS], nratio[BENCH_MAX_REPS],
                dout[BENCH_MAX_REPS], lout[BENCH_MAX_REPS];
        double rmed = 0, warm[2];
        int nquiet = 0;
        size_t len = 0;
        int fd = tc_connect(d->sock);
        clockid_t dclock;
        bool have_dclock = clock_getcpuclockid(d->pid, &dclock) == 0;
        Env *r;
        char id[65];

        tc_mesh_sphere(&m, 20000, 1.0f);
        shared_images_seen = 0;
        if (fd >= 0 && shared_client && !tc_hello_shared(fd, true))
                printf("  (the daemon offers no shared images: inline chunks)\n");
        if (fd < 0 || (!shared_client && !tc_hello(fd)) || !(r = tc_upload(fd, 2, &m, 262144))) {
                fprintf(stderr, "render bench: upload failed\n");
                return;
        }
        snprintf(id, sizeof(id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        if (render_device_new(NULL, &dev, &err) < 0 || build_local(dev, &m, &sc) < 0) {
                fprintf(stderr, "render bench: %s\n", err.msg);
                return;
        }
        /* Warm-up both paths (twice: the first renders fault in the layers
         * and buffers both sides keep). */
        for (int w = 0; w < 2; w++) {
                warm[w] = daemon_once(fd, id, "phong", size, 8 + (uint64_t)w, NULL);
                inprocess_once(sc, size);
        }
        for (int i = 0; i < reps; i++) {
                bool daemon_first = i % 2 == 0;
                double c0 = 0, c1 = 0, p0, p1;
                long f0, f1;

                if (gap_ms)
                        usleep(gap_ms * 1000u);
                p0 = psi_cpu_usec();
                if (!daemon_first)
                        tl[i] = inprocess_once(sc, size);
                f0 = proc_minflt(d->pid);
                c0 = have_dclock ? cpu_usec(dclock) : 0;
                td[i] = daemon_once(fd, id, "phong", size, 11 + (uint64_t)i, &len);
                c1 = have_dclock ? cpu_usec(dclock) : 0;
                f1 = proc_minflt(d->pid);
                if (daemon_first)
                        tl[i] = inprocess_once(sc, size);
                p1 = psi_cpu_usec();
                stall[i] = p0 >= 0 && p1 >= 0 ? p1 - p0 : -1;
                dc[i] = c1 - c0;
                dflt[i] = f0 >= 0 && f1 >= 0 ? (double)(f1 - f0) : -1;
                tr[i] = (double)last_report.render_usec;
                te[i] = (double)last_report.encode_usec;
                tq[i] = (double)last_report.queue_usec;
                tt[i] = (double)last_report.total_usec;
                /* the image's way out: encoded -> RenderDone queued */
                tx[i] = tt[i] - tq[i] - tr[i] - te[i];
                lr[i] = last_inproc_render;
                le[i] = last_inproc_encode;
                lrc[i] = last_inproc_rcpu;
                lc[i] = last_inproc_cpu;
                lrf[i] = last_inproc_rflt;
                lef[i] = last_inproc_eflt;
                ratio[i] = td[i] / tl[i];
                rratio[i] = tr[i] / lr[i];
                /* quiet: nothing waited for a CPU for more than 1 % of the pair */
                if (stall[i] >= 0 && stall[i] <= 0.01 * (td[i] + tl[i]))
                        qratio[nquiet++] = ratio[i];
                if (print_pairs)
                        printf("  pair %2d (%s first): daemon %.1f ms (render %.1f, encode %.1f, cpu %.1f, %.0f faults), "
                               "in-process %.1f ms (render %.1f, cpu %.1f, encode %.1f), ratio %.3f, CPU waits %.1f ms\n",
                               i, daemon_first ? "daemon" : "in-process", td[i] / 1000, tr[i] / 1000, te[i] / 1000,
                               dc[i] / 1000, dflt[i], tl[i] / 1000, lr[i] / 1000, lrc[i] / 1000, le[i] / 1000,
                               ratio[i], stall[i] / 1000);
        }
        {
                /* The pairs' ratios with both render phases replaced by the
                 * median in-process render of the run: what is left compares
                 * what the daemon adds around the same render (queue, the
                 * render's hooks excepted, encode, the image's way to the
                 * client) against the in-process encode, without the render
                 * phase's noise (other sessions' work on the 2 cores). */
                rmed = spread_of(lr, reps).med;
                for (int i = 0; i < reps; i++) {
                        dout[i] = td[i] - tr[i];
                        lout[i] = tl[i] - lr[i];
                        nratio[i] = (rmed + dout[i]) / (rmed + lout[i]);
                }
        }
        {
                struct spread q = spread_of(ratio, reps), rq = spread_of(rratio, reps), nq = spread_of(nratio, reps);
                struct spread sd = spread_of(td, reps), sl = spread_of(tl, reps);
                struct spread sdr = spread_of(tr, reps), slr = spread_of(lr, reps), slc = spread_of(lrc, reps);

                printf("client: %s; images in the shared buffer: %u of %d\n",
                       shared_client ? "test client, shared images asked for (--client shared)"
                       : lean_client ? "lean, inline chunks (--client lean)" : "test client, inline chunks (--client tc)",
                       shared_images_seen, reps + 2);
                printf("  the connection's first two requests (warm-up; a shared buffer is created by the first): "
                       "%.1f ms, %.1f ms\n", warm[0] / 1000, warm[1] / 1000);
                printf("render %ux%u direct 1 spp %s EXR (%zu bytes), %d alternated pairs: "
                       "daemon end to end / in-process, median of the pairs' ratios %.3f (range %.3f-%.3f); "
                       "daemon end to end %.1f ms (%.1f-%.1f), in-process %.1f ms (%.1f-%.1f)\n",
                       size, size, fmt_half ? "half/zip" : "float/none", len, reps, q.med, q.lo, q.hi,
                       sd.med / 1000, sd.lo / 1000, sd.hi / 1000, sl.med / 1000, sl.lo / 1000, sl.hi / 1000);
                printf("  with both render phases at the run's median in-process render (%.1f ms): ratio median %.3f "
                       "(range %.3f-%.3f); outside the render: daemon %.1f ms, in-process %.1f ms (medians)\n",
                       rmed / 1000, nq.med, nq.lo, nq.hi, median(dout, reps) / 1000, median(lout, reps) / 1000);
                if (nquiet > 0) {
                        struct spread qq = spread_of(qratio, nquiet);

                        printf("  quiet pairs (no task waited for a CPU more than 1 %% of the pair, /proc/pressure/cpu): "
                               "%d of %d, ratio median %.3f (range %.3f-%.3f)\n",
                               nquiet, reps, qq.med, qq.lo, qq.hi);
                } else {
                        printf("  quiet pairs (/proc/pressure/cpu): none of %d\n", reps);
                }
                printf("  render phase: daemon %.1f ms (%.1f-%.1f), in-process %.1f ms (%.1f-%.1f, CPU %.1f ms, %.1f-%.1f); "
                       "paired daemon / in-process render %.3f (%.3f-%.3f)\n",
                       sdr.med / 1000, sdr.lo / 1000, sdr.hi / 1000, slr.med / 1000, slr.lo / 1000, slr.hi / 1000,
                       slc.med / 1000, slc.lo / 1000, slc.hi / 1000, rq.med, rq.lo, rq.hi);
                printf("  daemon side (medians): queue %.1f ms, render %.1f ms, encode %.1f ms, "
                       "accepted -> RenderDone queued %.1f ms (of which streaming the image %.1f ms); "
                       "CPU per request %.1f ms, minor page faults per request %.0f\n",
                       median(tq, reps) / 1000, median(tr, reps) / 1000, median(te, reps) / 1000,
                       median(tt, reps) / 1000, median(tx, reps) / 1000, median(dc, reps) / 1000,
                       median(dflt, reps));
                printf("  in-process (medians): render %.1f ms, encode %.1f ms, CPU per request %.1f ms; "
                       "minor page faults: render %.0f, encode %.0f\n",
                       median(lr, reps) / 1000, median(le, reps) / 1000, median(lc, reps) / 1000,
                       median(lrf, reps), median(lef, reps));
        }
        scene_free(sc);
        render_device_free(dev);
        tc_mesh_free(&m);
        close(fd);
}

static void bench_cached(const char *sock, unsigned tris, unsigned size, int reps)
{
        static const char *const models[] = { "blinn", "phong-modified", "blinn-ndf",
                                              "blinn-heightfield", "blinn-modified", "phong" };
        struct tc_mesh m;
        unsigned n = (unsigned)sqrt(tris / 2.0);
        double first, again[BENCH_MAX_REPS];
        uint64_t t0;
        int fd = tc_connect(sock);
        Env *r;
        char id[65];

        tc_mesh_grid(&m, n, 0);
        if (fd < 0 || !tc_hello(fd))
                return;
        t0 = tc_now_usec();
        r = tc_upload(fd, 3, &m, 262144);
        if (!r) {
                fprintf(stderr, "cached bench: upload failed\n");
                return;
        }
        snprintf(id, sizeof(id), "%s", r->upload_reply->scene_id);
        printf("scene: %u triangles, upload + BVH build %.1f ms (build %.1f ms)\n", m.nt,
               (tc_now_usec() - t0) / 1000.0, r->upload_reply->build_usec / 1000.0);
        frame_envelope_free(r);
        daemon_once(fd, id, "phong", size, 20, NULL);
        first = (double)(tc_now_usec() - t0);
        for (int i = 0; i < reps; i++)
                again[i] = daemon_once(fd, id, models[i % 6], size, 21 + i, NULL);
        {
                double ma = median(again, reps);

                printf("cached %u-triangle scene, %ux%u: upload + first render %.1f ms, "
                       "re-render with a new lighting model (median of %d) %.1f ms, speed-up %.1fx\n",
                       m.nt, size, size, first / 1000, reps, ma / 1000, first / ma);
        }
        tc_mesh_free(&m);
        close(fd);
}

int main(int argc, char **argv)
{
        unsigned hellos = 10000, size = 1024, tris = 1000000, csize = 512;
        int reps = 5;
        const char *formats = "both";
        struct daemon_proc d;

        tc_init(argc, argv);
        for (int i = 2; i + 1 < argc; i += 2) {
                if (strcmp(argv[i], "--hellos") == 0)
                        hellos = (unsigned)atoi(argv[i + 1]);
                else if (strcmp(argv[i], "--size") == 0)
                        size = (unsigned)atoi(argv[i + 1]);
                else if (strcmp(argv[i], "--tris") == 0)
                        tris = (unsigned)atoi(argv[i + 1]);
                else if (strcmp(argv[i], "--reps") == 0)
                        reps = atoi(argv[i + 1]);
                else if (strcmp(argv[i], "--formats") == 0)
                        formats = argv[i + 1];
                else if (strcmp(argv[i], "--gap-ms") == 0)
                        gap_ms = (unsigned)atoi(argv[i + 1]);
                else if (strcmp(argv[i], "--client") == 0) {
                        lean_client = strcmp(argv[i + 1], "lean") == 0;
                        shared_client = strcmp(argv[i + 1], "shared") == 0;
                }
        }
        if (reps < 1 || reps > BENCH_MAX_REPS)
                reps = 5;
        print_pairs = getenv("BENCH_PAIRS") != NULL;
        touch_image = getenv("BENCH_TOUCH") != NULL;
        if (daemon_start(&d, "workers = 1\nlog_level = warning\nmax_width = 8192\nmax_height = 8192\n"
                             "max_triangles = 4000000\nmax_frame_bytes = 4194304\n"
                             "max_chunk_elements = 1000000\ncache_budget_mb = 4096\n",
                         NULL) < 0) {
                daemon_cleanup(&d);
                return 1;
        }
        printf("brdfd-bench: %ld online CPUs\n", sysconf(_SC_NPROCESSORS_ONLN));
        if (hellos > 0)
                bench_hello(d.sock, hellos);
        if (strcmp(formats, "half") != 0) {
                fmt_half = false;
                bench_render(&d, size, reps);
        }
        if (strcmp(formats, "float") != 0) {
                fmt_half = true;
                bench_render(&d, size, reps);
        }
        fmt_half = false;
        if (tris > 0)
                bench_cached(d.sock, tris, csize, reps);
        {
                int st = daemon_stop(&d, 0, 60000);

                if (st != 0) {
                        fprintf(stderr, "brdfd exited with status %d\n", st);
                        daemon_dump_log(&d);
                }
        }
        daemon_cleanup(&d);
        return 0;
}
