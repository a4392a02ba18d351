"""The report's four-way token accounting (token-accounting.csv/.md): tokens sent, under the
paper's call model, completion only and billed, each over IHAC's beside the paper's ratios;
measured from ledgers that count calls, derived for records written before they did."""

import pandas as pd


def _run(env, method, seed, mode="", **ledger):
    table = {"SimpleDoorKey": "table1", "MakeStonePickaxe": "crafter", "LavaCross": "nethack"}[env]
    return {"env": env, "method": method, "seed": seed, "teacher": ledger.pop("teacher", "local:m"), "variant": "",
            "setting": "{}", "sweep_kind": None, "table": table,
            "iterations": 50, "llm_mode": mode, "llm_samples": 5, "options_offered": "applicable",
            **{f"llm_{k}": float(v) for k, v in ledger.items()}}


def _rows(runs):
    from ihac_cli.token_accounting import token_accounting_table

    return {r["method"]: r for r in token_accounting_table(pd.DataFrame(runs))}


def test_the_four_accountings_from_counted_ledgers_with_the_papers_ratios():
    ledger = {"ihac": dict(queries=100, score_queries=100, calls=300, score_calls=300, requested_tokens=30_000,
                           scored_tokens=600, requested_completion_tokens=0, billed_tokens=3_000),
              "llmxhrl": dict(queries=500, score_queries=500, calls=1_500, score_calls=1_500, requested_tokens=45_000,
                              scored_tokens=3_000, requested_completion_tokens=0, billed_tokens=4_500),
              "llm4teach": dict(queries=500, sample_queries=500, calls=2_500, sample_calls=2_500,
                                requested_tokens=100_000, scored_tokens=0, requested_completion_tokens=50_000,
                                billed_tokens=9_000)}
    runs = [_run("MakeStonePickaxe", m, s, **{**led, "requests": 1, "cache_hits": 1})
            for m, led in ledger.items() for s in (0, 1)]
    rows = _rows(runs)
    ihac, hrl, teach = rows["IHAC"], rows["LLMxHRL"], rows["LLM4Teach"]
    assert (ihac["queries"], ihac["calls_per_query"], ihac["calls"]) == ("100", "3", "measured")
    assert (ihac["sent"], ihac["sent_x"], hrl["sent_x"], teach["sent_x"]) == ("3e+04", "1", "1.5", "3.33")
    # IHAC: one call per phase-I step at its own 100 tokens a call; LLMxHRL: all 11 Crafter
    # options every step at 30 a call; LLM4Teach sampled 5 answers a step, as the paper's.
    assert (ihac["paper_calls"], ihac["paper_calls_from"]) == ("1e+04", "derived")
    assert (hrl["paper_calls"], hrl["paper_calls_x"], hrl["paper_calls_from"]) == ("1.65e+05", "16.5", "derived")
    assert (teach["paper_calls"], teach["paper_calls_x"], teach["paper_calls_from"]) == ("1e+05", "10", "measured")
    assert (ihac["completion"], hrl["completion_x"], teach["completion_x"]) == ("600", "5", "83.3")
    assert all(r["completion_from"] == "measured" for r in rows.values())
    assert (hrl["billed_x"], teach["billed_x"]) == ("1.5", "3")
    assert (ihac["paper_tokens"], ihac["paper_x"], hrl["paper_x"], teach["paper_x"]) == ("6.83e+05", "1", "52.3", "77")
    assert teach["setting"] == "" and teach["seeds"] == "2"


def test_minigrids_paper_offers_the_states_own_options_and_nethacks_ratio_is_its_saving():
    runs = [_run("SimpleDoorKey", "llmxhrl", 0, queries=10, score_queries=10, calls=25, score_calls=25,
                 requested_tokens=2_500, scored_tokens=50, requested_completion_tokens=0, billed_tokens=0),
            _run("SimpleDoorKey", "ihac", 0, queries=5, score_queries=5, calls=10, score_calls=10,
                 requested_tokens=2_000, scored_tokens=20, requested_completion_tokens=0, billed_tokens=0)]
    rows = _rows(runs)
    assert rows["LLMxHRL"]["paper_calls_from"] == "measured" and rows["LLMxHRL"]["paper_calls"] == "2.5e+03"
    assert rows["IHAC"]["paper_calls"] == "1e+03" and rows["LLMxHRL"]["paper_calls_x"] == "2.5"
    assert rows["IHAC"]["billed_x"] == ""  # nothing billed: no ratio
    nethack = [_run("LavaCross", m, 0, queries=10, score_queries=10, calls=10, score_calls=10, requested_tokens=t,
                    scored_tokens=0, requested_completion_tokens=0, billed_tokens=0)
               for m, t in (("ihac", 100), ("llmxhrl", 1_000))]
    rows = _rows(nethack)
    assert (rows["IHAC"]["paper_x"], rows["LLMxHRL"]["paper_x"]) == ("1", "10")


