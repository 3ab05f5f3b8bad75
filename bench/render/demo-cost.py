#!/usr/bin/env python3
"""What translucency and clipping cost in the layered demo scene, through
the daemon (issue #15, "Performance": the layered demo scene against the
same scene all opaque, and clipping on against off, in one run).

The scene is client/demo/liver-structures.json as shipped: a translucent
liver (opacity 0.35) over an opaque lesion and a structure below it, that
structure cut open by a clip plane with a cap, three named views, direct
integrator at the scene's spp. Four variants of it are rendered:

  shipped          as in the file (translucent liver, clip plane)
  opaque           every material's opacity removed (all opaque), clip kept
  no-clip          translucent, the clip plane removed
  opaque-no-clip   neither (the plain opaque scene)

Starts a private brdfd, renders every variant once (the daemon then holds
each scene's geometry: the four variants share their meshes, so only the
first upload builds a BVH), then, ROUNDS times, every view of every
variant with `brdfctl --json render VARIANT --view NAME`, the order of the
variants rotated each round. Per render it keeps the daemon's own
RenderReport render_usec (the render alone, wall time in the daemon's
render threads) and the daemon's CPU time across the request (user +
system from /proc/PID/stat, 10 ms ticks: summed over the rounds).
Prints the median and fastest render per variant and view, and the
ratios the issue names: shipped / opaque (translucency, with the clip) and
no-clip / opaque-no-clip (translucency alone), shipped / no-clip and
opaque / opaque-no-clip (clipping with its cap).

Usage, from the repository root (release build: meson setup build-rel
-Dbuildtype=release):

  flock /work/bench.lock bench/render/demo-cost.py [--build build-rel] [--rounds 7] [--spp N]
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "bench"))
from privdaemon import start_daemon  # noqa: E402
DEMO = os.path.join(ROOT, "client", "demo", "liver-structures.json")
VARIANTS = ("shipped", "opaque", "no-clip", "opaque-no-clip")


def daemon_cpu(pid):
    """User + system seconds of the daemon so far (all its threads)."""
    with open("/proc/%d/stat" % pid) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def write_variants(tmp, spp):
    with open(DEMO) as f:
        scene = json.load(f)
    for m in scene["meshes"]:
        m["path"] = os.path.join(os.path.dirname(DEMO), m["path"])
    if spp:
        scene["integrator"]["spp"] = spp
    scene.pop("output", None)
    paths = {}
    for v in VARIANTS:
        s = json.loads(json.dumps(scene))
        if v.startswith("opaque"):
            for m in s["materials"]:
                m.pop("opacity", None)
        if v.endswith("no-clip"):
            s.pop("clip", None)
        paths[v] = os.path.join(tmp, v + ".json")
        with open(paths[v], "w") as f:
            json.dump(s, f)
    return paths, [view["name"] for view in scene["views"]], scene


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build-rel"))
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--spp", type=int, default=0, help="override the scene's spp (0: as shipped)")
    a = ap.parse_args()
    brdfd_exe = os.path.join(a.build, "daemon", "brdfd")
    brdfctl = os.path.join(a.build, "client", "brdfctl")

    tmp = tempfile.mkdtemp(prefix="brdfd-bench-demo-")
    out = os.path.join(tmp, "out.exr")
    proc, sock = start_daemon(brdfd_exe, tmp, "bench/render/demo-cost.py")
    env = dict(os.environ, XDG_CACHE_HOME=os.path.join(tmp, "xdg"), BRDFD_SOCKET=sock)
    paths, views, scene = write_variants(tmp, a.spp)
    try:
        def render(v, view):
            argv = [brdfctl, "--json", "--no-progress", "render", paths[v], "--view", view, "--out", out]
            c0 = daemon_cpu(proc.pid)
            p = subprocess.run(argv, capture_output=True, text=True, env=env)
            c1 = daemon_cpu(proc.pid)
            if p.returncode != 0:
                sys.exit("brdfctl failed (%s, %s): %s" % (v, view, p.stderr))
            j = json.loads(p.stdout)
            return j["report"]["render_usec"] / 1e3, c1 - c0, j["report"]

        for v in VARIANTS:  # uploads; every later request finds its scene
            for view in views:
                render(v, view)
        ms = {(v, w): [] for v in VARIANTS for w in views}
        cpu = {v: 0.0 for v in VARIANTS}
        n = {v: 0 for v in VARIANTS}
        rays = {}
        for r in range(a.rounds):
            order = VARIANTS[r % 4:] + VARIANTS[:r % 4]
            for view in views:
                for v in order:
                    t, c, rep = render(v, view)
                    ms[(v, view)].append(t)
                    cpu[v] += c
                    n[v] += 1
                    rays[(v, view)] = rep["rays"]
    finally:
        proc.terminate()
        proc.wait()
        shutil.rmtree(tmp, ignore_errors=True)

    cam = scene["camera"]
    print("%s: %sx%s, %s spp %s, %d rounds, variants alternated; render_usec of the daemon's report, ms" % (
        os.path.basename(DEMO), cam["width"], cam["height"], scene["integrator"]["spp"],
        scene["integrator"]["name"], a.rounds))
    for view in views:
        print("  view %s" % view)
        for v in VARIANTS:
            x = ms[(v, view)]
            print("    %-15s median %8.2f  fastest %8.2f  (rays %d)" % (v, statistics.median(x), min(x), rays[(v, view)]))

        def ratio(p, q, f):
            return f(ms[(p, view)]) / f(ms[(q, view)])
        for label, p, q in (("translucent / opaque, clipped", "shipped", "opaque"),
                            ("translucent / opaque, unclipped", "no-clip", "opaque-no-clip"),
                            ("clip + cap / none, translucent", "shipped", "no-clip"),
                            ("clip + cap / none, opaque", "opaque", "opaque-no-clip")):
            print("    %-32s median %.3fx  fastest %.3fx" % (label, ratio(p, q, statistics.median), ratio(p, q, min)))
    print("  daemon CPU per request (all views, whole request: render, encode, protocol)")
    for v in VARIANTS:
        print("    %-15s %8.2f ms" % (v, 1e3 * cpu[v] / n[v]))
    print("  CPU ratios: translucent / opaque %.3fx (clipped), %.3fx (unclipped); clip / none %.3fx (translucent), %.3fx (opaque)" % (
        cpu["shipped"] / cpu["opaque"], cpu["no-clip"] / cpu["opaque-no-clip"],
        cpu["shipped"] / cpu["no-clip"], cpu["opaque"] / cpu["opaque-no-clip"]))


if __name__ == "__main__":
    main()
