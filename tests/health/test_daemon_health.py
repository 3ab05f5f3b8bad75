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
  the first connection, which the daemon then serves;
- Modbus cannot be starved (#12.4): 50 idle connections and a read flood
  while mbpoll is answered every time, and the flood is held to the
  configured rate;
- a stalled event loop (#12.13): the main thread alone is stopped with
  ptrace (SIGSTOP would stop the Modbus thread too); loop_age_s counts up
  and status reads degraded, both return to normal after;
- SIGHUP applies the modbus_* keys (#12.9): rebind, stop, start, new
  limits, and a refused reload naming modbus_listen; READY=1 after a
  reload carries the detailed STATUS= line (#12.13);
- a Modbus port in use fails the start (#12.10);
- a drain (#12.11, #12.14): brdfctl health answers "draining" (exit 5),
  the status register reads 3, work is refused, and STOPPING=1 extends
  systemd's stop time-out to drain_grace_ms + 7 s.

usage: test_daemon_health.py --brdfd P --mbpoll P [--brdfctl P]
                             [--socket-activate P] [--scene SCENE.json]
Parts whose tool is not given are skipped and say so; exit 77 (meson's
"skipped") only when nothing could be tested.
"""
import argparse
import ctypes
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

FAILURES = []
NREGS = 34  # MODBUS_REG_COUNT, the whole map (proto/MODBUS.md, map version 3)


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
        if not self.log.closed:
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
    check(any(l.startswith('STATUS=serving: ') and 'clients' in l for l in ready[1].split('\n')),
          f'READY carries STATUS=serving with the detail: {ready[1]!r}')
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
    rc, vals, text = mbpoll_read(args.mbpoll, port, 1, NREGS)
    check(rc == 0 and len(vals) == NREGS, f'mbpoll read {NREGS} registers: {text}')
    if rc != 0 or len(vals) != NREGS:
        return
    if m:
        major, minor, patch, proto = map(int, m.groups())
        check(vals[22] == proto, f'protocol version register {vals[22]} == {proto}')
        check((vals[23], vals[24], vals[25]) == (major, minor, patch),
              f'version registers {vals[23]}.{vals[24]}.{vals[25]} == brdfd --version')
    check(vals[26] == 3, f'map version {vals[26]}')
    check(vals.get(28) == 0, f'loop age {vals.get(28)} s on an idle daemon')
    check(vals[27] >= 1, f'modbus clients {vals[27]} counts the reader')
    if not args.brdfctl:
        print('skip: registers vs Stats (no brdfctl)')
        return
    s1 = stats(args.brdfctl, sock)
    rc, vals, text = mbpoll_read(args.mbpoll, port, 1, NREGS)
    s2 = stats(args.brdfctl, sock)
    if not (s1 and s2 and rc == 0 and len(vals) == NREGS):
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
    between('upload_bytes', (u32(vals, 29) << 32) | u32(vals, 31), mod=1 << 64)
    between('peers_refused', u32(vals, 33))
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


MODBUS_RATE = 20  # modbus_max_requests_per_s, the default
READ_ALL = bytes([0, 0, 0, 0, 0, 6, 1, 4, 0, 0, 0, NREGS])  # 0x04, all registers


class Flooder(threading.Thread):
    """Reads the whole map as fast as the server answers, one request in
    flight, reconnecting when the server closes the connection."""

    def __init__(self, port, stop):
        super().__init__(daemon=True)
        self.port, self.stop, self.replies, self.reconnects = port, stop, 0, 0

    def run(self):
        while not self.stop.is_set():
            try:
                with socket.create_connection(('127.0.0.1', self.port), timeout=5) as c:
                    while not self.stop.is_set():
                        c.sendall(READ_ALL)
                        got = b''
                        while len(got) < 9 + 2 * NREGS:
                            b = c.recv(4096)
                            if not b:
                                raise ConnectionResetError
                            got += b
                        self.replies += 1
            except OSError:
                self.reconnects += 1
                time.sleep(0.01)


def proc_cpu_s(pid):
    """utime + stime of pid (all threads), seconds."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def test_modbus_flood(args, d, port):
    """#12.4: 50 idle connections and a read flood; the poller still gets
    its registers every time, and the flood gets no more than the rate."""
    stop = threading.Event()
    flood = [Flooder(port, stop) for _ in range(3)]
    for f in flood:
        f.start()
    time.sleep(0.5)
    idle = []
    for _ in range(50):
        try:
            idle.append(socket.create_connection(('127.0.0.1', port), timeout=5))
        except OSError as e:
            check(False, f'idle connection refused: {e}')
    time.sleep(0.5)
    t0, r0, c0 = time.monotonic(), sum(f.replies for f in flood), proc_cpu_s(d.proc.pid)
    ok = 0
    for i in range(5):
        rc, vals, text = mbpoll_read(args.mbpoll, port, 1, NREGS, timeout_s='3')
        ok += rc == 0 and vals.get(1) == 1 and vals.get(26) == 3
        check(rc == 0 and vals.get(1) == 1, f'poll {i} answered beside 50 idle connections and a flood: {text}')
        time.sleep(0.3)
    time.sleep(max(0.0, 4.0 - (time.monotonic() - t0)))
    secs = time.monotonic() - t0
    replies = sum(f.replies for f in flood) - r0
    cpu = proc_cpu_s(d.proc.pid) - c0
    stop.set()
    for f in flood:
        f.join(10)
    closed = 0
    for c in idle:
        c.setblocking(False)
        try:
            closed += c.recv(1) == b''
        except BlockingIOError:
            pass
        except OSError:
            closed += 1
        c.close()
    # The bound: modbus_max_clients (4 here) x the rate, plus the global
    # bucket's burst and one token per reconnect. A slow machine only makes
    # the count smaller; an unthrottled flood does thousands a second.
    limit = 4 * MODBUS_RATE * secs * 1.1 + 4 * MODBUS_RATE + sum(f.reconnects for f in flood)
    print(f'flood: {replies} replies in {secs:.1f} s ({replies / secs:.0f}/s, bound {limit:.0f}), '
          f'{sum(f.reconnects for f in flood)} reconnects; daemon CPU {cpu:.2f} s; '
          f'{closed}/50 idle connections closed by the server; {ok}/5 polls saw status 1 and map version 3')
    check(replies > 0, 'the flood was answered at all')
    check(replies <= limit, f'flood held to the rate: {replies} replies in {secs:.1f} s > {limit:.0f}')
    check(closed >= 46, f'idle connections made room: {closed} of 50 closed (4 slots)')


PTRACE_SEIZE, PTRACE_INTERRUPT, PTRACE_DETACH = 0x4206, 0x4207, 17
WALL = 0x40000000


def test_loop_stall(args, d, port):
    """#12.13: stops the event loop's thread alone (ptrace; SIGSTOP would stop
    the Modbus thread too) and reads the registers meanwhile."""
    for _ in range(3):
        rc, vals, text = mbpoll_read(args.mbpoll, port, 1, NREGS)
        check(rc == 0 and vals.get(28) == 0 and vals.get(1) == 1, f'idle loop: age 0, serving: {text}')
        time.sleep(0.4)
    exe = os.readlink(f'/proc/{d.proc.pid}/exe')
    if 'memcheck' in exe or 'valgrind' in exe:
        # Valgrind runs one thread at a time under its own lock: stopping
        # the loop thread could stop the Modbus thread with it.
        print(f'skip: loop stall under valgrind ({exe})')
        return
    libc = ctypes.CDLL(None, use_errno=True)
    libc.ptrace.argtypes = [ctypes.c_long, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
    tid = d.proc.pid  # the main thread runs the event loop
    if libc.ptrace(PTRACE_SEIZE, tid, None, None) != 0:
        print(f'skip: loop stall (ptrace: {os.strerror(ctypes.get_errno())})')
        return
    try:
        check(libc.ptrace(PTRACE_INTERRUPT, tid, None, None) == 0, 'PTRACE_INTERRUPT')
        os.waitpid(tid, WALL)
        t0 = time.monotonic()
        time.sleep(3.2)
        rc, vals, text = mbpoll_read(args.mbpoll, port, 1, NREGS, timeout_s='3')
        check(rc == 0 and 3 <= vals.get(28, -1) <= time.monotonic() - t0 + 1,
              f'loop stalled 3 s: age register counts ({text})')
        check(vals.get(1) == 1, f'below 5 s the status still reads serving: {vals.get(1)}')
        time.sleep(max(0.0, 6.2 - (time.monotonic() - t0)))
        rc, vals, text = mbpoll_read(args.mbpoll, port, 1, NREGS, timeout_s='3')
        check(rc == 0 and vals.get(28, -1) >= 6 and vals.get(1) == 2,
              f'loop stalled 6 s: age >= 6 and status 2 (degraded): {text}')
    finally:
        libc.ptrace(PTRACE_DETACH, tid, None, None)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        rc, vals, text = mbpoll_read(args.mbpoll, port, 1, NREGS)
        if rc == 0 and vals.get(28) == 0 and vals.get(1) == 1:
            break
        time.sleep(0.2)
    check(rc == 0 and vals.get(28) == 0 and vals.get(1) == 1, f'after the stall: age 0, serving: {text}')


def reload_and_wait(d, notify, timeout=60):
    notify.drain()
    d.proc.send_signal(signal.SIGHUP)
    check(notify.wait_for('RELOADING=1', timeout) is not None, 'RELOADING=1 on SIGHUP')
    ready = notify.wait_for('READY=1', timeout)
    check(ready is not None, 'READY=1 after the reload')
    return ready[1] if ready else ''


def modbus_answers(args, port):
    rc, vals, _ = mbpoll_read(args.mbpoll, port, 1, 1, timeout_s='2')
    return rc == 0 and 1 in vals


def test_modbus_reload(args):
    """#12.9 (modbus_* keys on SIGHUP) and #12.13 (STATUS= after a reload)."""
    tmp = tempfile.mkdtemp(prefix='brdfd-reload-')
    notify = Notify(os.path.join(tmp, 'notify'))
    sock = os.path.join(tmp, 'brdfd.sock')
    conf = os.path.join(tmp, 'brdfd.conf')
    pa, pb = free_port(), free_port()

    def write(text):
        with open(conf, 'w') as f:
            f.write(text)

    write(f'modbus_enabled = true\nmodbus_listen = 127.0.0.1:{pa}\n')
    d = Daemon([args.brdfd, '--config', conf, '--socket', sock],
               base_env(notify.path, 0), os.path.join(tmp, 'reload.log'))
    busy = socket.socket()
    try:
        if not check(notify.wait_for('READY=1', 90) is not None and wait_modbus(args.mbpoll, pa, 20),
                     'reload daemon serves Modbus on the first port'):
            return
        # A new address: bound, the old one closed.
        write(f'modbus_enabled = true\nmodbus_listen = 127.0.0.1:{pb}\n')
        ready = reload_and_wait(d, notify)
        check(any(l.startswith('STATUS=serving: ') and 'clients' in l for l in ready.split('\n')),
              f'READY after SIGHUP carries the detailed STATUS=: {ready!r}')
        msgs = notify.collect(2.5)
        statuses = [l for _, m in msgs for l in m.split('\n') if l.startswith('STATUS=')]
        check(all('clients' in l for l in statuses), f'no STATUS= without detail after the reload: {statuses}')
        check(modbus_answers(args, pb), 'modbus_listen change on reload: new port answers')
        check(not modbus_answers(args, pa), 'modbus_listen change on reload: old port closed')
        # New limits on the same address: two held connections and the
        # reader count 3 with the default limit, 1 with modbus_max_clients = 1.
        held = [socket.create_connection(('127.0.0.1', pb)) for _ in range(2)]
        time.sleep(0.3)
        rc, vals, text = mbpoll_read(args.mbpoll, pb, 27, 1)
        check(rc == 0 and vals.get(27) == 3, f'3 Modbus clients before the limit change: {text}')
        write(f'modbus_enabled = true\nmodbus_listen = 127.0.0.1:{pb}\nmodbus_max_clients = 1\n')
        reload_and_wait(d, notify)
        rc, vals, text = mbpoll_read(args.mbpoll, pb, 27, 1)
        check(rc == 0 and vals.get(27) == 1, f'modbus_max_clients = 1 applied on reload: {text}')
        for h in held:
            h.close()
        # Disabled: stops; enabled: starts again.
        write(f'modbus_enabled = false\nmodbus_listen = 127.0.0.1:{pb}\n')
        reload_and_wait(d, notify)
        check(not modbus_answers(args, pb), 'modbus_enabled = false on reload stops Modbus')
        write(f'modbus_enabled = true\nmodbus_listen = 127.0.0.1:{pb}\n')
        reload_and_wait(d, notify)
        check(wait_modbus(args.mbpoll, pb, 10), 'modbus_enabled = true on reload starts Modbus')
        # An address in use: the reload is refused naming the key, the old
        # address keeps serving, STATUS= says why.
        busy.bind(('127.0.0.1', 0))
        busy.listen(1)
        pc = busy.getsockname()[1]
        write(f'modbus_enabled = true\nmodbus_listen = 127.0.0.1:{pc}\nmax_spp = 77\n')
        ready = reload_and_wait(d, notify)
        check('modbus_listen' in ready and 'reload failed' in ready,
              f'STATUS= names modbus_listen after a refused reload: {ready!r}')
        check(modbus_answers(args, pb), 'refused reload: the old Modbus port still answers')
        check(re.search(r'reload: modbus_listen: 127\.0\.0\.1:%d: .*keeping the current configuration' % pc,
                        d.output()) is not None, 'the log names modbus_listen and the address')
        if args.brdfctl:
            rc, out, err = run([args.brdfctl, '--socket', sock, '--json', 'stats'])
            hello = run([args.brdfctl, '--socket', sock, '--json', 'models'])[1]
            check(rc == 0, 'daemon serves after the refused reload')
            check(re.search(r'"max_spp":\s*77\b', hello) is None,
                  f'refused reload kept the whole old configuration: {hello[:300]!r}')
    finally:
        busy.close()
        rc = d.stop()
        check(rc == 0, f'reload daemon exit status {rc}')
        if FAILURES:
            print(d.output())
        notify.close()


def test_modbus_port_in_use(args):
    """#12.10: an enabled Modbus server that cannot bind fails the start."""
    tmp = tempfile.mkdtemp(prefix='brdfd-inuse-')
    notify = Notify(os.path.join(tmp, 'notify'))
    conf = os.path.join(tmp, 'empty.conf')
    open(conf, 'w').close()
    with socket.socket() as busy:
        busy.bind(('127.0.0.1', 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        d = Daemon([args.brdfd, '--config', conf, '--socket', os.path.join(tmp, 's.sock'),
                    '--set', 'modbus_enabled=true', '--set', f'modbus_listen=127.0.0.1:{port}'],
                   base_env(notify.path, 0), os.path.join(tmp, 'inuse.log'))
        try:
            rc = d.proc.wait(120)
        except subprocess.TimeoutExpired:
            rc = None
        out = d.output()
        d.stop()
    check(rc is not None and rc != 0, f'start fails when the Modbus port is in use: exit {rc}')
    check(f'modbus_listen: 127.0.0.1:{port}: Address already in use' in out,
          f'the log names modbus_listen and the reason: {out[-400:]!r}')
    check(notify.wait_for('READY=1', 0.5) is None, 'no READY=1 without the Modbus server')
    notify.close()
    rc, out, err = run([args.brdfd, '--config', conf, '--set', 'modbus_listen=garbage', '--print-config'])
    check(rc != 0 and 'modbus_listen' in err, f'modbus_listen=garbage refused by --print-config: {rc} {err!r}')


def test_drain(args):
    """#12.11 and #12.14: health during a drain, and the stop time-out."""
    if not (args.brdfctl and args.scene):
        print('skip: drain (needs --brdfctl and --scene)')
        return
    tmp = tempfile.mkdtemp(prefix='brdfd-drain-')
    notify = Notify(os.path.join(tmp, 'notify'))
    sock = os.path.join(tmp, 'brdfd.sock')
    conf = os.path.join(tmp, 'empty.conf')
    open(conf, 'w').close()
    port = free_port()
    grace = 120000  # longer than the unit's TimeoutStopSec=60s
    d = Daemon([args.brdfd, '--config', conf, '--socket', sock, '--set', 'workers=1',
                '--set', 'render_threads=1', '--set', f'drain_grace_ms={grace}',
                '--set', 'modbus_enabled=true', '--set', f'modbus_listen=127.0.0.1:{port}'],
               base_env(notify.path, 0), os.path.join(tmp, 'drain.log'))
    render = None
    try:
        if not check(notify.wait_for('READY=1', 90) is not None, 'drain daemon started'):
            return
        # The scene is uploaded first: an upload's scene build is a job on
        # the worker too (active_renders counts it), and under memcheck a
        # drain started during that build saw the render request refused
        # and the daemon exit before the checks below (CI, stop 23).
        rc, out, err = run([args.brdfctl, '--socket', sock, 'upload', args.scene], timeout=120)
        if not check(rc == 0, f'drain scene uploaded: {rc} {err!r}'):
            return
        # A render that runs far longer than this test: the drain waits for it.
        render = subprocess.Popen([args.brdfctl, '--socket', sock, '--no-progress', 'render', args.scene,
                                   '--size', '2048x2048', '--spp', '4096', '--out', os.path.join(tmp, 'x.exr')],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            st = stats(args.brdfctl, sock)
            if st and st.get('active_renders', 0) >= 1:
                break
            time.sleep(0.2)
        notify.drain()
        d.proc.send_signal(signal.SIGTERM)
        stopping = notify.wait_for('STOPPING=1', 60)
        check(stopping is not None, 'STOPPING=1 on SIGTERM')
        want = (grace + 7000) * 1000
        check(stopping is not None and f'EXTEND_TIMEOUT_USEC={want}' in stopping[1].split('\n'),
              f'STOPPING=1 extends the stop time-out to drain_grace_ms + 7 s: {stopping and stopping[1]!r}')
        rc, out, err = run([args.brdfctl, '--socket', sock, '--json', 'health'], timeout=30)
        check(rc == 5 and json.loads(out or '{}').get('status') == 'draining',
              f'brdfctl health while draining: exit {rc} (want 5), {out!r} {err!r}')
        rc, out, err = run([args.brdfctl, '--socket', sock, 'health'], timeout=30)
        check(rc == 5 and 'draining' in out + err, f'brdfctl health (text) while draining: {rc} {out!r}')
        rc, vals, text = mbpoll_read(args.mbpoll, port, 1, 1)
        check(rc == 0 and vals.get(1) == 3, f'status register 3 (draining): {text}')
        rc, out, err = run([args.brdfctl, '--socket', sock, '--no-progress', 'render', args.scene,
                            '--out', os.path.join(tmp, 'y.exr')], timeout=60)
        check(rc != 0 and 'shutting down' in err, f'a new render while draining is refused: {rc} {err!r}')
        check(d.proc.poll() is None and render.poll() is None, 'still draining: the render runs on')
    finally:
        d.proc.send_signal(signal.SIGTERM)  # the second signal ends the grace period
        rc = d.stop(120)
        check(rc == 0, f'drain daemon exit status {rc}')
        if render:
            try:
                render.wait(60)
            except subprocess.TimeoutExpired:
                render.kill()
        check(not os.path.exists(sock), 'socket removed after the drain')
        if FAILURES:
            print(d.output())
        notify.close()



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
        test_loop_stall(args, d, port)
        test_modbus_flood(args, d, port)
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
    test_modbus_reload(args)
    test_modbus_port_in_use(args)
    test_drain(args)
    if args.socket_activate:
        test_socket_activation(args)
    else:
        print('skip: socket activation (no systemd-socket-activate)')
    print(f'{len(FAILURES)} failure(s)')
    return 1 if FAILURES else 0


if __name__ == '__main__':
    sys.exit(main())
