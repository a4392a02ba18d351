"""Sample efficiency: env steps until the evaluation success rate first reaches a threshold.

Runs ``ihac train`` for several seeds (in parallel processes), then reads each run's
eval.csv. Every run is an ordinary run directory, so ``ihac eval`` and ``ihac report``
work on them afterwards, and an interrupted benchmark resumes where it stopped.

    python benchmarks/learning.py --env SimpleDoorKey --method ppo --seeds 0,1,2 \\
        --iterations 1500 --set entropy_coef=0.01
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


def run(args: argparse.Namespace, seed: int) -> Path:
    run_dir = args.runs_dir / f"{args.env}-{args.method}-seed{seed}"
    if (run_dir / "result.json").exists():
        return run_dir
    if (run_dir / "config.json").exists():
        cmd = ["train", "--resume", str(run_dir), "--quiet"]
    else:
        cmd = ["train", "--env", args.env, "--method", args.method, "--seed", str(seed),
               "--iterations", str(args.iterations), "--runs-dir", str(args.runs_dir), "--quiet",
               "--set", f"eval_episodes={args.eval_episodes}", "--set", f"eval_every={args.eval_every}"]
        for item in args.set:
            cmd += ["--set", item]
    subprocess.run([sys.executable, "-m", "ihac_cli.cli", *cmd], check=True)
    return run_dir


def steps_to(run_dir: Path, threshold: float) -> tuple[int | None, dict]:
    with (run_dir / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    hit = next((int(r["env_steps"]) for r in rows if float(r["success_rate"]) >= threshold), None)
    return hit, rows[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="SimpleDoorKey")
    parser.add_argument("--method", default="ppo")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--iterations", type=int, default=1500)
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument("--eval-episodes", type=int, default=20, help="held-out episodes per evaluation")
    parser.add_argument("--eval-every", type=int, default=20)
    parser.add_argument("--set", action="append", default=[], help="config override, as for ihac train")
    parser.add_argument("--runs-dir", type=Path, default=Path("runs/bench-learning"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    seeds = [int(s) for s in args.seeds.split(",")]
    with ProcessPoolExecutor(args.workers) as pool:
        dirs = list(pool.map(run, [args] * len(seeds), seeds))

    print(f"{args.env} {args.method} {' '.join(args.set)}: env steps to eval success >= {args.threshold} "
          f"({args.eval_episodes} held-out episodes per evaluation)")
    hits, finals = [], []
    for seed, run_dir in zip(seeds, dirs):
        hit, last = steps_to(run_dir, args.threshold)
        result = json.loads((run_dir / "result.json").read_text())
        hits.append(hit)
        finals.append(float(last["success_rate"]))
        print(f"  seed {seed}: {'not reached' if hit is None else f'{hit:,} steps'}; final success "
              f"{float(last['success_rate']):.2f}, avg steps {float(last['avg_steps']):.1f}, "
              f"return {float(last['avg_return']):.3f}; {result['env_steps']:,} steps in {result['train_time_s']:.0f} s")
    reached = [h for h in hits if h is not None]
    summary = f"{len(reached)}/{len(seeds)} seeds reached it"
    if reached:
        summary += f"; mean {np.mean(reached):,.0f} steps"
    print(f"  {summary}; mean final success {np.mean(finals):.2f}")


if __name__ == "__main__":
    import _entry

    _entry.run(main)
