"""Record one result file: a ``parksim`` command's JSON output with the facts needed to reproduce and scale it.

    python scripts/record_result.py --out results/<section>/<name>.json [--title TEXT] -- parksim COMMAND ... --json
    python scripts/record_result.py --out results/<section>/<name>.json [--title TEXT] --from-file RUN.json \\
        --command "parksim COMMAND ..." --commit HASH [--dirty] [--wall-s S] [--yardstick-s Y] [--cpu NAME] [--cores N]

The first form runs the command (``python -m parksim.cli COMMAND ...`` with this interpreter, in the current
directory; its stderr passes through) and keeps its stdout, which must be one JSON document. A command that
exits non-zero, or prints anything but JSON, is an error and writes nothing. The second form records a JSON
output made elsewhere (e.g. ``bench/bench_full_grid.py --json OUT``): the command line and commit are given,
the machine facts not given are this machine's.

The result file (written atomically, a ``parksim.result/1`` JSON object)::

    {"schema": "parksim.result/1",
     "title": TEXT or null,
     "command": "parksim closed-loop ...",           # as a user types it
     "commit": "<40 hex digits>",                     # git HEAD (or --commit, resolved)
     "dirty": bool,                                   # tracked .py files differed from the commit
     "machine": {"cpu": "model name", "cores": os.cpu_count(), "yardstick_s": s, "python": "3.11.7"},
     "wall_s": s or null,                             # the command's wall time, start-up included
     "inputs": ["parksim generate ... (commit ...)"],  # optional (--input): what made the command's input
     "output": <the command's parsed JSON>}

``yardstick_s`` is ``bench/bench_closed_loop.py``'s ``yardstick()`` (a fixed pure-Python loop, best of 3),
timed before and after the command; the smaller of the two is kept. ``scripts/results_page.py`` turns
the files under ``results/`` into ``docs/results.md``; the section is the folder under ``results/``
(``benchmark``, ``dataset``, ``open_loop``, ``closed_loop``, ``throughput``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

SCHEMA = "parksim.result/1"
ROOT = Path(__file__).resolve().parents[1]


class RecordError(Exception):
    """A one-line reason why nothing was recorded."""


def _yardstick_fn() -> Callable[[], float]:
    """``yardstick`` of ``bench/bench_closed_loop.py`` (bench/ is not a package: loaded from its file)."""
    path = ROOT / "bench" / "bench_closed_loop.py"
    spec = importlib.util.spec_from_file_location("bench_closed_loop", path)
    if spec is None or spec.loader is None:
        raise RecordError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.yardstick


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _git(*args: str) -> str:
    r = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RecordError(f"git {' '.join(args)}: {r.stderr.strip() or f'exit {r.returncode}'}")
    return r.stdout.strip()


def git_head() -> str:
    """The checkout's HEAD commit (40 hex digits)."""
    return _git("rev-parse", "HEAD")


def git_dirty() -> bool:
    """Whether tracked ``.py`` files of the work tree differ from HEAD (staged or not)."""
    return bool(_git("diff", "--name-only", "HEAD", "--", "*.py"))


def resolve_commit(rev: str) -> str:
    """``rev`` as a full commit hash of this repository; RecordError when it names none."""
    if not re.fullmatch(r"[0-9a-fA-F]{4,40}", rev):
        raise RecordError(f"--commit {rev!r}: give a commit hash")
    try:
        return _git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    except RecordError:
        raise RecordError(f"--commit {rev}: not a commit of this repository") from None


def machine(yardstick_s: float, cpu: str | None = None, cores: int | None = None) -> dict:
    """The ``machine`` block: this machine's facts unless given."""
    return {"cpu": cpu or cpu_model(), "cores": cores if cores is not None else os.cpu_count(),
            "yardstick_s": round(float(yardstick_s), 4), "python": platform.python_version()}


def user_command(argv: list[str]) -> str:
    """The command line as a user types it (``parksim closed-loop ...``)."""
    return shlex.join(argv)


def run_parksim(argv: list[str]) -> tuple[object, float]:
    """Run ``parksim ARGS`` (``argv[0] == "parksim"``) as ``python -m parksim.cli ARGS``; its parsed JSON
    stdout and wall time [s]. RecordError on a non-zero exit or an output that is not JSON."""
    if not argv or argv[0] != "parksim":
        raise RecordError("the command after -- must start with parksim (e.g. -- parksim closed-loop ... --json)")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "parksim.cli", *argv[1:]], stdout=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RecordError(f"`{user_command(argv)}` exited with status {r.returncode}; nothing written")
    try:
        return json.loads(r.stdout), wall
    except json.JSONDecodeError as e:
        raise RecordError(f"`{user_command(argv)}` printed no JSON ({e.msg} at line {e.lineno}; add --json, and "
                          "--quiet where the command prints progress); nothing written") from None


