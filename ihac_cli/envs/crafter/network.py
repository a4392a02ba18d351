"""The Crafter encoders. ``crafter-local`` (the CPU-sized default): the remembered map around
the player as one-hot cells, plus inventory, facing, sleep and daylight. ``impala``: the
paper's network (Moon et al. 2023, after Espeholt et al. 2018) on upstream's 64x64 pixels.

The paper's network (Moon et al. 2023: an IMPALA CNN on 64x64 pixels) needs far more compute
than two CPU cores give; this encoder reads the symbolic observation instead. The crop is
(2R+1)^2 cells with R = 7, larger than upstream's 9x7 view, so remembered trees, stone and
the table stay visible to the policy as they do to the ActionNet.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ...algos.networks import Encoder, register_encoder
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


class _Residual(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv0 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv1(F.relu(self.conv0(F.relu(x))))


class ImpalaEncoder(Encoder, nn.Module):
    """IMPALA CNN as Moon et al. 2023 configure it: per stage (64, 128, 128 channels) a 3x3
    convolution, 3x3 max-pooling with stride 2 and two residual blocks; then a 256-unit dense
    layer and LayerNorm. The actor and critic heads on top use ``hidden`` units (1024 there).
    Reads the pixels of ``obs_mode=pixels`` (the task sets it for this encoder)."""

    def __init__(self, obs_shape: tuple[int, ...], channels: tuple[int, ...] = (64, 128, 128)):
        nn.Module.__init__(self)
        if tuple(obs_shape) != (PIXELS + LAYOUT.size,):
            raise ValueError(f"impala reads Crafter's pixel observation (obs_mode=pixels), not shape {obs_shape}")
        self.encoded_shape = (PIXELS,)
        stages, inp, side = [], 3, 64
        for out in channels:
            stages += [nn.Conv2d(inp, out, 3, padding=1), nn.MaxPool2d(3, stride=2, padding=1), _Residual(out),
                       _Residual(out)]
            inp, side = out, (side + 1) // 2
        self.cnn = nn.Sequential(*stages)
        self.dense = nn.Sequential(nn.Linear(inp * side * side, 256), nn.ReLU(), nn.LayerNorm(256))
        self.n_features = 256

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[:, :PIXELS]

    def features(self, enc: torch.Tensor) -> torch.Tensor:
        x = enc.reshape(enc.shape[0], 64, 64, 3).permute(0, 3, 1, 2).float() / 255.0
        return self.dense(F.relu(self.cnn(x)).flatten(1))


register_encoder("impala", ImpalaEncoder)
