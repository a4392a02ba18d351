"""Options, the ActionNet and the expert for the NetHack tasks (after kolbytn/nethack-llm).

Options: ``move <direction>`` (the eight compass moves, always offered, in the paper's
order); ``attack the <monster>`` for each kind of monster adjacent to the agent (a move
towards it: in NetHack moving into a monster attacks it); ``drink the <potion>`` for a
potion in the inventory, where the task's actions can drink (``q``, then the item's letter
at the game's "What do you want to drink?" prompt: the ActionNet reads the prompt from the
message in the observation).
"""

from __future__ import annotations

import functools
import re
from collections import deque
from collections.abc import Callable

import numpy as np

from ..base import Option
from . import language
from .layout import State, decode

MOVES = ("north", "east", "south", "west", "northeast", "southeast", "southwest", "northwest")
#: (dx, dy) of each move, dy south.
OFFSETS = {"north": (0, -1), "east": (1, 0), "south": (0, 1), "west": (-1, 0), "northeast": (1, -1),
           "southeast": (1, 1), "southwest": (-1, 1), "northwest": (-1, -1)}
PAPER_ORDER = ("north", "south", "east", "west", "northwest", "northeast", "southwest", "southeast")
DRINK_PROMPT = "What do you want to drink?"
#: Why NetHack refuses ``options_offered=all``.
NO_FULL_LIST = ("options_offered=all is refused on NetHack: its options name what the state holds (an attack per "
                "kind of adjacent monster, a drink per potion held), so it has no full option list; use applicable")
_ARTICLE = re.compile(r"^(a|an|the|\d+)\s+")


@functools.lru_cache(maxsize=32)
def _state_bytes(data: bytes) -> State:
    return decode(np.frombuffer(data, dtype=np.uint8))


def read(obs: np.ndarray) -> State:
    return _state_bytes(np.ascontiguousarray(obs).tobytes())


def _adjacent_monsters(state: State) -> list[tuple[str, str]]:
    """(monster name, move towards it) for each kind of monster next to the agent, clockwise."""
    names, is_monster = language.glyph_names(), language.monster_glyphs()
    ax, ay = state.pos
    found: dict[str, str] = {}
    for move in ("north", "northeast", "east", "southeast", "south", "southwest", "west", "northwest"):
        dx, dy = OFFSETS[move]
        x, y = ax + dx, ay + dy
        if 0 <= y < state.glyphs.shape[0] and 0 <= x < state.glyphs.shape[1] and is_monster[state.glyphs[y, x]]:
            found.setdefault(names[state.glyphs[y, x]], move)
    return list(found.items())


def _potions(state: State) -> list[tuple[str, str]]:
    """(letter, description without its article) of the potions in the inventory."""
    return [(letter, _ARTICLE.sub("", item)) for letter, item in state.inventory if "potion" in item]


