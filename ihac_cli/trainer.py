"""The training loop, top to bottom: each iteration the method collects a rollout and learns
from it; periodic evaluations, logging and checkpoints; the final tests and result.json.

What a method does lives in ``methods/``, the evaluation protocol in ``evaluate.py``, the run's
state and how it saves and resumes in ``runstate.py``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from . import rundir
from .algos.ppo import Rollout, run_plain
from .algos.stacked import run_stacked
from .algos.teacher import Teacher
from .config import AUX_PHASE, TrainConfig
from .envs import Task, get_task
from .errors import EnvFailure, UserError, env_calls
from .evaluate import final_tests, is_better, periodic_evaluation
from .llm.backends import ORACLE
from .llm.cache import default_cache_dir
from .llm.gateway import LLMSettings
from .llm.ledger import COLUMNS as LEDGER_COLUMNS
from .llm.ledger import Ledger
from .llm.sources import make_source
from .runstate import RunProgress, RunState

METRIC_COLUMNS = [
    "iteration", "phase", "env_steps", "episodes", "iter_episodes", "mean_return", "success_rate",
    "mean_length", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "distill_loss",
    "il_policy_kl", "il_td_loss", "refit_value_loss", "anchor_kl", "aux_value_loss", "aux_head_loss", "aux_kl", "lambda", "distill_coef",
    *(f"llm_{c}" for c in LEDGER_COLUMNS), "steps_per_second", "time_s",
]
EVAL_COLUMNS = ["iteration", "env_steps", "episodes", "avg_steps", "std_steps", "avg_steps_success", "avg_return",
                "std_return", "success_rate", "success_se"]
#: Columns that depend on the machine's speed, not on the seed.
TIMING_COLUMNS = ("steps_per_second", "time_s", "llm_seconds")


def llm_settings(cfg: TrainConfig) -> LLMSettings:
    cache = str(default_cache_dir()) if cfg.llm_cache == "default" else (cfg.llm_cache or None)
    return LLMSettings(backend=cfg.llm_backend, mode=cfg.resolved_llm_mode, model=cfg.llm_model or None,
                       base_url=cfg.llm_base_url or None, samples=cfg.llm_samples, temperature=cfg.llm_temperature,
                       max_tokens=cfg.llm_max_tokens, seed=cfg.seed, cache_dir=cache, timeout=cfg.llm_timeout,
                       max_retries=cfg.llm_max_retries, on_miss=cfg.llm_on_miss,
                       allow_insecure=cfg.llm_allow_insecure).validate()


def make_teacher(cfg: TrainConfig, task: Task) -> Teacher | None:
    if not cfg.switches.llm:
        return None
    return Teacher(task, make_source(llm_settings(cfg)), prompt_task=cfg.switches.prompt, smoothing=cfg.teacher_smoothing,
                   noise=cfg.teacher_noise, noise_kind=cfg.teacher_noise_kind, seed=cfg.seed,
                   offering=cfg.options_offered)

@contextmanager
def _resumable(run_dir: Path) -> Iterator[None]:
    """An env that fails mid-run ends it as one line that says how to go on: everything up
    to the last checkpoint is on disk, and --resume recomputes the rest identically."""
    try:
        yield
    except EnvFailure as exc:
        raise EnvFailure(f"{exc}; the run directory is intact: continue with 'ihac train --resume {run_dir}'") from exc


def train(cfg: TrainConfig, run_dir: Path, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run (or continue) training in ``run_dir``, as its only writer; returns result.json's
    contents. A run begun in a batch (``--batch-seeds``) goes on with the batched computations,
    so that its resume is exact."""
    drive = run_stacked if resume and rundir.computation(run_dir) == rundir.STACKED else run_plain
    with rundir.exclusive(run_dir), _progress_bar(progress) as bar:
        return drive(training(cfg, Path(run_dir), resume, bar))


