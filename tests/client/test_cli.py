#!/usr/bin/env python3
"""brdfctl through a real brdfd: every subcommand with --json parsed and
checked against independent readers (exrheader, the PNG header), bad scene
files, broken meshes, batch with resume after an interrupted run, output
atomicity when the daemon dies mid-render, exit codes, conventions.

usage: test_cli.py BRDFCTL BRDFD SOURCE_ROOT"""

import glob
import json
import math
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, exr_size, finish, png_size, temp_dir, wait_for, write  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
FEMUR = os.path.join(SRC, "client", "demo", "femur.off")
MODELS = ["phong", "phong-modified", "blinn", "blinn-modified", "blinn-ndf", "blinn-heightfield"]
HEX64 = re.compile(r"^[0-9a-f]{64}$")

tmp = temp_dir()
shutil.copy(FEMUR, os.path.join(tmp, "femur.off"))

SPHERES = write(os.path.join(tmp, "spheres.json"), json.dumps({
    "materials": [{"name": "a", "model": "blinn", "n": 32, "kd": 0.5, "ks": 0.4}],
    "spheres": [{"center": [0, 0, 0], "radius": 1, "material": "a"},
                {"center": [2.2, 0, 0], "radius": 0.8}],
    "camera": {"width": 64, "height": 48},
    "integrator": {"spp": 1},
}))
FEMUR_SCENE = write(os.path.join(tmp, "femur.json"), json.dumps({
    "materials": [{"model": "phong-modified", "n": 64, "kd": [0.55, 0.5, 0.42], "ks": 0.4}],
    "meshes": [{"path": "femur.off", "center": True, "fit": 1}],
    "camera": {"width": 80, "height": 60},
    "integrator": {"spp": 1},
    "output": {"exr": "femur-out.exr"},
}))
# Slow enough to be caught mid-render on any machine (and killed there).
SLOW = write(os.path.join(tmp, "slow.json"), json.dumps({
    "meshes": [{"path": "femur.off", "center": True, "fit": 1}],
    "camera": {"width": 2048, "height": 2048},
    "integrator": {"name": "path", "spp": 1024, "max_depth": 8},
}))


def test_conventions(ctl):
    rc, out, _ = ctl.run("--version")
    check(rc == 0 and out.startswith("brdfctl "), "--version: rc %d %r" % (rc, out))
    rc, out, _ = ctl.run("--help")
    check(rc == 0 and "exit codes" in out, "--help: rc %d" % rc)
    for cmd in ["render", "upload", "compare", "health", "stats", "models", "cancel", "batch", "demo"]:
        rc, out, err = ctl.run(cmd, "--help")
        check(rc == 0 and out.startswith("usage: brdfctl " + cmd), "%s --help: rc %d %r" % (cmd, rc, out[:60]))
    rc, _, err = ctl.run("frobnicate")
    check(rc == 2 and "unknown command" in err, "unknown command: rc %d" % rc)
    rc, _, err = ctl.run("render", "--bogus", SPHERES)
    check(rc == 2 and "--bogus" in err, "unknown option: rc %d %r" % (rc, err))
    rc, _, err = ctl.run("render", "--spp", "0", SPHERES)
    check(rc == 2 and "--spp" in err, "--spp 0: rc %d %r" % (rc, err))
    rc, _, err = ctl.run("batch", "-j", "0", SPHERES)
    check(rc == 2, "batch -j 0: rc %d" % rc)
    # Not a terminal: no progress bar and no colour on stderr, quiet stdout.
    out_exr = os.path.join(tmp, "quiet.exr")
    rc, out, err = ctl.run("render", SPHERES, "--out", out_exr)
    check(rc == 0 and out == "" and err == "", "render is not quiet: rc %d out %r err %r" % (rc, out, err))
    rc, _, err = ctl.run("--socket", os.path.join(tmp, "none.sock"), "health")
    check(rc == 3 and "\033" not in err, "no colour when stderr is not a terminal: %r" % err)


def test_unreachable(ctl):
    rc, doc, err = ctl.json("--socket", os.path.join(tmp, "nope.sock"), "health")
    check(rc == 3, "unreachable: exit %d, expected 3" % rc)
    check(doc.get("ok") is False and doc.get("error", {}).get("exit_code") == 3, "unreachable json %r" % doc)
    check("nope.sock" in err, "unreachable message names the socket: %r" % err)
    # BRDFD_SOCKET is honoured (and --socket beats it).
    rc, _, _ = ctl.run("health", env={"BRDFD_SOCKET": os.path.join(tmp, "nope.sock")})
    check(rc == 3, "BRDFD_SOCKET ignored: rc %d" % rc)
    rc, _, _ = ctl.run("--socket", ctl.sock, "health", env={"BRDFD_SOCKET": os.path.join(tmp, "nope.sock")})
    check(rc == 0, "--socket does not override BRDFD_SOCKET: rc %d" % rc)


def test_info(ctl):
    rc, doc, _ = ctl.json("health")
    check(rc == 0 and doc.get("status") == "serving" and doc.get("ok") is True, "health: %d %r" % (rc, doc))
    rc, doc, _ = ctl.json("models")
    check(rc == 0 and doc.get("models") == MODELS, "models: %r" % doc.get("models"))
    check("exact" in doc.get("evaluators", []) and "cs16" in doc.get("evaluators", []), "evaluators %r" % doc)
    check(doc.get("normalizations") == ["none", "analytic", "paper", "exact"], "normalizations %r" % doc)
    check(doc.get("limits", {}).get("max_width", 0) >= 64, "limits %r" % doc.get("limits"))
    rc, s1, _ = ctl.json("stats")
    check(rc == 0 and isinstance(s1.get("requests_served"), int), "stats: %d %r" % (rc, s1))
    ctl.json("health")
    rc, s2, _ = ctl.json("stats")
    check(s2.get("requests_served", 0) > s1.get("requests_served", 0),
          "stats: requests_served did not grow: %r -> %r" % (s1.get("requests_served"), s2.get("requests_served")))
    rc, doc, err = ctl.json("cancel", "987654321")
    check(rc == 1 and doc.get("found") is False, "cancel unknown id: %d %r" % (rc, doc))
    rc, _, _ = ctl.run("cancel", "-5")
    check(rc == 2, "cancel -5: rc %d" % rc)


def test_upload(ctl):
    rc, a, _ = ctl.json("upload", FEMUR_SCENE)
    check(rc == 0 and HEX64.match(a.get("scene_id", "")), "upload: %d %r" % (rc, a))
    check(a.get("triangles") == 7798, "upload triangles %r, the file has 7798" % a.get("triangles"))
    rc, b, _ = ctl.json("upload", FEMUR_SCENE)
    check(rc == 0 and b.get("scene_id") == a.get("scene_id") and b.get("already_present") is True,
          "second upload: %r" % b)
    check(a.get("skipped_transfer") is False and b.get("skipped_transfer") is True, "transfer skipped: %r %r" % (a, b))
    rc, out, _ = ctl.run("upload", FEMUR_SCENE)
    check(rc == 0 and out.strip() == a.get("scene_id"), "upload text output %r" % out)


def export_frames(data):
    """Frame lengths of an export: 4-byte big-endian lengths that must
    cover the output exactly (PROTOCOL.md framing)."""
    lens, pos = [], 0
    while pos < len(data):
        if len(data) - pos < 4:
            return None
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        pos += 4 + n
        lens.append(n)
    return lens if pos == len(data) else None


