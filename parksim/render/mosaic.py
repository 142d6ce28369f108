"""Pictures of a rendered frame: a labelled 2 x 2 RGB mosaic with a colour-mapped 2 x 2 depth
mosaic beside it (and, optionally, the BEV raster).

Layout of each 2 x 2 block: front | rear on top, left | right below.
"""

from __future__ import annotations

import cv2
import numpy as np

from parksim.render.encode import depth_to_mm  # noqa: F401  (re-exported)

MOSAIC_LAYOUT = (("front", "rear"), ("left", "right"))


def colorize_depth(depth: np.ndarray, max_depth: float = 30.0) -> np.ndarray:
    """(H, W) z [m] -> (H, W, 3) uint8 RGB: near bright, far dark (inverse-depth turbo); sky and
    empty pixels black."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    inv = np.zeros_like(d)
    np.divide(1.0, np.maximum(d, 1e-3), out=inv, where=valid)
    lo = 1.0 / max_depth
    t = np.clip((inv - lo) / (1.0 / 1.0 - lo), 0.0, 1.0)  # 1 m and nearer -> top of the map
    img = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~valid] = 0
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.55, 1)
    cv2.rectangle(out, (0, 0), (w + 10, h + base + 8), (0, 0, 0), -1)
    cv2.putText(out, text, (5, h + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _grid(tiles: dict[str, np.ndarray], suffix: str, gap: int) -> np.ndarray:
    rows = []
    for names in MOSAIC_LAYOUT:
        row = []
        for k, n in enumerate(names):
            if k:
                row.append(np.full((tiles[n].shape[0], gap, 3), 255, np.uint8))
            row.append(_label(tiles[n], f"{n} {suffix}"))
        rows.append(np.hstack(row))
    out = [rows[0], np.full((gap, rows[0].shape[1], 3), 255, np.uint8), rows[1]]
    return np.vstack(out)


def mosaic(views, max_depth: float = 30.0, bev_rgb: np.ndarray | None = None, title: str = "",
           gap: int = 4) -> np.ndarray:
    """RGB (H', W', 3) uint8 picture: 2 x 2 RGB views | 2 x 2 depth views [| BEV], labelled.
    ``views`` maps camera names to objects with ``rgb`` and ``depth`` (:class:`CameraImage`)."""
    rgb = _grid({n: v.rgb for n, v in views.items()}, "RGB", gap)
    dep = _grid({n: colorize_depth(v.depth, max_depth) for n, v in views.items()}, f"depth, red 1 m to blue {max_depth:g} m", gap)
    parts = [rgb, np.full((rgb.shape[0], 2 * gap, 3), 255, np.uint8), dep]
    if bev_rgb is not None:
        s = rgb.shape[0]
        b = cv2.resize(bev_rgb, (s, s), interpolation=cv2.INTER_NEAREST)
        parts += [np.full((s, 2 * gap, 3), 255, np.uint8), _label(b, "BEV ground truth (+-10 m, up = forward)")]
    out = np.hstack(parts)
    if title:
        bar = np.zeros((28, out.shape[1], 3), np.uint8)
        cv2.putText(bar, title, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        out = np.vstack([bar, out])
    return out


def write_rgb(path: str, rgb: np.ndarray) -> bool:
    """Write an RGB image with OpenCV (which wants BGR); False if OpenCV refused."""
    return bool(cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)))
