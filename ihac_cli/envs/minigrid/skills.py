"""Trans, options, ActionNet and the expert for the MiniGrid tasks; all read the memory map."""

from __future__ import annotations

import functools

import numpy as np
from minigrid.core.constants import OBJECT_TO_IDX

from ..base import Option
from .planning import DROP, LEFT, PICKUP, TOGGLE, View, explore_action, plan_to_face, read_view
from .rooms import N_ACTIONS

KEY, BOX, DOOR = OBJECT_TO_IDX["key"], OBJECT_TO_IDX["box"], OBJECT_TO_IDX["door"]
NAME = {KEY: "key", BOX: "box", DOOR: "door"}
EXPLORE = Option("explore", None, "explore")


_ACTABLE = np.zeros(256, dtype=bool)
_ACTABLE[[KEY, BOX, DOOR]] = True


def _cells(view: View, obs: np.ndarray) -> dict[int, list[tuple[int, int]]]:
    """The known keys, boxes and closed doors, each kind's cells in (x, y) order: one pass over
    the map (np.nonzero yields row-major order, which is sorted (x, y))."""
    xs, ys = np.nonzero(_ACTABLE[view.obj])
    found: dict[int, list[tuple[int, int]]] = {KEY: [], BOX: [], DOOR: []}
    for x, y, kind, state in zip(xs.tolist(), ys.tolist(), view.obj[xs, ys].tolist(), obs[xs, ys, 2].tolist()):
        if kind != DOOR or state != 0:  # an open door is no longer something to act on
            found[kind].append((x, y))
    return found


def _known(obs: np.ndarray) -> tuple[View, dict[int, list[tuple[int, int]]]]:
    """The agent's view and the known keys, boxes and doors of a memory map. Trans, options,
    the expert and the ActionNet all read the same state within a step, so the last few
    answers are kept (keyed by the map's bytes; the arrays they hold are read-only)."""
    return _read(obs)[:2]


def _read(obs: np.ndarray) -> tuple[View, dict[int, list[tuple[int, int]]], tuple[Option, ...]]:
    """(view, known objects, options offered) of a memory map."""
    return _read_bytes(obs.tobytes(), obs.shape)


@functools.lru_cache(maxsize=32)
def _read_bytes(data: bytes, shape: tuple[int, ...]) -> tuple[View, dict[int, list[tuple[int, int]]],
                                                              tuple[Option, ...]]:
    obs = np.frombuffer(data, dtype=np.uint8).reshape(shape)
    view = read_view(obs)
    view.passable.setflags(write=False)
    known = _cells(view, obs)
    return view, known, _offered(view, known)  # the teacher and the expert both ask for the options


def _names(kind: int, cells: list[tuple[int, int]]) -> list[str]:
    if len(cells) == 1:
        return [NAME[kind]]
    return [f"{NAME[kind]} {i + 1}" for i in range(len(cells))]


def trans(obs: np.ndarray) -> str:
    """State -> text, objects in a fixed order (keys, boxes, doors) without positions, so a
    task has few distinct descriptions: ``Agent sees key, door, holds nothing.``"""
    view, known = _known(obs)
    seen = [n for k in (KEY, BOX, DOOR) for n in _names(k, known[k])]
    holds = NAME.get(view.carrying, "nothing")
    return f"Agent sees {', '.join(seen) if seen else 'nothing'}, holds {holds}."


def options(obs: np.ndarray) -> list[Option]:
    """The options offered in a state, in a fixed order; ``explore`` is always offered."""
    return list(_read(obs)[2])


def _offered(view: View, known: dict[int, list[tuple[int, int]]]) -> tuple[Option, ...]:
    offered = [EXPLORE]
    if view.carrying == 0:
        for name, cell in zip(_names(KEY, known[KEY]), known[KEY]):
            offered.append(Option("pickup", cell, f"go to {name}, pick up {name}"))
    for name, cell in zip(_names(BOX, known[BOX]), known[BOX]):
        offered.append(Option("toggle", cell, f"go to {name}, toggle {name}"))
    for name, cell in zip(_names(DOOR, known[DOOR]), known[DOOR]):
        offered.append(Option("open", cell, f"go to {name}, open {name}"))
    if view.carrying:
        offered.append(Option("drop", None, f"drop {NAME.get(view.carrying, 'object')}"))
    return tuple(offered)


