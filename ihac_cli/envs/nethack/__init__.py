"""NetHack family through MiniHack: LavaCross and Monster (paper §4.3, appendix B.3; docs/manual.md, "NetHack")."""

from __future__ import annotations

import gymnasium as gym

from ..base import STANDARD_COLUMNS, ReportColumn, ReportTable, Task, gym_factory
from . import language, network, skills  # noqa: F401  (network registers the nethack-glyphs encoder)

FAMILY = "nethack"
FAMILY_DEFAULT = "LavaCross"
#: Success per task x method x teacher with tokens; the paper gives only relative figures
#: for LavaCross (IHAC +14.75% success vs LLMxHRL, +21.31% vs LLM4Teach; 90% / 95% fewer tokens).
REPORT_TABLE = ReportTable("nethack", (ReportColumn("success_%", "success_rate", "success_rate", 1, scale=100),
                                       *STANDARD_COLUMNS[:2]))
#: Table 4/5 beyond what paper-hparams.csv maps; the CPU-sized glyph network.
PRESET = {"encoder": "nethack-glyphs", "lambda_decay": 0.97}

_SPECS = [
    # name, aliases, max steps, description, action names (documented in docs/manual.md)
    ("LavaCross", ("LC",), 400, "drink the potion of levitation in the inventory, float over the lava, reach the stairs"),
    ("Monster", ("MON",), 200, "a 10x10 room with two monsters chasing the agent; reach the stairs"),
]


def _trans(obs) -> str:
    return language.describe(skills.read(obs))


TASKS: list[Task] = []
for _name, _aliases, _max_steps, _desc in _SPECS:
    _id = f"ihac/{_name}-v0"
    if _id not in gym.registry:
        gym.register(_id, entry_point="ihac_cli.envs.nethack.game:NetHackEnv", disable_env_checker=True,
                     kwargs={"task": _name, "max_steps": _max_steps})
    from .game import REWARDS as _REWARDS
    from .game import action_names as _action_names

    _names = _action_names(_name)
    _options, _action_net, _expert, _text_options = skills.bind(_names)
    TASKS.append(Task(
        name=_name, family=FAMILY, env_id=_id, make_env=gym_factory(_id), trans=_trans, options=_options,
        action_net=_action_net, expert=_expert, text_options=_text_options, action_names=_names,
        max_steps=_max_steps, aliases=_aliases, description=_desc, preset_overrides=PRESET,
        encoders=("nethack-glyphs",), rewards=_REWARDS, all_refused=skills.NO_FULL_LIST,
    ))

