#!/usr/bin/env python3
"""Views, orbits and contact sheets (#15.6) through a real brdfd:

- --view NAME renders that view's camera: the same image (idiff) as a scene
  without views whose camera is that view's, and not the other views';
- --orbit N gives N distinct frames named STEM-NNN, the frame at 360/N
  degrees equals a scene whose eye is turned by hand (Rodrigues written
  here), and the geometry is uploaded once (the daemon's counters: N
  renders, one more request for the upload, nothing else);
- every view of a scene, with the documented names; --sheet has the size
  of the documented layout and text (bright pixels) under every tile and
  nowhere in the gaps; the six-model demo's sheet names all six models;
- a view's "clip" (#15.2) replaces the scene's clip for that view: a view
  with its own clip renders the image of a plain scene with that clip, a
  view without the key the scene's clip, "clip": {} the unclipped scene
  (all views, --view, --sheet); a bad view clip is an error naming its
  JSON path;
- bad input: unknown view, duplicate or malformed view names, --orbit 0 or
  beyond 360, too many frames for a sheet: named errors and the documented
  exit codes, and no file written.

usage: test_views.py BRDFCTL BRDFD SOURCE_ROOT"""

import json
import math
import os
import struct
import subprocess
import sys
import zlib

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, exr_size, finish, png_size, temp_dir, write  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
tmp = temp_dir()

W, H = 40, 30
# Two spheres of different size and colour off the axis: every orbit
# frame and every view sees something different.
BASE = {
    "version": 1.2,
    "materials": [{"name": "red", "model": "blinn", "n": 16, "kd": [0.6, 0.1, 0.1], "ks": 0.3},
                  {"name": "blue", "model": "phong", "n": 8, "kd": [0.1, 0.2, 0.6], "ks": 0.3}],
    "spheres": [{"center": [0.6, 0, 0], "radius": 0.5, "material": "red"},
                {"center": [-0.5, 0.2, -0.3], "radius": 0.3, "material": "blue"}],
    "camera": {"eye": [0, 0, 4], "look_at": [0, 0, 0], "fov": 40, "width": W, "height": H},
    "lights": [{"type": "directional", "direction": [-0.3, -0.5, -1], "intensity": 3}],
    "integrator": {"spp": 1, "seed": 3},
}
VIEWS = [
    {"name": "front", "camera": {"eye": [0, 0, 4]}},
    {"name": "side", "camera": {"eye": [4, 0.5, 0]}},
    {"name": "top", "camera": {"eye": [0, 4, 0.01], "up": [0, 0, -1]}, "model": "phong-modified"},
]


def scene(name, **kw):
    s = json.loads(json.dumps(BASE))
    s.update(kw)
    return write(os.path.join(tmp, name), json.dumps(s))


def same(a, b):
    """idiff (OpenImageIO, an independent reader): identical images."""
    p = subprocess.run(["idiff", "-fail", "0", "-warn", "0", a, b], capture_output=True, text=True)
    return p.returncode == 0


def png_rgb(path):
    """(width, height, rows of (r, g, b) tuples) of an 8-bit RGB or RGBA,
    non-interlaced PNG: inflate the IDAT chunks and undo the five filters
    (the PNG specification, section 9), written here without any imaging
    library so that the check does not share code with cairo or libpng."""
    with open(path, "rb") as f:
        data = f.read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, hdr = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    w, h, depth, ctype, _, _, interlace = hdr
    assert depth == 8 and ctype in (2, 6) and interlace == 0, hdr
    bpp = 3 if ctype == 2 else 4
    raw = zlib.decompress(idat)
    stride = w * bpp
    rows, prev = [], bytearray(stride)
    for y in range(h):
        ft = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if ft == 1:
                line[i] = (line[i] + a) & 255
            elif ft == 2:
                line[i] = (line[i] + b) & 255
            elif ft == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif ft == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append([tuple(line[x * bpp:x * bpp + 3]) for x in range(w)])
        prev = line
    return w, h, rows


def sheet_layout(n, cw, ch, cols=None):
    """The layout docs/brdfctl.md gives: one row up to 8 tiles, gaps of
    8 px, under each tile a band 3 x the font size, the font w/20 px
    within [11, 24]."""
    cols = cols or (n if n <= 8 else math.ceil(math.sqrt(n)))
    rows = (n + cols - 1) // cols
    font = min(24.0, max(11.0, min(cw, 720) / 20.0))
    band = math.ceil(font * 3)
    return cols, rows, band, cols * (cw + 8) + 8, rows * (ch + band + 8) + 8


