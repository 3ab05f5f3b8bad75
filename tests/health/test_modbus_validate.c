/* Pure Modbus helpers: MBAP framing, request validation and the register
 * encoding, checked against frames built by hand from the Modbus
 * Application Protocol spec v1.1b3 and Modbus Messaging on TCP/IP v1.0b
 * (MBAP: transaction id, protocol id 0, length = unit id + PDU). */
#include "modbus.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"

/* ADU = MBAP(tid, proto, len) + unit + pdu. Returns the length. */
static size_t adu(uint8_t *out, uint16_t tid, uint16_t proto, uint8_t unit, const uint8_t *pdu,
                  size_t pdu_len)
{
        size_t follow = pdu_len + 1;

        out[0] = (uint8_t)(tid >> 8);
        out[1] = (uint8_t)tid;
        out[2] = (uint8_t)(proto >> 8);
        out[3] = (uint8_t)proto;
        out[4] = (uint8_t)(follow >> 8);
        out[5] = (uint8_t)follow;
        out[6] = unit;
        memcpy(out + 7, pdu, pdu_len);
        return 7 + pdu_len;
}

static int validate_read(uint8_t fn, uint16_t addr, uint16_t count, uint8_t unit,
                         struct modbus_request *req)
{
        uint8_t pdu[5] = { fn, (uint8_t)(addr >> 8), (uint8_t)addr, (uint8_t)(count >> 8),
                           (uint8_t)count };
        uint8_t buf[MODBUS_TCP_ADU_MAX];
        size_t n = adu(buf, 0x1234, 0, unit, pdu, sizeof(pdu));

        return modbus_validate_request(buf, n, 1, MODBUS_REG_COUNT, req);
}

static void test_framing(void)
{
        uint8_t buf[MODBUS_TCP_ADU_MAX + 8] = { 0 };
        uint8_t pdu[253] = { 0x04 };
        size_t n;

        /* Fewer than 7 bytes: need more. */
        n = adu(buf, 1, 0, 1, pdu, 5);
        for (size_t k = 0; k < 7; k++)
                CHECK_EQ(modbus_frame_length(buf, k), 0);
        CHECK_EQ(modbus_frame_length(buf, 7), 12);
        CHECK_EQ(modbus_frame_length(buf, n), 12);

        /* Protocol id must be 0. */
        adu(buf, 1, 1, 1, pdu, 5);
        CHECK_EQ(modbus_frame_length(buf, 12), -EBADMSG);
        /* Length field: unit + PDU of 1..253 bytes, so 2..254. */
        adu(buf, 1, 0, 1, pdu, 0);
        CHECK_EQ(modbus_frame_length(buf, 7), -EBADMSG); /* length 1: no function */
        n = adu(buf, 1, 0, 1, pdu, 253);
        CHECK_EQ(n, MODBUS_TCP_ADU_MAX);
        CHECK_EQ(modbus_frame_length(buf, n), MODBUS_TCP_ADU_MAX);
        buf[4] = 0;
        buf[5] = 255;
        CHECK_EQ(modbus_frame_length(buf, 7), -EBADMSG);
        buf[4] = 0xFF;
        buf[5] = 0xFF;
        CHECK_EQ(modbus_frame_length(buf, 7), -EBADMSG);
}

