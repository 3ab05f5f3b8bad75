#!/usr/bin/env python3
"""brdfctl send and render --send against a real PACS (issue 16, "Out"):
Orthanc, started here on loopback high ports with its configuration and
storage in this test's temporary folder (DicomCheckCalledAet on, so a
wrong called AE title is rejected). Its REST API confirms what arrived:
PatientID and StudyInstanceUID of the reference study (pydicom's
CT_small.dcm) and the new SeriesInstanceUID. Failures: the PACS down
(exit 7), a wrong called AE title (exit 9), a peer that accepts and says
nothing (exit 7 after --pacs-timeout), the same instance twice (stored
once), an unknown calling AE title (exit 9 at the association, or 10 when
Orthanc aborts the store); every failure keeps the file and says where it
is.

Suite 'slow': Orthanc is a heavy peer (not run under memcheck).

usage: test_pacs.py BRDFCTL BRDFD SOURCE_ROOT"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, finish, temp_dir, wait_for, write  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
ORTHANC = shutil.which("Orthanc") or "/usr/sbin/Orthanc"
AET = "BRDFPACS"
SYS_PY = "/usr/bin/python3"

tmp = temp_dir()
SCENE = write(os.path.join(tmp, "scene.json"), json.dumps({
    "spheres": [{"center": [0, 0, 0], "radius": 1}],
    "materials": [{"model": "phong-modified", "n": 20}],
    "camera": {"eye": [0, 0, 4], "look_at": [0, 0, 0], "width": 32, "height": 24},
    "integrator": {"spp": 1},
}))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Orthanc:
    def __init__(self, name="orthanc", extra=None):
        self.dicom, self.http = free_port(), free_port()
        d = os.path.join(tmp, name)
        os.makedirs(d, exist_ok=True)
        conf = write(os.path.join(d, "orthanc.json"), json.dumps(dict({
            "Name": "brdfctl-test",
            "StorageDirectory": os.path.join(d, "storage"),
            "IndexDirectory": os.path.join(d, "index"),
            "DicomAet": AET,
            "DicomPort": self.dicom,
            "DicomCheckCalledAet": True,
            "HttpPort": self.http,
            "RemoteAccessAllowed": False,
            "AuthenticationEnabled": False,
            "Plugins": [],
            "DicomModalities": {},
        }, **(extra or {}))))
        self.log = open(os.path.join(d, "orthanc.log"), "ab")
        self.proc = subprocess.Popen([ORTHANC, conf], stdout=self.log, stderr=self.log)
        if not wait_for(lambda: self.up() or self.proc.poll() is not None, 120, 0.2) or self.proc.poll() is not None:
            raise RuntimeError("Orthanc did not start (log: %s)" % self.log.name)

    def rest(self, path):
        with urllib.request.urlopen("http://127.0.0.1:%d%s" % (self.http, path), timeout=30) as r:
            return json.loads(r.read())

    def up(self):
        try:
            self.rest("/system")
            return True
        except OSError:
            return False

    def instances(self):
        """SOPInstanceUID -> its main tags with those of its series, study
        and patient, as Orthanc stored them."""
        out = {}
        for i in self.rest("/instances"):
            tags = self.rest("/instances/%s/simplified-tags" % i)
            out[tags.get("SOPInstanceUID")] = tags
        return out

    def stop(self):
        """SIGTERM, then wait for the process: Orthanc keeps accepting
        stores for seconds after the signal."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(120)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def pacs_args(pacs, aet=AET, timeout="30"):
    return ["--pacs", "127.0.0.1:%d" % pacs.dicom, "--called-aet", aet, "--pacs-timeout", timeout]


def test_render_send(ctl, pacs, ref, refinfo):
    """One command from the scene to the PACS, in the reference study."""
    dcm = os.path.join(tmp, "sent.dcm")
    rc, doc, err = ctl.json("render", SCENE, "--out", os.path.join(tmp, "sent.exr"), "--dicom", dcm,
                            "--dicom-like", ref, "--send", *pacs_args(pacs))
    d = doc.get("dicom", {})
    if not check(rc == 0 and d.get("sent") is True, "render --send: rc %r %r %r" % (rc, doc, err)):
        return None
    got = pacs.instances().get(d.get("sop_instance_uid"))
    if not check(got is not None, "Orthanc has no instance %r: %r" % (d.get("sop_instance_uid"), pacs.instances().keys())):
        return None
    check(got.get("PatientID") == refinfo["PatientID"], "PatientID in Orthanc %r" % got.get("PatientID"))
    check(got.get("StudyInstanceUID") == refinfo["StudyInstanceUID"],
          "StudyInstanceUID in Orthanc %r, the reference's %r" % (got.get("StudyInstanceUID"), refinfo["StudyInstanceUID"]))
    check(got.get("SeriesInstanceUID") == d.get("series_instance_uid") and
          got.get("SeriesInstanceUID") != refinfo["SeriesInstanceUID"],
          "SeriesInstanceUID in Orthanc %r, brdfctl's %r" % (got.get("SeriesInstanceUID"), d.get("series_instance_uid")))
    check(got.get("SOPClassUID") == "1.2.840.10008.5.1.4.1.1.7", "SOP class %r" % got.get("SOPClassUID"))
    return dcm


