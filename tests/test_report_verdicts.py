"""Verdicts with the statistics the field trusts (rliable's estimators, ihac_cli/stats.py):
the IQM with its stratified-bootstrap interval, the probability of improvement and the
performance profiles, on small synthetic records; the same records give the same numbers."""

import csv
import dataclasses
import json

import numpy as np
import pytest

from ihac_cli import report, stats
from ihac_cli.config import resolve_config


def test_the_iqm_is_rliables_25_percent_trimmed_mean():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4, 7, 12, 13):
        scores = rng.normal(size=(5, n))
        assert np.allclose(stats.iqm(scores, axis=1), scipy_stats.trim_mean(scores, 0.25, axis=1))
        assert stats.iqm(scores) == pytest.approx(scipy_stats.trim_mean(scores, 0.25, axis=None))
    assert stats.iqm(np.array([0.0, 1.0, 2.0, 100.0])) == 1.5  # the outer quarters are cut


def test_the_probability_of_improvement():
    scipy_stats = pytest.importorskip("scipy.stats")
    better, worse = [np.array([0.9, 1.0, 1.0]), np.array([0.8, 0.9])], [np.array([0.1, 0.5, 0.2]), np.array([0.3])]
    assert stats.improvement_interval(better, worse, "k") == (1.0, 1.0, 1.0)
    assert stats.improvement_interval(worse, better, "k") == (0.0, 0.0, 0.0)
    point, lo, hi = stats.improvement_interval(better, better, "k")
    assert point == 0.5 and lo < 0.5 < hi
    # Per task it is the Mann-Whitney U over nx * ny, ties counting a half (rliable's definition).
    x, y = np.array([1.0, 2.0, 3.0, 3.0]), np.array([2.0, 3.0, 0.0])
    u = scipy_stats.mannwhitneyu(x, y, alternative="greater").statistic
    assert stats.probability_of_improvement([x], [y]) == pytest.approx(u / 12)
    assert stats.probability_of_improvement([x, x], [y, x]) == pytest.approx((u / 12 + 0.5) / 2)


def test_bootstraps_are_reproducible_and_stratified():
    tasks = [np.array([0.1, 0.5, 0.9]), np.array([1.0, 1.0])]
    assert stats.iqm_interval(tasks, "a") == stats.iqm_interval(tasks, "a")
    draw = lambda key: stats.resample(tasks, 100, stats.generator(key))  # noqa: E731
    assert (draw("a") == draw("a")).all() and not (draw("a") == draw("b")).all()  # each estimate draws its own
    draws = stats.resample(tasks, 1000, stats.generator("c"))
    assert draws.shape == (1000, 5) and set(np.unique(draws[:, 3:])) == {1.0}  # a task's runs stay in it
    assert set(np.unique(draws[:, :3])) == {0.1, 0.5, 0.9}
    share, lo, hi = stats.profile(tasks, [0.0, 0.5, 1.0], "d")
    assert share.tolist() == pytest.approx([1.0, 0.6, 0.0]) and (lo <= share).all() and (share <= hi).all()
    reached, _, _ = stats.profile([np.array([10.0, np.inf])], [5.0, 10.0, 1e9], "e", above=False)
    assert reached.tolist() == [0.0, 0.5, 0.5]  # a run that never got there never counts


# Each method's final success and first 0.9 (None: never, counted at the 4,000-step budget) per task.
RUNS = {
    "ihac": {"SimpleDoorKey": [(1.0, 1000), (0.95, 2000), (1.0, 1000)], "KeyInBox": [(0.9, 2000), (1.0, 1000)]},
    "llmxhrl": {"SimpleDoorKey": [(1.0, 1000), (0.95, 2000), (1.0, 1000)], "KeyInBox": [(0.9, 2000), (1.0, 1000)]},
    "llm4teach": {"SimpleDoorKey": [(0.5, None), (0.6, 4000), (0.4, None)], "KeyInBox": [(0.2, None), (0.3, None)]},
    "ppo": {"SimpleDoorKey": [(0.0, None), (0.1, None)]},
}


