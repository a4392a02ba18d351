"""Short fixed-seed runs of every method on every family, to check a refactor changes nothing.

    python scripts/golden_runs.py record DIR          # run the matrix into DIR
    python scripts/golden_runs.py compare OLD NEW     # the records, bit for bit (timings dropped)
                                                      # (any run directories in OLD: the matrix's or others)
    python scripts/golden_runs.py actions OLD NEW     # only what the actions decide (a change in float rounding)

Record before a change and after it, on the same machine: floats differ across CPU kinds, so
these records are never committed as expected values. What is compared: metrics.csv and eval.csv
without their timing columns, and result.json without its times.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

MINIGRID = {"env": "SimpleDoorKey", "iterations": 10, "eval_every": 5, "eval_episodes": 3, "final_eval_episodes": 20,
            "pretrain_fraction": 0.3, "checkpoint_every": 5}
NETHACK = {"env": "LavaCross", "iterations": 4, "eval_every": 2, "eval_episodes": 2, "final_eval_episodes": 5,
           "pretrain_fraction": 0.5, "checkpoint_every": 2}
CRAFTER = {"env": "MakeStonePickaxe", "iterations": 3, "num_envs": 2, "steps_per_iteration": 64, "minibatch_size": 32,
           "eval_every": 1, "eval_episodes": 1, "final_eval_episodes": 2, "pretrain_fraction": 0.34,
           "checkpoint_every": 1, "aux_every": 2}
GUIDED = ("ihac", "ihac+", "llm4teach", "llmxhrl")

MATRIX: list[tuple[str, dict]] = [
    *((f"minigrid-{m}", {**MINIGRID, "method": m}) for m in ("ppo", *GUIDED)),
    *((f"minigrid-ihac-{v}", {**MINIGRID, "method": "ihac", "variant": v}) for v in ("NP+NS", "NP+NS+IL")),
    ("minigrid-jsrl", {**MINIGRID, "method": "jsrl", "eval_every": 1}),  # the curriculum reads every evaluation
    ("minigrid-llm4teach-answers", {**MINIGRID, "method": "llm4teach", "llm_backend": "answers:smollm2-135m", "llm_on_miss": "uniform"}),
    ("minigrid-ihac-answers", {**MINIGRID, "method": "ihac", "llm_backend": "answers:smollm2-135m", "llm_on_miss": "uniform"}),
    *((f"nethack-{m}", {**NETHACK, "method": m}) for m in ("ppo", *GUIDED)),
    *((f"crafter-{m}", {**CRAFTER, "method": m}) for m in ("ppo", *GUIDED)),
]
TIMING = {"steps_per_second", "time_s", "llm_seconds"}
RESULT_TIMING = {"train_time_s", "train_steps_per_second"}


def record(out: Path) -> None:
    from ihac_cli.config import resolve_config
    from ihac_cli.trainer import train

    for name, fields in MATRIX:
        run_dir = out / name
        if (run_dir / "result.json").exists():
            continue
        base = {"llm_backend": "oracle", "seed": 3, "llm_cache": "", **fields}
        cfg = resolve_config(**base)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1, sort_keys=True))
        train(cfg, run_dir, progress=False)
        print(name, "done", flush=True)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


def _result(path: Path) -> dict:
    data = json.loads(path.read_text())
    return {k: v for k, v in data.items() if k not in RESULT_TIMING and k != "llm"} | {
        "llm": {k: v for k, v in (data.get("llm") or {}).items() if k not in TIMING and k != "seconds"}}


def _canon(value: object) -> str:
    """JSON text with NaN written as null (result.json writes null for NaN since 0.5)."""
    def clean(v: object) -> object:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return None if isinstance(v, float) and v != v else v
    return json.dumps(clean(value), sort_keys=True)


def _common(x: dict, other: dict) -> dict:
    return {k: _common(v, other[k]) if isinstance(v, dict) and isinstance(other[k], dict) else v
            for k, v in x.items() if k in other}


#: metrics.csv's columns that only the actions taken decide.
ACTIONS = ("iteration", "env_steps", "episodes", "iter_episodes", "mean_length", "mean_return", "success_rate")


def _pairs(old: Path, new: Path):
    """(name, old run, new run) for every run directory recorded in OLD: the matrix's, or any
    others (e.g. ``ihac train --runs-dir`` output). A run missing from NEW counts as differing."""
    names = sorted(p.name for p in old.iterdir() if (p / "metrics.csv").exists()) if old.is_dir() else []
    matrix = [name for name, _ in MATRIX]
    if set(matrix) & set(names):  # a matrix record: say which of its runs it lacks
        for name in matrix:
            if name not in names:
                print(f"not in {old}: {name}")
    for name in names:
        yield name, old / name, new / name


def _verdict(compared: int, bad: int, what: str) -> int:
    print(f"{compared} runs compared, {bad} {what}")
    if not compared:
        print("nothing compared: OLD holds no run directories")
    return 1 if bad or not compared else 0


def same_actions(old: Path, new: Path) -> int:
    """Whether every run took the same actions in both records: its metrics.csv rows, episode
    counts, lengths, returns and successes equal row for row."""
    bad = compared = 0
    for name, a, b in _pairs(old, new):
        compared += 1
        if not (b / "metrics.csv").exists():
            bad += 1
            print(f"DIFFERS {name}: not in {new}")
            continue
        x, y = ([{k: r[k] for k in ACTIONS} for r in _rows(d / "metrics.csv")] for d in (a, b))
        if x != y:
            bad += 1
            first = next((i for i, (u, v) in enumerate(zip(x, y)) if u != v), min(len(x), len(y)))
            print(f"DIFFERS {name}: actions from iteration {first + 1} of {len(x)}")
    return _verdict(compared, bad, "took other actions")


def compare(old: Path, new: Path) -> int:
    bad = compared = 0
    for name, a, b in _pairs(old, new):  # a run added to the matrix since OLD was recorded is reported
        compared += 1
        if not (b / "metrics.csv").exists():
            bad += 1
            print(f"DIFFERS {name}: not in {new}")
            continue
        for fname, read in (("metrics.csv", _rows), ("eval.csv", _rows), ("result.json", _result)):
            x, y = read(a / fname), read(b / fname)
            # Columns and keys added since the old record are not compared.
            if isinstance(x, list):
                common = set(x[0]) & set(y[0]) if x and y else set()
                x = [{k: r[k] for k in common} for r in x]
                y = [{k: r[k] for k in common} for r in y]
            else:
                x, y = _common(x, y), _common(y, x)
            if _canon(x) != _canon(y):
                bad += 1
                print(f"DIFFERS {name}/{fname}")
    return _verdict(compared, bad, "files differ")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "record":
        record(Path(sys.argv[2]))
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(Path(sys.argv[2]), Path(sys.argv[3])))
    elif len(sys.argv) == 4 and sys.argv[1] == "actions":
        sys.exit(same_actions(Path(sys.argv[2]), Path(sys.argv[3])))
    else:
        sys.exit(__doc__)
