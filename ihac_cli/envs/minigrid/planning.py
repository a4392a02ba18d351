"""Path planning on the memory map: A* over (x, y, direction) poses.

Only what the agent has seen is used: unseen cells are never walked through, so the
teacher knows no more than the student's observation shows.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numba
import numpy as np
from minigrid.core.constants import OBJECT_TO_IDX

from .rooms import AGENT

LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE = range(6)
# Direction vectors as MiniGrid numbers them: 0 east, 1 south, 2 west, 3 north.
DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))
UNSEEN, EMPTY, FLOOR, DOOR, GOAL = (OBJECT_TO_IDX[k] for k in ("unseen", "empty", "floor", "door", "goal"))


@dataclass(frozen=True)
class View:
    """The agent-centric facts a skill needs, read once from a memory-map observation."""

    obj: np.ndarray  # (W, H) object ids, agent cell included
    pos: tuple[int, int]
    dir: int
    carrying: int  # object id of the carried object, 0 if none
    carrying_color: int
    passable: np.ndarray  # (W, H) bool: known and walkable

    @property
    def front(self) -> tuple[int, int]:
        dx, dy = DIR_VEC[self.dir]
        return self.pos[0] + dx, self.pos[1] + dy


_WALKABLE = np.zeros(256, dtype=bool)  # object id -> walkable whatever its state (a door: only open)
_WALKABLE[[EMPTY, FLOOR, GOAL]] = True


def read_view(obs: np.ndarray) -> View:
    obj = obs[:, :, 0]
    agent = obj == AGENT
    at = int(np.argmax(agent))  # the first agent cell in row-major order, as np.nonzero gives
    if not agent.flat[at]:
        raise ValueError("a memory map without the agent")
    pos = divmod(at, obj.shape[1])
    # One table lookup instead of three comparisons: this runs for every teacher query.
    passable = _WALKABLE[obj]
    passable |= (obj == DOOR) & (obs[:, :, 2] == 0)
    passable[pos] = True
    return View(
        obj=obj,
        pos=pos,
        dir=int(obs[pos[0], pos[1], 3]) - 1,
        carrying=int(obs[pos[0], pos[1], 1]),
        carrying_color=int(obs[pos[0], pos[1], 2]),
        passable=passable,
    )


_NONE = -2
_DX = np.array([v[0] for v in DIR_VEC], dtype=np.int64)
_DY = np.array([v[1] for v in DIR_VEC], dtype=np.int64)


def plan_to_face(view: View, targets: set[tuple[int, int]]) -> int | None:
    """First action of a shortest action sequence that leaves the agent facing one of
    ``targets`` (A*; heuristic: Manhattan distance to the nearest target minus one, which
    never overestimates). ``None`` if no target can be reached; -1 if already facing one."""
    if not targets:
        return None
    if view.front in targets:
        return -1
    if view.passable.size > 1 << 14:
        raise ValueError(f"maps of up to {1 << 14} cells are planned, not {view.passable.shape}")
    cells = np.array(sorted(targets), dtype=np.int64).reshape(-1, 2)
    first = _astar_kernel(np.ascontiguousarray(view.passable), cells, view.pos[0], view.pos[1], view.dir)
    return None if first == _NONE else int(first)


@numba.njit(cache=True)
def _astar_kernel(passable: np.ndarray, cells: np.ndarray, sx: int, sy: int, sd: int) -> int:
    # Compiled: every go-to option plans at every teacher step. The heap holds one int64 per
    # entry, (f, g, counter) packed in that order (19, 19 and 24 bits; maps up to 2^14 cells),
    # so entries pop as the (f, g, counter) tuples of the Python search it replaced did: the
    # same plans, first in first out among equal f and g.
    w, h = passable.shape
    is_target = np.zeros((w, h), dtype=np.bool_)
    for i in range(cells.shape[0]):
        if 0 <= cells[i, 0] < w and 0 <= cells[i, 1] < h:
            is_target[cells[i, 0], cells[i, 1]] = True
    far = 1 << 30
    best = np.full((w, h, 4), far, dtype=np.int64)
    cap = 12 * w * h + 1  # the heuristic is consistent: each pose is expanded once, 3 pushes each
    px = np.empty(cap, dtype=np.int64)
    py = np.empty(cap, dtype=np.int64)
    pd = np.empty(cap, dtype=np.int64)
    pf = np.empty(cap, dtype=np.int64)
    mask = (1 << 24) - 1

    def heur(x, y):
        m = far
        for i in range(cells.shape[0]):
            v = abs(x - cells[i, 0]) + abs(y - cells[i, 1])
            if v < m:
                m = v
        return max(0, m - 1)

    counter = 0
    px[0], py[0], pd[0], pf[0] = sx, sy, sd, -1
    best[sx, sy, sd] = 0
    heap = [heur(sx, sy) << 43]
    while len(heap) > 0:
        key = heapq.heappop(heap)
        g = (key >> 24) & ((1 << 19) - 1)
        c = key & mask
        x, y, d, first = px[c], py[c], pd[c], pf[c]
        if g > best[x, y, d]:
            continue
        nx, ny = x + _DX[d], y + _DY[d]
        inside = 0 <= nx < w and 0 <= ny < h
        if inside and is_target[nx, ny]:
            return first
        ng = g + 1
        hx = heur(x, y)
        for k in range(3):
            if k == 0:
                ax, ay, ad, act, f = x, y, (d + 3) % 4, LEFT, ng + hx
            elif k == 1:
                ax, ay, ad, act, f = x, y, (d + 1) % 4, RIGHT, ng + hx
            else:
                if not (inside and passable[nx, ny]):
                    continue
                ax, ay, ad, act, f = nx, ny, d, FORWARD, ng + heur(nx, ny)
            if ng < best[ax, ay, ad]:
                best[ax, ay, ad] = ng
                counter += 1
                px[counter], py[counter], pd[counter] = ax, ay, ad
                pf[counter] = act if first < 0 else first
                heapq.heappush(heap, (f << 43) | (ng << 24) | counter)
    return _NONE


def _frontier(view: View) -> np.ndarray:
    """(W, H) bool: unseen cells next to a known walkable cell."""
    near = np.zeros_like(view.passable)
    p = view.passable
    near[1:, :] |= p[:-1, :]
    near[:-1, :] |= p[1:, :]
    near[:, 1:] |= p[:, :-1]
    near[:, :-1] |= p[:, 1:]
    return (view.obj == UNSEEN) & near


def frontier_cells(view: View) -> set[tuple[int, int]]:
    """Unseen cells next to a known walkable cell: the places where looking reveals more."""
    xs, ys = np.nonzero(_frontier(view))
    return set(zip(xs.tolist(), ys.tolist()))


def explore_action(view: View) -> int | None:
    """First action towards the nearest pose that faces a frontier cell (breadth-first,
    since all frontier cells are equally good goals; ties go to left, right, forward)."""
    targets = _frontier(view)
    if not targets.any():
        return None
    first = _explore_kernel(np.ascontiguousarray(view.passable), targets, view.pos[0], view.pos[1], view.dir)
    return None if first == _NONE else int(first)


@numba.njit(cache=True)
def _explore_kernel(passable: np.ndarray, targets: np.ndarray, sx: int, sy: int, sd: int) -> int:
    # Compiled: the teacher explores at nearly every step of phase I, and this search over
    # (x, y, direction) in Python was a fifth of the teacher's time. Same visiting order as
    # the search it replaced (successors left, right, forward; first in, first out).
    w, h = passable.shape
    seen = np.zeros((w, h, 4), dtype=np.bool_)
    n = w * h * 4
    qx = np.empty(n, dtype=np.int64)
    qy = np.empty(n, dtype=np.int64)
    qd = np.empty(n, dtype=np.int64)
    qf = np.empty(n, dtype=np.int64)
    seen[sx, sy, sd] = True
    qx[0], qy[0], qd[0], qf[0] = sx, sy, sd, -1
    head, tail = 0, 1
    while head < tail:
        x, y, d, first = qx[head], qy[head], qd[head], qf[head]
        head += 1
        nx, ny = x + _DX[d], y + _DY[d]
        inside = 0 <= nx < w and 0 <= ny < h
        if inside and targets[nx, ny]:
            return first
        for k in range(3):
            if k == 0:
                ax, ay, ad, act = x, y, (d + 3) % 4, LEFT
            elif k == 1:
                ax, ay, ad, act = x, y, (d + 1) % 4, RIGHT
            else:
                if not (inside and passable[nx, ny]):
                    continue
                ax, ay, ad, act = nx, ny, d, FORWARD
            if not seen[ax, ay, ad]:
                seen[ax, ay, ad] = True
                qx[tail], qy[tail], qd[tail] = ax, ay, ad
                qf[tail] = act if first < 0 else first
                tail += 1
    return _NONE
