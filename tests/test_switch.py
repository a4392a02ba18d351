"""IHAC's hand-over to phase II: the opt-in remedies (critic warm-up, critic refit, anchor KL
to the phase-I actor) do what they say, and only where a method has a phase I."""

import copy
import dataclasses

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ihac_cli.algos.ppo import PPO, RolloutState
from ihac_cli.cli import app
from ihac_cli.config import TrainConfig
from ihac_cli.envs import get_task
from ihac_cli.runstate import env_seeds, make_vector_env

runner = CliRunner()


def _algo():
    task = get_task("SDK")
    cfg = dataclasses.replace(TrainConfig(), method="ihac", num_envs=2, trajectories_per_iteration=2).validate()
    algo = PPO(cfg, (10, 10, 4), task.n_actions, task.max_steps)
    envs = make_vector_env(task, 2)
    obs, _ = envs.reset(seed=env_seeds(0, 2))
    state = RolloutState(obs=obs, ep_return=np.zeros(2, np.float32), ep_length=np.zeros(2, np.int64))
    algo.collect(envs, state)
    return algo, state


def _params(module):
    return [p.detach().clone() for p in module.parameters()]


def test_critic_warmup_trains_the_critic_and_leaves_the_actor_untouched():
    algo, _ = _algo()
    actor, critic = _params(algo.net.actor), _params(algo.net.critic)
    algo.update(critic_only=True)
    assert all(torch.equal(a, b) for a, b in zip(actor, _params(algo.net.actor)))
    assert not all(torch.equal(a, b) for a, b in zip(critic, _params(algo.net.critic)))


def test_anchor_kl_keeps_the_policy_near_the_phase_one_actor():
    algo, _ = _algo()
    algo.freeze_anchor()
    free, anchored = copy.deepcopy(algo), copy.deepcopy(algo)
    for _ in range(3):
        free.update()
        parts = anchored.update(anchor_coef=50.0)
    assert parts["anchor_kl"] >= 0

    def kl_to_anchor(a):
        obs = a.buffer.flat("obs")
        with torch.no_grad():
            p = torch.log_softmax(a.net.forward_encoded(obs)[0], -1)
            q = torch.log_softmax(a.anchor.forward_encoded(obs)[0], -1)
        return (p.exp() * (p - q)).sum(-1).mean().item()

    assert kl_to_anchor(anchored) < kl_to_anchor(free)


def test_critic_refit_fits_the_rollouts_returns():
    algo, state = _algo()
    buf = algo.buffer

    def loss():
        with torch.no_grad():
            values = algo.net.forward_encoded(buf.flat("obs"))[1]
        return ((values - buf.flat("returns")) ** 2).mean().item()

    with torch.no_grad():
        last = algo.net.value(torch.from_numpy(state.obs))
    buf.compute_returns_and_advantages(last, algo.cfg.gamma, 1.0)
    before = loss()
    algo.refit_critic(state.obs, epochs=20)
    assert loss() < 0.5 * before


def test_remedies_reach_the_metrics_and_decay(tmp_path):
    args = ["train", "--env", "SDK", "--method", "ihac", "--llm", "oracle", "--iterations", "8", "--num-envs", "2",
            "--quiet", "--runs-dir", str(tmp_path), "--set", "trajectories_per_iteration=2", "--set", "eval_every=8",
            "--set", "final_eval_episodes=2", "--set", "pretrain_fraction=0.25", "--set", "critic_refit_epochs=1",
            "--set", "critic_warmup=2", "--set", "anchor_kl_coef=1", "--set", "anchor_kl_iterations=4",
            "--set", "aux_every=1", "--set", "aux_epochs=1"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    import csv

    with (tmp_path / "SimpleDoorKey-ihac-seed0" / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["phase"] for r in rows] == ["il"] * 2 + ["rl"] * 6
    assert rows[0]["refit_value_loss"] == "" and rows[1]["refit_value_loss"] != ""
    # Warm-up (iterations 3-4): no anchor term; then the anchor decays: 1 - 2/4, 1 - 3/4, then 0.
    assert [bool(r["anchor_kl"]) for r in rows[2:]] == [False, False, True, True, False, False]
    # PPG's phase, which trains the actor, waits for the warm-up to end too.
    assert [bool(r["aux_kl"]) for r in rows] == [False] * 4 + [True] * 4


@pytest.mark.parametrize("setting", ["critic_warmup=2", "critic_refit_epochs=1", "anchor_kl_coef=1"])
def test_remedies_need_a_phase_one(tmp_path, setting):
    result = runner.invoke(app, ["train", "--method", "llmxhrl", "--runs-dir", str(tmp_path), "--set", setting,
                                 "--set", "anchor_kl_iterations=5"])
    assert result.exit_code == 2 and "has no phase I" in result.output
