"""Trans, options, the ActionNet and the expert for Crafter (paper appendix B.4); all read
the symbolic observation (``layout.py``): the memory of materials seen, the creatures in
view, the inventory and the player's cell and facing.

Go-to skills plan a shortest path over the remembered map (cells never seen count as
walkable: the plan is optimistic and is redone every step as the view reveals more) to a
cell beside the target, then turn to face it; the interaction is then one step (``do``,
``place_table``, ``make_*``). ``explore`` walks to the nearest remembered cell that borders
unseen ones.
"""

from __future__ import annotations

import functools

import numba
import numpy as np
from crafter import constants

from ..base import Option
from .layout import FACINGS, MATERIAL_IDS, OBJECT_IDS, WALKABLE, State, decode

ACTIONS = tuple(constants.actions)
A = {name: i for i, name in enumerate(ACTIONS)}
MOVES = tuple(A[f"move_{d}"] for d in ("left", "right", "up", "down"))  # in FACINGS order
N_ACTIONS = len(ACTIONS)

#: Thresholds of the status sentence ("You are thirsty now.") and of the expert's needs.
LOW = 4
#: The paper's options (appendix B.4), in the order they are offered.
LABELS = ("attack zombie", "attack skeleton", "drink water", "eat cow", "sleep", "chop tree", "get stone",
          "craft wood pickaxe", "craft stone pickaxe", "build table", "explore")
#: Option label -> (kind, target id): kind "do" goes to the target and uses it.
SKILLS = {
    "attack zombie": ("do", OBJECT_IDS["zombie"]),
    "attack skeleton": ("do", OBJECT_IDS["skeleton"]),
    "drink water": ("do", MATERIAL_IDS["water"]),
    "eat cow": ("do", OBJECT_IDS["cow"]),
    "sleep": ("sleep", None),
    "chop tree": ("do", MATERIAL_IDS["tree"]),
    "get stone": ("do", MATERIAL_IDS["stone"]),
    "craft wood pickaxe": ("make", "wood_pickaxe"),
    "craft stone pickaxe": ("make", "stone_pickaxe"),
    "build table": ("place", "table"),
    "explore": ("explore", None),
}
TABLE = MATERIAL_IDS["table"]
PLACEABLE = frozenset(MATERIAL_IDS[m] for m in constants.place["table"]["where"])
#: What Trans names, in a fixed order (few distinct texts): materials, then creatures.
SEEN_ORDER = ("grass", "sand", "tree", "water", "stone", "path", "coal", "iron", "diamond", "lava", "table",
              "furnace", "cow", "zombie", "skeleton", "plant")
HELD = ("wood", "stone", "coal", "iron", "diamond", "sapling", "wood_pickaxe", "stone_pickaxe", "iron_pickaxe",
        "wood_sword", "stone_sword", "iron_sword")


# --- reading the state -------------------------------------------------------------------
@functools.lru_cache(maxsize=32)
def _state_bytes(data: bytes) -> tuple[State, np.ndarray, np.ndarray]:
    """The decoded state, its map of ids (creatures over materials) and the BFS distances
    from the player to every cell; cached because Trans, options, the expert and the
    ActionNet all read the same observation within a step."""
    state = decode(np.frombuffer(data, dtype=np.uint8))
    ids = np.where(state.creatures > 0, state.creatures, state.materials)
    ids.setflags(write=False)
    dist = _bfs(ids, state.pos)
    dist.setflags(write=False)
    return state, ids, dist


def _read(obs: np.ndarray) -> tuple[State, np.ndarray, np.ndarray]:
    return _state_bytes(np.ascontiguousarray(obs).tobytes())


def _passable(ids: np.ndarray) -> np.ndarray:
    unseen = ids == 0
    return unseen | np.isin(ids, list(WALKABLE))


