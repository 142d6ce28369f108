"""Typed, frozen configuration of the model, its data and its training: :class:`DataConfig`,
:class:`BEVConfig`, :class:`TokenConfig`, :class:`ModelConfig`, :class:`LossConfig`, :class:`TrainConfig` and
:class:`ExperimentConfig` (checked in ``__post_init__``; ``to_dict`` / ``from_dict`` round-trip through JSON,
and checkpoints store the dict). Lengths are metres and angles radians. The named configurations (presets
and variants, ``get_config``) live in :mod:`model.presets`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields

CAMERAS = ("front", "left", "right", "rear")
PRESETS = ("paper", "cpu", "tiny")
MODELS = ("sunnyparking", "parking_e2e", "transfuser")


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@dataclass(frozen=True)
class DataConfig:
    """Sample building and preprocessing.

    Images are resized from the recorded 400 x 300 to ``image_width`` x ``image_height``; the image
    encoder's feature map has stride ``feature_stride``; rendered depth is min-pooled onto that feature
    grid and binned into ``[depth_min, depth_max)`` in ``depth_step`` bins (0.5-12.5 m by 0.25 m = 48
    bins, as E2E Parking). Every ``frame_stride``-th frame of an episode's valid slice is a sample;
    ``horizon`` = Q future waypoints (5 Hz -> 6 s). Target noise is uniform, half-widths given.

    Closed-loop options (off by default, the paper's sample building; a stored config without them loads
    with them off):

    * ``standstill_samples`` K: 0 — waypoints past the valid slice's end are padding (``valid`` False).
      K > 0 — they are valid copies of the final pose with motion 0 (the paper's ``min(j + b, N_i)``
      target, which teaches stopping there), and the slice's last frame plus up to K - 1 recorded frames of
      the final standstill after it are samples too (all their waypoints are the final pose).
    * ``ego_inputs``: the ego speed [m/s, signed] and gear (D / R indicators) are a model input
      (``model.data.features.ego_features``), as E2E Parking feeds the speed.
    * ``goal_noise_radius`` [m]: 0 — off. > 0 — when the target lies closer than this to the ego rear axle,
      its noise half-widths are ``goal_noise_xy`` [m] / ``goal_noise_yaw`` [rad] instead (below the success
      tolerance, 0.25 m / 2.5 deg, so the noise never moves the target out of the goal).
    * ``drop_pauses``: the waypoints where the car stands inside the future (a shift pause, a standing
      start) are dropped and the later ones moved up (``model.data.samples.without_pauses``): the target
      traces the path, and "stand" is taught only by the final standstill. Labels only; the cache is shared.
    * ``mirror_prob`` p: a training sample is its left-right reflection with probability p (augmentation;
      :mod:`model.data.mirror`).
    * ``reflect_left``: the planner is made left-right equivariant by construction -- every sample whose
      target lies on the car's left (y > 0 in ``base_link``, the target as input, after its noise) is
      reflected, in training, in evaluation and at inference (:meth:`model.predict.Planner.predict_frames`
      reflects the frame, plans, and reflects the plan back), so the network only ever plans into a slot on
      its right. Needs a mirror-symmetric rig, as ``mirror_prob``.
    * ``speed_dropout`` p (with ``ego_inputs``): a training sample of a moving car (speed magnitude above
      :data:`parksim.vehicle.MOTION_THRESHOLD`) is shown speed 0 with probability p, its gear and label
      kept. In the expert's episodes a car stands only at a cusp or in the goal -- 98 % of its standing
      frames away from the goal turn around next -- so a planner fed its speed learns "stopped, so turn
      back", and rocks wherever the follower stops it short (docs/results.md); this shows it
      standing states that drive on. Inputs only; the cache is shared.
    """

    image_width: int = 128
    image_height: int = 96
    feature_stride: int = 8
    depth_min: float = 0.5
    depth_max: float = 12.5
    depth_step: float = 0.25
    frame_stride: int = 1
    horizon: int = 30
    target_noise_xy: float = 0.3
    target_noise_yaw: float = math.radians(2.0)
    cameras: tuple[str, ...] = CAMERAS
    standstill_samples: int = 0
    ego_inputs: bool = False
    goal_noise_radius: float = 0.0
    goal_noise_xy: float = 0.05
    goal_noise_yaw: float = math.radians(0.5)
    drop_pauses: bool = False
    mirror_prob: float = 0.0
    reflect_left: bool = False
    speed_dropout: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "cameras", tuple(self.cameras))
        _check(isinstance(self.standstill_samples, int) and self.standstill_samples >= 0,
               "standstill_samples must be an int >= 0")
        _check(isinstance(self.ego_inputs, bool), "ego_inputs must be a bool")
        _check(isinstance(self.drop_pauses, bool), "drop_pauses must be a bool")
        _check(0.0 <= self.mirror_prob <= 1.0, "mirror_prob must be in [0, 1]")
        _check(isinstance(self.reflect_left, bool), "reflect_left must be a bool")
        _check(0.0 <= self.speed_dropout <= 1.0, "speed_dropout must be in [0, 1]")
        _check(self.speed_dropout == 0.0 or self.ego_inputs, "speed_dropout needs ego_inputs (the speed input)")
        _check(not (self.reflect_left and self.mirror_prob > 0),
               "reflect_left and mirror_prob exclude each other (reflect_left decides every reflection)")
        _check(self.goal_noise_radius >= 0 and self.goal_noise_xy >= 0 and self.goal_noise_yaw >= 0,
               "goal noise radius and half-widths must be >= 0")
        _check(self.image_width % self.feature_stride == 0 and self.image_height % self.feature_stride == 0,
               "image size must be a multiple of feature_stride")
        _check(self.feature_stride in (4, 8, 16), "feature_stride must be 4, 8 or 16")
        _check(0 < self.depth_min < self.depth_max and self.depth_step > 0, "bad depth bins")
        n = (self.depth_max - self.depth_min) / self.depth_step
        _check(abs(n - round(n)) < 1e-6, "depth range must be a whole number of depth_step bins")
        _check(self.frame_stride >= 1 and self.horizon >= 2, "frame_stride >= 1 and horizon >= 2")
        _check(self.target_noise_xy >= 0 and self.target_noise_yaw >= 0, "target noise must be >= 0")
        _check(len(self.cameras) >= 1 and len(set(self.cameras)) == len(self.cameras), "bad camera list")

    @property
    def n_depth_bins(self) -> int:
        return int(round((self.depth_max - self.depth_min) / self.depth_step))

    @property
    def feature_hw(self) -> tuple[int, int]:
        """(h, w) of the image feature map = image size / feature_stride."""
        return self.image_height // self.feature_stride, self.image_width // self.feature_stride

    def cache_dict(self) -> dict:
        """The fields that change what the preprocessing cache holds (its key)."""
        return {k: getattr(self, k) for k in ("image_width", "image_height", "feature_stride", "depth_min",
                                              "depth_max", "depth_step", "frame_stride")} | {
            "cameras": list(self.cameras)} | ({"standstill_samples": self.standstill_samples}
                                              if self.standstill_samples else {}) | (
            {"ego_inputs": True} if self.ego_inputs else {})  # off: not in the key (the cache is shared)


@dataclass(frozen=True)
class BEVConfig:
    """The BEV grid in ``base_link``: x in [-x_range, x_range] (rows, row 0 at +x), y likewise (columns,
    column 0 at +y), ``size`` x ``size`` cells; frustum points outside [z_min, z_max] are dropped.
    ``down`` = the BEV encoder's total downsampling (a power of 2) before fusion."""

    x_range: float = 10.0
    y_range: float = 10.0
    size: int = 32
    z_min: float = -1.0
    z_max: float = 4.0
    down: int = 2

    def __post_init__(self):
        _check(self.x_range > 0 and self.y_range > 0 and self.size >= 4, "bad BEV extent")
        _check(self.z_min < self.z_max, "bad BEV z range")
        _check(self.down >= 1 and self.down & (self.down - 1) == 0 and self.size % self.down == 0,
               "BEV down must be a power of 2 dividing size")

    @property
    def res_x(self) -> float:
        return 2 * self.x_range / self.size

    @property
    def res_y(self) -> float:
        return 2 * self.y_range / self.size

    @property
    def tokens_hw(self) -> tuple[int, int]:
        return self.size // self.down, self.size // self.down


