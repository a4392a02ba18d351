"""Prompt templates as data (``prompts/<Task>.toml`` in the repository, installed as the package
data of ``ihac_cli.prompts``), rendered after the paper's appendix:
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
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import UserError

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _installed_prompts() -> Traversable:
    """The templates shipped with the package: pyproject.toml maps the repository's prompts/
    to ``ihac_cli.prompts``, so a wheel and an editable install both find them there."""
    try:
        return resources.files("ihac_cli.prompts")
    except ModuleNotFoundError:  # pragma: no cover
        # An editable install made before pyproject.toml had the mapping (re-run
        # `pip install -e .`): its checkout still has the folder.
        return Path(__file__).resolve().parents[2] / "prompts"


#: Where the templates live: $IHAC_PROMPTS_DIR, else the package data of ``ihac_cli.prompts``.
PROMPTS_DIR: Path | Traversable = (Path(os.environ["IHAC_PROMPTS_DIR"]) if os.environ.get("IHAC_PROMPTS_DIR")
                                   else _installed_prompts())


def _choose(options: list[str]) -> str:
    return f"Choose an option from {json.dumps(options)}."


STYLES = ("ihac", "baseline")
DEFAULT_STYLE = STYLES[0]  # IHAC's prompt (title, description, examples)


@dataclass(frozen=True)
class PromptTemplate:
    task: str
    title: str
    description: str
    examples: tuple[tuple[str, tuple[str, ...], str], ...]
    style: str = DEFAULT_STYLE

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
def load_template(task: str, directory: Path | Traversable = PROMPTS_DIR, style: str = DEFAULT_STYLE) -> PromptTemplate:
    """The task's prompt: ``ihac`` (title, description, examples) or ``baseline``.

    ``directory`` is a folder (a path or a string) or an importlib.resources Traversable."""
    if style not in STYLES:
        raise UserError(f"unknown prompt style {style!r}; valid: {', '.join(STYLES)}")
    if style == "baseline":
        return PromptTemplate(task=task, title="", description="", examples=(), style="baseline")
    if isinstance(directory, (str, os.PathLike)):
        directory = Path(directory)
    path = directory.joinpath(f"{task}.toml")
    if not path.is_file():
        raise UserError(f"no prompt template for {task} ({path} is missing); add prompts/{task}.toml")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        examples = tuple((e["observation"], tuple(e["options"]), e["answer"]) for e in data.get("examples", []))
        return PromptTemplate(task=data.get("task", task), title=data["title"], description=data["description"],
                              examples=examples)
    except (tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
        raise UserError(f"prompt template {path} is malformed ({exc}); see prompts/SimpleDoorKey.toml") from None
