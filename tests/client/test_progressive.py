#!/usr/bin/env python3
"""brdfctl render --progressive (#14.5) through a real brdfd:

- --png-every 'prev-%03d.png': one numbered PNG per preview (the first
  pass at 1/4 size, then 1, 2, 4, 8 spp at full size), PNG headers read
  here; --json reports the frames and the daemon's frames_sent;
- the EXR is the same image (idiff -fail 0, OpenImageIO) as a render
  without --progressive;
- --png-every without %d: one file, replaced, holding the final preview,
  and no temporary file left beside it;
- bad input: a pattern with another % sequence, --progressive with an
  orbit: exit 2, nothing written.

usage: test_progressive.py BRDFCTL BRDFD SOURCE_ROOT"""

import glob
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, finish, png_size, temp_dir, write  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
tmp = temp_dir()
W, H = 64, 48
SCENE = {
    "version": 1.2,
    "materials": [{"name": "red", "model": "blinn", "n": 16, "kd": [0.6, 0.1, 0.1], "ks": 0.3}],
    "spheres": [{"center": [0, 0, 0], "radius": 0.8, "material": "red"}],
    "camera": {"eye": [0, 0, 4], "look_at": [0, 0, 0], "fov": 40, "width": W, "height": H},
    "lights": [{"type": "point", "position": [1, 1, 3], "intensity": 8}],
    "integrator": {"spp": 8, "seed": 5},
}


def same(a, b):
    p = subprocess.run(["idiff", "-fail", "0", "-warn", "0", a, b], capture_output=True, text=True)
    return p.returncode == 0


def main():
    d = Daemon(BRDFD, tmp)
    try:
        ctl = Ctl(BRDFCTL, d.sock)
        sc = write(os.path.join(tmp, "s.json"), json.dumps(SCENE))
        prog, plain = os.path.join(tmp, "prog.exr"), os.path.join(tmp, "plain.exr")
        pat = os.path.join(tmp, "prev-%03d.png")
        rc, doc, err = ctl.json("render", "--no-progress", "--png-every", pat, "-o", prog, sc)
        check(rc == 0, "progressive render: exit %d, %s" % (rc, err))
        files = sorted(glob.glob(os.path.join(tmp, "prev-*.png")))
        names = [os.path.basename(f) for f in files]
        rep = doc.get("report", {})
        sent, dropped = rep.get("frames_sent"), rep.get("frames_dropped", 0)
        # The daemon drops a preview that a slow reader has not taken yet
        # (a newer one replaces it; docs/daemon.md), as under memcheck: each
        # file is named by its frame's sequence number, so a dropped frame
        # leaves a gap, and the final frame is always sent.
        check(sent is not None and sent + dropped == 5, "frames sent + dropped = 5: %s" % rep)
        check(len(names) == sent and set(names) <= {"prev-%03d.png" % i for i in range(1, 6)} and
              "prev-005.png" in names, "one numbered preview per frame sent, the final one last: %s" % names)
        if "prev-001.png" in names:
            check(png_size(files[0]) == (16, 12), "first pass 16x12: %s" % (png_size(files[0]),))
        for f in files:
            if not f.endswith("prev-001.png"):
                check(png_size(f) == (W, H), "%s: %dx%d" % (f, W, H))
        pj = doc.get("progressive", {})
        check(pj.get("frames") == sent and pj.get("last_spp") == 8 and pj.get("last_final") is True,
              "--json progressive: %s" % pj)
        rc, _, err = ctl.run("render", "--no-progress", "-o", plain, sc)
        check(rc == 0, "plain render: %s" % err)
        check(same(prog, plain), "progressive EXR = plain EXR (idiff -fail 0)")

        live = os.path.join(tmp, "live", "view.png")
        os.mkdir(os.path.dirname(live))
        rc, _, err = ctl.run("render", "--no-progress", "--png-every", live, "--every-spp", "2",
                             "-o", os.path.join(tmp, "live.exr"), sc)
        check(rc == 0, "--png-every FILE: %s" % err)
        check(os.listdir(os.path.dirname(live)) == ["view.png"], "one file, no temporaries: %s"
              % os.listdir(os.path.dirname(live)))
        check(png_size(live) == (W, H), "the replaced file holds the final, full-size preview")

        bad = os.path.join(tmp, "bad")
        os.mkdir(bad)
        rc, _, err = ctl.run("render", "--png-every", os.path.join(bad, "x%s.png"), "-o",
                             os.path.join(bad, "x.exr"), sc)
        check(rc == 2 and "--png-every" in err, "pattern with %%s: exit 2 naming --png-every (%d, %s)" % (rc, err))
        rc, _, err = ctl.run("render", "--progressive", "--orbit", "2", "-o", os.path.join(bad, "o.exr"), sc)
        check(rc == 2 and "--progressive" in err, "--progressive --orbit: exit 2 (%d, %s)" % (rc, err))
        check(os.listdir(bad) == [], "nothing written for bad input: %s" % os.listdir(bad))
    finally:
        d.stop()
    finish("test_progressive")


main()
