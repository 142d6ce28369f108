"""Image encodings for recorded frames: RGB as JPEG, z-depth as 16-bit PNG in millimetres.

Depth follows the ROS / Foxglove ``16UC1`` convention: millimetres, 0 = no return (sky, nothing
drawn, or beyond 65.535 m).

The PNG's deflate stream dominates encoding: OpenCV (libpng + zlib, level 1, SUB filter) takes
about 0.9 ms per 400 x 300 view. With ``isal`` (Intel ISA-L's deflate) installed, the same PNG
(SUB-filtered rows, one IDAT chunk) is written here in about 0.2 ms and is a little smaller;
without it OpenCV is used. Both are standard PNG files that decode to the same pixels.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numba as nb
import numpy as np

try:  # optional: 4-5x faster deflate
    from isal import isal_zlib as _deflate
except ImportError:  # pragma: no cover - exercised where isal is missing
    _deflate = None

PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
PNG_ENCODER = "isal" if _deflate is not None else "opencv"
MAX_MM = 65535
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@nb.njit(cache=True, fastmath=False, nogil=True)
def _mm_kernel(d: np.ndarray, scale: np.float32, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            m = np.rint(d[i, j] * scale)  # float32 product, rounded half to even (as numpy's rint)
            out[i, j] = np.uint16(m) if m > 0 and m <= MAX_MM else 0  # NaN and inf fail the test


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """(H, W) float z-depth [m] -> uint16 millimetres (little-endian), ``rint(float32(depth) * 1000)``;
    non-finite, <= 0 or > 65.535 m -> 0 (no return). One compiled pass (the numpy expression it
    replaced is the reference in ``tests/test_render_encode_fast.py``)."""
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), not {d.shape}")
    out = np.empty(d.shape, "<u2")
    _mm_kernel(d, np.float32(1000.0), out)
    return out


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres -> float32 metres, ``inf`` where 0 (no return)."""
    d = mm.astype(np.float32) / np.float32(1000.0)
    d[mm == 0] = np.inf
    return d


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes."""
    return encode_jpeg_bgr(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), quality)


def encode_jpeg_bgr(bgr: np.ndarray, quality: int = 90) -> bytes:
    """(H, W, 3) BGR or (H, W, 4) BGRA uint8 (OpenCV's channel order; alpha is ignored) -> JPEG
    bytes, the same bytes as :func:`encode_jpeg` of the RGB image."""
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV could not encode the JPEG")
    return buf.tobytes()


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def png16(mm: np.ndarray, level: int = 1) -> bytes:
    """(H, W) uint16 -> a greyscale 16-bit PNG: every row SUB-filtered, deflated by ISA-L."""
    if _deflate is None:
        raise RuntimeError("png16 needs the isal package (pip install isal)")
    h, w = mm.shape
    be = np.ascontiguousarray(mm, dtype=">u2").view(np.uint8).reshape(h, 2 * w)
    rows = np.empty((h, 2 * w + 1), np.uint8)
    rows[:, 0] = 1  # filter type Sub: each byte minus the byte one pixel (2 bytes) to its left
    rows[:, 1:3] = be[:, :2]
    np.subtract(be[:, 2:], be[:, :-2], out=rows[:, 3:])
    ihdr = struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)  # 16-bit greyscale, no interlace
    return (_PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", _deflate.compress(rows.tobytes(), level))
            + _chunk(b"IEND", b""))


def encode_depth_png(depth: np.ndarray, encoder: str = "auto") -> bytes:
    """(H, W) float32 z [m] -> 16-bit PNG bytes of millimetres. ``encoder``: ``"auto"`` (ISA-L
    when installed, else OpenCV), ``"isal"`` or ``"opencv"``."""
    if encoder not in ("auto", "isal", "opencv"):
        raise ValueError(f"unknown PNG encoder {encoder!r}")
    mm = depth_to_mm(depth)
    if encoder == "isal" or (encoder == "auto" and _deflate is not None):
        return png16(mm)
    ok, buf = cv2.imencode(".png", mm, PNG_PARAMS)
    if not ok:
        raise RuntimeError("OpenCV could not encode the PNG")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB."""
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def decode_depth_png(data: bytes) -> np.ndarray:
    """16-bit PNG bytes -> (H, W) uint16 millimetres."""
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
