"""The actor-critic: separate 2-layer MLP actor and critic (the paper's MiniGrid network:
64 hidden, ReLU) over the features of an *encoder*.

An encoder turns a batch of uint8 observations into a compact uint8 encoding (what the
rollout buffer stores, so updates do not redo it every epoch) and that encoding into float
features. Encoders are named (``TrainConfig.encoder``); a family registers its own with
:func:`register_encoder` and lists the ones its observations fit in ``Task.encoders``.

The memory-map encoders of the MiniGrid family, both parameter-free:

- ``ego`` (default): the map re-centred on the agent and turned to its heading
  ((2W-1) x (2H-1) cells, nothing dropped), ids / 10. "Key just ahead" is then the same
  input wherever the agent stands. With it PPO learns SimpleDoorKey at the paper's
  hyperparameters (README, "PPO learns SimpleDoorKey"; ``benchmarks/learning.py``).
- ``flat``: the map in absolute coordinates, ids / 10; the MLP must learn every position
  separately.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

AGENT = 10
OBS_SCALE = 1.0 / 10.0  # memory-map ids are small integers (agent = 10)
ENCODERS: dict[str, Callable[[tuple[int, ...]], Encoder]] = {}


class Encoder:
    """uint8 observations -> uint8 encodings (``encode``, stored in the buffer) -> float
    features (``features``, ``n_features`` of them per observation)."""

    encoded_shape: tuple[int, ...]
    n_features: int

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def features(self, enc: torch.Tensor) -> torch.Tensor:
        return enc.reshape(enc.shape[0], -1).float() * OBS_SCALE


def register_encoder(name: str, factory: Callable[[tuple[int, ...]], Encoder]) -> None:
    """Make ``factory(obs_shape)`` available as ``--set encoder=name``."""
    ENCODERS[name] = factory


class EgoEncoder(Encoder):
    def __init__(self, obs_shape: tuple[int, ...]):
        w, h, c = obs_shape
        self.encoded_shape = (2 * w - 1, 2 * h - 1, c)
        self.n_features = int(np.prod(self.encoded_shape))

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return egocentric(obs)


class FlatEncoder(Encoder):
    def __init__(self, obs_shape: tuple[int, ...]):
        self.encoded_shape = tuple(obs_shape)
        self.n_features = int(np.prod(obs_shape))

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return obs
DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))  # MiniGrid: east, south, west, north


def _layer(inp: int, out: int, std: float) -> nn.Linear:
    layer = nn.Linear(inp, out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)
    return layer


@functools.lru_cache(maxsize=8)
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
    b, w, h, c = obs.shape
    if w != h:
        raise ValueError("egocentric encoding needs a square map")
    agent = (obs[..., 0] == AGENT).reshape(b, -1).to(torch.uint8).argmax(-1)
    direction = obs.reshape(b, -1, c)[torch.arange(b), agent, 3].long() - 1
    # One gather from the padded map: flat index of (agent + offset), shifted by the padding.
    p = 3 * w - 2
    ax, ay = agent // h + (w - 1), agent % h + (h - 1)
    index = _ego_flat_offsets(w)[direction] + (ax * p + ay)[:, None]  # (B, (2w-1)^2)
    if c == 4:  # move whole cells: the 4 channels of a cell as one int32 (4x fewer elements)
        cells = obs.contiguous().view(torch.int32).reshape(b, w, h)
        padded = F.pad(cells, (h - 1, h - 1, w - 1, w - 1)).reshape(b, p * p)
        return padded.gather(1, index).view(torch.uint8).reshape(b, 2 * w - 1, 2 * h - 1, c)
    padded = F.pad(obs, (0, 0, h - 1, h - 1, w - 1, w - 1)).reshape(b, p * p, c)
    out = padded.gather(1, index[:, :, None].expand(-1, -1, c))
    return out.reshape(b, 2 * w - 1, 2 * h - 1, c)


@functools.lru_cache(maxsize=8)
def _ego_flat_offsets(w: int) -> torch.Tensor:
    """(4, (2w-1)^2) offsets of the egocentric cells in the flattened padded map."""
    off = _ego_offsets(w)
    return (off[..., 0] * (3 * w - 2) + off[..., 1]).reshape(4, -1)


class ActorCritic(nn.Module):
    """Actor: embedding -> 64 -> ReLU -> action logits. Critic: embedding -> 64 -> ReLU -> V(s)."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, hidden: int = 64, encoder: str = "ego",
                 critic: str = "v"):
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {encoder!r}")
        self.encoder, self.critic_kind = encoder, critic
        # An encoder with parameters (an nn.Module) becomes a submodule: it trains with the heads.
        self.enc = ENCODERS[encoder](tuple(obs_shape))
        inputs = self.enc.n_features
        self.actor = nn.Sequential(_layer(inputs, hidden, np.sqrt(2)), nn.ReLU(), _layer(hidden, n_actions, 0.01))
        # critic "q": Q(s, ·) over the actions (IHAC's eq. 1); PPO then uses V = Σ_a π(a|s) Q(s, a).
        self.critic = nn.Sequential(_layer(inputs, hidden, np.sqrt(2)), nn.ReLU(),
                                    _layer(hidden, n_actions if critic == "q" else 1, 1.0))

    def encoded_shape(self, obs_shape: tuple[int, ...]) -> tuple[int, ...]:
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


register_encoder("ego", EgoEncoder)
register_encoder("flat", FlatEncoder)
