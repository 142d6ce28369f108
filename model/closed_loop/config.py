"""The closed loop's settings: :class:`ClosedLoopConfig` (the follower, the episode, the expert, execution)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from datagen.driving.replan import DEFAULT_REPLAN
from model.closed_loop.control import tracking_profile
from model.closed_loop.follower_config import FollowerConfig
from parksim.config import SimConfig
from parksim.errors import UserError


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Settings of the loop. Times in seconds (simulated), lengths in metres.

    * the follower: ``follower``, a :class:`~model.closed_loop.follower_config.FollowerConfig` (its presets
      ``default``, ``basic``, ...; the expert drives with :meth:`expert_follower`);
    * the episode: ``max_time`` the time limit; ``settle_time``: standing still this long ends the episode
      early; ``outbound_radius``: distance of the body centre from the target slot centre that counts as
      leaving; ``sim_preset``: the simulator's preset; ``lot``: the lot layout, a ``--lot`` name (a preset or
      ``random:SEED``, :func:`parksim.layouts.lot_config`; None: the preset's own, ``town04_opt``); ``visual``:
      the look the cameras draw every scene with, a ``--visual`` name (:data:`parksim.visual.LOOKS`; ``varied``
      draws one per scene from its seed and target slot);
    * the expert (its rows, the comparison runs, the oracle's and DAgger's labels): ``driver``, the datagen
      driver profile (its route preferences and its tracking); ``min_segment``: the rest of a segment that
      counts as driven (:class:`ExpertPolicy`); ``expert_plan_timeout``: each solve's wall-clock safety net
      (the solves are bounded by expansions); ``expert_max_replans``: the correction limit (the one re-plan
      rule's, :data:`datagen.driving.replan.DEFAULT_REPLAN`, as for the datagen episodes);
      ``compare_expert``: also drive the expert on each model task; ``expert_cache``: keep those runs on
      disk by task, settings and code version and read them back (:mod:`model.closed_loop.expert_cache`;
      a second planner evaluated on the same tasks does not drive the expert again);
    * execution: ``video_dir``: write a replay of each failed task there; ``device``: torch device of the
      planner; ``batch``: a trained planner's tasks driven at once by one process, in lockstep with one
      batched planner call per tick (:mod:`model.closed_loop.batch`; default 16, as `--batch`; 1: one task at a time; the expert
      and the oracle always drive one at a time) -- the results do not depend on it."""

    follower: FollowerConfig = FollowerConfig()
    max_time: float = 60.0
    settle_time: float = 6.0
    outbound_radius: float = 20.0
    sim_preset: str = "default"
    lot: str | None = None
    visual: str = "plain"
    driver: str = "steady"
    min_segment: float = 0.15
    expert_plan_timeout: float = 120.0
    expert_max_replans: int = DEFAULT_REPLAN.max_replans
    compare_expert: bool = True
    expert_cache: bool = True
    video_dir: str | None = None
    device: str = "cpu"
    batch: int = 16

    def __post_init__(self) -> None:
        if not isinstance(self.follower, FollowerConfig):
            raise UserError(f"follower must be a FollowerConfig, got {type(self.follower).__name__}")
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise UserError(f"batch must be a whole number >= 1, got {self.batch!r}")
        sim = self.sim  # an unknown preset, lot or look is a UserError
        ratio = sim.physics_hz / self.follower.policy_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise UserError(f"policy rate {self.follower.policy_hz} Hz must divide the physics rate "
                            f"{sim.physics_hz} Hz")
        for name in ("max_time", "settle_time", "outbound_radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UserError(f"{name} must be a positive number of {'m' if name == 'outbound_radius' else 's'}, "
                                f"got {v!r}")
        if self.min_segment < 0:
            raise UserError("min_segment must be non-negative")
        tracking_profile(self.driver)  # an unknown driver is a UserError

    @property
    def sim(self) -> SimConfig:
        from dataclasses import replace

        from parksim.layouts import with_lot

        return replace(with_lot(SimConfig.preset(self.sim_preset), self.lot), visual=self.visual)

    def expert_follower(self) -> FollowerConfig:
        """The follower the expert drives with: the ``expert`` preset's rules (none: it plans around the
        lot's cars and to the goal itself) on this follower's path, tracker and rate, tracked with its own
        ``driver`` profile."""
        return self.follower.for_expert(self.driver)
