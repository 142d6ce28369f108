#!/usr/bin/env python3
"""Compare two behaviour fingerprints written by scripts/fingerprint.py.

    python scripts/fingerprint_diff.py before.json after.json [--info] [--strict] [--max N]

Prints one line per differing key of the ``fingerprint`` part (``DIFF path: A -> B``, or
``ONLY-A path`` / ``ONLY-B path`` for a key, or a whole subtree, present on one side) and exits 1
if there is any. A section present in only one file is reported once and counts as a difference
unless ``--common`` is given. ``--info`` also lists differences of the ``info`` part (code
versions, file sizes, channel ids, timings, ...) as ``info ...`` lines; those explain a diff and
never change the exit status unless ``--strict``. Uses only the standard library.
"""

from __future__ import annotations

import argparse
import json
import sys

# info keys that always differ between runs (wall-clock) and are never worth printing; any other
# info key with "wall" in its path is skipped too
NOISY_INFO = ("wall_s", "commands")


def short(v, n: int = 90) -> str:
    s = json.dumps(v, sort_keys=True) if not isinstance(v, str) else v
    return s if len(s) <= n else s[: n - 3] + "..."


def walk(a, b, path: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            q = f"{path}.{k}" if path else str(k)
            if k not in b:
                out.append(f"ONLY-A {q}")
            elif k not in a:
                out.append(f"ONLY-B {q}")
            else:
                walk(a[k], b[k], q, out)
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"DIFF {path}: length {len(a)} -> {len(b)}")
        for i, (u, v) in enumerate(zip(a, b)):
            walk(u, v, f"{path}[{i}]", out)
        return
    if a != b or type(a) is not type(b):
        out.append(f"DIFF {path}: {short(a)} -> {short(b)}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--info", action="store_true", help="also list differences of the info part")
    ap.add_argument("--strict", action="store_true", help="info differences count too (implies --info)")
    ap.add_argument("--common", action="store_true", help="compare only the sections both files have")
    ap.add_argument("--max", type=int, default=300, help="print at most this many lines per part (default 300)")
    args = ap.parse_args(argv)
    docs = []
    for p in (args.a, args.b):
        with open(p) as f:
            d = json.load(f)
        if not isinstance(d, dict) or "fingerprint" not in d:
            print(f"fingerprint_diff: {p} is not a fingerprint file", file=sys.stderr)
            return 2
        docs.append(d)
    A, B = docs
    fa, fb = A["fingerprint"], B["fingerprint"]
    lines: list[str] = []
    for sec in sorted(set(fa) | set(fb)):
        if sec not in fa or sec not in fb:
            if not args.common:
                lines.append(f"{'ONLY-A' if sec in fa else 'ONLY-B'} {sec} (whole section)")
            continue
        walk(fa[sec], fb[sec], sec, lines)
    for ln in lines[: args.max]:
        print(ln)
    if len(lines) > args.max:
        print(f"... and {len(lines) - args.max} more differing keys")

    info_lines: list[str] = []
    if args.info or args.strict:
        ia = {k: v for k, v in A.get("info", {}).items() if k not in NOISY_INFO}
        ib = {k: v for k, v in B.get("info", {}).items() if k not in NOISY_INFO}
        walk(ia, ib, "", info_lines)
        info_lines = [ln for ln in info_lines if "wall" not in ln.split(":")[0]]
        for ln in info_lines[: args.max]:
            print("info " + ln)
        if len(info_lines) > args.max:
            print(f"info ... and {len(info_lines) - args.max} more")

    touched = {ln.split()[1].split(".")[0].split("[")[0].rstrip(":") for ln in lines}
    same = [k for k in sorted(set(fa) & set(fb)) if k not in touched]
    print(f"# {len(lines)} differing fingerprint keys" + (f", {len(info_lines)} info" if info_lines else "")
          + f"; sections identical: {', '.join(same) or 'none'}", file=sys.stderr)
    return 1 if lines or (args.strict and info_lines) else 0


if __name__ == "__main__":
    raise SystemExit(main())
