"""ihac report on small real runs made here: every table's rows and columns, real PNGs,
in-progress and corrupt runs kept out with a reason."""

import csv
import json

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app

runner = CliRunner()
TINY = ["--num-envs", "2", "--quiet", "--iterations", "2", "--llm", "oracle", "--set", "trajectories_per_iteration=2",
        "--set", "eval_every=1", "--set", "eval_episodes=1", "--set", "pretrain_fraction=0.5",
        "--set", "final_eval_episodes=4"]
SWEEP = ["--iterations", "2", "--llm", "oracle", "--set", "num_envs=2", "--set", "trajectories_per_iteration=2",
         "--set", "eval_every=1", "--set", "eval_episodes=1", "--set", "pretrain_fraction=0.5",
         "--set", "final_eval_episodes=4"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    for method in ("ppo", "ihac"):
        for seed in ("0", "1"):
            result = runner.invoke(app, ["train", "--env", "SDK", "--method", method, "--seed", seed,
                                         "--runs-dir", str(root), *TINY])
            assert result.exit_code == 0, result.output
    assert runner.invoke(app, ["ablate", "--env", "SDK", "--variant", "Base", "--variant", "NP+NS+IL+TV",
                               "--seeds", "0", "--runs-dir", str(root), *SWEEP]).exit_code == 0
    assert runner.invoke(app, ["sensitivity", "--env", "SDK", "--param", "p", "--values", "0.3,0.6", "--seeds", "0",
                               "--runs-dir", str(root), *SWEEP]).exit_code == 0
    # An interrupted run and a corrupt one.
    partial = root / "SimpleDoorKey-ppo-seed7"
    partial.mkdir()
    (partial / "config.json").write_text((root / "SimpleDoorKey-ppo-seed0" / "config.json").read_text())
    broken = root / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{ not json")
    return root


def _csv(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_report_writes_every_table_and_figure(runs, tmp_path):
    result = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "skipped" in result.output and "broken" in result.output and "config.json is corrupt" in result.output
    assert "in progress, not reported" in result.output and "seed7" in result.output
    table1 = _csv(tmp_path / "table1.csv")
    assert [(r["task"], r["method"], r["teacher"], r["seeds"]) for r in table1] == [
        ("SimpleDoorKey", "IHAC", "oracle", "2"), ("SimpleDoorKey", "PPO", "-", "2")]
    for col in ("avg_step", "avg_return", "avg_success_rate", "tokens_billed", "tokens_requested",
                "paper_avg_step", "paper_avg_return", "paper_avg_success_rate", "paper_tokens"):
        assert col in table1[0]
    assert table1[0]["paper_avg_step"] == "28.4 ± 9.7" and table1[0]["paper_avg_success_rate"] == "0.97 ± 0.06"
    assert " ± " in table1[0]["avg_return"]
    # "Final" is the last checkpoint on the fixed final test set, not the last 1-episode evaluation.
    tests = [json.loads((runs / f"SimpleDoorKey-ihac-seed{s}" / "result.json").read_text())["final_test"] for s in (0, 1)]
    steps = [t["avg_steps"] for t in tests]
    assert table1[0]["avg_step"] == f"{sum(steps) / 2:.1f} ± {abs(steps[0] - steps[1]) / 2:.1f}"
    assert table1[0]["test_episodes"] == "4" and table1[0]["success_se"]
    ablation = _csv(tmp_path / "ablation.csv")
    assert [r["variant"] for r in ablation] == ["Base", "NP+NS+IL+TV"]
    assert [(r["prompt"], r["sampling"], r["il"]) for r in ablation] == [
        ("baseline", "fixed", "off"), ("ihac", "annealed", "policy+value")]
    assert ablation[0]["steps_to_0.9"].endswith("/1)") and "avg_success_rate" in ablation[0]
    assert all(float(r["teacher_queries"]) > 0 for r in ablation)  # both variants ask the oracle
    sens = _csv(tmp_path / "sensitivity-p.csv")
    assert [r["p"] for r in sens] == ["0.3", "0.6"]
    tokens = _csv(tmp_path / "tokens.csv")
    assert {"requests", "cache_hit_rate", "tokens_billed", "tokens_requested"} <= set(tokens[0])
    assert (tmp_path / "table1.md").read_text().startswith("| task | method | teacher |")
    for png in ("curves-SimpleDoorKey.png", "ablate-SimpleDoorKey.png", "sensitivity-SimpleDoorKey-p.png"):
        data = (tmp_path / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_report_filters_and_no_runs(runs, tmp_path):
    result = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path), "--method", "ppo"])
    assert result.exit_code == 0
    assert [r["method"] for r in _csv(tmp_path / "table1.csv")] == ["PPO"]
    empty = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path), "--env", "KIB"])
    assert empty.exit_code == 2 and "no finished runs" in empty.output
    unknown = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path), "--method", "dqn"])
    assert unknown.exit_code == 2 and "unknown --method 'dqn'; valid: ihac, ihac+, llm4teach, jsrl, llmxhrl, ppo" in unknown.output
    assert runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path), "--method", "PPO"]).exit_code == 0
    missing = runner.invoke(app, ["report", "--runs", str(tmp_path / "none")])
    assert missing.exit_code == 2 and "not a directory" in missing.output
    assert json.loads((runs / "sweeps" / "ablate-SimpleDoorKey" / "sweep.json").read_text())["kind"] == "ablate"


