"""IHAC vs LLM4Teach vs LLM×HRL vs PPO: env steps to eval success >= 0.9, final metrics, and
tokens billed / requested per run, over seeds, with a given teacher.

Each run is an ordinary run directory (resumed if interrupted, skipped if finished) with its
own LLM cache, so the tokens billed are what one run costs from an empty cache.

    python benchmarks/methods.py --envs SimpleDoorKey,KeyInBox --teacher oracle --seeds 0,1,2
    python benchmarks/methods.py --envs SimpleDoorKey,KeyInBox --teacher local --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

METHODS = ("ihac", "llm4teach", "llmxhrl", "ppo")


def run_dir(args, env: str, method: str, seed: int) -> Path:
    teacher = "none" if method == "ppo" else args.teacher
    return args.runs_dir / f"{env}-{method}-{teacher}-seed{seed}"


def launch(job) -> Path:
    args, env, method, seed = job
    d = run_dir(args, env, method, seed)
    if (d / "result.json").exists():
        return d
    if (d / "config.json").exists():
        cmd = ["train", "--resume", str(d), "--quiet"]
    else:
        cmd = ["train", "--env", env, "--method", method, "--seed", str(seed), "--iterations", str(args.iterations),
               "--runs-dir", str(d.parent), "--run-name", d.name, "--quiet", "--llm", args.teacher,
               "--llm-cache", str(d.parent / f".cache-{d.name}"),
               "--set", f"eval_episodes={args.eval_episodes}", "--set", f"eval_every={args.eval_every}"]
    subprocess.run([sys.executable, "-m", "ihac_cli.cli", *cmd], check=True)
    return d


def summarise(d: Path, threshold: float) -> dict:
    with (d / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    result = json.loads((d / "result.json").read_text())
    hit = next((int(r["env_steps"]) for r in rows if float(r["success_rate"]) >= threshold), None)
    last = rows[-1]
    return {"hit": hit, "success": float(last["success_rate"]), "steps": float(last["avg_steps"]),
            "return": float(last["avg_return"]), "billed": result["llm"]["billed_tokens"],
            "requested": result["llm"]["requested_tokens"], "requests": result["llm"]["requests"],
            "env_steps": result["env_steps"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="SimpleDoorKey,KeyInBox")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--teacher", default="oracle", choices=["oracle", "local"])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--eval-every", type=int, default=20)
    parser.add_argument("--runs-dir", type=Path, default=Path("runs/bench-methods"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    envs, methods = args.envs.split(","), args.methods.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(args, e, m, s) for e in envs for m in methods for s in seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        list(pool.map(launch, jobs))

    print(f"teacher {args.teacher}, {args.iterations} iterations (means over seeds; final = last evaluation), seeds {seeds}; env steps to eval success >= "
          f"{args.threshold} ({args.eval_episodes} held-out episodes every {args.eval_every} iterations)")
    print(f"{'task':14} {'method':10} {'steps to 0.9 (per seed)':26} {'success':>8} {'avg steps':>9} {'return':>7} "
          f"{'requests sent':>15} {'tokens billed':>14} {'requested':>13}")
    for env in envs:
        for method in methods:
            s = [summarise(run_dir(args, env, method, seed), args.threshold) for seed in seeds]
            hits = ", ".join("-" if x["hit"] is None else f"{x['hit'] / 1e3:.0f}k" for x in s)
            print(f"{env:14} {method:10} {hits:26} {np.mean([x['success'] for x in s]):8.2f} "
                  f"{np.mean([x['steps'] for x in s]):9.1f} {np.mean([x['return'] for x in s]):7.3f} "
                  f"{np.mean([x['requests'] for x in s]):15,.0f} {np.mean([x['billed'] for x in s]):14,.0f} "
                  f"{np.mean([x['requested'] for x in s]):13,.0f}")


if __name__ == "__main__":
    import _entry

    _entry.run(main)
