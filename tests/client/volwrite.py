"""Minimal NIfTI-1 and NRRD writers for the volume tests and the fixture
script (scripts/make-volume-fixtures.py): standard library only, written
from the format specifications (nifti1.h, the NRRD0004 format page), so
that the tests' volumes do not come from the code (VTK) that reads them.

Voxel data is a flat list in file order (x fastest, then y, then z)."""

import gzip
import math
import struct

NIFTI_TYPES = {"uint8": (2, 8, "B"), "int16": (4, 16, "h"), "int32": (8, 32, "i"),
               "float32": (16, 32, "f"), "uint16": (512, 16, "H")}
NRRD_TYPES = {"uint8": "uint8", "int16": "int16", "int32": "int32", "float32": "float", "uint16": "uint16"}


def pack(values, dtype):
    return struct.pack("<%d%s" % (len(values), NIFTI_TYPES[dtype][2]), *values)


def quaternion(R):
    """(b, c, d) of the unit quaternion of a proper rotation matrix R
    (rows), a >= 0 as nifti1.h asks."""
    t = R[0][0] + R[1][1] + R[2][2]
    if t > -0.5:
        a = 0.5 * math.sqrt(1.0 + t)
        b = (R[2][1] - R[1][2]) / (4 * a)
        c = (R[0][2] - R[2][0]) / (4 * a)
        d = (R[1][0] - R[0][1]) / (4 * a)
    else:
        # Shepperd's method for the other branches (no fixture needs it yet).
        raise ValueError("rotation too close to 180 degrees for this writer")
    return b, c, d


def nifti1(path, dims, values, dtype="uint8", pixdim=(1, 1, 1), sform=None, qform=None, qfac=1.0,
           truncate=None, ndim=3):
    """Writes NIfTI-1 (.nii or .nii.gz). sform: 3x4 rows (srow_x, srow_y,
    srow_z) giving RAS mm from voxel indices; qform: (R, offset) with R a
    proper rotation (rows), applied as nifti1.h method 2 with qfac."""
    code, bitpix, _ = NIFTI_TYPES[dtype]
    dim = [ndim] + list(dims) + [1] * (7 - len(dims))
    pd = [qfac] + list(pixdim) + [0.0] * (7 - len(pixdim))
    qb = qc = qd = qx = qy = qz = 0.0
    qcode = scode = 0
    if qform is not None:
        R, off = qform
        qb, qc, qd = quaternion(R)
        qx, qy, qz = off
        qcode = 1
    srow = [[0.0] * 4 for _ in range(3)]
    if sform is not None:
        srow = [list(map(float, r)) for r in sform]
        scode = 1
    hdr = struct.pack("<i10s18sihcc8h3f4h8f3fhcc4f2i80s24s2h6f4f4f4f16s4s",
                      348, b"", b"", 0, 0, b"r", b"\0", *dim, 0.0, 0.0, 0.0, 0, code, bitpix, 0,
                      *pd, 352.0, 1.0, 0.0, 0, b"\0", b"\x02", 0.0, 0.0, 0.0, 0.0, 0, 0,
                      b"brdfd test volume", b"", qcode, scode, qb, qc, qd, qx, qy, qz,
                      *srow[0], *srow[1], *srow[2], b"", b"n+1\0")
    assert len(hdr) == 348
    data = hdr + b"\0\0\0\0" + pack(values, dtype)
    if path.endswith(".gz"):
        data = gzip.compress(data, 6)
    if truncate:
        data = data[:truncate]
    with open(path, "wb") as f:
        f.write(data)
    return path


def nrrd(path, dims, values, dtype="uint8", space="left-posterior-superior", directions=None,
         origin=(0, 0, 0), encoding="gzip", detached=False):
    """Writes NRRD0004 (.nrrd, or .nhdr + .raw(.gz) when detached)."""
    directions = directions or [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
    vec = lambda v: "(" + ",".join(repr(float(c)) for c in v) + ")"  # noqa: E731
    raw = pack(values, dtype)
    if encoding == "gzip":
        raw = gzip.compress(raw, 6)
    lines = ["NRRD0004", "# brdfd test volume", "type: " + NRRD_TYPES[dtype], "dimension: 3",
             "space: " + space, "sizes: %d %d %d" % tuple(dims),
             "space directions: " + " ".join(vec(d) for d in directions),
             "kinds: domain domain domain", "endian: little", "encoding: " + encoding,
             "space origin: " + vec(origin)]
    if detached:
        data_name = path.rsplit("/", 1)[-1].rsplit(".", 1)[0] + (".raw.gz" if encoding == "gzip" else ".raw")
        lines.append("data file: " + data_name)
        with open(path.rsplit("/", 1)[0] + "/" + data_name if "/" in path else data_name, "wb") as f:
            f.write(raw)
        with open(path, "w") as f:
            f.write("\n".join(lines) + "\n")
        return path
    with open(path, "wb") as f:
        f.write(("\n".join(lines) + "\n\n").encode() + raw)
    return path
