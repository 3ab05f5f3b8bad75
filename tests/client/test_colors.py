#!/usr/bin/env python3
"""Per-vertex colours through brdfctl and a real brdfd (issue 15.4).

- A quad with a colour per vertex, as PLY (uchar colours), OBJ (the
  "v x y z r g b" extension), glTF (COLOR_0) and CGAL-style COFF (integer
  colours, "#" comments after the numbers), straight below a pinhole
  camera under a directional light straight down, kd only: every pixel
  is kd c (ambient + E / pi), with c the vertex colours blended with the
  barycentrics of the pixel's point on the quad, all computed here in
  double (the pinhole ray to z = 0, the triangle, the barycentrics), within
  1e-4. Pixels are read by OpenImageIO (oiiotool to PFM), not by us.
- "vertex_colors": false gives the scene id of the same quad without
  colours; with colours the id differs (a different scene).
- CGAL's mesh_with_colors.off (COFF, RGB floats, comments) and
  colored_tetra.ply (uchar colours) render, finite, with their colours
  (red and blue pixels; the tetrahedron's coloured faces).
- Bad input: colours out of range (PLY float, COFF integer), a COFF vertex
  with the wrong number of values, "vertex_colors": true on a file without
  colours: exit 4 with the message naming the file, before any upload.

usage: test_colors.py BRDFCTL BRDFD SOURCE_ROOT"""

import base64
import json
import math
import os
import re
import shutil
import struct
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, finish, temp_dir, write  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
tmp = temp_dir()

POS = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]
TRIS = [(0, 1, 2), (0, 2, 3)]
UCHAR = [(255, 0, 0), (0, 255, 64), (51, 102, 255), (230, 230, 25)]
COL = [tuple(u / 255.0 for u in c) for c in UCHAR]
W = 40
FOV = 40.0
EYE_Z = 4.0
KD, E, AMB = 0.8, 2.0, 0.1


def ply(path, colors=True, float_colors=None):
    props = ""
    if colors or float_colors:
        t = "float" if float_colors else "uchar"
        props = "property %s red\nproperty %s green\nproperty %s blue\n" % (t, t, t)
    lines = ["ply", "format ascii 1.0", "element vertex 4", "property float x", "property float y",
             "property float z" + ("\n" + props.rstrip("\n") if props else ""),
             "element face 2", "property list uchar int vertex_indices", "end_header"]
    for i, p in enumerate(POS):
        c = ""
        if float_colors:
            c = " %r %r %r" % float_colors[i]
        elif colors:
            c = " %d %d %d" % UCHAR[i]
        lines.append("%g %g %g%s" % (p + (c,)))
    lines += ["3 %d %d %d" % t for t in TRIS]
    return write(path, "\n".join(lines) + "\n")


def obj(path):
    lines = ["v %g %g %g %.9g %.9g %.9g" % (p + c) for p, c in zip(POS, COL)]
    lines += ["f %d %d %d" % tuple(i + 1 for i in t) for t in TRIS]
    return write(path, "\n".join(lines) + "\n")


def coff(path):
    lines = ["# CGAL writes comments", "COFF", "4 2 0", ""]
    lines += ["%g %g %g %d %d %d # vertex %d" % (p + c + (i,)) for i, (p, c) in enumerate(zip(POS, UCHAR))]
    lines += ["3 %d %d %d  255 255 255 # a face colour, ignored" % t for t in TRIS]
    return write(path, "\n".join(lines) + "\n")


def gltf(path):
    pos = b"".join(struct.pack("<3f", *p) for p in POS)
    col = b"".join(struct.pack("<3f", *c) for c in COL)
    idx = b"".join(struct.pack("<3H", *t) for t in TRIS)
    buf = pos + col + idx
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1}, "indices": 2}]}],
        "buffers": [{"byteLength": len(buf),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(buf).decode()}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                        {"buffer": 0, "byteOffset": 48, "byteLength": 48},
                        {"buffer": 0, "byteOffset": 96, "byteLength": 12}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                       "min": [-1, -1, 0], "max": [1, 1, 0]},
                      {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
                      {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}],
    }
    return write(path, json.dumps(doc))


def scene(mesh, extra=None, name="scene.json"):
    m = {"path": mesh}
    m.update(extra or {})
    return write(os.path.join(tmp, name), json.dumps({
        "version": 1.2,
        "materials": [{"kd": KD, "ks": 0}],
        "meshes": [m],
        "camera": {"eye": [0, 0, EYE_Z], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": FOV,
                   "width": W, "height": W},
        "lights": [{"type": "directional", "direction": [0, 0, -1], "intensity": E, "shadows": False}],
        "ambient": AMB,
        "integrator": {"spp": 1},
        "output": {"format": "float"},
    }))


