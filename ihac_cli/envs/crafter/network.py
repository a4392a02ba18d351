"""The CPU-sized Crafter encoder (``encoder=crafter-local``): the remembered map around the
player as one-hot cells, plus inventory, facing, sleep and daylight.

The paper's network (Moon et al. 2023: an IMPALA CNN on 64x64 pixels) needs far more compute
than two CPU cores give; this encoder reads the symbolic observation instead. The crop is
(2R+1)^2 cells with R = 7, larger than upstream's 9x7 view, so remembered trees, stone and
the table stay visible to the policy as they do to the ActionNet.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ...algos.networks import Encoder, register_encoder
from .layout import AREA, LAYOUT, N_IDS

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
