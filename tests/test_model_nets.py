"""Networks: incremental decoding, shapes, every variant trains a step and predicts (model.nets.layers, yukui, baselines)."""

import numpy as np
import pytest
import torch

from model.data.synthetic import synthetic_batch as _synthetic_batch
from model.nets.factory import build_model
from model.nets.layers import Decoder
from model.presets import get_config
from model.training.losses import compute_losses

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def synthetic_batch(cfg, b=2, seed=0):
    return _synthetic_batch(cfg, b, np.random.default_rng(seed))


def test_incremental_decoding_equals_the_causal_pass():
    torch.manual_seed(0)
    dec = Decoder(2, 32, 4, 2, dropout=0.0).eval()
    x, mem = torch.randn(3, 7, 32), torch.randn(3, 11, 32)
    full = dec(x, mem, causal=True)
    caches = dec.start(mem)
    steps = torch.cat([dec.step(x[:, i:i + 1], caches) for i in range(7)], 1)
    assert torch.allclose(full, steps, atol=1e-5)


def test_rowwise_steps_do_not_depend_on_the_batch_beside_a_sample():
    torch.manual_seed(0)
    dec = Decoder(2, 32, 4, 2, dropout=0.0).eval()
    x, mem = torch.randn(5, 4, 32), torch.randn(5, 11, 32)

    def run(xs, ms):
        caches = dec.start(ms, rowwise=True)
        return torch.cat([dec.step(xs[:, i:i + 1], caches, rowwise=True) for i in range(xs.shape[1])], 1)

    with torch.no_grad():
        together = run(x, mem)
        for i in range(5):
            assert torch.equal(together[i:i + 1], run(x[i:i + 1], mem[i:i + 1]))
        assert torch.allclose(together, dec(x, mem, causal=True), atol=1e-5)


VARIANTS = ["tiny", "tiny/parking_e2e", "tiny/transfuser", "tiny/set2", "tiny/set3", "tiny/set5", "tiny/set8"]


@pytest.mark.parametrize("name", VARIANTS)
def test_every_variant_trains_a_step_and_predicts(name):
    cfg = get_config(name)
    torch.manual_seed(0)
    model = build_model(cfg)
    batch = synthetic_batch(cfg)
    p_teacher = 0.5 if cfg.train.scheduled_sampling else 1.0
    loss, parts = compute_losses(model(batch, p_teacher, torch.Generator().manual_seed(0)), batch, cfg)
    assert torch.isfinite(loss)
    assert ("motion_ce" in parts) == cfg.model.motion_branch
    assert ("token_ce" in parts) == (cfg.model.kind == "yukui")
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None for g in grads), "every parameter takes part in the loss"
    model.eval()
    out = model.predict({k: batch[k] for k in ("images", "target", "bev_index")})
    q = cfg.data.horizon
    assert out["waypoints"].shape == (2, q, 3) and out["valid"].shape == (2, q)
    assert torch.isnan(out["waypoints"][..., 2]).all() != cfg.model.predict_heading
    assert (out["motion_prob"] is not None) == cfg.model.motion_branch
    if out["motion_prob"] is not None:
        assert torch.allclose(out["motion_prob"].sum(-1), torch.ones(2, q))


def test_mixed_precision_forward_and_backward():
    """Autocast (bfloat16 on the CPU here, float16 on CUDA) keeps every loss finite and the splat in one dtype."""
    cfg = get_config("tiny")
    torch.manual_seed(0)
    model = build_model(cfg)
    batch = synthetic_batch(cfg)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, parts = compute_losses(model(batch), batch, cfg)
    loss.backward()
    assert torch.isfinite(loss) and all(torch.isfinite(torch.tensor(v)) for v in parts.values())
    model.eval()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model.predict(batch)
    assert torch.isfinite(out["waypoints"][..., :2]).all()


def test_predict_is_greedy_decoding_of_the_trained_distribution():
    """After overfitting one batch, the autoregressive prediction reproduces the training trajectory. (Hard
    labels and argmax decoding: a model that memorized two samples is too sensitive to its inputs to be fed
    anything but the exact tokens it was trained on.)"""
    from dataclasses import replace

    cfg = get_config("tiny")
    cfg = replace(cfg, model=replace(cfg.model, decode="argmax"), loss=replace(cfg.loss, token_sigma=0.0))
    torch.manual_seed(0)
    model = build_model(cfg)
    batch = synthetic_batch(cfg, b=2)
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    first = None
    for _ in range(150):
        loss, parts = compute_losses(model(batch), batch, cfg)
        first = first if first is not None else parts
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert parts["token_ce"] < 0.3 * first["token_ce"]
    assert parts["motion_ce"] < 0.3 * first["motion_ce"]
    model.eval()
    out = model.predict(batch)
    v = batch["valid"]
    err = (out["waypoints"][..., :2] - batch["waypoints"][..., :2]).norm(dim=-1)[v]
    assert float(err.mean()) < 0.3
    assert torch.equal(out["valid"], v)  # EOS predicted where the episode ends
    mot = torch.where(out["motion_prob"][..., 0] >= 0.5, 1, -1)
    directional = v & (batch["motion"] != 0)
    assert (mot[directional] == batch["motion"][directional].long()).float().mean() > 0.95


def test_greedy_decoding_rules():
    from dataclasses import replace

    cfg = get_config("tiny")
    t = cfg.tokens
    model = build_model(replace(cfg, model=replace(cfg.model, decode="argmax")))
    logits = torch.full((1, 1, 3, t.vocab), -30.0)
    logits[..., 0, 100] = 0.0  # x: two equally likely bins, 100 and 300, and an EOS slightly more likely than either
    logits[..., 0, 300] = 0.0
    logits[..., 0, t.eos] = 0.5
    logits[..., 1:, 700] = 5.0
    logits[..., 1:, t.eos] = 9.0  # y and theta never end the sequence
    tok = model._greedy(logits)
    assert tok[0, 0, 0].item() in (100, 300) and tok[0, 0, 1:].tolist() == [700, 700]  # EOS mass < value mass
    logits[..., 0, t.eos] = 1.0  # now EOS outweighs the value bins together (e > 2)
    assert model._greedy(logits)[0, 0, 0].item() == t.eos
    mean_model = build_model(replace(cfg, model=replace(cfg.model, decode="mean")))
    logits[..., 0, t.eos] = -30.0
    assert mean_model._greedy(logits)[0, 0, 0].item() == 200  # the expected value of bins 100 and 300