@dataclass(frozen=True)
class TokenConfig:
    """Waypoint serialization: a value v in [-R, R] -> round((v + R) / 2R * (n_bins - 1)); BOS, EOS, PAD
    are n_bins, n_bins + 1, n_bins + 2 (ParkingE2E: 1200, 1201, 1202)."""

    n_bins: int = 1200
    range_xy: float = 12.0
    range_yaw: float = math.pi
    n_motion: int = 100  # N_v: a forward probability p is serialized as floor(p * N_v)

    def __post_init__(self):
        _check(self.n_bins >= 8 and self.range_xy > 0 and 0 < self.range_yaw <= math.pi and self.n_motion >= 1,
               "bad token config")

    @property
    def bos(self) -> int:
        return self.n_bins

    @property
    def eos(self) -> int:
        return self.n_bins + 1

    @property
    def pad(self) -> int:
        return self.n_bins + 2

    @property
    def vocab(self) -> int:
        return self.n_bins + 3


OUTPUT_FRAMES = ("base_link", "target", "blend")


@dataclass(frozen=True)
class ModelConfig:
    """Network shape. ``kind``: ``yukui`` (SunnyParking / ParkingE2E-style token planners) or
    ``transfuser`` (GRU waypoint decoder). ``decode``: how a token planner turns each step's distribution
    into a waypoint — ``argmax`` (the most likely bin) or ``mean`` (the expected value over the value bins,
    re-serialized as the next step's input). ``target_encoding``: ``fourier`` (Fourier features + cross-domain
    fusion) or ``bev`` (a Gaussian target heatmap added to the BEV features). ``predict_heading``: the
    trajectory branch serializes (x, y, theta) instead of (x, y); ``motion_branch``: the YUKUI motion branch.
    ``output_frame``: the frame the trajectory branch's tokens are in -- ``base_link`` (the paper's: the car's
    frame at the frame's time) or ``target`` (the target slot pose it is given, ``batch["target"]``: the
    decoder plans the waypoints relative to the goal, so the final rest is near (0, 0, 0) whatever the goal's
    place, and the predictions are turned back into ``base_link`` with the same target; the paper's planner
    copies the goal's coordinates from their Fourier features into its tokens), or ``blend`` (waypoint i in a
    frame (i + 1) / Q of the way from the car to the target, :func:`model.nets.yukui.token_frames`: the near
    waypoints almost in ``base_link``, the last one in the target's frame)."""

    kind: str = "yukui"
    target_encoding: str = "fourier"
    predict_heading: bool = True
    motion_branch: bool = True
    stem_channels: int = 16
    enc_channels: tuple[int, ...] = (24, 48, 64)
    enc_blocks: tuple[int, ...] = (1, 1, 1)
    img_channels: int = 32
    bev_channels: int = 64
    d_model: int = 96
    n_heads: int = 4
    ff_mult: int = 2
    fusion_layers: int = 1
    traj_layers: int = 2
    motion_fuse_layers: int = 1
    motion_layers: int = 1
    fourier_L: int = 12
    heatmap_sigma: float = 0.5
    gru_hidden: int = 64
    dropout: float = 0.1
    decode: str = "mean"
    output_frame: str = "base_link"

    def __post_init__(self):
        object.__setattr__(self, "enc_channels", tuple(self.enc_channels))
        object.__setattr__(self, "enc_blocks", tuple(self.enc_blocks))
        _check(self.kind in ("yukui", "transfuser"), f"unknown model kind {self.kind!r}")
        _check(self.target_encoding in ("fourier", "bev"), f"unknown target encoding {self.target_encoding!r}")
        _check(len(self.enc_channels) == len(self.enc_blocks) >= 2, "enc_channels and enc_blocks must match")
        _check(self.d_model % self.n_heads == 0, "d_model must be divisible by n_heads")
        _check(min(self.traj_layers, self.fusion_layers) >= 1 and self.fourier_L >= 1, "bad layer counts")
        _check(not (self.motion_branch and self.kind != "yukui"), "the motion branch belongs to the yukui planner")
        _check(0 <= self.dropout < 1 and self.heatmap_sigma > 0, "bad dropout / heatmap sigma")
        _check(self.decode in ("argmax", "mean"), f"unknown decode {self.decode!r} (argmax or mean)")
        _check(self.output_frame in OUTPUT_FRAMES, f"unknown output frame {self.output_frame!r} "
                                                   f"({' or '.join(OUTPUT_FRAMES)})")
        _check(self.output_frame == "base_link" or self.kind == "yukui", "only a token planner plans in the target frame")


