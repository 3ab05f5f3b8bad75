"""brdfd's Python client against a real brdfd on a private socket."""

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

import brdfd
import brdftest
import OpenImageIO as oiio


def spheres_scene(width=64, height=48, spp=4):
    """Two spheres, one directional and one point light, fixed camera: the
    same scene as spheres_json() below."""
    return brdfd.Scene(
        spheres=[brdfd.Sphere((-0.6, 0.0, 0.0), 0.5, 0), brdfd.Sphere((0.6, 0.0, 0.0), 0.5, 1)],
        materials=[brdfd.Material("phong", 32, (0.5, 0.4, 0.3), 0.4),
                   brdfd.Material("blinn-ndf", 64, 0.3, 0.5)],
        lights=[brdfd.Light("directional", direction=(0.3, -1.0, -0.5), intensity=3.0),
                brdfd.Light("point", position=(0.0, 2.0, 2.0), intensity=(4.0, 4.0, 5.0))],
        camera=brdfd.Camera(eye=(0.0, 0.5, 4.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                            fov_deg=40.0, width=width, height=height),
        spp=spp, seed=7)


def spheres_json(width=64, height=48, spp=4):
    return {
        "version": 1,
        "materials": [{"name": "a", "model": "phong", "n": 32, "kd": [0.5, 0.4, 0.3], "ks": 0.4},
                      {"name": "b", "model": "blinn-ndf", "n": 64, "kd": 0.3, "ks": 0.5}],
        "spheres": [{"center": [-0.6, 0, 0], "radius": 0.5, "material": "a"},
                    {"center": [0.6, 0, 0], "radius": 0.5, "material": "b"}],
        "lights": [{"type": "directional", "direction": [0.3, -1, -0.5], "intensity": 3},
                   {"type": "point", "position": [0, 2, 2], "intensity": [4, 4, 5]}],
        "camera": {"eye": [0, 0.5, 4], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 40,
                   "width": width, "height": height},
        "integrator": {"name": "direct", "spp": spp, "seed": 7},
    }


def quad(z=0.0, material=0):
    v = np.array([[-1, -1, z], [1, -1, z], [1, 1, z], [-1, 1, z]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    return brdfd.Mesh.from_arrays(v, f, material=material)


def read_exr(path):
    """A file decoded by OpenImageIO directly (not through the package):
    channel names, pixels, and the brdfd.* header attributes (what the
    daemon rendered) but the render time, which differs from run to run."""
    inp = oiio.ImageInput.open(path)
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    px = inp.read_image(0, 0, 0, spec.nchannels, "float")
    inp.close()
    attrs = {a.name: a.value for a in spec.extra_attribs
             if a.name.startswith("brdfd.") and a.name != "brdfd.render_seconds"}
    return list(spec.channelnames), np.asarray(px, dtype=np.float32), attrs


def test_health_stats_models(daemon):
    with brdfd.Client(daemon.sock, timeout=60) as c:
        h = c.health()
        assert isinstance(h, brdfd.Health)
        assert h.status == "serving"
        s0 = c.stats()
        assert isinstance(s0, brdfd.Stats)
        assert s0.clients >= 1
        assert s0.peers_refused == 0  # nobody refused by this daemon (allow-lists unset)
        s1 = c.stats()
        assert s1.requests_served > s0.requests_served  # the Stats in between
        names = [m.name for m in c.models()]
        assert names == ["phong", "phong-modified", "blinn", "blinn-modified", "blinn-ndf",
                         "blinn-heightfield"]
        info = c.server_info()
        assert info.protocol_version == 1
        assert info.limits.max_width > 0 and "beauty" in info.layers
        assert info.limits.max_fov_deg == 179 and info.limits.max_chunk_elements == 1000000


def test_default_socket_from_environment(daemon, monkeypatch):
    monkeypatch.setenv("BRDFD_SOCKET", daemon.sock)
    with brdfd.Client() as c:
        assert c.socket_path == daemon.sock
        assert c.health().status == "serving"
    monkeypatch.delenv("BRDFD_SOCKET")
    assert brdfd.Client().socket_path == "/run/brdfd/brdfd.sock"


def test_upload_numpy_scene_id_and_ambient(daemon):
    """Upload from numpy arrays: the daemon's id (Nettle) equals ours
    (hashlib), a second upload is a cache hit, and with no lights a pixel
    on the surface is exactly ambient * kd (PROTOCOL.md "Ambient")."""
    scene = brdfd.Scene(meshes=[quad()], materials=[brdfd.Material("phong", 16, 0.5, 0.25)],
                        ambient=0.5, camera=brdfd.Camera(eye=(0, 0, 3), width=32, height=32),
                        layers=["beauty", "depth"], pixel_format="float", spp=1)
    with brdfd.Client(daemon.sock, timeout=120) as c:
        up = c.upload(scene)
        assert up.scene_id == scene.scene_id()
        assert up.triangles == 2
        again = c.upload(scene)
        assert again.already_present and again.scene_id == up.scene_id
        r = c.render(scene)
        assert r.scene_id == up.scene_id
        assert set(r.layers) == {"beauty", "depth"}
        beauty = r.layers["beauty"]
        assert beauty.dtype == np.float32 and beauty.shape == (32, 32, 4)
        assert r.channels["beauty"] == ["R", "G", "B", "A"]
        assert beauty[16, 16, 0] == np.float32(0.25)
        assert beauty[16, 16, 3] == np.float32(1.0)
        # The eye is 3 from the quad's plane; the centre ray hits it head on.
        assert abs(float(r.layers["depth"][16, 16, 0]) - 3.0) < 1e-2
        # Outside the quad (corner of a 40 degree view at distance 3: ~1.5 off axis).
        assert beauty[0, 0, 3] == 0.0


def test_upload_in_many_chunks(exes, tmp_path):
    """A mesh larger than one chunk: a daemon with max_chunk_elements = 1024
    (its minimum) takes 10000 vertices (30 position chunks, 30 normal
    chunks, 59 index chunks) and computes the same id as the client."""
    d = brdftest.Daemon(exes["brdfd"], str(tmp_path), extra=["max_chunk_elements=1024"])
    try:
        n = 10000
        rng = np.random.default_rng(3)
        v = rng.uniform(-1, 1, size=(n, 3))
        normals = v / np.linalg.norm(v, axis=1, keepdims=True)
        i = np.arange(2 * n)
        f = np.stack([i % n, (i + 1) % n, (i + 2) % n], axis=1)
        scene = brdfd.Scene(meshes=[brdfd.Mesh.from_arrays(v, f, normals=normals)])
        with brdfd.Client(d.sock, timeout=300) as c:
            assert c.server_info().limits.max_chunk_elements == 1024
            up = c.upload(scene)
            assert up.scene_id == scene.scene_id() and up.triangles == 2 * n
            assert not up.already_present
            assert c.upload(scene).already_present
            assert c.drop(up.scene_id)

            # Ctrl-C between two chunks cancels the upload on the daemon:
            # the same connection can start the next upload (a second
            # upload in progress would be ERROR_BUSY).
            other = brdfd.Scene(meshes=[brdfd.Mesh.from_arrays(v[::-1], f)])
            real_send = c._send
            sent = []

            def send_then_interrupt(env, deadline):
                if env.WhichOneof("body") == "upload_chunk" and len(sent) == 5:
                    raise KeyboardInterrupt
                sent.append(env)
                real_send(env, deadline)

            c._send = send_then_interrupt
            with pytest.raises(KeyboardInterrupt):
                c.upload(other)
            c._send = real_send
            assert c._wire is not None  # the connection was kept
            up2 = c.upload(other)
            assert up2.scene_id == other.scene_id() and not up2.already_present
    finally:
        d.stop()


def test_render_equals_brdfctl(daemon, ctl, tmp_path):
    """The same scene through brdfctl (JSON) and through the package: the
    daemon renders the same thing (the EXRs' brdfd.* attributes: plan, spp,
    seed, models... all but the render time), and the package's arrays are
    brdfctl's file's pixels bit for bit as OpenImageIO reads it."""
    path = tmp_path / "spheres.json"
    path.write_text(json.dumps(spheres_json()))
    out = tmp_path / "ctl.exr"
    rc, _, err = ctl.run("render", str(path), "--out", str(out))
    assert rc == 0, err
    with brdfd.Client(daemon.sock, timeout=120) as c:
        r = c.render(spheres_scene())
    names, pixels, attrs = read_exr(str(out))
    assert names == ["R", "G", "B", "A"]
    mine = tmp_path / "py.exr"
    r.save(mine)
    assert mine.read_bytes() == r.exr_bytes
    assert read_exr(str(mine))[2] == attrs and "brdfd.plan" in attrs
    assert r.layers["beauty"].shape == (48, 64, 4)
    assert r.layers["beauty"].tobytes() == pixels.tobytes()
    assert np.count_nonzero(pixels[:, :, 0]) > 100  # the spheres show
    assert r._repr_png_()[:8] == b"\x89PNG\r\n\x1a\n"


def test_save_is_atomic(daemon, tmp_path):
    """save() replaces the target in one rename and leaves no temporary."""
    target = tmp_path / "x.exr"
    target.write_bytes(b"old")
    with brdfd.Client(daemon.sock, timeout=120) as c:
        r = c.render(spheres_scene(16, 16, 1))
    seen = []
    stop = threading.Event()

    def watch():
        while not stop.is_set():
            try:
                seen.append(target.read_bytes())
            except FileNotFoundError:
                seen.append(None)

    t = threading.Thread(target=watch)
    t.start()
    for _ in range(20):
        r.save(target)
    stop.set()
    t.join()
    assert all(s in (b"old", r.exr_bytes) for s in seen)
    assert sorted(os.listdir(tmp_path)) == ["x.exr"]
    # A new file gets 0666 less the umask, as files written by other tools.
    old = os.umask(0o027)
    try:
        r.save(tmp_path / "new.exr")
    finally:
        os.umask(old)
    assert os.stat(tmp_path / "new.exr").st_mode & 0o777 == 0o640
    # A target that cannot be replaced (a directory) fails and leaves no
    # temporary behind.
    (tmp_path / "dir.exr").mkdir()
    with pytest.raises(OSError):
        r.save(tmp_path / "dir.exr")
    assert sorted(os.listdir(tmp_path)) == ["dir.exr", "new.exr", "x.exr"]


def test_compare(daemon, ctl, tmp_path):
    path = tmp_path / "spheres.json"
    path.write_text(json.dumps(spheres_json()))
    with brdfd.Client(daemon.sock, timeout=120) as c:
        same = c.compare(spheres_scene(), "exact:analytic", "exact:analytic")
        diff = c.compare(spheres_scene(), "exact:analytic", ("cs16", "paper"))
    assert same.rmse == 0.0 and same.psnr_db == 999
    assert diff.rmse > 0.0 and diff.max_abs > 0.0
    rc, doc, err = ctl.json("compare", str(path), "--a", "exact:analytic", "--b", "cs16:paper")
    assert rc == 0, err
    assert doc["rmse"] == pytest.approx(diff.rmse, rel=1e-12, abs=0)


def test_errors_from_daemon(daemon):
    """Each error class from a real answer; message and field as the daemon
    sent them (its own wording, checked for the field and value)."""
    settings = spheres_scene()
    with brdfd.Client(daemon.sock, timeout=120) as c:
        sid = c.upload(settings).scene_id
        with pytest.raises(brdfd.LimitError) as e:
            c.render(sid, settings=brdfd.Scene(camera=brdfd.Camera(width=100000)))
        assert e.value.field == "max_width" and e.value.code == "ERROR_LIMIT"
        assert str(e.value).startswith("render.camera.width: 100000")
        with pytest.raises(brdfd.InvalidArgument) as e2:
            c.render(sid, settings=brdfd.Scene(camera=brdfd.Camera(fov_deg=200)))
        assert e2.value.field == "render.camera.fov_deg"
        assert "200" in str(e2.value) and str(e2.value).startswith("render.camera.fov_deg")
        with pytest.raises(brdfd.InvalidArgument) as e3:
            c.render(sid, settings=brdfd.Scene(materials=[brdfd.Material("no-such-model")]))
        assert "no-such-model" in str(e3.value)
        with pytest.raises(brdfd.NotFound) as e4:
            c.render("0" * 64, settings=settings)
        assert e4.value.field == "render.scene_id" and "0" * 64 in str(e4.value)
        # Upload errors come back from the daemon's checks at Begin / End.
        bad_index = brdfd.Mesh.from_arrays(np.zeros((3, 3)) + [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                                           [[0, 1, 3]])
        with pytest.raises(brdfd.InvalidArgument) as e5:
            c.upload(brdfd.Scene(meshes=[bad_index]))
        assert e5.value.field == "meshes.indices"
        assert str(e5.value) == "meshes[0].indices[2]: 3 out of range (vertex_count 3)"
        far = brdfd.Mesh.from_arrays([[0, 0, 0], [1, 0, 0], [0, 1e9, 0]], [[0, 1, 2]])
        with pytest.raises(brdfd.LimitError) as e6:
            c.upload(brdfd.Scene(meshes=[far]))
        assert e6.value.field == "max_abs_coordinate"
        # A render past its time budget: the daemon's ERROR_TIMEOUT.
        slow = brdfd.Scene(spheres=[brdfd.Sphere()], integrator="path", spp=4096,
                           lights=[brdfd.Light("point", position=(0, 3, 3), intensity=10)],
                           camera=brdfd.Camera(width=1024, height=1024), time_budget_ms=50)
        with pytest.raises(brdfd.Timeout) as e7:
            c.render(slow)
        assert e7.value.code == "ERROR_TIMEOUT" and e7.value.field == "time_budget_ms"
        # The connection stays usable after each of them.
        assert c.health().status == "serving"


def slow_scene():
    """A render that runs until its time budget (the daemon's maximum,
    600 s) on any machine: 2048 x 2048 pixels, path tracing at 4096 spp
    with 64 shadowed point lights, unless it is cancelled."""
    lights = [brdfd.Light("point", position=(np.cos(k) * 3, 3, np.sin(k) * 3), intensity=1)
              for k in range(64)]
    return brdfd.Scene(spheres=[brdfd.Sphere()], integrator="path", spp=4096, max_depth=8,
                       lights=lights, camera=brdfd.Camera(width=2048, height=2048))


def test_keyboard_interrupt_cancels(daemon):
    """Ctrl-C during a render (SIGINT at the first progress) cancels it on
    the daemon: KeyboardInterrupt propagates, the connection still works and
    the daemon has no render running shortly after (the render alone would
    take far longer than the wait)."""
    big = slow_scene()
    got = []

    def on_progress(p):
        got.append(p)
        if len(got) == 1:
            os.kill(os.getpid(), signal.SIGINT)

    with brdfd.Client(daemon.sock, timeout=60) as c:
        with pytest.raises(KeyboardInterrupt):
            c.render(big, progress=on_progress, timeout=600)
        assert got
        assert c.health().status == "serving"
        # Far less than the 600 s the render would run (valgrind's pace too).
        assert brdftest_wait(lambda: c.stats().active_renders == 0, 300)
        # Same connection, next render works.
        assert c.render(spheres_scene(8, 8, 1)).width == 8


def test_cancel_from_another_thread(daemon):
    """client.cancel() from a second thread ends the render in progress
    with the daemon's ERROR_CANCELLED; the connection goes on."""
    big = slow_scene()
    started = threading.Event()
    results = []
    with brdfd.Client(daemon.sock, timeout=60) as c:
        assert not c.cancel()  # nothing in progress
        t = threading.Thread(target=lambda: (started.wait(120), results.append(c.cancel())))
        t.start()
        with pytest.raises(brdfd.Cancelled) as e:
            c.render(big, progress=lambda p: started.set(), timeout=600)
        t.join(60)
        assert results == [True]
        assert e.value.code == "ERROR_CANCELLED"
        assert c.health().status == "serving"
        # An upload right after it on the same connection.
        q = brdfd.Scene(meshes=[quad(z=0.25)])
        assert c.upload(q).scene_id == q.scene_id()
        assert brdftest_wait(lambda: c.stats().active_renders == 0, 300)


def brdftest_wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.1)
    return pred()


def test_timeout_against_stopped_daemon(private_daemon):
    """A SIGSTOPped daemon: every call ends with brdfd.Timeout near its
    timeout instead of hanging, on a new and on an open connection."""
    d = private_daemon
    with brdfd.Client(d.sock, timeout=2.0) as c:
        assert c.health(timeout=120).status == "serving"  # generous: valgrind runs this too
        d.proc.send_signal(signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            with pytest.raises(brdfd.Timeout):
                c.stats()
            assert time.monotonic() - t0 < 60
            with pytest.raises(brdfd.Timeout), brdfd.Client(d.sock, timeout=2.0) as fresh:
                fresh.health()
            with pytest.raises(brdfd.Timeout):
                c.render(spheres_scene(8, 8, 1), timeout=2.0)
            assert isinstance(brdfd.Timeout("x"), TimeoutError)
        finally:
            d.proc.send_signal(signal.SIGCONT)
        # After the daemon resumes, the client reconnects.
        assert c.health(timeout=60).status == "serving"


def test_unavailable_without_daemon(tmp_path):
    with pytest.raises(brdfd.Unavailable) as e:
        brdfd.Client(str(tmp_path / "nothing.sock")).health()
    assert "nothing.sock" in str(e.value)


def test_mesh_from_arrays_rejects_bad_shapes():
    with pytest.raises(ValueError, match="vertices"):
        brdfd.Mesh.from_arrays(np.zeros((4, 2)), np.zeros((1, 3), int))
    with pytest.raises(ValueError, match="faces"):
        brdfd.Mesh.from_arrays(np.zeros((4, 3)), np.array([[0, 1, -1]]))
    with pytest.raises(ValueError, match="normals"):
        brdfd.Mesh.from_arrays(np.zeros((4, 3)), np.zeros((1, 3), int), normals=np.zeros((3, 3)))


def test_opacity(daemon):
    """Issue 15.1: Material.opacity goes out as transparency = 1 - opacity;
    a NaN or out-of-range opacity is a ValueError before anything is sent,
    and the daemon names a bad transparency from a client without that
    check. Ambient light alone: the centre ray crosses the front sphere
    twice, then the back one, C = a kd1 + (1 - a) a kd1 + (1 - a)^2 kd2."""
    kd1, kd2, a = (0.2, 0.6, 0.3), (0.8, 0.4, 0.1), 0.25
    for bad in (float("nan"), -0.1, 1.5):
        with pytest.raises(ValueError, match="opacity"):
            brdfd.Material(opacity=bad).to_pb()

    class Unchecked(brdfd.Material):
        def to_pb(self):  # type: ignore[no-untyped-def]
            m = brdfd.Material(model=self.model, kd=self.kd, ks=self.ks).to_pb()
            m.transparency = 1.5
            return m

    spheres = [brdfd.Sphere(center=(0, 0, 1.5), radius=0.5, material=0), brdfd.Sphere(radius=1, material=1)]
    cam = brdfd.Camera(eye=(0, 0, 5), look_at=(0, 0, 0), fov_deg=10, width=16, height=16)
    with brdfd.Client(daemon.sock, timeout=120) as c:
        scene = brdfd.Scene(spheres=spheres, camera=cam, lights=[], ambient=1.0, spp=1, pixel_format="float",
                            materials=[brdfd.Material(kd=kd1, ks=0, opacity=a), brdfd.Material(kd=kd2, ks=0)])
        res = c.render(scene)
        with pytest.raises(brdfd.InvalidArgument) as e:
            c.render(brdfd.Scene(spheres=spheres, camera=cam, materials=[Unchecked("phong"), brdfd.Material()]))
    assert e.value.field == "render.materials.transparency"
    assert str(e.value) == "render.materials[0].transparency: must be in [0, 1] (1 - opacity), got 1.5"
    assert res.report.layers_truncated == 0
    px = res.beauty[8, 8]
    want = [a * k1 + (1 - a) * a * k1 + (1 - a) ** 2 * k2 for k1, k2 in zip(kd1, kd2)]
    assert np.allclose(px[:3], want, atol=1e-5), (px, want)


QUAD_PLY = """ply
format ascii 1.0
element vertex 4
property float x
property float y
property float z
property uchar red
property uchar green
property uchar blue
element face 2
property list uchar int vertex_indices
end_header
-1 -1 0 255 0 0
1 -1 0 0 255 64
1 1 0 51 102 255
-1 1 0 230 230 25
3 0 1 2
3 0 2 3
"""


def test_vertex_colors_equal_brdfctl(daemon, ctl, tmp_path):
    """Issue 15.4: a PLY with vertex colours rendered by brdfctl and by the
    package gives the same pixels bit for bit: Mesh.from_file and
    Scene.load carry the colours (brdfctl export), Mesh.from_arrays(...,
    colors=) sends them (ARRAY_COLORS), the scene ids agree and differ
    from the uncoloured mesh's."""
    ply = tmp_path / "quad.ply"
    ply.write_text(QUAD_PLY)
    doc = {"version": 1.2, "materials": [{"model": "blinn", "n": 20, "kd": 0.7, "ks": 0.2}],
           "meshes": [{"path": "quad.ply"}],
           "camera": {"eye": [0.3, 0.2, 4], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov": 40,
                      "width": 40, "height": 32},
           "lights": [{"type": "point", "position": [1, 2, 3], "intensity": 20}],
           "ambient": 0.05, "integrator": {"spp": 2, "seed": 3}, "output": {"format": "float"}}
    path = tmp_path / "colors.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "ctl.exr"
    rc, _, err = ctl.run("render", str(path), "--out", str(out))
    assert rc == 0, err
    m = brdfd.Mesh.from_file(ply)
    want = np.array([[255, 0, 0], [0, 255, 64], [51, 102, 255], [230, 230, 25]]) / 255.0
    assert m.colors is not None and np.allclose(m.colors, want, atol=1e-7)
    loaded = brdfd.Scene.load(path)
    assert loaded.meshes[0].colors.tobytes() == m.colors.tobytes()
    arrays = brdfd.Mesh.from_arrays(m.vertices, m.faces, m.normals, colors=m.colors)
    loaded.meshes = [arrays]
    plain = brdfd.Scene(meshes=[brdfd.Mesh.from_arrays(m.vertices, m.faces, m.normals)], materials=[])
    assert loaded.scene_id() != plain.scene_id()
    with brdfd.Client(daemon.sock, timeout=120) as c:
        up = c.upload(loaded)
        r = c.render(loaded)
    assert up.scene_id == loaded.scene_id()
    names, pixels, _ = read_exr(str(out))
    assert r.layers["beauty"].tobytes() == pixels.tobytes()
    # the colours show: red at the (-1, -1) corner's side, blue at (1, 1)'s
    px = r.beauty
    assert px[24, 10, 0] > 3 * px[24, 10, 2] and px[8, 28, 2] > 1.4 * px[8, 28, 0], (px[24, 10], px[8, 28])


def test_mesh_from_arrays_rejects_bad_colors():
    v, f = np.zeros((4, 3)), np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match=r"colors: expected shape \(4, 3\)"):
        brdfd.Mesh.from_arrays(v, f, colors=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"colors\[1, 2\]: nan is not in \[0, 1\]"):
        brdfd.Mesh.from_arrays(v, f, colors=[[0, 0, 0], [0, 0, float("nan")], [0, 0, 0], [0, 0, 0]])
    with pytest.raises(ValueError, match=r"colors\[3, 0\]: 1.5 is not in \[0, 1\]"):
        brdfd.Mesh.from_arrays(v, f, colors=[[0, 0, 0], [0, 0, 0], [0, 0, 0], [1.5, 0, 0]])
    assert brdfd.Mesh.from_arrays(v, f, colors=np.ones((4, 3))).header().has_colors
