"""Crafter env speed, measured side by side in one run (issue 13):

1. reset (world generation) of upstream crafter as installed with numba switched off
   (``NUMBA_DISABLE_JIT=1``: opensimplex's pure-Python noise, what a plain ``pip install
   crafter`` gives), of upstream with numba, and of ours (numba, symbolic observation);
2. steps/s of upstream's pixel env, of ours in symbolic mode (no rendering; the CPU default)
   and of ours in pixel mode (upstream's image plus the symbolic tail), random actions,
   resets excluded.

Each variant runs in a fresh subprocess (numba's switch is per process), one after the other.

    python benchmarks/crafter_speed.py --seeds 8 --steps 3000
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

_PROBE = r"""
import json, sys, time
import numpy as np
kind, seeds, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if kind == "upstream":
    import crafter
    env = crafter.Env(length=10**9, seed=0)
    def reset(s):
        env._seed, env._episode = s, 0
        return env.reset()
    def step(a):
        return env.step(a)[2]
else:
    from ihac_cli.envs import get_task
    env = get_task("MakeStonePickaxe").make_env(obs_mode=kind, max_steps=10**9)
    def reset(s):
        return env.reset(seed=s)
    def step(a):
        out = env.step(a)
        return out[2] or out[3]
reset(10**6)  # numba's compile (or its on-disk cache) is paid once per process, not timed
times = []
for s in range(seeds):
    t = time.perf_counter(); reset(s); times.append(time.perf_counter() - t)
rng = np.random.default_rng(0)
actions = rng.integers(0, 17, steps)
reset(0)
stepped, elapsed = 0, 0.0
for a in actions:
    t = time.perf_counter(); done = step(int(a)); elapsed += time.perf_counter() - t
    stepped += 1
    if done:
        reset(stepped)
print(json.dumps({"reset_ms": 1000 * float(np.mean(times)), "steps_per_s": stepped / elapsed}))
"""


def probe(kind: str, jit: bool, seeds: int, steps: int) -> dict[str, float]:
    env = {**os.environ, "NUMBA_DISABLE_JIT": "0" if jit else "1", "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", _PROBE, kind, str(seeds), str(steps)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8, help="resets timed per variant")
    parser.add_argument("--steps", type=int, default=3000, help="random steps timed per variant")
    parser.add_argument("--json", type=str, default="", help="also write the figures here")
    args = parser.parse_args()
    rows = {
        "upstream, no numba (pixels)": probe("upstream", False, args.seeds, args.steps),
        "upstream + numba (pixels)": probe("upstream", True, args.seeds, args.steps),
        "ihac symbolic (numba)": probe("symbolic", True, args.seeds, args.steps),
        "ihac pixels (numba)": probe("pixels", True, args.seeds, args.steps),
    }
    base = rows["upstream, no numba (pixels)"]
    print(f"{'variant':32} {'reset ms':>9} {'x faster':>9} {'steps/s':>9} {'x upstream':>10}")
    for name, r in rows.items():
        print(f"{name:32} {r['reset_ms']:9.1f} {base['reset_ms'] / r['reset_ms']:9.1f} {r['steps_per_s']:9.0f} "
              f"{r['steps_per_s'] / base['steps_per_s']:10.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    import _entry

    _entry.run(main)
