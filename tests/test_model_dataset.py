"""The Dataset over episodes and its preprocessed cache (model.data.dataset)."""

import os
from dataclasses import replace

import numpy as np
import pytest
import torch

from model.data.dataset import EpisodeCache, EpisodeDataset, EpochSampler, load_split
from model.data.features import prepare_images
from model.data.samples import future_targets, sample_frames, target_in_ego
from model.data.synthetic import NpzEpisodeReader, write_synthetic_episode, write_synthetic_mcap
from model.presets import get_config

CFG = get_config("tiny")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture
def npz_dir(tmp_path):
    for s in range(3):
        write_synthetic_episode(tmp_path / f"ep{s}.npz", s, shots=2 + s % 2, split="val" if s == 2 else "train")
    return tmp_path


def _cache(d, cfg=CFG):
    return EpisodeCache(d / "cache", cfg, NpzEpisodeReader)


def test_items_are_the_samples_of_the_episodes(npz_dir):
    eps = _cache(npz_dir).episodes(sorted(npz_dir.glob("*.npz")))
    ds = EpisodeDataset(eps, CFG)
    reader = NpzEpisodeReader(npz_dir / "ep1.npz")
    tl = reader.timeline()
    frames = sample_frames(tl.valid, CFG.data.frame_stride)
    assert [e.n_samples for e in eps][1] == len(frames)
    assert len(ds) == sum(e.n_samples for e in eps)
    i = eps[0].n_samples + 4  # the fifth sample of episode 1
    item = ds[i]
    j = int(frames[4])
    assert item["episode"] == 1 and item["frame"] == j and item["shots"] == 3
    ft = future_targets(tl.pose, tl.motion, tl.valid, j, CFG.data.horizon)
    assert np.array_equal(item["waypoints"], ft.waypoints) and np.array_equal(item["valid"], ft.valid)
    assert np.array_equal(item["motion"], ft.motion)
    goal = np.array([reader.scenario["goal"][k] for k in ("x", "y", "yaw")])
    assert np.allclose(item["target"], target_in_ego(goal, tl.pose[j]))  # no noise outside training
    frame = next(f for f in reader.frames() if f.index == j)
    assert np.array_equal(item["images"], prepare_images(frame.rgb, CFG.data))
    assert item["bev_index"].shape == (4, CFG.data.n_depth_bins) + CFG.data.feature_hw


def test_training_noise_is_seeded_by_epoch_and_index(npz_dir):
    eps = _cache(npz_dir).episodes(sorted(npz_dir.glob("*.npz")), split="train")
    clean, noisy = EpisodeDataset(eps, CFG), EpisodeDataset(eps, CFG, train=True, seed=3)
    d = noisy[(0, 5)]["target"] - clean[5]["target"]
    assert np.all(np.abs(d[:2]) <= 0.3 + 1e-6) and abs(d[2]) <= np.radians(2) + 1e-6 and np.any(d != 0)
    assert np.array_equal(noisy[(0, 5)]["target"], noisy[(0, 5)]["target"])
    assert not np.array_equal(noisy[(0, 5)]["target"], noisy[(1, 5)]["target"])


def test_split_selection_and_cache_reuse(npz_dir):
    paths = sorted(npz_dir.glob("*.npz"))
    cache = _cache(npz_dir)
    train = cache.episodes(paths, split="train")
    val = cache.episodes(paths, split="val")
    assert [e.source for e in val] == [str(paths[2])] and len(train) == 2
    stamp = os.stat(train[0].prefix + ".npz").st_mtime_ns
    again = _cache(npz_dir).episodes(paths, split="train")  # a new cache object reads index.json
    assert again == train and os.stat(train[0].prefix + ".npz").st_mtime_ns == stamp


def test_links_to_one_file_share_one_entry_made_once(npz_dir, monkeypatch):
    import model.data.dataset as D

    links = npz_dir / "links"
    links.mkdir()
    for k in range(3):
        os.symlink(npz_dir / "ep0.npz", links / f"copy{k}.npz")
    made = []
    real = D._preprocess_job
    monkeypatch.setattr(D, "_preprocess_job", lambda job: made.append(job[0]) or real(job))
    eps = _cache(npz_dir).episodes([npz_dir / "ep0.npz", *sorted(links.glob("*.npz"))])
    assert len(made) == 1 and len(eps) == 4  # one preprocessing, four episodes of the same samples
    assert len({e.prefix for e in eps}) == 1 and len({e.source for e in eps}) == 4


