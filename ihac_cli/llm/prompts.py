"""Prompt templates as data (``prompts/<Task>.toml``), rendered after the paper's appendix:
problem title, description, examples, then the observation from Trans and
``Choose an option from [...]`` with the options offered in that state.

A rendered prompt is split into a ``prefix`` that is the same for every query of a task
(so a local model can keep its key/value states) and the state-specific ``suffix``.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from ..errors import UserError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Where the templates live: $IHAC_PROMPTS_DIR, else the repository's prompts/ folder.
PROMPTS_DIR = Path(os.environ.get("IHAC_PROMPTS_DIR", Path(__file__).resolve().parents[2] / "prompts"))


def _choose(options: list[str]) -> str:
    return f"Choose an option from {json.dumps(options)}."


STYLES = ("ihac", "baseline")


@dataclass(frozen=True)
class PromptTemplate:
    task: str
    title: str
    description: str
    examples: tuple[tuple[str, tuple[str, ...], str], ...]
    style: str = "ihac"

    @property
    def prefix(self) -> str:
        if self.style == "baseline":
            # LLM4Teach's prompt as the paper modified it (appendix A): the observation and
            # "Choose an option from [...]", nothing else.
            return "Observation : "
        lines = [f"Problem title : {self.title}", f"Description : {self.description}", "", "Example:"]
        for observation, options, answer in self.examples:
            lines += [f"Observation : {observation} {_choose(list(options))}", f"Answer : {answer}", ""]
        return "\n".join(lines) + "\nObservation : "

    def suffix(self, state_text: str, options: list[str]) -> str:
        return f"{state_text} {_choose(options)}"

    def render(self, state_text: str, options: list[str]) -> str:
        return self.prefix + self.suffix(state_text, options)


@cache
def load_template(task: str, directory: Path = PROMPTS_DIR, style: str = "ihac") -> PromptTemplate:
    """The task's prompt: ``ihac`` (title, description, examples) or ``baseline``."""
    if style not in STYLES:
        raise UserError(f"unknown prompt style {style!r}; valid: {', '.join(STYLES)}")
    if style == "baseline":
        return PromptTemplate(task=task, title="", description="", examples=(), style="baseline")
    path = Path(directory) / f"{task}.toml"
    if not path.exists():
        raise UserError(f"no prompt template for {task} ({path} is missing); add prompts/{task}.toml")
    try:
        data = tomllib.loads(path.read_text())
        examples = tuple((e["observation"], tuple(e["options"]), e["answer"]) for e in data.get("examples", []))
        return PromptTemplate(task=data.get("task", task), title=data["title"], description=data["description"],
                              examples=examples)
    except (tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
        raise UserError(f"prompt template {path} is malformed ({exc}); see prompts/SimpleDoorKey.toml") from None
