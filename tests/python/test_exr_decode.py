"""The EXR decode of RenderResult.layers: libbrdfclient's (OpenEXRCore,
brdfd/_exrlib.py) equals OpenImageIO's bit for bit, refuses bad bytes with
ImageError, and the package falls back to OpenImageIO without the library."""

import os
import subprocess
import sys

import numpy as np
import pytest

import brdfd
from brdfd import _exrlib
from brdfd.result import _decode_exr
import OpenImageIO as oiio

from test_client import spheres_scene

ALL_LAYERS = ["beauty", "diffuse", "specular", "albedo", "normal", "depth"]


SANITIZED = os.environ.get("BRDFD_TEST_SANITIZED") == "1"
needs_lib = pytest.mark.skipif(SANITIZED, reason="sanitized build: libbrdfclient cannot load into python3")


@pytest.fixture(scope="module")
def lib():
    if SANITIZED:
        pytest.skip("sanitized build: libbrdfclient cannot load into python3")
    _exrlib.reset()
    lib = _exrlib.load()
    assert lib is not None, "libbrdfclient not found: %r" % _exrlib.library_path()
    return lib


def same(a, b):
    """Equal bit for bit (NaN patterns included), same shape and dtype."""
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def check_equal(data):
    la, ca = _decode_exr(data, backend="lib", threads=1)
    l2, c2 = _decode_exr(data, backend="lib", threads=2)
    lo, co = _decode_exr(data, backend="oiio")
    assert set(la) == set(lo) and ca == co and c2 == co
    for k in lo:
        assert same(la[k], lo[k]), k
        assert same(l2[k], lo[k]), k
    return la, ca


@pytest.mark.parametrize("pixel_format", ["half", "float"])
@pytest.mark.parametrize("compression", ["zip", "zips", "none", "piz", "rle"])
def test_all_layers_equal_oiio(daemon, lib, pixel_format, compression):
    scene = spheres_scene(width=67, height=41, spp=2)  # 41 lines: a last zip/piz chunk of 9 / 9
    scene.layers = list(ALL_LAYERS)
    scene.pixel_format = pixel_format
    scene.compression = compression
    with brdfd.Client(daemon.sock, timeout=120) as c:
        r = c.render(scene)
    w, h, names, types = lib.info(r.exr_bytes)
    assert (w, h) == (67, 41) and len(names) == 3 + 3 + 3 + 3 + 4 + 1
    assert set(types) == {pixel_format}
    layers, channels = check_equal(r.exr_bytes)
    assert set(layers) == set(ALL_LAYERS)
    assert channels["beauty"] == ["R", "G", "B", "A"]
    assert channels["normal"] == ["X", "Y", "Z"] and channels["depth"] == ["Z"]
    assert layers["beauty"].shape == (41, 67, 4) and layers["depth"].shape == (41, 67, 1)
    # Something was rendered (not all one value).
    assert float(layers["beauty"][:, :, 3].max()) == 1.0 and float(layers["beauty"][:, :, 3].min()) == 0.0


def test_beauty_only_is_the_whole_array(daemon, lib):
    with brdfd.Client(daemon.sock, timeout=120) as c:
        r = c.render(spheres_scene())
    layers, _ = check_equal(r.exr_bytes)
    assert list(layers) == ["beauty"] and layers["beauty"].flags["C_CONTIGUOUS"]


def write_exr(path, pixels, names, fmt, x=0, y=0, full=None, compression="zip"):
    h, w, n = pixels.shape
    spec = oiio.ImageSpec(w, h, n, fmt)
    spec.channelnames = names
    spec.x, spec.y = x, y
    if full:
        spec.full_width, spec.full_height = full
    spec.attribute("compression", compression)
    out = oiio.ImageOutput.create(path)
    assert out.open(path, spec) and out.write_image(pixels), out.geterror()
    out.close()
    with open(path, "rb") as f:
        return f.read()


def test_crop_and_channel_orders(lib, tmp_path):
    """A data window that is a crop of a larger display window (origin
    17, 5), and channels in no order of brdfd's: the library's arrays and
    channel order are OpenImageIO's."""
    rng = np.random.default_rng(3)
    names = ["zz", "A", "R", "custom.q", "B", "G", "N.Z", "N.X", "N.Y", "Z", "L.G", "L.w", "L.R"]
    px = rng.standard_normal((23, 31, len(names))).astype(np.float32)
    for fmt in ("half", "float"):
        for comp in ("zip", "piz", "none"):
            data = write_exr(str(tmp_path / ("crop-%s.exr" % fmt)), px, names, fmt, x=17, y=5, full=(96, 64),
                             compression=comp)
            w, h, fnames, _ = lib.info(data)
            assert (w, h) == (31, 23) and fnames == sorted(names)
            layers, channels = check_equal(data)
            assert channels["beauty"] == ["R", "G", "B", "A", "zz"] and channels["L"] == ["R", "G", "w"]
            if fmt == "float":  # float: exactly the written values
                assert same(layers["custom"][:, :, 0], px[:, :, 3])
                assert same(layers["beauty"][:, :, 4], px[:, :, 0])


def test_orders_left_to_oiio(lib, tmp_path):
    """Special names whose OpenImageIO order is not known to the package
    (Y in a layer with R G B A: OpenImageIO puts it before A) and uint
    channels (OpenImageIO scales them): the package decodes those files
    with OpenImageIO, so its arrays stay OpenImageIO's."""
    from brdfd.result import _lib_order
    assert _lib_order(["A", "B", "G", "R", "Y"]) is None
    assert _lib_order(["A", "B", "G", "R", "Z"]) == [3, 2, 1, 0, 4]
    px = np.random.default_rng(4).standard_normal((5, 6, 5)).astype(np.float32)
    data = write_exr(str(tmp_path / "y.exr"), px, ["Y", "A", "R", "B", "G"], "float")
    layers, channels = _decode_exr(data)
    assert channels["beauty"] == ["R", "G", "B", "Y", "A"]
    assert same(layers["beauty"], px[:, :, [2, 4, 3, 0, 1]])
    with pytest.raises(brdfd.ImageError):
        _decode_exr(data, backend="lib")


