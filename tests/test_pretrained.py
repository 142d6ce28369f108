"""The pretrained SunnyParking that ships with the package: loadable by name, small, and its model card's
figures are the ones `parksim evaluate` and `parksim closed-loop` give on the card's check set."""

import json
import math

import pytest
import torch

from model.predict import Planner, load_checkpoint
from model.pretrained import card, is_pretrained, names, resolve_checkpoint

NAME = "sunnyparking-cpu"


def test_the_pretrained_planner_ships_small_and_loads_by_name():
    assert NAME in names()
    path = resolve_checkpoint(NAME)
    assert path.is_file() and path.stat().st_size <= 10e6
    ck = load_checkpoint(NAME)
    assert "optimizer" not in ck and ck["provenance"]["code_version"]
    planner = Planner.from_checkpoint(NAME, device="cpu")
    c = card(NAME)
    assert planner.cfg.name == c["config"] and planner.name == c["variant"] in (
        "closed_loop", "closed_loop_nopause", "closed_loop_exact", "closed_loop_mirror", "closed_loop_reflect")
    assert sum(v.numel() for v in ck["model"].values()) == c["parameters"]
    for key in ("data", "train"):
        assert c["commands"][key].startswith("parksim ")
    assert (path.parent / f"{NAME}.md").is_file()


def test_names_and_paths_resolve_apart(tmp_path):
    assert is_pretrained(NAME) and not is_pretrained(f"{NAME}.pt") and not is_pretrained(f"./{NAME}")
    assert resolve_checkpoint(tmp_path / "x.pt") == tmp_path / "x.pt"
    with pytest.raises(KeyError, match="no model card"):
        card("no-such-planner")


def test_export_keeps_the_weights_and_drops_the_optimiser(tiny_checkpoint, tmp_path, run_parksim):
    out = tmp_path / "slim.pt"
    run_parksim("export-planner", "--checkpoint", str(tiny_checkpoint), "--out", str(out),
                "--provenance", json.dumps({"train": "parksim train ..."}))
    full, slim = torch.load(tiny_checkpoint, weights_only=True), torch.load(out, weights_only=True)
    assert "optimizer" in full and "optimizer" not in slim
    assert slim["provenance"]["train"] == "parksim train ..." and slim["provenance"]["source"] == str(tiny_checkpoint)
    assert full["model"].keys() == slim["model"].keys()
    assert all(torch.equal(full["model"][k], slim["model"][k]) for k in full["model"])
    r = run_parksim("export-planner", "--checkpoint", str(tmp_path / "missing.pt"), "--out", str(out), ok=False)
    assert r.returncode == 2 and "no such checkpoint" in r.stderr


def _close(a, b, what):
    if isinstance(a, float) or isinstance(b, float):
        assert a is not None and b is not None and math.isclose(a, b, rel_tol=1e-3, abs_tol=1e-4), (what, a, b)
    else:
        assert a == b, (what, a, b)


@pytest.mark.slow
@pytest.mark.usefixtures("needs_renderer", "one_torch_thread")
def test_the_cards_figures_are_what_evaluate_and_closed_loop_give_now(tmp_path, run_parksim):
    check = card(NAME)["check"]
    data = str(tmp_path / "check")
    cmds = {k: [data if a == "CHECK_DIR" else a for a in v] for k, v in check["commands"].items()}
    run_parksim(*cmds["generate"])
    ev = json.loads(run_parksim(*cmds["evaluate"]).stdout)
    for k, v in check["open_loop"].items():
        _close(ev[k], v, k)
    assert not {k for k in check["closed_loop_task"] if k.endswith("_ms_mean") or k.endswith("_ms_max")
                or k == "wall_s"}  # figures a seed fixes, not timings
    task = json.loads(run_parksim(*cmds["closed_loop"]).stdout)["tasks"][0]
    for k, v in check["closed_loop_task"].items():
        if k == "final_pose":
            assert all(math.isclose(a, b, abs_tol=1e-3) for a, b in zip(task[k], v, strict=True)), (task[k], v)
        elif k not in ("time_s",) or v is not None:
            _close(task[k], v, k)
