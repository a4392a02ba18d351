"""A run's state between iterations, and how it saves and restores itself.

The checkpoint (``checkpoints/latest.pt``) holds everything that determines the rest of a run:
weights, optimizer, random generators, the pickled envs mid-episode, unfinished episode
stats, the progress counters and the method's own memory, so a resumed run produces exactly
the rows the uninterrupted run would have produced.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from . import rundir
from .algos.ppo import PPO, RolloutState
from .algos.teacher import Teacher
from .config import TrainConfig
from .envs import Task
from .errors import UserError, env_calls
from .evaluate import HELD_OUT_RANGE
from .llm.ledger import LedgerRow

TeacherFactory = Callable[[], "Teacher | None"]


def env_seeds(seed: int, n: int, held_out: tuple[int, int] | None = None) -> list[int]:
    """Distinct, reproducible per-env seeds (seed 0 is a seed like any other), none inside the
    ``held_out`` range [lo, hi) of evaluation layouts."""
    out = []
    for child in np.random.SeedSequence(seed).spawn(n):
        value = int(child.generate_state(1)[0])
        while held_out and held_out[0] <= value < held_out[1]:
            value = int(child.spawn(1)[0].generate_state(1)[0])
        out.append(value)
    return out


def make_vector_env(task: Task, n: int, envs: list | None = None) -> SyncVectorEnv:
    fns = [task.make_env] * n if envs is None else [lambda e=e: e for e in envs]
    # SAME_STEP: an ended env is reset inside step() and its final obs is in the info, which
    # is what bootstrapping on truncation needs.
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)


@dataclass
class RunProgress:
    """The counters and records of a run so far (saved in the checkpoint as a plain dict)."""

    iteration: int = 0
    env_steps: int = 0
    episodes: int = 0
    elapsed: float = 0.0
    best: dict[str, Any] | None = None
    last_eval: dict[str, Any] | None = None
    ledger: dict[str, Any] | None = None  # the LLM ledger's totals so far
    noise_met: dict[str, bool] | None = None  # systematic noise: prompts met -> top option changed
    memory: dict[str, Any] = field(default_factory=dict)  # the method's own state (a curriculum's)


@dataclass
class RunState:
    """Everything a run carries from one iteration to the next."""

    cfg: TrainConfig
    run_dir: Path
    algo: PPO
    envs: SyncVectorEnv
    rollout: RolloutState
    teacher: Teacher | None
    progress: RunProgress
    metrics: list[dict[str, Any]]
    evals: list[dict[str, Any]]

    @classmethod
    def start(cls, cfg: TrainConfig, task: Task, run_dir: Path, make_teacher: TeacherFactory,
              algo: PPO | None = None) -> RunState:
        # The network first (it seeds torch), then the teacher, then the envs: this order is
        # part of what a seed means, so records made before stay reproducible.
        algo = algo or PPO(cfg, obs_shape(task), task.n_actions, task.max_steps)
        teacher = make_teacher()
        envs = make_vector_env(task, cfg.num_envs)
        with env_calls():
            obs, _ = envs.reset(seed=env_seeds(cfg.seed, cfg.num_envs, (cfg.eval_seed, cfg.eval_seed + HELD_OUT_RANGE)))
        rollout = RolloutState(obs=obs, ep_return=np.zeros(cfg.num_envs, np.float32),
                               ep_length=np.zeros(cfg.num_envs, np.int64))
        return cls(cfg, Path(run_dir), algo, envs, rollout, teacher, RunProgress(), [], [])

    @classmethod
    def restore(cls, cfg: TrainConfig, task: Task, run_dir: Path, make_teacher: TeacherFactory) -> RunState:
        """The state of the last checkpoint (a fresh start where none was written yet)."""
        run_dir = Path(run_dir)
        algo = PPO(cfg, obs_shape(task), task.n_actions, task.max_steps)
        rundir.remove_stale_temps(run_dir)  # a SIGKILL mid-write leaves its temp file behind
        path = run_dir / rundir.LATEST
        if not path.exists():
            return cls.start(cfg, task, run_dir, make_teacher, algo)
        teacher = make_teacher()
        try:
            ckpt = torch.load(path, weights_only=False)
        except Exception as exc:  # a torn file cannot happen (atomic), a foreign one can
            raise UserError(f"checkpoint {path} cannot be read ({exc.__class__.__name__}); "
                            "the run cannot be resumed") from None
        algo.load_state_dict(ckpt["algo"])
        progress = RunProgress(**ckpt["progress"])
        if teacher is not None and progress.ledger:
            teacher.source.ledger.total = LedgerRow.from_dict(progress.ledger)  # an older checkpoint: no misses
        if teacher is not None and teacher.noise_met is not None:
            # A checkpoint of an older ihac kept no count: report none rather than a partial one.
            teacher.noise_met = dict(progress.noise_met) if progress.noise_met is not None else None
        metrics, evals = _verified_records(cfg, run_dir, progress)
        if progress.best is not None and (run_dir / rundir.BEST).exists():
            _check_best(run_dir / rundir.BEST)
        return cls(cfg, run_dir, algo, make_vector_env(task, cfg.num_envs, ckpt["envs"]), ckpt["rollout"], teacher,
                   progress, metrics, evals)

    def save(self, metric_columns: list[str], eval_columns: list[str]) -> None:
        """CSVs first, then the checkpoint: on resume, rows beyond it are simply dropped."""
        prog, teacher = self.progress, self.teacher
        if teacher is not None and teacher.noise_met is not None:
            prog.noise_met = dict(teacher.noise_met)
        rundir.atomic_write_csv(self.run_dir / rundir.METRICS, self.metrics, metric_columns)
        rundir.atomic_write_csv(self.run_dir / rundir.EVAL, self.evals, eval_columns)
        rundir.atomic_torch_save(self.run_dir / rundir.LATEST_WEIGHTS, {"net": self.algo.net.state_dict(),
                                                                        "iteration": prog.iteration})
        rundir.atomic_torch_save(self.run_dir / rundir.LATEST, {
            "algo": self.algo.state_dict(), "envs": self.envs.envs, "rollout": self.rollout,
            "progress": prog.__dict__,
        })

    def save_best(self) -> None:
        rundir.atomic_torch_save(self.run_dir / rundir.BEST, {"net": self.algo.net.state_dict(),
                                                              "iteration": self.progress.iteration})


def _rows_up_to(path: Path, iteration: int) -> list[dict[str, Any]]:
    """The rows of a record up to the checkpoint's iteration (rows written after it are
    recomputed identically); None where the file is damaged."""
    try:
        rows = rundir.read_csv(path)
        if any(None in row or None in row.values() for row in rows[:-1]):
            return None  # a row with too many or too few fields before the last
        # The last row may be one the kill cut short, if it came after the checkpoint.
        kept = [r for r in rows if r.get("iteration") not in (None, "") and int(r["iteration"]) <= iteration]
    except (ValueError, UnicodeDecodeError, csv.Error):
        return None
    if any(None in row.values() for row in kept):
        return None
    return kept


def _verified_records(cfg: TrainConfig, run_dir: Path, progress: RunProgress) -> tuple[list, list]:
    """metrics.csv and eval.csv as the checkpoint left them: one row per iteration up to it, one
    per evaluation, their last rows the checkpoint's counters. Anything else (a truncated or
    edited file) is refused: the rows it lost cannot be recomputed, so resuming it would be
    silently incomplete."""
    n = progress.iteration
    metrics = _rows_up_to(run_dir / rundir.METRICS, n)
    evals = _rows_up_to(run_dir / rundir.EVAL, n)
    wanted_evals = [i for i in range(1, n + 1) if i % cfg.eval_every == 0 or i == cfg.iterations]
    problem = None
    if metrics is None or [int(r["iteration"]) for r in metrics] != list(range(1, n + 1)):
        problem = (rundir.METRICS, f"{len(metrics or [])} readable rows up to iteration {n}, the checkpoint's")
    elif n and (int(metrics[-1]["env_steps"]) != progress.env_steps or int(metrics[-1]["episodes"]) != progress.episodes):
        problem = (rundir.METRICS, f"its row {n} does not hold the checkpoint's env steps and episodes")
    elif evals is None or [int(r["iteration"]) for r in evals] != wanted_evals:
        problem = (rundir.EVAL, f"{len(evals or [])} readable rows for the {len(wanted_evals)} evaluations up to "
                                f"iteration {n}")
    elif evals and progress.last_eval and (int(evals[-1]["env_steps"]) != progress.last_eval["env_steps"]
                                           or float(evals[-1]["success_rate"]) != progress.last_eval["success_rate"]):
        problem = (rundir.EVAL, "its last row is not the checkpoint's last evaluation")
    if problem:
        raise UserError(f"{run_dir / problem[0]} does not match the checkpoint ({problem[1]}): rows it lost cannot be "
                        "recomputed, so the run cannot be resumed exactly; restore the file from a copy or start "
                        "the run again")
    return metrics, evals


def _check_best(path: Path) -> None:
    """The best checkpoint must load now, not after the rest of the run has trained."""
    try:
        torch.load(path, weights_only=True)["net"]
    except Exception as exc:
        raise UserError(f"{path} is damaged ({exc.__class__.__name__}); restore it from a copy, or delete it to "
                        "resume without it (the final test then stands in for the best checkpoint's)") from None


def obs_shape(task: Task) -> tuple[int, ...]:
    probe = task.make_env()
    shape = probe.observation_space.shape
    probe.close()
    return shape