def _bfs(ids: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Steps from ``start`` to every cell over passable cells (-1: unreachable)."""
    return _bfs_kernel(_passable(ids), int(start[0]), int(start[1]))


@numba.njit(cache=True)
def _bfs_kernel(free: np.ndarray, sx: int, sy: int) -> np.ndarray:
    # Compiled: the guided methods plan at every step, and a Python BFS over the 64x64 map
    # was half of an LLM4Teach iteration. Distances do not depend on the visiting order.
    w, h = free.shape
    dist = np.full((w, h), -1, dtype=np.int32)
    qx = np.empty(w * h, dtype=np.int32)
    qy = np.empty(w * h, dtype=np.int32)
    dist[sx, sy] = 0
    qx[0], qy[0] = sx, sy
    head, tail = 0, 1
    while head < tail:
        x, y = qx[head], qy[head]
        head += 1
        d = dist[x, y] + 1
        for k in range(4):
            nx = x + (-1, 1, 0, 0)[k]
            ny = y + (0, 0, -1, 1)[k]
            if 0 <= nx < w and 0 <= ny < h and dist[nx, ny] < 0 and free[nx, ny]:
                dist[nx, ny] = d
                qx[tail], qy[tail] = nx, ny
                tail += 1
    return dist


def _known(ids: np.ndarray, target: int) -> bool:
    return bool((ids == target).any())


def _in_view(state: State, target: int) -> bool:
    return bool((state.creatures == target).any())


def _near_table(state: State) -> bool:
    """Upstream's test for crafting (``World.nearby(pos, 1)``), slicing exactly as it does
    (at the map's edge its slice is empty: no crafting there)."""
    x, y = state.pos
    return bool((state.materials[x - 1: x + 2, y - 1: y + 2] == TABLE).any())


def _status(state: State) -> str:
    inv = state.inventory
    needs = [word for name, word in (("drink", "thirsty"), ("food", "hungry"), ("energy", "sleepy"))
             if inv[name] <= LOW]
    if inv["health"] <= LOW:
        needs.append("hurt")
    return f"You are {_join(needs)} now." if needs else ""


def _join(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


# --- Trans and the options ---------------------------------------------------------------
def trans(obs: np.ndarray) -> str:
    """``Agent sees grass tree water. You have 1 wood. You are thirsty now.``: the materials
    seen so far and the creatures in view (fixed order), the inventory, the needs."""
    state, ids, _ = _read(obs)
    return describe(state, set(np.unique(ids).tolist()))


def describe(state: State, present: set[int]) -> str:
    """Trans's wording of a state whose materials and creatures ``present`` (ids) are named."""
    names = {**MATERIAL_IDS, **OBJECT_IDS}
    seen = [n for n in SEEN_ORDER if names[n] in present]
    held = [f"{state.inventory[n]} {n.replace('_', ' ')}" for n in HELD if state.inventory[n] > 0]
    text = f"Agent sees {' '.join(seen) if seen else 'nothing'}. You have {', '.join(held) if held else 'nothing'}."
    status = _status(state)
    return f"{text} {status}" if status else text


def _offered(state: State, ids: np.ndarray) -> list[str]:
    inv = state.inventory
    table = _known(ids, TABLE)
    ok = {
        "attack zombie": _in_view(state, OBJECT_IDS["zombie"]),
        "attack skeleton": _in_view(state, OBJECT_IDS["skeleton"]),
        "drink water": _known(ids, MATERIAL_IDS["water"]),
        "eat cow": _in_view(state, OBJECT_IDS["cow"]),
        "sleep": inv["energy"] <= LOW,  # when Trans says "sleepy"
        "chop tree": _known(ids, MATERIAL_IDS["tree"]),
        "get stone": _known(ids, MATERIAL_IDS["stone"]) and inv["wood_pickaxe"] > 0,
        "craft wood pickaxe": table and inv["wood"] >= 1,
        "craft stone pickaxe": table and inv["wood"] >= 1 and inv["stone"] >= 1,
        "build table": inv["wood"] >= constants.place["table"]["uses"]["wood"],
        "explore": True,
    }
    return [label for label in LABELS if ok[label]]


def options(obs: np.ndarray) -> list[Option]:
    """The paper's options, offered where they can act (``explore`` always)."""
    state, ids, _ = _read(obs)
    return [Option(SKILLS[label][0], SKILLS[label][1], label) for label in _offered(state, ids)]


def option_for(label: str, obs: np.ndarray) -> Option:
    """The option a label stands for (``options_offered=all``), whether or not the state offers
    it: the ActionNet explores where its target is unknown, and takes the interaction
    otherwise (``do``, ``sleep``, ``place_table``, ``make_*``), which the game ignores where
    it cannot act (no wood, no table within reach)."""
    kind, target = SKILLS[label]
    return Option(kind, target, label)


def text_options(text: str) -> list[str]:
    """Option labels for a Trans text (``ihac llm ask``), in the order ``options`` offers them."""
    clean = text.replace("<", "").replace(">", "")
    seen_part, _, rest = clean.partition(".")
    seen = set(seen_part.replace("Agent sees", "").split())
    held_part, _, status = rest.partition("You have")[2].partition(".")
    held = {}
    for item in held_part.split(","):
        words = item.split()
        if len(words) >= 2 and words[0].isdigit():
            held["_".join(words[1:])] = int(words[0])
    wood = held.get("wood", 0)
    ok = {
        "attack zombie": "zombie" in seen, "attack skeleton": "skeleton" in seen, "drink water": "water" in seen,
        "eat cow": "cow" in seen, "sleep": "sleepy" in status, "chop tree": "tree" in seen,
        "get stone": "stone" in seen and held.get("wood_pickaxe", 0) > 0,
        "craft wood pickaxe": "table" in seen and wood >= 1,
        "craft stone pickaxe": "table" in seen and wood >= 1 and held.get("stone", 0) >= 1,
        "build table": wood >= constants.place["table"]["uses"]["wood"], "explore": True,
    }
    return [label for label in LABELS if ok[label]]


# --- the ActionNet -----------------------------------------------------------------------
def _one_hot(action: int) -> np.ndarray:
    dist = np.zeros(N_ACTIONS, dtype=np.float32)
    dist[action] = 1.0
    return dist


def _step_towards(dist: np.ndarray, goals: np.ndarray, pos: tuple[int, int]) -> int | None:
    """The first move of a shortest path from ``pos`` to the nearest cell of ``goals``
    (a boolean map), None when none is reachable; -1 when already on one."""
    reach = goals & (dist >= 0)
    if not reach.any():
        return None
    if reach[pos]:
        return -1
    xs, ys = np.nonzero(reach)
    d = dist[xs, ys]
    best = np.lexsort((ys, xs, d))[0]  # nearest, ties broken by position
    cell = (int(xs[best]), int(ys[best]))
    # Walk back from the goal to the cell next to the player.
    while dist[cell] > 1:
        x, y = cell
        for dx, dy in FACINGS:
            nx, ny = x + dx, y + dy
            if 0 <= nx < dist.shape[0] and 0 <= ny < dist.shape[1] and dist[nx, ny] == dist[cell] - 1:
                cell = (nx, ny)
                break
    return MOVES[FACINGS.index((cell[0] - pos[0], cell[1] - pos[1]))]


def _beside(mask: np.ndarray) -> np.ndarray:
    """Cells 4-adjacent to any cell of ``mask``."""
    out = np.zeros_like(mask)
    out[1:, :] |= mask[:-1, :]
    out[:-1, :] |= mask[1:, :]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def _face_and(state: State, targets: np.ndarray, dist: np.ndarray, action: int) -> np.ndarray:
    """Go next to a target cell, turn to it, then ``action``; explore if none is reachable."""
    x, y = state.pos
    tx, ty = state.target
    w, h = targets.shape
    if 0 <= tx < w and 0 <= ty < h and targets[tx, ty]:
        return _one_hot(action)
    for k, (dx, dy) in enumerate(FACINGS):  # a target beside the player: turn to it
        nx, ny = x + dx, y + dy
        if 0 <= nx < w and 0 <= ny < h and targets[nx, ny]:
            return _one_hot(MOVES[k])  # moving into a solid cell only turns the player
    step = _step_towards(dist, _beside(targets), state.pos)
    if step is None or step == -1:
        return _explore(state, dist)
    return _one_hot(step)


def _explore(state: State, dist: np.ndarray) -> np.ndarray:
    """Walk to the nearest seen walkable cell that borders unseen cells."""
    seen = state.materials > 0
    frontier = np.isin(state.materials, list(WALKABLE)) & _beside(~seen)
    frontier[state.pos] = False
    step = _step_towards(dist, frontier, state.pos)
    if step is None or step == -1:  # nothing left to see nearby: wander
        dist_ = np.zeros(N_ACTIONS, dtype=np.float32)
        dist_[list(MOVES)] = 0.25
        return dist_
    return _one_hot(step)


def _place(state: State, ids: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Build a table on the faced cell if it can hold one, else turn to one that can."""
    x, y = state.pos
    w, h = ids.shape
    tx, ty = state.target
    if 0 <= tx < w and 0 <= ty < h and ids[tx, ty] in PLACEABLE:
        return _one_hot(A["place_table"])
    # A walkable cell is faced only by stepping towards it from behind: step onto a free cell
    # whose next cell that way can hold the table. (Stepping onto any free cell ping-ponged
    # in a corridor's bend, never facing a free cell.)
    for k, (dx, dy) in enumerate(FACINGS):
        nx, ny, fx, fy = x + dx, y + dy, x + 2 * dx, y + 2 * dy
        if 0 <= fx < w and 0 <= fy < h and ids[nx, ny] in PLACEABLE and ids[fx, fy] in PLACEABLE:
            return _one_hot(MOVES[k])
    return _explore(state, dist)


def action_net(option: Option, obs: np.ndarray) -> np.ndarray:
    """Option + state -> distribution over Crafter's 17 actions (appendix B.4)."""
    state, ids, dist = _read(obs)
    kind, target = SKILLS.get(option.label, (option.kind, option.target))
    if kind == "explore":
        return _explore(state, dist)
    if kind == "sleep":
        return _one_hot(A["sleep"])
    if kind == "place":
        return _place(state, ids, dist)
    if kind == "make":
        if _near_table(state):
            return _one_hot(A[f"make_{target}"])
        # Walk beside a table, off the map's first row and column: there upstream's nearby()
        # slice is empty and crafting never succeeds (facing a table from there looped).
        spots = _beside(state.materials == TABLE)
        spots[0, :] = spots[:, 0] = False
        step = _step_towards(dist, spots, state.pos)
        return _explore(state, dist) if step is None or step == -1 else _one_hot(step)
    return _face_and(state, ids == target, dist, A["do"])


# --- the expert ----------------------------------------------------------------------------
def _adjacent(state: State, ids: np.ndarray, target: int, reach: int = 1) -> bool:
    x, y = state.pos
    return bool((ids[max(x - reach, 0): x + reach + 1, max(y - reach, 0): y + reach + 1] == target).any())


def expert(obs: np.ndarray) -> Option:
    """A scripted MakeStonePickaxe: fight a zombie or skeleton that comes close, drink and eat
    when low (or when water is at hand), then four wood, a table, a wood pickaxe, a stone and
    the stone pickaxe; explore while what is needed has not been seen."""
    state, ids, _ = _read(obs)
    offered = {o.label: o for o in options(obs)}
    inv = state.inventory

    def want(*labels: str) -> Option | None:
        return next((offered[label] for label in labels if label in offered), None)

    for label, creature in (("attack zombie", "zombie"), ("attack skeleton", "skeleton")):
        if label in offered and _adjacent(state, ids, OBJECT_IDS[creature], 2):
            return offered[label]
    if inv["drink"] <= LOW or (inv["drink"] < 9 and _adjacent(state, ids, MATERIAL_IDS["water"])):
        choice = want("drink water")
        if choice:
            return choice
    if inv["food"] <= LOW:
        choice = want("eat cow")
        if choice:
            return choice
    if inv["energy"] <= 1:
        return offered["sleep"]
    table = _known(ids, TABLE)
    if inv["wood_pickaxe"] == 0:
        if table and inv["wood"] >= 1:
            return offered["craft wood pickaxe"]
        if not table and inv["wood"] >= 4:
            return offered["build table"]
        return want("chop tree") or offered["explore"]
    if inv["wood"] == 0:
        return want("chop tree") or offered["explore"]
    if inv["stone"] == 0:
        return want("get stone") or offered["explore"]
    if table:
        return offered["craft stone pickaxe"]
    return want("build table", "chop tree") or offered["explore"]
