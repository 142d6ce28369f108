"""CLI start-up benchmark: wall time of ``parksim --help`` and ``parksim plan --help``, each in a fresh
process, as the user pays it on every call. Goal: median <= 1 s.

    python bench/bench_cli.py [--runs 15] [--exe PATH]

Each command runs ``--runs`` times (after one untimed warm-up run that fills the OS file cache) as
``python -c "from parksim.cli import main; ..."`` (what the ``parksim`` console script does), or
through ``--exe`` (e.g. ``.venv/bin/parksim``). Prints the median and p90 wall time of each, and as
the machine yardstick the time of a fixed pure-Python loop in this process (so figures from a busy
or a slower machine can be compared), and the load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

COMMANDS = (("--help",), ("plan", "--help"))
YARDSTICK_N = 2_000_000


def yardstick() -> float:
    """Seconds of a fixed pure-Python loop (integer arithmetic, 2e6 iterations), best of 3."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        acc = 0
        for i in range(YARDSTICK_N):
            acc = (acc + i * i) % 1_000_003
        best = min(best, time.perf_counter() - t0)
    return best


def time_command(argv: list[str], runs: int) -> list[float]:
    """Wall seconds of ``runs`` fresh runs of ``argv`` (output discarded; a non-zero exit is an error)."""
    out = []
    for i in range(runs + 1):
        t0 = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if i:  # the first run only warms the file cache
            out.append(time.perf_counter() - t0)
    return out


def p90(xs: list[float]) -> float:
    return statistics.quantiles(xs, n=10, method="inclusive")[-1] if len(xs) > 1 else xs[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15, help="timed runs of each command (default 15)")
    ap.add_argument("--exe", help="the parksim executable to time (default: this Python with parksim.cli)")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    base = [args.exe] if args.exe else [sys.executable, "-c", "import sys; from parksim.cli import main; sys.exit(main())"]
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; yardstick (pure-Python loop of "
          f"{YARDSTICK_N:,} iterations): {yardstick():.3f} s")
    worst = 0.0
    for cmd in COMMANDS:
        ts = time_command(base + list(cmd), args.runs)
        med = statistics.median(ts)
        worst = max(worst, med)
        print(f"parksim {' '.join(cmd):12s}: median {med:.3f} s, p90 {p90(ts):.3f} s, min {min(ts):.3f} s "
              f"({args.runs} runs)")
    print(f"goal median <= 1 s: {'met' if worst <= 1.0 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
