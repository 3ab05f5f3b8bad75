#!/usr/bin/env python3
"""Patient-space precision (issue #16): scenes far from zero render as at
the origin, through brdfctl and a real brdfd.

- A unit sphere shifted by 1e5 and 1e6 (camera, light shifted with it):
  against an independent double-precision reference of the Lambert image
  (bench/render/offset_precision.py, computed in Python) within 1e-5
  relative RMSE, equal to the unshifted render within 1e-5, depth too.
- An icosphere placed by "translate" (so brdfctl sends it relative to a
  double origin) with a clip plane (a cap), a point and a rect light, path
  integrator: shifted by 1e5 and 1e6 it equals the unshifted render within
  1e-5 relative; the clip plane really cuts (without it the image differs);
  compare requests give the same figures at 1e5 as at the origin.
- Bad input: a translate beyond max_abs_coordinate is named (exit 4).

Usage: test_precision.py BRDFCTL BRDFD SOURCE_ROOT
"""

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import brdftest  # noqa: E402
from brdftest import check  # noqa: E402

TOL = 1e-5


def main():
    brdfctl, brdfd, src = sys.argv[1:4]
    sys.path.insert(0, os.path.join(src, "bench", "render"))
    import offset_precision as op  # noqa: E402

    tmp = brdftest.temp_dir()
    d = brdftest.Daemon(brdfd, tmp)
    ctl = brdftest.Ctl(brdfctl, d.sock)
    try:
        ref = op.sphere_reference()
        mask = [r is not None for r in ref]
        ref_rgb = [(r, r, r) if r is not None else (0.0, 0.0, 0.0) for r in ref]
        check(sum(1 for r in ref if r) > 500, "the reference sphere covers pixels")
        v, f = op.icosphere()
        off_path = os.path.join(tmp, "ico.off")
        op.write_off(off_path, v, f)

        def run(scene, name, *extra):
            p = op.render(ctl.exe, d.sock, scene, os.path.join(tmp, name + ".json"), extra)
            check(p.returncode == 0, "%s: brdfctl render rc %d: %s" % (name, p.returncode, p.stderr[-400:]))
            return p

        base = {}
        for off in (0.0, 1e5, 1e6):
            exr = os.path.join(tmp, "sphere-%g.exr" % off)
            if run(op.sphere_scene(off, exr), "sphere-%g" % off).returncode != 0:
                continue
            rgb, z = op.read_channels(exr, "R,G,B"), op.read_channels(exr, "Z")
            e = op.rel_rmse(rgb, ref_rgb, mask)
            print("sphere at %g: relative RMSE %.3g against the double reference" % (off, e))
            check(e < TOL, "sphere at %g: relative RMSE %.3g against the double reference (< %g)" % (off, e, TOL))
            if off == 0:
                base["sphere"] = (rgb, z)
            else:
                e = op.rel_rmse(rgb, base["sphere"][0])
                check(e < TOL, "sphere at %g vs 0: relative RMSE %.3g" % (off, e))
                e = op.max_rel(z, base["sphere"][1])
                check(e < TOL, "sphere depth at %g vs 0: max relative difference %.3g" % (off, e))

        for off in (0.0, 1e5, 1e6):
            exr = os.path.join(tmp, "mesh-%g.exr" % off)
            if run(op.mesh_scene(off, exr, off_path), "mesh-%g" % off).returncode != 0:
                continue
            rgb, z = op.read_channels(exr, "R,G,B"), op.read_channels(exr, "Z")
            check(any(p[0] > 0 for p in rgb), "mesh at %g: something drawn" % off)
            if off == 0:
                base["mesh"] = (rgb, z)
                continue
            e = op.rel_rmse(rgb, base["mesh"][0])
            check(e < TOL, "mesh (clip plane, rect light, path) at %g vs 0: relative RMSE %.3g" % (off, e))
            e = op.max_rel(z, base["mesh"][1])
            check(e < TOL, "mesh depth at %g vs 0: max relative difference %.3g" % (off, e))

        # The clip plane (shifted with the scene) cuts: without it the image differs.
        exr = os.path.join(tmp, "mesh-noclip.exr")
        scene = op.mesh_scene(1e5, exr, off_path)
        del scene["clip"]
        if run(scene, "mesh-noclip").returncode == 0 and "mesh" in base:
            e = op.rel_rmse(op.read_channels(exr, "R,G,B"), base["mesh"][0])
            check(e > 1e-2, "the clip plane at 1e5 cuts the mesh (without it: relative RMSE %.3g)" % e)

        # Compare requests: the same figures far from zero.
        figs = {}
        for off in (0.0, 1e5):
            scene = op.mesh_scene(off, os.path.join(tmp, "cmp.exr"), off_path, integrator="direct", spp=1)
            path = os.path.join(tmp, "cmp-%g.json" % off)
            with open(path, "w") as fh:
                json.dump(scene, fh)
            rc, doc, err = ctl.json("compare", path, "--a", "exact:exact", "--b", "cs16:exact")
            check(rc == 0 and doc.get("rmse", 0) > 0, "compare at %g: rc %d %r %s" % (off, rc, doc, err))
            figs[off] = doc.get("rmse", 0)
        if figs.get(0.0):
            e = abs(figs[1e5] - figs[0.0]) / figs[0.0]
            check(e < 1e-3, "compare rmse at 1e5 %.6g vs 0 %.6g" % (figs[1e5], figs[0.0]))

        # Beyond max_abs_coordinate after placement: named, nothing sent.
        scene = op.mesh_scene(2e7, os.path.join(tmp, "far.exr"), off_path)
        del scene["clip"]
        path = os.path.join(tmp, "far.json")
        with open(path, "w") as fh:
            json.dump(scene, fh)
        rc, out, err = ctl.run("render", path)
        check(rc == 4 and "meshes[0]" in err and "max_abs_coordinate" in err, "translate 2e7: rc %d %r" % (rc, err))
    finally:
        d.stop()
    return brdftest.finish("client-precision")


if __name__ == "__main__":
    sys.exit(main())
