"""Scene.load's memo (docs/python.md "Scene.load's memo") and what it rests
on: `brdfctl export --inputs` (docs/brdfctl.md "export"), which names the
files an export was made from with the SHA-256 of what it read, and the
chunk values taken from the frames' bytes (_export._chunk_values)."""

import hashlib
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

import brdfd
from brdfd import _export
from brdfd import brdfd_pb2 as pb
from brdfd import scene as scene_mod

SRC = os.environ["BRDFD_SOURCE_ROOT"]
DEMO = os.path.join(SRC, "client", "demo")


def sha(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@pytest.fixture
def cached(tmp_path, monkeypatch):
    """brdfctl's mesh cache on, in a directory of the test's own (the
    suites run with BRDFCTL_CACHE_MAX=0), an empty memo, and the demo
    scene with its femur copied into tmp_path."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("BRDFCTL_CACHE_MAX", "64M")
    monkeypatch.setattr(scene_mod, "_memo", scene_mod.collections.OrderedDict())
    shutil.copy(os.path.join(DEMO, "femur.off"), tmp_path / "femur.off")
    with open(os.path.join(DEMO, "femur-six-models.json")) as f:
        doc = json.load(f)
    doc.pop("$schema", None)
    doc["camera"]["width"], doc["camera"]["height"] = 96, 32
    doc["integrator"]["spp"] = 1
    path = tmp_path / "demo.json"
    path.write_text(json.dumps(doc))
    return path, doc


def export_inputs(tmp_path, args, cwd, piped=None):
    out = tmp_path / "inputs.json"
    p = subprocess.run([_export.brdfctl_path(), "export", "--inputs", str(out), *args],
                       cwd=cwd, input=piped, stdin=None if piped else subprocess.DEVNULL,
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    assert _export.parse_frames(p.stdout)  # the frames are still the export
    return json.loads(out.read_text())


def test_export_inputs_names_each_file_once_with_its_hash(cached, tmp_path):
    path, _ = cached
    for _round in ("miss", "hit"):  # an import, then the mesh cache's entry
        got = export_inputs(tmp_path, ["demo.json"], cwd=tmp_path)
        assert got == {"complete": True, "files": [
            {"path": "demo.json", "sha256": sha(path)},
            {"path": "femur.off", "sha256": sha(tmp_path / "femur.off")}]}, got
    got = export_inputs(tmp_path, ["--mesh", str(tmp_path / "femur.off")], cwd=SRC)
    assert got == {"complete": True, "files": [
        {"path": str(tmp_path / "femur.off"), "sha256": sha(tmp_path / "femur.off")}]}


def test_export_inputs_incomplete_without_the_mesh_cache_or_from_a_pipe(cached, tmp_path,
                                                                         monkeypatch):
    path, _ = cached
    # A pipe (relative paths in it are the current directory's): nothing
    # to hash again, so not complete; the mesh is still listed.
    got = export_inputs(tmp_path, ["/dev/stdin"], cwd=tmp_path, piped=path.read_bytes())
    assert got == {"complete": False, "files": [
        {"path": "femur.off", "sha256": sha(tmp_path / "femur.off")}]}, got
    monkeypatch.setenv("BRDFCTL_CACHE_MAX", "0")
    got = export_inputs(tmp_path, ["demo.json"], cwd=tmp_path)
    assert got["complete"] is False  # no cache vouches for femur.off
    assert got["files"] == [{"path": "demo.json", "sha256": sha(path)}]


def count_exports(monkeypatch):
    calls = []
    real = _export.run_export

    def counted(*a, **k):
        calls.append(a)
        return real(*a, **k)

    monkeypatch.setattr(_export, "run_export", counted)
    return calls


def test_memo_gives_a_copy_of_the_same_scene_without_brdfctl(cached, monkeypatch):
    path, _ = cached
    calls = count_exports(monkeypatch)
    first = brdfd.Scene.load(path)
    again = brdfd.Scene.load(str(path))
    assert len(calls) == 1
    fresh = brdfd.Scene.load(path, cache=False)
    assert len(calls) == 2
    for s in (again, fresh):
        assert s.scene_id() == first.scene_id()
        assert s.render_request() == first.render_request()
        assert s.upload_begin() == first.upload_begin()
    # A copy: changing what one load gave changes no later load.
    again.meshes[0].vertices[0, 0] += 1.0
    again.materials[0].n = 3.0
    third = brdfd.Scene.load(path)
    assert len(calls) == 2
    assert third.scene_id() == first.scene_id() and third.materials[0].n == 64.0
    assert np.array_equal(third.meshes[0].vertices, first.meshes[0].vertices)


def test_memo_loads_again_when_any_input_changed(cached, tmp_path, monkeypatch):
    path, doc = cached
    calls = count_exports(monkeypatch)
    base = brdfd.Scene.load(path)
    # The scene file: another exponent.
    doc["materials"][0]["n"] = 32
    path.write_text(json.dumps(doc))
    assert brdfd.Scene.load(path).materials[0].n == 32.0 and len(calls) == 2
    # The mesh file: one vertex moved, same size, the mtime put back (the
    # content hash sees it; size and mtime would not).
    femur = tmp_path / "femur.off"
    st = os.stat(femur)
    text = femur.read_text().splitlines(keepends=True)
    i = next(k for k in range(2, len(text)) if text[k].strip())  # the first vertex
    d = next(k for k, c in enumerate(text[i]) if c.isdigit())  # its first digit
    text[i] = text[i][:d] + ("1" if text[i][d] != "1" else "2") + text[i][d + 1:]
    femur.write_text("".join(text))
    assert os.stat(femur).st_size == st.st_size
    os.utime(femur, ns=(st.st_atime_ns, st.st_mtime_ns))
    moved = brdfd.Scene.load(path)
    assert len(calls) == 3 and moved.scene_id() != base.scene_id()
    # Another brdfctl (a rebuilt or upgraded one): loaded again.
    other = tmp_path / "brdfctl-copy"
    shutil.copy2(_export.brdfctl_path(), other)
    libs = os.path.dirname(os.path.realpath(_export.brdfctl_path()))  # libbrdfclient.so.0
    monkeypatch.setenv("LD_LIBRARY_PATH", libs + os.pathsep + os.environ.get("LD_LIBRARY_PATH", ""))
    monkeypatch.setenv("BRDFCTL", str(other))
    assert brdfd.Scene.load(path).scene_id() == moved.scene_id() and len(calls) == 4
    brdfd.Scene.load(path)
    assert len(calls) == 4


def test_memo_never_keeps_a_refusal_nor_runs_when_off(cached, monkeypatch):
    path, doc = cached
    calls = count_exports(monkeypatch)
    doc["materials"][2]["n"] = -1
    path.write_text(json.dumps(doc))
    for k in (1, 2):
        with pytest.raises(brdfd.SceneError, match=r"materials\[2\]\.n: must be > 0, got -1"):
            brdfd.Scene.load(path)
        assert len(calls) == k
    doc["materials"][2]["n"] = 64
    path.write_text(json.dumps(doc))
    monkeypatch.setenv("BRDFCTL_CACHE_MAX", "0")  # the mesh cache off: the memo too
    brdfd.Scene.load(path)
    brdfd.Scene.load(path)
    assert len(calls) == 4 and not scene_mod._memo
    monkeypatch.setenv("BRDFCTL_CACHE_MAX", "64M")
    brdfd.Scene.load(path, cache=False)
    assert len(calls) == 5 and not scene_mod._memo


def chunk_frame(**fields):
    env = pb.Envelope(request_id=3, upload_chunk=pb.UploadSceneChunk(**fields))
    data = env.SerializeToString()
    return _export.parse_frames(_export.HEADER.pack(len(data)) + data)


@pytest.mark.parametrize("vals", [
    [], [0], [127], [128], [16383, 16384], [2**21 - 1, 2**21, 2**28 - 1, 2**28, 2**32 - 1],
    list(np.random.default_rng(7).integers(0, 2**32, 3000, dtype=np.uint64)),
    list(np.random.default_rng(8).integers(0, 300, 3000))])
def test_chunk_indices_from_the_bytes_are_protobufs(vals):
    """The packed varints decoded by numpy equal protobuf's own parse."""
    vals = [int(v) for v in vals]
    fr = chunk_frame(mesh=0, kind=pb.ARRAY_INDICES, offset=0, indices=vals)
    got = _export._chunk_values(fr, 0, fr[0].upload_chunk)
    assert got.dtype == np.dtype("<u4") and got.tolist() == list(fr[0].upload_chunk.indices) == vals


def test_chunk_floats_from_the_bytes_are_protobufs():
    vals = np.random.default_rng(9).standard_normal(1001).astype(np.float32)
    vals[:4] = [0.0, -0.0, np.float32(1e-45), np.float32(3.4e38)]
    fr = chunk_frame(mesh=1, kind=pb.ARRAY_NORMALS, offset=6, floats=vals.tolist())
    got = _export._chunk_values(fr, 0, fr[0].upload_chunk)
    assert got.dtype == np.dtype("<f4")
    assert got.view("<u4").tolist() == vals.view("<u4").tolist()


def test_chunk_values_not_packed_or_split_come_from_the_message():
    """Bytes the fast path does not take (a repeated field sent unpacked,
    or packed in two runs, both valid protobuf) give protobuf's values."""
    def tag(msg, name, wire_type):
        return bytes([msg.DESCRIPTOR.fields_by_name[name].number << 3 | wire_type])

    ch = pb.UploadSceneChunk
    pre = pb.UploadSceneChunk(mesh=1, kind=pb.ARRAY_INDICES, offset=2).SerializeToString()
    unpacked = pre + b"".join(tag(ch, "indices", 0) + bytes([v]) for v in (5, 6, 7))
    split = (pre + tag(ch, "indices", 2) + b"\x02\x05\x06"
             + tag(ch, "indices", 2) + b"\x01\x07")
    for chunk in (unpacked, split):
        env = (pb.Envelope(request_id=3).SerializeToString() + tag(pb.Envelope, "upload_chunk", 2)
               + bytes([len(chunk)]) + chunk)
        fr = _export.parse_frames(_export.HEADER.pack(len(env)) + env)
        assert fr[0].upload_chunk.offset == 2
        assert list(fr[0].upload_chunk.indices) == [5, 6, 7]
        got = _export._chunk_values(fr, 0, fr[0].upload_chunk)
        assert got.tolist() == [5, 6, 7] and got.dtype == np.dtype("<u4")