def test_export(ctl):
    """brdfctl export: the frames render would send (Begin carrying the scene
    id that upload prints, chunks, End, RenderRequest), framed exactly;
    refusals with the scene file's exit code and nothing on stdout."""
    def export(*args):
        p = subprocess.run([ctl.exe, "export"] + list(args), capture_output=True, env=ctl.env())
        return p.returncode, p.stdout, p.stderr.decode()

    rc, out, err = export(FEMUR_SCENE)
    lens = export_frames(out)
    check(rc == 0 and lens is not None and len(lens) >= 5, "export: %d %r %s" % (rc, lens, err))
    _, sid, _ = ctl.run("upload", FEMUR_SCENE)
    check(sid.strip().encode() in out[:4 + lens[0]], "export: Begin without the scene id %s" % sid)
    # 3897 vertices: at least the positions' and normals' floats (indices
    # are varints, 1 to 5 bytes each, 7798 triangles).
    check(len(out) > 4 * 3 * 3897 * 2 + 3 * 7798, "export: %d bytes, too few for the femur" % len(out))
    rc, mesh_out, err = export("--mesh", "--smooth", FEMUR)
    mlens = export_frames(mesh_out)
    check(rc == 0 and mlens is not None and len(mlens) == len(lens) - 1,
          "export --mesh: %d %r (scene: %r) %s" % (rc, mlens, lens, err))
    bad = write(os.path.join(tmp, "export-bad.json"), '{"spheres": [{"radius": -1}]}')
    rc, out, err = export(bad)
    check(rc == 4 and out == b"" and "spheres[0].radius" in err, "export bad: %d %r %s" % (rc, out, err))
    typo = write(os.path.join(tmp, "export-typo.json"),
                 json.dumps({"spheres": [{"radius": 1}], "materials": [{"model": "blin"}]}))
    rc, out, _ = export(typo)
    check(rc == 0 and export_frames(out), "export without --check: %d" % rc)
    rc, out, err = export("--check", typo)
    check(rc == 4 and out == b"" and "materials[0].model" in err, "export --check: %d %s" % (rc, err))
    for args in (["--json", FEMUR_SCENE], ["--smooth", FEMUR_SCENE], ["--check", "--mesh", FEMUR], []):
        rc, out, err = export(*args)
        check(rc == 2 and out == b"" and "brdfctl: export: " in err, "export %r: %d %r %s" % (args, rc, out, err))


def test_stats_peers_refused():
    """brdfctl stats prints peers_refused (text and --json): a daemon with
    max_clients = 1 refuses every connection while one is held, and counts
    each refusal."""
    import socket as socketmod
    # The held connection never says Hello: a long hello_timeout_ms keeps
    # it (the default 5 s is shorter than two brdfctl runs under memcheck).
    d = Daemon(BRDFD, temp_dir(), extra=["max_clients=1", "hello_timeout_ms=600000"])
    try:
        c = Ctl(BRDFCTL, d.sock)
        rc, doc, _ = c.json("stats")
        check(rc == 0 and doc.get("peers_refused") == 0, "stats peers_refused at start: %d %r" % (rc, doc))
        hold = socketmod.socket(socketmod.AF_UNIX, socketmod.SOCK_STREAM)
        hold.connect(d.sock)
        refused = 0
        for _ in range(2):
            rc, _, err = c.run("stats")
            # ERROR_BUSY: exit 1, the limit named.
            check(rc == 1 and "max_clients" in err, "stats while the only slot is held: %d %s" % (rc, err))
            refused += rc != 0
        hold.close()
        # The daemon sees the close in its own time: a refusal meanwhile
        # counts too.
        tries = []

        def stats_ok():
            r, dd, _ = c.json("stats")
            tries.append(r)
            return r == 0 and dd

        ok = wait_for(stats_ok, 60, 0.2)
        refused += sum(1 for r in tries if r != 0)
        rc, doc, _ = c.json("stats")
        check(ok and rc == 0 and doc.get("peers_refused") == refused,
              "stats --json peers_refused %r, want %d" % (doc.get("peers_refused"), refused))
        rc, out, _ = c.run("stats")
        line = [ln.split() for ln in out.splitlines() if ln.startswith("peers_refused")]
        check(rc == 0 and line == [["peers_refused", str(refused)]], "stats text: %r" % out)
    finally:
        d.stop()


def test_render(ctl):
    exr = os.path.join(tmp, "r.exr")
    png = os.path.join(tmp, "r.png")
    rc, doc, err = ctl.json("render", SPHERES, "--out", exr, "--png", png)
    check(rc == 0 and doc.get("ok") is True, "render: %d %r %s" % (rc, doc, err))
    check(exr_size(exr) == (64, 48), "render: exrheader size %r" % (exr_size(exr),))
    check(png_size(png) == (64, 48), "render: png size %r" % (png_size(png),))
    check(doc.get("width") == 64 and doc.get("height") == 48, "render json size %r" % doc)
    check(doc.get("exr_bytes") == os.path.getsize(exr), "exr_bytes %r vs file %d" % (doc.get("exr_bytes"),
                                                                                    os.path.getsize(exr)))
    check(doc.get("report", {}).get("nonfinite_samples") == 0, "report %r" % doc.get("report"))
    # Overrides; --preview puts the PNG beside the EXR.
    exr2 = os.path.join(tmp, "r2.exr")
    rc, doc, err = ctl.json("render", SPHERES, "-o", exr2, "-p", "--size", "40x30", "--spp", "2",
                            "--evaluator", "cs16", "--normalization", "paper")
    check(rc == 0 and exr_size(exr2) == (40, 30), "render overrides: %d %r %s" % (rc, exr_size(exr2), err))
    check(png_size(os.path.join(tmp, "r2.png")) == (40, 30), "--preview png")
    # The scene's output.exr, relative to the scene file, and a mesh scene.
    rc, doc, err = ctl.json("render", FEMUR_SCENE, cwd="/")
    check(rc == 0 and exr_size(os.path.join(tmp, "femur-out.exr")) == (80, 60), "render femur: %d %s" % (rc, err))
    # A daemon-side failure (time budget of 1 ms) is exit 1, the output untouched.
    slow_budget = write(os.path.join(tmp, "budget.json"), json.dumps({
        "meshes": [{"path": "femur.off"}], "camera": {"width": 1024, "height": 1024},
        "integrator": {"spp": 256}, "time_budget_ms": 1}))
    rc, doc, err = ctl.json("render", slow_budget, "--out", exr)
    check(rc == 1 and doc.get("ok") is False, "time budget: rc %d %r" % (rc, doc))
    check(exr_size(exr) == (64, 48), "failed render damaged the old output")
    # An output that cannot be written: exit 6, named in the message.
    rc, doc, err = ctl.json("render", SPHERES, "--out", os.path.join(tmp, "no-such-dir", "x.exr"))
    check(rc == 6 and "no-such-dir" in err, "unwritable output: rc %d %s" % (rc, err))


def iinfo_stats(path):
    """OpenImageIO's iinfo --stats: {"Min": [r, g, b, a], ..., "NanCount": [...]}."""
    p = subprocess.run(["iinfo", "--stats", path], capture_output=True, text=True, timeout=120)
    check(p.returncode == 0, "iinfo --stats %s: rc %d %s" % (path, p.returncode, p.stderr))
    stats = {}
    for line in p.stdout.splitlines():
        m = re.match(r"\s*Stats (\w+): ([-0-9.e ]+)", line)
        if m:
            stats[m.group(1)] = [float(v) for v in m.group(2).split()]
    return stats


