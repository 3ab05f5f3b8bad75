#!/usr/bin/env python3
"""brdfctl render of the demo scene with a cold and a warm mesh cache against
the daemon's own render + encode time, in one run (issue #14 goal 4: warm
<= 1.2x the daemon's RenderReport render_usec + encode_usec, end to end).

Starts a private brdfd, renders the demo once (so the daemon holds the
scene, as for a repeated render), then alternates:

  cold      `brdfctl --json render femur-six-models.json --out X.exr` with an
            empty mesh cache directory (the femur imported by assimp in the
            importer child, the entry written)
  warm      the same with the cache filled (no import: the arrays from the
            cache entry, the file's content hashed)
  no-cache  the same with --no-cache (import, nothing written)
  start     `brdfctl --version`: the process start alone (dynamic loading)

Each brdfctl run's wall time is measured here (process start to exit),
and its CPU time (user + system of brdfctl and its importer child, from
getrusage of the waited-for children); render_usec + encode_usec come
from the same run's --json report. Prints medians (min..max) and warm /
(render + encode). With --compare OTHER_BUILD, OTHER_BUILD's brdfctl
renders warm too, alternated with this build's against the same daemon
and cache (the same set of runs), and both ratios are printed. Usage,
from the repository root (release build: meson setup build-rel
-Dbuildtype=release):

  flock /work/bench.lock bench/client/cache.py [--build build-rel] [--runs 9] [--compare OTHER_BUILD]
"""

import argparse
import json
import os
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "bench"))
from privdaemon import start_daemon  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build-rel"))
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--scene", default=os.path.join(ROOT, "client", "demo", "femur-six-models.json"))
    ap.add_argument("--compare", metavar="OTHER_BUILD",
                    help="another build whose brdfctl renders warm, alternated with this one's")
    a = ap.parse_args()
    brdfd_exe = os.path.join(a.build, "daemon", "brdfd")
    brdfctl = os.path.join(a.build, "client", "brdfctl")

    tmp = tempfile.mkdtemp(prefix="brdfd-bench-cache-")
    out = os.path.join(tmp, "out.exr")
    xdg = os.path.join(tmp, "xdg")
    proc, sock = start_daemon(brdfd_exe, tmp, "bench/client/cache.py")
    env = dict(os.environ, XDG_CACHE_HOME=xdg, BRDFD_SOCKET=sock)
    env.pop("BRDFCTL_CACHE_MAX", None)
    try:
        cpu = {}  # the last run's CPU seconds, by brdfctl

        def run(extra=(), cmd=None, exe=brdfctl):
            argv = [exe] + list(extra) + (cmd or ["--json", "render", a.scene, "--out", out])
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t = time.perf_counter()
            p = subprocess.run(argv, capture_output=True, text=True, env=env)
            dt = time.perf_counter() - t
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu[exe] = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            if p.returncode != 0:
                sys.exit("brdfctl failed: " + p.stderr)
            return dt, (json.loads(p.stdout) if cmd is None else None)

        def cold():
            shutil.rmtree(xdg, ignore_errors=True)
            dt, j = run()
            assert j["mesh_cache"]["miss"] >= 1 and j["mesh_cache"]["hit"] == 0, j["mesh_cache"]
            return dt, j

        def warm(exe=brdfctl):
            dt, j = run(exe=exe)
            assert j["mesh_cache"]["hit"] >= 1 and j["mesh_cache"]["miss"] == 0, j["mesh_cache"]
            return dt, j

        other = os.path.join(a.compare, "client", "brdfctl") if a.compare else None
        run()  # the daemon holds the scene from here on
        times = {"cold": [], "warm": [], "no-cache": [], "start": []}
        daemon = {"cold": [], "warm": [], "no-cache": []}
        cpus = {"cold": [], "warm": [], "no-cache": [], "start": []}
        total = []  # the daemon's total_usec of the warm runs (queue, scene, render, encode)
        phases = [("cold", cold), ("warm", warm), ("no-cache", lambda: run(["--no-cache"]))]
        if other:
            times["compare"], daemon["compare"], cpus["compare"] = [], [], []
            phases.insert(2, ("compare", lambda: warm(other)))
        for _ in range(a.runs):
            for k, fn in phases:
                dt, j = fn()
                assert j["upload"]["skipped_transfer"], j["upload"]
                times[k].append(dt)
                cpus[k].append(cpu[other if k == "compare" else brdfctl])
                daemon[k].append((j["report"]["render_usec"] + j["report"]["encode_usec"]) / 1e6)
                if k == "warm":
                    total.append(j["report"]["total_usec"] / 1e6)
            times["start"].append(run(cmd=["--version"])[0])
            cpus["start"].append(cpu[brdfctl])
        med = {k: statistics.median(v) for k, v in times.items()}
        dmed = {k: statistics.median(v) for k, v in daemon.items()}
        with open(a.scene) as f:
            cam = json.load(f).get("camera", {})
        print("%s %sx%s, %d runs alternated, medians (min..max), %s" %
              (os.path.basename(a.scene), cam.get("width"), cam.get("height"), a.runs, brdfctl))
        if other:
            print("  compare = warm with %s" % other)
        for k, v in times.items():
            line = "  %-9s wall %7.1f ms  (%.1f..%.1f)  cpu %6.1f ms" % (
                k, 1e3 * med[k], 1e3 * min(v), 1e3 * max(v), 1e3 * statistics.median(cpus[k]))
            if k in dmed:
                line += "   daemon render+encode %7.1f ms   wall / (render+encode) %.2f" % (
                    1e3 * dmed[k], med[k] / dmed[k])
            print(line)
        # The ratio per run (each run against its own report), median.
        for k in ("warm", "compare") if other else ("warm",):
            per_run = statistics.median(t / d for t, d in zip(times[k], daemon[k]))
            print("%s / daemon render+encode: %.2f (median of per-run ratios %.2f; target <= 1.20)%s" %
                  (k, med[k] / dmed[k], per_run, "  [%s]" % other if k == "compare" else ""))
        print("warm: daemon total_usec %.1f ms (render+encode %.1f ms), so brdfctl's own share %.1f ms"
              % (1e3 * statistics.median(total), 1e3 * dmed["warm"], 1e3 * (med["warm"] - statistics.median(total))))
        print("cold / warm: %.2f" % (med["cold"] / med["warm"]))
        if other:
            print("warm / compare: wall %.2f, brdfctl cpu %.2f (medians; %.1f ms of CPU less per warm render)" % (
                med["warm"] / med["compare"], statistics.median(cpus["warm"]) / statistics.median(cpus["compare"]),
                1e3 * (statistics.median(cpus["compare"]) - statistics.median(cpus["warm"]))))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