def test_a_family_table_needs_only_its_columns_registered(runs, tmp_path, monkeypatch):
    import ihac_cli.envs as envs
    from ihac_cli.envs.base import ReportColumn, ReportTable

    table = ReportTable("extra", (ReportColumn("episodes", "episodes", digits=0),
                                  ReportColumn("avg_success_rate", "success_rate", "success_rate")))
    monkeypatch.setattr(envs, "report_table", lambda family: table)
    result = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    rows = _csv(tmp_path / "extra.csv")
    assert list(rows[0]) == ["task", "method", "teacher", "iterations", "setting", "seeds", "episodes", "avg_success_rate", "test_episodes",
                             "success_se", "avg_steps_success", "tokens_billed",
                             "tokens_requested", "steps_to_0.9", "iterations_to_0.9", "teacher_queries", "minutes",
                             "paper_episodes", "paper_avg_success_rate", "paper_tokens"]
    assert [r["method"] for r in rows] == ["IHAC", "PPO"] and " ± " in rows[0]["episodes"]
    assert not (tmp_path / "table1.csv").exists()
    assert "episodes" in _csv(tmp_path / "ablation.csv")[0]


def test_runs_of_other_versions_are_skipped_with_the_reason_or_noted(runs, tmp_path):
    import shutil

    root = tmp_path / "mixed"
    for name in ("SimpleDoorKey-ppo-seed0", "SimpleDoorKey-ppo-seed1", "SimpleDoorKey-ihac-seed0"):
        shutil.copytree(runs / name, root / name)

    def rewrite(name, edit):
        path = root / name / "config.json"
        meta = json.loads(path.read_text())
        edit(meta)
        path.write_text(json.dumps(meta))

    def older(meta):  # an older ihac: a field this version has is missing
        meta["versions"]["ihac-cli"] = "0.0.9"
        del meta["config"]["encoder"]

    def newer(meta):  # same schema, another version string: kept, with a note
        meta["versions"]["ihac-cli"] = "0.1.1"

    rewrite("SimpleDoorKey-ppo-seed0", older)
    rewrite("SimpleDoorKey-ppo-seed1", newer)
    shutil.copytree(root / "SimpleDoorKey-ihac-seed0", root / "Skyrim-ihac-seed0")
    rewrite("Skyrim-ihac-seed0", lambda meta: meta["config"].update(env="Skyrim"))
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "ppo-seed0: config.json was written by ihac-cli 0.0.9 with another config schema (lacks encoder)" in text
    assert "Skyrim-ihac-seed0: its env 'Skyrim' is unknown to this version of ihac" in text
    assert "note: finished runs were written by several ihac-cli versions" in text and "0.1.1: 1 runs" in text
    assert [(r["method"], r["seeds"]) for r in _csv(tmp_path / "out" / "table1.csv")] == [("IHAC", "1"), ("PPO", "1")]