def training(cfg: TrainConfig, run_dir: Path, resume: bool, bar: Progress,
             clock: Callable[[], float] = time.perf_counter) -> Rollout:
    """The whole run as a generator of its rollouts' action requests (``PPO.rollout``) and its
    PPO minibatch steps (``PPO.update_steps``), returning result.json's contents: ``train``
    answers them with the run's own network, ``batch.train_together`` several runs' action
    requests together (their steps one run at a time). The caller holds the run
    directory (``rundir.exclusive``). ``clock`` times the run's iterations: a batch's gives
    each run its own share of the process's time."""
    task = get_task(cfg.env).configured(cfg.reward, cfg.encoder)
    method, eval_columns = cfg.method_plugin, [*EVAL_COLUMNS, *task.outcomes]
    torch.set_num_threads(cfg.torch_threads)
    # Adam's moments of weights whose inputs stay zero (unseen map cells) decay into float
    # denormals, which x86 computes ~10x slower (fused Adam took 7 ms a step on TwoDoorKey).
    # Flushing them changes no metric (tested bit for bit): they are far below a weight's ULP.
    torch.set_flush_denormal(True)
    if resume:
        rundir.check_inputs(run_dir, cfg)  # its answer set or prompt template changed since it began: refused
    with _resumable(run_dir), env_calls():
        run = (RunState.restore if resume else RunState.start)(cfg, task, Path(run_dir), lambda: make_teacher(cfg, task))
    prog, teacher = run.progress, run.teacher
    scalars = _scalars(cfg, run_dir, prog, resume)
    bar_task = bar.add_task(f"{cfg.env} {cfg.method} seed {cfg.seed}", total=cfg.iterations, completed=prog.iteration,
                            status="")
    with _resumable(run_dir):
        while prog.iteration < cfg.iterations:
            start, it = clock(), prog.iteration
            phase, lam, ks = method.phase(cfg, it), method.sampling_lambda(cfg, it), method.distill_coef(cfg, it)
            stats = yield from method.collect(run.algo, run.envs, run.rollout, teacher, cfg, it, prog.memory)
            losses = yield from method.update(run.algo, run.rollout, cfg, it, prog.memory)
            if not all(bool(torch.isfinite(p).all()) for p in run.algo.net.parameters()):
                raise UserError(f"training diverged in iteration {it + 1}: the network's weights became NaN or "
                                f"infinite; {run_dir} keeps the iterations saved before it, but resuming would "
                                "diverge again: start a new run with a smaller learning_rate (now "
                                f"{cfg.learning_rate:g}) or smaller loss coefficients")
            led = teacher.source.ledger.close_iteration() if teacher is not None else Ledger().totals()
            if teacher is not None:
                prog.ledger = teacher.source.ledger.totals()
            dt = clock() - start
            summary = stats.summary()
            prog.iteration, prog.env_steps = prog.iteration + 1, prog.env_steps + stats.steps
            prog.episodes, prog.elapsed = prog.episodes + summary["episodes"], prog.elapsed + dt
            run.metrics.append({
                "iteration": prog.iteration, "phase": phase, "env_steps": prog.env_steps, "episodes": prog.episodes,
                "iter_episodes": summary["episodes"], "mean_return": summary["mean_return"],
                "success_rate": summary["success_rate"], "mean_length": summary["mean_length"], **losses,
                "lambda": lam, "distill_coef": ks, **{f"llm_{k}": v for k, v in led.items()},
                "steps_per_second": stats.steps / dt, "time_s": prog.elapsed,
            })
            if scalars is not None:
                scalars.iteration(run.metrics[-1])
            evaluated = prog.iteration % cfg.eval_every == 0 or prog.iteration == cfg.iterations
            if evaluated:
                ev = periodic_evaluation(cfg, task, run.algo.net, prog.iteration)
                prog.last_eval = {"iteration": prog.iteration, "env_steps": prog.env_steps, "episodes": prog.episodes, **ev}
                run.evals.append(prog.last_eval)
                if scalars is not None:
                    scalars.evaluation(prog.last_eval)
                if is_better(ev, prog.best):
                    prog.best = {"iteration": prog.iteration, "env_steps": prog.env_steps, **ev}
                    run.save_best()
                method.after_evaluation(cfg, prog.last_eval, prog.memory)
            if evaluated or prog.iteration % cfg.checkpoint_every == 0:
                run.save([*METRIC_COLUMNS, *method.metric_columns], eval_columns)
            guided = f"{method.status(cfg, it, prog.memory)}  tokens {led['billed_tokens']:,}  " if teacher else ""
            bar.update(bar_task, completed=prog.iteration, status=(
                f"{guided}success {summary['success_rate']:.2f}  len {summary['mean_length']:.0f}  "
                f"{stats.steps / dt:,.0f} steps/s"))
    run.envs.close()
    if scalars is not None:
        scalars.close()
    with _resumable(run_dir):
        final_test, best_test = final_tests(cfg, task, run.algo.net, Path(run_dir) / rundir.BEST, prog.iteration,
                                            prog.env_steps, prog.best)
    result = _result(cfg, method, run, final_test, best_test, teacher_agreement_if_noisy(cfg, task, teacher))
    rundir.atomic_write_json(Path(run_dir) / rundir.RESULT, result)
    return result


def _scalars(cfg: TrainConfig, run_dir: Path, prog: RunProgress, resume: bool) -> Any:
    if not cfg.tensorboard:
        return None
    from .tensorboard import Scalars

    return Scalars(run_dir, resume_step=prog.env_steps + 1 if resume and prog.env_steps else None)