def pixel(path, x, y):
    """One pixel's RGB, cut out by oiiotool and read by iinfo (no decoder of ours)."""
    one = path + ".px%d_%d.exr" % (x, y)
    p = subprocess.run(["oiiotool", path, "--cut", "1x1+%d+%d" % (x, y), "-o", one], capture_output=True,
                       text=True, timeout=120)
    check(p.returncode == 0, "oiiotool --cut %s: %s" % (path, p.stderr))
    return iinfo_stats(one).get("Avg", [float("nan")] * 3)[:3]


def check_finite(path):
    st = iinfo_stats(path)
    check(st.get("NanCount", [1])[:3] == [0, 0, 0] and st.get("InfCount", [1])[:3] == [0, 0, 0],
          "%s: NaN/Inf in the image: %r" % (path, st))
    return st


def rect_irradiance(x, y, x0, x1, y0, y1, h, L):
    """Irradiance at (x, y, 0) from the rectangle [x0, x1] x [y0, y1] at
    height h, parallel, emitting radiance L downwards: the form factor to a
    rectangle with one corner above the point (Howell's catalogue, C-11),
    E = pi L F, combined over the four corners with signs."""
    def corner(a, b):
        A, B = abs(a) / h, abs(b) / h
        sa, sb = math.sqrt(1 + A * A), math.sqrt(1 + B * B)
        f = (A / sa * math.atan(B / sa) + B / sb * math.atan(A / sb)) / (2 * math.pi)
        return math.copysign(1, a) * math.copysign(1, b) * math.pi * L * f
    return corner(x1 - x, y1 - y) - corner(x0 - x, y1 - y) - corner(x1 - x, y0 - y) + corner(x0 - x, y0 - y)


def test_rect_light(ctl, base):
    """A 2x2 rect at height 1 over the plane, radiance 1, facing down (u x v
    = -z): the mean of the 5x5 pixels around the centre against kd / pi
    times the closed-form irradiance at those pixels' centres (256 spp: the
    pixels' noise is about 4 %, the mean's under 1 %)."""
    rect = {"type": "rect", "corner": [-1, -1, 1], "u": [0, 2, 0], "v": [2, 0, 0], "radiance": 1}
    scene = dict(base, lights=[rect], integrator={"spp": 256})
    path = write(os.path.join(tmp, "rect.json"), json.dumps(scene))
    exr = os.path.join(tmp, "rect.exr")
    rc, doc, err = ctl.json("render", path, "--out", exr)
    check(rc == 0 and doc.get("ok") is True, "rect light: rc %d %s" % (rc, err))
    if rc != 0:
        return
    check_finite(exr)
    half = math.tan(math.radians(base["camera"]["fov"] / 2)) * base["camera"]["eye"][2]
    n = base["camera"]["width"]
    want = []
    for j in range(14, 19):
        for i in range(14, 19):
            x, y = ((i + 0.5) / n * 2 - 1) * half, (1 - (j + 0.5) / n * 2) * half
            want.append(0.5 / math.pi * rect_irradiance(x, y, -1, 1, -1, 1, 1, 1))
    want = sum(want) / len(want)
    block = exr + ".5x5.exr"
    p = subprocess.run(["oiiotool", exr, "--cut", "5x5+14+14", "-o", block], capture_output=True, text=True,
                       timeout=120)
    check(p.returncode == 0, "oiiotool --cut: %s" % p.stderr)
    got = iinfo_stats(block).get("Avg", [float("nan")])[0]
    check(abs(got - want) < 0.03 * want, "rect light: centre 5x5 mean %r, closed form %r" % (got, want))


def test_lights(ctl):
    """Spot and environment lights through the real daemon, against closed
    forms on a Lambertian plane z = 0 (kd = 0.5, no specular), seen from
    (0, 0, 5) straight down in a 33x33 image (pixel 16,16 looks at the
    origin; pixel 0,0 at about (-2.1, 2.1, 0)).
    Spot at height d = 2 pointing down, I = 4 pi: on the axis E = I / d^2 = pi,
    so L = kd / pi * E = kd = 0.5; the corner is 55 deg off the axis, outside
    the 15 deg cone: 0. Environment of constant radiance L: E = pi L, so
    every pixel is kd * L. "shadows": false: no shadow rays (the report's
    rays = the camera's samples, direct integrator) and, with nothing to
    occlude, the same image (idiff)."""
    write(os.path.join(tmp, "plane.off"),
          "OFF\n4 2 0\n-10 -10 0\n10 -10 0\n10 10 0\n-10 10 0\n3 0 1 2\n3 0 2 3\n")
    base = {"materials": [{"model": "blinn", "n": 8, "kd": 0.5, "ks": 0}],
            "meshes": [{"path": "plane.off"}],
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 45,
                       "width": 33, "height": 33},
            "integrator": {"spp": 4},
            "output": {"format": "float"}}
    spot = {"type": "spot", "position": [0, 0, 2], "direction": [0, 0, -1], "inner_deg": 10, "outer_deg": 15,
            "intensity": 4 * 3.141592653589793}
    env = {"type": "environment", "radiance": [0.8, 0.4, 0.2]}
    docs = {}
    for name, light in (("spot", spot), ("env", env)):
        for shadows in (True, False):
            tag = "%s-%s" % (name, "shadows" if shadows else "noshadows")
            scene = dict(base, lights=[dict(light, shadows=shadows)])
            path = write(os.path.join(tmp, tag + ".json"), json.dumps(scene))
            exr = os.path.join(tmp, tag + ".exr")
            rc, doc, err = ctl.json("render", path, "--out", exr)
            check(rc == 0 and doc.get("ok") is True, "lights %s: rc %d %s" % (tag, rc, err))
            if rc != 0:
                return
            check_finite(exr)
            docs[tag] = (exr, doc.get("report", {}))
    exr, _ = docs["spot-shadows"]
    centre, corner = pixel(exr, 16, 16), pixel(exr, 0, 0)
    check(all(abs(c - 0.5) < 0.01 for c in centre), "spot: centre %r, expected kd I / (pi d^2) = 0.5" % centre)
    check(corner == [0, 0, 0], "spot: corner outside the cone %r, expected 0" % corner)
    exr, _ = docs["env-shadows"]
    st = iinfo_stats(exr)
    want = [0.5 * L for L in env["radiance"]]
    for k in ("Min", "Max"):
        got = st.get(k, [float("nan")] * 3)[:3]
        check(all(abs(g - w) < 1e-3 * max(w, 1e-3) + 1e-4 for g, w in zip(got, want)),
              "environment: %s %r, expected kd * L = %r" % (k, got, want))
    for name in ("spot", "env"):
        (a, ra), (b, rb) = docs[name + "-shadows"], docs[name + "-noshadows"]
        check(ra.get("rays", 0) > ra.get("samples", 0) > 0,
              "%s with shadows: rays %r vs samples %r" % (name, ra.get("rays"), ra.get("samples")))
        check(rb.get("rays") == rb.get("samples") == ra.get("samples"),
              "%s shadows false: rays %r, samples %r (expected the camera rays only)"
              % (name, rb.get("rays"), rb.get("samples")))
        p = subprocess.run(["idiff", a, b], capture_output=True, text=True, timeout=120)
        check(p.returncode == 0, "%s: shadows false changed an unoccluded image: %s" % (name, p.stdout[-300:]))
    test_rect_light(ctl, base)
    # The loader's message reaches the user with the JSON path; exit 4 as for other bad scenes.
    bad = write(os.path.join(tmp, "bad-spot.json"), json.dumps(dict(base, lights=[
        {"type": "point", "position": [0, 0, 3]}, dict(spot, outer_deg=95)])))
    rc, _, err = ctl.run("render", bad, "--out", os.path.join(tmp, "bad-spot.exr"))
    check(rc == 4 and "lights[1].outer_deg: must be in [inner_deg, 90), got 95" in err,
          "bad spot: rc %d %r" % (rc, err))


