#!/usr/bin/env python3
"""Issue 17, slow suite: brdfctl batch --slurm on a real single-node Slurm
cluster (Debian slurm-wlm + munge) that this test starts under its own
temporary directory (tests/slurm/slurmcluster.py).

- 24 render jobs (small images, low spp, two scenes, both integrators)
  over 4 array tasks, each with a private brdfd; every output is a valid
  EXR (exrheader) and equal (idiff) to the local `brdfctl batch` result;
- one running task is cancelled (scancel) mid-run while `--wait` follows
  the array: the merged report counts its jobs not run; the re-submission
  renders exactly the missing jobs and leaves the complete ones untouched
  (same inode and mtime); a third submission submits nothing;
- shards are balanced by cost (pixels x spp x integrator, computed here
  from the scene files independently);
- bad input: sbatch missing, a bad partition (Slurm refuses), an invalid
  job list, sbatch options brdfctl owns: clear messages, documented exit
  codes, nothing submitted and nothing left behind.

Skips (77) only when Slurm's or munge's binaries are absent.
usage: test_slurm.py BRDFCTL BRDFD SOURCE_DIR"""
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import slurmcluster  # noqa: E402

N_JOBS = 24
SHARDS = 4
failures = []


def check(cond, what):
    print(('ok   ' if cond else 'FAIL ') + what, flush=True)
    if not cond:
        failures.append(what)
    return cond


def write_scenes(d, src):
    shutil.copy(os.path.join(src, 'client', 'demo', 'femur.off'), d)
    femur = {"version": 1,
             "materials": [{"name": "bone", "model": "blinn-modified", "n": 48, "kd": [0.55, 0.5, 0.42],
                            "ks": 0.35}],
             "meshes": [{"path": "femur.off", "material": "bone", "center": True, "fit": 1.0}],
             "camera": {"eye": [0, 0.5, 3], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 35,
                        "width": 48, "height": 32},
             "integrator": {"name": "direct", "spp": 4, "seed": 7}}
    sphere = {"version": 1,
              "materials": [{"name": "m", "model": "phong-modified", "n": 32, "kd": 0.5, "ks": 0.3}],
              "spheres": [{"center": [0, 0, 0], "radius": 1, "material": "m"}],
              "camera": {"eye": [0, 0, 4], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 40,
                         "width": 32, "height": 24},
              "integrator": {"name": "path", "spp": 4, "max_depth": 3, "seed": 3}}
    for name, sc in (('femur.json', femur), ('sphere.json', sphere)):
        with open(os.path.join(d, name), 'w') as f:
            json.dump(sc, f)
    return {'femur.json': femur, 'sphere.json': sphere}


def job_list(scene_dir, scale=1):
    """24 jobs of different cost: sizes, spp and integrators vary (scale:
    the image side and spp factor, for the benchmark)."""
    jobs = []
    for i in range(N_JOBS):
        sc = 'femur.json' if i % 2 == 0 else 'sphere.json'
        w, h = (64, 48) if i % 3 == 0 else (48, 32) if sc == 'femur.json' else (32, 24)
        j = {"id": f"j{i:02d}", "scene": os.path.join(scene_dir, sc), "out": f"out/j{i:02d}.exr",
             "spp": (1 + (i % 4) * 3) * scale, "seed": i}
        if i % 3 == 0 or scale != 1:
            j["width"], j["height"] = w * scale, h * scale
        jobs.append(j)
    return jobs


def cost(job, scenes):
    sc = scenes[os.path.basename(job['scene'])]
    w = job.get('width', sc['camera']['width'])
    h = job.get('height', sc['camera']['height'])
    integ = sc['integrator']
    factor = 1 + integ.get('max_depth', 4) if integ['name'] == 'path' else 1
    return w * h * job.get('spp', integ['spp']) * factor


def write_jobs(path, jobs, extra=''):
    with open(path, 'w') as f:
        f.write('# issue 17 test jobs\n')
        for j in jobs:
            f.write(json.dumps(j) + '\n')
        f.write(extra)


def journal(path):
    out = []
    try:
        with open(path) as f:
            for line in f:
                try:
                    out.append(json.loads(line))
                except ValueError:
                    pass
    except OSError:
        pass
    return out


def stat_of(p):
    st = os.stat(p)
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie is gone for our purposes; /proc tells.
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().split(')')[-1].split()[0] != 'Z'
    except OSError:
        return False


