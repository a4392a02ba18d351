"""Runs as pandas DataFrames, for notebooks and for ``ihac report`` (which uses the same
functions).

- ``load_runs(path)``: one row per finished run — its config fields (as columns of their own
  names), where it lives (``path``, ``sweep_dir``, ``sweep_kind``, ``sweep_param``), the
  teacher, the setting it belongs to (``setting``: every config field but the seed and
  bookkeeping, as JSON), its final figures (``final_<metric>``: the last checkpoint on the
  fixed final test set, or the last evaluation for runs without one), the best checkpoint's
  (``best_<metric>``), the LLM ledger (``llm_<column>``), env steps, training time and env
  steps and iterations to the first evaluation at success ≥ 0.9 (``steps_to_0.9``,
  ``iterations_to_0.9``), and IHAC's switch
  (``switch_<key>``, ``switch_<window>_<metric>``).
- ``load_evals(path)``: one row per evaluation (the curves): run identity columns plus
  every eval.csv column as a number.
- ``collect(path)``: the records these are made from, one ``Run`` per finished run (and the
  runs in progress or left out, with why), as ``ihac report`` reads them.

    >>> from ihac_cli.results import load_runs, load_evals
    >>> runs = load_runs("results/table1-oracle")
    >>> runs.groupby(["env", "method"])["final_success_rate"].agg(["mean", "std", "count"])
    >>> evals = load_evals("results/table1-oracle")
    >>> evals[evals.env == "KeyInBox"].pivot_table("success_rate", "iteration", "method")
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from . import rundir
from .config import with_added_fields
from .envs.base import ReportTable
from .errors import UserError
from .methods import label_of

#: Config fields that do not make two runs different experiments; a group spans its seeds.
NOT_A_SETTING = frozenset({"seed", "llm_cache", "torch_threads", "checkpoint_every", "llm_timeout",
                           "llm_max_retries", "llm_base_url", "final_eval_episodes", "tensorboard",
                           "llm_allow_insecure"})
#: The success rate whose first crossing measures sample efficiency in the tables.
SUCCESS_THRESHOLD = 0.9
STEPS_TO = f"steps_to_{SUCCESS_THRESHOLD:g}"
ITERATIONS_TO = f"iterations_to_{SUCCESS_THRESHOLD:g}"
#: Fields with no effect while another field has the given value: runs that set them
#: differently are the same experiment (a noiseless teacher has no noise kind).
INERT_WHILE = {"teacher_noise_kind": ("teacher_noise", 0.0), "anchor_kl_iterations": ("anchor_kl_coef", 0.0),
               "aux_epochs": ("aux_every", 0), "aux_value_coef": ("aux_every", 0), "aux_kl_coef": ("aux_every", 0)}
IDENTITY = ("path", "env", "method", "variant", "seed", "teacher", "sweep_dir", "sweep_kind", "sweep_param",
            "setting")


def setting_of(config: dict[str, Any]) -> str:
    """The experiment a run belongs to: its config without seed, bookkeeping and fields that
    have no effect (``INERT_WHILE``), as JSON."""
    inert = {f for f, (other, value) in INERT_WHILE.items() if other in config and config[other] == value}
    if not _ppo_on_mixture(config):
        inert.add("mixture_ratio")
    return json.dumps({k: v for k, v in sorted(config.items()) if k not in NOT_A_SETTING | inert}, sort_keys=True)


def _ppo_on_mixture(config: dict[str, Any]) -> bool:
    """Whether a run's PPO updates see actions from the mixture (LLM×HRL, NP, NP+NS; IHAC's
    phase I imitates instead, and the others' students act alone)."""
    from .methods import switches_of

    sw = switches_of(config)
    return sw is None or (sw.sampling != "none" and sw.il == "off")


#: Numbers a record may hold as NaN (or null) by the evaluation protocol, meaning "not
#: available": the mean length of the successful episodes of an evaluation with none.
MAY_BE_NAN = frozenset({"avg_steps_success"})
#: eval.csv columns every row must hold as a finite number (the curves and the crossing of
#: the success threshold read them).
EVAL_REQUIRED = ("iteration", "env_steps", "success_rate", "avg_return", "avg_steps")
#: result.json's final-test figures every table averages: a number each, and finite.
TEST_REQUIRED = ("success_rate", "avg_return", "avg_steps")


