"""mypy --strict passes on the package (client/python/mypy.ini: strict,
lenient only inside the generated brdfd_pb2)."""

import os
import shutil
import subprocess
import sys

import pytest


def test_mypy_strict(exes):
    if shutil.which("mypy") is None:
        pytest.skip("mypy (Debian package mypy) not installed")
    pkg_parent = os.environ["BRDFD_PY_BUILD"]
    conf = os.path.join(exes["src"], "client", "python", "mypy.ini")
    p = subprocess.run([sys.executable, "-m", "mypy", "--config-file", conf,
                        "--cache-dir", os.path.join(pkg_parent, ".mypy_cache"), "-p", "brdfd"],
                       cwd=pkg_parent, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
