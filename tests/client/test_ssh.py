#!/usr/bin/env python3
"""brdfctl through an SSH-forwarded Unix socket (docs/remote.md), with a real
sshd on loopback: host and user keys generated in a temporary directory,
`ssh -N -L local.sock:daemon.sock`, then health, upload and render through
the tunnel. Exit 77 (meson's SKIP) only when sshd or ssh is not installed.

usage: test_ssh.py BRDFCTL BRDFD SOURCE_ROOT"""

import getpass
import json
import os
import random
import shutil
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, exr_size, finish, temp_dir, wait_for, write  # noqa: E402

SSHD, SSH, KEYGEN = "/usr/sbin/sshd", shutil.which("ssh"), shutil.which("ssh-keygen")
if not os.access(SSHD, os.X_OK) or not SSH or not KEYGEN:
    print("SKIP: openssh-server/openssh-client not installed (sshd, ssh, ssh-keygen)")
    sys.exit(77)

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
tmp = temp_dir()
os.chmod(tmp, 0o700)


def keygen(name):
    path = os.path.join(tmp, name)
    subprocess.run([KEYGEN, "-q", "-t", "ed25519", "-N", "", "-f", path], check=True)
    return path


def start_sshd(host_key, user_pub):
    auth = os.path.join(tmp, "authorized_keys")
    shutil.copy(user_pub, auth)
    os.chmod(auth, 0o600)
    # sshd refuses to start without its privilege separation directory,
    # which only the Debian service unit creates.
    if os.geteuid() == 0:
        os.makedirs("/run/sshd", mode=0o755, exist_ok=True)
    for _ in range(20):
        port = random.randint(41000, 60999)
        conf = write(os.path.join(tmp, "sshd_config"), "\n".join([
            "ListenAddress 127.0.0.1",
            "HostKey " + host_key,
            "PidFile " + os.path.join(tmp, "sshd.pid"),
            "AuthorizedKeysFile " + auth,
            "PasswordAuthentication no",
            "KbdInteractiveAuthentication no",
            "PubkeyAuthentication yes",
            "PermitRootLogin prohibit-password",
            "StrictModes no",
            "UsePAM no",
            "AllowStreamLocalForwarding yes",
            "StreamLocalBindUnlink yes",
            "LogLevel ERROR",
            ""]))
        log = open(os.path.join(tmp, "sshd.log"), "ab")
        p = subprocess.Popen([SSHD, "-D", "-e", "-f", conf, "-p", str(port)], stdout=log, stderr=log)
        # Ready when it accepts TCP; a taken port makes it exit.
        ready = wait_for(lambda: p.poll() is not None or port_open(port), 30)
        if ready and p.poll() is None:
            return p, port
        p.wait()
    raise RuntimeError("sshd did not start (see %s)" % os.path.join(tmp, "sshd.log"))


def port_open(port):
    import socket
    s = socket.socket()
    try:
        s.connect(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def forward(port, user_key, local, remote):
    args = [SSH, "-N", "-F", "/dev/null", "-i", user_key, "-p", str(port),
            "-o", "BatchMode=yes", "-o", "StrictHostKeyChecking=no",
            "-o", "UserKnownHostsFile=/dev/null", "-o", "ExitOnForwardFailure=yes",
            "-o", "StreamLocalBindUnlink=yes", "-o", "LogLevel=ERROR",
            "-L", "%s:%s" % (local, remote), "%s@127.0.0.1" % getpass.getuser()]
    log = open(os.path.join(tmp, "ssh.log"), "ab")
    p = subprocess.Popen(args, stdout=log, stderr=log)
    ok = wait_for(lambda: os.path.exists(local) or p.poll() is not None, 60)
    if not ok or p.poll() is not None:
        raise RuntimeError("ssh -L failed (see %s)" % os.path.join(tmp, "ssh.log"))
    return p


def main():
    daemon = Daemon(BRDFD, tmp)
    sshd, port = start_sshd(keygen("host_key"), keygen("user_key") + ".pub")
    local = os.path.join(tmp, "local.sock")
    ssh = forward(port, os.path.join(tmp, "user_key"), local, daemon.sock)
    try:
        ctl = Ctl(BRDFCTL, local)
        rc, doc, err = ctl.json("health")
        check(rc == 0 and doc.get("status") == "serving", "health through ssh: %d %r %s" % (rc, doc, err))
        shutil.copy(os.path.join(SRC, "client", "demo", "femur.off"), tmp)
        scene = write(os.path.join(tmp, "femur.json"), json.dumps({
            "meshes": [{"path": "femur.off", "center": True, "fit": 1}],
            "camera": {"width": 96, "height": 64}, "integrator": {"spp": 1}}))
        rc, doc, err = ctl.json("upload", scene)
        check(rc == 0 and doc.get("triangles") == 7798, "upload through ssh: %d %r %s" % (rc, doc, err))
        out = os.path.join(tmp, "remote.exr")
        rc, doc, err = ctl.json("render", scene, "--out", out)
        check(rc == 0 and exr_size(out) == (96, 64), "render through ssh: %d %r %s" % (rc, exr_size(out), err))
        # The same scene id as a direct connection: the bytes arrived intact.
        rc, direct, _ = Ctl(BRDFCTL, daemon.sock).json("upload", scene)
        check(direct.get("scene_id") == doc.get("scene_id") and direct.get("already_present") is True,
              "scene id through ssh %r != direct %r" % (doc.get("scene_id"), direct.get("scene_id")))
        # Tunnel gone: unreachable, exit 3.
        ssh.terminate()
        ssh.wait()
        if os.path.exists(local):
            os.unlink(local)
        rc, doc, _ = ctl.json("health")
        check(rc == 3, "health after the tunnel closed: exit %d, expected 3" % rc)
    finally:
        if ssh.poll() is None:
            ssh.terminate()
            ssh.wait()
        sshd.terminate()
        sshd.wait()
        daemon.stop()
    shutil.rmtree(tmp, ignore_errors=True)
    finish("test_ssh")


main()
