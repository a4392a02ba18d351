"""The first layers' working set (``algos/working_set.py``): a PPO or eq.-1 update that steps
compact copies of the rollout's columns and of the columns with non-zero Adam moments computes
what the whole layers' update computes, bit for bit, clipped or not, and leaves the layers and
Adam's state as checkpoints hold them."""

import copy
import dataclasses

import numpy as np
import pytest
import torch

from ihac_cli.algos import working_set
from ihac_cli.algos.ppo import PPO, RolloutState, plain_step, run_plain
from ihac_cli.config import TrainConfig
from ihac_cli.envs import get_task
from ihac_cli.runstate import make_vector_env, obs_shape


def _trained(env: str, updates: int, terms: dict | None = None, **overrides) -> PPO:
    """A PPO on the real task after ``updates`` rollouts and updates (``PPO.update(**terms)``,
    the anchor frozen after the first) from a fixed seed."""
    cfg = dataclasses.replace(TrainConfig(env=env), num_envs=4, trajectories_per_iteration=8, **overrides).validate()
    task = get_task(env)
    envs = make_vector_env(task, cfg.num_envs)
    obs, _ = envs.reset(seed=list(range(cfg.num_envs)))
    algo = PPO(cfg, obs_shape(task), task.n_actions, task.max_steps)
    state = RolloutState(obs, np.zeros(cfg.num_envs, np.float32), np.zeros(cfg.num_envs, np.int64))
    for i in range(updates):
        run_plain(algo.rollout(envs, state))
        algo.update(**(terms or {}) if i else {})
        if i == 0:
            algo.freeze_anchor()
    return algo


def _dense(monkeypatch) -> None:
    monkeypatch.setattr(working_set, "applies", lambda *_: False)  # the whole layers, no copies


def _steps_of_the_set(monkeypatch) -> list[int]:
    calls = [0]
    step = working_set.WorkingSet.step

    def counted(self):
        calls[0] += 1
        step(self)

    monkeypatch.setattr(working_set.WorkingSet, "step", counted)
    return calls


def _sets(monkeypatch) -> list[tuple[int, int]]:
    """(the set's other columns, the rollout's) of each update that steps a working set."""
    seen = []
    init = working_set.WorkingSet.__init__

    def recorded(self, net, optimizer, cols, rest):
        seen.append((len(rest), len(cols)))
        init(self, net, optimizer, cols, rest)

    monkeypatch.setattr(working_set.WorkingSet, "__init__", recorded)
    return seen


def _whole_norms(monkeypatch) -> list[int]:
    """How often clipping took the whole layers' norm."""
    calls = [0]
    whole = working_set.WorkingSet._whole

    def counted(self):
        calls[0] += 1
        return whole(self)

    monkeypatch.setattr(working_set.WorkingSet, "_whole", counted)
    return calls


def _state(algo: PPO) -> tuple[dict, dict]:
    return algo.net.state_dict(), algo.optimizer.state_dict()["state"]


TERMS = {"plain": {}, "critic only": {"critic_only": True}, "anchor and distillation":
         {"anchor_coef": 0.5, "distill_coef": 0.1}}

#: max_grad_norm: never reached; PPO's own; low enough that most steps clip.
CLIPPING = {"never": 1e9, "default": None, "most steps": 0.05}


def _bits(t: torch.Tensor) -> torch.Tensor:
    """A float32 tensor's bit patterns (``torch.equal`` takes -0.0 for +0.0)."""
    return t.view(torch.int32) if t.dtype == torch.float32 else t


