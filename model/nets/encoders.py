"""A compact ResNet-style image encoder (torchvision does not install beside the CPU torch here).

Stem (3x3 conv, stride 2, ``stem_channels``) then one stage per entry of ``channels``, each of ``blocks``
basic residual blocks and each halving the resolution, so stage i has stride 2^(i+2) (4, 8, 16, ...). The
output at ``out_stride`` concatenates that stage with every deeper stage upsampled to it (a small FPN),
mixed by a 1x1 convolution. Input (B, 3, H, W) float, output (B, C_out, H/s, W/s).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# ImageNet statistics, the usual choice for a CNN trained from scratch on RGB as well
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1, act: bool = True) -> nn.Sequential:
    layers = [nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout)]
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.body = nn.Sequential(conv_bn(cin, cout, 3, stride), conv_bn(cout, cout, 3, 1, act=False))
        self.short = None if (cin == cout and stride == 1) else conv_bn(cin, cout, 1, stride, act=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x if self.short is None else self.short(x)
        return F.relu(self.body(x) + s, inplace=True)


def stage(cin: int, cout: int, n: int, stride: int) -> nn.Sequential:
    return nn.Sequential(BasicBlock(cin, cout, stride), *[BasicBlock(cout, cout) for _ in range(n - 1)])


class ResNetEncoder(nn.Module):
    def __init__(self, channels: tuple[int, ...], blocks: tuple[int, ...], out_stride: int, out_channels: int,
                 stem_channels: int | None = None):
        super().__init__()
        strides = [2 ** (i + 2) for i in range(len(channels))]
        if out_stride not in strides:
            raise ValueError(f"out_stride {out_stride} not among the stage strides {strides}")
        self.first = strides.index(out_stride)
        stem = stem_channels or channels[0]
        self.stem = conv_bn(3, stem, 3, 2)
        cins = (stem,) + tuple(channels[:-1])
        self.stages = nn.ModuleList(stage(ci, c, n, 2) for ci, c, n in zip(cins, channels, blocks))
        self.mix = conv_bn(sum(channels[self.first:]), out_channels, 1)
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)

    def normalize(self, images_u8: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) uint8 -> normalized float."""
        return (images_u8.float() / 255.0 - self.mean) / self.std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem(x)
        feats = []
        for i, s in enumerate(self.stages):
            x = s(x)
            if i >= self.first:
                feats.append(x)
        size = feats[0].shape[-2:]
        up = [feats[0]] + [F.interpolate(f, size=size, mode="bilinear", align_corners=False) for f in feats[1:]]
        return self.mix(torch.cat(up, 1))
