#!/usr/bin/env python3
"""brdfctl render --dicom through a real brdfd (issue 16, "Out"): the
Secondary Capture checked by independent readers. DCMTK's dcmdump parses
it, dicom3tools' dciodvfy validates it against the IOD (no errors), pydicom
reads it (patient and study copied from pydicom's CT_small.dcm, new series
and instance, the pixels equal to the PNG's decoded here with zlib), and
the DICOM options' rules: no patient, bad values, unreadable references
and unwritable targets fail before the render and leave nothing behind.

pydicom runs in Debian's python3 in a child process: it imports numpy,
which memcheck cannot run (scripts/valgrind.sh runs this test's own
interpreter under valgrind, and skips the programs under /usr it starts).

The Multi-frame True Color SC, which render does not write yet (one frame
per command until several views come), is checked through the encoder
alone (tests/client/test_dicom_encode.c): 3 frames, the same readers.

usage: test_dicom.py BRDFCTL BRDFD SOURCE_ROOT ENCODER"""

import json
import os
import shutil
import struct
import subprocess
import sys
import zlib

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, finish, temp_dir, write  # noqa: E402

BRDFCTL, BRDFD, SRC, ENCODER = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
SYS_PY = "/usr/bin/python3"
SC = "1.2.840.10008.5.1.4.1.1.7"

tmp = temp_dir()
SCENE = write(os.path.join(tmp, "scene.json"), json.dumps({
    "spheres": [{"center": [0, 0, 0], "radius": 1, "material": 0}],
    "materials": [{"model": "blinn-modified", "n": 40, "kd": [0.6, 0.3, 0.2], "ks": [0.3, 0.3, 0.3]}],
    "lights": [{"type": "point", "position": [3, 4, 5], "intensity": [60, 60, 60]}],
    "camera": {"eye": [0, 0, 4], "look_at": [0, 0, 0], "fov": 40, "width": 40, "height": 30},
    "integrator": {"spp": 2},
}))