def test_records_before_the_call_counts_derive_a_score_querys_options_from_the_prompts():
    """IHAC's prompt and the baselines' differ only in their prefix (213 and 28 tokens for
    MakeStonePickaxe and the embedded model), so the difference in tokens per query gives the
    options a query scored: here 3, each call 50 tokens past the prefix."""
    from ihac_cli.token_accounting import prompt_tokens

    model = "local:SmolLM2-135M-Instruct.Q4_1"
    (ihac_prefix, labels), (base_prefix, _) = (prompt_tokens()[(model, "MakeStonePickaxe", s)] for s in ("ihac", "baseline"))
    assert (ihac_prefix, base_prefix) == (213, 28) and labels > 1
    old = [_run("MakeStonePickaxe", "ihac", 0, "", teacher=model, requests=10, cache_hits=990,
                requested_tokens=1_000 * 3 * (ihac_prefix + 50), prompt_tokens=1, completion_tokens=0, billed_tokens=1),
           _run("MakeStonePickaxe", "llmxhrl", 0, "", teacher=model, requests=100, cache_hits=4_900,
                requested_tokens=5_000 * 3 * (base_prefix + 50), billed_tokens=10),
           _run("MakeStonePickaxe", "llm4teach", 0, "sample", teacher=model, requests=5, cache_hits=2_495,
                requested_tokens=2_500 * 100, billed_tokens=500)]
    rows = _rows(old)
    ihac, hrl, teach = rows["IHAC"], rows["LLMxHRL"], rows["LLM4Teach"]
    assert (ihac["calls_per_query"], ihac["calls"], hrl["calls_per_query"]) == ("3", "derived", "3")
    assert ihac["paper_calls"] == f"{1_000 * (ihac_prefix + 50):.3g}" and ihac["paper_calls_from"] == "derived"
    assert hrl["paper_calls"] == f"{5_000 * 11 * (base_prefix + 50):.3g}"
    assert ihac["completion"] == f"{3_000 * labels:.3g}" and ihac["completion_from"] == "derived"
    # A sampled run's ledger holds one entry per answer: K = 5 a query, the paper's call model.
    assert (teach["queries"], teach["calls_per_query"], teach["calls"]) == ("500", "5", "measured")
    assert (teach["paper_calls"], teach["paper_calls_from"], teach["completion_from"]) == ("2.5e+05", "measured", "n/a")


def test_a_run_resumed_from_an_older_checkpoint_is_accounted_as_an_older_record():
    from ihac_cli.token_accounting import _counted

    run = pd.Series(_run("SimpleDoorKey", "ihac", 0, queries=5, calls=10, legacy_entries=3))
    assert not _counted(run) and _counted(pd.Series(_run("SimpleDoorKey", "ihac", 0, queries=5, calls=10)))
    assert not _counted(pd.Series({k: v for k, v in run.items() if not k.startswith("llm_") or k == "llm_mode"}))


def test_the_committed_records_are_accounted_four_ways():
    """results/crafter-embedded-50: every cell but the tokens sent and billed is derived (the
    ledger did not count calls then); the derived options per query are about 3.6."""
    from pathlib import Path

    from ihac_cli.report import build

    root = Path(__file__).resolve().parent.parent / "results" / "crafter-embedded-50"
    rows = {r["method"]: r for r in build(root, None)["tables"]["token-accounting"]}
    assert set(rows) == {"IHAC", "LLM4Teach", "LLMxHRL"}
    assert all(3.4 < float(r["calls_per_query"]) < 3.8 and r["calls"] == "derived" for r in rows.values())
    # Made before Crafter's default became the paper's offering (all 11): named as applicable.
    assert rows["LLMxHRL"]["paper_x"] == "52.3" and rows["LLM4Teach"]["setting"] == \
        "llm_mode=score, options_offered=applicable"
    assert 1.4 < float(rows["LLMxHRL"]["sent_x"]) < 1.7 and float(rows["LLMxHRL"]["paper_calls_x"]) > 10
