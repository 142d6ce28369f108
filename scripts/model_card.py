"""Ship a trained planner as a pretrained one: its slim file and its model card, in ``model/pretrained/``.

    python scripts/model_card.py --name sunnyparking-cpu --checkpoint RUN/checkpoint_final.pt \\
        --commands commands.json [--summary TEXT]
    python scripts/model_card.py --name sunnyparking-cpu --refresh      # the card again from results/


* ``NAME.pt``: ``parksim export-planner`` of the checkpoint (the same weights, no optimiser state), with the
  commands and the code version as its provenance.
* the **check**: a small dataset that anyone regenerates in a minute (``parksim generate --tasks 2 --seed
  CHECK_SEED``), ``parksim evaluate --split all`` of the shipped file on it, and one closed-loop task; their
  figures go in the card, and ``tests/test_pretrained.py`` runs the same commands and compares.
* ``NAME.json`` (the figures) and ``NAME.md`` (for people, under a page): what the planner is, how it was made
  (the commands file: ``data``, ``train``, ``dagger``, ... each a command line with the code version it ran
  at, plus ``code_version``), and what it scores -- read from the result files under ``results/``
  (``scripts/record_result.py``): ``results/benchmark/NAME_{test,dev}.json`` (``parksim benchmark``: the
  headline, both followers), ``results/closed_loop/NAME_{default,basic}_{heldout,train}.json`` and
  ``results/open_loop/NAME_test.json``, the same files ``docs/results.md`` is made from. ``--refresh``
  rewrites the card from the shipped ``NAME.json`` and those files, the weights untouched.

The figures are never typed in: they are what the commands printed.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "model" / "pretrained"
RESULTS = ROOT / "results"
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
    the closed-loop ``task`` (default ``CHECK_TASK``) with the ``follower`` flags (e.g. ``("--follower", "basic")``)."""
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


def _code(line: str) -> str:
    """A command line of the commands file as the card shows it: the command and the code version it ran at."""
    cmd, _, note = line.partition("  (")
    m = re.search(r"\bcode ([0-9a-f]{7,40})", note)
    return f"`{cmd.strip()}`" + (f" (code `{m.group(1)}`)" if m else "")


def scores(name: str, results: Path = RESULTS) -> dict:
    """What the card reports, from the result files: per follower (``default``, ``basic``) and slot set the
    closed-loop summary with its command and commit, and the open-loop metrics of the test split."""
    sys.path.insert(0, str(ROOT))
    from model.closed_loop.metrics import wilson

    out: dict = {"benchmark": [], "closed_loop": [], "open_loop": None}
    for suite in ("test", "dev"):
        f = results / "benchmark" / f"{name}_{suite}.json"
        if f.is_file():
            r = json.loads(f.read_text())
            o = r["output"]
            for row in o["rows"]:
                s = row["summary"]
                out["benchmark"].append({"suite": o["suite"]["name"], "version": o["suite"]["version"],
                                         "digest": o["suite"]["digest"], "follower": row["follower"],
                                         "command": r["command"], "commit": r["commit"],
                                         "ci95": {k: row["ci95"].get(k) for k in ("target_success_rate",
                                                                                  "collision_rate")},
                                         **{k: s.get(k) for k in CLOSED_LOOP_KEYS}})
    for follower in ("default", "basic"):
        for slots in ("heldout", "train"):
            f = results / "closed_loop" / f"{name}_{follower}_{slots}.json"
            if f.is_file():
                r = json.loads(f.read_text())
                s = r["output"]["summary"][slots]
                ok = round(s["target_success_rate"] * s["tasks"])
                lo, hi = wilson(ok, s["tasks"])
                out["closed_loop"].append({"follower": follower, "slots": slots, "command": r["command"],
                                           "commit": r["commit"], "ci95": [lo, hi],
                                           **{k: s.get(k) for k in CLOSED_LOOP_KEYS}})
    f = results / "open_loop" / f"{name}_test.json"
    if f.is_file():
        r = json.loads(f.read_text())
        out["open_loop"] = {"command": r["command"], "commit": r["commit"],
                            **{k: r["output"].get(k) for k in OPEN_LOOP_KEYS}}
    return out