def octahedron_stl(nscale):
    """Binary STL of the octahedron with corners +-x, +-y, +-z, facet
    normals outward times nscale, every corner repeated per facet."""
    data = b"octahedron by test_cli".ljust(80, b"\0") + struct.pack("<I", 8)
    for s in range(8):
        sx, sy, sz = (-1 if s & 1 else 1), (-1 if s & 2 else 1), (-1 if s & 4 else 1)
        a, b, c = (sx, 0, 0), (0, sy, 0), (0, 0, sz)
        if sx * sy * sz < 0:
            a, b = b, a  # counter-clockwise seen from outside
        n = [nscale * v / math.sqrt(3) for v in (sx, sy, sz)]
        data += struct.pack("<12f", *n, *a, *b, *c) + b"\0\0"
    return data


def test_smooth_stl(ctl):
    """"smooth": true on an STL with facet normals (#13.2) and on one with
    normals of length 100 (#13.3, as npm stl-models' cubeLarge): Lambert
    only (ks = 0) under a directional light, seen from (0, 0, 5) straight
    down (pixel 16,16 looks at the corner (0, 0, 1)). Pixels (17,15) and
    (19,13) both see the facet x, y, z > 0: with its facet normal it is
    flat, kd/pi E cos is the same at both; smoothed, the normal turns from
    the corner's (+z) towards the facet's and the two differ."""
    for name, nscale in (("oct.stl", 1), ("oct100.stl", 100)):
        with open(os.path.join(tmp, name), "wb") as f:
            f.write(octahedron_stl(nscale))
    base = {"materials": [{"model": "blinn", "n": 8, "kd": 0.5, "ks": 0}],
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 40,
                       "width": 33, "height": 33},
            "lights": [{"type": "directional", "direction": [-0.3, -0.5, -1], "intensity": 3}],
            "integrator": {"spp": 4},
            "output": {"format": "float"}}
    got = {}
    for tag, mesh in (("facets", {"path": "oct.stl"}), ("smooth", {"path": "oct.stl", "smooth": True}),
                      ("smooth100", {"path": "oct100.stl", "smooth": True}), ("facets100", {"path": "oct100.stl"})):
        path = write(os.path.join(tmp, "oct-%s.json" % tag), json.dumps(dict(base, meshes=[mesh])))
        exr = os.path.join(tmp, "oct-%s.exr" % tag)
        rc, doc, err = ctl.json("render", path, "--out", exr)
        check(rc == 0 and doc.get("ok") is True, "octahedron %s: rc %d %s" % (tag, rc, err))
        if rc == 0:
            got[tag] = (exr, pixel(exr, 17, 15)[0], pixel(exr, 19, 13)[0])
    for tag in ("facets", "facets100", "smooth", "smooth100"):
        if tag not in got:
            continue
        _, a, b = got[tag]
        if tag.startswith("facets"):
            check(a > 0.05 and abs(a - b) <= 1e-4 * a, "%s: one flat facet, pixels %r and %r should be equal"
                  % (tag, a, b))
        else:
            check(a > 0.05 and abs(a - b) > 0.02 * a, "%s: smooth normals, pixels %r and %r should differ"
                  % (tag, a, b))
    if "facets" in got and "smooth" in got:
        p = subprocess.run(["idiff", got["facets"][0], got["smooth"][0]], capture_output=True, text=True, timeout=120)
        check(p.returncode != 0, "smooth: true left the STL image unchanged")
    if "smooth" in got and "smooth100" in got:
        p = subprocess.run(["idiff", got["smooth"][0], got["smooth100"][0]], capture_output=True, text=True,
                           timeout=120)
        check(p.returncode == 0, "normals of length 100 smoothed differently: %s" % p.stdout[-300:])


def test_invisible_objects(ctl):
    """#13.4: objects that cannot show are warned about, naming them, on
    stderr and in --json "warnings"; the render still runs (exit 0). The
    femur at scale 1e-30 renders black (measured), a sphere of radius 1e-3
    at distance 4 is 2e-3 / (4 tan 20 deg) * 24 = 0.033 pixels across, a
    sphere at x = 100 is outside the view; an ordinary scene has none."""
    cam = {"eye": [0, 0, 4], "look_at": [0, 0, 0], "width": 64, "height": 48, "fov": 40}
    cases = [
        ("tiny-mesh", {"meshes": [{"path": "femur.off", "scale": 1e-30}], "camera": cam},
         ["meshes[0] (femur.off): 1.13e-30 across after placement", "no object of the scene covers a pixel"]),
        ("subpixel", {"spheres": [{"radius": 1e-3}, {"center": [0.5, 0, 0], "radius": 0.2}], "camera": cam},
         ["spheres[0]: about 0.033 pixels across"]),
        ("offview", {"spheres": [{"center": [100, 0, 0]}], "camera": cam},
         ["no object of the scene covers a pixel"]),
        ("fine", {"spheres": [{}], "camera": cam}, []),
    ]
    for tag, scene, want in cases:
        scene = dict(scene, integrator={"spp": 1})
        path = write(os.path.join(tmp, "cover-%s.json" % tag), json.dumps(scene))
        rc, doc, err = ctl.json("render", path, "--out", os.path.join(tmp, "cover-%s.exr" % tag))
        check(rc == 0 and doc.get("ok") is True, "%s: rc %d %s" % (tag, rc, err))
        warnings = doc.get("warnings")
        check(isinstance(warnings, list) and len(warnings) == len(want),
              "%s: json warnings %r, expected %d" % (tag, warnings, len(want)))
        for w, needle in zip(warnings or [], want):
            check(needle in w, "%s: json warning %r lacks %r" % (tag, w, needle))
            check(("warning: %s: %s" % (path, w)) in err, "%s: stderr %r lacks the warning %r" % (tag, err, w))
        if not want:
            check("warning" not in err, "%s: unexpected warning %r" % (tag, err))


def run_on_pty(ctl, args, env):
    """Runs brdfctl with stderr on a pseudo-terminal; returns (rc, stderr)."""
    import pty
    import select
    master, slave = pty.openpty()
    p = subprocess.Popen([ctl.exe] + args, stdout=subprocess.DEVNULL, stderr=slave, env=ctl.env(env))
    os.close(slave)
    data = b""
    while True:
        r, _, _ = select.select([master], [], [], 1.0)
        if r:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            data += chunk
        elif p.poll() is not None:
            break
    p.wait()
    os.close(master)
    return p.returncode, data.decode(errors="replace")


def test_terminal(ctl):
    """On a terminal: a progress bar on stderr, coloured unless NO_COLOR."""
    scene = write(os.path.join(tmp, "tty.json"), json.dumps({
        "meshes": [{"path": "femur.off"}], "camera": {"width": 640, "height": 480}, "integrator": {"spp": 16}}))
    rc, err = run_on_pty(ctl, ["render", scene, "--out", os.path.join(tmp, "tty.exr")], {})
    check(rc == 0 and "tiles)" in err and "%" in err, "no progress bar on a terminal: rc %d %r" % (rc, err[-200:]))
    check("\033[32m" in err, "no colour on a terminal without NO_COLOR: %r" % err[-200:])
    rc, err = run_on_pty(ctl, ["render", scene, "--out", os.path.join(tmp, "tty.exr")], {"NO_COLOR": "1"})
    check(rc == 0 and "tiles)" in err and "\033[32m" not in err, "NO_COLOR not respected: %r" % err[-200:])
    rc, err = run_on_pty(ctl, ["--no-progress", "render", scene, "--out", os.path.join(tmp, "tty.exr")], {})
    check(rc == 0 and "tiles)" not in err, "--no-progress shows a bar: %r" % err[-200:])
    rc, err = run_on_pty(ctl, ["--socket", os.path.join(tmp, "none.sock"), "health"], {"NO_COLOR": ""})
    check(rc == 3 and "\033[1;31m" in err, "errors not coloured on a terminal: %r" % err)


