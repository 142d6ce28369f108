"""Training losses. Every term ignores padding (waypoints past the episode's end).

* ``depth``    — cross-entropy of the depth bins per feature pixel against the min-pooled rendered depth
  (pixels without a valid depth in range are ignored).
* ``token_ce`` — cross-entropy of the serialized waypoint tokens (and of the EOS after the last valid one);
  with ``token_sigma`` > 0 against a Gaussian of that many bins around the true bin (soft labels).
* ``waypoint`` — the paper's L_waypoints, an MSE: for token planners between the ground truth and the
  expected value of each component's distribution over its value bins (differentiable, in m^2 / rad^2);
  for the GRU planner an L1 on the waypoints (TransFuser's).
* ``motion_ce`` — cross-entropy of forward / backward per waypoint; stationary waypoints carry no label.
* ``smooth``   — the GT-aware smoothness: L1 of the change of the forward probability between consecutive
  valid waypoints, masked out where either waypoint lies within ``smooth_window`` steps of a true
  gear-shift point, so the net is never pushed against a correct, sharp shift.

With ``LossConfig.near_halflife`` > 0 (a closed-loop option) the token CE and the waypoint term are
weighted means over the waypoints with :func:`near_weights` (the EOS token weighs as the last waypoint);
at 0 they are the plain means above.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from model.configs import ExperimentConfig
from model.data.features import DEPTH_IGNORE
from model.data.motion import shift_mask
from model.nets.tokens import IGNORE, bin_values, motion_classes, ranges


def depth_loss(depth_logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """depth_logits (B, N, D, h, w), labels (B, N, h, w) uint8 with DEPTH_IGNORE."""
    lab = labels.long()
    lab = torch.where(lab == DEPTH_IGNORE, IGNORE, lab)
    if not (lab != IGNORE).any():
        return depth_logits.sum() * 0.0
    return F.cross_entropy(depth_logits.flatten(0, 1), lab.flatten(0, 1), ignore_index=IGNORE)


def near_weights(q: int, halflife: float, device=None) -> torch.Tensor | None:
    """(q,) float32 weights 2^(-(b - 1) / halflife) of waypoints b = 1 .. q; None when halflife is 0 (uniform)."""
    if halflife <= 0:
        return None
    return torch.pow(2.0, -torch.arange(q, device=device, dtype=torch.float32) / halflife)


def _weighted_mean(x: torch.Tensor, mask: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
    """Mean of x (B, Q) over mask (B, Q) weighted by w (Q,) (None: unweighted)."""
    m = mask.float() if w is None else mask.float() * w[None]
    return (x * m).sum() / m.sum().clamp(min=1e-12 if w is not None else 1.0)


def soft_token_ce(logits: torch.Tensor, targets: torch.Tensor, n_bins: int, pad: int, sigma: float,
                  weights: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy against a Gaussian of ``sigma`` bins around each value target (normalized over the value
    bins); special targets (EOS) stay one-hot, PAD is ignored. logits (..., V), targets (...); ``weights``
    (same shape as targets) makes it a weighted mean."""
    lp = logits.float().log_softmax(-1).flatten(0, -2)  # (M, V)
    tg = targets.flatten()
    keep = tg != pad
    wt = None if weights is None else weights.flatten()[keep].float()
    lp, tg = lp[keep], tg[keep]
    is_val = tg < n_bins
    bins = torch.arange(n_bins, device=lp.device, dtype=lp.dtype)
    q = torch.exp(-0.5 * ((bins[None] - tg[:, None].to(lp.dtype)) / sigma) ** 2) * is_val[:, None]
    q = q / q.sum(-1, keepdim=True).clamp(min=1e-12)
    loss_val = -(q * lp[:, :n_bins]).sum(-1)
    loss_spec = -lp.gather(1, tg[:, None])[:, 0]
    per = torch.where(is_val, loss_val, loss_spec)
    if not per.numel():
        return logits.sum() * 0.0
    return per.mean() if wt is None else (per * wt).sum() / wt.sum()


