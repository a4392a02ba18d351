"""The embedded local model (SmolLM2-135M GGUF through transformers), offline."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.envs import get_task
from ihac_cli.llm.gateway import Gateway, LLMSettings
from ihac_cli.llm.local import LocalBackend
from ihac_cli.llm.prompts import load_template

TASK = get_task("KIB")
OPTIONS = ["explore", "go to box, toggle box"]


@pytest.fixture(scope="module")
def backend():
    b = LocalBackend()
    _ = b.lm  # load once for the module
    return b


def test_scores_with_and_without_prefix_reuse_agree(backend):
    tpl = load_template(TASK.name)
    args = (tpl.prefix, tpl.suffix("Agent sees box, holds nothing.", OPTIONS), OPTIONS)
    backend.reuse_prefix = True
    reused, usage = backend.score(*args)
    again, _ = backend.score(*args)  # the cached prefix is cropped back between queries
    backend.reuse_prefix = False
    fresh, _ = backend.score(*args)
    backend.reuse_prefix = True
    assert [len(x) for x in reused] == [len(x) for x in fresh] and all(len(x) > 0 for x in reused)
    np.testing.assert_allclose(np.concatenate(reused), np.concatenate(fresh), atol=1e-3)
    np.testing.assert_allclose(np.concatenate(reused), np.concatenate(again), atol=1e-5)
    assert usage.prompt_tokens > 2 * backend.count_tokens(tpl.prefix)


def test_running_the_state_once_scores_like_running_it_per_option(backend, monkeypatch):
    """The two ways of scoring (the state's tokens once, then the options; or state + option
    per row) agree, and the prefix's cache is intact after either (NetHack's long states take
    the first way)."""
    from ihac_cli.llm import local

    tpl = load_template(TASK.name)
    args = (tpl.prefix, tpl.suffix("Agent sees box, holds nothing.", OPTIONS), OPTIONS)
    ways = {}
    for threshold in (10**9, -1, 10**9):
        monkeypatch.setattr(local, "STATE_ONCE_TOKENS", threshold)
        ways.setdefault(threshold, []).append(np.concatenate(backend.score(*args)[0]))
    np.testing.assert_allclose(ways[-1][0], ways[10**9][0], atol=1e-4)
    np.testing.assert_allclose(ways[10**9][0], ways[10**9][1], atol=1e-5)  # nothing left behind


def test_generation_is_reproducible(backend):
    tpl = load_template(TASK.name)
    args = (tpl.prefix, tpl.suffix("Agent sees box, holds nothing.", OPTIONS))
    greedy = [backend.generate(*args, temperature=0, max_tokens=12, seed=s)[0] for s in (1, 2)]
    assert greedy[0] == greedy[1]
    sampled = backend.generate(*args, temperature=1.0, max_tokens=12, seed=7)
    assert sampled == backend.generate(*args, temperature=1.0, max_tokens=12, seed=7)
    assert 0 < sampled[1].completion_tokens <= 12


def test_answers_decoded_side_by_side_equal_those_decoded_one_by_one(backend):
    """``generate_many`` gives each seed's answer as ``generate`` does, and leaves the
    prefix's cached states as it found them (a later score is unchanged)."""
    tpl = load_template(TASK.name)
    args = (tpl.prefix, tpl.suffix("Agent sees box, holds nothing.", OPTIONS))
    before = np.concatenate(backend.score(*args, OPTIONS)[0])
    seeds = [3, 4, 5, 6]
    for temperature in (1.0, 0.0):
        alone = [backend.generate(*args, temperature=temperature, max_tokens=12, seed=s) for s in seeds]
        together = backend.generate_many(*args, temperature=temperature, max_tokens=12, seeds=seeds)
        assert together == alone
    assert len({text for text, _ in alone}) == 1  # greedy: one answer for every seed
    np.testing.assert_allclose(np.concatenate(backend.score(*args, OPTIONS)[0]), before, atol=1e-5)


@pytest.mark.parametrize("mode", ["score", "sample", "choice"])
def test_every_mode_gives_a_distribution(backend, tmp_path, mode):
    gw = Gateway(LLMSettings(mode=mode, samples=2, max_tokens=12, cache_dir=str(tmp_path)), backend=backend)
    dist = gw.option_distribution(TASK, "Agent sees box, holds nothing.", OPTIONS)
    assert dist.shape == (2,) and dist.sum() == pytest.approx(1) and (dist >= 0).all()
    assert gw.ledger.totals()["requests"] >= 1 and gw.ledger.totals()["billed_tokens"] > 0


def test_llm_ask_works_offline_and_the_second_ask_is_free(tmp_path, backend):
    runner = CliRunner()
    args = ["llm", "ask", "--env", "KeyInBox", "--obs", "Agent sees <box>, holds <nothing>.",
            "--llm-cache", str(tmp_path)]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    assert "go to box, toggle box" in first.output and "explore" in first.output
    second = json.loads(runner.invoke(app, [*args, "--json"]).output)
    assert second["ledger"]["cache_hits"] == 1 and second["ledger"]["billed_tokens"] == 0
    assert sum(second["distribution"].values()) == pytest.approx(1)
    stats = runner.invoke(app, ["llm", "stats", "--llm-cache", str(tmp_path)])
    assert stats.exit_code == 0 and "1 entries" in stats.output


def test_a_missing_local_model_is_a_clear_error(tmp_path):
    result = CliRunner().invoke(app, ["llm", "ask", "--llm-model", str(tmp_path / "nope.gguf"), "--no-llm-cache"])
    assert result.exit_code == 2 and "does not exist" in result.output


def test_llm_agree_takes_the_prompt_style(tmp_path, backend):
    runner = CliRunner()
    args = ["llm", "agree", "--env", "SDK", "--episodes", "1", "--llm-cache", str(tmp_path), "--json"]
    stats = {}
    for style in ("ihac", "baseline"):
        result = runner.invoke(app, [*args, "--prompt", style])
        assert result.exit_code == 0, result.output
        stats[style] = json.loads(result.output)
        assert stats[style]["prompt"] == style and 0 <= stats[style]["expert_probability"] <= 1
    # The two styles are two different prompts: neither is answered from the other's cache.
    assert stats["baseline"]["ledger"]["requests"] >= 1
    assert stats["ihac"]["ledger"]["requested_tokens"] > stats["baseline"]["ledger"]["requested_tokens"]
    bad = runner.invoke(app, [*args, "--prompt", "fancy"])
    assert bad.exit_code == 2 and "unknown prompt style 'fancy'" in bad.output
