"""The four MiniGrid tasks of the paper (after the LLM4Teach environments), docs/manual.md, "Tasks".

Every env observes a full-grid *memory map* of shape (W, H, 4), uint8:
channels 0-2 hold (object, colour, state) of every cell seen so far (0 where never seen);
at the agent's cell they hold (agent, carried object, carried colour) and channel 3 holds
the agent's direction + 1 (0 everywhere else). The agent's small egocentric view, with
MiniGrid's occlusion, only decides which cells get revealed.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from minigrid.core.constants import COLOR_NAMES, COLOR_TO_IDX, DIR_TO_VEC, OBJECT_TO_IDX
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Box, Door, Key
from minigrid.minigrid_env import MiniGridEnv

AGENT = OBJECT_TO_IDX["agent"]
EMPTY = OBJECT_TO_IDX["empty"]
#: Primitive actions offered to every policy: MiniGrid's first six (``done`` is useless here).
ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle")
N_ACTIONS = len(ACTION_NAMES)


class MemoryMapEnv(MiniGridEnv):
    """Base class: single room anchored at the top-left, memory-map observation, success on
    opening a door (reward 1 - 0.9 * step / max_steps, 0 on timeout)."""

    def __init__(self, size: int, max_steps: int, agent_view_size: int = 3, **kwargs: Any):
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: "open the door"),
            width=size,
            height=size,
            max_steps=max_steps,
            agent_view_size=agent_view_size,
            see_through_walls=False,
            **kwargs,
        )
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = spaces.Box(0, 255, shape=(size, size, 4), dtype=np.uint8)
        self.memory = np.zeros((size, size, 4), dtype=np.uint8)
        self._known: list[tuple[int, int, int] | None] = [None] * (size * size)  # the memory's codes, by world cell
        self.doors: list[Door] = []
        self.door_cells: list[tuple[int, int]] = []

    # --- layout helpers -------------------------------------------------------------
    def _room(self, width: int, height: int) -> None:
        self.grid = Grid(self.width, self.height)
        self.grid.wall_rect(0, 0, width, height)
        self.room = (width, height)

    def _wall_spot(self, wall: int) -> tuple[int, int]:
        """A random non-corner cell of wall 0=right, 1=bottom, 2=left, 3=top."""
        w, h = self.room
        if wall == 0:
            return w - 1, self._rand_int(1, h - 1)
        if wall == 1:
            return self._rand_int(1, w - 1), h - 1
        if wall == 2:
            return 0, self._rand_int(1, h - 1)
        return self._rand_int(1, w - 1), 0

    def _place_door(self, pos: tuple[int, int], color: str) -> None:
        door = Door(color, is_locked=True)
        self.grid.set(*pos, door)
        self.doors.append(door)
        self.door_cells.append(pos)

    def _interior(self) -> tuple[tuple[int, int], tuple[int, int]]:
        w, h = self.room
        return (1, 1), (w - 2, h - 2)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if "_known" not in state:  # pickled before the cache existed: an older run's latest.pt
            cells = self.memory[:, :, :3].transpose(1, 0, 2).reshape(-1, 3).tolist()  # by k = y * W + x
            self._known = [tuple(code) if any(code) else None for code in cells]

    # --- gym API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.doors, self.door_cells = [], []
        self.memory[:] = 0
        self._known = [None] * (self.width * self.height)
        return super().reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(int(action))
        success = any(d.is_open for d in self.doors)
        if success:
            reward, terminated = self._reward(), True
        info["success"] = success
        return obs, reward, terminated, truncated and not terminated, info

    def gen_obs(self) -> np.ndarray:  # called by MiniGridEnv.reset/step
        self._reveal()
        obs = self.memory.copy()
        x, y = self.agent_pos
        carried = self.carrying
        obs[x, y, 0] = AGENT
        obs[x, y, 1] = OBJECT_TO_IDX[carried.type] if carried else 0
        obs[x, y, 2] = COLOR_TO_IDX[carried.color] if carried else 0
        obs[x, y, 3] = self.agent_dir + 1
        return obs

    def _reveal(self) -> None:
        """Copy every cell the agent can see now into the memory: MiniGrid's occlusion
        (``gen_obs_grid`` + ``Grid.process_vis``) computed in place on the world grid, without
        slicing and rotating Grid copies (which cost most of an env step; tests check the two
        agree cell for cell)."""
        size = self.agent_view_size
        where = _view_cells(self.width, self.height, size, *self.agent_pos, self.agent_dir)
        cells = self.grid.grid
        # Plain lists, flat over view cells (vx * size + vy): this runs every step, and numpy
        # indexing of single elements is slower than list indexing.
        opaque = tuple(k < 0 or (cells[k] is not None and not cells[k].see_behind()) for k in where)
        # Write only the cells whose code differs from what the memory already holds: most
        # of a view was revealed in an earlier step, and numpy writes cost most of a step.
        known, changed, codes = self._known, [], []
        for c in _visible(size, opaque):
            k = where[c]
            if k >= 0:
                cell = cells[k]
                code = cell.encode() if cell is not None else (EMPTY, 0, 0)
                if known[k] != code:
                    known[k] = code
                    changed.append(k)
                    codes.append(code)
        if not changed:
            return
        width, height, mem = self.width, self.height, self.memory
        if len(changed) <= 12:  # a few cells: element writes beat building an index array
            for k, code in zip(changed, codes):
                mem[k % width, k // width, :3] = code
            return
        # memory is (W, H, 4): the world cell k = y * W + x sits at row x * H + y.
        rows = [(k % width) * height + k // width for k in changed]
        mem.reshape(width * height, 4)[rows, :3] = codes

    def _reveal_minigrid(self) -> np.ndarray:
        """The memory MiniGrid's own ``gen_obs_grid`` would reveal now (the reference for tests)."""
        _, vis = self.gen_obs_grid()
        ax, ay = self.agent_pos
        dx, dy = self.dir_vec
        rx, ry = self.right_vec
        size, half = self.agent_view_size, self.agent_view_size // 2
        tx, ty = ax + dx * (size - 1) - rx * half, ay + dy * (size - 1) - ry * half
        mem = self.memory.copy()
        for vx, vy in zip(*np.nonzero(vis)):
            x, y = tx + vx * rx - vy * dx, ty + vx * ry - vy * dy
            if 0 <= x < self.width and 0 <= y < self.height:
                cell = self.grid.get(x, y)
                mem[x, y, :3] = cell.encode() if cell is not None else (EMPTY, 0, 0)
        return mem