static void test_validate(void)
{
        struct modbus_request req;
        uint8_t buf[MODBUS_TCP_ADU_MAX + 8];
        uint8_t pdu[8] = { 0x04, 0, 0, 0, 1, 0xAA };
        size_t n;

        /* The spec's example request shape: read 1 register at 8. */
        memset(&req, 0xEE, sizeof(req));
        CHECK_EQ(validate_read(0x04, 8, 1, 1, &req), 0);
        CHECK_EQ(req.transaction_id, 0x1234);
        CHECK_EQ(req.unit_id, 1);
        CHECK_EQ(req.function, 0x04);
        CHECK_EQ(req.address, 8);
        CHECK_EQ(req.count, 1);

        /* The whole map, and its last register alone. */
        CHECK_EQ(validate_read(0x04, 0, MODBUS_REG_COUNT, 1, &req), 0);
        CHECK_EQ(validate_read(0x04, MODBUS_REG_COUNT - 1, 1, 1, &req), 0);
        /* One past the end, and ranges whose end would overflow 16 bits. */
        CHECK_EQ(validate_read(0x04, MODBUS_REG_COUNT - 1, 2, 1, &req), MODBUS_EXC_ILLEGAL_DATA_ADDRESS);
        CHECK_EQ(validate_read(0x04, MODBUS_REG_COUNT, 1, 1, &req), MODBUS_EXC_ILLEGAL_DATA_ADDRESS);
        CHECK_EQ(validate_read(0x04, 0xFFFF, 125, 1, &req), MODBUS_EXC_ILLEGAL_DATA_ADDRESS);
        CHECK_EQ(validate_read(0x04, 0xFFC0, 0x50, 1, &req), MODBUS_EXC_ILLEGAL_DATA_ADDRESS);
        /* Quantity 1..125 (spec 6.4) is checked before the address. */
        CHECK_EQ(validate_read(0x04, 0, 0, 1, &req), MODBUS_EXC_ILLEGAL_DATA_VALUE);
        CHECK_EQ(validate_read(0x04, 0, 126, 1, &req), MODBUS_EXC_ILLEGAL_DATA_VALUE);
        CHECK_EQ(validate_read(0x04, 0, 0xFFFF, 1, &req), MODBUS_EXC_ILLEGAL_DATA_VALUE);

        /* Units: ours (1), 0 and 255 answered; another is not us. */
        CHECK_EQ(validate_read(0x04, 0, 1, 0, &req), 0);
        CHECK_EQ(validate_read(0x04, 0, 1, 255, &req), 0);
        CHECK_EQ(validate_read(0x04, 0, 1, 2, &req), MODBUS_EXC_GATEWAY_TARGET);
        CHECK_EQ(req.unit_id, 2);

        /* Reads of tables the map does not have: address error. */
        CHECK_EQ(validate_read(0x01, 0, 1, 1, &req), MODBUS_EXC_ILLEGAL_DATA_ADDRESS);
        CHECK_EQ(validate_read(0x02, 0, 1, 1, &req), MODBUS_EXC_ILLEGAL_DATA_ADDRESS);
        CHECK_EQ(validate_read(0x03, 0, 1, 1, &req), MODBUS_EXC_ILLEGAL_DATA_ADDRESS);
        /* Writes and everything else: illegal function, whatever follows. */
        {
                const uint8_t fns[] = { 0x05, 0x06, 0x0F, 0x10, 0x16, 0x17, 0x08, 0x0B,
                                        0x11, 0x2B, 0x00, 0x7F };
                for (size_t i = 0; i < sizeof(fns); i++) {
                        CHECK_EQ(validate_read(fns[i], 0, 1, 1, &req), MODBUS_EXC_ILLEGAL_FUNCTION);
                        CHECK_EQ(req.function, fns[i]);
                }
        }
        /* 0x80..0xFF are exception responses, not requests: an exception
         * reply (function | 0x80) could not be told from a normal one, so
         * the connection is closed instead. */
        {
                const uint8_t fns[] = { 0x80, 0x84, 0xCD, 0xFF };
                for (size_t i = 0; i < sizeof(fns); i++)
                        CHECK_EQ(validate_read(fns[i], 0, 1, 1, &req), -EBADMSG);
        }

        /* A 0x04 PDU must be exactly 5 bytes. */
        n = adu(buf, 7, 0, 1, pdu, 6);
        CHECK_EQ(modbus_validate_request(buf, n, 1, MODBUS_REG_COUNT, &req), MODBUS_EXC_ILLEGAL_DATA_VALUE);
        n = adu(buf, 7, 0, 1, pdu, 3);
        CHECK_EQ(modbus_validate_request(buf, n, 1, MODBUS_REG_COUNT, &req), MODBUS_EXC_ILLEGAL_DATA_VALUE);
        n = adu(buf, 7, 0, 1, pdu, 1);
        CHECK_EQ(modbus_validate_request(buf, n, 1, MODBUS_REG_COUNT, &req), MODBUS_EXC_ILLEGAL_DATA_VALUE);

        /* Not a frame: length mismatch either way, bad header, too short. */
        n = adu(buf, 7, 0, 1, pdu, 5);
        memset(&req, 0xEE, sizeof(req));
        CHECK_EQ(modbus_validate_request(buf, n - 1, 1, MODBUS_REG_COUNT, &req), -EBADMSG);
        CHECK_EQ(req.transaction_id, 0xEEEE); /* untouched on failure */
        CHECK_EQ(modbus_validate_request(buf, n + 1, 1, MODBUS_REG_COUNT, &req), -EBADMSG);
        CHECK_EQ(modbus_validate_request(buf, 0, 1, MODBUS_REG_COUNT, &req), -EBADMSG);
        buf[3] = 1;
        CHECK_EQ(modbus_validate_request(buf, n, 1, MODBUS_REG_COUNT, &req), -EBADMSG);
}

/* Random ADUs of every length in exact-size heap buffers (ASan catches a
 * read past the end); results must be one of the documented ones and a
 * 0 result must describe a range inside the map. */
