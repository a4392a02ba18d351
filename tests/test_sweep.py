"""ablate / sensitivity: grids of ordinary run directories, resumable, on a process pool."""

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.errors import UserError
from ihac_cli.sweep import parse_seeds, parse_values, shipped_grids

runner = CliRunner()
TINY = ["--iterations", "2", "--llm", "oracle", "--set", "num_envs=2", "--set", "trajectories_per_iteration=2",
        "--set", "eval_every=100", "--set", "eval_episodes=1", "--set", "pretrain_fraction=0.5"]


def test_seed_and_value_parsing():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4] and parse_seeds("0,2,2,5") == [0, 2, 5]
    assert parse_values("r", "1:3,1:1,3:1") == [("1:3", 0.25), ("1:1", 0.5), ("3:1", 0.75)]
    assert parse_values("p", "0.05, 0.10") == [("0.05", 0.05), ("0.10", 0.10)]
    for bad in ("4-1", "x", "-1"):
        with pytest.raises(UserError):
            parse_seeds(bad)
    with pytest.raises(UserError, match="must be numbers"):
        parse_values("lambda", "0.9,fast")
    with pytest.raises(UserError, match="unknown --param"):
        parse_values("gamma", "0.9")


def _mtimes(run):
    return {p.name: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}


def test_ablate_runs_the_grid_and_resumes_without_rerunning_finished_runs(tmp_path):
    args = ["ablate", "--env", "KIB", "--variant", "Base", "--variant", "NP+NS+IL+TV", "--seeds", "0-1",
            "--sweep-dir", str(tmp_path / "sw"), "--workers", "2", *TINY]
    dry = runner.invoke(app, [*args, "--dry-run"])
    assert dry.exit_code == 0 and "4 runs" in dry.output and not (tmp_path / "sw").exists()
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    sw = tmp_path / "sw"
    grid = json.loads((sw / "sweep.json").read_text())
    assert grid["kind"] == "ablate" and grid["variants"] == ["Base", "NP+NS+IL+TV"] and len(grid["runs"]) == 4
    names = sorted(p.name for p in sw.iterdir() if p.is_dir())
    assert names == ["Base-seed0", "Base-seed1", "NP+NS+IL+TV-seed0", "NP+NS+IL+TV-seed1"]
    for name in names:
        assert json.loads((sw / name / "result.json").read_text())["status"] == "finished"
    cfg = json.loads((sw / "Base-seed1" / "config.json").read_text())["config"]
    assert cfg["variant"] == "Base" and cfg["seed"] == 1 and cfg["env"] == "KeyInBox"
    # Half-finish the sweep: one run loses its result (as if killed before the end).
    (sw / "Base-seed1" / "result.json").unlink()
    kept = _mtimes(sw / "Base-seed0")
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "3 finished, 1 to run" in " ".join(again.output.split())
    assert _mtimes(sw / "Base-seed0") == kept
    assert (sw / "Base-seed1" / "result.json").exists()


def test_a_sensitivity_sweep_grows_but_a_changed_base_is_refused(tmp_path):
    args = ["sensitivity", "--env", "SDK", "--param", "r", "--values", "1:3,3:1", "--seeds", "0",
            "--sweep-dir", str(tmp_path / "sens"), *TINY]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    alphas = sorted(json.loads((p / "config.json").read_text())["config"]["alpha"]
                    for p in (tmp_path / "sens").iterdir() if p.is_dir())
    assert alphas == [0.25, 0.75]
    # Adding a value grows the sweep: only the new runs train, sweep.json lists the union.
    grown = runner.invoke(app, [*args[:6], "1:1,3:1", *args[7:]])
    assert grown.exit_code == 0, grown.output
    assert "2 runs in" in grown.output and "1 finished, 1 to run" in " ".join(grown.output.split())
    grid = json.loads((tmp_path / "sens" / "sweep.json").read_text())
    assert grid["values"] == ["1:3", "3:1", "1:1"] and len(grid["runs"]) == 3
    assert sorted(p.name for p in (tmp_path / "sens").iterdir() if p.is_dir()) == [
        "r=1-1-seed0", "r=1-3-seed0", "r=3-1-seed0"]
    # Another base config (here the iterations) is another sweep: refused.
    changed = runner.invoke(app, [*args[:-len(TINY)], "--iterations", "3", *TINY[2:]])
    assert changed.exit_code == 2 and "different sweep" in changed.output


