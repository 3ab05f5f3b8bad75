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

import hashlib
import json
import os
import shutil
import stat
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


def brdfctl_identity(exe: str) -> Tuple[str, int, int, int, int]:
    """What tells one brdfctl executable from another (a rebuilt or
    upgraded one): its real path, device, inode, size and mtime."""
    st = os.stat(exe)
    return (os.path.realpath(exe), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def run_export(args: Sequence[str], timeout: float, socket: Optional[str] = None,
               inputs: bool = False, exe: Optional[str] = None) -> Frames:
    """The frames of `brdfctl export ARGS`; brdfctl's error otherwise,
    with its message (without the "brdfctl: export: " prefix). inputs:
    also ask for `--inputs` (docs/brdfctl.md "export"), given back as
    ``frames.inputs``: [(absolute path, SHA-256 hex)] of every file the
    export was made from, or None where brdfctl says the list is not
    complete (or there is no memfd to receive it)."""
    cmd = [exe or brdfctl_path()]
    if socket is not None:
        cmd += ["--socket", socket, "--timeout", str(max(1, int(timeout * 1000)))]
    cmd += ["export"]
    fd = -1
    if inputs and hasattr(os, "memfd_create"):
        fd = os.memfd_create("brdfd-export-inputs", getattr(os, "MFD_CLOEXEC", 1))
        cmd += ["--inputs", "/dev/fd/%d" % fd]
    cmd += list(args)
    env = dict(os.environ)
    env["NO_COLOR"] = "1"
    cwd = os.getcwd()
    try:
        try:
            p = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, env=env,
                               timeout=timeout, check=False, pass_fds=(fd,) if fd >= 0 else ())
        except subprocess.TimeoutExpired:
            raise Timeout("brdfctl export did not finish within %g s" % timeout) from None
        except OSError as e:
            raise Unavailable("cannot run %s: %s" % (cmd[0], e.strerror or e)) from e
        if p.returncode != 0:
            raise _export_error(p.returncode, p.stderr.decode("utf-8", "replace"))
        frames = parse_frames(p.stdout)
        if fd >= 0:
            frames.inputs = _read_inputs(fd, cwd)
        return frames
    finally:
        if fd >= 0:
            os.close(fd)


