"""Fixtures of the Python client tests: a private brdfd (started the way the
tests/client tests start it, tests/client/brdftest.py) and brdfctl.

meson passes BRDFD_EXE, BRDFCTL_EXE, BRDFD_SOURCE_ROOT and a PYTHONPATH
with the build-tree package (tests/python/meson.build)."""

import os
import sys
import tempfile
from typing import Iterator

import pytest

SRC = os.environ["BRDFD_SOURCE_ROOT"]
sys.path.insert(0, os.path.join(SRC, "tests", "client"))

import brdftest  # noqa: E402


@pytest.fixture(scope="session")
def exes() -> "dict[str, str]":
    return {"brdfd": os.environ["BRDFD_EXE"], "brdfctl": os.environ["BRDFCTL_EXE"], "src": SRC}


@pytest.fixture(scope="session")
def daemon(exes: "dict[str, str]") -> Iterator[brdftest.Daemon]:
    tmp = tempfile.mkdtemp(prefix="brdfd-py-")
    d = brdftest.Daemon(exes["brdfd"], tmp)
    yield d
    d.stop()


@pytest.fixture
def private_daemon(exes: "dict[str, str]") -> Iterator[brdftest.Daemon]:
    """A daemon of the test's own (for SIGSTOP)."""
    tmp = tempfile.mkdtemp(prefix="brdfd-py-own-")
    d = brdftest.Daemon(exes["brdfd"], tmp)
    yield d
    try:
        import signal
        d.proc.send_signal(signal.SIGCONT)
    except ProcessLookupError:
        pass
    d.stop()


@pytest.fixture
def ctl(exes: "dict[str, str]", daemon: brdftest.Daemon) -> brdftest.Ctl:
    return brdftest.Ctl(exes["brdfctl"], daemon.sock)
