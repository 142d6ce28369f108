"""``parksim dagger`` (model.dagger): task draws, the settings, and one small round end to end on a tiny
generated dataset and a tiny checkpoint -- the on-policy episodes, their expert labels, the loader, the
fine-tuned checkpoint, rounds.json, resuming after a kill and determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from datagen.dataset import schema as S
from datagen.dataset.reader import EpisodeReader
from model.dagger import config as C
from model.dagger import loop as L
from model.dagger.cli import parse_beta, register
from parksim.errors import UserError


# ---------------------------------------------------------------------------------------------- fast checks
def test_parse_probe_and_beta():
    assert C.parse_probe("0,5,H3:16") == (("0", 0), ("5", 0), ("H3", 16))
    assert C.parse_probe(" h2:4 ") == (("H2", 4),)
    for bad in ("", "x", "3:-1", "0,,1"):
        with pytest.raises(UserError):
            C.parse_probe(bad)
    assert parse_beta("0.5") == (0.5, 0.5)
    assert parse_beta("1,0.25") == (1.0, 0.25)
    for bad in ("a", "0.5,0.5,0.5"):
        with pytest.raises(UserError):
            parse_beta(bad)


def test_config_checks_and_beta_schedule():
    cfg = C.DaggerConfig(beta0=0.8, beta_decay=0.5)
    assert [cfg.beta(r) for r in range(3)] == pytest.approx([0.8, 0.4, 0.2])
    for bad in (dict(beta0=1.5), dict(beta_decay=-0.1), dict(rounds=0), dict(tasks_per_round=0),
                dict(max_steps=0), dict(max_time=0.0), dict(seed=-1), dict(workers=0), dict(lr=0.0),
                dict(lr=float("inf"))):
        with pytest.raises(UserError):
            C.DaggerConfig(**bad)
    from model.closed_loop.follower_config import PRESETS, FollowerConfig

    with pytest.raises(UserError, match="follower must be a FollowerConfig"):
        C.DaggerConfig(follower="default")
    follower = FollowerConfig.resolve("dagger", ["guard=on", "guard.margin=0.2"])
    lc = C.DaggerConfig(max_time=30.0, follower=follower).loop_config()  # the follower reaches the loop
    assert (lc.max_time, lc.follower, lc.compare_expert) == (30.0, follower, False)
    assert C.DaggerConfig().loop_config().follower == PRESETS["dagger"]


def test_round_tasks_are_training_tasks_with_fresh_seeds():
    a = L.round_tasks(7, 0, 6, exclude=set())
    assert a == L.round_tasks(7, 0, 6, exclude=set())  # a function of (seed, round)
    assert a != L.round_tasks(7, 1, 6, exclude=set())
    assert a != L.round_tasks(8, 0, 6, exclude=set())
    for t in a:
        assert t.slot in C.TRAIN_SLOTS and C.SEED_LO <= t.seed < C.SEED_HI and t.seed != C.EVAL_SEED
    # a seed the dataset used is never drawn: excluding the first draw's seed moves it on
    b = L.round_tasks(7, 0, 6, exclude={a[0].seed})
    assert a[0].seed not in {t.seed for t in b}


def test_round_tasks_on_chosen_slots():
    # all 16 slots: exactly the tasks of before the option; a subset: only its slots, still fresh seeds
    assert L.round_tasks(7, 0, 6, exclude=set(), slots=C.TRAIN_SLOTS) == L.round_tasks(7, 0, 6, exclude=set())
    row2 = L.round_tasks(7, 0, 12, exclude=set(), slots=C.parse_slots("8-15"))
    assert {t.slot for t in row2} <= {str(k) for k in range(8, 16)} and len({t.slot for t in row2}) > 3
    assert all(C.SEED_LO <= t.seed < C.SEED_HI for t in row2)
    assert C.parse_slots("0,3,5-7,3") == ("0", "3", "5", "6", "7")
    for bad in ("8-", "x", "9-8", ""):
        with pytest.raises(UserError, match="--slots"):
            C.parse_slots(bad)
    for bad in (("16",), (), ("3", "3"), ("H3",)):
        with pytest.raises(UserError, match="--slots"):
            C.DaggerConfig(slots=bad)
    d = C.DaggerConfig(slots=("8", "9")).to_dict()
    assert d["slots"] == ["8", "9"] and C.DaggerConfig(**{**d, "probe": ()}).slots == ("8", "9")


def test_link_union_repeats_the_on_policy_episodes(tmp_path):
    from model.data.dataset import find_episodes

    data, rnd = tmp_path / "data", tmp_path / "round_0"
    for d, names in ((data / "episodes", ("a.mcap", "b.mcap")), (rnd / "episodes", ("c.mcap",))):
        d.mkdir(parents=True)
        for n in names:
            (d / n).write_bytes(n.encode())
    assert L.link_union(data, [rnd], tmp_path / "u1") == 3
    assert L.link_union(data, [rnd], tmp_path / "u3", repeat=3) == 5
    links = find_episodes(tmp_path / "u3")
    assert sorted(p.relative_to(tmp_path / "u3").parts[0] for p in links) == [
        "base", "base", "round_0", "round_0_copy1", "round_0_copy2"]
    assert {p.resolve() for p in links if p.name == "c.mcap"} == {(rnd / "episodes" / "c.mcap").resolve()}
    assert C.DaggerConfig(onpolicy_repeat=4).to_dict()["onpolicy_repeat"] == 4
    for bad in (0, -2, 1.5, True):
        with pytest.raises(UserError, match="--onpolicy-repeat"):
            C.DaggerConfig(onpolicy_repeat=bad)


def test_dataset_seeds_from_episode_names(tmp_path):
    for name in (S.episode_name(0, "3", 12, 1001, "steady"), S.episode_name(1, "4", 2, 7, "hasty")):
        (tmp_path / "episodes").mkdir(exist_ok=True)
        (tmp_path / "episodes" / name).write_bytes(b"")
    assert L.dataset_seeds(tmp_path) == {1001, 7}


# ---------------------------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def tiny(tmp_path_factory, run_parksim):
    """A 2-episode dataset with cameras and a tiny SunnyParking trained 2 steps on it."""
    from model.training.cli import register as register_train

    root = tmp_path_factory.mktemp("dagger")
    data = root / "data"
    run_parksim("generate", "--tasks", "2", "--out", str(data), "--workers", "2", "--quiet")
    run = root / "run"
    import argparse

    parser = argparse.ArgumentParser(prog="parksim")
    register_train(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["train", "--data", str(data), "--config", "tiny", "--out", str(run), "--max-steps", "2",
                              "--loader-workers", "0", "--procs", "1", "--quiet"])
    threads = torch.get_num_threads()
    try:
        assert args.func(args) == 0
    finally:
        torch.set_num_threads(threads)
    return data, run / "checkpoint_last.pt", root


def _argv(ckpt, data, out, *extra):
    return ["dagger", "--checkpoint", ckpt, "--data", data, "--out", out, "--rounds", "1", "--tasks-per-round", "1",
            "--max-steps", "2", "--max-time", "2", "--probe", "0", "--seed", "3", "--quiet", *extra]


@pytest.fixture(scope="module")
def one_round(tiny, run_command):
    data, ckpt, root = tiny
    out = root / "dagger_a"
    assert run_command(register, _argv(ckpt, data, out)) == 0
    return out


def _weights(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)["model"]


@pytest.mark.slow
def test_one_round_episodes_labels_checkpoint_table(tiny, one_round):
    from model.closed_loop.control import tracking_profile
    from model.closed_loop.oracle import expert_targets, label_motion
    from model.configs import ExperimentConfig
    from model.data.dataset import EpisodeDataset, load_split
    from model.predict import Planner, load_checkpoint
    from parksim.tasks import Task, make_scene
    from parksim.vehicle import Gear, VehicleState

    data, ckpt, root = tiny
    out = one_round
    eps = sorted((out / "round_0" / "episodes").glob("*.mcap"))
    assert len(eps) == 1
    with EpisodeReader(eps[0]) as ep:
        md, tl, fut = ep.metadata, ep.timeline(), ep.expert_future()
        assert ep.cameras == S.CAMERAS
        n_img = sum(1 for fr in ep.frames(images=True, depth=False) if set(fr.rgb) == set(S.CAMERAS))
    assert md["schema_version"] == S.SCHEMA_VERSION == "2.4.0" and md["visual"]["name"] == "plain"
    assert md["source"] == S.SOURCE_ON_POLICY and md["dagger_round"] == 0 and md["dagger_beta"] == 0.5
    assert md["split"] == "train" and md["record_hz"] == 5.0 and md["config"]["label_start"] == "motion"
    assert md["slot"] in C.TRAIN_SLOTS and md["seed"] >= C.SEED_LO and md["seed"] == md["label_seed"]
    n = len(tl)
    assert n == 10 == n_img  # 2 s at 5 Hz, the four cameras every frame
    np.testing.assert_allclose(np.diff(tl.t), 0.2, atol=1e-9)
    assert fut.waypoints.shape == (n, 30, 3) and fut.motion.shape == (n, 30) and fut.valid.shape == (n, 30)
    assert fut.valid[:, 0].any()

    # the label of a recorded state is the expert's future recomputed from the recorded pose
    scene = make_scene(Task(md["slot"], md["spawn"], md["seed"]))
    prof = tracking_profile(md["driver"])
    for k in (0, n // 2, n - 1):
        # (a moving car's label starts in its motion: the recorded speed, road-wheel angle and gear)
        motion = label_motion(VehicleState(*tl.pose[k], v=tl.speed[k], steer=tl.steer[k], gear=Gear(tl.gear[k])))
        again = expert_targets(scene, tl.pose[k], prof, md["label_seed"], motion=motion)
        np.testing.assert_allclose(fut.waypoints[k], again.waypoints, atol=1e-6)
        np.testing.assert_array_equal(fut.motion[k], again.motion)
        np.testing.assert_array_equal(fut.valid[k], again.valid)

    # the loader trains on these labels (not the episode's own future)
    ck = load_checkpoint(ckpt)
    cfg = ExperimentConfig.from_dict(ck["config"])
    cached = load_split(out / "round_0" / "episodes", "train", cfg, cache_dir=root / "cache_test")
    ds = EpisodeDataset(cached, cfg)
    frames = np.flatnonzero(fut.valid[:, 0])[::cfg.data.frame_stride]
    assert len(ds) == len(frames)
    item = ds[len(ds) - 1]
    np.testing.assert_allclose(item["waypoints"], fut.waypoints[frames[-1], :cfg.data.horizon], atol=0)
    np.testing.assert_array_equal(item["valid"], fut.valid[frames[-1], :cfg.data.horizon])

    # the fine-tuned checkpoint loads, differs from the start, and is the final one
    new = out / "round_0" / "train" / "checkpoint_last.pt"
    Planner.from_checkpoint(new)
    w0, w1 = _weights(ckpt), _weights(new)
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)
    # fine-tuned from the checkpoint's weights (2 Adam steps move a weight by ~lr), not from a new init
    moved = max(float((w1[k] - w0[k]).abs().max()) for k in w0 if w0[k].is_floating_point() and "running" not in k)
    assert moved < 0.05
    assert all(torch.equal(a, b) for a, b in zip(_weights(new).values(),
                                                 _weights(out / "checkpoint_final.pt").values()))

    table = json.loads((out / "rounds.json").read_text())
    (row,) = table["rounds"]
    assert set(L.ROUND_COLUMNS) <= set(row)
    assert row["round"] == 0 and row["beta"] == 0.5 and row["episodes"] == 1 and row["frames"] == n
    assert row["train_steps"] == 2 and row["probe_tasks"] + row["probe_outcomes"].count(None) == 1
    assert row["l2_1s_m"] is not None and row["l2_1s_m"] > 0
    assert table["initial_probe"]["tasks"] <= 1


@pytest.mark.slow
def test_resume_after_kill_matches_and_same_seed_same_bytes(tiny, one_round, run_command, monkeypatch):
    data, ckpt, root = tiny
    out = root / "dagger_b"

    def killed(*a, **k):
        raise KeyboardInterrupt  # the process dies after the episodes, before fine-tuning

    with monkeypatch.context() as m:
        m.setattr(L, "finetune", killed)
        with pytest.raises(KeyboardInterrupt):
            run_command(register, _argv(ckpt, data, out))
    assert list((out / "round_0" / "episodes").glob("*.mcap")) and not (out / "round_0" / "round.json").exists()
    with pytest.raises(UserError, match="--resume"):
        run_command(register, _argv(ckpt, data, out))
    with pytest.raises(UserError, match="other settings"):
        run_command(register, _argv(ckpt, data, out, "--resume", "--max-time", "3"))
    assert run_command(register, _argv(ckpt, data, out, "--resume")) == 0

    a_eps = sorted((one_round / "round_0" / "episodes").glob("*.mcap"))
    b_eps = sorted((out / "round_0" / "episodes").glob("*.mcap"))
    assert [p.name for p in a_eps] == [p.name for p in b_eps]
    for pa, pb in zip(a_eps, b_eps):
        assert pa.read_bytes() == pb.read_bytes()
    wa, wb = _weights(one_round / "checkpoint_final.pt"), _weights(out / "checkpoint_final.pt")
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    ra = json.loads((one_round / "rounds.json").read_text())["rounds"]
    rb = json.loads((out / "rounds.json").read_text())["rounds"]
    assert ra == rb


@pytest.mark.slow
def test_a_round_fine_tuned_on_two_processes(tiny, one_round, run_command):
    """``--procs 2``: the same collection (episode bytes) as one process, fine-tuned by DDP over two CPU
    processes from the checkpoint's weights; a run of one process does not resume as one of two."""
    data, ckpt, root = tiny
    out = root / "dagger_ddp"
    assert run_command(register, _argv(ckpt, data, out, "--procs", "2")) == 0
    a_eps = sorted((one_round / "round_0" / "episodes").glob("*.mcap"))
    b_eps = sorted((out / "round_0" / "episodes").glob("*.mcap"))
    assert [p.name for p in a_eps] == [p.name for p in b_eps] and a_eps
    assert all(pa.read_bytes() == pb.read_bytes() for pa, pb in zip(a_eps, b_eps))
    summary = json.loads((out / "round_0" / "train" / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 2
    (row,) = json.loads((out / "rounds.json").read_text())["rounds"]
    assert row["train_steps"] == 2
    w0, w2 = _weights(ckpt), _weights(out / "checkpoint_final.pt")
    moved = max(float((w2[k] - w0[k]).abs().max()) for k in w0 if w0[k].is_floating_point() and "running" not in k)
    assert 0 < moved < 0.05  # fine-tuned from the checkpoint's weights
    with pytest.raises(UserError, match="other settings \\(procs\\)"):
        run_command(register, _argv(ckpt, data, one_round, "--resume", "--procs", "2"))
    with pytest.raises(UserError, match="--procs"):
        run_command(register, _argv(ckpt, data, root / "dagger_bad", "--procs", "0"))


@pytest.mark.slow
def test_resume_adds_rounds_to_a_finished_run(tiny, one_round, run_command):
    """``--resume --rounds 2`` on a finished 1-round run keeps round 0 and runs round 1 from its weights;
    fewer rounds than are finished is a user error, as is any other changed setting."""
    import shutil

    data, ckpt, root = tiny
    out = root / "dagger_more"
    shutil.copytree(one_round, out, symlinks=True)
    argv = _argv(ckpt, data, out, "--resume")
    argv[argv.index("--rounds") + 1] = "2"
    with pytest.raises(UserError, match="other settings \\(max_time\\)"):
        run_command(register, [*argv, "--max-time", "3"])
    assert run_command(register, argv) == 0
    rows = json.loads((out / "rounds.json").read_text())["rounds"]
    assert [r["round"] for r in rows] == [0, 1] and rows[1]["beta"] == 0.25
    assert rows[0] == json.loads((one_round / "rounds.json").read_text())["rounds"][0]
    w0, w1 = _weights(one_round / "checkpoint_final.pt"), _weights(out / "checkpoint_final.pt")
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)  # the final checkpoint is round 1's
    assert json.loads((out / "dagger.json").read_text())["dagger"]["rounds"] == 2
    with pytest.raises(UserError, match="2 finished rounds"):
        run_command(register, _argv(ckpt, data, out, "--resume"))


def test_resume_without_a_run_is_a_user_error(tmp_path, run_command):
    with pytest.raises(UserError):
        run_command(register, ["dagger", "--checkpoint", tmp_path / "none.pt", "--data", tmp_path, "--out",
                               tmp_path / "run", "--resume"])


@pytest.mark.slow
def test_a_round_on_ray_equals_the_local_one(tiny, one_round, run_command):
    """``--workers ray:local``: the collection rollouts and the probes as Ray tasks (the checkpoint shipped through
    the object store) write the same episode bytes, weights and table as the local processes."""
    pytest.importorskip("ray")
    from datagen.generation.ray_backend import shutdown

    data, ckpt, root = tiny
    out = root / "dagger_ray"
    try:
        assert run_command(register, _argv(ckpt, data, out, "--workers", "ray:local")) == 0
    finally:
        shutdown()
    a_eps = sorted((one_round / "round_0" / "episodes").glob("*.mcap"))
    b_eps = sorted((out / "round_0" / "episodes").glob("*.mcap"))
    assert [p.name for p in a_eps] == [p.name for p in b_eps] and a_eps
    assert all(pa.read_bytes() == pb.read_bytes() for pa, pb in zip(a_eps, b_eps))
    wa, wb = _weights(one_round / "checkpoint_final.pt"), _weights(out / "checkpoint_final.pt")
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    assert json.loads((one_round / "rounds.json").read_text())["rounds"] == \
        json.loads((out / "rounds.json").read_text())["rounds"]


@pytest.mark.slow
def test_collection_feeds_an_ego_input_planner_its_speed_and_gear(tiny, tmp_path, one_torch_thread):
    """A planner trained with ``DataConfig.ego_inputs`` (the ``closed_loop`` variant) gets the closed loop's own
    frame -- the car's speed and gear included -- during collection, the same as ``ModelPolicy`` gives it."""
    from model.closed_loop.runner import ClosedLoopConfig
    from model.dagger.collect import collect_episode
    from model.predict import Planner
    from model.presets import get_config
    from model.training.train import TrainOptions, train
    from parksim.tasks import Task, make_scene

    data, _, _ = tiny
    cfg = get_config("tiny/closed_loop")
    assert cfg.data.ego_inputs
    train(cfg, data, tmp_path / "run", TrainOptions(max_steps=1, progress=False, log=lambda *_: None,
                                                    cache_dir=tmp_path / "cache"))
    planner = Planner.from_checkpoint(tmp_path / "run" / "checkpoint_last.pt", device="cpu")
    ccfg = ClosedLoopConfig(max_time=1.0, compare_expert=False)
    rec = collect_episode(make_scene(Task("0", 0, 1 << 30), ccfg.sim), planner, ccfg, 0.0, [0, 0, 0, 1], 1 << 30)
    assert len(rec.ticks) >= 4 and not any(tk.expert_acted for tk in rec.ticks)
    assert all(np.isfinite(tk.pred).all() for tk in rec.ticks)
    # the follower's guard senses through the collection policy's cameras (DaggerConfig.follower)
    from model.closed_loop.follower_config import PRESETS

    gcfg = C.DaggerConfig(max_time=1.0, follower=PRESETS["default"]).loop_config()
    assert gcfg.follower.guard.enabled and not gcfg.compare_expert
    rec = collect_episode(make_scene(Task("0", 0, 1 << 30), gcfg.sim), planner, gcfg, 0.0, [0, 0, 0, 1], 1 << 30)
    assert len(rec.ticks) >= 4
    # committed labels with the expert acting at every tick (beta 1): the kept episode, followed, parks
    ecfg = ClosedLoopConfig(max_time=40.0, compare_expert=False)
    rec = collect_episode(make_scene(Task("10", 16, 100), ecfg.sim), planner, ecfg, 1.0, [0, 0, 0, 1], 100,
                          committed_labels=True)
    assert rec.outcome == "success", (rec.outcome, rec.reason)
    assert all(tk.expert_acted and tk.label.valid[0] for tk in rec.ticks[:-1])


def test_on_policy_false_stands_count_the_labels_that_move_where_the_planner_stands():
    from model.dagger.collect import Recording, Tick, no_label
    from model.data.samples import FutureTargets

    q = 30
    moving = np.zeros((q, 3), np.float32)
    moving[:, 0] = np.linspace(0.1, 3.0, q)  # the expert drives 3 m
    label = FutureTargets(moving, np.ones(q, np.int8), np.ones(q, bool))
    on_car = np.zeros((q, 3))
    on_car[:, 0] = 0.02
    ahead = np.zeros((q, 3))
    ahead[:, 0] = np.linspace(0.1, 2.0, q)
    ended = ahead.copy()  # its prediction ends after one waypoint 0.09 m ahead, held there: a stand
    ended[0, 0] = 0.09
    rec = Recording()
    for pred, valid, lab in [(on_car, np.ones(q, bool), label), (ahead, np.ones(q, bool), label),
                             (ended, np.arange(q) < 1, label), (on_car, np.ones(q, bool), no_label())]:
        rec.ticks.append(Tick(0.0, (0.0,) * 7, 3, 1.0, lab, pred, False, pred_valid=valid))
    # 3 labelled ticks, all moving; the first stands on the car, the third ends 0.09 m ahead (< 0.1 m)
    assert rec.false_stands() == (3, 2)
    assert L._stand_rate([{"moving": 3, "false_stands": 2}, {"moving": 1, "false_stands": 0}]) == 0.5
    assert L._stand_rate([{"l2_1s_m": []}]) is None  # rows from before the counts
    assert "stands" in L.format_table([{"round": 0, "beta": 0.5, "episodes": 1, "frames": 2, "l2_1s_m": 0.3,
                                        "false_stand_rate": 0.25, "collect_success": 0.0, "probe_success": None,
                                        "probe_tasks": 0, "train_steps": 1}])