def test_steps_to_success_and_the_ratio_labels():
    from pathlib import Path

    from ihac_cli.envs.base import STANDARD_COLUMNS, ReportTable
    from ihac_cli.report import Run, _steps_to_success, _swept_label
    from ihac_cli.results import runs_frame

    def run(curve):
        evals = [{"iteration": str(10 * (i + 1)), "env_steps": str(1000 * (i + 1)), "success_rate": str(v)}
                 for i, v in enumerate(curve)]
        config = {"env": "SimpleDoorKey", "method": "ppo", "seed": 0, "iterations": 3}
        return Run(Path("x"), config, {}, evals, [], ReportTable("t", STANDARD_COLUMNS))

    three = runs_frame([run([0.1, 0.95, 0.5]), run([0.0, 0.0, 0.9]), run([0.2, 0.3, 0.4])])
    assert _steps_to_success(three) == "2k (2/3)"
    assert _steps_to_success(three, "iterations_to_0.9") == "25 (2/3)"
    assert _steps_to_success(runs_frame([run([0.0])])) == "- (0/1)"
    assert [_swept_label("r", a) for a in (0.25, 0.5, 0.75)] == ["1:3 (alpha=0.25)", "1:1 (alpha=0.5)",
                                                                 "3:1 (alpha=0.75)"]
    assert _swept_label("lambda", 0.95) == "0.95"


def test_runs_of_different_settings_are_never_averaged_together(runs, tmp_path):
    import shutil

    root = tmp_path / "settings"
    for name in ("SimpleDoorKey-ppo-seed0", "SimpleDoorKey-ppo-seed1"):
        shutil.copytree(runs / name, root / name)
    for name, edit in (("longer", {"iterations": 3}), ("faster", {"learning_rate": 0.01})):
        shutil.copytree(runs / "SimpleDoorKey-ppo-seed0", root / name)
        path = root / name / "config.json"
        meta = json.loads(path.read_text())
        meta["config"].update(edit)
        path.write_text(json.dumps(meta))
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    rows = [(r["iterations"], r["setting"], r["seeds"]) for r in _csv(tmp_path / "out" / "table1.csv")]
    assert rows == [("2", "learning_rate=0.001", "2"), ("2", "learning_rate=0.01", "1"), ("3", "learning_rate=0.001", "1")]
    assert [r["setting"] for r in _csv(tmp_path / "out" / "tokens.csv")] == [s for _, s, _ in rows]


def test_moving_average_is_trailing_and_keeps_the_length():
    import numpy as np

    from ihac_cli.report import moving_average

    y = np.array([[0.0, 1.0, 2.0, 3.0], [4.0, 4.0, 4.0, 4.0]])
    assert np.allclose(moving_average(y, 2), [[0.0, 0.5, 1.5, 2.5], [4.0, 4.0, 4.0, 4.0]])
    assert moving_average(y, 1) is y


def test_smoothed_curves_are_written(runs, tmp_path):
    result = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path), "--smooth", "3"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "curves-SimpleDoorKey.png").read_bytes().startswith(b"\x89PNG")


def test_archived_records_regenerate_the_same_tables(runs, tmp_path):
    from ihac_cli.cli import app as cli

    archive = tmp_path / "results" / "study"
    done = runner.invoke(cli, ["archive", str(runs), "--out", str(archive)])
    assert done.exit_code == 0, done.output
    assert "in progress, not archived" in done.output
    assert not list(archive.rglob("*.pt")) and not list(archive.rglob("metrics.csv"))
    assert (archive / "sweeps" / "ablate-SimpleDoorKey" / "sweep.json").exists()
    # Archiving the sweep directory itself brings its grid too (it did not: a study lost it).
    one = tmp_path / "results" / "one-sweep"
    assert runner.invoke(cli, ["archive", str(runs / "sweeps" / "ablate-SimpleDoorKey"), "--out", str(one)]).exit_code == 0
    assert (one / "sweep.json").read_bytes() == (runs / "sweeps" / "ablate-SimpleDoorKey" / "sweep.json").read_bytes()
    for src, name in ((runs, "a"), (archive, "b")):
        assert runner.invoke(cli, ["report", "--runs", str(src), "--out", str(tmp_path / name)]).exit_code == 0
    for table in ("table1", "ablation", "sensitivity-p", "tokens"):
        assert (tmp_path / "a" / f"{table}.csv").read_text() == (tmp_path / "b" / f"{table}.csv").read_text()
    again = runner.invoke(cli, ["archive", str(runs), "--out", str(archive)])
    assert again.exit_code == 0  # identical records: a study can be archived again as it grows
    victim = next(archive.rglob("result.json"))
    victim.write_text("{}")
    clash = runner.invoke(cli, ["archive", str(runs), "--out", str(archive)])
    assert clash.exit_code == 2 and "never overwritten" in clash.output and victim.read_text() == "{}"


