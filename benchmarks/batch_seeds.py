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

``--code PATH`` (repeatable) times the together arm of several checkouts instead, each round
in a fresh process per checkout (its own ``ihac_cli`` on PYTHONPATH), the order alternating:
e.g. ``--code . --code ../ihac-0.5.0`` for what a change to the batched computations saves.

``--split`` also says where an arm's process seconds go: the network's acting (``PPO.act``
alone, ``StackedActor.act`` together), PPO's minibatch steps, the envs' steps
(``SyncVectorEnv.step``), the teacher (``PPO._ask_teacher``) and the rest (rollout
bookkeeping, IHAC's eq.-1 updates, checkpoints); for a checkout whose batches stack the PPO
steps too (0.5.0), how many seeds each stacked pass held (seeds whose padded minibatches
differ in shape take separate passes). Its timers add two clock reads a call, so take the
speed figures from a run without it.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ACTION_COLUMNS = ("env_steps", "episodes", "mean_length", "mean_return", "success_rate")


def _actions(run: Path, n: int) -> list[dict[str, str]]:
    from ihac_cli import rundir

    with (run / rundir.METRICS).open() as fh:
        return [{k: row[k] for k in ACTION_COLUMNS} for row in csv.DictReader(fh)][:n]


class _Split:
    """Seconds spent in each wrapped callable while active, and the sizes of stacked PPO
    passes (checkouts that have them)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.pass_sizes: list[int] = []

    @contextlib.contextmanager
    def timing(self, arm: str):
        from gymnasium.vector import SyncVectorEnv

        from ihac_cli import batch
        from ihac_cli.algos import ppo, stacked

        if arm == "alone":
            acting, update = ("acting", ppo.PPO, "act"), ("ppo steps", ppo, "plain_step")
        else:  # 0.5.0 answered a batch's PPO steps with stacked.ppo_step, later versions with plain_step
            acting = ("acting", stacked.StackedActor, "act")
            update = ("ppo steps", batch, "ppo_step" if hasattr(batch, "ppo_step") else "plain_step")
        targets = [acting, update, ("env steps", SyncVectorEnv, "step"), ("teacher", ppo.PPO, "_ask_teacher")]
        with contextlib.ExitStack() as stack:
            for label, owner, name in targets:
                original = owner.__dict__[name]
                stack.callback(setattr, owner, name, original)
                setattr(owner, name, self._timed(label, original))
            if arm == "together" and hasattr(stacked, "minibatch_step"):
                group_step = stacked.minibatch_step
                stack.callback(setattr, stacked, "minibatch_step", group_step)
                stacked.minibatch_step = lambda group, heads: (self.pass_sizes.append(len(group)),
                                                               group_step(group, heads))[1]
            yield

    def _timed(self, label: str, original):
        inner = original.__func__ if isinstance(original, staticmethod) else original

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[label] = self.seconds.get(label, 0.0) + time.perf_counter() - start
        return staticmethod(timed) if isinstance(original, staticmethod) else timed


def _cfgs(args) -> list:
    from ihac_cli.config import resolve_config

    return [resolve_config(env=args.env, method=args.method, iterations=args.iterations, seed=s, llm_backend=args.llm,
                           eval_every=10**9, final_eval_episodes=1) for s in range(args.seeds)]


def run_arm(args, arm: str, out: Path) -> dict:
    """Train the K seeds alone or together under ``out``; the arm's timings."""
    from ihac_cli import rundir
    from ihac_cli.batch import train_together
    from ihac_cli.trainer import train

    torch.set_num_threads(1)
    cfgs = _cfgs(args)
    split = _Split()
    with split.timing(arm) if args.split else contextlib.nullcontext():
        start = time.perf_counter()
        if arm == "alone":
            results = [train(c, rundir.create_run_dir(out, f"seed{c.seed}", c), progress=False) for c in cfgs]
        else:
            jobs = [(c, rundir.create_run_dir(out, f"seed{c.seed}", c), False) for c in cfgs]
            results = train_together(jobs, progress=False)
        wall = time.perf_counter() - start
    steps = sum(res["env_steps"] for res in results)
    timing = {"process_s": wall, "env_steps": steps, "steps_per_s": steps / wall,
              "train_time_s": [res["train_time_s"] for res in results],
              "actions": [_actions(out / f"seed{c.seed}", args.same_iterations) for c in cfgs]}
    if args.split:
        timing["split_s"] = {**split.seconds, "rest": wall - sum(split.seconds.values())}
        if split.pass_sizes:
            timing["stacked_pass_sizes"] = {k: split.pass_sizes.count(k) for k in sorted(set(split.pass_sizes))}
    return timing


def _print_split(label: str, timing: dict) -> None:
    if "split_s" in timing:
        wall = timing["process_s"]
        print(f"  {label}: " + ", ".join(f"{k} {v:.1f} s ({v / wall:.0%})" for k, v in timing["split_s"].items()))
    if "stacked_pass_sizes" in timing:
        print(f"  {label}: stacked PPO passes by seeds held {timing['stacked_pass_sizes']}")


def alone_against_together(args) -> dict:
    rounds = []
    root = Path(tempfile.mkdtemp(prefix="batch-seeds-"))
    for r in range(args.rounds):
        timing = {}
        for arm in (("alone", "together") if r % 2 == 0 else ("together", "alone")):
            timing[arm] = run_arm(args, arm, root / f"round{r}-{arm}")
            _print_split(arm, timing[arm])
        same = [a == b for a, b in zip(timing["alone"].pop("actions"), timing["together"].pop("actions"), strict=True)]
        rounds.append({**timing, "same_actions": same,
                       "ratio": timing["alone"]["process_s"] / timing["together"]["process_s"]})
        print(f"round {r}: alone {timing['alone']['process_s']:.1f} s, together {timing['together']['process_s']:.1f} s "
              f"({rounds[-1]['ratio']:.2f}x), same actions over the first {args.same_iterations} iterations: {same}")
    median = statistics.median(x["ratio"] for x in rounds)
    alone = statistics.median(x["alone"]["steps_per_s"] for x in rounds)
    together = statistics.median(x["together"]["steps_per_s"] for x in rounds)
    print(f"{args.env} {args.method}, {args.seeds} seeds x {args.iterations} iterations: alone {alone:,.0f} env steps/s, "
          f"together {together:,.0f}; {median:.2f}x fewer process seconds (median of {args.rounds} rounds)")
    return {"rounds": rounds, "median_ratio": median, "alone_steps_per_s": alone, "together_steps_per_s": together}


def _commit(code: str) -> str:
    """A checkout's short commit, "+changes" where its tracked files differ from it."""
    def git(*argv: str) -> str:
        return subprocess.run(["git", "-C", code, *argv], capture_output=True, text=True).stdout.strip()
    head = git("rev-parse", "--short", "HEAD")
    if not head:  # not a git checkout: its path names it
        return code
    return head + ("+changes" if git("status", "--porcelain", "-uno") else "")


def checkouts_side_by_side(args) -> dict:
    import _entry

    from ihac_cli.envs import get_task

    get_task(args.env)  # an unknown task is one line here, not a failed worker per checkout
    _entry.require_checkouts(args.code, example="git worktree add /tmp/v050 9b15794")
    codes = [str(Path(c).resolve()) for c in args.code]
    commits = {c: _commit(c) for c in codes}
    argv = [sys.executable, __file__, "--env", args.env, "--method", args.method, "--llm", args.llm,
            "--seeds", str(args.seeds), "--iterations", str(args.iterations),
            "--same-iterations", str(args.same_iterations), *(["--split"] if args.split else [])]
    rounds = []
    for r in range(args.rounds):
        got = {}
        for code in (codes if r % 2 == 0 else codes[::-1]):
            with tempfile.TemporaryDirectory() as tmp:
                env = {**os.environ, "PYTHONPATH": code}
                out = subprocess.run([*argv, "--worker", tmp], env=env, capture_output=True, text=True)
            if out.returncode != 0:
                raise SystemExit(f"{code}: the worker failed: {(out.stderr.strip().splitlines() or ['no output'])[-1]}")
            got[code] = json.loads(out.stdout.strip().splitlines()[-1])
            if not Path(got[code]["package"]).resolve().is_relative_to(code):
                raise SystemExit(f"{code}: the worker imported {got[code]['package']}, not this checkout's ihac_cli")
            _print_split(commits[code], got[code])
        same = [got[c]["actions"] == got[codes[0]]["actions"] for c in codes]
        rounds.append({c: {k: v for k, v in got[c].items() if k != "actions"} for c in codes} | {"same_actions": same})
        print(f"round {r}: " + ", ".join(f"{commits[c]} {got[c]['process_s']:.1f} s" for c in codes)
              + f"; the same actions as {commits[codes[0]]} over the first {args.same_iterations} iterations: {same}")
    medians = {c: statistics.median(x[c]["process_s"] for x in rounds) for c in codes}
    print(f"{args.env} {args.method}, {args.seeds} seeds together x {args.iterations} iterations, median process "
          f"seconds of {args.rounds} rounds: " + ", ".join(
              f"{commits[c]} {medians[c]:.1f} s ({medians[c] / medians[codes[0]]:.2f}x {commits[codes[0]]}'s)"
              for c in codes))
    return {"codes": codes, "commits": commits, "rounds": rounds, "median_process_s": medians}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="SimpleDoorKey")
    ap.add_argument("--method", default="ppo")
    ap.add_argument("--llm", default="oracle")
    ap.add_argument("--seeds", type=int, default=3, help="K: seeds 0..K-1")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--same-iterations", type=int, default=3)
    ap.add_argument("--split", action="store_true", help="also time the parts of each arm (see above)")
    ap.add_argument("--code", action="append", help="a checkout whose together arm to time (repeatable)")
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)  # --code's child: the together arm, as JSON
    ap.add_argument("--json", type=Path, help="write the record here")
    args = ap.parse_args()
    if args.worker:
        import ihac_cli

        print(json.dumps({**run_arm(args, "together", args.worker), "package": ihac_cli.__file__}))
        return
    record = checkouts_side_by_side(args) if args.code else alone_against_together(args)
    if args.json:
        from ihac_cli import rundir

        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"env": args.env, "method": args.method, "llm": args.llm, "seeds": args.seeds,
                                         "iterations": args.iterations, "split": args.split,
                                         "commit": rundir.git_commit()["commit"], **record}, indent=1))


if __name__ == "__main__":
    import _entry

    _entry.run(main)