def _not_finite(value: Any, where: str) -> str:
    """Why a JSON value (walked through objects and lists) holds a number that is NaN or
    infinite where the protocol does not allow one ('' if it holds none)."""
    if isinstance(value, dict):
        for key, v in value.items():
            why = "" if key in MAY_BE_NAN and (v is None or isinstance(v, float) and math.isnan(v)) \
                else _not_finite(v, f"{where}.{key}" if where else str(key))
            if why:
                return why
    elif isinstance(value, list):
        for i, v in enumerate(value):
            why = _not_finite(v, f"{where}[{i}]")
            if why:
                return why
    elif isinstance(value, float) and not math.isfinite(value):
        return f"{where} is not finite ({value})"
    return ""


def record_problem(config: dict[str, Any], result: dict[str, Any], evals: list[dict[str, str]]) -> str:
    """Why a finished run's numbers cannot be averaged ('' when they can): a NaN or an
    infinity in config.json, result.json or eval.csv where the protocol allows none (only
    ``MAY_BE_NAN`` fields may be "not available"), or a final-test figure that is missing.
    A run with such a record is left out whole, so a row's seeds are the values it averages."""
    why = _not_finite(config, "")
    if why:
        return f"config.json {why}"
    why = _not_finite(result, "")
    if why:
        return f"result.json {why}"
    for section in ("final_test", "best_test", "final_eval", "best_eval"):
        stats = result.get(section)
        if not isinstance(stats, dict):
            continue
        # Newer records write a NaN as null: in an evaluation's figures only MAY_BE_NAN may be.
        needed = [k for k, v in stats.items() if v is None and k not in MAY_BE_NAN and k != "checkpoint"]
        if section == "final_test":
            needed += [k for k in TEST_REQUIRED if k not in stats]
        if needed:
            return f"result.json {section}.{needed[0]} is not a number ({stats.get(needed[0])!r})"
        for key in TEST_REQUIRED if section == "final_test" else ():
            if isinstance(stats[key], bool) or not isinstance(stats[key], (int, float)):
                return f"result.json final_test.{key} is not a number ({stats[key]!r})"
    for row in evals:
        for key in EVAL_REQUIRED:
            if row.get(key) in (None, ""):
                return f"eval.csv row {row.get('iteration')!r} has no {key}"
        for key, cell in row.items():
            if key is None or cell in (None, ""):  # None: the cells of a row longer than the header
                continue
            try:
                value = float(cell)
            except (TypeError, ValueError):
                if key in EVAL_REQUIRED:
                    return f"eval.csv row {row.get('iteration')!r} {key} is not a number ({cell!r})"
                continue
            if not math.isfinite(value) and not (key in MAY_BE_NAN and math.isnan(value)):
                return f"eval.csv row {row.get('iteration')!r} {key} is not finite ({cell})"
    return ""


def _num(value: Any) -> float:
    if value in (None, ""):
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _identity(run: Any) -> dict[str, Any]:
    sweep = run.sweep or {}
    return {"path": str(run.path), "env": run.config["env"], "method": run.config["method"],
            "variant": run.config.get("variant") or "", "seed": run.config["seed"], "teacher": run.teacher,
            "sweep_dir": sweep.get("dir"), "sweep_kind": sweep.get("kind"), "sweep_param": sweep.get("param"),
            "setting": setting_of(run.config)}


