/* Modbus TCP status server (see modbus.h, proto/MODBUS.md).
 *
 * Design (after Redis ae.c's single-threaded reactor): one thread polls the
 * listening socket, a wake-up eventfd and every client, all non-blocking.
 * This file does the framing itself (the MBAP header says how long a frame
 * is), so a client that trickles bytes never makes the thread wait: bytes
 * are accumulated per client until a whole frame is there, a deadline
 * closes clients whose frame does not complete, and only a validated frame
 * is handed to libmodbus, which encodes the reply from a modbus_mapping. We
 * never call modbus_receive(): it blocks in select() on one socket. */
#ifndef _GNU_SOURCE
#define _GNU_SOURCE /* accept4(); meson.build sets it for the whole project */
#endif
#include "modbus.h"
#include "error_set.h"

#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <unistd.h>

#include <modbus/modbus.h>

#ifndef BRDFD_VERSION_MAJOR
#error "BRDFD_VERSION_MAJOR/MINOR/PATCH come from daemon/health/meson.build"
#endif

/* The whole file's names start with mb_ or modbus_server/modbus_config so
 * they cannot collide with libmodbus's own modbus_* symbols. */

/* ------------------------------------------------------------------------ */
/* configuration                                                            */

void modbus_config_init(struct modbus_config *cfg)
{
        memset(cfg, 0, sizeof(*cfg));
        snprintf(cfg->listen, sizeof(cfg->listen), "%s", "127.0.0.1:1502");
        cfg->max_clients = 8;
        cfg->max_clients_per_peer = 4;
        cfg->max_requests_per_s = 20;
        cfg->frame_timeout_ms = 5000;
        cfg->idle_timeout_ms = 30000;
        cfg->unit_id = 1;
        cfg->protocol_version = 0;
}

/* "A.B.C.D:PORT" or "[v6]:PORT", numeric only. */
int health_parse_listen(const char *key, const char *s, struct sockaddr_storage *ss,
                        socklen_t *sslen, struct core_error *err)
{
        char host[64];
        const char *colon, *h = s;
        size_t hlen;
        char *end;
        unsigned long port;

        if (!memchr(s, '\0', sizeof(((struct modbus_config *)0)->listen)))
                return health_error_set(err, -EINVAL, "%s: not terminated", key);
        colon = strrchr(s, ':');
        if (!colon || colon == s)
                return health_error_set(err, -EINVAL, "%s: expected HOST:PORT, got \"%s\"", key, s);
        hlen = (size_t)(colon - s);
        if (s[0] == '[') {
                if (hlen < 3 || s[hlen - 1] != ']')
                        return health_error_set(err, -EINVAL,
                                              "%s: expected [IPV6]:PORT, got \"%s\"", key, s);
                h = s + 1;
                hlen -= 2;
        }
        if (hlen >= sizeof(host))
                return health_error_set(err, -EINVAL, "%s: host too long", key);
        memcpy(host, h, hlen);
        host[hlen] = '\0';
        errno = 0;
        port = strtoul(colon + 1, &end, 10);
        if (colon[1] == '\0' || *end != '\0' || errno || port > 65535 || colon[1] == '-' ||
            colon[1] == '+')
                return health_error_set(err, -EINVAL, "%s: port must be 0..65535, got \"%s\"",
                                      key, colon + 1);

        memset(ss, 0, sizeof(*ss));
        if (s[0] != '[') {
                struct sockaddr_in *in = (struct sockaddr_in *)ss;

                if (inet_pton(AF_INET, host, &in->sin_addr) != 1)
                        return health_error_set(err, -EINVAL,
                                              "%s: \"%s\" is not a numeric IPv4 address", key, host);
                in->sin_family = AF_INET;
                in->sin_port = htons((uint16_t)port);
                *sslen = sizeof(*in);
        } else {
                struct sockaddr_in6 *in6 = (struct sockaddr_in6 *)ss;

                if (inet_pton(AF_INET6, host, &in6->sin6_addr) != 1)
                        return health_error_set(err, -EINVAL,
                                              "%s: \"%s\" is not a numeric IPv6 address", key, host);
                in6->sin6_family = AF_INET6;
                in6->sin6_port = htons((uint16_t)port);
                *sslen = sizeof(*in6);
        }
        return 0;
}

