"""Evaluation on held-out seeds: a trained policy, or the expert driving the ActionNet."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from .envs import Task


def run_episodes(task: Task, choose: Callable[[np.ndarray], int], episodes: int, seed: int) -> dict[str, float]:
    """Play ``episodes`` episodes with seeds ``seed, seed + 1, ...``; mean/std of the
    episode length (failures count at their full length), return and success."""
    env = task.make_env()
    lengths, returns, successes = [], [], []
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            total, steps, done, info = 0.0, 0, False, {}
            while not done:
                obs, reward, terminated, truncated, info = env.step(choose(obs))
                total += float(reward)
                steps += 1
                done = terminated or truncated
            lengths.append(steps)
            returns.append(total)
            successes.append(float(task.is_success(info)))
    finally:
        env.close()
    return {
        "avg_steps": float(np.mean(lengths)),
        "std_steps": float(np.std(lengths)),
        "avg_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "success_rate": float(np.mean(successes)),
    }


def policy_chooser(net: torch.nn.Module, deterministic: bool, sample_seed: int) -> Callable[[np.ndarray], int]:
    """Action choice of a trained actor; sampling uses its own generator so evaluating never
    disturbs the training run's random streams."""
    gen = torch.Generator().manual_seed(sample_seed)

    @torch.no_grad()
    def choose(obs: np.ndarray) -> int:
        logits, _ = net(torch.from_numpy(obs[None]))
        if deterministic:
            return int(logits.argmax(-1))
        return int(torch.multinomial(torch.softmax(logits, -1), 1, generator=gen))

    return choose


def expert_chooser(task: Task) -> Callable[[np.ndarray], int]:
    """The expert picks an option, the ActionNet turns it into its most likely action."""

    def choose(obs: np.ndarray) -> int:
        return int(np.argmax(task.action_net(task.expert(obs), obs)))

    return choose
