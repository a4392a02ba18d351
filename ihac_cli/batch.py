"""Several seeds of one setting trained together in one process (``--batch-seeds K``).

Each seed is its own run exactly as ``trainer.train`` makes it: its own run directory,
network, Adam state, minibatch order, envs and episode boundaries, teacher and ledger, its
checkpoints, resume and final test. The seeds' training loops (``trainer.training``, a
generator of requests) advance in turn, each to its next action request; whenever every
unfinished seed waits, their requests are answered together, a step's actions with one
stacked forward (``algos/stacked.py``). Everything else runs one seed at a time, as alone:
PPO's minibatch steps (``ppo.plain_step``), IHAC's eq.-1 updates, the aux phase, evaluations
and checkpoints.

Each run's ``train_time_s`` is its share of the process's time: its own work plus an equal
part of each stacked forward it took part in, so the runs' times add up to the batch's.
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from . import rundir
from .algos.ppo import UpdateRequest, plain_step
from .algos.stacked import StackedActor, stackable
from .config import TrainConfig
from .envs import get_task
from .envs.encoders import make_encoder
from .errors import UserError
from .runstate import obs_shape
from .trainer import _progress_bar, training


class _ShareClock:
    """A run's time: the wall time while its loop runs, plus the shares added to it."""

    def __init__(self) -> None:
        self.total, self.since = 0.0, None

    def __call__(self) -> float:
        return self.total + (time.perf_counter() - self.since if self.since is not None else 0.0)

    def run(self) -> None:
        self.since = time.perf_counter()

    def pause(self) -> None:
        self.total, self.since = self(), None


def check_one_setting(cfgs: list[TrainConfig]) -> None:
    """The runs of a batch must differ in their seed alone (one network shape, one method)."""
    first = dataclasses.replace(cfgs[0], seed=0)
    for cfg in cfgs[1:]:
        if dataclasses.replace(cfg, seed=0) != first:
            differ = [f.name for f in dataclasses.fields(cfg) if f.name != "seed"
                      and getattr(cfg, f.name) != getattr(cfgs[0], f.name)]
            raise UserError(f"--batch-seeds trains seeds of one setting together, but these runs also differ in "
                            f"{', '.join(differ)}; batch only runs whose configs differ in the seed")
    if len({cfg.seed for cfg in cfgs}) < len(cfgs):
        raise UserError("--batch-seeds: two runs of the batch have the same seed")
    if cfgs[0].torch_threads != 1:
        # At more threads the batched products' rounding depends on how many seeds they hold.
        raise UserError(f"--batch-seeds trains on one thread per batch (torch_threads = {cfgs[0].torch_threads}); "
                        "leave torch_threads at 1, or train these seeds alone")


class BatchFailure(Exception):
    """Some seeds of a batch failed; the others trained to their end."""

    def __init__(self, failures: dict[int, Exception], results: list[dict[str, Any] | None]):
        self.failures, self.results = failures, results
        super().__init__("; ".join(f"{exc.__class__.__name__}: {exc}" for exc in failures.values()))


def train_together(jobs: list[tuple[TrainConfig, Path, bool]], progress: bool = True) -> list[dict[str, Any]]:
    """Train (or resume: the job's flag) each (config, run directory) job, the seeds of one
    setting, together; returns their result.json contents in order. A seed that fails stops
    alone (its last checkpoint stays, to resume); the others go on, then ``BatchFailure``
    names what failed."""
    check_one_setting([cfg for cfg, _, _ in jobs])
    check_batchable(jobs[0][0])
    for _, run_dir, resume in jobs:
        if resume and rundir.computation(run_dir) != rundir.STACKED:
            raise UserError(f"{run_dir} began alone, with its network's own products; resume it alone ('ihac train "
                            f"--resume {run_dir}', or the sweep without --batch-seeds): in a batch it would round "
                            "differently from how it began")
    actor, clocks = StackedActor(), [_ShareClock() for _ in jobs]
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    failures: dict[int, Exception] = {}
    with ExitStack() as stack:
        for _, run_dir, _ in jobs:
            stack.enter_context(rundir.exclusive(run_dir))
            rundir.set_computation(run_dir, rundir.STACKED)  # how it goes on when resumed alone
        bar = stack.enter_context(_progress_bar(progress))
        loops = [training(cfg, Path(run_dir), resume, bar, clock)
                 for (cfg, run_dir, resume), clock in zip(jobs, clocks, strict=True)]
        try:
            waiting = {}
            for i in range(len(loops)):
                request = _advance(loops, clocks, results, failures, i, None)
                if request is not None:
                    waiting[i] = request
            while waiting:
                order = sorted(waiting)
                answers = _answer([waiting[i] for i in order], actor, [clocks[i] for i in order])
                for i, answer in zip(order, answers, strict=True):
                    request = _advance(loops, clocks, results, failures, i, answer)
                    if request is None:
                        del waiting[i]
                    else:
                        waiting[i] = request
        finally:
            for loop in loops:
                loop.close()
    if failures:
        raise BatchFailure(failures, results)
    return results


def _answer(requests: list, actor: StackedActor, clocks: list[_ShareClock]) -> list[Any]:
    """The waiting seeds' action requests answered with one stacked forward; each seed is
    charged an equal share of it."""
    start = time.perf_counter()
    answers = actor.act(requests)
    share = (time.perf_counter() - start) / len(requests)
    for clock in clocks:
        clock.total += share
    return answers


def _advance(loops: list, clocks: list[_ShareClock], results: list, failures: dict[int, Exception], i: int,
             answer: Any) -> Any:
    """Run seed i's loop to its next action request (None once it has finished or failed),
    answering its PPO minibatch steps on the way."""
    clocks[i].run()
    try:
        request = loops[i].send(answer) if answer is not None else next(loops[i])
        while isinstance(request, UpdateRequest):
            request = loops[i].send(plain_step(request))
        return request
    except StopIteration as done:
        results[i] = done.value
        return None
    except Exception as exc:  # this seed's run stops here; its batch-mates go on
        failures[i] = exc
        return None
    finally:
        clocks[i].pause()


def check_batchable(cfg: TrainConfig) -> None:
    """A setting that cannot train batched is refused before any run starts."""
    check_one_setting([cfg])
    task = get_task(cfg.env).configured(cfg.reward, cfg.encoder)
    if not stackable(make_encoder(cfg.encoder, obs_shape(task))):
        raise UserError(f"--batch-seeds cannot stack {cfg.env}'s network: its encoder ({cfg.encoder}) has weights of "
                        "its own; train these seeds one per process (leave out --batch-seeds)")
