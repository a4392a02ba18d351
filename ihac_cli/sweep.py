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


def _run_one(sweep_dir: str, name: str, cfg_dict: dict[str, Any]) -> tuple[str, str]:
    from .config import TrainConfig
    from .trainer import train

    try:
        run_dir = Path(sweep_dir) / name
        resume = status(run_dir) == "partial"
        if resume:  # continue as recorded: a run begun by an older version keeps its behaviour
            cfg = rundir.load_run_config(run_dir)
        else:
            cfg = TrainConfig.from_dict(cfg_dict).validate()
            rundir.create_run_dir(Path(sweep_dir), name, cfg)
        train(cfg, run_dir, resume=resume, progress=False)
        return name, "finished"
    except Exception as exc:  # report, keep going; the next invocation retries it
        return name, f"failed: {exc.__class__.__name__}: {exc} | {traceback.format_exc(limit=2).splitlines()[-1]}"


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


def _run_on_ray(sweep_dir: Path, todo: list, address: str | None, echo) -> dict[str, str]:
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
    # Each run asks for the CPUs it trains on (torch_threads, 1 by default); the run writes its
    # own directory (on a multi-machine cluster the sweep directory must be on shared storage).
    remote = ray.remote(max_retries=0)(_run_one)
    pending = {remote.options(num_cpus=cfg.torch_threads).remote(str(sweep_dir), run.name, cfg.to_dict()): run.name
               for run, cfg in todo}
    outcome = {}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                name = pending.pop(ref)
                try:
                    outcome[name] = ray.get(ref)[1]
                except Exception as exc:  # a worker died: reported, retried next time
                    outcome[name] = f"failed: {exc.__class__.__name__}"
                echo(f"  {name}: {outcome[name]}")
    finally:
        if started:
            ray.shutdown()
    return outcome


def run_sweep(sweep_dir: Path, runs: list[SweepRun], configs: list, workers: int, echo=print,
              executor: str = "local", ray_address: str | None = None) -> dict[str, str]:
    todo = [(r, c) for r, c in zip(runs, configs) if status(Path(sweep_dir) / r.name) != "finished"]
    outcome = {r.name: "skipped (finished)" for r in runs if status(Path(sweep_dir) / r.name) == "finished"}
    where = "Ray" if executor == "ray" else f"{workers} worker(s)"
    echo(f"{len(runs)} runs in {sweep_dir}: {len(runs) - len(todo)} finished, {len(todo)} to run on {where}")
    if executor == "ray":
        if todo:  # nothing to run: no cluster to start
            outcome.update(_run_on_ray(Path(sweep_dir), todo, ray_address, echo))
        return outcome
    if executor != "local":
        raise UserError(f"unknown --executor {executor!r}; valid: local, ray")
    if workers <= 1:
        for run, cfg in todo:
            name, result = _run_one(str(sweep_dir), run.name, cfg.to_dict())
            outcome[name] = result
            echo(f"  {name}: {result}")
        return outcome
    with ProcessPoolExecutor(workers) as pool:
        futures = [pool.submit(_run_one, str(sweep_dir), run.name, cfg.to_dict()) for run, cfg in todo]
        for fut in as_completed(futures):
            name, result = fut.result()
            outcome[name] = result
            echo(f"  {name}: {result}")
    return outcome
