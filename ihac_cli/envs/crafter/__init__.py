"""Crafter family: MakeStonePickaxe and MakeWoodPickaxe (paper §4.4, appendix B.4; docs/manual.md, "Crafter")."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from ..base import ReportColumn, ReportTable, Task, gym_factory
from . import network, skills  # noqa: F401  (network registers the crafter-local encoder)
from .world import TASK_ACHIEVEMENTS

FAMILY = "crafter"
FAMILY_DEFAULT = "MakeStonePickaxe"
#: The paper's Crafter table (Figure 6): % of evaluation episodes that unlocked each achievement.
def crafter_score(rates: dict[str, float]) -> float:
    """Crafter's headline score (Hafner 2022, "Benchmarking the Spectrum of Agent
    Capabilities"): the geometric mean of the achievements' success rates in percent, offset
    by one so that an achievement never unlocked counts: exp(mean ln(1 + s_i)) - 1, here over
    the task's five achievements (the benchmark's is over all 22)."""
    s = np.array([100.0 * rates[a] for a in TASK_ACHIEVEMENTS], dtype=float)
    return float(np.exp(np.mean(np.log1p(s))) - 1.0) if np.isfinite(s).all() else math.nan


REPORT_TABLE = ReportTable("crafter", (
    *(ReportColumn(f"{name}_%", name, name, 1, scale=100) for name in TASK_ACHIEVEMENTS),
    ReportColumn("crafter_score_%", "", digits=2, derive=crafter_score, derived_from=TASK_ACHIEVEMENTS),
    ReportColumn("avg_step", "avg_steps", "avg_steps", 1),
    ReportColumn("avg_success_rate", "success_rate", "success_rate"),
))
MAX_STEPS = 512  # Table 7 (upstream's default is 10,000)

#: Table 6/7 and Moon et al. 2023 (configs/ppo_ad.yaml) beyond what paper-hparams.csv maps:
#: γ 0.95, GAE λ 0.65, 8 minibatches of the 8 x 512 steps; the CPU-sized symbolic network.
#: The teacher is offered all 11 options: the paper's Crafter prompts (appendix B.4) list all
#: 11 in every state, and its methods share one Trans (appendix A); §4.4 bills LLM×HRL 11
#: calls per step for it.
PRESET = {"gamma": 0.95, "gae_lambda": 0.65, "minibatch_size": 512, "encoder": "crafter-local", "hidden": 256,
          "options_offered": "all"}
#: ``--set network=impala``: the paper's network (Moon et al. 2023: IMPALA CNN on pixels,
#: 1024 hidden units) and PPG's auxiliary phase every 8 iterations (Table 6). A GPU's work.
NETWORKS = {"impala": {"encoder": "impala", "hidden": 1024, "aux_every": 8}}

_SPECS = [
    # name, aliases, goal, its achievements, description
    ("MakeStonePickaxe", ("MSP",), "make_stone_pickaxe", TASK_ACHIEVEMENTS,
     "collect wood, place a table, make a wood pickaxe, collect stone, make a stone pickaxe"),
    ("MakeWoodPickaxe", ("MWP",), "make_wood_pickaxe", TASK_ACHIEVEMENTS[:3],
     "collect wood, place a table, make a wood pickaxe"),
]


TASKS: list[Task] = []
for _name, _aliases, _goal, _achievements, _desc in _SPECS:
    _id = f"ihac/{_name}-v0"
    if _id not in gym.registry:
        # CrafterEnv counts steps itself (upstream's length); no TimeLimit on top.
        gym.register(_id, entry_point="ihac_cli.envs.crafter.world:CrafterEnv", disable_env_checker=True,
                     kwargs={"max_steps": MAX_STEPS, "goal": _goal, "task_achievements": _achievements})
    TASKS.append(Task(
        name=_name, family=FAMILY, env_id=_id, make_env=gym_factory(_id), trans=skills.trans, options=skills.options,
        action_net=skills.action_net, expert=skills.expert, text_options=skills.text_options,
        action_names=skills.ACTIONS, max_steps=MAX_STEPS, aliases=_aliases, description=_desc,
        preset_overrides=PRESET, encoders=("crafter-local", "impala"), outcomes=_achievements,
        rewards=("task", "upstream"), encoder_env_options={"impala": {"obs_mode": "pixels"}}, networks=NETWORKS,
        # The paper's LLMxHRL chooses among all 11 options at every step (appendix B.4).
        all_labels=skills.LABELS, option_for=skills.option_for, paper_offering="all",
    ))
