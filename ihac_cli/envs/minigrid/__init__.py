"""MiniGrid family: SimpleDoorKey, TwoDoorKey, KeyInBox, RandomBoxKey (docs/manual.md, "Tasks")."""

from __future__ import annotations

import gymnasium as gym

from ..base import STANDARD_COLUMNS, ReportTable, Task, gym_factory
from . import network, skills  # noqa: F401  (network registers the ego and flat encoders)
from .rooms import ACTION_NAMES, KeyInBoxEnv, RandomBoxKeyEnv, SimpleDoorKeyEnv, TwoDoorKeyEnv

FAMILY = "minigrid"
#: The family's name also selects this task (``--env minigrid``).
FAMILY_DEFAULT = "SimpleDoorKey"
#: The paper's Table 1: Avg. Step, Avg. Return, Avg. Success Rate (plus tokens, for every family).
REPORT_TABLE = ReportTable("table1", STANDARD_COLUMNS)

_SPECS = [
    # name, env class, aliases, max steps, description
    ("SimpleDoorKey", SimpleDoorKeyEnv, ("SDK",), 150, "find the key, open the locked door"),
    ("TwoDoorKey", TwoDoorKeyEnv, ("TDK", "TwoDoor"), 150, "20x20 room, key in the centre, open either of two doors"),
    ("KeyInBox", KeyInBoxEnv, ("KIB",), 100, "the key is inside a box"),
    ("RandomBoxKey", RandomBoxKeyEnv, ("RBK", "RandomDoorKey"), 100, "the key is in the box or beside it"),
]


def _register(name: str, cls: type, max_steps: int) -> str:
    env_id = f"ihac/{name}-v0"
    if env_id not in gym.registry:
        # MiniGrid counts steps itself and truncates at max_steps; no TimeLimit on top.
        gym.register(env_id, entry_point=cls, kwargs={"max_steps": max_steps}, disable_env_checker=True)
    return env_id


#: ``options_offered=all``: the full option list of each task whose layout holds one object of
#: each kind (TwoDoorKey's two doors are named by how many are known: refused there).
_ALL_LABELS = {"SimpleDoorKey": skills.full_labels(box=False), "KeyInBox": skills.full_labels(box=True),
               "RandomBoxKey": skills.full_labels(box=True)}

TASKS: list[Task] = []
for _name, _cls, _aliases, _max_steps, _desc in _SPECS:
    _id = _register(_name, _cls, _max_steps)
    TASKS.append(
        Task(
            name=_name,
            family=FAMILY,
            env_id=_id,
            make_env=gym_factory(_id),
            trans=skills.trans,
            options=skills.options,
            action_net=skills.action_net,
            expert=skills.expert,
            text_options=skills.text_options,
            action_names=ACTION_NAMES,
            max_steps=_max_steps,
            aliases=_aliases,
            description=_desc,
            all_labels=_ALL_LABELS.get(_name, ()),
            option_for=skills.option_for if _name in _ALL_LABELS else None,
            all_refused="" if _name in _ALL_LABELS else skills.TWO_DOORS,
        )
    )
