"""Scenes built in Python: geometry (meshes from numpy arrays, spheres) and
the lighting model (materials, lights, camera, integrator, shading, output).

Geometry is uploaded once and cached by the daemon under its content id
(``Scene.scene_id()``, computed exactly as PROTOCOL.md "Scene id" defines);
the rest travels with every render.
"""

from __future__ import annotations

import collections
import copy
import hashlib
import math
import os
import re
import struct
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

from . import _export
from . import brdfd_pb2 as pb
from .errors import BrdfdError, ProtocolError, SceneError

if TYPE_CHECKING:
    from .client import Client

Vec = Tuple[float, float, float]
ColorLike = Union[float, Tuple[float, float, float]]


def _rgb(c: ColorLike) -> pb.Color:
    if isinstance(c, (int, float)):
        return pb.Color(r=float(c), g=float(c), b=float(c))
    r, g, b = c
    return pb.Color(r=float(r), g=float(g), b=float(b))


def _vec(v: Sequence[float]) -> pb.Vec3:
    x, y, z = v
    return pb.Vec3(x=float(x), y=float(y), z=float(z))


def _unvec(v: pb.Vec3) -> Vec:
    return (v.x, v.y, v.z)


def _unrgb(c: pb.Color) -> ColorLike:
    return c.r if c.r == c.g == c.b else (c.r, c.g, c.b)


# Scene.load and Mesh.from_file: brdfctl's importer has its own time limit
# (30 s plus 1 s per MiB of mesh file); this bounds the whole export.
_EXPORT_TIMEOUT_S = 600.0


