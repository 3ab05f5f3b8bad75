#!/usr/bin/env python3
"""Issue 19, metrics: the real brdfd with metrics_enabled on a loopback
port, scraped over real HTTP.

- the scrape passes `promtool check metrics` (Debian prometheus);
- its values equal brdfctl stats --json read just before and just after
  (counters between the two; the render shows in the histogram);
- hostile clients do not disturb rendering: a request with a 100 kB
  header gets 431 from libmicrohttpd; 100 concurrent scrapes all end
  (answered, or refused past the connection limits) while a render
  beside them completes; 20 connections that send half a request and
  stall are closed by the server while a render completes; the endpoint
  answers afterwards (functional assertions; no timing is asserted);
- unknown paths get 404, POST gets 405;
- SIGHUP moves the endpoint to a new metrics_listen, keeps it on a bad
  one, and stops it with metrics_enabled = false.

usage: test_metrics.py --brdfd P --brdfctl P --promtool P --scene S"""
import argparse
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
import urllib.error
import urllib.request

FAILURES = []


def check(cond, what):
    if not cond:
        FAILURES.append(what)
        print('FAIL:', what, flush=True)
    return cond


def free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def run(argv, timeout=120, stdin=None):
    p = subprocess.run(argv, input=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                       timeout=timeout)
    return p.returncode, p.stdout.decode(errors='replace'), p.stderr.decode(errors='replace')


def scrape(port, path='/metrics', method='GET', timeout=30):
    req = urllib.request.Request(f'http://127.0.0.1:{port}{path}', method=method)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.headers.get('Content-Type', ''), r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, '', ''


def parse(text):
    vals = {}
    for line in text.splitlines():
        if line.startswith('#') or not line.strip():
            continue
        name, value = line.rsplit(' ', 1)
        vals[name] = float(value)
    return vals


def stats(brdfctl, sock):
    rc, out, err = run([brdfctl, '--socket', sock, '--json', 'stats'])
    check(rc == 0, f'brdfctl stats: {rc} {err}')
    return json.loads(out) if rc == 0 else {}


def wait_for(pred, seconds=60):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.2)
    return False


def answers(port):
    try:
        return scrape(port, timeout=5)[0] == 200
    except OSError:
        return False


def reload_checks(d, conf, port):
    """SIGHUP rebinds to a new metrics_listen, refuses a bad one (the
    endpoint stays), and metrics_enabled = false stops it."""
    new = free_port()
    with open(conf, 'w') as f:
        f.write(f'metrics_enabled = true\nmetrics_listen = 127.0.0.1:{new}\n')
    d.send_signal(signal.SIGHUP)
    check(wait_for(lambda: answers(new) and not answers(port)),
          f'reload moved the endpoint from {port} to {new}')
    with open(conf, 'w') as f:
        f.write('metrics_enabled = true\nmetrics_listen = 127.0.0.1:99999\n')
    d.send_signal(signal.SIGHUP)
    time.sleep(2)
    check(answers(new), 'a reload with a bad metrics_listen keeps the endpoint')
    with open(conf, 'w') as f:
        f.write(f'metrics_enabled = false\nmetrics_listen = 127.0.0.1:{new}\n')
    d.send_signal(signal.SIGHUP)
    check(wait_for(lambda: not answers(new)), 'metrics_enabled = false stops the endpoint on reload')


