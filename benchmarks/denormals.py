"""Why training flushes float denormals: the fused Adam step on the TwoDoorKey network, with
and without ``torch.set_flush_denormal``, side by side in one run.

Half the inputs are always zero (as unseen cells of the egocentric map are), so their weights'
gradients are exactly zero and Adam's moments decay geometrically into subnormal floats. The
step time is printed per block of steps; the final weights are compared.

    python benchmarks/denormals.py [--steps 1500]
"""

from __future__ import annotations

import argparse
import time

import torch

from ihac_cli.algos.networks import ActorCritic


def run(flush: bool, steps: int, block: int) -> tuple[list[float], float]:
    torch.set_flush_denormal(flush)
    torch.manual_seed(0)
    net = ActorCritic((20, 20, 4), 6, 64, "ego", critic="q")
    opt = torch.optim.Adam(net.parameters(), lr=3e-4, eps=1e-5, fused=True)
    x = torch.randint(0, 11, (128, 39, 39, 4), dtype=torch.uint8)
    x[:, :20] = 0
    times = []
    for _ in range(steps):
        loss = sum(o.sum() for o in net.forward_encoded(x))
        opt.zero_grad()
        loss.backward()
        start = time.perf_counter()
        opt.step()
        times.append(time.perf_counter() - start)
    medians = [sorted(times[k:k + block])[len(times[k:k + block]) // 2] * 1e3 for k in range(0, steps, block)]
    return medians, net.actor[0].weight.sum().item()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--block", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(1)
    for flush in (False, True):
        medians, total = run(flush, args.steps, args.block)
        blocks = ", ".join(f"{m:.2f}" for m in medians)
        print(f"flush_denormal={flush!s:5}  Adam step ms (median per {args.block} steps): {blocks}  weight sum {total:.4f}")


if __name__ == "__main__":
    import _entry

    _entry.run(main)
