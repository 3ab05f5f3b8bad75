#!/usr/bin/env python3
"""brdfctl's outputs and waits through a real brdfd (issue 13, items 5-11):
special and linked targets, modes kept, all-or-nothing writes, the same
path twice, 250-character names, a FIFO scene file, an importer that hangs
(render and batch), SIGINT/SIGTERM during an import and during a batch,
and no importer process left behind.

usage: test_outputs.py BRDFCTL BRDFD SOURCE_ROOT"""

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, exr_size, finish, png_size, temp_dir, wait_for, write  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
FEMUR = os.path.join(SRC, "client", "demo", "femur.off")

tmp = temp_dir()
SPHERES = write(os.path.join(tmp, "spheres.json"), json.dumps({
    "spheres": [{"center": [0, 0, 0], "radius": 1}],
    "camera": {"width": 32, "height": 24},
    "integrator": {"spp": 1},
}))
# A hung importer. assimp no longer hangs on any input known to pass
# brdfctl's checks (finding 11's .gltf is refused before assimp since
# session 27), so the hang is made here: the Stopper below SIGSTOPs every
# importer process of a mesh under a test directory as soon as it exists.
# To brdfctl that is exactly an importer that never answers; SIGKILL (the
# time limit, the signal handling, PR_SET_PDEATHSIG) still ends it. The
# mesh is a valid glTF grid big enough that its import takes far longer
# than the Stopper's scan interval (it is never finished when stopped).
GRID = 256
# brdfctl's import time limit (client/mesh.h), and how long past it a run
# may take on a loaded machine under ASan before we call it a hang.
IMPORT_LIMIT_S = 30
SLACK_S = 90


def importers(under=None):
    """pids of brdfctl importer processes (`brdfctl __import-mesh ...`) of
    this test (or of meshes under directory `under`), from /proc."""
    prefix = (under + "/" if under else tmp).encode()
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open("/proc/%s/cmdline" % pid, "rb") as f:
                args = f.read().split(b"\0")
        except OSError:
            continue
        if len(args) > 3 and args[1] == b"__import-mesh" and args[3].startswith(prefix):
            found.append(int(pid))
    return found


