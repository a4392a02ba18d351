"""Answer parsing, prompt templates and the Trans-text options."""

import numpy as np
import pytest

from ihac_cli.envs import all_tasks, get_task
from ihac_cli.errors import UserError
from ihac_cli.llm.parse import parse_answer
from ihac_cli.llm.prompts import load_template

OPTIONS = ["explore", "go to key, pick up key", "go to door 1, open door 1", "go to door 2, open door 2"]


@pytest.mark.parametrize("text,expected", [
    ("Answer: Go to key, pick up key.", 1),
    ("Answer : (Your Choice) explore", 0),
    ("The key is visible. Answer : go to the key, pick up the key", 1),
    ("answer:GO TO DOOR 2, OPEN DOOR 2!!", 3),
    ("I would explore first, but Answer : go to door 1, open door 1.", 2),
    ("Go to key.", 1),  # an answer inside exactly one option
    ("explore", 0),
    ("Answer : (Your Choice)", None),
    ("I do not know.", None),
    ("", None),
])
def test_parse_answer(text, expected):
    assert parse_answer(text, OPTIONS) == expected


CRAFTER = ["drink water", "chop tree", "get stone", "craft wood pickaxe", "craft stone pickaxe", "explore"]


@pytest.mark.parametrize("text,expected", [
    ("Answer: pick up key", 1),  # the other step of one option
    ("Answer: key", None),  # a word inside an option is not a step of it
])
def test_an_answer_naming_one_step_of_one_option(text, expected):
    assert parse_answer(text, OPTIONS) == expected


@pytest.mark.parametrize("text,expected", [
    ("Answer: chop tree", 1),
    ("Answer : get the stone", 2),
    ("Answer: wood", None),  # no option: a parse failure, not "craft wood pickaxe"
    ("Answer: stone", None),
    ("Answer: drink", None),
    ("Answer: collect wood", None),
    ("Answer: craft iron pickaxe", None),
])
def test_unknown_crafter_options_are_parse_failures(text, expected):
    assert parse_answer(text, CRAFTER) == expected


def test_longest_named_option_wins_over_one_mentioned_in_passing():
    assert parse_answer("Rather than explore, go to key, pick up key", OPTIONS) == 1


@pytest.mark.parametrize("task", all_tasks(), ids=lambda t: t.name)
def test_every_task_has_a_prompt_after_the_paper(task):
    template = load_template(task.name)
    prompt = template.render("Agent sees key, holds nothing.", ["explore", "go to key, pick up key"])
    opening = {"minigrid": "In a locked 2D grid room", "crafter": "You are a game agent in the Crafter environment.",
               "nethack": "You are a game agent in the Nethack environment."}
    assert prompt.startswith(f"Problem title : {template.title}") and f"Description : {opening[task.family]}" in prompt
    assert "Example:" in prompt and "Answer : (Your Choice)" in prompt
    assert prompt.endswith('Observation : Agent sees key, holds nothing. Choose an option from '
                           '["explore", "go to key, pick up key"].')
    other = template.render("Agent sees door, holds key.", ["explore"])
    assert other.startswith(template.prefix) and prompt.startswith(template.prefix)


def test_a_missing_or_broken_template_is_a_clear_error(tmp_path):
    with pytest.raises(UserError, match="no prompt template"):
        load_template("SimpleDoorKey", tmp_path)
    (tmp_path / "SimpleDoorKey.toml").write_text("title = [unclosed")
    with pytest.raises(UserError, match="malformed"):
        load_template("SimpleDoorKey", tmp_path)


@pytest.mark.parametrize("task", all_tasks(), ids=lambda t: t.name)
def test_text_options_match_the_options_of_real_states(task):
    env = task.make_env()
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        for _ in range(60):
            assert task.text_options(task.trans(obs)) == [o.label for o in task.options(obs)]
            obs, _, term, trunc, _ = env.step(int(np.argmax(task.action_net(task.expert(obs), obs))))
            if term or trunc:
                break


def test_text_options_accept_angle_brackets():
    assert get_task("KIB").text_options("Agent sees <box>, holds <nothing>.") == ["explore", "go to box, toggle box"]
