#!/usr/bin/env python3
"""Volumes in scene files through the real brdfctl and brdfd (issue 16, "In"):
a NIfTI label map with three labels renders as three coloured structures in
patient space with one command; a volume with an asymmetric marker renders
on the correct side whichever way its file writes the geometry (NIfTI sform,
qform with qfac -1, NRRD in LPS, RAS and with rotated axes), and in RAS on
the other side; a DICOM series (pydicom's sample CT) lands where pydicom
puts its voxels; the committed CGAL fixtures agree between their NIfTI and
NRRD forms; bad volumes are refused with exit 4, named, and nothing sent.

The test volumes are written by tests/client/volwrite.py (standard library,
from the format specifications), and every expected position is computed
here from the affine the file was written with, not by brdfctl's code.

usage: test_volumes.py BRDFCTL BRDFD SOURCE_ROOT"""

import glob
import gzip
import json
import math
import os
import shutil
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, finish, temp_dir, write  # noqa: E402
import volwrite  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
FIXTURES = os.path.join(SRC, "tests", "client", "volumes")
PYDICOM_FILES = "/usr/lib/python3/dist-packages/pydicom/data/test_files"
tmp = temp_dir()


def boxes_volume(dims, boxes):
    """Flat voxel list (x fastest): boxes = [(label, (i0, i1), (j0, j1), (k0, k1))], inclusive."""
    nx, ny, nz = dims
    v = [0] * (nx * ny * nz)
    for label, (i0, i1), (j0, j1), (k0, k1) in boxes:
        for k in range(k0, k1 + 1):
            for j in range(j0, j1 + 1):
                base = (k * ny + j) * nx
                for i in range(i0, i1 + 1):
                    v[base + i] = label
    return v


def apply(A, p):
    """3x4 affine (rows) applied to a point."""
    return [sum(A[r][c] * p[c] for c in range(3)) + A[r][3] for r in range(3)]


def expected_bounds(A_lps, box):
    """LPS bounds of a box of voxels: its surface lies half a voxel outside
    the voxel centres (discrete flying edges cuts halfway; no smoothing)."""
    _, (i0, i1), (j0, j1), (k0, k1) = box
    corners = [apply(A_lps, (i, j, k)) for i in (i0 - 0.5, i1 + 0.5) for j in (j0 - 0.5, j1 + 0.5)
               for k in (k0 - 0.5, k1 + 0.5)]
    return [min(c[r] for c in corners) for r in range(3)], [max(c[r] for c in corners) for r in range(3)]


def ras_to_lps(A):
    return [[-v for v in A[0]], [-v for v in A[1]], list(A[2])]


def read_ppm(path):
    with open(path, "rb") as f:
        data = f.read()
    parts = data.split(maxsplit=4)
    assert parts[0] == b"P6", parts[0]
    w, h = int(parts[1]), int(parts[2])
    pix = parts[4][:w * h * 3]
    return w, h, pix


def render_rgb(ctl, scene, name):
    """Renders scene; returns (rc, --json doc, stderr, (w, h, pixels)) with the
    pixels read from the PNG by OpenImageIO (oiiotool to PPM). The PNG is kept
    under the test's folder for a look."""
    png = os.path.join(tmp, name + ".png")
    rc, doc, err = ctl.json("render", scene, "--out", os.path.join(tmp, name + ".exr"), "--png", png)
    if rc != 0:
        return rc, doc, err, None
    ppm = os.path.join(tmp, name + ".ppm")
    p = subprocess.run(["oiiotool", png, "--ch", "R,G,B", "-o", ppm], capture_output=True, text=True, timeout=120)
    check(p.returncode == 0, "oiiotool %s: %s" % (png, p.stderr))
    return rc, doc, err, read_ppm(ppm)


def count_colour(img, pred, x0, x1):
    """Pixels in columns [x0, x1) whose (r, g, b) satisfy pred."""
    w, h, pix = img
    n = 0
    for y in range(h):
        for x in range(x0, x1):
            o = 3 * (y * w + x)
            if pred(pix[o], pix[o + 1], pix[o + 2]):
                n += 1
    return n


def redish(r, g, b):
    return r > 40 and r > 2 * g and r > 2 * b


def greenish(r, g, b):
    return g > 40 and g > 2 * r and g > 2 * b


def blueish(r, g, b):
    return b > 40 and b > 2 * r and b > 2 * g


