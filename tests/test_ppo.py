"""PPO's pieces: GAE on a hand-computed case, truncation bootstrapping, learning a toy task."""

import dataclasses

import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from ihac_cli.algos.buffer import RolloutBuffer
from ihac_cli.algos.ppo import PPO, RolloutState, mixture_weight
from ihac_cli.config import TrainConfig

from .toy_envs import AlwaysTruncated, ContextBandit


def test_gae_matches_a_hand_computed_example():
    buf = RolloutBuffer(capacity=3, num_envs=1, obs_shape=(1,), n_actions=2)
    for r, v, e in [(1.0, 0.5, 0), (0.0, 0.4, 1), (2.0, 0.3, 0)]:
        buf.add(torch.zeros((1, 1), dtype=torch.uint8), torch.zeros(1, dtype=torch.long), torch.zeros(1),
                torch.tensor([v]), np.array([r]), np.array([e]))
    buf.compute_returns_and_advantages(torch.tensor([0.2]), gamma=0.9, gae_lambda=0.8)
    # t=2: 2 + .9*.2 - .3 = 1.88; t=1 ends its episode: 0 - .4; t=0: (1 + .9*.4 - .5) + .72*(-.4)
    assert buf.advantages[:3, 0].tolist() == pytest.approx([0.572, -0.4, 1.88])
    assert buf.returns[:3, 0].tolist() == pytest.approx([1.072, 0.0, 2.18])


def test_minibatches_cover_every_step_once_per_epoch():
    buf = RolloutBuffer(capacity=10, num_envs=3, obs_shape=(1,), n_actions=2)
    buf.size = 7
    batches = list(buf.minibatches(4, np.random.default_rng(0)))
    assert sorted(np.concatenate(batches).tolist()) == list(range(21))
    assert [len(b) for b in batches] == [4, 4, 4, 4, 4, 1]


def _toy(env_cls, n, **overrides):
    cfg = dataclasses.replace(TrainConfig(), num_envs=n, **{"encoder": "flat", **overrides}).validate()
    envs = SyncVectorEnv([env_cls] * n, autoreset_mode=AutoresetMode.SAME_STEP)
    obs, _ = envs.reset(seed=list(range(n)))
    algo = PPO(cfg, (2, 2, 4), 6, max_episode_steps=3)  # toy maps have no agent cell: flat input
    state = RolloutState(obs, np.zeros(n, np.float32), np.zeros(n, np.int64))
    return cfg, envs, algo, state


def test_truncated_episodes_are_bootstrapped_from_the_final_observation():
    cfg, envs, algo, state = _toy(AlwaysTruncated, 2, trajectories_per_iteration=4, gamma=0.9)
    stats = algo.collect(envs, state)
    buf = algo.buffer
    assert stats.returns == [3.0] * 4 and stats.lengths == [3] * 4
    final_obs = np.zeros((1, 2, 2, 4), np.uint8)
    final_obs[0, 1, 1, 0] = 4  # the observation after the third step
    v_final = algo.net.value(torch.from_numpy(final_obs)).item()
    rewards = buf.rewards[: buf.size].numpy()
    assert rewards[0] == pytest.approx([1.0, 1.0]) and rewards[1] == pytest.approx([1.0, 1.0])
    assert rewards[2] == pytest.approx([1 + 0.9 * v_final] * 2, rel=1e-5)
    assert buf.ended[: buf.size, 0].tolist() == [0, 0, 1, 0, 0, 1]


def test_ppo_learns_a_contextual_bandit():
    cfg, envs, algo, state = _toy(ContextBandit, 8, trajectories_per_iteration=64, minibatch_size=32,
                                  entropy_coef=0.0, encoder="flat")
    for _ in range(40):
        stats = algo.collect(envs, state)
        algo.update()
    assert np.mean(stats.successes) > 0.9


def test_update_reports_finite_losses():
    cfg, envs, algo, state = _toy(ContextBandit, 2, trajectories_per_iteration=16)
    algo.collect(envs, state)
    losses = algo.update()
    assert set(losses) == {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "distill_loss"}
    assert all(np.isfinite(v) for v in losses.values())
    assert 0 < losses["entropy"] <= np.log(6) + 1e-6


def test_fixed_length_rollouts_collect_exactly_steps_per_iteration():
    cfg, envs, algo, state = _toy(ContextBandit, 2, steps_per_iteration=7)
    stats = algo.collect(envs, state)
    assert algo.buffer.size == 7 and stats.steps == 14


