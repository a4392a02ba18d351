"""The embedded model's likelihood scoring, two ways side by side in one process, on real
prompts of three families (states a few expert steps into seeded episodes):

1. ``per option``: one forward pass of (state text + option i) rows on the prefix's cached
   key/value states (the state's tokens are run once per option);
2. ``state once``: the state's tokens run once on the prefix's states, then one pass of the
   options alone;
3. ``default``: what ``LocalBackend.score`` picks (``STATE_ONCE_TOKENS``).

Prints seconds per prompt and the largest difference between the ways' log-probabilities.

    python benchmarks/llm_score.py --prompts 4
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from ihac_cli.envs import get_task
from ihac_cli.llm import local
from ihac_cli.llm.prompts import load_template

WAYS = {"per option": 10**9, "state once": -1, "default": local.STATE_ONCE_TOKENS}


def prompts(name: str, n: int) -> list[tuple[str, str, list[str]]]:
    task = get_task(name)
    env, tpl, out = task.make_env(), load_template(task.name), []
    for k in range(n):
        obs, _ = env.reset(seed=k)
        for _ in range(3):
            nxt, _, terminated, truncated, _ = env.step(int(np.argmax(task.action_net(task.expert(obs), obs))))
            if terminated or truncated:
                break
            obs = nxt
        labels = [o.label for o in task.options(obs)]
        out.append((tpl.prefix, tpl.suffix(task.trans(obs), labels), labels))
    env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="SimpleDoorKey,Monster,MakeStonePickaxe")
    parser.add_argument("--prompts", type=int, default=4, help="prompts timed per task and way")
    parser.add_argument("--json", default="", help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    backend, rows = local.LocalBackend(), {}
    print(f"{'task':18} {'options':>7} {'state tokens':>12} " + " ".join(f"{w + ' s':>14}" for w in WAYS)
          + f" {'max |dlogp|':>11}")
    for name in args.tasks.split(","):
        qs = prompts(name, args.prompts)
        backend.score(*qs[0])  # the prefix's states and a warm-up, not timed
        times, scores = {}, {}
        for way, threshold in WAYS.items():
            local.STATE_ONCE_TOKENS = threshold
            start = time.perf_counter()
            scores[way] = np.concatenate([np.concatenate(backend.score(*q)[0]) for q in qs])
            times[way] = (time.perf_counter() - start) / len(qs)
        local.STATE_ONCE_TOKENS = WAYS["default"]
        diff = float(np.abs(scores["per option"] - scores["state once"]).max())
        state = float(np.mean([len(backend.prompt_ids(q[0], q[1])[1]) for q in qs]))
        options = float(np.mean([len(q[2]) for q in qs]))
        rows[name] = {"options": options, "state_tokens": state, "seconds": times, "max_logp_diff": diff}
        print(f"{name:18} {options:7.2f} {state:12.1f} " + " ".join(f"{times[w]:14.3f}" for w in WAYS)
              + f" {diff:11.1e}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    import _entry

    _entry.run(main)
