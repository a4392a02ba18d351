"""Evaluation on held-out layouts: the one place the evaluation protocol lives.

The trainer's periodic evaluations, its best-checkpoint rule and its final tests, and
``ihac eval``, all call this module (``periodic_evaluation``, ``is_better``, ``final_tests``,
``load_policy``); a policy, or the expert driving the ActionNet, plays the episodes.

The evaluation protocol (docs/manual.md, "Evaluation protocol"): every held-out layout is a reset
seed ``eval_seed + k``. The first ``FINAL_RANGE`` of them are the fixed final test set
(``final_eval_episodes`` of them are played by every run at its end, for the last and the
best checkpoint, so methods are compared on the same layouts); the evaluations during
training draw ``eval_episodes`` layouts afresh from the rest, deterministically from the
(run seed, iteration), as the paper's "5 randomly generated testing seeds". No training
episode starts from a seed in this range (``runstate.env_seeds``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .envs import Task
from .errors import UserError, env_calls

if TYPE_CHECKING:
    from .algos.networks import ActorCritic
    from .config import TrainConfig

#: Seeds eval_seed + [0, FINAL_RANGE) hold the final test set; periodic evaluations draw from
#: eval_seed + [FINAL_RANGE, HELD_OUT_RANGE).
FINAL_RANGE = 100_000
HELD_OUT_RANGE = 1_000_000


def final_seeds(eval_seed: int, episodes: int) -> list[int]:
    """The fixed final test set: the same layouts for every run with this eval_seed."""
    if episodes > FINAL_RANGE:
        raise ValueError(f"at most {FINAL_RANGE} final evaluation episodes")
    return [eval_seed + k for k in range(episodes)]


def periodic_seeds(eval_seed: int, run_seed: int, iteration: int, episodes: int) -> list[int]:
    """Layouts for the evaluation after ``iteration``: drawn afresh every time, reproducibly."""
    rng = np.random.default_rng([run_seed, iteration, 0x1E7A])
    picks = rng.choice(HELD_OUT_RANGE - FINAL_RANGE, size=episodes, replace=False)
    return [eval_seed + FINAL_RANGE + int(k) for k in picks]


def summarize(lengths: Sequence[int], returns: Sequence[float], successes: Sequence[bool],
              outcomes: Sequence[dict[str, bool]] = (), names: Sequence[str] = ()) -> dict[str, float]:
    """Mean/std of episode length (failures count at their full length) and return, the
    success rate with its standard error, the mean length of the successful episodes, and the
    rate of each of the task's per-episode ``outcomes`` (``names``, e.g. Crafter's achievements)."""
    n = len(lengths)
    ok = [steps for steps, s in zip(lengths, successes) if s]
    rate = float(np.mean(successes))
    rates = {name: float(np.mean([bool(o.get(name, False)) for o in outcomes])) if outcomes else math.nan
             for name in names}
    return {
        "avg_steps": float(np.mean(lengths)),
        "std_steps": float(np.std(lengths)),
        "avg_steps_success": float(np.mean(ok)) if ok else math.nan,
        "avg_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "success_rate": rate,
        "success_se": math.sqrt(rate * (1 - rate) / n) if n else math.nan,
        **rates,
    }


def run_episodes(task: Task, choose: Callable[[np.ndarray], int], episodes: int = 0, seed: int = 0,
                 seeds: Sequence[int] | None = None) -> dict[str, float]:
    """Play one episode per seed (``seeds``, or ``seed, seed + 1, ...`` for ``episodes``) with a
    per-observation chooser (the expert, a teacher)."""
    seeds = list(seeds) if seeds is not None else [seed + k for k in range(episodes)]
    env = task.make_env()
    lengths, returns, successes, outcomes = [], [], [], []
    try:
        for s in seeds:
            with env_calls():
                obs, _ = env.reset(seed=s)
            total, steps, done, info = 0.0, 0, False, {}
            while not done:
                action = choose(obs)
                with env_calls():
                    obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
                steps += 1
                done = terminated or truncated
            lengths.append(steps)
            returns.append(total)
            successes.append(task.is_success(info))
            outcomes.append(info.get("outcomes", {}))
    finally:
        env.close()
    return summarize(lengths, returns, successes, outcomes, task.outcomes)


@torch.no_grad()
def evaluate_policy(task: Task, net: torch.nn.Module, seeds: Sequence[int], deterministic: bool = False,
                    sample_seed: int = 0, batch: int = 16) -> dict[str, float]:
    """The student alone on one episode per seed, ``batch`` episodes at a time through one
    forward pass; sampling uses its own generator, so evaluating never disturbs the training
    run's random streams. Results depend only on the arguments."""
    gen = torch.Generator().manual_seed(sample_seed)
    seeds = list(seeds)
    envs = [task.make_env() for _ in range(min(batch, len(seeds)))]
    lengths, returns, successes = [0] * len(seeds), [0.0] * len(seeds), [False] * len(seeds)
    outcomes: list[dict[str, bool]] = [{} for _ in seeds]
    try:
        slots: list[tuple[int, np.ndarray] | None] = [None] * len(envs)  # (episode index, obs)
        queue = iter(range(len(seeds)))

        def start(j: int) -> None:
            k = next(queue, None)
            if k is None:
                slots[j] = None
                return
            with env_calls():
                slots[j] = (k, envs[j].reset(seed=seeds[k])[0])

        for j in range(len(envs)):
            start(j)
        while any(slot is not None for slot in slots):
            live = [j for j, slot in enumerate(slots) if slot is not None]
            logits, _ = net(torch.from_numpy(np.stack([slots[j][1] for j in live])))
            if deterministic:
                actions = logits.argmax(-1)
            else:
                actions = torch.multinomial(torch.softmax(logits, -1), 1, generator=gen).squeeze(-1)
            for j, action in zip(live, actions.tolist()):
                k = slots[j][0]
                with env_calls():
                    obs, reward, terminated, truncated, info = envs[j].step(action)
                lengths[k] += 1
                returns[k] += float(reward)
                if terminated or truncated:
                    successes[k] = task.is_success(info)
                    outcomes[k] = info.get("outcomes", {})
                    start(j)
                else:
                    slots[j] = (k, obs)
    finally:
        for env in envs:
            env.close()
    return summarize(lengths, returns, successes, outcomes, task.outcomes)


