"""The closed loop's camera-carrying policies: :class:`CameraRig` (the car's four cameras, rendered at each
tick; a standing car's views made once), :class:`ModelPolicy` (a trained planner behind the loop; a standing
car's repeated frame reuses its prediction), :class:`SensingPolicy` (a camera-less planner on a car whose
cameras the guard reads) and :func:`calibration_mismatch`. Split from :mod:`model.closed_loop.runner`, which
re-exports them."""

from __future__ import annotations

import time

import numpy as np

from model.closed_loop.control import LocalPlan, plan_from_prediction
from model.data.samples import target_in_ego
from parksim.rollout import Observation
from parksim.tasks import Scene


# ---------------------------------------------------------------------------------------------- policies
class CameraRig:
    """The car's four cameras for a policy: :meth:`render` (which the loop calls at each tick, timed in
    ``render_s`` [s]) and their ``calibration`` (name -> :class:`model.data.features.CameraModel`).
    ``depth``: whether the views carry depth and semantics too (the guard senses with them, DAgger
    records them); False reads back the RGB alone, the same pixels, cheaper."""

    cameras = True
    #: a standing car's frame is not made twice: its views (:meth:`render`) and, for a
    #: :class:`ModelPolicy`, its prediction (:meth:`ModelPolicy.recall`); False makes both anew at every
    #: tick (the same bits, more time: the benchmark's and the tests' baseline)
    repeat_frames = True

    def __init__(self, scene: Scene, depth: bool = True):
        from model.data.features import CameraModel
        from parksim.render import Renderer

        self.depth = depth
        self.renderer = Renderer(scene)
        self.calibration = {c.name: CameraModel(c.width, c.height, c.K, c.T_base_cam) for c in self.renderer.rig}
        self.render_s: list[float] = []
        self._last_views: tuple | None = None  # (pose, views) of the last render

    def render(self, pose) -> dict:
        """The four camera views at rear-axle ``pose`` (map), timed. The scene is static and a view a
        function of the pose alone, so a pose equal to the last one's (the car standing: at rest in the
        goal, stopped at a cusp) gets the last views again, not rendered twice -- the same pixels,
        bit for bit. Their arrays are read-only: they may be shared by two ticks."""
        t0 = time.perf_counter()
        key = tuple(float(v) for v in pose)
        if self.repeat_frames and self._last_views is not None and self._last_views[0] == key:
            views = self._last_views[1]
        else:
            views = self.renderer.render(pose, self.depth)
            for im in views.values():
                for a in (im.rgb, im.depth, im.semantic):
                    if a is not None:
                        a.flags.writeable = False
            self._last_views = (key, views)
        self.render_s.append(time.perf_counter() - t0)
        return dict(views)

    def close(self) -> None:
        self.renderer.close()


class SensingPolicy(CameraRig):
    """A policy that plans without cameras (the oracle) on a car that has them: for the follower's guard,
    which senses with their depth images. ``plan`` is the wrapped policy's."""

    def __init__(self, policy, scene: Scene):
        super().__init__(scene)
        self.policy, self.name = policy, policy.name

    def plan(self, obs: Observation) -> LocalPlan:
        return self.policy.plan(obs)


class ModelPolicy(CameraRig):
    """A trained planner behind the loop: asks for the cameras (rendered by :meth:`render`, which the
    loop calls) and calls ``Planner.predict``. ``render_s`` / ``infer_s``: wall times [s] per tick."""

    def __init__(self, planner, scene: Scene, depth: bool = True):
        super().__init__(scene, depth)
        self.planner = planner
        self.name = planner.name
        self.goal = scene.goal.as_array()
        self.infer_s: list[float] = []
        self._memo: tuple | None = None  # (frame, prediction) of the last planner call
        self.repeats = 0  # ticks whose prediction was the last one's (:meth:`recall`)

    def frame(self, obs: Observation) -> tuple:
        """The planner's frame of this tick: ``(images, target in base_link, calibration, ego)``, ``ego`` =
        the car's (signed speed [m/s], gear) from the observation (an input of planners trained with
        ``DataConfig.ego_inputs``, the same :func:`model.data.features.ego_features` training used)."""
        images = {n: v.rgb for n, v in obs.cameras.items()}
        veh = obs.state.vehicle
        return images, target_in_ego(self.goal, veh.pose), self.calibration, (float(veh.v), int(veh.gear))

    def recall(self, frame: tuple):
        """The last call's prediction when ``frame`` is that call's frame again -- the same image arrays
        (the standing car's repeated views, :meth:`CameraRig.render`), an equal target and ego -- else
        None. The planner is a deterministic function of its frame, so this is the prediction a new call
        would give, bit for bit (a planner in a batch gives each frame what it gives it alone); the tick
        costs no planner call (and adds no ``infer_s``)."""
        if self._memo is None or not self.repeat_frames:
            return None
        (images, target, cal, ego), pred = self._memo
        same = (cal is frame[2] and ego == frame[3] and np.array_equal(target, frame[1])
                and images.keys() == frame[0].keys() and all(frame[0][n] is images[n] for n in images))
        self.repeats += same
        return pred if same else None

    def remember(self, frame: tuple, pred) -> None:
        """Keep ``pred``, the planner's prediction for ``frame``, for :meth:`recall` (its arrays read-only)."""
        for a in (pred.waypoints, pred.motion, pred.valid, pred.motion_prob):
            if isinstance(a, np.ndarray):
                a.flags.writeable = False
        self._memo = (frame, pred)

    def predict(self, frame: tuple):
        """The planner's prediction for ``frame`` (:meth:`recall`'s when it repeats the last), timed."""
        pred = self.recall(frame)
        if pred is None:
            t1 = time.perf_counter()
            pred = self.planner.predict(*frame)
            self.infer_s.append(time.perf_counter() - t1)
            self.remember(frame, pred)
        return pred

    def plan(self, obs: Observation) -> LocalPlan:
        pred = self.predict(self.frame(obs))
        return plan_from_prediction(pred.waypoints, pred.motion, pred.valid)


def calibration_mismatch(planner, calibration: dict, tol: float = 1e-6) -> bool:
    """True when the checkpoint's stored camera rig differs from the renderer's (the loop uses the
    renderer's, which is how the images are made)."""
    ck = getattr(planner, "calibration", None)
    if not ck:
        return False
    for name, cam in calibration.items():
        c = ck.get(name)
        if c is None or (c.width, c.height) != (cam.width, cam.height) or \
                np.abs(np.asarray(c.K) - cam.K).max() > tol or np.abs(np.asarray(c.T_base_cam) - cam.T_base_cam).max() > tol:
            return True
    return False

