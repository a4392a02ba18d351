"""Evaluation on held-out layouts: a trained policy, or the expert driving the ActionNet.

The evaluation protocol (README, "Evaluation protocol"): every held-out layout is a reset
seed ``eval_seed + k``. The first ``FINAL_RANGE`` of them are the fixed final test set
(``final_eval_episodes`` of them are played by every run at its end, for the last and the
best checkpoint, so methods are compared on the same layouts); the evaluations during
training draw ``eval_episodes`` layouts afresh from the rest, deterministically from the
(run seed, iteration), as the paper's "5 randomly generated testing seeds". No training
episode starts from a seed in this range (``trainer.env_seeds``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch

from .envs import Task
from .errors import env_calls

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