def main():
    p = argparse.ArgumentParser()
    for a in ('--brdfd', '--brdfctl', '--promtool', '--scene'):
        p.add_argument(a, required=True)
    args = p.parse_args()
    tmp = tempfile.mkdtemp(prefix='brdfd-metrics-')
    sock = os.path.join(tmp, 'brdfd.sock')
    conf = os.path.join(tmp, 'empty.conf')
    d = None
    for _ in range(5):
        port = free_port()
        log = open(os.path.join(tmp, 'brdfd.log'), 'wb')
        # In the file, not --set: a reload below changes them.
        with open(conf, 'w') as f:
            f.write(f'metrics_enabled = true\nmetrics_listen = 127.0.0.1:{port}\n')
        d = subprocess.Popen([args.brdfd, '--config', conf, '--socket', sock],
                             stdout=log, stderr=subprocess.STDOUT)
        for _ in range(300):
            if d.poll() is not None:
                break
            try:
                if scrape(port, timeout=5)[0] == 200 and os.path.exists(sock):
                    break
            except OSError:
                pass
            time.sleep(0.2)
        if d.poll() is None:
            break
    if not check(d.poll() is None, 'daemon serving metrics'):
        print(open(os.path.join(tmp, 'brdfd.log')).read())
        return 1
    try:
        out_exr = os.path.join(tmp, 'a.exr')
        rc, _, err = run([args.brdfctl, '--socket', sock, '--no-progress', 'render', args.scene,
                          '--out', out_exr], timeout=300)
        check(rc == 0, f'render: {rc} {err}')

        s1 = stats(args.brdfctl, sock)
        code, ctype, text = scrape(port)
        s2 = stats(args.brdfctl, sock)
        check(code == 200 and ctype.startswith('text/plain; version=0.0.4'), f'scrape {code} {ctype}')
        rc, out, err = run([args.promtool, 'check', 'metrics'], stdin=text.encode())
        check(rc == 0, f'promtool check metrics: {rc} {out} {err}\n{text}')
        v = parse(text)

        def between(metric, key, scale=1):
            lo, hi = s1.get(key, -1) * scale, s2.get(key, -1) * scale
            check(lo <= v.get(metric, -2) <= hi, f'{metric} = {v.get(metric)} within Stats {key} [{lo}, {hi}]')

        kinds = ('hello', 'upload', 'render', 'compare', 'cancel', 'drop', 'stats', 'health', 'other')
        for result, key in (('ok', 'requests_served'), ('error', 'requests_failed')):
            series = [f'brdfd_requests_total{{kind="{k}",result="{result}"}}' for k in kinds]
            check(all(s in v for s in series), f'every kind exported for {result}: {sorted(v)}')
            v[f'sum {result}'] = sum(v.get(s, 0) for s in series)
            between(f'sum {result}', key)
        check(len([k for k in v if k.startswith('brdfd_requests_total')]) == 2 * len(kinds),
              'no other requests_total series')
        # What happened before the scrape, counted by this test: brdfctl
        # render (Hello, an upload, a Health probe behind its Begin, the
        # render) and brdfctl stats (Hello, Stats); nothing failed.
        # (A render silent for --timeout makes brdfctl probe with Health
        # again: possible under memcheck, so Health is at least one.)
        want = {'hello': 2, 'upload': 1, 'render': 1, 'health': 1, 'stats': 1}
        for k in kinds:
            got = v.get(f'brdfd_requests_total{{kind="{k}",result="ok"}}')
            ok = got >= 1 if k == 'health' and got is not None else got == want.get(k, 0)
            check(ok, f'requests_total kind={k} ok = {got}, want {want.get(k, 0)}')
            got = v.get(f'brdfd_requests_total{{kind="{k}",result="error"}}')
            check(got == 0, f'requests_total kind={k} error = {got}, want 0')
        between('brdfd_uptime_seconds', 'uptime_sec')
        for m, k in (('brdfd_cache_bytes', 'cache_bytes'), ('brdfd_cache_scenes', 'cache_scenes'),
                     ('brdfd_queue_depth', 'queue_depth'), ('brdfd_active_renders', 'active_renders'),
                     ('brdfd_upload_bytes', 'upload_bytes')):
            between(m, k)
        # brdfctl stats counts its own connection; the scrape in between has none.
        check(0 <= v.get('brdfd_clients', -1) <= s2.get('clients', 0), 'clients gauge')
        check(v.get('brdfd_render_seconds_count') == s1.get('renders_done') >= 1,
              f'render histogram count {v.get("brdfd_render_seconds_count")} == renders_done {s1.get("renders_done")}')
        check(v.get('brdfd_render_seconds_bucket{le="+Inf"}') == v.get('brdfd_render_seconds_count'),
              '+Inf bucket == count')
        mean = s1.get('mean_render_usec', 0) * s1.get('renders_done', 0) / 1e6
        check(abs(v.get('brdfd_render_seconds_sum', -1) - mean) <= 1e-6 * s1.get('renders_done', 1) + 1e-3,
              f'render seconds sum {v.get("brdfd_render_seconds_sum")} ~ mean x count {mean}')
        check(v.get('brdfd_status') == 1 and v.get('brdfd_peers_refused_total') == 0 and
              v.get('brdfd_loop_age_seconds') == 0, 'status 1, no refused peers, loop age 0')
        check(any(k.startswith('brdfd_build_info{') for k in v), 'build info')

        check(scrape(port, '/nope')[0] == 404, '404 for another path')
        check(scrape(port, method='POST')[0] == 405, '405 for POST')

        # Hostile clients while a render runs.
        with socket.create_connection(('127.0.0.1', port)) as c:
            c.sendall(b'GET /metrics HTTP/1.1\r\nHost: x\r\nX-Big: ' + b'a' * 100000 + b'\r\n\r\n')
            c.settimeout(30)
            try:
                reply = c.recv(100)
            except OSError:
                reply = b''
            check(reply.startswith(b'HTTP/1.1 431'), f'huge header: {reply!r}')
        results = []

        def scraper():
            try:
                results.append(scrape(port, timeout=120)[0])
            except OSError as e:
                results.append(type(e).__name__)

        def render_during(name, what):
            out = os.path.join(tmp, name)
            return subprocess.Popen([args.brdfctl, '--socket', sock, '--no-progress', 'render',
                                     args.scene, '--out', out],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE), out, what

        def render_done(proc, out, what):
            rc = proc.wait(300)
            check(rc == 0 and os.path.getsize(out) > 0,
                  f'a render during {what} completes: {rc} {proc.stderr.read()!r}')

        # 100 concurrent scrapes: past the connection limits MHD refuses at
        # once; none hangs, and the render beside them completes.
        job = render_during('b.exr', '100 concurrent scrapes')
        threads = [threading.Thread(target=scraper) for _ in range(100)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
        render_done(*job)
        ok = sum(1 for r in results if r == 200)
        print(f'100 concurrent scrapes: {ok} answered 200, the rest refused: '
              f'{sorted(set(map(str, results)) - {"200"})}')
        check(len(results) == 100 and ok >= 1, 'every scrape ended, some answered')

        # 20 clients that send half a request and stall: a render beside
        # them completes, and the server closes them (connection timeout).
        slow = []
        for _ in range(20):
            try:
                c = socket.create_connection(('127.0.0.1', port), timeout=60)
                c.sendall(b'GET /metrics HTTP/1.1\r\nHost:')
                slow.append(c)
            except OSError:
                pass  # refused past the connection limit: what the limit is for
        job = render_during('c.exr', '20 stalled HTTP clients')
        render_done(*job)
        closed = 0
        for c in slow:
            try:
                closed += c.recv(1) == b''
            except OSError:
                closed += 1
            c.close()
        check(closed == len(slow) and slow, f'the server closed {closed} of {len(slow)} stalled clients')
        code, _, text = scrape(port)
        check(code == 200 and 'brdfd_render_seconds_count 3' in text,
              f'endpoint answers after the abuse, all three renders counted: {code}')

        reload_checks(d, conf, port)
    finally:
        d.terminate()
        rc = d.wait(120)
        check(rc == 0, f'daemon exit {rc}')
        log.close()
        if FAILURES:
            print(open(os.path.join(tmp, 'brdfd.log')).read()[-4000:])
    print(f'{len(FAILURES)} failure(s)')
    return 1 if FAILURES else 0


if __name__ == '__main__':
    sys.exit(main())