def main():
    brdfctl, brdfd, src = (os.path.abspath(a) for a in sys.argv[1:4])
    if slurmcluster.find_binaries() is None:
        print('SKIP: Slurm (slurm-wlm) or munge binaries absent (scripts/install-deps.sh --test)')
        return 77
    exrheader, idiff = shutil.which('exrheader'), shutil.which('idiff')
    if not exrheader or not idiff:
        print('SKIP: exrheader (openexr) or idiff (openimageio-tools) absent')
        return 77
    tmp = tempfile.mkdtemp(prefix='brdfd-slurm-')
    print('temporary directory', tmp, flush=True)
    scene_dir = os.path.join(tmp, 'scenes')
    os.makedirs(scene_dir)
    scenes = write_scenes(scene_dir, src)
    jobs = job_list(scene_dir)
    local_dir, slurm_dir = os.path.join(tmp, 'local'), os.path.join(tmp, 'slurm-run')
    for d in (local_dir, slurm_dir):
        os.makedirs(os.path.join(d, 'out'))
        write_jobs(os.path.join(d, 'jobs.jsonl'), jobs)
    jobs_file = os.path.join(slurm_dir, 'jobs.jsonl')
    run_dir = jobs_file + '.slurm'
    cluster = slurmcluster.Cluster(os.path.join(tmp, 'cluster'))
    os.makedirs(cluster.tmp)
    env = cluster.env
    local_daemon = None
    daemon_pids = set()

    def ctl(*args, timeout=600, e=None):
        return subprocess.run([brdfctl, '--no-progress'] + list(args), env=e or env, cwd=tmp,
                              capture_output=True, text=True, timeout=timeout)

    def slurm_args(*more):
        return ['batch', jobs_file, '--slurm', '--shards', str(SHARDS), '--brdfd', brdfd, '--poll', '1'] + \
            list(more)

    def squeue_ids():
        r = cluster.run('squeue', '-h', '-o', '%i')
        return r.stdout.split()

    try:
        # The reference: the same jobs through the local batch, -j 2.
        sock = os.path.join(tmp, 'local.sock')
        dlog = open(os.path.join(tmp, 'local-brdfd.log'), 'wb')
        local_daemon = subprocess.Popen([brdfd, '-c', '/dev/null', '--socket', sock, '--workers', '2'],
                                        stdout=dlog, stderr=subprocess.STDOUT)
        dlog.close()
        for _ in range(600):
            if ctl('--socket', sock, 'health', timeout=60).returncode == 0:
                break
            time.sleep(0.1)
        r = ctl('--socket', sock, 'batch', os.path.join(local_dir, 'jobs.jsonl'), '-j', '2')
        check(r.returncode == 0, f'local batch of {N_JOBS} jobs: exit {r.returncode} {r.stderr[-500:]}')
        local_daemon.send_signal(signal.SIGTERM)
        local_daemon.wait(120)
        local_daemon = None

        cluster.start()
        print('cluster up', flush=True)

        # --- bad input: nothing submitted, nothing left behind --------------
        bad_file = os.path.join(tmp, 'bad', 'jobs.jsonl')
        os.makedirs(os.path.dirname(bad_file))
        write_jobs(bad_file, jobs[:3],
                   '{"scene": "' + os.path.join(scene_dir, 'femur.json') + '", "out": "x.exr", "colour": 1}\n'
                   '{"scene": "missing.json", "out": "y.exr"}\n'
                   'not json\n')
        r = ctl('batch', bad_file, '--slurm', '--brdfd', brdfd)
        check(r.returncode == 4, f'invalid job list: exit 4 (got {r.returncode})')
        check('jobs.jsonl:5: colour: unknown key' in r.stderr and 'jobs.jsonl:6:' in r.stderr and
              'missing.json' in r.stderr and 'jobs.jsonl:7:' in r.stderr and 'nothing submitted' in r.stderr,
              f'invalid job list: every bad line named: {r.stderr!r}')
        check(not os.path.exists(bad_file + '.slurm'), 'invalid job list: no run folder created')
        check(squeue_ids() == [], 'invalid job list: nothing in the queue')

        e = dict(env, PATH='/nonexistent')
        r = ctl(*slurm_args(), e=e)
        check(r.returncode == 11 and 'sbatch: not found in PATH' in r.stderr,
              f'sbatch missing: exit 11, named: {r.returncode} {r.stderr!r}')
        check(not os.path.exists(run_dir) or os.listdir(run_dir) == [], 'sbatch missing: no submission left')

        r = ctl(*slurm_args('--partition=no-such-partition'))
        check(r.returncode == 11 and 'Invalid partition' in r.stderr and 'nothing was submitted' in r.stderr,
              f'bad partition: exit 11 with sbatch\'s reason: {r.returncode} {r.stderr!r}')
        check(not os.path.exists(run_dir) or os.listdir(run_dir) == [], 'bad partition: no submission left')
        check(squeue_ids() == [], 'bad partition: nothing in the queue')

        r = ctl(*slurm_args('--array=0-1'))
        check(r.returncode == 2 and '--array=0-1' in r.stderr, f'--array refused, exit 2: {r.stderr!r}')
        r = ctl('batch', jobs_file, '--wait')
        check(r.returncode == 2 and 'need --slurm' in r.stderr, f'--wait without --slurm: exit 2: {r.stderr!r}')
        r = ctl('batch', jobs_file, '--slurm', '--shards', '0')
        check(r.returncode == 2 and '--shards' in r.stderr, f'--shards 0: exit 2: {r.stderr!r}')

        # --- the plan: shards balanced by cost ------------------------------
        r = ctl(*slurm_args('--dry-run', '--json'))
        check(r.returncode == 0, f'dry run: exit {r.returncode} {r.stderr!r}')
        plan = json.loads(r.stdout)
        check(not os.path.exists(run_dir) or os.listdir(run_dir) == [], 'dry run: nothing written')
        check('#SBATCH --array=0-3' in plan['script'] and '--slurm-task' in plan['script'],
              'dry run: the script has the array and the task command')
        costs = {i + 2: cost(j, scenes) for i, j in enumerate(jobs)}  # line 1 is a comment
        loads = [sum(costs[ln] for ln in s['lines']) for s in plan['shards']]
        check(len(plan['shards']) == SHARDS and sorted(ln for s in plan['shards'] for ln in s['lines']) ==
              sorted(costs), 'dry run: every job in exactly one of 4 shards')
        check(all(abs(a - s['cost']) < 1e-6 * a for a, s in zip(loads, plan['shards'])),
              f'dry run: shard costs are pixels x spp x integrator: {loads} vs {[s["cost"] for s in plan["shards"]]}')
        total, biggest = sum(costs.values()), max(costs.values())
        check(max(loads) <= total / SHARDS + biggest,
              f'dry run: shards balanced by cost: {loads} (mean {total / SHARDS:.0f}, largest job {biggest})')
        by_count = [sum(costs[ln] for ln in list(costs)[k::SHARDS]) for k in range(SHARDS)]
        check(max(loads) <= max(by_count), f'dry run: no worse than dealing by line count: {loads} vs {by_count}')
        r = ctl(*slurm_args('--dry-run', '-p', 'debug', '--time=10'))
        check(r.returncode == 0 and r.stdout.startswith('#!/bin/bash') and '#SBATCH --array=0-3' in r.stdout,
              'dry run: prints the sbatch script')

        # --- submit, follow, cancel one task mid-run -------------------------
        r = ctl(*slurm_args())
        check(r.returncode == 0 and r.stdout.strip().isdigit(), f'submitted: {r.returncode} {r.stdout!r} {r.stderr!r}')
        jobid = r.stdout.strip()
        follower = subprocess.Popen([brdfctl, '--no-progress', '--json'] + slurm_args('--wait'), env=env, cwd=tmp,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        sub1 = os.path.join(run_dir, 'sub-1')
        shard_lines = {}
        for k in range(SHARDS):
            with open(os.path.join(sub1, f'shard-{k}.jsonl')) as f:
                shard_lines[k] = [json.loads(line)['line'] for line in f]
        cancelled = None
        deadline = time.monotonic() + 400
        while cancelled is None and time.monotonic() < deadline:
            for k in range(SHARDS):
                ev = journal(os.path.join(sub1, f'journal-{k}.jsonl'))
                done = [e for e in ev if e.get('event') == 'job']
                if any(e.get('event') == 'end' for e in ev):
                    continue
                if 1 <= len(done) <= len(shard_lines[k]) - 2:
                    cluster.run('scancel', f'{jobid}_{k}')
                    cancelled = k
                    break
            time.sleep(0.05)
        check(cancelled is not None, f'a task was cancelled mid-run (shard {cancelled})')
        try:
            out, err = follower.communicate(timeout=900)
        except subprocess.TimeoutExpired:
            follower.kill()
            out, err = follower.communicate()
        print(err[-3000:], flush=True)
        check('still queued or running' in err and 'following it' in err,
              'a second submission while the array runs submits nothing and follows it')
        check(follower.returncode == 1, f'--wait after a cancelled task: exit 1 (got {follower.returncode})')
        rep = json.loads(out) if out.strip() else {}
        summ = rep.get('summary', {})
        not_run = [j['line'] for j in rep.get('jobs', []) if j['status'] == 'not-run']
        check(summ.get('total') == N_JOBS and summ.get('failed') == 0 and summ.get('not_run', 0) >= 1 and
              summ.get('ok', 0) + summ.get('not_run', 0) == N_JOBS, f'merged report counts: {summ}')
        check(cancelled is not None and set(not_run) <= set(shard_lines[cancelled]),
              'the jobs not run are the cancelled shard\'s')
        shards = {s['index']: s for s in rep.get('slurm', {}).get('shards', [])}
        check(cancelled in shards and shards[cancelled]['state'] == 'ended-early' and
              shards[cancelled]['slurm_state'] == 'CANCELLED', f'the cancelled shard is reported: {shards.get(cancelled)}')
        check(all(shards[k]['state'] == 'finished' for k in shards if k != cancelled) and len(shards) == SHARDS,
              'the other shards finished')
        check(f'shard {cancelled + 1}/{SHARDS} (job {jobid}_{cancelled}): ended early (CANCELLED)' in err,
              'a progress line names the cancelled shard')
        # A shard that starts and ends between two polls goes from pending to
        # finished (a clean-clone run at 01:58 UTC saw no shard running at
        # all: every one went pending -> finished or stopped); one seen
        # running says "running on NODE" or "running, starting" (no node
        # yet). So: every shard has its lines, and a running line, where
        # there is one, has one of those two forms.
        running = [ln for ln in err.splitlines() if ': running' in ln]
        check(all(f'shard {k + 1}/{SHARDS} (job {jobid}_{k}):' in err for k in range(SHARDS)) and
              all(' running on ' in ln or ' running, starting' in ln for ln in running),
              f'a progress line per shard (running lines: {running})')
        for k in range(SHARDS):
            for e in journal(os.path.join(sub1, f'journal-{k}.jsonl')):
                if e.get('event') == 'start':
                    daemon_pids.add(e['daemon_pid'])
                    check(e['daemon'] == 'private' and e['workers'] == 1,
                          f'shard {k}: a private brdfd with the task\'s CPU count as workers: {e}')
        done_before = {}
        for j in jobs:
            p = os.path.join(slurm_dir, j['out'])
            if os.path.exists(p):
                done_before[p] = stat_of(p)
        check(len(done_before) == N_JOBS - len(not_run), f'{len(done_before)} outputs on disk, report says '
              f'{N_JOBS - len(not_run)}')
        leftovers = [f for f in os.listdir(os.path.join(slurm_dir, 'out')) if not f.endswith('.exr')]
        check(leftovers == [], f'no partial or temporary files after the cancel: {leftovers}')

        # --- re-submission completes the set, renders nothing twice ----------
        r = ctl('--json', *slurm_args('--wait'))
        print(r.stderr[-2000:], flush=True)
        check(r.returncode == 0, f're-submission: exit 0 (got {r.returncode})')
        rep2 = json.loads(r.stdout) if r.stdout.strip() else {}
        s2 = rep2.get('summary', {})
        check(s2.get('ok') == len(not_run) and s2.get('skipped') == N_JOBS - len(not_run) and
              s2.get('not_run') == 0 and s2.get('failed') == 0, f're-submission report: {s2}')
        sub2 = os.path.join(run_dir, 'sub-2')
        lines2 = []
        for name in sorted(os.listdir(sub2)):
            if name.startswith('shard-'):
                with open(os.path.join(sub2, name)) as f:
                    lines2 += [json.loads(line)['line'] for line in f]
        check(sorted(lines2) == sorted(not_run), f're-submission sharded only the missing jobs: {sorted(lines2)}')
        check(all(stat_of(p) == st for p, st in done_before.items()),
              'outputs complete before the re-submission were not rendered again (inode, mtime)')
        for name in os.listdir(sub2):
            if name.startswith('journal-'):
                for e in journal(os.path.join(sub2, name)):
                    if e.get('event') == 'start':
                        daemon_pids.add(e['daemon_pid'])

        # --- every output valid and equal to the local batch's ---------------
        bad = []
        for j in jobs:
            a, b = os.path.join(slurm_dir, j['out']), os.path.join(local_dir, j['out'])
            if subprocess.run([exrheader, a], capture_output=True, timeout=120).returncode != 0:
                bad.append(f'{a}: exrheader')
            elif subprocess.run([idiff, '-q', '-a', a, b], capture_output=True, timeout=120).returncode != 0:
                bad.append(f'{a}: differs from {b}')
        check(not bad, f'all {N_JOBS} outputs valid EXR and equal to the local batch: {bad}')

        # --- idempotent: a complete list submits nothing ---------------------
        r = ctl(*slurm_args())
        check(r.returncode == 0 and 'nothing to submit' in r.stderr and not os.path.exists(
            os.path.join(run_dir, 'sub-3')), f'complete list: nothing submitted: {r.stderr!r}')

        time.sleep(1)
        check(not [p for p in daemon_pids if alive(p)], f'every task stopped its brdfd: {daemon_pids}')

        # --- the node's system brdfd (--socket): no private daemon -----------
        sys_dir = os.path.join(tmp, 'system')
        os.makedirs(os.path.join(sys_dir, 'out'))
        write_jobs(os.path.join(sys_dir, 'jobs.jsonl'), jobs[:4])
        sys_sock = os.path.join(tmp, 'system.sock')
        dlog = open(os.path.join(tmp, 'system-brdfd.log'), 'wb')
        local_daemon = subprocess.Popen([brdfd, '-c', '/dev/null', '--socket', sys_sock, '--workers', '2'],
                                        stdout=dlog, stderr=subprocess.STDOUT)
        dlog.close()
        for _ in range(600):
            if ctl('--socket', sys_sock, 'health', timeout=60).returncode == 0:
                break
            time.sleep(0.1)
        r = ctl('--json', '--socket', sys_sock, 'batch', os.path.join(sys_dir, 'jobs.jsonl'), '--slurm', '--wait',
                '--shards', '2', '--poll', '1')
        check(r.returncode == 0, f'--socket: the system brdfd renders the array: exit {r.returncode} {r.stderr[-800:]!r}')
        starts = [e for k in range(2) for e in journal(os.path.join(sys_dir, 'jobs.jsonl.slurm', 'sub-1',
                                                                    f'journal-{k}.jsonl')) if e.get('event') == 'start']
        check(len(starts) == 2 and all(e['daemon'] == 'system' and e['daemon_pid'] is None for e in starts),
              f'--socket: no private brdfd started: {starts}')
        same = all(subprocess.run([idiff, '-q', '-a', os.path.join(sys_dir, j['out']), os.path.join(local_dir, j['out'])],
                                  capture_output=True, timeout=120).returncode == 0 for j in jobs[:4])
        check(same, '--socket: outputs equal to the local batch')
        check(ctl('--socket', sys_sock, 'health', timeout=60).returncode == 0 and local_daemon.poll() is None,
              '--socket: the tasks leave the system brdfd running')
        local_daemon.send_signal(signal.SIGTERM)
        local_daemon.wait(120)
        local_daemon = None
    finally:
        if local_daemon and local_daemon.poll() is None:
            local_daemon.kill()
            local_daemon.wait(60)
        try:
            cluster.stop()
        except Exception as ex:  # a failed start: stop what did start
            print('cluster stop:', ex)
        for p in daemon_pids:
            if alive(p):
                os.kill(p, signal.SIGKILL)
        if failures:
            for name in ('slurmctld', 'slurmd'):
                print(cluster.log(name)[-3000:])
            for root, _, files in os.walk(run_dir):
                for f in files:
                    if f.startswith('task-'):
                        with open(os.path.join(root, f), errors='replace') as fh:
                            print(f'--- {f}\n' + fh.read()[-1500:])
    print(f'{len(failures)} failure(s)')
    if not failures:
        shutil.rmtree(tmp, ignore_errors=True)
    return 1 if failures else 0


if __name__ == '__main__':
    # meson's timeout sends SIGTERM: the finally clause still stops every daemon.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    sys.exit(main())
