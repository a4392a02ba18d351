"""PPO alone (Schulman et al. 2017): the student acts and learns with no teacher."""

from __future__ import annotations

from .base import Method, Switches


class PPOMethod(Method):
    name = "ppo"
    label = "PPO"
    summary = "PPO alone, no teacher"
    switches = Switches(llm=False, prompt="ihac", sampling="none", il="off", distill=False, critic="v")
    order = 90
    default = True
