"""LLM×HRL (Prakash et al. 2023): actions from the fixed mixture (1-λ)π_θ + λπ_LLM every step,
PPO on them (``mixture_ratio`` picks the surrogate, docs/manual.md)."""

from __future__ import annotations

from .base import Method, Switches


class LLMxHRL(Method):
    name = "llmxhrl"
    label = "LLMxHRL"
    summary = "PPO on actions from a fixed student/teacher mixture every step (a baseline)"
    switches = Switches(llm=True, prompt="baseline", sampling="fixed", il="off", distill=False, critic="v")
    order = 40

    def paper_calls(self, offered: float) -> tuple[str, float]:
        """The paper's LLM×HRL queries "11 times per step" on Crafter (§4.4): once per option offered."""
        return "score", offered
