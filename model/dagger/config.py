"""The settings of a ``parksim dagger`` run (:class:`DaggerConfig`, stored as ``RUN/dagger.json``), the
parsers of its ``--probe`` and ``--slots`` flags, and the seeds and slots its tasks are drawn from (the
rounds themselves: :mod:`model.dagger.loop`)."""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass

from model.closed_loop.follower_config import PRESETS, FollowerConfig
from model.closed_loop.follower_config import from_dict as follower_from_dict
from parksim.errors import UserError
from parksim.visual import check_look_name

EVAL_SEED = 100  # the closed-loop evaluation seed: never a DAgger scene seed
SEED_LO, SEED_HI = 1 << 30, 1 << 31  # DAgger scene seeds (the dataset's are 1000 * seed + r)
TRAIN_SLOTS = tuple(str(i) for i in range(16))


def parse_probe(text: str) -> tuple[tuple[str, int], ...]:
    """``"0,5,H3:16"`` -> ((slot, spawn), ...): SLOT or SLOT:SPAWN (spawn 0 by default)."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(H?\d+)(?::(\d+))?", part, flags=re.IGNORECASE)
        if not m:
            raise UserError(f"--probe item {part!r}: write SLOT or SLOT:SPAWN (e.g. 0,5,H3:16)")
        out.append((m.group(1).upper(), int(m.group(2) or 0)))
    if not out:
        raise UserError("--probe needs at least one task")
    return tuple(out)


@dataclass(frozen=True)
class DaggerConfig:
    """The settings of a run (``RUN/dagger.json``). ``beta0`` in [0, 1], ``beta_decay`` in [0, 1]:
    ``beta_r = beta0 * beta_decay ** r``; ``epochs_per_round``: fine-tuning epochs over the union;
    ``max_steps``: stop each fine-tuning after this many optimiser steps (None: every epoch); ``anneal``
    (off by default): each fine-tuning's learning-rate schedule spans the steps it takes, so one stopped by
    ``max_steps`` ends annealed (off: the schedule spans every epoch and such a round stops part-way);
    ``max_time`` [s]: the time limit of a collection rollout and of a probe; ``probe``: (slot, spawn)
    tasks at seed 100; ``driver``: the expert's profile (its labels; ``ClosedLoopConfig.driver``);
    ``follower``: the :class:`~model.closed_loop.follower_config.FollowerConfig` of the collection rollouts
    and the probes (default: the ``dagger`` preset, every rule off, so the states the planner alone
    collides from are labelled; ``parksim dagger --follower default`` collects through the closed loop's
    default follower); ``workers``: collection processes (1: in this process);
    ``slots``: the training slots the collection tasks are drawn from (default all 16; e.g. row 2 only;
    with ``lot`` they must be that lot's target slots); ``lot``: the layout of every rollout and probe, a
    ``--lot`` name (None: the default lot, ``town04_opt``); ``visual``: the look the cameras draw every rollout,
    probe and on-policy episode with, a ``--visual`` name (:data:`parksim.visual.LOOKS`);
    ``lr``: the fine-tunings' peak learning rate (None: the checkpoint's training config's);
    ``onpolicy_repeat``: each on-policy episode counts this many times in a fine-tuning's union (1: once,
    as a dataset episode does; the collections are a few dozen episodes beside the dataset's hundreds, so
    K > 1 weights the states the planner's own driving reaches K times as high); ``moving_labels`` (on by
    default): a moving car's label is the expert driving on from its speed, steer and gear
    (:func:`model.closed_loop.oracle.label_motion`); off: every label from rest (its first waypoint lies
    ~1 cm ahead at any speed, which teaches standing);
    ``committed_labels`` (off by default): label with one expert episode kept while the car stays on it
    (:class:`model.dagger.collect.MixedPolicy`), not a new one from every state;
    ``procs``: fine-tuning processes -- DDP over local CPU processes of one torch thread each, as
    ``parksim train --procs`` (1: in this process; a fine-tuning on P processes averages P batches' gradients a
    step, so it is another training than the one-process one, chosen as part of the run's settings)."""

    rounds: int = 3
    tasks_per_round: int = 16
    beta0: float = 0.5
    beta_decay: float = 0.5
    epochs_per_round: int = 1
    max_steps: int | None = None
    seed: int = 0
    max_time: float = 60.0
    probe: tuple = (("0", 0), ("5", 0), ("H3", 16))
    driver: str = "steady"
    follower: FollowerConfig = PRESETS["dagger"]
    workers: int = 1
    anneal: bool = False
    slots: tuple = TRAIN_SLOTS
    procs: int = 1
    lr: float | None = None
    onpolicy_repeat: int = 1
    moving_labels: bool = True
    committed_labels: bool = False
    lot: str | None = None
    visual: str = "plain"

    def __post_init__(self) -> None:
        if (self.rounds < 1 or self.tasks_per_round < 1 or self.epochs_per_round < 1 or self.workers < 1
                or self.procs < 1):
            raise UserError("--rounds, --tasks-per-round, --epochs-per-round, --workers and --procs must be at "
                            "least 1")
        if not (0.0 <= self.beta0 <= 1.0 and 0.0 <= self.beta_decay <= 1.0):
            raise UserError(f"--beta {self.beta0:g},{self.beta_decay:g}: both must lie in [0, 1]")
        if self.max_steps is not None and self.max_steps < 1:
            raise UserError("--max-steps must be at least 1")
        if not (self.max_time > 0 and math.isfinite(self.max_time)):
            raise UserError("--max-time must be a positive number of seconds")
        if self.seed < 0:
            raise UserError(f"--seed must be non-negative, got {self.seed}")
        if isinstance(self.onpolicy_repeat, bool) or not isinstance(self.onpolicy_repeat, int) \
                or self.onpolicy_repeat < 1:
            raise UserError(f"--onpolicy-repeat must be a whole number of at least 1, got {self.onpolicy_repeat!r}")
        from model.training.cli import check_lr

        check_lr(self.lr)
        check_look_name(self.visual)
        if isinstance(self.follower, dict):  # the to_dict form (a worker's copy, dagger.json)
            object.__setattr__(self, "follower", follower_from_dict(self.follower))
        if not isinstance(self.follower, FollowerConfig):
            raise UserError(f"follower must be a FollowerConfig, got {type(self.follower).__name__}")
        object.__setattr__(self, "probe", tuple((str(s), int(j)) for s, j in self.probe))
        object.__setattr__(self, "slots", tuple(str(s) for s in self.slots))
        allowed = lot_train_slots(self.lot)
        bad = [s for s in self.slots if s not in allowed]
        if not self.slots or bad or len(set(self.slots)) != len(self.slots):
            raise UserError(f"--slots {','.join(self.slots)}: give distinct training slots 0-{len(allowed) - 1}"
                            + (f" ({', '.join(bad)} is not one)" if bad else ""))
        if self.lot is not None:
            from parksim.layouts import lot_config
            from parksim.lot import build_lot

            built = build_lot(lot_config(self.lot))
            for slot, _ in self.probe:
                built.slot_by_label(slot)  # a probe slot the lot lacks is a UserError

    def loop_config(self):
        """The :class:`model.closed_loop.runner.ClosedLoopConfig` of the collection rollouts and the probes."""
        from model.closed_loop.runner import ClosedLoopConfig

        return ClosedLoopConfig(follower=self.follower, max_time=self.max_time, driver=self.driver,
                                compare_expert=False, lot=self.lot, visual=self.visual)

    def beta(self, r: int) -> float:
        return float(self.beta0 * self.beta_decay ** r)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["probe"] = [list(p) for p in self.probe]
        d["slots"] = list(self.slots)
        d["follower"] = self.follower.to_dict()
        if self.lot is None:
            del d["lot"]  # the default lot: the settings of runs without the option
        if self.visual == "plain":
            del d["visual"]  # the default look, likewise
        return d


def lot_train_slots(lot: str | None) -> tuple[str, ...]:
    """The target slots' labels of the lot named by ``lot`` (None: the default lot's, 0-15)."""
    if lot is None:
        return TRAIN_SLOTS
    from model.closed_loop.runner import slot_sets

    return slot_sets(lot)["train"]


def parse_slots(text: str) -> tuple[str, ...]:
    """``"8-15"``, ``"0,3,5-7"`` -> training slot labels ("8", ..., "15"), in order, each once."""
    out: list[str] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or int(m.group(2) or m.group(1)) < int(m.group(1)):
            raise UserError(f"--slots item {part.strip()!r}: write K or K-L with training slots 0-15 (e.g. 8-15)")
        for k in range(int(m.group(1)), int(m.group(2) or m.group(1)) + 1):
            if str(k) not in out:
                out.append(str(k))
    return tuple(out)
