"""The symbolic Crafter observation: one uint8 vector, read through :data:`LAYOUT`.

Layout (``AREA`` = 64 x 64 world cells, indexed [x, y] as upstream):

- ``materials``: AREA, the material id of every cell seen so far (0 = never seen); ids are
  upstream's (``MATERIAL_IDS``: 1 water ... 12 furnace).
- ``creatures``: AREA, the creatures and plants in the current view at their cells
  (``OBJECT_IDS``: 14 cow ... 18 plant; upstream's semantic ids), 0 elsewhere.
- ``inventory``: the 16 inventory counts in upstream's order (``ITEMS``).
- ``scalars``: facing (index into ``FACINGS``), x, y, sleeping (0/1), daylight x 255.

In ``pixels`` mode upstream's 64x64x3 image comes first (``PIXELS`` bytes); the policy's
pixel network reads it, everything else reads the symbolic tail (:func:`symbolic`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from crafter import constants

AREA = (64, 64)
#: The player's view in cells (upstream's 9x9 view less the two inventory rows).
VIEW = (9, 7)
PIXELS = 64 * 64 * 3
ITEMS = tuple(constants.items)
ACHIEVEMENTS = tuple(constants.achievements)
MATERIALS = tuple(constants.materials)
MATERIAL_IDS = {name: i + 1 for i, name in enumerate(MATERIALS)}
OBJECT_IDS = {"player": 13, "cow": 14, "zombie": 15, "skeleton": 16, "arrow": 17, "plant": 18}
ID_NAMES = {**{v: k for k, v in MATERIAL_IDS.items()}, **{v: k for k, v in OBJECT_IDS.items()}}
N_IDS = 19  # 0 (unseen) + 12 materials + 6 objects
FACINGS = ((-1, 0), (1, 0), (0, -1), (0, 1))  # left, right, up, down (upstream's move order)
WALKABLE = frozenset(MATERIAL_IDS[m] for m in constants.walkable)  # grass, sand, path


@dataclass(frozen=True)
class Layout:
    map_shape: tuple[int, int] = AREA
    n_items: int = len(ITEMS)
    n_scalars: int = 5

    @property
    def cells(self) -> int:
        return self.map_shape[0] * self.map_shape[1]

    @property
    def size(self) -> int:
        return 2 * self.cells + self.n_items + self.n_scalars

    def materials(self, sym: np.ndarray) -> np.ndarray:
        return sym[: self.cells].reshape(self.map_shape)

    def creatures(self, sym: np.ndarray) -> np.ndarray:
        return sym[self.cells : 2 * self.cells].reshape(self.map_shape)

    def inventory(self, sym: np.ndarray) -> np.ndarray:
        return sym[2 * self.cells : 2 * self.cells + self.n_items]

    def scalars(self, sym: np.ndarray) -> np.ndarray:
        return sym[2 * self.cells + self.n_items :]


LAYOUT = Layout()


def symbolic(obs: np.ndarray) -> np.ndarray:
    """The symbolic part of an observation of either mode (the last LAYOUT.size bytes)."""
    return obs[-LAYOUT.size :]


@dataclass(frozen=True)
class State:
    """A decoded observation: what Trans, the options, the ActionNet and the expert read."""

    materials: np.ndarray  # (64, 64) material ids seen so far
    creatures: np.ndarray  # (64, 64) creature ids in view
    inventory: dict[str, int]
    facing: tuple[int, int]
    pos: tuple[int, int]
    sleeping: bool
    daylight: float

    @property
    def target(self) -> tuple[int, int]:
        """The cell the player faces (where ``do`` and ``place_*`` act)."""
        return self.pos[0] + self.facing[0], self.pos[1] + self.facing[1]


def decode(obs: np.ndarray) -> State:
    sym = symbolic(obs)
    facing, x, y, sleeping, daylight = (int(v) for v in LAYOUT.scalars(sym))
    return State(LAYOUT.materials(sym), LAYOUT.creatures(sym),
                 dict(zip(ITEMS, (int(v) for v in LAYOUT.inventory(sym)))), FACINGS[facing], (x, y),
                 bool(sleeping), daylight / 255)
