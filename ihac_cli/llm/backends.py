"""What every LLM backend offers the gateway: option scoring and answer generation.

A prompt reaches a backend split in two: ``prefix`` (the same for every query of a task)
and ``suffix`` (this state's observation and options). Backends that can keep a prefix's
key/value states (``local``) use the split; servers receive the concatenation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class Usage:
    prompt_tokens: int
    completion_tokens: int = 0


class Backend(Protocol):
    kind: str  # "local", "openai"
    model: str  # what the cache key and the ledger call it

    def score(self, prefix: str, suffix: str, continuations: list[str]) -> tuple[list[list[float]], Usage]:
        """Per-token log-probabilities of each continuation after the prompt."""

    def generate(self, prefix: str, suffix: str, *, temperature: float, max_tokens: int, seed: int) -> tuple[str, Usage]:
        """One answer; greedy when temperature == 0, else sampled reproducibly from ``seed``."""