def test_runs_recorded_before_a_field_was_added_are_read_at_its_default(runs, tmp_path):
    import shutil

    from ihac_cli.config import ADDED_FIELDS

    root = tmp_path / "runs"
    for seed in (0, 1):
        shutil.copytree(runs / f"SimpleDoorKey-ppo-seed{seed}", root / f"SimpleDoorKey-ppo-seed{seed}")
    path = root / "SimpleDoorKey-ppo-seed0" / "config.json"
    meta = json.loads(path.read_text())
    for name in ADDED_FIELDS:
        meta["config"].pop(name)
    path.write_text(json.dumps(meta))
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0 and "skipped" not in result.output, result.output
    assert [r["seeds"] for r in _csv(tmp_path / "out" / "table1.csv")] == ["2"]


def test_the_dataframe_api_reads_runs_and_evaluations(runs):
    from ihac_cli.results import load_evals, load_runs

    frame = load_runs(runs)
    plain = frame[frame["sweep_kind"].isna()]
    assert sorted(zip(plain["method"], plain["seed"])) == [("ihac", 0), ("ihac", 1), ("ppo", 0), ("ppo", 1)]
    assert {"final_success_rate", "final_avg_steps", "best_success_rate", "llm_requests", "steps_to_0.9",
            "learning_rate", "setting"} <= set(frame.columns)
    assert (plain["final_test_episodes"] == 4).all() and plain["has_final_test"].all()
    means = plain.groupby("method")["final_success_rate"].mean()
    assert set(means.index) == {"ihac", "ppo"}
    evals = load_evals(runs, method="ppo")
    assert set(evals["method"]) == {"ppo"} and (evals.groupby("path")["iteration"].max() == 2).all()


def test_report_formats_and_markdown_on_stdout(runs, tmp_path):
    result = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path), "--format", "json"])
    assert result.exit_code == 0, result.output
    rows = json.loads((tmp_path / "table1.json").read_text())
    assert rows[0]["task"] == "SimpleDoorKey" and not (tmp_path / "table1.csv").exists()
    piped = runner.invoke(app, ["report", "--runs", str(runs), "--out", "-"])
    assert piped.exit_code == 0 and "## table1\n\n| task | method |" in piped.stdout
    assert not (tmp_path / "-").exists()
    bad = runner.invoke(app, ["report", "--runs", str(runs), "--format", "xlsx"])
    assert bad.exit_code == 2 and "--format takes csv, md and/or json" in bad.output


