#!/usr/bin/env python3
"""docs/remote.md, run as written: the blocks marked `<!-- remote-test: NAME -->`
are taken from the document and executed (with the host name, port, paths
and account name pointed at this test), against a real sshd on loopback and
a private brdfd:

- the forwarding account (useradd/usermod/install as in the `account`
  block, unique name, removed afterwards) in a group standing for
  brdfd-clients, the `sshd_config` Match block appended to sshd's own
  configuration (UsePAM no, so a locked account would be refused), the
  workstation key installed with the `authorized_keys` options;
- the host key checked with `ssh-keyscan` + `ssh-keygen -lf` against the
  `host_fingerprint` block's output, `StrictHostKeyChecking yes`;
- the `ssh_config` entry (with `%i`, ControlMaster) and the local socket
  made by the ExecStart= of systemd/brdfd-tunnel@.service (socat + ssh -T
  to the account's forced command; no user systemd here);
- through it: the `use` block (health, the demo render), an upload with the
  same scene id as a direct connection, the local socket's mode 0600; the
  account runs no other command and forwards nothing (TCP, Unix, remote);
- each row of "When something is down": its message and exit 3.

Exit 77 (meson's SKIP) when sshd/ssh are missing or not run as root.
usage: test_ssh.py BRDFCTL BRDFD SOURCE_ROOT"""

import grp
import os
import pwd
import random
import re
import shlex
import shutil
import signal
import socket
import stat
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, exr_size, finish, temp_dir, wait_for, write  # noqa: E402

SSHD, SSH, KEYGEN = "/usr/sbin/sshd", shutil.which("ssh"), shutil.which("ssh-keygen")
if not os.access(SSHD, os.X_OK) or not SSH or not KEYGEN or not shutil.which("ssh-keyscan") \
        or not os.access("/usr/bin/socat", os.X_OK):
    print("SKIP: openssh-server/openssh-client/socat not installed (sshd, ssh, ssh-keygen, ssh-keyscan, socat)")
    sys.exit(77)
if os.geteuid() != 0:
    print("SKIP: creates the forwarding account of docs/remote.md: needs root")
    sys.exit(77)

BRDFCTL, BRDFD, SRC = (os.path.abspath(a) for a in sys.argv[1:4])
DOC = os.path.join(SRC, "docs", "remote.md")
UNIT = os.path.join(SRC, "systemd", "brdfd-tunnel@.service")
tmp = temp_dir()
os.chmod(tmp, 0o711)          # the account must reach the daemon's socket in it
ws = os.path.join(tmp, "ws")  # the workstation user's home (~)
os.makedirs(os.path.join(ws, ".ssh"), mode=0o700)
tag = "%05d" % (os.getpid() % 100000)
ACCOUNT, GROUP = "brdfdtun" + tag, "brdfdcl" + tag
HOST_ALIAS = "brdfd-render01"


def doc_blocks():
    """{name: text} of the fenced blocks marked in docs/remote.md."""
    text = open(DOC).read()
    return {m.group(1): m.group(2) for m in
            re.finditer(r"<!-- remote-test: (\w+) -->\n```[a-z]*\n(.*?)```", text, re.S)}


def sh(script, **kw):
    p = subprocess.run(["bash", "-euo", "pipefail", "-c", script], capture_output=True, text=True, **kw)
    return p.returncode, p.stdout + p.stderr


def start_sshd(host_key, match_block):
    # sshd refuses to start without its privilege separation directory,
    # which only the Debian service unit creates.
    os.makedirs("/run/sshd", mode=0o755, exist_ok=True)
    for _ in range(20):
        port = random.randint(41000, 60999)
        conf = write(os.path.join(tmp, "sshd_config"), "\n".join([
            "ListenAddress 127.0.0.1",
            "Port %d" % port,
            "HostKey " + host_key,
            "PidFile " + os.path.join(tmp, "sshd.pid"),
            "PasswordAuthentication no",
            "KbdInteractiveAuthentication no",
            "PubkeyAuthentication yes",
            "PermitRootLogin no",
            "StrictModes no",
            "UsePAM no",
            "LogLevel VERBOSE",
            ""]) + match_block)
        log = open(os.path.join(tmp, "sshd.log"), "ab")
        p = subprocess.Popen([SSHD, "-D", "-e", "-f", conf], stdout=log, stderr=log)
        ready = wait_for(lambda: p.poll() is not None or port_open(port), 30)
        if ready and p.poll() is None:
            return p, port
        p.wait()
    raise RuntimeError("sshd did not start (see %s)" % os.path.join(tmp, "sshd.log"))


