"""The follower's configuration: one frozen :class:`FollowerConfig`, its named presets and its overrides.

The follower turns a planner's plan into throttle, brake, steering and gear (:mod:`model.closed_loop.follower`).
It is a pipeline of layers, each with its own settings here:

====================  ===============================================  =========================================
layer                 what it does                                     settings
====================  ===============================================  =========================================
plan rule             ``goal_rest``: a rest near the goal onto it      :class:`~.goal_rest.GoalRestParams`
path                  the current direction run, cusp rule, timing     :class:`~.control.PathParams`
segment rules         ``unstick``, ``goal_hold``                       :class:`UnstickParams`,
                                                                       :class:`~.goal_rest.GoalHoldParams`
tracker               steering law, speed profile, stop-and-shift      :class:`~.control.TrackerParams`
safety layer          ``guard`` (depth cameras), ``retrace`` recovery  :class:`~.guard.GuardParams`,
                                                                       :class:`~.retrace.RetraceParams`
====================  ===============================================  =========================================

Presets (:data:`PRESETS`): ``default`` (every layer on: what ``parksim closed-loop`` drives with),
``basic`` (planner -> path -> tracker, every rule off: the planner alone), ``expert`` (what the Hybrid A*
expert drives with: its own paths, every rule off) and ``dagger`` (what a ``parksim dagger`` collection
drives with: every rule off, so the planner's own collisions are labelled). Overrides are
``KEY=VALUE`` strings (:func:`parse_override`): ``guard=off`` (a layer on or off), ``guard.margin=0.15``
(one setting), ``tracker.profile=precise``, ``policy_hz=2.5``; or a JSON / TOML file with the same keys
(:func:`load_follower_file`). A combination in which a layer would do nothing is refused with a
:class:`~parksim.errors.UserError` naming it: ``goal_hold`` needs ``goal_rest`` (it holds the runs the goal
rest bent), ``retrace`` needs ``guard`` (it is the guard's recovery).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from model.closed_loop.control import PathParams, TrackerParams, tracking_profile
from model.closed_loop.goal_rest import GoalHoldParams, GoalRestParams
from model.closed_loop.guard import GuardParams
from model.closed_loop.retrace import RetraceParams
from parksim.errors import UserError


@dataclass(frozen=True)
class UnstickParams:
    """``unstick``: a standing car whose plan leaves it nothing to drive drives the part of a run that steps
    against its motion label the way it steps (:func:`model.closed_loop.control.segment_path`'s
    ``relabel``)."""

    enabled: bool = True


RULES = ("goal_rest", "unstick", "goal_hold", "guard", "retrace")  # the layers that can be on or off
SECTIONS = ("path", "tracker", *RULES)


@dataclass(frozen=True)
class FollowerConfig:
    """Every setting of the follower. ``name``: the preset it was made from; ``overrides``: the
    ``KEY=VALUE`` changes applied to it, in order (both recorded in every result); ``policy_hz``: planner
    calls per simulated second (the follower follows a plan until the next call; it must divide the
    physics rate); one parameter dataclass per layer (see the module docstring)."""

    name: str = "default"
    overrides: tuple[str, ...] = ()
    policy_hz: float = 5.0
    path: PathParams = field(default_factory=PathParams)
    tracker: TrackerParams = field(default_factory=TrackerParams)
    goal_rest: GoalRestParams = field(default_factory=GoalRestParams)
    unstick: UnstickParams = field(default_factory=UnstickParams)
    goal_hold: GoalHoldParams = field(default_factory=GoalHoldParams)
    guard: GuardParams = field(default_factory=GuardParams)
    retrace: RetraceParams = field(default_factory=RetraceParams)

    def __post_init__(self) -> None:
        object.__setattr__(self, "overrides", tuple(self.overrides))
        if not (_number(self.policy_hz) and self.policy_hz > 0):
            raise UserError(f"follower: policy_hz must be a positive number of Hz, got {self.policy_hz!r}")
        for sec in SECTIONS:
            _check_section(sec, getattr(self, sec))
        tracking_profile(self.tracker.profile)  # an unknown profile is a UserError naming the choices
        if self.path.savgol_window < 3 or self.path.savgol_window % 2 == 0:
            raise UserError(f"follower: path.savgol_window must be an odd whole number >= 3, got "
                            f"{self.path.savgol_window}")
        for key in ("guard.stride", "guard.memory", "goal_hold.after", "retrace.after", "retrace.trail",
                    "path.rest_steps"):
            sec, name = key.split(".")
            if getattr(getattr(self, sec), name) < 1:
                raise UserError(f"follower: {key} must be at least 1, got {getattr(getattr(self, sec), name)}")
        if self.guard.z_max <= self.guard.z_min:
            raise UserError("follower: guard.z_max must lie above guard.z_min")
        if self.goal_hold.enabled and not self.goal_rest.enabled:
            raise UserError("follower: goal_hold holds the runs goal_rest bends onto the goal, so with goal_rest "
                            "off it would do nothing: set goal_hold=off too, or goal_rest=on")
        if self.retrace.enabled and not self.guard.enabled:
            raise UserError("follower: retrace is the guard's recovery, so with guard off it would do nothing: "
                            "set retrace=off too, or guard=on")

    # ------------------------------------------------------------------ presets and overrides
    @classmethod
    def preset(cls, name: str) -> FollowerConfig:
        """The named preset (:data:`PRESETS`); an unknown name is a UserError naming the choices."""
        if name not in PRESETS:
            raise UserError(f"unknown follower {name!r}: use one of {', '.join(PRESETS)}, or a .json / .toml file")
        return PRESETS[name]

    @classmethod
    def resolve(cls, name: str = "default", overrides=()) -> FollowerConfig:
        """A preset name or a JSON / TOML file (:func:`load_follower_file`), then ``overrides`` (``KEY=VALUE``
        strings, applied in order): the config a command line asks for."""
        if str(name).endswith((".json", ".toml")):
            cfg = load_follower_file(name)
        else:
            cfg = cls.preset(str(name))
        return cfg.with_overrides(overrides)

    def with_overrides(self, overrides) -> FollowerConfig:
        """This config with ``overrides`` (``KEY=VALUE`` strings, see :func:`parse_override`) applied in order;
        the combination is checked once all are applied."""
        overrides = tuple(overrides)
        if not overrides:
            return self
        values = asdict(self)
        for text in overrides:
            key, value = parse_override(text)
            _assign(values, key, value)
        values["overrides"] = (*self.overrides, *overrides)
        return from_dict(values)

    def without_rules(self, name: str) -> FollowerConfig:
        """The same path, tracker and rate, every rule off, named ``name``."""
        off = {sec: replace(getattr(self, sec), enabled=False) for sec in RULES}
        return replace(self, name=name, **off)

    def for_expert(self, driver: str) -> FollowerConfig:
        """What the expert drives with on the same loop (the ``expert`` preset's rules, this config's path,
        tracker settings and rate): its own paths around the lot's cars to the goal, tracked with its
        ``driver`` profile."""
        return replace(self.without_rules("expert"), tracker=replace(self.tracker, profile=driver))

    def to_dict(self) -> dict:
        """The resolved config as plain JSON data (what every result records)."""
        d = asdict(self)
        d["overrides"] = list(self.overrides)
        return d

    def describe(self) -> str:
        """One line: the preset, its overrides and which rules are on."""
        on = [r for r in RULES if getattr(self, r).enabled]
        extra = f" {' '.join(self.overrides)}" if self.overrides else ""
        return f"{self.name}{extra} (rules on: {', '.join(on) if on else 'none'})"


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_section(sec: str, params) -> None:
    """Each setting of one layer: booleans are booleans, whole numbers whole, the rest finite numbers >= 0
    (a profile name a string)."""
    for f in fields(params):
        v = getattr(params, f.name)
        key = f"{sec}.{f.name}"
        if f.type in (bool, "bool"):
            if not isinstance(v, bool):
                raise UserError(f"follower: {key} is on / off, got {v!r}")
        elif f.type in (int, "int"):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise UserError(f"follower: {key} must be a whole number >= 0, got {v!r}")
        elif f.type in (str, "str"):
            if not isinstance(v, str):
                raise UserError(f"follower: {key} must be a name, got {v!r}")
        elif not (_number(v) and v >= 0):
            raise UserError(f"follower: {key} must be a finite number >= 0, got {v!r}")


def keys() -> list[str]:
    """Every key an override can set (``policy_hz``, each layer's name and each ``layer.setting``)."""
    out = ["policy_hz"]
    defaults = FollowerConfig()
    for sec in SECTIONS:
        if sec in RULES:
            out.append(sec)
        out += [f"{sec}.{f.name}" for f in fields(getattr(defaults, sec))]
    return out


_TRUE, _FALSE = ("on", "true", "yes", "1"), ("off", "false", "no", "0")


def parse_override(text: str) -> tuple[str, object]:
    """``"KEY=VALUE"`` -> ``(key, value)``, the value typed as the setting's field: ``on`` / ``off`` (also
    true / false, yes / no, 1 / 0) for a layer or a boolean, a whole number, a number or a name. A layer's
    name alone (``guard=off``) sets its ``enabled``. An unknown key or a value of the wrong kind is a
    UserError naming it."""
    if not isinstance(text, str) or "=" not in text:
        raise UserError(f"follower override {text!r}: write KEY=VALUE (e.g. guard=off, guard.margin=0.15)")
    key, raw = (p.strip() for p in text.split("=", 1))
    if key in RULES:
        key = f"{key}.enabled"
    kind = _kind(key)
    if kind is None:
        raise UserError(f"unknown follower setting {key!r}: use one of {', '.join(keys())}")
    return key, _typed(key, raw, kind)


def _kind(key: str) -> type | None:
    if key == "policy_hz":
        return float
    sec, _, name = key.partition(".")
    if sec not in SECTIONS:
        return None
    for f in fields(getattr(FollowerConfig(), sec)):
        if f.name == name:
            return {"bool": bool, "int": int, "float": float, "str": str}.get(f.type, f.type)
    return None


def _typed(key: str, raw, kind: type):
    """``raw`` (a string from a command line, or a value from a file) as ``kind``."""
    if not isinstance(raw, str):  # a file's value: JSON / TOML types already
        if kind is float and _number(raw):
            return float(raw)
        if kind is int and isinstance(raw, int) and not isinstance(raw, bool):
            return raw
        if isinstance(raw, kind):
            return raw
        raise UserError(f"follower setting {key}: expected {kind.__name__}, got {raw!r}")
    low = raw.lower()
    if kind is bool:
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise UserError(f"follower setting {key}: expected on or off, got {raw!r}")
    if kind is str:
        return raw
    try:
        value = int(raw) if kind is int else float(raw)
    except ValueError:
        raise UserError(f"follower setting {key}: expected a {'whole number' if kind is int else 'number'}, "
                        f"got {raw!r}") from None
    return value


def _assign(values: dict, key: str, value) -> None:
    if key == "policy_hz":
        values["policy_hz"] = value
        return
    sec, name = key.split(".", 1)
    values[sec][name] = value


def from_dict(d: dict) -> FollowerConfig:
    """A :class:`FollowerConfig` from its :meth:`FollowerConfig.to_dict` form (every section present)."""
    sections = {"path": PathParams, "tracker": TrackerParams, "goal_rest": GoalRestParams, "unstick": UnstickParams,
                "goal_hold": GoalHoldParams, "guard": GuardParams, "retrace": RetraceParams}
    try:
        parts = {sec: cls(**d[sec]) for sec, cls in sections.items()}
        return FollowerConfig(name=d.get("name", "default"), overrides=tuple(d.get("overrides", ())),
                              policy_hz=d.get("policy_hz", 5.0), **parts)
    except (KeyError, TypeError) as e:
        raise UserError(f"not a follower config: {e}") from None


def load_follower_file(path: str | Path) -> FollowerConfig:
    """A follower from a JSON or TOML file: ``preset`` (the base, default ``default``) and settings as
    ``"layer.setting": value`` keys, ``layer: {setting: value}`` tables, or ``layer: true / false``; the
    config is named after the file. A missing, unreadable or foreign file is a one-line UserError."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"no such follower file: {p}")
    try:
        text = p.read_text(encoding="utf-8")
        data = tomllib.loads(text) if p.suffix == ".toml" else json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise UserError(f"{p}: not a follower file ({type(e).__name__})") from None
    if not isinstance(data, dict):
        raise UserError(f"{p}: not a follower file (a table of settings is needed)")
    base = FollowerConfig.preset(str(data.pop("preset", "default")))
    values = asdict(base)
    for key, value in data.items():
        items = ([(f"{key}.{k}", v) for k, v in value.items()] if isinstance(value, dict)
                 else [(f"{key}.enabled" if key in RULES else key, value)])
        for k, v in items:
            kind = _kind(k)
            if kind is None:
                raise UserError(f"{p}: unknown follower setting {k!r}: use one of {', '.join(keys())}")
            _assign(values, k, _typed(k, v, kind))
    values["name"], values["overrides"] = p.name, ()
    return from_dict(values)


def _presets() -> dict[str, FollowerConfig]:
    default = FollowerConfig()
    return {"default": default,
            "basic": default.without_rules("basic"),
            "expert": default.for_expert("steady"),
            "dagger": default.without_rules("dagger")}


PRESETS: dict[str, FollowerConfig] = _presets()
