"""``raw.jsonl`` of a generation directory: the phase-1 rows, one JSON object a line, appended in
completion order (:mod:`datagen.generation.generate` writes it, :mod:`datagen.generation.stats` reads it)."""

from __future__ import annotations

import json
from pathlib import Path


def load_rows(path: Path) -> dict[int, dict]:
    """Phase-1 rows by raw index; a torn last line (killed mid-write) is ignored."""
    rows: dict[int, dict] = {}
    if not path.exists():
        return rows
    with open(path) as f:
        for line in f:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and "index" in row:
                rows[int(row["index"])] = row
    return rows