def expert_chooser(task: Task) -> Callable[[np.ndarray], int]:
    """The expert picks an option, the ActionNet turns it into its most likely action."""

    def choose(obs: np.ndarray) -> int:
        return int(np.argmax(task.action_net(task.expert(obs), obs)))

    return choose


# --- the protocol: what a run plays, when, and which checkpoint counts ---------------------
def final_sample_seed(run_seed: int) -> int:
    """The action-sampling seed of a run's final test (distinct from every periodic one)."""
    return run_seed * 100_003 + 99_991


def periodic_evaluation(cfg: TrainConfig, task: Task, net: torch.nn.Module, iteration: int) -> dict[str, float]:
    """The evaluation after ``iteration``: ``eval_episodes`` layouts drawn afresh, reproducibly."""
    return evaluate_policy(task, net, periodic_seeds(cfg.eval_seed, cfg.seed, iteration, cfg.eval_episodes),
                           cfg.eval_deterministic, sample_seed=cfg.seed * 100_003 + iteration)


def is_better(new: dict[str, Any], best: dict[str, Any] | None) -> bool:
    """The best-checkpoint rule: higher success, ties broken by higher return."""
    if best is None:
        return True
    return (new["success_rate"], new["avg_return"]) > (best["success_rate"], best["avg_return"])


