"""IHAC (paper §3, Algorithm 1): phase I imitates the teacher with annealed mixture sampling and
eq. 1 (algos/ihac.py), phase II is plain PPO from the same actor and critic, asking nothing.
Also IHAC+ (beyond the paper) and the ablation variants of paper §4.5, as data over IHAC."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from .base import Method, Switches
from .llmxhrl import LLMxHRL

IHAC_SWITCHES = Switches(llm=True, prompt="ihac", sampling="annealed", il="policy+value", distill=False, critic="q")


class IHAC(Method):
    name = "ihac"
    label = "IHAC"
    summary = "imitation of the teacher in phase I (eq. 1), then PPO asking nothing (the paper's method)"
    switches = IHAC_SWITCHES
    # Paper §4.5 (KeyInBox ablation): Base = LLM×HRL; NP adds IHAC's prompt; NP+NS anneals the
    # sampling for the whole run (no IL phase); NP+NS+IL adds phase I with the policy term only
    # (critic untouched); NP+NS+IL+TV is IHAC.
    variants = {
        "Base": LLMxHRL.switches,
        "NP": dataclasses.replace(LLMxHRL.switches, prompt="ihac"),
        "NP+NS": dataclasses.replace(LLMxHRL.switches, prompt="ihac", sampling="annealed"),
        "NP+NS+IL": dataclasses.replace(IHAC_SWITCHES, il="policy"),
        "NP+NS+IL+TV": IHAC_SWITCHES,
    }
    compared_with = ("llmxhrl", "llm4teach")
    proposed = True
    order = 10

    def paper_calls(self, offered: float) -> tuple[str, float]:
        """One answer per phase-I step (the paper's IHAC asks the LLM for an option)."""
        return "generate", 1.0


class IHACPlus(Method):
    """IHAC with an anchor KL at the switch (beyond the paper; docs/results.md, "IHAC's
    hand-over"): phase II starts with KL(π_θ ‖ π_phase-I) at coefficient 1, decaying linearly
    to 0 over as many iterations as phase I had (500 at the paper's 5,000)."""

    name = "ihac+"
    label = "IHAC+"
    summary = "IHAC with a decaying KL to the phase-I policy early in phase II (beyond the paper)"
    switches = IHAC_SWITCHES
    order = 20

    def defaults(self, iterations: int, pretrain_fraction: float) -> dict[str, Any]:
        return {"anchor_kl_coef": 1.0, "anchor_kl_iterations": max(1, math.ceil(pretrain_fraction * iterations))}
