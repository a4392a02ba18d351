"""scripts/core_hours.py: the totals and ratios it prints from two record sets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "core_hours.py"


def _record(root: Path, name: str, minutes: float, steps: int, commit: str, env: str = "KeyInBox") -> None:
    run = root / name
    run.mkdir(parents=True)
    (run / "result.json").write_text(json.dumps({"train_time_s": minutes * 60, "env_steps": steps, "method": "ihac",
                                                 "env": env, "final_test": {"success_rate": 1.0}}))
    (run / "config.json").write_text(json.dumps({"git": {"commit": commit * 40}}))


def _run(*args: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True)


def test_totals_in_core_hours_and_per_million_env_steps(tmp_path):
    old, new = tmp_path / "old", tmp_path / "new"
    _record(old, "s0", 40.0, 2_000_000, "a")
    _record(old, "s1", 20.0, 2_000_000, "a")
    _record(old, "only-old", 99.0, 1_000_000, "a")  # in one set only: left out
    _record(new, "s0", 10.0, 2_000_000, "b")
    _record(new, "s1", 20.0, 4_000_000, "b")  # a failing run plays more steps
    out = _run(old, new)
    assert out.returncode == 0, out.stderr
    assert "| s0 | 40.0 | 10.0 | 1.000 | 1.000 | aaaaaaa | bbbbbbb |" in out.stdout
    assert "only-old" not in out.stdout
    # 60 -> 30 minutes (2x), 15 -> 5 minutes per M env steps (3x)
    assert "all 2 runs: 1.00 -> 0.50 core-hours (2.00x fewer); per M env steps 15.00 -> 5.00 core-minutes (3.00x fewer)" \
        in out.stdout


def test_no_run_in_common_is_a_one_line_error(tmp_path):
    _record(tmp_path / "old", "a", 1.0, 1, "a")
    _record(tmp_path / "new", "b", 1.0, 1, "b")
    out = _run(tmp_path / "old", tmp_path / "new")
    assert out.returncode == 1 and out.stderr.strip().startswith("no run of") and "Traceback" not in out.stderr


def test_pairs_add_up_and_runs_of_one_name_match_within_their_pair(tmp_path):
    """The switch grid's env=TwoDoorKey-seed=0 beside Table 1's runs: one total, each run
    compared with its own study's record, the rows per task and method."""
    _record(tmp_path / "t1-old", "env=SDK-method=ihac-seed=0", 30.0, 1_000_000, "a", env="SimpleDoorKey")
    _record(tmp_path / "t1-new", "env=SDK-method=ihac-seed=0", 10.0, 1_000_000, "b", env="SimpleDoorKey")
    _record(tmp_path / "sw-old", "env=TwoDoorKey-seed=0", 60.0, 1_000_000, "a", env="TwoDoorKey")
    _record(tmp_path / "sw-new", "env=TwoDoorKey-seed=0", 30.0, 1_000_000, "b", env="TwoDoorKey")
    out = _run(tmp_path / "t1-old", tmp_path / "t1-new", tmp_path / "sw-old", tmp_path / "sw-new")
    assert out.returncode == 0, out.stderr
    assert "SimpleDoorKey ihac: 30.0 -> 10.0 core-minutes (3.00x fewer)" in out.stdout
    assert "TwoDoorKey ihac: 60.0 -> 30.0 core-minutes (2.00x fewer)" in out.stdout
    assert "all 2 runs: 1.50 -> 0.67 core-hours (2.25x fewer)" in out.stdout


def test_two_runs_of_one_name_under_a_directory_is_a_one_line_error(tmp_path):
    """Keyed by name, one would silently stand for the other."""
    _record(tmp_path / "old", "s0", 1.0, 1, "a")
    _record(tmp_path / "new" / "study-a", "s0", 1.0, 1, "b")
    _record(tmp_path / "new" / "study-b", "s0", 2.0, 1, "b")
    out = _run(tmp_path / "old", tmp_path / "new")
    assert out.returncode == 1 and out.stderr.strip().startswith("two runs named s0 under") and "Traceback" not in out.stderr


def test_a_damaged_record_is_a_one_line_error_naming_it(tmp_path):
    _record(tmp_path / "old", "s0", 1.0, 1, "a")
    _record(tmp_path / "new", "s0", 1.0, 1, "b")
    (tmp_path / "new" / "s0" / "result.json").write_text('{"train_time_s": 60}')  # no env_steps
    out = _run(tmp_path / "old", tmp_path / "new")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip().startswith(f"{tmp_path / 'new' / 's0'} is not a finished run's record")