class Skills:
    """The option machinery for one task's action set (``action_names`` of the env)."""

    def __init__(self, action_names: tuple[str, ...]):
        self.action_names = action_names
        self.index = {name: i for i, name in enumerate(action_names)}
        self.can_drink = "quaff" in self.index

    # --- options --------------------------------------------------------------------
    def offered(self, state: State) -> list[Option]:
        out = [Option("move", move, f"move {move}") for move in PAPER_ORDER]
        out += [Option("attack", move, f"attack the {name}") for name, move in _adjacent_monsters(state)]
        if self.can_drink:
            out += [Option("drink", letter, f"drink the {item}") for letter, item in _potions(state)]
        return out

    def options(self, obs: np.ndarray) -> list[Option]:
        return self.offered(read(obs))

    def text_options(self, text: str) -> list[str]:
        lines = re.findall(r'"([^"]*)"', text) or [text]
        out = [f"move {move}" for move in PAPER_ORDER]
        monsters = language.monster_names()
        seen_attacks = []
        for line in lines:
            m = re.match(r"You see a (.+) adjacent (.+)$", line)
            if m and m.group(1) in monsters and m.group(1) not in seen_attacks:
                seen_attacks.append(m.group(1))
        # Clockwise from north, as the options list them: order by the first direction named.
        first = {}
        for line in lines:
            m = re.match(r"You see a (.+) adjacent (.+)$", line)
            if m and m.group(1) in seen_attacks:
                direction = re.split(r",| and ", m.group(2))[0].strip()
                first.setdefault(m.group(1), language.DIRECTIONS.index(direction))
        out += [f"attack the {name}" for name in sorted(seen_attacks, key=lambda n: first[n])]
        if self.can_drink:
            out += [f"drink the {_ARTICLE.sub('', line[len('You have '):])}" for line in lines
                    if line.startswith("You have ") and "potion" in line]
        return out

    # --- ActionNet ------------------------------------------------------------------
    def one_hot(self, name: str) -> np.ndarray:
        dist = np.zeros(len(self.action_names), dtype=np.float32)
        dist[self.index[name]] = 1.0
        return dist

    def action_net(self, option: Option, obs: np.ndarray) -> np.ndarray:
        if option.kind in ("move", "attack"):
            return self.one_hot(option.target)
        if option.kind == "drink":
            state = read(obs)
            if DRINK_PROMPT in state.message:  # the game asks for the letter
                letter = option.target
                return self.one_hot(letter) if letter in self.index else self.one_hot("quaff")
            return self.one_hot("quaff")
        raise ValueError(f"unknown NetHack option {option.label!r}")

    # --- expert ---------------------------------------------------------------------
    def expert(self, obs: np.ndarray) -> Option:
        """LavaCross: drink the potion unless levitating, then the shortest path to the stairs
        (lava passable only while levitating). Monster: attack an adjacent monster, else the
        shortest path to the stairs."""
        state = read(obs)
        offered = self.offered(state)
        by_kind = {o.kind: o for o in reversed(offered)}
        if "drink" in by_kind and not state.levitating:
            return by_kind["drink"]
        if "Really attack" in state.message:  # a peaceful monster: answer no ('n' is the southeast key)
            return next(o for o in offered if o.label == "move southeast")
        if "attack" in by_kind:
            return by_kind["attack"]
        move = path_step(state)
        return next(o for o in offered if o.kind == "move" and o.target == (move or "north"))


def _passable(state: State) -> np.ndarray:
    g = state.glyphs
    cmap = language.cmap_glyph
    ok = np.isin(g, [cmap(i) for i in (language.CMAP_FLOOR, language.CMAP_DARK, language.CMAP_DOORWAY, 13, 14,
                                       21, 22, 23, language.CMAP_STAIRS_DOWN)])
    ok |= (g >= 1906) & (g < 2359)  # objects lying on the floor
    if state.levitating:
        ok |= np.isin(g, [cmap(language.CMAP_LAVA), cmap(language.CMAP_WATER)])
    ax, ay = state.pos
    ok[ay, ax] = True
    return ok


def path_step(state: State) -> str | None:
    """The first move of a shortest 8-connected path to the stairs down, None if none."""
    g = state.glyphs
    goals = np.argwhere(g == language.cmap_glyph(language.CMAP_STAIRS_DOWN))
    if not len(goals):
        return None
    free = _passable(state)
    doorway = np.isin(g, [language.cmap_glyph(i) for i in (language.CMAP_DOORWAY, 13, 14)])
    start = state.pos[::-1]  # (row, col)
    goal = {tuple(p) for p in goals.tolist()}
    first: dict[tuple[int, int], str | None] = {start: None}
    queue = deque([start])
    while queue:
        y, x = queue.popleft()
        if (y, x) in goal:
            return first[(y, x)]
        for move in MOVES:
            dx, dy = OFFSETS[move]
            ny, nx = y + dy, x + dx
            if not (0 <= ny < g.shape[0] and 0 <= nx < g.shape[1]) or (ny, nx) in first or not free[ny, nx]:
                continue
            if dx and dy and (doorway[y, x] or doorway[ny, nx]):
                continue  # NetHack: no diagonal moves into or out of a doorway
            first[(ny, nx)] = first[(y, x)] or move
            queue.append((ny, nx))
    return None


def bind(action_names: tuple[str, ...]) -> tuple[Callable, ...]:
    s = Skills(action_names)
    return s.options, s.action_net, s.expert, s.text_options