def run_row(run: Any) -> dict[str, Any]:
    """One run as a flat dict (a row of ``load_runs``)."""
    result = run.result
    test = {k: v for k, v in (result.get("final_test") or {}).items() if k != "checkpoint"}
    final = {**{k: _num(v) for k, v in run.evals[-1].items()}, **{k: _num(v) for k, v in test.items()}}
    best = {k: _num(v) for k, v in (result.get("best_test") or result.get("best_eval") or {}).items()
            if k != "checkpoint"}
    reached = [e for e in run.evals if _num(e["success_rate"]) >= SUCCESS_THRESHOLD]
    from .envs import get_task

    return {**run.config, **_identity(run), "family": get_task(run.config["env"]).family, "table": run.table.name,
            "label": run.label,
            "has_final_test": bool(test), **{f"final_{k}": v for k, v in final.items()},
            **{f"best_{k}": v for k, v in best.items()},
            **{f"llm_{k}": _num(v) for k, v in (result.get("llm") or {}).items()},
            "env_steps": _num(result.get("env_steps")), "train_time_s": _num(result.get("train_time_s")),
            "phase_switch_iteration": _num(result.get("phase_switch_iteration")),
            **{k: _num(v) for k, v in (result.get("teacher_agreement") or {}).items()},
            **{f"noise_prompts_{k}": _num(v) for k, v in (result.get("noise_prompts") or {}).items()},
            **_switch_columns(result.get("switch") or {}),
            STEPS_TO: _num(reached[0]["env_steps"]) if reached else math.nan,
            ITERATIONS_TO: _num(reached[0].get("iteration")) if reached else math.nan}


def _switch_columns(switch: dict[str, Any]) -> dict[str, float]:
    """result.json's IHAC switch summary as flat columns: ``switch_<key>`` and
    ``switch_<window>_<metric>``."""
    out = {}
    for key, value in switch.items():
        if isinstance(value, dict):
            out.update({f"switch_{key}_{k}": _num(v) for k, v in value.items()})
        else:
            out[f"switch_{key}"] = _num(value)
    return out


@dataclass
class Run:
    path: Path
    config: dict[str, Any]
    result: dict[str, Any]
    evals: list[dict[str, str]]
    metrics: list[dict[str, str]]
    table: ReportTable
    sweep: dict[str, Any] | None = None

    @property
    def teacher(self) -> str:
        """oracle, local:<model>, openai:<model>, or - for runs without a teacher."""
        return self.result.get("teacher") or "-"

    @property
    def key(self) -> tuple[str, str, str]:
        return self.config["env"], self.config["method"], self.teacher

    @property
    def label(self) -> str:
        name = label_of(self.config["method"])
        return name if self.teacher == "-" else f"{name} ({self.teacher.split(':')[0]})"


@dataclass
class Collection:
    finished: list[Run] = field(default_factory=list)
    in_progress: list[Path] = field(default_factory=list)
    skipped: list[tuple[Path, str]] = field(default_factory=list)
    #: Things worth knowing that do not keep a run out (e.g. runs of several ihac versions).
    notes: list[str] = field(default_factory=list)
    #: Lines the Markdown tables end with: the runs left out and why (``build`` sets them).
    footer: list[str] = field(default_factory=list)


def _schema_mismatch(config: dict[str, Any]) -> str:
    """Why a run's config cannot be grouped with this version's runs ('' when it can)."""
    from dataclasses import fields

    from .config import TrainConfig

    known = {f.name for f in fields(TrainConfig)}
    config = with_added_fields(config)
    missing, unknown = sorted(known - set(config)), sorted(set(config) - known)
    if not (missing or unknown):
        return ""
    parts = ([f"lacks {', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''}"] if missing else []) + \
        ([f"has unknown {', '.join(unknown[:4])}{' ...' if len(unknown) > 4 else ''}"] if unknown else [])
    return "; ".join(parts)