def _read_inputs(fd: int, cwd: str) -> Optional[List[Tuple[str, str]]]:
    """brdfctl export --inputs's list, paths made absolute against the
    directory brdfctl ran in; None unless it is complete and well formed."""
    try:
        size = os.fstat(fd).st_size
        doc = json.loads(os.pread(fd, size, 0)) if 0 < size <= (1 << 24) else None
        if not isinstance(doc, dict) or doc.get("complete") is not True:
            return None
        out = []
        for f in doc["files"]:
            path, sha = f["path"], f["sha256"]
            if not isinstance(path, str) or not isinstance(sha, str) or len(sha) != 64:
                return None
            out.append((os.path.join(cwd, path), sha))
        return out or None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def file_sha256(path: str) -> Optional[str]:
    """Hex SHA-256 of a regular file's content; None when it cannot be
    read (then whatever was made from it is not reused)."""
    try:
        with open(path, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                return None
            h = hashlib.sha256()
            while True:
                b = f.read(1 << 20)
                if not b:
                    return h.hexdigest()
                h.update(b)
    except OSError:
        return None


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


class Frames(List[pb.Envelope]):
    """The Envelopes of an export, with each frame's bytes as read
    (``raw[i]`` is the serialized ``self[i]``), from which geometry() takes
    the packed array values without making a Python number of each."""

    def __init__(self) -> None:
        super().__init__()
        self.raw: List[memoryview] = []
        self.inputs: Optional[List[Tuple[str, str]]] = None


def parse_frames(data: bytes) -> Frames:
    """Envelopes from length-prefixed frames (proto/PROTOCOL.md)."""
    out = Frames()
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
            env.ParseFromString(view[pos:pos + length])
        except Exception as e:  # google.protobuf.message.DecodeError
            raise ProtocolError("brdfctl export: frame is not a valid Envelope: %s" % e) from None
        out.append(env)
        out.raw.append(view[pos:pos + length])
        pos += length
    return out


# Protobuf's wire format (protobuf.dev/programming-guides/encoding): the
# field numbers come from the generated descriptors, not from this file.
_WT_VARINT, _WT_I64, _WT_LEN, _WT_I32 = 0, 1, 2, 5
_F_CHUNK = pb.Envelope.DESCRIPTOR.fields_by_name["upload_chunk"].number
_F_FLOATS = pb.UploadSceneChunk.DESCRIPTOR.fields_by_name["floats"].number
_F_INDICES = pb.UploadSceneChunk.DESCRIPTOR.fields_by_name["indices"].number


def _varint(buf: memoryview, pos: int, end: int) -> Tuple[int, int]:
    x = shift = 0
    while pos < end and shift < 64:
        c = buf[pos]
        pos += 1
        x |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return x, pos
    raise ValueError("bad varint")


def _len_fields(buf: memoryview, pos: int, end: int, number: int) -> Optional[List[memoryview]]:
    """The payloads of every occurrence of field ``number`` (length-
    delimited) in the message buf[pos:end], in order; None when the field
    also occurs with another wire type (an unpacked repeated field) or the
    bytes are not a message of known wire types."""
    out: List[memoryview] = []
    try:
        while pos < end:
            tag, pos = _varint(buf, pos, end)
            num, wt = tag >> 3, tag & 7
            if wt == _WT_LEN:
                n, pos = _varint(buf, pos, end)
                if pos + n > end:
                    return None
                if num == number:
                    out.append(buf[pos:pos + n])
                pos += n
            elif num == number:
                return None
            elif wt == _WT_VARINT:
                _, pos = _varint(buf, pos, end)
            elif wt == _WT_I64:
                pos += 8
            elif wt == _WT_I32:
                pos += 4
            else:  # groups: not in this protocol
                return None
    except ValueError:
        return None
    return out if pos == end else None


def _packed_uint32(payload: memoryview, n: int) -> Optional[npt.NDArray[np.uint32]]:
    """n packed varints (a ``repeated uint32``), decoded with numpy; None
    when the bytes are not exactly n varints that fit 32 bits."""
    b = np.frombuffer(payload, dtype=np.uint8)
    if n == 0:
        return np.empty(0, dtype="<u4") if len(b) == 0 else None
    ends = np.flatnonzero(b < 0x80)
    if len(ends) != n or ends[-1] != len(b) - 1:
        return None
    if len(b) == n:  # every value < 128
        return b.astype("<u4")
    starts = np.empty(n, dtype=np.intp)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    lens = ends - starts + 1
    longest = int(lens.max())
    if longest > 5:
        return None
    b7 = np.zeros(len(b) + 5, dtype=np.uint32)
    b7[:len(b)] = b & 0x7F
    v = b7[starts]  # a copy (fancy indexing)
    for k in range(1, longest):
        part = b7[starts + k] * (lens > k)
        if k == 4 and int(part.max()) > 0x0F:  # above 2**32 - 1
            return None
        v |= part << np.uint32(7 * k)
    return v.astype("<u4", copy=False)


def _chunk_values(frames: Sequence[pb.Envelope], i: int, ch: pb.UploadSceneChunk
                  ) -> "npt.NDArray[np.generic]":
    """The values of the chunk in frames[i] as a numpy array: from the
    frame's bytes when parse_frames kept them (floats: the packed bytes
    as they are, indices: varints decoded by numpy), else, or when the
    bytes do not give exactly the parsed count, element by element from
    the message. Either way the scene id (scene._check_lossless) compares
    the assembled arrays with brdfctl's."""
    idx = ch.kind == pb.ARRAY_INDICES
    src = ch.indices if idx else ch.floats
    raw = getattr(frames, "raw", None)
    if raw is not None and len(raw) == len(frames):
        env = _len_fields(raw[i], 0, len(raw[i]), _F_CHUNK)
        if env is not None and len(env) == 1:
            parts = _len_fields(env[0], 0, len(env[0]), _F_INDICES if idx else _F_FLOATS)
            if parts is not None and len(parts) <= 1:
                payload = parts[0] if parts else memoryview(b"")
                got: Optional["npt.NDArray[np.generic]"]
                if idx:
                    got = _packed_uint32(payload, len(src))
                else:
                    got = (np.frombuffer(payload, dtype="<f4")
                           if len(payload) == 4 * len(src) else None)
                if got is not None:
                    return got
    return np.fromiter(src, dtype="<u4" if idx else "<f4", count=len(src))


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
    for i in range(1, len(frames)):
        env = frames[i]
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
        dst[ch.offset:ch.offset + len(src)] = _chunk_values(frames, i, ch)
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


__all__ = ["Frames", "brdfctl_identity", "file_sha256", "brdfctl_path", "run_export", "parse_frames", "geometry", "render_request",
           "lost_fields"]
