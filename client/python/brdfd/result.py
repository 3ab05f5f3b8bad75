"""What the daemon answers, as dataclasses, and the rendered image."""

from __future__ import annotations

import os
import secrets
import tempfile
from dataclasses import dataclass, fields
from typing import Any, Callable, Dict, List, Optional, Tuple, Type, TypeVar

import numpy as np
import numpy.typing as npt

from . import _exrlib
from .errors import ImageError

T = TypeVar("T")


def from_msg(cls: Type[T], msg: Any) -> T:
    """The dataclass cls from the protobuf message fields of the same names.
    Every field of the .proto this package was built from is mapped
    (tests/python/test_mapping.py compares the descriptors); fields a newer
    daemon sends beyond them are ignored."""
    return cls(**{f.name: getattr(msg, f.name) for f in fields(cls)})


@dataclass(frozen=True)
class Limits:
    max_frame_bytes: int
    max_triangles: int
    max_vertices: int
    max_meshes: int
    max_spheres: int
    max_width: int
    max_height: int
    max_spp: int
    max_time_budget_ms: int
    max_materials: int
    max_lights: int
    max_queue: int
    max_queue_per_client: int
    max_chunk_elements: int
    image_chunk_bytes: int
    max_depth: int
    # Added later (0 from a daemon that predates them: not announced).
    cache_budget_mb: int
    max_output_bytes: int
    read_timeout_ms: int
    idle_timeout_ms: int
    max_clients: int
    drain_grace_ms: int
    max_abs_coordinate: float
    max_fov_deg: float
    max_exponent: float
    max_spot_deg: float
    max_clients_per_uid: int
    hello_timeout_ms: int
    upload_timeout_ms: int
    max_upload_mb: int
    upload_budget_mb: int
    max_layers: int  # v1.2: translucent surfaces one ray composites
    max_clip_planes: int  # v1.2: RenderRequest.clip_planes; 0: a daemon without clipping
    mesh_origin: bool  # v1.3: the daemon places meshes by Mesh.origin (MeshHeader.origin)


@dataclass(frozen=True)
class ServerInfo:
    """HelloReply: the names to use in requests and the limits."""
    protocol_version: int
    server_version: str
    models: Tuple[str, ...]
    evaluators: Tuple[str, ...]
    normalizations: Tuple[str, ...]
    integrators: Tuple[str, ...]
    layers: Tuple[str, ...]
    compressions: Tuple[str, ...]
    limits: Limits
    # v1.4: the daemon offers shared images on this connection (the
    # Python client never sends the descriptor probe: always False here).
    shared_images: bool = False


@dataclass(frozen=True)
class Health:
    status: str  # "starting", "serving", "degraded", "draining"
    uptime_sec: int
    detail: str
    peers_refused: int = 0  # as Stats.peers_refused


@dataclass(frozen=True)
class Stats:
    uptime_sec: int
    requests_served: int
    requests_failed: int
    queue_depth: int
    active_renders: int
    clients: int
    cache_bytes: int
    cache_scenes: int
    cache_budget_bytes: int
    renders_done: int
    last_render_usec: int
    mean_render_usec: int
    cache_evictions: int
    upload_bytes: int
    upload_budget_bytes: int
    peers_refused: int  # refused at accept or revoked by a reload (operations.md "Audit trail")


@dataclass(frozen=True)
class Model:
    """A specular model the daemon offers (Material.model)."""
    name: str


@dataclass(frozen=True)
class Upload:
    scene_id: str
    already_present: bool
    triangles: int
    bytes: int
    build_usec: int


@dataclass(frozen=True)
class Progress:
    fraction: float
    tiles_done: int
    tiles_total: int
    queue_position: int  # 0: running; k > 0: queued


@dataclass(frozen=True)
class RenderReport:
    queue_usec: int
    scene_usec: int
    render_usec: int
    encode_usec: int
    total_usec: int
    rays: int
    samples: int
    nonfinite_samples: int
    image_bytes: int
    half_clamped_values: int = 0
    layers_truncated: int = 0  # v1.2: rays past Limits.max_layers translucent surfaces
    frames_sent: int = 0       # v1.3 progressive renders: PreviewFrames sent (0 otherwise;
    frames_dropped: int = 0    # this package does not ask for them yet) and dropped


@dataclass(frozen=True)
class CompareResult:
    usec_a: int
    usec_b: int
    rmse: float
    max_abs: float
    psnr_db: float
    report_a: RenderReport
    report_b: RenderReport


# EXR channel prefixes of the daemon's layers (daemon/core/image.c follows
# OpenEXR's conventions: beauty is the unprefixed RGBA, depth the standard
# "Z", normals "N.X N.Y N.Z").
_LAYER_OF_PREFIX = {"": "beauty", "N": "normal"}


