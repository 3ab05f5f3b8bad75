"""EXR decoding by libbrdfclient (OpenEXRCore) into one numpy array.

``brdfc_exr_info`` and ``brdfc_exr_decode`` (client/brdfclient.h, "EXR
decoding") through ctypes: the package allocates one float32 array
H x W x C and the library decodes every chunk straight into it, so a
render's decode touches one fresh buffer (OpenImageIO's Python
``read_image`` fills a native buffer and then a new array). Where the
library is not found, or predates these calls, ``load()`` gives None and
result.py decodes with OpenImageIO as before.

Which library: ``$BRDFD_CLIENT_LIB`` if set (a path; empty: none, always
OpenImageIO), else the one of the build tree when this package is the
build tree's copy, else the one ``meson install`` put next to this
package (client/python/brdfd/meson.build writes both paths into
_config.py).
"""

from __future__ import annotations

import ctypes
import os
from typing import List, Optional, Tuple

import numpy as np
import numpy.typing as npt

try:  # written by meson at build time
    from ._config import BRDFCLIENT_BUILD, BRDFCLIENT_INSTALLED, BUILD_PKGDIR
except ImportError:  # pragma: no cover - a copy of the sources without meson
    BRDFCLIENT_BUILD = BRDFCLIENT_INSTALLED = BUILD_PKGDIR = ""

MAX_CHANNELS = 64  # BRDFC_EXR_MAX_CHANNELS
TYPE_NAMES = ("uint", "half", "float")  # enum brdfc_exr_type


class _Error(ctypes.Structure):
    _fields_ = [("code", ctypes.c_int), ("daemon_code", ctypes.c_int),
                ("field", ctypes.c_char * 64), ("msg", ctypes.c_char * 256)]


class _Channel(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char * 256), ("type", ctypes.c_int32)]


class _Info(ctypes.Structure):
    _fields_ = [("width", ctypes.c_uint32), ("height", ctypes.c_uint32),
                ("x", ctypes.c_int32), ("y", ctypes.c_int32),
                ("compression", ctypes.c_int32), ("lines_per_chunk", ctypes.c_uint32),
                ("n_channels", ctypes.c_uint32), ("channels", _Channel * MAX_CHANNELS)]


class DecodeError(Exception):
    """The library refused the bytes; str() is its message."""


class ExrLib:
    """libbrdfclient's two EXR calls."""

    def __init__(self, path: str) -> None:
        self.path = path
        lib = ctypes.CDLL(path)
        self._info = lib.brdfc_exr_info
        self._info.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.POINTER(_Info),
                               ctypes.POINTER(_Error)]
        self._info.restype = ctypes.c_int
        self._decode = lib.brdfc_exr_decode
        self._decode.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t,
                                 ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.POINTER(_Error)]
        self._decode.restype = ctypes.c_int

    def info(self, data: bytes) -> Tuple[int, int, List[str], List[str]]:
        """(width, height, channel names, channel types) in the file's order."""
        inf = _Info()
        err = _Error()
        if self._info(data, len(data), ctypes.byref(inf), ctypes.byref(err)) < 0:
            raise DecodeError(err.msg.decode("utf-8", "replace"))
        n = inf.n_channels
        names = [inf.channels[i].name.decode("utf-8", "replace") for i in range(n)]
        types = [TYPE_NAMES[inf.channels[i].type] for i in range(n)]
        return inf.width, inf.height, names, types

    def decode(self, data: bytes, out: npt.NDArray[np.float32], order: Optional[List[int]],
               threads: int = 1) -> None:
        """Decodes data into out (C-contiguous float32 H x W x C, checked
        here and again by the library against the file), out's channel k
        being the file's channel order[k]."""
        if out.dtype != np.float32 or not out.flags["C_CONTIGUOUS"] or not out.flags["WRITEABLE"]:
            raise ValueError("out must be a writable C-contiguous float32 array")
        err = _Error()
        ordr = None
        n = 0
        if order is not None:
            n = len(order)
            ordr = (ctypes.c_uint32 * n)(*order)
        if self._decode(data, len(data), out.ctypes.data, out.size, ordr, n, threads,
                        ctypes.byref(err)) < 0:
            raise DecodeError(err.msg.decode("utf-8", "replace"))


_lib: Optional[ExrLib] = None
_loaded = False


def library_path() -> str:
    """The library load() tries ("" for none)."""
    env = os.environ.get("BRDFD_CLIENT_LIB")
    if env is not None:
        return env
    here = os.path.dirname(os.path.realpath(__file__))
    if BUILD_PKGDIR and BRDFCLIENT_BUILD and here == os.path.realpath(BUILD_PKGDIR):
        return BRDFCLIENT_BUILD
    return BRDFCLIENT_INSTALLED


def load() -> Optional[ExrLib]:
    """The library, loaded once per interpreter; None where it is missing
    or lacks brdfc_exr_info / brdfc_exr_decode (an older libbrdfclient)."""
    global _lib, _loaded
    if not _loaded:
        _loaded = True
        path = library_path()
        if path:
            try:
                _lib = ExrLib(path)
            except (OSError, AttributeError):
                _lib = None
    return _lib


def reset() -> None:
    """Forget the loaded library (tests: load() looks again)."""
    global _lib, _loaded
    _lib = None
    _loaded = False
