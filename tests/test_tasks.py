"""The task contract: registry, names, presets, and the pieces every task must provide."""

import numpy as np
import pytest

from ihac_cli.config import family_preset, resolve_config
from ihac_cli.envs import Option, all_tasks, get_task, task_names
from ihac_cli.errors import UserError


def test_the_four_minigrid_tasks_are_registered():
    minigrid = [t.name for t in all_tasks() if t.family == "minigrid"]
    assert minigrid == ["SimpleDoorKey", "TwoDoorKey", "KeyInBox", "RandomBoxKey"]
    assert set(minigrid) <= set(task_names())


@pytest.mark.parametrize("alias,name", [
    ("SimpleDoorKey", "SimpleDoorKey"), ("simpledoorkey", "SimpleDoorKey"), ("SDK", "SimpleDoorKey"),
    ("sdk", "SimpleDoorKey"), ("TDK", "TwoDoorKey"), ("kib", "KeyInBox"), ("RBK", "RandomBoxKey"),
    ("MiniGrid", "SimpleDoorKey"), ("minigrid", "SimpleDoorKey"),
])
def test_names_are_case_insensitive_with_abbreviations(alias, name):
    assert get_task(alias).name == name


def test_unknown_task_error_lists_valid_names():
    with pytest.raises(UserError) as info:
        get_task("DoorKeyz")
    msg = str(info.value)
    assert "DoorKeyz" in msg and "\n" not in msg
    for name in ("SimpleDoorKey", "TwoDoorKey", "KeyInBox", "RandomBoxKey", "SDK", "minigrid"):
        assert name in msg


@pytest.mark.parametrize("task", all_tasks(), ids=lambda t: t.name)
def test_every_task_provides_the_contract(task):
    env = task.make_env()
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert env.action_space.n == task.n_actions
    text = task.trans(obs)
    assert text and text.endswith(".")
    assert text.startswith("Agent sees ") or task.family == "nethack"  # NetHack: the language wrapper's lines
    offered = task.options(obs)
    assert offered and ("explore" in [o.label for o in offered] or task.family == "nethack")  # NetHack: moves
    assert [o.label for o in offered] == task.text_options(text)
    if task.family == "minigrid":
        assert task.n_actions == 6 and ", holds " in text and offered[0] == Option("explore", None, "explore")
    assert len({o.label for o in offered}) == len(offered)
    for option in offered:
        dist = task.action_net(option, obs)
        assert dist.shape == (task.n_actions,) and np.isclose(dist.sum(), 1.0) and (dist >= 0).all()
    assert task.expert(obs) in offered
    assert task.is_success({"success": True}) and not task.is_success({})
    assert env.unwrapped.max_steps == task.max_steps
    env.close()


def test_minigrid_preset_comes_from_the_paper_table_2():
    preset = family_preset("minigrid")
    assert preset == {
        "trajectories_per_iteration": 10, "epochs": 3, "minibatch_size": 128, "entropy_coef": 0.001,
        "value_coef": 0.5, "gamma": 0.99, "learning_rate": 0.001, "clip": 0.2, "max_grad_norm": 0.5,
        "eval_every": 20, "eval_episodes": 5, "alpha": 0.25, "kl_target_coef": 0.5, "il_max_grad_norm": 0.5,
        "q_max": 2.0, "lambda_decay": 0.99, "lambda_interval": 10, "pretrain_fraction": 0.10,
    }
    cfg = resolve_config(env="KIB")
    assert cfg.env == "KeyInBox" and cfg.learning_rate == 0.001 and cfg.eval_every == 20


def test_explicit_values_win_over_the_preset():
    assert resolve_config(env="SDK", learning_rate=3e-4).learning_rate == 3e-4