static void test_random(void)
{
        unsigned seed = 12345;

        for (int it = 0; it < 200000; it++) {
                size_t len = (size_t)(rand_r(&seed) % (MODBUS_TCP_ADU_MAX + 4));
                uint8_t *b = malloc(len ? len : 1);
                struct modbus_request req;
                int r;

                for (size_t k = 0; k < len; k++)
                        b[k] = (uint8_t)rand_r(&seed);
                /* Make most inputs well framed so validation is reached. */
                if (len >= 8 && (it & 3)) {
                        b[2] = b[3] = 0;
                        b[4] = (uint8_t)((len - 6) >> 8);
                        b[5] = (uint8_t)(len - 6);
                        if (it & 4)
                                b[7] = (uint8_t)(rand_r(&seed) % 7);
                        if (it & 8)
                                b[6] = 1;
                }
                r = modbus_validate_request(b, len, 1, MODBUS_REG_COUNT, &req);
                CHECK(r == 0 || r == -EBADMSG || r == MODBUS_EXC_ILLEGAL_FUNCTION ||
                      r == MODBUS_EXC_ILLEGAL_DATA_ADDRESS || r == MODBUS_EXC_ILLEGAL_DATA_VALUE ||
                      r == MODBUS_EXC_GATEWAY_TARGET);
                if (r == 0)
                        CHECK(req.function == 4 && req.count >= 1 &&
                              (unsigned)req.address + req.count <= MODBUS_REG_COUNT && len == 12);
                if (len < 8)
                        CHECK_EQ(r, -EBADMSG);
                free(b);
        }
}

static void test_registers(void)
{
        struct brdfd_stats_snapshot s = {
                .status = BRDFD_STATUS_DEGRADED,
                .uptime_sec = 0x100000005ull,      /* saturates */
                .requests_served = 0x100000007ull, /* wraps */
                .requests_failed = 0x89ABCDEFull,
                .queue_depth = 70000,              /* saturates */
                .active_renders = 3,
                .clients = 65535,
                .cache_bytes = 0x0102030405060708ull,
                .cache_scenes = 12,
                .renders_done = 0x1FFFFFFFFull,    /* wraps */
                .last_render_usec = 12345678,      /* 12345 ms */
                .mean_render_usec = 999,           /* 0 ms */
                .loop_age_sec = 70000,             /* saturates */
                .peers_refused = 0x1000A000Bull,   /* wraps */
        };
        uint16_t r[MODBUS_REG_COUNT + 1];

        r[MODBUS_REG_COUNT] = 0xBEEF;
        modbus_fill_registers(&s, 7, 5, r);
        CHECK_EQ(r[MODBUS_REG_COUNT], 0xBEEF); /* writes exactly the map */
        CHECK_EQ(r[0], 2);
        CHECK_EQ(r[1], 0xFFFF);
        CHECK_EQ(r[2], 0xFFFF);
        CHECK_EQ(r[3], 0x0000);
        CHECK_EQ(r[4], 0x0007);
        CHECK_EQ(r[5], 0x89AB);
        CHECK_EQ(r[6], 0xCDEF);
        CHECK_EQ(r[7], 65535);
        CHECK_EQ(r[8], 3);
        CHECK_EQ(r[9], 65535);
        CHECK_EQ(r[10], 0x0102);
        CHECK_EQ(r[11], 0x0304);
        CHECK_EQ(r[12], 0x0506);
        CHECK_EQ(r[13], 0x0708);
        CHECK_EQ(r[14], 12);
        CHECK_EQ(r[15], 0);
        CHECK_EQ(r[16], 12345);
        CHECK_EQ(r[17], 0);
        CHECK_EQ(r[18], 0);
        CHECK_EQ(r[19], 0xFFFF);
        CHECK_EQ(r[20], 0xFFFF);
        CHECK_EQ(r[21], 7);
        CHECK_EQ(r[22], EXPECT_MAJOR);
        CHECK_EQ(r[23], EXPECT_MINOR);
        CHECK_EQ(r[24], EXPECT_PATCH);
        CHECK_EQ(r[25], 3);
        CHECK_EQ(r[26], 5);
        CHECK_EQ(r[27], 0xFFFF);
        CHECK_EQ(r[32], 0x000A); /* peers_refused, map version 3 */
        CHECK_EQ(r[33], 0x000B);

        /* A stalled loop turns "serving" into "degraded" from
         * MODBUS_LOOP_STALL_S on, and leaves other states alone. */
        s.status = BRDFD_STATUS_SERVING;
        s.loop_age_sec = MODBUS_LOOP_STALL_S - 1;
        modbus_fill_registers(&s, 7, 5, r);
        CHECK_EQ(r[0], BRDFD_STATUS_SERVING);
        CHECK_EQ(r[27], MODBUS_LOOP_STALL_S - 1);
        s.loop_age_sec = MODBUS_LOOP_STALL_S;
        modbus_fill_registers(&s, 7, 5, r);
        CHECK_EQ(r[0], BRDFD_STATUS_DEGRADED);
        s.status = BRDFD_STATUS_DRAINING;
        modbus_fill_registers(&s, 7, 5, r);
        CHECK_EQ(r[0], BRDFD_STATUS_DRAINING);
}