@pytest.mark.parametrize("args,needle", [
    (["sensitivity", "--param", "p", "--values", "0.05,abc"], "must be numbers"),
    (["sensitivity", "--param", "p", "--values", "0.5,1.0"], "must be in (0, 1)"),
    (["ablate", "--variant", "NoSuch"], "unknown variant"),
    (["ablate", "--seeds", "three"], "--seeds expects"),
])
def test_bad_sweep_input_is_a_one_line_error(tmp_path, args, needle):
    result = runner.invoke(app, [*args, "--runs-dir", str(tmp_path), "--dry-run"])
    assert result.exit_code == 2 and needle in result.output and len(result.output.strip().splitlines()) == 1


def _rows(run):
    from ihac_cli.trainer import TIMING_COLUMNS

    with (run / "metrics.csv").open() as fh:
        import csv
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(fh)]


@pytest.mark.slow  # starting a local Ray instance takes minutes on a loaded 2-core machine
def test_a_grid_on_a_local_ray_instance_gives_the_same_runs_as_the_process_pool(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text('name = "tiny"\n[base]\nenv = "SDK"\niterations = 2\nllm_backend = "oracle"\nnum_envs = 2\n'
                    'trajectories_per_iteration = 2\neval_every = 1\neval_episodes = 1\npretrain_fraction = 0.5\n'
                    '[grid]\nmethod = ["ppo", "ihac"]\nseed = [0]\n')
    local = runner.invoke(app, ["sweep", "--grid", str(grid), "--sweep-dir", str(tmp_path / "local"), "--workers", "2"])
    assert local.exit_code == 0, local.output
    on_ray = runner.invoke(app, ["sweep", "--grid", str(grid), "--sweep-dir", str(tmp_path / "ray"), "--executor", "ray"])
    assert on_ray.exit_code == 0, on_ray.output
    names = sorted(p.name for p in (tmp_path / "local").iterdir() if p.is_dir())
    assert names == ["method=ihac-seed=0", "method=ppo-seed=0"]
    assert names == sorted(p.name for p in (tmp_path / "ray").iterdir() if p.is_dir())
    for name in names:
        assert _rows(tmp_path / "local" / name) == _rows(tmp_path / "ray" / name)
    again = runner.invoke(app, ["sweep", "--grid", str(grid), "--sweep-dir", str(tmp_path / "ray"), "--executor", "ray"])
    assert again.exit_code == 0 and "2 finished, 0 to run" in " ".join(again.output.split())


def test_a_malformed_grid_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "g.json"
    bad.write_text('{"grid": {"seed": []}}')
    result = runner.invoke(app, ["sweep", "--grid", str(bad)])
    assert result.exit_code == 2 and "malformed" in result.output


def test_a_sweep_killed_mid_run_resumes_where_it_stopped(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    sw = tmp_path / "sw"
    args = ["ablate", "--env", "SDK", "--variant", "Base", "--seeds", "0-2", "--sweep-dir", str(sw),
            "--iterations", "30", "--llm", "oracle", "--set", "num_envs=2", "--set", "trajectories_per_iteration=2",
            "--set", "eval_every=10", "--set", "eval_episodes=1", "--set", "checkpoint_every=2"]
    proc = subprocess.Popen([sys.executable, "-m", "ihac_cli.cli", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    second = sw / "Base-seed1" / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline and not (second.exists() and len(second.read_text().splitlines()) > 5):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (sw / "Base-seed0" / "result.json").exists() and not (sw / "Base-seed1" / "result.json").exists()
    kept = _mtimes(sw / "Base-seed0")
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "1 finished, 2 to run" in " ".join(again.output.split())
    assert _mtimes(sw / "Base-seed0") == kept
    for seed in (1, 2):
        rows = _rows(sw / f"Base-seed{seed}")
        assert [int(r["iteration"]) for r in rows] == list(range(1, 31))


@pytest.mark.slow
def test_a_sweep_on_two_workers_killed_five_times_finishes_every_run_once(tmp_path):
    import json
    import os
    import random
    import signal
    import subprocess
    import sys
    import time

    sw = tmp_path / "sw"
    args = ["ablate", "--env", "SDK", "--variant", "Base", "--variant", "NP+NS+IL+TV", "--seeds", "0-2",
            "--sweep-dir", str(sw), "--workers", "2", "--iterations", "40", "--llm", "oracle", "--set", "num_envs=2",
            "--set", "trajectories_per_iteration=2", "--set", "eval_every=10", "--set", "eval_episodes=1",
            "--set", "checkpoint_every=3", "--set", "final_eval_episodes=2"]
    rng = random.Random(5)
    for _ in range(5):
        proc = subprocess.Popen([sys.executable, "-m", "ihac_cli.cli", *args], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(3.0 + rng.uniform(0, 3))
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and both workers
        proc.wait()
    done = runner.invoke(app, args)
    assert done.exit_code == 0, done.output
    runs = sorted(p.name for p in sw.iterdir() if p.is_dir())
    assert runs == [f"{v}-seed{s}" for v in ("Base", "NP+NS+IL+TV") for s in range(3)]
    for name in runs:
        rows = _rows(sw / name)
        assert [int(r["iteration"]) for r in rows] == list(range(1, 41))  # each iteration once
        assert json.loads((sw / name / "result.json").read_text())["iterations"] == 40
    assert not list(sw.rglob("*.tmp"))


def test_shipped_grids_resolve_by_name(tmp_path):
    table1 = runner.invoke(app, ["sweep", "--grid", "table1", "--runs-dir", str(tmp_path), "--dry-run"])
    assert table1.exit_code == 0, table1.output
    flat = "".join(table1.output.split())  # rich wraps the title at 80 columns
    assert "sweeps/sweep-table1(80runs)" in flat and "│5000│TwoDoorKey│llm4teach│4│" in flat
    short = runner.invoke(app, ["sweep", "--grid", "table1-500", "--runs-dir", str(tmp_path), "--dry-run"])
    assert short.exit_code == 0 and "(60 runs)" in short.output
    ppo = runner.invoke(app, ["sweep", "--grid", "table1-500-ppo", "--runs-dir", str(tmp_path), "--dry-run"])
    assert ppo.exit_code == 0 and "(20 runs)" in ppo.output
    for name, runs in (("nethack", "(24 runs)"), ("crafter", "(12 runs)"), ("crafter-1m", "(15 runs)"), ("jsrl", "(3 runs)")):
        family = runner.invoke(app, ["sweep", "--grid", name, "--runs-dir", str(tmp_path), "--dry-run"])
        assert family.exit_code == 0 and runs in family.output, family.output
    missing = runner.invoke(app, ["sweep", "--grid", "table9"])
    assert missing.exit_code == 2 and "shipped grids: crafter, crafter-1m, jsrl, lavacross, nethack, switch, table1, table1-500, table1-500-ppo, table1-embedded, teacher-quality" in missing.output
    assert not list(tmp_path.iterdir())


def test_only_runs_part_of_a_grid(tmp_path):
    part = runner.invoke(app, ["sweep", "--grid", "table1", "--only", "env=TDK,rbk", "--only", "seed=0-1",
                               "--only", "method=ihac", "--runs-dir", str(tmp_path), "--dry-run"])
    assert part.exit_code == 0, part.output
    flat = "".join(part.output.split())
    assert "(4runs)" in flat and "│5000│TwoDoorKey│1│" in flat and "SimpleDoorKey" not in flat and "llm4teach" not in flat
    for only, needle in (("lr=1", "not a field of this grid; its fields: env, method, seed"),
                         ("seed=9", "selects no run"), ("env", "--only expects FIELD=V1,V2"),
                         ("env=NoSuch", "unknown env")):
        bad = runner.invoke(app, ["sweep", "--grid", "table1", "--only", only, "--dry-run"])
        assert bad.exit_code == 2 and needle in bad.output and len(bad.output.strip().splitlines()) == 1


def test_a_study_archived_on_one_machine_restores_the_sweep_on_another(tmp_path):
    # A new machine has only the committed records; archiving them back into a sweep directory
    # must make the sweep skip those runs and run only what is missing.
    base = ["ablate", "--env", "KIB", "--variant", "Base", "--workers", "1", *TINY]
    args = [*base, "--seeds", "0-1"]
    old = tmp_path / "old" / "sw"
    assert runner.invoke(app, [*args, "--sweep-dir", str(old)]).exit_code == 0
    study = tmp_path / "results" / "sw"
    assert runner.invoke(app, ["archive", str(old), "--out", str(study)]).exit_code == 0
    new = tmp_path / "new" / "sw"
    restored = runner.invoke(app, ["archive", str(study), "--out", str(new)])
    assert restored.exit_code == 0 and "archived 2 finished runs" in " ".join(restored.output.split())
    again = runner.invoke(app, [*args, "--sweep-dir", str(new)])
    assert again.exit_code == 0 and "2 finished, 0 to run" in " ".join(again.output.split()), again.output
    grown = runner.invoke(app, [*base, "--seeds", "0-2", "--sweep-dir", str(new)])
    assert grown.exit_code == 0 and "2 finished, 1 to run" in " ".join(grown.output.split()), grown.output
    for seed in (0, 1):  # the restored records are the archived ones, untouched by the resumed sweep
        name = f"Base-seed{seed}"
        assert (new / name / "result.json").read_bytes() == (old / name / "result.json").read_bytes()


def test_set_in_a_sweep_never_loses_to_an_option_or_the_grid_silently(tmp_path):
    base = ["--variant", "Base", "--seeds", "0", "--runs-dir", str(tmp_path), "--dry-run"]
    moved = runner.invoke(app, ["ablate", *base, "--set", "env=TDK", "--set", "iterations=3"])
    assert moved.exit_code == 0, moved.output
    text = "".join(moved.output.split())
    assert "sweeps/ablate-TwoDoorKey" in text and "│Base-seed0│new│3│" in text  # not --env's default, not 5000
    both = runner.invoke(app, ["ablate", *base, "--iterations", "2", "--set", "iterations=3"])
    assert both.exit_code == 2
    assert both.output.strip() == "error: --iterations 2 and --set iterations=3 both set iterations; give one of them"
    envs = runner.invoke(app, ["sensitivity", "--env", "KIB", "--values", "0.3", "--seeds", "0", "--runs-dir",
                               str(tmp_path), "--dry-run", "--set", "env=TDK"])
    assert envs.exit_code == 2 and "--env KIB and --set env=TDK both set env" in envs.output
    gridded = runner.invoke(app, ["ablate", *base, "--set", "seed=4"])
    assert gridded.exit_code == 0
    assert ("warning: --set seed=4 does not apply: the ablate grid sets seed for each run (choose them with --seeds)"
            in " ".join(gridded.output.split()))
    assert not (tmp_path / "sweeps").exists()


def test_the_readme_names_every_shipped_grid():
    """README's `ihac sweep --grid` row lists the shipped grids, no more and no fewer (it had
    drifted three grids behind)."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    row = re.search(r"`ihac sweep --grid FILE((?:\\\|[\w-]+)+) ", readme)
    assert row, "README lost its `ihac sweep --grid FILE|...` row"
    assert set(row.group(1).split("\\|")[1:]) == set(shipped_grids())
