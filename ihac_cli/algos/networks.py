"""The paper's MiniGrid networks: separate 2-layer MLP actor and critic (64 hidden, ReLU)
over an input embedding of the memory map.

Encoders (``TrainConfig.encoder``), all deterministic functions of the full memory map:

- ``ego-onehot`` (default): the map re-centred on the agent and turned to its heading
  ((2W-1) x (2H-1) cells, nothing dropped), each cell's channels one-hot and embedded by a
  small table shared by all cells. "Key just ahead" is then the same input wherever the
  agent stands, which is what lets a 64-unit MLP learn from sparse rewards; on absolute
  coordinates it has to learn every position separately.
- ``onehot``: the same cell embedding on the map as it is.
- ``ego-scaled`` / ``scaled``: raw ids / 10 straight into the MLP (cheapest).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

AGENT = 10
OBS_SCALE = 1.0 / 10.0
# Categories per channel: object id (agent = 10), colour (carried object's id at the agent
# cell), state (carried colour at the agent cell), direction + 1 (0 off the agent cell).
ONEHOT_SIZES = (11, 11, 6, 5)
ENCODERS = ("ego-onehot", "onehot", "ego-scaled", "scaled")


def _layer(inp: int, out: int, std: float) -> nn.Linear:
    layer = nn.Linear(inp, out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)
    return layer


DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))  # MiniGrid: east, south, west, north


def _ego_offsets(w: int) -> torch.Tensor:
    """(4, 2w-1, 2w-1, 2) world offsets, per heading, of every egocentric cell (u, v):
    u counts cells to the agent's right, -v cells ahead of it."""
    span = torch.arange(2 * w - 1) - (w - 1)
    u, v = span[:, None].expand(-1, 2 * w - 1), span[None, :].expand(2 * w - 1, -1)
    out = []
    for fx, fy in DIR_VEC:
        rx, ry = -fy, fx
        out.append(torch.stack([u * rx - v * fx, u * ry - v * fy], -1))
    return torch.stack(out)


def egocentric(obs: torch.Tensor) -> torch.Tensor:
    """(B, W, W, C) memory maps -> (B, 2W-1, 2W-1, C): shifted so the agent sits at the
    centre (W-1, W-1) and turned so the cell it faces is always (W-1, W-2) and the cell
    to its right (W, W-1). Nothing is dropped; cells beyond the map read as unseen (0)."""
    b, w, h, _ = obs.shape
    if w != h:
        raise ValueError("egocentric encoding needs a square map")
    flat = (obs[..., 0] == AGENT).reshape(b, -1).float().argmax(-1)
    ax, ay = flat // h, flat % h
    rows = torch.arange(b)
    direction = obs[rows, ax, ay, 3].long() - 1
    offsets = _ego_offsets(w)[direction]  # (B, 2w-1, 2w-1, 2)
    padded = F.pad(obs, (0, 0, h - 1, h - 1, w - 1, w - 1))
    xs = offsets[..., 0] + (ax + w - 1)[:, None, None]
    ys = offsets[..., 1] + (ay + h - 1)[:, None, None]
    return padded[rows[:, None, None], xs, ys]


def one_hot_cells(ids: torch.Tensor) -> torch.Tensor:
    """(B, ..., 4) integer map -> (B, cells, 33): every channel one-hot, channels side by side."""
    ids = ids.reshape(ids.shape[0], -1, ids.shape[-1]).long()
    offsets = torch.tensor(np.cumsum((0,) + ONEHOT_SIZES[:-1]))
    hot = torch.zeros((*ids.shape[:-1], sum(ONEHOT_SIZES)))
    return hot.scatter_(-1, ids + offsets, 1.0)


class CellEmbedding(nn.Module):
    """A learned table shared by all cells (a 1x1 convolution over the one-hot map),
    flattened: (B, cells, 33) -> (B, cells * dim)."""

    def __init__(self, dim: int):
        super().__init__()
        self.table = nn.Parameter(torch.randn(sum(ONEHOT_SIZES), dim))

    def forward(self, hot: torch.Tensor) -> torch.Tensor:
        b, cells, k = hot.shape
        return (hot.reshape(b * cells, k) @ self.table).reshape(b, -1)


class ActorCritic(nn.Module):
    """Actor: embedding -> 64 -> ReLU -> action logits. Critic: embedding -> 64 -> ReLU -> V(s)."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, hidden: int = 64, encoder: str = "ego-onehot",
                 embed_dim: int = 8):
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {encoder!r}")
        self.encoder = encoder
        w, h, c = obs_shape
        cells = (2 * w - 1) * (2 * h - 1) if encoder.startswith("ego") else w * h

        def head(out: int, std: float) -> nn.Sequential:
            if encoder.endswith("scaled"):
                return nn.Sequential(_layer(cells * c, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, out, std))
            return nn.Sequential(CellEmbedding(embed_dim), _layer(cells * embed_dim, hidden, np.sqrt(2)), nn.ReLU(),
                                 _layer(hidden, out, std))

        self.actor = head(n_actions, 0.01)
        self.critic = head(1, 1.0)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        if self.encoder.startswith("ego"):
            obs = egocentric(obs)
        if self.encoder.endswith("scaled"):
            return obs.reshape(obs.shape[0], -1).float() * OBS_SCALE
        # The one-hot has no parameters: computed once, shared by actor and critic.
        return one_hot_cells(obs)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.features(obs)
        return self.actor(x), self.critic(x).squeeze(-1)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.features(obs)).squeeze(-1)
