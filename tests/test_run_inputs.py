"""A run records the content hash of every input it reads (its answer set, its prompt template)
in config.json, and --resume refuses one that changed since with one line naming the file."""

import hashlib
import json

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.errors import UserError

from .answer_sets import sdk_entries, write_set

runner = CliRunner()


def _config(run):
    return json.loads((run / "config.json").read_text())


def _new_run(tmp_path, answers, name):
    """A run directory as 'ihac train' makes it, not trained yet (as if killed at once)."""
    from ihac_cli import rundir
    from ihac_cli.config import TrainConfig

    cfg = TrainConfig(env="SimpleDoorKey", method="ihac", llm_backend=f"answers:{answers}").validate()
    return rundir.create_run_dir(tmp_path / "runs", name, cfg)


def test_a_run_records_the_content_hash_of_its_answer_set_and_prompt_whatever_the_path(tmp_path):
    entries = sdk_entries()[:3]
    a, b = tmp_path / "a.jsonl", tmp_path / "elsewhere" / "b.jsonl.gz"
    b.parent.mkdir()
    head = write_set(a, entries)
    write_set(b, entries)
    ra, rb = _new_run(tmp_path, a, "a"), _new_run(tmp_path, b, "b")
    ia, ib = _config(ra)["inputs"], _config(rb)["inputs"]
    assert ia["llm_answers"]["sha256"] == ib["llm_answers"]["sha256"] == head["sha256"]
    assert ia["llm_answers"]["file_sha256"] == hashlib.sha256(a.read_bytes()).hexdigest() != ib["llm_answers"]["file_sha256"]
    assert ia["llm_answers"]["path"] == str(a.resolve())
    from ihac_cli.llm import prompts

    template = prompts.PROMPTS_DIR.joinpath("SimpleDoorKey.toml")
    assert ia["prompt_template"]["sha256"] == hashlib.sha256(template.read_bytes()).hexdigest()


def test_resume_refuses_an_answer_set_replaced_at_the_same_path(tmp_path):
    path = tmp_path / "set.jsonl"
    write_set(path, sdk_entries()[:3])
    run = _new_run(tmp_path, path, "r")
    write_set(path, sdk_entries()[:2])  # another set at the same path
    result = runner.invoke(app, ["train", "--resume", str(run)])
    assert result.exit_code == 2, result.output
    assert str(path.resolve()) in result.output and "changed since" in result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error")]
    assert len(errors) == 1 and "put the original back" in errors[0], result.output
    assert not (run / "metrics.csv").exists()


def test_resume_refuses_a_changed_prompt_template(tmp_path, monkeypatch):
    from ihac_cli import rundir
    from ihac_cli.llm import prompts

    folder = tmp_path / "prompts"
    folder.mkdir()
    source = prompts.PROMPTS_DIR.joinpath("SimpleDoorKey.toml").read_bytes()
    (folder / "SimpleDoorKey.toml").write_bytes(source)
    monkeypatch.setattr(prompts, "PROMPTS_DIR", folder)
    path = tmp_path / "set.jsonl"
    write_set(path, sdk_entries()[:1])
    run = _new_run(tmp_path, path, "p")
    cfg = rundir.load_run_config(run)
    rundir.check_inputs(run, cfg)  # unchanged: fine
    (folder / "SimpleDoorKey.toml").write_bytes(source.replace(b"open the door", b"open the window"))
    with pytest.raises(UserError, match=r"prompt template .*SimpleDoorKey.toml changed since"):
        rundir.check_inputs(run, cfg)


def test_a_run_recorded_before_inputs_were_resumes_unchecked(tmp_path):
    from ihac_cli import rundir

    path = tmp_path / "set.jsonl"
    write_set(path, sdk_entries()[:3])
    run = _new_run(tmp_path, path, "old")
    meta = _config(run)
    del meta["inputs"]
    (run / "config.json").write_text(json.dumps(meta))
    write_set(path, sdk_entries()[:2])
    rundir.check_inputs(run, rundir.load_run_config(run))  # nothing recorded, nothing to refuse
