"""Which runs form one experiment, and what its setting is called in a table.

Runs are grouped by a key (task, method, teacher, ...) and inside a key by their setting
(``results.setting_of``: every config field but the seed and bookkeeping), so runs of
different lengths or hyperparameters are never averaged together; a setting is labelled
"default" where it is what ``ihac train`` gives its task, method and length, else by the
fields in which it differs. The report and the token accounting build their tables on this.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from importlib import resources
from typing import Any

import pandas as pd

from .errors import UserError
from .llm.backends import ORACLE
from .results import setting_of

#: Sweep kinds whose runs have tables of their own (ablation, sensitivity): they stay out of
#: Table 1 and of the studies that compare settings of one method.
OWN_TABLE_KINDS = ("ablate", "sensitivity")


def paper_table() -> list[dict[str, str]]:
    text = resources.files("ihac_cli").joinpath("data/paper-tables.csv").read_text()
    return list(csv.DictReader(text.splitlines()))


def order_key(key: Any) -> tuple[str, ...]:
    return tuple(str(k) for k in (key if isinstance(key, tuple) else (key,)))


def experiments(frame: pd.DataFrame, keys: list[str]) -> list[tuple[tuple, str, pd.DataFrame]]:
    """Runs grouped by ``keys`` and, inside a key, by their setting (every config field but the
    seed and bookkeeping), so runs of different lengths or hyperparameters are never averaged
    together. Returns (key, setting label, runs); the label ('' where the key has one setting,
    apart from ``FLAGGED`` values) is "default" for the setting ``ihac train`` gives the task, method and length, else the
    fields in which a setting differs from the key's other settings and from the defaults (the
    iterations and the teacher are columns of their own)."""
    if frame.empty:
        return []
    out = []
    groups = sorted(frame.groupby(keys, sort=False, dropna=False), key=lambda kg: order_key(kg[0]))
    for k, group in groups:
        settings = {s: g for s, g in group.groupby("setting", sort=False)}
        configs = {s: json.loads(s) for s in settings}
        varying = _varying(configs.values())
        labelled = [(flagged(configs[s]) if len(settings) == 1 else setting_label(configs[s], varying), g)
                    for s, g in settings.items()]
        for label, g in sorted(labelled, key=lambda lg: (lg[1]["iterations"].iloc[0], lg[0] != "default", lg[0])):
            out.append((k if isinstance(k, tuple) else (k,), label, g.assign(setting_label=label)))
    return out


#: Fields named in a setting's label wherever they leave their default, even where a key has
#: one setting: they change what a method is, so its rows must not pass for the default's
#: (``llm_mode``: how the teacher is asked, e.g. LLM4Teach scored instead of sampled;
#: ``options_offered``: which options it is offered, e.g. LLM×HRL all of Crafter's 11;
#: ``aux_phase``: ``results.collect``'s, critic-only for runs made before PPG's value head).
FLAGGED = ("mixture_ratio", "llm_mode", "options_offered", "aux_phase")


def _asks_a_model(config: dict[str, Any]) -> bool:
    """Whether the run's teacher is a model asked about Trans's text: not PPO (no teacher) and
    not the oracle, whose one-hot expert option is the same whatever else is offered."""
    from .methods import switches_of

    sw = switches_of(config)
    return sw is not None and sw.llm and config.get("llm_backend") != ORACLE


def flagged(config: dict[str, Any]) -> str:
    from .config import TrainConfig
    from .methods import get_method, switches_of

    sw = switches_of(config)
    asks = _asks_a_model(config)  # PPO and the oracle: no mode, no offering
    default = defaults_of(config) or {}  # the task's own defaults (Crafter offers all options)

    def effective(field: str, value: Any) -> Any:
        if field == "llm_mode":  # "" is the method's own mode
            return (value or get_method(config["method"]).llm_mode(sw)) if asks else ""
        if field == "options_offered":
            return value if asks else ""
        return value

    return ", ".join(f"{f}={config[f]}" for f in FLAGGED if f in config
                     and effective(f, config[f]) != effective(f, default.get(f, getattr(TrainConfig, f, None))))


def _varying(configs: Any) -> list[str]:
    """The fields (bar those shown apart) in which these settings' configs differ."""
    configs = list(configs)
    return sorted(f for f in set().union(*configs) - SHOWN_APART if len({json.dumps(c.get(f)) for c in configs}) > 1)