class Mesh:
    """A triangle mesh: float32 positions (V x 3), uint32 faces (T x 3),
    optional float32 normals (V x 3), a material index, and optional
    float32 per-vertex colours (V x 3, r g b in [0, 1], protocol v1.2)
    that multiply the material's kd. ``origin`` (protocol v1.3, double
    precision): vertex k is at origin + vertices[k]; a mesh far from zero
    (patient space) keeps float32 precision relative to its own centre.
    None or (0, 0, 0): vertices are world coordinates."""

    def __init__(self, vertices: npt.NDArray[np.float32], faces: npt.NDArray[np.uint32],
                 normals: Optional[npt.NDArray[np.float32]] = None, material: int = 0,
                 colors: Optional[npt.NDArray[np.float32]] = None,
                 origin: Optional[Vec] = None) -> None:
        self.vertices = vertices
        self.faces = faces
        self.normals = normals
        self.material = material
        self.colors = colors
        self.origin = origin

    def has_origin(self) -> bool:
        """True when origin is set and not (0, 0, 0): then it is sent and
        part of the scene id."""
        return self.origin is not None and any(float(c) != 0.0 for c in self.origin)

    @classmethod
    def from_arrays(cls, vertices: npt.ArrayLike, faces: npt.ArrayLike,
                    normals: Optional[npt.ArrayLike] = None, material: int = 0,
                    colors: Optional[npt.ArrayLike] = None,
                    origin: Optional[Sequence[float]] = None, centre: bool = False) -> "Mesh":
        """From array-likes of shape (V, 3), (T, 3) and optionally (V, 3)
        normals and (V, 3) colours. Values are converted to the wire's
        float32 / uint32 (little-endian, C order); a shape that does not
        fit, a negative index or a colour (as float32) that is NaN or
        outside [0, 1] is a ValueError here. Coordinate range and
        finiteness are checked by the daemon.
        ``origin``: the vertices are relative to it (double precision).
        ``centre=True``: the vertices (with origin, if given) are taken in
        double (e.g. float64 patient-space millimetres) and sent relative
        to their bounding-box centre under brdfctl's rule (docs/python.md):
        a mesh far from zero then keeps float32 precision by its size."""
        oc = [0.0, 0.0, 0.0] if origin is None else [float(c) for c in origin]
        if len(oc) != 3 or not all(math.isfinite(c) for c in oc):
            raise ValueError("origin: expected 3 finite numbers, got %r" % (origin,))
        o: Vec = (oc[0], oc[1], oc[2])
        if centre:
            q = np.asarray(vertices, dtype=np.float64)
            if q.ndim != 2 or q.shape[1] != 3:
                raise ValueError("vertices: expected shape (V, 3), got %s" % (q.shape,))
            if len(q):
                ctr = 0.5 * q.min(axis=0) + 0.5 * q.max(axis=0)
                ext = float((q.max(axis=0) - q.min(axis=0)).max())
                if max(abs(o[k] + float(ctr[k])) for k in range(3)) > ext:
                    vertices = q - ctr
                    o = (o[0] + float(ctr[0]), o[1] + float(ctr[1]), o[2] + float(ctr[2]))
                else:
                    vertices = q + np.asarray(o)
                    o = (0.0, 0.0, 0.0)
        v = np.ascontiguousarray(np.asarray(vertices, dtype="<f4"))
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError("vertices: expected shape (V, 3), got %s" % (v.shape,))
        f_in = np.asarray(faces)
        if f_in.ndim != 2 or f_in.shape[1] != 3:
            raise ValueError("faces: expected shape (T, 3), got %s" % (f_in.shape,))
        if f_in.size and not np.issubdtype(f_in.dtype, np.integer):
            raise ValueError("faces: expected integer indices, got %s" % f_in.dtype)
        if f_in.size and (f_in.min() < 0 or f_in.max() > 0xFFFFFFFF):
            raise ValueError("faces: indices must be in 0..2^32-1")
        f = np.ascontiguousarray(f_in.astype("<u4"))
        n = None
        if normals is not None:
            n = np.ascontiguousarray(np.asarray(normals, dtype="<f4"))
            if n.shape != v.shape:
                raise ValueError("normals: expected shape %s like vertices, got %s"
                                 % (v.shape, n.shape))
        c = None
        if colors is not None:
            c = np.ascontiguousarray(np.asarray(colors, dtype="<f4"))
            if c.shape != v.shape:
                raise ValueError("colors: expected shape %s like vertices, got %s"
                                 % (v.shape, c.shape))
            bad = np.argwhere(~((c >= 0) & (c <= 1)))  # NaN fails both
            if len(bad):
                i, k = (int(x) for x in bad[0])
                raise ValueError("colors[%d, %d]: %r is not in [0, 1]" % (i, k, float(c[i, k])))
        if material < 0:
            raise ValueError("material: must be >= 0")
        return cls(v, f, n, material, c, o if any(x != 0.0 for x in o) else None)

    @classmethod
    def from_file(cls, path: Union[str, "os.PathLike[str]"], material: int = 0,
                  smooth: bool = False, timeout: float = _EXPORT_TIMEOUT_S) -> "Mesh":
        """Imports a mesh file (STL, OBJ, PLY, OFF, glTF 2.0) with brdfctl's
        importer (``brdfctl export --mesh``), exactly as a scene file's
        ``{"path": ...}`` entry without placement: all meshes of the file
        merged, node transforms applied, normals scaled to unit length or
        generated where missing; ``smooth`` as the scene format's
        ``"smooth": true``. The file's vertex colours (PLY, OBJ, glTF
        ``COLOR_0``, COFF) come as ``colors``, as a scene file's default
        ``"vertex_colors": true``. A file brdfctl refuses raises SceneError
        with brdfctl's message."""
        if material < 0:
            raise ValueError("material: must be >= 0")
        args = ["--mesh"] + (["--smooth"] if smooth else []) + ["--", os.fspath(path)]
        frames = _export.run_export(args, timeout)
        begin, meshes = _export.geometry(frames)
        if len(meshes) != 1:
            raise ProtocolError("brdfctl export --mesh: expected one mesh, got %d" % len(meshes))
        v, n, f, m, c = meshes[0]
        o = _header_origin(begin.meshes[0])
        _check_lossless(os.fspath(path), frames, Scene(meshes=[cls(v, f, n, m, c, o)], materials=[]))
        return cls(v, f, n, material, c, o)

    def array(self, kind: "pb.ArrayKind") -> Optional[npt.NDArray[np.generic]]:
        """The flat wire array of one ArrayKind; None: this mesh has none."""
        a: Optional[npt.NDArray[np.generic]] = {
            pb.ARRAY_POSITIONS: self.vertices, pb.ARRAY_NORMALS: self.normals,
            pb.ARRAY_COLORS: self.colors, pb.ARRAY_INDICES: self.faces}.get(kind)
        return None if a is None else a.reshape(-1)

    def header(self) -> pb.MeshHeader:
        h = pb.MeshHeader(vertex_count=len(self.vertices), triangle_count=len(self.faces),
                          has_normals=self.normals is not None, material=self.material,
                          has_colors=self.colors is not None)
        if self.has_origin():
            assert self.origin is not None
            h.origin.CopyFrom(_vec(self.origin))
        return h


