"""Check that ``--batch-seeds``' stacked acting uses each seed's current network, over a whole run.

Trains seeds of one setting together (``batch.train_together``) and, at every action request,
compares each seed's stacked logits and critic output with its own network's dense forward of
the same inputs. They differ in float rounding only; a stale or wrong weight (a seed acting with
its network of before an update) shows as a gap of the size of an update's change. Exits 1
where the largest gap exceeds ``--tolerance``.

    python scripts/check_stacked_acting.py --env TwoDoorKey --method ihac --iterations 300 \\
        --seeds 0,1,2 --out /tmp/check-stacked

Run it from the checkout to check (``PYTHONPATH=<checkout>``); the oracle teaches.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from ihac_cli import rundir
from ihac_cli.algos import stacked
from ihac_cli.batch import train_together
from ihac_cli.config import resolve_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="TwoDoorKey")
    ap.add_argument("--method", default="ihac")
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--out", type=Path, required=True, help="a new directory for the runs")
    ap.add_argument("--tolerance", type=float, default=1e-4)
    args = ap.parse_args()
    worst = {"logits": 0.0, "critic": 0.0, "requests": 0}
    forward = stacked.StackedActor._forward

    def checked(self, requests, enc, x=None, nonzero=None):
        logits, out = forward(self, requests, enc, x, nonzero)
        n = requests[0].obs.shape[0]
        with torch.no_grad():
            for k, r in enumerate(requests):
                ref_logits, ref_out = r.algo.net.forward_q(enc[k * n:(k + 1) * n])
                worst["logits"] = max(worst["logits"], float((ref_logits - logits[k]).abs().max()))
                worst["critic"] = max(worst["critic"], float((ref_out - out[k]).abs().max()))
                worst["requests"] += 1
        return logits, out

    stacked.StackedActor._forward = checked
    jobs = []
    for seed in (int(s) for s in args.seeds.split(",")):
        cfg = resolve_config(env=args.env, method=args.method, llm_backend="oracle", iterations=args.iterations,
                             seed=seed)
        rundir.create_run_dir(args.out, f"seed={seed}", cfg)
        jobs.append((cfg, args.out / f"seed={seed}", False))
    train_together(jobs, progress=False)
    print(f"{worst['requests']:,} seed requests; largest gap to each seed's own network: "
          f"logits {worst['logits']:.3g}, critic {worst['critic']:.3g}")
    sys.exit(1 if max(worst["logits"], worst["critic"]) > args.tolerance else 0)


if __name__ == "__main__":
    main()
