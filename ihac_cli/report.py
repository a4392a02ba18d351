"""runs/ -> the paper's tables (CSV + Markdown) and curves (PNG), beside the paper's figures.

A run counts when it has a result.json; runs still in progress are listed, not mixed in;
unreadable ones, and ones whose config another version of ihac wrote, are skipped with the
reason. Runs are grouped by (task, method) for each family's results table (MiniGrid's is the
paper's Table 1; the columns are what the family registers as ``REPORT_TABLE``) and the curves,
by variant for the ablation table (runs inside ``ablate`` sweeps) and by the swept value for
the sensitivity tables.
"""

from __future__ import annotations

import csv
import io
import json
from collections import defaultdict
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from . import rundir
from .config import with_added_fields
from .envs.base import ReportColumn, ReportTable
from .errors import UserError

METHOD_LABEL = {"ihac": "IHAC", "llm4teach": "LLM4Teach", "llmxhrl": "LLMxHRL", "ppo": "PPO"}
SWEEP_FIELD = {"p": "pretrain_fraction", "r": "alpha", "lambda": "lambda_decay", "teacher-noise": "teacher_noise"}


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
        name = METHOD_LABEL.get(self.config["method"], self.config["method"])
        return name if self.teacher == "-" else f"{name} ({self.teacher.split(':')[0]})"


@dataclass
class Collection:
    finished: list[Run] = field(default_factory=list)
    in_progress: list[Path] = field(default_factory=list)
    skipped: list[tuple[Path, str]] = field(default_factory=list)
    #: Things worth knowing that do not keep a run out (e.g. runs of several ihac versions).
    notes: list[str] = field(default_factory=list)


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
    for config_path in sorted(Path(runs_dir).rglob(rundir.CONFIG)):
        path = config_path.parent
        sweep_json = path.parent / "sweep.json"
        sweep_info = None
        if sweep_json.exists():
            try:
                sweep_info = {**json.loads(sweep_json.read_text()), "dir": path.parent.name}
            except json.JSONDecodeError:
                out.skipped.append((path, "its sweep.json is corrupt"))
                continue
        if sweep and (sweep_info is None or sweep not in (sweep_info["dir"], str(path.parent))):
            continue
        try:
            meta = json.loads(config_path.read_text())
            config = with_added_fields(meta["config"])
        except (json.JSONDecodeError, KeyError, TypeError):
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
            float(evals[-1]["success_rate"])
        except (json.JSONDecodeError, ValueError, KeyError) as exc:
            out.skipped.append((path, f"unreadable results ({exc.__class__.__name__}: {exc})"))
            continue
        out.finished.append(Run(path, config, result, evals, metrics, table, sweep_info))
        versions.setdefault(written_by, []).append(path)
    if len(versions) > 1:
        out.notes.append("finished runs were written by several ihac-cli versions ("
                         + ", ".join(f"{v}: {len(p)} runs" for v, p in sorted(versions.items()))
                         + "); they share one config schema, so they are grouped together")
    return out


def _grid_study(run: Run) -> bool:
    """Ablation and sensitivity runs have tables of their own; they stay out of Table 1."""
    return bool(run.sweep) and run.sweep.get("kind") in ("ablate", "sensitivity")


def paper_table() -> list[dict[str, str]]:
    text = resources.files("ihac_cli").joinpath("data/paper-tables.csv").read_text()
    return list(csv.DictReader(text.splitlines()))


def _ms(values: list[float], digits: int = 2) -> str:
    if not values:
        return ""
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def _final(run: Run, name: str) -> float:
    """A run's final figure: its last checkpoint on the fixed final test set (result.json's
    ``final_test``), or its last evaluation where the run has no such test."""
    test = run.result.get("final_test") or {}
    value = test.get(name, run.evals[-1].get(name, "nan"))
    return float("nan") if value in (None, "") else float(value)


def _has(run: Run, name: str) -> bool:
    return name in (run.result.get("final_test") or {}) or name in run.evals[-1]


def _group(runs: list[Run], key) -> dict[Any, list[Run]]:
    groups: dict[Any, list[Run]] = defaultdict(list)
    for run in runs:
        groups[key(run)].append(run)
    return dict(sorted(groups.items(), key=lambda kv: tuple(str(k) for k in (kv[0] if isinstance(kv[0], tuple) else (kv[0],)))))


#: Config fields that do not make two runs different experiments; a group spans its seeds.
NOT_A_SETTING = frozenset({"seed", "llm_cache", "torch_threads", "checkpoint_every", "llm_timeout",
                           "llm_max_retries", "llm_base_url", "final_eval_episodes"})