def _exr_path(data: bytes) -> Tuple[str, Callable[[], None]]:
    """A file name OpenImageIO can open holding data, and its clean-up.
    OpenImageIO 2.4's Python reader takes only a file name (its IOProxy,
    which reads from memory, is not in the Python bindings), so the bytes
    go into an anonymous memory file (memfd, opened as /proc/self/fd/N):
    no disk, nothing left behind. A private temporary file where there is
    no memfd."""
    if hasattr(os, "memfd_create") and os.path.isdir("/proc/self/fd"):
        fd = os.memfd_create("brdfd-exr", getattr(os, "MFD_CLOEXEC", 1))
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        except BaseException:
            os.close(fd)
            raise
        return "/proc/self/fd/%d" % fd, lambda: os.close(fd)
    tfd, path = tempfile.mkstemp(suffix=".exr", prefix="brdfd-")
    try:
        with os.fdopen(tfd, "wb") as f:
            f.write(data)
    except BaseException:
        os.unlink(path)
        raise
    return path, lambda: os.unlink(path)


# OpenImageIO's order of an EXR's channels (the order its read_image and
# spec.channelnames give, which this package's arrays have always had): by
# layer ("" first, then "N.", "albedo."... compared as strings); within a
# layer its "special" names first in its own order, then the others in
# the file's (alphabetical) order. Only the layer contents whose order was
# checked against OpenImageIO 2.4 (tests/python/test_exr_decode.py) are
# ordered here: specials among R G B A (R G B A), R G B A and Z (Z after
# A), or X Y Z all three; a layer with any other special name (Y alone,
# Alpha, real, Depth... compared without case) makes _lib_order give None,
# and OpenImageIO decodes that file.
_SPECIAL_ANY_CASE = {"r", "red", "g", "green", "b", "blue", "x", "y", "z", "real", "imag", "a", "alpha",
                     "ar", "ra", "ag", "ga", "ab", "ba", "depth", "zback"}
_RGBA = {"R": 0, "G": 1, "B": 2, "A": 3}
_RGBAZ = dict(_RGBA, Z=4)
_XYZ = {"X": 0, "Y": 1, "Z": 2}


def _lib_order(names: List[str]) -> Optional[List[int]]:
    """File channel indices in OpenImageIO's order, or None where that
    order is not known here."""
    layers: Dict[str, List[int]] = {}
    for i, n in enumerate(names):
        layer, dot, _ = n.rpartition(".")
        layers.setdefault(layer + dot, []).append(i)
    order: List[int] = []
    for layer in sorted(layers):
        idx = layers[layer]
        shorts = {i: names[i][len(layer):] for i in idx}
        special = {s for s in shorts.values() if s.lower() in _SPECIAL_ANY_CASE}
        rank: Dict[str, int]
        if special <= set(_RGBA):
            rank = _RGBA
        elif special <= set(_RGBAZ) and not special & {"X", "Y"}:
            rank = _RGBAZ
        elif special == set(_XYZ):
            rank = _XYZ
        else:
            return None
        order += sorted(idx, key=lambda i: (rank.get(shorts[i], 10000), i))
    return order


def _decode_lib(lib: "_exrlib.ExrLib", data: bytes,
                threads: int) -> Optional[Tuple[npt.NDArray[np.float32], List[str]]]:
    """libbrdfclient's decode into one new array, channels in OpenImageIO's
    order; None for a file OpenImageIO must decode to give the same arrays
    (a uint channel, which it scales to [0, 1] where libbrdfclient converts
    by value; channel names whose order _lib_order does not know)."""
    try:
        width, height, names, types = lib.info(data)
        order = _lib_order(names)
        if order is None or "uint" in types:
            return None
        arr: npt.NDArray[np.float32] = np.empty((height, width, len(names)), dtype=np.float32)
        lib.decode(data, arr, None if order == list(range(len(names))) else order, threads)
    except _exrlib.DecodeError as e:
        raise ImageError("EXR from brdfd not readable: %s" % e) from None
    return arr, [names[i] for i in order]


def _decode_oiio(data: bytes) -> Tuple[npt.NDArray[np.float32], List[str]]:
    """OpenImageIO's decode (the fallback where libbrdfclient is missing)."""
    import OpenImageIO as oiio  # type: ignore[import]

    path, cleanup = _exr_path(data)
    try:
        inp = oiio.ImageInput.open(path)
        if inp is None:
            raise ImageError("EXR from brdfd not readable: " + oiio.geterror())
        try:
            spec = inp.spec()
            pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
            if pixels is None:
                raise ImageError("EXR from brdfd not readable: " + inp.geterror())
        finally:
            inp.close()
    finally:
        cleanup()
    arr = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    return arr, list(spec.channelnames)


