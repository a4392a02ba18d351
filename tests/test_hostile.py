"""A hostile user's inputs through the CLI: every config field at its extremes, and every path
a user can name. Each ends in one ``error:`` line (exit 2) before anything is written where it
should not be, or works; none is a traceback, a run directory left behind by a value validation
could refuse, or a path outside the directory the user named (docs/reliability.md)."""

import json

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app

runner = CliRunner()


def _refused(result, *words, after_start=False):
    """One error line, exit 2; ``after_start``: a run that began (its 'run directory:' line first)."""
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    lines = [line for line in result.output.splitlines() if line.strip()]
    if after_start:
        assert lines[0].startswith("run directory:"), result.output
        lines = [line for line in lines if line.startswith("error: ")]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def _train(tmp_path, *args):
    runs = tmp_path / "runs"
    return runs, runner.invoke(app, ["train", "--env", "SDK", "--runs-dir", str(runs), "--quiet",
                                     "--iterations", "1", "--num-envs", "1", *args])


@pytest.mark.parametrize("pair", ["iterations=inf", "seed=-inf", "eval_every=inf", "llm_samples=inf"])
def test_an_int_field_given_an_infinity_is_one_line(tmp_path, pair):
    runs, result = _train(tmp_path, "--set", pair)  # was: internal error (OverflowError)
    _refused(result, pair.split("=")[0], "expects a int")
    assert not runs.exists()


@pytest.mark.parametrize("pair", [
    "entropy_coef=nan", "value_coef=inf", "kl_target_coef=nan", "q_max=-inf", "il_max_grad_norm=nan",
    "anchor_kl_coef=nan", "aux_kl_coef=nan", "ks_init=inf", "llm_timeout=nan", "max_grad_norm=inf",
    "clip=1e308", "q_max=1e308", "entropy_coef=1e300",  # finite in Python, infinite in float32
    "kl_target_coef=-1", "q_max=0", "il_max_grad_norm=-1", "ks_min=-1", "llm_timeout=0", "llm_max_retries=-1",
    "adam_eps=1e-300", "teacher_smoothing=1e-300",  # 0 in float32: NaN in training
])
def test_a_float_field_that_cannot_work_is_refused_before_the_run_directory(tmp_path, pair):
    # Each was accepted: a NaN passes `< 0`, and most crashed mid-run (internal error) after
    # the run directory was made, or trained on nonsense (a negative KL coefficient).
    runs, result = _train(tmp_path, "--method", "ihac", "--llm", "oracle", "--set", pair)
    _refused(result, pair.split("=")[0])
    assert not runs.exists()


@pytest.mark.parametrize("pair", [
    f"seed={2**63}", "torch_threads=1e12", "num_envs=1e12", "hidden=1e12", "trajectories_per_iteration=1e12",
    "steps_per_iteration=1e12",
])
def test_a_size_that_cannot_fit_is_refused_before_the_run_directory(tmp_path, pair):
    # Was: an internal error or "the environment failed (... can't allocate memory ...)" after
    # the run directory existed (or, below the allocator's limit, memory exhausted).
    runs = tmp_path / "runs"
    args = ["train", "--env", "SDK", "--runs-dir", str(runs), "--quiet", "--iterations", "1", "--set", pair]
    _refused(runner.invoke(app, args), pair.split("=")[0] if "traj" not in pair and "steps" not in pair else "rollout")
    assert not runs.exists()


def test_training_that_diverges_ends_in_one_line_naming_the_cause(tmp_path, tiny_train_args):
    # A learning rate no check can bound: was an internal error (RuntimeError: probability
    # tensor contains inf or nan) from the next rollout or evaluation.
    runs, result = _train(tmp_path, *tiny_train_args[4:], "--set", "learning_rate=1e12")
    line = _refused(result, "diverged", "learning_rate", after_start=True)
    assert "iteration 1" in line


@pytest.mark.parametrize("name", ["../escape", "a/../../escape", "/ABS", ".", "x" * 300, "a\0b"])
def test_a_run_name_outside_runs_dir_is_refused(tmp_path, name):
    # ../escape and an absolute name made the run outside --runs-dir; '.' advised
    # '--resume RUNS_DIR'; an over-long name or a NUL was an internal error.
    name = name.replace("/ABS", str(tmp_path / "abs"))
    runs, result = _train(tmp_path, "--run-name", name)
    _refused(result, "run name", str(runs))
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_run_name_that_is_a_file_says_so(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "notes").write_text("mine")
    _, result = _train(tmp_path, "--run-name", "notes")
    assert "--resume" not in _refused(result, "not a directory")
    assert (tmp_path / "runs" / "notes").read_text() == "mine"


def test_a_sweep_grid_whose_values_leave_the_sweep_directory_is_refused(tmp_path):
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"base": {"env": "SDK", "iterations": 1}, "grid": {"llm_model": ["a/../../../out"]}}))
    sweep = tmp_path / "sweeps" / "s"
    result = runner.invoke(app, ["sweep", "--grid", str(grid), "--sweep-dir", str(sweep)])
    _refused(result, "climbs out")
    assert not (tmp_path / "sweeps").exists() and not (tmp_path / "out").exists()


def test_a_sweep_dir_that_is_a_file_is_one_line(tmp_path):
    (tmp_path / "f").write_text("mine")
    result = runner.invoke(app, ["ablate", "--env", "SDK", "--seeds", "0", "--variant", "Base", "--llm", "oracle",
                                 "--iterations", "1", "--sweep-dir", str(tmp_path / "f")])
    _refused(result, "not a directory")  # was: internal error (FileExistsError)
    assert (tmp_path / "f").read_text() == "mine"


def test_archive_and_report_refuse_an_out_that_cannot_hold_them(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    (tmp_path / "f").write_text("mine")
    _refused(runner.invoke(app, ["archive", str(runs), "--out", str(runs)]), "itself")  # was: 'archived' onto itself
    _refused(runner.invoke(app, ["archive", str(runs), "--out", str(tmp_path / "f")]), "not a directory")
    # report: was an internal error (FileExistsError)
    _refused(runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path / "f")]), "not a directory")
    assert (tmp_path / "f").read_text() == "mine"


def test_llm_export_refuses_a_directory_and_never_replaces_a_set(tmp_path):
    cache = tmp_path / "cache"
    _refused(runner.invoke(app, ["llm", "export", "--out", str(tmp_path), "--llm-cache", str(cache)]),
             "is a directory", "answers.jsonl.gz")
    old = tmp_path / "set.jsonl"
    old.write_text("an answer set runs were trained on\n")  # was: overwritten by the next export
    _refused(runner.invoke(app, ["llm", "export", "--out", str(old), "--llm-cache", str(cache)]), "already exists")
    assert old.read_text() == "an answer set runs were trained on\n"
