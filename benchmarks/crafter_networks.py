"""Crafter PPO training speed of the two network choices, measured side by side in one run
(issue 31): the CPU-sized symbolic network (``crafter-local``) with PPG's auxiliary phase, and
the paper's ImpalaCNN on pixels (``--set network=impala``: 1,024 hidden units, the aux phase
its preset's). Each is the real trainer, ``ihac train --env MakeStonePickaxe --method ppo``, in
a fresh process on one torch thread; the two alternate ``--rounds`` times and every round is
recorded.

A round trains I iterations of 8 envs x S steps with the aux phase every I - 1 iterations,
and times iterations 2 to I (the first warms up): I - 1 PPO iterations and the one aux phase
over I - 1 rollouts (the first's among them: per env step, one aux phase's share as in a long
PPO run; a guided method's phase I has none). The symbolic network runs the 1M grid's own sizes (S = 512, the aux
phase every 8: I = 9), its episodes' resets (a world generated, ~0.1 s) included. The
ImpalaCNN's round is cut to S = 64, I = 3 (``--impala-steps-per-env``, ``--impala-iterations``)
so that it takes minutes, not an hour: per env step its cost is still the grid's (one aux
phase's share of 6 epochs, the minibatch the preset's 512 samples), but few
episodes end inside so short a window, which leaves out resets that add well under 1 % to its
~0.3 s a step.

    python benchmarks/crafter_networks.py --rounds 2 --json results/benchmarks/crafter-networks/record.json
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ihac_cli import rundir
from ihac_cli.config import resolve_config
from ihac_cli.errors import UserError
from ihac_cli.sweep import grid_file

#: What each row sets beyond the task's preset: its network preset ("" = the task's own).
NETWORKS = {"symbolic + aux": "", "impala (pixels)": "impala"}
ONE_MILLION = 1_000_000


def grid_sizes() -> tuple[int, int]:
    """The 1M grid's (iterations a round, steps per env), read from the shipped grid and the
    task's preset: one aux phase's span plus the untimed first iteration."""
    _, _, base = grid_file(Path("crafter-1m"))
    cfg = resolve_config(env=base["env"], method="ppo", aux_every=base["aux_every"])
    return cfg.aux_every + 1, cfg.steps_per_iteration


def one_round(network: str, iterations: int, steps_per_env: int, workdir: Path) -> dict:
    """One training run of this network in a fresh process: its env steps, seconds, steps/s."""
    name = f"{len(list(workdir.iterdir()))}"
    cmd = [sys.executable, "-m", "ihac_cli.cli", "train", "--env", "MakeStonePickaxe", "--method", "ppo", "--seed", "0",
           "--iterations", str(iterations), "--runs-dir", str(workdir), "--run-name", name, "--quiet",
           *(["--set", f"network={NETWORKS[network]}"] if NETWORKS[network] else []),
           "--set", f"steps_per_iteration={steps_per_env}",
           "--set", f"aux_every={iterations - 1}", "--set", f"eval_every={iterations + 1}",
           "--set", "final_eval_episodes=1", "--set", "torch_threads=1"]
    if subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode != 0:  # its one-line error is above
        sys.exit(f"error: the {network} round failed (ihac train exited non-zero)")
    with (workdir / name / "metrics.csv").open() as fh:
        first, *_, last = csv.DictReader(fh)
    steps = int(last["env_steps"]) - int(first["env_steps"])
    seconds = float(last["time_s"]) - float(first["time_s"])
    rate = steps / seconds
    return {"network": network, "iterations": iterations, "steps_per_env": steps_per_env, "env_steps": steps,
            "seconds": seconds, "steps_per_second": rate, "hours_per_1m_steps": ONE_MILLION / rate / 3600}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--impala-iterations", type=int, default=3, help="The ImpalaCNN's iterations a round (>= 2).")
    parser.add_argument("--impala-steps-per-env", type=int, default=64, help="... of this many steps per env.")
    parser.add_argument("--json", type=Path, help="Write every round and the medians here.")
    args = parser.parse_args()
    if min(args.rounds, args.impala_steps_per_env) < 1 or args.impala_iterations < 2:
        parser.error("--rounds and --impala-steps-per-env must be positive and --impala-iterations at least 2")
    sizes = {"symbolic + aux": grid_sizes(), "impala (pixels)": (args.impala_iterations, args.impala_steps_per_env)}
    for network, (iterations, steps_per_env) in sizes.items():  # a bad size fails here, before any round
        try:
            resolve_config(env="MakeStonePickaxe", method="ppo", network=NETWORKS[network], iterations=iterations,
                           steps_per_iteration=steps_per_env, aux_every=iterations - 1)
        except UserError as exc:
            parser.error(f"{network}: {exc}")

    rounds = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for network in NETWORKS:
                rounds.append({"round": r, **one_round(network, *sizes[network], Path(tmp))})
                print(f"round {r}: {network:16} {rounds[-1]['steps_per_second']:8.1f} env steps/s", file=sys.stderr)
    medians = {n: float(np.median([x["steps_per_second"] for x in rounds if x["network"] == n])) for n in NETWORKS}
    print(f"Crafter PPO training, iterations 2-I of each round timed with one aux phase, {args.rounds} rounds "
          "(medians):")
    for network, rate in medians.items():
        i, s = sizes[network]
        print(f"  {network:16} {rate:8.1f} env steps/s   1M env steps in {ONE_MILLION / rate / 3600:5.1f} h"
              f"   (I = {i}, 8 envs x {s} steps)")
    ratio = medians["symbolic + aux"] / medians["impala (pixels)"]
    print(f"  the symbolic network trains {ratio:.0f}x faster")
    if args.json:
        record = {"benchmark": "crafter_networks", "args": {k: v for k, v in vars(args).items() if k != "json"},
                  "rounds": rounds, "median_steps_per_second": medians, "ratio": ratio,
                  "git": rundir.git_commit(), "python": platform.python_version(), "machine": platform.processor()
                  or platform.machine()}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    import _entry

    _entry.run(main)
