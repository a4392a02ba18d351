"""scripts/working_set_sizes.py: the first layers' columns with non-zero Adam moments in a run's checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

from ihac_cli.config import TrainConfig
from ihac_cli.trainer import train

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "working_set_sizes.py"


def _run(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True)


def test_it_counts_the_columns_with_a_non_zero_moment(tmp_path):
    run = tmp_path / "runs" / "tdk"
    run.mkdir(parents=True)
    cfg = TrainConfig(env="TwoDoorKey", method="ppo", iterations=2, num_envs=2, trajectories_per_iteration=2,
                      llm_backend="oracle", eval_every=2, eval_episodes=1, final_eval_episodes=1, checkpoint_every=1).validate()
    train(cfg, run, progress=False)
    out = _run(tmp_path / "runs", "--json", tmp_path / "sizes.json")
    assert out.returncode == 0, out.stderr
    sizes = json.loads((tmp_path / "sizes.json").read_text())[str(run)]
    algo = torch.load(run / "checkpoints" / "latest.pt", weights_only=False)["algo"]
    moments = algo["optimizer"]["state"][0]  # actor.0.weight, the network's first parameter
    want = int(((moments["exp_avg"] != 0).any(0) | (moments["exp_avg_sq"] != 0).any(0)).sum())
    assert sizes["iteration"] == 2 and sizes["inputs"] == 6084
    assert 0 < sizes["actor.0.weight"] == want <= sizes["either"] < 6084
    assert f"{sizes['either']:,} of 6,084 columns" in out.stdout


def test_a_damaged_checkpoint_or_none_is_a_one_line_error(tmp_path):
    assert "no checkpoints/latest.pt" in _run(tmp_path).stderr
    bad = tmp_path / "r" / "checkpoints"
    bad.mkdir(parents=True)
    (bad / "latest.pt").write_bytes(b"not a checkpoint")
    out = _run(tmp_path)
    assert out.returncode == 1 and "not a readable ihac checkpoint" in out.stderr and "Traceback" not in out.stderr


class _Planted:
    """A checkpoint that would write a file when unpickled, were it run as code."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (Path.write_text, (self.target, "ran"))


def test_a_checkpoint_is_read_as_data_and_nothing_in_it_runs(tmp_path):
    target = tmp_path / "planted"
    run = tmp_path / "r"
    (run / "checkpoints").mkdir(parents=True)
    moments = {"step": torch.tensor(3.0), "exp_avg": torch.zeros(64, 10), "exp_avg_sq": torch.zeros(64, 10)}
    moments["exp_avg_sq"][:, 2] = 1.0
    torch.save({"algo": {"net": {"actor.0.weight": torch.zeros(64, 10), "critic.0.weight": torch.zeros(64, 10)},
                         "optimizer": {"state": {0: moments}, "param_groups": []}},
                "envs": _Planted(target), "progress": {"iteration": 7}}, run / "checkpoints" / "latest.pt")
    out = _run(tmp_path)
    assert out.returncode == 0, out.stderr
    assert not target.exists()  # the planted call was never made
    assert "iteration 7, 1 of 10 columns (10%); actor 1, critic 0" in out.stdout