int modbus_config_check(const struct modbus_config *cfg, struct core_error *err)
{
        struct sockaddr_storage ss;
        socklen_t sslen;
        int r;

        r = health_parse_listen("modbus_listen", cfg->listen, &ss, &sslen, err);
        if (r < 0)
                return r;
        if (cfg->max_clients < 1 || cfg->max_clients > MODBUS_MAX_CLIENTS_LIMIT)
                return health_error_set(err, -EINVAL, "modbus_max_clients: must be 1..%d, got %u",
                                      MODBUS_MAX_CLIENTS_LIMIT, cfg->max_clients);
        if (cfg->max_clients_per_peer < 1 || cfg->max_clients_per_peer > MODBUS_MAX_CLIENTS_LIMIT)
                return health_error_set(err, -EINVAL, "modbus_max_clients_per_peer: must be 1..%d, got %u",
                                      MODBUS_MAX_CLIENTS_LIMIT, cfg->max_clients_per_peer);
        if (cfg->max_requests_per_s < 1 || cfg->max_requests_per_s > MODBUS_MAX_REQUESTS_PER_S_LIMIT)
                return health_error_set(err, -EINVAL, "modbus_max_requests_per_s: must be 1..%d, got %u",
                                      MODBUS_MAX_REQUESTS_PER_S_LIMIT, cfg->max_requests_per_s);
        if (cfg->frame_timeout_ms < 100 || cfg->frame_timeout_ms > 600000)
                return health_error_set(err, -EINVAL,
                                      "modbus_frame_timeout_ms: must be 100..600000, got %u",
                                      cfg->frame_timeout_ms);
        if (cfg->idle_timeout_ms < cfg->frame_timeout_ms || cfg->idle_timeout_ms > 3600000)
                return health_error_set(err, -EINVAL,
                                      "modbus_idle_timeout_ms: must be %u..3600000 (>= frame timeout), got %u",
                                      cfg->frame_timeout_ms, cfg->idle_timeout_ms);
        if (cfg->unit_id < 1 || cfg->unit_id > 247)
                return health_error_set(err, -EINVAL, "modbus_unit_id: must be 1..247, got %u",
                                      (unsigned)cfg->unit_id);
        return 0;
}

/* ------------------------------------------------------------------------ */
/* pure helpers: framing, validation, register encoding                     */

static uint16_t mb_be16(const uint8_t *p)
{
        return (uint16_t)((p[0] << 8) | p[1]);
}

int modbus_frame_length(const uint8_t *buf, size_t len)
{
        uint16_t proto, follow;

        if (len < MODBUS_TCP_MBAP_LEN)
                return 0;
        proto = mb_be16(buf + 2);
        follow = mb_be16(buf + 4); /* unit id + PDU */
        /* A PDU is 1..253 bytes (spec 4.1), so unit id + PDU is 2..254. */
        if (proto != 0 || follow < 2 || follow > MODBUS_TCP_ADU_MAX - 6)
                return -EBADMSG;
        return 6 + follow;
}

