"""The paper's MiniGrid networks: separate 2-layer MLP actor and critic (64 hidden, ReLU)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

# Memory-map entries are small integers (object ids <= 10); one scale keeps inputs in [0, 1].
OBS_SCALE = 1.0 / 10.0
# Categories per memory-map channel for one-hot input: object id (or agent), colour (or the
# carried object's id at the agent cell), state (or carried colour), direction + 1.
ONEHOT_SIZES = (11, 11, 6, 5)


def _layer(inp: int, out: int, std: float) -> nn.Linear:
    layer = nn.Linear(inp, out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """Actor: obs -> 64 -> ReLU -> action logits. Critic: obs -> 64 -> ReLU -> V(s)."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, hidden: int = 64, encoder: str = "onehot"):
        super().__init__()
        self.encoder = encoder
        cells = int(np.prod(obs_shape[:-1]))
        obs_dim = cells * sum(ONEHOT_SIZES) if encoder == "onehot" else int(np.prod(obs_shape))
        self.register_buffer("_offsets", torch.tensor(np.cumsum((0,) + ONEHOT_SIZES[:-1])), persistent=False)
        self.actor = nn.Sequential(_layer(obs_dim, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, n_actions, 0.01))
        self.critic = nn.Sequential(_layer(obs_dim, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, 1, 1.0))

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        if self.encoder == "onehot":
            idx = obs.long() + self._offsets  # (B, W, H, 4) -> ids in [0, 33)
            hot = torch.zeros((*obs.shape[:-1], sum(ONEHOT_SIZES)), dtype=torch.float32)
            hot.scatter_(-1, idx, 1.0)
            return hot.reshape(obs.shape[0], -1)
        return obs.reshape(obs.shape[0], -1).float() * OBS_SCALE

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.features(obs)
        return self.actor(x), self.critic(x).squeeze(-1)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.features(obs)).squeeze(-1)
