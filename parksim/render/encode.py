"""Image encodings for recorded frames: RGB as JPEG, z-depth as 16-bit PNG in millimetres.

Depth follows the ROS / Foxglove ``16UC1`` convention: millimetres, 0 = no return (sky, nothing
drawn, or beyond 65.535 m). The PNG settings (zlib level 1, SUB filter) were the fastest and
smallest of OpenCV's options on these images (about 0.85 ms and 17 kB per 400 x 300 view).
"""

from __future__ import annotations

import cv2
import numpy as np

PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
MAX_MM = 65535


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """float32 z [m] -> uint16 millimetres rounded to nearest; 0 where not finite or out of range."""
    m = np.multiply(depth, np.float32(1000.0), dtype=np.float32)
    m[~(m < MAX_MM + 0.5)] = 0.0  # also catches inf and nan
    m[m < 0] = 0.0
    m += np.float32(0.5)
    return m.astype(np.uint16)


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres -> float32 metres, ``inf`` where 0 (no return)."""
    d = mm.astype(np.float32) / np.float32(1000.0)
    d[mm == 0] = np.inf
    return d


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV could not encode the JPEG")
    return buf.tobytes()


def encode_depth_png(depth: np.ndarray) -> bytes:
    """(H, W) float32 z [m] -> 16-bit PNG bytes of millimetres."""
    ok, buf = cv2.imencode(".png", depth_to_mm(depth), PNG_PARAMS)
    if not ok:
        raise RuntimeError("OpenCV could not encode the PNG")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB."""
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def decode_depth_png(data: bytes) -> np.ndarray:
    """16-bit PNG bytes -> (H, W) uint16 millimetres."""
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
