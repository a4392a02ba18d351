"""Teacher answer sets: export the embedded model's answers after a short run, import them in a
fresh process, rerun the same seed from the set: identical metrics, no model loaded, nothing
billed; a tampered set is refused."""

import csv
import gzip
import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.trainer import TIMING_COLUMNS

runner = CliRunner()
TINY = ["--env", "SDK", "--method", "ihac", "--seed", "1", "--iterations", "3", "--num-envs", "2", "--quiet",
        "--set", "trajectories_per_iteration=2", "--set", "eval_every=3", "--set", "eval_episodes=1",
        "--set", "final_eval_episodes=2", "--set", "pretrain_fraction=0.67"]
#: Who answered differs between the runs (sent vs from the set); what they answered must not.
LEDGER_SOURCE = {"llm_requests", "llm_cache_hits", "llm_billed_tokens", "llm_prompt_tokens",
                 "llm_completion_tokens", "llm_sent_calls", *TIMING_COLUMNS}


def _rows(run):
    with (run / "metrics.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in LEDGER_SOURCE} for r in csv.DictReader(fh)]


def _fresh(args, check_no_model=True):
    """`ihac ARGS` in a new interpreter; fails if the embedded model was loaded there."""
    code = ("import sys\nfrom ihac_cli.cli import main\nrc = main(sys.argv[1:])\n"
            "from ihac_cli.llm import local\n"
            + ("assert local._load.cache_info().currsize == 0, 'the model was loaded'\n" if check_no_model else "")
            + "sys.exit(rc)\n")
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = tmp_path_factory.mktemp("answers")
    cache = root / "cache"
    first = runner.invoke(app, ["train", *TINY, "--runs-dir", str(root / "runs"), "--run-name", "model",
                                "--llm-cache", str(cache)])
    assert first.exit_code == 0, first.output
    out = root / "sdk.jsonl"
    exported = runner.invoke(app, ["llm", "export", "--out", str(out), "--llm-cache", str(cache)])
    assert exported.exit_code == 0, exported.output
    return root, out


def test_a_run_from_the_answer_set_is_the_same_run_without_the_model(made):
    root, answers = made
    done = _fresh(["train", *TINY, "--runs-dir", str(root / "runs"), "--run-name", "set", "--llm", f"answers:{answers}",
                   "--no-llm-cache"])
    assert done.returncode == 0, done.stderr
    model, replay = root / "runs" / "model", root / "runs" / "set"
    assert _rows(model) == _rows(replay)
    a, b = (json.loads((r / "result.json").read_text()) for r in (model, replay))
    assert a["final_test"] == b["final_test"]
    assert a["llm"]["billed_tokens"] > 0 and a["llm"]["requests"] > 0
    assert b["llm"]["billed_tokens"] == 0 and b["llm"]["requests"] == 0
    assert b["llm"]["requested_tokens"] == a["llm"]["requested_tokens"]  # as the set recorded them
    assert b["teacher"] == f"answers:{a['teacher']}"


def test_import_in_a_fresh_process_fills_an_empty_cache(made, tmp_path):
    root, answers = made
    cache = tmp_path / "empty"
    done = _fresh(["llm", "import", str(answers), "--llm-cache", str(cache)])
    assert done.returncode == 0 and "imported" in done.stdout, done.stderr
    again = _fresh(["train", *TINY, "--runs-dir", str(tmp_path), "--run-name", "cached", "--llm-cache", str(cache)])
    assert again.returncode == 0, again.stderr  # the local backend, answered wholly from the imported cache
    assert _rows(tmp_path / "cached") == _rows(root / "runs" / "model")


def test_the_set_is_sorted_stable_and_names_its_model(made, tmp_path):
    root, answers = made
    lines = answers.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["format"] == "ihac-answers" and header["model"] == "SmolLM2-135M-Instruct.Q4_1"
    assert header["entries"] == len(lines) - 1 and header["tasks"] == ["SimpleDoorKey"]
    keys = [json.loads(line)["key"] for line in lines[1:]]
    assert keys == sorted(keys)
    entry = json.loads(lines[1])
    assert {"prompt", "options", "mode", "params", "sample"} <= set(entry["request"]) and entry["usage"]["prompt_tokens"] > 0
    gz = tmp_path / "sdk.jsonl.gz"
    cache = root / "cache"
    assert runner.invoke(app, ["llm", "export", "--out", str(gz), "--llm-cache", str(cache)]).exit_code == 0
    assert gzip.decompress(gz.read_bytes()).decode() == answers.read_text()


def test_a_tampered_or_foreign_set_is_refused_with_one_line(made, tmp_path):
    _, answers = made
    lines = answers.read_text().splitlines()
    entry = json.loads(lines[1])
    entry["value"] = [[0.0] for _ in entry["value"]] if entry["request"]["mode"] == "score" else "go to door"
    tampered = tmp_path / "tampered.jsonl"
    tampered.write_text("\n".join([lines[0], json.dumps(entry, sort_keys=True, separators=(",", ":")), *lines[2:]]) + "\n")
    foreign = tmp_path / "foreign.jsonl"
    foreign.write_text('{"hello": 1}\n')
    for path, needle in ((tampered, "does not match its content hash"), (foreign, "is not an answer set")):
        for args in (["llm", "import", str(path), "--llm-cache", str(tmp_path / "c")],
                     ["train", *TINY, "--runs-dir", str(tmp_path), "--llm", f"answers:{path}"]):
            result = runner.invoke(app, args)
            assert result.exit_code == 2 and needle in result.output, result.output
            assert len(result.output.strip().splitlines()) == 1


def test_a_prompt_missing_from_the_set_is_an_error_or_uniform(made, tmp_path):
    _, answers = made
    kib = ["--env", "KIB", *TINY[2:]]  # the set holds SimpleDoorKey's prompts only
    missing = runner.invoke(app, ["train", *kib, "--runs-dir", str(tmp_path), "--llm", f"answers:{answers}",
                                  "--no-llm-cache"])
    assert missing.exit_code == 2 and "holds no answer" in missing.output and "--llm-on-miss" in missing.output
    uniform = runner.invoke(app, ["train", *kib, "--runs-dir", str(tmp_path), "--run-name", "u", "--no-llm-cache",
                                  "--llm", f"answers:{answers}", "--llm-on-miss", "uniform"])
    assert uniform.exit_code == 0, uniform.output


@pytest.mark.parametrize(("name", "offering"), [(n, "applicable") for n in ("SimpleDoorKey", "TwoDoorKey", "KeyInBox",
                                                                          "RandomBoxKey")]
                         + [(n, "all") for n in ("SimpleDoorKey", "KeyInBox", "RandomBoxKey")])
def test_the_shipped_set_answers_every_state_of_the_task(name, offering):
    """Every state text met by random and expert-driven episodes is in the shipped set, for
    both prompts in score mode (IHAC, LLM×HRL, the variants): runs with it never load the model.
    ``smollm2-135m-all`` does the same for the full option lists (``options_offered=all``)."""
    import numpy as np

    from ihac_cli.envs import get_task
    from ihac_cli.evaluate import expert_chooser
    from ihac_cli.llm.gateway import Gateway, LLMSettings

    task = get_task(name)
    asks = [("score", "ihac", 0), ("score", "baseline", 0)]
    answers = "answers:smollm2-135m" + ("-all" if offering == "all" else "")
    gateways = [(Gateway(LLMSettings(backend=answers, mode=m, seed=s, cache_dir=None)), style)
                for m, style, s in asks]
    env, rng, expert = task.make_env(), np.random.default_rng(0), expert_chooser(task)
    seen = set()
    for episode in range(30):
        obs, _ = env.reset(seed=episode)
        done = False
        while not done:
            text = task.trans(obs)
            if text not in seen:
                seen.add(text)
                labels = [o.label for o in task.offered(obs, offering)]
                for gw, style in gateways:
                    dist = gw.option_distribution(task, text, labels, template=style)
                    assert abs(dist.sum() - 1) < 1e-9
            action = expert(obs) if episode % 2 else int(rng.integers(task.n_actions))
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    assert len(seen) >= 4
    assert all(gw.ledger.totals()["requests"] == 0 for gw, _ in gateways)
