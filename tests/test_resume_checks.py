"""--resume checks what it continues: damaged records and checkpoints are refused up front, a run
has one writer at a time, and only ihac's own temp files are ever deleted."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from ihac_cli import rundir
from ihac_cli.cli import app

runner = CliRunner()
ARGS = ["train", "--env", "SDK", "--seed", "1", "--iterations", "6", "--num-envs", "2", "--quiet",
        "--set", "trajectories_per_iteration=2", "--set", "eval_every=2", "--set", "eval_episodes=2",
        "--set", "checkpoint_every=2", "--set", "final_eval_episodes=3"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    assert runner.invoke(app, [*ARGS, "--runs-dir", str(base), "--run-name", "done"]).exit_code == 0
    return base / "done"


def _interrupted(finished, tmp_path):
    """The finished run as if killed after its last checkpoint, before result.json."""
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / "result.json").unlink()
    return run


def _resume(run):
    return runner.invoke(app, ["train", "--resume", str(run), "--quiet"])


def test_an_intact_interrupted_run_resumes_to_the_same_result(finished, tmp_path):
    run = _interrupted(finished, tmp_path)
    assert (resumed := _resume(run)).exit_code == 0, resumed.output
    assert json.loads((run / "result.json").read_text())["final_test"] == \
        json.loads((finished / "result.json").read_text())["final_test"]


@pytest.mark.parametrize("record", ["metrics.csv", "eval.csv"])
@pytest.mark.parametrize("damage", ["half", "rows", "empty"])
def test_a_damaged_record_is_refused_with_what_is_wrong(finished, tmp_path, record, damage):
    run = _interrupted(finished, tmp_path)
    path = run / record
    text = path.read_text()
    if damage == "half":
        path.write_text(text[: len(text) // 2])
    elif damage == "rows":
        lines = text.splitlines(keepends=True)
        path.write_text("".join(lines[:1] + lines[2:]))  # a row lost in the middle
    else:
        path.write_text("")
    result = _resume(run)
    assert result.exit_code == 2, result.output
    assert record in result.output and "does not match the checkpoint" in result.output
    assert "Traceback" not in result.output and not (run / "result.json").exists()
    assert path.read_text() != text or damage == "empty"  # nothing rewritten behind the user's back


@pytest.mark.parametrize("size", ["half", "empty"])
def test_a_damaged_best_checkpoint_is_refused_before_training_not_after(finished, tmp_path, size):
    run = _interrupted(finished, tmp_path)
    best = run / rundir.BEST
    data = best.read_bytes()
    best.write_bytes(data[: len(data) // 2] if size == "half" else b"")
    result = _resume(run)
    assert result.exit_code == 2, result.output
    assert "best.pt is damaged" in " ".join(result.output.split()) and "Traceback" not in result.output
    best.unlink()  # the advice works: without it the run finishes
    assert _resume(run).exit_code == 0


def test_a_run_has_one_writer_at_a_time(finished, tmp_path):
    run = _interrupted(finished, tmp_path)
    with rundir.exclusive(run):
        result = _resume(run)
        assert result.exit_code == 2 and "in use by another ihac process" in " ".join(result.output.split())
    assert _resume(run).exit_code == 0  # released with its holder


def test_resume_deletes_only_ihacs_own_temp_files(finished, tmp_path):
    run = _interrupted(finished, tmp_path)
    ours = [run / ".metrics.csv.ab12cd_9.tmp", run / "checkpoints" / ".latest.pt.x1y2z3w4.tmp"]
    theirs = [run / ".notes.tmp", run / "mine" / ".draft.tmp", run / ".metrics.csv.tmp", run / "checkpoints" / ".x.tmp"]
    for path in ours + theirs:
        path.parent.mkdir(exist_ok=True)
        path.write_text("x")
    assert _resume(run).exit_code == 0
    assert not any(p.exists() for p in ours)
    assert all(p.read_text() == "x" for p in theirs)
