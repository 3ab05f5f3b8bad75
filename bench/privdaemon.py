"""A private brdfd for the Python benchmarks: started on a socket in a
temporary directory with a configuration of defaults, stopped by the
caller (proc.terminate()). Shared by bench/client/cache.py,
bench/python/python-vs-brdfctl.py and bench/render/demo-cost.py."""

import os
import subprocess
import sys
import time


def start_daemon(brdfd, tmp, who="bench"):
    """Starts brdfd on tmp/brdfd.sock (log in tmp/brdfd.log); returns
    (process, socket path) once the socket exists, exits if it does not
    come up within 60 s."""
    sock = os.path.join(tmp, "brdfd.sock")
    conf = os.path.join(tmp, "brdfd.conf")
    with open(conf, "w") as f:
        f.write("# %s: defaults\n" % who)
    log = open(os.path.join(tmp, "brdfd.log"), "ab")
    proc = subprocess.Popen([brdfd, "--config", conf, "--socket", sock, "--log-level", "warning"],
                            stdout=log, stderr=log)
    for _ in range(600):
        if os.path.exists(sock) or proc.poll() is not None:
            break
        time.sleep(0.1)
    if proc.poll() is not None or not os.path.exists(sock):
        sys.exit("brdfd did not start (see %s/brdfd.log)" % tmp)
    return proc, sock
