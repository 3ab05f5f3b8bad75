"""Scene.load keeps every field of what brdfctl export gives, or refuses
(issue 15: a field the Python objects do not carry must never be dropped
without a word; a translucent skin rendered opaque is a wrong image)."""

import glob
import json
import os
import shutil

import numpy as np
import pytest

import brdfd
from brdfd import _export
from brdfd import brdfd_pb2 as pb
from brdfd import scene as scene_mod
from test_client import read_exr

SRC = os.environ["BRDFD_SOURCE_ROOT"]


def scene_files():
    """Every scene file shipped in client/demo and the ones tests render."""
    files = sorted(glob.glob(os.path.join(SRC, "client", "demo", "*.json")))
    assert files, "no demo scene files found"
    return files + [os.path.join(SRC, "tests", "health", "sphere.json")]


def arrays_of(frames):
    """Per (mesh, kind), the concatenated chunk arrays of an export."""
    out = {}
    for env in frames:
        if env.WhichOneof("body") == "upload_chunk":
            ch = env.upload_chunk
            vals = list(ch.indices) if ch.kind == pb.ARRAY_INDICES else list(ch.floats)
            assert ch.offset == len(out.setdefault((ch.mesh, ch.kind), []))
            out[(ch.mesh, ch.kind)] += vals
    return out


def assert_round_trip(path):
    """The scene, serialized again through the public API (upload_begin,
    the mesh arrays, render_request), equals brdfctl export's frames."""
    frames = _export.run_export(["--", str(path)], 300)
    scene = brdfd.Scene.load(path)
    kinds = [b.WhichOneof("body") for b in frames]
    assert kinds[0] == "upload_begin" and kinds[-2:] == ["upload_end", "render"], kinds
    assert scene.upload_begin() == frames[0].upload_begin
    mine = {}
    for i, m in enumerate(scene.meshes):
        mine[(i, pb.ARRAY_POSITIONS)] = m.vertices.reshape(-1).tolist()
        if m.normals is not None:
            mine[(i, pb.ARRAY_NORMALS)] = m.normals.reshape(-1).tolist()
        if m.colors is not None:
            mine[(i, pb.ARRAY_COLORS)] = m.colors.reshape(-1).tolist()
        mine[(i, pb.ARRAY_INDICES)] = m.faces.reshape(-1).tolist()
    assert arrays_of(frames) == mine
    rr = scene.render_request()
    rr.scene_id = scene.scene_id()
    assert rr == frames[-1].render, (rr, frames[-1].render)
    return scene, frames


@pytest.mark.parametrize("path", scene_files(), ids=os.path.basename)
def test_shipped_scene_files_round_trip(path):
    assert_round_trip(path)


def test_test_scenes_round_trip(tmp_path):
    """The scene files test_scenefile renders (its demo at a small size)."""
    from test_scenefile import demo_scene
    path, _ = demo_scene(tmp_path)
    assert_round_trip(path)


def translucent_scene(tmp_path, opacity=0.4):
    """A femur inside a translucent sphere (the skin over the bone),
    small image, direct lighting with shadows; opacity None: the sphere
    opaque, format version 1."""
    shutil.copy(os.path.join(SRC, "client", "demo", "femur.off"), tmp_path)
    doc = {
        "materials": [
            {"name": "bone", "model": "phong", "n": 32, "kd": [0.7, 0.6, 0.5], "ks": 0.2},
            {"name": "skin", "model": "blinn-modified", "n": 16, "kd": [0.8, 0.5, 0.4],
             "ks": 0.1},
        ],
        "meshes": [{"path": "femur.off", "material": "bone"}],
        "spheres": [{"center": [0, 0, 0], "radius": 0.6, "material": "skin"}],
        "camera": {"eye": [0, 0, 3], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 40,
                   "width": 24, "height": 16},
        "lights": [{"type": "directional", "direction": [0.3, -0.5, -0.8], "intensity": 3.0}],
        "integrator": {"name": "direct", "spp": 2, "seed": 1},
    }
    if opacity is not None:
        doc["version"] = 1.2
        doc["materials"][1]["opacity"] = opacity
    else:
        doc["version"] = 1
    path = tmp_path / "translucent.json"
    path.write_text(json.dumps(doc))
    return path


def test_translucent_scene_renders_as_brdfctl(daemon, ctl, tmp_path):
    """Opacity 0.4 loaded in Python renders bit for bit as brdfctl renders
    the same file (through the real daemon), and differs from the same
    scene all opaque (the opacity reached the daemon)."""
    path = translucent_scene(tmp_path)
    scene, _ = assert_round_trip(path)
    assert [m.opacity for m in scene.materials] == [1.0, pytest.approx(0.4)]
    out = tmp_path / "ctl.exr"
    rc, _, err = ctl.run("render", str(path), "--out", str(out))
    assert rc == 0, err
    _, pixels, _ = read_exr(str(out))
    with brdfd.Client(daemon.sock, timeout=300) as c:
        r = c.render(scene)
        scene.materials[1].opacity = 1.0
        opaque = c.render(scene)
    assert r.layers["beauty"].tobytes() == pixels.tobytes()
    assert opaque.layers["beauty"].tobytes() != pixels.tobytes()