def test_the_teacher_quality_curve(tmp_path):
    """Runs with systematic teacher noise record the noisy teacher's measured agreement, and the
    report draws success against ε and against that agreement, one line per method."""
    root = tmp_path / "runs"
    for method in ("ihac", "llmxhrl"):
        for eps in ("0", "0.5"):
            result = runner.invoke(app, ["train", "--env", "KIB", "--method", method, "--runs-dir", str(root),
                                         "--run-name", f"{method}-{eps}", *TINY, "--set", f"teacher_noise={eps}",
                                         "--set", "teacher_noise_kind=systematic"])
            assert result.exit_code == 0, result.output
    noisy = json.loads((root / "ihac-0.5" / "result.json").read_text())["teacher_agreement"]
    assert 0 <= noisy["agreement_steps"] < 1 and noisy["agreement_episodes"] == 20
    assert json.loads((root / "ihac-0" / "result.json").read_text())["teacher_agreement"] is None
    done = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert done.exit_code == 0, done.output
    rows = _csv(tmp_path / "out" / "teacher-quality.csv")
    assert [(r["method"], r["epsilon"]) for r in rows] == [("IHAC", "0"), ("IHAC", "0.5"), ("LLMxHRL", "0"),
                                                           ("LLMxHRL", "0.5")]
    assert rows[1]["agreement"].startswith(f"{noisy['agreement_steps']:.3f}")
    n = noisy["distinct_prompts"]
    assert rows[1]["wrong_prompts"] == f"{round((1 - noisy['agreement_distinct']) * n)}/{n}"
    assert rows[0]["wrong_prompts"] == "0"
    met = json.loads((root / "ihac-0.5" / "result.json").read_text())["noise_prompts"]
    assert 0 <= met["flipped"] <= met["met"] and met["met"] >= 1
    assert rows[1]["flipped_in_training"] == f"{met['flipped']}/{met['met']}"
    assert json.loads((root / "ihac-0" / "result.json").read_text())["noise_prompts"] is None
    assert (tmp_path / "out" / "teacher-quality-KeyInBox.png").read_bytes().startswith(b"\x89PNG")
    # Noiseless runs made elsewhere (Table 1's, uniform noise kind) join the ε = 0 points, for the
    # seeds the study ran: a seed it lacks at ε = 0 adds to them, the same seed counts once (the
    # study's own run), another seed, another setting or a noisy uniform run never joins.
    import shutil

    def copy(name: str, where: str, edit: dict, success: float | None = None) -> None:
        run = root / where
        shutil.copytree(root / name, run)
        meta = json.loads((run / "config.json").read_text())
        meta["config"].update(edit)
        (run / "config.json").write_text(json.dumps(meta))
        if success is not None:
            result = json.loads((run / "result.json").read_text())
            result["final_test"]["success_rate"] = success
            (run / "result.json").write_text(json.dumps(result))

    copy("llmxhrl-0.5", "study/llmxhrl-0.5-seed1", {"seed": 1})  # the study's seed 1, at ε = 0.5
    uniform = {"teacher_noise": 0.0, "teacher_noise_kind": "uniform"}
    copy("llmxhrl-0", "table1/llmxhrl-seed1", {**uniform, "seed": 1})  # joins
    copy("llmxhrl-0", "table1/llmxhrl-seed2", {**uniform, "seed": 2})  # a seed the study lacks
    copy("llmxhrl-0", "table1/llmxhrl-longer-seed1", {**uniform, "seed": 1, "iterations": 3})  # another setting
    copy("ihac-0", "table1/ihac-seed0", {**uniform, "seed": 0}, success=0.123)  # the study's own wins
    copy("ihac-0.5", "table1/ihac-noisy-seed0", {"teacher_noise_kind": "uniform"})  # noisy: never joins
    again = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out2")])
    assert again.exit_code == 0, again.output
    rows = {(r["method"], r["epsilon"]): r for r in _csv(tmp_path / "out2" / "teacher-quality.csv")}
    assert {k: r["seeds_run"] for k, r in rows.items()} == {
        ("IHAC", "0"): "0", ("IHAC", "0.5"): "0", ("LLMxHRL", "0"): "0, 1", ("LLMxHRL", "0.5"): "0, 1"}
    own = json.loads((root / "ihac-0" / "result.json").read_text())["final_test"]["success_rate"]
    assert rows[("IHAC", "0")]["final_success_per_seed"] == f"{own:g}" and own != 0.123
    final = json.loads((root / "llmxhrl-0" / "result.json").read_text())["final_test"]["success_rate"]
    assert rows[("LLMxHRL", "0")]["final_success_per_seed"] == f"{final:g}, {final:g}"


def test_a_real_teachers_agreement_is_measured_at_zero_noise_too(tmp_path):
    """Only the noiseless oracle is the expert; a model's ε = 0 point is measured, not assumed."""
    root = tmp_path / "runs"
    result = runner.invoke(app, ["train", "--env", "KIB", "--method", "ihac", "--runs-dir", str(root), "--run-name",
                                 "model", *TINY, "--llm", "answers:smollm2-135m", "--set", "teacher_noise_kind=systematic"])
    assert result.exit_code == 0, result.output
    agree = json.loads((root / "model" / "result.json").read_text())["teacher_agreement"]
    assert agree is not None and agree["agreement_steps"] < 0.9  # the 135M model is poor on KeyInBox
    done = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert done.exit_code == 0, done.output
    row = _csv(tmp_path / "out" / "teacher-quality.csv")[0]
    n = agree["distinct_prompts"]
    assert row["agreement"].startswith(f"{agree['agreement_steps']:.3f}")
    assert row["wrong_prompts"] == f"{round((1 - agree['agreement_distinct']) * n)}/{n}"