def teacher_agreement_if_noisy(cfg: TrainConfig, task: Task, teacher: Teacher | None) -> dict[str, Any] | None:
    """With noise, or for a real model in a teacher-quality study (its ε = 0 point is not 1):
    the noiseless oracle is the expert and needs no measuring."""
    measure = cfg.teacher_noise or (cfg.teacher_noise_kind == "systematic" and cfg.llm_backend != ORACLE)
    if teacher is None or not measure:
        return None
    try:
        return teacher_agreement(cfg, task)
    except UserError as exc:  # e.g. an answer set lacking a prompt of the expert's path: the run stands
        Console(stderr=True).print(f"warning: teacher agreement not measured: {exc}")
        return None


def _result(cfg: TrainConfig, method: Any, run: RunState, final_test: dict[str, Any], best_test: dict[str, Any],
            agreement: dict[str, Any] | None) -> dict[str, Any]:
    prog, teacher, n_il = run.progress, run.teacher, method.il_iterations(cfg)
    return {
        "status": "finished",
        "env": cfg.env,
        "method": cfg.method,
        "seed": cfg.seed,
        "iterations": prog.iteration,
        "env_steps": prog.env_steps,
        "episodes": prog.episodes,
        "final_eval": prog.last_eval,
        "best_eval": prog.best,
        # The last and the best checkpoint on the fixed final test set (the report's "final").
        "final_test": final_test,
        "best_test": best_test,
        "switch": _switch_summary(run.metrics, n_il),
        # The teacher-noise studies: how often the noisy teacher's top option was the expert's.
        "teacher_agreement": agreement,
        # Systematic noise: of the distinct prompts the run's teacher met, on how many the noise
        # changed its top option (for the oracle: made it wrong).
        "noise_prompts": _noise_prompts(teacher),
        "train_time_s": prog.elapsed,
        "variant": cfg.variant or None,
        "phase_switch_iteration": n_il if n_il else None,
        "aux_phase": AUX_PHASE if cfg.aux_every else None,  # older aux records lack it (results.collect)
        "teacher": teacher.source.name if teacher is not None else None,
        "llm": prog.ledger or Ledger().totals(),
        "llm_on_miss": cfg.llm_on_miss if cfg.llm_backend.startswith("answers:") else None,  # llm.misses: uniform
        "train_steps_per_second": prog.env_steps / prog.elapsed if prog.elapsed else None,
        **({"method_state": prog.memory} if prog.memory else {}),
    }


#: Windows of iterations around IHAC's switch summarised in result.json: (name, first, last)
#: relative to the first phase-II iteration (0).
SWITCH_WINDOWS = (("il_last50", -50, 0), ("rl_first50", 0, 50), ("rl_51_500", 50, 500))


def _noise_prompts(teacher: Teacher | None) -> dict[str, int] | None:
    met = teacher.noise_met if teacher is not None else None
    return None if met is None else {"met": len(met), "flipped": sum(met.values())}


def teacher_agreement(cfg: TrainConfig, task: Task, episodes: int = 20) -> dict[str, Any]:
    """The run's noisy teacher against the expert on expert-driven episodes (a teacher of its
    own, so the run's ledger is untouched; its answers come from the prompt cache)."""
    from .agreement import agreement

    stats = agreement(make_source(llm_settings(cfg)), task, episodes, cfg.eval_seed, template=cfg.switches.prompt,
                      noise=(cfg.teacher_noise, cfg.teacher_noise_kind, cfg.seed), offering=cfg.options_offered)
    return {**{k: stats[k] for k in ("agreement_steps", "agreement_distinct", "expert_probability", "distinct_prompts")},
            "agreement_episodes": stats["episodes"]}


def _switch_summary(metrics: list[dict[str, Any]], n_il: int) -> dict[str, Any] | None:
    """IHAC's hand-over from phase I to phase II: the last phase-I and first phase-II rows'
    policy entropy, training success and (phase II) value loss, and means over windows around
    the switch of training success, value loss, clip fraction and entropy."""
    if not n_il or len(metrics) <= n_il:
        return None

    def num(row: dict[str, Any], key: str) -> float | None:
        value = row.get(key)  # rows read back on resume are strings
        return None if value in (None, "") else float(value)

    last_il, first_rl = metrics[n_il - 1], metrics[n_il]
    summary: dict[str, Any] = {
        "iteration": n_il, "entropy_end_il": num(last_il, "entropy"), "entropy_start_rl": num(first_rl, "entropy"),
        "train_success_end_il": num(last_il, "success_rate"), "train_success_start_rl": num(first_rl, "success_rate"),
        "value_loss_start_rl": num(first_rl, "value_loss")}
    for name, lo, hi in SWITCH_WINDOWS:
        rows = metrics[max(0, n_il + lo): n_il + hi]
        window = {}
        for key in ("success_rate", "value_loss", "clip_fraction", "entropy"):
            values = [v for v in (num(r, key) for r in rows) if v is not None and v == v]
            window[key] = float(np.mean(values)) if values else None
        summary[name] = window
    return summary


def _progress_bar(enabled: bool) -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(), TimeRemainingColumn(),
        console=Console(stderr=True), disable=not enabled, transient=False,
    )