int modbus_validate_request(const uint8_t *adu, size_t len, uint8_t unit_id,
                            uint16_t nb_registers, struct modbus_request *ret)
{
        struct modbus_request req = { 0 };
        const uint8_t *pdu;
        size_t pdu_len;
        int n;

        n = modbus_frame_length(adu, len);
        if (n <= 0 || (size_t)n != len)
                return -EBADMSG;
        pdu = adu + MODBUS_TCP_MBAP_LEN;
        pdu_len = len - MODBUS_TCP_MBAP_LEN; /* >= 1: the length field is >= 2 */
        req.transaction_id = mb_be16(adu);
        req.unit_id = adu[6];
        req.function = pdu[0];
        *ret = req;

        /* Unit 0 and 255 mean "this device" to most TCP clients. Another
         * unit id is a device we are not, as a gateway would answer. */
        /* Function codes 0x80..0xFF are exception responses, never requests
         * (Modbus Application Protocol 1.1b3, 4.1). An exception reply would
         * be function | 0x80 == function: indistinguishable from a normal
         * reply, so such a peer is not speaking Modbus: close. */
        if (req.function >= 0x80)
                return -EBADMSG;
        if (req.unit_id != unit_id && req.unit_id != 0 && req.unit_id != 0xFF)
                return MODBUS_EXC_GATEWAY_TARGET;
        switch (req.function) {
        case 0x04: /* read input registers */
                break;
        case 0x01: /* read coils */
        case 0x02: /* read discrete inputs */
        case 0x03: /* read holding registers */
                /* Supported read, but the map holds none of these. */
                return MODBUS_EXC_ILLEGAL_DATA_ADDRESS;
        default:
                /* Every write (0x05 0x06 0x0F 0x10 0x16 0x17), diagnostics,
                 * and anything else: the server is read-only. */
                return MODBUS_EXC_ILLEGAL_FUNCTION;
        }
        /* 0x04 PDU: function, address (2), quantity (2): exactly 5 bytes. */
        if (pdu_len != 5)
                return MODBUS_EXC_ILLEGAL_DATA_VALUE;
        req.address = mb_be16(pdu + 1);
        req.count = mb_be16(pdu + 3);
        if (req.count < 1 || req.count > MODBUS_READ_MAX)
                return MODBUS_EXC_ILLEGAL_DATA_VALUE;
        if ((uint32_t)req.address + req.count > nb_registers)
                return MODBUS_EXC_ILLEGAL_DATA_ADDRESS;
        *ret = req;
        return 0;
}

static uint32_t mb_sat32(uint64_t v)
{
        return v > UINT32_MAX ? UINT32_MAX : (uint32_t)v;
}

static uint16_t mb_sat16(uint64_t v)
{
        return v > UINT16_MAX ? UINT16_MAX : (uint16_t)v;
}

/* Most significant word first ("big-endian word order"). */
static void mb_put32(uint16_t *r, uint32_t v)
{
        r[0] = (uint16_t)(v >> 16);
        r[1] = (uint16_t)v;
}

static void mb_put64(uint16_t *r, uint64_t v)
{
        mb_put32(r, (uint32_t)(v >> 32));
        mb_put32(r + 2, (uint32_t)v);
}

void modbus_fill_registers(const struct brdfd_stats_snapshot *snap, uint16_t protocol_version,
                           uint16_t modbus_clients, uint16_t regs[MODBUS_REG_COUNT])
{
        memset(regs, 0, MODBUS_REG_COUNT * sizeof(regs[0]));
        regs[MODBUS_REG_STATUS] = (uint16_t)snap->status;
        mb_put32(regs + MODBUS_REG_UPTIME_S, mb_sat32(snap->uptime_sec));
        /* Counters wrap like SNMP Counter32: monitoring takes differences. */
        mb_put32(regs + MODBUS_REG_REQUESTS_SERVED, (uint32_t)snap->requests_served);
        mb_put32(regs + MODBUS_REG_REQUESTS_FAILED, (uint32_t)snap->requests_failed);
        regs[MODBUS_REG_QUEUE_DEPTH] = mb_sat16(snap->queue_depth);
        regs[MODBUS_REG_ACTIVE_RENDERS] = mb_sat16(snap->active_renders);
        regs[MODBUS_REG_CLIENTS] = mb_sat16(snap->clients);
        mb_put64(regs + MODBUS_REG_CACHE_BYTES, snap->cache_bytes);
        regs[MODBUS_REG_CACHE_SCENES] = mb_sat16(snap->cache_scenes);
        mb_put32(regs + MODBUS_REG_LAST_RENDER_MS, mb_sat32(snap->last_render_usec / 1000));
        mb_put32(regs + MODBUS_REG_MEAN_RENDER_MS, mb_sat32(snap->mean_render_usec / 1000));
        mb_put32(regs + MODBUS_REG_RENDERS_DONE, (uint32_t)snap->renders_done);
        regs[MODBUS_REG_PROTOCOL_VERSION] = protocol_version;
        regs[MODBUS_REG_VERSION_MAJOR] = BRDFD_VERSION_MAJOR;
        regs[MODBUS_REG_VERSION_MINOR] = BRDFD_VERSION_MINOR;
        regs[MODBUS_REG_VERSION_PATCH] = BRDFD_VERSION_PATCH;
        regs[MODBUS_REG_MAP_VERSION] = MODBUS_MAP_VERSION;
        regs[MODBUS_REG_MODBUS_CLIENTS] = modbus_clients;
        regs[MODBUS_REG_LOOP_AGE_S] = mb_sat16(snap->loop_age_sec);
        /* The daemon's own status comes from the loop, which cannot say it
         * is stuck: past the stall threshold "serving" is not true. */
        if (snap->status == BRDFD_STATUS_SERVING && snap->loop_age_sec >= MODBUS_LOOP_STALL_S)
                regs[MODBUS_REG_STATUS] = BRDFD_STATUS_DEGRADED;
        mb_put64(regs + MODBUS_REG_UPLOAD_BYTES, snap->upload_bytes);
        mb_put32(regs + MODBUS_REG_PEERS_REFUSED, (uint32_t)snap->peers_refused);
}