def _same(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.dtype == b.dtype and torch.equal(_bits(a), _bits(b))


def _assert_same(got: tuple[dict, dict], want: tuple[dict, dict]) -> None:
    assert list(got[0]) == list(want[0]) and all(_same(got[0][k], want[0][k]) for k in want[0])
    assert list(got[1]) == list(want[1])  # Adam's state in the same order, so checkpoints list it alike
    for i in want[1]:
        assert list(got[1][i]) == list(want[1][i])
        assert all(_same(got[1][i][k], want[1][i][k]) for k in want[1][i])


@pytest.mark.parametrize("clipping", list(CLIPPING))
@pytest.mark.parametrize("terms", list(TERMS))
def test_an_update_of_the_working_set_is_the_whole_layers_update_bit_for_bit(monkeypatch, terms, clipping):
    """Adam is elementwise, a column outside the set has a zero gradient and zero moments, and
    clipping near its limit takes the whole layers' norm: the weights and Adam's moments are the
    same floats, over updates whose sets hold columns that only their moments keep, with every
    term of an update, clipped or not."""
    limit = {} if CLIPPING[clipping] is None else {"max_grad_norm": CLIPPING[clipping]}
    calls, sets, whole = _steps_of_the_set(monkeypatch), _sets(monkeypatch), _whole_norms(monkeypatch)
    got = _state(_trained("TwoDoorKey", 3, TERMS[terms], **limit))
    assert calls[0] > 0 and any(rest > 0 for rest, _ in sets)  # stepped, with columns kept by moments
    if clipping != "default":  # at PPO's own limit a step may come near it, or none
        assert (whole[0] > 0) == (clipping == "most steps")
    _dense(monkeypatch)
    calls[0] = 0
    want = _state(_trained("TwoDoorKey", 3, TERMS[terms], **limit))
    assert calls[0] == 0
    _assert_same(got, want)


def test_layers_under_the_size_step_whole_and_over_it_the_set_equals_them(monkeypatch):
    """SimpleDoorKey's 1,444 x 64 layers are under ``MIN_LAYER_WEIGHTS``: the whole layers'
    update, as before. With the floor lowered they step the set, bit for bit the same."""
    calls = _steps_of_the_set(monkeypatch)
    want = _state(_trained("SimpleDoorKey", 3, max_grad_norm=0.05))
    assert calls[0] == 0
    monkeypatch.setattr(working_set, "MIN_LAYER_WEIGHTS", 1)
    _assert_same(_state(_trained("SimpleDoorKey", 3, max_grad_norm=0.05)), want)
    assert calls[0] > 0


def test_hidden_units_off_the_kernels_width_step_the_whole_layers(monkeypatch):
    """The fused kernel's remainder rounds otherwise (``SIMD_FLOATS``): no working set there."""
    calls = _steps_of_the_set(monkeypatch)
    _trained("TwoDoorKey", 1, hidden=20)
    assert calls[0] == 0


def test_columns_outside_the_set_keep_their_initial_weights():
    algo = _trained("TwoDoorKey", 2)
    first = algo.net.actor[0].weight
    untouched = ~working_set.moved(algo.net, algo.optimizer)
    assert untouched.any() and not untouched.all()
    initial = PPO(algo.cfg, obs_shape(get_task("TwoDoorKey")), get_task("TwoDoorKey").n_actions, 10).net
    assert torch.equal(first.detach()[:, untouched], initial.actor[0].weight.detach()[:, untouched])


def test_a_checkpointed_update_resumed_in_a_fresh_ppo_goes_on_as_the_whole_layers_would(monkeypatch):
    """After an update the layers and Adam's state are whole; loaded into a fresh PPO, the next
    update (a working set again) equals the dense path's from the same checkpoint."""
    algo = _trained("TwoDoorKey", 2, max_grad_norm=0.05)
    assert algo.net.working is None
    saved = algo.state_dict()
    task = get_task("TwoDoorKey")
    results = []
    for dense in (False, True):
        if dense:
            _dense(monkeypatch)
        fresh = PPO(algo.cfg, obs_shape(task), task.n_actions, task.max_steps)
        fresh.load_state_dict(copy.deepcopy(saved))  # as from a file: no tensor shared
        fresh.buffer = algo.buffer  # the same rollout
        fresh.update()
        results.append(_state(fresh))
    _assert_same(*results)


def test_an_update_stopped_midway_writes_its_set_back():
    """A generator closed mid-update (a batch's seed failing, a stopped run) leaves the layers
    holding what the set's steps made of them, and no set behind."""
    algo = _trained("TwoDoorKey", 2)
    steps = algo.update_steps()
    steps.send(plain_step(next(steps)))
    ws = algo.net.working
    assert ws is not None and len(ws.rest_cols) > 0
    copies = [[t.detach().clone() for t in part] for part in
              (ws.leaves, ws.rest, ws.exp_avgs, ws.rest_exp_avgs, ws.exp_avg_sqs, ws.rest_exp_avg_sqs)]
    steps.close()
    assert algo.net.working is None
    for i, layer in enumerate((algo.net.actor[0], algo.net.critic[0])):
        state = algo.optimizer.state[layer.weight]
        for whole, (at_cols, at_rest) in ((layer.weight.detach(), (copies[0], copies[1])),
                                          (state["exp_avg"], (copies[2], copies[3])),
                                          (state["exp_avg_sq"], (copies[4], copies[5]))):
            assert torch.equal(whole[:, ws.cols], at_cols[i]) and torch.equal(whole[:, ws.rest_cols], at_rest[i])


def test_a_forward_over_other_columns_during_an_update_of_the_set_is_refused():
    algo = _trained("TwoDoorKey", 1)
    cols = torch.arange(10)
    with working_set.working_set(algo.net, algo.optimizer, cols):
        assert algo.net.working is not None
        with pytest.raises(RuntimeError, match="all input columns"):
            algo.net.forward_encoded(torch.ones(2, *algo.net.encoded_shape(), dtype=torch.uint8))  # dense
        with pytest.raises(RuntimeError, match="other than its rollout's"):
            algo.net.working.take(torch.tensor([algo.net.enc.n_features - 1]))
        assert algo.net.working.take(cols.clone()) is algo.net.working.leaves  # the same columns
    assert algo.net.working is None


@pytest.mark.parametrize("clipping", [1e9, 0.05])
def test_ihacs_phase_i_steps_the_set_and_equals_the_whole_layers(monkeypatch, tmp_path, clipping):
    """Eq. 1's updates (``ihac.update_il``) step the working set too: a short TwoDoorKey IHAC run
    through both phases gives the same weights as the whole layers do, clipped or not."""
    import contextlib

    from ihac_cli.algos import ihac
    from ihac_cli.trainer import train

    calls, in_phase_i = _steps_of_the_set(monkeypatch), [0]

    @contextlib.contextmanager
    def counted(net, optimizer, cols):
        with working_set.working_set(net, optimizer, cols):
            in_phase_i[0] += net.working is not None
            yield

    monkeypatch.setattr(ihac, "working_set", counted)
    cfg = TrainConfig(env="TwoDoorKey", method="ihac", iterations=4, num_envs=2, trajectories_per_iteration=4,
                      llm_backend="oracle", eval_every=4, eval_episodes=1, final_eval_episodes=1,
                      max_grad_norm=clipping, il_max_grad_norm=clipping).validate()
    weights = []
    for dense in (False, True):
        if dense:
            _dense(monkeypatch)
            calls[0] = 0
        run = tmp_path / ("dense" if dense else "set")
        run.mkdir()
        train(cfg, run, progress=False)
        weights.append(torch.load(run / "checkpoints" / "latest.pt", weights_only=False)["algo"]["net"])
        assert (calls[0] == 0) == dense
        if not dense:
            assert in_phase_i[0] > 0  # eq. 1's updates stepped a set
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[1])