def test_guard_names_a_field_the_mapping_drops(tmp_path, monkeypatch):
    """A mapper that does not know a field (as the package before the
    field was added): Scene.load raises SceneError naming it, for a field
    of the render request and one of the geometry."""
    path = translucent_scene(tmp_path)
    real = brdfd.Material.to_pb

    def without_transparency(self):
        m = real(self)
        m.ClearField("transparency")
        return m

    monkeypatch.setattr(brdfd.Material, "to_pb", without_transparency)
    with pytest.raises(brdfd.SceneError) as e:
        brdfd.Scene.load(path)
    assert "render.materials[1].transparency" in str(e.value)
    assert "render.materials[0]" not in str(e.value)  # the opaque one is kept
    assert str(path) in str(e.value)


def test_guard_names_fields_the_frames_carry_and_the_mapping_drops(tmp_path, monkeypatch):
    """Frames with a field set that the mapping ignores: an ambient
    coefficient ka (brdfctl sends none; mapped), then dropped by a mapper
    that does not know it, with a geometry header field dropped too."""
    path = translucent_scene(tmp_path, opacity=None)
    real = brdfd.Material.to_pb
    real_export = _export.run_export

    def with_extra(args, timeout, socket=None):
        frames = real_export(args, timeout, socket)
        frames[-1].render.materials[0].ka.r = 0.25
        return frames

    real_header = brdfd.Mesh.header

    def header_without_normals(self):
        h = real_header(self)
        h.has_normals = False
        return h

    monkeypatch.setattr(_export, "run_export", with_extra)
    scene = brdfd.Scene.load(path)  # ka is mapped
    assert scene.materials[0].ka == (0.25, 0.0, 0.0)
    monkeypatch.setattr(brdfd.Mesh, "header", header_without_normals)
    monkeypatch.setattr(brdfd.Material, "to_pb", lambda self: real(
        brdfd.Material(self.model, self.n, self.kd, self.ks)))
    with pytest.raises(brdfd.SceneError) as e:
        brdfd.Scene.load(path)
    msg = str(e.value)
    assert "render.materials[0].ka" in msg and "upload_begin.meshes[0].has_normals" in msg, msg


def test_guard_names_an_array_the_mapping_has_no_place_for(tmp_path, monkeypatch):
    """A chunk of an array kind the Mesh objects do not carry (a newer
    protocol's per-vertex data): named, not dropped."""
    path = translucent_scene(tmp_path, opacity=None)
    real_export = _export.run_export

    def with_array(args, timeout, socket=None):
        frames = real_export(args, timeout, socket)
        extra = pb.Envelope(request_id=frames[0].request_id,
                            upload_chunk=pb.UploadSceneChunk(mesh=0, kind=99, offset=0,
                                                             floats=[0.5, 0.5, 0.5]))
        frames.insert(len(frames) - 2, extra)
        return frames

    monkeypatch.setattr(_export, "run_export", with_array)
    with pytest.raises(brdfd.SceneError, match=r"upload_chunk\.kind 99 \(mesh 0\)"):
        brdfd.Scene.load(path)


def test_mesh_from_file_is_guarded(tmp_path, monkeypatch):
    real_header = brdfd.Mesh.header

    def header_without_normals(self):
        h = real_header(self)
        h.has_normals = False
        return h

    p = os.path.join(SRC, "client", "demo", "femur.off")
    assert brdfd.Mesh.from_file(p).normals is not None
    monkeypatch.setattr(brdfd.Mesh, "header", header_without_normals)
    with pytest.raises(brdfd.SceneError, match=r"upload_begin\.meshes\[0\]\.has_normals"):
        brdfd.Mesh.from_file(p)


def clipped_scene(tmp_path):
    """Clipping (#15.2-3): a translucent sphere cut by a plane, with its
    own cap colour, and a clip box on everything."""
    doc = {
        "version": 1.2,
        "materials": [
            {"name": "organ", "model": "blinn-modified", "n": 16, "kd": [0.8, 0.5, 0.4],
             "ks": 0.1, "opacity": 0.7, "cap_color": [0.9, 0.1, 0.1]},
            {"name": "back", "model": "phong", "n": 8, "kd": [0.3, 0.6, 0.3], "ks": 0},
        ],
        "spheres": [{"center": [0, 0, 0.5], "radius": 0.6, "material": "organ"},
                    {"center": [0, 0, -2], "radius": 1.5, "material": "back"}],
        "clip": {"planes": [{"point": [0, 0, 0.5], "normal": [0, 0, 1], "materials": ["organ"]}],
                 "box": {"min": [-0.8, -0.4, -4], "max": [0.8, 0.4, 2]}},
        "camera": {"eye": [0, 0, 4], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 50,
                   "width": 24, "height": 16},
        "lights": [{"type": "directional", "direction": [0.2, -0.3, -1], "intensity": 2.0}],
        "ambient": 0.1,
        "integrator": {"name": "direct", "spp": 1, "seed": 1},
        "output": {"format": "float"},
    }
    path = tmp_path / "clipped.json"
    path.write_text(json.dumps(doc))
    return path