def _header_origin(h: pb.MeshHeader) -> Optional[Vec]:
    return _unvec(h.origin) if h.HasField("origin") else None


@dataclass
class Sphere:
    center: Vec = (0.0, 0.0, 0.0)
    radius: float = 1.0
    material: int = 0

    def to_pb(self) -> pb.Sphere:
        return pb.Sphere(center=_vec(self.center), radius=float(self.radius),
                         material=self.material)


@dataclass
class Material:
    """One of HelloReply.models (``client.models()``); kd + ks <= 1 per
    channel unless the normalization is "none". opacity in [0, 1]
    (scene format v1.2): a ray goes on through the surface with weight
    1 - opacity; sent as Material.transparency = 1 - opacity."""
    model: str = "phong"
    n: float = 64.0
    kd: ColorLike = 0.5
    ks: ColorLike = 0.4
    opacity: float = 1.0
    ka: Optional[ColorLike] = None  # None: not sent (brdfctl sends no ka; kd reflects ambient)
    cap_color: Optional[ColorLike] = None  # v1.2 clipping caps, [0, 1]; None: kd

    def to_pb(self) -> pb.Material:
        a = float(self.opacity)
        # (not a >= 0 also catches NaN)
        if not (a >= 0.0 and a <= 1.0):
            raise ValueError("opacity: must be in [0, 1], got %r" % (self.opacity,))
        m = pb.Material(model=self.model, n=float(self.n), kd=_rgb(self.kd), ks=_rgb(self.ks),
                        transparency=1.0 - a)
        if self.ka is not None:
            m.ka.CopyFrom(_rgb(self.ka))
        if self.cap_color is not None:
            c = _rgb(self.cap_color)
            if not all(v >= 0.0 and v <= 1.0 for v in (c.r, c.g, c.b)):
                raise ValueError("cap_color: each channel must be in [0, 1], got %r"
                                 % (self.cap_color,))
            m.cap_color.CopyFrom(c)
        return m


def _clip_materials(what: str, materials: Sequence[int]) -> List[int]:
    out = [int(m) for m in materials]
    if any(m < 0 or m > 0xFFFFFFFF for m in out):
        raise ValueError("%s.materials: material indices must be >= 0, got %r" % (what, materials))
    return out


@dataclass
class ClipPlane:
    """v1.2 clipping (PROTOCOL.md "Clipping"): cuts away the open
    half-space the normal points into; materials: indices it applies to,
    empty = all."""
    point: Vec = (0.0, 0.0, 0.0)
    normal: Vec = (0.0, 0.0, 1.0)
    materials: List[int] = field(default_factory=list)

    def to_pb(self) -> pb.ClipPlane:
        n = [float(c) for c in self.normal]
        if not all(math.isfinite(c) for c in n) or not any(n):
            raise ValueError("clip plane normal: must be finite and non-zero, got %r"
                             % (self.normal,))
        return pb.ClipPlane(point=_vec(self.point), normal=_vec(n),
                            materials=_clip_materials("clip plane", self.materials))


@dataclass
class ClipBox:
    """v1.2 clipping: keeps what is inside [min, max] (faces included) of
    the materials named (empty = all), cuts away the rest."""
    min: Vec = (-1.0, -1.0, -1.0)
    max: Vec = (1.0, 1.0, 1.0)
    materials: List[int] = field(default_factory=list)

    def to_pb(self) -> pb.ClipBox:
        for k in range(3):
            # float32 as brdfctl and the daemon compare them
            if not np.float32(self.min[k]) <= np.float32(self.max[k]):
                raise ValueError("clip box: min %r on axis %s is greater than max %r"
                                 % (self.min[k], "xyz"[k], self.max[k]))
        return pb.ClipBox(min=_vec(self.min), max=_vec(self.max),
                          materials=_clip_materials("clip box", self.materials))


