#!/usr/bin/env python3
"""Issue 17 benchmark: the same 24-job batch rendered by the local
`brdfctl batch -j 2` (one brdfd, 2 workers) and by `brdfctl batch --slurm
--wait` on a real single-node Slurm cluster started here (2 CPUs, the
array's tasks each with a private brdfd), and the per-task start-up
(brdfd start to its first Hello; the first upload of each scene) from the
shard journals. Prints the figures; writes nothing outside a temporary
folder. docs/batch.md records its output.

usage: bench/slurm/bench_slurm.py [--build DIR] [--shards N] [--repeat R] [--scale S]
  (default build dir: build-rel, else build; a release build measures the
  renderer rather than the sanitizers)"""
import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

here = os.path.dirname(os.path.abspath(__file__))
src = os.path.dirname(os.path.dirname(here))
sys.path.insert(0, os.path.join(src, 'tests', 'slurm'))
import slurmcluster  # noqa: E402
import test_slurm  # noqa: E402  (the same scenes and job list as the test)


def run(argv, env, cwd, timeout=1800):
    t0 = time.monotonic()
    r = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    return time.monotonic() - t0, r


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--build', default=None)
    ap.add_argument('--shards', type=int, default=2)
    ap.add_argument('--repeat', type=int, default=2)
    ap.add_argument('--scale', type=int, default=4, help='image side and spp factor over the test\'s jobs')
    a = ap.parse_args()
    build = a.build or next((os.path.join(src, d) for d in ('build-rel', 'build')
                             if os.path.exists(os.path.join(src, d, 'client', 'brdfctl'))), None)
    if not build:
        print('no build: meson setup build-rel -Dbuildtype=release && ninja -C build-rel')
        return 2
    build = os.path.abspath(build)
    brdfctl, brdfd = os.path.join(build, 'client', 'brdfctl'), os.path.join(build, 'daemon', 'brdfd')
    if slurmcluster.find_binaries() is None:
        print('Slurm or munge missing (scripts/install-deps.sh --test)')
        return 77
    tmp = tempfile.mkdtemp(prefix='brdfd-bench-slurm-')
    scene_dir = os.path.join(tmp, 'scenes')
    os.makedirs(scene_dir)
    test_slurm.write_scenes(scene_dir, src)
    jobs = test_slurm.job_list(scene_dir, a.scale)
    cluster = slurmcluster.Cluster(os.path.join(tmp, 'cluster'))
    os.makedirs(cluster.tmp)
    env = cluster.env
    daemon = None
    local_t, slurm_t, startups, first_uploads, per_job = [], [], [], [], []
    try:
        sock = os.path.join(tmp, 'local.sock')
        log = open(os.path.join(tmp, 'brdfd.log'), 'wb')
        # The local baseline as users run it: brdfd's defaults, 2 workers.
        daemon = subprocess.Popen([brdfd, '-c', '/dev/null', '--socket', sock, '--workers', '2'],
                                  stdout=log, stderr=subprocess.STDOUT)
        log.close()
        for _ in range(600):
            if subprocess.run([brdfctl, '--socket', sock, 'health'], capture_output=True).returncode == 0:
                break
            time.sleep(0.1)
        cluster.start()
        for rep in range(a.repeat):
            d = os.path.join(tmp, f'local-{rep}')
            os.makedirs(os.path.join(d, 'out'))
            test_slurm.write_jobs(os.path.join(d, 'jobs.jsonl'), jobs)
            t, r = run([brdfctl, '--no-progress', '--socket', sock, '--json', 'batch',
                        os.path.join(d, 'jobs.jsonl'), '-j', '2'], env, tmp)
            assert r.returncode == 0, r.stderr
            local_t.append(t)
            for j in json.loads(r.stdout)['jobs']:
                per_job.append(j['report']['total_usec'] / 1e6)
            d = os.path.join(tmp, f'slurm-{rep}')
            os.makedirs(os.path.join(d, 'out'))
            test_slurm.write_jobs(os.path.join(d, 'jobs.jsonl'), jobs)
            t, r = run([brdfctl, '--no-progress', '--json', 'batch', os.path.join(d, 'jobs.jsonl'), '--slurm',
                        '--wait', '--poll', '1', '--shards', str(a.shards), '--brdfd', brdfd,
                        '--cpus-per-task=1'], env, tmp)
            assert r.returncode == 0, r.stderr
            slurm_t.append(t)
            sub = os.path.join(d, 'jobs.jsonl.slurm', 'sub-1')
            for name in os.listdir(sub):
                if not name.startswith('journal-'):
                    continue
                ev = test_slurm.journal(os.path.join(sub, name))
                startups += [e['startup_usec'] / 1e6 for e in ev if e.get('event') == 'ready']
                seen = set()
                for e in ev:
                    if e.get('event') == 'job' and e.get('upload') and e['scene_id'] not in seen:
                        seen.add(e['scene_id'])
                        first_uploads.append(e['upload']['build_usec'] / 1e6)
    finally:
        if daemon:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(60)
        cluster.stop()
    n = len(jobs)
    lt, st = statistics.median(local_t), statistics.median(slurm_t)
    load = open('/proc/loadavg').read().split()[:3]
    print(f'build: {build}  CPUs: {os.cpu_count()}  load average before/after: {" ".join(load)}')
    px = sum(j['width'] * j['height'] * j['spp'] for j in jobs)
    print(f'jobs: {n} (tests/slurm jobs x{a.scale}: {px / 1e6:.1f} M pixel-samples)  repeats: {a.repeat}  '
          f'Slurm: 1 node, 2 CPUs, {a.shards} shards of 1 CPU each')
    print(f'local  batch -j 2            : {lt:6.2f} s  ({n / lt:5.2f} jobs/s)   runs: {", ".join(f"{x:.2f}" for x in local_t)}')
    print(f'Slurm  batch --slurm --wait  : {st:6.2f} s  ({n / st:5.2f} jobs/s)   runs: {", ".join(f"{x:.2f}" for x in slurm_t)}')
    print(f'throughput Slurm / local     : {lt / st:5.2f}x')
    print(f'per-task start-up (brdfd to first Hello): median {statistics.median(startups):.3f} s, '
          f'max {max(startups):.3f} s over {len(startups)} tasks')
    print(f'first upload of a scene in a task (daemon build): median {statistics.median(first_uploads):.3f} s')
    print(f'per-job time in the daemon (queue+render+encode): median {statistics.median(per_job) * 1000:.1f} ms')
    print(f'per-job wall time, local: {2 * lt / n:.3f} s per job per connection')
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    sys.exit(main())
