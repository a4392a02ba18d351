"""How many distinct texts Crafter's Trans makes (issue 13: "few distinct texts").

Plays seeded MakeStonePickaxe episodes with the expert through the ActionNet, a fraction of
its actions replaced by random ones (a student wanders), and counts the distinct state texts
of three readings of the same observations, side by side:

- ``memory`` (ours): the materials of every cell seen so far, the creatures in view;
- ``view``: the materials in the current 9x7 view only;
- ``no-counts``: ours with the inventory's counts dropped ("You have wood" for 1 or 3 wood).

A distinct text is a distinct teacher prompt, so this is what the prompt cache can save.

    python benchmarks/crafter_trans.py --episodes 20 --random 0.3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import re

import numpy as np

from ihac_cli.envs import get_task
from ihac_cli.envs.crafter import skills
from ihac_cli.envs.crafter.layout import VIEW
from ihac_cli.evaluate import expert_chooser


def view_trans(obs: np.ndarray) -> str:
    """Trans with the materials of the current view instead of the remembered map."""
    state, ids, _ = skills._read(obs)
    (x, y), (hw, hh) = state.pos, (VIEW[0] // 2, VIEW[1] // 2)
    return skills.describe(state, set(np.unique(ids[max(0, x - hw): x + hw + 1, max(0, y - hh): y + hh + 1]).tolist()))


def measure(episodes: int, random: float, seed: int = 0) -> dict:
    task = get_task("MakeStonePickaxe")
    env, choose, rng = task.make_env(), expert_chooser(task), np.random.default_rng(seed)
    texts: dict[str, set[str]] = {"memory": set(), "view": set(), "no-counts": set()}
    steps = successes = 0
    for s in range(seed, seed + episodes):
        obs, _ = env.reset(seed=s)
        # At a reset all that is remembered is in view, so the two readings must agree.
        assert view_trans(obs) == skills.trans(obs), (view_trans(obs), skills.trans(obs))
        done, info = False, {}
        while not done:
            ours = skills.trans(obs)
            texts["memory"].add(ours)
            texts["view"].add(view_trans(obs))
            texts["no-counts"].add(re.sub(r"\b\d+ ", "", ours))
            action = int(rng.integers(env.action_space.n)) if rng.random() < random else choose(obs)
            obs, _, term, trunc, info = env.step(action)
            done, steps = term or trunc, steps + 1
        successes += bool(info.get("success"))
    env.close()
    return {"episodes": episodes, "random": random, "steps": steps, "successes": successes,
            "distinct": {k: len(v) for k, v in texts.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--random", type=float, nargs="+", default=[0.3, 0.7])
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args()
    rows = [measure(args.episodes, r) for r in args.random]
    for row in rows:
        d = row["distinct"]
        print(f"random {row['random']:.1f}: {row['episodes']} episodes, {row['steps']} steps, "
              f"{row['successes']} stone pickaxes; distinct texts: memory (ours) {d['memory']}, "
              f"view {d['view']}, ours without counts {d['no-counts']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    import _entry

    _entry.run(main)
