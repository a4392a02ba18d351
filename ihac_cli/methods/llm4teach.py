"""LLM4Teach (Zhou et al. 2023): the student acts; PPO plus a decaying distillation term
ks · CE(π_LLM, π_θ) towards the teacher's (sampled) answer frequencies, asked every step."""

from __future__ import annotations

from .base import Method, Switches


class LLM4Teach(Method):
    name = "llm4teach"
    label = "LLM4Teach"
    summary = "PPO + distillation to the teacher's answers every step (a baseline)"
    switches = Switches(llm=True, prompt="baseline", sampling="none", il="off", distill=True, critic="v")
    order = 30

    def paper_calls(self, offered: float) -> tuple[str, float]:
        """The paper's LLM4Teach "queries the LLM five times per step" (§4.4)."""
        return "sample", 5.0
