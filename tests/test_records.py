"""What ihac reads back from its records and prints for machines: a number that must be
finite (a success rate, a return, env steps) is checked so; a run whose record holds a NaN or
an infinity is left out of the report with its reason, the seeds a row counts are the values
it averages, and every --json output and result.json is strict JSON."""

import csv
import json
import math
import shutil

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app

runner = CliRunner()
TINY = ["--env", "SDK", "--iterations", "2", "--num-envs", "2", "--quiet", "--set", "trajectories_per_iteration=2",
        "--set", "eval_every=1", "--set", "eval_episodes=1", "--set", "final_eval_episodes=2"]


def strict_loads(text: str):
    """json.loads that refuses NaN and Infinity, as JSON itself (and jq, JavaScript) does."""
    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("trained")
    result = runner.invoke(app, ["train", *TINY, "--runs-dir", str(root), "--run-name", "ppo"])
    assert result.exit_code == 0, result.output
    return root / "ppo"


def _copy(trained, root, name, seed, edit_result=None, edit_evals=None):
    run = root / name
    shutil.copytree(trained, run, ignore=shutil.ignore_patterns("checkpoints", "metrics.csv"))
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["seed"] = seed
    (run / "config.json").write_text(json.dumps(meta))
    if edit_result:
        result = json.loads((run / "result.json").read_text())
        edit_result(result)
        (run / "result.json").write_text(json.dumps(result))  # json.dumps writes NaN as NaN, as ihac did
    if edit_evals:
        with (run / "eval.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        edit_evals(rows)
        with (run / "eval.csv").open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    return run


def _table1(out):
    with (out / "table1.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_a_nan_or_an_infinity_leaves_the_run_out_with_its_reason(trained, tmp_path):
    root = tmp_path / "runs"
    _copy(trained, root, "good", 0)
    nan = _copy(trained, root, "nan", 1, edit_result=lambda r: r["final_test"].update(success_rate=math.nan))

    def inf(rows):
        rows[0]["success_rate"] = "inf"  # read as a float it "reaches" 0.9

    infinite = _copy(trained, root, "inf", 2, edit_evals=inf)
    ret = _copy(trained, root, "ret", 3, edit_result=lambda r: r["best_test"].update(avg_return=-math.inf))
    out = tmp_path / "out"
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(out)])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert f"skipped {nan}: result.json final_test.success_rate is not finite (nan)" in text
    assert f"skipped {infinite}: eval.csv row '1' success_rate is not finite (inf)" in text
    assert f"skipped {ret}: result.json best_test.avg_return is not finite (-inf)" in text
    [row] = _table1(out)
    assert row["seeds"] == "1" and row["steps_to_0.9"] == "- (0/1)"  # the inf never counts as reaching 0.9
    good = json.loads((root / "good" / "result.json").read_text())["final_test"]
    assert row["avg_success_rate"] == f"{good['success_rate']:.2f} ± 0.00"
    md = (out / "table1.md").read_text()
    assert f"left out: {nan} (result.json final_test.success_rate is not finite (nan))" in md
    assert f"left out: {infinite} (eval.csv row '1' success_rate is not finite (inf))" in md
    # --out -: the Markdown on stdout says so too.
    piped = runner.invoke(app, ["report", "--runs", str(root), "--out", "-"])
    assert piped.exit_code == 0 and f"left out: {nan} (" in piped.stdout