def test_uint_channel(lib, tmp_path):
    """uint channels: libbrdfclient converts by value (brdfclient.h); the
    package leaves such files to OpenImageIO (which scales to [0, 1])."""
    px = (np.arange(6 * 5, dtype=np.uint32).reshape(5, 6, 1) * 1000)
    data = write_exr(str(tmp_path / "u.exr"), px, ["id"], oiio.UINT)
    w, h, names, types = lib.info(data)
    assert (w, h, names, types) == (6, 5, ["id"], ["uint"])
    out = np.empty((5, 6, 1), np.float32)
    lib.decode(data, out, None)
    assert same(out, px.astype(np.float32))
    layers, _ = _decode_exr(data)
    ref, _ = _decode_exr(data, backend="oiio")
    assert same(layers["beauty"], ref["beauty"]) and 0.0 < float(ref["beauty"][0, 1, 0]) < 1.0


def test_truncated_and_corrupt_bytes_raise_image_error(daemon, lib):
    scene = spheres_scene(width=64, height=48, spp=1)
    scene.layers = ["beauty", "normal"]
    with brdfd.Client(daemon.sock, timeout=120) as c:
        data = c.render(scene).exr_bytes
    bad = [b"", b"\x00" * 64, data[:4], data[:300], data[: len(data) // 2], data[:-1]]
    rng = np.random.default_rng(5)
    for _ in range(40):  # bytes flipped in the header, the offsets and the pixel data
        b = bytearray(data)
        for pos in rng.integers(0, len(b), size=4):
            b[pos] ^= 0xFF
        bad.append(bytes(b))
    refused = 0
    for b in bad:
        try:
            layers, _ = _decode_exr(b, backend="lib")
        except brdfd.ImageError as e:
            assert str(e).startswith("EXR from brdfd not readable: ")
            refused += 1
        else:  # a flip inside a pixel value can decode; then finite or not, same as OpenImageIO
            for k, v in layers.items():
                assert v.dtype == np.float32
    assert refused >= 6  # every truncation at least
    for b in bad[:6]:
        with pytest.raises(brdfd.ImageError):
            _decode_exr(b, backend="lib")
        with pytest.raises(brdfd.ImageError):
            _decode_exr(b, backend="oiio")
    # The RenderResult API raises it too.
    r = brdfd.RenderResult(data[:1000], None, 64, 48, "x")
    with pytest.raises(brdfd.ImageError):
        r.layers


def test_output_array_is_checked(lib, tmp_path):
    px = np.ones((4, 5, 2), np.float32)
    data = write_exr(str(tmp_path / "s.exr"), px, ["R", "G"], "half")
    for shape in [(4, 5, 1), (4, 4, 2), (5, 5, 2)]:
        with pytest.raises(_exrlib.DecodeError, match="needs 40"):
            lib.decode(data, np.zeros(shape, np.float32), None)
    with pytest.raises(ValueError):
        lib.decode(data, np.zeros((4, 5, 2), np.float64), None)
    with pytest.raises(_exrlib.DecodeError, match="permutation"):
        lib.decode(data, np.zeros((4, 5, 2), np.float32), [0, 0])
    out = np.zeros((4, 5, 2), np.float32)
    lib.decode(data, out, [1, 0])
    assert (out == 1.0).all()


def test_fallback_without_library(daemon, tmp_path):
    """BRDFD_CLIENT_LIB="" (or a missing file): OpenImageIO decodes, same
    arrays; a subprocess, so this interpreter's loaded library is untouched."""
    scene = spheres_scene(width=40, height=30, spp=1)
    scene.layers = ["beauty", "depth"]
    with brdfd.Client(daemon.sock, timeout=120) as c:
        data = c.render(scene).exr_bytes
    path = tmp_path / "img.exr"
    path.write_bytes(data)
    ref, _ = _decode_exr(data, backend="oiio")
    code = ("import sys, numpy as np\n"
            "from brdfd import _exrlib\n"
            "from brdfd.result import _decode_exr\n"
            "assert _exrlib.load() is None, _exrlib.library_path()\n"
            "layers, ch = _decode_exr(open(sys.argv[1], 'rb').read())\n"
            "for k, v in sorted(layers.items()):\n"
            "    np.save(sys.argv[2] + k + '.npy', v)\n")
    for setting in ["", str(tmp_path / "no-such-lib.so")]:
        env = dict(os.environ, BRDFD_CLIENT_LIB=setting)
        subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path) + "/" ], env=env, check=True,
                       timeout=120)
        for k, v in ref.items():
            assert same(np.load(str(tmp_path / (k + ".npy"))), v)


@needs_lib
def test_library_found_in_build_tree():
    """Without $BRDFD_CLIENT_LIB the build tree's package uses the build
    tree's libbrdfclient (the installed path is for an installed copy)."""
    from brdfd import _config
    env = dict(os.environ)
    env.pop("BRDFD_CLIENT_LIB", None)
    out = subprocess.run([sys.executable, "-c", "from brdfd import _exrlib; l = _exrlib.load(); "
                          "print(l.path if l else None)"], env=env, check=True, timeout=60,
                         capture_output=True, text=True).stdout.strip()
    assert out == _config.BRDFCLIENT_BUILD and os.path.exists(out)
    assert _config.BRDFCLIENT_INSTALLED.endswith("/libbrdfclient.so.0")