int modbus_bucket_take(struct modbus_bucket *b, unsigned rate, unsigned burst, uint64_t now,
                       uint64_t *wait_usec)
{
        /* Whole numbers, in millionths of a token: rate tokens a second is
         * rate millionths a microsecond, exactly. */
        const uint64_t one = 1000000u, cap = (uint64_t)burst * one;

        if (now > b->last_usec) {
                uint64_t dt = now - b->last_usec;

                b->micro = dt >= cap / rate ? cap : b->micro + dt * rate;
                if (b->micro > cap)
                        b->micro = cap;
                b->last_usec = now;
        }
        if (b->micro >= one) {
                b->micro -= one;
                return 1;
        }
        *wait_usec = (one - b->micro + rate - 1) / rate;
        return 0;
}

/* ------------------------------------------------------------------------ */
/* server                                                                   */

struct mb_client {
        int fd;
        struct sockaddr_storage peer; /* address only; the port is zeroed */
        struct modbus_bucket bucket;
        bool dead;                  /* read failed: close after this round */
        size_t len;                 /* bytes buffered in buf */
        uint64_t frame_start_usec;  /* first byte of the incomplete frame */
        uint64_t last_usec;         /* connect or last complete frame */
        uint8_t buf[MODBUS_TCP_ADU_MAX];
};

struct modbus_server {
        struct modbus_config cfg;   /* the thread's copy */
        char bound[64];             /* cfg.listen at start: never changes */
        pthread_mutex_t lock;       /* guards pending_cfg/has_pending */
        struct modbus_config pending_cfg;
        bool has_pending;
        struct brdfd_stats *stats;
        struct modbus_bucket global; /* max_clients * max_requests_per_s in all */
        unsigned rr;                /* where the next poll round starts serving */
        int listen_fd;
        int wake_fd;
        uint16_t port;
        pthread_t thread;
        modbus_t *ctx;            /* used for encoding/sending replies only */
        modbus_mapping_t *map;    /* MODBUS_REG_COUNT input registers */
        atomic_bool stopping;       /* set before the wake-up that ends the thread */
        unsigned nclients;
        struct mb_client clients[MODBUS_MAX_CLIENTS_LIMIT];
};

static void mb_client_close(struct modbus_server *srv, unsigned i)
{
        close(srv->clients[i].fd);
        /* Keep the array dense: move the last client into the hole. */
        srv->nclients--;
        if (i != srv->nclients)
                srv->clients[i] = srv->clients[srv->nclients];
}

/* Answers one complete frame; < 0 means close the connection. */
static int mb_answer(struct modbus_server *srv, struct mb_client *c, size_t n)
{
        struct brdfd_stats_snapshot snap;
        struct modbus_request req;
        int r;

        r = modbus_validate_request(c->buf, n, srv->cfg.unit_id, MODBUS_REG_COUNT, &req);
        if (r < 0)
                return r;
        if (modbus_set_socket(srv->ctx, c->fd) < 0)
                return -EIO;
        if (r > 0)
                return modbus_reply_exception(srv->ctx, c->buf, (unsigned)r) < 0 ? -EIO : 0;
        stats_snapshot(srv->stats, &snap);
        modbus_fill_registers(&snap, srv->cfg.protocol_version, (uint16_t)srv->nclients,
                              srv->map->tab_input_registers);
        /* Validated above: function 0x04, exact length, address range inside
         * the mapping, so modbus_reply() indexes nothing outside it. */
        return modbus_reply(srv->ctx, c->buf, (int)n, srv->map) < 0 ? -EIO : 0;
}

