"""The report's curves as a reader sees them, on small synthetic records: success bands stay
inside [0, 1], the env-steps row is cut at the teacher-guided methods' budget (or on a log
axis), its ticks read 0.1M, Crafter gets a panel per achievement, and IHAC+ runs recorded as
IHAC with IHAC+'s anchor count as IHAC+."""

import dataclasses
from pathlib import Path

import matplotlib.axes
import numpy as np
import pytest

from ihac_cli.config import resolve_config
from ihac_cli.envs import get_task, report_table
from ihac_cli.report import _millions, as_registered, plot_curves
from ihac_cli.results import Run, runs_frame


def _run(env, method, seed, success, steps_per_eval=1000, teacher="oracle", extra=None, **config):
    family = get_task(env).family
    evals = [{"iteration": str(10 * (i + 1)), "env_steps": str(steps_per_eval * (i + 1)), "success_rate": str(s),
              "avg_return": str(2 * s), "avg_steps": str(100 * (1 - s)), **{k: str(v[i]) for k, v in (extra or {}).items()}}
             for i, s in enumerate(success)]
    cfg = {**dataclasses.asdict(resolve_config(env=env, method=method, iterations=10 * len(success))), "seed": seed,
           **config}
    return Run(Path(f"/x/{env}-{method}-{seed}"), cfg, {"teacher": teacher if method != "ppo" else None}, evals, [],
               report_table(family))


@pytest.fixture
def drawn(monkeypatch):
    """Every band drawn: (axes, lower, upper)."""
    bands = []
    original = matplotlib.axes.Axes.fill_between

    def spy(self, x, y1, y2=0, **kwargs):
        bands.append((self, np.asarray(y1, dtype=float), np.asarray(y2, dtype=float)))
        return original(self, x, y1, y2, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "fill_between", spy)
    return bands


def test_success_bands_stay_within_0_and_1_and_the_steps_axis_is_cut(tmp_path, drawn):
    runs = [_run("SimpleDoorKey", "ihac", 0, [0.2, 1.0, 1.0, 1.0]), _run("SimpleDoorKey", "ihac", 1, [0.0, 0.4, 1.0, 0.0]),
            _run("SimpleDoorKey", "ppo", 0, [0.0, 0.0, 0.1, 0.9], steps_per_eval=10_000),
            _run("SimpleDoorKey", "ppo", 1, [0.0, 0.0, 0.9, 0.1], steps_per_eval=10_000)]
    [png] = plot_curves(runs, tmp_path, lambda r: r.label)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    success = [(lo, hi) for ax, lo, hi in drawn if "success rate" in ax.get_title()]
    assert len(success) == 4  # two labels x two rows
    assert all(lo.min() >= 0 and hi.max() <= 1 for lo, hi in success)
    assert any(hi.max() == 1 for _, hi in success) and any(lo.min() == 0 for lo, _ in success)  # clipped, not shifted
    # Returns are not rates: their band is mean ± std as it is (here past 1; returns are 2 x success).
    assert any(hi.max() > 1 for ax, _, hi in drawn if "return" in ax.get_title())
    steps_axes = {ax for ax, _, _ in drawn if ax.get_xlabel().startswith("env steps")}
    assert len(steps_axes) == 3
    for ax in steps_axes:  # IHAC's 4k steps, not PPO's 40k
        assert ax.get_xlim()[1] == pytest.approx(1.02 * 4000)
        assert ax.get_xlabel() == "env steps, cut at 0.004M (PPO: 0.04M)"
    drawn.clear()
    plot_curves(runs, tmp_path, lambda r: r.label, steps_axis="full")
    assert all(ax.get_xlim()[1] > 40_000 for ax, _, _ in drawn if ax.get_xlabel() == "env steps")
    drawn.clear()
    plot_curves(runs, tmp_path, lambda r: r.label, steps_axis="log")
    assert {ax.get_xscale() for ax, _, _ in drawn if ax.get_xlabel().startswith("env steps")} == {"log"}


def test_env_step_ticks_read_in_millions():
    assert [_millions(v) for v in (0, 25_000, 100_000, 125_000, 1_500_000, 12_000_000)] == \
        ["0", "0.025M", "0.1M", "0.125M", "1.5M", "12M"]


def test_crafter_gets_a_success_panel_per_achievement(tmp_path, drawn):
    goals = ("collect_wood", "place_table", "make_wood_pickaxe", "collect_stone", "make_stone_pickaxe")
    extra = {g: [1.0 - 0.2 * k, 0.9 - 0.2 * k] for k, g in enumerate(goals)}
    runs = [_run("MakeStonePickaxe", "ihac", s, [0.0, 0.0], extra=extra) for s in (0, 1)]
    plot_curves(runs, tmp_path, lambda r: r.label)
    titles = {ax.get_title() for ax, _, _ in drawn}
    assert titles == {f"{g} success" for g in goals} | {"MakeStonePickaxe: return", "MakeStonePickaxe: episode length"}
    assert not any("success rate" in t for t in titles)  # the task's own success: its last achievement's panel


def test_runs_in_ihac_plus_default_setting_count_as_ihac_plus():
    plus = resolve_config(env="TwoDoorKey", method="ihac+", iterations=40)
    anchored = {"anchor_kl_coef": plus.anchor_kl_coef, "anchor_kl_iterations": plus.anchor_kl_iterations}
    assert anchored["anchor_kl_coef"] > 0
    runs = [_run("TwoDoorKey", "ihac", 0, [0.5] * 4), _run("TwoDoorKey", "ihac", 0, [0.6] * 4, **anchored),
            _run("TwoDoorKey", "ihac", 0, [0.6] * 4, anchor_kl_coef=0.5, anchor_kl_iterations=4),  # another setting
            _run("TwoDoorKey", "llm4teach", 0, [0.7] * 4)]
    for i, r in enumerate(runs):
        r.path = Path(f"/x/{i}")
    counted = as_registered(runs_frame(runs))
    assert list(zip(counted["method"], counted["label"])) == [
        ("ihac", "IHAC (oracle)"), ("ihac+", "IHAC+ (oracle)"), ("ihac", "IHAC (oracle)"),
        ("llm4teach", "LLM4Teach (oracle)")]
    assert as_registered(runs_frame([runs[0], runs[3]]))["method"].tolist() == ["ihac", "llm4teach"]
