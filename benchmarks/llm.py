"""The LLM gateway's costs, measured side by side in one run (embedded local model):

1. uncached ``local`` latency per query, with the task prefix's key/value states reused vs
   recomputed every time (goal: reuse >= 3x faster);
2. cached lookup time per query (goal: < 50 us), from the in-memory layer and from disk;
3. 20 SimpleDoorKey episodes driven by the teacher: distinct prompts, cache hit rate,
   tokens billed vs tokens requested.

    python benchmarks/llm.py
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from ihac_cli.agreement import teacher_distribution
from ihac_cli.envs import get_task
from ihac_cli.evaluate import run_episodes
from ihac_cli.llm.gateway import Gateway, LLMSettings
from ihac_cli.llm.local import LocalBackend

STATES = [
    ("Agent sees nothing, holds nothing.", ["explore"]),
    ("Agent sees key, holds nothing.", ["explore", "go to key, pick up key"]),
    ("Agent sees door, holds nothing.", ["explore", "go to door, open door"]),
    ("Agent sees key, door, holds nothing.", ["explore", "go to key, pick up key", "go to door, open door"]),
    ("Agent sees door, holds key.", ["explore", "go to door, open door", "drop key"]),
    ("Agent sees nothing, holds key.", ["explore", "drop key"]),
]


def uncached_latency(backend: LocalBackend, task, mode: str, repeats: int) -> float:
    """Seconds per uncached query over the STATES (no cache at all)."""
    times = []
    for r in range(repeats):
        gw = Gateway(LLMSettings(mode=mode, samples=1, max_tokens=12, cache_dir=None, seed=r), backend=backend)
        for text, options in STATES:
            start = time.perf_counter()
            gw.option_distribution(task, text, options)
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mode", default="score", choices=["score", "choice"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    task = get_task("SimpleDoorKey")
    backend = LocalBackend()
    start = time.perf_counter()
    _ = backend.lm
    print(f"embedded model {backend.model} loaded in {time.perf_counter() - start:.1f} s")

    backend.reuse_prefix = True
    uncached_latency(backend, task, args.mode, 1)  # warm: the prefix states are computed once
    reuse = uncached_latency(backend, task, args.mode, args.repeats)
    backend.reuse_prefix = False
    fresh = uncached_latency(backend, task, args.mode, args.repeats)
    backend.reuse_prefix = True
    print(f"uncached {args.mode} query, median over {len(STATES) * args.repeats}:")
    print(f"  prefix recomputed   {fresh * 1e3:8.1f} ms")
    print(f"  prefix reused       {reuse * 1e3:8.1f} ms   speed-up {fresh / reuse:.1f}x (goal >= 3x)")

    with tempfile.TemporaryDirectory() as tmp:
        settings = LLMSettings(mode=args.mode, cache_dir=tmp)
        warm = Gateway(settings, backend=backend)
        for text, options in STATES:
            warm.option_distribution(task, text, options)
        n = 20000
        start = time.perf_counter()
        for i in range(n):
            text, options = STATES[i % len(STATES)]
            warm.option_distribution(task, text, options)
        memory = (time.perf_counter() - start) / n
        warm.cache.close()
        cold = Gateway(settings, backend=backend)  # empty memory: answers come from disk
        start = time.perf_counter()
        for text, options in STATES:
            cold.option_distribution(task, text, options)
        disk = (time.perf_counter() - start) / len(STATES)
        print(f"cached query: memory layer {memory * 1e6:.1f} us (goal < 50 us), disk layer {disk * 1e6:.0f} us")

        driver = Gateway(LLMSettings(mode=args.mode, cache_dir=str(Path(tmp) / "episodes")), backend=backend)
        prompts: set = set()

        def teacher_acts(obs: np.ndarray) -> int:
            offered, dist = teacher_distribution(driver, task, obs)
            prompts.add((task.trans(obs), tuple(o.label for o in offered)))
            return int(np.argmax(task.action_net(offered[int(np.argmax(dist))], obs)))

        start = time.perf_counter()
        stats = run_episodes(task, teacher_acts, args.episodes, seed=0)
        led = driver.ledger.totals()
        asked = led["requests"] + led["cache_hits"]
        print(f"{args.episodes} SimpleDoorKey episodes driven by the teacher ({time.perf_counter() - start:.0f} s): "
              f"success {stats['success_rate']:.2f}, {asked} queries, {len(prompts)} distinct prompts, "
              f"cache hit rate {led['cache_hits'] / asked:.3f}")
        print(f"  tokens billed {led['billed_tokens']:,} vs requested {led['requested_tokens']:,} "
              f"({led['requested_tokens'] / max(1, led['billed_tokens']):.0f}x saved by the cache)")


if __name__ == "__main__":
    import _entry

    _entry.run(main)