def anterior_camera(centre, dist=600.0, w=96, h=64, fov=30):
    """Looking at the patient's front (from -y in LPS), head up: the
    patient's left (+x) appears on the image's right (radiological view)."""
    return {"eye": [centre[0], centre[1] - dist, centre[2]], "look_at": list(centre), "up": [0, 0, 1],
            "fov": fov, "width": w, "height": h}


LIGHTS = [{"type": "directional", "direction": [0, 1, 0], "intensity": 3.0},
          {"type": "environment", "radiance": 0.3, "shadows": False}]


def test_three_labels(ctl):
    """Three labels, three structures in patient space, one command."""
    dims = (40, 30, 20)
    # sform (RAS): i -> RAS -x (towards the patient's left), j -> superior,
    # k -> anterior; anisotropic voxels, a CT-like offset.
    A_ras = [(-1.5, 0, 0, 30.0), (0, 0, 2.5, -40.0), (0, 2.0, 0, 100.0)]
    A = ras_to_lps(A_ras)
    boxes = [(1, (4, 9), (8, 21), (5, 14)), (2, (17, 22), (8, 21), (5, 14)), (3, (30, 35), (8, 21), (5, 14))]
    vol = volwrite.nifti1(os.path.join(tmp, "three.nii.gz"), dims, boxes_volume(dims, boxes), "uint8",
                          pixdim=(1.5, 2.0, 2.5), sform=A_ras)
    write(os.path.join(tmp, "three.ctbl"),
          "# 3D Slicer colour table\n1 right_thing 255 0 0 255\n2 middle_thing 0 255 0 255\n3 left_thing 0 0 255 255\n")
    lo, hi = expected_bounds(A, boxes[0])[0], expected_bounds(A, boxes[2])[1]
    centre = [(a + b) / 2 for a, b in zip(lo, hi)]
    scene = write(os.path.join(tmp, "three.json"), json.dumps({
        "version": 1.2,
        "materials": [{"kd": 0.6, "ks": 0.1, "n": 16}],
        "volumes": [{"path": "three.nii.gz", "colors": "three.ctbl", "smooth": 0,
                     "labels": ["right_thing", 2, {"label": "left_thing"}]}],
        "camera": anterior_camera(centre, 90.0), "lights": LIGHTS, "integrator": {"spp": 2}}))
    rc, doc, err, img = render_rgb(ctl, scene, "three")
    if not check(rc == 0, "three labels: rc %d %s" % (rc, err)):
        return
    surf = doc.get("volumes", [])
    check([s["label"] for s in surf] == [1, 2, 3], "three labels: surfaces %r" % surf)
    check([s["name"] for s in surf] == ["right_thing", "middle_thing", "left_thing"], "names: %r" % surf)
    check(len({s["material"] for s in surf}) == 3, "one material per label: %r" % surf)
    for s, box in zip(surf, boxes):
        elo, ehi = expected_bounds(A, box)
        err_mm = max(max(abs(a - b) for a, b in zip(s["bounds_min"], elo)),
                     max(abs(a - b) for a, b in zip(s["bounds_max"], ehi)))
        check(err_mm < 1e-3, "label %d: bounds %r..%r, expected %r..%r (patient space, mm)" % (
            s["label"], s["bounds_min"], s["bounds_max"], elo, ehi))
    w = img[0]
    # Label 1 is on the patient's right: the image's left third; 3 the right third.
    thirds = [(0, w // 3), (w // 3, 2 * w // 3), (2 * w // 3, w)]
    for (x0, x1), (want, pred) in zip(thirds, [("red", redish), ("green", greenish), ("blue", blueish)]):
        here = count_colour(img, pred, x0, x1)
        others = [count_colour(img, p, x0, x1) for p in (redish, greenish, blueish) if p is not pred]
        check(here > 20 and max(others) == 0, "columns %d..%d: %d %s pixels, others %r" % (x0, x1, here, want, others))


def marker_volume(dims, marker_at_high_i):
    """A body (label 1) and a small marker (label 2) beside it on one side of i."""
    nx, ny, nz = dims
    body = (1, (6, nx - 7), (4, ny - 5), (4, nz - 5))
    mi = (nx - 5, nx - 3) if marker_at_high_i else (2, 4)
    marker = (2, mi, (ny // 2 - 1, ny // 2 + 1), (nz // 2 - 1, nz // 2 + 1))
    return boxes_volume(dims, [body, marker])


def check_marker_side(ctl, name, path, want_side, space="LPS"):
    write(os.path.join(tmp, "marker.ctbl"), "1 body 230 230 230 255\n2 marker 255 0 0 255\n")
    scene = write(os.path.join(tmp, name + ".json"), json.dumps({
        "version": 1.2, "materials": [{"kd": 0.6, "ks": 0.1}],
        "volumes": [{"path": os.path.basename(path), "colors": "marker.ctbl", "space": space, "smooth": 5}],
        "camera": {"eye": [0, -500, 0], "look_at": [0, 0, 0], "up": [0, 0, 1], "fov": 20, "width": 64, "height": 48},
        "lights": LIGHTS, "integrator": {"spp": 1}}))
    rc, doc, err, img = render_rgb(ctl, scene, name)
    if not check(rc == 0, "%s: rc %d %s" % (name, rc, err)):
        return
    w = img[0]
    left = count_colour(img, redish, 0, w // 2)
    right = count_colour(img, redish, w // 2, w)
    got = "right" if right > 0 and left == 0 else "left" if left > 0 and right == 0 else "unclear"
    check(got == want_side, "%s: marker (the patient's left) on the image's %s (red pixels left %d, right %d), expected %s"
          % (name, got, left, right, want_side))


def test_marker_side(ctl):
    """The marker is on the patient's left in every file: in LPS and an
    anterior view it is on the image's right; in RAS (x flipped) on the left."""
    dims = (24, 16, 16)
    s = 4.0
    half = [(d - 1) * s / 2 for d in dims]
    # NIfTI sform: i -> RAS +x (towards the patient's right): the marker at low i is on the left.
    volwrite.nifti1(os.path.join(tmp, "m-sform.nii"), dims, marker_volume(dims, False), "uint8", pixdim=(s, s, s),
                    sform=[(s, 0, 0, -half[0]), (0, s, 0, -half[1]), (0, 0, s, -half[2])])
    check_marker_side(ctl, "m-sform", os.path.join(tmp, "m-sform.nii"), "right")
    # NIfTI qform, qfac -1 (the slice axis reversed: k -> inferior).
    volwrite.nifti1(os.path.join(tmp, "m-qform.nii.gz"), dims, marker_volume(dims, True), "uint8",
                    pixdim=(s, s, s), qform=([[1, 0, 0], [0, 1, 0], [0, 0, 1]], (-half[0], -half[1], half[2])), qfac=-1.0)
    # (qform with R = identity: i -> +x RAS, so the marker at high i is on the right.)
    check_marker_side(ctl, "m-qform", os.path.join(tmp, "m-qform.nii.gz"), "left")
    # NRRD in LPS: i -> +x = the patient's left.
    volwrite.nrrd(os.path.join(tmp, "m-lps.nrrd"), dims, marker_volume(dims, True), "uint8",
                  directions=[(s, 0, 0), (0, s, 0), (0, 0, s)], origin=[-h for h in half])
    check_marker_side(ctl, "m-lps", os.path.join(tmp, "m-lps.nrrd"), "right")
    # The same file in RAS: the patient's left is -x, on the image's left.
    check_marker_side(ctl, "m-lps-as-ras", os.path.join(tmp, "m-lps.nrrd"), "left", space="RAS")
    # NRRD in RAS: i -> +x = the patient's right; marker at low i = left.
    volwrite.nrrd(os.path.join(tmp, "m-ras.nhdr"), dims, marker_volume(dims, False), "uint8",
                  space="right-anterior-superior", directions=[(s, 0, 0), (0, s, 0), (0, 0, s)],
                  origin=[-h for h in half], detached=True)
    check_marker_side(ctl, "m-ras", os.path.join(tmp, "m-ras.nhdr"), "right")
    # NRRD in LPS with the axes rotated: i -> -y (anterior), j -> +x (left);
    # the marker varies along i, so it ends up in front, not beside: put it on j.
    dims2 = (16, 24, 16)
    v = [0] * (16 * 24 * 16)
    body = (1, (4, 11), (6, 17), (4, 11))
    marker = (2, (7, 9), (19, 21), (7, 9))
    v = boxes_volume(dims2, [body, marker])
    volwrite.nrrd(os.path.join(tmp, "m-rot.nrrd"), dims2, v, "uint8",
                  directions=[(0, -s, 0), (s, 0, 0), (0, 0, s)], origin=(-46, 30, -30))
    check_marker_side(ctl, "m-rot", os.path.join(tmp, "m-rot.nrrd"), "right")


def test_fixtures(ctl):
    """CGAL's liver (labels) and skull (scalar): the NIfTI (RAS sform) and
    NRRD (LPS) forms of each give the same surfaces in patient space."""
    for f in os.listdir(FIXTURES):
        shutil.copy(os.path.join(FIXTURES, f), tmp)
    results = {}
    for name, vol, extra in [("liver-nii", "liver-labels.nii.gz", {}), ("liver-nrrd", "liver-labels.nrrd", {}),
                             ("skull-nii", "skull.nii.gz", {"threshold": 2.9}),
                             ("skull-nhdr", "skull.nhdr", {"threshold": 2.9})]:
        v = {"path": vol, "target_triangles": 4000}
        v.update(extra)
        scene = write(os.path.join(tmp, name + ".json"), json.dumps({
            "version": 1.2, "volumes": [v], "camera": {"width": 80, "height": 60}, "integrator": {"spp": 1}}))
        rc, doc, err, img = render_rgb(ctl, scene, name)
        if check(rc == 0, "%s: rc %d %s" % (name, rc, err)):
            results[name] = doc.get("volumes", [])
            check(all(s["triangles"] <= 4000 * 1.05 and s["triangles"] < s["extracted_triangles"] or
                      s["extracted_triangles"] <= 4000 for s in results[name]),
                  "%s: decimation to 4000 triangles: %r" % (name, results[name]))
    for a, b in [("liver-nii", "liver-nrrd"), ("skull-nii", "skull-nhdr")]:
        if a in results and b in results:
            la = [(s["label"], s["extracted_triangles"]) for s in results[a]]
            lb = [(s["label"], s["extracted_triangles"]) for s in results[b]]
            check(la == lb, "%s vs %s: surfaces %r vs %r" % (a, b, la, lb))
            d = max(abs(x - y) for sa, sb in zip(results[a], results[b])
                    for k in ("bounds_min", "bounds_max") for x, y in zip(sa[k], sb[k]))
            check(d < 1e-3, "%s vs %s: bounds differ by %g mm" % (a, b, d))
    if "liver-nii" in results:
        check([s["label"] for s in results["liver-nii"]] == [85, 127, 255],
              "liver labels: %r" % results["liver-nii"])
        # The fixture's origin (scripts/make-volume-fixtures.py): LPS (-120, -80, -300), one voxel of padding.
        lo = [min(s["bounds_min"][k] for s in results["liver-nii"]) for k in range(3)]
        check(all(o < x < o + 10 for x, o in zip(lo, (-120, -80, -300))), "liver bounds start at %r" % lo)


def dicom_voxels_above(files, thr):
    """LPS positions of the voxels above thr, from pydicom (the reference reader)."""
    import numpy as np
    import pydicom
    pts = []
    for f in files:
        d = pydicom.dcmread(f)
        a = d.pixel_array * float(d.get("RescaleSlope", 1)) + float(d.get("RescaleIntercept", 0))
        ipp = [float(v) for v in d.ImagePositionPatient]
        iop = [float(v) for v in d.ImageOrientationPatient]
        ps = [float(v) for v in d.PixelSpacing]
        for r, c in np.argwhere(a > thr):
            pts.append([ipp[k] + c * ps[1] * iop[k] + r * ps[0] * iop[3 + k] for k in range(3)])
    return pts, ps


def test_dicom(ctl):
    """pydicom's sample CT series (5 slices): the threshold surface lies
    where pydicom puts the voxels above it (within a voxel)."""
    series = sorted(glob.glob(os.path.join(PYDICOM_FILES, "dicomdirtests", "98892001", "CT5N", "*")))
    if not check(len(series) == 5, "pydicom's sample CT series not found (install python3-pydicom)"):
        return
    d = os.path.join(tmp, "ct5")
    os.makedirs(d)
    for f in series:
        shutil.copy(f, d)
    pts, ps = dicom_voxels_above(series, 40)
    scene = write(os.path.join(tmp, "ct5.json"), json.dumps({
        "version": 1.2, "volumes": [{"path": "ct5", "threshold": 40, "smooth": 0}],
        "camera": {"width": 64, "height": 48}, "integrator": {"spp": 1}}))
    rc, doc, err, img = render_rgb(ctl, scene, "ct5")
    if not check(rc == 0, "DICOM series: rc %d %s" % (rc, err)):
        return
    s = doc["volumes"][0]
    lo = [min(p[k] for p in pts) for k in range(3)]
    hi = [max(p[k] for p in pts) for k in range(3)]
    tol = [ps[1], ps[0], 2.5]
    for k in range(3):
        check(abs(s["bounds_min"][k] - lo[k]) <= tol[k] and abs(s["bounds_max"][k] - hi[k]) <= tol[k],
              "DICOM axis %d: surface %g..%g, pydicom's voxels %g..%g" % (k, s["bounds_min"][k], s["bounds_max"][k],
                                                                          lo[k], hi[k]))
    # Mixed series: two series in one folder.
    m = os.path.join(tmp, "mixed")
    os.makedirs(m)
    for f in series + glob.glob(os.path.join(PYDICOM_FILES, "dicomdirtests", "98892001", "CT2N", "*")):
        shutil.copy(f, m)
    bad_volume(ctl, "mixed", {"path": "mixed", "threshold": 40}, "2 series in one folder")
    # A gap: one slice of five missing.
    g = os.path.join(tmp, "gap")
    os.makedirs(g)
    for f in series[:2] + series[3:]:
        shutil.copy(f, g)
    bad_volume(ctl, "gap", {"path": "gap", "threshold": 40}, "not evenly spaced")


def stats(ctl):
    rc, s, _ = ctl.json("stats")
    return s.get("cache_scenes"), s.get("renders_done")


def bad_volume(ctl, name, vol, want, extra=None):
    doc = {"version": 1.2, "volumes": [vol], "camera": {"width": 32, "height": 24}, "integrator": {"spp": 1}}
    doc.update(extra or {})
    scene = write(os.path.join(tmp, name + ".json"), json.dumps(doc))
    before = stats(ctl)
    rc, out, err = ctl.json("render", scene, "--out", os.path.join(tmp, name + ".exr"))
    check(rc == 4 and want in err and "volumes[0]" in err,
          "%s: rc %d, expected 4 and %r in %r" % (name, rc, want, err))
    check(stats(ctl) == before, "%s: something was sent (cache scenes, renders %r -> %r)" % (name, before, stats(ctl)))
    check(not os.path.exists(os.path.join(tmp, name + ".exr")), "%s: an output was written" % name)


def test_bad_volumes(ctl):
    labels = boxes_volume((8, 8, 8), [(1, (2, 5), (2, 5), (2, 5))])
    # Voxel count: a header declaring 4096^3 voxels (checked before reading).
    hdr = os.path.join(tmp, "huge.nii")
    volwrite.nifti1(hdr, (4096, 4096, 4096), [0] * 8, "uint8")
    bad_volume(ctl, "huge", {"path": "huge.nii"}, "voxels, more than the limit of 268435456")
    # Wrong dimensions: a 2-D image, a 4-D series.
    volwrite.nifti1(os.path.join(tmp, "flat.nii"), (16, 16, 1), [1] * 256, "uint8")
    bad_volume(ctl, "flat", {"path": "flat.nii"}, "at least 2 in each dimension")
    volwrite.nifti1(os.path.join(tmp, "four.nii"), (8, 8, 8, 3), labels * 3, "uint8", ndim=4)
    bad_volume(ctl, "four", {"path": "four.nii"}, "four.nii: ")
    # Truncated gzip: the first half of a .nii.gz.
    full = volwrite.nifti1(os.path.join(tmp, "full.nii.gz"), (8, 8, 8), labels, "uint8")
    size = os.path.getsize(full)
    volwrite.nifti1(os.path.join(tmp, "cut.nii.gz"), (8, 8, 8), labels, "uint8", truncate=size // 2)
    bad_volume(ctl, "cut", {"path": "cut.nii.gz"}, "cut.nii.gz")
    # NaN voxels in a scan.
    scan = [float(v) for v in labels]
    scan[100] = float("nan")
    volwrite.nifti1(os.path.join(tmp, "nan.nii"), (8, 8, 8), scan, "float32")
    bad_volume(ctl, "nan", {"path": "nan.nii", "threshold": 0.5}, "1 voxels are NaN or infinite (the first is voxel 100)")
    # A scan given as a label map, a label the volume lacks, an unknown name.
    volwrite.nifti1(os.path.join(tmp, "ramp.nii"), (8, 8, 8), [i * 0.25 for i in range(512)], "float32")
    bad_volume(ctl, "ramp", {"path": "ramp.nii"}, "not an integer label")
    volwrite.nifti1(os.path.join(tmp, "one.nii"), (8, 8, 8), labels, "uint8")
    bad_volume(ctl, "nolabel", {"path": "one.nii", "labels": [7]}, "label 7 is not in the volume (it has 1)")
    bad_volume(ctl, "noname", {"path": "one.nii", "labels": ["liver"]}, "no label named \"liver\"")
    bad_volume(ctl, "empty", {"path": "one.nii", "threshold": 5}, "no voxel crosses the threshold")
    bad_volume(ctl, "both", {"path": "one.nii", "threshold": 0.5, "labels": [1]}, "not used with \"threshold\"")
    bad_volume(ctl, "format", {"path": "three.ctbl"}, "unknown volume format")
    write(os.path.join(tmp, "bad.ctbl"), "1 a 255 0 0 255\n2 b 300 0 0 255\n")
    bad_volume(ctl, "ctbl", {"path": "one.nii", "colors": "bad.ctbl"}, "bad.ctbl: line 2: colour 300 out of 0..255")
    bad_volume(ctl, "space", {"path": "one.nii", "space": "XYZ"}, "must be \"LPS\" or \"RAS\"")
    # NRRD in a space that is not a patient's.
    volwrite.nrrd(os.path.join(tmp, "scanner.nrrd"), (8, 8, 8), labels, "uint8", space="scanner-xyz")
    bad_volume(ctl, "scanner", {"path": "scanner.nrrd"}, "is not a patient space")


def test_triangle_limit(tmpd):
    """brdfd's max_triangles: the volume's surfaces over it are refused
    before the upload (exit 4, naming the limit); decimation fits them."""
    daemon = Daemon(BRDFD, tmpd, ["max_triangles=20000"])
    ctl = Ctl(BRDFCTL, daemon.sock)
    try:
        bad_volume(ctl, "limit", {"path": "liver-labels.nii.gz", "labels": [255]}, "max_triangles")
        scene = write(os.path.join(tmp, "fit.json"), json.dumps({
            "version": 1.2, "volumes": [{"path": "liver-labels.nii.gz", "labels": [255], "target_triangles": 15000}],
            "camera": {"width": 32, "height": 24}, "integrator": {"spp": 1}}))
        rc, doc, err = ctl.json("render", scene, "--out", os.path.join(tmp, "fit.exr"))
        check(rc == 0 and doc.get("volumes", [{}])[0].get("triangles", 1e9) <= 15750,
              "decimated to fit max_triangles: rc %d %s %r" % (rc, err, doc.get("volumes")))
    finally:
        daemon.stop()


def test_terminal(ctl):
    """Extraction shows progress on a terminal."""
    import pty
    import select
    master, slave = pty.openpty()
    scene = os.path.join(tmp, "liver-nii.json")
    p = subprocess.Popen([ctl.exe, "render", scene, "--out", os.path.join(tmp, "tty.exr")],
                         stdout=subprocess.DEVNULL, stderr=slave, env=ctl.env())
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
    text = data.decode(errors="replace")
    check(p.returncode == 0 and "liver-labels.nii.gz: reading and extracting" in text,
          "no extraction progress on a terminal: rc %d %r" % (p.returncode, text[-300:]))


def main():
    daemon = Daemon(BRDFD, tmp)
    ctl = Ctl(BRDFCTL, daemon.sock)
    try:
        for t in (test_three_labels, test_marker_side, test_fixtures, test_dicom, test_bad_volumes, test_terminal):
            t(ctl)
            print("%s: done" % t.__name__, flush=True)
    finally:
        daemon.stop()
    d2 = os.path.join(tmp, "limit")
    os.makedirs(d2)
    test_triangle_limit(d2)
    keep = os.environ.get("BRDFD_TEST_KEEP")
    if keep:
        for f in glob.glob(os.path.join(tmp, "*.png")):
            shutil.copy(f, keep)
    shutil.rmtree(tmp, ignore_errors=True)
    finish("test_volumes")


main()