/* The token bucket against hand-computed refills. */
static void test_bucket(void)
{
        struct modbus_bucket b = { .micro = 1000000, .last_usec = 1000000 };
        uint64_t wait = 0;

        CHECK_EQ(modbus_bucket_take(&b, 20, 20, 1000000, &wait), 1);
        CHECK_EQ(modbus_bucket_take(&b, 20, 20, 1000000, &wait), 0);
        /* 20 a second: the next token is 50 ms away. */
        CHECK_EQ(wait, 50000);
        CHECK_EQ(modbus_bucket_take(&b, 20, 20, 1049000, &wait), 0);
        CHECK_EQ(wait, 1000);
        CHECK_EQ(modbus_bucket_take(&b, 20, 20, 1050000, &wait), 1);
        /* A long pause refills to the burst, not beyond. */
        for (int i = 0; i < 20; i++)
                CHECK_EQ(modbus_bucket_take(&b, 20, 20, 9000000, &wait), 1);
        CHECK_EQ(modbus_bucket_take(&b, 20, 20, 9000000, &wait), 0);
        /* A clock reading older than the last one adds nothing. */
        CHECK_EQ(modbus_bucket_take(&b, 20, 20, 8000000, &wait), 0);
}

static void expect_config_error(struct modbus_config *c, const char *field)
{
        struct core_error err = { 0 };

        CHECK_EQ(modbus_config_check(c, &err), -EINVAL);
        CHECK_EQ(err.code, -EINVAL);
        if (strncmp(err.msg, field, strlen(field)) != 0) {
                fprintf(stderr, "expected an error naming %s, got \"%s\"\n", field, err.msg);
                failures++;
        }
        modbus_config_init(c);
}

static void test_config(void)
{
        struct modbus_config c;
        struct core_error err = { 0 };
        const char *bad_listen[] = { "localhost:1502", "127.0.0.1", "127.0.0.1:", ":1502",
                                     "127.0.0.1:65536", "127.0.0.1:-1", "127.0.0.1:+5",
                                     "127.0.0.1:15x", "[::1:1502", "[]:1502", "::1:1502",
                                     "300.0.0.1:1502", "[127.0.0.1]:1502" };

        modbus_config_init(&c);
        CHECK(strcmp(c.listen, "127.0.0.1:1502") == 0);
        CHECK_EQ(c.max_clients, 8);
        CHECK_EQ(modbus_config_check(&c, &err), 0);
        snprintf(c.listen, sizeof(c.listen), "[::1]:0");
        CHECK_EQ(modbus_config_check(&c, &err), 0);
        snprintf(c.listen, sizeof(c.listen), "0.0.0.0:65535");
        CHECK_EQ(modbus_config_check(&c, &err), 0);
        for (size_t i = 0; i < sizeof(bad_listen) / sizeof(bad_listen[0]); i++) {
                snprintf(c.listen, sizeof(c.listen), "%s", bad_listen[i]);
                expect_config_error(&c, "modbus_listen");
        }
        memset(c.listen, 'x', sizeof(c.listen)); /* not terminated */
        expect_config_error(&c, "modbus_listen");
        c.max_clients = 0;
        expect_config_error(&c, "modbus_max_clients");
        c.max_clients = MODBUS_MAX_CLIENTS_LIMIT + 1;
        expect_config_error(&c, "modbus_max_clients");
        c.frame_timeout_ms = 10;
        expect_config_error(&c, "modbus_frame_timeout_ms");
        c.idle_timeout_ms = c.frame_timeout_ms - 1;
        expect_config_error(&c, "modbus_idle_timeout_ms");
        c.unit_id = 0;
        expect_config_error(&c, "modbus_unit_id");
        c.unit_id = 248;
        expect_config_error(&c, "modbus_unit_id");
        c.max_clients_per_peer = 0;
        expect_config_error(&c, "modbus_max_clients_per_peer");
        c.max_requests_per_s = 0;
        expect_config_error(&c, "modbus_max_requests_per_s");
        c.max_requests_per_s = MODBUS_MAX_REQUESTS_PER_S_LIMIT + 1;
        expect_config_error(&c, "modbus_max_requests_per_s");
        CHECK(modbus_listen_equal("127.0.0.1:1502", "127.0.0.1:01502"));
        CHECK(!modbus_listen_equal("127.0.0.1:1502", "127.0.0.1:1503"));
        CHECK(!modbus_listen_equal("garbage", "garbage"));
}

int main(void)
{
        test_framing();
        test_validate();
        test_random();
        test_registers();
        test_bucket();
        test_config();
        return check_report();
}