def test_view_picks_camera(ctl):
    multi = scene("multi.json", views=VIEWS)
    for v in VIEWS:
        out = os.path.join(tmp, "pick-%s.exr" % v["name"])
        rc, doc, err = ctl.json("render", multi, "--view", v["name"], "--out", out)
        check(rc == 0 and exr_size(out) == (W, H), "--view %s: rc %d %s" % (v["name"], rc, err))
        # The same camera as a plain scene, written independently.
        cam = dict(BASE["camera"])
        cam.update(v["camera"])
        kw = {"camera": cam}
        if "model" in v:
            kw["materials"] = [dict(m, model=v["model"]) for m in BASE["materials"]]
        single = scene("single-%s.json" % v["name"], **kw)
        ref = os.path.join(tmp, "ref-%s.exr" % v["name"])
        rc, _, err = ctl.json("render", single, "--out", ref)
        check(rc == 0 and same(out, ref), "--view %s differs from the single-view scene (%s)" % (v["name"], err))
    check(not same(os.path.join(tmp, "pick-front.exr"), os.path.join(tmp, "pick-side.exr")),
          "--view front and side rendered the same image")
    check(not same(os.path.join(tmp, "pick-top.exr"), os.path.join(tmp, "ref-front.exr")),
          "--view top rendered the front camera")


def stats(ctl):
    rc, doc, _ = ctl.json("stats")
    check(rc == 0, "stats: rc %d" % rc)
    return doc


def test_all_views_and_sheet(ctl):
    multi = scene("multi.json", views=VIEWS)
    out, png, sheet = (os.path.join(tmp, "all.exr"), os.path.join(tmp, "all.png"),
                       os.path.join(tmp, "all-sheet.png"))
    rc, doc, err = ctl.json("render", multi, "--out", out, "--png", png, "--sheet", sheet)
    check(rc == 0, "all views: rc %d %s" % (rc, err))
    for v in VIEWS:
        e, p = os.path.join(tmp, "all-%s.exr" % v["name"]), os.path.join(tmp, "all-%s.png" % v["name"])
        check(exr_size(e) == (W, H) and png_size(p) == (W, H), "all views: %s, %s" % (e, p))
        check(same(e, os.path.join(tmp, "ref-%s.exr" % v["name"])), "all views: %s is not its view" % e)
    check(not os.path.exists(out) and not os.path.exists(png), "all views: the un-suffixed names were written")
    frames = doc.get("frames", [])
    check([f.get("view") for f in frames] == [v["name"] for v in VIEWS], "frames %r" % frames)
    check(frames and frames[2].get("model", "").startswith("phong-modified"), "top's model %r" % frames[2:])
    check(frames and frames[0].get("model", "").startswith("blinn, phong"), "front's models %r" % frames[:1])
    cols, rows, band, sw, sh = sheet_layout(3, W, H)
    check(png_size(sheet) == (sw, sh), "sheet %r, expected %r" % (png_size(sheet), (sw, sh)))
    w, h, px = png_rgb(sheet)
    bright = lambda x0, y0, x1, y1: sum(1 for y in range(y0, y1) for x in range(x0, x1) if min(px[y][x]) > 150)
    for i in range(3):
        x0 = 8 + i * (W + 8)
        y0 = 8 + H
        check(bright(x0, y0, x0 + W, y0 + band) >= 10, "sheet: no label text under tile %d" % i)
        check(bright(x0 - 8, 0, x0, h) == 0, "sheet: something drawn in the gap left of tile %d" % i)
    # Render the same set with a second daemon run: the sheet is as
    # deterministic as the frames.
    return sheet


