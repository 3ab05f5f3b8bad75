"""The connection to brdfd: one socket, one request at a time."""

from __future__ import annotations

import os
import socket as _socket
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import numpy as np

from . import _wire
from . import brdfd_pb2 as pb
from .errors import BrdfdError, Cancelled, ProtocolError, from_daemon
from .result import (CompareResult, Health, Limits, Model, Progress, RenderReport, RenderResult,
                     ServerInfo, Stats, Upload, from_msg)
from .scene import Scene

DEFAULT_SOCKET = "/run/brdfd/brdfd.sock"
ProgressCallback = Callable[[Progress], None]
ShadingSpec = Union[str, Tuple[str, str]]

# The replies that end a request (and so a cancelled one).
_ENDS = ("error", "render_done", "compare_reply", "upload_reply")
# How long a cancelled render may take to acknowledge, after Ctrl-C.
_CANCEL_WAIT_S = 10.0


def _shading(spec: ShadingSpec) -> Tuple[str, str]:
    """"evaluator:normalization" (either part may be empty) or a pair."""
    if isinstance(spec, tuple):
        return spec
    ev, _, norm = spec.partition(":")
    return ev, norm


class Client:
    """A connection to brdfd over its Unix socket.

    ``socket``: the path; default ``$BRDFD_SOCKET``, then
    /run/brdfd/brdfd.sock. ``timeout``: seconds each call may take (renders
    get their time budget on top of it); every call accepts its own
    ``timeout=``. The connection opens on the first call, and is closed
    after a broken frame or a timeout (the stream may be mid-frame); the
    next call reconnects. Use as a context manager to close it.
    """

    def __init__(self, socket: Optional[str] = None, timeout: float = 60.0,
                 client_name: str = "brdfd-python") -> None:
        self.socket_path = socket or os.environ.get("BRDFD_SOCKET") or DEFAULT_SOCKET
        self.timeout = float(timeout)
        self.client_name = client_name
        self._wire: Optional[_wire.Wire] = None
        self._info: Optional[ServerInfo] = None
        self._next_id = 1
        # Guards the request ids, sends and _active: cancel() may come from
        # another thread while this one waits for replies.
        self._lock = threading.Lock()
        self._active: Optional[int] = None

    # ---- connection -------------------------------------------------------
    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._wire is not None:
            self._wire.close()
            self._wire = None

    def _deadline(self, timeout: Optional[float]) -> float:
        return time.monotonic() + (self.timeout if timeout is None else float(timeout))

    def _connected(self, deadline: float) -> _wire.Wire:
        if self._wire is not None:
            return self._wire
        w = _wire.connect(self.socket_path, deadline)
        try:
            self._wire = w
            rid = self._rid()
            w.send(pb.Envelope(request_id=rid, hello=pb.Hello(protocol_version=1,
                                                               client_name=self.client_name)),
                   deadline)
            env = self._reply(rid, deadline, "hello_reply")
        except BaseException:
            self.close()
            raise
        hr = env.hello_reply
        self._info = ServerInfo(
            protocol_version=hr.protocol_version, server_version=hr.server_version,
            models=tuple(hr.models), evaluators=tuple(hr.evaluators),
            normalizations=tuple(hr.normalizations), integrators=tuple(hr.integrators),
            layers=tuple(hr.layers), compressions=tuple(hr.compressions),
            limits=from_msg(Limits, hr.limits), shared_images=hr.shared_images)
        w.max_frame = _wire.frame_limit(hr.limits.max_frame_bytes)
        return w

    def _rid(self) -> int:
        with self._lock:
            rid = self._next_id
            self._next_id += 1
            return rid

    def _recv(self, deadline: float) -> pb.Envelope:
        assert self._wire is not None
        try:
            return self._wire.recv(deadline)
        except BaseException as e:
            # Mid-frame or unsynchronised: the stream cannot be trusted. A
            # KeyboardInterrupt between frames leaves it intact.
            if isinstance(e, BrdfdError) or self._wire.in_frame:
                self.close()
            raise

    def _send(self, env: pb.Envelope, deadline: float) -> None:
        assert self._wire is not None
        try:
            with self._lock:
                self._wire.send(env, deadline)
        except BaseException as e:
            if isinstance(e, BrdfdError) or self._wire.in_frame:
                self.close()
            raise

    def _next_for(self, rid: int, deadline: float) -> pb.Envelope:
        """The next frame for request rid; raises the daemon's Error for it
        (or one with request_id 0, which belongs to no request: connection
        refusals, MALFORMED, FRAME_TOO_LARGE). Late replies of earlier
        requests (a render given up on) are skipped."""
        while True:
            env = self._mine(self._recv(deadline), rid)
            if env is not None:
                return env

    def _mine(self, env: pb.Envelope, rid: int) -> Optional[pb.Envelope]:
        """env when it is a reply to rid; raises the Error for rid or for
        no request (request_id 0); None for anything else (skipped)."""
        body = env.WhichOneof("body")
        if body == "error" and (env.request_id == rid or env.request_id == 0):
            e = env.error
            err = from_daemon(pb.ErrorCode.Name(e.code) if e.code in pb.ErrorCode.values()
                              else str(e.code), e.message, e.field, env.request_id)
            if env.request_id == 0:
                self.close()
            raise err
        if env.request_id == rid and body is not None:
            return env
        return None

    def _reply(self, rid: int, deadline: float, want: str) -> pb.Envelope:
        env = self._next_for(rid, deadline)
        body = env.WhichOneof("body")
        if body != want:
            self.close()
            raise ProtocolError("expected %s from brdfd, got %s" % (want, body))
        return env

    def _call(self, env_kw: dict[str, object], want: str, timeout: Optional[float]) -> pb.Envelope:
        deadline = self._deadline(timeout)
        w = self._connected(deadline)
        del w
        rid = self._rid()
        self._send(pb.Envelope(request_id=rid, **env_kw), deadline)  # type: ignore[arg-type]
        return self._reply(rid, deadline, want)

    # ---- service ------------------------------------------------------------
    def server_info(self, timeout: Optional[float] = None) -> ServerInfo:
        """HelloReply of this connection: names and limits."""
        self._connected(self._deadline(timeout))
        assert self._info is not None
        return self._info

    def models(self, timeout: Optional[float] = None) -> List[Model]:
        """The specular models the daemon offers (Material.model values)."""
        return [Model(name=m) for m in self.server_info(timeout).models]

    def health(self, timeout: Optional[float] = None) -> Health:
        env = self._call({"health": pb.HealthRequest()}, "health_reply", timeout)
        return from_msg(Health, env.health_reply)

    def stats(self, timeout: Optional[float] = None) -> Stats:
        env = self._call({"stats": pb.StatsRequest()}, "stats_reply", timeout)
        return from_msg(Stats, env.stats_reply)

    def drop(self, scene_id: str, timeout: Optional[float] = None) -> bool:
        """Releases this uid's reference to a cached scene."""
        env = self._call({"drop_scene": pb.DropScene(scene_id=scene_id)}, "drop_scene_reply",
                         timeout)
        return bool(env.drop_scene_reply.dropped)

    # ---- upload -------------------------------------------------------------
    def upload(self, scene: Scene, timeout: Optional[float] = None) -> Upload:
        """Uploads the scene's geometry in chunks (at most max_chunk_elements
        elements and one frame each) and returns the daemon's reply. The
        scene id is computed here and sent as expected_scene_id, so geometry
        this uid has cached already is not sent again."""
        deadline = self._deadline(timeout)
        w = self._connected(deadline)
        assert self._info is not None
        lim = self._info.limits
        for i, m in enumerate(scene.meshes):
            # An older daemon ignores MeshHeader.origin and would draw the
            # mesh at its relative positions.
            if m.has_origin() and not lim.mesh_origin:
                raise ValueError("meshes[%d].origin: this brdfd predates mesh origins "
                                 "(protocol v1.3, Limits.mesh_origin)" % i)
        per_chunk = lim.max_chunk_elements or 1000000
        # A packed repeated field costs at most 5 bytes per uint32 (varint)
        # and 4 per float; keep room for the envelope's own fields.
        room = w.max_frame - 64
        rid = self._rid()
        try:
            return self._upload(scene, rid, per_chunk, room, deadline)
        except KeyboardInterrupt:
            self._cancel(rid)
            raise

    def _upload(self, scene: Scene, rid: int, per_chunk: int, room: int,
                deadline: float) -> Upload:
        self._send(pb.Envelope(request_id=rid, upload_begin=scene.upload_begin()), deadline)
        early = self._probe_cached(rid, deadline)
        if early is not None:
            # Cached: End closes the skipped upload (no reply to it), and
            # no array is converted or sent.
            self._send(pb.Envelope(request_id=rid, upload_end=pb.UploadSceneEnd()), deadline)
            return self._upload_reply(early)
        for mi, m in enumerate(scene.meshes):
            arrays: List[Tuple["pb.ArrayKind", "np.ndarray[Any, Any]"]] = [(pb.ARRAY_POSITIONS, m.vertices.reshape(-1))]
            if m.normals is not None:
                arrays.append((pb.ARRAY_NORMALS, m.normals.reshape(-1)))
            if m.colors is not None:  # v1.2, in brdfctl's order (client.c send_meshes)
                arrays.append((pb.ARRAY_COLORS, m.colors.reshape(-1)))
            arrays.append((pb.ARRAY_INDICES, m.faces.reshape(-1)))
            for kind, flat in arrays:
                step = min(per_chunk, room // (5 if kind == pb.ARRAY_INDICES else 4))
                for off in range(0, len(flat), step):
                    part = flat[off:off + step].tolist()
                    chunk = pb.UploadSceneChunk(mesh=mi, kind=kind, offset=off)
                    if kind == pb.ARRAY_INDICES:
                        chunk.indices.extend(part)
                    else:
                        chunk.floats.extend(part)
                    self._send(pb.Envelope(request_id=rid, upload_chunk=chunk), deadline)
                    # A cached scene is answered right after Begin, and an
                    # error aborts the upload: stop sending either way.
                    early = self._poll_for(rid)
                    if early is not None:
                        return self._upload_reply(early)
        self._send(pb.Envelope(request_id=rid, upload_end=pb.UploadSceneEnd()), deadline)
        return self._upload_reply(self._reply(rid, deadline, "upload_reply"))

    def _probe_cached(self, rid: int, deadline: float) -> Optional[pb.Envelope]:
        """After a Begin with expected_scene_id, a cached scene is answered
        at once. A Health request right behind the Begin says when "at
        once" is over (the daemon answers a connection's frames in order),
        as libbrdfclient does: the early UploadSceneReply, or None when the
        geometry must be sent."""
        hid = self._rid()
        self._send(pb.Envelope(request_id=hid, health=pb.HealthRequest()), deadline)
        early: Optional[pb.Envelope] = None
        while True:
            env = self._recv(deadline)
            body = env.WhichOneof("body")
            if env.request_id == rid and body == "upload_reply" and early is None:
                early = env
            elif env.request_id in (rid, 0) and body == "error":
                self._mine(env, rid)  # raises the daemon's error
            elif env.request_id == hid:
                return early

    def _poll_for(self, rid: int) -> Optional[pb.Envelope]:
        """A reply to rid that has arrived already, or None; frames of
        other requests that have arrived (a late CancelReply) are skipped.
        Waits only for the rest of a frame that has begun to arrive."""
        while self._readable():
            env = self._mine(self._recv(time.monotonic() + self.timeout), rid)
            if env is None:
                continue
            if env.WhichOneof("body") != "upload_reply":
                self.close()
                raise ProtocolError("expected upload_reply from brdfd, got %s"
                                    % env.WhichOneof("body"))
            return env
        return None

    def _readable(self) -> bool:
        """Whether a byte (or the end of the stream) can be read at once."""
        assert self._wire is not None
        sock = self._wire.sock
        sock.setblocking(False)
        try:
            sock.recv(1, _socket.MSG_PEEK)
            return True  # data, or b"" at EOF: the blocking read reports it
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True  # reported by the blocking read
        finally:
            sock.setblocking(True)

    @staticmethod
    def _upload_reply(env: pb.Envelope) -> Upload:
        return from_msg(Upload, env.upload_reply)

    # ---- render -------------------------------------------------------------
    def _scene_request(self, scene: Union[Scene, str], settings: Optional[Scene],
                       shading: Optional[Tuple[str, str]],
                       timeout: Optional[float]) -> Tuple[pb.RenderRequest, str]:
        if isinstance(scene, str):
            if settings is None:
                raise ValueError("render by scene id needs settings=Scene(...) for the "
                                 "materials, lights and camera")
            req = settings.render_request(shading)
            req.scene_id = scene
            return req, scene
        up = self.upload(scene, timeout)
        req = scene.render_request(shading)
        req.scene_id = up.scene_id
        return req, up.scene_id

    def _budget_timeout(self, req: pb.RenderRequest, timeout: Optional[float],
                        renders: int = 1) -> float:
        """Default render timeout: the time budget (the daemon's maximum when
        0) per render, plus the client's timeout."""
        if timeout is not None:
            return float(timeout)
        assert self._info is not None
        budget = req.time_budget_ms or self._info.limits.max_time_budget_ms or 600000
        return renders * budget / 1000.0 + self.timeout

    def render(self, scene: Union[Scene, str], *, settings: Optional[Scene] = None,
               progress: Optional[ProgressCallback] = None,
               timeout: Optional[float] = None) -> RenderResult:
        """Renders a Scene (uploading its geometry first unless cached) or a
        cached scene id with the lighting model of ``settings``. Returns the
        EXR and its report. Ctrl-C (KeyboardInterrupt) cancels the render on
        the daemon before it propagates."""
        self._connected(self._deadline(None))
        req, scene_id = self._scene_request(scene, settings, None, None)
        deadline = time.monotonic() + self._budget_timeout(req, timeout)
        image = _Image()
        done = self._replies({"render": req}, deadline, progress, "render_done",
                             ("image_header", "image_chunk"), image.add, "render")
        report = from_msg(RenderReport, done.render_done.report)
        return image.result(self, report, scene_id)

    def compare(self, scene: Union[Scene, str], a: ShadingSpec = "exact:analytic",
                b: ShadingSpec = "cs16:paper", *, settings: Optional[Scene] = None,
                progress: Optional[ProgressCallback] = None,
                timeout: Optional[float] = None) -> CompareResult:
        """Renders the scene under shadings a and b ("evaluator:normalization")
        in the daemon and returns the difference (RMSE, max, PSNR)."""
        self._connected(self._deadline(None))
        req, _ = self._scene_request(scene, settings, None, None)
        deadline = time.monotonic() + self._budget_timeout(req, timeout, renders=2)
        ea, na = _shading(a)
        eb, nb = _shading(b)
        cmp = pb.CompareRequest(render=req, a=pb.Shading(evaluator=ea, normalization=na),
                                b=pb.Shading(evaluator=eb, normalization=nb))
        cr = self._replies({"compare": cmp}, deadline, progress, "compare_reply", (),
                           None, "compare").compare_reply
        return CompareResult(usec_a=cr.usec_a, usec_b=cr.usec_b, rmse=cr.rmse,
                             max_abs=cr.max_abs, psnr_db=cr.psnr_db,
                             report_a=from_msg(RenderReport, cr.report_a),
                             report_b=from_msg(RenderReport, cr.report_b))

    def _replies(self, body: Dict[str, Any], deadline: float,
                 progress: Optional[ProgressCallback], final: str, others: Tuple[str, ...],
                 on_frame: Optional[Callable[[pb.Envelope], None]],
                 what: str) -> pb.Envelope:
        """Sends one streamed request (render, compare) and reads its
        replies up to ``final``, which it returns: Progress goes to
        ``progress``, the kinds in ``others`` to ``on_frame``, anything else
        is a ProtocolError. The request is cancel()-able from another
        thread meanwhile, and Ctrl-C cancels it on the daemon."""
        rid = self._rid()
        self._active = rid
        try:
            self._send(pb.Envelope(request_id=rid, **body), deadline)
            while True:
                env = self._next_for(rid, deadline)
                kind = env.WhichOneof("body")
                if kind == final:
                    return env
                if kind == "progress":
                    if progress is not None:
                        progress(from_msg(Progress, env.progress))
                elif kind in others and on_frame is not None:
                    try:
                        on_frame(env)
                    except ProtocolError:
                        self.close()  # the stream is out of step
                        raise
                else:
                    self.close()
                    raise ProtocolError("unexpected %s during a %s" % (kind, what))
        except KeyboardInterrupt:
            self._cancel(rid)
            raise
        finally:
            self._active = None

    def cancel(self, timeout: float = 10.0) -> bool:
        """Cancels the render or compare in progress on this client, from
        any thread (the only call that may be made while another is
        running). The call in progress then raises brdfd.Cancelled. Returns
        False when none was in progress. Does not wait for the daemon's
        CancelReply (the waiting thread reads, and skips it)."""
        with self._lock:
            rid, w = self._active, self._wire
            if rid is None or w is None:
                return False
            cid = self._next_id
            self._next_id += 1
            w.send(pb.Envelope(request_id=cid, cancel=pb.Cancel(target_request_id=rid)),
                   time.monotonic() + timeout)
        return True

    def _cancel(self, rid: int) -> None:
        """Cancels request rid and waits (bounded) for its end, so the
        connection stays usable; closes it if that fails (closing cancels
        everything on the daemon too)."""
        if self._wire is None:
            return
        deadline = time.monotonic() + _CANCEL_WAIT_S
        try:
            cid = self._rid()
            self._send(pb.Envelope(request_id=cid, cancel=pb.Cancel(target_request_id=rid)),
                       deadline)
            target_done = False
            found: Optional[bool] = None
            # The target's replies until its end, and the CancelReply (found
            # = false: the target had ended already, nothing more comes).
            while not (found is False or (found and target_done)):
                env = self._recv(deadline)
                body = env.WhichOneof("body")
                if env.request_id == rid and body in _ENDS:
                    target_done = True
                elif env.request_id == cid and body == "cancel_reply":
                    found = env.cancel_reply.found
                elif env.request_id == cid and body == "error":
                    break
        except (BrdfdError, KeyboardInterrupt):
            self.close()


class _Image:
    """The EXR of one render as its ImageHeader and ImageChunks arrive: the
    chunks' bytes are kept as they are and joined once at the end (one copy
    into the result's exr_bytes, none per chunk; nothing is allocated from
    the header's total_bytes before the bytes arrive)."""

    def __init__(self) -> None:
        self.parts: List[bytes] = []
        self.have = 0
        self.header: Optional[pb.ImageHeader] = None

    def add(self, env: pb.Envelope) -> None:
        if env.WhichOneof("body") == "image_header":
            self.header = env.image_header
            return
        ch = env.image_chunk
        if self.header is None or ch.offset != self.have:
            raise ProtocolError("image chunk at offset %d out of order (have %d bytes)"
                                % (ch.offset, self.have))
        data = ch.data
        self.have += len(data)
        if self.have > self.header.total_bytes:
            raise ProtocolError("image longer than its header's total_bytes = %d"
                                % self.header.total_bytes)
        self.parts.append(data)

    def result(self, client: "Client", report: RenderReport, scene_id: str) -> RenderResult:
        h = self.header
        if h is not None and self.have != h.total_bytes:
            client.close()
            raise ProtocolError("image of %d bytes, header said %d"
                                % (self.have, h.total_bytes))
        w, ht = (h.width, h.height) if h is not None else (0, 0)
        data = self.parts[0] if len(self.parts) == 1 else b"".join(self.parts)
        return RenderResult(data, report, w, ht, scene_id)


__all__ = ["Client", "DEFAULT_SOCKET", "Cancelled"]
