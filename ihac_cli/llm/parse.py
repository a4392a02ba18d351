"""Map a free-text LLM answer onto one of the offered options."""

from __future__ import annotations

import re

_ANSWER = re.compile(r"answer\s*:?\s*(?:\(your choice\))?\s*:?", re.IGNORECASE)
_DROP = re.compile(r"\b(the|a|an)\b")


def normalise(text: str) -> str:
    text = re.sub(r"[^a-z0-9 ]+", " ", text.lower())
    return " ".join(_DROP.sub(" ", text).split())


def parse_answer(text: str, options: list[str]) -> int | None:
    """Index of the option the answer names, or None when it names none.

    Looks after the last "Answer :" marker when there is one ("Answer : Go to key, pick up
    key.", "answer: (Your Choice) explore"), else in the whole text. Case, punctuation and
    articles are ignored; the longest option the answer contains wins (so "go to door 1,
    open door 1" beats "explore" mentioned in passing), ties go to the earliest mention; an
    answer that is one comma-separated step of exactly one option names that option.
    """
    marks = list(_ANSWER.finditer(text))
    tail = text[marks[-1].end():] if marks else text
    for candidate in (tail, text) if marks else (text,):
        said = normalise(candidate)
        if not said:
            continue
        exact = [i for i, o in enumerate(options) if normalise(o) == said]
        if exact:
            return exact[0]
        found = []
        for i, option in enumerate(options):
            norm = normalise(option)
            pos = f" {said} ".find(f" {norm} ")
            if norm and pos >= 0:
                found.append((-len(norm), pos, i))
        if found:
            return min(found)[2]
        # "Go to key." for "go to key, pick up key": an answer that is one step (a clause) of
        # exactly one option. A bare word inside an option is not ("wood" is no Crafter option,
        # and "craft wood pickaxe" is not what it means).
        steps = [i for i, o in enumerate(options) if said in {normalise(c) for c in re.split(r"[,;]", o)}]
        if len(steps) == 1:
            return steps[0]
    return None
