"""Check that ``--batch-seeds``' stacked PPO update is the plain one, on a real training state.

Restores a run from its checkpoint (``RUN/checkpoints/latest.pt``, read in a copy of RUN, which
is left as it is), collects one rollout with its student, then runs PPO's update (its clipped surrogate, value
and entropy terms, without a method's extra ones) over that rollout twice from the same state: with ``ihac train``'s computations (``plain_step``) and
with the batched ones (``stacked.ppo_step``), the latter for ``--copies`` copies of the seed
stepped together, as seeds of a batch are. Prints the largest difference of every copy's
parameters from the plain update's and of their changes; exits 1 where it exceeds
``--tolerance`` times the largest change. The two may differ in float summation order only.

    python scripts/check_stacked_update.py runs/sweeps/tdk/seed=7 --copies 3

Run it from the checkout to check (``PYTHONPATH=<checkout>``). The checkpoint pickles the run's
envs and is unpickled: check only your own runs.
"""

from __future__ import annotations

import argparse
import copy
import math
import shutil
import sys
import tempfile
from pathlib import Path

import torch

from ihac_cli import rundir
from ihac_cli.algos.ppo import PPO, run_plain
from ihac_cli.algos.stacked import ppo_step
from ihac_cli.envs import get_task
from ihac_cli.errors import UserError
from ihac_cli.runstate import RunState


def _update_together(algos: list[PPO]) -> int:
    """The PPO updates of ``algos`` in step, each minibatch step of all of them one ``ppo_step``
    (as a batch's seeds take them); returns the number of steps."""
    steps = [a.update_steps() for a in algos]
    requests, n = [next(s) for s in steps], 0
    try:
        while True:
            answers = ppo_step(requests)
            n += 1
            requests = [s.send(a) for s, a in zip(steps, answers, strict=True)]
    except StopIteration:
        return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a run directory with a checkpoint")
    ap.add_argument("--copies", type=int, default=3, help="copies of the seed stepped together (1-16)")
    ap.add_argument("--tolerance", type=float, default=1e-4)
    args = ap.parse_args()
    if not (args.run / rundir.LATEST).exists():
        sys.exit(f"error: {args.run} has no checkpoint ({rundir.LATEST}); give a run directory that has one")
    if not 1 <= args.copies <= 16:
        sys.exit("error: --copies must be between 1 and 16")
    if not (math.isfinite(args.tolerance) and args.tolerance > 0):
        sys.exit(f"error: --tolerance must be a positive number, got {args.tolerance}")
    try:
        cfg = rundir.load_run_config(args.run)  # the run's own config, as its resume reads it
        torch.set_num_threads(cfg.torch_threads)
        torch.set_flush_denormal(True)  # as the trainer runs
        task = get_task(cfg.env).configured(cfg.reward, cfg.encoder)
        with tempfile.TemporaryDirectory() as tmp:  # restoring tidies the run directory: a copy's
            run_dir = Path(tmp) / "run"
            shutil.copytree(args.run, run_dir)
            run = RunState.restore(cfg, task, run_dir, lambda: None)
    except UserError as exc:
        sys.exit(f"error: {exc}")
    run.algo.collect(run.envs, run.rollout)  # the student acts alone (λ = 0)
    before = [p.detach().clone() for p in run.algo.net.parameters()]
    plain = copy.deepcopy(run.algo)
    run_plain(plain.update_steps())
    batch = [copy.deepcopy(run.algo) for _ in range(args.copies)]
    n = _update_together(batch)
    change = max(float((p.detach() - b).abs().max()) for p, b in zip(plain.net.parameters(), before, strict=True))
    gaps = [max(float((p.detach() - q.detach()).abs().max())
                for p, q in zip(plain.net.parameters(), c.net.parameters(), strict=True)) for c in batch]
    print(f"{args.run} at iteration {run.progress.iteration} ({cfg.method}, {cfg.env}, critic "
          f"{run.algo.net.critic_kind}): {n} minibatch steps; largest parameter change {change:.3e}; "
          f"largest gap of the {args.copies} stacked copies to the plain update: {max(gaps):.3e}")
    if max(gaps) > args.tolerance * change:
        sys.exit(1)


if __name__ == "__main__":
    main()
