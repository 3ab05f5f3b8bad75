"""Framing (proto/PROTOCOL.md "Transport and framing", proto/frame.c): each
frame is a 4-byte big-endian length L, then L bytes of one Envelope."""

from __future__ import annotations

import socket
import struct
import time
from . import brdfd_pb2 as pb
from .errors import ProtocolError, Timeout, Unavailable

HEADER = struct.Struct(">I")
# Never above 64 MiB (PROTOCOL.md); the announced max_frame_bytes once known.
FRAME_MAX_CEILING = 64 * 1024 * 1024
DEFAULT_MAX_FRAME = 4 * 1024 * 1024


class Wire:
    """One connected socket; every read and write ends by a deadline
    (time.monotonic() seconds)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.max_frame = FRAME_MAX_CEILING
        # True while a frame is partly sent or read: an exception then
        # (KeyboardInterrupt included) leaves the stream unusable.
        self.in_frame = False

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass

    def _arm(self, deadline: float, what: str) -> None:
        left = deadline - time.monotonic()
        if left <= 0:
            raise Timeout("no answer from brdfd within the timeout (%s)" % what)
        self.sock.settimeout(left)

    def send(self, env: pb.Envelope, deadline: float) -> None:
        payload = env.SerializeToString()
        if len(payload) > self.max_frame:
            raise ProtocolError("request of %d bytes exceeds max_frame_bytes = %d"
                                % (len(payload), self.max_frame), field="max_frame_bytes")
        data = HEADER.pack(len(payload)) + payload
        view = memoryview(data)
        self.in_frame = True
        while view:
            self._arm(deadline, "sending")
            try:
                n = self.sock.send(view)
            except socket.timeout:
                raise Timeout("brdfd did not read the request within the timeout") from None
            except OSError as e:
                raise Unavailable("connection to brdfd lost while sending: %s" % e.strerror) from e
            view = view[n:]
        self.in_frame = False

    def _read_exact(self, n: int, deadline: float, at_boundary: bool) -> bytearray:
        """n bytes, read straight into one buffer of that size (recv_into:
        no per-read copies)."""
        buf = bytearray(n)
        view = memoryview(buf)
        have = 0
        while have < n:
            self._arm(deadline, "reading")
            try:
                got = self.sock.recv_into(view[have:], min(n - have, 1 << 20))
            except socket.timeout:
                raise Timeout("no answer from brdfd within the timeout") from None
            except OSError as e:
                raise Unavailable("connection to brdfd lost: %s" % e.strerror) from e
            if got:
                self.in_frame = True
            else:
                if at_boundary and not have:
                    raise Unavailable("brdfd closed the connection")
                raise ProtocolError("brdfd closed the connection in the middle of a frame "
                                    "(%d of %d bytes)" % (have, n))
            have += got
        return buf

    def recv(self, deadline: float) -> pb.Envelope:
        """The next frame; ProtocolError for a length over the limit or a
        payload that is not an Envelope (checked before reading it)."""
        (length,) = HEADER.unpack(self._read_exact(4, deadline, True))
        if length > self.max_frame:
            raise ProtocolError("frame of %d bytes from brdfd exceeds max_frame_bytes = %d"
                                % (length, self.max_frame), field="max_frame_bytes")
        payload = self._read_exact(length, deadline, False) if length else bytearray()
        self.in_frame = False
        env = pb.Envelope()
        try:
            env.ParseFromString(payload)
        except Exception as e:  # google.protobuf.message.DecodeError and friends
            raise ProtocolError("frame from brdfd is not a valid Envelope: %s" % e) from None
        self.in_frame = False
        return env


def connect(path: str, deadline: float) -> Wire:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        left = deadline - time.monotonic()
        if left <= 0:
            raise Timeout("no answer from brdfd within the timeout (connecting)")
        sock.settimeout(left)
        sock.connect(path)
    except socket.timeout:
        sock.close()
        raise Timeout("connecting to %s timed out" % path) from None
    except OSError as e:
        sock.close()
        raise Unavailable("cannot connect to brdfd at %s: %s" % (path, e.strerror or e)) from e
    return Wire(sock)


def frame_limit(announced: int) -> int:
    """The receive limit from HelloReply.limits.max_frame_bytes (0: not
    announced, take the default), never above the 64 MiB ceiling."""
    if announced == 0:
        announced = DEFAULT_MAX_FRAME
    return min(announced, FRAME_MAX_CEILING)


__all__ = ["Wire", "connect", "frame_limit", "HEADER"]