/* Bytes of the complete frame at the start of c's buffer, 0 if none yet,
 * < 0 if the buffer does not start with a valid header. */
static int mb_complete_frame(const struct mb_client *c)
{
        int n = modbus_frame_length(c->buf, c->len);

        return n > 0 && (size_t)n > c->len ? 0 : n;
}

/* Takes a token from the connection's bucket and the global one, or none
 * (returns false, *wait = time to the next token). The global bucket is
 * only charged when the connection has a token, so a throttled flooder
 * cannot drain it for others. */
static bool mb_take_token(struct modbus_server *srv, struct mb_client *c, uint64_t now,
                          uint64_t *wait)
{
        unsigned rate = srv->cfg.max_requests_per_s;
        unsigned grate = rate * srv->cfg.max_clients;

        if (!modbus_bucket_take(&c->bucket, rate, rate, now, wait))
                return false;
        if (!modbus_bucket_take(&srv->global, grate, grate, now, wait)) {
                c->bucket.micro += 1000000u; /* give it back: not answered */
                return false;
        }
        return true;
}

/* Answers the complete frames buffered for c while it has tokens.
 * < 0: close. *wait: time to the next token when frames are left. */
static int mb_client_serve(struct modbus_server *srv, struct mb_client *c, uint64_t now,
                           uint64_t *wait)
{
        int n, r;

        while ((n = mb_complete_frame(c)) > 0) {
                if (!mb_take_token(srv, c, now, wait))
                        return 0;
                r = mb_answer(srv, c, (size_t)n);
                if (r < 0)
                        return r;
                c->len -= (size_t)n;
                memmove(c->buf, c->buf + n, c->len);
                c->last_usec = now;
                c->frame_start_usec = now; /* the rest (if any) starts now */
        }
        return n;
}

/* Reads what is there and answers the complete frames it may; < 0: close. */
static int mb_client_read(struct modbus_server *srv, struct mb_client *c, uint64_t now,
                          uint64_t *wait)
{
        ssize_t got;

        got = recv(c->fd, c->buf + c->len, sizeof(c->buf) - c->len, MSG_DONTWAIT);
        if (got == 0)
                return -ECONNRESET;
        if (got < 0)
                return (errno == EAGAIN || errno == EINTR) ? 0 : -errno;
        if (c->len == 0)
                c->frame_start_usec = now;
        c->len += (size_t)got;
        return mb_client_serve(srv, c, now, wait);
}

/* True when c has missed its deadline; *next gets the earliest deadline. A
 * connection whose complete request waits for a token is waiting for us,
 * not the other way round: no deadline runs. */
static bool mb_client_expired(const struct modbus_server *srv, const struct mb_client *c,
                              uint64_t now, uint64_t *next)
{
        uint64_t idle = c->last_usec + (uint64_t)srv->cfg.idle_timeout_ms * 1000;
        uint64_t frame = c->frame_start_usec + (uint64_t)srv->cfg.frame_timeout_ms * 1000;
        uint64_t due = idle;

        if (mb_complete_frame(c) > 0)
                return false;
        if (c->len > 0 && frame < due)
                due = frame;
        if (now >= due)
                return true;
        if (due < *next)
                *next = due;
        return false;
}

static bool mb_same_peer(const struct sockaddr_storage *a, const struct sockaddr_storage *b)
{
        if (a->ss_family != b->ss_family)
                return false;
        if (a->ss_family == AF_INET)
                return ((const struct sockaddr_in *)a)->sin_addr.s_addr ==
                       ((const struct sockaddr_in *)b)->sin_addr.s_addr;
        if (a->ss_family == AF_INET6)
                return memcmp(&((const struct sockaddr_in6 *)a)->sin6_addr,
                              &((const struct sockaddr_in6 *)b)->sin6_addr, 16) == 0;
        return false;
}