@dataclass
class Light:
    """kind: "point", "directional", "spot", "rect" or "environment";
    radiometry as in daemon/core/render.h (PROTOCOL.md)."""
    kind: str = "point"
    position: Vec = (0.0, 0.0, 0.0)
    direction: Vec = (0.0, -1.0, 0.0)
    intensity: ColorLike = 1.0
    spot_inner_deg: float = 0.0
    spot_outer_deg: float = 0.0
    rect_u: Vec = (0.0, 0.0, 0.0)
    rect_v: Vec = (0.0, 0.0, 0.0)
    shadows: bool = True

    _KINDS = {"point": pb.LIGHT_POINT, "directional": pb.LIGHT_DIRECTIONAL,
              "spot": pb.LIGHT_SPOT, "rect": pb.LIGHT_RECT,
              "environment": pb.LIGHT_ENVIRONMENT}

    def to_pb(self) -> pb.Light:
        kind = self._KINDS.get(self.kind)
        if kind is None:
            raise ValueError("light kind %r: expected one of %s"
                             % (self.kind, ", ".join(sorted(self._KINDS))))
        li = pb.Light(kind=kind, position=_vec(self.position), direction=_vec(self.direction),
                      intensity=_rgb(self.intensity), no_shadows=not self.shadows)
        # As brdfctl (client.c pb_view_lists): only the kinds that use them
        # carry the v1.1 fields, so a scene file's lights come out of
        # Scene.load as brdfctl sends them, to the byte.
        if kind == pb.LIGHT_SPOT:
            li.spot_inner_deg = self.spot_inner_deg
            li.spot_outer_deg = self.spot_outer_deg
        elif kind == pb.LIGHT_RECT:
            li.rect_u.CopyFrom(_vec(self.rect_u))
            li.rect_v.CopyFrom(_vec(self.rect_v))
        return li


@dataclass
class Camera:
    eye: Vec = (0.0, 0.0, 3.0)
    look_at: Vec = (0.0, 0.0, 0.0)
    up: Vec = (0.0, 1.0, 0.0)
    fov_deg: float = 40.0
    width: int = 640
    height: int = 480

    def to_pb(self) -> pb.Camera:
        return pb.Camera(eye=_vec(self.eye), look_at=_vec(self.look_at), up=_vec(self.up),
                         fov_deg=float(self.fov_deg), width=self.width, height=self.height)