def _setting(run: Run) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((k, json.dumps(v)) for k, v in run.config.items() if k not in NOT_A_SETTING))


def _experiments(runs: list[Run], key) -> list[tuple[Any, str, list[Run]]]:
    """Runs grouped by ``key`` and, inside a key, by their setting (every config field but the
    seed and bookkeeping), so runs of different lengths or hyperparameters are never averaged
    together. Returns (key, setting label, runs); the label names the fields in which the
    setting differs from the key's other settings, apart from the iterations, which the tables
    show anyway ('' where the key has one setting)."""
    out = []
    for k, group in _group(runs, key).items():
        by_setting: dict[tuple, list[Run]] = defaultdict(list)
        for run in group:
            by_setting[_setting(run)].append(run)
        configs = [g[0].config for g in by_setting.values()]
        varying = sorted(f for f in set().union(*configs) - NOT_A_SETTING - {"iterations"}
                         if len({json.dumps(c.get(f)) for c in configs}) > 1)
        labelled = [(", ".join(f"{f}={g[0].config.get(f)}" for f in varying), g) for g in by_setting.values()]
        for label, g in sorted(labelled, key=lambda lg: (lg[1][0].config["iterations"], lg[0])):
            out.append((k, label, g))
    return out


def _metric_row(runs: list[Run], columns: tuple[ReportColumn, ...]) -> dict[str, str]:
    row = {"seeds": str(len(runs))}
    for col in columns:
        values = [_final(r, col.eval_field) for r in runs if _has(r, col.eval_field)]
        row[col.name] = _ms(values, col.digits)
    tests = [r.result.get("final_test") for r in runs]
    if all(tests):
        # The final test's size and the mean standard error of the per-run success rates.
        row["test_episodes"] = str(tests[0]["test_episodes"]) if len({t["test_episodes"] for t in tests}) == 1 else "mixed"
        row["success_se"] = f"{np.mean([t['success_se'] for t in tests]):.3f}"
        ok = [t["avg_steps_success"] for t in tests if t.get("avg_steps_success") == t.get("avg_steps_success")]
        row["avg_steps_success"] = _ms([float(x) for x in ok], 1) if ok else ""
    else:
        row["test_episodes"] = "last eval" if not any(tests) else "mixed"
    row["tokens_billed"] = f"{np.mean([r.result.get('llm', {}).get('billed_tokens', 0) for r in runs]):.3g}"
    row["tokens_requested"] = f"{np.mean([r.result.get('llm', {}).get('requested_tokens', 0) for r in runs]):.3g}"
    return row


def results_tables(runs: list[Run]) -> dict[str, list[dict[str, str]]]:
    """One table per family (MiniGrid's is the paper's Table 1): per task × method × teacher
    × setting, ours (mean ± std over seeds of the final evaluations) and the paper's figures."""
    paper: dict[tuple[str, str, str], dict[str, str]] = defaultdict(dict)
    for row in paper_table():
        cell = row["mean"] + (f" ± {row['std']}" if row["std"] else "")
        paper[(row["table"], row["task"], row["method"])][row["metric"]] = cell
    out: dict[str, list[dict[str, str]]] = {}
    plain = [r for r in runs if not _grid_study(r)]
    for table, family_runs in _group(plain, lambda r: r.table.name).items():
        columns = family_runs[0].table.columns
        rows = out.setdefault(table, [])
        for (task, method, teacher), setting, group in _experiments(family_runs, lambda r: r.key):
            label = METHOD_LABEL.get(method, method)
            p = paper.get((table, task, label), {})
            rows.append({"task": task, "method": label, "teacher": teacher,
                         "iterations": str(group[0].config["iterations"]), "setting": setting,
                         **_metric_row(group, columns),
                         **{f"paper_{c.name}": p.get(c.paper_metric, "") for c in columns},
                         "paper_tokens": p.get("consumed_tokens", "")})
    return out


def tokens_table(runs: list[Run]) -> list[dict[str, str]]:
    rows = []
    for (task, method, teacher), setting, group in _experiments(
            runs, lambda r: (r.config["env"], r.config.get("variant") or r.config["method"], r.teacher)):
        led = [r.result.get("llm", {}) for r in group]
        asked = [x.get("requests", 0) + x.get("cache_hits", 0) for x in led]
        rows.append({"task": task, "method": METHOD_LABEL.get(method, method), "teacher": teacher,
                     "iterations": str(group[0].config["iterations"]), "setting": setting,
                     "seeds": str(len(group)),
                     "requests": f"{np.mean([x.get('requests', 0) for x in led]):.0f}",
                     "cache_hit_rate": f"{np.mean([x.get('cache_hits', 0) / a if a else 0 for x, a in zip(led, asked)]):.3f}",
                     "tokens_billed": f"{np.mean([x.get('billed_tokens', 0) for x in led]):.0f}",
                     "tokens_requested": f"{np.mean([x.get('requested_tokens', 0) for x in led]):.0f}"})
    return rows


