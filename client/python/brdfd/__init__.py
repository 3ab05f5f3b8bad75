"""brdfd: a Python client of the brdfd rendering daemon.

Pure Python over the wire protocol (proto/PROTOCOL.md); the protobuf
module is generated from proto/brdfd.proto at build time. See
docs/python.md.
"""

from .client import DEFAULT_SOCKET, Client
from .errors import (BrdfdError, Busy, Cancelled, ImageError, InternalError, InvalidArgument, LimitError,
                     NotFound, PermissionDenied, ProtocolError, SceneError, ShuttingDown,
                     Timeout, Unavailable)
from .result import (CompareResult, Health, Limits, Model, Progress, RenderReport, RenderResult,
                     ServerInfo, Stats, Upload)
from .scene import Camera, ClipBox, ClipPlane, Light, Material, Mesh, Scene, Sphere

__all__ = [
    "Client", "DEFAULT_SOCKET",
    "BrdfdError", "Busy", "Cancelled", "ImageError", "InternalError", "InvalidArgument", "LimitError",
    "NotFound", "PermissionDenied", "ProtocolError", "SceneError", "ShuttingDown", "Timeout", "Unavailable",
    "CompareResult", "Health", "Limits", "Model", "Progress", "RenderReport", "RenderResult",
    "ServerInfo", "Stats", "Upload",
    "Camera", "ClipBox", "ClipPlane", "Light", "Material", "Mesh", "Scene", "Sphere",
]