def make_record(output: object, command: str, commit: str, dirty: bool, machine_: dict, wall_s: float | None,
                title: str | None = None, inputs: list[str] | None = None) -> dict:
    """A ``parksim.result/1`` record (module docstring)."""
    rec = {"schema": SCHEMA, "title": title, "command": command, "commit": commit, "dirty": bool(dirty),
           "machine": machine_, "wall_s": None if wall_s is None else round(float(wall_s), 3)}
    if inputs:
        rec["inputs"] = [str(x) for x in inputs]
    rec["output"] = output
    return rec


def write_atomic(path: Path, record: dict) -> None:
    """Write ``record`` as JSON to ``path`` through a temporary file beside it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(record, f, indent=1, allow_nan=False)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="record_result.py", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="usage with a command: record_result.py --out FILE [--title T] -- parksim ...")
    ap.add_argument("--out", required=True, type=Path, help="the result file (results/<section>/<name>.json)")
    ap.add_argument("--title", help="the row's name on the results page (default: the planner / file name)")
    ap.add_argument("--input", action="append", metavar="TEXT", help="what made the command's input, e.g. "
                    "\"parksim generate --tasks 562 --seed 0 --out D562 (commit 38f1c86)\" (repeatable)")
    ap.add_argument("--from-file", type=Path, metavar="F", help="record this JSON output instead of running a command")
    ap.add_argument("--command", help="with --from-file: the command line that wrote it (\"parksim ...\")")
    ap.add_argument("--commit", help="with --from-file: the commit it ran on")
    ap.add_argument("--dirty", action="store_true", help="with --from-file: it ran with uncommitted .py changes")
    ap.add_argument("--wall-s", type=float, help="with --from-file: its wall time [s]")
    ap.add_argument("--yardstick-s", type=float, help="with --from-file: the yardstick of the machine it ran on "
                                                      "(default: measured here)")
    ap.add_argument("--cpu", help="with --from-file: that machine's CPU model (default: this one's)")
    ap.add_argument("--cores", type=int, help="with --from-file: that machine's cores (default: this one's)")
    return ap


def record(argv: list[str]) -> Path:
    """Parse ``argv`` (this script's arguments), record, return the file written; RecordError otherwise."""
    own, command = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    ap = _parser()
    a = ap.parse_args(own)
    given = [f"--{k.replace('_', '-')}" for k in ("command", "commit", "wall_s", "yardstick_s", "cpu", "cores")
             if getattr(a, k) is not None] + (["--dirty"] if a.dirty else [])
    if a.from_file is None:
        if not command:
            raise RecordError("give the command after -- (-- parksim ... --json), or --from-file F")
        if given:
            raise RecordError(f"{', '.join(given)}: only with --from-file")
        commit, dirty = git_head(), git_dirty()
        yardstick = _yardstick_fn()
        y0 = yardstick()
        output, wall = run_parksim(command)
        record_ = make_record(output, user_command(command), commit, dirty, machine(min(y0, yardstick())), wall,
                              a.title, a.input)
    else:
        if command:
            raise RecordError("--from-file records a file: no command after --")
        if not a.command or not a.command.strip() or not a.commit:
            raise RecordError("--from-file needs --command \"parksim ...\" and --commit HASH")
        try:
            output = json.loads(a.from_file.read_text(encoding="utf-8"))
        except OSError as e:
            raise RecordError(f"cannot read {a.from_file}: {e.strerror or e}") from None
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise RecordError(f"{a.from_file} is not JSON") from None
        y = a.yardstick_s if a.yardstick_s is not None else _yardstick_fn()()
        record_ = make_record(output, a.command.strip(), resolve_commit(a.commit), a.dirty,
                              machine(y, a.cpu, a.cores), a.wall_s, a.title, a.input)
    write_atomic(a.out, record_)
    return a.out


def main(argv: list[str] | None = None) -> int:
    try:
        out = record(sys.argv[1:] if argv is None else argv)
    except RecordError as e:
        print(f"record_result: error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
