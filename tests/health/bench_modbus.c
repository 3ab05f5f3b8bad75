/* Benchmark (not a test): round trips of "read all input registers"
 * (function 0x04, MODBUS_REG_COUNT registers) over one loopback connection
 * to the Modbus status server, then the same with stalled clients (silent
 * ones and half frames) holding every other slot. Prints microseconds per
 * read: the time from sending a request to its whole reply. Requests are
 * paced under the server's per-connection rate limit
 * (modbus_max_requests_per_s, here at its ceiling of 1000/s), so the
 * figure is the round trip, not the limit.
 *
 * run: meson test -C BUILD --benchmark health-modbus-bench -v
 *  or: BUILD/tests/health/bench_modbus [READS] */
#include "modbus.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#define SLOTS 8

static int connect_to(uint16_t port)
{
        struct sockaddr_in a = { .sin_family = AF_INET, .sin_port = htons(port) };
        int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0), one = 1;

        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        if (fd < 0 || connect(fd, (struct sockaddr *)&a, sizeof(a)) < 0) {
                perror("connect");
                exit(1);
        }
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
        return fd;
}

/* Mean microseconds per round trip, or -1 on a protocol error. */
static double run_reads(int fd, int n)
{
        const uint64_t pace = 1000000u / MODBUS_MAX_REQUESTS_PER_S_LIMIT + 100;
        uint64_t busy = 0;
        uint8_t q[12] = { 0, 0, 0, 0, 0, 6, 1, 0x04, 0, 0, 0, MODBUS_REG_COUNT };
        const size_t reply = 9 + 2 * MODBUS_REG_COUNT;
        uint8_t r[MODBUS_TCP_ADU_MAX];

        for (int i = 0; i < n; i++) {
                uint64_t t0 = stats_now_usec(), dt;
                size_t got = 0;

                q[0] = (uint8_t)(i >> 8);
                q[1] = (uint8_t)i;
                if (send(fd, q, sizeof(q), MSG_NOSIGNAL) != (ssize_t)sizeof(q))
                        return -1;
                while (got < reply) {
                        ssize_t k = recv(fd, r + got, reply - got, 0);
                        if (k <= 0)
                                return -1;
                        got += (size_t)k;
                }
                if (r[7] != 0x04 || r[0] != q[0] || r[1] != q[1])
                        return -1;
                dt = stats_now_usec() - t0;
                busy += dt;
                if (dt < pace)
                        usleep((useconds_t)(pace - dt));
        }
        return (double)busy / n;
}

int main(int argc, char **argv)
{
        int n = argc > 1 ? atoi(argv[1]) : 2000, fd, stalled[SLOTS - 1];
        struct brdfd_stats stats;
        struct modbus_config cfg;
        struct modbus_server *srv;
        struct core_error err = { 0 };
        double us;

        if (n < 1)
                n = 1;
        stats_init(&stats);
        modbus_config_init(&cfg);
        snprintf(cfg.listen, sizeof(cfg.listen), "127.0.0.1:0");
        cfg.max_clients = SLOTS;
        cfg.max_requests_per_s = MODBUS_MAX_REQUESTS_PER_S_LIMIT;
        cfg.max_clients_per_peer = SLOTS; /* all on loopback: none evicts the reader */
        if (modbus_server_start(&cfg, &stats, &srv, &err) < 0) {
                fprintf(stderr, "modbus_server_start: %s\n", err.msg);
                return 1;
        }
        fd = connect_to(modbus_server_port(srv));
        for (int round = 0; round < 3; round++) {
                us = run_reads(fd, n);
                if (us < 0)
                        return 1;
                printf("alone:           %d reads of %d registers: %.1f us/round trip\n", n,
                       MODBUS_REG_COUNT, us);
        }
        for (int i = 0; i < SLOTS - 1; i++) {
                stalled[i] = connect_to(modbus_server_port(srv));
                if (i % 2 && send(stalled[i], "\0\1\0\0\0", 5, MSG_NOSIGNAL) != 5)
                        return 1;
        }
        for (int round = 0; round < 3; round++) {
                us = run_reads(fd, n);
                if (us < 0)
                        return 1;
                printf("%d stalled peers: %d reads of %d registers: %.1f us/round trip\n",
                       SLOTS - 1, n, MODBUS_REG_COUNT, us);
        }
        for (int i = 0; i < SLOTS - 1; i++)
                close(stalled[i]);
        close(fd);
        modbus_server_stop(srv);
        return 0;
}