def read_rgb(exr):
    """The image as rows of (r, g, b), decoded by OpenImageIO (oiiotool
    --dumpdata prints every pixel with 9 significant digits)."""
    p = subprocess.run(["oiiotool", "--dumpdata", exr], capture_output=True, text=True, timeout=120)
    if not check(p.returncode == 0, "oiiotool --dumpdata %s: %s" % (exr, p.stderr)):
        return None
    px = {}
    for line in p.stdout.splitlines():
        m = re.match(r"\s*Pixel \((\d+), (\d+)\): (.*)", line)
        if m:
            px[int(m.group(1)), int(m.group(2))] = tuple(float(v) for v in m.group(3).split()[:3])
    w = 1 + max(x for x, _ in px)
    h = 1 + max(y for _, y in px)
    return [[px[x, y] for x in range(w)] for y in range(h)]


def expected(i, j):
    """kd c (ambient + E / pi) at pixel (i, j), None off the quad (and
    near its edges, where hit or miss is rounding)."""
    t = math.tan(math.radians(FOV / 2))
    sx, sy = (2 * (i + 0.5) / W - 1) * t, (1 - 2 * (j + 0.5) / W) * t
    x, y = EYE_Z * sx, EYE_Z * sy  # the ray eye + s (sx, sy, -1) meets z = 0 at s = EYE_Z
    if abs(x) > 0.97 or abs(y) > 0.97:
        return None
    tri = TRIS[0] if x >= y else TRIS[1]
    (x0, y0, _), (x1, y1, _), (x2, y2, _) = (POS[k] for k in tri)
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    b1 = ((x - x0) * (y2 - y0) - (x2 - x0) * (y - y0)) / area
    b2 = ((x1 - x0) * (y - y0) - (x - x0) * (y1 - y0)) / area
    b = (1 - b1 - b2, b1, b2)
    c = [sum(b[k] * COL[tri[k]][ch] for k in range(3)) for ch in range(3)]
    return [KD * c[ch] * (AMB + E / math.pi) for ch in range(3)]


def render(ctl, path, exr):
    rc, doc, err = ctl.json("render", path, "--out", exr)
    check(rc == 0 and doc.get("ok") is True, "%s: rc %d %s" % (path, rc, err))
    return doc if rc == 0 else None


def test_quads(ctl):
    files = {"ply": ply(os.path.join(tmp, "quad.ply")), "obj": obj(os.path.join(tmp, "quad.obj")),
             "gltf": gltf(os.path.join(tmp, "quad.gltf")), "off": coff(os.path.join(tmp, "quad.off"))}
    for kind, mesh in files.items():
        exr = os.path.join(tmp, "quad-%s.exr" % kind)
        if not render(ctl, scene(mesh, name="quad-%s.json" % kind), exr):
            continue
        img = read_rgb(exr)
        if img is None:
            continue
        bad, n, worst = 0, 0, 0.0
        for j in range(W):
            for i in range(W):
                e = expected(i, j)
                if e is None:
                    continue
                n += 1
                for ch in range(3):
                    err = abs(img[j][i][ch] - e[ch])
                    worst = max(worst, err / max(e[ch], 1e-3))
                    if err > 1e-4 * max(e[ch], 1e-3):
                        if bad < 5:
                            print("  %s (%d,%d) ch %d: got %.9g want %.9g" % (kind, i, j, ch, img[j][i][ch], e[ch]),
                                  file=sys.stderr)
                        bad += 1
        print("%-5s %d px, max rel err %.2g" % (kind, n, worst))
        check(n > 600 and bad == 0, "%s quad: %d of %d values off by more than 1e-4" % (kind, bad, 3 * n))


def test_scene_ids(ctl):
    plain = ply(os.path.join(tmp, "plain.ply"), colors=False)
    colored = os.path.join(tmp, "quad.ply")
    ids = {}
    for name, mesh, extra in [("plain", plain, None), ("colored", colored, None),
                              ("off", colored, {"vertex_colors": False}), ("on", colored, {"vertex_colors": True})]:
        doc = render(ctl, scene(mesh, extra, name="id-%s.json" % name), os.path.join(tmp, "id-%s.exr" % name))
        ids[name] = (doc or {}).get("upload", {}).get("scene_id") or (doc or {}).get("scene_id")
    check(ids["plain"] and ids["plain"] == ids["off"], "vertex_colors false: scene id %r, plain %r" % (ids["off"], ids["plain"]))
    check(ids["colored"] and ids["colored"] == ids["on"] and ids["colored"] != ids["plain"],
          "scene ids with colours %r / %r, without %r" % (ids["colored"], ids["on"], ids["plain"]))


