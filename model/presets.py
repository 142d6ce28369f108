"""The named configurations of the planners (presets and variants; the config types: :mod:`model.configs`).

A named configuration is ``PRESET`` or ``PRESET/VARIANT``:

* presets — ``paper`` (the paper's sizes, for a GPU), ``cpu`` (trains a useful model on 2 cores in about
  an hour, infers in <= 50 ms per frame on one core) and ``tiny`` (for tests; a training step in well under
  a second);
* variants — ``sunnyparking`` (the default), ``parking_e2e``, ``transfuser``, the paper's ablation sets
  ``set1`` .. ``set8`` (Table "Ablation Study"; ``set1`` is the ParkingE2E-style planner and ``set7``
  SunnyParking, so they are the same configurations under another name) and ``closed_loop``: SunnyParking
  with every closed-loop option on (standstill samples, ego speed and gear inputs, near-weighted loss,
  near-goal target noise; see :data:`CLOSED_LOOP_OPTIONS`), ``closed_loop_nopause``: the same with the
  targets' pauses dropped (``DataConfig.drop_pauses``), and ``closed_loop_exact``: that with the target
  noise below the success tolerance everywhere (:data:`EXACT_TARGET_NOISE`), not only near the goal, so
  the planner learns to reach the target it is given; ``closed_loop_mirror`` / ``closed_loop_reflect``: that
  mirrored half the time / every left target planned as its reflection, and ``closed_loop_goal``: the
  reflect variant with the trajectory tokens in the target's frame (``ModelConfig.output_frame``), and
  ``closed_loop_speeddrop``: the reflect variant with moving samples shown at speed 0
  (``DataConfig.speed_dropout``). Every
  option is off by default, which is the
  paper-faithful configuration every other variant keeps.

``get_config("cpu/transfuser")`` returns an :class:`ExperimentConfig`; ``ExperimentConfig.to_dict`` /
``from_dict`` round-trip through JSON (checkpoints store the dict). Lengths are metres and angles radians.
"""

from __future__ import annotations

import math
from dataclasses import replace

from model.configs import (
    MODELS,
    PRESETS,
    BEVConfig,
    DataConfig,
    ExperimentConfig,
    ModelConfig,
    TokenConfig,
    TrainConfig,
)


def _preset(name: str) -> ExperimentConfig:
    if name == "paper":
        return ExperimentConfig(
            name="paper", preset="paper",
            data=DataConfig(image_width=256, image_height=192, feature_stride=8),
            bev=BEVConfig(x_range=10.0, y_range=10.0, size=200, down=8),
            model=ModelConfig(stem_channels=32, enc_channels=(32, 64, 128, 256), enc_blocks=(2, 2, 2, 2),
                              img_channels=64, bev_channels=256, d_model=256, n_heads=4, ff_mult=4, fusion_layers=2,
                              traj_layers=4, motion_fuse_layers=1, motion_layers=2),
            train=TrainConfig(epochs=30, batch_size=24, amp=True, num_workers=8, val_samples=4096),
        )
    if name == "cpu":
        return ExperimentConfig(
            name="cpu", preset="cpu",
            data=DataConfig(image_width=128, image_height=96, feature_stride=8, frame_stride=2),
            bev=BEVConfig(x_range=10.0, y_range=10.0, size=32, down=2),
            model=ModelConfig(enc_channels=(24, 48, 64), enc_blocks=(1, 1, 1), img_channels=32,
                              bev_channels=64, d_model=96, n_heads=4, ff_mult=2, fusion_layers=1,
                              traj_layers=2, motion_fuse_layers=1, motion_layers=1),
            train=TrainConfig(epochs=5, batch_size=16, lr=4e-4, amp=False, num_workers=1, val_samples=1024),
        )
    if name == "tiny":
        return ExperimentConfig(
            name="tiny", preset="tiny",
            data=DataConfig(image_width=32, image_height=24, feature_stride=8, depth_step=1.0),
            bev=BEVConfig(x_range=10.0, y_range=10.0, size=8, down=2),
            tokens=TokenConfig(n_bins=1200),
            model=ModelConfig(enc_channels=(8, 16), enc_blocks=(1, 1), img_channels=8, bev_channels=16,
                              d_model=32, n_heads=2, ff_mult=2, fusion_layers=1, traj_layers=1,
                              motion_fuse_layers=1, motion_layers=1, heatmap_sigma=1.0, gru_hidden=16,
                              dropout=0.0),
            train=TrainConfig(epochs=1, batch_size=2, amp=False, num_workers=0, val_samples=8,
                              warmup_frac=0.0),
        )
    raise ValueError(f"unknown preset {name!r}")


