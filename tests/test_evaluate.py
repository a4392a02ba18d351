"""The evaluation protocol: layouts redrawn at every evaluation from a held-out range that
training never touches, a fixed final test set, batched policy evaluation."""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ihac_cli.algos.networks import ActorCritic
from ihac_cli.cli import app
from ihac_cli.envs import get_task
from ihac_cli.evaluate import (
    FINAL_RANGE,
    HELD_OUT_RANGE,
    evaluate_policy,
    final_seeds,
    periodic_seeds,
    summarize,
)
from ihac_cli.runstate import env_seeds

runner = CliRunner()


def test_periodic_layouts_are_redrawn_reproducibly_and_never_the_final_set():
    a = periodic_seeds(1_000_000, run_seed=3, iteration=20, episodes=5)
    assert a == periodic_seeds(1_000_000, run_seed=3, iteration=20, episodes=5)
    assert a != periodic_seeds(1_000_000, run_seed=3, iteration=40, episodes=5)
    assert a != periodic_seeds(1_000_000, run_seed=4, iteration=20, episodes=5)
    draws = {s for it in range(0, 5000, 20) for s in periodic_seeds(1_000_000, 0, it, 5)}
    assert len(draws) > 1200  # 250 evaluations x 5 layouts, nearly all distinct
    assert all(1_000_000 + FINAL_RANGE <= s < 1_000_000 + HELD_OUT_RANGE for s in draws)
    assert final_seeds(1_000_000, 200) == list(range(1_000_000, 1_000_200))


def test_training_env_seeds_avoid_the_held_out_range():
    first = env_seeds(0, 4)
    assert first == env_seeds(0, 4)  # unchanged where there is nothing to avoid
    held = (first[1], first[1] + 1)
    moved = env_seeds(0, 4, held)
    assert moved[0] == first[0] and moved[2:] == first[2:] and moved[1] != first[1]
    assert not held[0] <= moved[1] < held[1]


def test_summary_reports_steps_over_all_and_over_successful_episodes():
    stats = summarize([10, 100, 30, 100], [0.9, 0.0, 0.7, 0.0], [True, False, True, False])
    assert stats["avg_steps"] == 60 and stats["avg_steps_success"] == 20
    assert stats["success_rate"] == 0.5 and abs(stats["success_se"] - 0.25) < 1e-12
    assert np.isnan(summarize([5], [0.0], [False])["avg_steps_success"])


def test_batched_evaluation_does_not_depend_on_the_batch_size_when_deterministic():
    task = get_task("SDK")
    torch.manual_seed(0)
    net = ActorCritic((10, 10, 4), task.n_actions)
    seeds = final_seeds(1_000_000, 12)
    one = evaluate_policy(task, net, seeds, deterministic=True, batch=1)
    many = evaluate_policy(task, net, seeds, deterministic=True, batch=5)
    assert one == many
    assert evaluate_policy(task, net, seeds, sample_seed=7) == evaluate_policy(task, net, seeds, sample_seed=7)


def test_a_finished_run_carries_its_final_and_best_test(tmp_path, tiny_train_args):
    result = runner.invoke(app, ["train", "--env", "SDK", "--runs-dir", str(tmp_path), *tiny_train_args])
    assert result.exit_code == 0, result.output
    run = tmp_path / "SimpleDoorKey-ppo-seed0"
    res = json.loads((run / "result.json").read_text())
    for key in ("final_test", "best_test"):
        test = res[key]
        assert test["test_episodes"] == 3 and 0 <= test["success_rate"] <= 1 and "success_se" in test
    assert res["final_test"]["checkpoint"] == "latest" and res["final_test"]["iteration"] == 3
    assert "final test, last checkpoint (3 held-out layouts)" in result.output
    assert f"next: ihac eval {run}" in result.output
    header = (run / "eval.csv").read_text().splitlines()[0].split(",")
    assert {"avg_steps_success", "success_se"} <= set(header)
    # ihac eval's default layouts are the final test set: the same numbers for the same checkpoint.
    ev = runner.invoke(app, ["eval", str(run), "--episodes", "3", "--checkpoint", "latest", "--json"])
    assert ev.exit_code == 0, ev.output
    assert json.loads(ev.output)["episodes"] == 3


_FAMILIES = {
    "minigrid": ["--env", "SDK", "--method", "ihac", "--llm", "oracle", "--iterations", "6", "--num-envs", "2",
                 "--set", "trajectories_per_iteration=2", "--set", "eval_every=2", "--set", "final_eval_episodes=6"],
    "nethack": ["--env", "LavaCross", "--iterations", "4", "--num-envs", "2", "--set", "trajectories_per_iteration=2",
                "--set", "eval_every=2", "--set", "eval_episodes=2", "--set", "final_eval_episodes=3"],
    "crafter": ["--env", "MSP", "--iterations", "2", "--num-envs", "2", "--set", "steps_per_iteration=16",
                "--set", "eval_every=1", "--set", "eval_episodes=1", "--set", "final_eval_episodes=2"],
    "crafter-impala": ["--env", "MSP", "--iterations", "1", "--num-envs", "1", "--set", "network=impala",
                       "--set", "steps_per_iteration=8", "--set", "eval_episodes=1", "--set", "final_eval_episodes=1"],
}


@pytest.mark.parametrize("family", [pytest.param(f, marks=pytest.mark.slow) if f == "crafter-impala" else f
                                    for f in _FAMILIES])  # impala: 20 s, and test_crafter trains it end to end
def test_ihac_eval_with_no_flags_replays_the_runs_own_final_test(tmp_path, family):
    """One evaluator: ``ihac eval RUN`` plays result.json's final test exactly (the same
    layouts, episodes, sampling seed and determinism), and ``--checkpoint best`` its best test."""
    args = ["train", *_FAMILIES[family], "--quiet", "--runs-dir", str(tmp_path), "--run-name", "r"]
    assert (trained := runner.invoke(app, args)).exit_code == 0, trained.output
    run = tmp_path / "r"
    result = json.loads((run / "result.json").read_text())
    for checkpoint, key in (("latest", "final_test"), ("best", "best_test")):
        replay = runner.invoke(app, ["eval", str(run), "--checkpoint", checkpoint, "--json"])
        assert replay.exit_code == 0, replay.output
        stats = json.loads(replay.output)
        recorded = result[key]
        assert stats.pop("episodes") == recorded["test_episodes"]
        assert stats == {k: v for k, v in recorded.items() if k not in ("checkpoint", "iteration", "env_steps",
                                                                         "test_episodes")}
    other = json.loads(runner.invoke(app, ["eval", str(run), "--json", "--seed", "5", "--episodes", "2"]).output)
    assert other["episodes"] == 2
