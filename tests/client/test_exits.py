"""brdfctl never fails silently (issue 12.15): every failing exit says why
on stderr and, with --json, prints one JSON document {"ok": false,
"error": {"exit_code": N, ...}} on stdout whose exit_code is the process's.
Each case is a different exit path: the global option parser, an unknown
command, a subcommand's usage errors, a scene file rejected, an unreachable
daemon. No daemon is needed (the socket does not exist)."""

import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import check, finish, temp_dir, write  # noqa: E402

BRDFCTL = os.path.abspath(sys.argv[1])
tmp = temp_dir()
sock = os.path.join(tmp, "none.sock")
good = write(os.path.join(tmp, "good.json"), json.dumps({"spheres": [{}]}))
bad = write(os.path.join(tmp, "bad.json"), json.dumps({"spheres": [{}], "materials": [{"ka": 0.5}]}))
jobs = write(os.path.join(tmp, "jobs.jsonl"), json.dumps({"scene": "good.json", "out": "o.exr"}) + "\n")

CASES = [
    (["--timeout", "abc", "health"], 2),
    (["--bogus", "health"], 2),
    (["frobnicate"], 2),
    (["render"], 2),
    (["render", good, "--spp", "0"], 2),
    (["render", good, "--size", "12"], 2),
    (["compare", good, "--a", "exact"], 2),
    (["batch", "-j", "0", jobs], 2),
    (["batch", os.path.join(tmp, "missing.jsonl")], 2),
    (["cancel", "-5"], 2),
    (["health", "extra"], 2),
    (["render", bad, "--out", os.path.join(tmp, "x.exr")], 4),
    (["render", os.path.join(tmp, "missing.json"), "--out", os.path.join(tmp, "x.exr")], 4),
    (["health"], 3),
    (["stats"], 3),
    (["models"], 3),
    (["render", good, "--out", os.path.join(tmp, "x.exr")], 3),
    (["batch", jobs], 3),
]

for args, want in CASES:
    for json_mode in (False, True):
        argv = [BRDFCTL, "--socket", sock] + (["--json"] if json_mode else []) + args
        p = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp)
        what = " ".join(["brdfctl"] + argv[1:])
        check(p.returncode == want, "%s: exit %d, expected %d (stderr %r)" % (what, p.returncode, want, p.stderr))
        check(p.stderr.strip() != "", "%s: exit %d with nothing on stderr" % (what, p.returncode))
        if not json_mode:
            continue
        try:
            doc = json.loads(p.stdout)
        except ValueError:
            check(False, "%s: --json, exit %d, stdout is not one JSON document: %r" % (what, p.returncode, p.stdout))
            continue
        check(doc.get("ok") is False, "%s: JSON ok is not false: %r" % (what, doc))
        err = doc.get("error") or (doc.get("summary") if args[0] == "batch" else None) or {}
        check(err.get("exit_code") == p.returncode, "%s: JSON exit_code %r, process exit %d"
              % (what, err.get("exit_code"), p.returncode))
        if "error" in doc:
            check(bool(doc["error"].get("message")), "%s: JSON error without a message: %r" % (what, doc))

finish("test_exits")