def renders_as_brdfctl(daemon, ctl, tmp_path, path, scene):
    """brdfctl's pixels of the file; asserts the Python render of scene
    is the same bit for bit and returns a function that renders variants."""
    out = tmp_path / "ctl.exr"
    rc, _, err = ctl.run("render", str(path), "--out", str(out))
    assert rc == 0, err
    _, pixels, _ = read_exr(str(out))
    with brdfd.Client(daemon.sock, timeout=300) as c:
        assert c.render(scene).layers["beauty"].tobytes() == pixels.tobytes()
    return pixels


def test_clipping_loads_and_renders_as_brdfctl(daemon, ctl, tmp_path):
    """Clip planes, the clip box and cap colours reach the Scene and the
    daemon: round trip, brdfctl's pixels, and a difference without them."""
    path = clipped_scene(tmp_path)
    scene, _ = assert_round_trip(path)
    assert len(scene.clip_planes) == 1 and scene.clip_planes[0].materials == [0]
    assert scene.clip_planes[0].normal == (0.0, 0.0, 1.0)
    assert scene.clip_box is not None and scene.clip_box.min == (-0.8, -0.4, -4.0)
    assert scene.clip_box.materials == []
    assert scene.materials[0].cap_color == (0.9, 0.1, 0.1)
    pixels = renders_as_brdfctl(daemon, ctl, tmp_path, path, scene)
    with brdfd.Client(daemon.sock, timeout=300) as c:
        box, scene.clip_box = scene.clip_box, None
        assert c.render(scene).layers["beauty"].tobytes() != pixels.tobytes()
        scene.clip_box = box
        scene.materials[0].cap_color = None
        assert c.render(scene).layers["beauty"].tobytes() != pixels.tobytes()


def test_guard_names_dropped_clip_planes(tmp_path, monkeypatch):
    """A mapper that forgets the clip planes: SceneError names them."""
    path = clipped_scene(tmp_path)
    real_rr = scene_mod.Scene.from_render_request.__func__

    def without_clip(cls, rr):
        s = real_rr(cls, rr)
        s.clip_planes = []
        return s

    monkeypatch.setattr(scene_mod.Scene, "from_render_request", classmethod(without_clip))
    with pytest.raises(brdfd.SceneError, match=r"render\.clip_planes \(1 in the file, 0 kept\)"):
        brdfd.Scene.load(path)


def test_clipping_values_validated():
    with pytest.raises(ValueError, match="cap_color"):
        brdfd.Material(cap_color=(0.5, 1.2, 0)).to_pb()
    with pytest.raises(ValueError, match="normal"):
        brdfd.ClipPlane(normal=(0, 0, 0)).to_pb()
    with pytest.raises(ValueError, match="axis y"):
        brdfd.ClipBox(min=(0, 1, 0), max=(1, 0, 1)).to_pb()


def test_guard_checks_every_chunk_field_and_the_arrays(tmp_path, monkeypatch):
    """The chunks are compared without their values (fast), and the values
    by the scene id: a field set on a chunk that its kind does not use, a
    field unknown to this package, and array values the mapping changed
    are each refused with SceneError, not rendered."""
    path = translucent_scene(tmp_path, opacity=None)
    real_export = _export.run_export
    real_geometry = _export.geometry

    def first_chunk(frames, kind):
        return next(e for e in frames if e.WhichOneof("body") == "upload_chunk"
                    and e.upload_chunk.kind == kind)

    def stray_floats(args, timeout, socket=None):
        frames = real_export(args, timeout, socket)
        first_chunk(frames, pb.ARRAY_INDICES).upload_chunk.floats.append(0.5)
        return frames

    monkeypatch.setattr(_export, "run_export", stray_floats)
    with pytest.raises(brdfd.SceneError, match=r"lose upload_chunk\.floats"):
        brdfd.Scene.load(path)

    def unknown_field(args, timeout, socket=None):
        frames = real_export(args, timeout, socket)
        ch = first_chunk(frames, pb.ARRAY_POSITIONS).upload_chunk
        ch.MergeFromString(b"\x38\x05")  # field 7, varint 5: not in this .proto
        assert len(ch.UnknownFields()) == 1
        return frames

    monkeypatch.setattr(_export, "run_export", unknown_field)
    with pytest.raises(brdfd.SceneError, match=r"lose upload_chunk "):
        brdfd.Scene.load(path)

    def nudged(frames):
        begin, meshes = real_geometry(frames)
        v, n, f, m, c = meshes[0]
        v = v.copy()
        v[5, 1] = np.nextafter(v[5, 1], np.float32(np.inf))  # one ulp of one value
        return begin, [(v, n, f, m, c)] + meshes[1:]

    monkeypatch.setattr(_export, "run_export", real_export)
    monkeypatch.setattr(_export, "geometry", nudged)
    with pytest.raises(brdfd.SceneError, match=r"mesh arrays .* not those brdfctl export gave"):
        brdfd.Scene.load(path)
    monkeypatch.setattr(_export, "geometry", real_geometry)
    assert brdfd.Scene.load(path).meshes[0].vertices.shape[1] == 3
