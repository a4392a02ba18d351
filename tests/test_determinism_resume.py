"""Same seed and config give identical runs; a run killed with SIGKILL resumes exactly."""

import csv
import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.trainer import TIMING_COLUMNS

runner = CliRunner()
ARGS = ["train", "--env", "SDK", "--seed", "3", "--num-envs", "2", "--quiet",
        "--set", "trajectories_per_iteration=3", "--set", "eval_every=4", "--set", "eval_episodes=2",
        "--set", "checkpoint_every=2", "--set", "final_eval_episodes=5"]
# IHAC with every opt-in hand-over remedy: the frozen phase-I actor must survive a resume too;
# and a systematically noisy teacher, whose count of the prompts it made wrong must too.
IHAC_REMEDIES = ["--method", "ihac", "--llm", "oracle", "--set", "pretrain_fraction=0.2", "--set", "critic_warmup=3",
                 "--set", "critic_refit_epochs=2", "--set", "anchor_kl_coef=0.5", "--set", "anchor_kl_iterations=20",
                 "--set", "teacher_noise=0.3", "--set", "teacher_noise_kind=systematic"]

# Crafter: pickled envs mid-episode, fixed-length rollouts, IHAC with the oracle, PPG's
# auxiliary phase (its kept rollouts and its own Adam state go through the checkpoints).
CRAFTER = ["--env", "MSP", "--method", "ihac", "--llm", "oracle", "--set", "steps_per_iteration=16",
           "--set", "pretrain_fraction=0.2", "--set", "aux_every=3", "--set", "aux_epochs=2"]

# NetHack: NLE envs cannot be pickled; the checkpoint replays each game from its seeds.
NETHACK = ["--env", "Monster", "--method", "ihac", "--llm", "oracle", "--set", "pretrain_fraction=0.2"]


def _rows(path):
    with path.open() as fh:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(fh)]


def _weights(run):
    return torch.load(run / "checkpoints/latest.pt", weights_only=False)["algo"]["net"]


def test_same_seed_and_config_give_identical_metrics(tmp_path):
    for name in ("a", "b"):
        result = runner.invoke(app, [*ARGS, "--iterations", "6", "--runs-dir", str(tmp_path), "--run-name", name])
        assert result.exit_code == 0, result.output
    a, b = tmp_path / "a", tmp_path / "b"
    assert _rows(a / "metrics.csv") == _rows(b / "metrics.csv")
    assert _rows(a / "eval.csv") == _rows(b / "eval.csv")
    wa, wb = _weights(a), _weights(b)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    other = runner.invoke(app, [*ARGS[:4], "4", *ARGS[5:], "--iterations", "6", "--runs-dir", str(tmp_path),
                                "--run-name", "c"])
    assert other.exit_code == 0
    assert _rows(tmp_path / "c" / "metrics.csv") != _rows(a / "metrics.csv")


# The default run keeps the PPO case; the other families' resumes are also checked exactly by
# the env-failure test below (its crafter case) and test_three_random_kills_lose_nothing.
SLOW = pytest.mark.slow


@pytest.mark.parametrize("extra", [[], pytest.param(IHAC_REMEDIES, marks=SLOW), pytest.param(CRAFTER, marks=SLOW),
                                   pytest.param(NETHACK, marks=SLOW)], ids=["ppo", "ihac-remedies", "crafter", "nethack"])