def test_compare(ctl):
    rc, doc, err = ctl.json("compare", SPHERES, "--a", "exact:analytic", "--b", "exact:analytic")
    check(rc == 0 and doc.get("rmse") == 0 and doc.get("psnr_db", 0) >= 999, "compare same: %d %r %s" % (rc, doc, err))
    rc, doc, err = ctl.json("compare", SPHERES, "--a", "exact:exact", "--b", "cs16-paper:none")
    check(rc == 0 and doc.get("rmse", 0) > 0 and doc.get("max_abs", 0) > 0, "compare differs: %d %r" % (rc, doc))
    check(doc.get("a", {}).get("evaluator") == "exact" and doc.get("b", {}).get("normalization") == "none",
          "compare json shadings %r" % doc)
    rc, doc, err = ctl.json("compare", SPHERES, "--a", "exact", "--b", "schlick", "--size", "20x10", "--spp", "1")
    check(rc == 0 and doc.get("a", {}).get("report", {}).get("samples") == 200,
          "compare --size 20x10 --spp 1: %d samples %r" % (rc, doc.get("a", {}).get("report", {}).get("samples")))
    rc, _, err = ctl.run("compare", SPHERES, "--a", "exact")
    check(rc == 2, "compare without --b: rc %d" % rc)
    rc, doc, err = ctl.json("compare", SPHERES, "--a", "exact", "--b", "nosuch")
    check(rc == 1 and "nosuch" in doc.get("error", {}).get("message", ""), "compare unknown evaluator: %d %r" % (rc, doc))


def test_bad_scenes(ctl):
    cases = [
        ("syntax.json", '{\n  "spheres": [\n    {"radius": 1}\n    {"radius": 2}\n  ]\n}\n', "syntax.json:4:5"),
        ("trailing.json", '{"spheres": [{}]}\n}\n', "trailing.json:2:1"),
        ("key.json", '{"spheres": [{}], "camera": {"fov_deg": 30}}', "camera.fov_deg: unknown key"),
        ("type.json", '{"spheres": [{"radius": "big"}]}', "spheres[0].radius: must be a number, got string"),
        ("range.json", '{"spheres": [{}], "materials": [{}, {}, {"n": -1}]}', "materials[2].n: must be > 0, got -1"),
        ("energy.json", '{"spheres": [{}], "materials": [{"kd": 0.8, "ks": 0.5}]}', "materials[0]: kd + ks"),
        ("ref.json", '{"spheres": [{"material": "skin"}]}', 'spheres[0].material: no material named "skin"'),
        ("model.json", '{"spheres": [{}], "materials": [{"model": "cook-torrance"}]}',
         'materials[0].model: unknown model "cook-torrance"'),
        ("limit.json", '{"spheres": [{}], "camera": {"width": 5000}}', "camera.width: 5000 exceeds"),
        ("nogeo.json", '{"camera": {}}', "no geometry"),
        ("nomesh.json", '{"meshes": [{"path": "missing.stl"}]}', "meshes[0].path"),
        ("empty.json", "", "unexpected end of file"),
        # Issue 13.12: what the daemon refuses is refused before upload (exit 4, not 1).
        ("coord.json", '{"spheres": [{"center": [2e7, 0, 0]}]}',
         "spheres[0].center: |20000000| exceeds 10000000 (brdfd's max_abs_coordinate)"),
        ("placed.json", '{"meshes": [{"path": "femur.off", "center": true, "fit": 10, '
         '"translate": [9999999, 9999999, 9999999]}]}',
         "meshes[0].path: " + os.path.join(tmp, "femur.off") + ": after placement, vertex"),
        ("dwaa.json", '{"spheres": [{}], "output": {"compression": "dwaa"}}',
         'output.compression: unknown compression "dwaa" (brdfd offers: none, rle, zips, zip, piz, pxr24, b44, b44a)'),
        ("tinydir.json", '{"spheres": [{}], "lights": [{"type": "directional", "direction": [1e-300, 0, 0]}]}',
         "lights[0].direction: length 1e-300 is 0 in single precision"),
        ("above.json", '{"spheres": [{}], "camera": {"eye": [0, 10, 0], "look_at": [0, 0, 0]}}',
         "camera.up: [0, 1, 0] is parallel to the view direction"),
        ("flat.json", '{"meshes": [{"path": "flat.off"}]}',
         "meshes[0].path: " + os.path.join(tmp, "flat.off") + ": all 2 triangles are degenerate"),
        ("tinyrect.json", '{"spheres": [{}], "lights": [{"type": "rect", "corner": [0, 3, 0], '
         '"u": [1e-25, 0, 0], "v": [0, 0, 1e-25]}]}',
         "lights[0].v: the area |u x v| = 1e-50 is 0 in single precision"),
        # Issue 13.13: strictness, with the JSON path.
        ("seed63.json", '{"spheres": [{}], "integrator": {"seed": 9223372036854775808}}',
         "integrator.seed: must be in 0..9223372036854775807, got 9223372036854775808"),
        ("seed64.json", '{"spheres": [{}], "integrator": {"seed": 18446744073709551616}}',
         "integrator.seed: integer 18446744073709551616 is out of range"),
        ("smooth.json", '{"meshes": [{"path": "femur.off", "smooth": 1}]}',
         "meshes[0].smooth: must be true or false, got int"),
        ("smoothnull.json", '{"meshes": [{"path": "femur.off", "smooth": null}]}',
         "meshes[0].smooth: must be true or false, got null"),
        ("dot.json", '{"spheres": [{}], "camera": {"width": 32.}}', "camera.width: 32.: not a JSON number"),
        ("dup.json", '{"spheres": [{}], "camera": {"fov": 30, "fov": 60}}', "camera.fov: duplicate key"),
        # Issue 15.1: opacity in [0, 1], before upload.
        ("opacity.json", '{"spheres": [{}], "materials": [{"opacity": 1.5}]}',
         "materials[0].opacity: must be <= 1, got 1.5"),
        ("opacityneg.json", '{"spheres": [{}], "materials": [{}, {"opacity": -0.25}]}',
         "materials[1].opacity: must be >= 0, got -0.25"),
        ("opacitystr.json", '{"spheres": [{}], "materials": [{"opacity": "half"}]}',
         "materials[0].opacity: must be a number, got string"),
        # Issue 13.15: enough digits to see the difference.
        ("digits.json", '{"spheres": [{}], "materials": [{"n": 1000000.0001}]}',
         "materials[0].n: must be <= 1000000, got 1000000.0001"),
        ("digits2.json", '{"spheres": [{}], "materials": [{"kd": 0.6, "ks": 0.4000001}]}',
         "materials[0]: kd + ks = 1.0000001 in channel 0 exceeds 1"),
    ]
    # Two collinear triangles: nothing the daemon would keep.
    write(os.path.join(tmp, "flat.off"), "OFF\n4 2 0\n0 0 0\n1 0 0\n2 0 0\n3 0 0\n3 0 1 2\n3 1 2 3\n")
    for name, text, needle in cases:
        path = write(os.path.join(tmp, name), text)
        rc, doc, err = ctl.json("render", path, "--out", os.path.join(tmp, "never.exr"))
        check(rc == 4, "%s: exit %d, expected 4 (%s)" % (name, rc, err.strip()))
        check(needle in err and name in err, "%s: stderr %r lacks %r" % (name, err, needle))
        check(doc.get("ok") is False and needle in doc.get("error", {}).get("message", ""), "%s: json %r" % (name, doc))
    check(not os.path.exists(os.path.join(tmp, "never.exr")), "a bad scene wrote an output")
    # The documented fov range (0, 179] is the daemon's too (it refused 179).
    path = write(os.path.join(tmp, "fov179.json"), json.dumps({
        "spheres": [{}], "camera": {"fov": 179, "width": 16, "height": 16}, "integrator": {"spp": 1}}))
    rc, _, err = ctl.run("render", path, "--out", os.path.join(tmp, "fov179.exr"))
    check(rc == 0, "fov 179: exit %d (%s)" % (rc, err.strip()))
    # What brdfd cannot write is not offered.
    rc, doc, _ = ctl.json("models")
    check(rc == 0 and "dwaa" not in doc.get("compressions", []) and "zip" in doc.get("compressions", []),
          "models offers %r" % doc.get("compressions"))


