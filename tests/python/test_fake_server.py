"""The client against a server the test controls: broken frames raise
brdfd.ProtocolError (or Timeout for a frame that never completes) and
never hang. The server answers Hello properly first, so each case breaks
exactly one reply."""

import os
import socket
import struct
import threading

import pytest

import brdfd
from brdfd import brdfd_pb2 as pb


def frame(env):
    payload = env.SerializeToString()
    return struct.pack(">I", len(payload)) + payload


def read_frame(conn):
    hdr = b""
    while len(hdr) < 4:
        got = conn.recv(4 - len(hdr))
        if not got:
            return None
        hdr += got
    (n,) = struct.unpack(">I", hdr)
    data = b""
    while len(data) < n:
        got = conn.recv(n - len(data))
        if not got:
            return None
        data += got
    env = pb.Envelope()
    env.ParseFromString(data)
    return env


class FakeServer:
    """Accepts one connection, answers Hello with a HelloReply, then sends
    `reply(request)` raw bytes for the next request and holds the
    connection open (or closes it when close_after)."""

    def __init__(self, path, reply, close_after=False, max_frame=4194304):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(path)
        self.sock.listen(1)
        self.reply = reply
        self.close_after = close_after
        self.max_frame = max_frame
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self):
        conn, _ = self.sock.accept()
        try:
            hello = read_frame(conn)
            assert hello is not None and hello.WhichOneof("body") == "hello"
            hr = pb.HelloReply(protocol_version=1, server_version="fake",
                               limits=pb.Limits(max_frame_bytes=self.max_frame))
            conn.sendall(frame(pb.Envelope(request_id=hello.request_id, hello_reply=hr)))
            req = read_frame(conn)
            if req is not None:
                conn.sendall(self.reply(req))
            if not self.close_after:
                self.done.wait(120)
        finally:
            conn.close()
            self.sock.close()

    def stop(self):
        self.done.set()
        self.thread.join(30)


CASES = {
    # length prefix over the announced max_frame_bytes (and the 64 MiB ceiling)
    "too-large": (lambda req: struct.pack(">I", 0xFFFFFFFF), False, brdfd.ProtocolError,
                  "exceeds max_frame_bytes"),
    "over-announced": (lambda req: struct.pack(">I", 5000) + b"\0" * 5000, False,
                       brdfd.ProtocolError, "exceeds max_frame_bytes = 4096"),
    # a payload that is not an Envelope (field 1 as a truncated varint)
    "garbage": (lambda req: struct.pack(">I", 3) + b"\x08\xff\xff", False, brdfd.ProtocolError,
                "not a valid Envelope"),
    # half a frame, then the connection closes
    "truncated-close": (lambda req: struct.pack(">I", 100) + b"\x08\x01", True,
                        brdfd.ProtocolError, "middle of a frame"),
    # half a frame, and the server goes silent: the call's timeout ends it
    "truncated-silent": (lambda req: struct.pack(">I", 100) + b"\x08\x01", False, brdfd.Timeout,
                         "timeout"),
    # a well-formed reply of the wrong type
    "wrong-type": (lambda req: frame(pb.Envelope(request_id=req.request_id,
                                                 stats_reply=pb.StatsReply())),
                   False, brdfd.ProtocolError, "expected health_reply"),
    # closed at a frame boundary
    "closed": (lambda req: b"", True, brdfd.Unavailable, "closed the connection"),
    # a connection-level Error (request_id 0) ends the call with its class
    "error-0": (lambda req: frame(pb.Envelope(request_id=0, error=pb.Error(
        code=pb.ERROR_MALFORMED, message="malformed: bad", field=""))), False,
        brdfd.ProtocolError, "malformed: bad"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_broken_reply(tmp_path, case):
    reply, close_after, exc, text = CASES[case]
    path = str(tmp_path / "fake.sock")
    srv = FakeServer(path, reply, close_after,
                     max_frame=4096 if case == "over-announced" else 4194304)
    try:
        with brdfd.Client(path, timeout=120.0) as c:
            c.server_info()  # the Hello, answered properly
            with pytest.raises(exc) as e:
                c.health(timeout=3.0)
            assert text in str(e.value)
            assert c._wire is None  # the stream is not trusted after it
    finally:
        srv.stop()