@dataclass
class Scene:
    """Geometry plus the lighting model of a render. Defaults follow
    brdfctl's scene files where they do not depend on the geometry
    (direct integrator, 16 spp, seed 1, half-float beauty, zip); lights
    default to none (only ``ambient``)."""
    meshes: List[Mesh] = field(default_factory=list)
    spheres: List[Sphere] = field(default_factory=list)
    materials: List[Material] = field(default_factory=lambda: [Material()])
    lights: List[Light] = field(default_factory=list)
    camera: Camera = field(default_factory=Camera)
    ambient: ColorLike = 0.0
    integrator: str = "direct"
    spp: int = 16
    max_depth: int = 4
    seed: int = 1
    evaluator: str = ""       # "": the daemon's default
    normalization: str = ""
    layers: List[str] = field(default_factory=list)  # empty: beauty only
    pixel_format: str = "half"  # or "float"
    compression: str = ""       # "": zip
    time_budget_ms: int = 0     # 0: the daemon's maximum
    clip_planes: List[ClipPlane] = field(default_factory=list)  # v1.2
    clip_box: Optional[ClipBox] = None                          # v1.2: None = no box

    @classmethod
    def load(cls, path: Union[str, "os.PathLike[str]"], client: Optional["Client"] = None,
             timeout: float = _EXPORT_TIMEOUT_S, cache: bool = True) -> "Scene":
        """Loads a JSON scene file (docs/scene-format.md) with brdfctl's own
        loader (``brdfctl export``): the same validation, defaults (framed
        camera, default light), mesh import and error messages as
        ``brdfctl render``. With ``client``, the scene is also checked
        against that daemon's handshake (model and other names, limits),
        as brdfctl does before an upload. A refused file raises SceneError
        with brdfctl's message ("scene.json: materials[2].n: must be > 0,
        got -1"). Output paths of the file are not used (``save()``).

        ``cache``: a file loaded before in this interpreter, by the same
        brdfctl, whose scene file and mesh files all still have the content
        (SHA-256) that brdfctl export read, is not loaded again: the Scene
        is a copy of the one it gave (docs/python.md "Scene.load's
        memo"). Never with ``client`` (the daemon's handshake may have
        changed) nor with BRDFCTL_CACHE_MAX=0."""
        key = _memo_key(path) if cache and client is None else None
        if key is not None:
            hit = _memo_get(key)
            if hit is not None:
                return hit
        args = (["--check"] if client is not None else []) + ["--", os.fspath(path)]
        if key is None:
            frames = _export.run_export(args, timeout,
                                        client.socket_path if client is not None else None)
        else:  # the brdfctl the key names, and the files it read
            frames = _export.run_export(args, timeout, None, inputs=True, exe=key[0][0])
        begin, meshes = _export.geometry(frames)
        scene = cls.from_render_request(_export.render_request(frames))
        scene.meshes = [Mesh(v, f, n, m, c, _header_origin(h))
                        for (v, n, f, m, c), h in zip(meshes, begin.meshes)]
        scene.spheres = [Sphere(_unvec(sp.center), sp.radius, sp.material) for sp in begin.spheres]
        # Before the scene id check: a lost field changes the id too, and
        # this names the field.
        # Names a lost field first (it would change the scene id too),
        # then compares the arrays by the scene id.
        _check_lossless(os.fspath(path), frames, scene)
        if key is not None and frames.inputs is not None:
            _memo_put(key, scene, frames.inputs)
        return scene

    @classmethod
    def from_render_request(cls, rr: pb.RenderRequest) -> "Scene":
        """The lighting model of a RenderRequest (no geometry)."""
        kinds = {v: k for k, v in Light._KINDS.items()}
        lights = []
        for li in rr.lights:
            if li.kind not in kinds:
                raise ProtocolError("light kind %d unknown to this client" % li.kind)
            lights.append(Light(kinds[li.kind], _unvec(li.position), _unvec(li.direction),
                                _unrgb(li.intensity), li.spot_inner_deg, li.spot_outer_deg,
                                _unvec(li.rect_u), _unvec(li.rect_v), not li.no_shadows))
        cam = rr.camera
        return cls(
            materials=[Material(m.model, m.n, _unrgb(m.kd), _unrgb(m.ks), 1.0 - m.transparency,
                                ka=_unrgb(m.ka) if m.HasField("ka") else None,
                                cap_color=_unrgb(m.cap_color) if m.HasField("cap_color") else None)
                       for m in rr.materials],
            lights=lights,
            camera=Camera(_unvec(cam.eye), _unvec(cam.look_at), _unvec(cam.up), cam.fov_deg,
                          cam.width, cam.height),
            ambient=_unrgb(rr.ambient), integrator=rr.integrator.name, spp=rr.integrator.spp,
            max_depth=rr.integrator.max_depth, seed=rr.integrator.seed,
            evaluator=rr.shading.evaluator, normalization=rr.shading.normalization,
            layers=list(rr.output.layers),
            pixel_format="float" if rr.output.format == pb.PIXEL_FLOAT else "half",
            compression=rr.output.compression, time_budget_ms=rr.time_budget_ms,
            clip_planes=[ClipPlane(_unvec(cp.point), _unvec(cp.normal), list(cp.materials))
                         for cp in rr.clip_planes],
            clip_box=ClipBox(_unvec(rr.clip_box.min), _unvec(rr.clip_box.max),
                             list(rr.clip_box.materials)) if rr.HasField("clip_box") else None)

    def scene_id(self) -> str:
        """Lowercase hex SHA-256 of the canonical geometry (PROTOCOL.md)."""
        h = hashlib.sha256()
        h.update(b"brdfd-scene-v1\0")
        h.update(struct.pack("<II", len(self.meshes), len(self.spheres)))
        for m in self.meshes:
            # bit 0 has_normals, bit 1 has_colors (v1.2), bit 2 an origin follows (v1.3)
            flags = (int(m.normals is not None) | int(m.colors is not None) << 1 |
                     int(m.has_origin()) << 2)
            h.update(struct.pack("<IIII", len(m.vertices), len(m.faces), flags, m.material))
            if m.has_origin():
                assert m.origin is not None
                h.update(struct.pack("<ddd", *[float(x) for x in m.origin]))
            h.update(m.vertices.tobytes())
            if m.normals is not None:
                h.update(m.normals.tobytes())
            if m.colors is not None:
                h.update(m.colors.tobytes())
            h.update(m.faces.tobytes())
        for s in self.spheres:
            h.update(struct.pack("<ddddI", *[float(c) for c in s.center], float(s.radius),
                                 s.material))
        return h.hexdigest()

    def upload_begin(self, scene_id: Optional[str] = None) -> pb.UploadSceneBegin:
        """The UploadSceneBegin of this geometry; scene_id: this scene's
        scene_id() when the caller has just computed it (it hashes every
        array)."""
        return pb.UploadSceneBegin(meshes=[m.header() for m in self.meshes],
                                   spheres=[s.to_pb() for s in self.spheres],
                                   expected_scene_id=scene_id or self.scene_id())

    def render_request(self, shading: Optional[Tuple[str, str]] = None) -> pb.RenderRequest:
        """The RenderRequest of this scene's lighting model (no scene id)."""
        formats = {"half": pb.PIXEL_HALF, "float": pb.PIXEL_FLOAT}
        if self.pixel_format not in formats:
            raise ValueError("pixel_format %r: expected half or float" % self.pixel_format)
        ev, norm = shading if shading is not None else (self.evaluator, self.normalization)
        rr = pb.RenderRequest(
            materials=[m.to_pb() for m in self.materials],
            lights=[li.to_pb() for li in self.lights],
            camera=self.camera.to_pb(),
            integrator=pb.Integrator(name=self.integrator, spp=self.spp,
                                     max_depth=self.max_depth, seed=self.seed),
            shading=pb.Shading(evaluator=ev, normalization=norm),
            output=pb.Output(layers=list(self.layers), format=formats[self.pixel_format],
                             compression=self.compression),
            ambient=_rgb(self.ambient),
            time_budget_ms=self.time_budget_ms,
            clip_planes=[cp.to_pb() for cp in self.clip_planes])
        if self.clip_box is not None:  # as brdfctl: no box, no field
            rr.clip_box.CopyFrom(self.clip_box.to_pb())
        return rr