def _write_records(root):
    for method, tasks in RUNS.items():
        for task, runs in tasks.items():
            for seed, (final, first) in enumerate(runs):
                run = root / f"{task}-{method}-seed{seed}"
                run.mkdir(parents=True)
                cfg = {**dataclasses.asdict(resolve_config(env=task, method=method, iterations=4,
                                                           llm_backend="oracle")), "seed": seed}
                (run / "config.json").write_text(json.dumps({"config": cfg, "versions": {"ihac-cli": "test"}}))
                rows = [{"iteration": i, "env_steps": 1000 * i, "avg_return": 0.5, "avg_steps": 10.0,
                         "success_rate": 0.9 if first is not None and 1000 * i >= first else 0.1} for i in (1, 2, 3, 4)]
                with (run / "eval.csv").open("w", newline="") as fh:
                    writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
                    writer.writeheader()
                    writer.writerows(rows)
                test = {"success_rate": final, "avg_return": final, "avg_steps": 10.0, "avg_steps_success": 9.0, "success_se": 0.0,
                        "test_episodes": 4, "checkpoint": "latest"}
                (run / "result.json").write_text(json.dumps({"teacher": None if method == "ppo" else "oracle",
                                                             "env_steps": 4000, "final_test": test}))


def _csv(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_the_verdict_tables_and_figure(tmp_path):
    _write_records(tmp_path / "runs")
    report.build(tmp_path / "runs", tmp_path / "a")
    aggregate = _csv(tmp_path / "a" / "aggregate.csv")
    assert [(r["method"], r["tasks"], r["runs"], r["tasks_missing"]) for r in aggregate] == [
        ("IHAC", "2", "5", ""), ("LLM4Teach", "2", "5", ""), ("LLMxHRL", "2", "5", ""), ("PPO", "1", "2", "KeyInBox")]
    assert {(r["table"], r["iterations"], r["teacher"]) for r in aggregate} == {("table1", "4", "oracle")}
    ihac = aggregate[0]
    assert float(ihac["final_success_iqm"]) == pytest.approx(stats.iqm(np.array([1.0, 0.95, 1.0, 0.9, 1.0])), abs=5e-4)
    assert float(ihac["final_success_ci_low"]) <= float(ihac["final_success_iqm"]) <= float(ihac["final_success_ci_high"])
    assert ihac["steps_to_0.9_never"] == "0/5" and aggregate[1]["steps_to_0.9_never"] == "4/5"
    assert aggregate[1]["steps_to_0.9_iqm"] == "4000"  # never reached: the budget
    improvement = {r["versus"]: r for r in _csv(tmp_path / "a" / "improvement.csv")}
    assert list(improvement) == ["LLM4Teach", "LLMxHRL", "PPO"]
    dominated = improvement["LLM4Teach"]
    for name in ("final_success", "steps_to_0.9"):
        assert (dominated[f"{name}_p"], dominated[f"{name}_ci_low"], dominated[f"{name}_ci_high"]) == ("1.000",) * 3
        assert dominated[f"{name}_verdict"] == "IHAC better"
        same = improvement["LLMxHRL"]
        assert same[f"{name}_p"] == "0.500" and float(same[f"{name}_ci_low"]) < 0.5 < float(same[f"{name}_ci_high"])
        assert same[f"{name}_verdict"] == "not separated (interval holds 0.5)"
    assert (improvement["PPO"]["tasks"], improvement["PPO"]["runs"]) == ("1", "3/2")  # the tasks both ran
    profiles = _csv(tmp_path / "a" / "profiles.csv")
    success = [r for r in profiles if r["metric"] == "final_success"]
    assert len(success) == 4 * report.PROFILE_POINTS
    assert [r["share"] for r in success if r["method"] == "IHAC"][:2] == ["1.000", "1.000"]
    steps = [r for r in profiles if r["metric"] == "steps_to_0.9" and r["method"] == "LLM4Teach"]
    assert steps[-1]["threshold"] == "4000" and steps[-1]["share"] == "0.200"  # 1 of 5 reached 0.9, at the budget
    md = (tmp_path / "a" / "improvement.md").read_text()
    assert md.startswith("| table | iterations | teacher | method | versus |") and f"seed {stats.BOOTSTRAP_SEED}" in md
    png = (tmp_path / "a" / "verdicts-table1-oracle-4.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    # Reproducible: the same records give the same numbers, byte for byte.
    report.build(tmp_path / "runs", tmp_path / "b")
    for name in ("aggregate", "improvement", "profiles"):
        assert (tmp_path / "a" / f"{name}.csv").read_bytes() == (tmp_path / "b" / f"{name}.csv").read_bytes()
