"""IHAC's pieces: eq. 1 on a hand-computed case, the λ and ks schedules, the mixture's
importance ratio, the phase switch and the critic handed to phase II."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from torch import nn

from ihac_cli.algos.ihac import eq1_loss
from ihac_cli.algos.ppo import PPO, mixture
from ihac_cli.config import TrainConfig, resolve_config


class Fixed(nn.Module):
    """A 'network' whose outputs are given tensors, to check the loss formula by hand."""

    def __init__(self, logits, q):
        super().__init__()
        self.logits = nn.Parameter(torch.tensor([logits]))
        self.q = nn.Parameter(torch.tensor([q]))

    def forward_q(self, obs, cols=None):
        return self.logits.expand(len(obs), -1), self.q.expand(len(obs), -1)


def _cfg(**kw):
    return dataclasses.replace(TrainConfig(), method="ihac", gamma=0.9, alpha=0.25, kl_target_coef=0.5,
                               q_max=2.0, **kw)


def _loss(r, terminated, train_value=True):
    net = Fixed([0.0, math.log(3.0)], [1.0, 3.0])  # π_θ(s) = [.25, .75], Q(s) = [1, 3]
    target = Fixed([0.0, 0.0], [1.0, 5.0])  # π̄(s') = [.5, .5], Q̄(s') = [1, 5] -> clipped [1, 2]
    obs = torch.zeros(1, 1)
    loss, parts = eq1_loss(_cfg(), net, target, obs, torch.tensor([1]), torch.tensor([r]), torch.tensor([terminated]),
                           obs, torch.tensor([[0.5, 0.5]]), torch.tensor([[0.8, 0.2]]), train_value)
    return net, loss, parts


def test_eq1_matches_a_hand_computed_example():
    _, loss, parts = _loss(0.5, 0.0)
    kl_policy = 0.25 * np.log(0.25 / 0.5) + 0.75 * np.log(0.75 / 0.5)  # KL(π_θ || π_LLM), this direction
    kl_next = 0.5 * np.log(0.5 / 0.8) + 0.5 * np.log(0.5 / 0.2)  # KL(π̄ || π_LLM) at s'
    target = 0.5 + 0.9 * (0.5 * 1.0 + 0.5 * 2.0) - 0.5 * kl_next  # Q̄ clipped to 2 before the expectation
    assert parts["il_policy_kl"] == pytest.approx(kl_policy, rel=1e-5)
    assert parts["il_td_loss"] == pytest.approx((3.0 - target) ** 2, rel=1e-5)
    assert loss.item() == pytest.approx(0.75 * kl_policy + 0.25 * (3.0 - target) ** 2, rel=1e-5)


def test_eq1_target_is_clipped_and_stops_at_termination():
    _, _, parts = _loss(3.0, 0.0)  # 3 + 1.35 - ... > 2: the target is clipped to q_max
    assert parts["il_td_loss"] == pytest.approx((3.0 - 2.0) ** 2, rel=1e-5)
    _, _, parts = _loss(0.5, 1.0)  # terminated: no bootstrap, no KL(s') term
    assert parts["il_td_loss"] == pytest.approx((3.0 - 0.5) ** 2, rel=1e-5)


def test_eq1_floor_zero_clips_the_target_at_zero_as_the_authors_code():
    """q_floor="zero": a target the KL(s') term pushes below 0 is clipped to 0, and so is a
    negative Q̄(s'); "symmetric" keeps it down to -q_max."""
    net = Fixed([0.0, 0.0], [1.0, 1.0])
    target = Fixed([0.0, 0.0], [-1.0, -3.0])  # Q̄(s') = [-1, -3]: symmetric [-1, -2], zero [0, 0]
    obs = torch.zeros(1, 1)
    args = (obs, torch.tensor([0]), torch.tensor([0.0]), torch.tensor([0.0]), obs, torch.tensor([[0.5, 0.5]]),
            torch.tensor([[0.99, 0.01]]), True)
    kl_next = 0.5 * np.log(0.5 / 0.99) + 0.5 * np.log(0.5 / 0.01)
    symmetric = 0.9 * (0.5 * -1.0 + 0.5 * -2.0) - 0.5 * kl_next  # -2.93 before its clip: -2
    assert symmetric < -2
    _, parts = eq1_loss(_cfg(), net, target, *args)
    assert parts["il_td_loss"] == pytest.approx((1.0 - -2.0) ** 2, rel=1e-5)
    _, parts = eq1_loss(_cfg(q_floor="zero"), net, target, *args)
    assert parts["il_td_loss"] == pytest.approx((1.0 - 0.0) ** 2, rel=1e-5)


def test_eq1_gradients_reach_only_the_online_network_and_policy_only_spares_the_critic():
    net, loss, _ = _loss(0.5, 0.0)
    loss.backward()
    assert net.logits.grad is not None and net.q.grad is not None
    net, loss, parts = _loss(0.5, 0.0, train_value=False)
    loss.backward()
    assert net.q.grad is None and "il_td_loss" not in parts


def test_lambda_schedule():
    ihac = resolve_config(method="ihac", iterations=100)  # p = 0.10 -> 10 IL iterations
    assert ihac.il_iterations() == 10
    assert [ihac.method_plugin.sampling_lambda(ihac, i) for i in (0, 9, 10, 50)] == [1.0, 1.0, 0.0, 0.0]
    annealed = resolve_config(method="ihac", variant="NP+NS", iterations=100)  # whole run, × .99 every 10
    assert [annealed.method_plugin.sampling_lambda(annealed, i) for i in (0, 9, 10, 25, 99)] == pytest.approx(
        [1.0, 1.0, 0.99, 0.99**2, 0.99**9])
    assert resolve_config(method="llmxhrl").method_plugin.sampling_lambda(resolve_config(method="llmxhrl"), 77) == 0.5
    assert resolve_config(method="ppo").method_plugin.sampling_lambda(resolve_config(method="ppo"), 0) == 0.0
    assert resolve_config(method="llm4teach").method_plugin.sampling_lambda(resolve_config(method="llm4teach"), 0) == 0.0


def test_llm4teach_distillation_weight_schedule():
    cfg = resolve_config(method="llm4teach")
    assert cfg.method_plugin.distill_coef(cfg, 0) == 10.0 and cfg.method_plugin.distill_coef(cfg, 1) == pytest.approx(9.995)
    assert cfg.method_plugin.distill_coef(cfg, 1000) == pytest.approx(5.0) and cfg.method_plugin.distill_coef(cfg, 10**6) == 0.1
    assert resolve_config(method="ihac").method_plugin.distill_coef(resolve_config(method="ihac"), 0) == 0.0


def test_guided_actions_store_the_students_and_the_behaviour_log_probability():
    cfg = dataclasses.replace(TrainConfig(), method="llmxhrl", num_envs=4, encoder="flat").validate()
    algo = PPO(cfg, (2, 2, 4), 6, max_episode_steps=3)
    obs = np.zeros((4, 2, 2, 4), np.uint8)
    llm = torch.zeros(4, 6)
    llm[:, 3] = 1.0  # the teacher always says action 3
    actions, logp, behaviour, _, _ = algo.act(obs, llm, lam=0.5)
    with torch.no_grad():
        pi = torch.softmax(algo.net(torch.from_numpy(obs))[0], -1)
    mu = mixture(pi, llm, 0.5)
    assert torch.allclose(behaviour, torch.log(mu.gather(-1, actions[:, None]).squeeze(-1)))
    assert torch.allclose(logp, torch.log(pi.gather(-1, actions[:, None]).squeeze(-1)))
    # Acting alone, the two are one tensor, so PPO's weight π_old/μ is exactly 1.
    _, alone, same, _, _ = algo.act(obs)
    assert same is alone


def test_phase_two_critic_is_the_phase_one_q_head():
    cfg = resolve_config(method="ihac")
    algo = PPO(cfg, (10, 10, 4), 6, 150)
    obs = torch.zeros(3, 10, 10, 4, dtype=torch.uint8)
    obs[:, 2, 2, 0], obs[:, 2, 2, 3] = 10, 1
    logits, q = algo.net.forward_q(algo.net.encode(obs))
    assert q.shape == (3, 6)
    expected = (torch.softmax(logits, -1) * q).sum(-1)
    assert torch.allclose(algo.net.value(obs), expected)


def test_each_teacher_query_is_asked_once_across_rollouts():
    """Phase I asks about s' at a rollout's end; the next rollout's first step reuses that
    answer instead of asking (and counting) it again."""
    from tests.rollouts import counted_rollout_setup

    algo, envs, state, teacher, asked = counted_rollout_setup("ihac")
    cfg = algo.cfg
    expected = 0
    for _ in range(3):
        algo.collect(envs, state, teacher, lam=0.9)
        buf = algo.buffer
        truncated = (buf.ended[: buf.size] - buf.terminated[: buf.size]).sum().item()
        expected += buf.size * cfg.num_envs + truncated
    expected += int((1 - buf.ended[buf.size - 1]).sum().item())  # the last rollout's open s'
    assert sum(asked) == expected


def test_systematic_teacher_noise_is_consistently_wrong_on_a_share_of_prompts():
    from ihac_cli.algos.teacher import noisy

    labels = ["explore", "go to key, pick up key", "go to door, open door"]
    right = np.array([0.0, 1.0, 0.0])
    texts = [f"state {i}" for i in range(4000)]
    out = [noisy(right, t, labels, 0.25, "systematic", seed=3) for t in texts]
    corrupted = [o for o in out if o[1] == 0.0]
    assert 0.22 < len(corrupted) / len(texts) < 0.28
    assert all(o.sum() == 1.0 and o.max() == 1.0 for o in corrupted)  # all mass on one wrong option
    assert all(np.array_equal(noisy(right, t, labels, 0.25, "systematic", seed=3), o) for t, o in zip(texts[:200], out))
    other_seed = [noisy(right, t, labels, 0.25, "systematic", seed=4)[1] == 0.0 for t in texts]
    assert other_seed != [o[1] == 0.0 for o in out]  # another run seed corrupts other prompts
    assert np.allclose(noisy(right, "s", labels, 0.3, "uniform"), 0.7 * right + 0.1)
    assert noisy(right, "s", labels, 0.0, "systematic") is right
