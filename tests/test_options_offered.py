"""``options_offered``: the teacher offered the options that can act in a state (MiniGrid's and
NetHack's default, what every earlier run did) or the task's full list (Crafter's default, the
paper's: all 11), with ActionNet semantics for an option the state does not offer, and one line
where a task has no full list."""

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ihac_cli.algos.teacher import Teacher
from ihac_cli.cli import app
from ihac_cli.config import ADDED_FIELDS, TrainConfig, resolve_config
from ihac_cli.envs import get_task
from ihac_cli.envs.minigrid import skills as minigrid_skills
from ihac_cli.errors import UserError
from ihac_cli.llm.backends import Usage
from ihac_cli.llm.gateway import Gateway, LLMSettings


class Scorer:
    """Scores the options in the order offered (the first highest), counting what it was asked."""

    kind, model = "scripted", "scorer"

    def __init__(self):
        self.offered = []

    def score(self, prefix, suffix, continuations):
        self.offered.append(list(continuations))
        return [[-float(i)] for i in range(len(continuations))], Usage(10 * len(continuations))


def _teacher(task, offering, tmp_path):
    gateway = Gateway(LLMSettings(backend="local", mode="score", cache_dir=str(tmp_path / "cache")), backend=Scorer())
    return Teacher(task, gateway, prompt_task="baseline", offering=offering)


def _states(task, n=40, seed=0):
    env = task.make_env()
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(n):
        obs, _, term, trunc, _ = env.step(int(rng.integers(task.n_actions)))
        out.append(obs)
        if term or trunc:
            obs, _ = env.reset(seed=seed + 1)
    return out


def test_the_default_is_the_papers_offering_and_older_records_read_as_applicable():
    assert TrainConfig().options_offered == "applicable" and "options_offered" in ADDED_FIELDS
    assert resolve_config(env="MSP", method="llmxhrl", options_offered="all").options_offered == "all"
    # The paper's offering is each task's default: all 11 on Crafter (its prompts list them all,
    # for every method), the state's own elsewhere; --set still chooses.
    assert {m: resolve_config(env="MSP", method=m).options_offered for m in ("ihac", "llmxhrl", "llm4teach")} == \
        dict.fromkeys(("ihac", "llmxhrl", "llm4teach"), "all")
    assert resolve_config(env="MSP", method="llmxhrl", options_offered="applicable").options_offered == "applicable"
    assert resolve_config(env="SDK", method="llmxhrl").options_offered == "applicable"
    assert resolve_config(env="LC", method="llmxhrl").options_offered == "applicable"
    with pytest.raises(UserError, match="options_offered must be applicable or all"):
        resolve_config(env="SDK", options_offered="some")


@pytest.mark.parametrize("env,why", [("LavaCross", "NetHack: its options name what the state holds"),
                                     ("Monster", "NetHack"), ("TwoDoorKey", "names its doors by how many are known")])
def test_a_task_without_a_full_option_list_refuses_all_in_one_line(env, why):
    with pytest.raises(UserError, match=why) as err:
        resolve_config(env=env, method="llmxhrl", options_offered="all")
    assert "\n" not in str(err.value) and "use applicable" in str(err.value)


def test_crafter_offers_all_eleven_options_every_step_and_each_one_acts(tmp_path):
    task = get_task("MakeStonePickaxe")
    teacher = _teacher(task, "all", tmp_path)
    states = _states(task)
    for obs in states:
        dist = teacher.action_probs(obs)
        assert dist.shape == (task.n_actions,) and dist.sum() == pytest.approx(1.0) and (dist >= 0).all()
        for label in task.all_labels:  # an option the state does not offer still acts
            act = task.action_net(task.option_for(label, obs), obs)
            assert act.sum() == pytest.approx(1.0) and (act >= 0).all()
    asked = teacher.source.backend.offered
    assert asked and all(labels == list(task.all_labels) for labels in asked) and len(asked[0]) == 11
    totals = teacher.source.ledger.totals()
    assert totals["score_calls"] == 11 * totals["score_queries"] == 11 * len(states)
    applicable = _teacher(task, "applicable", tmp_path / "b")
    for obs in states:
        applicable.action_probs(obs)
    assert all(len(labels) < 11 for labels in applicable.source.backend.offered)  # explore always, never all
    # The options a state offers are the same options in the full list.
    for obs in states:
        offered = {o.label: o for o in task.options(obs)}
        assert all(task.option_for(label, obs) == o for label, o in offered.items())


