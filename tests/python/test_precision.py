"""Patient-space precision through the Python client (issue #16): a mesh
given in float64 millimetres far from zero, sent relative to its centre
(Mesh.from_arrays(centre=True): MeshHeader.origin), renders as the same
mesh at the origin; the origin is part of the scene id (which the daemon
verifies against its own at the end of the upload); bad origins are the
daemon's named errors; Scene.load keeps brdfctl's origin."""

import json
import math
import os

import numpy as np
import pytest

import brdfd
import brdftest  # noqa: F401  (conftest puts tests/client on the path)

SHIFT = np.array([1.0, -0.6, 1.3]) * 1e5


def icosphere():
    import sys
    sys.path.insert(0, os.path.join(os.environ["BRDFD_SOURCE_ROOT"], "bench", "render"))
    import offset_precision as op
    v, f = op.icosphere()
    return np.array(v, dtype=np.float64), np.array(f, dtype=np.int64)


def scene_at(shift, centre=True):
    v, f = icosphere()
    s = [float(c) for c in shift]
    mesh = brdfd.Mesh.from_arrays(v + shift, f, normals=v, centre=centre)
    return brdfd.Scene(
        meshes=[mesh],
        materials=[brdfd.Material("blinn", 40, 0.6, 0.3)],
        lights=[brdfd.Light("point", position=(3 + s[0], 4 + s[1], 2 + s[2]), intensity=20.0)],
        camera=brdfd.Camera(eye=(2.0 + s[0], 1.5 + s[1], 3.2 + s[2]), look_at=tuple(s), up=(0.0, 1.0, 0.0),
                            fov_deg=40.0, width=48, height=36),
        clip_planes=[brdfd.ClipPlane((0.35 + s[0], s[1], s[2]), (1.0, 0.3, 0.2))],
        spp=1, seed=3, pixel_format="float", layers=["depth"])


def rel_rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


def test_far_mesh_renders_as_at_origin(daemon):
    near, far = scene_at(np.zeros(3)), scene_at(SHIFT)
    assert not near.meshes[0].has_origin()
    assert far.meshes[0].has_origin()
    assert math.isclose(far.meshes[0].origin[0], 1e5, rel_tol=1e-9)
    # float32 relative to the centre, not to zero
    assert float(np.abs(far.meshes[0].vertices).max()) <= 1.0 + 1e-6
    with brdfd.Client(daemon.sock, timeout=300) as c:
        a = c.render(near)
        b = c.render(far)
        # not centred: the float32 vertices at 1e5 are quantized to 0.0078
        q = c.render(scene_at(SHIFT, centre=False))
    assert a.scene_id != b.scene_id  # the origin is part of the id (and the daemon agreed at End)
    ra, rb, rq = a.beauty[..., :3], b.beauty[..., :3], q.beauty[..., :3]
    assert float(ra.max()) > 0.05
    assert rel_rmse(rb, ra) < 1e-5
    assert rel_rmse(rq, ra) > 1e-4  # what the origin is for
    za, zb = a.layers["depth"], b.layers["depth"]
    assert float(np.abs(za - zb).max()) <= 1e-5 * float(za.max())


def test_scene_id_includes_origin():
    v, f = icosphere()
    m0 = brdfd.Mesh.from_arrays(v, f)
    m1 = brdfd.Mesh.from_arrays(v, f, origin=(0.0, 0.0, 0.0))
    m2 = brdfd.Mesh.from_arrays(v, f, origin=(1e5, 0.0, 0.0))
    m3 = brdfd.Mesh.from_arrays(v, f, origin=(1e5, 0.0, 1e-3))
    ids = [brdfd.Scene(meshes=[m]).scene_id() for m in (m0, m1, m2, m3)]
    assert ids[0] == ids[1]  # a zero origin is no origin: ids from before v1.3 stay
    assert len({ids[0], ids[2], ids[3]}) == 3
    assert not m1.header().HasField("origin") and m2.header().HasField("origin")
    with pytest.raises(ValueError, match="origin"):
        brdfd.Mesh.from_arrays(v, f, origin=(float("nan"), 0.0, 0.0))


def test_bad_origins_named_by_daemon(daemon):
    v, f = icosphere()
    with brdfd.Client(daemon.sock, timeout=120) as c:
        assert c.server_info().limits.mesh_origin
        nan = brdfd.Mesh(v.astype("<f4"), f.astype("<u4"), None, 0, origin=(float("nan"), 0.0, 0.0))
        with pytest.raises(brdfd.InvalidArgument) as e:
            c.upload(brdfd.Scene(meshes=[nan]))
        assert e.value.field == "upload_begin.meshes.origin" and "not finite" in str(e.value)
        huge = brdfd.Mesh(v.astype("<f4"), f.astype("<u4"), None, 0, origin=(1e8, 0.0, 0.0))
        with pytest.raises(brdfd.LimitError) as e2:
            c.upload(brdfd.Scene(meshes=[huge]))
        assert e2.value.field == "max_abs_coordinate" and "origin.x" in str(e2.value)
        # origin within the limit, a vertex origin + position beyond it
        edge = brdfd.Mesh(v.astype("<f4"), f.astype("<u4"), None, 0, origin=(9.9999995e6, 0.0, 0.0))
        with pytest.raises(brdfd.LimitError) as e3:
            c.upload(brdfd.Scene(meshes=[edge]))
        assert e3.value.field == "max_abs_coordinate" and "positions" in str(e3.value)


def test_load_keeps_origin(exes, tmp_path):
    """A scene file's far mesh (translate 1e5): Scene.load gives brdfctl's
    origin and positions back, and the same scene id (checked by load)."""
    v, f = icosphere()
    off = tmp_path / "ico.off"
    with open(off, "w") as fh:
        fh.write("OFF\n%d %d 0\n" % (len(v), len(f)))
        for p in v:
            fh.write("%.17g %.17g %.17g\n" % tuple(p))
        for t in f:
            fh.write("3 %d %d %d\n" % tuple(t))
    path = tmp_path / "far.json"
    path.write_text(json.dumps({"meshes": [{"path": str(off), "translate": list(SHIFT)}],
                                "lights": [{"type": "point", "position": list(SHIFT + 3)}]}))
    s = brdfd.Scene.load(path)
    assert s.meshes[0].has_origin()
    assert math.isclose(s.meshes[0].origin[2], 1.3e5, rel_tol=1e-9)
    assert float(np.abs(s.meshes[0].vertices).max()) <= 1.0 + 1e-6