def token_losses(logits: torch.Tensor, targets: torch.Tensor, wp: torch.Tensor, valid: torch.Tensor,
                 cfg: ExperimentConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """logits (B, Q+1, K, V), targets (B, Q+1, K), wp (B, Q, 3), valid (B, Q) -> (token CE, expected-value MSE)."""
    t = cfg.tokens
    sigma = cfg.loss.token_sigma
    k = logits.shape[2]
    q = wp.shape[1]
    w = near_weights(q, cfg.loss.near_halflife, logits.device)
    # token position p (0 .. Q, the last one EOS after a full horizon) weighs as waypoint min(p, Q - 1)
    tw = None if w is None else w[torch.arange(targets.shape[1], device=w.device).clamp(max=q - 1)][
        None, :, None].expand(targets.shape)
    if sigma > 0:
        ce = soft_token_ce(logits, targets, t.n_bins, t.pad, sigma, tw)
    else:
        tgt = torch.where(targets == t.pad, IGNORE, targets)
        if tw is None:
            ce = F.cross_entropy(logits.flatten(0, 2).float(), tgt.flatten(), ignore_index=IGNORE)
        else:
            per = F.cross_entropy(logits.flatten(0, 2).float(), tgt.flatten(), ignore_index=IGNORE, reduction="none")
            wk = tw.flatten() * (tgt.flatten() != IGNORE)
            ce = (per * wk).sum() / wk.sum().clamp(min=1e-12)
    p = logits[:, :q, :, : t.n_bins].float().softmax(-1)  # (B, Q, K, N_u)
    rs = ranges(t, k == 3)
    err = []
    for i in range(k):
        ev = p[:, :, i] @ bin_values(rs[i], t.n_bins, device=p.device)  # (B, Q)
        err.append((ev - wp[..., i].clamp(-rs[i], rs[i])) ** 2)
    se = torch.stack(err, -1).sum(-1)  # (B, Q)
    return ce, _weighted_mean(se, valid, w)


def near_shift(motion: torch.Tensor, valid: torch.Tensor, window: int) -> torch.Tensor:
    """(B, Q) bool: waypoints within ``window`` steps of a true gear-shift point (model.data.motion.shift_mask)."""
    sm = torch.from_numpy(shift_mask(motion.cpu().numpy(), valid.cpu().numpy())).to(motion.device)
    if window == 0:
        return sm
    x = sm.float()[:, None]
    return F.max_pool1d(x, 2 * window + 1, stride=1, padding=window)[:, 0] > 0


def motion_losses(motion_logits: torch.Tensor, motion: torch.Tensor, valid: torch.Tensor, window: int
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """motion_logits (B, Q, 2), motion (B, Q) int (+1, -1, 0), valid (B, Q) -> (CE, smoothness)."""
    cls = motion_classes(motion, valid)
    if (cls != IGNORE).any():
        ce = F.cross_entropy(motion_logits.flatten(0, 1).float(), cls.flatten(), ignore_index=IGNORE)
    else:
        ce = motion_logits.sum() * 0.0
    p = motion_logits.float().softmax(-1)[..., 0]  # (B, Q) forward probability
    free = near_shift(motion, valid, window)
    pair = valid[:, 1:] & valid[:, :-1] & ~free[:, 1:] & ~free[:, :-1]
    m = pair.float()
    smooth = ((p[:, 1:] - p[:, :-1]).abs() * m).sum() / m.sum().clamp(min=1.0)
    return ce, smooth


def compute_losses(out: dict, batch: dict, cfg: ExperimentConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted total loss and its (unweighted) parts as floats."""
    w = cfg.loss
    valid = batch["valid"]
    parts = {"depth": depth_loss(out["depth_logits"], batch["depth_labels"])}
    if "token_logits" in out:
        parts["token_ce"], parts["waypoint"] = token_losses(out["token_logits"], out["token_targets"],
                                                            out.get("token_waypoints", batch["waypoints"]), valid, cfg)
    else:
        nw = near_weights(valid.shape[1], w.near_halflife, valid.device)
        if nw is None:  # halflife 0: the plain masked mean, no weights multiplied in
            m = valid.float()[..., None]
            l1 = ((out["xy"] - batch["waypoints"][..., :2]).abs() * m).sum() / (2 * m.sum()).clamp(min=1.0)
        else:
            l1 = _weighted_mean((out["xy"] - batch["waypoints"][..., :2]).abs().sum(-1) / 2, valid, nw)
        parts["waypoint"] = l1
    if "motion_logits" in out:
        parts["motion_ce"], parts["smooth"] = motion_losses(out["motion_logits"], batch["motion"], valid,
                                                            w.smooth_window)
    total = sum(getattr(w, k) * v for k, v in parts.items())
    return total, {k: float(v.detach()) for k, v in parts.items()}
