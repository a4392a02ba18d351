"""Trans for NetHack in pure Python, after the NetHack language wrapper (Goodger et al. 2023)
as the paper's prompts show it (appendix B.3):

    "You have a +1 club (weapon in hand)", ..., "HP: 16/16", "Hunger: Not Hungry",
    "Condition: Levitating", "You see a stairs down very near east",
    "You see a lava adjacent southwest and west"

Every named thing on the map gets, per 16-point direction, its nearest cell; the directions
of one name at one distance word merge into one line ("north, northeast, and northwest").
Distance words (Chebyshev): 1 adjacent, 2 very near, 3-5 near, 6-19 far, >= 20 very far.
Lines go from the farthest word to the nearest, as in the paper's example, then clockwise
from north. Names come from NLE's own tables (permonst, objects, cmap) with the wrapper's
wording where it differs ("lava", "stairs down", "dark area"); the floor and solid rock are
not named. Left out of the paper's status lines: those that change every step (Time,
Position, Score) and the constant attributes, so a task has few distinct texts.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from nle import nethack as nh

from .layout import BL_HP, BL_HPMAX, BL_HUNGER, State

DIRECTIONS = ("north", "north northeast", "northeast", "east northeast", "east", "east southeast", "southeast",
              "south southeast", "south", "south southwest", "southwest", "west southwest", "west",
              "west northwest", "northwest", "north northwest")
DISTANCES = ("adjacent", "very near", "near", "far", "very far")
HUNGER = ("Satiated", "Not Hungry", "Hungry", "Weak", "Fainting", "Fainted", "Starved")
#: cmap index -> the wrapper's name; None: not named (solid rock, room floor).
CMAP_NAMES = {0: None, 1: "vertical wall", 2: "horizontal wall", 3: "northwest corner", 4: "northeast corner",
              5: "southwest corner", 6: "southeast corner", 19: None, 20: "dark area", 23: "stairs up",
              24: "stairs down", 32: "water", 34: "lava"}
CMAP_FLOOR, CMAP_DARK, CMAP_DOORWAY, CMAP_STAIRS_DOWN, CMAP_WATER, CMAP_LAVA = 19, 20, 12, 24, 32, 34


@functools.lru_cache(maxsize=1)
def glyph_names() -> tuple[str | None, ...]:
    """The name of every glyph (None: not named)."""
    names: list[str | None] = []
    for g in range(nh.MAX_GLYPH):
        if nh.glyph_is_monster(g):
            names.append(nh.permonst(nh.glyph_to_mon(g)).mname)
        elif nh.glyph_is_object(g):
            otyp = nh.glyph_to_obj(g)
            descr = nh.objdescr.from_idx(otyp)
            kind = nh.class_sym.from_oc_class(nh.objclass(otyp).oc_class).explain
            # A random appearance ("emerald potion") is what the glyph shows, not the identity.
            names.append(f"{descr.oc_descr} {kind}" if descr.oc_descr else descr.oc_name)
        elif nh.glyph_is_cmap(g):
            c = nh.glyph_to_cmap(g)
            names.append(CMAP_NAMES[c] if c in CMAP_NAMES else nh.symdef.from_idx(c).explanation)
        else:
            names.append(None)
    return tuple(names)


@functools.lru_cache(maxsize=1)
def monster_glyphs() -> np.ndarray:
    return np.array([nh.glyph_is_monster(g) for g in range(nh.MAX_GLYPH)])


@functools.lru_cache(maxsize=1)
def monster_names() -> frozenset[str]:
    return frozenset(nh.permonst(i).mname for i in range(nh.NUMMONS))


def cmap_glyph(index: int) -> int:
    return nh.GLYPH_CMAP_OFF + index


def distance_word(d: int) -> str:
    return DISTANCES[0 if d <= 1 else 1 if d == 2 else 2 if d <= 5 else 3 if d <= 19 else 4]


def direction(dx: int, dy: int) -> int:
    """16-point sector of an offset (dx east, dy south), 0 = north, clockwise."""
    angle = math.degrees(math.atan2(dx, -dy)) % 360
    return int((angle + 11.25) // 22.5) % 16


def join(words: list[str]) -> str:
    if len(words) <= 2:
        return " and ".join(words)
    return ", ".join(words[:-1]) + ", and " + words[-1]


def seen(state: State) -> dict[str, dict[int, int]]:
    """name -> {direction: Chebyshev distance of its nearest cell}."""
    names = glyph_names()
    ax, ay = state.pos
    out: dict[str, dict[int, int]] = {}
    ys, xs = np.nonzero(state.glyphs != cmap_glyph(0))
    for y, x in zip(ys.tolist(), xs.tolist()):
        name = names[state.glyphs[y, x]]
        if name is None or (x, y) == (ax, ay):
            continue
        dx, dy = x - ax, y - ay
        d, sector = max(abs(dx), abs(dy)), direction(dx, dy)
        per = out.setdefault(name, {})
        if d < per.get(sector, 1 << 30):
            per[sector] = d
    return out


def see_lines(state: State) -> list[str]:
    lines = []
    for name, per in seen(state).items():
        by_word: dict[int, list[int]] = {}
        for sector, d in per.items():
            by_word.setdefault(DISTANCES.index(distance_word(d)), []).append(sector)
        for word, sectors in by_word.items():
            sectors.sort()
            lines.append((-word, sectors[0], name, f"You see a {name} {DISTANCES[word]} "
                                                   f"{join([DIRECTIONS[s] for s in sectors])}"))
    return [line for *_, line in sorted(lines)]


def status_lines(state: State) -> list[str]:
    bl = state.blstats
    hunger = HUNGER[int(bl[BL_HUNGER])] if 0 <= int(bl[BL_HUNGER]) < len(HUNGER) else "Unknown"
    return [f"HP: {int(bl[BL_HP])}/{int(bl[BL_HPMAX])}", f"Hunger: {hunger}",
            f"Condition: {'Levitating' if state.levitating else 'None'}"]


def describe(state: State) -> str:
    lines = [f"Message: {state.message}"] if state.message else []
    lines += [f"You have {item}" for _, item in state.inventory]
    lines += status_lines(state) + see_lines(state)
    return ", ".join(f'"{line}"' for line in lines) + "."
