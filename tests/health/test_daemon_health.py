#!/usr/bin/env python3
"""brdfd's health surface, against the real daemon:

- READY=1, WATCHDOG=1 (at most every WatchdogSec/2, never later than
  WatchdogSec) and STOPPING=1 observed on a NOTIFY_SOCKET this test owns;
- the Modbus registers read with mbpoll agree with the Stats reply
  (brdfctl stats --json, read just before and just after: the registers
  must lie between) and with `brdfd --version`;
- a Modbus write is refused with an exception;
- silent and half-frame Modbus clients held open while the control socket
  (brdfctl health/stats, and a render when a scene is available) and other
  Modbus reads go on;
- socket activation through systemd-socket-activate: nothing runs until
  the first connection, which the daemon then serves.

usage: test_daemon_health.py --brdfd P --mbpoll P [--brdfctl P]
                             [--socket-activate P] [--scene SCENE.json]
Parts whose tool is not given are skipped and say so; exit 77 (meson's
"skipped") only when nothing could be tested.
"""
import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time

FAILURES = []


def check(cond, what):
    if not cond:
        FAILURES.append(what)
        print('FAIL:', what, flush=True)
    return cond


def free_port():
    # Picked by the kernel, released, then given to the daemon: another
    # process could take it in between, which the caller detects and retries.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class Notify:
    """A NOTIFY_SOCKET datagram socket; messages are (monotonic time, text)."""

    def __init__(self, path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.log = []

    def wait_for(self, key, timeout):
        """Next message containing the line key (e.g. "READY=1"), or None."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                return None
            msg = (time.monotonic(), data.decode(errors='replace'))
            self.log.append(msg)
            if key in msg[1].split('\n'):
                return msg

    def drain(self):
        """Drops what is queued: its receive times say nothing."""
        self.sock.settimeout(0)
        try:
            while True:
                self.sock.recv(4096)
        except (BlockingIOError, socket.timeout):
            pass

    def collect(self, seconds):
        """Every message that arrives in the next seconds, timed live."""
        self.drain()
        start = len(self.log)
        self.wait_for('\0never', seconds)
        return self.log[start:]

    def close(self):
        self.sock.close()


class Daemon:
    def __init__(self, argv, env, log_path):
        self.log_path = log_path
        self.log = open(log_path, 'wb')
        self.proc = subprocess.Popen(argv, env=env, stdout=self.log, stderr=subprocess.STDOUT)

    def stop(self, timeout=60):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self.log.close()
        return rc

    def output(self):
        self.log.flush()
        with open(self.log_path, 'rb') as f:
            return f.read().decode(errors='replace')


def run(argv, timeout=60):
    p = subprocess.run(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout)
    return p.returncode, p.stdout.decode(errors='replace'), p.stderr.decode(errors='replace')


def mbpoll_read(mbpoll, port, ref, count, typ='3', timeout_s='5'):
    rc, out, err = run([mbpoll, '-m', 'tcp', '-a', '1', '-t', typ, '-r', str(ref), '-c', str(count),
                        '-o', timeout_s, '-1', '-p', str(port), '127.0.0.1'])
    vals = {int(k): int(v) for k, v in re.findall(r'^\[(\d+)\]:\s+(-?\d+)', out, re.M)}
    return rc, vals, out + err


def wait_modbus(mbpoll, port, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        rc, vals, _ = mbpoll_read(mbpoll, port, 1, 1)
        if rc == 0 and 1 in vals:
            return True
        time.sleep(0.2)
    return False


def base_env(notify_path, watchdog_usec):
    env = dict(os.environ)
    env.pop('LISTEN_FDS', None)
    env.pop('LISTEN_PID', None)
    env.pop('WATCHDOG_PID', None)
    env['NOTIFY_SOCKET'] = notify_path
    env['WATCHDOG_USEC'] = str(watchdog_usec)
    return env


def start_served(args, tmp, notify, watchdog_usec):
    """Starts brdfd on its own socket with Modbus on a free port; retries
    when the port was taken between picking and binding."""
    sock = os.path.join(tmp, 'brdfd.sock')
    conf = os.path.join(tmp, 'empty.conf')
    open(conf, 'w').close()
    for attempt in range(5):
        port = free_port()
        d = Daemon([args.brdfd, '--config', conf, '--socket', sock,
                    '--set', 'modbus_enabled=true', '--set', f'modbus_listen=127.0.0.1:{port}',
                    '--set', 'modbus_max_clients=4'],
                   base_env(notify.path, watchdog_usec), os.path.join(tmp, f'brdfd{attempt}.log'))
        ready = notify.wait_for('READY=1', 90)
        if ready and wait_modbus(args.mbpoll, port, 20):
            return d, sock, port, ready
        print(d.output())
        d.stop()
    return None, None, None, None


def test_notify(notify, ready, watchdog_usec):
    interval = watchdog_usec / 1e6
    check('STATUS=serving' in ready[1].split('\n'), f'READY carries STATUS=serving: {ready[1]!r}')
    msgs = notify.collect(5 * interval / 2 + 0.5)
    times = [t for t, m in msgs if 'WATCHDOG=1' in m.split('\n')]
    gaps = [b - a for a, b in zip(times, times[1:])]
    print(f'watchdog: {len(times)} keepalives, gaps {["%.3f" % g for g in gaps]} s '
          f'(interval {interval:.1f} s)')
    check(len(times) >= 3, f'at least 3 WATCHDOG=1 in {5 * interval / 2:.1f} s, got {len(times)}')
    # Rate limit: interval/2 (minus delivery jitter); deadline: the interval.
    check(all(g >= interval / 2 * 0.8 for g in gaps), f'keepalives at most every interval/2: {gaps}')
    check(all(g < interval for g in gaps), f'keepalives within the watchdog interval: {gaps}')


def stats(brdfctl, sock):
    rc, out, err = run([brdfctl, '--socket', sock, '--json', 'stats'])
    check(rc == 0, f'brdfctl stats exit {rc}: {err}')
    return json.loads(out) if rc == 0 else None


def u32(vals, ref):
    return (vals[ref] << 16) | vals[ref + 1]


def test_registers(args, sock, port):
    rc, out, err = run([args.brdfd, '--version'])
    m = re.search(r'(\d+)\.(\d+)\.(\d+) \(protocol (\d+)\)', out)
    check(rc == 0 and m, f'brdfd --version: {out!r}')
    rc, vals, text = mbpoll_read(args.mbpoll, port, 1, 27)
    check(rc == 0 and len(vals) == 27, f'mbpoll read 27 registers: {text}')
    if rc != 0 or len(vals) != 27:
        return
    if m:
        major, minor, patch, proto = map(int, m.groups())
        check(vals[22] == proto, f'protocol version register {vals[22]} == {proto}')
        check((vals[23], vals[24], vals[25]) == (major, minor, patch),
              f'version registers {vals[23]}.{vals[24]}.{vals[25]} == brdfd --version')
    check(vals[26] == 1, f'map version {vals[26]}')
    check(vals[27] >= 1, f'modbus clients {vals[27]} counts the reader')
    if not args.brdfctl:
        print('skip: registers vs Stats (no brdfctl)')
        return
    s1 = stats(args.brdfctl, sock)
    rc, vals, text = mbpoll_read(args.mbpoll, port, 1, 27)
    s2 = stats(args.brdfctl, sock)
    if not (s1 and s2 and rc == 0 and len(vals) == 27):
        check(False, f'stats/mbpoll sandwich failed: {text}')
        return
    print('stats before:', s1)
    print('registers   :', [vals[k] for k in sorted(vals)])

    def between(name, reg_value, scale=1, mod=1 << 32):
        lo, hi = s1[name] // scale % mod, s2[name] // scale % mod
        check(lo <= reg_value <= hi, f'{name}: register {reg_value} within Stats [{lo}, {hi}]')

    check(vals[1] == 1, f'status register {vals[1]} == 1 (serving)')
    between('uptime_sec', u32(vals, 2))
    between('requests_served', u32(vals, 4))
    between('requests_failed', u32(vals, 6))
    between('queue_depth', vals[8])
    between('active_renders', vals[9])
    check(vals[10] <= max(s1['clients'], s2['clients']), f'clients register {vals[10]}')
    between('cache_bytes', (u32(vals, 11) << 32) | u32(vals, 13), mod=1 << 64)
    between('cache_scenes', vals[15])
    between('last_render_usec', u32(vals, 16), scale=1000)
    between('mean_render_usec', u32(vals, 18), scale=1000)
    between('renders_done', u32(vals, 20))
    if args.scene:
        check(s1['renders_done'] >= 1 and s1['cache_bytes'] > 0 and s1['last_render_usec'] > 0,
              'the render shows in Stats (non-trivial comparison)')
    # The Stats requests themselves count: served must have moved.
    check(s2['requests_served'] > s1['requests_served'], 'Stats requests are counted')
    rc, out, err = run([args.brdfctl, '--socket', sock, '--json', 'health'])
    check(rc == 0 and json.loads(out).get('status') == 'serving',
          f'brdfctl health exit {rc}, {out!r}')


def test_write_refused(args, port):
    rc, out, err = run([args.mbpoll, '-m', 'tcp', '-a', '1', '-t', '4', '-r', '1', '-o', '5', '-1',
                        '-p', str(port), '127.0.0.1', '5'])
    check(rc != 0 and 'Illegal function' in out + err, f'write refused: rc {rc}, {out + err!r}')


def test_stalled_clients(args, sock, port):
    silent = socket.create_connection(('127.0.0.1', port))
    half = socket.create_connection(('127.0.0.1', port))
    half.sendall(b'\x00\x01\x00\x00\x00')  # 5 of a 7-byte MBAP header
    time.sleep(0.2)
    t0 = time.monotonic()
    # mbpoll's own 2 s time-out: a server waiting on either client fails it.
    for _ in range(3):
        rc, vals, text = mbpoll_read(args.mbpoll, port, 1, 27, timeout_s='2')
        check(rc == 0 and vals.get(1) == 1, f'mbpoll answered beside stalled clients: {text}')
    if args.brdfctl:
        rc, out, err = run([args.brdfctl, '--socket', sock, 'health'])
        check(rc == 0, f'brdfctl health beside stalled Modbus clients: {rc} {err}')
        if args.scene:
            out_exr = os.path.join(os.path.dirname(sock), 'render.exr')
            rc, out, err = run([args.brdfctl, '--socket', sock, '--no-progress', 'render',
                                args.scene, '--out', out_exr], timeout=300)
            check(rc == 0 and os.path.getsize(out_exr) > 0,
                  f'render beside stalled Modbus clients: {rc} {err}')
            rc, vals, text = mbpoll_read(args.mbpoll, port, 1, 27)
            check(rc == 0 and u32(vals, 20) >= 1, f'renders_done counts the render: {text}')
        else:
            print('skip: render beside stalled clients (no --scene)')
    print(f'reads beside stalled clients took {time.monotonic() - t0:.2f} s')
    silent.close()
    half.close()


def test_served(args):
    tmp = tempfile.mkdtemp(prefix='brdfd-health-')
    notify = Notify(os.path.join(tmp, 'notify'))
    watchdog_usec = 3000000
    d, sock, port, ready = start_served(args, tmp, notify, watchdog_usec)
    if not check(d is not None, 'daemon started with Modbus enabled'):
        return
    try:
        test_notify(notify, ready, watchdog_usec)
        # The render (if any) first, so the render and cache registers
        # compared with Stats below are not all zero.
        test_stalled_clients(args, sock, port)
        test_registers(args, sock, port)
        test_write_refused(args, port)
    finally:
        d.proc.send_signal(signal.SIGTERM)
        stopping = notify.wait_for('STOPPING=1', 60)
        check(stopping is not None, 'STOPPING=1 on SIGTERM')
        rc = d.stop()
        check(rc == 0, f'daemon exit status {rc} after SIGTERM')
        if FAILURES:
            print(d.output())
        notify.close()


def test_socket_activation(args):
    tmp = tempfile.mkdtemp(prefix='brdfd-activate-')
    notify = Notify(os.path.join(tmp, 'notify'))
    sock = os.path.join(tmp, 'act.sock')
    conf = os.path.join(tmp, 'empty.conf')
    open(conf, 'w').close()
    port = free_port()
    env = base_env(notify.path, 0)
    env.pop('WATCHDOG_USEC')
    d = Daemon([args.socket_activate, '-l', sock, '-E', 'NOTIFY_SOCKET=' + notify.path,
                # Without a value -E passes the activator's own setting on.
                '-E', 'ASAN_OPTIONS', '-E', 'UBSAN_OPTIONS', '-E', 'LSAN_OPTIONS',
                args.brdfd, '--config', conf,
                '--set', 'modbus_enabled=true', '--set', f'modbus_listen=127.0.0.1:{port}'],
               env, os.path.join(tmp, 'activate.log'))
    try:
        deadline = time.monotonic() + 30
        while not os.path.exists(sock) and time.monotonic() < deadline:
            time.sleep(0.05)
        check(os.path.exists(sock), 'systemd-socket-activate created the socket')
        # Nothing serves before the first connection: no READY, no Modbus.
        check(notify.wait_for('READY=1', 1.0) is None, 'no READY=1 before the first connection')
        rc, _, _ = mbpoll_read(args.mbpoll, port, 1, 1, timeout_s='1')
        check(rc != 0, 'no Modbus server before the first connection')
        # The first connection waits in the socket's backlog while the
        # daemon starts, then is served.
        if args.brdfctl:
            rc, out, err = run([args.brdfctl, '--socket', sock, '--json', 'health'], timeout=120)
            check(rc == 0 and json.loads(out).get('status') == 'serving',
                  f'activated daemon answers health: {rc} {out!r} {err}')
        else:
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(sock)
            c.close()
        check(notify.wait_for('READY=1', 90) is not None, 'READY=1 from the activated daemon')
        check(wait_modbus(args.mbpoll, port, 20), 'activated daemon serves Modbus')
    finally:
        rc = d.stop()
        check(rc == 0, f'activated daemon exit status {rc}')
        # The socket belongs to the activator: the daemon leaves it alone.
        check(os.path.exists(sock), 'activated daemon did not remove the passed socket')
        if FAILURES:
            print(d.output())
        notify.close()


def main():
    p = argparse.ArgumentParser()
    p.add_argument('--brdfd', required=True)
    p.add_argument('--mbpoll', required=True)
    p.add_argument('--brdfctl')
    p.add_argument('--socket-activate')
    p.add_argument('--scene')
    args = p.parse_args()
    test_served(args)
    if args.socket_activate:
        test_socket_activation(args)
    else:
        print('skip: socket activation (no systemd-socket-activate)')
    print(f'{len(FAILURES)} failure(s)')
    return 1 if FAILURES else 0


if __name__ == '__main__':
    sys.exit(main())
