"""Several seeds in one process (``--batch-seeds``) against the same seeds trained one after
another, measured side by side in one run:

    python benchmarks/batch_seeds.py --env TwoDoorKey --method ihac --seeds 3 --iterations 30 --rounds 3

Each round trains the K seeds alone (one ``trainer.train`` each) and together
(``batch.train_together``), the order alternating between rounds, everything in this process
on one thread. Reported per arm: the process seconds for all K runs (what core-hours count),
env steps per second of them, and the ratio; the batch's runs' ``train_time_s`` shares against
its wall time; whether each seed's first ``--same-iterations`` iterations took the same actions
in both arms. Training only: evaluations are off (``eval_every`` past the end) and the final
test is one episode, so the figures are the training's.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from ihac_cli import rundir
from ihac_cli.batch import train_together
from ihac_cli.config import resolve_config
from ihac_cli.trainer import train

ACTION_COLUMNS = ("env_steps", "episodes", "mean_length", "mean_return", "success_rate")


def _actions(run: Path, n: int) -> list[dict[str, str]]:
    with (run / rundir.METRICS).open() as fh:
        return [{k: row[k] for k in ACTION_COLUMNS} for row in csv.DictReader(fh)][:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="SimpleDoorKey")
    ap.add_argument("--method", default="ppo")
    ap.add_argument("--llm", default="oracle")
    ap.add_argument("--seeds", type=int, default=3, help="K: seeds 0..K-1")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--same-iterations", type=int, default=3)
    ap.add_argument("--json", type=Path, help="write the record here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfgs = [resolve_config(env=args.env, method=args.method, iterations=args.iterations, seed=s, llm_backend=args.llm,
                           eval_every=10**9, final_eval_episodes=1) for s in range(args.seeds)]
    rounds = []
    root = Path(tempfile.mkdtemp(prefix="batch-seeds-"))
    for r in range(args.rounds):
        timing: dict[str, dict] = {}
        for arm in (("alone", "together") if r % 2 == 0 else ("together", "alone")):
            out = root / f"round{r}-{arm}"
            start = time.perf_counter()
            if arm == "alone":
                results = [train(c, rundir.create_run_dir(out, f"seed{c.seed}", c), progress=False) for c in cfgs]
            else:
                jobs = [(c, rundir.create_run_dir(out, f"seed{c.seed}", c), False) for c in cfgs]
                results = train_together(jobs, progress=False)
            wall = time.perf_counter() - start
            steps = sum(res["env_steps"] for res in results)
            timing[arm] = {"process_s": wall, "env_steps": steps, "steps_per_s": steps / wall,
                           "train_time_s": [res["train_time_s"] for res in results]}
        same = [_actions(root / f"round{r}-alone" / f"seed{c.seed}", args.same_iterations)
                == _actions(root / f"round{r}-together" / f"seed{c.seed}", args.same_iterations) for c in cfgs]
        rounds.append({**timing, "same_actions": same,
                       "ratio": timing["alone"]["process_s"] / timing["together"]["process_s"]})
        print(f"round {r}: alone {timing['alone']['process_s']:.1f} s, together {timing['together']['process_s']:.1f} s "
              f"({rounds[-1]['ratio']:.2f}x), same actions over the first {args.same_iterations} iterations: {same}")
    median = statistics.median(x["ratio"] for x in rounds)
    alone = statistics.median(x["alone"]["steps_per_s"] for x in rounds)
    together = statistics.median(x["together"]["steps_per_s"] for x in rounds)
    print(f"{args.env} {args.method}, {args.seeds} seeds x {args.iterations} iterations: alone {alone:,.0f} env steps/s, "
          f"together {together:,.0f}; {median:.2f}x fewer process seconds (median of {args.rounds} rounds)")
    if args.json:
        commit = rundir.git_commit()["commit"]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"env": args.env, "method": args.method, "llm": args.llm, "seeds": args.seeds,
                                         "iterations": args.iterations, "commit": commit, "rounds": rounds,
                                         "median_ratio": median, "alone_steps_per_s": alone,
                                         "together_steps_per_s": together}, indent=1))


if __name__ == "__main__":
    main()
