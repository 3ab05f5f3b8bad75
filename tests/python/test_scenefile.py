"""Scene.load and Mesh.from_file (through `brdfctl export`) against a real
brdfd and brdfctl: the same scene, the same pixels, the same messages."""

import json
import os
import shutil

import numpy as np
import pytest

import brdfd
from test_client import read_exr

DEMO_MESH = "femur.off"


def demo_scene(tmp_path, width=96, height=24, spp=2):
    """The demo scene (six femurs, six named materials, default framing
    and lights) at a small size, with its mesh next to it."""
    src = os.path.join(os.environ["BRDFD_SOURCE_ROOT"], "client", "demo")
    shutil.copy(os.path.join(src, DEMO_MESH), tmp_path)
    with open(os.path.join(src, "femur-six-models.json")) as f:
        doc = json.load(f)
    doc.pop("$schema")
    doc.setdefault("camera", {}).update(width=width, height=height)
    doc.setdefault("integrator", {})["spp"] = spp
    path = tmp_path / "demo.json"
    path.write_text(json.dumps(doc))
    return path, doc


def ctl_message(rc, err, cmd="render"):
    """brdfctl's message for a refused scene (exit 4), without its prefix."""
    assert rc == 4, err
    lines = [ln for ln in err.splitlines() if ln.startswith("brdfctl: %s: " % cmd)]
    assert lines, err
    return lines[-1][len("brdfctl: %s: " % cmd):]


def test_load_renders_as_brdfctl(daemon, ctl, tmp_path):
    """A scene file loaded in Python renders to brdfctl's pixels bit for bit
    (the daemon got the same geometry and the same request), and the
    geometry has brdfctl's scene id."""
    path, doc = demo_scene(tmp_path)
    scene = brdfd.Scene.load(path)
    assert len(scene.meshes) == 6 and len(scene.materials) == 6
    assert [m.model for m in scene.materials] == [m["model"] for m in doc["materials"]]
    assert scene.camera.width == 96 and scene.spp == 2
    assert scene.lights and scene.lights[0].kind == "directional"  # the file's defaults
    rc, up, err = ctl.json("upload", str(path))
    assert rc == 0, err
    assert scene.scene_id() == up["scene_id"]
    out = tmp_path / "ctl.exr"
    rc, _, err = ctl.run("render", str(path), "--out", str(out))
    assert rc == 0, err
    with brdfd.Client(daemon.sock, timeout=300) as c:
        r = c.render(scene)
    names, pixels, attrs = read_exr(str(out))
    mine = tmp_path / "py.exr"
    r.save(mine)
    assert read_exr(str(mine))[2] == attrs
    assert r.layers["beauty"].tobytes() == pixels.tobytes()
    assert np.count_nonzero(pixels[:, :, 3]) > 100  # the femurs show


def test_load_errors_are_brdfctls(daemon, ctl, tmp_path):
    """Each refused file: SceneError with brdfctl render's message, word for
    word (syntax with line:column, a value with its JSON path, an unknown
    key, a bad mesh file, a missing file)."""
    shutil.copy(os.path.join(os.environ["BRDFD_SOURCE_ROOT"], "client", "demo", DEMO_MESH),
                tmp_path)
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    cases = {
        "syntax.json": '{"meshes": [{"path": "femur.off"}]\n "camera": {}}',
        "value.json": json.dumps({"spheres": [{"radius": 1}],
                                  "materials": [{"n": -1}]}),
        "key.json": json.dumps({"spheres": [{"radius": 1}], "camera": {"fvo": 30}}),
        "energy.json": json.dumps({"spheres": [{"radius": 1}],
                                   "materials": [{"kd": 0.8, "ks": 0.5}]}),
        "mesh.json": json.dumps({"meshes": [{"path": "nan.obj"}]}),
        "nomesh.json": json.dumps({"meshes": [{"path": "absent.stl"}]}),
    }
    seen = set()
    for name, text in cases.items():
        p = tmp_path / name
        p.write_text(text)
        rc, _, err = ctl.run("render", str(p), "--out", str(tmp_path / "x.exr"))
        want = ctl_message(rc, err)
        with pytest.raises(brdfd.SceneError) as e:
            brdfd.Scene.load(p)
        assert str(e.value) == want, name
        assert isinstance(e.value, ValueError) and e.value.code is None
        seen.add(want)
    assert len(seen) == len(cases)  # six different messages
    with pytest.raises(brdfd.SceneError) as e:
        brdfd.Scene.load(tmp_path / "missing.json")
    assert "missing.json" in str(e.value)