def test_clip(ctl):
    """Issue 15 (clip planes, caps) through the real daemon: a unit sphere
    cut by z = 0 (z > 0 cut away) seen from (0, 0, 5), lit straight down
    by irradiance pi: the centre pixel is the cap, a Lambertian plane of
    the cap colour facing the light, so its value is the cap colour itself
    (cap / pi * pi); the plane applied to another material leaves the
    sphere whole (its top, kd = 0.5); every value finite (iinfo --stats).
    Then the mistakes brdfctl names before any upload (exit 4)."""
    base = {"materials": [{"name": "bone", "model": "blinn", "n": 8, "kd": 0.5, "ks": 0,
                           "cap_color": [0.8, 0.4, 0.2]},
                          {"name": "other", "kd": 0.3, "ks": 0}],
            "spheres": [{"center": [0, 0, 0], "radius": 1, "material": "bone"}],
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 30, "width": 33, "height": 33},
            "lights": [{"type": "directional", "direction": [0, 0, -1], "intensity": math.pi}],
            "integrator": {"spp": 1}, "output": {"format": "float"}}
    for name, clip, want in [
            ("cut", {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]}, [0.8, 0.4, 0.2]),
            ("cutbone", {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1], "materials": ["bone"]}]},
             [0.8, 0.4, 0.2]),
            ("other", {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1], "materials": ["other"]}]},
             [0.5, 0.5, 0.5]),
            ("box", {"box": {"min": [-2, -2, -2], "max": [2, 2, 0]}}, [0.8, 0.4, 0.2])]:
        path = write(os.path.join(tmp, "clip-%s.json" % name), json.dumps(dict(base, clip=clip)))
        exr = os.path.join(tmp, "clip-%s.exr" % name)
        rc, doc, err = ctl.json("render", path, "--out", exr)
        check(rc == 0 and doc.get("ok") is True, "clip %s: rc %d %s" % (name, rc, err))
        if rc != 0:
            continue
        check_finite(exr)
        got = pixel(exr, 16, 16)
        check(all(abs(g - w) < 1e-4 for g, w in zip(got, want)), "clip %s: centre %r, want %r" % (name, got, want))
    bad = [
        ("clipzero.json", {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 0]}]},
         "clip.planes[0].normal: must not be the zero vector"),
        ("clipmany.json", {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}] * 7}, "clip.planes: 7 planes, at most 6"),
        ("clipbox.json", {"box": {"min": [0, 2, 0], "max": [1, 1, 1]}}, "clip.box.min: 2 on axis y is greater than max 1"),
        ("clipmat.json", {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1], "materials": ["bnoe"]}]},
         'clip.planes[0].materials[0]: no material named "bnoe"'),
        ("clipidx.json", {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1], "materials": [5]}]},
         "clip.planes[0].materials[0]: index 5 out of range (2 materials)"),
        ("cliptiny.json", {"planes": [{"point": [0, 0, 0], "normal": [1e-300, 0, 0]}]},
         "clip.planes[0].normal: length 1e-300 is 0 in single precision"),
    ]
    for name, clip, needle in bad:
        path = write(os.path.join(tmp, name), json.dumps(dict(base, clip=clip)))
        rc, doc, err = ctl.json("render", path, "--out", os.path.join(tmp, "never.exr"))
        check(rc == 4 and needle in err, "%s: exit %d, stderr %r lacks %r" % (name, rc, err, needle))
    path = write(os.path.join(tmp, "clipcap.json"), json.dumps(dict(base, materials=[
        {"name": "bone", "kd": 0.5, "ks": 0, "cap_color": [1.5, 0, 0]}])))
    rc, doc, err = ctl.json("render", path, "--out", os.path.join(tmp, "never.exr"))
    check(rc == 4 and "materials[0].cap_color: |1.5| exceeds 1" in err, "cap_color 1.5: exit %d %r" % (rc, err))
    check(not os.path.exists(os.path.join(tmp, "never.exr")), "a bad clip scene wrote an output")


def test_half_clamp(ctl):
    """Issue 13.16: values beyond the largest half (65504) are written as
    65504, and brdfctl says how many (text and --json). The count is checked
    against the float render of the same scene, thresholded by oiiotool."""
    scene = {"spheres": [{}], "lights": [{"type": "point", "position": [0, 0, 3], "intensity": 1e8}],
             "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "width": 16, "height": 16},
             "integrator": {"spp": 1}}
    half = write(os.path.join(tmp, "hot.json"), json.dumps(scene))
    scene["output"] = {"format": "float"}
    flt = write(os.path.join(tmp, "hotf.json"), json.dumps(scene))
    out_h, out_f, mask = (os.path.join(tmp, n) for n in ("hot.exr", "hotf.exr", "hotmask.exr"))
    rc, doc, err = ctl.json("render", half, "--out", out_h)
    n = doc.get("report", {}).get("half_clamped_values")
    check(rc == 0 and isinstance(n, int) and n > 0, "half clamp: rc %d report %r" % (rc, doc.get("report")))
    check("warning: " + out_h + ": %s channel values beyond the half-float maximum 65504" % n in err,
          "half clamp: no warning on stderr: %r" % err)
    check(any("65504" in w for w in doc.get("warnings", [])), "half clamp: --json warnings %r" % doc.get("warnings"))
    rc, _, err = ctl.run("render", half, "--out", out_h)
    check(rc == 0 and "warning: " in err and "%s channel values" % n in err, "half clamp text: rc %d %r" % (rc, err))
    check(iinfo_stats(out_h).get("Max", [0])[0] == 65504, "half EXR max %r" % iinfo_stats(out_h).get("Max"))
    rc, doc, err = ctl.json("render", flt, "--out", out_f)
    check(rc == 0 and doc.get("report", {}).get("half_clamped_values") == 0 and "warning" not in err
          and not doc.get("warnings"), "float output: rc %d %r %r" % (rc, doc.get("report"), err))
    # 1 where the float image exceeds 65504, 0 elsewhere; Avg * pixels = count.
    p = subprocess.run(["oiiotool", out_f, "--subc", "65504", "--clamp:min=0", "--mulc", "1e30", "--clamp:max=1",
                        "-o", mask], capture_output=True, text=True, timeout=120)
    check(p.returncode == 0, "oiiotool mask: %s" % p.stderr)
    want = round(sum(iinfo_stats(mask).get("Avg", [0])) * 16 * 16)
    check(n == want, "half_clamped_values %r, the float image has %d values above 65504" % (n, want))