def test_ihac_against_the_baselines_beside_the_papers_relative_figures():
    import pandas as pd

    from ihac_cli.report import relative_table

    rows = [("ihac", 0, 0.9, 1_000.0), ("ihac", 1, 0.7, 3_000.0), ("llmxhrl", 0, 0.6, 20_000.0),
            ("llmxhrl", 1, 0.8, 20_000.0), ("ppo", 0, 0.1, 0.0)]
    frame = pd.DataFrame([{"env": "LavaCross", "teacher": "oracle", "method": m, "seed": s, "setting": "{}",
                           "variant": "", "sweep_kind": None, "table": "nethack", "final_success_rate": ok,
                           "llm_requested_tokens": tok, "llm_requests": tok / 100, "llm_cache_hits": 0.0}
                          for m, s, ok, tok in rows])
    [row] = relative_table(frame)
    assert (row["task"], row["versus"], row["seeds"]) == ("LavaCross", "LLMxHRL", "2/2")
    assert row["success_gain_points"] == "+10.0" and row["success_gain_relative_%"] == "+14.3"
    assert row["token_saving_%"] == "90.0" and row["query_saving_%"] == "90.0"
    assert row["paper_success_gain_%"] == "14.75" and row["paper_token_saving_%"] == "90"


def test_one_experiment_run_in_two_studies_counts_once_and_the_default_is_named(runs, tmp_path):
    """The same config and seed in two sweep directories (Table 1's run and a study's ε = 0
    point) is one run of one experiment: a noiseless teacher has no noise kind. The setting
    ``ihac train`` gives the task, method and length is labelled "default"."""
    import dataclasses
    import shutil

    from ihac_cli.config import resolve_config

    default = dataclasses.asdict(resolve_config(env="SimpleDoorKey", method="ihac", iterations=2, llm_backend="oracle"))
    root = tmp_path / "runs"
    for study, edit in (("table1", {}), ("quality", {"teacher_noise_kind": "systematic"}), ("switch", {"critic_warmup": 1})):
        run = root / study / "env=SimpleDoorKey-seed=0"
        shutil.copytree(runs / "SimpleDoorKey-ihac-seed0", run)
        meta = json.loads((run / "config.json").read_text())
        meta["config"] = {**default, **edit}
        (run / "config.json").write_text(json.dumps(meta))
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "1 run(s) repeat another run's setting and seed and count once" in " ".join(result.output.split())
    rows = [(r["setting"], r["seeds"]) for r in _csv(tmp_path / "out" / "table1.csv")]
    assert rows == [("default", "1"), ("critic_warmup=1", "1")]
    # Figure 9 holds the default setting; every setting gets a figure of its own.
    for name in ("curves-SimpleDoorKey.png", "curves-settings-SimpleDoorKey.png"):
        assert (tmp_path / "out" / name).read_bytes().startswith(b"\x89PNG")


def test_the_mixture_surrogate_is_a_setting_only_where_ppo_sees_mixture_actions(tmp_path):
    """``mixture_ratio`` matters for LLM×HRL, Base, NP and NP+NS only; records written before it
    existed read at its default (what those versions did); a run at another value is named so
    even as a key's only setting."""
    import dataclasses

    from ihac_cli import rundir
    from ihac_cli.config import resolve_config, with_added_fields
    from ihac_cli.experiments import flagged as _flagged
    from ihac_cli.results import setting_of

    cases = [({"method": m}, m == "llmxhrl") for m in ("llmxhrl", "ppo", "llm4teach", "ihac", "ihac+")]
    cases += [({"method": "ihac", "variant": v}, v in ("Base", "NP", "NP+NS"))
              for v in ("Base", "NP", "NP+NS", "NP+NS+IL", "NP+NS+IL+TV")]
    for given, matters in cases:
        default = dataclasses.asdict(resolve_config(**given))
        other = {**default, "mixture_ratio": "decoupled"}
        assert (setting_of(other) != setting_of(default)) == matters, given
        assert _flagged(json.loads(setting_of(other))) == ("mixture_ratio=decoupled" if matters else "")
        old = {k: v for k, v in default.items() if k != "mixture_ratio"}
        assert setting_of(with_added_fields(old)) == setting_of(default)
    run = rundir.create_run_dir(tmp_path, "old", resolve_config(method="llmxhrl", iterations=2))
    meta = json.loads((run / "config.json").read_text())
    del meta["config"]["mixture_ratio"]  # as ihac before 0.4 wrote it
    (run / "config.json").write_text(json.dumps(meta))
    assert rundir.load_run_config(run).mixture_ratio == "behaviour"



