"""The ``parksim`` command line as a whole: the parser builds without the heavy libraries, no command
exits 2, and the shared flags (``parksim.cli_args``) mean one thing in every sub-command."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from parksim.cli import build_parser
from parksim.cli_args import IntListAction, WorkersAction, parse_int_list, parse_workers

HEAVY = ("numpy", "scipy", "torch", "trimesh", "numba", "cv2", "matplotlib", "moderngl", "shapely", "pymunk",
         "mcap", "foxglove", "tqdm")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    act = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(act.choices)


def _option(p: argparse.ArgumentParser, flag: str) -> argparse.Action | None:
    return next((a for a in p._actions if flag in a.option_strings), None)


def test_building_the_parser_imports_no_heavy_library():
    code = ("import sys; from parksim.cli import build_parser; p = build_parser(); p.format_help(); "
            f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_no_command_prints_usage_and_exits_2(run_parksim):
    r = run_parksim(ok=False)
    assert r.returncode == 2 and r.stderr.startswith("usage: parksim") and "error" in r.stderr


def test_every_command_is_registered_and_has_help():
    subs = _subparsers(build_parser())
    expected = {"lot", "task", "render", "plan", "expert-grid", "generate", "stats", "replay", "train", "evaluate",
                "closed-loop"}
    assert expected <= set(subs)
    for name, p in subs.items():
        assert p.format_help().startswith(f"usage: parksim {name}")


RAY_COMMANDS = {"generate", "closed-loop", "benchmark", "dagger"}


def test_shared_flags_mean_one_thing_everywhere():
    subs = _subparsers(build_parser())
    for name, p in subs.items():
        if (a := _option(p, "--workers")) is not None:  # simulation / rollout processes, default all cores
            assert isinstance(a, WorkersAction) and a.default is None and "processes" in a.help, name
            assert a.ray == (name in RAY_COMMANDS), name
            assert "DataLoader" not in a.help, name
        if (a := _option(p, "--device")) is not None:
            assert a.default == "auto", name
        if (a := _option(p, "--seeds")) is not None:
            assert isinstance(a, IntListAction), name
        if _option(p, "--no-progress") is not None or _option(p, "--quiet") is not None:
            assert _option(p, "--quiet").dest == _option(p, "--no-progress").dest == "quiet", name
            assert "--no-progress" not in p.format_help(), name  # the deprecated alias is hidden
    assert _option(subs["train"], "--loader-workers") and _option(subs["evaluate"], "--loader-workers")
    for name in ("generate", "expert-grid", "closed-loop"):
        assert _option(subs[name], "--workers") is not None, name


@pytest.mark.parametrize("argv, seeds", [(["100"], [100]), (["100-103"], [100, 101, 102, 103]),
                                         (["0", "5-6", "2,3"], [0, 2, 3, 5, 6]), (["1", "1"], [1])])
def test_seeds_accept_lists_and_ranges(argv, seeds):
    subs = _subparsers(build_parser())
    assert subs["closed-loop"].parse_args(["--checkpoint", "expert", "--seeds", *argv]).seeds == seeds
    assert subs["expert-grid"].parse_args(["--seeds", *argv]).seeds == seeds


def test_defaults_and_old_spellings():
    subs = _subparsers(build_parser())
    a = subs["closed-loop"].parse_args(["--checkpoint", "expert", "--no-progress"])
    assert a.quiet and a.seeds == [100] and a.spawns == list(range(33)) and a.slots == "train"
    assert subs["expert-grid"].parse_args([]).seeds == [0, 1]
    assert subs["expert-grid"].parse_args(["--slots", "3-5"]).slots == [3, 4, 5]
    assert subs["closed-loop"].parse_args(["--checkpoint", "x", "--slots", "0-2", "H3,15"]).slots == \
        ["0", "1", "2", "H3", "15"]
    assert subs["closed-loop"].parse_args(["--checkpoint", "x", "--slots", "heldout"]).slots == "heldout"


@pytest.mark.parametrize("command, argv", [("closed-loop", ["--checkpoint", "x", "--seeds", "3-1"]),
                                           ("closed-loop", ["--checkpoint", "x", "--slots", "all", "3"]),
                                           ("expert-grid", ["--seeds", "a"]),
                                           ("train", ["--data", "d", "--config", "c", "--out", "o", "--workers", "2"])])
def test_bad_shared_flags_are_usage_errors(command, argv, capsys):
    with pytest.raises(SystemExit) as e:
        _subparsers(build_parser())[command].parse_args(argv)
    assert e.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_parse_int_list():
    assert parse_int_list("0-3,7, 5") == [0, 1, 2, 3, 5, 7]
    for bad in ("3-1", "x", "-2", "", "1,,2"):
        with pytest.raises(ValueError, match="range A-B"):
            parse_int_list(bad)


def test_plan_help_names_every_planner_preset():
    from datagen.planning.cli import PRESET_NAMES
    from datagen.planning.hybrid_astar import PlannerConfig

    assert set(PRESET_NAMES) == set(PlannerConfig.PRESETS)


def test_parse_workers():
    assert parse_workers("3") == (3, None) and parse_workers(" 1 ") == (1, None)
    for address in ("local", "auto", "10.0.0.1:6379", "head-node.lan:6379", "ray://10.0.0.1:10001"):
        assert parse_workers(f"ray:{address}") == (None, address)
    for bad in ("0", "-1", "x", "2.5", "", "ray:", "ray:nowhere", "ray:ray://host", "ray: auto", "rayy:auto"):
        with pytest.raises(ValueError, match="whole number|Ray address"):
            parse_workers(bad)
    with pytest.raises(ValueError, match="local processes only"):
        parse_workers("ray:auto", ray=False)


@pytest.mark.parametrize("argv, workers, ray", [([], None, None), (["--workers", "2"], 2, None),
                                                (["--workers", "ray:local"], None, "local"),
                                                (["--workers", "ray:ray://h:10001"], None, "ray://h:10001"),
                                                (["--workers", "ray:auto", "--workers", "3"], 3, None)])
def test_workers_carries_the_ray_address(argv, workers, ray):
    subs = _subparsers(build_parser())
    for name in sorted(RAY_COMMANDS):
        base = {"generate": [], "closed-loop": ["--checkpoint", "x"], "benchmark": ["--checkpoint", "x"],
                "dagger": ["--checkpoint", "x", "--data", "d", "--out", "o"]}[name]
        a = subs[name].parse_args(base + argv)
        assert (a.workers, a.ray) == (workers, ray), name
    assert not hasattr(subs["expert-grid"].parse_args([]), "ray")


@pytest.mark.parametrize("argv, match", [(["expert-grid", "--workers", "0"], "--workers '0': give a whole number"),
                                         (["expert-grid", "--workers", "ray:auto"], "local processes only"),
                                         (["generate", "--workers", "ray:x"], "Ray address"),
                                         (["closed-loop", "--checkpoint", "expert", "--workers", "two"], "or ray:ADDRESS")])
def test_bad_workers_is_one_line(argv, match, capsys):
    from parksim.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and err[0].startswith("parksim: error: --workers ") and match in err[0]


def test_closed_loop_help_lists_at_most_15_options():
    p = _subparsers(build_parser())["closed-loop"]
    shown = [a for a in p._actions if a.option_strings and a.help != argparse.SUPPRESS]
    assert len(shown) <= 15, [a.option_strings for a in shown]


def test_closed_loop_takes_batch_unlisted_and_its_description_names_it():
    """``--batch`` (a speed setting: the results do not depend on it) is accepted as before but left out of
    closed-loop's option list, for which its description names it; benchmark still lists it."""
    subs = _subparsers(build_parser())
    cl = subs["closed-loop"]
    assert cl.parse_args(["--checkpoint", "x", "--batch", "8"]).batch == 8 and cl.parse_args(["--checkpoint", "x"]).batch == 16
    assert _option(cl, "--batch").help == argparse.SUPPRESS and '"--batch' in cl.format_help()
    assert "--batch" not in cl.format_usage()
    assert _option(subs["benchmark"], "--batch").help != argparse.SUPPRESS


VISUAL_COMMANDS = {"render", "task", "expert-grid", "generate", "closed-loop", "benchmark", "dagger"}


def test_visual_is_in_every_command_that_renders_a_scene():
    from parksim.cli_args import VisualAction

    subs = _subparsers(build_parser())
    have = {name for name, p in subs.items() if _option(p, "--visual") is not None}
    assert have == VISUAL_COMMANDS
    for name in have:
        a = _option(subs[name], "--visual")
        assert isinstance(a, VisualAction) and a.default == "plain", name
