#!/usr/bin/env python3
"""The daemon's scene cache charges what renders build on a scene
(proto/PROTOCOL.md "Scene cache", docs/daemon.md "Limits"):

- a per-material clip (a plane on one of two materials) makes opaque
  direct renders build the scene's material sub-scenes (packets, on the
  first render) or its clip variant (single rays, as under memcheck: on
  the state's second), which the scene keeps for the next render;
  `brdfctl stats` shows cache_bytes growing by their size when the render
  ends, and not again for the same clip;
- under a cache_budget_mb that holds two such scenes (A, B) but not both
  and A's clip structures: B's upload makes room by dropping A's clip structures,
  not A (two scenes, no eviction); A rendered again builds them again,
  gives the image of a large budget (idiff) and drops them at the
  render's end, so B stays, and cache_bytes never ends above the budget.

Everything through the real binaries: brdfd on a private socket, brdfctl
upload/render/stats/health --json, idiff on the images.

usage: test_scene_cache.py BRDFCTL BRDFD SOURCE_ROOT"""

import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, finish, temp_dir, wait_for, write  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
tmp = temp_dir()
MIB = 1 << 20
N = 80  # grid cells per side: 2 N^2 = 12800 triangles per mesh


def grid_off(path, z):
    """An N x N grid in [-1, 1]^2 at height z, as OFF."""
    lines = ["OFF", "%d %d 0" % ((N + 1) ** 2, 2 * N * N)]
    for j in range(N + 1):
        for i in range(N + 1):
            lines.append("%.6f %.6f %.6f" % (-1 + 2.0 * i / N, -1 + 2.0 * j / N, z))
    for j in range(N):
        for i in range(N):
            a = j * (N + 1) + i
            lines.append("3 %d %d %d" % (a, a + 1, a + N + 2))
            lines.append("3 %d %d %d" % (a, a + N + 2, a + N + 1))
    return write(path, "\n".join(lines) + "\n")


grid_off(os.path.join(tmp, "front.off"), 0.0)
grid_off(os.path.join(tmp, "back.off"), -0.5)
grid_off(os.path.join(tmp, "back2.off"), -0.6)


def scene_file(name, back):
    return write(os.path.join(tmp, name), json.dumps({
        "version": 1.2,
        "materials": [{"name": "skin", "model": "blinn", "n": 16, "kd": [0.6, 0.4, 0.3], "ks": 0.2},
                      {"name": "bone", "model": "phong", "n": 8, "kd": [0.8, 0.8, 0.7], "ks": 0.2}],
        "meshes": [{"path": "front.off", "material": "skin"}, {"path": back, "material": "bone"}],
        "camera": {"eye": [0.3, 0.2, 3], "look_at": [0, 0, 0], "fov": 45, "width": 64, "height": 48},
        "lights": [{"type": "directional", "direction": [-0.3, -0.5, -1], "intensity": 3}],
        "integrator": {"name": "direct", "spp": 1, "seed": 1},
        # cuts the skin only (x > 0.1 removed): two clip masks, two sub-scenes
        "clip": {"planes": [{"point": [0.1, 0, 0], "normal": [-1, 0, 0], "materials": ["skin"]}]},
    }))


A = scene_file("a.json", "back.off")  # the study being viewed, clipped
B = scene_file("b.json", "back2.off")  # another one of the same size


def stats(ctl):
    rc, doc, err = ctl.json("stats")
    check(rc == 0, "stats: exit %d (%s)" % (rc, err))
    return doc


# brdfctl's own mesh cache (imports once: memcheck's time), in the test's
# directory
CACHE_ENV = {"XDG_CACHE_HOME": os.path.join(tmp, "xdg"), "BRDFCTL_CACHE_MAX": "64M"}


def render(ctl, scene, out):
    rc, doc, err = ctl.json("render", scene, "--out", out, env=CACHE_ENV)
    check(rc == 0 and os.path.exists(out), "render %s: exit %d (%s)" % (out, rc, err))
    return doc


def upload(ctl, scene):
    rc, doc, err = ctl.json("upload", scene, env=CACHE_ENV)
    check(rc == 0 and doc.get("scene_id"), "upload %s: exit %d (%s)" % (scene, rc, err))


def settled(ctl, key, want):
    """cache_bytes etc. are counted when the render's job ends, just after
    its image went out: polled, not slept on."""
    got = {}

    def pred():
        got.update(stats(ctl))
        return want(got.get(key, -1))
    wait_for(pred, timeout=30)
    return got


