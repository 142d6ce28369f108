"""The benchmark's task suites: committed, versioned task lists whose digest goes into every result.

A suite file ``model/benchmark/suites/NAME.json`` holds ``{"schema": "parksim.suite/1", "name", "version",
"description", "tasks": [[slot, spawn, seed], ...]}``; its **digest** (:func:`suite_digest`) is the SHA-256
of its name, version and task list, so a result names exactly the tasks it ran. The suites:

* ``dev`` -- for tuning anything: the held-out slots H0-H15 x spawns 0, 8, 16, 24, 32 x scene seeds
  100-105 (480 tasks; seed 100's 80 are the reporting tasks of the results page);
* ``test`` -- for reporting only, never for tuning: 256 tasks on the held-out slots, drawn once by
  :func:`draw_test` (``python -m model.benchmark.suites --draw-test`` writes the same file again) with
  scene seeds from ``[TEST_SEED_LO, TEST_SEED_HI)``, a range no other code draws from: datasets use
  ``1000 * S + r`` (below it for every ``--seed`` under 4,000,000), DAgger ``[2^30, 2^31)``, the closed
  loop's defaults 100-105, the gym env below ``2^31``.

A suite may also be any file of that format (``--suite FILE.json``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from parksim.errors import UserError

SCHEMA = "parksim.suite/1"
SUITES_DIR = Path(__file__).resolve().parent / "suites"
TEST_SEED_LO, TEST_SEED_HI = 4_000_000_000, 4_100_000_000
TEST_DRAW_SEED = 20261225  # the generator seed of the one draw of the test suite
TEST_TASKS = 256
N_HELDOUT, N_SPAWNS = 16, 33


@dataclass(frozen=True)
class Suite:
    """A loaded suite: ``name``, ``version``, ``description``, ``tasks`` ((slot, spawn, seed), ...), ``digest``."""

    name: str
    version: int
    description: str
    tasks: tuple[tuple[str, int, int], ...]
    digest: str


def suite_digest(name: str, version: int, tasks) -> str:
    """SHA-256 (hex) of the suite's name, version and task list (canonical JSON)."""
    body = json.dumps({"name": name, "version": int(version), "tasks": [[str(s), int(j), int(k)] for s, j, k in tasks]},
                      separators=(",", ":"))
    return hashlib.sha256(body.encode()).hexdigest()


def names() -> list[str]:
    """The suites that ship (``model/benchmark/suites/*.json``)."""
    return sorted(p.stem for p in SUITES_DIR.glob("*.json"))


def load_suite(ref: str) -> Suite:
    """A shipped suite by name, or a suite file; a missing, unreadable or foreign one is a one-line UserError."""
    path = SUITES_DIR / f"{ref}.json" if ref in names() else Path(ref)
    if not path.is_file():
        raise UserError(f"unknown suite {ref!r}: use one of {', '.join(names())}, or a suite .json file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise UserError(f"{path}: not a suite file (not JSON)") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise UserError(f"{path}: not a suite file (schema {SCHEMA} expected)")
    try:
        tasks = tuple((str(s), int(j), int(k)) for s, j, k in data["tasks"])
        name, version = str(data["name"]), int(data["version"])
    except (KeyError, TypeError, ValueError):
        raise UserError(f"{path}: not a suite file (name, version and tasks [[slot, spawn, seed], ...] needed)") from None
    if not tasks or len(set(tasks)) != len(tasks):
        raise UserError(f"{path}: a suite needs at least one task, each once")
    return Suite(name, version, str(data.get("description", "")), tasks, suite_digest(name, version, tasks))


def dev_tasks() -> list[tuple[str, int, int]]:
    """The ``dev`` suite: held-out slots x spawns 0, 8, 16, 24, 32 x seeds 100-105."""
    return [(f"H{i}", j, s) for s in range(100, 106) for i in range(N_HELDOUT) for j in (0, 8, 16, 24, 32)]


def draw_test(n: int = TEST_TASKS, seed: int = TEST_DRAW_SEED) -> list[tuple[str, int, int]]:
    """The ``test`` suite's draw: ``n`` distinct (held-out slot, spawn, scene seed), each slot ``n / 16`` times,
    spawns and scene seeds uniform (seeds in ``[TEST_SEED_LO, TEST_SEED_HI)``) from ``default_rng(seed)``; a
    task whose spawn is not drivable (:attr:`parksim.tasks.Scene.spawn_issue`) is drawn again."""
    from parksim.tasks import Task, make_scene

    rng = np.random.default_rng(seed)
    out: list[tuple[str, int, int]] = []
    per_slot = -(-n // N_HELDOUT)
    for i in range(N_HELDOUT):
        k = 0
        while k < per_slot and len(out) < n:
            task = (f"H{i}", int(rng.integers(N_SPAWNS)), int(rng.integers(TEST_SEED_LO, TEST_SEED_HI)))
            if task in out or make_scene(Task(*task)).spawn_issue:
                continue
            out.append(task)
            k += 1
    return out


def write_suite(path: Path, name: str, version: int, description: str, tasks) -> None:
    """The suite file: its header keys, then one task a line."""
    head = json.dumps({"schema": SCHEMA, "name": name, "version": version, "description": description})[:-1]
    rows = ",\n".join("  " + json.dumps([str(s), int(j), int(k)]) for s, j, k in tasks)
    path.write_text(f"{head}, \"tasks\": [\n{rows}\n]}}\n")


DESCRIPTIONS = {
    "dev": "for tuning: held-out slots H0-H15 x spawns 0, 8, 16, 24, 32 x scene seeds 100-105",
    "test": "for reporting only, never for tuning: 256 held-out tasks drawn once (model.benchmark.suites.draw_test) "
            f"with scene seeds in [{TEST_SEED_LO}, {TEST_SEED_HI})",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="write the shipped suite files again (they must not change)")
    ap.add_argument("--draw-test", action="store_true", help="also draw and write the test suite")
    a = ap.parse_args(argv)
    write_suite(SUITES_DIR / "dev.json", "dev", 1, DESCRIPTIONS["dev"], dev_tasks())
    if a.draw_test:
        write_suite(SUITES_DIR / "test.json", "test", 1, DESCRIPTIONS["test"], draw_test())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
