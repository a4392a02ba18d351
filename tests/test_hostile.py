"""A hostile user's inputs through the CLI: every config field at its extremes, and every path
a user can name. Each ends in one ``error:`` line (exit 2) before anything is written where it
should not be, or works; none is a traceback, a run directory left behind by a value validation
could refuse, or a path outside the directory the user named (docs/reliability.md)."""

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
