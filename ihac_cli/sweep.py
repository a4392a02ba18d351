"""Sweeps: the ablation and sensitivity grids as ordinary run directories under one sweep
directory with a ``sweep.json`` describing the grid. Finished runs are skipped, interrupted
ones resumed, failed ones reported (and retried on the next invocation)."""

from __future__ import annotations

import json
import os
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from . import rundir
from .config import resolve_config
from .errors import UserError
from .methods import proposed, variant_names

#: --param name -> (config field, parser of one value)
SENSITIVITY = {
    "p": "pretrain_fraction",
    "r": "alpha",
    "lambda": "lambda_decay",
    "teacher-noise": "teacher_noise",
}


@dataclass(frozen=True)
class SweepRun:
    name: str
    overrides: dict[str, Any]


def parse_seeds(text: str) -> list[int]:
    """``0-4`` or ``0,2,5`` (or a mix: ``0-2,7``)."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo or hi - lo >= 10_000:
                    raise ValueError
                seeds += range(lo, hi + 1)
            elif part:
                seeds.append(int(part))
    except ValueError:
        raise UserError(f"--seeds expects a range like 0-4 (at most 10,000 seeds) or a list like 0,1,2, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise UserError(f"--seeds expects non-negative seeds, got {text!r}")
    return sorted(set(seeds))


def _ratio_to_alpha(value: str) -> float:
    """r = α : (1 - α) given as "1:3" (α = 0.25) or as a number α/(1-α)."""
    if ":" in value:
        a, b = (float(x) for x in value.split(":", 1))
        if a <= 0 or b <= 0:
            raise ValueError(value)
        return a / (a + b)
    ratio = float(value)
    if ratio <= 0:
        raise ValueError(value)
    return ratio / (1 + ratio)


def parse_values(param: str, text: str) -> list[tuple[str, float]]:
    """(label, config value) pairs for ``--param``/``--values``."""
    if param not in SENSITIVITY:
        raise UserError(f"unknown --param {param!r}; valid: {', '.join(SENSITIVITY)}")
    out = []
    for raw in [v.strip() for v in str(text).split(",") if v.strip()]:
        try:
            value = _ratio_to_alpha(raw) if param == "r" else float(raw)
        except ValueError:
            raise UserError(f"--values for {param} must be {'ratios like 1:3 or numbers' if param == 'r' else 'numbers'}"
                            f", got {raw!r} in {text!r}") from None
        out.append((raw, value))
    if not out:
        raise UserError("--values is empty; give a comma-separated list like 0.05,0.10,0.15")
    return out


def ablation_grid(variants: list[str], seeds: list[int]) -> list[SweepRun]:
    canon = {v.lower(): v for v in variant_names()}
    picked = []
    for v in variants or list(variant_names()):
        if v.lower() not in canon:
            raise UserError(f"unknown variant {v!r}; valid variants: {', '.join(variant_names())}")
        picked.append(canon[v.lower()])
    return [SweepRun(f"{v}-seed{s}", {"method": proposed().name, "variant": v, "seed": s}) for v in picked for s in seeds]


def sensitivity_grid(param: str, values: list[tuple[str, float]], seeds: list[int]) -> list[SweepRun]:
    field = SENSITIVITY[param]
    return [SweepRun(f"{param}={label.replace(':', '-')}-seed{s}", {"method": proposed().name, field: value, "seed": s})
            for label, value in values for s in seeds]


def prepare(sweep_dir: Path, description: dict[str, Any], runs: list[SweepRun], base: dict[str, Any]) -> list:
    """Validate every run's config up front (a bad value fails before anything runs) and
    write or check sweep.json; returns the resolved configs.

    A sweep directory may grow (more seeds, another value or variant: its runs are added to
    sweep.json) but never change: another base config, kind or swept parameter, or a run
    name standing for other overrides, is refused."""
    configs = [resolve_config(**{**base, **run.overrides}) for run in runs]
    grid = {**description, "base": base, "runs": [asdict(r) for r in runs]}
    path = Path(sweep_dir) / "sweep.json"
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            raise UserError(f"{path} is corrupt; move the sweep directory away or pick another --sweep-dir") from None
        merged = _grown(old, grid)
        if merged is None:
            raise UserError(f"{sweep_dir} holds a different sweep (another base config or grid); "
                            "pick another --sweep-dir to run this grid")
        if merged != {k: old.get(k) for k in merged}:
            rundir.atomic_write_json(path, {**merged, "created": old.get("created"),
                                            "grown": datetime.now(timezone.utc).isoformat(timespec="seconds")})
    else:
        rundir.atomic_write_json(path, {**grid, "created": datetime.now(timezone.utc).isoformat(timespec="seconds")})
    return configs


def _grown(old: dict[str, Any], new: dict[str, Any]) -> dict[str, Any] | None:
    """The union of two grids when ``new`` only adds to ``old``; None when they conflict."""
    merged: dict[str, Any] = {}
    for key, value in new.items():
        before = old.get(key)
        if key == "runs":
            known = {r["name"]: r["overrides"] for r in before or []}
            if any(known.get(r["name"], r["overrides"]) != r["overrides"] for r in value):
                return None
            merged[key] = list(before or []) + [r for r in value if r["name"] not in known]
        elif isinstance(value, list) and isinstance(before, list):
            merged[key] = before + [v for v in value if v not in before]
        elif value != before:
            return None
        else:
            merged[key] = value
    return merged


def status(run_dir: Path) -> str:
    if (run_dir / rundir.RESULT).exists():
        return "finished"
    if (run_dir / rundir.CONFIG).exists():
        return "partial"
    return "new"


def _job(sweep_dir: str, name: str, cfg_dict: dict[str, Any]) -> tuple[Any, Path, bool]:
    """(config, run directory, resume?) of one run: a partial run continues as recorded (a run
    begun by an older version keeps its behaviour), a new one gets its directory."""
    from .config import TrainConfig

    run_dir = Path(sweep_dir) / name
    resume = status(run_dir) == "partial"
    if resume:
        return rundir.load_run_config(run_dir), run_dir, True
    cfg = TrainConfig.from_dict(cfg_dict).validate()
    rundir.create_run_dir(Path(sweep_dir), name, cfg)
    return cfg, run_dir, False


def _failure(exc: Exception) -> str:
    return f"failed: {exc.__class__.__name__}: {exc} | {traceback.format_exc(limit=2).splitlines()[-1]}"


def _run_one(sweep_dir: str, name: str, cfg_dict: dict[str, Any]) -> list[tuple[str, str]]:
    from .trainer import train

    try:
        cfg, run_dir, resume = _job(sweep_dir, name, cfg_dict)
        train(cfg, run_dir, resume=resume, progress=False)
        return [(name, "finished")]
    except Exception as exc:  # report, keep going; the next invocation retries it
        return [(name, _failure(exc))]


def _run_batch(sweep_dir: str, names: list[str], cfg_dicts: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """Seeds of one setting trained together (``batch.train_together``). A seed that fails
    keeps its last checkpoint (the next invocation resumes it) and its batch-mates go on."""
    from .batch import BatchFailure, train_together

    try:
        train_together([_job(sweep_dir, n, c) for n, c in zip(names, cfg_dicts, strict=True)], progress=False)
        return [(n, "finished") for n in names]
    except BatchFailure as failed:  # the others trained to their end
        return [(n, f"failed: {failed.failures[i].__class__.__name__}: {failed.failures[i]}" if i in failed.failures
                 else "finished") for i, n in enumerate(names)]
    except Exception as exc:
        return [(n, _failure(exc)) for n in names]


def batches(sweep_dir: Path, todo: list, size: int) -> list[list]:
    """The runs to do in groups of at most ``size`` that differ only in their seed (one
    setting), in grid order; ``size`` 1: each run alone. A partial run is grouped by the
    config it recorded, the one it resumes with; one begun alone goes on alone."""
    groups: dict[str, list] = {}
    for run, cfg in todo:
        how = "new"
        if size > 1 and status(Path(sweep_dir) / run.name) == "partial":
            try:
                cfg = rundir.load_run_config(Path(sweep_dir) / run.name)
                how = rundir.computation(Path(sweep_dir) / run.name)
            except UserError:  # it cannot go on (say, begun with a retired computation): it fails alone
                how = "plain"
        key = json.dumps({k: v for k, v in cfg.to_dict().items() if k != "seed"}, sort_keys=True, default=str)
        if how == "plain":  # begun alone: it goes on alone
            key += f" alone {run.name}"
        groups.setdefault(key, []).append((run, cfg))
    return [group[i:i + size] for group in groups.values() for i in range(0, len(group), size)]


def _call(group: list) -> tuple[Any, tuple]:
    """The job function and its arguments for a group of runs (``batches``)."""
    if len(group) == 1:
        run, cfg = group[0]
        return _run_one, (run.name, cfg.to_dict())
    return _run_batch, ([run.name for run, _ in group], [cfg.to_dict() for _, cfg in group])


def shipped_grids() -> dict[str, Path]:
    """The grids that ship with ihac (``ihac_cli/data/grids``), by name: ``--grid table1``."""
    from importlib import resources

    folder = resources.files("ihac_cli").joinpath("data/grids")
    found = {Path(f.name).stem: Path(str(f)) for f in folder.iterdir() if f.name.endswith(".toml")}
    return dict(sorted(found.items()))


def grid_file(path: Path) -> tuple[str, list[SweepRun], dict[str, Any]]:
    """A general grid: JSON or TOML with ``base`` (config fields for every run) and ``grid``
    (field -> list of values; the runs are their cartesian product), or the name of a shipped
    grid. Returns (name, runs, base)."""
    import itertools

    from .llm.prompts import tomllib

    path = Path(path)
    if not path.exists():
        shipped = shipped_grids()
        if str(path) not in shipped:
            raise UserError(f"grid file {path} does not exist; shipped grids: {', '.join(shipped)}")
        path = shipped[str(path)]
    try:
        data = tomllib.loads(path.read_text()) if path.suffix == ".toml" else json.loads(path.read_text())
        base, grid = dict(data.get("base", {})), dict(data["grid"])
        if not grid or not all(isinstance(v, list) and v for v in grid.values()):
            raise ValueError("every grid entry must be a non-empty list")
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"grid file {path} is malformed ({exc}); expected base = {{...}} and grid = {{field = [values]}}") from None
    runs = []
    for combo in itertools.product(*grid.values()):
        overrides = dict(zip(grid, combo))
        runs.append(SweepRun("-".join(f"{k}={v}" for k, v in overrides.items()), overrides))
    return data.get("name", path.stem), runs, base


def select(runs: list[SweepRun], only: list[str]) -> list[SweepRun]:
    """The runs of a grid whose fields take the given values: ``--only env=TDK,RBK --only
    seed=0-2`` (a large grid run in parts; the parts grow one sweep directory)."""
    from .envs import get_task

    fields = sorted({k for r in runs for k in r.overrides})
    for spec in only:
        field, sep, values = spec.partition("=")
        field = field.strip()
        if not sep or not values.strip():
            raise UserError(f"--only expects FIELD=V1,V2 (e.g. env=TwoDoorKey,RandomBoxKey), got {spec!r}")
        if field not in fields:
            raise UserError(f"--only {field}: not a field of this grid; its fields: {', '.join(fields)}")
        if field == "seed":
            wanted = {str(s) for s in parse_seeds(values)}
        elif field == "env":
            wanted = {get_task(v).name.lower() for v in values.split(",") if v.strip()}
        else:
            wanted = {v.strip().lower() for v in values.split(",") if v.strip()}
        runs = [r for r in runs if str(r.overrides[field]).lower() in wanted]
    if not runs:
        raise UserError(f"--only {' --only '.join(only)} selects no run of this grid")
    return runs


def _run_on_ray(sweep_dir: Path, groups: list, address: str | None, echo) -> dict[str, str]:
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray needs Ray: pip install 'ihac-cli[ray]'") from None
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"address": address} if address else {
            "num_cpus": os.cpu_count(), "include_dashboard": False, "_node_ip_address": "127.0.0.1"}
        try:
            ray.init(log_to_driver=False, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise UserError(f"cannot reach the Ray cluster at {address or 'a new local instance'}: {exc}; "
                            "check --ray-address") from None
    # Each job (a run, or a batch of seeds) asks for the CPUs it trains on (torch_threads, 1 by
    # default); each run writes its own directory (on a multi-machine cluster the sweep
    # directory must be on shared storage).
    pending = {}
    for group in groups:
        fn, args = _call(group)
        ref = ray.remote(max_retries=0)(fn).options(num_cpus=group[0][1].torch_threads).remote(str(sweep_dir), *args)
        pending[ref] = [run.name for run, _ in group]
    outcome = {}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                names = pending.pop(ref)
                try:
                    results = ray.get(ref)
                except Exception as exc:  # a worker died: reported, retried next time
                    results = [(name, f"failed: {exc.__class__.__name__}") for name in names]
                for name, result in results:
                    outcome[name] = result
                    echo(f"  {name}: {result}")
    finally:
        if started:
            ray.shutdown()
    return outcome


def run_sweep(sweep_dir: Path, runs: list[SweepRun], configs: list, workers: int, echo=print,
              executor: str = "local", ray_address: str | None = None, batch_seeds: int = 1) -> dict[str, str]:
    """Run what is not finished, ``workers`` jobs at a time; a job is one run, or with
    ``batch_seeds`` > 1 up to that many seeds of one setting trained together in one process."""
    todo = [(r, c) for r, c in zip(runs, configs) if status(Path(sweep_dir) / r.name) != "finished"]
    outcome = {r.name: "skipped (finished)" for r in runs if status(Path(sweep_dir) / r.name) == "finished"}
    groups = batches(Path(sweep_dir), todo, batch_seeds)
    where = "Ray" if executor == "ray" else f"{workers} worker(s)"
    jobs = f" in {len(groups)} batches of seeds" if batch_seeds > 1 and todo else ""
    echo(f"{len(runs)} runs in {sweep_dir}: {len(runs) - len(todo)} finished, {len(todo)} to run{jobs} on {where}")
    if executor == "ray":
        if todo:  # nothing to run: no cluster to start
            outcome.update(_run_on_ray(Path(sweep_dir), groups, ray_address, echo))
        return outcome
    if executor != "local":
        raise UserError(f"unknown --executor {executor!r}; valid: local, ray")

    def record(results: list[tuple[str, str]]) -> None:
        for name, result in results:
            outcome[name] = result
            echo(f"  {name}: {result}")

    if workers <= 1:
        for group in groups:
            fn, args = _call(group)
            record(fn(str(sweep_dir), *args))
        return outcome
    with ProcessPoolExecutor(workers) as pool:
        futures = [pool.submit(fn, str(sweep_dir), *args) for fn, args in map(_call, groups)]
        for fut in as_completed(futures):
            record(fut.result())
    return outcome
