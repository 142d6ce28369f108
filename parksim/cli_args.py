"""The flags that several ``parksim`` sub-commands share, defined once.

Every sub-command (``parksim.cli``, ``parksim.render.cli`` and those registered through the
``parksim.commands`` entry points) adds its shared flags with these functions, so that one flag
means one thing everywhere (README "Commands" lists the table):

=====================  ===================================================================
``--lot``              the lot layout: a preset name or ``random:SEED`` (every command that
                       builds a scene)
``--slot/--spawn/      one task: target slot label, spawn-grid cell, scene seed, head-in
--seed/--head-in``     (``lot``, ``task``, ``render``)
``--visual NAME``      the look the cameras draw: ``plain``, ``varied``, ``dusk``,
                       ``overcast`` (``render``, ``task``, ``generate``, ``closed-loop``,
                       ``benchmark``, ``dagger``; parksim.visual)
``--workers N|        N local simulation / rollout worker processes (default: all cores), or
ray:ADDRESS``          the tasks on Ray: ``ray:local``, ``ray:auto``, ``ray:host:port`` or
                       ``ray:ray://host:10001`` (docs/cluster.md; ``generate``, ``closed-loop``,
                       ``dagger``, ``benchmark``)
``--loader-workers N`` DataLoader and preprocessing worker processes (default 0: in process)
``--seeds``            scene seeds: a list and/or inclusive ranges, ``100 101``, ``100-103``,
                       ``0,5-7`` (also used for ``--spawns``; ``--slots`` takes the same
                       ranges where slots are numbers)
``--device``           torch device: ``auto`` (CUDA when present, else CPU; the default),
                       ``cpu``, ``cuda``, ``cuda:N``
``--quiet``            no progress bars (``--no-progress`` is a hidden, deprecated alias)
=====================  ===================================================================

This module imports only the standard library: building the parser must stay cheap (``parksim
--help`` in well under a second), so the heavy modules are imported inside the handlers.
"""

from __future__ import annotations

import argparse
import os
import re

DEVICE_AUTO = "auto"


def default_workers() -> int:
    """All the cores this process may use (the default of ``--workers``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def parse_int_list(text: str) -> list[int]:
    """``"0-32"``, ``"0,5,10"``, ``"3"`` or ``"0,5-7"`` (ranges inclusive, mixed freely) -> sorted unique
    non-negative ints. ``ValueError`` (one line) when a part is neither a number nor a range ``A-B``."""
    out: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise ValueError(f"{part!r} is not a non-negative number or a range A-B")
        lo = int(m.group(1))
        out.update(range(lo, int(m.group(2) or lo) + 1))
    return sorted(out)


class IntListAction(argparse.Action):
    """``nargs="+"`` tokens, each a number, a range ``A-B`` or a comma list of those -> one sorted list
    of unique ints in the namespace (``--seeds 100 101``, ``--seeds 100-103``, ``--seeds 100,102``)."""

    def __call__(self, parser, namespace, values, option_string=None):
        tokens = values if isinstance(values, list) else [values]
        out: set[int] = set()
        for tok in tokens:
            try:
                out.update(parse_int_list(tok))
            except ValueError as e:
                raise argparse.ArgumentError(self, str(e)) from None
        setattr(namespace, self.dest, sorted(out))


def add_int_list_arg(p: argparse.ArgumentParser, flag: str, default: list[int] | None, help: str) -> None:
    """A flag taking a list and/or ranges of non-negative ints (see :class:`IntListAction`); ``default`` None
    leaves the choice to the handler."""
    p.add_argument(flag, nargs="+", action=IntListAction, default=None if default is None else list(default), metavar="N|A-B",
                   help=f"{help}: numbers and/or inclusive ranges, e.g. 0 1, 0-3 or 0,5-7")


def add_seeds_arg(p: argparse.ArgumentParser, default: list[int], note: str = "") -> None:
    """``--seeds``: scene seeds as a list and/or ranges (``args.seeds``: sorted list of ints); ``note``
    explains the default."""
    add_int_list_arg(p, "--seeds", default, f"scene seeds (default {' '.join(map(str, default))}{note})")


def positive_int(text: str) -> int:
    """argparse ``type=``: an int >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def non_negative_int(text: str) -> int:
    """argparse ``type=``: an int >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


RAY_PREFIX = "ray:"
_RAY_ADDRESS = re.compile(r"local|auto|(ray://)?[A-Za-z0-9_.\-]+:\d{1,5}")


def parse_workers(text: str, ray: bool = True) -> tuple[int | None, str | None]:
    """``--workers``'s value -> ``(processes, ray address)``: ``"4"`` -> ``(4, None)``; ``"ray:ADDRESS"`` ->
    ``(None, ADDRESS)`` with ADDRESS ``local`` (a private local instance), ``auto`` (the cluster this
    machine belongs to), ``host:port`` or ``ray://host:port``. ``ValueError`` (one line) for anything else,
    and for ``ray:`` where ``ray`` is False."""
    t = str(text).strip()
    if t.startswith(RAY_PREFIX):
        address = t[len(RAY_PREFIX):]
        if not ray:
            raise ValueError(f"{t!r}: this command runs on local processes only; give a whole number >= 1")
        if not _RAY_ADDRESS.fullmatch(address):
            raise ValueError(f"{t!r}: the Ray address must be local, auto, host:port or ray://host:port")
        return None, address
    if not re.fullmatch(r"\d+", t) or int(t) < 1:
        raise ValueError(f"{t!r}: give a whole number >= 1" + (" or ray:ADDRESS" if ray else ""))
    return int(t), None


class WorkersAction(argparse.Action):
    """``--workers N|ray:ADDRESS`` (:func:`parse_workers`) -> ``args.workers`` (int, None: all cores) and
    ``args.ray`` (the Ray address, None: local processes). A bad value ends the command at once with one
    line ``parksim: error: --workers ...`` and exit status 2."""

    def __init__(self, option_strings, dest, ray: bool = True, **kwargs):
        self.ray = ray
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            workers, address = parse_workers(values, self.ray)
        except ValueError as e:
            parser.exit(2, f"parksim: error: --workers {e}\n")
        setattr(namespace, self.dest, workers)
        namespace.ray = address


def add_workers_arg(p: argparse.ArgumentParser, what: str = "simulation worker processes",
                    ray: str | None = None) -> None:
    """``--workers N`` (``args.workers``: None = all cores, see :func:`resolve_workers`): processes that
    simulate / roll out tasks. With ``ray`` (what must then be storage every node sees) also
    ``--workers ray:ADDRESS`` (``args.ray``: the address; None = local processes)."""
    if ray is None:
        p.add_argument("--workers", action=WorkersAction, ray=False, default=None, metavar="N",
                       help=f"{what} (default: all cores)")
        return
    p.set_defaults(ray=None)
    p.add_argument("--workers", action=WorkersAction, default=None, metavar="N|ray:ADDRESS",
                   help=f"{what} (default: all cores), or ray:ADDRESS to run on Ray instead: ray:local (a private "
                        f"local instance), ray:auto (the cluster this machine belongs to), ray:host:port or "
                        f"ray:ray://host:10001 ({ray}; see docs/cluster.md)")


def resolve_workers(workers: int | None) -> int:
    """The value of ``--workers``: None -> :func:`default_workers`."""
    return default_workers() if workers is None else workers


def add_loader_workers_arg(p: argparse.ArgumentParser, default: int | None = 0, default_text: str = "0") -> None:
    """``--loader-workers N``: torch DataLoader and preprocessing worker processes."""
    p.add_argument("--loader-workers", type=non_negative_int, default=default, metavar="N",
                   help=f"DataLoader and preprocessing worker processes (default {default_text}; 0: in process)")


def add_device_arg(p: argparse.ArgumentParser, what: str = "the planner", onnx: bool = True) -> None:
    """``--device``: torch device of ``what``; ``auto`` (the default) = CUDA when present, else CPU; with
    ``onnx`` also ``onnx``: the planner call through ONNX Runtime on the CPU (``model.onnx_runtime``)."""
    also = "; or onnx: ONNX Runtime on the CPU (pip install 'parksim[onnx]')" if onnx else ""
    p.add_argument("--device", default=DEVICE_AUTO,
                   help=f"torch device of {what}: auto (CUDA when present, else CPU; default), cpu, cuda, cuda:N{also}")


def add_quiet_arg(p: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress bars (``args.quiet``); ``--no-progress`` is a hidden, deprecated alias."""
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--no-progress", dest="quiet", action="store_true", help=argparse.SUPPRESS)


