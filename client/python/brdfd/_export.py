"""Scene files and mesh files through brdfctl's own loader and importer.

``brdfctl export`` (docs/brdfctl.md) loads and validates a scene file the
way ``brdfctl render`` does (importing its meshes with assimp, in brdfctl's
time-limited importer process), or imports one mesh file, and writes the
frames brdfctl would send the daemon: UploadSceneBegin, the chunks,
UploadSceneEnd and the RenderRequest, framed as on the socket. Parsing them
here keeps one scene-file validator and one importer (in C), whose
messages the Python errors carry unchanged, and the wire protocol as the
only interface between the two.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import numpy.typing as npt
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from . import brdfd_pb2 as pb
from ._wire import FRAME_MAX_CEILING, HEADER
from .errors import BrdfdError, ProtocolError, SceneError, Timeout, Unavailable

try:  # written by meson at build time: the installed brdfctl
    from ._config import BRDFCTL_INSTALLED
except ImportError:  # pragma: no cover - a copy of the sources without meson
    BRDFCTL_INSTALLED = ""

# brdfctl's exit codes (docs/brdfctl.md "Exit codes").
_EXIT_UNREACHABLE = 3
_EXIT_BAD_SCENE = 4
_EXIT_INTERRUPTED = 130


def brdfctl_path() -> str:
    """$BRDFCTL, else brdfctl on $PATH, else the one installed with this
    package."""
    env = os.environ.get("BRDFCTL")
    if env:
        return env
    found = shutil.which("brdfctl")
    if found:
        return found
    if BRDFCTL_INSTALLED and os.access(BRDFCTL_INSTALLED, os.X_OK):
        return BRDFCTL_INSTALLED
    raise Unavailable("brdfctl not found (Scene.load and Mesh.from_file run `brdfctl export`): "
                      "install it, put it on $PATH or set $BRDFCTL")


def run_export(args: Sequence[str], timeout: float,
               socket: Optional[str] = None) -> List[pb.Envelope]:
    """The frames of `brdfctl export ARGS`; brdfctl's error otherwise,
    with its message (without the "brdfctl: export: " prefix)."""
    cmd = [brdfctl_path()]
    if socket is not None:
        cmd += ["--socket", socket, "--timeout", str(max(1, int(timeout * 1000)))]
    cmd += ["export", *args]
    env = dict(os.environ)
    env["NO_COLOR"] = "1"
    try:
        p = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, env=env,
                           timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        raise Timeout("brdfctl export did not finish within %g s" % timeout) from None
    except OSError as e:
        raise Unavailable("cannot run %s: %s" % (cmd[0], e.strerror or e)) from e
    if p.returncode != 0:
        raise _export_error(p.returncode, p.stderr.decode("utf-8", "replace"))
    return parse_frames(p.stdout)


def _export_error(rc: int, stderr: str) -> BrdfdError:
    prefix = "brdfctl: export: "
    lines = [ln[len(prefix):] for ln in stderr.splitlines() if ln.startswith(prefix)]
    msg = lines[-1] if lines else (stderr.strip() or "brdfctl export failed (exit %d)" % rc)
    if rc == _EXIT_BAD_SCENE:
        return SceneError(msg)
    if rc == _EXIT_UNREACHABLE:
        return Unavailable(msg)
    if rc == _EXIT_INTERRUPTED:
        return BrdfdError(msg)
    return BrdfdError("brdfctl export failed (exit %d): %s" % (rc, msg))


def parse_frames(data: bytes) -> List[pb.Envelope]:
    """Envelopes from length-prefixed frames (proto/PROTOCOL.md)."""
    out: List[pb.Envelope] = []
    view = memoryview(data)
    pos = 0
    while pos < len(view):
        if len(view) - pos < HEADER.size:
            raise ProtocolError("brdfctl export: output ends inside a frame header")
        (length,) = HEADER.unpack_from(view, pos)
        pos += HEADER.size
        if length > FRAME_MAX_CEILING or length > len(view) - pos:
            raise ProtocolError("brdfctl export: frame of %d bytes at offset %d does not fit"
                                % (length, pos - HEADER.size))
        env = pb.Envelope()
        try:
            env.ParseFromString(bytes(view[pos:pos + length]))
        except Exception as e:  # google.protobuf.message.DecodeError
            raise ProtocolError("brdfctl export: frame is not a valid Envelope: %s" % e) from None
        out.append(env)
        pos += length
    return out


Arrays = Tuple[npt.NDArray[np.float32], Optional[npt.NDArray[np.float32]],
               npt.NDArray[np.uint32], int, Optional[npt.NDArray[np.float32]]]


def geometry(frames: Sequence[pb.Envelope]) -> Tuple[pb.UploadSceneBegin, List[Arrays]]:
    """The UploadSceneBegin and each mesh's arrays (positions, normals or
    None, indices, material, colours or None) from an export's frames."""
    if not frames or frames[0].WhichOneof("body") != "upload_begin":
        raise ProtocolError("brdfctl export: expected upload_begin first")
    begin = frames[0].upload_begin
    bufs: List[Dict[int, "npt.NDArray[np.generic]"]] = []
    for h in begin.meshes:
        d: Dict[int, "npt.NDArray[np.generic]"] = {
            pb.ARRAY_POSITIONS: np.empty(3 * h.vertex_count, dtype="<f4"),
            pb.ARRAY_INDICES: np.empty(3 * h.triangle_count, dtype="<u4")}
        if h.has_normals:
            d[pb.ARRAY_NORMALS] = np.empty(3 * h.vertex_count, dtype="<f4")
        if h.has_colors:
            d[pb.ARRAY_COLORS] = np.empty(3 * h.vertex_count, dtype="<f4")
        bufs.append(d)
    filled = [dict.fromkeys(d, 0) for d in bufs]
    ended = False
    for env in frames[1:]:
        body = env.WhichOneof("body")
        if body == "upload_end":
            ended = True
            break
        if body != "upload_chunk":
            raise ProtocolError("brdfctl export: unexpected %s in the upload" % body)
        ch = env.upload_chunk
        if ch.mesh >= len(bufs):
            raise ProtocolError("brdfctl export: chunk for mesh %d not announced" % ch.mesh)
        if ch.kind not in bufs[ch.mesh]:
            # An array this package does not map (a newer protocol, or a
            # header flag it does not read): left to lost_fields, which
            # names it, rather than refused as a broken export.
            continue
        dst = bufs[ch.mesh][ch.kind]
        src = ch.indices if ch.kind == pb.ARRAY_INDICES else ch.floats
        if ch.offset != filled[ch.mesh][ch.kind] or ch.offset + len(src) > len(dst):
            raise ProtocolError("brdfctl export: chunk out of order or too long")
        dst[ch.offset:ch.offset + len(src)] = src
        filled[ch.mesh][ch.kind] += len(src)
    if not ended or any(filled[i][k] != len(bufs[i][k]) for i in range(len(bufs))
                        for k in bufs[i]):
        raise ProtocolError("brdfctl export: the upload's arrays are incomplete")
    meshes: List[Arrays] = []
    for h, d in zip(begin.meshes, bufs):
        n = d.get(pb.ARRAY_NORMALS)
        c = d.get(pb.ARRAY_COLORS)
        meshes.append((d[pb.ARRAY_POSITIONS].reshape(-1, 3).astype("<f4", copy=False),
                       None if n is None else n.reshape(-1, 3).astype("<f4", copy=False),
                       d[pb.ARRAY_INDICES].reshape(-1, 3).astype("<u4", copy=False),
                       h.material,
                       None if c is None else c.reshape(-1, 3).astype("<f4", copy=False)))
    return begin, meshes