@functools.lru_cache(maxsize=65536)
def _visible(size: int, opaque: tuple[bool, ...]) -> tuple[int, ...]:
    """The view cells (flat, vx * size + vy) that ``Grid.process_vis`` leaves visible, given
    which view cells are opaque. Cached: a room has few distinct opacity patterns (walls and
    closed doors), and the row-by-row sweep cost most of an env step."""
    mask = [False] * (size * size)
    mask[(size // 2) * size + size - 1] = True
    for j in range(size - 1, -1, -1):  # Grid.process_vis, row by row from the agent outwards
        for i in range(0, size - 1):
            c = i * size + j
            if mask[c] and not opaque[c]:
                mask[c + size] = True
                if j > 0:
                    mask[c + size - 1] = mask[c - 1] = True
        for i in range(size - 1, 0, -1):
            c = i * size + j
            if mask[c] and not opaque[c]:
                mask[c - size] = True
                if j > 0:
                    mask[c - size - 1] = mask[c - 1] = True
    return tuple(c for c, m in enumerate(mask) if m)


@functools.lru_cache(maxsize=4096)
def _view_cells(width: int, height: int, size: int, ax: int, ay: int, direction: int) -> tuple[int, ...]:
    """World cell index (y * width + x; -1 beyond the map, which Grid.slice fills with walls)
    of every view cell (vx, vy), flat as vx * size + vy: the view's geometry, fixed for a
    position and heading."""
    dx, dy = DIR_TO_VEC[direction]
    rx, ry = -dy, dx
    half = size // 2
    tx, ty = ax + dx * (size - 1) - rx * half, ay + dy * (size - 1) - ry * half
    out = []
    for vx in range(size):
        for vy in range(size):
            x, y = tx + vx * rx - vy * dx, ty + vx * ry - vy * dy
            out.append(int(y * width + x) if 0 <= x < width and 0 <= y < height else -1)
    return tuple(out)


def _beside_door(env: MemoryMapEnv, pos: tuple[int, int]) -> bool:
    x, y = pos
    return any(abs(x - dx) + abs(y - dy) == 1 for dx, dy in env.door_cells)


class SimpleDoorKeyEnv(MemoryMapEnv):
    """Room of random size in [5, 10]², one locked door, its key somewhere on the floor."""

    def __init__(self, max_steps: int = 150, agent_view_size: int = 3, **kwargs: Any):
        super().__init__(size=10, max_steps=max_steps, agent_view_size=agent_view_size, **kwargs)

    def _gen_grid(self, width: int, height: int) -> None:
        self._room(self._rand_int(5, 11), self._rand_int(5, 11))
        color = self._rand_elem(COLOR_NAMES)
        self._place_door(self._wall_spot(self._rand_int(0, 4)), color)
        self._place_contents(color)
        self.place_agent(*self._interior())

    def _place_contents(self, color: str) -> None:
        self.place_obj(Key(color), *self._interior())


class KeyInBoxEnv(SimpleDoorKeyEnv):
    """As SimpleDoorKey, but the key is inside a box of the door's colour."""

    def __init__(self, max_steps: int = 100, **kwargs: Any):
        super().__init__(max_steps=max_steps, **kwargs)

    def _place_contents(self, color: str) -> None:
        self.place_obj(Box(color, contains=Key(color)), *self._interior())


class RandomBoxKeyEnv(SimpleDoorKeyEnv):
    """50/50: the key is in the box, or on the floor beside an empty box."""

    def __init__(self, max_steps: int = 100, **kwargs: Any):
        super().__init__(max_steps=max_steps, **kwargs)

    def _place_contents(self, color: str) -> None:
        if self._rand_bool():
            self.place_obj(Box(color, contains=Key(color)), *self._interior())
            return
        # An empty box can never leave the cell it stands on (the agent holds the key), so
        # it must not stand in front of the door.
        bx, by = self.place_obj(Box(color), *self._interior(), reject_fn=_beside_door)
        (x0, y0), (w, h) = self._interior()
        beside = [
            (x, y)
            for x, y in ((bx + 1, by), (bx - 1, by), (bx, by + 1), (bx, by - 1))
            if x0 <= x < x0 + w and y0 <= y < y0 + h
        ]
        self.grid.set(*self._rand_elem(beside), Key(color))


class TwoDoorKeyEnv(MemoryMapEnv):
    """20x20 room, two locked doors of one colour on opposite walls, key in the central 2x2
    cells; opening either door succeeds.

    The view is 7 cells, as in LLM4Teach's TwoDoor env: with a view of 3 even the expert
    opens a door within 150 steps in only ~64% of episodes of this 18x18 interior.
    """

    def __init__(self, max_steps: int = 150, agent_view_size: int = 7, **kwargs: Any):
        super().__init__(size=20, max_steps=max_steps, agent_view_size=agent_view_size, **kwargs)

    def _gen_grid(self, width: int, height: int) -> None:
        self._room(width, height)
        color = self._rand_elem(COLOR_NAMES)
        first = self._rand_int(0, 2)  # 0: right/left walls, 1: bottom/top walls
        for wall in (first, first + 2):
            self._place_door(self._wall_spot(wall), color)
        self.place_obj(Key(color), (width // 2 - 1, height // 2 - 1), (2, 2))
        self.place_agent(*self._interior())