# Scene.load's memo (docs/python.md "Scene.load's memo"): scenes brdfctl
# export gave, by (brdfctl, absolute path of the scene file), with the
# files they were made from and those files' SHA-256 (brdfctl export
# --inputs). A hit needs every file to hash the same now; what is handed
# out is a deep copy, so a caller's change to it never reaches the memo.
_MEMO_ENTRIES = 8
_MEMO_BYTES = 256 << 20
_memo: "collections.OrderedDict[Tuple[Tuple[str, int, int, int, int], str], Tuple[Scene, List[Tuple[str, str]], int]]" = collections.OrderedDict()
_memo_lock = threading.Lock()


def _memo_off() -> bool:
    """BRDFCTL_CACHE_MAX=0 (brdfctl's mesh cache off, docs/brdfctl.md):
    the memo is off too."""
    v = os.environ.get("BRDFCTL_CACHE_MAX", "").strip()
    return bool(re.fullmatch(r"0+[KMGkmg]?", v))


def _memo_key(path: Union[str, "os.PathLike[str]"]
              ) -> Optional[Tuple[Tuple[str, int, int, int, int], str]]:
    if _memo_off():
        return None
    try:
        return (_export.brdfctl_identity(_export.brdfctl_path()), os.path.abspath(os.fspath(path)))
    except (OSError, BrdfdError):
        return None


def _scene_bytes(scene: Scene) -> int:
    return sum(a.nbytes for m in scene.meshes
               for a in (m.vertices, m.faces, m.normals, m.colors) if a is not None)


def _memo_get(key: Tuple[Tuple[str, int, int, int, int], str]) -> Optional[Scene]:
    with _memo_lock:
        entry = _memo.get(key)
    if entry is None:
        return None
    scene, inputs, _ = entry
    if any(_export.file_sha256(p) != sha for p, sha in inputs):
        with _memo_lock:
            if _memo.get(key) is entry:
                del _memo[key]
        return None
    with _memo_lock:
        if key in _memo:
            _memo.move_to_end(key)
    return copy.deepcopy(scene)


