/* Fuzz target 4: the Modbus TCP request path of daemon/health/modbus.c.
 *
 * The input is the byte stream of one Modbus connection. It is cut into
 * ADUs with modbus_frame_length() the way the server's read loop does,
 * each ADU goes through modbus_validate_request(), and the reply is built
 * by libmodbus exactly as the server's mb_answer() does it (a TCP context
 * used only as an encoder, writing into a socketpair we read back). The
 * registers come from modbus_fill_registers() over a snapshot taken from
 * the input, so saturation and word order are fuzzed too.
 *
 * Checked against the Modbus Application Protocol v1.1b3, not against the
 * code under test:
 *   - a valid read is function 0x04, quantity 1..125, inside the map, and
 *     its reply echoes the transaction id, has byte count 2 * quantity and
 *     carries the map's registers big-endian;
 *   - an exception reply is function | 0x80 with the code validation chose;
 *   - nothing is answered for a stream that is not Modbus TCP (framing
 *     error): the server closes the connection. */
#include <errno.h>
#include <poll.h>
#include <stdbool.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include <modbus/modbus.h>

#include "harness.h"
#include "modbus.h"

#define UNIT_ID 1

static modbus_t *ctx;
static modbus_mapping_t *map;
static int sv[2] = { -1, -1 };

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
        ctx = modbus_new_tcp("127.0.0.1", 1502);
        map = modbus_mapping_new_start_address(0, 0, 0, 0, 0, 0, 0, MODBUS_REG_COUNT);
        if (!ctx || !map || socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, sv) < 0) {
                fprintf(stderr, "fuzz_modbus: setup failed\n");
                abort();
        }
        return 0;
}

static uint16_t be16(const uint8_t *p)
{
        return (uint16_t)(p[0] << 8 | p[1]);
}

static uint64_t take_u64(const uint8_t **p, size_t *n)
{
        uint64_t v = 0;

        for (int i = 0; i < 8 && *n > 0; i++, (*p)++, (*n)--)
                v = v << 8 | **p;
        return v;
}

/* Reads one reply that libmodbus wrote into the socketpair. */
static size_t read_reply(uint8_t *buf, size_t cap)
{
        struct pollfd pfd = { .fd = sv[1], .events = POLLIN };
        ssize_t n;

        if (poll(&pfd, 1, 1000) != 1)
                return 0;
        n = recv(sv[1], buf, cap, MSG_DONTWAIT);
        return n > 0 ? (size_t)n : 0;
}

static void check_reply(const uint8_t *adu, const struct modbus_request *req, int verdict)
{
        uint8_t rep[MODBUS_TCP_ADU_MAX + 16];
        size_t n = read_reply(rep, sizeof(rep));

        FUZZ_CHECK(n >= MODBUS_TCP_MBAP_LEN + 2, "reply of %zu bytes", n);
        FUZZ_CHECK(be16(rep) == req->transaction_id, "transaction id %u != %u", be16(rep),
                   req->transaction_id);
        FUZZ_CHECK(be16(rep + 2) == 0, "protocol id %u", be16(rep + 2));
        FUZZ_CHECK(be16(rep + 4) == n - 6, "MBAP length %u for %zu bytes", be16(rep + 4), n);
        FUZZ_CHECK(rep[6] == adu[6], "unit id %u != %u", rep[6], adu[6]);
        if (verdict > 0) {
                FUZZ_CHECK(n == MODBUS_TCP_MBAP_LEN + 2, "exception reply of %zu bytes", n);
                FUZZ_CHECK(rep[7] == (req->function | 0x80), "exception function 0x%02x", rep[7]);
                FUZZ_CHECK(rep[8] == verdict, "exception code %u, validation said %d", rep[8],
                           verdict);
                return;
        }
        FUZZ_CHECK(rep[7] == 0x04, "reply function 0x%02x", rep[7]);
        FUZZ_CHECK(rep[8] == 2 * req->count, "byte count %u for %u registers", rep[8], req->count);
        FUZZ_CHECK(n == MODBUS_TCP_MBAP_LEN + 2 + 2u * req->count, "reply of %zu bytes", n);
        for (unsigned i = 0; i < req->count; i++)
                FUZZ_CHECK(be16(rep + 9 + 2 * i) == map->tab_input_registers[req->address + i],
                           "register %u differs", req->address + i);
}

/* False when the server closes the connection on this ADU. */
static bool answer(const uint8_t *adu, size_t len)
{
        struct modbus_request req;
        int v;

        v = modbus_validate_request(adu, len, UNIT_ID, MODBUS_REG_COUNT, &req);
        FUZZ_CHECK(v == -EBADMSG || (v >= 0 && v <= MODBUS_EXC_GATEWAY_TARGET),
                   "verdict %d", v);
        if (v < 0)
                return false;
        if (v == 0) {
                FUZZ_CHECK(req.function == 0x04, "accepted function 0x%02x", req.function);
                FUZZ_CHECK(req.count >= 1 && req.count <= MODBUS_READ_MAX, "accepted count %u",
                           req.count);
                FUZZ_CHECK((unsigned)req.address + req.count <= MODBUS_REG_COUNT,
                           "accepted range %u+%u", req.address, req.count);
                FUZZ_CHECK(len == 12, "accepted a 0x04 request of %zu bytes", len);
        }
        FUZZ_CHECK(modbus_set_socket(ctx, sv[0]) == 0, "modbus_set_socket");
        if (v > 0)
                FUZZ_CHECK(modbus_reply_exception(ctx, adu, (unsigned)v) > 0,
                           "modbus_reply_exception failed: %s", modbus_strerror(errno));
        else
                FUZZ_CHECK(modbus_reply(ctx, adu, (int)len, map) > 0, "modbus_reply failed: %s",
                           modbus_strerror(errno));
        check_reply(adu, &req, v);
        return true;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
        struct brdfd_stats_snapshot snap = { 0 };
        const uint8_t *p = data;
        size_t n = size;
        int len;

        /* First 24 bytes (if any): the stats the registers are built from. */
        snap.status = (enum brdfd_status)(take_u64(&p, &n) & 3);
        snap.uptime_sec = take_u64(&p, &n);
        snap.cache_bytes = take_u64(&p, &n);
        snap.requests_served = snap.cache_bytes ^ snap.uptime_sec;
        snap.queue_depth = (uint32_t)snap.uptime_sec;
        snap.last_render_usec = snap.cache_bytes >> 3;
        modbus_fill_registers(&snap, 1, 3, map->tab_input_registers);
        FUZZ_CHECK(map->tab_input_registers[MODBUS_REG_UPTIME_S] ==
                           (snap.uptime_sec > UINT32_MAX ? 0xFFFF : (uint16_t)(snap.uptime_sec >> 16)),
                   "uptime high word");
        FUZZ_CHECK(map->tab_input_registers[MODBUS_REG_CACHE_BYTES] ==
                           (uint16_t)(snap.cache_bytes >> 48),
                   "cache bytes word order");

        /* The rest: the connection's byte stream, framed like the server. */
        while ((len = modbus_frame_length(p, n)) > 0) {
                FUZZ_CHECK(len >= 8 && len <= MODBUS_TCP_ADU_MAX, "frame length %d", len);
                if ((size_t)len > n)
                        break; /* incomplete: the server waits (or times out) */
                if (!answer(p, (size_t)len))
                        break; /* -EBADMSG: the server closes the connection */
                p += len;
                n -= (size_t)len;
        }
        return 0;
}