def png_rgb(path):
    """(width, height, RGB bytes) of an 8-bit RGB or RGBA PNG: chunks,
    zlib and the five row filters, independent of libpng."""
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
    bpp = 4 if ctype == 6 else 3
    raw, stride, out, prev = zlib.decompress(idat), w * bpp, bytearray(), bytearray(w * bpp)
    for y in range(h):
        ft, row = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = row[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            if ft == 1:
                row[i] = (row[i] + a) & 255
            elif ft == 2:
                row[i] = (row[i] + b) & 255
            elif ft == 3:
                row[i] = (row[i] + (a + b) // 2) & 255
            elif ft == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                row[i] = (row[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        out += b"".join(bytes(row[i:i + 3]) for i in range(0, stride, bpp))
        prev = row
    return w, h, bytes(out)


READ = r"""
import json, sys, pydicom
d = pydicom.dcmread(sys.argv[1])
keys = ["SOPClassUID", "SOPInstanceUID", "PatientID", "PatientName", "PatientBirthDate", "PatientSex",
        "StudyInstanceUID", "StudyDate", "AccessionNumber", "ReferringPhysicianName", "SeriesInstanceUID",
        "SeriesDescription", "Modality", "BurnedInAnnotation", "PhotometricInterpretation", "SamplesPerPixel",
        "Rows", "Columns", "BitsAllocated", "PlanarConfiguration", "SpecificCharacterSet", "Laterality",
        "ImageComments", "NumberOfFrames"]
out = {k: (str(d[k].value) if k in d else None) for k in keys}
out["has"] = {k: k in d for k in ["Laterality", "PatientOrientation", "StudyID", "SeriesNumber"]}
out["transfer_syntax"] = str(d.file_meta.TransferSyntaxUID)
sys.stdout.buffer.write(json.dumps(out).encode() + b"\n" + bytes(d.PixelData))
"""


def pydicom_read(path):
    p = subprocess.run([SYS_PY, "-c", READ, path], capture_output=True, timeout=120)
    if not check(p.returncode == 0, "pydicom cannot read %s: %r" % (path, p.stderr[-2000:])):
        return {}, b""
    head, _, pixels = p.stdout.partition(b"\n")
    return json.loads(head), pixels


def validate(path):
    """dcmdump parses it; dciodvfy finds no error. The dump for later checks."""
    p = subprocess.run(["dcmdump", "+E", path], capture_output=True, text=True, timeout=120)
    check(p.returncode == 0 and "E:" not in p.stderr, "dcmdump %s: rc %d %r" % (path, p.returncode, p.stderr))
    v = subprocess.run(["dciodvfy", path], capture_output=True, text=True, timeout=120)
    errors = [line for line in (v.stdout + v.stderr).splitlines() if line.startswith("Error")]
    check(not errors, "dciodvfy %s: %s" % (path, errors))
    print("dciodvfy %s: %d warnings" % (os.path.basename(path),
          sum(line.startswith("Warning") for line in (v.stdout + v.stderr).splitlines())), flush=True)
    return p.stdout


def test_like(ctl, ref, refinfo):
    """--dicom-like: the reference's patient and study, a new series and
    instance, the PNG's pixels."""
    png, dcm = os.path.join(tmp, "like.png"), os.path.join(tmp, "like.dcm")
    rc, doc, err = ctl.json("render", SCENE, "--out", os.path.join(tmp, "like.exr"), "--png", png,
                            "--dicom", dcm, "--dicom-like", ref, "--exposure", "0.5")
    if not check(rc == 0 and os.path.exists(dcm), "render --dicom --dicom-like: rc %r %r" % (rc, err)):
        return
    dump = validate(dcm)
    check("(0020,0060) CS (no value available)" in dump, "Laterality is not present and empty: %s" %
          [line for line in dump.splitlines() if "Laterality" in line])
    info, pixels = pydicom_read(dcm)
    for k in ["PatientID", "PatientName", "PatientBirthDate", "PatientSex", "StudyInstanceUID", "StudyDate",
              "AccessionNumber", "ReferringPhysicianName", "SpecificCharacterSet"]:
        check(info.get(k) == refinfo.get(k), "%s: %r, the reference has %r" % (k, info.get(k), refinfo.get(k)))
    check(info.get("SOPClassUID") == SC, "SOP class %r" % info.get("SOPClassUID"))
    for k in ["SeriesInstanceUID", "SOPInstanceUID"]:
        check(info.get(k) and info.get(k) != refinfo.get(k), "%s not new: %r" % (k, info.get(k)))
    d = doc.get("dicom", {})
    check(d.get("series_instance_uid") == info.get("SeriesInstanceUID") and
          d.get("sop_instance_uid") == info.get("SOPInstanceUID") and
          d.get("study_instance_uid") == refinfo.get("StudyInstanceUID") and d.get("sent") is False,
          "--json dicom %r does not match the file %r" % (d, info))
    check("blinn-modified" in (info.get("SeriesDescription") or "") and "2 spp" in info.get("SeriesDescription", ""),
          "SeriesDescription does not name the model and settings: %r" % info.get("SeriesDescription"))
    check("exposure +0.5" in (info.get("ImageComments") or ""), "ImageComments %r" % info.get("ImageComments"))
    check(info.get("BurnedInAnnotation") == "NO", "BurnedInAnnotation %r" % info.get("BurnedInAnnotation"))
    check(info.get("Modality") == "OT" and info["has"]["Laterality"] and info.get("Laterality") in ("", None),
          "Modality/Laterality %r" % info)
    check(info.get("PhotometricInterpretation") == "RGB" and info.get("SamplesPerPixel") == "3" and
          info.get("BitsAllocated") == "8" and info.get("PlanarConfiguration") == "0",
          "pixel module %r" % info)
    w, h, rgb = png_rgb(png)
    check((info.get("Columns"), info.get("Rows")) == (str(w), str(h)) == ("40", "30"),
          "size %r vs PNG %dx%d" % ((info.get("Columns"), info.get("Rows")), w, h))
    check(pixels == rgb, "DICOM pixels differ from the PNG's (%d vs %d bytes, first difference at %r)" %
          (len(pixels), len(rgb), next((i for i, (a, b) in enumerate(zip(pixels, rgb)) if a != b), None)))
    check(len(set(rgb)) > 20 and max(rgb) > 100, "the image is blank: %d distinct values" % len(set(rgb)))
    # A PPM of what pydicom read, to look at (kept in the build's test log dir).
    with open(os.path.join(tmp, "like-pydicom.ppm"), "wb") as f:
        f.write(b"P6 %d %d 255\n" % (w, h) + pixels)


def test_patient_id(ctl):
    """Without a reference: the given patient, a new study."""
    dcm = os.path.join(tmp, "pid.dcm")
    rc, doc, err = ctl.json("render", SCENE, "--out", os.path.join(tmp, "pid.exr"), "--dicom", dcm,
                            "--patient-id", "BRDF-0042", "--patient-name", "Doe^Jane")
    if not check(rc == 0, "render --patient-id: rc %r %r" % (rc, err)):
        return
    validate(dcm)
    info, pixels = pydicom_read(dcm)
    check(info.get("PatientID") == "BRDF-0042" and info.get("PatientName") == "Doe^Jane",
          "patient %r %r" % (info.get("PatientID"), info.get("PatientName")))
    check(info.get("StudyInstanceUID") and info.get("StudyInstanceUID") == doc.get("dicom", {}).get("study_instance_uid"),
          "study uid %r vs %r" % (info.get("StudyInstanceUID"), doc.get("dicom")))
    check(info["has"]["StudyID"] and info["has"]["SeriesNumber"] and info["has"]["PatientOrientation"],
          "Type 2 attributes missing: %r" % info["has"])
    check(len(pixels) == 40 * 30 * 3, "pixel bytes %d" % len(pixels))


def test_multiframe():
    """3 frames: Multi-frame True Color SC, valid, the frames' bytes."""
    out = os.path.join(tmp, "mf")
    p = subprocess.run([ENCODER, out, "3", "24", "16"], capture_output=True, text=True, timeout=120)
    if not check(p.returncode == 0, "test_dicom_encode: rc %d %s %s" % (p.returncode, p.stdout, p.stderr)):
        return
    check(p.stdout.count("refused") == 4, "encoder refusals: %r" % p.stdout)
    validate(out + ".dcm")
    info, pixels = pydicom_read(out + ".dcm")
    with open(out + ".rgb", "rb") as f:
        raw = f.read()
    check(info.get("SOPClassUID") == SC + ".4" and info.get("NumberOfFrames") == "3" and
          (info.get("Rows"), info.get("Columns")) == ("16", "24"), "multi-frame header %r" % info)
    check(info.get("BurnedInAnnotation") == "YES", "BurnedInAnnotation %r" % info.get("BurnedInAnnotation"))
    check(pixels == raw and len(raw) == 3 * 24 * 16 * 3, "multi-frame pixels differ (%d vs %d bytes)" %
          (len(pixels), len(raw)))


def test_orbit(ctl, ref):
    """render --orbit 3 --dicom: one Multi-frame True Color SC, frame i
    equal to the i-th frame's PNG, in the reference's study."""
    dcm = os.path.join(tmp, "orbit.dcm")
    rc, doc, err = ctl.json("render", SCENE, "--orbit", "3", "--out", os.path.join(tmp, "orbit.exr"), "--preview",
                            "--dicom", dcm, "--dicom-like", ref)
    if not check(rc == 0 and os.path.exists(dcm), "render --orbit 3 --dicom: rc %r %r" % (rc, err)):
        return
    validate(dcm)
    info, pixels = pydicom_read(dcm)
    check(info.get("SOPClassUID") == SC + ".4" and info.get("NumberOfFrames") == "3",
          "orbit: SOP class %r, %r frames" % (info.get("SOPClassUID"), info.get("NumberOfFrames")))
    check("3 views" in (info.get("SeriesDescription") or "") and "blinn-modified" in info.get("SeriesDescription", ""),
          "orbit SeriesDescription %r" % info.get("SeriesDescription"))
    check(doc.get("dicom", {}).get("sop_instance_uid") == info.get("SOPInstanceUID"), "orbit --json dicom %r" % doc)
    frames = b"".join(png_rgb(os.path.join(tmp, "orbit-%03d.png" % i))[2] for i in range(3))
    check(pixels == frames, "orbit: DICOM frames differ from the frames' PNGs (%d vs %d bytes)" %
          (len(pixels), len(frames)))
    check(frames[:len(frames) // 3] != frames[len(frames) // 3:2 * len(frames) // 3], "orbit frames are all equal")


def refused(ctl, args, rc_want, words, what):
    d = os.path.join(tmp, "refused")
    shutil.rmtree(d, ignore_errors=True)
    os.mkdir(d)
    rc, _, err = ctl.run("render", SCENE, "--out", os.path.join(d, "x.exr"), *args)
    check(rc == rc_want and all(w in err for w in words), "%s: rc %r (want %d) %r" % (what, rc, rc_want, err))
    check(os.listdir(d) == [], "%s: left %r" % (what, os.listdir(d)))


def test_refusals(ctl, ref):
    d = os.path.join(tmp, "refused")
    dcm = os.path.join(d, "x.dcm")
    refused(ctl, ["--dicom", dcm], 2, ["--patient-id", "--dicom-like"], "--dicom without a patient")
    refused(ctl, ["--dicom", dcm, "--patient-id", ""], 2, ["--patient-id"], "an empty --patient-id")
    refused(ctl, ["--dicom", dcm, "--patient-id", "a\\b"], 2, ["--patient-id", "backslash"], "a backslash")
    refused(ctl, ["--dicom", dcm, "--patient-id", "x" * 65], 2, ["--patient-id", "64"], "65 characters")
    refused(ctl, ["--dicom", dcm, "--dicom-like", ref, "--patient-id", "P"], 2, ["--dicom-like"], "both")
    refused(ctl, ["--patient-id", "P"], 2, ["--dicom"], "--patient-id without --dicom")
    refused(ctl, ["--dicom", dcm, "--patient-id", "P", "--send"], 2, ["--pacs", "--called-aet"], "--send without --pacs")
    refused(ctl, ["--dicom", dcm, "--patient-id", "P", "--pacs", "h:104", "--called-aet", "X"], 2, ["--send"],
            "--pacs without --send")
    refused(ctl, ["--dicom", dcm, "--patient-id", "P", "--send", "--pacs", "h:0", "--called-aet", "X"], 2,
            ["--pacs", "HOST:PORT"], "port 0")
    refused(ctl, ["--dicom", dcm, "--patient-id", "P", "--send", "--pacs", "h:104", "--called-aet", "A" * 17], 2,
            ["--called-aet", "16"], "a 17-character AE title")
    refused(ctl, ["--dicom", dcm, "--dicom-like", os.path.join(tmp, "none.dcm")], 4, ["none.dcm"],
            "a missing reference")
    refused(ctl, ["--dicom", dcm, "--dicom-like", SCENE], 4, ["scene.json", "not a readable DICOM"],
            "a reference that is not DICOM")
    refused(ctl, ["--dicom", os.path.join(d, "nodir", "x.dcm"), "--patient-id", "P"], 6, ["nodir"],
            "--dicom in a missing directory")
    refused(ctl, ["--dicom", os.path.join(d, "x.exr"), "--patient-id", "P"], 6, ["same file"],
            "--dicom the same file as --out")


def main():
    for tool in ("dcmdump", "dciodvfy"):
        if not shutil.which(tool):
            print("SKIP: %s not installed (scripts/install-deps.sh --test)" % tool)
            sys.exit(77)
    ref = subprocess.run([SYS_PY, "-c", "from pydicom.data import get_testdata_file as g; print(g('CT_small.dcm'))"],
                         capture_output=True, text=True)
    if ref.returncode != 0:
        print("SKIP: Debian's python3-pydicom not installed (scripts/install-deps.sh --test): %s" % ref.stderr)
        sys.exit(77)
    ref = ref.stdout.strip()
    refinfo, _ = pydicom_read(ref)
    daemon = Daemon(BRDFD, tmp)
    try:
        ctl = Ctl(BRDFCTL, daemon.sock)
        test_like(ctl, ref, refinfo)
        test_patient_id(ctl)
        test_refusals(ctl, ref)
        test_multiframe()
        test_orbit(ctl, ref)
    finally:
        daemon.stop()
    finish("test_dicom")


main()