def final_test(cfg: TrainConfig, task: Task, net: torch.nn.Module, episodes: int | None = None,
               first_seed: int | None = None, deterministic: bool | None = None) -> dict[str, float]:
    """The fixed final test set (``final_eval_episodes`` layouts, the same for every run with
    this eval_seed) as the run plays it; ``ihac eval`` may change the set and the sampling."""
    n = cfg.final_eval_episodes if episodes is None else episodes
    seeds = final_seeds(cfg.eval_seed, n) if first_seed is None else [first_seed + k for k in range(n)]
    det = cfg.eval_deterministic if deterministic is None else deterministic
    return {**evaluate_policy(task, net, seeds, det, final_sample_seed(cfg.seed)), "test_episodes": len(seeds)}


def build_net(cfg: TrainConfig, task: Task) -> ActorCritic:
    """The run's network, untrained (its shape from a probe env)."""
    from .algos.networks import ActorCritic

    probe = task.make_env()
    shape = probe.observation_space.shape
    probe.close()
    return ActorCritic(shape, task.n_actions, cfg.hidden, cfg.encoder, critic=cfg.switches.critic,
                       aux_head=cfg.aux_every > 0)


def load_weights(path: Path, net: torch.nn.Module) -> int | None:
    """Load a weights file into ``net``; returns the iteration it was saved at. Weights only:
    a run directory from elsewhere is data, never code to execute."""
    try:
        state = torch.load(path, weights_only=True)
        net_state = state["net"]
    except Exception as exc:
        raise UserError(f"checkpoint {path} cannot be read as weights ({exc.__class__.__name__}); "
                        "it was not written by 'ihac train'") from None
    try:
        # A run made before PPG's auxiliary value head existed: that head never acts, so its
        # policy plays the same without it.
        older = getattr(net, "aux_value", None) is not None and isinstance(net_state, dict) and not any(
            k.startswith("aux_value.") for k in net_state)
        loaded = net.load_state_dict(net_state, strict=not older)
        if older and (loaded.unexpected_keys or set(loaded.missing_keys) != {"aux_value.weight", "aux_value.bias"}):
            raise RuntimeError(f"missing {loaded.missing_keys}, unexpected {loaded.unexpected_keys}")
    except (RuntimeError, TypeError) as exc:
        raise UserError(f"checkpoint {path} does not fit the run's network ({str(exc).splitlines()[0]})") from None
    return state.get("iteration")


def load_policy(run_dir: Path, checkpoint: str = "latest") -> tuple[TrainConfig, Task, ActorCritic, int | None]:
    """A run's config, its task as configured, and the network of its ``best`` or ``latest``
    checkpoint with the iteration it was saved at."""
    from . import rundir
    from .envs import get_task

    if checkpoint not in ("best", "latest"):
        raise UserError(f"--checkpoint must be 'best' or 'latest', got {checkpoint!r}")
    run_dir = Path(run_dir)
    cfg = rundir.load_run_config(run_dir)
    path = run_dir / (rundir.BEST if checkpoint == "best" else rundir.LATEST_WEIGHTS)
    if not path.exists():
        raise UserError(f"{run_dir} has no {checkpoint} checkpoint yet; train longer or use --checkpoint "
                        f"{'latest' if checkpoint == 'best' else 'best'}")
    task = get_task(cfg.env).configured(cfg.reward, cfg.encoder)
    net = build_net(cfg, task)
    iteration = load_weights(path, net)
    return cfg, task, net, iteration


def final_tests(cfg: TrainConfig, task: Task, net: torch.nn.Module, best_path: Path, iteration: int,
                env_steps: int, best: dict[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The last and the best checkpoint on the final test set (result.json's ``final_test`` and
    ``best_test``); the best is the last where no other evaluation beat it."""
    final = {"checkpoint": "latest", "iteration": iteration, "env_steps": env_steps, **final_test(cfg, task, net)}
    best_iter = (best or {}).get("iteration")
    if best_iter is None or best_iter == iteration or not best_path.exists():
        return final, {**final, "checkpoint": "best"}
    best_net = build_net(cfg, task)
    load_weights(best_path, best_net)
    return final, {"checkpoint": "best", "iteration": best_iter, "env_steps": best["env_steps"],
                   **final_test(cfg, task, best_net)}
