"""Typed results of the closed loop: one drive (:class:`DriveResult`), one task (:class:`TaskResult`).

``to_dict()`` gives the JSON object that ``parksim closed-loop --json``, :mod:`model.closed_loop.metrics`
and the report read (the keys and their order are the documented ones of
:func:`model.closed_loop.runner.evaluate_task`).
"""

from __future__ import annotations

from dataclasses import dataclass

OUTCOMES = ("success", "target_fail", "non_target_success", "collision", "outbound", "timeout",
            "planner_failure", "crash")


def _ms_mean(xs) -> float | None:
    import numpy as np

    return 1000 * float(np.mean(xs)) if len(xs) else None


def _ms_max(xs) -> float | None:
    import numpy as np

    return 1000 * float(np.max(xs)) if len(xs) else None


@dataclass(frozen=True)
class DriveResult:
    """One drive of a policy on a task: the outcome (one of :data:`OUTCOMES`) and why, the sim time
    [s] at the end, the final position [m] / heading [deg] errors to the goal, gear shifts and shots of
    the driven speed, the policy calls and their wall times [s], the final rear-axle pose (x, y [m],
    yaw [rad]) and speed [m/s]; ``guard_stops``: the ticks at which the follower's guard moved the stop
    point back (0 without the guard)."""

    outcome: str
    reason: str
    time_s: float
    pos_err_m: float
    yaw_err_deg: float
    gear_shifts: int
    n_shots: int
    call_s: tuple[float, ...]
    final_pose: tuple[float, float, float]
    final_speed: float
    guard_stops: int = 0

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise ValueError(f"unknown outcome {self.outcome!r}")

    @property
    def parking_time_s(self) -> float | None:
        return self.time_s if self.outcome == "success" else None

    @property
    def policy_calls(self) -> int:
        return len(self.call_s)

    def to_dict(self) -> dict:
        return {"outcome": self.outcome, "reason": self.reason, "time_s": self.time_s,
                "parking_time_s": self.parking_time_s, "pos_err_m": self.pos_err_m, "yaw_err_deg": self.yaw_err_deg,
                "gear_shifts": self.gear_shifts, "n_shots": self.n_shots, "policy_calls": self.policy_calls,
                "call_ms_mean": _ms_mean(self.call_s), "call_ms_max": _ms_max(self.call_s),
                "final_pose": list(self.final_pose), "final_speed": self.final_speed,
                "guard_stops": self.guard_stops}


@dataclass(frozen=True)
class ExpertRun:
    """The expert's run of a model's task (the gear-shift comparison): outcome, gear shifts (None when
    its planner failed), sim time [s] and reason."""

    outcome: str
    gear_shifts: int | None
    time_s: float
    reason: str

    def to_dict(self) -> dict:
        return {"outcome": self.outcome, "gear_shifts": self.gear_shifts, "time_s": self.time_s,
                "reason": self.reason}


@dataclass(frozen=True)
class TaskResult:
    """One task's result. The task (``slot``, ``spawn``, ``seed``, ``slot_set``) and the ``policy``
    name; then one of: ``skipped`` (an invalid spawn: nothing else is filled in), ``crashed`` (the
    worker died), a planner failure before driving (``drive`` None, ``outcome``/``reason`` set), or a
    ``drive`` with its timings [s] (``infer_s``: the planner calls -- fewer than the policy ticks when a
    standing car's frame repeated and its prediction was reused, ``planner_calls`` in the JSON --,
    ``render_s``: the ticks' renders, a repeated view's near 0; None for the expert), for the expert ``plan_solve_s`` and ``replans``, for a model the ``expert`` comparison
    run and ``gear_shift_diff``, ``calibration_mismatch``, the ``video`` written and the ``wall_s``."""

    slot: str
    spawn: int
    seed: int
    slot_set: str
    policy: str | None
    outcome: str | None = None
    reason: str = ""
    drive: DriveResult | None = None
    skipped: str | None = None
    crashed: bool = False
    infer_s: tuple[float, ...] | None = None
    render_s: tuple[float, ...] | None = None
    plan_solve_s: float | None = None
    replans: int | None = None
    expert: ExpertRun | None = None
    calibration_mismatch: bool = False
    video: str | None = None
    wall_s: float = 0.0

    @property
    def gear_shift_diff(self) -> int | None:
        """Model minus expert gear shifts, when both parked."""
        e, d = self.expert, self.drive
        if e is None or d is None or e.outcome != "success" or d.outcome != "success":
            return None
        return d.gear_shifts - e.gear_shifts

    def to_dict(self) -> dict:
        base = {"slot": self.slot, "spawn": self.spawn, "seed": self.seed, "slot_set": self.slot_set,
                "policy": self.policy}
        if self.skipped:
            return {**base, "outcome": None, "skipped": self.skipped}
        if self.crashed:
            return {**base, "outcome": "crash", "reason": self.reason, "skipped": None}
        if self.drive is None:
            return {**base, "outcome": self.outcome, "reason": self.reason, "time_s": 0.0, "parking_time_s": None,
                    "gear_shifts": 0, "n_shots": 0, "policy_calls": 0, "skipped": None, "wall_s": self.wall_s}
        d = self.drive.to_dict()
        if self.infer_s is None:  # the expert: its call is the planner call
            d.update(infer_ms_mean=d["call_ms_mean"], infer_ms_max=d["call_ms_max"], render_ms_mean=None)
        else:
            d.update(infer_ms_mean=_ms_mean(self.infer_s), infer_ms_max=_ms_max(self.infer_s),
                     render_ms_mean=_ms_mean(self.render_s or ()), planner_calls=len(self.infer_s))
        d.update(expert=self.expert.to_dict() if self.expert is not None else None,
                 gear_shift_diff=self.gear_shift_diff)
        if self.replans is not None:
            d.update(plan_solve_s=self.plan_solve_s, replans=self.replans)
        return {**base, **d, "calibration_mismatch": self.calibration_mismatch, "skipped": None,
                "video": self.video, "wall_s": self.wall_s}
