"""Task registry. Every subpackage of ``ihac_cli.envs`` is an env family exposing ``TASKS``
(and, for ``ihac report``, optionally ``REPORT_TABLE``)."""

from __future__ import annotations

import importlib
import pkgutil
from functools import lru_cache

from ..errors import UserError
from .base import STANDARD_COLUMNS, Option, ReportTable, Task

__all__ = ["Option", "ReportTable", "Task", "all_tasks", "describe_tasks", "family_defaults", "get_task",
           "report_table", "task_names"]


@lru_cache(maxsize=1)
def _registry() -> tuple[dict[str, Task], dict[str, str], dict[str, ReportTable]]:
    tasks: dict[str, Task] = {}
    aliases: dict[str, str] = {}
    tables: dict[str, ReportTable] = {}
    for info in pkgutil.iter_modules(__path__):
        if not info.ispkg:
            continue
        family = importlib.import_module(f"{__name__}.{info.name}")
        for task in getattr(family, "TASKS", []):
            tasks[task.name] = task
            for alias in (task.name, *task.aliases):
                aliases[alias.lower()] = task.name
        default = getattr(family, "FAMILY_DEFAULT", None)
        if default:
            aliases.setdefault(family.FAMILY.lower(), default)
        if getattr(family, "REPORT_TABLE", None) is not None:
            tables[family.FAMILY] = family.REPORT_TABLE
    return tasks, aliases, tables


def report_table(family: str) -> ReportTable:
    """The family's results table for ``ihac report`` (the standard columns, named after the
    family, where it registers none)."""
    return _registry()[2].get(family) or ReportTable(family, STANDARD_COLUMNS)


def all_tasks() -> list[Task]:
    return list(_registry()[0].values())


def task_names() -> list[str]:
    return [t.name for t in all_tasks()]


def describe_tasks() -> str:
    """Every task with its abbreviations, in words: ``SimpleDoorKey (SDK), TwoDoorKey (TDK/TwoDoor), ...``."""
    return ", ".join(f"{t.name} ({'/'.join(t.aliases)})" if t.aliases else t.name for t in all_tasks())


def family_defaults() -> dict[str, str]:
    """Family name -> the task the name selects (``--env minigrid``: SimpleDoorKey)."""
    aliases = _registry()[1]
    families = dict.fromkeys(t.family for t in all_tasks())
    return {f: aliases[f.lower()] for f in families if f.lower() in aliases}


def get_task(name: str) -> Task:
    """Resolve a task by name, abbreviation or family alias, case-insensitively."""
    tasks, aliases, _ = _registry()
    key = aliases.get(str(name).strip().lower())
    if key is None:
        names = describe_tasks()
        families = sorted({t.family for t in tasks.values()})
        raise UserError(f"unknown env {name!r}; valid names: {names}; family aliases: {', '.join(families)}")
    return tasks[key]