def port_open(port):
    s = socket.socket()
    try:
        s.connect(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def create_account(blocks):
    subprocess.run(["groupadd", "--system", GROUP], check=True)
    rc, out = sh(blocks["account"].replace("brdfd-tunnel", ACCOUNT).replace("brdfd-clients", GROUP))
    check(rc == 0, "the account block failed: %s" % out)
    entry = pwd.getpwnam(ACCOUNT)
    check(entry.pw_shell == "/bin/sh", "account shell %r" % entry.pw_shell)
    check(ACCOUNT in grp.getgrnam(GROUP).gr_mem, "account not in the clients group")
    return entry


def remove_account():
    subprocess.run(["userdel", "--remove", ACCOUNT], capture_output=True)
    subprocess.run(["groupdel", GROUP], capture_output=True)


def workstation_keys(blocks, port):
    """Runs the workstation_keys block; returns its output (the scanned
    key's fingerprint among it)."""
    script = (blocks["workstation_keys"].replace("~/.ssh", os.path.join(ws, ".ssh"))
              .replace("render01.example.org", "127.0.0.1")
              .replace("ssh-keyscan ", "ssh-keyscan -p %d " % port)
              .replace("/tmp/render01.key", os.path.join(tmp, "render01.key")))
    rc, out = sh(script)
    check(rc == 0, "the workstation_keys block failed: %s" % out)
    return out


def ssh_config(blocks, port, remote_sock):
    text = (blocks["ssh_config"].replace("render01.example.org", "127.0.0.1")
            .replace("brdfd-tunnel", ACCOUNT).replace("~/.ssh", os.path.join(ws, ".ssh"))
            .replace("/run/brdfd/brdfd.sock", remote_sock))
    # Only what points it at this test's sshd is added.
    text = text.replace("    HostName 127.0.0.1\n", "    HostName 127.0.0.1\n    Port %d\n"
                        "    UserKnownHostsFile %s/.ssh/known_hosts\n" % (port, ws))
    return write(os.path.join(ws, ".ssh", "config"), text)


def tunnel_command(cfg, run_user):
    line = [ln for ln in open(UNIT) if ln.startswith("ExecStart=")][0]
    cmd = line[len("ExecStart="):].strip().replace("%i", HOST_ALIAS).replace("%t", run_user)
    check(cmd.startswith("/usr/bin/socat ") and "ssh -T" in cmd, "the unit's ExecStart is %r" % cmd)
    return shlex.split(cmd.replace("ssh -T", "%s -F %s -T" % (SSH, cfg)))


def ssh_args(cfg, *extra):
    # Not through the tunnel's control master: each check is its own login.
    return [SSH, "-F", cfg, "-o", "BatchMode=yes", "-o", "ControlMaster=no", "-o", "ControlPath=none"] + list(extra)


def refused_forward(cfg, spec, connect):
    """Starts ssh -N -L spec, connects through it; True when the far end
    refuses the channel (closed without data) and ssh says so."""
    fwd = subprocess.Popen(ssh_args(cfg, "-N", "-L", spec, HOST_ALIAS), stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    got = None
    try:
        if wait_for(lambda: connect(probe=True) or fwd.poll() is not None, 30) and fwd.poll() is None:
            got = connect(probe=False)
    finally:
        fwd.terminate()
        err = fwd.communicate()[1]
    return got == b"" and ("prohibited" in err or "open failed" in err), got, err


def check_restrictions(cfg, sshd_port, daemon_sock):
    # Any command runs the forced socat instead (here: joined to brdfd,
    # which gets no Hello and no data from /dev/null).
    p = subprocess.run(ssh_args(cfg, HOST_ALIAS, "id"), capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    check("uid=" not in p.stdout, "a command through the account ran: %r" % p.stdout)

    lport = free_port()

    def tcp(probe):
        if probe:
            return port_open(lport)
        with socket.create_connection(("127.0.0.1", lport), timeout=30) as c:
            try:
                return c.recv(64)
            except OSError:
                return b""
    ok, got, err = refused_forward(cfg, "127.0.0.1:%d:127.0.0.1:%d" % (lport, sshd_port), tcp)
    check(ok, "TCP forwarding through the account: got %r, ssh said %r" % (got, err))

    lsock = os.path.join(tmp, "fwd-unix.sock")

    def unix(probe):
        with socket.socket(socket.AF_UNIX) as c:
            try:
                c.connect(lsock)
            except OSError:
                return False if probe else None
            if probe:
                return True
            c.settimeout(30)
            c.sendall(b"\0\0\0\0")
            try:
                return c.recv(64)
            except OSError:
                return b""
    ok, got, err = refused_forward(cfg, "%s:%s" % (lsock, daemon_sock), unix)
    check(ok, "Unix socket forwarding to the daemon through the account: got %r, ssh said %r" % (got, err))

    remote = os.path.join(tmp, "remote-listen.sock")
    p = subprocess.run(ssh_args(cfg, "-N", "-o", "ExitOnForwardFailure=yes", "-R",
                                "%s:%s" % (remote, os.path.join(tmp, "x")), HOST_ALIAS),
                       capture_output=True, text=True, timeout=60)
    check(p.returncode != 0 and not os.path.exists(remote),
          "remote forwarding through the account: rc %d %r" % (p.returncode, p.stderr))


def main():
    blocks = doc_blocks()
    for name in ("account", "sshd_config", "authorized_keys", "host_fingerprint", "workstation_keys",
                 "ssh_config", "tunnel_unit", "use"):
        if not check(name in blocks, "docs/remote.md has no block marked remote-test: %s" % name):
            return
    daemon_sock = os.path.join(tmp, "brdfd.sock")   # where Daemon() binds
    to_test = lambda text: text.replace("brdfd-tunnel", ACCOUNT).replace("/run/brdfd/brdfd.sock", daemon_sock)
    remove_account()
    create_account(blocks)
    created_run_user = False
    daemon = sshd = tunnel = cfg = None
    try:
        host_key = os.path.join(tmp, "ssh_host_ed25519_key")
        subprocess.run([KEYGEN, "-q", "-t", "ed25519", "-N", "", "-f", host_key], check=True)
        sshd, port = start_sshd(host_key, to_test(blocks["sshd_config"]))

        rc, host_fp = sh(blocks["host_fingerprint"].replace("/etc/ssh/ssh_host_ed25519_key.pub", host_key + ".pub"))
        fp = host_fp.split()[1] if rc == 0 and len(host_fp.split()) > 1 else "?"
        out = workstation_keys(blocks, port)
        check(fp.startswith("SHA256:") and fp in out,
              "the workstation's scanned key fingerprint does not match the host's %s: %s" % (fp, out))

        home = pwd.getpwnam(ACCOUNT).pw_dir
        pub = open(os.path.join(ws, ".ssh", "id_ed25519_brdfd.pub")).read().strip()
        line = to_test(blocks["authorized_keys"]).replace("ssh-ed25519 AAAAC3NzaC1lZDI1NTE5AAAA... alice@ws07", pub)
        check(line.startswith('restrict,command="/usr/bin/socat '), "authorized_keys options: %r" % line)
        ak = write(os.path.join(home, ".ssh", "authorized_keys"), line)
        os.chown(ak, pwd.getpwnam(ACCOUNT).pw_uid, pwd.getpwnam(ACCOUNT).pw_gid)
        os.chmod(ak, 0o600)

        daemon = Daemon(BRDFD, tmp)    # empty configuration: only root and itself allowed
        check(daemon.sock == daemon_sock, "the daemon's socket is %s" % daemon.sock)
        os.chown(daemon.sock, -1, grp.getgrnam(GROUP).gr_gid)

        run_user = "/run/user/%d" % os.getuid()
        if not os.path.isdir(run_user):
            os.makedirs(run_user, mode=0o700)
            created_run_user = True
        unit = os.path.join(tmp, "brdfd-tunnel@%s.service" % HOST_ALIAS)
        write(unit, open(UNIT).read().replace("@docdir@", "/usr/share/doc/brdfd"))
        p = subprocess.run(["systemd-analyze", "verify", "--user", "--man=no", unit], capture_output=True, text=True,
                           env=dict(os.environ, XDG_RUNTIME_DIR=run_user))
        check(p.returncode == 0 and not p.stderr.strip(), "systemd-analyze verify --user %s: %s" % (unit, p.stderr))
        cfg = ssh_config(blocks, port, daemon.sock)
        local = os.path.join(run_user, HOST_ALIAS + ".sock")
        log = open(os.path.join(tmp, "tunnel.log"), "ab")
        tunnel = subprocess.Popen(tunnel_command(cfg, run_user), stdout=log, stderr=log)
        if not check(wait_for(lambda: os.path.exists(local) or tunnel.poll() is not None, 60) and tunnel.poll() is None,
                     "the tunnel did not come up (see %s/tunnel.log, sshd.log)" % tmp):
            return
        mode = stat.S_IMODE(os.stat(local).st_mode)
        check(mode == 0o600, "the local socket is %o, docs/remote.md says 0600" % mode)
        ctl = Ctl(BRDFCTL, local)

        # Row: the daemon refuses the account (allow-lists).
        rc, _, err = ctl.run("health")
        check(rc == 3 and "not in allow_users / allow_groups" in err,
              "not allowed by the daemon: rc %d %r" % (rc, err))
        write(os.path.join(tmp, "brdfd.conf"), "allow_groups = %s\n" % GROUP)
        daemon.proc.send_signal(signal.SIGHUP)
        check(wait_for(lambda: ctl.run("health")[0] == 0, 30), "health after allow_groups and a reload")

        # The use block, as written but for paths and a smaller demo image.
        script = (blocks["use"].replace("brdfctl ", BRDFCTL + " ")
                  .replace("/usr/share/brdfd/demo/femur-six-models.json",
                           os.path.join(SRC, "client", "demo", "femur-six-models.json"))
                  .replace("--png femur.png", "--png femur.png --size 360x120 --spp 1"))
        rc, out = sh(script, cwd=tmp)
        check(rc == 0 and exr_size(os.path.join(tmp, "femur.exr")) == (360, 120),
              "the use block through the tunnel: rc %d %s" % (rc, out))
        scene = os.path.join(SRC, "client", "demo", "femur-six-models.json")
        rc, doc, err = ctl.json("upload", scene)
        rc2, direct, _ = Ctl(BRDFCTL, daemon.sock).json("upload", scene)
        check(rc == 0 and rc2 == 0 and doc.get("scene_id") == direct.get("scene_id"),
              "scene id through ssh %r != direct %r (%s)" % (doc.get("scene_id"), direct.get("scene_id"), err))

        check_restrictions(cfg, port, daemon_sock)

        # Row: the daemon behind a working tunnel is down.
        daemon.stop()
        daemon = None
        rc, _, err = ctl.run("health")
        check(rc == 3 and "accepted the connection but closed it before brdfd answered" in err,
              "daemon down behind the tunnel: rc %d %r" % (rc, err))
        # Rows: socat gone and its socket left behind (as after a crash:
        # socat removes it on a clean exit, so one is made), then missing.
        tunnel.terminate()
        tunnel.wait()
        if not os.path.exists(local):
            with socket.socket(socket.AF_UNIX) as stale:
                stale.bind(local)
        rc, _, err = ctl.run("health")
        check(rc == 3 and "Connection refused" in err, "a stale local socket: rc %d %r" % (rc, err))
        os.unlink(local)
        rc, _, err = ctl.run("health")
        check(rc == 3 and "No such file or directory" in err, "no tunnel: rc %d %r" % (rc, err))
    finally:
        if cfg:   # the control master outlives the tunnel (ControlPersist)
            subprocess.run([SSH, "-F", cfg, "-O", "exit", HOST_ALIAS], capture_output=True)
        for p in (tunnel, sshd):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait()
        if daemon is not None:
            daemon.stop()
        remove_account()
        if created_run_user:
            shutil.rmtree("/run/user/%d" % os.getuid(), ignore_errors=True)
    if not os.environ.get("BRDFD_TEST_KEEP"):
        shutil.rmtree(tmp, ignore_errors=True)
    finish("test_ssh")


main()