def same_image(a, b):
    p = subprocess.run(["idiff", a, b], capture_output=True, text=True)
    return p.returncode == 0


# 1. A large budget: the clip structures are charged and kept.
os.makedirs(os.path.join(tmp, "d1"))
d1 = Daemon(BRDFD, os.path.join(tmp, "d1"))
ctl = Ctl(BRDFCTL, d1.sock)
try:
    upload(ctl, A)
    s0 = stats(ctl)
    base = s0.get("cache_bytes", 0)
    check(s0.get("cache_scenes") == 1 and base > 0, "after the upload: %r" % s0)
    # packets (AVX-512 machines): the sub-scenes on the first render;
    # single rays (memcheck's CPU): the variant on the state's second
    ref = os.path.join(tmp, "ref.exr")
    render(ctl, A, ref)
    render(ctl, A, os.path.join(tmp, "again.exr"))
    s1 = settled(ctl, "renders_done", lambda v: v >= 2)
    extra = s1.get("cache_bytes", 0) - base
    check(extra > 0, "clip structures not charged: cache_bytes %d before the clipped renders, %d after" %
          (base, s1.get("cache_bytes", 0)))
    render(ctl, A, os.path.join(tmp, "again.exr"))
    s2 = settled(ctl, "renders_done", lambda v: v >= 3)
    check(s2.get("cache_bytes") == s1.get("cache_bytes"),
          "the same clip again: cache_bytes %d, was %d (kept, not built again)" %
          (s2.get("cache_bytes", 0), s1.get("cache_bytes", 0)))
    upload(ctl, B)
    b_bytes = stats(ctl).get("cache_bytes", 0) - s2.get("cache_bytes", 0)
    print("scene A %d bytes, its clip structures %d bytes; scene B %d bytes" % (base, extra, b_bytes))
finally:
    d1.stop()

# 2. A budget that holds both scenes, not both and A's clip structures.
budget_mb = (base + b_bytes + MIB - 1) // MIB
check(base + extra + b_bytes > budget_mb * MIB,
      "premise: A, its clip structures and B (%d bytes) fit %d MiB: make the grids larger" %
      (base + extra + b_bytes, budget_mb))
os.makedirs(os.path.join(tmp, "d2"))
d2 = Daemon(BRDFD, os.path.join(tmp, "d2"), extra=("cache_budget_mb=%d" % budget_mb,))
ctl = Ctl(BRDFCTL, d2.sock)


def near(a, b):
    return abs(a - b) <= 0.02 * b


try:
    upload(ctl, A)
    a2 = stats(ctl).get("cache_bytes", 0)
    check(near(a2, base), "budget %d MiB: scene A %d bytes, %d under a large budget" % (budget_mb, a2, base))
    render(ctl, A, os.path.join(tmp, "tight0.exr"))
    render(ctl, A, os.path.join(tmp, "tight0.exr"))
    s = settled(ctl, "renders_done", lambda v: v >= 2)
    check(s.get("cache_bytes", 0) > a2, "A's clip structures not charged under the budget: %r" % s)
    # B's upload makes room by dropping A's clip structures, not A
    upload(ctl, B)
    s = stats(ctl)
    both = s.get("cache_bytes", 0)
    check(s.get("cache_scenes") == 2 and s.get("cache_evictions") == 0 and near(both - a2, b_bytes),
          "after B's upload: %r (want both scenes, A's clip structures dropped: %d + %d bytes)" % (s, a2, b_bytes))
    # A viewed again: its clip structures are built again and dropped at the
    # render's end; B stays
    for k in (1, 2):
        out = os.path.join(tmp, "tight%d.exr" % k)
        render(ctl, A, out)
        s = settled(ctl, "renders_done", lambda v, k=k: v >= k + 2)
        check(same_image(ref, out), "render %d of A under a tight budget: not the image of a large one" % k)
        check(s.get("cache_bytes") == both and both <= s.get("cache_budget_bytes", 0),
              "render %d: cache_bytes %d, want %d (clip structures dropped), budget %d" %
              (k, s.get("cache_bytes", 0), both, s.get("cache_budget_bytes", 0)))
        check(s.get("cache_scenes") == 2 and s.get("cache_evictions") == 0,
              "render %d: a scene was evicted instead of A's clip structures: %r" % (k, s))
    rc, doc, err = ctl.json("health")
    check(rc == 0 and doc.get("status") == "serving", "health after the drops: exit %d %r" % (rc, doc))
finally:
    d2.stop()

finish("test_scene_cache")