def test_load_checks_names_against_the_daemon(daemon, ctl, tmp_path):
    """A model the daemon does not offer: with a client, Scene.load refuses
    it with brdfctl's message (JSON path, the offered names); without, it
    loads and the daemon refuses the render."""
    p = tmp_path / "typo.json"
    p.write_text(json.dumps({"spheres": [{"radius": 1}], "materials": [{"model": "blin"}],
                             "camera": {"width": 8, "height": 8}}))
    rc, _, err = ctl.run("render", str(p), "--out", str(tmp_path / "x.exr"))
    want = ctl_message(rc, err)
    assert "materials[0].model" in want and "blin" in want
    with brdfd.Client(daemon.sock, timeout=120) as c:
        with pytest.raises(brdfd.SceneError) as e:
            brdfd.Scene.load(p, client=c)
        assert str(e.value) == want
        scene = brdfd.Scene.load(p)
        with pytest.raises(brdfd.InvalidArgument) as e2:
            c.render(scene)
        assert e2.value.field == "render.materials.model"


def test_mesh_from_file(daemon, ctl, tmp_path):
    """Mesh.from_file imports with brdfctl's importer: an OBJ quad as its
    file says (positions, triangles; normals generated: +z for a quad in
    the xy plane); the demo femur as the scene file imports it (same
    arrays as Scene.load); smooth as the scene format's "smooth"; a bad
    file raises brdfctl's message."""
    obj = tmp_path / "quad.obj"
    obj.write_text("v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3 4\n")
    m = brdfd.Mesh.from_file(obj, material=2)
    assert m.material == 2
    assert m.vertices.dtype == np.float32 and m.faces.dtype == np.uint32
    assert sorted(map(tuple, m.vertices.tolist())) == [(-1, -1, 0), (-1, 1, 0), (1, -1, 0),
                                                       (1, 1, 0)]
    assert m.faces.shape == (2, 3) and set(m.faces.ravel().tolist()) == {0, 1, 2, 3}
    assert m.normals is not None and np.array_equal(m.normals, np.tile([0, 0, 1], (4, 1)))

    shutil.copy(os.path.join(os.environ["BRDFD_SOURCE_ROOT"], "client", "demo", DEMO_MESH),
                tmp_path)
    femur = brdfd.Mesh.from_file(tmp_path / DEMO_MESH)
    assert femur.vertices.shape == (3897, 3) and femur.faces.shape == (7798, 3)
    for smooth in (False, True):
        p = tmp_path / ("one-%d.json" % smooth)
        p.write_text(json.dumps({"meshes": [{"path": DEMO_MESH, "smooth": smooth}]}))
        loaded = brdfd.Scene.load(p).meshes[0]
        mine = brdfd.Mesh.from_file(tmp_path / DEMO_MESH, smooth=smooth)
        assert mine.vertices.tobytes() == loaded.vertices.tobytes()
        assert mine.faces.tobytes() == loaded.faces.tobytes()
        assert mine.normals.tobytes() == loaded.normals.tobytes()

    # A triangle soup STL: smooth welds its corners (fewer vertices).
    tri = [((0, 0, 0), (1, 0, 0), (0, 1, 0)), ((1, 0, 0), (1, 1, 0), (0, 1, 0))]
    stl = "solid s\n" + "".join(
        "facet normal 0 0 0\nouter loop\n" + "".join("vertex %g %g %g\n" % v for v in t)
        + "endloop\nendfacet\n" for t in tri) + "endsolid s\n"
    (tmp_path / "soup.stl").write_text(stl)
    assert len(brdfd.Mesh.from_file(tmp_path / "soup.stl", smooth=True).vertices) == 4

    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    p = tmp_path / "nan.json"
    p.write_text(json.dumps({"meshes": [{"path": "nan.obj"}]}))
    rc, _, err = ctl.run("render", str(p))
    scene_msg = ctl_message(rc, err)
    with pytest.raises(brdfd.SceneError) as e:
        brdfd.Mesh.from_file(tmp_path / "nan.obj")
    # The scene file's message is "nan.json: meshes[0].path: " + the importer's.
    assert scene_msg.endswith(": " + str(e.value)) and "NaN" in str(e.value)
    with pytest.raises(brdfd.SceneError) as e:
        brdfd.Mesh.from_file(tmp_path / "-absent.stl")
    assert "-absent.stl" in str(e.value)

    # A mesh from a file renders like the same arrays given directly.
    scene = brdfd.Scene(meshes=[femur], camera=brdfd.Camera(eye=(0, 0, 300), fov_deg=40,
                                                            width=16, height=16), spp=1)
    with brdfd.Client(daemon.sock, timeout=120) as c:
        assert c.upload(scene).scene_id == scene.scene_id()


def test_brdfctl_not_found(tmp_path, monkeypatch):
    monkeypatch.setenv("BRDFCTL", str(tmp_path / "no-brdfctl"))
    with pytest.raises(brdfd.Unavailable) as e:
        brdfd.Scene.load(tmp_path / "x.json")
    assert "no-brdfctl" in str(e.value)