def cgal(name):
    dst = os.path.join(tmp, "cgal")
    os.makedirs(dst, exist_ok=True)
    p = subprocess.run(["tar", "xzf", "/usr/share/doc/libcgal-dev/data.tar.gz", "-C", dst, "data/meshes/" + name],
                       capture_output=True, text=True)
    check(p.returncode == 0, "CGAL %s (libcgal-demo): %s" % (name, p.stderr))
    return os.path.join(dst, "data", "meshes", name)


def test_cgal(ctl):
    for name, rot in [("mesh_with_colors.off", None), ("colored_tetra.ply", [{"axis": [1, 1, 0], "degrees": 35}])]:
        mesh = cgal(name)
        m = {"center": True, "fit": 2}
        if rot:
            m["rotate"] = rot
        path = write(os.path.join(tmp, name + ".json"), json.dumps({
            "version": 1.2, "materials": [{"kd": 0.9, "ks": 0.05}],
            "meshes": [dict(m, path=mesh)],
            "camera": {"width": 48, "height": 48}, "integrator": {"spp": 1}, "output": {"format": "float"}}))
        exr = os.path.join(tmp, name + ".exr")
        if not render(ctl, path, exr):
            continue
        img = read_rgb(exr)
        if img is None:
            continue
        px = [p for row in img for p in row]
        check(all(math.isfinite(v) for p in px for v in p), "%s: non-finite pixels" % name)
        red = sum(1 for r, g, b in px if r > 0.02 and r > 2 * b and r > 4 * g)
        blue = sum(1 for r, g, b in px if b > 0.02 and b > 2 * r and b > 4 * g)
        coloured = sum(1 for r, g, b in px if max(r, g, b) > 0.02 and max(r, g, b) > 2 * min(r, g, b) + 0.01)
        print("%s: %d red, %d blue, %d coloured of %d pixels" % (name, red, blue, coloured, len(px)))
        if name.endswith(".off"):
            check(red > 40 and blue > 200, "%s: red %d, blue %d pixels" % (name, red, blue))
        else:
            check(coloured > 40, "%s: %d coloured pixels" % (name, coloured))


def test_bad(ctl):
    cases = [
        (ply(os.path.join(tmp, "bad-range.ply"), float_colors=[(0, 0, 0), (1.5, 0, 0), (0, 0, 0), (0, 0, 0)]),
         None, "colour 1.5 is not in [0, 1]"),
        (write(os.path.join(tmp, "bad-int.off"), "COFF\n3 1 0\n0 0 0 255 0 0\n1 0 0 0 300 0\n0 1 0 0 0 255\n3 0 1 2\n"),
         None, "line 4: vertex 1: colour value 300 is not in [0, 255]"),
        (write(os.path.join(tmp, "bad-count.off"), "COFF\n3 1 0\n0 0 0 1 0 0\n1 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n"),
         None, "line 4: vertex 1 has 5 values, want 6 (x y z r g b [a])"),
        (write(os.path.join(tmp, "bad-index.off"), "COFF\n3 1 0\n0 0 0 1 0 0\n1 0 0 0 1 0\n0 1 0 0 0 1\n3 0 1 7\n"),
         None, "face 0: index 7 out of range (3 vertices)"),
        (ply(os.path.join(tmp, "none.ply"), colors=False), {"vertex_colors": True}, "has no vertex colours"),
    ]
    for mesh, extra, want in cases:
        rc, out, err = ctl.run("render", scene(mesh, extra, name="bad.json"), "--out", os.path.join(tmp, "bad.exr"))
        check(rc == 4 and want in err and os.path.basename(mesh) in err,
              "%s: rc %d, stderr %r, want %r" % (os.path.basename(mesh), rc, err, want))


def main():
    daemon = Daemon(BRDFD, tmp)
    try:
        ctl = Ctl(BRDFCTL, daemon.sock)
        test_quads(ctl)
        test_scene_ids(ctl)
        test_cgal(ctl)
        test_bad(ctl)
    finally:
        daemon.stop()
    shutil.rmtree(tmp, ignore_errors=True)
    finish("test_colors")


main()
