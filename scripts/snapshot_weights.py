"""Keep a copy of every weights file a training run writes, named by its iteration.

    python scripts/snapshot_weights.py RUN_DIR OUT_DIR [--until N]

A run keeps only its latest and best checkpoints; this polls RUN_DIR's
``checkpoints/latest-weights.pt`` (start the run with ``--set checkpoint_every=1``) and copies
each new one to OUT_DIR/weights-it<N>.pt, until the iteration reaches ``--until``. Used to read
IHAC's critic at the switch to phase II (``scripts/critic_values.py --weights``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--until", type=int, default=None, help="stop after the copy of this iteration")
    parser.add_argument("--poll", type=float, default=1.0, help="seconds between looks")
    args = parser.parse_args()
    if not args.run_dir.is_dir():  # the run writes its directory before its first checkpoint
        sys.exit(f"error: {args.run_dir} is not a directory; start the run first, then this")
    if not args.poll > 0:
        sys.exit(f"error: --poll must be > 0 seconds, got {args.poll}")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    path, last = args.run_dir / "checkpoints" / "latest-weights.pt", None
    while True:
        if path.exists() and path.stat().st_mtime != last:
            last = path.stat().st_mtime
            tmp = args.out_dir / ".copy.pt"
            shutil.copy(path, tmp)  # the run replaces its file atomically: a copy is one whole version
            iteration = torch.load(tmp, weights_only=True).get("iteration")
            tmp.replace(args.out_dir / f"weights-it{iteration}.pt")
            print(f"iteration {iteration}", flush=True)
            if args.until is not None and iteration is not None and iteration >= args.until:
                return
        time.sleep(args.poll)


if __name__ == "__main__":
    main()
