"""An answer set never passes its made-up answers off as a model's: a prompt the set lacks is a
ledger miss (reported in result.json and the summary), never written under the model's key
nor billed as sent; a cache entry records where its answer came from and only a model's own
answers are served and exported as its answers. Scripted models; no model is loaded."""

import json

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.envs import get_task
from ihac_cli.errors import UserError
from ihac_cli.llm.answers import AnswersBackend, export_answers, import_answers, read_answers
from ihac_cli.llm.backends import Usage
from ihac_cli.llm.cache import PromptCache, cache_key
from ihac_cli.llm.gateway import Gateway, LLMSettings
from ihac_cli.llm.ledger import LedgerRow
from ihac_cli.llm.prompts import load_template

from .answer_sets import MODEL, TINY, sdk_entries, write_set

runner = CliRunner()
SDK = get_task("SDK")


class Scripted:
    """Stands in for the model the set was recorded from (same kind and name: same cache keys)."""

    def __init__(self, kind=MODEL[0], model=MODEL[1]):
        self.kind, self.model, self.calls = kind, model, 0

    def score(self, prefix, suffix, continuations):
        self.calls += 1
        return [[-1.0 - i] for i in range(len(continuations))], Usage(100 * len(continuations))


def _missing_state(entries, options=("explore",)):
    """An SDK prompt the set lacks (the set keeps one entry)."""
    tpl = load_template("SimpleDoorKey")
    held = {e["request"]["prompt"] for e in entries}
    for state in ("Agent sees key, holds nothing.", "Agent sees nothing, holds nothing.", "Agent sees door, holds key."):
        opts = SDK.text_options(state)
        if tpl.prefix + tpl.suffix(state, opts) not in held:
            return state, opts
    raise AssertionError("no missing state")


def _key(state, options, backend=MODEL):
    tpl = load_template("SimpleDoorKey")
    return cache_key(backend=backend[0], model=backend[1], prompt=tpl.prefix + tpl.suffix(state, options),
                     options=options, mode="score", params={}, sample=0)


def test_uniform_misses_are_not_cached_as_the_models_nor_billed_as_sent_and_are_counted(tmp_path):
    kept = sdk_entries()[:1]
    path = tmp_path / "one.jsonl"
    write_set(path, kept)
    state, options = _missing_state(kept)
    cache_dir = tmp_path / "cache"
    settings = LLMSettings(backend=f"answers:{path}", on_miss="uniform", cache_dir=str(cache_dir))
    gw = Gateway(settings)
    dist = gw.option_distribution(SDK, state, options)
    assert list(dist) == pytest.approx([1 / len(options)] * len(options))
    gw.option_distribution(SDK, state, options)  # met again: a miss again (the memo), not a hit
    totals = gw.ledger.totals()
    assert (totals["requests"], totals["cache_hits"], totals["misses"], totals["billed_tokens"]) == (0, 0, 2, 0)
    gw.cache.close()
    # A later run of the model with that cache asks the model: nothing was written under its key.
    cache = PromptCache(cache_dir)
    assert cache.get(_key(state, options)) is None and cache.stats()["entries"] == 0
    model = Scripted()
    real = Gateway(LLMSettings(backend="local", cache_dir=None), backend=model, cache=cache)
    real.option_distribution(SDK, state, options)
    assert model.calls == 1 and real.ledger.totals()["requests"] == 1
    stored = cache.get(_key(state, options))
    assert stored["source"] == {"from": "model"} and stored["usage"]["prompt_tokens"] > 0


def test_a_set_hit_is_free_and_the_set_answers_whatever_the_cache_holds(tmp_path):
    kept = sdk_entries()[:1]
    path = tmp_path / "one.jsonl"
    write_set(path, kept)
    entry = kept[0]
    cache = PromptCache(tmp_path / "cache")
    cache.set(entry["key"], {**entry, "value": [[-9.0]] * len(entry["value"]), "source": {"from": "model"}})
    gw = Gateway(LLMSettings(backend=f"answers:{path}", cache_dir=None), cache=cache)
    state = entry["request"]["prompt"].rsplit("Observation : ", 1)[1].split(" Choose an option")[0]
    dist = gw.option_distribution(SDK, state, entry["request"]["options"])
    assert not all(abs(p - dist[0]) < 1e-12 for p in dist)  # the set's answer, not the cache's uniform one
    totals = gw.ledger.totals()
    assert (totals["requests"], totals["cache_hits"], totals["misses"], totals["billed_tokens"]) == (0, 1, 0, 0)
    assert totals["requested_tokens"] == entry["usage"]["prompt_tokens"] + entry["usage"]["completion_tokens"]