# the paper's ablation table: (target encoding, heading + motion branch, scheduled sampling)
ABLATION_SETS = {
    "set1": ("bev", False, False),
    "set2": ("bev", False, True),
    "set3": ("bev", True, False),
    "set4": ("bev", True, True),
    "set5": ("fourier", False, False),
    "set6": ("fourier", False, True),
    "set7": ("fourier", True, False),
    "set8": ("fourier", True, True),
}
VARIANT_ALIASES = {"parking_e2e": "set1", "sunnyparking": "set7"}
# the closed-loop options of the ``closed_loop`` variant (section: field -> value); 10 waypoints = 2 s at 5 Hz,
# 3 standstill frames = the 0.6 s park hold the recorder keeps after the stop
CLOSED_LOOP_OPTIONS = {
    "data": {"standstill_samples": 3, "ego_inputs": True, "goal_noise_radius": 1.0, "goal_noise_xy": 0.05,
             "goal_noise_yaw": math.radians(0.5)},
    "loss": {"near_halflife": 10.0},
}
# closed_loop_exact: the near-goal noise everywhere. With the paper's +-0.3 m / +-2 deg the planner learns to
# reach the slot it sees, not the target it is given (docs/results.md)
EXACT_TARGET_NOISE = {"target_noise_xy": CLOSED_LOOP_OPTIONS["data"]["goal_noise_xy"],
                      "target_noise_yaw": CLOSED_LOOP_OPTIONS["data"]["goal_noise_yaw"]}
# closed_loop_mirror: closed_loop_exact with half the training samples reflected left-right (model.data.mirror):
# a planner trained without it parks only into the row on the car's right (docs/results.md)
MIRROR_PROB = 0.5
# closed_loop_reflect: closed_loop_exact planning every left target as its reflection (DataConfig.reflect_left):
# planners park into the row on the car's right only, mirror augmentation or not (docs/results.md)
# closed_loop_goal: closed_loop_reflect with the trajectory tokens in the target's frame (ModelConfig.output_frame):
# the plans of a planner with base_link tokens end off the target it is given (docs/results.md)
# closed_loop_blend: closed_loop_reflect with waypoint i's tokens in a frame (i + 1) / Q of the way from the car
# to the target: the target frame's end without its coarse near waypoints (docs/results.md)
# closed_loop_speeddrop: closed_loop_reflect with moving samples shown standing (DataConfig.speed_dropout): in the
# expert's episodes a car standing away from the goal turns around next (docs/results.md)
SPEED_DROPOUT = 0.3
VARIANTS = MODELS + tuple(ABLATION_SETS) + ("closed_loop", "closed_loop_nopause", "closed_loop_exact",
                                            "closed_loop_mirror", "closed_loop_reflect", "closed_loop_goal",
                                            "closed_loop_blend", "closed_loop_speeddrop")