#: Fields the tables show in columns of their own, so setting labels leave them out.
SHOWN_APART = frozenset({"iterations", "env", "method", "variant", "llm_backend", "llm_model"})


def defaults_of(config: dict[str, Any]) -> dict[str, Any] | None:
    """The setting ``ihac train`` gives a run's task, method, variant and length (None where it
    cannot be built: a config from another version)."""
    from .config import AUX_PHASE, resolve_config

    try:
        default = json.loads(setting_of(dataclasses.asdict(resolve_config(
            env=config["env"], method=config["method"], iterations=config["iterations"],
            variant=config.get("variant") or None))))
    except (UserError, KeyError, TypeError, ValueError):
        return None
    if "aux_phase" in config:  # a run with an auxiliary phase (results.collect): today's form
        default["aux_phase"] = AUX_PHASE
    return default


def is_default(config: dict[str, Any], default: dict[str, Any] | None) -> bool:
    if default is None:
        return False
    ignored = SHOWN_APART if _asks_a_model(config) else SHOWN_APART | {"options_offered"}  # see _asks_a_model
    return all(config.get(f) == default.get(f) for f in (set(config) | set(default)) - ignored)


def setting_label(config: dict[str, Any], varying: list[str]) -> str:
    """"default", or the varying fields where the setting leaves the defaults (all the varying
    fields where it does so only in fields the key's settings share)."""
    default = defaults_of(config)
    if is_default(config, default):
        return "default"
    fields = [f for f in varying if default is not None and config.get(f) != default.get(f)] or varying
    return ", ".join(f"{f}={config.get(f)}" for f in fields)


def distinct_runs(frame: pd.DataFrame) -> tuple[pd.DataFrame, list[tuple[str, str]]]:
    """The runs with one row per experiment and seed: a run repeating another's setting and
    seed (the same experiment run in two studies) counts once, the first in the frame's order
    (runs are collected by path). Returns the
    rows kept and (left-out path, kept path) pairs."""
    if frame.empty:
        return frame, []
    repeated = frame.duplicated(subset=["setting", "seed"], keep="first")
    first = frame.groupby(["setting", "seed"], sort=False)["path"].transform("first")
    return frame[~repeated], list(zip(frame["path"][repeated], first[repeated]))


def paper_frame() -> pd.DataFrame:
    """The paper's figures, one row per (table, task, method), a column per metric."""
    paper = pd.DataFrame(paper_table())
    paper["cell"] = paper["mean"] + paper["std"].map(lambda sd: f" ± {sd}" if sd else "")
    return paper.pivot_table(index=["table", "task", "method"], columns="metric", values="cell", aggfunc="first")


def one_setting(g: pd.DataFrame) -> pd.DataFrame | None:
    """A method's runs in one setting: its only one, else its default one, else the one setting
    at the defaults in every field where its settings differ (a grid's runs share fields that
    ``ihac train`` leaves elsewhere, e.g. ``llm_on_miss``: none is exactly the default, yet one
    is the experiment's own beside a variant of it). None if there is no such one."""
    if g["setting"].nunique() == 1:
        return g
    configs = {s: json.loads(s) for s in g["setting"].unique()}
    default = [s for s, c in configs.items() if is_default(c, defaults_of(c))]
    if not default:
        varying = _varying(configs.values())
        default = [s for s, c in configs.items()
                   if (d := defaults_of(c)) is not None and all(c.get(f) == d.get(f) for f in varying)]
        default = default if len(default) == 1 else []
    return g[g["setting"] == default[0]] if default else None