def test_twice(ctl, pacs, dcm):
    """The same instance again: success, and still one instance."""
    before = len(pacs.instances())
    rc, doc, err = ctl.json("send", *pacs_args(pacs), dcm)
    check(rc == 0 and doc.get("status") == 0, "send of a stored instance: rc %r %r %r" % (rc, doc, err))
    check(len(pacs.instances()) == before, "the same instance twice: %d instances, were %d" %
          (len(pacs.instances()), before))


def test_wrong_aet(ctl, pacs, dcm):
    rc, _, err = ctl.run("send", *pacs_args(pacs, aet="NOT-THE-PACS"), dcm)
    check(rc == 9 and "NOT-THE-PACS" in err and "not recognised" in err and dcm in err,
          "wrong called AE title: rc %r %r" % (rc, err))
    check(os.path.exists(dcm), "the file is gone after a rejected send")


def test_hung_peer(ctl, dcm):
    """A peer that accepts the connection and never answers: the
    association times out (--pacs-timeout), exit 7."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]
    try:
        p = subprocess.run([BRDFCTL, "send", "--pacs", "127.0.0.1:%d" % port, "--called-aet", AET,
                            "--pacs-timeout", "2", dcm], capture_output=True, text=True, timeout=300)
        check(p.returncode == 7 and dcm in p.stderr and "2 s" in p.stderr,
              "hung peer: rc %r %r" % (p.returncode, p.stderr))
    finally:
        srv.close()


def test_down(ctl, dcm, port):
    """Nobody listens: exit 7; render --send keeps its file and says where."""
    rc, _, err = ctl.run("send", "--pacs", "127.0.0.1:%d" % port, "--called-aet", AET, dcm)
    check(rc == 7 and dcm in err, "PACS down: rc %r %r" % (rc, err))
    kept = os.path.join(tmp, "kept.dcm")
    rc, doc, err = ctl.json("render", SCENE, "--out", os.path.join(tmp, "kept.exr"), "--dicom", kept,
                            "--patient-id", "P-DOWN", "--send", "--pacs", "127.0.0.1:%d" % port,
                            "--called-aet", AET)
    msg = doc.get("error", {}).get("message", "")
    check(rc == 7 and doc.get("error", {}).get("exit_code") == 7 and "kept in " + kept in msg and kept in err,
          "render --send, PACS down: rc %r %r %r" % (rc, doc, err))
    check(os.path.getsize(kept) > 32 * 24 * 3, "render --send, PACS down: the file was not kept")


def test_calling_aet(ctl, dcm):
    """A PACS that stores only from known AE titles: rejected at the
    association (exit 9) or, when it lets unknown peers associate for
    C-ECHO, at the store (Orthanc aborts: exit 10); the known one stores."""
    for echo, want in ((False, 9), (True, 10)):
        pacs = Orthanc("orthanc-known-%s" % echo, {
            "DicomAlwaysAllowStore": False, "DicomAlwaysAllowEcho": echo,
            "DicomModalities": {"renderer": ["KNOWN-AE", "127.0.0.1", 104]}})
        try:
            rc, _, err = ctl.run("send", *pacs_args(pacs), dcm)
            check(rc == want and "BRDFCTL" in err and dcm in err,
                  "unknown calling AE title (echo allowed %s): rc %r (want %d) %r" % (echo, rc, want, err))
            check(len(pacs.instances()) == 0, "stored from an unknown calling AE title")
            rc, _, err = ctl.run("send", *pacs_args(pacs), "--aet", "KNOWN-AE", dcm)
            check(rc == 0 and len(pacs.instances()) == 1, "known calling AE title: rc %r %r" % (rc, err))
        finally:
            pacs.stop()


def test_not_dicom(ctl, pacs):
    rc, _, err = ctl.run("send", *pacs_args(pacs), SCENE)
    check(rc == 4 and "not a readable DICOM" in err, "send of a JSON file: rc %r %r" % (rc, err))


def main():
    if not os.path.exists(ORTHANC) or not shutil.which("dcmdump"):
        print("SKIP: Orthanc or dcmtk not installed (scripts/install-deps.sh --test)")
        sys.exit(77)
    p = subprocess.run([SYS_PY, "-c", r"""
import json, pydicom
from pydicom.data import get_testdata_file as g
f = g('CT_small.dcm'); d = pydicom.dcmread(f)
print(json.dumps({"path": f, "PatientID": d.PatientID, "StudyInstanceUID": d.StudyInstanceUID,
                  "SeriesInstanceUID": d.SeriesInstanceUID}))"""], capture_output=True, text=True)
    if p.returncode != 0:
        print("SKIP: Debian's python3-pydicom not installed: %s" % p.stderr)
        sys.exit(77)
    refinfo = json.loads(p.stdout)
    daemon = Daemon(BRDFD, tmp)
    pacs = None
    try:
        ctl = Ctl(BRDFCTL, daemon.sock)
        pacs = Orthanc()
        dcm = test_render_send(ctl, pacs, refinfo["path"], refinfo)
        if dcm:
            test_twice(ctl, pacs, dcm)
            test_wrong_aet(ctl, pacs, dcm)
            test_hung_peer(ctl, dcm)
            test_not_dicom(ctl, pacs)
            port = pacs.dicom
            pacs.stop()
            pacs = None
            test_down(ctl, dcm, port)
            test_calling_aet(ctl, dcm)
    finally:
        if pacs:
            pacs.stop()
        daemon.stop()
    finish("test_pacs")


main()