def test_a_value_the_protocol_allows_to_be_missing_is_averaged_with_an_honest_count(trained, tmp_path):
    """avg_steps_success is NaN (older records) or null (newer ones) after a final test without a
    success: such runs stay in (their success rate counts), and the cell that averages the
    others says over how many runs."""
    root = tmp_path / "runs"

    def succeeded(result):
        result["final_test"].update(success_rate=0.5, avg_steps_success=12.0)

    _copy(trained, root, "ok", 0, edit_result=succeeded)
    _copy(trained, root, "old", 1, edit_result=lambda r: r["final_test"].update(avg_steps_success=math.nan))
    _copy(trained, root, "new", 2, edit_result=lambda r: r["final_test"].update(avg_steps_success=None))
    out = tmp_path / "out"
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "skipped" not in result.output
    [row] = _table1(out)
    assert row["seeds"] == "3" and row["avg_steps_success"] == "12.0 ± 0.0"
    text = " ".join(result.output.split())
    assert "note: some cells average fewer runs than their row's seeds" in text
    assert "SimpleDoorKey PPO [2 it] avg_steps_success 1/3" in text
    assert "avg_steps_success 1/3" in (out / "table1.md").read_text()
    assert "note:" not in (out / "tokens.md").read_text()  # each table notes its own cells


def test_result_json_is_strict_json_and_an_old_nan_record_reads_the_same(trained, tmp_path):
    result = strict_loads((trained / "result.json").read_text())  # no NaN token, whatever the run did
    strict_loads((trained / "config.json").read_text())
    if result["final_test"]["success_rate"] == 0:  # the tiny run succeeds rarely: "not available" is null
        assert result["final_test"]["avg_steps_success"] is None
    from ihac_cli import rundir

    path = tmp_path / "x.json"
    rundir.atomic_write_json(path, {"a": math.nan, "b": [math.inf, 1.5], "c": {"d": -math.inf}})
    assert strict_loads(path.read_text()) == {"a": None, "b": [None, 1.5], "c": {"d": None}}


def test_every_json_output_is_strict_json(monkeypatch, capsys):
    import ihac_cli.evaluate
    from ihac_cli.cli import _print_eval

    _print_eval("t", {"episodes": 2, "success_rate": 0.0, "avg_steps_success": math.nan, "x": math.inf}, True)
    assert strict_loads(capsys.readouterr().out) == {"avg_steps_success": None, "episodes": 2,
                                                      "success_rate": 0.0, "x": None}
    stats = {"avg_steps": 100.0, "std_steps": 0.0, "avg_steps_success": math.nan, "avg_return": 0.0,
             "std_return": 0.0, "success_rate": 0.0, "success_se": 0.0}
    monkeypatch.setattr(ihac_cli.evaluate, "run_episodes", lambda *a, **k: stats)
    result = runner.invoke(app, ["expert", "--env", "SDK", "--episodes", "2", "--json"])
    assert result.exit_code == 0, result.output
    assert strict_loads(result.output)["avg_steps_success"] is None


# --- ihac archive: only what lies inside the directory named, checked, never through a link ---
def _archive(runs, out):
    return runner.invoke(app, ["archive", str(runs), "--out", str(out)])


def test_archive_skips_linked_and_unparsable_records_with_a_warning(trained, tmp_path):
    runs, outside = tmp_path / "runs", tmp_path / "outside"
    _copy(trained, runs, "good", 0)
    linked = _copy(trained, runs, "linked-record", 1)
    shutil.copytree(linked, outside / "elsewhere")
    (linked / "result.json").unlink()
    (linked / "result.json").symlink_to(outside / "elsewhere" / "result.json")
    broken = _copy(trained, runs, "broken", 2)
    (broken / "result.json").write_text("{ not json")
    (runs / "linked-dir").symlink_to(outside / "elsewhere", target_is_directory=True)
    out = tmp_path / "out"
    result = _archive(runs, out)
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "archived 1 finished runs" in text
    assert f"warning: not archived: {linked}: result.json is a symbolic link (to {outside}" in text
    assert f"warning: not archived: {broken}: result.json does not parse (JSONDecodeError)" in text
    assert f"warning: not archived: {runs / 'linked-dir'}: a symbolic link to a directory" in text
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        "good/config.json", "good/eval.csv", "good/result.json"]


