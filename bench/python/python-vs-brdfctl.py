#!/usr/bin/env python3
"""The Python client against brdfctl on the demo scene, side by side in one
run (issue #18: at most 1.1x brdfctl's wall time, decoding included).

Starts a private brdfd, renders the demo once with each client (so both
find the geometry cached, as a repeated render does), then alternates:

  brdfctl   `brdfctl render femur-six-models.json --out X.exr`, wall time of
            the process (scene file, mesh import, upload probe, render, write)
  python    in one interpreter: Scene.load(demo) + Client(...).render(scene)
            + result.layers (libbrdfclient's OpenEXRCore decode into one
            numpy array; OpenImageIO's with BRDFD_CLIENT_LIB= set empty),
            a new connection each time;
            Scene.load finds the file in its memo (unchanged since the
            warm-up load: every input's SHA-256 checked), as brdfctl finds
            the femur in its mesh cache
  python-nomemo  the same with Scene.load(..., cache=False): brdfctl
            export runs every time (a file's first load in an interpreter)
  python-cold  the same in a new `python3` process (interpreter start and
            `import brdfd`, numpy, OpenImageIO included)

and prints the medians, the ratios to brdfctl and the daemon's own render
+ encode time. Usage (from the repository root, after meson compile):

  bench/python/python-vs-brdfctl.py [--build build] [--runs 9] [--width W --height H]
                                    [--no-cold] [-v]

It needs Debian's python3 (python3-openimageio): run it as
`/usr/bin/python3 bench/python/python-vs-brdfctl.py` where python3 on
$PATH is another interpreter (pyenv).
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


COLD = r"""
import sys, time
t0 = time.perf_counter()
import brdfd
scene = brdfd.Scene.load(sys.argv[1])
with brdfd.Client(sys.argv[2]) as c:
    r = c.render(scene)
    r.layers
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build"))
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--width", type=int, default=0, help="override the demo's camera width")
    ap.add_argument("--height", type=int, default=0)
    ap.add_argument("--no-cold", dest="cold", action="store_false",
                    help="skip the new-process runs (python-cold)")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every run")
    a = ap.parse_args()
    brdfd_exe = os.path.join(a.build, "daemon", "brdfd")
    brdfctl = os.path.join(a.build, "client", "brdfctl")
    pypath = os.path.join(a.build, "client", "python")
    os.environ["BRDFCTL"] = brdfctl
    os.environ["PYTHONPATH"] = pypath + os.pathsep + os.environ.get("PYTHONPATH", "")
    sys.path.insert(0, pypath)
    import brdfd  # noqa: E402

    tmp = tempfile.mkdtemp(prefix="brdfd-bench-py-")
    demo = os.path.join(ROOT, "client", "demo")
    shutil.copy(os.path.join(demo, "femur.off"), tmp)
    with open(os.path.join(demo, "femur-six-models.json")) as f:
        doc = json.load(f)
    doc.pop("$schema", None)
    if a.width:
        doc.setdefault("camera", {})["width"] = a.width
    if a.height:
        doc.setdefault("camera", {})["height"] = a.height
    scene_path = os.path.join(tmp, "demo.json")
    with open(scene_path, "w") as f:
        json.dump(doc, f)
    out = os.path.join(tmp, "out.exr")
    proc, sock = start_daemon(brdfd_exe, tmp, "bench/python")

    def daemon_cpu():
        """The daemon's CPU seconds so far: its threads' schedstat run
        times (ns) summed, plus /proc stat's ticks of threads that ended."""
        ticks = open("/proc/%d/stat" % proc.pid).read().rsplit(")", 1)[1].split()
        total_ticks = (int(ticks[11]) + int(ticks[12])) / os.sysconf("SC_CLK_TCK")
        live = 0.0
        for t in os.listdir("/proc/%d/task" % proc.pid):
            try:
                live += int(open("/proc/%d/task/%s/schedstat" % (proc.pid, t)).read().split()[0]) / 1e9
            except OSError:
                pass
        return live, total_ticks

    def client_cpu(self_too):
        ch = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = ch.ru_utime + ch.ru_stime
        if self_too:
            me = resource.getrusage(resource.RUSAGE_SELF)
            t += me.ru_utime + me.ru_stime
        return t

    cpu = {}

    def measured(side, fn, self_too):
        """fn() -> wall seconds; records (client CPU, daemon CPU) of the run."""
        c0, (d0, k0) = client_cpu(self_too), daemon_cpu()
        dt = fn()
        c1, (d1, k1) = client_cpu(self_too), daemon_cpu()
        # schedstat misses threads that ended within the run: take the
        # coarse tick count then (10 ms steps), which includes them.
        d = d1 - d0 if d1 - d0 >= (k1 - k0) - 0.02 else k1 - k0
        cpu.setdefault(side, []).append((c1 - c0, d))
        return dt

    try:
        def run_ctl():
            t = time.perf_counter()
            p = subprocess.run([brdfctl, "--socket", sock, "render", scene_path, "--out", out],
                               capture_output=True, text=True)
            dt = time.perf_counter() - t
            if p.returncode != 0:
                sys.exit("brdfctl failed: " + p.stderr)
            return dt

        reports = []
        names = ("Scene.load", "connect+upload probe+render+receive", "decode (result.layers)")
        phases = {side: {k: [] for k in names} for side in ("python", "python-nomemo")}

        def run_py(memo=True):
            t = time.perf_counter()
            scene = brdfd.Scene.load(scene_path, cache=memo)
            t1 = time.perf_counter()
            with brdfd.Client(sock) as c:
                r = c.render(scene)
                t2 = time.perf_counter()
                r.layers
            t3 = time.perf_counter()
            dt = t3 - t
            for k, v in zip(names, (t1 - t, t2 - t1, t3 - t2)):
                phases["python" if memo else "python-nomemo"][k].append(v)
            reports.append(r.report)
            return dt

        def run_cold():
            t = time.perf_counter()
            p = subprocess.run([sys.executable, "-c", COLD, scene_path, sock],
                               capture_output=True, text=True)
            dt = time.perf_counter() - t
            if p.returncode != 0:
                sys.exit("python failed: " + p.stderr)
            return dt

        run_ctl()
        run_py()  # both find the geometry cached from here on (and Scene.load its memo)
        for side in phases.values():
            for v in side.values():
                v.clear()
        del reports[:]
        times = {"brdfctl": [], "python": [], "python-nomemo": []}
        if a.cold:
            times["python-cold"] = []
        from brdfd import _exrlib
        lib = _exrlib.load()
        print("decode: %s" % ("libbrdfclient " + lib.path if lib else "OpenImageIO (no libbrdfclient)"))
        print("load average before: %s" % " ".join(open("/proc/loadavg").read().split()[:3]))
        for i in range(a.runs):
            times["brdfctl"].append(measured("brdfctl", run_ctl, False))
            times["python"].append(measured("python", run_py, True))
            times["python-nomemo"].append(measured("python-nomemo", lambda: run_py(memo=False),
                                                   True))
            if a.cold:
                times["python-cold"].append(run_cold())
            if a.verbose:
                print("  run %d: brdfctl %.1f ms, python %.1f ms (%.2fx), python-nomemo %.1f ms (%.2fx)"
                      % (i + 1, 1e3 * times["brdfctl"][-1], 1e3 * times["python"][-1],
                         times["python"][-1] / times["brdfctl"][-1],
                         1e3 * times["python-nomemo"][-1],
                         times["python-nomemo"][-1] / times["brdfctl"][-1]), flush=True)
        print("load average after: %s" % " ".join(open("/proc/loadavg").read().split()[:3]))
        med = {k: statistics.median(v) for k, v in times.items()}
        daemon = statistics.median((r.render_usec + r.encode_usec) / 1e6 for r in reports)
        cam = brdfd.Scene.load(scene_path, cache=False).camera
        print("demo scene %dx%d, %d runs alternated, medians (min..max):"
              % (cam.width, cam.height, a.runs))
        for k, v in times.items():
            print("  %-14s %8.1f ms  (%.1f..%.1f)  %.2fx brdfctl"
                  % (k, 1e3 * med[k], 1e3 * min(v), 1e3 * max(v), med[k] / med["brdfctl"]))
        print("  daemon render+encode %.1f ms" % (1e3 * daemon))
        print("CPU per run, medians (client: brdfctl's process; python: this interpreter "
              "and its brdfctl export; daemon: brdfd's threads):")
        tot = {}
        for k, v in cpu.items():
            tot[k] = statistics.median(c + d for c, d in v)
            print("  %-14s client %7.1f ms  daemon %7.1f ms  total %7.1f ms  %.2fx brdfctl"
                  % (k, 1e3 * statistics.median(c for c, _ in v),
                     1e3 * statistics.median(d for _, d in v), 1e3 * tot[k],
                     tot[k] / tot["brdfctl"] if "brdfctl" in tot else 0))
        print("medians per phase:              %14s %14s" % tuple(phases))
        for k in names:
            print("  %-40s %8.1f ms %8.1f ms" % (k, *(1e3 * statistics.median(side[k])
                                                      for side in phases.values())))
        print("python-nomemo / brdfctl = %.2f (Scene.load running brdfctl export each time)"
              % (med["python-nomemo"] / med["brdfctl"]))
        print("python / brdfctl CPU (client + daemon) = %.2f" % (tot["python"] / tot["brdfctl"]))
        print("python / brdfctl = %.2f (target <= 1.10)" % (med["python"] / med["brdfctl"]))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
