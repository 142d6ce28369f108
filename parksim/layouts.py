"""The layout family by name: presets, the seeded sampler ``random:SEED`` and ``--lot`` parsing.

Every layout is a plain :class:`parksim.config.LotConfig` (:func:`parksim.lot.build_lot` lays it
out). Names: the presets of :data:`parksim.config.LOT_PRESETS` (``town04_opt``, the default, and
``narrow``, ``wide``, ``compact``, ``angled60``, ``angled45``, ``parallel``, ``garage``) and
``random:SEED`` (SEED a whole number >= 0), drawn by :func:`sample_lot` from
``numpy.random.default_rng([SEED, RANDOM_SALT])`` -- the same SEED always gives the same lot.

The sampler's ranges (uniform, metres; sizes rounded to 5 cm, the angle exact):

=============  ==========  ===========  ===========  ===========  =====  ======  ==========
kind (share)   angle       slot width   slot depth   aisle        rows   cols    other
=============  ==========  ===========  ===========  ===========  =====  ======  ==========
perpendicular  90          2.4-3.2      4.8-6.0      5.0-7.5      2, 4   8-18    outer lane 5-7
(0.3)
garage (0.2)   90          2.4-3.2      4.8-6.0      5.0-7.5      2, 4   8-18    pillar gap 0.7-1.0
angled (0.3)   45, 60, 75  2.4-3.0      4.8-5.6      min+0.6 to   2, 4   8-14    one-way east
                                                     min+2.0
parallel       90          2.2-2.6      6.0-7.5      4.5-6.0      1, 2   6-10    sidewalk 1.5-3
(0.2)                      (across)     (along)      (lane)
=============  ==========  ===========  ===========  ===========  =====  ======  ==========

``min`` is :func:`parksim.config.min_aisle_width` (4.0 m at 45 deg to 5.0 m at 75 deg). The pitch
is the slot width + 0.1 m (parallel: the slot length + 0.1 m); columns are even; the targets'
parity (``target_offset``) is 0 or 1 with equal odds. Slots narrower than 2.9 m (and angled and
parallel ones) get the tight parking jitter (yaw clipped to 4 deg, offsets to 0.1 m; parallel: 2
deg), and the catalogue keeps the cars that fit (:func:`parksim.config.car_fits`).
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np

from parksim.config import DEFAULT_CATALOGUE, LOT_PRESETS, LotConfig, SimConfig, car_fits, min_aisle_width
from parksim.errors import UserError

RANDOM_SALT = 43
LOT_NAMES = tuple(LOT_PRESETS)
KIND_SHARES = (("perpendicular", 0.3), ("garage", 0.2), ("angled", 0.3), ("parallel", 0.2))
_TIGHT = {"yaw_jitter_sigma": math.radians(2.0), "yaw_jitter_clip": math.radians(4.0), "lateral_offset_sigma": 0.05,
          "lateral_offset_clip": 0.1, "depth_offset_sigma": 0.05, "depth_offset_clip": 0.1}
_PARALLEL = {"yaw_jitter_sigma": math.radians(1.0), "yaw_jitter_clip": math.radians(2.0),
             "lateral_offset_sigma": 0.05, "lateral_offset_clip": 0.1, "head_in_probability": 0.0}


def _u(rng: np.random.Generator, lo: float, hi: float, step: float = 0.05) -> float:
    """Uniform in [lo, hi], rounded to ``step`` (and kept inside)."""
    return float(min(hi, max(lo, round(round(rng.uniform(lo, hi) / step) * step, 2))))


def _even(rng: np.random.Generator, lo: int, hi: int) -> int:
    return 2 * int(rng.integers(lo // 2, hi // 2 + 1))


def _bay_fields(rng: np.random.Generator, kind: str) -> dict:
    if kind == "angled":
        angle = math.radians(float(rng.choice([45.0, 60.0, 75.0])))
        a0 = min_aisle_width(kind, angle)
        w = _u(rng, 2.4, 3.0)
        f = {"slot_angle": angle, "slot_width": w, "slot_depth": _u(rng, 4.8, 5.6), "aisle_width": _u(rng, a0 + 0.6, a0 + 2.0),
             "n_cols": _even(rng, 8, 14), "end_lane_length": 15.0}
    else:
        w = _u(rng, 2.4, 3.2)
        f = {"slot_width": w, "slot_depth": _u(rng, 4.8, 6.0), "aisle_width": _u(rng, 5.0, 7.5), "n_cols": _even(rng, 8, 18),
             "end_lane_length": 12.0}
        if kind == "garage":
            f.update(pillar_gap=_u(rng, 0.7, 1.0), median_width=0.3)
    f.update(slot_pitch=round(w + 0.1, 2), n_rows=int(rng.choice([2, 4])), outer_lane_width=_u(rng, 5.0, 7.0))
    if w < 2.9 or kind == "angled":
        f.update(_TIGHT)
    return f


def _parallel_fields(rng: np.random.Generator) -> dict:
    depth = _u(rng, 6.0, 7.5)
    return {"slot_width": _u(rng, 2.2, 2.6), "slot_depth": depth, "slot_pitch": round(depth + 0.1, 2),
            "aisle_width": _u(rng, 4.5, 6.0), "n_rows": int(rng.choice([1, 2])), "n_cols": _even(rng, 6, 10),
            "outer_lane_width": _u(rng, 1.5, 3.0), "median_width": 0.3, "end_lane_length": 14.0,
            "pillar_spacing": 0.0, **_PARALLEL}


def sample_lot(seed: int) -> LotConfig:
    """The layout ``random:SEED``: kind, angle, sizes, rows, columns, pillars and target parity drawn
    from the documented ranges (module docstring) by one seeded generator."""
    if int(seed) != seed or seed < 0:
        raise UserError(f"random lot seed must be a whole number >= 0, got {seed!r}")
    rng = np.random.default_rng([int(seed), RANDOM_SALT])
    kinds, shares = zip(*KIND_SHARES, strict=True)
    kind = str(rng.choice(kinds, p=shares))
    f = _parallel_fields(rng) if kind == "parallel" else _bay_fields(rng, kind)
    f.update(name=f"random:{int(seed)}", kind=kind, target_offset=int(rng.integers(2)))
    probe = dataclasses.replace(LotConfig(), **{k: v for k, v in f.items() if k not in ("catalogue",)},
                                catalogue=DEFAULT_CATALOGUE[:1])
    f["catalogue"] = tuple(c for c in DEFAULT_CATALOGUE if car_fits(c, probe))
    return LotConfig(**f)


def lot_config(spec: str | LotConfig | None = None) -> LotConfig:
    """``None`` -> the default lot; a :class:`LotConfig` as it is; ``"NAME"`` -> that preset;
    ``"random:SEED"`` -> :func:`sample_lot`. Anything else is a one-line :class:`UserError`."""
    if spec is None:
        return LotConfig()
    if isinstance(spec, LotConfig):
        return spec
    text = str(spec).strip()
    m = re.fullmatch(r"random:(\d+)", text)
    if m:
        return sample_lot(int(m.group(1)))
    if text in LOT_PRESETS:
        return LotConfig.preset(text)
    raise UserError(f"unknown lot {text!r}: choose one of {', '.join(LOT_NAMES)} or random:SEED (SEED >= 0)")


def lot_specs(text: str) -> list[str]:
    """A comma list of lot names, where ``random:A-B`` stands for ``random:A`` .. ``random:B``
    (``"town04_opt,random:0-2"`` -> four names); each is checked with :func:`lot_config`."""
    out: list[str] = []
    for part in (p.strip() for p in str(text).split(",")):
        m = re.fullmatch(r"random:(\d+)-(\d+)", part)
        if m:
            a, b = int(m.group(1)), int(m.group(2))
            if b < a:
                raise UserError(f"lot range {part!r}: the end is before the start")
            out += [f"random:{k}" for k in range(a, b + 1)]
        else:
            lot_config(part)
            out.append(part)
    return out


def with_lot(cfg: SimConfig | None, spec: str | LotConfig | None) -> SimConfig:
    """``cfg`` (default :class:`SimConfig`) with the lot named by ``spec`` (``None``: ``cfg``'s own)."""
    cfg = cfg or SimConfig()
    return cfg if spec is None else dataclasses.replace(cfg, lot=lot_config(spec))