def test_ppg_auxiliary_phase_runs_every_n_iterations_and_keeps_the_policy_close():
    cfg, envs, algo, state = _toy(ContextBandit, 2, trajectories_per_iteration=16, aux_every=2, aux_epochs=3)
    seen = []
    for _ in range(4):
        algo.collect(envs, state)
        algo.update()
        obs = algo.buffer.flat("obs").clone()
        with torch.no_grad():
            before = torch.log_softmax(algo.net.forward_encoded(obs)[0], -1)
        aux = algo.auxiliary()
        seen.append(sorted(aux))
        if aux:
            with torch.no_grad():
                after = torch.log_softmax(algo.net.forward_encoded(obs)[0], -1)
            kl = (before.exp() * (before - after)).sum(-1).mean().item()
            assert np.isfinite(aux["aux_value_loss"]) and -1e-6 < aux["aux_kl"] < 0.1 and kl < 0.1
    assert seen == [[], ["aux_head_loss", "aux_kl", "aux_value_loss"], [], ["aux_head_loss", "aux_kl", "aux_value_loss"]]
    assert algo.aux_store == []
    algo.collect(envs, state)
    algo.update()
    algo.auxiliary()
    restored = PPO(cfg, (2, 2, 4), 6, max_episode_steps=3)
    restored.load_state_dict(algo.state_dict())
    assert len(restored.aux_store) == 1 and torch.equal(restored.aux_store[0][0], algo.aux_store[0][0])


def test_ppg_auxiliary_phase_distills_the_value_into_the_actors_own_layer_with_its_own_adam():
    """PPG's point: value features reach the policy's layer (the actor's auxiliary head learns
    the returns through it) while the policy stays put; PPO's Adam moments are not touched by
    the phase, and PPO's updates leave the auxiliary head alone."""
    # Returns that depend on the observation (the step count), so that a value head can learn them.
    cfg, envs, algo, state = _toy(AlwaysTruncated, 2, trajectories_per_iteration=8, aux_every=1, aux_epochs=20,
                                  minibatch_size=8, learning_rate=1e-2)
    algo.collect(envs, state)
    head = [t.clone() for t in algo.net.aux_value.parameters()]
    algo.update()
    assert all(torch.equal(a, b) for a, b in zip(head, algo.net.aux_value.parameters()))
    moments = {k: {n: t.clone() for n, t in v.items() if torch.is_tensor(t)}
               for k, v in algo.optimizer.state_dict()["state"].items()}
    actor_first = algo.net.actor[0].weight.clone()
    obs, returns = algo.buffer.flat("obs").clone(), algo.buffer.flat("returns").clone()
    with torch.no_grad():
        head_before = 0.5 * ((algo.net.forward_aux(obs)[2] - returns) ** 2).mean().item()
    aux = algo.auxiliary()
    with torch.no_grad():
        head_after = 0.5 * ((algo.net.forward_aux(obs)[2] - returns) ** 2).mean().item()
    assert head_after < 0.5 * head_before, (head_before, head_after)
    assert not torch.equal(actor_first, algo.net.actor[0].weight)  # the policy's own layer learned
    assert aux["aux_kl"] < 0.05
    after = algo.optimizer.state_dict()["state"]
    assert all(torch.equal(t, after[k][n]) for k, v in moments.items() for n, t in v.items())


def test_a_checkpoint_from_before_the_auxiliary_head_is_refused_on_resume_and_read_by_eval(tmp_path):
    from ihac_cli.errors import UserError
    from ihac_cli.evaluate import load_weights

    cfg, envs, algo, state = _toy(ContextBandit, 2, trajectories_per_iteration=16, aux_every=2)
    old = algo.state_dict()
    old.pop("aux_optimizer")
    old["net"] = {k: v for k, v in old["net"].items() if not k.startswith("aux_value.")}
    with pytest.raises(UserError, match="before PPG's auxiliary value head"):
        PPO(cfg, (2, 2, 4), 6, max_episode_steps=3).load_state_dict(old)
    torch.save({"net": old["net"], "iteration": 3}, tmp_path / "w.pt")
    net = PPO(cfg, (2, 2, 4), 6, max_episode_steps=3).net
    assert load_weights(tmp_path / "w.pt", net) == 3
    assert torch.equal(net.actor[0].weight, algo.net.actor[0].weight)
    for name, weights in (("x", {k: v for k, v in old["net"].items() if not k.startswith("critic.")}),
                          ("y", {**old["net"], "enc.extra": torch.zeros(1)})):
        torch.save({"net": weights}, tmp_path / f"{name}.pt")
        with pytest.raises(UserError, match="does not fit"):
            load_weights(tmp_path / f"{name}.pt", net)


