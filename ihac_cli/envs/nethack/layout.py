"""The NetHack observation as one uint8 vector, read through :func:`decode`.

Layout: the 21x79 glyph map as uint16 (little-endian, 2 bytes a cell), the 27 bottom-line
stats (blstats) as int32, the message (256 bytes), the inventory letters (55) and strings
(55 x 80): NLE's own arrays, packed so the rollout buffer and every family-independent part
of ihac see one uint8 array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROWS, COLS = 21, 79
N_BLSTATS = 27
MSG, INV, INV_LEN = 256, 55, 80
_GLYPHS = ROWS * COLS * 2
_BL = N_BLSTATS * 4
SIZE = _GLYPHS + _BL + MSG + INV + INV * INV_LEN
# blstats indices (nle.nethack.NLE_BL_*)
BL_X, BL_Y, BL_HP, BL_HPMAX, BL_ENE, BL_ENEMAX, BL_AC, BL_XP, BL_HUNGER, BL_CONDITION = 0, 1, 10, 11, 14, 15, 16, 18, 21, 25
MASK_LEV = 1024  # nle.nethack.BL_MASK_LEV


def pack(obs: dict[str, np.ndarray], out: np.ndarray) -> np.ndarray:
    """NLE's observation dict -> the uint8 vector (written into ``out``)."""
    o = 0
    out[o:o + _GLYPHS] = obs["glyphs"].astype("<u2").view(np.uint8).reshape(-1)
    o += _GLYPHS
    out[o:o + _BL] = obs["blstats"].astype("<i4").view(np.uint8).reshape(-1)
    o += _BL
    out[o:o + MSG] = obs["message"]
    o += MSG
    out[o:o + INV] = obs["inv_letters"]
    o += INV
    out[o:] = obs["inv_strs"].reshape(-1)
    return out


def _text(raw: np.ndarray) -> str:
    return bytes(raw).split(b"\0", 1)[0].decode("latin1").strip()


@dataclass(frozen=True)
class State:
    glyphs: np.ndarray  # (21, 79) int
    blstats: np.ndarray  # (27,) int
    message: str
    inventory: tuple[tuple[str, str], ...]  # (letter, description)

    @property
    def pos(self) -> tuple[int, int]:
        """The agent's (x, y): column and row of the glyph map."""
        return int(self.blstats[BL_X]), int(self.blstats[BL_Y])

    @property
    def levitating(self) -> bool:
        return bool(int(self.blstats[BL_CONDITION]) & MASK_LEV)


def glyph_map(obs: np.ndarray) -> np.ndarray:
    return obs[:_GLYPHS].view("<u2").reshape(ROWS, COLS)


def decode(obs: np.ndarray) -> State:
    obs = np.ascontiguousarray(obs)
    o = _GLYPHS
    blstats = obs[o:o + _BL].view("<i4").astype(np.int64)
    o += _BL
    message = _text(obs[o:o + MSG])
    o += MSG
    letters = obs[o:o + INV]
    o += INV
    strs = obs[o:].reshape(INV, INV_LEN)
    inventory = tuple((chr(int(c)), _text(s)) for c, s in zip(letters, strs) if c)
    return State(glyph_map(obs).astype(np.int64), blstats, message, inventory)
