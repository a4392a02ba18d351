"""The training loop: rollouts, updates, evaluation, logging, checkpoints and resume.

Checkpoints hold everything that determines the rest of a run (weights, optimizer, random
generators, the pickled envs mid-episode, unfinished episode stats), so a resumed run
produces exactly the rows the uninterrupted run would have produced.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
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
from .algos.ihac import distill_coef, sampling_lambda, update_il
from .algos.networks import ActorCritic
from .algos.ppo import PPO, RolloutState
from .algos.teacher import Teacher
from .config import TrainConfig
from .envs import Task, get_task
from .errors import EnvFailure, UserError, env_calls
from .evaluate import HELD_OUT_RANGE, evaluate_policy, final_seeds, periodic_seeds
from .llm.cache import default_cache_dir
from .llm.gateway import Gateway, LLMSettings
from .llm.ledger import COLUMNS as LEDGER_COLUMNS
from .llm.ledger import Ledger, LedgerRow

METRIC_COLUMNS = [
    "iteration", "phase", "env_steps", "episodes", "iter_episodes", "mean_return", "success_rate",
    "mean_length", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "distill_loss",
    "il_policy_kl", "il_td_loss", "refit_value_loss", "anchor_kl", "aux_value_loss", "aux_kl", "lambda", "distill_coef",
    *(f"llm_{c}" for c in LEDGER_COLUMNS), "steps_per_second", "time_s",
]
EVAL_COLUMNS = ["iteration", "env_steps", "episodes", "avg_steps", "std_steps", "avg_steps_success", "avg_return",
                "std_return", "success_rate", "success_se"]
#: Columns that depend on the machine's speed, not on the seed.
TIMING_COLUMNS = ("steps_per_second", "time_s", "llm_seconds")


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
class Progressive:
    iteration: int = 0
    env_steps: int = 0
    episodes: int = 0
    elapsed: float = 0.0
    best: dict[str, Any] | None = None
    last_eval: dict[str, Any] | None = None
    ledger: dict[str, Any] | None = None  # the LLM ledger's totals so far
    noise_met: dict[str, bool] | None = None  # systematic noise: prompts met -> top option changed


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
    gateway = Gateway(llm_settings(cfg))
    return Teacher(task, gateway, prompt_task=cfg.switches.prompt, smoothing=cfg.teacher_smoothing,
                   noise=cfg.teacher_noise, noise_kind=cfg.teacher_noise_kind, seed=cfg.seed)

def _better(new: dict[str, float], old: dict[str, Any] | None) -> bool:
    if old is None:
        return True
    return (new["success_rate"], new["avg_return"]) > (old["success_rate"], old["avg_return"])



@contextmanager
def _resumable(run_dir: Path) -> Iterator[None]:
    """An env that fails mid-run ends it as one line that says how to go on: everything up
    to the last checkpoint is on disk, and --resume recomputes the rest identically."""
    try:
        yield
    except EnvFailure as exc:
        raise EnvFailure(f"{exc}; the run directory is intact: continue with 'ihac train --resume {run_dir}'") from exc


def train(cfg: TrainConfig, run_dir: Path, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run (or continue) training in ``run_dir``; returns the contents of result.json."""
    task = get_task(cfg.env).configured(cfg.reward, cfg.encoder)
    eval_columns = [*EVAL_COLUMNS, *task.outcomes]
    torch.set_num_threads(cfg.torch_threads)
    # Adam's moments of weights whose inputs stay zero (unseen map cells) decay into float
    # denormals, which x86 computes ~10x slower (fused Adam took 7 ms a step on TwoDoorKey).
    # Flushing them changes no metric (tested bit for bit): they are far below a weight's ULP.
    torch.set_flush_denormal(True)
    run_dir = Path(run_dir)
    probe = task.make_env()
    obs_shape, max_steps = probe.observation_space.shape, task.max_steps
    probe.close()
    algo = PPO(cfg, obs_shape, task.n_actions, max_steps)
    teacher = make_teacher(cfg, task)
    prog = Progressive()
    metrics: list[dict[str, Any]] = []
    evals: list[dict[str, Any]] = []

    ckpt_path = run_dir / rundir.LATEST
    if resume:
        rundir.remove_stale_temps(run_dir)  # a SIGKILL mid-write leaves its temp file behind
    if resume and ckpt_path.exists():
        try:
            ckpt = torch.load(ckpt_path, weights_only=False)
        except Exception as exc:  # a torn file cannot happen (atomic), a foreign one can
            raise UserError(f"checkpoint {ckpt_path} cannot be read ({exc.__class__.__name__}); "
                            "the run cannot be resumed") from None
        algo.load_state_dict(ckpt["algo"])
        envs = make_vector_env(task, cfg.num_envs, ckpt["envs"])
        state = ckpt["rollout"]
        prog = Progressive(**ckpt["progress"])
        if teacher is not None and prog.ledger:
            teacher.gateway.ledger.total = LedgerRow(**{k: prog.ledger[k] for k in LedgerRow.__dataclass_fields__})
        if teacher is not None and teacher.noise_met is not None:
            # A checkpoint of an older ihac kept no count: report none rather than a partial one.
            teacher.noise_met = dict(prog.noise_met) if prog.noise_met is not None else None
        # Rows written after the checkpoint are recomputed identically; drop them.
        metrics = [r for r in rundir.read_csv(run_dir / rundir.METRICS) if int(r["iteration"]) <= prog.iteration]
        evals = [r for r in rundir.read_csv(run_dir / rundir.EVAL) if int(r["iteration"]) <= prog.iteration]
    else:
        envs = make_vector_env(task, cfg.num_envs)
        with _resumable(run_dir), env_calls():
            obs, _ = envs.reset(seed=env_seeds(cfg.seed, cfg.num_envs, (cfg.eval_seed, cfg.eval_seed + HELD_OUT_RANGE)))
        state = RolloutState(obs=obs, ep_return=np.zeros(cfg.num_envs, np.float32),
                             ep_length=np.zeros(cfg.num_envs, np.int64))

    def save() -> None:
        if teacher is not None and teacher.noise_met is not None:
            prog.noise_met = dict(teacher.noise_met)
        # CSVs first, then the checkpoint: on resume, rows beyond it are simply dropped.
        rundir.atomic_write_csv(run_dir / rundir.METRICS, metrics, METRIC_COLUMNS)
        rundir.atomic_write_csv(run_dir / rundir.EVAL, evals, eval_columns)
        rundir.atomic_torch_save(run_dir / rundir.LATEST_WEIGHTS, {"net": algo.net.state_dict(),
                                                                   "iteration": prog.iteration})
        rundir.atomic_torch_save(ckpt_path, {
            "algo": algo.state_dict(), "envs": envs.envs, "rollout": state, "progress": prog.__dict__,
        })

    scalars = None
    if cfg.tensorboard:
        from .tensorboard import Scalars

        scalars = Scalars(run_dir, resume_step=prog.env_steps + 1 if resume and prog.env_steps else None)
    bar = _progress_bar(progress)
    task_id = bar.add_task(f"{cfg.env} {cfg.method} seed {cfg.seed}", total=cfg.iterations, completed=prog.iteration,
                           status="")
    with bar, _resumable(run_dir):
        n_il = cfg.il_iterations()
        while prog.iteration < cfg.iterations:
            start = time.perf_counter()
            it = prog.iteration
            phase = "il" if it < n_il else "rl"
            lam, ks = sampling_lambda(cfg, it), distill_coef(cfg, it)
            # IHAC's phase II asks the teacher nothing at all; the baselines ask throughout.
            guide = teacher if teacher is not None and (phase == "il" or cfg.switches.il == "off") else None
            stats = algo.collect(envs, state, guide, lam)
            if phase == "il":
                losses = update_il(cfg, algo.net, algo.optimizer, algo.buffer, algo.shuffler,
                                   train_value=cfg.switches.il == "policy+value")
                if it == n_il - 1:  # the last phase-I iteration: prepare the hand-over (opt-in)
                    if cfg.critic_refit_epochs:
                        losses.update(algo.refit_critic(state.obs, cfg.critic_refit_epochs))
                    if cfg.anchor_kl_coef:
                        algo.freeze_anchor()
            else:
                since = it - n_il  # phase-II iterations before this one (n_il = 0 without phase I)
                anchor = cfg.anchor_kl_coef * max(0.0, 1 - since / cfg.anchor_kl_iterations) if cfg.anchor_kl_coef else 0.0
                losses = algo.update(ks, critic_only=bool(n_il) and since < cfg.critic_warmup, anchor_coef=anchor)
                if cfg.aux_every:
                    losses.update(algo.auxiliary())
            led = teacher.gateway.ledger.close_iteration() if teacher is not None else Ledger().totals()
            if teacher is not None:
                prog.ledger = teacher.gateway.ledger.totals()
            dt = time.perf_counter() - start
            prog.iteration += 1
            prog.env_steps += stats.steps
            summary = stats.summary()
            prog.episodes += summary["episodes"]
            prog.elapsed += dt
            metrics.append({
                "iteration": prog.iteration, "phase": phase, "env_steps": prog.env_steps, "episodes": prog.episodes,
                "iter_episodes": summary["episodes"], "mean_return": summary["mean_return"],
                "success_rate": summary["success_rate"], "mean_length": summary["mean_length"], **losses,
                "lambda": lam, "distill_coef": ks, **{f"llm_{k}": v for k, v in led.items()},
                "steps_per_second": stats.steps / dt, "time_s": prog.elapsed,
            })
            if scalars is not None:
                scalars.iteration(metrics[-1])
            last = prog.iteration == cfg.iterations
            evaluated = prog.iteration % cfg.eval_every == 0 or last
            if evaluated:
                ev = evaluate_policy(task, algo.net, periodic_seeds(cfg.eval_seed, cfg.seed, prog.iteration, cfg.eval_episodes),
                                     cfg.eval_deterministic, sample_seed=cfg.seed * 100_003 + prog.iteration)
                prog.last_eval = {"iteration": prog.iteration, "env_steps": prog.env_steps, "episodes": prog.episodes, **ev}
                evals.append(prog.last_eval)
                if scalars is not None:
                    scalars.evaluation(prog.last_eval)
                if _better(ev, prog.best):
                    prog.best = {"iteration": prog.iteration, "env_steps": prog.env_steps, **ev}
                    rundir.atomic_torch_save(run_dir / rundir.BEST, {"net": algo.net.state_dict(), "iteration": prog.iteration})
            if evaluated or prog.iteration % cfg.checkpoint_every == 0:
                save()
            guided = f"{phase} λ {lam:.2f}  tokens {led['billed_tokens']:,}  " if teacher is not None else ""
            bar.update(task_id, completed=prog.iteration, status=(
                f"{guided}success {summary['success_rate']:.2f}  len {summary['mean_length']:.0f}  "
                f"{stats.steps / dt:,.0f} steps/s"))
    envs.close()
    if scalars is not None:
        scalars.close()
    with _resumable(run_dir):
        final_test, best_test = final_tests(cfg, task, algo.net, obs_shape, run_dir, prog)
    # With noise, or for a real model in a teacher-quality study (its ε = 0 point is not 1);
    # the noiseless oracle is the expert.
    measure = cfg.teacher_noise or (cfg.teacher_noise_kind == "systematic" and cfg.llm_backend != "oracle")
    agreement = None
    if teacher is not None and measure:
        try:
            agreement = teacher_agreement(cfg, task)
        except UserError as exc:  # e.g. an answer set lacking a prompt of the expert's path: the run stands
            Console(stderr=True).print(f"warning: teacher agreement not measured: {exc}")

    result = {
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
        "switch": _switch_summary(metrics, n_il),
        # The teacher-noise studies: how often the noisy teacher's top option was the expert's.
        "teacher_agreement": agreement,
        # Systematic noise: of the distinct prompts the run's teacher met, on how many the noise
        # changed its top option (for the oracle: made it wrong).
        "noise_prompts": _noise_prompts(teacher),
        "train_time_s": prog.elapsed,
        "variant": cfg.variant or None,
        "phase_switch_iteration": n_il if n_il else None,
        "teacher": teacher.gateway.name if teacher is not None else None,
        "llm": prog.ledger or Ledger().totals(),
        "train_steps_per_second": prog.env_steps / prog.elapsed if prog.elapsed else None,
    }
    rundir.atomic_write_json(run_dir / rundir.RESULT, result)
    return result


