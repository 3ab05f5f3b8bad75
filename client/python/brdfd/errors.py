"""One exception hierarchy for everything the client raises.

Each protocol ``ErrorCode`` maps to one class; ``str(e)`` is the daemon's
``Error.message`` unchanged, ``e.field`` its ``Error.field`` and ``e.code``
the ErrorCode name (``"ERROR_LIMIT"``). Errors found by the client itself
(a broken frame, a local timeout, no socket) have ``code = None``.
"""

from __future__ import annotations

from typing import Dict, Optional, Type


class BrdfdError(Exception):
    """Base class of every error of this package."""

    def __init__(self, message: str, field: str = "", code: Optional[str] = None,
                 request_id: Optional[int] = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.code = code
        self.request_id = request_id


class ProtocolError(BrdfdError):
    """The byte stream broke the protocol: a frame over the limit, a payload
    that is not an Envelope, the connection lost mid-frame, an unexpected
    reply, or the daemon's MALFORMED / UNKNOWN_TYPE / VERSION / HANDSHAKE /
    FRAME_TOO_LARGE / PROTOCOL answers."""


class LimitError(BrdfdError):
    """ERROR_LIMIT: a request over a limit; ``field`` names the limit
    (``max_width``, ``max_triangles``...)."""


class InvalidArgument(BrdfdError, ValueError):
    """ERROR_INVALID_ARGUMENT: ``field`` is the request field's path
    (``render.camera.fov_deg``)."""


class NotFound(BrdfdError, KeyError):
    """ERROR_NOT_FOUND: an unknown (or evicted) scene id."""

    def __str__(self) -> str:  # KeyError would quote the message
        return self.message


class SceneError(BrdfdError, ValueError):
    """A scene file or mesh file that brdfctl's loader refuses
    (``Scene.load``, ``Mesh.from_file``): the message is brdfctl's,
    naming the file and the line:column or JSON path ("scene.json:
    materials[2].n: must be > 0, got -1"); ``code`` is None."""


class ImageError(BrdfdError, ValueError):
    """EXR bytes that cannot be decoded (``RenderResult.layers`` of bytes
    that are truncated, corrupt, or not a single-part scanline OpenEXR
    file): the message names what is wrong (libbrdfclient's or
    OpenImageIO's reason); ``code`` is None."""


class Busy(BrdfdError):
    """ERROR_BUSY: a queue is full or too many connections; retry later."""


class Cancelled(BrdfdError):
    """ERROR_CANCELLED: the request was cancelled."""


class Timeout(BrdfdError, TimeoutError):
    """ERROR_TIMEOUT from the daemon, or no answer within the call's
    timeout (``code`` None)."""


class PermissionDenied(BrdfdError, PermissionError):
    """ERROR_PERMISSION: this uid is not allowed by the daemon."""


class InternalError(BrdfdError):
    """ERROR_INTERNAL: a bug or out of memory in the daemon."""


class Unavailable(BrdfdError, ConnectionError):
    """The daemon cannot be reached, or closed the connection."""


class ShuttingDown(Unavailable):
    """ERROR_SHUTTING_DOWN: the daemon is draining."""


_BY_CODE: Dict[str, Type[BrdfdError]] = {
    "ERROR_MALFORMED": ProtocolError,
    "ERROR_UNKNOWN_TYPE": ProtocolError,
    "ERROR_VERSION": ProtocolError,
    "ERROR_HANDSHAKE": ProtocolError,
    "ERROR_FRAME_TOO_LARGE": ProtocolError,
    "ERROR_PROTOCOL": ProtocolError,
    "ERROR_LIMIT": LimitError,
    "ERROR_INVALID_ARGUMENT": InvalidArgument,
    "ERROR_NOT_FOUND": NotFound,
    "ERROR_BUSY": Busy,
    "ERROR_CANCELLED": Cancelled,
    "ERROR_TIMEOUT": Timeout,
    "ERROR_PERMISSION": PermissionDenied,
    "ERROR_INTERNAL": InternalError,
    "ERROR_SHUTTING_DOWN": ShuttingDown,
}


def from_daemon(code: str, message: str, field: str, request_id: int) -> BrdfdError:
    """The exception for one Error reply (an unknown code: BrdfdError)."""
    cls = _BY_CODE.get(code, BrdfdError)
    return cls(message, field=field, code=code, request_id=request_id)