/* The least recently answered connection (from peer, or of all when peer
 * is NULL); -1 when there is none. */
static int mb_victim(const struct modbus_server *srv, const struct sockaddr_storage *peer)
{
        int v = -1;

        for (unsigned i = 0; i < srv->nclients; i++) {
                if (peer && !mb_same_peer(&srv->clients[i].peer, peer))
                        continue;
                if (v < 0 || srv->clients[i].last_usec < srv->clients[v].last_usec)
                        v = (int)i;
        }
        return v;
}

static unsigned mb_per_peer(const struct modbus_config *cfg)
{
        return cfg->max_clients_per_peer < cfg->max_clients ? cfg->max_clients_per_peer
                                                            : cfg->max_clients;
}

/* Makes room for a connection from peer: evicts that peer's least recently
 * answered connection when the peer is at its limit, else the least
 * recently answered of all when the server is full. */
static void mb_make_room(struct modbus_server *srv, const struct sockaddr_storage *peer)
{
        unsigned same = 0;
        int v = -1;

        for (unsigned i = 0; i < srv->nclients; i++)
                same += mb_same_peer(&srv->clients[i].peer, peer);
        if (same >= mb_per_peer(&srv->cfg))
                v = mb_victim(srv, peer);
        else if (srv->nclients >= srv->cfg.max_clients)
                v = mb_victim(srv, NULL);
        if (v >= 0)
                mb_client_close(srv, (unsigned)v);
}

static void mb_accept(struct modbus_server *srv, uint64_t now)
{
        /* Bounded per wake-up so a connect flood cannot starve the clients. */
        for (int k = 0; k < 16; k++) {
                struct sockaddr_storage peer;
                socklen_t plen = sizeof(peer);
                int fd = accept4(srv->listen_fd, (struct sockaddr *)&peer, &plen,
                                 SOCK_NONBLOCK | SOCK_CLOEXEC);
                struct mb_client *c;

                if (fd < 0)
                        return; /* EAGAIN, or a transient error: poll again */
                /* A new connection always gets in: an older, quieter one
                 * makes room. Refusing the newcomer instead would let 8
                 * idle sockets lock the monitoring system out. */
                mb_make_room(srv, &peer);
                while (srv->nclients >= srv->cfg.max_clients)
                        mb_client_close(srv, (unsigned)mb_victim(srv, NULL));
                c = &srv->clients[srv->nclients++];
                memset(c, 0, offsetof(struct mb_client, buf));
                c->fd = fd;
                c->peer = peer;
                c->frame_start_usec = now;
                c->last_usec = now;
                /* One token to start with: a poller that connects per read
                 * is answered at once; reconnecting does not refill. */
                c->bucket.micro = 1000000u;
                c->bucket.last_usec = now;
        }
}

/* New limits from modbus_server_set_limits(), between two polls. */
static void mb_apply_pending(struct modbus_server *srv)
{
        pthread_mutex_lock(&srv->lock);
        if (srv->has_pending) {
                srv->cfg = srv->pending_cfg;
                srv->has_pending = false;
        }
        pthread_mutex_unlock(&srv->lock);
        while (srv->nclients > srv->cfg.max_clients)
                mb_client_close(srv, (unsigned)mb_victim(srv, NULL));
}

/* Closes expired clients, answers requests buffered while throttled, and
 * fills pfd for the clients that may be read now. Returns the poll
 * time-out (ms, -1 none); *npoll the number of clients in pfd, whose
 * indexes are in idx. */
static int mb_prepare(struct modbus_server *srv, uint64_t now, struct pollfd *pfd,
                      unsigned *idx, unsigned *npoll)
{
        uint64_t next = UINT64_MAX;
        unsigned i, k = 0;

        for (i = 0; i < srv->nclients;) {
                struct mb_client *c = &srv->clients[i];
                uint64_t wait = UINT64_MAX;

                if (mb_client_expired(srv, c, now, &next) ||
                    mb_client_serve(srv, c, now, &wait) < 0) {
                        mb_client_close(srv, i);
                        continue;
                }
                if (mb_complete_frame(c) > 0) {
                        /* Still throttled: do not read more, wake for the token. */
                        if (wait != UINT64_MAX && now + wait < next)
                                next = now + wait;
                } else if (c->len < sizeof(c->buf)) {
                        pfd[k] = (struct pollfd){ .fd = c->fd, .events = POLLIN };
                        idx[k++] = i;
                }
                i++;
        }
        *npoll = k;
        return next == UINT64_MAX ? -1 : (int)((next - now + 999) / 1000);
}

