"""Build the answer sets that ship with ihac (``ihac_cli/data/answers/``) from a model.

For every MiniGrid task it writes out every state text Trans can produce (every subset of the
task's objects seen, in Trans's order, times what the agent holds), asks the teacher about
each with both prompts in score mode (IHAC, LLM×HRL, the variants, ``ihac llm agree``) and,
with ``--sample-seeds``, with the baseline prompt in sample mode for those run seeds
(LLM4Teach: K = 5 generations per prompt and seed, 25x the score-mode work for five seeds),
into a fresh prompt cache, then exports that cache as one set.

    python scripts/make_answer_sets.py --out ihac_cli/data/answers/smollm2-135m.jsonl.gz

``--offering all`` asks with every task's full option list instead of the applicable ones
(``options_offered=all``; the tasks without a full list, TwoDoorKey, are left out):

    python scripts/make_answer_sets.py --offering all --out ihac_cli/data/answers/smollm2-135m-all.jsonl.gz

The same script makes a set from any model: --llm openai --llm-base-url ... --llm-model ...
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
from pathlib import Path

from ihac_cli.envs import get_task
from ihac_cli.envs.base import OFFERINGS
from ihac_cli.llm.answers import export_answers
from ihac_cli.llm.gateway import Gateway, LLMSettings

#: The objects each task can show, in Trans's order (keys, boxes, doors), and what can be held.
VOCAB = {
    "SimpleDoorKey": (["key"], ["door"], ["nothing", "key"]),
    "TwoDoorKey": (["key"], ["door", "door 1, door 2"], ["nothing", "key"]),
    "KeyInBox": (["key", "box"], ["door"], ["nothing", "key", "box"]),
    "RandomBoxKey": (["key", "box"], ["door"], ["nothing", "key", "box"]),
}


def state_texts(task: str) -> list[str]:
    things, doors, holds = VOCAB[task]
    seen_sets = []
    for k in range(len(things) + 1):
        for combo in itertools.combinations(things, k):
            for door in [None, *doors]:
                seen_sets.append([*combo, *([door] if door else [])])
    return [f"Agent sees {', '.join(seen) if seen else 'nothing'}, holds {h}." for seen in seen_sets for h in holds]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--llm", default="local")
    ap.add_argument("--llm-model", default=None)
    ap.add_argument("--llm-base-url", default=None)
    ap.add_argument("--sample-seeds", default="", help="sample-mode answers for these run seeds, e.g. 0,1,2,3,4")
    ap.add_argument("--offering", choices=OFFERINGS, default="applicable",
                    help="the option lists asked: the state's applicable ones, or the task's full list")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        common = {"backend": args.llm, "model": args.llm_model, "base_url": args.llm_base_url, "cache_dir": cache}
        score = Gateway(LLMSettings(mode="score", **common))
        backend = score.backend  # one model in memory for every gateway
        for name in VOCAB:
            task = get_task(name)
            if args.offering == "all" and not task.all_labels:
                print(f"{name}: left out, it has no full option list", flush=True)
                continue
            texts = state_texts(name)
            for text in texts:
                labels = task.offered_labels(text, args.offering)
                for style in ("ihac", "baseline"):
                    score.option_distribution(task, text, labels, template=style)
                for seed in [int(x) for x in args.sample_seeds.split(",") if x.strip()]:
                    sample = Gateway(LLMSettings(mode="sample", seed=seed, **common), backend=backend, cache=score.cache)
                    sample.option_distribution(task, text, labels, template="baseline")
            print(f"{name}: {len(texts)} state texts", flush=True)
        header = export_answers(score.cache, args.out)
    print(f"wrote {header['entries']} answers of {header['backend']}:{header['model']} to {args.out}")


if __name__ == "__main__":
    main()
