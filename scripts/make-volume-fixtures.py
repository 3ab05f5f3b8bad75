#!/usr/bin/python3
"""Converts CGAL's demo images into the small NIfTI and NRRD fixtures of
tests/client/volumes/ (run once; the outputs are committed):

  liver.inr.gz   438x353x165 uint8 labels (0, 84, 85, 127, 255), 0.617 x 0.617 x 1.333 mm
                 -> cropped to the labelled box, every 3rd voxel in x and y, every 2nd in z
                 -> liver-labels.nii.gz (RAS sform) and liver-labels.nrrd (LPS), the same
                    patient-space geometry written the two ways
  skull_2.9.inr  64^3 float32 grey levels (CGAL meshes it at the iso value 2.9), 3.94 x 3.94 x 3.65 mm
                 -> 2x2x2 block means -> skull.nii.gz and skull.nhdr + skull.raw.gz

usage: scripts/make-volume-fixtures.py [CGAL_DATA_TAR] (default /usr/share/doc/libcgal-dev/data.tar.gz,
Debian package libcgal-demo)"""

import gzip
import os
import sys
import tarfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "client"))
import volwrite  # noqa: E402

OUT = os.path.join(HERE, "..", "tests", "client", "volumes")
# Where the volumes sit in patient space (LPS, mm): a CT-like origin.
LIVER_ORIGIN_LPS = (-120.0, -80.0, -300.0)
SKULL_ORIGIN_LPS = (-126.0, -126.0, 40.0)


def inr(data):
    """(array z,y,x, spacing x,y,z) of an INRIA image (256-byte text header)."""
    hdr = data[:256].decode("ascii")
    f = dict(line.split("=", 1) for line in hdr.splitlines() if "=" in line)
    dims = int(f["XDIM"]), int(f["YDIM"]), int(f["ZDIM"])
    dtype = {"unsigned fixed": np.uint8, "float": "<f4"}[f["TYPE"]]
    a = np.frombuffer(data[256:], dtype=dtype).reshape(dims[2], dims[1], dims[0])
    return a, (float(f["VX"]), float(f["VY"]), float(f["VZ"]))


def write_both(name, a, spacing, origin_lps, dtype, nrrd_detached):
    """One geometry, two files: NIfTI in RAS (sform), NRRD in LPS."""
    nz, ny, nx = a.shape
    values = a.ravel().tolist()
    sx, sy, sz = spacing
    ox, oy, oz = origin_lps
    # RAS = (-L, -P, S): x and y axes and offsets flip sign.
    sform = [(-sx, 0, 0, -ox), (0, -sy, 0, -oy), (0, 0, sz, oz)]
    volwrite.nifti1(os.path.join(OUT, name + ".nii.gz"), (nx, ny, nz), values, dtype,
                    pixdim=spacing, sform=sform)
    ext = ".nhdr" if nrrd_detached else ".nrrd"
    volwrite.nrrd(os.path.join(OUT, name + ext), (nx, ny, nz), values, dtype,
                  directions=[(sx, 0, 0), (0, sy, 0), (0, 0, sz)], origin=origin_lps,
                  detached=nrrd_detached)


def main():
    src = sys.argv[1] if len(sys.argv) > 1 else "/usr/share/doc/libcgal-dev/data.tar.gz"
    os.makedirs(OUT, exist_ok=True)
    with tarfile.open(src) as t:
        liver = gzip.decompress(t.extractfile("data/images/liver.inr.gz").read())
        skull = t.extractfile("data/images/skull_2.9.inr").read()

    a, sp = inr(liver)
    nz = np.argwhere(a > 0)
    lo, hi = nz.min(0), nz.max(0) + 1
    a = a[lo[0]:hi[0]:2, lo[1]:hi[1]:3, lo[2]:hi[2]:3]
    a = np.where(a == 84, 0, a)  # label 84: two stray voxels in the source
    a = np.pad(a, 1)  # closed surfaces at the crop's border
    write_both("liver-labels", a, (sp[0] * 3, sp[1] * 3, sp[2] * 2), LIVER_ORIGIN_LPS, "uint8", False)

    s, sp = inr(skull)
    s = s.reshape(32, 2, 32, 2, 32, 2).mean(axis=(1, 3, 5)).astype(np.float32)
    write_both("skull", s, (sp[0] * 2, sp[1] * 2, sp[2] * 2), SKULL_ORIGIN_LPS, "float32", True)
    for f in sorted(os.listdir(OUT)):
        print("%-24s %8d bytes" % (f, os.path.getsize(os.path.join(OUT, f))))


main()
