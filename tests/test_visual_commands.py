"""``--visual`` in ``generate``, ``closed-loop``, ``benchmark`` and ``dagger``: the look reaches every scene
those commands render, every generated episode carries its look, the default ``plain`` changes nothing, and
a bad name is a one-line error that writes nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from datagen.dataset.reader import EpisodeReader
from datagen.generation import job
from datagen.generation.generate import GenerateOptions, generate, raw_spec
from model.closed_loop.runner import ClosedLoopConfig, config_dict
from model.closed_loop.task import task_scene
from model.dagger.config import DaggerConfig
from parksim.cli import main
from parksim.errors import UserError
from parksim.visual import HELD_OUT, PLAIN, scene_look

FAST = dict(sim_preset="fast", record_hz=2.5, batch_size=8, progress=False, workers=1)


def scene_look_of(slot: str, spawn: int, seed: int):
    """The ``varied`` look of the task's scene."""
    from parksim.tasks import task_scene as scene_of

    return scene_of(slot, spawn, seed, visual="varied").visual


def _rgb(path) -> list[dict[str, np.ndarray]]:
    with EpisodeReader(path) as ep:
        return [fr.rgb for fr in ep.frames(images=True, depth=False)]


@pytest.fixture(scope="module")
def plain_and_varied(tmp_path_factory):
    root = tmp_path_factory.mktemp("looks")
    for name in ("plain", "varied"):
        generate(GenerateOptions(tasks=2, out=root / name, seed=0, visual=name, **FAST))
    return root / "plain", root / "varied"


def test_a_varied_generate_stores_each_episodes_look_and_draws_other_frames(plain_and_varied):
    plain, varied = plain_and_varied
    assert json.loads((varied / "run.json").read_text())["visual"] == "varied"
    assert "visual" not in json.loads((plain / "run.json").read_text())
    files = sorted((varied / "episodes").glob("*.mcap"))
    assert len(files) == 2 and [p.name for p in files] == [p.name for p in sorted((plain / "episodes").glob("*.mcap"))]
    for path in files:
        with EpisodeReader(path) as ep:
            md, look, pose = ep.metadata, ep.visual(), ep.timeline().pose
            assert md["config"]["sim"]["visual"] == "varied" and ep.summary()["visual"] == "varied"
        assert look == scene_look_of(md["slot"], md["spawn"], md["seed"]) and look.name == "varied" and look != PLAIN
        with EpisodeReader(plain / "episodes" / path.name) as ep:
            assert ep.visual() == PLAIN and ep.metadata["visual"]["name"] == "plain"
            assert np.array_equal(ep.timeline().pose, pose)  # the same drive under either look
        p, v = _rgb(plain / "episodes" / path.name), _rgb(path)
        assert len(p) == len(v) > 0
        for fp, fv in zip(p, v):
            for cam in fp:
                assert np.abs(fp[cam].astype(int) - fv[cam].astype(int)).mean() > 2.0, cam


def test_the_look_of_a_scene_is_the_looks_draw_for_its_seed_and_slot():
    spec = raw_spec(3, 0, job.driver_names())
    scene = spec.scene("fast", "varied")
    assert scene.visual == scene_look("varied", spec.seed, scene.slot.index) and scene.visual.name == "varied"
    assert spec.scene("fast").visual == PLAIN and spec.scene("fast", "dusk").visual == HELD_OUT["dusk"]
    with pytest.raises(UserError, match="unknown look 'sunset'"):
        GenerateOptions(tasks=1, out="x", visual="sunset")


def test_closed_loop_and_dagger_configs_carry_the_look():
    cfg = ClosedLoopConfig(visual="overcast")
    scene, _ = task_scene(("3", 16, 100), cfg)
    assert cfg.sim.visual == "overcast" and scene.visual == HELD_OUT["overcast"]
    assert config_dict(cfg)["visual"] == "overcast" and config_dict(ClosedLoopConfig())["visual"] == "plain"
    assert task_scene(("3", 16, 100), ClosedLoopConfig())[0].visual == PLAIN
    with pytest.raises(UserError, match="unknown look"):
        ClosedLoopConfig(visual="sunset")
    d = DaggerConfig(visual="varied")
    assert d.loop_config().visual == "varied" and d.to_dict()["visual"] == "varied"
    assert "visual" not in DaggerConfig().to_dict() and DaggerConfig(**DaggerConfig(visual="dusk").to_dict()).visual == "dusk"
    with pytest.raises(UserError, match="unknown look"):
        DaggerConfig(visual="sunset")


@pytest.mark.parametrize("argv, out", [
    (["generate", "--tasks", "1", "--out", "{d}"], "{d}"),
    (["closed-loop", "--checkpoint", "expert", "--slots", "3", "--spawns", "16", "--video", "{d}"], "{d}"),
    (["benchmark", "--checkpoint", "expert", "--report", "{d}/r.md"], "{d}"),
    (["dagger", "--checkpoint", "x.pt", "--data", "{d}", "--out", "{d}/run"], "{d}"),
    (["render", "--slot", "3", "--out", "{d}/v.png"], "{d}"),
    (["task", "--slot", "3", "--export", "{d}/t.json"], "{d}"),
])
def test_a_bad_look_is_one_line_and_writes_nothing(argv, out, tmp_path, capsys):
    d = tmp_path / "out"
    argv = [a.format(d=d) for a in argv] + ["--visual", "sunset"]
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1, err
    assert err[0] == "parksim: error: unknown look 'sunset' (--visual); choose one of plain, varied, dusk, overcast"
    assert not (tmp_path / "out").exists()
