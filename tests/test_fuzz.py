"""Fuzzed inputs (hypothesis): whatever the text, the parsers answer or raise one UserError;
Trans never raises and is a function of the state; ihac report survives damaged run files
with one line and deletes nothing."""

import json
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.config import parse_overrides
from ihac_cli.envs import get_task, task_names
from ihac_cli.errors import UserError
from ihac_cli.llm.parse import parse_answer
from ihac_cli.sweep import grid_file, parse_seeds

runner = CliRunner()
LABELS = ["explore", "go to key, pick up key", "go to door 1, open door 1", "go to door 2, open door 2", "drop key"]
# derandomize: every run draws the same examples, so CI is not flaky; to explore further, set
# derandomize=False (and a larger max_examples) locally: each failure found becomes a fix + a case.
FAST = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FAST
@given(st.text(), st.lists(st.sampled_from(LABELS), min_size=1, max_size=5, unique=True))
def test_any_answer_is_an_offered_option_or_a_counted_failure(text, options):
    choice = parse_answer(text, options)
    assert choice is None or 0 <= choice < len(options)


@FAST
@given(st.sampled_from(LABELS), st.text(max_size=20), st.text(max_size=20))
def test_an_answer_naming_an_option_is_parsed_to_it(label, before, after):
    options = LABELS
    choice = parse_answer(f"Answer : {label.upper()}.", options)
    assert choice is not None and (options[choice] == label or label in options[choice])


def _user_error_or_value(fn, *args):
    try:
        return fn(*args)
    except UserError as exc:
        assert str(exc) and "\n" not in str(exc)
        return None


@FAST
@given(st.text(max_size=40))
def test_set_overrides_parse_or_fail_with_one_line(pair):
    out = _user_error_or_value(parse_overrides, [pair])
    assert out is None or isinstance(out, dict)


@FAST
@given(st.text(alphabet="0123456789-, x", max_size=25))
def test_seed_ranges_parse_or_fail_with_one_line(text):
    seeds = _user_error_or_value(parse_seeds, text)
    assert seeds is None or (seeds == sorted(set(seeds)) and min(seeds) >= 0 and len(seeds) <= 10_000)


@FAST
@given(st.one_of(st.binary(max_size=200), st.text(max_size=200).map(str.encode),
                 st.dictionaries(st.sampled_from(["base", "grid", "name"]),
                                 st.one_of(st.integers(), st.text(max_size=5),
                                           st.dictionaries(st.sampled_from(["seed", "env", "lr"]),
                                                           st.one_of(st.integers(), st.lists(st.integers(), max_size=3)),
                                                           max_size=3)), max_size=3).map(lambda d: json.dumps(d).encode())),
       st.sampled_from([".toml", ".json"]))
def test_grid_files_load_or_fail_with_one_line(tmp_path_factory, data, suffix):
    path = tmp_path_factory.mktemp("grid") / f"g{suffix}"
    path.write_bytes(data)
    out = _user_error_or_value(grid_file, path)
    assert out is None or len(out) == 3


@FAST
@given(st.sampled_from(task_names()), st.text(max_size=60))
def test_typed_in_states_give_options_or_nothing_worse(name, text):
    task = get_task(name)
    labels = task.text_options(text)
    assert labels and all(isinstance(x, str) for x in labels)
    assert labels[0] == "explore" if task.family == "minigrid" else len(set(labels)) == len(labels)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.sampled_from(task_names()), st.integers(0, 2**31 - 1), st.lists(st.integers(0, 5), max_size=60))
def test_trans_never_raises_and_depends_only_on_the_state(name, seed, actions):
    task = get_task(name)
    env = task.make_env()
    obs, _ = env.reset(seed=seed)
    for a in actions:
        text = task.trans(obs)
        assert text == task.trans(obs.copy()) and (text.startswith("Agent sees ") or task.family == "nethack")
        assert [o.label for o in task.options(obs)] == task.text_options(text)
        obs, _, terminated, truncated, _ = env.step(a % task.n_actions)
        if terminated or truncated:
            break


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("good")
    result = runner.invoke(app, ["train", "--env", "SDK", "--iterations", "2", "--num-envs", "2", "--quiet",
                                 "--runs-dir", str(root), "--set", "trajectories_per_iteration=2",
                                 "--set", "eval_every=1", "--set", "eval_episodes=1", "--set", "final_eval_episodes=2"])
    assert result.exit_code == 0, result.output
    return root / "SimpleDoorKey-ppo-seed0"


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["config.json", "eval.csv", "result.json"]),
       st.one_of(st.just(b""), st.binary(max_size=64), st.integers(0, 400)))
def test_report_survives_damaged_run_files(tmp_path_factory, good_run, name, damage):
    root = tmp_path_factory.mktemp("damaged")
    run = root / "r"
    shutil.copytree(good_run, run)
    target = run / name
    data = target.read_bytes()
    target.write_bytes(data[:damage] if isinstance(damage, int) else damage)
    before = sorted(p for p in root.rglob("*"))
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path_factory.mktemp("out"))])
    assert result.exit_code in (0, 2), result.output
    assert "Traceback" not in result.output and result.exception is None or isinstance(result.exception, SystemExit)
    assert sorted(p for p in root.rglob("*")) == before
    if result.exit_code == 2:
        assert result.output.strip().splitlines()[-1].startswith("error: ")


def test_a_truncated_eval_csv_is_skipped_with_its_reason(good_run, tmp_path):
    root = tmp_path / "runs"
    shutil.copytree(good_run, root / "r")
    data = (root / "r" / "eval.csv").read_bytes()
    (root / "r" / "eval.csv").write_bytes(data[:114])  # the case hypothesis found: a short last row
    result = runner.invoke(app, ["report", "--runs", str(root), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "unreadable results" in result.output and "Traceback" not in result.output


def test_trans_of_a_hand_made_state_is_stable():
    task = get_task("KIB")
    obs = np.zeros((10, 10, 4), np.uint8)
    obs[2, 2] = (10, 0, 0, 1)
    assert task.trans(obs) == "Agent sees nothing, holds nothing."