static void *mb_thread(void *arg)
{
        struct modbus_server *srv = arg;
        struct pollfd pfd[2 + MODBUS_MAX_CLIENTS_LIMIT];
        unsigned idx[MODBUS_MAX_CLIENTS_LIMIT];

        for (;;) {
                uint64_t now = stats_now_usec();
                unsigned n, i;
                int timeout;

                mb_apply_pending(srv);
                pfd[0] = (struct pollfd){ .fd = srv->wake_fd, .events = POLLIN };
                pfd[1] = (struct pollfd){ .fd = srv->listen_fd, .events = POLLIN };
                timeout = mb_prepare(srv, now, pfd + 2, idx, &n);
                if (poll(pfd, 2 + n, timeout) < 0) {
                        if (errno == EINTR)
                                continue;
                        if (errno == ENOMEM) {
                                /* Transient: retry soon rather than stop serving. */
                                poll(NULL, 0, 100);
                                continue;
                        }
                        break; /* EFAULT/EINVAL: a bug, nothing sensible left */
                }
                if (pfd[0].revents) {
                        uint64_t v;

                        if (read(srv->wake_fd, &v, sizeof(v)) < 0 || atomic_load(&srv->stopping))
                                break;
                        continue; /* new limits: apply them first */
                }
                now = stats_now_usec();
                /* Start at a rotating position, so when the global budget
                 * runs short the same connection is not always last. Walk
                 * in the order idx gives and close afterwards (closing
                 * moves clients around in the array). */
                srv->rr++;
                for (unsigned j = 0; j < n; j++) {
                        unsigned p = (j + srv->rr) % n;
                        uint64_t wait;

                        if (!pfd[2 + p].revents)
                                continue;
                        if (mb_client_read(srv, &srv->clients[idx[p]], now, &wait) < 0)
                                srv->clients[idx[p]].dead = true;
                }
                for (i = srv->nclients; i-- > 0;)
                        if (srv->clients[i].dead)
                                mb_client_close(srv, i);
                if (pfd[1].revents)
                        mb_accept(srv, now);
        }
        while (srv->nclients)
                mb_client_close(srv, srv->nclients - 1);
        return NULL;
}

static int mb_listen(struct modbus_server *srv, struct core_error *err)
{
        struct sockaddr_storage ss;
        socklen_t sslen;
        int fd, one = 1, r;

        r = health_parse_listen("modbus_listen", srv->cfg.listen, &ss, &sslen, err);
        if (r < 0)
                return r;
        fd = socket(ss.ss_family, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
        if (fd < 0)
                return health_error_set(err, -errno, "modbus_listen: socket: %s", strerror(errno));
        (void)setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one));
        if (bind(fd, (struct sockaddr *)&ss, sslen) < 0 ||
            listen(fd, (int)srv->cfg.max_clients) < 0) {
                r = -errno;
                close(fd);
                return health_error_set(err, r, "modbus_listen: %s: %s", srv->cfg.listen,
                                      strerror(-r));
        }
        sslen = sizeof(ss);
        if (getsockname(fd, (struct sockaddr *)&ss, &sslen) == 0)
                srv->port = ntohs(ss.ss_family == AF_INET ? ((struct sockaddr_in *)&ss)->sin_port
                                                          : ((struct sockaddr_in6 *)&ss)->sin6_port);
        srv->listen_fd = fd;
        return 0;
}

static void mb_free(struct modbus_server *srv)
{
        if (srv->map)
                modbus_mapping_free(srv->map);
        if (srv->ctx)
                modbus_free(srv->ctx);
        if (srv->listen_fd >= 0)
                close(srv->listen_fd);
        if (srv->wake_fd >= 0)
                close(srv->wake_fd);
        pthread_mutex_destroy(&srv->lock);
        free(srv);
}

