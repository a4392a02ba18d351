"""The NetHack encoder (``encoder=nethack-glyphs``), after the NLE baseline (Küttler et al.
2020) sized for two CPU cores: glyph embeddings (16 dims) over an egocentric 19x19 crop of
the map (the whole 10x10 room or lava crossing from anywhere in it) through two small
convolutions, plus the bottom-line stats the tasks turn on (HP fraction, levitating) and two
flags read from the message and inventory (the drink prompt is up; a potion is held). The
NLE baseline's full-map convolution stack is left out: at 21x79 it costs more than the rest
of the step on a CPU and the crop covers these tasks' maps.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from nle import nethack as nh
from torch import nn

from ..encoders import Encoder, register_encoder
from . import layout

RADIUS = 9
EMBED = 16
STONE = nh.GLYPH_CMAP_OFF  # cmap 0: solid rock, what lies beyond the map
_GLYPH_BYTES = layout.ROWS * layout.COLS * 2
_MSG = _GLYPH_BYTES + layout.N_BLSTATS * 4
_INV = _MSG + layout.MSG + layout.INV
PROMPT = b"What do you want to drink?"


class NetHackGlyphEncoder(Encoder, nn.Module):
    def __init__(self, obs_shape: tuple[int, ...]):
        nn.Module.__init__(self)
        if tuple(obs_shape) != (layout.SIZE,):
            raise ValueError(f"nethack-glyphs reads the NetHack observation, not shape {obs_shape}")
        side = 2 * RADIUS + 1
        self.side = side
        self.encoded_shape = (2 * side * side + 4,)
        self.embed = nn.Embedding(nh.MAX_GLYPH, EMBED)
        self.conv = nn.Sequential(nn.Conv2d(EMBED, 32, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU())
        out = (side + 1) // 2
        self.dense = nn.Sequential(nn.Linear(32 * out * out, 256), nn.ReLU())
        self.n_features = 256 + 4
        self._span = torch.arange(side)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        b = obs.shape[0]
        raw = obs[:, :_GLYPH_BYTES].reshape(b, -1, 2).long()
        glyphs = (raw[..., 0] | (raw[..., 1] << 8)).reshape(b, layout.ROWS, layout.COLS)
        padded = F.pad(glyphs, (RADIUS, RADIUS, RADIUS, RADIUS), value=STONE)
        raw_bl = obs[:, _GLYPH_BYTES:_MSG].reshape(b, layout.N_BLSTATS, 4).long()  # int32, little-endian
        bl = raw_bl[..., 0] | (raw_bl[..., 1] << 8) | (raw_bl[..., 2] << 16) | (raw_bl[..., 3] << 24)
        bl = torch.where(bl >= 2**31, bl - 2**32, bl)
        x, y = bl[:, layout.BL_X], bl[:, layout.BL_Y]
        rows = (y[:, None] + self._span)[:, :, None]
        cols = (x[:, None] + self._span)[:, None, :]
        crop = padded[torch.arange(b)[:, None, None], rows, cols].reshape(b, -1)
        hp = (255 * bl[:, layout.BL_HP] / bl[:, layout.BL_HPMAX].clamp(min=1)).clamp(0, 255)
        lev = ((bl[:, layout.BL_CONDITION] & layout.MASK_LEV) > 0).long()
        data = obs.numpy()
        prompt = torch.tensor([PROMPT in row.tobytes() for row in data[:, _MSG:_MSG + layout.MSG]])
        potion = torch.tensor([b"potion" in row.tobytes() for row in data[:, _INV:]])
        stats = torch.stack([hp, lev, prompt.long(), potion.long()], 1)
        return torch.cat([(crop & 0xFF), (crop >> 8), stats], 1).to(torch.uint8)

    def features(self, enc: torch.Tensor) -> torch.Tensor:
        n = self.side * self.side
        ids = enc[:, :n].long() | (enc[:, n:2 * n].long() << 8)
        grid = self.embed(ids).reshape(enc.shape[0], self.side, self.side, EMBED).permute(0, 3, 1, 2)
        h = self.dense(self.conv(grid).flatten(1))
        stats = enc[:, 2 * n:].float()
        stats = torch.cat([stats[:, :1] / 255.0, stats[:, 1:]], 1)
        return torch.cat([h, stats], 1)


register_encoder("nethack-glyphs", NetHackGlyphEncoder)
