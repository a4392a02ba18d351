"""LLM4Teach's sampled answers from the embedded model, two ways side by side in one process,
on real prompts of three families (states a few expert steps into seeded episodes):

1. ``one by one``: ``LocalBackend.generate`` once per sample (each decode step a batch of 1);
2. ``side by side``: ``LocalBackend.generate_many``, the samples decoded as the rows of one
   batch (what the gateway uses for the samples its cache lacks).

Prints seconds per prompt (K samples) each way, the ratio, and how many answers are equal.

    python benchmarks/llm_sample.py --prompts 4 --samples 5
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from llm_score import prompts

from ihac_cli.llm import local


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="SimpleDoorKey,Monster,MakeStonePickaxe")
    parser.add_argument("--prompts", type=int, default=4, help="prompts timed per task and way")
    parser.add_argument("--samples", type=int, default=5, help="answers per prompt (the paper's LLM4Teach: 5)")
    parser.add_argument("--max-tokens", type=int, default=24)
    parser.add_argument("--temperature", type=float, default=1.0)
    parser.add_argument("--json", default="", help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    backend, rows = local.LocalBackend(), {}
    seeds = [1_000_003 * 7 + i for i in range(args.samples)]
    kw = {"temperature": args.temperature, "max_tokens": args.max_tokens}
    print(f"{'task':18} {'one by one s':>12} {'side by side s':>14} {'ratio':>6} {'equal':>7} {'tokens':>7}")
    for name in args.tasks.split(","):
        qs = prompts(name, args.prompts)
        backend.score(*qs[0])  # the prefix's states and a warm-up, not timed
        start = time.perf_counter()
        alone = [[backend.generate(p, s, seed=x, **kw) for x in seeds] for p, s, _ in qs]
        mid = time.perf_counter()
        together = [backend.generate_many(p, s, seeds=seeds, **kw) for p, s, _ in qs]
        end = time.perf_counter()
        one, many = (mid - start) / len(qs), (end - mid) / len(qs)
        equal = sum(a == b for x, y in zip(alone, together) for a, b in zip(x, y))
        tokens = sum(u.completion_tokens for x in alone for _, u in x) / (len(qs) * args.samples)
        rows[name] = {"one_by_one_s": one, "side_by_side_s": many, "equal": equal,
                      "answers": len(qs) * args.samples, "completion_tokens": tokens}
        print(f"{name:18} {one:12.2f} {many:14.2f} {one / many:6.2f} {equal:3d}/{len(qs) * args.samples:<3d} "
              f"{tokens:7.1f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    import _entry

    _entry.run(main)