def _decode_exr(data: bytes, backend: Optional[str] = None,
                threads: int = 1) -> Tuple[Dict[str, npt.NDArray[np.float32]], Dict[str, List[str]]]:
    """Layers of an EXR by the daemon's layer names (channels R G B A are
    "beauty", Z is "depth", N.X N.Y N.Z "normal", diffuse.R... "diffuse"),
    each float32 H x W x C (C order). Every channel is decoded in one call
    into one new float32 array, by libbrdfclient (OpenEXRCore, _exrlib.py)
    where it is found, else (or for files _decode_lib leaves to it) by
    OpenImageIO; a layer that is all of its
    channels (beauty alone, the default output) is that array itself, the
    others are one copy each of a contiguous channel range. backend
    "lib"/"oiio" forces one (tests); bad bytes raise ImageError."""
    lib = _exrlib.load() if backend != "oiio" else None
    if backend == "lib" and lib is None:
        raise ImageError("libbrdfclient's EXR decode not found (%r)" % _exrlib.library_path())
    got = _decode_lib(lib, data, threads) if lib is not None else None
    if got is None and backend == "lib":
        raise ImageError("libbrdfclient's EXR decode does not give OpenImageIO's arrays for this file")
    arr, chnames = got if got is not None else _decode_oiio(data)
    nchannels = arr.shape[2]
    groups: Dict[str, List[int]] = {}
    names: Dict[str, List[str]] = {}
    for i, ch in enumerate(chnames):
        layer, _, short = ch.rpartition(".")
        layer = _LAYER_OF_PREFIX.get(layer, layer)
        if ch == "Z":
            layer = "depth"
        groups.setdefault(layer, []).append(i)
        names.setdefault(layer, []).append(short)
    layers: Dict[str, npt.NDArray[np.float32]] = {}
    for k, idx in groups.items():
        lo, hi = idx[0], idx[-1] + 1
        if idx != list(range(lo, hi)):  # not a range (not seen from brdfd)
            layers[k] = np.ascontiguousarray(arr[:, :, idx])
        elif hi - lo == nchannels:
            layers[k] = arr  # the whole image: no copy
        else:
            layers[k] = np.ascontiguousarray(arr[:, :, lo:hi])
    return layers, names


class RenderResult:
    """One rendered image: ``exr_bytes`` as the daemon sent them,
    ``layers`` decoded on first use, ``report`` (timings, rays)."""

    def __init__(self, exr_bytes: bytes, report: RenderReport, width: int, height: int,
                 scene_id: str) -> None:
        self.exr_bytes = exr_bytes
        self.report = report
        self.width = width
        self.height = height
        self.scene_id = scene_id
        self._layers: Optional[Dict[str, npt.NDArray[np.float32]]] = None
        self._channels: Dict[str, List[str]] = {}

    @property
    def layers(self) -> Dict[str, npt.NDArray[np.float32]]:
        """{layer name: float32 array H x W x C}; "beauty" is R G B A."""
        if self._layers is None:
            self._layers, self._channels = _decode_exr(self.exr_bytes)
        return self._layers

    @property
    def channels(self) -> Dict[str, List[str]]:
        """{layer name: channel names in the order of its array's last axis}."""
        _ = self.layers
        return self._channels

    @property
    def beauty(self) -> npt.NDArray[np.float32]:
        return self.layers["beauty"]

    def save(self, path: "os.PathLike[str] | str") -> None:
        """Writes the EXR atomically: a temporary file in the same
        directory, fsync, rename over path, fsync of the directory. A
        reader sees the old file or the whole new one."""
        path = os.fspath(path)
        d = os.path.dirname(os.path.abspath(path))
        # Created 0666 less the umask, like any new file (not mkstemp's
        # 0600, and without reading the umask, which is process-wide).
        tmp = os.path.join(d, ".%s.%s.tmp" % (os.path.basename(path), secrets.token_hex(8)))
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(self.exr_bytes)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        dfd = os.open(d, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)

    def to_srgb8(self) -> npt.NDArray[np.uint8]:
        """The beauty RGB clamped to [0, 1] and sRGB-encoded, H x W x 3."""
        rgb = np.clip(self.beauty[:, :, :3], 0.0, 1.0)
        srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
        out: npt.NDArray[np.uint8] = np.round(srgb * 255.0).astype(np.uint8)
        return out

    def _repr_png_(self) -> bytes:
        """PNG preview for Jupyter (OpenImageIO's PNG writer)."""
        import OpenImageIO as oiio

        img = self.to_srgb8()
        fd, path = tempfile.mkstemp(suffix=".png", prefix="brdfd-")
        os.close(fd)
        try:
            out = oiio.ImageOutput.create(path)
            if out is None:
                raise ValueError("no PNG writer: " + oiio.geterror())
            spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, "uint8")
            if not out.open(path, spec) or not out.write_image(img):
                raise ValueError("PNG preview: " + out.geterror())
            out.close()
            with open(path, "rb") as f:
                return f.read()
        finally:
            os.unlink(path)

    def __repr__(self) -> str:
        return "<RenderResult %dx%d, %d EXR bytes, render %.1f ms>" % (
            self.width, self.height, len(self.exr_bytes), self.report.render_usec / 1000.0)

