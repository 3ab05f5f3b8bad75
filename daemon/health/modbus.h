/* Modbus TCP status server: read-only INPUT registers (function 0x04) that
 * mirror struct brdfd_stats, for building-management and SCADA systems.
 * The register map is documented in proto/MODBUS.md; the constants below
 * are the authority the document restates.
 *
 * Threading: modbus_server_start() creates one thread that owns the
 * listening socket and every Modbus connection. It polls them all with
 * non-blocking sockets, so a silent client or one that sends half a frame
 * only costs its own slot until its deadline; it never delays the daemon's
 * event loop (which shares nothing with the thread but the atomic stats)
 * or other Modbus clients.
 *
 * Every request is framed and checked by modbus_validate_request() (pure,
 * no I/O: the fuzz harness calls it directly) before libmodbus builds the
 * reply, so modbus_reply() only ever sees a well-formed 0x04 request whose
 * address range lies inside the mapping. */
#ifndef BRDFD_HEALTH_MODBUS_H
#define BRDFD_HEALTH_MODBUS_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/socket.h>

#include "error.h"
#include "stats.h"

/* --- register map (0-based protocol addresses; mbpoll -r is 1-based) ------
 * 32-bit values use two registers, most significant word FIRST (at the
 * lower address), each register big-endian on the wire as Modbus requires
 * ("ABCD" / big-endian word order). 64-bit values use four registers in
 * the same order. Saturating values stop at their maximum; counters wrap
 * modulo 2^32. */
enum modbus_register {
        MODBUS_REG_STATUS = 0,           /* enum brdfd_status */
        MODBUS_REG_UPTIME_S = 1,         /* u32, 2 regs, seconds, saturating */
        MODBUS_REG_REQUESTS_SERVED = 3,  /* u32, 2 regs, wraps */
        MODBUS_REG_REQUESTS_FAILED = 5,  /* u32, 2 regs, wraps */
        MODBUS_REG_QUEUE_DEPTH = 7,      /* u16, saturating */
        MODBUS_REG_ACTIVE_RENDERS = 8,   /* u16, saturating */
        MODBUS_REG_CLIENTS = 9,          /* u16, saturating: socket clients */
        MODBUS_REG_CACHE_BYTES = 10,     /* u64, 4 regs */
        MODBUS_REG_CACHE_SCENES = 14,    /* u16, saturating */
        MODBUS_REG_LAST_RENDER_MS = 15,  /* u32, 2 regs, ms, saturating */
        MODBUS_REG_MEAN_RENDER_MS = 17,  /* u32, 2 regs, ms, saturating */
        MODBUS_REG_RENDERS_DONE = 19,    /* u32, 2 regs, wraps */
        MODBUS_REG_PROTOCOL_VERSION = 21, /* u16, from modbus_config */
        MODBUS_REG_VERSION_MAJOR = 22,   /* u16, server (meson project) version */
        MODBUS_REG_VERSION_MINOR = 23,
        MODBUS_REG_VERSION_PATCH = 24,
        MODBUS_REG_MAP_VERSION = 25,     /* u16, MODBUS_MAP_VERSION */
        MODBUS_REG_MODBUS_CLIENTS = 26,  /* u16, open Modbus connections */
        MODBUS_REG_LOOP_AGE_S = 27,      /* u16, saturating: seconds since the event loop's last iteration */
        MODBUS_REG_UPLOAD_BYTES = 28,    /* u64, 4 regs: uploads in progress */
        MODBUS_REG_PEERS_REFUSED = 32,   /* u32, 2 regs, wraps: peers refused or revoked */
        MODBUS_REG_COUNT = 34,           /* number of input registers */
};

#define MODBUS_MAP_VERSION 3

/* The event loop counts as stalled (status register reads degraded while
 * the daemon says serving) once its last iteration is this old. The loop
 * runs at least every 100 ms; 5 s is far beyond any callback's run time. */
#define MODBUS_LOOP_STALL_S 5

/* Modbus exception codes used in replies (Modbus Application Protocol
 * v1.1b3, section 7). libmodbus has the same values as
 * MODBUS_EXCEPTION_*; restated so this header stands alone. */
#define MODBUS_EXC_ILLEGAL_FUNCTION 0x01
#define MODBUS_EXC_ILLEGAL_DATA_ADDRESS 0x02
#define MODBUS_EXC_ILLEGAL_DATA_VALUE 0x03
#define MODBUS_EXC_GATEWAY_TARGET 0x0B

/* MBAP header (7 bytes) + PDU (at most 253 bytes). */
#define MODBUS_TCP_MBAP_LEN 7
#define MODBUS_TCP_ADU_MAX 260
/* Function 0x04 may read at most 125 registers (spec, 6.4). */
#define MODBUS_READ_MAX 125

/* --- configuration -------------------------------------------------------- */
#define MODBUS_MAX_CLIENTS_LIMIT 64
#define MODBUS_MAX_REQUESTS_PER_S_LIMIT 1000