def test_cache_key_follows_preprocessing_config_and_schema(npz_dir):
    a = _cache(npz_dir)
    b = _cache(npz_dir, replace(CFG, data=replace(CFG.data, image_width=64, image_height=48)))
    c = _cache(npz_dir, replace(CFG, data=replace(CFG.data, target_noise_xy=0.1)))  # not a preprocessing field
    assert a.root != b.root and a.root == c.root

    class OtherSchema(NpzEpisodeReader):
        SCHEMA_VERSION = "synthetic-2"

    assert EpisodeCache(npz_dir / "cache", CFG, OtherSchema).root != a.root


def test_a_changed_source_file_is_processed_again(npz_dir):
    path = npz_dir / "ep0.npz"
    cache = _cache(npz_dir)
    (first,) = cache.episodes([path])
    write_synthetic_episode(path, 99, shots=4)  # another trajectory under the same name
    os.utime(path, ns=(1, 1))
    (second,) = _cache(npz_dir).episodes([path])
    assert second.shots == 4 and second.n_samples != first.n_samples


def test_parallel_preprocessing_matches_serial(npz_dir):
    paths = sorted(npz_dir.glob("*.npz"))
    serial = EpisodeCache(npz_dir / "c1", CFG, NpzEpisodeReader).episodes(paths)
    par = EpisodeCache(npz_dir / "c2", CFG, NpzEpisodeReader).episodes(paths, workers=2)
    for a, b in zip(serial, par):
        assert np.array_equal(np.load(a.prefix + ".images.npy"), np.load(b.prefix + ".images.npy"))
        assert np.array_equal(np.load(a.prefix + ".depth.npy"), np.load(b.prefix + ".depth.npy"))


def test_epoch_sampler_is_deterministic_sharded_and_resumable():
    s = EpochSampler(10, seed=1)
    s.set_epoch(2)
    order = [i for _, i in s]
    assert sorted(order) == list(range(10)) and order != list(range(10))
    s.set_epoch(2, start=4)
    assert [i for _, i in s] == order[4:] and len(s) == 6
    shards = []
    for r in range(3):
        sr = EpochSampler(10, seed=1, rank=r, world=3)
        sr.set_epoch(2)
        shards.append([i for e, i in sr if e == 2])
    assert all(len(x) == 4 for x in shards) and set(sum(shards, [])) == set(range(10))
    s.set_epoch(3)
    assert [i for _, i in s] != order


def test_dataloader_workers_give_the_same_batches(npz_dir):
    eps = _cache(npz_dir).episodes(sorted(npz_dir.glob("*.npz")), split="train")
    ds = EpisodeDataset(eps, CFG, train=True)
    out = []
    for workers in (0, 2):
        sampler = EpochSampler(len(ds), seed=0)
        sampler.set_epoch(1)
        dl = torch.utils.data.DataLoader(ds, batch_size=4, sampler=sampler, num_workers=workers)
        out.append(next(iter(dl)))
    for k in ("images", "target", "waypoints", "motion", "valid"):
        assert torch.equal(out[0][k], out[1][k])


def test_real_episode_files_through_the_episode_reader(tmp_path):
    from datagen.dataset.reader import EpisodeReader

    write_synthetic_mcap(tmp_path / "a.mcap", 1, shots=3, split="train", width=200, height=150)
    eps = load_split(tmp_path, "train", CFG)
    assert len(eps) == 1 and eps[0].shots == 3
    ds = EpisodeDataset(eps, CFG)
    with EpisodeReader(tmp_path / "a.mcap") as ep:
        tl = ep.timeline()
        frames = sample_frames(tl.valid)
        assert len(ds) == len(frames)
        item = ds[2]
        ft = future_targets(tl.pose, tl.motion, tl.valid, int(frames[2]), CFG.data.horizon)
        assert np.allclose(item["waypoints"], ft.waypoints)
    # a damaged file gets the reader's one-line error
    raw = bytearray((tmp_path / "a.mcap").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / "b.mcap").write_bytes(bytes(raw))
    from parksim.errors import UserError
    with pytest.raises(UserError, match="b.mcap"):
        load_split(tmp_path, None, CFG)