@pytest.mark.parametrize("mode", ["decoupled", "student", "behaviour"])
def test_ppo_on_mixture_actions_the_student_outgrows_the_teacher_unless_clipped_at_mu(mode):
    """Actions from μ = ½π_θ + ½π_LLM that the teacher rates 0.02 and that pay: clipping
    π_θ/π_old (decoupled, student) makes them likelier; clipping π_θ/μ (behaviour, the
    default) gives them no gradient once π_θ > 1.5·the teacher's probability, a trust region
    around μ that keeps the student near its teacher."""
    cfg = dataclasses.replace(TrainConfig(), method="llmxhrl", num_envs=4, encoder="flat", normalize_advantages=False,
                              entropy_coef=0.0, mixture_ratio=mode, epochs=10, minibatch_size=16,
                              learning_rate=1e-2).validate()
    algo = PPO(cfg, (2, 2, 4), 6, max_episode_steps=16)
    obs = np.zeros((4, 2, 2, 4), np.uint8)
    llm = torch.full((4, 6), 0.98 / 5)
    llm[:, 2] = 0.02
    buf = algo.buffer
    with torch.no_grad():
        enc = algo.net.encode(torch.from_numpy(obs))
        pi_before = torch.softmax(algo.net.forward_encoded(enc)[0], -1)[0, 2].item()
    for _ in range(16):  # every step took action 2, with advantage 1
        a = torch.full((4,), 2)
        pi = torch.softmax(algo.net.forward_encoded(enc)[0], -1).detach()
        mu = 0.5 * pi + 0.5 * llm
        buf.add(enc, a, torch.log(pi[:, 2]), torch.zeros(4), np.zeros(4), np.zeros(4), torch.log(mu[:, 2]))
    buf.advantages[:16] = 1.0
    buf.returns[:16] = 0.0
    algo.update()
    with torch.no_grad():
        pi_after = torch.softmax(algo.net.forward_encoded(enc)[0], -1)[0, 2].item()
    if mode != "behaviour":
        assert pi_after > pi_before + 0.01
    else:
        assert pi_after == pytest.approx(pi_before, abs=1e-6)


def test_the_mixture_weight_is_pi_old_over_mu_truncated_at_one():
    pi_old = torch.tensor([0.1, 0.6, 0.3])
    mu = 0.5 * pi_old + 0.5 * torch.tensor([0.9, 0.1, 0.3])  # favoured by the teacher, by the student, by both
    w = mixture_weight(torch.log(pi_old), torch.log(mu))
    assert w.tolist() == pytest.approx([0.1 / 0.5, 1.0, 1.0])
    assert mixture_weight(torch.log(pi_old), torch.log(pi_old)) is None  # the student acted alone


def test_sampling_draws_what_torch_multinomial_draws_from_the_same_generator():
    from ihac_cli.algos.ppo import sample

    torch.manual_seed(3)
    ours, theirs = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    for _ in range(500):
        probs = torch.softmax(3 * torch.randn(8, 7), -1)
        probs[0] = torch.tensor([0.0, 0, 1, 0, 0, 0, 0])  # a one-hot row (the teacher acting alone)
        assert torch.equal(sample(probs, ours), torch.multinomial(probs, 1, generator=theirs).squeeze(-1))
    assert torch.equal(ours.get_state(), theirs.get_state())


@pytest.mark.parametrize("scale", [0.01, 1.0, 30.0])  # within the limit, at it, far beyond it
def test_gradient_clipping_matches_clip_grad_norm_bit_for_bit(scale):
    import copy

    from torch import nn

    from ihac_cli.algos.optim import clip_gradients

    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(50, 64), nn.ReLU(), nn.Linear(64, 7))
    twin = copy.deepcopy(net)
    x = scale * torch.randn(32, 50)
    for n in (net, twin):
        n(x).square().sum().backward()
    nn.utils.clip_grad_norm_(net.parameters(), 0.5, foreach=True)
    clip_gradients(twin.parameters(), 0.5)
    assert all(torch.equal(a.grad, b.grad) for a, b in zip(net.parameters(), twin.parameters()))
