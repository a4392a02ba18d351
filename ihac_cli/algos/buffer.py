"""Rollout storage kept apart from training: add steps, compute GAE returns, draw minibatches."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch


class RolloutBuffer:
    """Fixed-capacity (T, N) storage for one rollout of N vector envs.

    ``ended[t, i]`` marks that env i's episode ended after step t (terminated or truncated).
    A truncated episode is bootstrapped by the caller adding ``gamma * V(final_obs)`` to
    its last reward, so here every ended episode simply stops the recursion.
    """

    def __init__(self, capacity: int, num_envs: int, obs_shape: tuple[int, ...], n_actions: int,
                 with_next: bool = False):
        self.capacity, self.num_envs = capacity, num_envs
        self.obs = torch.zeros((capacity, num_envs, *obs_shape), dtype=torch.uint8)
        self.actions = torch.zeros((capacity, num_envs), dtype=torch.int64)
        self.logprobs = torch.zeros((capacity, num_envs))  # log π_old(a|s): the student's
        self.behaviour_logprobs = torch.zeros((capacity, num_envs))  # log μ(a|s): whoever acted
        self.values = torch.zeros((capacity, num_envs))
        self.rewards = torch.zeros((capacity, num_envs))
        self.ended = torch.zeros((capacity, num_envs))
        self.advantages = torch.zeros((capacity, num_envs))
        self.returns = torch.zeros((capacity, num_envs))
        # Steps where the teacher acted alone (a method that hands whole steps to it, e.g.
        # JSRL's first h steps); never set by a mixture, whose actions are μ's.
        self.teacher_acted = torch.zeros((capacity, num_envs), dtype=torch.bool)
        # π_LLM(·|s) of every step (uniform where no teacher was asked).
        self.llm_probs = torch.full((capacity, num_envs, n_actions), 1.0 / n_actions)
        # For IHAC's phase I (eq. 1): s', π_LLM(·|s'), the raw reward and termination.
        self.with_next = with_next
        if with_next:
            self.next_obs = torch.zeros((capacity, num_envs, *obs_shape), dtype=torch.uint8)
            self.next_llm_probs = torch.full((capacity, num_envs, n_actions), 1.0 / n_actions)
            self.raw_rewards = torch.zeros((capacity, num_envs))
            self.terminated = torch.zeros((capacity, num_envs))
        self.size = 0

    def reset(self) -> None:
        self.size = 0

    def add(self, obs: torch.Tensor, actions: torch.Tensor, logprobs: torch.Tensor, values: torch.Tensor,
            rewards: np.ndarray, ended: np.ndarray, behaviour_logprobs: torch.Tensor | None = None) -> None:
        """One step of the N envs; ``behaviour_logprobs`` defaults to ``logprobs`` (the
        student acted)."""
        if self.size >= self.capacity:
            raise RuntimeError("rollout buffer is full")
        t = self.size
        self.obs[t] = obs
        self.actions[t] = actions
        self.logprobs[t] = logprobs
        self.behaviour_logprobs[t] = logprobs if behaviour_logprobs is None else behaviour_logprobs
        self.values[t] = values
        self.rewards[t] = torch.from_numpy(np.asarray(rewards, dtype=np.float32))
        self.ended[t] = torch.from_numpy(np.asarray(ended, dtype=np.float32))
        self.size += 1

    def compute_returns_and_advantages(self, last_values: torch.Tensor, gamma: float, gae_lambda: float) -> None:
        """GAE(λ) over the stored steps; ``last_values`` = V(obs after the last step)."""
        T = self.size
        next_adv = torch.zeros(self.num_envs)
        next_value = last_values
        for t in reversed(range(T)):
            not_ended = 1.0 - self.ended[t]
            delta = self.rewards[t] + gamma * next_value * not_ended - self.values[t]
            next_adv = delta + gamma * gae_lambda * not_ended * next_adv
            self.advantages[t] = next_adv
            next_value = self.values[t]
        self.returns[:T] = self.advantages[:T] + self.values[:T]

    def flat(self, name: str) -> torch.Tensor:
        data = getattr(self, name)[: self.size]
        return data.reshape(self.size * self.num_envs, *data.shape[2:])

    def minibatches(self, batch_size: int, rng: np.random.Generator) -> Iterator[np.ndarray]:
        """Index arrays over the flattened (T * N) steps, shuffled with ``rng``."""
        n = self.size * self.num_envs
        order = rng.permutation(n)
        for start in range(0, n, batch_size):
            yield order[start : start + batch_size]
