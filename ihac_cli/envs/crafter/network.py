"""The Crafter encoders. ``crafter-local`` (the CPU-sized default): the remembered map around
the player as one-hot cells, plus inventory, facing, sleep and daylight. ``impala``: the
paper's network (Moon et al. 2023, after Espeholt et al. 2018) on upstream's 64x64 pixels.

The paper's network (Moon et al. 2023: an IMPALA CNN on 64x64 pixels) needs far more compute
than two CPU cores give; this encoder reads the symbolic observation instead. The crop is
(2R+1)^2 cells with R = 7, larger than upstream's 9x7 view, so remembered trees, stone and
the table stay visible to the policy as they do to the ActionNet.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..encoders import Encoder, register_encoder
from .layout import AREA, LAYOUT, N_IDS, PIXELS

RADIUS = 7
_CELLS = AREA[0] * AREA[1]


class CrafterLocalEncoder(Encoder):
    def __init__(self, obs_shape: tuple[int, ...]):
        if len(obs_shape) != 1 or obs_shape[0] < LAYOUT.size:
            raise ValueError(f"crafter-local reads Crafter's symbolic observation, not shape {obs_shape}")
        side = 2 * RADIUS + 1
        self.crop = side * side
        self.encoded_shape = (self.crop + LAYOUT.n_items + 3,)
        self.n_features = self.crop * N_IDS + LAYOUT.n_items + 4 + 2
        self._span = torch.arange(side)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        sym = obs[:, -LAYOUT.size:]
        b = sym.shape[0]
        materials = sym[:, :_CELLS].reshape(b, *AREA)
        creatures = sym[:, _CELLS: 2 * _CELLS].reshape(b, *AREA)
        ids = torch.where(creatures > 0, creatures, materials)
        padded = F.pad(ids, (RADIUS, RADIUS, RADIUS, RADIUS))
        tail = sym[:, 2 * _CELLS:]
        inventory, scalars = tail[:, : LAYOUT.n_items], tail[:, LAYOUT.n_items:]
        x, y = scalars[:, 1].long(), scalars[:, 2].long()
        rows = (x[:, None] + self._span)[:, :, None]  # padded coordinates: the player's cell + R - R
        cols = (y[:, None] + self._span)[:, None, :]
        crop = padded[torch.arange(b)[:, None, None], rows, cols].reshape(b, -1)
        return torch.cat([crop, inventory, scalars[:, [0, 3, 4]]], 1)

    def features(self, enc: torch.Tensor) -> torch.Tensor:
        crop = F.one_hot(enc[:, : self.crop].long(), N_IDS).reshape(enc.shape[0], -1).float()
        tail = enc[:, self.crop:].float()
        inventory = tail[:, : LAYOUT.n_items] / 9.0
        facing = F.one_hot(enc[:, self.crop + LAYOUT.n_items].long(), 4).float()
        sleeping, daylight = tail[:, -2:-1], tail[:, -1:] / 255.0
        return torch.cat([crop, inventory, facing, sleeping, daylight], 1)


register_encoder("crafter-local", CrafterLocalEncoder)


class _FanInReLU(nn.Module):
    """Moon et al.'s ``FanInInitReLULayer``: an optional norm of the input, the layer (no bias
    after a norm), ReLU; each output unit's weights start with L2 norm ``scale``."""

    def __init__(self, layer: nn.Module, norm: nn.Module | None, scale: float):
        super().__init__()
        self.norm, self.layer = norm if norm is not None else nn.Identity(), layer
        with torch.no_grad():
            w = layer.weight
            w.mul_(scale / w.flatten(1).norm(dim=1).reshape(-1, *([1] * (w.ndim - 1))))
            if layer.bias is not None:
                layer.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.layer(self.norm(x)))


def _conv(inp: int, out: int, norm: bool, scale: float) -> _FanInReLU:
    return _FanInReLU(nn.Conv2d(inp, out, 3, padding=1, bias=not norm), nn.GroupNorm(1, inp) if norm else None, scale)


class _Block(nn.Module):
    def __init__(self, channels: int, scale: float):
        super().__init__()
        self.conv0, self.conv1 = (_conv(channels, channels, True, math.sqrt(scale)) for _ in range(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv1(self.conv0(x))


class _Stack(nn.Module):
    """Conv, 3x3 max-pool with stride 2, GroupNorm, two residual blocks."""

    def __init__(self, inp: int, out: int, first_norm: bool, scale: float, blocks: int = 2):
        super().__init__()
        self.firstconv = _conv(inp, out, first_norm, 1.0)
        self.norm = nn.GroupNorm(1, out)
        self.blocks = nn.Sequential(*(_Block(out, scale / math.sqrt(blocks)) for _ in range(blocks)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(self.norm(F.max_pool2d(self.firstconv(x), 3, stride=2, padding=1)))


class ImpalaEncoder(Encoder, nn.Module):
    """The IMPALA CNN as Moon et al. 2023 configure it (``configs/ppo_ad.yaml``,
    ``impala_cnn.py``): three stacks of 64, 128, 128 channels (GroupNorm(1) before every
    convolution but the first, after every pooling; fan-in initialisation), then LayerNorm,
    a 256-unit dense layer with ReLU, and the LayerNorm their 1024-unit layer applies to it.
    That 1024-unit layer is here each head's hidden layer (``hidden=1024``): actor and critic
    have one each, where theirs share one. Reads the pixels of ``obs_mode=pixels`` (the task
    sets it for this encoder)."""

    def __init__(self, obs_shape: tuple[int, ...], channels: tuple[int, ...] = (64, 128, 128)):
        nn.Module.__init__(self)
        if tuple(obs_shape) != (PIXELS + LAYOUT.size,):
            raise ValueError(f"impala reads Crafter's pixel observation (obs_mode=pixels), not shape {obs_shape}")
        self.encoded_shape = (PIXELS,)
        stacks, inp, side = [], 3, 64
        for i, out in enumerate(channels):
            stacks.append(_Stack(inp, out, first_norm=i > 0, scale=1 / math.sqrt(len(channels))))
            inp, side = out, (side + 1) // 2
        self.cnn = nn.Sequential(*stacks)
        flat = inp * side * side
        self.dense = _FanInReLU(nn.Linear(flat, 256, bias=False), nn.LayerNorm(flat), 1.4)
        self.out_norm = nn.LayerNorm(256)
        self.n_features = 256

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[:, :PIXELS]

    def features(self, enc: torch.Tensor) -> torch.Tensor:
        x = enc.reshape(enc.shape[0], 64, 64, 3).permute(0, 3, 1, 2).float() / 255.0
        return self.out_norm(self.dense(self.cnn(x).flatten(1)))


register_encoder("impala", ImpalaEncoder)