def bounded(ctl, *args, timeout):
    """ctl.run, a timeout being a failed check rather than an exception."""
    try:
        return ctl.run(*args, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, "", "no answer within %d s (hang)" % timeout


def interrupt(p, sig):
    """Sends sig to process p and waits for it (killed after SLACK_S):
    (stdout, stderr, seconds from the signal to its end)."""
    t0 = time.monotonic()
    p.send_signal(sig)
    try:
        out, err = p.communicate(timeout=SLACK_S)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return out, err, time.monotonic() - t0


def has_open(pid, path):
    """Whether process pid has path open (its signal handlers are installed
    before it opens a scene file)."""
    try:
        fds = os.listdir("/proc/%d/fd" % pid)
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink("/proc/%d/fd/%s" % (pid, fd)) == path:
                return True
        except OSError:
            pass
    return False


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def render(ctl, *args, **kw):
    return ctl.run("render", SPHERES, *args, **kw)


def test_special_targets(ctl):
    """13.5: FIFOs, devices, sockets, directories are refused (exit 6, named),
    never replaced or written into; symbolic links are followed."""
    d = os.path.join(tmp, "special")
    os.mkdir(d)
    fifo = os.path.join(d, "out.exr")
    os.mkfifo(fifo)
    rc, _, err = render(ctl, "--out", fifo, timeout=120)
    check(rc == 6 and "out.exr" in err and "FIFO" in err, "FIFO target: rc %r %r" % (rc, err))
    check(stat.S_ISFIFO(os.lstat(fifo).st_mode), "FIFO target was replaced")
    # A link to a FIFO: the link is followed, the FIFO refused.
    link = os.path.join(d, "link.exr")
    os.symlink(fifo, link)
    rc, _, err = render(ctl, "--out", link, timeout=120)
    check(rc == 6 and "FIFO" in err and os.path.islink(link), "link to a FIFO: rc %r %r" % (rc, err))
    # A character device. Not /dev/null itself: a device node of our own
    # (same major/minor) in the temporary directory, when we may make one.
    dev = os.path.join(d, "null.exr")
    try:
        os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except OSError:
        dev = "/dev/null"
    rc, _, err = render(ctl, "--out", dev, "--png", os.path.join(d, "p.png"))
    check(rc == 6 and os.path.basename(dev) in err and "character device" in err,
          "char device target: rc %r %r" % (rc, err))
    check(stat.S_ISCHR(os.lstat(dev).st_mode), "%s is no longer a character device" % dev)
    check(stat.S_ISCHR(os.lstat("/dev/null").st_mode), "/dev/null is no longer a character device")
    check(not os.path.exists(os.path.join(d, "p.png")), "a refused target let the other output be written")
    # A directory, and a link to a regular file (followed: the file is
    # replaced, the link stays).
    rc, _, err = render(ctl, "--out", d)
    check(rc == 6 and "director" in err, "directory target: rc %r %r" % (rc, err))
    sub = os.path.join(d, "real")
    os.mkdir(sub)
    real = write(os.path.join(sub, "img.exr"), "old\n")
    link = os.path.join(d, "img-link.exr")
    os.symlink(os.path.join("real", "img.exr"), link)
    rc, _, err = render(ctl, "--out", link)
    check(rc == 0 and os.path.islink(link) and exr_size(real) == (32, 24),
          "link to a regular file: rc %r, link kept %r, target %r %s" % (rc, os.path.islink(link),
                                                                        exr_size(real), err))
    dangling = os.path.join(d, "dangling.exr")
    os.symlink(os.path.join(d, "nowhere", "x.exr"), dangling)
    rc, _, err = render(ctl, "--out", dangling)
    check(rc == 6 and "dangling.exr" in err and os.path.islink(dangling), "dangling link: rc %r %r" % (rc, err))
    leftovers = [n for n in os.listdir(d) + os.listdir(sub) if n.startswith(".brdfctl-")]
    check(not leftovers, "temporary files left: %r" % leftovers)


def test_modes_and_links(ctl):
    """13.5: an existing 0600 file stays 0600 (and its owner), a new file is
    0666 & ~umask, a hard link keeps the old contents (documented)."""
    d = os.path.join(tmp, "modes")
    os.mkdir(d)
    private = write(os.path.join(d, "patient.exr"), "old\n")
    os.chmod(private, 0o600)
    os.chown(private, 12345, 23456) if os.geteuid() == 0 else None
    before = os.stat(private)
    rc, _, err = render(ctl, "--out", private, "--png", os.path.join(d, "patient.png"))
    st = os.stat(private)
    check(rc == 0 and exr_size(private) == (32, 24), "0600 target: rc %r %s" % (rc, err))
    check(stat.S_IMODE(st.st_mode) == 0o600, "0600 target became %04o" % stat.S_IMODE(st.st_mode))
    check((st.st_uid, st.st_gid) == (before.st_uid, before.st_gid),
          "owner changed: %r -> %r" % ((before.st_uid, before.st_gid), (st.st_uid, st.st_gid)))
    # New files: 0666 minus the umask, whatever it is.
    for umask in (0o022, 0o077, 0o002):
        new = os.path.join(d, "new-%03o.exr" % umask)
        p = subprocess.run([ctl.exe, "render", SPHERES, "--out", new], env=ctl.env(), capture_output=True,
                           text=True, preexec_fn=lambda u=umask: os.umask(u), timeout=300)
        check(p.returncode == 0 and mode(new) == 0o666 & ~umask,
              "umask %03o: rc %r mode %s %s" % (umask, p.returncode,
                                                 oct(mode(new)) if os.path.exists(new) else None, p.stderr))
    # Hard links: the named link gets the new image, the other name keeps
    # the old contents (docs/brdfctl.md, "Output files").
    a = write(os.path.join(d, "a.exr"), "old contents\n")
    b = os.path.join(d, "b.exr")
    os.link(a, b)
    rc, _, err = render(ctl, "--out", a)
    check(rc == 0 and exr_size(a) == (32, 24), "hard-linked target: rc %r %s" % (rc, err))
    check(open(b).read() == "old contents\n" and os.stat(b).st_nlink == 1,
          "the other hard link changed: %r" % open(b, "rb").read()[:20])
    leftovers = [n for n in os.listdir(d) if n.startswith(".brdfctl-")]
    check(not leftovers, "temporary files left: %r" % leftovers)


def test_all_or_nothing(ctl):
    """13.6: when the PNG cannot be written, the old EXR is byte for byte
    as it was (exit 6), and nothing is left behind."""
    d = os.path.join(tmp, "aon")
    os.mkdir(d)
    old = os.path.join(d, "old.exr")
    rc, _, err = render(ctl, "--out", old)
    check(rc == 0, "first render: %s" % err)
    before = open(old, "rb").read()
    os.chmod(old, 0o640)
    rc, doc, err = ctl.json("render", SPHERES, "--out", old, "--png", "/nonexistent/x.png")
    check(rc == 6 and "/nonexistent/x.png" in err and "No such file" in err,
          "--png into a missing directory: rc %r %r" % (rc, err))
    check(doc.get("error", {}).get("exit_code") == 6, "json %r" % doc)
    check(open(old, "rb").read() == before and mode(old) == 0o640, "old.exr was changed")
    # A PNG directory that exists but cannot take the file (read-only by
    # mode: only meaningful when we are not root, who ignores it).
    ro = os.path.join(d, "ro")
    os.mkdir(ro, 0o555)
    if os.geteuid() != 0:
        rc, _, err = render(ctl, "--out", old, "--png", os.path.join(ro, "x.png"))
        check(rc == 6 and open(old, "rb").read() == before, "read-only PNG directory: rc %r %r" % (rc, err))
    check(sorted(os.listdir(d)) == ["old.exr", "ro"], "files left: %r" % os.listdir(d))


def test_same_path(ctl):
    """13.7: the same file twice is refused before rendering."""
    d = os.path.join(tmp, "same")
    os.mkdir(d)
    x = os.path.join(d, "x")
    for out, png in ((x, x), (x, os.path.join(d, ".", "x")), (os.path.join(d, "y.exr"), os.path.join(d, "..", "same", "y.exr"))):
        rc, _, err = render(ctl, "--out", out, "--png", png)
        check(rc == 6 and "same file" in err, "--out %s --png %s: rc %r %r" % (out, png, rc, err))
    check(os.listdir(d) == [], "a refused pair wrote something: %r" % os.listdir(d))
    # Existing files: two names of one inode (a symlink) are the same file.
    e = os.path.join(d, "e.exr")
    rc, _, _ = render(ctl, "--out", e)
    os.symlink("e.exr", os.path.join(d, "e-link.png"))
    before = open(e, "rb").read()
    rc, _, err = render(ctl, "--out", e, "--png", os.path.join(d, "e-link.png"))
    check(rc == 6 and "same file" in err and open(e, "rb").read() == before, "link as the PNG: rc %r %r" % (rc, err))


def test_long_names(ctl):
    """13.8: names up to NAME_MAX are written (the temporary name is short),
    and an error's reason is never cut off."""
    d = os.path.join(tmp, "long")
    os.mkdir(d)
    name = "n" * 246 + ".exr"  # 250 bytes
    png = "p" * 246 + ".png"
    rc, _, err = render(ctl, "--out", os.path.join(d, name), "--png", os.path.join(d, png))
    check(rc == 0 and exr_size(os.path.join(d, name)) == (32, 24) and png_size(os.path.join(d, png)) == (32, 24),
          "250-character names: rc %r %r" % (rc, err))
    # A long path into a missing directory: the reason survives.
    deep = os.path.join(d, *(["d" * 200] * 3), "missing", name)
    rc, doc, err = ctl.json("render", SPHERES, "--out", deep)
    check(rc == 6 and err.rstrip().endswith("No such file or directory"), "long path error cut: %r" % err[-120:])
    check(doc.get("error", {}).get("message", "").endswith("No such file or directory"), "json message %r" % doc)


def test_fifo_scene(ctl):
    """13.9: a FIFO nobody writes to is an error in bounded time; a pipe
    with a scene in it (<(...)) works."""
    d = os.path.join(tmp, "fifo")
    os.mkdir(d)
    fifo = os.path.join(d, "s.json")
    os.mkfifo(fifo)
    t0 = time.monotonic()
    rc, _, err = bounded(ctl, "render", fifo, "--out", os.path.join(d, "x.exr"), timeout=30 + SLACK_S)
    check(rc == 4 and "s.json" in err and "pipe" in err, "FIFO scene without a writer: rc %r %r" % (rc, err))
    print("FIFO scene: %.1f s" % (time.monotonic() - t0), flush=True)
    # Ctrl-C while it waits for a writer: exit 130 with a message, at once.
    p = ctl.popen("render", fifo, "--out", os.path.join(d, "x.exr"))
    check(wait_for(lambda: has_open(p.pid, fifo), 60), "brdfctl never opened the FIFO scene")
    _, err, took = interrupt(p, signal.SIGINT)
    check(p.returncode == 130 and "interrupted by SIGINT" in err and "s.json" in err,
          "SIGINT while waiting for a FIFO scene: rc %r %r" % (p.returncode, err))
    check(took < 20, "SIGINT on a FIFO scene took %.1f s" % took)
    # A writer that comes late, in pieces: read to its end.
    text = open(SPHERES).read()

    def writer():
        # Opens once brdfctl has (ENXIO until a reader is there), gives up
        # after a while instead of blocking for ever.
        time.sleep(0.5)
        end = time.monotonic() + 60
        while True:
            try:
                fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
                break
            except OSError:
                if time.monotonic() > end:
                    return
                time.sleep(0.05)
        os.set_blocking(fd, True)
        os.write(fd, text[:10].encode())
        time.sleep(0.5)
        os.write(fd, text[10:].encode())
        os.close(fd)
    th = threading.Thread(target=writer)
    th.start()
    rc, _, err = bounded(ctl, "render", fifo, "--out", os.path.join(d, "late.exr"), timeout=30 + SLACK_S)
    th.join()
    check(rc == 0 and exr_size(os.path.join(d, "late.exr")) == (32, 24), "FIFO scene with a writer: rc %r %r" % (rc, err))
    # Process substitution, as a shell gives it: /dev/fd/N, a pipe.
    p = subprocess.run(["bash", "-c", '"$0" render <(cat "$1") --out "$2"', ctl.exe, SPHERES,
                        os.path.join(d, "subst.exr")], env=ctl.env(), capture_output=True, text=True, timeout=300)
    check(p.returncode == 0 and exr_size(os.path.join(d, "subst.exr")) == (32, 24),
          "render <(cat scene): rc %r %r" % (p.returncode, p.stderr))
    # A pipe has no name to make the default output from.
    p = subprocess.run(["bash", "-c", 'cd "$2" && "$0" render <(cat "$1")', ctl.exe, SPHERES, d],
                       env=ctl.env(), capture_output=True, text=True, timeout=300)
    check(p.returncode == 2 and "--out" in p.stderr, "piped scene without --out: rc %r %r" % (p.returncode, p.stderr))
    # Not a file at all.
    rc, _, err = ctl.run("render", d, "--out", os.path.join(d, "x.exr"))
    check(rc == 4 and "directory" in err, "a directory as the scene: rc %r %r" % (rc, err))


def hang_scene(d):
    """d/hang.json over d/input.gltf, a GRID x GRID vertex grid with its
    buffer in d/input.bin (glTF is never in brdfctl's mesh cache, so every
    render imports it)."""
    import struct
    n = GRID
    pos = b"".join(struct.pack("<3f", i / (n - 1), j / (n - 1), 0.0) for j in range(n) for i in range(n))
    idx = b"".join(struct.pack("<6I", v, v + 1, v + n, v + 1, v + n + 1, v + n)
                   for v in (j * n + i for j in range(n - 1) for i in range(n - 1)))
    with open(os.path.join(d, "input.bin"), "wb") as f:
        f.write(pos + idx)
    gltf = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "buffers": [{"byteLength": len(pos) + len(idx), "uri": "input.bin"}],
            "bufferViews": [{"buffer": 0, "byteLength": len(pos)},
                            {"buffer": 0, "byteOffset": len(pos), "byteLength": len(idx)}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": n * n, "type": "VEC3",
                           "min": [0, 0, 0], "max": [1, 1, 0]},
                          {"bufferView": 1, "componentType": 5125, "count": len(idx) // 4, "type": "SCALAR"}]}
    write(os.path.join(d, "input.gltf"), json.dumps(gltf))
    return write(os.path.join(d, "hang.json"), json.dumps({"meshes": [{"path": "input.gltf"}],
                                                          "camera": {"width": 8, "height": 8}}))


class Stopper:
    """While active, SIGSTOPs every brdfctl importer process whose mesh
    lies under directory d (see GRID) once it has mapped libassimp: by then
    it is inside the import, past its own set-up (PR_SET_PDEATHSIG, which
    a process stopped earlier would never reach), where a real hang is."""

    def __init__(self, d):
        self.d = d
        self.stopped = []
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self):
        while not self.done.is_set():
            for pid in importers(self.d):
                if pid in self.stopped:
                    continue
                try:
                    with open("/proc/%d/maps" % pid, "rb") as f:
                        if b"libassimp" not in f.read():
                            continue
                    os.kill(pid, signal.SIGSTOP)
                    self.stopped.append(pid)
                except OSError:
                    pass
            time.sleep(0.005)

    def __enter__(self):
        self.thread.start()
        return self

    def hung(self, n):
        """Waits until n importers have been stopped."""
        return wait_for(lambda: len(self.stopped) >= n, 60, 0.01)

    def __exit__(self, *exc):
        self.done.set()
        self.thread.join()
        for pid in self.stopped:  # after a failed check: none left stopped
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


def test_import_signals(ctl):
    """13.11: SIGINT/SIGTERM during a hung import: exit 130 with a message
    (and a --json document), no importer left."""
    d = os.path.join(tmp, "isig")
    os.mkdir(d)
    scene = hang_scene(d)
    with Stopper(d) as stopper:
        for sig, name in ((signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM")):
            n = len(stopper.stopped)
            p = ctl.popen("--json", "render", scene, "--out", os.path.join(d, "x.exr"))
            check(stopper.hung(n + 1), "%s: no importer process seen" % name)
            kids = importers()
            out, err, _ = interrupt(p, sig)
            check(p.returncode == 130, "%s during import: exit %r, expected 130 (%r)" % (name, p.returncode, err))
            check("interrupted by " + name in err and "input.gltf" in err, "%s: message %r" % (name, err))
            try:
                doc = json.loads(out)
            except ValueError:
                doc = {}
            check(doc.get("ok") is False and doc.get("error", {}).get("exit_code") == 130, "%s: json %r" % (name, out))
            check(wait_for(lambda: not any(os.path.exists("/proc/%d" % k) for k in kids), 30),
                  "%s: importer %r outlived brdfctl" % (name, kids))
        # SIGKILL of brdfctl: the kernel ends the importer (PR_SET_PDEATHSIG).
        n = len(stopper.stopped)
        p = ctl.popen("render", scene, "--out", os.path.join(d, "x.exr"))
        check(stopper.hung(n + 1), "SIGKILL: no importer process seen")
        kids = importers()
        p.kill()
        p.wait()
        check(wait_for(lambda: not any(os.path.exists("/proc/%d" % k) for k in kids), 30),
              "SIGKILL: importer %r outlived brdfctl" % kids)


def test_import_limit(ctl):
    """13.10: the hung import ends after the time limit, in render and in
    batch (whose workers are threads), and the batch's other jobs run."""
    d = os.path.join(tmp, "ilimit")
    os.mkdir(d)
    scene = hang_scene(d)
    with Stopper(d) as stopper:
        t0 = time.monotonic()
        rc, _, err = bounded(ctl, "render", scene, "--out", os.path.join(d, "x.exr"), timeout=IMPORT_LIMIT_S + SLACK_S)
        took = time.monotonic() - t0
        print("render, hung import: %.1f s" % took, flush=True)
        check(rc == 4 and "input.gltf" in err and "longer than the limit" in err, "render hung import: rc %r %r" % (rc, err))
        jobs = write(os.path.join(d, "jobs.jsonl"), json.dumps({"id": "hang", "scene": "hang.json", "out": "h.exr"}) + "\n" +
                     "".join(json.dumps({"id": "ok%d" % i, "scene": SPHERES, "out": "ok%d.exr" % i}) + "\n" for i in range(3)))
        t0 = time.monotonic()
        try:
            rc, doc, err = ctl.json("batch", "-j", "2", jobs, timeout=IMPORT_LIMIT_S + SLACK_S)
        except subprocess.TimeoutExpired:
            rc, doc, err = None, {}, "timed out: batch hangs"
        print("batch, hung import: %.1f s" % (time.monotonic() - t0), flush=True)
        s = doc.get("summary", {})
        check(rc == 1 and s.get("failed") == 1 and s.get("ok") == 3, "batch with a hung import: rc %r %r %s" % (rc, s, err))
        j = {x.get("id"): x for x in doc.get("jobs", [])}.get("hang", {})
        check("longer than the limit" in j.get("error", {}).get("message", ""), "batch hung job %r" % j)
        check(not importers(), "importers left after the batch: %r" % importers())
        check(len(stopper.stopped) == 2, "importers stopped: %r (one per hung import expected)" % stopper.stopped)


def test_batch_sigterm(ctl):
    """13.10: SIGTERM ends a batch stuck in imports promptly (well inside the
    import limit), exit 130, a report consistent with the disk, no importer
    left; a rerun resumes."""
    d = os.path.join(tmp, "bsig")
    os.mkdir(d)
    hang_scene(d)
    lines = [{"id": "ok0", "scene": SPHERES, "out": "ok0.exr"}]
    lines += [{"id": "hang%d" % i, "scene": "hang.json", "out": "h%d.exr" % i} for i in range(2)]
    lines += [{"id": "ok%d" % i, "scene": SPHERES, "out": "ok%d.exr" % i} for i in range(1, 4)]
    jobs = write(os.path.join(d, "jobs.jsonl"), "".join(json.dumps(x) + "\n" for x in lines))
    with Stopper(d) as stopper:
        p = ctl.popen("--json", "batch", "-j", "2", jobs)
        check(stopper.hung(2), "batch: the two hanging imports never started")
        kids = importers()
        out, err, took = interrupt(p, signal.SIGTERM)
        print("batch SIGTERM: ended %.1f s after the signal" % took, flush=True)
        check(p.returncode == 130, "batch SIGTERM: exit %r (%r)" % (p.returncode, err))
        check(took < IMPORT_LIMIT_S, "batch SIGTERM took %.1f s: it waited for the import limit" % took)
        check("interrupted by SIGTERM" in err, "batch SIGTERM message %r" % err)
        try:
            doc = json.loads(out)
        except ValueError:
            doc = {}
        by = {x.get("id"): x for x in doc.get("jobs", [])}
        check(len(by) == 6, "batch SIGTERM report %r" % out[-300:])
        for jid, j in by.items():
            outp = os.path.join(d, os.path.basename(j.get("out") or ""))
            if j.get("status") == "ok":
                check(exr_size(outp) == (32, 24), "job %s ok but its output is not complete" % jid)
            else:
                check(j.get("status") == "not-run" and not os.path.exists(outp),
                      "job %s: status %r, output exists %r" % (jid, j.get("status"), os.path.exists(outp)))
        check(by.get("hang0", {}).get("status") == "not-run" and by.get("hang1", {}).get("status") == "not-run",
              "the interrupted jobs: %r %r" % (by.get("hang0"), by.get("hang1")))
        s = doc.get("summary", {})
        check(s.get("not_run", 0) + s.get("ok", 0) == 6 and s.get("exit_code") == 130, "summary %r" % s)
        check(wait_for(lambda: not any(os.path.exists("/proc/%d" % k) for k in kids), 30),
              "batch SIGTERM: importers %r left" % kids)
        leftovers = [n for n in os.listdir(d) if n.startswith(".brdfctl-")]
        check(not leftovers, "temporary files left: %r" % leftovers)


def test_batch_sigterm_render(ctl):
    """SIGTERM while a batch's renders run in the daemon: cancelled there,
    exit 130, the jobs not-run and nothing written."""
    d = os.path.join(tmp, "bsig-render")
    os.mkdir(d)
    slow = write(os.path.join(d, "slow.json"), json.dumps({
        "spheres": [{"center": [0, 0, 0], "radius": 1}, {"center": [1.5, 0, -1], "radius": 0.6}],
        "camera": {"width": 2048, "height": 2048},
        "integrator": {"name": "path", "spp": 1024, "max_depth": 8}}))
    jobs = write(os.path.join(d, "jobs.jsonl"), "".join(
        json.dumps({"id": "slow%d" % i, "scene": slow, "out": "s%d.exr" % i}) + "\n" for i in range(3)))

    def active():
        rc, doc, _ = ctl.json("stats")
        return doc.get("active_renders", 0) if rc == 0 else 0
    p = ctl.popen("--json", "batch", "-j", "2", jobs)
    check(wait_for(lambda: active() >= 1, 120, 0.2), "batch: no render started")
    out, err, _ = interrupt(p, signal.SIGTERM)
    check(p.returncode == 130 and "interrupted by SIGTERM" in err, "batch SIGTERM mid-render: rc %r %r" % (p.returncode, err))
    try:
        doc = json.loads(out)
    except ValueError:
        doc = {}
    check([j.get("status") for j in doc.get("jobs", [])] == ["not-run"] * 3, "statuses %r" % doc.get("jobs"))
    check(wait_for(lambda: active() == 0, 120, 0.2), "the batch's renders still run in the daemon")
    check(sorted(os.listdir(d)) == ["jobs.jsonl", "slow.json"], "files written: %r" % os.listdir(d))


def test_second_signal(ctl):
    """A wait that cannot be cancelled (a "daemon" that accepts and never
    answers the Hello): the first SIGINT is noted, the second ends brdfctl
    at once, by the signal (docs/brdfctl.md, Conventions)."""
    import socket
    d = os.path.join(tmp, "mute")
    os.mkdir(d)
    path = os.path.join(d, "mute.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(4)
    try:
        p = ctl.popen("--socket", path, "--timeout", "600000", "render", SPHERES, "--out", os.path.join(d, "x.exr"))
        conn, _ = srv.accept()
        p.send_signal(signal.SIGINT)
        try:
            p.wait(2)
        except subprocess.TimeoutExpired:
            pass
        first = p.poll()
        p.send_signal(signal.SIGINT)
        try:
            p.wait(SLACK_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        check(first is None or first == 130, "first SIGINT against a mute daemon: rc %r" % first)
        check(p.returncode in (-signal.SIGINT, 130), "second SIGINT: rc %r (expected killed by SIGINT)" % p.returncode)
        conn.close()
    finally:
        srv.close()
    check(os.listdir(d) == ["mute.sock"], "files written: %r" % os.listdir(d))


def main():
    daemon = Daemon(BRDFD, tmp)
    ctl = Ctl(BRDFCTL, daemon.sock)
    try:
        for t in (test_special_targets, test_modes_and_links, test_all_or_nothing, test_same_path,
                  test_long_names, test_fifo_scene, test_import_limit, test_import_signals, test_batch_sigterm,
                  test_batch_sigterm_render, test_second_signal):
            t0 = time.monotonic()
            t(ctl)
            print("%s: %.1f s" % (t.__name__, time.monotonic() - t0), flush=True)
    finally:
        daemon.stop()
    shutil.rmtree(tmp, ignore_errors=True)
    finish("test_outputs")


main()