/* The thread runs with every signal blocked: signals belong to the main
 * loop (signalfd or handlers), never to this thread's poll(). */
static int mb_spawn(struct modbus_server *srv)
{
        sigset_t all, old;
        int r;

        sigfillset(&all);
        pthread_sigmask(SIG_SETMASK, &all, &old);
        r = pthread_create(&srv->thread, NULL, mb_thread, srv);
        pthread_sigmask(SIG_SETMASK, &old, NULL);
        return -r;
}

int modbus_server_start(const struct modbus_config *cfg, struct brdfd_stats *stats,
                        struct modbus_server **ret, struct core_error *err)
{
        struct modbus_server *srv;
        int r;

        r = modbus_config_check(cfg, err);
        if (r < 0)
                return r;
        srv = calloc(1, sizeof(*srv));
        if (!srv)
                return health_error_set(err, -ENOMEM, "modbus: out of memory");
        srv->cfg = *cfg;
        memcpy(srv->bound, cfg->listen, sizeof(srv->bound));
        srv->stats = stats;
        srv->listen_fd = -1;
        atomic_init(&srv->stopping, false);
        pthread_mutex_init(&srv->lock, NULL);
        srv->global.micro = (uint64_t)cfg->max_clients * cfg->max_requests_per_s * 1000000u;
        srv->global.last_usec = stats_now_usec();
        srv->wake_fd = eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
        if (srv->wake_fd < 0) {
                r = health_error_set(err, -errno, "modbus: eventfd: %s", strerror(errno));
                goto fail;
        }
        /* A TCP context only as a reply encoder; it never connects. */
        srv->ctx = modbus_new_tcp("127.0.0.1", 1502);
        srv->map = modbus_mapping_new_start_address(0, 0, 0, 0, 0, 0, 0, MODBUS_REG_COUNT);
        if (!srv->ctx || !srv->map) {
                r = health_error_set(err, -ENOMEM, "modbus: out of memory");
                goto fail;
        }
        r = mb_listen(srv, err);
        if (r < 0)
                goto fail;
        r = mb_spawn(srv);
        if (r < 0) {
                health_error_set(err, r, "modbus: pthread_create: %s", strerror(-r));
                goto fail;
        }
        *ret = srv;
        return 0;
fail:
        mb_free(srv);
        return r;
}

void modbus_server_stop(struct modbus_server *srv)
{
        uint64_t one = 1;

        if (!srv)
                return;
        atomic_store(&srv->stopping, true);
        /* An eventfd write of 1 cannot fail short of overflow. */
        (void)!write(srv->wake_fd, &one, sizeof(one));
        pthread_join(srv->thread, NULL);
        /* libmodbus would close the socket it was last given: detach it. */
        modbus_set_socket(srv->ctx, -1);
        mb_free(srv);
}

uint16_t modbus_server_port(const struct modbus_server *srv)
{
        return srv->port;
}

bool modbus_listen_equal(const char *a, const char *b)
{
        struct sockaddr_storage sa, sb;
        socklen_t la, lb;
        struct core_error err = { 0 };

        if (health_parse_listen("modbus_listen", a, &sa, &la, &err) < 0 || health_parse_listen("modbus_listen", b, &sb, &lb, &err) < 0)
                return false;
        return la == lb && memcmp(&sa, &sb, la) == 0;
}

int modbus_server_set_limits(struct modbus_server *srv, const struct modbus_config *cfg,
                             struct core_error *err)
{
        uint64_t one = 1;
        int r;

        r = modbus_config_check(cfg, err);
        if (r < 0)
                return r;
        if (!modbus_listen_equal(cfg->listen, srv->bound))
                return health_error_set(err, -EINVAL,
                                      "modbus_listen: \"%s\" is not the bound address \"%s\"",
                                      cfg->listen, srv->bound);
        pthread_mutex_lock(&srv->lock);
        srv->pending_cfg = *cfg;
        /* The bound address stays as the thread knows it. */
        memcpy(srv->pending_cfg.listen, srv->bound, sizeof(srv->bound));
        srv->has_pending = true;
        pthread_mutex_unlock(&srv->lock);
        (void)!write(srv->wake_fd, &one, sizeof(one));
        return 0;
}
