"""Transformer building blocks with an incremental (key/value-cached) decoding path.

``DecoderLayer`` is a pre-norm transformer decoder layer (optional causal self-attention, cross-attention
to a memory, feed-forward). ``forward`` runs a whole sequence; ``step`` runs one new position given the
cache of the earlier ones and gives the same numbers as ``forward`` with a causal mask (tested), so
autoregressive decoding costs one position per step.
Shapes: x (B, T, d), memory (B, S, d). Dropout acts on the residual branches only (not on attention
weights, so the CPU's fused attention kernels stay usable).

``rowwise=True`` (the incremental path and :meth:`Decoder.start` take it) computes every linear layer as B
separate (T, d) x (d, out) products (:func:`linear`), so a sample's numbers never depend on how many samples
are stacked beside it: a plain linear layer is one GEMM over B * T rows, whose kernel (and summation order)
the CPU's BLAS picks by the row count -- at a few rows the last bits differ between B = 1 and B = 4.
Attention, LayerNorm and the element-wise functions work per row already.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def linear(layer: nn.Linear, x: torch.Tensor, rowwise: bool = False) -> torch.Tensor:
    """``layer(x)`` for x (B, T, d_in) -> (B, T, d_out); with ``rowwise`` as B batched matrix products of
    the one-sample shape (``torch.baddbmm``), bitwise independent of B (see the module docstring)."""
    if not rowwise:
        return layer(x)
    w = layer.weight.t().expand(x.shape[0], -1, -1)
    return torch.bmm(x, w) if layer.bias is None else torch.baddbmm(layer.bias, x, w)


class Attention(nn.Module):
    def __init__(self, d: int, heads: int):
        super().__init__()
        self.h, self.dh = heads, d // heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.o = nn.Linear(d, d)

    def _split(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, d) -> (B, h, T, dh)
        return x.unflatten(-1, (self.h, self.dh)).transpose(1, 2)  # no sizes read: an exported graph keeps B free

    def keys_values(self, src: torch.Tensor, rowwise: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        k, v = linear(self.kv, src, rowwise).chunk(2, -1)
        return self._split(k), self._split(v)

    def attend(self, x: torch.Tensor, k: torch.Tensor, v: torch.Tensor, causal: bool = False,
               rowwise: bool = False) -> torch.Tensor:
        q = self._split(linear(self.q, x, rowwise))
        y = F.scaled_dot_product_attention(q, k, v, is_causal=causal)
        return linear(self.o, y.transpose(1, 2).flatten(2), rowwise)

    def forward(self, x: torch.Tensor, src: torch.Tensor, causal: bool = False) -> torch.Tensor:
        k, v = self.keys_values(src)
        return self.attend(x, k, v, causal)


class DecoderLayer(nn.Module):
    """Pre-norm decoder layer. ``self_attn`` False gives a cross-attention-only layer."""

    def __init__(self, d: int, heads: int, ff_mult: int, dropout: float, self_attn: bool = True):
        super().__init__()
        self.has_self = self_attn
        if self_attn:
            self.n1 = nn.LayerNorm(d)
            self.sa = Attention(d, heads)
        self.n2 = nn.LayerNorm(d)
        self.ca = Attention(d, heads)
        self.n3 = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, ff_mult * d), nn.GELU(), nn.Linear(ff_mult * d, d))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, causal: bool = False,
                memory_kv: tuple | None = None) -> torch.Tensor:
        if self.has_self:
            y = self.n1(x)
            x = x + self.drop(self.sa(y, y, causal))
        k, v = memory_kv if memory_kv is not None else self.ca.keys_values(memory)
        x = x + self.drop(self.ca.attend(self.n2(x), k, v))
        return x + self.drop(self.ff(self.n3(x)))

    def step(self, x: torch.Tensor, cache: dict, rowwise: bool = False) -> torch.Tensor:
        """One new position x (B, 1, d). ``cache`` holds 'mem' (k, v) of the memory and grows 'k', 'v'."""
        if self.has_self:
            y = self.n1(x)
            k, v = self.sa.keys_values(y, rowwise)
            if "k" in cache:
                k, v = torch.cat([cache["k"], k], 2), torch.cat([cache["v"], v], 2)
            cache["k"], cache["v"] = k, v
            x = x + self.sa.attend(y, k, v, rowwise=rowwise)
        mk, mv = cache["mem"]
        x = x + self.ca.attend(self.n2(x), mk, mv, rowwise=rowwise)
        if not rowwise:
            return x + self.ff(self.n3(x))
        up, act, down = self.ff
        return x + linear(down, act(linear(up, self.n3(x), True)), True)


class Decoder(nn.Module):
    """A stack of decoder layers plus the final LayerNorm of a pre-norm transformer."""

    def __init__(self, n: int, d: int, heads: int, ff_mult: int, dropout: float, self_attn: bool = True):
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(d, heads, ff_mult, dropout, self_attn) for _ in range(n))
        self.norm = nn.LayerNorm(d)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, causal: bool = False) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, memory, causal)
        return self.norm(x)

    def start(self, memory: torch.Tensor, rowwise: bool = False) -> list[dict]:
        """Caches for incremental decoding against ``memory`` (B, S, d). The memory's keys and values are
        stored contiguous (B, h, S, dh): every step's cross-attention reads them; the planner call is 2 % /
        6 % cheaper at B = 8 / 16 on an idle core than with the strided views (7-8 % with the other core
        busy; ``bench/bench_planner_call.py``), and the same numbers bit for bit (the attention kernel's
        arithmetic does not depend on the layout)."""
        return [{"mem": tuple(t.contiguous() for t in layer.ca.keys_values(memory, rowwise))}
                for layer in self.layers]

    def step(self, x: torch.Tensor, caches: list[dict], rowwise: bool = False) -> torch.Tensor:
        for layer, cache in zip(self.layers, caches):
            x = layer.step(x, cache, rowwise)
        return self.norm(x)


def sincos_2d(h: int, w: int, d: int) -> torch.Tensor:
    """Fixed 2D sine-cosine positional embedding (h * w, d), row-major, d divisible by 4."""
    if d % 4:
        raise ValueError("d must be divisible by 4")
    q = d // 4
    freq = 1.0 / (10000 ** (torch.arange(q, dtype=torch.float32) / q))
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    ay, ax = ys.reshape(-1, 1) * freq, xs.reshape(-1, 1) * freq
    return torch.cat([ay.sin(), ay.cos(), ax.sin(), ax.cos()], 1)
