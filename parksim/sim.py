"""The world step: a pure function of (state, controls) for one scene.

:class:`Simulator` binds a scene to its contact engine; ``step_physics`` advances one physics
step (``1 / physics_hz``) and ``step`` one control period (``physics_hz / control_hz`` physics
steps with the same controls), reporting contact at every physics step.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from parksim.config import SimConfig
from parksim.contacts import ContactChecker
from parksim.tasks import Scene, success_errors, success_from_errors
from parksim.vehicle import Controls, Gear, VehicleState, step_vehicle


@dataclass(frozen=True)
class SimState:
    """The world's changing part: the ego, the time [s] and the physics step count."""

    vehicle: VehicleState
    t: float = 0.0
    step: int = 0


@dataclass(frozen=True)
class StepInfo:
    """What one step saw. ``collided``: the footprint overlapped an obstacle at some physics step
    (``contact_ids`` names them); ``clearance``: the smallest footprint-obstacle distance [m];
    ``out_of_bounds``: the footprint left the lot's walls; ``success``: the paper's test at the
    end of the step; ``pos_err`` [m], ``yaw_err`` [rad] to the goal."""

    collided: bool
    contact_ids: tuple[str, ...]
    clearance: float
    nearest: str
    out_of_bounds: bool
    success: bool
    pos_err: float
    yaw_err: float


class Simulator:
    """One scene's physics: kinematic ego, pymunk contacts, success test."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.cfg: SimConfig = scene.config
        self.contacts = ContactChecker(scene.obstacles, self.cfg.vehicle)

    def initial_state(self, gear: Gear = Gear.P) -> SimState:
        """The ego at rest at the task's start pose."""
        s = self.scene.start
        return SimState(VehicleState(s.x, s.y, s.yaw, gear=gear))

    def observe(self, state: SimState) -> StepInfo:
        """Contacts, bounds and success for ``state`` without stepping."""
        v = state.vehicle
        c = self.contacts.query(v.x, v.y, v.yaw)
        fp = self.contacts.footprint(v.x, v.y, v.yaw)
        x0, y0, x1, y1 = self.scene.lot.bounds
        oob = bool(fp[:, 0].min() < x0 or fp[:, 0].max() > x1 or fp[:, 1].min() < y0 or fp[:, 1].max() > y1)
        pe, ye = success_errors((v.x, v.y, v.yaw), self.scene.goal)
        ok = success_from_errors(pe, ye, v.v, self.cfg) and not c.collided
        return StepInfo(c.collided, c.ids, c.clearance, c.nearest, oob, ok, pe, ye)

    def step_physics(self, state: SimState, controls: Controls) -> tuple[SimState, StepInfo]:
        """Advance one physics step with ``controls``."""
        dt = self.cfg.physics_dt
        nv = step_vehicle(state.vehicle, controls, self.cfg.vehicle, dt)
        ns = SimState(nv, state.t + dt, state.step + 1)
        return ns, self.observe(ns)

    def step(self, state: SimState, controls: Controls) -> tuple[SimState, StepInfo]:
        """Advance one control period; contact is the union over its physics steps."""
        ids: set[str] = set()
        collided = oob = False
        clearance = float("inf")
        nearest = ""
        info = None
        for _ in range(self.cfg.substeps):
            state, info = self.step_physics(state, controls)
            collided |= info.collided
            oob |= info.out_of_bounds
            ids.update(info.contact_ids)
            if info.clearance < clearance:
                clearance, nearest = info.clearance, info.nearest
        assert info is not None
        return state, replace(info, collided=collided, contact_ids=tuple(sorted(ids)), clearance=clearance,
                              nearest=nearest, out_of_bounds=oob)