def collect(runs_dir: Path, env: str | None = None, method: str | None = None, sweep: str | None = None) -> Collection:
    from .envs import get_task, report_table

    out = Collection()
    versions: dict[str, list[Path]] = {}
    cpus: dict[str, int] = {}  # CPU kind -> finished runs ("unknown": recorded before ihac kept it)
    for config_path in sorted(Path(runs_dir).rglob(rundir.CONFIG)):
        path = config_path.parent
        sweep_json = path.parent / "sweep.json"
        sweep_info = None
        if sweep_json.exists():
            try:
                sweep_info = {**json.loads(sweep_json.read_text()), "dir": path.parent.name}
            except (ValueError, TypeError):  # not JSON, not UTF-8, not an object
                out.skipped.append((path, "its sweep.json is corrupt"))
                continue
        if sweep and (sweep_info is None or sweep not in (sweep_info["dir"], str(path.parent))):
            continue
        try:
            meta = json.loads(config_path.read_text())
            config = with_added_fields(meta["config"])
        except (ValueError, KeyError, TypeError, AttributeError):  # not JSON, not UTF-8, not a config
            out.skipped.append((path, "config.json is corrupt"))
            continue
        written_by = (meta.get("versions") or {}).get("ihac-cli", "an unknown version")
        if {"env", "method", "seed"} - set(config):
            out.skipped.append((path, f"config.json is from another version of ihac ({written_by}; no env/method/seed)"))
            continue
        if (env and config["env"].lower() != env.lower()) or (method and config["method"] != method.lower()):
            continue
        mismatch = _schema_mismatch(config)
        if mismatch:
            out.skipped.append((path, f"config.json was written by ihac-cli {written_by} with another config schema "
                                      f"({mismatch}); report it with that version or rerun it"))
            continue
        try:
            table = report_table(get_task(config["env"]).family)
        except UserError:
            out.skipped.append((path, f"its env {config['env']!r} is unknown to this version of ihac"))
            continue
        if not (path / rundir.RESULT).exists():
            out.in_progress.append(path)
            continue
        try:
            result = json.loads((path / rundir.RESULT).read_text())
            evals = rundir.read_csv(path / rundir.EVAL)
            metrics = rundir.read_csv(path / rundir.METRICS)
            if not evals:
                raise ValueError("eval.csv has no rows")
            for row in evals:  # a truncated file ends in a short row: its missing fields read as None
                if any(row.get(k) in (None, "") for k in ("iteration", "env_steps", "success_rate")):
                    raise ValueError(f"eval.csv row {row.get('iteration')!r} is incomplete")
                float(row["success_rate"]), float(row["env_steps"])
            if not isinstance(result, dict):
                raise ValueError("result.json is not an object")
        except (ValueError, KeyError, TypeError) as exc:
            out.skipped.append((path, f"unreadable results ({exc.__class__.__name__}: {exc})"))
            continue
        problem = record_problem(meta["config"], result, evals)
        if problem:  # a NaN would drop out of a mean (and inf pass 0.9) while the row counts the seed
            out.skipped.append((path, problem))
            continue
        if config.get("aux_every"):
            # The auxiliary phase's form is part of the setting: runs made before PPG's value head
            # (ihac up to 0220a53, no aux_phase in result.json) regressed the critic alone.
            config = {**config, "aux_phase": result.get("aux_phase") or "critic-only"}
        out.finished.append(Run(path, config, result, evals, metrics, table, sweep_info))
        versions.setdefault(written_by, []).append(path)
        kind = rundir.cpu_kind(meta.get("host"))
        cpus[kind] = cpus.get(kind, 0) + 1
    if len(versions) > 1:
        out.notes.append("finished runs were written by several ihac-cli versions ("
                         + ", ".join(f"{v}: {len(p)} runs" for v, p in sorted(versions.items()))
                         + "); they share one config schema, so they are grouped together")
    if len(cpus) > 1:  # another CPU may run other kernels (AVX2 vs AVX512): the same seed can differ in the last bits
        out.notes.append("finished runs come from several CPU kinds ("
                         + ", ".join(f"{k}: {n} runs" for k, n in sorted(cpus.items(), key=lambda kv: (kv[0] == "unknown", kv[0])))
                         + "); a seed rerun on another kind may not reproduce bit for bit")
    return out


def runs_frame(runs: list[Any]) -> pd.DataFrame:
    return pd.DataFrame([run_row(r) for r in runs])


def evals_frame(runs: list[Any]) -> pd.DataFrame:
    rows = [{**_identity(r), **{k: _num(v) for k, v in e.items()}} for r in runs for e in r.evals]
    return pd.DataFrame(rows)


def load_runs(path: str | Path, env: str | None = None, method: str | None = None,
              sweep: str | None = None) -> pd.DataFrame:
    """One row per finished run under ``path`` (runs in progress and unreadable ones are left
    out, as ``ihac report`` leaves them out)."""
    return runs_frame(collect(Path(path), env, method, sweep).finished)


def load_evals(path: str | Path, env: str | None = None, method: str | None = None,
               sweep: str | None = None) -> pd.DataFrame:
    """One row per evaluation of every finished run under ``path``."""
    return evals_frame(collect(Path(path), env, method, sweep).finished)
