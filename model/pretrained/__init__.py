"""Planners that ship with the package, loadable by name instead of a path.

    parksim closed-loop --checkpoint sunnyparking-cpu --slots heldout --spawns 0,8,16,24,32 --seeds 100
    parksim evaluate --checkpoint sunnyparking-cpu --data DIR

Each shipped planner is ``NAME.pt`` in this folder (a slim ``parksim.model/1`` checkpoint: config, weights,
calibration and provenance, no optimiser state; made by ``parksim export-planner``) with its model card
beside it: ``NAME.md`` for people and ``NAME.json`` for the figures (``card(NAME)``), which
``tests/test_pretrained.py`` checks against what ``parksim evaluate`` gives now.

This room imports nothing of ours: ``model.predict.load_checkpoint`` resolves names through it.
"""

from __future__ import annotations

import json
from pathlib import Path

PRETRAINED_DIR = Path(__file__).resolve().parent


def names() -> list[str]:
    """The shipped planners' names (``sunnyparking-cpu``, ...), sorted."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))


def is_pretrained(ref) -> bool:
    """Whether ``ref`` names a shipped planner (a name, not a path: no ``/`` and no ``.pt``)."""
    s = str(ref)
    return "/" not in s and not s.endswith(".pt") and (PRETRAINED_DIR / f"{s}.pt").is_file()


def resolve_checkpoint(ref) -> Path:
    """The file of ``ref``: a shipped planner's name -> its ``.pt`` in this folder; anything else -> ``Path(ref)``
    unchanged (a missing file is the loader's error to report)."""
    return PRETRAINED_DIR / f"{ref}.pt" if is_pretrained(ref) else Path(ref)


def card(name: str) -> dict:
    """The model card figures of the shipped planner ``name`` (``NAME.json``); KeyError when none ships."""
    path = PRETRAINED_DIR / f"{name}.json"
    if not path.is_file():
        raise KeyError(f"no model card for {name!r}; shipped planners: {', '.join(names()) or 'none'}")
    return json.loads(path.read_text())
