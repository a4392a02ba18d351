"""Training core-hours and final tests of the same runs in two record sets, side by side:

    python scripts/core_hours.py results/minigrid-oracle-5000/table1-oracle runs/sweeps/table1-oracle

For every run directory name found in both (a finished result.json in each): its training
minutes (``train_time_s``: with ``--batch-seeds``, the run's share of its batch's process
time, so a batch's runs add up to its time on one core), its final test's success rate, and
each set's commit; then the totals per task and method and overall, and their ratio (OLD /
NEW: how many times fewer core-hours NEW took). Only the training counts, as
``train_time_s`` does: not the final tests. A run's cost also follows its outcome (an
iteration is a number of episodes, so a run that fails plays full-length ones: a TwoDoorKey
IHAC run that collapses plays ~6.9M env steps against ~3M), so each total is also given per
million env steps, the ratio of speed alone.

More pairs, OLD NEW OLD NEW ..., add up into one total: runs whose names recur across studies
(the switch grid's ``env=TwoDoorKey-seed=0``) are matched within their pair only.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path


def _runs(root: Path) -> dict[str, dict]:
    out: dict[str, dict] = {}
    if not root.is_dir():
        sys.exit(f"{root} is not a directory of run records")
    for result in sorted(root.rglob("result.json")):
        name = result.parent.name
        if name in out:  # one would silently stand for the other
            sys.exit(f"two runs named {name} under {root} ({out[name]['path']}, {result.parent}); "
                     "pass the directory of one study")
        try:
            data = json.loads(result.read_text())
            config = json.loads((result.parent / "config.json").read_text())
            out[name] = {"minutes": data["train_time_s"] / 60, "steps": data["env_steps"], "path": result.parent,
                         "final": data["final_test"]["success_rate"], "row": f"{data.get('env', '?')} {data['method']}",
                         "commit": (config.get("git") or {}).get("commit", "?")[:7]}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            sys.exit(f"{result.parent} is not a finished run's record ({exc.__class__.__name__}: {exc}); "
                     "restore it or pass a directory without it")
    return out


def main(dirs: list[str]) -> None:
    per_row: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0.0, 0.0])
    print("| run | old minutes | new minutes | old final | new final | old commit | new commit |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    n_runs = 0
    for old_dir, new_dir in zip(dirs[::2], dirs[1::2], strict=True):
        old, new = _runs(Path(old_dir)), _runs(Path(new_dir))
        common = sorted(set(old) & set(new))
        if not common:
            sys.exit(f"no run of {new_dir} is also in {old_dir}")
        n_runs += len(common)
        for name in common:
            a, b = old[name], new[name]
            totals = per_row[a["row"]]
            totals[0] += a["minutes"]
            totals[1] += b["minutes"]
            totals[2] += a["steps"] / 1e6
            totals[3] += b["steps"] / 1e6
            print(f"| {name} | {a['minutes']:.1f} | {b['minutes']:.1f} | {a['final']:.3f} | {b['final']:.3f} | "
                  f"{a['commit']} | {b['commit']} |")
    print()
    for row, (a, b, sa, sb) in sorted(per_row.items()):
        print(f"{row}: {a:.1f} -> {b:.1f} core-minutes ({a / b:.2f}x fewer); {sa:.1f}M -> {sb:.1f}M env steps, "
              f"{a / sa:.2f} -> {b / sb:.2f} core-minutes per M ({(a / sa) / (b / sb):.2f}x fewer)")
    total_old, total_new, steps_old, steps_new = (sum(t[i] for t in per_row.values()) for i in range(4))
    print(f"all {n_runs} runs: {total_old / 60:.2f} -> {total_new / 60:.2f} core-hours ({total_old / total_new:.2f}x fewer); "
          f"per M env steps {total_old / steps_old:.2f} -> {total_new / steps_new:.2f} core-minutes "
          f"({(total_old / steps_old) / (total_new / steps_new):.2f}x fewer)")


if __name__ == "__main__":
    if len(sys.argv) < 3 or len(sys.argv) % 2 == 0:
        sys.exit(__doc__)
    main(sys.argv[1:])