def test_opacity(ctl):
    """Issue 15.1 through the real daemon: a sphere of opacity a in front of
    an opaque one, lit by ambient light alone (every surface is exactly
    ambient * kd, whatever its normal). The centre ray crosses the front
    sphere twice, then the back one: C = a kd1 + (1 - a) a kd1 + (1 - a)^2 kd2,
    alpha 1. The v1.2 version key is accepted; the report counts no
    truncation."""
    kd1, kd2 = [0.2, 0.6, 0.3], [0.8, 0.4, 0.1]
    for a in (0.0, 0.25, 1.0):
        scene = {"version": 1.2,
                 "materials": [{"name": "skin", "kd": kd1, "ks": 0, "opacity": a}, {"name": "bone", "kd": kd2, "ks": 0}],
                 "spheres": [{"center": [0, 0, 1.5], "radius": 0.5, "material": "skin"},
                             {"radius": 1, "material": "bone"}],
                 "lights": [], "ambient": 1,
                 "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 10, "width": 16, "height": 16},
                 "integrator": {"spp": 1}, "output": {"format": "float"}}
        path = write(os.path.join(tmp, "opacity.json"), json.dumps(scene))
        out = os.path.join(tmp, "opacity%g.exr" % a)
        rc, doc, err = ctl.json("render", path, "--out", out)
        check(rc == 0 and doc.get("report", {}).get("layers_truncated") == 0,
              "opacity %g: rc %d %r %s" % (a, rc, doc.get("report"), err))
        got = pixel(out, 8, 8)
        want = [a * k1 + (1 - a) * a * k1 + (1 - a) ** 2 * k2 for k1, k2 in zip(kd1, kd2)]
        check(all(abs(g - w) <= 1e-5 for g, w in zip(got, want)), "opacity %g: centre %r, want %r" % (a, got, want))
    rc, doc, _ = ctl.json("models")
    check(rc == 0 and doc.get("limits", {}).get("max_layers") == 16, "models: max_layers %r" % doc.get("limits"))


def test_numeric_options(ctl):
    """Issue 13.14: every numeric option is checked before any work (exit 2),
    even with no daemon to talk to."""
    none = os.path.join(tmp, "none.sock")
    for opt, val in [("--exposure", "nan"), ("--exposure", "-nan"), ("--exposure", "inf"), ("--exposure", "33"),
                     ("--exposure", ""), ("--seed", "-1"), ("--seed", " 5"), ("--seed", "9223372036854775808"),
                     ("--spp", " 4"), ("--spp", "+4"), ("--size", "16x 16"), ("--timeout", " 5")]:
        out = os.path.join(tmp, "opt.exr")
        rc, _, err = ctl.run("--socket", none, "render", SPHERES, opt, val, "--out", out)
        check(rc == 2 and opt in err, "%s %r: exit %d, expected 2 (%s)" % (opt, val, rc, err.strip()))
        check(not os.path.exists(out), "%s %r wrote an output" % (opt, val))
    rc, _, err = ctl.run("--socket", none, "cancel", " 7")
    check(rc == 2, "cancel ' 7': exit %d" % rc)
    rc, _, err = ctl.run("--socket", none, "batch", "-j", " 2", SPHERES)
    check(rc == 2, "batch -j ' 2': exit %d" % rc)


def broken_meshes():
    """Broken mesh files of each kind, written here (the kinds npm's
    stl-models collects: NaN/inf vertices, truncated binaries, no facets,
    bad indices, not a mesh at all)."""
    tri = struct.pack("<12f", 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0) + b"\0\0"
    nan = struct.pack("<12f", 0, 0, 0, 0, 0, 0, 1, float("nan"), 0, 0, 1, 0) + b"\0\0"
    inf = struct.pack("<12f", 0, 0, 0, 0, 0, 0, float("inf"), 0, 0, 0, 1, 0) + b"\0\0"
    files = {
        "nan.stl": b"\0" * 80 + struct.pack("<I", 1) + nan,
        "inf.stl": b"\0" * 80 + struct.pack("<I", 1) + inf,
        "truncated.stl": b"\0" * 80 + struct.pack("<I", 10) + tri,
        "nofacets.stl": b"solid empty\nendsolid empty\n",
        "badindex.off": b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n",
        "lines.obj": b"v 0 0 0\nv 1 0 0\nl 1 2\n",
        "garbage.ply": b"ply\nthis is not a header\n",
        "empty.obj": b"",
    }
    for name, data in files.items():
        with open(os.path.join(tmp, name), "wb") as f:
            f.write(data)
    return list(files)


def test_broken_meshes(ctl):
    for name in broken_meshes():
        scene = write(os.path.join(tmp, "mesh-" + name + ".json"), json.dumps({"meshes": [{"path": name}]}))
        rc, doc, err = ctl.json("render", scene, "--out", os.path.join(tmp, "never.exr"))
        check(rc == 4, "broken mesh %s: exit %d, expected 4 (%s)" % (name, rc, err.strip()))
        check("meshes[0].path" in err and name in err, "broken mesh %s: message %r" % (name, err))


def test_demo(ctl):
    exr, png = os.path.join(tmp, "demo.exr"), os.path.join(tmp, "demo.png")
    # One view of the six (all six and the sheet: test_views.py): one
    # frame, named exactly as given.
    rc, doc, err = ctl.json("demo", "--view", "blinn-ndf", "--out", exr, "--png", png, "--size", "360x120",
                            "--spp", "1")
    check(rc == 0 and exr_size(exr) == (360, 120) and png_size(png) == (360, 120),
          "demo: %d %r %s" % (rc, exr_size(exr), err))
    check(doc.get("upload", {}).get("triangles") == 7798, "demo: one femur, %r" % doc.get("upload"))
    rc, out, _ = ctl.run("demo", "--scene")
    check(rc == 0 and out.strip().endswith("femur-six-views.json"), "demo --scene %r" % out)


def jobs_file(name, jobs):
    return write(os.path.join(tmp, name), "# job list\n\n" + "".join(json.dumps(j) + "\n" for j in jobs))


