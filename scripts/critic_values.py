"""What a run's critic predicts on the states its student visits, against the returns it gets.

    python scripts/critic_values.py RUN_DIR [--weights FILE] [--episodes 20] [--seed 0] [--json OUT]

Plays the student alone (sampling, as the periodic evaluation does) from held-out layouts
(``evaluate.final_seeds``), and at every step records the critic's V(s) (for IHAC's Q critic
V = Σ_a π(a|s) Q(s, a), what phase II's PPO starts from) and the discounted return from that step
on, at the run's γ. For a Q critic it also says what share of the Q(s, ·) entries sit within
0.05 of eq. 1's clip bounds (the run's own: ``q_floor``'s lower bound, ``q_max``). ``--weights``: another weights file of the same run
(e.g. a copy of ``checkpoints/latest-weights.pt`` taken at IHAC's switch to phase II).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from ihac_cli.algos.ihac import q_bounds
from ihac_cli.errors import UserError
from ihac_cli.evaluate import FINAL_RANGE, final_seeds, load_policy, load_weights


@torch.no_grad()
def critic_values(run_dir: Path, weights: Path | None, episodes: int, seed: int) -> dict:
    cfg, task, net, iteration = load_policy(run_dir)
    if weights is not None:
        iteration = load_weights(weights, net)
    gen = torch.Generator().manual_seed(seed)
    env = task.make_env()
    values, returns, qs, ep_returns = [], [], [], []
    try:
        for s in final_seeds(cfg.eval_seed, episodes):
            obs, _ = env.reset(seed=s)
            v_ep, r_ep, done = [], [], False
            while not done:
                enc = net.encode(torch.from_numpy(obs[None]))
                logits, out = net.forward_q(enc)
                v_ep.append(float(net._value(logits, out)[0]))
                if net.critic_kind == "q":
                    qs.append(out[0].numpy().copy())
                action = int(torch.multinomial(torch.softmax(logits, -1), 1, generator=gen))
                obs, reward, terminated, truncated, _ = env.step(action)
                r_ep.append(float(reward))
                done = terminated or truncated
            g, out_g = 0.0, []
            for r in reversed(r_ep):
                g = r + cfg.gamma * g
                out_g.append(g)
            values += v_ep
            returns += out_g[::-1]
            ep_returns.append(sum(r_ep))
    finally:
        env.close()
    v, g = np.array(values), np.array(returns)
    result = {"run": str(run_dir), "weights": str(weights) if weights else "latest", "iteration": iteration,
              "critic": net.critic_kind, "gamma": cfg.gamma, "episodes": episodes, "steps": len(v),
              "episode_return": float(np.mean(ep_returns)),
              "value_mean": float(v.mean()), "value_std": float(v.std()), "return_mean": float(g.mean()),
              "return_std": float(g.std()), "value_minus_return": float((v - g).mean()),
              "correlation": float(np.corrcoef(v, g)[0, 1]) if v.std() > 0 and g.std() > 0 else None}
    if qs:
        q = np.stack(qs)
        floor, ceiling = q_bounds(cfg)
        result.update(q_max=ceiling, q_floor=floor, q_mean=float(q.mean()),
                      q_at_lower_clip=float((q <= floor + 0.05).mean()),
                      q_at_upper_clip=float((q >= ceiling - 0.05).mean()))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--weights", type=Path)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="the action sampler's seed")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    if not 1 <= args.episodes <= FINAL_RANGE:  # the final test's seed range (evaluate.final_seeds)
        sys.exit(f"error: --episodes must be in [1, {FINAL_RANGE}], got {args.episodes}")
    try:
        result = critic_values(args.run_dir, args.weights, args.episodes, args.seed)
    except UserError as exc:
        sys.exit(f"error: {exc}")
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
