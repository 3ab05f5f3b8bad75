"""The tutorial's code (every ```python block of docs/python.md, in order,
in one namespace) runs against a real daemon, with BRDFD_SOCKET pointing at
it and matplotlib drawing to files (Agg)."""

import os
import re

import pytest


def test_tutorial_runs(daemon, exes, tmp_path, monkeypatch):
    text = open(os.path.join(exes["src"], "docs", "python.md")).read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 3
    monkeypatch.setenv("BRDFD_SOCKET", daemon.sock)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    ns = {"__name__": "tutorial", "BRDFD_DEMO": os.path.join(exes["src"], "client", "demo")}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, "docs/python.md block %d" % (i + 1), "exec"), ns)
        except ImportError as e:
            if "matplotlib" in str(e):
                pytest.skip("python3-matplotlib not installed")
            raise