def render_request(frames: Sequence[pb.Envelope]) -> pb.RenderRequest:
    for env in frames:
        if env.WhichOneof("body") == "render":
            return env.render
    raise ProtocolError("brdfctl export: no render request in the export")


def _differences(a: Message, b: Message, path: str) -> List[str]:
    """The fields (dotted paths, with indices) in which a and b differ;
    a submessage set in one and not the other is a difference, as in
    protobuf equality."""
    out: List[str] = []
    for fd in a.DESCRIPTOR.fields:
        name = "%s.%s" % (path, fd.name) if path else fd.name
        va, vb = getattr(a, fd.name), getattr(b, fd.name)
        if fd.label == FieldDescriptor.LABEL_REPEATED:
            if fd.message_type is None:
                if list(va) != list(vb):
                    out.append(name)
            elif len(va) != len(vb):
                out.append("%s (%d in the file, %d kept)" % (name, len(va), len(vb)))
            else:
                for i, (x, y) in enumerate(zip(va, vb)):
                    out += _differences(x, y, "%s[%d]" % (name, i))
        elif fd.message_type is not None or fd.containing_oneof is not None:
            has_a, has_b = a.HasField(fd.name), b.HasField(fd.name)
            if has_a != has_b:
                out.append(name)
            elif has_a and fd.message_type is not None:
                out += _differences(va, vb, name)
            elif has_a and va != vb:
                out.append(name)
        elif va != vb:
            out.append(name)
    return out


