"""The benchmarks end a mistake in their input as one line (``benchmarks/_entry.py``), as the
``ihac`` commands do, also when the mistake surfaces in a worker process."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("_entry", ROOT / "benchmarks" / "_entry.py")
entry = importlib.util.module_from_spec(spec)
spec.loader.exec_module(entry)


class UserError(Exception):  # matched by name: a worker's may come from another checkout's ihac_cli
    pass


def _exit(fn, capsys):
    with pytest.raises(SystemExit) as done:
        entry.run(fn)
    return done.value.code, capsys.readouterr().err


def test_a_user_error_or_a_failed_worker_is_one_line(capsys):
    def bad_input():
        raise UserError("unknown env 'Nope'; valid names: SDK")

    def failed_worker():
        raise subprocess.CalledProcessError(2, ["python", "w.py"], stderr="loading\nerror: unknown env 'Nope'\n")

    assert _exit(bad_input, capsys) == (2, "error: unknown env 'Nope'; valid names: SDK\n")
    assert _exit(failed_worker, capsys) == (2, "error: a worker process failed: unknown env 'Nope'\n")


def test_a_bug_keeps_its_traceback():
    def bug():
        raise KeyError("a bug, not a mistake in the input")

    with pytest.raises(KeyError):
        entry.run(bug)


@pytest.mark.parametrize("argv", [
    ["batch_seeds.py", "--env", "Nope", "--iterations", "1", "--rounds", "1"],
    ["throughput.py", "--env", "Nope", "--code", "."],
    ["batch_seeds.py", "--code", "/no/such/checkout"],
])
def test_a_benchmark_given_bad_input_says_so_in_one_line(argv):
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / argv[0]), *argv[1:]], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("error: ") and done.stderr.count("\n") == 1, done.stderr