def _memo_put(key: Tuple[Tuple[str, int, int, int, int], str], scene: Scene,
              inputs: List[Tuple[str, str]]) -> None:
    size = _scene_bytes(scene)
    if size > _MEMO_BYTES:
        return
    entry = (copy.deepcopy(scene), inputs, size)
    with _memo_lock:
        _memo[key] = entry
        _memo.move_to_end(key)
        while len(_memo) > _MEMO_ENTRIES or sum(e[2] for e in _memo.values()) > _MEMO_BYTES:
            _memo.popitem(last=False)


def _rebuilt(frames: Sequence[pb.Envelope], scene: Scene,
             sid: Optional[str] = None) -> List[Optional[pb.Envelope]]:
    """The frames brdfctl export gave, made again from the Python objects
    alone (brdfctl's request ids and chunk boundaries; everything else from
    the scene); None for a chunk of an array the scene has no place for.
    Chunks come back without their values (_export.lost_fields compares
    them without, and _check_lossless the arrays by the scene id)."""
    out: List[Optional[pb.Envelope]] = []
    sid = sid or scene.scene_id()
    for env in frames:
        body, rid = env.WhichOneof("body"), env.request_id
        if body == "upload_begin":
            out.append(pb.Envelope(request_id=rid, upload_begin=scene.upload_begin(sid)))
        elif body == "upload_chunk":
            ch = env.upload_chunk
            arr = scene.meshes[ch.mesh].array(ch.kind) if ch.mesh < len(scene.meshes) else None
            if arr is None:
                out.append(None)
                continue
            # The chunk's fields but its values (mesh, kind, offset), from
            # the scene; the values are compared as a whole by the scene id.
            c = pb.UploadSceneChunk(mesh=ch.mesh, kind=ch.kind, offset=ch.offset)
            out.append(pb.Envelope(request_id=rid, upload_chunk=c))
        elif body == "upload_end":
            out.append(pb.Envelope(request_id=rid, upload_end=pb.UploadSceneEnd()))
        elif body == "render":
            rr = scene.render_request()
            rr.scene_id = sid
            out.append(pb.Envelope(request_id=rid, render=rr))
        else:  # nothing the package would send: every field of it is lost
            out.append(pb.Envelope())
    return out


def _check_lossless(path: str, frames: Sequence[pb.Envelope], scene: Scene,
                    sid: Optional[str] = None) -> None:
    """Scene.load's guard: the scene, serialized again, must be the frames
    brdfctl export gave (protobuf equality, frame by frame). A field the
    Python objects do not carry (a protocol newer than this mapping) would
    otherwise be dropped without a word and the daemon would render
    something other than the file says (a translucent skin opaque).
    The mesh arrays' values are compared through the scene id: SHA-256
    over every array (PROTOCOL.md "Scene id"), brdfctl's from its arrays
    in UploadSceneBegin, this package's from the Mesh objects; the chunks'
    other fields (mesh, kind, offset, and any other) frame by frame. So
    nothing is converted back into protobuf fields element by element."""
    sid = sid or scene.scene_id()
    try:
        lost = _export.lost_fields(frames, _rebuilt(frames, scene, sid))
    except ValueError as e:  # a value to_pb refuses: the mapping changed it
        raise SceneError("%s: the Python objects do not keep what brdfctl export gave: %s"
                         % (path, e)) from None
    want = frames[0].upload_begin.expected_scene_id if frames else ""
    if sid != want:
        # The id follows from the rest: name what made it differ (a lost
        # header field changes it too), else the arrays themselves.
        lost = [f for f in lost if f not in ("upload_begin.expected_scene_id", "render.scene_id")]
        if not lost:
            raise SceneError("%s: the mesh arrays of the Python objects are not those brdfctl "
                             "export gave (scene id %s, brdfctl's %s)" % (path, sid, want))
    if lost:
        raise SceneError("%s: this Python package would lose %s of what brdfctl export gave "
                         "(fields it does not map); refused rather than rendered differently "
                         "from the file (update the brdfd package to brdfctl's protocol)"
                         % (path, ", ".join(lost)))
