"""The memory-map encoders of the MiniGrid family, both parameter-free:

- ``ego`` (default): the map re-centred on the agent and turned to its heading
  ((2W-1) x (2H-1) cells, nothing dropped), ids / 10. "Key just ahead" is then the same
  input wherever the agent stands. With it PPO learns SimpleDoorKey at the paper's
  hyperparameters (README, "PPO learns SimpleDoorKey"; ``benchmarks/learning.py``).
- ``flat``: the map in absolute coordinates, ids / 10; the MLP must learn every position
  separately.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from ..encoders import Encoder, register_encoder
from .planning import DIR_VEC  # MiniGrid: east, south, west, north
from .rooms import AGENT

OBS_SCALE = 1.0 / 10.0  # memory-map ids are small integers (agent = 10)


class MapEncoder(Encoder):
    """A memory-map encoding as features: every cell's ids, scaled by ``OBS_SCALE``."""

    elementwise = True

    def features(self, enc: torch.Tensor) -> torch.Tensor:
        return enc.reshape(enc.shape[0], -1).float() * OBS_SCALE


class EgoEncoder(MapEncoder):
    def __init__(self, obs_shape: tuple[int, ...]):
        w, h, c = obs_shape
        self.encoded_shape = (2 * w - 1, 2 * h - 1, c)
        self.n_features = int(np.prod(self.encoded_shape))

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return egocentric(obs)


class FlatEncoder(MapEncoder):
    def __init__(self, obs_shape: tuple[int, ...]):
        self.encoded_shape = tuple(obs_shape)
        self.n_features = int(np.prod(obs_shape))

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return obs


@functools.lru_cache(maxsize=8)
def _ego_offsets(w: int) -> np.ndarray:
    """(4, 2w-1, 2w-1, 2) world offsets, per heading, of every egocentric cell (u, v):
    u counts cells to the agent's right, -v cells ahead of it."""
    span = np.arange(2 * w - 1) - (w - 1)
    u, v = np.broadcast_to(span[:, None], (2 * w - 1,) * 2), np.broadcast_to(span[None, :], (2 * w - 1,) * 2)
    out = []
    for fx, fy in DIR_VEC:
        rx, ry = -fy, fx
        out.append(np.stack([u * rx - v * fx, u * ry - v * fy], -1))
    return np.stack(out)


def egocentric(obs: torch.Tensor) -> torch.Tensor:
    """(B, W, W, C) memory maps -> (B, 2W-1, 2W-1, C): shifted so the agent sits at the
    centre (W-1, W-1) and turned so the cell it faces is always (W-1, W-2) and the cell
    to its right (W, W-1). Nothing is dropped; cells beyond the map read as unseen (0).
    In NumPy: at a step's sizes (8-24 maps) its small integer operations cost less there than
    torch's dispatch of each."""
    b, w, h, c = obs.shape
    if w != h:
        raise ValueError("egocentric encoding needs a square map")
    maps = np.ascontiguousarray(obs.numpy(force=True))
    agent = (maps[..., 0] == AGENT).reshape(b, -1).argmax(-1)
    direction = maps.reshape(b, -1, c)[np.arange(b), agent, 3].astype(np.int64) - 1
    # One gather from the padded maps: the flat index of (agent + offset), shifted by the padding.
    p = 3 * w - 2
    ax, ay = agent // h + (w - 1), agent % h + (h - 1)
    index = _ego_flat_offsets(w)[direction] + (ax * p + ay + np.arange(b) * (p * p))[:, None]  # (B, (2w-1)^2)
    if c == 4:  # move whole cells: the 4 channels of a cell as one int32 (4x fewer elements)
        padded = np.zeros((b, p, p), np.int32)
        padded[:, w - 1:2 * w - 1, h - 1:2 * h - 1] = maps.view(np.int32).reshape(b, w, h)
        out = padded.reshape(-1)[index].view(np.uint8)
    else:
        padded = np.zeros((b, p, p, c), maps.dtype)
        padded[:, w - 1:2 * w - 1, h - 1:2 * h - 1] = maps
        out = padded.reshape(-1, c)[index]
    return torch.from_numpy(out.reshape(b, 2 * w - 1, 2 * h - 1, c)).to(obs.device)


@functools.lru_cache(maxsize=8)
def _ego_flat_offsets(w: int) -> np.ndarray:
    """(4, (2w-1)^2) offsets of the egocentric cells in the flattened padded map."""
    off = _ego_offsets(w)
    return (off[..., 0] * (3 * w - 2) + off[..., 1]).reshape(4, -1)


register_encoder("ego", EgoEncoder)
register_encoder("flat", FlatEncoder)