struct modbus_config {
        /* "HOST:PORT" (IPv4 dotted quad or "[IPv6]:PORT"), numeric only: no
         * name lookups in a hardened service. Default "127.0.0.1:1502". */
        char listen[64];
        unsigned max_clients;      /* 1..MODBUS_MAX_CLIENTS_LIMIT, default 8 */
        /* Connections from one IP address: 1..64, default 4; used as
         * min(this, max_clients). A new connection is always admitted: when
         * its address already has this many, that address's least recently
         * answered connection is closed; when the server is full, the least
         * recently answered connection of all is closed. So one host cannot
         * evict another host's pollers, and a poller always gets in. */
        unsigned max_clients_per_peer;
        /* Requests answered per connection and second (token bucket, burst
         * of the same size; a new connection starts with one token), and
         * max_clients times this in all: beyond it a connection is not read
         * until it has a token (its requests wait in TCP, nothing is lost).
         * 1..1000, default 20. Bounds the CPU a flood can take from renders. */
        unsigned max_requests_per_s;
        unsigned frame_timeout_ms; /* a started frame must complete within this; default 5000 */
        unsigned idle_timeout_ms;  /* a connection with no complete frame for this long is closed; default 30000 */
        uint8_t unit_id;           /* answered unit id (also 0 and 255 are answered); default 1 */
        uint16_t protocol_version; /* brdfd wire protocol version reported in the map; default 0 */
};

/* Fills cfg with the defaults above. */
void modbus_config_init(struct modbus_config *cfg);

/* Checks cfg (parses listen, checks the ranges); err names the field,
 * e.g. "modbus_max_clients: must be 1..64, got 0". 0 or -EINVAL. */
int modbus_config_check(const struct modbus_config *cfg, struct core_error *err);

/* --- server --------------------------------------------------------------- */
struct modbus_server;

/* Binds cfg->listen, starts the server thread, stores the server in *ret.
 * stats must outlive the server. Errors: -EINVAL (config), -EADDRINUSE etc.
 * from bind, -ENOMEM; err says which. *ret untouched on failure. */
int modbus_server_start(const struct modbus_config *cfg, struct brdfd_stats *stats,
                        struct modbus_server **ret, struct core_error *err);

/* Stops the thread, closes every connection, frees srv. NULL is a no-op. */
void modbus_server_stop(struct modbus_server *srv);

/* The bound port (useful when cfg->listen asked for port 0). */
uint16_t modbus_server_port(const struct modbus_server *srv);

/* Applies cfg's limits (max_clients, max_clients_per_peer,
 * max_requests_per_s, time-outs, unit id) to a running server; the server
 * thread picks them up before its next poll, closing the least recently
 * answered connections if there are now too many. cfg->listen must be the
 * address the server is bound to (a new address needs a new server):
 * -EINVAL otherwise, and for a cfg that fails modbus_config_check(); err
 * says which. */
int modbus_server_set_limits(struct modbus_server *srv, const struct modbus_config *cfg,
                             struct core_error *err);

/* True when a and b name the same address (compared parsed, so
 * "127.0.0.1:01502" equals "127.0.0.1:1502"). False when either is invalid. */
bool modbus_listen_equal(const char *a, const char *b);
struct sockaddr_storage;
/* "A.B.C.D:PORT" or "[v6]:PORT", numeric only; err names key. Shared with
 * the metrics endpoint (metrics.c). */
int health_parse_listen(const char *key, const char *s, struct sockaddr_storage *ss,
                        socklen_t *sslen, struct core_error *err);

/* --- pure helpers (tests, fuzzing) ---------------------------------------- */

/* Bytes of the complete ADU starting at buf, from the MBAP header:
 * 0 when fewer than MODBUS_TCP_MBAP_LEN bytes are there (need more),
 * -EBADMSG when the header is invalid (protocol id != 0, length field
 * outside 2..254): the connection must be closed, the stream cannot be
 * re-synchronised. */
int modbus_frame_length(const uint8_t *buf, size_t len);

struct modbus_request {
        uint16_t transaction_id;
        uint8_t unit_id;
        uint8_t function;
        uint16_t address; /* valid only when the result is 0 */
        uint16_t count;
};

/* Validates one complete ADU (len == modbus_frame_length(adu, len)) against
 * a map of nb_registers input registers answered for unit_id.
 *   0          a valid read of input registers: *ret filled, the reply is
 *              built by modbus_reply()
 *   1..0x0B    a Modbus exception code to send back (the request is framed
 *              correctly but not allowed); *ret filled except address/count
 *   -EBADMSG   not a frame at all (bad header, length mismatch): close
 * Never reads outside adu[0..len). */
int modbus_validate_request(const uint8_t *adu, size_t len, uint8_t unit_id,
                            uint16_t nb_registers, struct modbus_request *ret);

/* Fills regs[0..MODBUS_REG_COUNT) from a stats snapshot. */
void modbus_fill_registers(const struct brdfd_stats_snapshot *snap, uint16_t protocol_version,
                           uint16_t modbus_clients, uint16_t regs[MODBUS_REG_COUNT]);

/* Token bucket (pure, for tests): refills rate tokens a second up to
 * burst, from *last_usec to now; takes one token when there is one (1) or
 * leaves it (0). *wait_usec gets the time until the next token when 0. */
struct modbus_bucket {
        uint64_t micro;     /* tokens, in millionths */
        uint64_t last_usec;
};
int modbus_bucket_take(struct modbus_bucket *b, unsigned rate, unsigned burst, uint64_t now,
                       uint64_t *wait_usec);

#endif