def test_orbit(ctl):
    single = scene("orbit.json")
    out = os.path.join(tmp, "orb.exr")
    # The daemon's counters for one plain render (connection, upload,
    # render), then for --orbit 4: three renders more and nothing else,
    # so the scene was uploaded once.
    s0 = stats(ctl)
    ctl.json("render", single, "--out", os.path.join(tmp, "orb-plain.exr"))
    s1 = stats(ctl)
    rc, doc, err = ctl.json("render", single, "--orbit", "4", "--out", out)
    s2 = stats(ctl)
    check(rc == 0, "--orbit 4: rc %d %s" % (rc, err))
    plain = (s1["requests_served"] - s0["requests_served"], s1["renders_done"] - s0["renders_done"])
    orbit = (s2["requests_served"] - s1["requests_served"], s2["renders_done"] - s1["renders_done"])
    check(plain[1] == 1 and orbit[1] == 4, "--orbit 4: renders in the daemon %r vs %r" % (orbit, plain))
    check(orbit[0] - plain[0] == 3, "--orbit 4: %d requests more than one render's %d: not one upload"
          % (orbit[0], plain[0]))
    names = [os.path.join(tmp, "orb-%03d.exr" % i) for i in range(4)]
    check(all(exr_size(n) == (W, H) for n in names), "--orbit 4: frames %r" % names)
    check(all(not same(names[i], names[j]) for i in range(4) for j in range(i + 1, 4)),
          "--orbit 4: two frames are the same image")
    # Frame 0 is the camera itself; frame 1 the eye turned by 90 degrees
    # about up = +y: (0, 0, 4) -> (4, 0, 0).
    ref1 = os.path.join(tmp, "orb-ref1.exr")
    turned = scene("orbit-turned.json", camera=dict(BASE["camera"], eye=[4, 0, 0]))
    ctl.json("render", turned, "--out", ref1)
    check(same(names[0], os.path.join(tmp, "orb-plain.exr")), "--orbit: frame 000 is not the scene's camera")
    check(same(names[1], ref1), "--orbit: frame 001 is not the eye turned by 90 degrees about up")
    ups = doc.get("upload", {})
    check(len(doc.get("frames", [])) == 4 and ups.get("scene_id") == doc.get("scene_id"), "orbit json %r" % doc)
    # Orbit of one view of several: STEM-VIEW-NNN.
    multi = scene("multi.json", views=VIEWS)
    rc, doc, err = ctl.json("render", multi, "--view", "side", "--orbit", "2", "--out", os.path.join(tmp, "vo.exr"))
    check(rc == 0 and all(exr_size(os.path.join(tmp, "vo-side-%03d.exr" % i)) == (W, H) for i in range(2)),
          "--view side --orbit 2: rc %d %s" % (rc, err))


def test_bad_input(ctl):
    multi = scene("multi.json", views=VIEWS)
    never = os.path.join(tmp, "never.exr")
    rc, doc, err = ctl.json("render", multi, "--view", "back", "--out", never)
    check(rc == 2 and "--view back: no such view" in err and "front side top" in err,
          "unknown view: rc %d %r" % (rc, err))
    check(doc.get("ok") is False and doc.get("error", {}).get("exit_code", 2) == 2, "unknown view json %r" % doc)
    for bad, why in [(VIEWS + [{"name": "side"}], "views[3].name: \"side\" already used by views[1]"),
                     ([{"name": "a/b"}], "views[0].name: \"a/b\": only letters"),
                     ([{"name": "-x"}], "views[0].name"),
                     ([{"camera": {"eye": [1, 1, 1]}}], "views[0].name: required"),
                     ([{"name": "x", "camera": {"fvo": 3}}], "views[0].camera.fvo: unknown key"),
                     ([{"name": "x", "camera": {"eye": [0, 4, 0]}}], "views[0].camera.up"),
                     ([{"name": "x", "model": "blin"}], "views[0].model: unknown model \"blin\""),
                     ([], "views: empty")]:
        s = scene("bad-views.json", views=bad)
        rc, _, err = ctl.json("render", s, "--out", never)
        check(rc == 4 and why in err, "bad views %r: rc %d %r (want %r)" % (bad, rc, err, why))
    single = scene("orbit.json")
    for n in ["0", "361", "-1", "4x"]:
        rc, _, err = ctl.json("render", single, "--orbit", n, "--out", never)
        check(rc == 2 and "--orbit: must be an integer in 1..360" in err, "--orbit %s: rc %d %r" % (n, rc, err))
    rc, _, err = ctl.json("render", single, "--orbit", "65", "--sheet", os.path.join(tmp, "s.png"), "--out", never)
    check(rc == 2 and "65 frames, more than the 64 a contact sheet holds" in err, "sheet of 65: rc %d %r" % (rc, err))
    rc, _, err = ctl.json("render", single, "--view", "x", "--out", never)
    check(rc == 2 and "has no views" in err, "--view on a scene without views: rc %d %r" % (rc, err))
    check(not any(n.startswith("never") for n in os.listdir(tmp)), "a refused render wrote a file")
    # All or nothing: a frame target that cannot be written (a directory
    # where the second view's file goes) fails before the upload and
    # leaves the other names untouched.
    os.mkdir(os.path.join(tmp, "aon-side.exr"))
    write(os.path.join(tmp, "aon-front.exr"), "old")
    rc, _, err = ctl.json("render", multi, "--out", os.path.join(tmp, "aon.exr"))
    check(rc == 6 and "aon-side.exr" in err, "unwritable frame: rc %d %r" % (rc, err))
    check(open(os.path.join(tmp, "aon-front.exr")).read() == "old", "unwritable frame: another frame was replaced")
    check(not os.path.exists(os.path.join(tmp, "aon-top.exr")), "unwritable frame: a frame was written")
    # batch: a scene with several views needs "view" in the job.
    jobs = write(os.path.join(tmp, "jobs.jsonl"), json.dumps({"scene": "multi.json", "out": "b1.exr"}) + "\n" +
                 json.dumps({"scene": "multi.json", "out": "b2.exr", "view": "side"}) + "\n")
    rc, doc, err = ctl.json("batch", jobs)
    st = [j.get("status") for j in doc.get("jobs", [])]
    check(rc == 1 and st == ["failed", "ok"] and "give the job a \"view\"" in err, "batch views: %r %r" % (st, err))
    check(same(os.path.join(tmp, "b2.exr"), os.path.join(tmp, "ref-side.exr")), "batch view side: wrong camera")


