"""Named configurations (model.configs)."""

import json

import pytest

from model.configs import ExperimentConfig
from model.presets import ABLATION_SETS, config_names, get_config


def test_every_name_resolves_and_round_trips_through_json():
    for name in config_names():
        cfg = get_config(name)
        assert cfg.name == name
        back = ExperimentConfig.from_dict(json.loads(cfg.to_json()))
        assert back == cfg


@pytest.mark.parametrize("s", sorted(ABLATION_SETS))
def test_ablation_sets_have_the_papers_flags(s):
    enc, ext, ss = ABLATION_SETS[s]
    cfg = get_config(f"cpu/{s}")
    assert cfg.model.target_encoding == enc
    assert cfg.model.predict_heading == ext and cfg.model.motion_branch == ext
    assert cfg.train.scheduled_sampling == ss
    assert (cfg.loss.motion_ce > 0) == ext


def test_models_and_aliases():
    assert get_config("cpu/parking_e2e").model == get_config("cpu/set1").model
    assert get_config("cpu").model == get_config("cpu/set7").model
    tf = get_config("cpu/transfuser")
    assert tf.model.kind == "transfuser" and not tf.model.motion_branch and not tf.model.predict_heading


def test_paper_preset_has_the_papers_sizes():
    p = get_config("paper")
    assert (p.bev.size, p.bev.res_x, p.train.batch_size, p.train.epochs) == (200, 0.1, 24, 30)
    assert (p.train.lr, p.train.min_lr, p.train.grad_clip) == (2e-4, 1e-6, 0.5)
    assert (p.data.n_depth_bins, p.data.horizon, p.tokens.n_bins, p.model.fourier_L) == (48, 30, 1200, 12)
    assert p.data.target_noise_xy == 0.3


@pytest.mark.parametrize("bad", ["gpu", "cpu/unknown", "paper/set9", ""])
def test_unknown_names_fail_with_the_known_ones(bad):
    with pytest.raises(ValueError, match="known"):
        get_config(bad)


def test_checks_in_post_init():
    from model.configs import DataConfig, ModelConfig
    with pytest.raises(ValueError):
        DataConfig(image_width=100, feature_stride=8)
    with pytest.raises(ValueError):
        ModelConfig(d_model=30, n_heads=4)
    with pytest.raises(ValueError):
        ExperimentConfig.from_dict({"model": {"no_such_key": 1}})
