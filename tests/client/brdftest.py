"""Shared helpers of the tests/client integration tests: a private brdfd on a
socket in a temporary directory, brdfctl runs with --json parsed, and
independent readers of the outputs (exrheader for EXR, the PNG header)."""

import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zlib

FAILURES = []


def check(cond, what):
    if not cond:
        FAILURES.append(what)
        print("FAIL: " + what, file=sys.stderr, flush=True)
    return cond


def wait_for(pred, timeout=60.0, step=0.05):
    """Polls pred (no fixed sleeps as synchronisation): True once it holds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


class Daemon:
    """brdfd on a private socket; stopped with SIGTERM (or killed)."""

    def __init__(self, brdfd, tmp, extra=()):
        self.sock = os.path.join(tmp, "brdfd.sock")
        conf = os.path.join(tmp, "brdfd.conf")
        with open(conf, "w") as f:
            f.write("# empty: defaults, plus the test's --set options\n")
        self.log = open(os.path.join(tmp, "brdfd.log"), "ab")
        args = [brdfd, "--config", conf, "--socket", self.sock, "--log-level", "warning",
                "--set", "workers=1", "--set", "render_threads=2"]
        for e in extra:
            args += ["--set", e]
        if os.path.exists(self.sock):
            os.unlink(self.sock)
        self.proc = subprocess.Popen(args, stdout=self.log, stderr=self.log)
        if not wait_for(lambda: os.path.exists(self.sock) or self.proc.poll() is not None, 60):
            raise RuntimeError("brdfd did not create its socket")
        if self.proc.poll() is not None:
            raise RuntimeError("brdfd exited with %d" % self.proc.returncode)

    def kill(self):
        self.proc.kill()
        self.proc.wait()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.kill()
        self.log.close()


class Ctl:
    def __init__(self, brdfctl, sock):
        self.exe = os.path.abspath(brdfctl)
        self.sock = sock

    def env(self, extra=None):
        env = dict(os.environ)
        env["BRDFD_SOCKET"] = self.sock
        env.pop("NO_COLOR", None)
        if extra:
            env.update(extra)
        return env

    def run(self, *args, env=None, timeout=300, cwd=None):
        p = subprocess.run([self.exe] + list(args), capture_output=True, text=True, env=self.env(env),
                           timeout=timeout, cwd=cwd)
        return p.returncode, p.stdout, p.stderr

    def json(self, *args, **kw):
        """Runs with --json; returns (exit code, parsed stdout, stderr)."""
        rc, out, err = self.run("--json", *args, **kw)
        try:
            doc = json.loads(out)
        except ValueError:
            check(False, "brdfctl %s: stdout is not JSON: %r (stderr %r)" % (" ".join(args), out, err))
            doc = {}
        return rc, doc, err

    def popen(self, *args, env=None):
        return subprocess.Popen([self.exe] + list(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env=self.env(env))


def exr_size(path):
    """(width, height) of an EXR from exrheader's dataWindow (an independent
    reader), None when exrheader rejects the file."""
    p = subprocess.run(["exrheader", path], capture_output=True, text=True)
    if p.returncode != 0:
        return None
    for line in p.stdout.splitlines():
        if line.startswith("dataWindow"):
            nums = [int(t) for t in line.replace("(", " ").replace(")", " ").replace(",", " ").split()
                    if t.lstrip("-").isdigit()]
            return nums[2] - nums[0] + 1, nums[3] - nums[1] + 1
    return None


def png_size(path):
    """(width, height) from a PNG's signature and IHDR chunk (CRC checked)."""
    with open(path, "rb") as f:
        data = f.read(33)
    if len(data) < 33 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return None
    if zlib.crc32(data[12:29]) != struct.unpack(">I", data[29:33])[0]:
        return None
    return struct.unpack(">II", data[16:24])


def write(path, text):
    with open(path, "w") as f:
        f.write(text)
    return path


def temp_dir():
    return tempfile.mkdtemp(prefix="brdfctl-it-")


def finish(name):
    if FAILURES:
        print("%s: %d failure(s)" % (name, len(FAILURES)), file=sys.stderr)
        sys.exit(1)
    print("%s: all checks passed" % name)
    sys.exit(0)
