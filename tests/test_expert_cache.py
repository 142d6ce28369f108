"""The expert's comparison runs kept on disk (model.closed_loop.expert_cache)."""

import json

import pytest

from model.closed_loop import expert_cache as EC
from model.closed_loop import task as T
from model.closed_loop.config import ClosedLoopConfig
from model.closed_loop.results import ExpertRun

TASK = ("15", 16, 100)


def test_a_kept_run_is_read_back_and_equals_the_driven_one(tmp_path, monkeypatch):
    monkeypatch.setenv("PARKSIM_CACHE_DIR", str(tmp_path))
    cfg = ClosedLoopConfig(compare_expert=True)
    scene, _ = T.task_scene(TASK, cfg)
    driven = T._expert_run(scene, cfg, TASK[2])
    assert driven.outcome == "success"
    files = list((tmp_path / "expert_runs").rglob("*.json"))
    assert len(files) == 1 and json.loads(files[0].read_text())["gear_shifts"] == driven.gear_shifts

    def no_drive(*a, **k):
        raise AssertionError("the expert was driven again")

    monkeypatch.setattr(T, "drive", no_drive)
    assert T._expert_run(scene, cfg, TASK[2]) == driven  # read back, the same run
    with pytest.raises(AssertionError, match="driven again"):
        T._expert_run(scene, ClosedLoopConfig(expert_cache=False), TASK[2])  # the cache off: driven


def test_the_key_is_the_task_the_settings_and_the_code():
    cfg = ClosedLoopConfig()
    k = EC.run_key(TASK, cfg)
    assert k == EC.run_key(TASK, ClosedLoopConfig())  # a function of its inputs
    assert k != EC.run_key(("15", 17, 100), cfg)
    assert k != EC.run_key(TASK, ClosedLoopConfig(driver="cautious"))
    assert k != EC.run_key(TASK, ClosedLoopConfig(max_time=40.0))
    # the planner's follower is not the expert's: another planner follower, the same expert run
    from model.closed_loop.follower_config import PRESETS

    assert k == EC.run_key(TASK, ClosedLoopConfig(follower=PRESETS["basic"]))


def test_the_code_digest_changes_with_any_source_file(tmp_path, monkeypatch):
    for sub in EC.SOURCES:
        (tmp_path / sub).mkdir(parents=True)
        (tmp_path / sub / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(EC, "ROOT", tmp_path)
    EC.code_digest.cache_clear()
    try:
        first = EC.code_digest()
        (tmp_path / "datagen" / "a.py").write_text("x = 2\n")
        EC.code_digest.cache_clear()
        assert EC.code_digest() != first and len(first) == 64
    finally:
        EC.code_digest.cache_clear()


def test_failures_are_not_kept_and_a_broken_file_is_passed_over(tmp_path):
    cache = EC.ExpertRunCache(tmp_path)
    cache.put("ab" * 32, ExpertRun("planner_failure", None, 0.0, "initial plan: timeout"))
    assert cache.get("ab" * 32) is None and not list(tmp_path.rglob("*.json"))
    run = ExpertRun("success", 2, 20.5, "parked")
    cache.put("cd" * 32, run)
    assert cache.get("cd" * 32) == run
    (tmp_path / "cd" / ("cd" * 32 + ".json")).write_text("{trunc")
    assert cache.get("cd" * 32) is None