def test_a_teacher_asked_otherwise_than_the_methods_own_way_is_named_so():
    """``llm_mode`` names a run's setting where it changes how the method asks its teacher
    (LLM4Teach scored instead of sampled), even as a key's only setting; spelling out a
    method's own mode, or any mode with the oracle (asked no way at all), is the default."""
    import dataclasses

    from ihac_cli.config import resolve_config
    from ihac_cli.experiments import flagged as _flagged

    cases = [("llm4teach", "score", True), ("llm4teach", "sample", False), ("llm4teach", "", False),
             ("ihac", "score", False), ("ihac", "sample", True), ("llmxhrl", "choice", True), ("ppo", "sample", False)]
    for method, mode, named in cases:
        config = {**dataclasses.asdict(resolve_config(method=method)), "llm_backend": "local", "llm_mode": mode}
        assert _flagged(config) == (f"llm_mode={mode}" if named else ""), (method, mode)
        assert _flagged({**config, "llm_backend": "oracle"}) == ""


def test_walltime_table_pivots_the_default_settings_minutes(tmp_path):
    from ihac_cli.report import walltime_table

    results = {"table1": [
        {"task": "KeyInBox", "method": "IHAC", "teacher": "oracle", "iterations": "5000", "setting": "", "minutes": "7.4–11.0"},
        {"task": "KeyInBox", "method": "IHAC", "teacher": "oracle", "iterations": "5000", "setting": "kl=0", "minutes": "1.0"},
        {"task": "KeyInBox", "method": "PPO", "teacher": "-", "iterations": "5000", "setting": "", "minutes": "22.5–26.5"},
        {"task": "TwoDoorKey", "method": "PPO", "teacher": "-", "iterations": "5000", "setting": "", "minutes": "77.0"},
    ]}
    rows = walltime_table(results)
    assert rows == [{"task": "KeyInBox", "iterations": "5000", "teacher": "oracle", "IHAC": "7.4–11.0 min",
                     "PPO": "22.5–26.5 min"},
                    {"task": "TwoDoorKey", "iterations": "5000", "teacher": "-", "IHAC": "—", "PPO": "77.0 min"}]