def _variant(cfg: ExperimentConfig, variant: str) -> ExperimentConfig:
    if variant == "closed_loop_speeddrop":  # closed_loop_reflect, moving samples shown standing
        cfg = _variant(cfg, "closed_loop_reflect")
        return replace(cfg, variant=variant, data=replace(cfg.data, speed_dropout=SPEED_DROPOUT))
    if variant in ("closed_loop_goal", "closed_loop_blend"):  # closed_loop_reflect, tokens in another frame
        cfg = _variant(cfg, "closed_loop_reflect")
        frame = "target" if variant == "closed_loop_goal" else "blend"
        return replace(cfg, variant=variant, model=replace(cfg.model, output_frame=frame))
    if variant == "closed_loop_reflect":  # closed_loop_exact, left-right equivariant by construction
        cfg = _variant(cfg, "closed_loop_exact")
        return replace(cfg, variant=variant, data=replace(cfg.data, reflect_left=True))
    if variant == "closed_loop_mirror":  # closed_loop_exact with left-right mirror augmentation
        cfg = _variant(cfg, "closed_loop_exact")
        return replace(cfg, variant=variant, data=replace(cfg.data, mirror_prob=MIRROR_PROB))
    if variant == "closed_loop_exact":  # closed_loop_nopause with the target noise below the tolerance
        cfg = _variant(cfg, "closed_loop_nopause")
        return replace(cfg, variant=variant, data=replace(cfg.data, **EXACT_TARGET_NOISE))
    if variant == "closed_loop_nopause":  # closed_loop with the targets' pauses dropped
        cfg = _variant(cfg, "closed_loop")
        return replace(cfg, variant=variant, data=replace(cfg.data, drop_pauses=True))
    if variant == "closed_loop":
        cfg = _variant(cfg, "sunnyparking")
        return replace(cfg, variant=variant, data=replace(cfg.data, **CLOSED_LOOP_OPTIONS["data"]),
                       loss=replace(cfg.loss, **CLOSED_LOOP_OPTIONS["loss"]))
    if variant == "transfuser":
        model = replace(cfg.model, kind="transfuser", target_encoding="fourier", predict_heading=False,
                        motion_branch=False)
        return replace(cfg, variant=variant, model=model, loss=replace(cfg.loss, token_ce=0.0, motion_ce=0.0,
                                                                       smooth=0.0))
    enc, ext, ss = ABLATION_SETS[VARIANT_ALIASES.get(variant, variant)]
    model = replace(cfg.model, kind="yukui", target_encoding=enc, predict_heading=ext, motion_branch=ext)
    loss = cfg.loss if ext else replace(cfg.loss, motion_ce=0.0, smooth=0.0)
    return replace(cfg, variant=variant, model=model, loss=loss, train=replace(cfg.train, scheduled_sampling=ss))


def config_names() -> list[str]:
    return [p if v == "sunnyparking" else f"{p}/{v}" for p in PRESETS for v in VARIANTS]


def get_config(name: str) -> ExperimentConfig:
    """The configuration named ``PRESET`` or ``PRESET/VARIANT`` (ValueError with the known names otherwise)."""
    preset, _, variant = name.partition("/")
    variant = variant or "sunnyparking"
    if preset not in PRESETS or variant not in VARIANTS:
        raise ValueError(f"unknown config {name!r}; known: PRESET[/VARIANT] with PRESET in {', '.join(PRESETS)} "
                         f"and VARIANT in {', '.join(VARIANTS)}")
    cfg = _variant(_preset(preset), variant)
    return replace(cfg, name=name)


def with_overrides(cfg: ExperimentConfig, epochs: int | None = None, batch_size: int | None = None,
                   num_workers: int | None = None, seed: int | None = None,
                   lr: float | None = None, channels_last: bool | None = None) -> ExperimentConfig:
    """A copy with training overrides from the command line. ``lr`` is the schedule's peak learning rate
    (a fine-tuning's is usually a fraction of the training's); the schedule's floor ``min_lr`` is lowered to
    it when it lay above."""
    t = cfg.train
    t = replace(t, **{k: v for k, v in dict(epochs=epochs, batch_size=batch_size, num_workers=num_workers,
                                            seed=seed, channels_last=channels_last).items() if v is not None})
    if lr is not None:
        t = replace(t, lr=lr, min_lr=min(t.min_lr, lr))
    return replace(cfg, train=t)