def markdown(card: dict) -> str:
    """The human-readable card (under a page)."""
    sc = card.get("scores") or {}
    lines = [f"# Model card: `{card['name']}`", "", card["summary"], "",
             f"`{card['config']}`, {card['parameters']:,} parameters, a {card['file_mb']:.1f} MB file; code version "
             f"`{card['code_version']}`. Loaded by name: `--checkpoint {card['name']}`.", "",
             "## What it scores", ""]
    bench = sc.get("benchmark") or []
    if bench:
        lines += ["The frozen benchmark suites (`parksim benchmark`; `test` for reporting, never tuned on; `dev` for "
                  "tuning): the planner alone (`basic`: planner -> path -> tracker) and through the `default` "
                  "follower; rates with 95 % Wilson intervals.", "",
                  "| suite | follower | tasks | TSR (95 % CI) | CR (95 % CI) | TR | APE m | AOE deg | APT s |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in bench:
            ci = r["ci95"]
            lines.append(f"| {r['suite']} v{r['version']} | {r['follower']} | {r['tasks']} | "
                         f"{_pct(r['target_success_rate'])} ({100 * ci['target_success_rate'][0]:.1f}-"
                         f"{100 * ci['target_success_rate'][1]:.1f}) | {_pct(r['collision_rate'])} "
                         f"({100 * ci['collision_rate'][0]:.1f}-{100 * ci['collision_rate'][1]:.1f}) | "
                         f"{_pct(r['timeout_rate'])} | {_num(r['avg_position_error_m'])} | "
                         f"{_num(r['avg_orientation_error_deg'], 2)} | {_num(r['avg_parking_time_s'], 1)} |")
        runs = {(r["suite"], r["command"], r["commit"]) for r in bench}
        lines += ["", *(f"Suite `{suite}`: `{c}` (commit `{k[:7]}`)." for suite, c, k in sorted(runs)), ""]
    lines += ["The 80 held-out reporting tasks (`dev`'s scene seed 100: H0-H15 x spawns 0, 8, 16, 24, 32) and the same "
             "spawns and seed on the 16 training slots (E2E Parking's metrics, 95 % Wilson interval of the target "
             "success rate), through the `default` "
             "follower and alone (`basic`); every figure and the follower ablation on "
             "[docs/results.md](../../docs/results.md).", "",
             "| follower | slots | tasks | TSR | 95 % CI | CR | TR | APE m | AOE deg | APT s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in sc.get("closed_loop", []):
        lines.append(f"| {r['follower']} | {r['slots']} | {r['tasks']} | {_pct(r['target_success_rate'])} | "
                     f"{100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f} % | {_pct(r['collision_rate'])} | "
                     f"{_pct(r['timeout_rate'])} | {_num(r['avg_position_error_m'])} | "
                     f"{_num(r['avg_orientation_error_deg'], 2)} | {_num(r['avg_parking_time_s'], 1)} |")
    by_cmd: dict[str, list[str]] = {}
    for r in sc.get("closed_loop", []):
        c = r["command"].replace(f"--slots {r['slots']}", "--slots S").replace(" --follower basic", "")
        by_cmd.setdefault(c, []).append(f"{r['follower']} {r['slots']} `{r['commit'][:7]}`")
    lines += ["", *(f"Rows: `{c}` (S: heldout or train; `--follower basic` for the basic rows); commits: "
                    f"{', '.join(v)}." for c, v in by_cmd.items())]
    ol = sc.get("open_loop")
    if ol:
        lines += ["", "Open loop on the test split (`" + ol["command"] + f"`, commit `{ol['commit'][:7]}`): "
                  + ", ".join(f"{k} {_num(ol.get(k), 3) if k != 'samples' else ol.get(k)}" for k in OPEN_LOOP_KEYS)
                  + "."]
    lines += ["", "## How it was made", "",
              "Each command ran at the code version it names (`git checkout` it to rerun the line as it ran).", ""]
    lines += [f"{i}. {k}: {_code(v)}" for i, (k, v) in enumerate(
        ((k, v) for k, v in card["commands"].items() if k != "code_version"), 1)]
    ck = card["check"]
    lines += ["", "## Check (`tests/test_pretrained.py` runs it)", "",
              "```", *("parksim " + " ".join(c) for c in ck["commands"].values()), "```", "",
              "Open loop on the check set: " + ", ".join(f"{k} {_num(v, 4) if k != 'samples' else v}"
                                                       for k, v in ck["open_loop"].items()) + ".",
              "Closed-loop task: " + ", ".join(f"{k} {v}" for k, v in ck["closed_loop_task"].items()) + ".", ""]
    return "\n".join(lines)


def write_card(card: dict) -> None:
    name = card["name"]
    (OUT_DIR / f"{name}.json").write_text(json.dumps(card, indent=1) + "\n")
    (OUT_DIR / f"{name}.md").write_text(markdown(card))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name", required=True)
    ap.add_argument("--refresh", action="store_true", help="rewrite the card from the shipped NAME.json and the "
                                                           "result files (the weights untouched)")
    ap.add_argument("--checkpoint", help="the checkpoint to ship (not with --refresh)")
    ap.add_argument("--commands", help="JSON object: data, train, dagger, ... command lines, code_version")
    ap.add_argument("--check-task", default="H0:0", help="the check's closed-loop task SLOT:SPAWN at seed 100 "
                                                          "(one the planner parks; default H0:0)")
    ap.add_argument("--summary", default="", help="what the planner is, in a sentence or two")
    args = ap.parse_args()
    if args.refresh:
        card = json.loads((OUT_DIR / f"{args.name}.json").read_text())
        card["scores"] = scores(args.name)
        write_card(card)
        print(f"-> {args.name}.json, {args.name}.md")
        return 0
    if not (args.checkpoint and args.commands):
        ap.error("--checkpoint and --commands are needed to ship a planner (or --refresh)")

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
    slot, _, spawn = args.check_task.partition(":")
    task = {"slot": slot, "spawn": int(spawn or 0), "seed": 100}
    check = run_check(args.name, task)
    card["check"] = {"commands": check_commands(args.name, "CHECK_DIR", task), **check}
    card["scores"] = scores(args.name)
    write_card(card)
    print(f"-> {dst} ({card['file_mb']:.1f} MB), {args.name}.json, {args.name}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