#: The success rate whose first crossing measures sample efficiency in the grid-study tables.
SUCCESS_THRESHOLD = 0.9


def _steps_to_success(runs: list[Run], threshold: float = SUCCESS_THRESHOLD) -> str:
    """Mean env steps to the first evaluation at or above ``threshold`` over the seeds that got
    there, and how many did: '239k (2/3)'; '- (0/3)' when none did."""
    reached = []
    for run in runs:
        hits = [float(e["env_steps"]) for e in run.evals if float(e["success_rate"]) >= threshold]
        if hits:
            reached.append(hits[0])
    mean = f"{np.mean(reached) / 1000:.0f}k" if reached else "-"
    return f"{mean} ({len(reached)}/{len(runs)})"


def _study_row(runs: list[Run]) -> dict[str, str]:
    row = _metric_row(runs, runs[0].table.columns)
    seeds = row.pop("seeds")
    return {"iterations": str(runs[0].config["iterations"]), "seeds": seeds,
            f"steps_to_{SUCCESS_THRESHOLD:g}": _steps_to_success(runs), **row}


def _sweep_runs(runs: list[Run], kind: str) -> list[Run]:
    return [r for r in runs if r.sweep and r.sweep.get("kind") == kind]


def ablation_table(runs: list[Run]) -> list[dict[str, str]]:
    """Per sweep: variants × metrics with the components each enables (the paper's Figures 7
    and 8). Each sweep is its own experiment, so two ablations of one task stay apart."""
    from .config import VARIANT_SWITCHES, VARIANTS

    rows = []
    for (sweep, task, _, variant), setting, g in _experiments(
            _sweep_runs(runs, "ablate"),
            lambda r: (r.sweep["dir"], r.config["env"], VARIANTS.index(r.config["variant"]), r.config["variant"])):
        sw = VARIANT_SWITCHES[variant]
        rows.append({"sweep": sweep, "task": task, "variant": variant, "prompt": sw.prompt, "sampling": sw.sampling,
                     "il": sw.il, "setting": setting, **_study_row(g)})
    return rows


def _swept_label(param: str, value: float) -> str:
    """The value as the paper writes it: r as the ratio α : (1 - α) (α = 0.25 -> '1:3')."""
    if param != "r":
        return f"{value:g}"
    from fractions import Fraction

    ratio = Fraction(value / (1 - value)).limit_denominator(100)
    return f"{ratio.numerator}:{ratio.denominator} (alpha={value:g})"


def sensitivity_tables(runs: list[Run]) -> dict[str, list[dict[str, str]]]:
    """One table per swept parameter; a row per sweep × task × value."""
    out: dict[str, list[dict[str, str]]] = {}
    for param, mine in _group(_sweep_runs(runs, "sensitivity"), lambda r: r.sweep["param"]).items():
        fld = SWEEP_FIELD[param]
        out[param] = [{"sweep": sweep, "task": task, param: _swept_label(param, value), "setting": setting,
                       **_study_row(g)}
                      for (sweep, task, value), setting, g in _experiments(
                          mine, lambda r, f=fld: (r.sweep["dir"], r.config["env"], r.config[f]))]
    return out


def to_markdown(rows: list[dict[str, str]]) -> str:
    if not rows:
        return "(no runs)\n"
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_table(out_dir: Path, name: str, rows: list[dict[str, str]]) -> None:
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    rundir.atomic_write_bytes(out_dir / f"{name}.csv", buf.getvalue().encode())
    rundir.atomic_write_bytes(out_dir / f"{name}.md", to_markdown(rows).encode())


def moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` points along the last axis (fewer at the start)."""
    if window <= 1:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0, axis=-1), axis=-1)
    idx = np.arange(1, y.shape[-1] + 1)
    lo = np.maximum(idx - window, 0)
    return (c[..., idx] - c[..., lo]) / (idx - lo)


def plot_curves(runs: list[Run], out_dir: Path, label_of, name: str = "curves", smooth: int = 1) -> list[Path]:
    """Success, return and episode length of the evaluations vs iteration and vs env steps,
    one figure per task, one line per label (mean, band = ± std over seeds), a dashed line at
    IHAC's IL -> RL switch. ``smooth`` > 1 draws each seed's trailing moving average over that
    many evaluations, with the raw mean faint behind it. Files: ``<name>-<task>.png``, or
    ``<name>.png`` when the name already holds the task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for task, task_runs in _group(runs, lambda r: r.config["env"]).items():
        fig, axes = plt.subplots(2, 3, figsize=(15, 8))
        for label, group in _group(task_runs, label_of).items():
            for row, x_name in enumerate(("iteration", "env_steps")):
                for col, (metric, title) in enumerate((("success_rate", "success rate"), ("avg_return", "return"),
                                                       ("avg_steps", "episode length"))):
                    n = min(len(r.evals) for r in group)
                    x = np.array([float(group[0].evals[i][x_name]) for i in range(n)]) if x_name == "iteration" else \
                        np.mean([[float(r.evals[i][x_name]) for i in range(n)] for r in group], axis=0)
                    raw = np.array([[float(r.evals[i][metric]) for i in range(n)] for r in group])
                    y = moving_average(raw, smooth)
                    ax = axes[row, col]
                    line, = ax.plot(x, y.mean(0), label=f"{label} (n={len(group)})")
                    if smooth > 1:
                        ax.plot(x, raw.mean(0), color=line.get_color(), alpha=0.25, linewidth=0.7)
                    ax.fill_between(x, y.mean(0) - y.std(0), y.mean(0) + y.std(0), alpha=0.2, color=line.get_color())
                    switch = group[0].result.get("phase_switch_iteration")
                    if switch and x_name == "iteration":
                        ax.axvline(switch, linestyle="--", color=line.get_color(), linewidth=1)
                    ax.set_title(f"{task}: {title}" + (f" (moving average of {smooth})" if smooth > 1 else ""))
                    ax.set_xlabel(x_name.replace("_", " "))
        axes[0, 0].legend(fontsize="small")
        fig.tight_layout()
        path = out_dir / (f"{name}.png" if task in name else f"{name}-{task}.png")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=80)
        plt.close(fig)
        rundir.atomic_write_bytes(path, buf.getvalue())
        written.append(path)
    return written


def _curve_labels(runs: list[Run]) -> dict[int, str]:
    """One curve per method × teacher × setting, as the results table's rows; the label adds
    the setting (and the length, where one method ran for several) to the method's name."""
    experiments = _experiments(runs, lambda r: (r.config["env"], r.label))
    lengths: dict[tuple, set[int]] = defaultdict(set)
    for key, _, group in experiments:
        lengths[key].add(group[0].config["iterations"])
    labels = {}
    for key, setting, group in experiments:
        extra = ([f"{group[0].config['iterations']} it"] if len(lengths[key]) > 1 else []) + ([setting] if setting else [])
        for run in group:
            labels[id(run)] = key[1] + (f" [{', '.join(extra)}]" if extra else "")
    return labels


def build(runs_dir: Path, out_dir: Path, env: str | None = None, method: str | None = None,
          sweep: str | None = None, smooth: int = 1) -> dict[str, Any]:
    found = collect(runs_dir, env, method, sweep)
    out_dir.mkdir(parents=True, exist_ok=True)
    sensitivity = {id(r) for r in _sweep_runs(found.finished, "sensitivity")}
    tables = {**results_tables(found.finished), "tokens": tokens_table([r for r in found.finished if id(r) not in sensitivity]),
              "ablation": ablation_table(found.finished)}
    for param, rows in sensitivity_tables(found.finished).items():
        tables[f"sensitivity-{param}"] = rows
    for name, rows in tables.items():
        write_table(out_dir, name, rows)
    figures = []
    plain = [r for r in found.finished if not _grid_study(r)]
    if plain:
        labels = _curve_labels(plain)
        figures += plot_curves(plain, out_dir, lambda r: labels[id(r)], smooth=smooth)

    def swept(r: Run) -> str:
        return f"{r.sweep['param']}={_swept_label(r.sweep['param'], r.config[SWEEP_FIELD[r.sweep['param']]])}"

    for kind, label_of in (("ablate", lambda r: r.config["variant"]), ("sensitivity", swept)):
        for sweep_dir, sweep_runs in _group(_sweep_runs(found.finished, kind), lambda r: r.sweep["dir"]).items():
            figures += plot_curves(sweep_runs, out_dir, label_of, name=sweep_dir, smooth=smooth)
    return {"found": found, "tables": tables, "figures": figures}
