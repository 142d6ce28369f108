"""Ship a trained planner as a pretrained one: its slim file and its model card, in ``model/pretrained/``.

    python scripts/model_card.py --name sunnyparking-cpu --checkpoint RUN/checkpoint_final.pt \\
        --commands commands.json [--open-loop EVAL.json] [--closed-loop CL.json ...]

* ``NAME.pt``: ``parksim export-planner`` of the checkpoint (the same weights, no optimiser state), with the
  commands and the code version as its provenance.
* the **check**: a small dataset that anyone regenerates in a minute (``parksim generate --tasks 2 --seed
  CHECK_SEED``), ``parksim evaluate --split all`` of the shipped file on it, and one closed-loop task; their
  figures go in the card, and ``tests/test_pretrained.py`` runs the same commands and compares.
* ``NAME.json`` (the figures) and ``NAME.md`` (for people), made from the commands file (``data``, ``train``,
  ``dagger``, ... each a command line, plus ``code_version``), ``parksim evaluate --json`` of the full test
  split (``--open-loop``) and ``parksim closed-loop --json`` outputs (``--closed-loop``, one per evaluation).

The figures are never typed in: they are what the commands printed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "model" / "pretrained"
CHECK_SEED = 20261216
CHECK_TASK = {"slot": "H0", "spawn": 0, "seed": 100}  # a task it parks
# the open-loop figures the card keeps (those of `parksim evaluate --json`)
OPEN_LOOP_KEYS = ("samples", "l2_m", "l2_1s_m", "l2_2s_m", "fourier_diff", "hausdorff_m", "ahe_deg",
                  "motion_accuracy", "shift_error_m", "shift_count_accuracy")
# the check task's figures the card keeps: what the seeds fix (never wall-clock times such as call_ms_mean)
TASK_KEYS = ("slot", "spawn", "seed", "outcome", "time_s", "pos_err_m", "yaw_err_deg", "gear_shifts", "policy_calls",
             "final_pose")
CLOSED_LOOP_KEYS = ("tasks", "target_success_rate", "target_fail_rate", "non_target_success_rate", "collision_rate",
                    "outbound_rate", "timeout_rate", "planner_failure_rate", "crash_rate", "avg_position_error_m",
                    "avg_orientation_error_deg", "avg_parking_time_s", "avg_inference_time_ms", "gear_shifts_mean",
                    "expert_gear_shifts_mean", "gear_shift_diff_mean", "expert_success_rate")


def parksim(*args: str) -> str:
    """Run the ``parksim`` command of this environment; its stdout (raises on a non-zero exit)."""
    cmd = [sys.executable, "-m", "parksim.cli", *args]
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def check_commands(name: str, data: str, task: dict | None = None, follower: tuple = ()) -> dict:
    """The check's command lines (argument lists) for the shipped planner ``name`` on the dataset ``data``:
    the closed-loop ``task`` (default ``CHECK_TASK``) with the ``follower`` flags (e.g. ``("--guard",)``)."""
    t = task or CHECK_TASK
    return {"generate": ["generate", "--tasks", "2", "--seed", str(CHECK_SEED), "--out", data, "--quiet"],
            "evaluate": ["evaluate", "--checkpoint", name, "--data", data, "--split", "all", "--json", "--quiet",
                         "--threads", "1"],
            "closed_loop": ["closed-loop", "--checkpoint", name, "--slots", t["slot"], "--spawns", str(t["spawn"]),
                            "--seeds", str(t["seed"]), *follower, "--no-expert", "--json", "--quiet", "--workers", "1"]}


def run_check(name: str, task: dict | None = None, follower: tuple = ()) -> dict:
    """Run the check on the shipped planner ``name``: its open-loop figures on the check set and its one
    closed-loop task (outcome, final errors, ticks)."""
    task = task or CHECK_TASK
    with tempfile.TemporaryDirectory() as tmp:
        cmds = check_commands(name, str(Path(tmp) / "check"), task, follower)
        parksim(*cmds["generate"])
        ev = json.loads(parksim(*cmds["evaluate"]))
        cl = json.loads(parksim(*cmds["closed_loop"]))
    task = cl["tasks"][0]
    return {"open_loop": {k: ev.get(k) for k in OPEN_LOOP_KEYS},
            "closed_loop_task": {k: task.get(k) for k in TASK_KEYS}}


def _pct(x) -> str:
    return "/" if x is None else f"{100 * x:.1f} %"


def _num(x, nd=3) -> str:
    return "/" if x is None else f"{x:.{nd}f}"


def markdown(card: dict) -> str:
    """The human-readable card."""
    lines = [f"# Model card: `{card['name']}`", "",
             f"{card['summary']}", "",
             f"* config: `{card['config']}` ({card['parameters']:,} parameters, {card['file_mb']:.1f} MB file)",
             f"* code version: `{card['code_version']}`",
             f"* follower: `{' '.join(card.get('follower') or []) or 'the default follower (no flags)'}`", "",
             "## How it was made", ""]
    for k, v in card["commands"].items():
        if k != "code_version":
            lines.append(f"* {k}: `{v}`")
    ol = card.get("open_loop")
    if ol:
        lines += ["", f"## Open loop (`{ol['command']}`)", "",
                  "| " + " | ".join(OPEN_LOOP_KEYS) + " |", "|" + "---:|" * len(OPEN_LOOP_KEYS),
                  "| " + " | ".join(_num(ol["metrics"].get(k)) if k != "samples" else str(ol["metrics"].get(k))
                                    for k in OPEN_LOOP_KEYS) + " |"]
    for cl in card.get("closed_loop", []):
        lines += ["", f"## Closed loop (`{cl['command']}`)", "",
                  "| slots | tasks | TSR | CR | TR | OR | APE m | AOE deg | APT s | AIT ms | shifts | expert shifts |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for slots, s in cl["summary"].items():
            lines.append(f"| {slots} | {s['tasks']} | {_pct(s['target_success_rate'])} | {_pct(s['collision_rate'])} | "
                         f"{_pct(s['timeout_rate'])} | {_pct(s['outbound_rate'])} | {_num(s['avg_position_error_m'])} | "
                         f"{_num(s['avg_orientation_error_deg'], 2)} | {_num(s['avg_parking_time_s'], 1)} | "
                         f"{_num(s['avg_inference_time_ms'], 1)} | {_num(s['gear_shifts_mean'], 2)} | "
                         f"{_num(s.get('expert_gear_shifts_mean'), 2)} |")
    ck = card["check"]
    lines += ["", "## Check (run by `tests/test_pretrained.py`)", "",
              "```", *("parksim " + " ".join(c) for c in ck["commands"].values()), "```", "",
              "open loop on the check set: " + ", ".join(f"{k} {_num(v, 4) if k != 'samples' else v}"
                                                       for k, v in ck["open_loop"].items()),
              "", "closed-loop task: " + ", ".join(f"{k} {v}" for k, v in ck["closed_loop_task"].items()), ""]
    if card.get("notes"):
        lines += ["## Notes", "", card["notes"], ""]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--commands", required=True, help="JSON object: data, train, dagger, ... command lines, "
                                                      "code_version")
    ap.add_argument("--open-loop", help="`parksim evaluate --json` output of the test split")
    ap.add_argument("--open-loop-command", default="")
    ap.add_argument("--closed-loop", nargs="*", default=[], help="`parksim closed-loop --json` outputs")
    ap.add_argument("--closed-loop-command", nargs="*", default=[])
    ap.add_argument("--check-task", default="H0:0", help="the check's closed-loop task SLOT:SPAWN at seed 100 "
                                                          "(one the planner parks; default H0:0)")
    ap.add_argument("--follower", default="", help="the follower flags the planner is meant to run with, e.g. "
                                                   "'--guard' (used by the check and stated in the card)")
    ap.add_argument("--summary", default="")
    ap.add_argument("--notes", default="")
    args = ap.parse_args()

    import torch

    commands = json.loads(Path(args.commands).read_text())
    dst = OUT_DIR / f"{args.name}.pt"
    parksim("export-planner", "--checkpoint", args.checkpoint, "--out", str(dst),
            "--provenance", json.dumps(commands))
    ck = torch.load(dst, weights_only=True)
    card = {"name": args.name, "config": ck["config"]["name"], "variant": ck["variant"],
            "summary": args.summary, "code_version": commands.get("code_version", ""),
            "parameters": int(sum(v.numel() for v in ck["model"].values())),
            "file_mb": dst.stat().st_size / 1e6, "training": {k: ck.get(k) for k in ("step", "epoch", "elapsed_s")},
            "commands": commands}
    if args.open_loop:
        ev = json.loads(Path(args.open_loop).read_text())
        card["open_loop"] = {"command": args.open_loop_command, "metrics": {k: ev.get(k) for k in OPEN_LOOP_KEYS}}
    card["closed_loop"] = []
    for i, f in enumerate(args.closed_loop):
        cl = json.loads(Path(f).read_text())
        cmd = args.closed_loop_command[i] if i < len(args.closed_loop_command) else ""
        card["closed_loop"].append({"command": cmd, "summary": {
            k: {m: v.get(m) for m in CLOSED_LOOP_KEYS} for k, v in cl["summary"].items()}})
    slot, _, spawn = args.check_task.partition(":")
    task = {"slot": slot, "spawn": int(spawn or 0), "seed": 100}
    follower = tuple(args.follower.split())
    card["follower"] = list(follower)
    check = run_check(args.name, task, follower)
    card["check"] = {"commands": check_commands(args.name, "CHECK_DIR", task, follower), **check}
    card["notes"] = args.notes
    (OUT_DIR / f"{args.name}.json").write_text(json.dumps(card, indent=1) + "\n")
    (OUT_DIR / f"{args.name}.md").write_text(markdown(card))
    print(f"-> {dst} ({card['file_mb']:.1f} MB), {args.name}.json, {args.name}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