def text_options(text: str) -> list[str]:
    """Option labels for a Trans text such as ``Agent sees key, door, holds nothing.``
    (angle brackets as in ``<key>`` are allowed), in the order ``options`` offers them."""
    clean = text.replace("<", "").replace(">", "").strip().rstrip(".")
    seen_part, _, holds = clean.partition("holds")
    seen = [s.strip() for s in seen_part.replace("Agent sees", "").split(",") if s.strip()]
    holds = holds.strip(" ,") or "nothing"
    names = {kind: [s for s in seen if s.split()[0] == kind] for kind in ("key", "box", "door")}
    offered = ["explore"]
    if holds == "nothing":
        offered += [f"go to {n}, pick up {n}" for n in names["key"]]
    offered += [f"go to {n}, toggle {n}" for n in names["box"]]
    offered += [f"go to {n}, open {n}" for n in names["door"]]
    if holds != "nothing":
        offered.append(f"drop {holds}")
    return offered


#: ``options_offered=all``: the labels ``full_labels`` lists, by the skill each names.
_FULL_KINDS = {"explore": "explore", "go to key, pick up key": "pickup", "go to box, toggle box": "toggle",
               "go to door, open door": "open", "drop key": "drop", "drop box": "drop"}
_TARGET_KIND = {"pickup": KEY, "toggle": BOX, "open": DOOR}
#: Why TwoDoorKey refuses ``options_offered=all``.
TWO_DOORS = ("options_offered=all is refused on TwoDoorKey: Trans names its doors by how many are known ('door', "
             "or 'door 1' and 'door 2'), so it has no fixed option list; use applicable")


def full_labels(box: bool) -> tuple[str, ...]:
    """Every label ``options`` can offer in a task whose layout holds one key, one door and,
    with ``box``, one box (``options_offered=all``), in the order ``options`` offers them."""
    return tuple(label for label in _FULL_KINDS if box or "box" not in label)


def option_for(label: str, obs: np.ndarray) -> Option:
    """The option a label of ``full_labels`` stands for in a state: the state's own where it
    offers the label, else the skill aimed at the known object it names (picking up a key
    while holding something, which the game ignores), else at nothing (the ActionNet
    explores); a drop with empty hands is a drop the game ignores."""
    view, known, offered = _read(obs)
    for option in offered:
        if option.label == label:
            return option
    kind = _FULL_KINDS[label]
    cells = known.get(_TARGET_KIND.get(kind, -1), [])
    return Option(kind, cells[0] if cells else None, label)


def _one_hot(action: int) -> np.ndarray:
    dist = np.zeros(N_ACTIONS, dtype=np.float32)
    dist[action] = 1.0
    return dist


def _explore(view: View) -> np.ndarray:
    action = explore_action(view)
    if action is None:  # nothing left to see: wander
        dist = np.zeros(N_ACTIONS, dtype=np.float32)
        dist[:3] = 1 / 3
        return dist
    return _one_hot(action)


def action_net(option: Option, obs: np.ndarray) -> np.ndarray:
    """Option + state -> distribution over the primitive actions. Go-to skills take the
    first step of an A* plan over (x, y, direction); interact skills fire when facing the
    target; an unreachable target falls back to exploring."""
    view = _known(obs)[0]
    if option.kind == "explore":
        return _explore(view)
    if option.kind == "drop":
        front_free = view.passable[view.front] and view.obj[view.front] != DOOR
        return _one_hot(DROP if front_free else LEFT)
    interact = PICKUP if option.kind == "pickup" else TOGGLE
    if option.target is None:  # options_offered=all: an option whose object is not known yet
        return _explore(view)
    step = plan_to_face(view, {option.target})
    if step is None:
        return _explore(view)
    return _one_hot(interact if step == -1 else step)


def expert(obs: np.ndarray) -> Option:
    """The hand-written ideal teacher: get the key (from the box if need be), then open the
    nearest door; explore while what is needed has not been seen."""
    view, known, offered = _read(obs)

    def pick(kind: str, cells: list[tuple[int, int]]) -> Option:
        x, y = view.pos
        cell = min(cells, key=lambda c: (abs(c[0] - x) + abs(c[1] - y), c))
        return next(o for o in offered if o.kind == kind and o.target == cell)

    if view.carrying == KEY and known[DOOR]:
        return pick("open", known[DOOR])
    if view.carrying == 0 and known[KEY]:
        return pick("pickup", known[KEY])
    if view.carrying == 0 and known[BOX]:
        return pick("toggle", known[BOX])
    return EXPLORE