@dataclass(frozen=True)
class LossConfig:
    """Weights. ``token_ce``: cross-entropy of the waypoint tokens (against a Gaussian of ``token_sigma``
    bins around the true bin when > 0, one-hot otherwise); ``waypoint``: MSE (m^2, rad^2) of the
    expected value of each token distribution (the paper's L_waypoints; L1 for the GRU planner);
    ``motion_ce`` and ``smooth`` (the GT-aware smoothness, off within ``smooth_window`` waypoints of a
    true shift point); ``depth``: cross-entropy of the depth bins.

    ``near_halflife`` [waypoints] (closed-loop option): 0 — every waypoint weighs the same (the paper).
    > 0 — the token CE and the waypoint term weigh waypoint b (1-based) by 2^(-(b - 1) / near_halflife),
    normalised over the valid ones (``model.training.losses.near_weights``), towards the near future the
    closed loop executes."""

    token_ce: float = 1.0
    token_sigma: float = 4.0
    waypoint: float = 1.0
    motion_ce: float = 1.0
    smooth: float = 0.2
    smooth_window: int = 2
    depth: float = 0.2
    near_halflife: float = 0.0

    def __post_init__(self):
        _check(self.near_halflife >= 0, "near_halflife must be >= 0")
        _check(min(self.token_ce, self.waypoint, self.motion_ce, self.smooth, self.depth) >= 0, "weights >= 0")
        _check(self.smooth_window >= 0 and self.token_sigma >= 0, "smooth_window and token_sigma must be >= 0")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (the paper's: Adam 2e-4, cosine with warm-up to 1e-6, clip 0.5, FP16, 30 epochs,
    batch 24). Scheduled sampling, when on, lowers the teacher-forcing probability linearly from 1 at
    ``ss_start`` to 0 at ``ss_end``, both fractions of training (the paper: epochs 5 and 25 of 30).
    ``channels_last``: the network's 4-D weights, and so its convolutions' activations, in channels-last (NHWC)
    memory format while training -- about 10 % more samples per CPU-second for the ``cpu`` preset on a CPU
    (``bench/bench_train.py``, docs/model.md); deterministic per seed as NCHW, but other bits than NCHW, so
    it is off by default and a stored config without it trains as before."""

    epochs: int = 30
    batch_size: int = 24
    lr: float = 2e-4
    min_lr: float = 1e-6
    warmup_frac: float = 0.03
    grad_clip: float = 0.5
    amp: bool = True
    scheduled_sampling: bool = False
    ss_start: float = 5 / 30
    ss_end: float = 25 / 30
    num_workers: int = 4
    seed: int = 0
    val_samples: int = 2048
    ckpt_every_s: float = 600.0
    channels_last: bool = False

    def __post_init__(self):
        _check(self.epochs >= 1 and self.batch_size >= 1, "epochs and batch_size must be >= 1")
        _check(0 < self.min_lr <= self.lr, "need 0 < min_lr <= lr")
        _check(0 <= self.warmup_frac < 1 and self.grad_clip > 0, "bad warm-up / clip")
        _check(0 <= self.ss_start < self.ss_end <= 1, "need 0 <= ss_start < ss_end <= 1")
        _check(self.num_workers >= 0 and self.val_samples >= 0, "bad workers / val_samples")
        _check(isinstance(self.channels_last, bool), "channels_last must be a bool")


@dataclass(frozen=True)
class ExperimentConfig:
    name: str = "cpu"
    preset: str = "cpu"
    variant: str = "sunnyparking"
    data: DataConfig = field(default_factory=DataConfig)
    bev: BEVConfig = field(default_factory=BEVConfig)
    tokens: TokenConfig = field(default_factory=TokenConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self):
        _check(self.preset in PRESETS, f"unknown preset {self.preset!r}")
        reach = math.hypot(self.bev.x_range, self.bev.y_range)
        _check(self.data.depth_max <= 2 * reach, "depth range far beyond the BEV grid")
        _check(self.model.heatmap_sigma >= 0.25 * self.bev.res_x or self.model.target_encoding != "bev",
               "heatmap_sigma is much finer than the BEV cell")

    @property
    def model_name(self) -> str:
        """sunnyparking / parking_e2e / transfuser, or the ablation set's name."""
        return self.variant

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> ExperimentConfig:
        subs = {"data": DataConfig, "bev": BEVConfig, "tokens": TokenConfig, "model": ModelConfig,
                "loss": LossConfig, "train": TrainConfig}
        kwargs = {}
        for f in fields(cls):
            if f.name not in d:
                continue
            v = d[f.name]
            if f.name in subs:
                known = {g.name for g in fields(subs[f.name])}
                unknown = set(v) - known
                _check(not unknown, f"unknown {f.name} config keys: {sorted(unknown)}")
                v = subs[f.name](**v)
            kwargs[f.name] = v
        return cls(**kwargs)