def add_lot_arg(p: argparse.ArgumentParser) -> None:
    """``--lot NAME|random:SEED`` (``args.lot``: None = the default lot ``town04_opt``); checked by the
    handler (``parksim.layouts.lot_config``), so that building the parser stays cheap."""
    p.add_argument("--lot", default=None, metavar="NAME|random:SEED",
                   help="the lot layout: town04_opt (default), narrow, wide, compact, angled60, angled45, parallel, "
                        "garage, or random:SEED (a layout drawn from the family's ranges)")


VISUAL_LOOKS = ("plain", "varied", "dusk", "overcast")  # parksim.visual.LOOKS (a test keeps them equal)


class VisualAction(argparse.Action):
    """``--visual NAME`` -> ``args.visual``; a name not in :data:`VISUAL_LOOKS` ends the command at once, before
    it writes anything, with one line ``parksim: error: unknown look ...`` (as
    ``parksim.visual.check_look_name`` words it) and exit status 2."""

    def __call__(self, parser, namespace, values, option_string=None):
        if values not in VISUAL_LOOKS:
            parser.exit(2, f"parksim: error: unknown look {values!r} (--visual); choose one of "
                           f"{', '.join(VISUAL_LOOKS)}\n")
        setattr(namespace, self.dest, values)


def add_visual_arg(p: argparse.ArgumentParser) -> None:
    """``--visual NAME`` (``args.visual``, default ``plain``; :class:`VisualAction` checks the name)."""
    p.add_argument("--visual", action=VisualAction, default="plain", metavar="NAME",
                   help="the look the cameras draw: plain (default), varied (lighting, ground, paint, body styles and "
                        "camera effects drawn per scene from its seed and target slot), or the held-out looks dusk, "
                        "overcast")


def add_task_args(p: argparse.ArgumentParser, spawn: bool = True, head_in_help: str | None = None,
                  slot_required: bool = True) -> None:
    """``--lot``, ``--slot`` (required unless ``slot_required`` is False), ``--spawn``, ``--seed``, ``--head-in`` / ``--reverse-in``: one task of
    the spawn grid (``args.head_in``: None = the lot's own way, head-in for angled slots, else reverse-in)."""
    add_lot_arg(p)
    p.add_argument("--slot", required=slot_required, help="target slot 0-15, or held-out slot H0-H15 (other lots: 0..N-1, H0..)")
    if spawn:
        p.add_argument("--spawn", type=int, default=16, help="spawn-grid cell 0-32 (default 16: the grid centre)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (parked cars and spawn jitter)")
    p.add_argument("--head-in", action="store_const", const=True, default=None,
                   help=head_in_help or "park head-in instead of reverse-in (default: the lot's way: head-in for angled "
                                        "slots, reverse-in otherwise)")
    p.add_argument("--reverse-in", dest="head_in", action="store_const", const=False,
                   help="park reverse-in (the default except in angled lots)")
