"""Image encodings for recorded frames: RGB as JPEG, z-depth as raw uint16 millimetres.

Depth follows the ROS / Foxglove ``16UC1`` convention: millimetres, 0 = no return (sky, nothing
drawn, or beyond 65.535 m); the episode writer stores the raw little-endian array.
"""

from __future__ import annotations

import cv2
import numba as nb
import numpy as np

MAX_MM = 65535


@nb.njit(cache=True, fastmath=False, nogil=True)
def _mm_kernel(d: np.ndarray, scale: np.float32, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            m = np.rint(d[i, j] * scale)  # float32 product, rounded half to even (as numpy's rint)
            out[i, j] = np.uint16(m) if m > 0 and m <= MAX_MM else 0  # NaN and inf fail the test


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """(H, W) float z-depth [m] -> uint16 millimetres (little-endian), ``rint(float32(depth) * 1000)``;
    non-finite, <= 0 or > 65.535 m -> 0 (no return). One compiled pass (the equivalent numpy
    expression is the reference in ``tests/test_render_encode_fast.py``)."""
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


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB."""
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
