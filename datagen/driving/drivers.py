"""Human-like driver profiles: how eight people at a wheel and pedals park differently.

The paper's demonstrations came from 8 drivers at a Logitech G29. A :class:`DriverProfile` is
one such person's style, in three groups (SI units, radians):

The profiles are tuned so that the raw pool's [p10, p90] of the paper's three slice statistics
(average speed, slice length in 0.1 s frames, trajectory length; see ``data_schema.md``) come
close to the paper's filtering table: brisk aisle speeds, firm pedals, short pauses and a straight
roll-in before the manoeuvre, from the cautious driver (about 2.7 km/h on average over a slice) to
the confident and shunting ones (about 5 km/h).

* **Longitudinal** -- ``forward_speed``/``reverse_speed`` preferred cruising speeds [m/s];
  ``accel`` and ``decel`` preferred acceleration and braking [m/s^2]; ``pedal_rate`` how fast the
  foot moves on a pedal [1/s] (low = smooth braking); ``stop_speed`` the speed they creep in at
  just before a stop [m/s].
* **Steering and timing** -- ``steer_rate`` how fast they turn the wheel (road-wheel rad/s, never
  above the car's limit); ``steer_lag`` hand smoothing [s]; ``dry_steer`` how much of the next
  shot's steering they dial in while stopped at a gear change (0..1); ``reaction_delay`` [s]
  before moving off after a shift and before braking for a stop; ``shift_pause`` the pause at
  each gear change [s]; ``preview`` how far ahead they look for the path's curvature [s].
* **Precision and planning** -- ``tracking_gain`` scales the path-tracking feedback (below 1:
  looser), ``steer_noise`` slowly wandering hand error [rad], ``stop_noise`` std of where they
  stop relative to where they meant to [m], ``stop_early`` how far before an intermediate
  gear-change point they stop [m]; the route preferences ``margin_car`` (clearance they keep to
  parked cars [m]), ``steer_limit_frac`` (how much of full lock they plan with),
  ``switch_cost`` (metres of driving they would rather do than change gear once: low values
  take extra shots readily), ``reverse_cost`` (dislike of reversing: high values pull further
  past the slot before backing in), ``entry_straight`` (length [m] of the straight final reverse
  they want, i.e. how well they line up before backing in, at most 5 m), ``approach`` (how far
  [m] they roll straight down the aisle -- ahead, or back when the route begins in reverse --
  before starting the manoeuvre, taken only when it keeps the route's number of shots; see
  :mod:`datagen.driving.route`).

:meth:`DriverProfile.sample` draws one episode's variation of a person (every number scaled by
``1 + U(-jitter, jitter)``) from the generator it is given, so the same seed gives the same driver.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from parksim.errors import UserError

_MAX_STEER_RATE = math.radians(40.0)  # parksim's model3 road-wheel rate limit


@dataclass(frozen=True)
class DriverProfile:
    """One driver's style (see the module docstring for every field)."""

    name: str
    description: str
    forward_speed: float = 1.4
    reverse_speed: float = 0.9
    accel: float = 0.6
    decel: float = 0.8
    pedal_rate: float = 2.0
    stop_speed: float = 0.25
    steer_rate: float = math.radians(32.0)
    steer_lag: float = 0.15
    dry_steer: float = 0.7
    reaction_delay: float = 0.3
    shift_pause: float = 0.8
    preview: float = 0.5
    tracking_gain: float = 1.0
    steer_noise: float = math.radians(0.3)
    stop_noise: float = 0.04
    stop_early: float = 0.0
    margin_car: float = 0.25
    steer_limit_frac: float = 0.95
    switch_cost: float = 2.0
    reverse_cost: float = 1.2
    entry_straight: float = 1.5
    approach: float = 0.0
    jitter: float = 0.1

    _NON_JITTER: ClassVar[tuple[str, ...]] = ("name", "description", "jitter")

    def __post_init__(self) -> None:
        def need(cond, msg):
            if not cond:
                raise ValueError(f"driver {self.name}: {msg}")

        need(0.2 <= self.forward_speed <= 5.0 and 0.2 <= self.reverse_speed <= 3.0, "speeds out of range")
        need(self.accel > 0 and self.decel > 0 and self.pedal_rate > 0, "accel, decel, pedal_rate must be > 0")
        need(0.05 <= self.stop_speed <= 0.6, "stop_speed must be in [0.05, 0.6] m/s")
        need(0 < self.steer_rate <= _MAX_STEER_RATE + 1e-9, "steer_rate must be in (0, 40 deg/s]")
        need(self.steer_lag >= 0 and self.reaction_delay >= 0 and self.shift_pause >= 0, "times must be >= 0")
        need(0 <= self.dry_steer <= 1, "dry_steer must be in [0, 1]")
        need(0.3 <= self.tracking_gain <= 2.0, "tracking_gain must be in [0.3, 2]")
        need(self.steer_noise >= 0 and self.stop_noise >= 0 and self.stop_early >= 0, "noise must be >= 0")
        need(0 <= self.margin_car <= 0.6, "margin_car must be in [0, 0.6] m")
        need(0.5 <= self.steer_limit_frac <= 1.0, "steer_limit_frac must be in [0.5, 1]")
        need(self.switch_cost >= 0 and self.reverse_cost >= 1, "switch_cost >= 0, reverse_cost >= 1")
        need(0 <= self.entry_straight <= 5.0, "entry_straight must be in [0, 5] m")
        need(0 <= self.approach <= 10.0, "approach must be in [0, 10] m")
        need(0 <= self.jitter < 0.5, "jitter must be in [0, 0.5)")

    def sample(self, rng: np.random.Generator) -> DriverProfile:
        """This driver on one particular day: every style number scaled by 1 + U(-jitter, jitter)
        (then clipped to the valid ranges)."""
        if self.jitter == 0:
            return self
        upd = {}
        for f in dataclasses.fields(self):
            if f.name in self._NON_JITTER:
                continue
            upd[f.name] = getattr(self, f.name) * (1.0 + rng.uniform(-self.jitter, self.jitter))
        upd["steer_rate"] = min(upd["steer_rate"], _MAX_STEER_RATE)
        upd["forward_speed"] = min(upd["forward_speed"], 5.0)
        upd["reverse_speed"] = min(upd["reverse_speed"], 3.0)
        upd["steer_limit_frac"] = min(upd["steer_limit_frac"], 1.0)
        upd["dry_steer"] = min(upd["dry_steer"], 1.0)
        upd["reverse_cost"] = max(upd["reverse_cost"], 1.0)
        upd["margin_car"] = min(upd["margin_car"], 0.6)
        upd["entry_straight"] = min(upd["entry_straight"], 5.0)
        upd["approach"] = min(upd["approach"], 10.0)
        upd["stop_speed"] = float(np.clip(upd["stop_speed"], 0.05, 0.6))
        upd["tracking_gain"] = float(np.clip(upd["tracking_gain"], 0.3, 2.0))
        return dataclasses.replace(self, **upd)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