def test_batch(ctl):
    bdir = os.path.join(tmp, "batch")
    os.mkdir(bdir)
    jobs = [{"id": "j%d" % i, "scene": "../spheres.json", "out": "out%d.exr" % i, "seed": i + 1} for i in range(4)]
    jobs[2]["png"] = "out2.png"
    jobs.insert(1, {"id": "bad", "scene": "../range.json", "out": "bad.exr"})
    path = os.path.join(bdir, "jobs.jsonl")
    write(path, "# job list\n\n" + "".join(json.dumps(j) + "\n" for j in jobs) + "not json\n")
    rc, doc, err = ctl.json("batch", "-j", "2", path)
    s = doc.get("summary", {})
    check(rc == 1 and s == {"total": 6, "ok": 4, "skipped": 0, "failed": 2, "not_run": 0, "exit_code": 1},
          "batch first run: %d %r" % (rc, s))
    by_id = {j.get("id"): j for j in doc.get("jobs", [])}
    check(by_id.get("bad", {}).get("status") == "failed" and by_id["bad"]["error"]["exit_code"] == 4,
          "batch bad job %r" % by_id.get("bad"))
    check(by_id.get("j0", {}).get("status") == "ok" and HEX64.match(by_id["j0"].get("scene_id", "")),
          "batch job j0 %r" % by_id.get("j0"))
    check(all(exr_size(os.path.join(bdir, "out%d.exr" % i)) == (64, 48) for i in range(4)), "batch outputs")
    check(png_size(os.path.join(bdir, "out2.png")) == (64, 48), "batch png")
    check(doc["jobs"][-1]["line"] == 8 and doc["jobs"][-1]["status"] == "failed", "line numbers %r" % doc["jobs"][-1])
    # Rerun: the four done are skipped, the failing two fail again.
    rc, doc, _ = ctl.json("batch", path)
    check(rc == 1 and doc["summary"]["skipped"] == 4 and doc["summary"]["ok"] == 0, "batch rerun %r" % doc["summary"])
    rc, doc, _ = ctl.json("batch", "--force", "-j", "1", path)
    check(rc == 1 and doc["summary"]["ok"] == 4, "batch --force %r" % doc["summary"])
    good = jobs_file("batch/good.jsonl", [j for j in jobs if j["id"] != "bad"])
    rc, doc, _ = ctl.json("batch", good)
    check(rc == 0 and doc.get("ok") is True, "batch all skipped/ok: exit %d %r" % (rc, doc.get("summary")))


def test_batch_resume(ctl):
    rdir = os.path.join(tmp, "resume")
    os.mkdir(rdir)
    scene = write(os.path.join(rdir, "s.json"), json.dumps({
        "meshes": [{"path": "../femur.off", "center": True, "fit": 1}],
        "camera": {"width": 320, "height": 240}, "integrator": {"spp": 16}}))
    jobs = [{"scene": "s.json", "out": "o%d.exr" % i, "seed": i} for i in range(8)]
    path = jobs_file("resume/jobs.jsonl", jobs)
    p = ctl.popen("batch", "-j", "1", path)
    done = lambda: len(glob.glob(os.path.join(rdir, "o*.exr"))) >= 2  # noqa: E731
    check(wait_for(done, 240), "batch made no progress")
    p.send_signal(signal.SIGKILL)  # interrupted hard: no cleanup at all
    p.wait()
    made = sorted(glob.glob(os.path.join(rdir, "o*.exr")))
    check(len(made) < 8, "the batch finished before it was killed: nothing to resume")
    ok, names = outputs_valid_subset(rdir)
    check(ok, "after the kill: incomplete or temporary files %r" % names)
    rc, doc, err = ctl.json("batch", "-j", "2", path)
    s = doc.get("summary", {})
    check(rc == 0 and s.get("skipped") == len(made) and s.get("ok") == 8 - len(made),
          "resume: rc %d, %d made before, summary %r %s" % (rc, len(made), s, err))
    check(all(exr_size(os.path.join(rdir, "o%d.exr" % i)) == (320, 240) for i in range(8)), "resume outputs")


def outputs_valid_subset(d):
    names = [n for n in os.listdir(d) if not n.endswith((".json", ".jsonl"))]
    return all(n.endswith(".exr") and exr_size(os.path.join(d, n)) is not None for n in names), names


def wait_rendering(ctl):
    def running():
        rc, doc, _ = ctl.json("stats")
        return rc == 0 and doc.get("active_renders", 0) >= 1
    return wait_for(running, 120, 0.2)


def test_interrupt(ctl):
    """Ctrl-C cancels the render (exit 130) and leaves the old file."""
    idir = os.path.join(tmp, "intr")
    os.mkdir(idir)
    out = write(os.path.join(idir, "keep.exr"), "previous contents\n")
    p = ctl.popen("render", SLOW, "--out", out)
    check(wait_rendering(ctl), "interrupt: the render never started")
    p.send_signal(signal.SIGINT)
    try:
        p.wait(120)
    except Exception:
        p.kill()
        p.wait()
    check(p.returncode == 130, "SIGINT: exit %r, expected 130" % p.returncode)
    check(open(out).read() == "previous contents\n" and os.listdir(idir) == ["keep.exr"], "SIGINT damaged output")
    check(wait_for(lambda: ctl.json("stats")[1].get("active_renders", 1) == 0, 120, 0.2),
          "the cancelled render is still running in the daemon")


def test_daemon_dies(ctl, daemon):
    """The daemon is killed mid-render: brdfctl exits 3, the existing output
    is byte-for-byte intact and no temporary file is left beside it."""
    ddir = os.path.join(tmp, "dies")
    os.mkdir(ddir)
    out = os.path.join(ddir, "old.exr")
    shutil.copy(os.path.join(tmp, "r.exr"), out)
    before = open(out, "rb").read()
    p = ctl.popen("render", SLOW, "--out", out, "--png", os.path.join(ddir, "old.png"))
    check(wait_rendering(ctl), "dies: the render never started")
    daemon.kill()
    try:
        p.wait(120)
    except Exception:
        p.kill()
        p.wait()
    err = p.stderr.read()
    check(p.returncode == 3, "daemon died: exit %r, expected 3 (%s)" % (p.returncode, err.strip()))
    check(open(out, "rb").read() == before, "daemon died: the old output changed")
    check(os.listdir(ddir) == ["old.exr"], "daemon died: files left %r" % os.listdir(ddir))


def test_degraded():
    """A full queue: health says degraded (exit 5), one more render is
    refused by the daemon (exit 1, the limit named)."""
    qdir = os.path.join(tmp, "queue")
    os.mkdir(qdir)
    d = Daemon(BRDFD, qdir, extra=["max_queue=1", "max_queue_per_client=1"])
    ctl = Ctl(BRDFCTL, d.sock)
    try:
        p1 = ctl.popen("render", SLOW, "--out", os.path.join(qdir, "1.exr"))
        check(wait_rendering(ctl), "degraded: first render never started")
        p2 = ctl.popen("render", SLOW, "--out", os.path.join(qdir, "2.exr"))
        check(wait_for(lambda: ctl.json("stats")[1].get("queue_depth", 0) >= 1, 120, 0.2), "degraded: nothing queued")
        rc, doc, _ = ctl.json("health")
        check(rc == 5 and doc.get("status") == "degraded", "health with a full queue: %d %r" % (rc, doc))
        rc, doc, err = ctl.json("render", SLOW, "--out", os.path.join(qdir, "3.exr"))
        check(rc == 1 and "max_queue" in err, "render into a full queue: %d %s" % (rc, err))
        for p in (p1, p2):
            p.send_signal(signal.SIGINT)
        for p in (p1, p2):
            p.wait(120)
            check(p.returncode == 130, "degraded: SIGINT exit %r" % p.returncode)
    finally:
        d.stop()


def main():
    daemon = Daemon(BRDFD, tmp)
    ctl = Ctl(BRDFCTL, daemon.sock)
    try:
        for t in (test_conventions, test_unreachable, test_info, test_upload, test_export, test_render, test_compare,
                  test_bad_scenes, test_clip, test_numeric_options, test_half_clamp, test_opacity, test_broken_meshes, test_lights,
                  test_smooth_stl,
                  test_invisible_objects, test_terminal, test_demo, test_batch, test_batch_resume, test_interrupt):
            t0 = time.monotonic()
            t(ctl)
            print("%s: %.1f s" % (t.__name__, time.monotonic() - t0), flush=True)
        test_degraded()
        test_stats_peers_refused()
        test_daemon_dies(ctl, daemon)
    finally:
        daemon.stop()
    shutil.rmtree(tmp, ignore_errors=True)
    finish("test_cli")


main()
