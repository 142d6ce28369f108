"""Serialization of waypoints and motion states into tokens (torch, batched).

Waypoint values v of component k in {x, y, theta} with range R_k map to bins 0 .. N_u - 1:

    token = round((clip(v, -R, R) + R) / (2 R) * (N_u - 1)),    v = token / (N_u - 1) * 2 R - R

(the paper's Eq. "Ser" as ParkingE2E implements it; N_u = 1200, R_x = R_y = 12 m -> 2 cm bins,
R_theta = pi -> 0.3 deg bins). BOS = N_u, EOS = N_u + 1, PAD = N_u + 2.

A trajectory of Q waypoints becomes the decoder input ``[BOS, t_1, ..., t_Q]`` and the decoder target
``[t_1, ..., t_Q, EOS]`` per component (one decoding step per waypoint; the components of a step are
predicted by parallel heads). Waypoints past the episode's end are replaced by EOS (the first) and PAD.

Motion states are class indices for the motion branch: forward -> 0, backward -> 1, and a stationary or
padded waypoint -> ``IGNORE`` (not a training label). The paper's serialized form of a forward probability
p is ``floor(p * N_v)`` (N_v = 100): :func:`serialize_motion_prob`.
"""

from __future__ import annotations

import torch

from model.configs import TokenConfig

IGNORE = -100  # torch's default ignore_index
FORWARD, BACKWARD = 0, 1


def value_to_token(v: torch.Tensor, r: float, n_bins: int) -> torch.Tensor:
    """Continuous values (any shape) in [-r, r] (clipped) -> int64 bins 0 .. n_bins - 1."""
    u = (v.clamp(-r, r) + r) / (2 * r) * (n_bins - 1)
    return torch.round(u).long().clamp(0, n_bins - 1)


def token_to_value(t: torch.Tensor, r: float, n_bins: int) -> torch.Tensor:
    """Bins -> the value at the bin (float32). Special tokens are clamped into range (mask them yourself)."""
    return t.clamp(0, n_bins - 1).float() / (n_bins - 1) * (2 * r) - r


def bin_values(r: float, n_bins: int, device=None) -> torch.Tensor:
    """(n_bins,) the value of each bin."""
    return torch.linspace(-r, r, n_bins, device=device)


def ranges(cfg: TokenConfig, heading: bool) -> tuple[float, ...]:
    """The range R_k of each serialized component: (R_x, R_y[, R_theta])."""
    return (cfg.range_xy, cfg.range_xy) + ((cfg.range_yaw,) if heading else ())


def serialize_waypoints(wp: torch.Tensor, valid: torch.Tensor, cfg: TokenConfig, heading: bool):
    """Decoder input and target tokens.

    wp (B, Q, 3) x, y [m], theta [rad] in the ego frame; valid (B, Q) bool prefix mask.
    Returns (inp, tgt), both int64 (B, Q + 1, K) with K = 3 if ``heading`` else 2:
    inp = [BOS, t_1 .. t_Q] (invalid waypoints -> EOS for the first, PAD after), tgt = [t_1 .. t_Q, EOS]
    (likewise; the target after the last valid waypoint is EOS, then PAD).
    """
    b, q, _ = wp.shape
    rs = ranges(cfg, heading)
    tok = torch.stack([value_to_token(wp[..., k], rs[k], cfg.n_bins) for k in range(len(rs))], -1)  # (B,Q,K)
    v = torch.cat([valid, torch.zeros(b, 1, dtype=torch.bool, device=valid.device)], 1)  # (B, Q+1)
    first_invalid = v & False
    first_invalid[torch.arange(b), (~v).int().argmax(1)] = True
    tgt = torch.cat([tok, tok.new_zeros(b, 1, tok.shape[-1])], 1)
    tgt = torch.where(v[..., None], tgt, torch.where(first_invalid[..., None], cfg.eos, cfg.pad))
    bos = torch.full((b, 1, tok.shape[-1]), cfg.bos, dtype=torch.long, device=wp.device)
    inp = torch.cat([bos, tgt[:, :-1]], 1)
    return inp, tgt


def deserialize_waypoints(tok: torch.Tensor, cfg: TokenConfig, heading: bool):
    """Predicted tokens (B, Q, K) -> (wp (B, Q, 3), valid (B, Q)).

    A step ends the trajectory when its x token is EOS (or any other special token); that waypoint and all
    after it are invalid and repeat the last valid waypoint (the origin if there is none). Without
    ``heading`` theta is NaN.
    """
    rs = ranges(cfg, heading)
    special = tok[..., 0] >= cfg.n_bins
    valid = torch.cumsum(special.int(), 1) == 0
    vals = [token_to_value(tok[..., k], rs[k], cfg.n_bins) for k in range(len(rs))]
    if not heading:
        vals.append(torch.full_like(vals[0], float("nan")))
    wp = torch.stack(vals, -1)
    # repeat the last valid waypoint past the end
    q = tok.shape[1]
    n = valid.sum(1)
    idx = torch.minimum(torch.arange(q, device=tok.device)[None], (n - 1).clamp(min=0)[:, None])
    wp = torch.gather(wp, 1, idx[..., None].expand(-1, -1, 3))
    wp = torch.where((n > 0)[:, None, None], wp, torch.zeros_like(wp))
    if not heading:
        wp[..., 2] = float("nan")
    return wp, valid


def motion_classes(motion: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Motion branch labels: motion (B, Q) int (+1 forward, -1 reverse, 0 stationary), valid (B, Q) ->
    int64 (B, Q): FORWARD, BACKWARD, or IGNORE for stationary and padded waypoints."""
    cls = torch.full(motion.shape, IGNORE, dtype=torch.long, device=motion.device)
    cls[(motion > 0) & valid] = FORWARD
    cls[(motion < 0) & valid] = BACKWARD
    return cls


def serialize_motion_prob(p_forward: torch.Tensor, cfg: TokenConfig) -> torch.Tensor:
    """The paper's motion tokens: floor(p * N_v) for forward and backward probabilities, (..., 2) int64."""
    p = torch.stack([p_forward, 1 - p_forward], -1).clamp(0, 1)
    return torch.floor(p * cfg.n_motion).long()