def test_minigrid_offers_its_full_list_and_an_option_without_its_object_explores():
    task = get_task("SDK")
    assert task.all_labels == ("explore", "go to key, pick up key", "go to door, open door", "drop key")
    assert get_task("KIB").all_labels[2] == "go to box, toggle box"
    for obs in _states(task, 60):
        view, known, offered = minigrid_skills._read(obs)
        full = task.offered(obs, "all")
        assert [o.label for o in full] == list(task.all_labels)
        by_label = {o.label: o for o in offered}
        for option in full:
            if option.label in by_label:
                assert option == by_label[option.label]
            act = task.action_net(option, obs)
            assert act.sum() == pytest.approx(1.0)
            if option.kind in ("pickup", "open") and option.target is None:
                assert np.array_equal(act, minigrid_skills._explore(view))
        assert task.offered_labels(task.trans(obs), "all") == list(task.all_labels)
        assert task.offered(obs) == task.options(obs)


@pytest.mark.parametrize("env", ["MSP", "SDK", "KIB", "RBK"])
def test_the_oracle_teaches_the_same_whatever_is_offered(env):
    """Its one-hot expert option is among the applicable ones, and an option of the full list
    is the state's own where the state offers it: the report need not tell oracle runs apart."""
    from ihac_cli.llm.oracle import Oracle

    task = get_task(env)
    applicable, full = (Teacher(task, Oracle(), offering=o) for o in ("applicable", "all"))
    for obs in _states(task, n=150):
        assert np.array_equal(applicable.action_probs(obs), full.action_probs(obs))


def test_a_run_offered_all_records_it_and_the_report_names_it(tmp_path):
    from ihac_cli.experiments import flagged as _flagged

    runner = CliRunner()
    args = ["train", "--env", "SDK", "--method", "llmxhrl", "--num-envs", "2", "--quiet", "--iterations", "2",
            "--llm", "answers:smollm2-135m", "--llm-on-miss", "uniform", "--runs-dir", str(tmp_path),
            "--set", "trajectories_per_iteration=2", "--set", "eval_every=1", "--set", "eval_episodes=1",
            "--set", "final_eval_episodes=2", "--set", "options_offered=all", "--run-name", "all"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    config = json.loads((tmp_path / "all" / "config.json").read_text())["config"]
    assert config["options_offered"] == "all"
    llm = json.loads((tmp_path / "all" / "result.json").read_text())["llm"]
    # The shipped set holds the applicable lists only: every 4-option prompt is a miss.
    assert llm["score_queries"] == llm["queries"] == llm["misses"] > 0 and llm["calls"] == 0
    assert _flagged(config) == "options_offered=all"
    default = dataclasses.asdict(resolve_config(method="llmxhrl"))
    assert _flagged(default) == "" and _flagged({**dataclasses.asdict(resolve_config(method="ppo")),
                                                  "options_offered": "all"}) == ""
    # Against the task's own default: a Crafter run offered the applicable options is named, a
    # default one is not; the oracle's one-hot expert option is the same either way.
    crafter = dataclasses.asdict(resolve_config(env="MSP", method="llmxhrl"))
    assert _flagged(crafter) == "" and _flagged({**crafter, "options_offered": "applicable"}) == \
        "options_offered=applicable"
    assert _flagged({**crafter, "options_offered": "applicable", "llm_backend": "oracle"}) == ""