def _without_values(env: pb.Envelope) -> pb.Envelope:
    """An upload_chunk frame without the values of its array (``indices``
    for ARRAY_INDICES, ``floats`` otherwise): every other field, set or
    not, stays to be compared; the values are compared by the scene id
    (scene._check_lossless). Copies no values."""
    ch = env.upload_chunk
    skip = "indices" if ch.kind == pb.ARRAY_INDICES else "floats"
    out = pb.Envelope()
    for fd, v in env.ListFields():
        if fd.name != "upload_chunk":
            _set(out, fd, v)
    c = out.upload_chunk
    c.SetInParent()
    for fd, v in ch.ListFields():
        if fd.name != skip:
            _set(c, fd, v)
    return out


def _set(msg: Message, fd: FieldDescriptor, value: object) -> None:
    if fd.label == FieldDescriptor.LABEL_REPEATED:
        getattr(msg, fd.name).extend(value)
    elif fd.message_type is not None:
        getattr(msg, fd.name).CopyFrom(value)
    else:
        setattr(msg, fd.name, value)


def lost_fields(exported: Sequence[pb.Envelope], rebuilt: Sequence[Optional[pb.Envelope]]
                ) -> List[str]:
    """What re-serializing the Python objects would not give back of
    brdfctl's frames: the differing fields of each frame (protobuf
    equality, frame by frame; upload chunks without their values, which
    the scene id compares); None in rebuilt: a frame the package could
    not rebuild at all (an array kind it does not map)."""
    lost: List[str] = []
    for env, mine in zip(exported, rebuilt):
        body = env.WhichOneof("body") or "envelope"
        if mine is None:
            ch = env.upload_chunk
            kind = pb.ArrayKind.Name(ch.kind) if ch.kind in pb.ArrayKind.values() else str(ch.kind)
            lost.append("upload_chunk.kind %s (mesh %d)" % (kind, ch.mesh))
        else:
            unknown = False
            if body == "upload_chunk":
                # Fields unknown to this package (a newer brdfctl's) are not
                # in ListFields; protobuf equality would see them.
                unknown = bool(len(env.UnknownFields()) or len(env.upload_chunk.UnknownFields()))
                env = _without_values(env)
            if env == mine and not unknown:
                continue
            for f in _differences(env, mine, "") or [body]:
                if f not in lost:
                    lost.append(f)
    if len(exported) != len(rebuilt):
        lost.append("frames (%d in the export, %d rebuilt)" % (len(exported), len(rebuilt)))
    return lost


__all__ = ["brdfctl_path", "run_export", "parse_frames", "geometry", "render_request",
           "lost_fields"]
