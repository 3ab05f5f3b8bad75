#!/usr/bin/env python3
"""Issue 19, slow suite: a real Prometheus server (Debian prometheus)
scrapes brdfd's metrics endpoint on loopback; the test waits until the
target is "up" and then queries brdfd_build_info and
brdfd_render_seconds_count through Prometheus' HTTP API, so the endpoint
is read by the scraper it is meant for, not only linted.

usage: test_prometheus.py --brdfd P --brdfctl P --prometheus P --scene S"""
import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request


def free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def get_json(url):
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return json.loads(r.read())
    except (OSError, ValueError):
        return None


def main():
    p = argparse.ArgumentParser()
    for a in ('--brdfd', '--brdfctl', '--prometheus', '--scene'):
        p.add_argument(a, required=True)
    args = p.parse_args()
    tmp = tempfile.mkdtemp(prefix='brdfd-prom-')
    sock = os.path.join(tmp, 'brdfd.sock')
    mport, pport = free_port(), free_port()
    conf = os.path.join(tmp, 'brdfd.conf')
    with open(conf, 'w') as f:
        f.write(f'metrics_enabled = true\nmetrics_listen = 127.0.0.1:{mport}\n')
    with open(os.path.join(tmp, 'prometheus.yml'), 'w') as f:
        f.write('global:\n  scrape_interval: 1s\n  scrape_timeout: 1s\n'
                'scrape_configs:\n  - job_name: brdfd\n    static_configs:\n'
                f'      - targets: ["127.0.0.1:{mport}"]\n')
    dlog = open(os.path.join(tmp, 'brdfd.log'), 'wb')
    plog = open(os.path.join(tmp, 'prometheus.log'), 'wb')
    d = subprocess.Popen([args.brdfd, '--config', conf, '--socket', sock], stdout=dlog,
                         stderr=subprocess.STDOUT)
    prom = subprocess.Popen([args.prometheus, '--config.file', os.path.join(tmp, 'prometheus.yml'),
                             '--storage.tsdb.path', os.path.join(tmp, 'tsdb'),
                             f'--web.listen-address=127.0.0.1:{pport}'],
                            stdout=plog, stderr=subprocess.STDOUT)
    failures = []
    try:
        for _ in range(300):
            if os.path.exists(sock):
                break
            time.sleep(0.2)
        r = subprocess.run([args.brdfctl, '--socket', sock, '--no-progress', 'render', args.scene,
                            '--out', os.path.join(tmp, 'a.exr')], capture_output=True, timeout=300)
        if r.returncode != 0:
            failures.append(f'render: {r.returncode} {r.stderr!r}')
        api = f'http://127.0.0.1:{pport}/api/v1'
        up = count = None
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            t = get_json(api + '/targets')
            if t and t.get('data', {}).get('activeTargets'):
                up = t['data']['activeTargets'][0]
            q = get_json(api + '/query?' + urllib.parse.urlencode({'query': 'brdfd_render_seconds_count'}))
            res = q.get('data', {}).get('result') if q else None
            if up and up.get('health') == 'up' and res:
                count = float(res[0]['value'][1])
                if count >= 1:
                    break
            time.sleep(1)
        print('target:', up)
        if not up or up.get('health') != 'up':
            failures.append(f'Prometheus target not up: {up}')
        if count is None or count < 1:
            failures.append(f'brdfd_render_seconds_count through Prometheus: {count}')
        q = get_json(api + '/query?' + urllib.parse.urlencode({'query': 'brdfd_build_info'}))
        res = q.get('data', {}).get('result') if q else []
        if not res or 'version' not in res[0].get('metric', {}):
            failures.append(f'brdfd_build_info through Prometheus: {res}')
        # Requests by kind, as a dashboard asks for them: the render is one.
        q = get_json(api + '/query?' + urllib.parse.urlencode(
            {'query': 'sum by (kind) (brdfd_requests_total{result="ok"})'}))
        res = q.get('data', {}).get('result') if q else []
        by_kind = {r['metric'].get('kind'): float(r['value'][1]) for r in res or []}
        if by_kind.get('render') != 1 or by_kind.get('upload') != 1 or len(by_kind) != 9:
            failures.append(f'requests by kind through Prometheus: {by_kind}')
    finally:
        prom.terminate()
        prom.wait(60)
        d.terminate()
        rc = d.wait(120)
        if rc != 0:
            failures.append(f'daemon exit {rc}')
        dlog.close()
        plog.close()
    for f in failures:
        print('FAIL:', f)
    if failures:
        print(open(os.path.join(tmp, 'prometheus.log')).read()[-3000:])
    print(f'{len(failures)} failure(s)')
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