def final_tests(cfg: TrainConfig, task: Task, net: ActorCritic, obs_shape: tuple[int, ...], run_dir: Path,
                prog: Progressive) -> tuple[dict[str, Any], dict[str, Any]]:
    """The last and the best checkpoint on the fixed final test set (``final_eval_episodes``
    layouts, the same for every run with this eval_seed)."""
    seeds = final_seeds(cfg.eval_seed, cfg.final_eval_episodes)
    sample_seed = cfg.seed * 100_003 + 99_991
    final = {"checkpoint": "latest", "iteration": prog.iteration, "env_steps": prog.env_steps,
             **evaluate_policy(task, net, seeds, cfg.eval_deterministic, sample_seed)}
    final["test_episodes"] = len(seeds)
    best_iter = (prog.best or {}).get("iteration")
    if best_iter is None or best_iter == prog.iteration or not (run_dir / rundir.BEST).exists():
        return final, {**final, "checkpoint": "best"}
    best_net = ActorCritic(obs_shape, task.n_actions, cfg.hidden, cfg.encoder, critic=cfg.switches.critic)
    best_net.load_state_dict(torch.load(run_dir / rundir.BEST, weights_only=True)["net"])
    best = {"checkpoint": "best", "iteration": best_iter, "env_steps": prog.best["env_steps"],
            **evaluate_policy(task, best_net, seeds, cfg.eval_deterministic, sample_seed), "test_episodes": len(seeds)}
    return final, best


#: Windows of iterations around IHAC's switch summarised in result.json: (name, first, last)
#: relative to the first phase-II iteration (0).
SWITCH_WINDOWS = (("il_last50", -50, 0), ("rl_first50", 0, 50), ("rl_51_500", 50, 500))


def _noise_prompts(teacher: Teacher | None) -> dict[str, int] | None:
    met = teacher.noise_met if teacher is not None else None
    return None if met is None else {"met": len(met), "flipped": sum(met.values())}


def teacher_agreement(cfg: TrainConfig, task: Task, episodes: int = 20) -> dict[str, Any]:
    """The run's noisy teacher against the expert on expert-driven episodes (a gateway of its
    own, so the run's ledger is untouched; its answers come from the prompt cache)."""
    from .llm.agreement import agreement

    stats = agreement(Gateway(llm_settings(cfg)), task, episodes, cfg.eval_seed, template=cfg.switches.prompt,
                      noise=(cfg.teacher_noise, cfg.teacher_noise_kind, cfg.seed))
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