def test_resume_after_sigkill_loses_and_duplicates_no_row(tmp_path, extra):
    iterations = "24"  # the kill lands after iteration 6: 18 iterations to resume
    proc = subprocess.Popen([sys.executable, "-m", "ihac_cli.cli", *ARGS, *extra, "--iterations", iterations,
                             "--runs-dir", str(tmp_path), "--run-name", "killed"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = tmp_path / "killed"
    deadline = time.time() + 120
    while time.time() < deadline:
        if (run / "checkpoints/latest.pt").exists() and len((run / "metrics.csv").read_text().splitlines()) > 6:
            break
        time.sleep(0.02)
    time.sleep(0.15)  # land somewhere between two checkpoints
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (run / "result.json").exists(), "run finished before it could be killed"
    noisy = "teacher_noise=0.3" in extra
    if noisy:  # the count of prompts the noise changed is in the checkpoint; an older one has none
        assert torch.load(run / "checkpoints/latest.pt", weights_only=False)["progress"]["noise_met"]
        older = tmp_path / "older"
        shutil.copytree(run, older)
        ckpt = torch.load(older / "checkpoints/latest.pt", weights_only=False)
        del ckpt["progress"]["noise_met"]
        torch.save(ckpt, older / "checkpoints/latest.pt")
        assert runner.invoke(app, ["train", "--resume", str(older), "--quiet"]).exit_code == 0
        assert json.loads((older / "result.json").read_text())["noise_prompts"] is None
    resumed = runner.invoke(app, ["train", "--resume", str(run), "--quiet"])
    assert resumed.exit_code == 0, resumed.output
    whole = runner.invoke(app, [*ARGS, *extra, "--iterations", iterations, "--runs-dir", str(tmp_path),
                                "--run-name", "whole"])
    assert whole.exit_code == 0
    killed_rows = _rows(run / "metrics.csv")
    assert [int(r["iteration"]) for r in killed_rows] == list(range(1, int(iterations) + 1))
    assert killed_rows == _rows(tmp_path / "whole" / "metrics.csv")
    assert _rows(run / "eval.csv") == _rows(tmp_path / "whole" / "eval.csv")
    assert not list(run.rglob("*.tmp"))
    done = [json.loads((d / "result.json").read_text()) for d in (run, tmp_path / "whole")]
    assert done[0]["final_test"] == done[1]["final_test"] and done[0]["best_test"] == done[1]["best_test"]
    assert done[0]["noise_prompts"] == done[1]["noise_prompts"]
    assert done[0]["teacher_agreement"] == done[1]["teacher_agreement"]
    if noisy:
        assert done[0]["noise_prompts"]["met"] > 0


@pytest.mark.parametrize("errno_name", ["ENOSPC", "EIO"])
def test_a_full_disk_mid_run_is_one_line_and_the_run_resumes_exactly(tmp_path, monkeypatch, errno_name):
    """A write fails mid-run: one clear error, the previous metrics, evaluations and
    checkpoint intact; once space is back, --resume gives the uninterrupted run's rows."""
    import errno
    import os as os_module

    from ihac_cli import atomic

    args = [*ARGS, "--iterations", "8", "--runs-dir", str(tmp_path)]
    real_fsync, calls = os_module.fsync, {"n": 0}

    def failing_fsync(fd):
        calls["n"] += 1
        if calls["n"] == 9:  # partway through the run's writes
            raise OSError(getattr(errno, errno_name), os_module.strerror(getattr(errno, errno_name)))
        return real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", failing_fsync)
    died = runner.invoke(app, [*args, "--run-name", "full"])
    run = tmp_path / "full"
    assert died.exit_code == 2 and "cannot write" in died.output and "--resume" in died.output, died.output
    assert len([line for line in died.output.splitlines() if line.startswith("error:")]) == 1
    assert not list(run.rglob("*.tmp")) and not (run / "result.json").exists()
    kept = _rows(run / "metrics.csv")
    assert kept and torch.load(run / "checkpoints/latest.pt", weights_only=False)["progress"]["iteration"] >= 2
    monkeypatch.setattr(atomic.os, "fsync", real_fsync)  # space is back
    assert runner.invoke(app, ["train", "--resume", str(run), "--quiet"]).exit_code == 0
    whole = runner.invoke(app, [*args, "--run-name", "whole"])
    assert whole.exit_code == 0
    assert _rows(run / "metrics.csv") == _rows(tmp_path / "whole" / "metrics.csv")
    assert _rows(run / "eval.csv") == _rows(tmp_path / "whole" / "eval.csv")


def _resolve(path: str):
    try:
        return importlib.import_module(path)
    except ModuleNotFoundError:
        module, _, attr = path.rpartition(".")
        return getattr(importlib.import_module(module), attr)


# The real upstream call that fails: a MiniGrid step, a NetHack game's step, a Crafter world
# that fails to generate (at a reset: an episode's autoreset, an evaluation or the final test).
FAULTS = [([], "minigrid.minigrid_env.MiniGridEnv", "step"),
          pytest.param(NETHACK, "minihack.envs.room.MiniHackRoom", "step", marks=SLOW),  # 25 s
          (CRAFTER, "crafter.worldgen", "generate_world")]


@pytest.mark.parametrize("extra, where, name", FAULTS, ids=["minigrid", "nethack", "crafter-worldgen"])
def test_an_env_failing_mid_run_is_one_line_and_the_run_resumes_exactly(tmp_path, monkeypatch, extra, where, name):
    owner = _resolve(where)
    real, calls = getattr(owner, name), {"n": 0, "fail_at": 0}

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == calls["fail_at"]:
            raise RuntimeError("the game process died")
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, failing)
    args = [*ARGS, *extra, "--iterations", "12", "--runs-dir", str(tmp_path)]
    whole = runner.invoke(app, [*args, "--run-name", "whole"])
    assert whole.exit_code == 0, whole.output
    calls["n"], calls["fail_at"] = 0, calls["n"] * 6 // 10  # 60% of the way through the run's calls
    died = runner.invoke(app, [*args, "--run-name", "failed"])
    run = tmp_path / "failed"
    errors = [line for line in died.output.splitlines() if line.startswith("error:")]
    assert died.exit_code == 2 and len(errors) == 1, died.output
    assert "RuntimeError: the game process died" in errors[0] and f"ihac train --resume {run}" in errors[0]
    assert "Traceback" not in died.output
    assert (run / "config.json").exists() and (run / "metrics.csv").exists() and not (run / "result.json").exists()
    calls["fail_at"] = 0
    assert runner.invoke(app, ["train", "--resume", str(run), "--quiet"]).exit_code == 0
    assert _rows(run / "metrics.csv") == _rows(tmp_path / "whole" / "metrics.csv")
    assert _rows(run / "eval.csv") == _rows(tmp_path / "whole" / "eval.csv")
    done = [json.loads((d / "result.json").read_text()) for d in (run, tmp_path / "whole")]
    assert done[0]["final_test"] == done[1]["final_test"]


def _soak(tmp_path, kills: int, iterations: int, seed: int = 0) -> None:
    """Kill `ihac train` with SIGKILL at `kills` random moments (during checkpoints and CSV
    writes too), resuming after each; the result must equal the uninterrupted run row for row.

    The moments are drawn in progress, not wall time: kill k waits until metrics.csv holds a
    random number of rows, then a random fraction of a second more. A wall-clock draw let a fast
    machine finish the run before the second kill."""
    import random

    rng = random.Random(seed)
    run = tmp_path / "soaked"
    cmd = [sys.executable, "-m", "ihac_cli.cli", *ARGS, "--iterations", str(iterations), "--runs-dir", str(tmp_path),
           "--run-name", "soaked"]
    targets = sorted(rng.sample(range(1, int(iterations * 0.8)), kills))

    def rows_written() -> int:
        try:
            return max((run / "metrics.csv").read_bytes().count(b"\n") - 1, 0)
        except FileNotFoundError:
            return 0

    survived = 0
    for k, target in enumerate(targets):
        proc = subprocess.Popen(cmd if k == 0 else [sys.executable, "-m", "ihac_cli.cli", "train", "--resume",
                                                    str(run), "--quiet"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120.0
        while rows_written() < target and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.05))  # land anywhere in an iteration: a checkpoint, a CSV write
        if proc.poll() is not None:
            break  # it finished (or failed) before this kill
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        survived += 1
    finishing = runner.invoke(app, ["train", "--resume", str(run), "--quiet"] if run.exists() else
                              [*ARGS, "--iterations", str(iterations), "--runs-dir", str(tmp_path), "--run-name", "soaked"])
    assert finishing.exit_code == 0, finishing.output
    whole = runner.invoke(app, [*ARGS, "--iterations", str(iterations), "--runs-dir", str(tmp_path), "--run-name", "whole"])
    assert whole.exit_code == 0
    assert survived == kills, "the run finished before it could be killed"
    assert _rows(run / "metrics.csv") == _rows(tmp_path / "whole" / "metrics.csv")
    assert _rows(run / "eval.csv") == _rows(tmp_path / "whole" / "eval.csv")
    assert not list(run.rglob("*.tmp"))


def test_three_random_kills_lose_nothing(tmp_path):
    _soak(tmp_path, kills=3, iterations=40)


@pytest.mark.slow
def test_twenty_random_kills_lose_nothing(tmp_path):
    _soak(tmp_path, kills=20, iterations=600, seed=1)