def test_a_layer_no_step_moves_gets_no_adam_state_as_with_the_whole_layers(monkeypatch, tmp_path):
    """Eq. 1's policy-only variant (NP+NS+IL) never gives the critic a gradient in phase I: after
    each of its updates Adam's state, which checkpoints hold, has no entry for the critic's
    layers, with the set or without, and the same floats in the entries it has."""
    from ihac_cli.algos import ihac
    from ihac_cli.trainer import train

    update_il, after = ihac.update_il, []

    def recorded(cfg, net, optimizer, buf, shuffler, train_value):
        out = update_il(cfg, net, optimizer, buf, shuffler, train_value)
        assert not train_value
        names = {id(p): n for n, p in net.named_parameters()}
        after.append({names[id(p)]: {k: v.clone() for k, v in st.items()} for p, st in optimizer.state.items()})
        return out

    monkeypatch.setattr(ihac, "update_il", recorded)
    cfg = TrainConfig(env="TwoDoorKey", method="ihac", variant="NP+NS+IL", iterations=4, num_envs=2,
                      trajectories_per_iteration=4, llm_backend="oracle", eval_every=4, eval_episodes=1,
                      final_eval_episodes=1, pretrain_fraction=0.75).validate()
    calls, runs = _steps_of_the_set(monkeypatch), []
    for dense in (False, True):
        if dense:
            _dense(monkeypatch)
        run = tmp_path / ("dense" if dense else "set")
        run.mkdir()
        after.clear()
        train(cfg, run, progress=False)
        runs.append(list(after))
    assert calls[0] > 0 and len(runs[0]) == len(runs[1]) >= 2
    for got, want in zip(*runs, strict=True):
        assert list(got) == list(want) and "critic.0.weight" not in want and "actor.0.weight" in want
        assert all(_same(got[n][k], want[n][k]) for n in want for k in want[n])