def test_ask_on_miss_caches_and_bills_the_answer_as_the_asked_models_own(tmp_path):
    kept = sdk_entries()[:1]
    path = tmp_path / "one.jsonl"
    write_set(path, kept)
    state, options = _missing_state(kept)
    other = Scripted("openai", "other-model")
    backend = AnswersBackend(str(path), "ask:openai", fallback=other)
    cache = PromptCache(tmp_path / "cache")
    gw = Gateway(LLMSettings(backend=f"answers:{path}", on_miss="ask:openai", cache_dir=None), backend=backend,
                 cache=cache)
    gw.option_distribution(SDK, state, options)
    totals = gw.ledger.totals()
    assert other.calls == 1 and totals["requests"] == 1 and totals["billed_tokens"] > 0 and totals["misses"] == 0
    assert cache.get(_key(state, options)) is None  # never under the set's model
    assert cache.get(_key(state, options, ("openai", "other-model")))["source"] == {"from": "model"}


def test_uniform_answers_an_older_ihac_cached_under_the_models_key_are_neither_served_nor_exported(tmp_path, capsys):
    state, options = "Agent sees key, holds nothing.", SDK.text_options("Agent sees key, holds nothing.")
    tpl = load_template("SimpleDoorKey")
    request = {"backend": MODEL[0], "model": MODEL[1], "prompt": tpl.prefix + tpl.suffix(state, options),
               "options": options, "mode": "score", "params": {}, "sample": 0}
    cache = PromptCache(tmp_path / "cache")
    poisoned = {"value": [[0.0] for _ in options], "usage": {"prompt_tokens": 0, "completion_tokens": 0},
                "request": request, "task": "SimpleDoorKey", "template": "ihac"}  # ihac 0.4.2's uniform miss
    cache.set(cache_key(**request), poisoned)
    with pytest.raises(UserError, match="no cached answers to export"):
        export_answers(cache, tmp_path / "out.jsonl")
    model = Scripted()
    gw = Gateway(LLMSettings(backend="local", cache_dir=None), backend=model, cache=cache)
    dist = gw.option_distribution(SDK, state, options)
    assert model.calls == 1 and gw.ledger.totals()["requests"] == 1 and dist[0] > dist[1]
    assert "no model gave" in capsys.readouterr().err
    header = export_answers(cache, tmp_path / "out.jsonl")  # the model's answer, now
    assert header["entries"] == 1 and read_answers(tmp_path / "out.jsonl")[1][0]["usage"]["prompt_tokens"] > 0


def test_imported_answers_record_their_set_and_are_served_as_the_models(tmp_path):
    kept = sdk_entries()[:2]
    path = tmp_path / "two.jsonl.gz"
    head = write_set(path, kept)
    cache = PromptCache(tmp_path / "cache")
    import_answers(path, cache)
    stored = cache.get(kept[0]["key"])
    assert stored["source"] == {"from": "answers", "sha256": head["sha256"], "model": ":".join(MODEL)}
    model = Scripted()
    gw = Gateway(LLMSettings(backend="local", cache_dir=None), backend=model, cache=cache)
    state = kept[0]["request"]["prompt"].rsplit("Observation : ", 1)[1].split(" Choose an option")[0]
    gw.option_distribution(SDK, state, kept[0]["request"]["options"])
    assert model.calls == 0 and gw.ledger.totals()["cache_hits"] == 1
    assert export_answers(cache, tmp_path / "again.jsonl")["sha256"] == head["sha256"]


def test_a_train_run_reports_its_misses_and_policy_and_leaves_the_cache_clean(tmp_path):
    path = tmp_path / "sdk.jsonl"
    write_set(path, sdk_entries()[:1])
    cache = tmp_path / "cache"
    done = runner.invoke(app, ["train", *TINY, "--runs-dir", str(tmp_path / "runs"), "--run-name", "u",
                               "--llm", f"answers:{path}", "--llm-on-miss", "uniform", "--llm-cache", str(cache)])
    assert done.exit_code == 0, done.output
    result = json.loads((tmp_path / "runs" / "u" / "result.json").read_text())
    led = result["llm"]
    assert led["misses"] > 0 and led["requests"] == 0 and led["billed_tokens"] == 0
    assert result["llm_on_miss"] == "uniform"
    assert f"{led['misses']:,} the answer set lacked" in done.output
    header = (tmp_path / "runs" / "u" / "metrics.csv").read_text().splitlines()[0]
    assert "llm_misses" in header.split(",")
    assert PromptCache(cache).stats()["entries"] == 0


def test_a_ledger_recorded_before_misses_were_counted_still_loads():
    old = {"requests": 3, "cache_hits": 4, "prompt_tokens": 5, "completion_tokens": 0, "requested_tokens": 9,
           "parse_failures": 0, "seconds": 0.5, "billed_tokens": 5}  # an ihac 0.4.2 checkpoint's or result's
    row = LedgerRow.from_dict(old)
    assert (row.requests, row.cache_hits, row.misses, row.seconds) == (3, 4, 0, 0.5)
