"""IHAC (paper §3, Algorithm 1): phase I imitation with annealed mixture sampling and the
policy + value loss of eq. 1, then phase II plain PPO from the same actor and critic.

Eq. 1, per transition (s, a, r, s') from the phase-I rollout:

    (1 - α) · KL(π_θ(·|s) || π_LLM(·|s))
  + α · [Q_w(s, a) - (r + γ · E_{a'~π̄(·|s')} Q̄(s', a') - κ · KL(π̄(·|s') || π_LLM(·|s')))]²

π̄ and Q̄ are a frozen copy of the network taken at the start of each phase-I update (the
target network). Choices the paper leaves open, made here (docs/manual.md, "Methods"): the bootstrap and the KL(s') term
vanish where the episode terminated (a truncated episode bootstraps from its final obs);
Q̄ and the target are clipped to [-q_max, q_max] (``q_floor="symmetric"``; Table 3 states
only the maximum) or to [0, q_max] (``"zero"``, as the IHAC authors' repository clips its
critic's target); the critic is a Q head, and phase II's
PPO uses V(s) = Σ_a π_θ(a|s) Q_w(s, a) from that same head (no new V head), so phase II
starts from the phase-I critic.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import torch

from .buffer import RolloutBuffer
from .networks import ActorCritic
from .working_set import clip_and_step, working_set, zero_grad

if TYPE_CHECKING:
    from ..config import TrainConfig

#: Eq. 1's lower clip of Q̄ and the target: -q_max, or 0.
Q_FLOORS = ("symmetric", "zero")


def q_bounds(cfg: TrainConfig) -> tuple[float, float]:
    """Eq. 1's clip of Q̄ and the target: (``q_floor``'s lower bound, ``q_max``)."""
    return (0.0 if cfg.q_floor == "zero" else -cfg.q_max), cfg.q_max


def kl(p_log: torch.Tensor, q_log: torch.Tensor) -> torch.Tensor:
    """KL(p || q) row-wise from log-probabilities."""
    return (p_log.exp() * (p_log - q_log)).sum(-1)


def eq1_loss(cfg: TrainConfig, net: ActorCritic, target: ActorCritic, obs: torch.Tensor, actions: torch.Tensor,
             rewards: torch.Tensor, terminated: torch.Tensor, next_obs: torch.Tensor, llm_probs: torch.Tensor,
             next_llm_probs: torch.Tensor, train_value: bool = True, cols: torch.Tensor | None = None,
             next_cols: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 1 on a minibatch (encoded observations, or their columns ``cols`` and ``next_cols``:
    ``ActorCritic.select_columns``); returns (loss, parts)."""
    logits, q = net.forward_q(obs, cols)
    logp = torch.log_softmax(logits, -1)
    policy_kl = kl(logp, torch.log(llm_probs)).mean()
    loss = (1 - cfg.alpha) * policy_kl
    parts = {"il_policy_kl": policy_kl.item(), "entropy": -(logp.exp() * logp).sum(-1).mean().item()}
    if train_value:
        with torch.no_grad():
            t_logits, t_q = target.forward_q(next_obs, next_cols)
            t_logp = torch.log_softmax(t_logits, -1)
            floor, ceiling = q_bounds(cfg)
            t_q = t_q.clamp(floor, ceiling)
            expected = (t_logp.exp() * t_q).sum(-1)
            next_kl = kl(t_logp, torch.log(next_llm_probs))
            alive = 1.0 - terminated
            y = (rewards + cfg.gamma * alive * expected - cfg.kl_target_coef * alive * next_kl)
            y = y.clamp(floor, ceiling)
        q_sa = q.gather(-1, actions[:, None]).squeeze(-1)
        td = ((q_sa - y) ** 2).mean()
        loss = loss + cfg.alpha * td
        parts["il_td_loss"] = td.item()
    return loss, parts


def update_il(cfg: TrainConfig, net: ActorCritic, optimizer: torch.optim.Optimizer, buf: RolloutBuffer,
              shuffler, train_value: bool) -> dict[str, float]:
    """Phase-I epochs over the rollout with eq. 1. ``train_value=False`` (variant
    NP+NS+IL) applies the policy term only: the critic gets no gradient and stays as it was."""
    target = copy.deepcopy(net).requires_grad_(False)
    data = {k: buf.flat(k) for k in ("obs", "actions", "raw_rewards", "terminated", "next_obs", "llm_probs",
                                     "next_llm_probs")}
    # The rollout's non-zero input columns, selected once for all its minibatches.
    (data["obs"], cols), (data["next_obs"], next_cols) = map(net.select_columns, (data["obs"], data["next_obs"]))
    totals: dict[str, float] = {}
    n = 0
    with working_set(net, optimizer, cols):  # the first layers' columns Adam can move (algos/working_set.py)
        for _ in range(cfg.epochs):
            for idx in buf.minibatches(cfg.minibatch_size, shuffler):
                idx = torch.from_numpy(idx)
                loss, parts = eq1_loss(cfg, net, target, data["obs"][idx], data["actions"][idx],
                                       data["raw_rewards"][idx], data["terminated"][idx], data["next_obs"][idx],
                                       data["llm_probs"][idx], data["next_llm_probs"][idx], train_value, cols,
                                       next_cols)
                zero_grad(net, optimizer)
                loss.backward()
                clip_and_step(net, optimizer, cfg.il_max_grad_norm)
                for k, v in parts.items():
                    totals[k] = totals.get(k, 0.0) + v
                n += 1
    return {k: v / max(n, 1) for k, v in totals.items()}