@pytest.mark.slow
def test_the_docs_wall_time_table_is_the_reports(tmp_path):
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    result = runner.invoke(app, ["report", "--runs", str(root / "results/minigrid-oracle-5000"), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "walltime.md").read_text().strip() in (root / "docs/reproduce.md").read_text()


def test_a_sensitivity_study_is_joined_by_its_default_cell_made_elsewhere_for_its_seeds(tmp_path):
    root = tmp_path / "runs"
    for seed in ("0", "1", "2"):  # Table 1's runs: the study's setting at the default alpha
        result = runner.invoke(app, ["train", "--env", "SDK", "--method", "ihac", "--seed", seed,
                                     "--runs-dir", str(root), *SWEEP])
        assert result.exit_code == 0, result.output
    assert runner.invoke(app, ["sensitivity", "--env", "SDK", "--param", "r", "--values", "3:1", "--seeds", "0-1",
                               "--runs-dir", str(root), *SWEEP]).exit_code == 0
    out = tmp_path / "report"
    assert runner.invoke(app, ["report", "--runs", str(root), "--out", str(out)]).exit_code == 0
    rows = _csv(out / "sensitivity-r.csv")
    assert [(r["r"], r["seeds"]) for r in rows] == [("1:3 (alpha=0.25)", "2"), ("3:1 (alpha=0.75)", "2")]
    assert (out / "sensitivity-SimpleDoorKey-r.png").exists()
    table1 = _csv(out / "table1.csv")  # the joined runs stay Table 1's too
    assert [(r["method"], r["seeds"]) for r in table1] == [("IHAC", "3")]


def test_the_crafter_score_is_hafners_geometric_mean_per_run_then_over_seeds():
    import math
    from pathlib import Path

    import numpy as np

    from ihac_cli.envs.crafter import TASK_ACHIEVEMENTS, crafter_score
    from ihac_cli.report import build

    assert crafter_score(dict.fromkeys(TASK_ACHIEVEMENTS, 0.0)) == 0.0
    assert crafter_score(dict.fromkeys(TASK_ACHIEVEMENTS, 1.0)) == pytest.approx(100.0)
    rates = {**dict.fromkeys(TASK_ACHIEVEMENTS, 1.0), TASK_ACHIEVEMENTS[-1]: 0.0}
    assert crafter_score(rates) == pytest.approx(101 ** 0.8 - 1)  # one achievement never unlocked
    assert math.isnan(crafter_score({**rates, TASK_ACHIEVEMENTS[0]: math.nan}))
    records = Path(__file__).parents[1] / "results" / "crafter-oracle-50"
    table = build(records, None)["tables"]["crafter"]
    for row in table:
        runs = [json.loads(p.read_text())["final_test"] for p in records.rglob("result.json")
                if json.loads(p.read_text())["method"] == {"LLMxHRL": "llmxhrl"}.get(row["method"], row["method"].lower())]
        scores = [crafter_score({a: t[a] for a in TASK_ACHIEVEMENTS}) for t in runs]
        assert row["crafter_score_%"] == f"{np.mean(scores):.2f} ± {np.std(scores):.2f}"
    ihac = next(r for r in table if r["method"] == "IHAC")
    assert ihac["paper_crafter_score_%"].startswith("58.97")  # from the paper's mean rates


def test_a_grid_setting_beside_its_variant_is_the_methods_own():
    """A grid's runs share a field ``ihac train`` leaves elsewhere (Table 1 embedded's
    ``llm_on_miss = ask:local``), so none is exactly the default; beside a variant of it (the same
    grid offered all options) the one at the defaults where the two differ is the method's
    setting for the comparisons, and two variants with no such one give none."""
    import dataclasses

    import pandas as pd

    from ihac_cli.config import resolve_config
    from ihac_cli.experiments import one_setting
    from ihac_cli.results import setting_of

    grid = dataclasses.asdict(resolve_config(env="SimpleDoorKey", method="llmxhrl", iterations=2,
                                             llm_backend="answers:smollm2-135m", llm_on_miss="ask:local"))
    own, offered_all, faster = (setting_of({**grid, **edit}) for edit in
                                ({}, {"options_offered": "all"}, {"learning_rate": 0.01}))
    frame = pd.DataFrame({"setting": [own, own, offered_all], "seed": [0, 1, 0]})
    assert one_setting(frame)["seed"].tolist() == [0, 1]
    assert one_setting(pd.DataFrame({"setting": [offered_all, faster], "seed": [0, 0]})) is None


def test_runs_with_an_auxiliary_phase_from_before_ppgs_value_head_are_a_setting_of_their_own(tmp_path):
    """The committed critic-only records (made at da7c176) and the same runs marked as PPG's
    (result.json's aux_phase, which today's runs write) are never averaged together; the older
    are named so even alone."""
    import shutil
    from pathlib import Path

    from ihac_cli.results import load_runs

    old = Path(__file__).resolve().parent.parent / "results" / "crafter-1m-critic-aux"
    shutil.copytree(old, tmp_path / "old")
    shutil.copytree(old, tmp_path / "new")
    for result in (tmp_path / "new").rglob("result.json"):
        result.write_text(json.dumps({**json.loads(result.read_text()), "aux_phase": "ppg"}))
    both = load_runs(tmp_path)
    assert len(both) == 4 and both.groupby(["method", "setting"]).ngroups == 4
    out = tmp_path / "out"
    assert runner.invoke(app, ["report", "--runs", str(tmp_path), "--out", str(out)]).exit_code == 0
    rows = list(csv.DictReader((out / "crafter.csv").open()))
    assert sorted((r["method"], r["setting"]) for r in rows) == [
        ("IHAC", "aux_phase=critic-only"), ("IHAC", "aux_phase=ppg"), ("PPO", "aux_phase=critic-only"),
        ("PPO", "aux_phase=ppg")]
    assert runner.invoke(app, ["report", "--runs", str(tmp_path / "old"), "--out", str(out)]).exit_code == 0
    assert {r["setting"] for r in csv.DictReader((out / "crafter.csv").open())} == {"aux_phase=critic-only"}
    assert runner.invoke(app, ["report", "--runs", str(tmp_path / "new"), "--out", str(out)]).exit_code == 0
    assert {r["setting"] for r in csv.DictReader((out / "crafter.csv").open())} == {""}
