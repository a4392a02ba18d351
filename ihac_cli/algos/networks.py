"""The actor-critic: separate 2-layer MLP actor and critic (the paper's MiniGrid network:
64 hidden, ReLU) over the features of an *encoder*.

Encoders belong to the task families: the contract and the registry are in
``ihac_cli.envs.encoders``, each family's own in its ``network.py`` (MiniGrid's ``ego`` and
``flat`` memory-map encoders in ``ihac_cli/envs/minigrid/network.py``). The network builds
the one ``TrainConfig.encoder`` names.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..envs.encoders import make_encoder


def _layer(inp: int, out: int, std: float) -> nn.Linear:
    layer = nn.Linear(inp, out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """Actor: embedding -> 64 -> ReLU -> action logits. Critic: embedding -> 64 -> ReLU -> V(s)."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, hidden: int = 64, encoder: str = "ego",
                 critic: str = "v"):
        super().__init__()
        self.encoder, self.critic_kind = encoder, critic
        # An encoder with parameters (an nn.Module) becomes a submodule: it trains with the heads.
        self.enc = make_encoder(encoder, tuple(obs_shape))
        inputs = self.enc.n_features
        self.actor = nn.Sequential(_layer(inputs, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, n_actions, 0.01))
        # critic "q": Q(s, ·) over the actions (IHAC's eq. 1); PPO then uses V = Σ_a π(a|s) Q(s, a).
        self.critic = nn.Sequential(_layer(inputs, hidden, np.sqrt(2)), nn.ReLU(),
                                    _layer(hidden, n_actions if critic == "q" else 1, 1.0))

    def encoded_shape(self) -> tuple[int, ...]:
        """The shape of one observation's encoding (what the rollout buffer stores)."""
        return tuple(self.enc.encoded_shape)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 observations -> uint8 network input (the rollout buffer stores this, so
        updates do not redo the encoding every epoch)."""
        return self.enc.encode(obs)

    def forward_encoded(self, enc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(action logits, V(s))."""
        logits, out = self.forward_q(enc)
        return logits, self._value(logits, out)

    def forward_q(self, enc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(action logits, raw critic output: Q(s, ·) for a q critic, V(s) otherwise)."""
        x = self.enc.features(enc)
        return self.actor(x), self.critic(x)

    def _value(self, logits: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        if self.critic_kind == "q":
            # The policy is a constant weight here: PPO's value loss must not move the actor.
            return (torch.softmax(logits, -1).detach() * out).sum(-1)
        return out.squeeze(-1)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.enc.features(self.encode(obs))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_encoded(self.encode(obs))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.forward(obs)[1]