def test_archive_never_writes_through_a_link_inside_out(trained, tmp_path):
    runs, elsewhere = tmp_path / "runs", tmp_path / "elsewhere"
    _copy(trained, runs, "a", 0)
    _copy(trained, runs, "b", 1)
    out = tmp_path / "out"
    out.mkdir()
    elsewhere.mkdir()
    (out / "b").symlink_to(elsewhere, target_is_directory=True)
    result = _archive(runs, out)
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and f"{out / 'b'} is a symbolic link inside --out" in " ".join(result.output.split())
    assert not any(elsewhere.iterdir()) and not (out / "a").exists()  # refused before the first write


def test_archive_of_one_run_writes_nothing_outside_out(trained, tmp_path):
    sweep = tmp_path / "runs" / "sweeps" / "s"
    run = _copy(trained, sweep, "r", 0)
    (sweep / "sweep.json").write_text(json.dumps({"kind": "sweep", "runs": []}))
    out = tmp_path / "results" / "one"
    result = _archive(run, out)
    assert result.exit_code == 0, result.output
    assert (out / "result.json").exists() and not (out.parent / "sweep.json").exists()
    assert [p.name for p in out.parent.iterdir()] == ["one"]


# --- provenance: the CPU and torch's numeric path, and every env family's upstream ---
def test_a_runs_provenance_records_the_cpu_torch_and_every_family(trained, tmp_path, monkeypatch):
    meta = json.loads((trained / "config.json").read_text())
    host, versions = meta["host"], meta["versions"]
    assert {"minigrid", "nle", "minihack", "crafter", "gymnasium", "torch", "numpy"} <= set(versions)
    assert isinstance(host["cpu_model"], str) and host["cpu_model"]
    assert isinstance(host["isa_flags"], list) and isinstance(host["env"], dict)
    import torch

    assert host["torch"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert host["torch"]["num_threads"] >= 1 and {"blas", "lapack", "mkl", "mkldnn"} <= set(host["torch"])
    from ihac_cli import rundir
    from ihac_cli.config import resolve_config

    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")
    run = rundir.create_run_dir(tmp_path, "r", resolve_config())
    env = json.loads((run / "config.json").read_text())["host"]["env"]
    assert env["MKL_CBWR"] == "COMPATIBLE" and env["ATEN_CPU_CAPABILITY"] == "avx2"
    intel = rundir.cpu_info("processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Gold 6248\nflags\t\t: fpu sse4_2 avx avx2 fma "
                            "avx512f\nprocessor\t: 1\nmodel name\t: Intel(R) Xeon(R) Gold 6248\n")
    assert intel["cpu_model"] == "Intel(R) Xeon(R) Gold 6248" and intel["isa_flags"] == ["sse4_2", "avx", "avx2", "fma",
                                                                                         "avx512f"]
    arm = rundir.cpu_info("processor\t: 0\nFeatures\t: fp asimd sve\nCPU part\t: 0xd0c\n")
    assert arm["isa_flags"] == ["asimd", "sve"] and arm["cpu_model"] and len(arm["cpu_flags_sha256"]) == 12


def test_the_report_notes_records_from_several_cpu_kinds(trained, tmp_path):
    root = tmp_path / "runs"
    for seed, host in enumerate([{"cpu_model": "Xeon A", "torch": {"cpu_capability": "AVX512"}},
                                 {"cpu_model": "Xeon A", "torch": {"cpu_capability": "AVX512"}},
                                 {"cpu_model": "EPYC B", "torch": {"cpu_capability": "AVX2"}},
                                 {"platform": "Linux", "cpus": 2}]):  # as ihac recorded it before
        run = _copy(trained, root, f"s{seed}", seed)
        meta = json.loads((run / "config.json").read_text())
        meta["host"] = host
        (run / "config.json").write_text(json.dumps(meta))
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert ("note: finished runs come from several CPU kinds (EPYC B (AVX2): 1 runs, Xeon A (AVX512): 2 runs, "
            "unknown: 1 runs)") in " ".join(result.output.split())
    same = runner.invoke(app, ["report", "--runs", str(root / "s0"), "--out", str(tmp_path / "one")])
    assert same.exit_code == 0 and "CPU kinds" not in same.output
