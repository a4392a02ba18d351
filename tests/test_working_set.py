"""The first layers' working set (``algos/working_set.py``): a PPO update that steps only the
columns in its rollout or with non-zero Adam moments computes what the whole layers' update
computes, and leaves the layers and Adam's state as checkpoints hold them."""

import dataclasses

import numpy as np
import pytest
import torch

from ihac_cli.algos import working_set
from ihac_cli.algos.ppo import PPO, RolloutState, run_plain
from ihac_cli.config import TrainConfig
from ihac_cli.envs import get_task
from ihac_cli.runstate import make_vector_env, obs_shape


def _trained(env: str, updates: int, **overrides) -> PPO:
    """A PPO on the real task after ``updates`` rollouts and updates from a fixed seed."""
    cfg = dataclasses.replace(TrainConfig(env=env), num_envs=4, trajectories_per_iteration=8, **overrides).validate()
    task = get_task(env)
    envs = make_vector_env(task, cfg.num_envs)
    obs, _ = envs.reset(seed=list(range(cfg.num_envs)))
    algo = PPO(cfg, obs_shape(task), task.n_actions, task.max_steps)
    state = RolloutState(obs, np.zeros(cfg.num_envs, np.float32), np.zeros(cfg.num_envs, np.int64))
    for _ in range(updates):
        run_plain(algo.rollout(envs, state))
        algo.update()
    return algo


def _dense(monkeypatch) -> None:
    monkeypatch.setattr(working_set, "WORKING_SET_SHARE", -1.0)  # every set is too large: the whole layers


def _steps_of_the_set(monkeypatch) -> list[int]:
    calls = [0]
    step = working_set.WorkingSet.step

    def counted(self):
        calls[0] += 1
        step(self)

    monkeypatch.setattr(working_set.WorkingSet, "step", counted)
    return calls


def _state(algo: PPO) -> tuple[dict, dict]:
    return algo.net.state_dict(), algo.optimizer.state_dict()["state"]


def test_without_clipping_an_update_of_the_working_set_is_the_whole_layers_update_bit_for_bit(monkeypatch):
    """Adam is elementwise and a column outside the set has a zero gradient and zero moments:
    with the gradient norm below the limit (no clipping, whose norm sums in another order) the
    weights and Adam's moments are the same floats, over updates whose sets grow."""
    calls = _steps_of_the_set(monkeypatch)
    got = _state(_trained("TwoDoorKey", 3, max_grad_norm=1e9))
    assert calls[0] > 0  # the working set was stepped
    _dense(monkeypatch)
    calls[0] = 0
    want = _state(_trained("TwoDoorKey", 3, max_grad_norm=1e9))
    assert calls[0] == 0
    assert all(torch.equal(got[0][k], want[0][k]) for k in want[0])
    assert sorted(got[1]) == sorted(want[1])
    assert all(torch.equal(got[1][i][k], want[1][i][k]) for i in want[1] for k in want[1][i])


def test_with_clipping_an_update_of_the_working_set_differs_only_in_rounding_and_never_outside_it(monkeypatch):
    algo = _trained("TwoDoorKey", 2)
    got = _state(algo)
    _dense(monkeypatch)
    want = _state(_trained("TwoDoorKey", 2))
    for k in want[0]:
        assert torch.allclose(got[0][k], want[0][k], rtol=1e-4, atol=1e-6), k
    first = algo.net.actor[0].weight
    moments = algo.optimizer.state[first]
    untouched = ~((moments["exp_avg"] != 0).any(0) | (moments["exp_avg_sq"] != 0).any(0))
    assert untouched.any() and not untouched.all()
    initial = PPO(algo.cfg, obs_shape(get_task("TwoDoorKey")), get_task("TwoDoorKey").n_actions, 10).net
    assert torch.equal(first.detach()[:, untouched], initial.actor[0].weight.detach()[:, untouched])


def test_after_an_update_the_layers_and_adams_state_are_whole_and_load_into_a_fresh_optimizer():
    algo = _trained("TwoDoorKey", 1)
    assert algo.net.working is None
    state = algo.optimizer.state_dict()
    fresh = PPO(algo.cfg, obs_shape(get_task("TwoDoorKey")), get_task("TwoDoorKey").n_actions, 10)
    fresh.optimizer.load_state_dict(state)
    for p, q in zip(algo.net.parameters(), fresh.net.parameters(), strict=True):
        kept = fresh.optimizer.state[q]
        assert kept["exp_avg"].shape == p.shape and kept["step"].item() == algo.optimizer.state[p]["step"].item() > 0


def test_simpledoorkey_sets_past_the_share_step_the_whole_layers(monkeypatch):
    calls = _steps_of_the_set(monkeypatch)
    monkeypatch.setattr(working_set, "WORKING_SET_SHARE", 0.01)
    _trained("SimpleDoorKey", 1)
    assert calls[0] == 0


def test_a_forward_over_all_columns_during_an_update_of_the_set_is_refused():
    algo = _trained("TwoDoorKey", 1)
    cols = torch.arange(10)
    with working_set.working_set(algo.net, algo.optimizer, cols):
        assert algo.net.working is not None
        with pytest.raises(RuntimeError, match="all input columns"):
            algo.net.forward_encoded(torch.ones(2, *algo.net.encoded_shape(), dtype=torch.uint8))  # dense
        with pytest.raises(RuntimeError, match="outside its working set"):
            algo.net.working.take(torch.tensor([algo.net.enc.n_features - 1]))
    assert algo.net.working is None