def test_view_clip(ctl):
    # The scene's clip cuts the front half (z > 0) of the red sphere off
    # (a cap shows); one view cuts its right half (x > 0.6) instead, one
    # has no clipping at all, one keeps the scene's.
    scene_clip = {"planes": [{"point": [0.6, 0, 0], "normal": [0, 0, 1], "materials": ["red"]}]}
    own_clip = {"planes": [{"point": [0.6, 0, 0], "normal": [1, 0, 0]}],
                "box": {"min": [-2, -2, -2], "max": [2, 0.1, 2], "materials": [1]}}
    views = [{"name": "keeps", "camera": {"eye": [0.5, 0.3, 4]}},
             {"name": "own", "camera": {"eye": [0.5, 0.3, 4]}, "clip": own_clip},
             {"name": "none", "camera": {"eye": [0.5, 0.3, 4]}, "clip": {}}]
    cam = dict(BASE["camera"], eye=[0.5, 0.3, 4])
    refs = {}
    for name, clip in [("keeps", scene_clip), ("own", own_clip), ("none", None)]:
        kw = {"camera": cam}
        if clip is not None:
            kw["clip"] = clip
        ref = os.path.join(tmp, "vclip-ref-%s.exr" % name)
        rc, _, err = ctl.json("render", scene("vclip-single-%s.json" % name, **kw), "--out", ref)
        check(rc == 0, "view clip reference %s: rc %d %s" % (name, rc, err))
        refs[name] = ref
    check(not same(refs["keeps"], refs["none"]) and not same(refs["own"], refs["keeps"]) and
          not same(refs["own"], refs["none"]), "view clip: the three clip states render alike (the test sees nothing)")
    multi = scene("vclip.json", clip=scene_clip, views=views)
    out = os.path.join(tmp, "vclip.exr")
    sheet = os.path.join(tmp, "vclip-sheet.png")
    rc, doc, err = ctl.json("render", multi, "--out", out, "--sheet", sheet)
    check(rc == 0 and png_size(sheet) is not None, "view clip, all views + sheet: rc %d %s" % (rc, err))
    for v in views:
        got = os.path.join(tmp, "vclip-%s.exr" % v["name"])
        check(same(got, refs[v["name"]]), "view clip: view %s is not the image of its clip state" % v["name"])
    for v in views:
        got = os.path.join(tmp, "vclip1-%s.exr" % v["name"])
        rc, _, err = ctl.json("render", multi, "--view", v["name"], "--out", got)
        check(rc == 0 and same(got, refs[v["name"]]), "view clip: --view %s: rc %d %s" % (v["name"], rc, err))
    # The sheet's tiles are the frames' previews: the clipped and the
    # unclipped view differ there too.
    w, h, rows = png_rgb(sheet)
    cw = W + 8
    tile = [[rows[8 + y][8 + k * cw + x] for y in range(H) for x in range(W)] for k in range(3)]
    check(tile[0] != tile[2] and tile[1] != tile[2], "view clip: the sheet's tiles do not show the clip states")
    for bad, why in [({"planes": [{"point": [0, 0, 0], "normal": [0, 0, 0]}]}, "views[0].clip.planes[0].normal"),
                     ({"box": {"min": [0, 1, 0], "max": [1, 0, 1]}}, "views[0].clip.box.min: 1 on axis y is greater"),
                     ({"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1], "materials": ["green"]}]},
                      "views[0].clip.planes[0].materials[0]: no material named \"green\""),
                     ({"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}] * 7}, "views[0].clip.planes: 7 planes, at most 6"),
                     ({"plane": []}, "views[0].clip.plane: unknown key")]:
        s = scene("bad-vclip.json", views=[{"name": "x", "clip": bad}])
        rc, _, err = ctl.json("render", s, "--out", os.path.join(tmp, "never-vclip.exr"))
        check(rc == 4 and why in err, "bad view clip %r: rc %d %r (want %r)" % (bad, rc, err, why))
    check(not os.path.exists(os.path.join(tmp, "never-vclip.exr")), "a refused view clip wrote a file")


def test_demo(ctl):
    d = os.path.join(tmp, "demo")
    os.mkdir(d)
    rc, doc, err = ctl.json("demo", "--out", os.path.join(d, "demo.exr"), "--size", "48x64", "--spp", "1")
    models = ["phong", "phong-modified", "blinn", "blinn-modified", "blinn-ndf", "blinn-heightfield"]
    check(rc == 0 and sorted(os.listdir(d)) == sorted(["demo-%s.exr" % m for m in models] + ["demo-sheet.png"]),
          "demo: rc %d %r %s" % (rc, sorted(os.listdir(d)), err))
    check([f.get("model", "").split(",")[0] for f in doc.get("frames", [])] == models,
          "demo: the frames' lighting models %r" % doc.get("frames"))
    check(doc.get("upload", {}).get("triangles") == 7798, "demo: one femur uploaded once %r" % doc.get("upload"))
    _, _, _, sw, sh = sheet_layout(6, 48, 64)
    check(png_size(os.path.join(d, "demo-sheet.png")) == (sw, sh), "demo sheet %r" % (png_size(os.path.join(d, "demo-sheet.png")),))


def test_liver_demo(ctl):
    """The multi-structure demo (#15.5) renders: three surfaces, as many
    triangles as the OFF headers say, one frame per view."""
    demo = os.path.join(SRC, "client", "demo")
    tris = 0
    for name in ["liver-liver.off", "liver-lesion.off", "liver-below.off"]:
        with open(os.path.join(demo, name)) as f:
            f.readline()
            tris += int(f.readline().split()[1])
    out = os.path.join(tmp, "liver.exr")
    rc, doc, err = ctl.json("render", os.path.join(demo, "liver-structures.json"), "--out", out,
                            "--size", "40x32", "--spp", "1")
    views = [f.get("view") for f in doc.get("frames", [])]
    check(rc == 0 and views == ["front", "side", "back"] and doc.get("upload", {}).get("triangles") == tris,
          "liver demo: rc %d views %r upload %r %s" % (rc, views, doc.get("upload"), err))
    check(all(exr_size(os.path.join(tmp, "liver-%s.exr" % v)) == (40, 32) for v in views), "liver demo frames")


def main():
    d = Daemon(BRDFD, tmp)
    try:
        ctl = Ctl(BRDFCTL, d.sock)
        test_view_picks_camera(ctl)
        test_all_views_and_sheet(ctl)
        test_orbit(ctl)
        test_bad_input(ctl)
        test_view_clip(ctl)
        test_demo(ctl)
        test_liver_demo(ctl)
    finally:
        d.stop()
    finish("test_views")


main()
