"""The paper's MiniGrid networks: separate 2-layer MLP actor and critic (64 hidden, ReLU)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

# Memory-map entries are small integers (object ids <= 10); one scale keeps inputs in [0, 1].
OBS_SCALE = 1.0 / 10.0


def _layer(inp: int, out: int, std: float) -> nn.Linear:
    layer = nn.Linear(inp, out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """Actor: obs -> 64 -> ReLU -> action logits. Critic: obs -> 64 -> ReLU -> V(s)."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, hidden: int = 64):
        super().__init__()
        obs_dim = int(np.prod(obs_shape))
        self.actor = nn.Sequential(_layer(obs_dim, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, n_actions, 0.01))
        self.critic = nn.Sequential(_layer(obs_dim, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, 1, 1.0))

    @staticmethod
    def features(obs: torch.Tensor) -> torch.Tensor:
        return obs.reshape(obs.shape[0], -1).float() * OBS_SCALE

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.features(obs)
        return self.actor(x), self.critic(x).squeeze(-1)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.features(obs)).squeeze(-1)