_D = math.radians
PROFILES: dict[str, DriverProfile] = {p.name: p for p in (
    DriverProfile("steady", "the average driver: brisk (3.4 / 2.7 m/s), firm pedals, short pauses, keeps a fair gap, rolls about 7 m down the aisle before starting the manoeuvre, plans with 80 % of lock and lines up 2.8 m out",
                  forward_speed=3.4, reverse_speed=2.7, accel=2.4, decel=3.4, pedal_rate=4.0,
                  reverse_cost=2.0, approach=7.0, stop_speed=0.35,
                  steer_rate=_D(38), shift_pause=0.35, reaction_delay=0.15,
                  margin_car=0.35, steer_limit_frac=0.8, entry_straight=2.8),
    DriverProfile("cautious", "the slowest: 1.7 / 1.4 m/s, soft pedals, long pauses at every gear change, wide gaps and wide turns (70 % of lock), stops short of every turning point, a 4 m roll-in",
                  forward_speed=1.7, reverse_speed=1.4, accel=0.9, decel=1.4, pedal_rate=1.6,
                  reverse_cost=1.5, approach=4.0, stop_speed=0.25,
                  steer_rate=_D(30), shift_pause=1.2, reaction_delay=0.4, stop_early=0.25, margin_car=0.45,
                  steer_limit_frac=0.7, switch_cost=1.0, entry_straight=2.5),
    DriverProfile("confident", "the fastest: 4.5 / 3.0 m/s, hard on both pedals, barely pauses, steers while stopped, small gaps, near full lock, a long 6 m roll-in, hardly lines up, avoids extra shots (mostly 2-shot)",
                  forward_speed=4.5, reverse_speed=3.0, accel=2.8, decel=4.5, pedal_rate=6.0,
                  reverse_cost=1.8, approach=6.0, stop_speed=0.4,
                  steer_rate=_D(40), steer_lag=0.08, dry_steer=1.0, shift_pause=0.2, reaction_delay=0.1,
                  margin_car=0.2, steer_limit_frac=0.92, switch_cost=4.0, entry_straight=0.8),
    DriverProfile("shunter", "quick and happy to shunt back and forth: 3.4 / 2.8 m/s, many short-paused shots with wide, moderate steering (65 % of lock), a 6 m roll-in",
                  forward_speed=3.4, reverse_speed=2.8, accel=2.6, decel=3.6, pedal_rate=4.5,
                  reverse_cost=1.8, approach=6.0, stop_speed=0.35,
                  margin_car=0.3, steer_rate=_D(38), dry_steer=0.9,
                  steer_limit_frac=0.65, switch_cost=0.4, shift_pause=0.25, reaction_delay=0.15, entry_straight=2.0),
    DriverProfile("hesitant", "slow to react and to move off, brakes softly and early, wanders a little (hand noise); moderate speed, a short 2.5 m roll-in",
                  forward_speed=1.9, reverse_speed=1.5, accel=1.0, decel=1.4, pedal_rate=1.3,
                  reverse_cost=1.5, approach=2.5, stop_speed=0.25,
                  reaction_delay=0.7, shift_pause=1.0, tracking_gain=1.0, steer_noise=_D(0.5), stop_noise=0.06,
                  stop_early=0.15, margin_car=0.35, steer_limit_frac=0.9, switch_cost=1.5, entry_straight=2.5),
    DriverProfile("precise", "tracks tightly, steers while stopped, stops exactly; moderate speed (2.9 / 2.3 m/s), a 6 m roll-in, lines up 3 m out",
                  forward_speed=2.9, reverse_speed=2.3, accel=1.8, decel=2.6, pedal_rate=3.0,
                  reverse_cost=2.0, approach=6.0, stop_speed=0.3,
                  tracking_gain=1.3, steer_rate=_D(36),
                  steer_noise=_D(0.1), stop_noise=0.015, dry_steer=1.0, preview=0.6, margin_car=0.3,
                  steer_limit_frac=0.75, switch_cost=2.5, entry_straight=3.0),
    DriverProfile("sloppy", "quick and loose: fast (3.6 / 2.9 m/s), hard pedals, loose tracking, imprecise stops, corrects afterwards, a 3.5 m roll-in",
                  forward_speed=3.6, reverse_speed=2.9, accel=2.5, decel=3.4, pedal_rate=4.0,
                  reverse_cost=2.0, approach=3.5, stop_speed=0.3,
                  tracking_gain=0.65, steer_rate=_D(38),
                  steer_noise=_D(0.9), stop_noise=0.09, dry_steer=0.3, steer_lag=0.25, shift_pause=0.3,
                  margin_car=0.3, steer_limit_frac=0.85, switch_cost=2.0, entry_straight=2.4),
    DriverProfile("pull_past", "drives well down the aisle before starting (a 9 m roll-in, dislikes reversing), fast (4.0 / 2.8 m/s), wide turns, lines up 3.5 m out",
                  forward_speed=4.0, reverse_speed=2.8, accel=2.5, decel=3.6, pedal_rate=4.5,
                  reverse_cost=3.0, approach=9.0, stop_speed=0.35,
                  steer_rate=_D(38), shift_pause=0.35, reaction_delay=0.2,
                  switch_cost=1.5, steer_limit_frac=0.7, margin_car=0.35, entry_straight=3.5),
)}


def get_profile(name: str) -> DriverProfile:
    """The named profile; an unknown name is a :class:`UserError` listing the choices."""
    if name not in PROFILES:
        raise UserError(f"unknown driver {name!r}; choose one of {', '.join(PROFILES)}")
    return PROFILES[name]


def driver_for(index: int) -> DriverProfile:
    """Round-robin assignment of tasks to the eight drivers (``index`` e.g. a task counter)."""
    names = list(PROFILES)
    return PROFILES[names[index % len(names)]]
