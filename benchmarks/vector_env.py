"""Does a vector env over worker processes pay on two cores? Measured side by side in one run
(issue 13), with the real rollout code (``PPO.collect``: env steps, the policy's forward pass,
the teacher where asked) and the real update, on one task's preset:

1. ``sync``: gymnasium's SyncVectorEnv, every env in this process (what ``ihac train`` uses);
2. ``async``: gymnasium's AsyncVectorEnv, one process per env (8 processes for 8 envs);
3. ``sharded-2``: two worker processes holding half of the envs each (a SyncVectorEnv per
   worker), stepped in parallel while this process waits.

For the sharded env it also prints how much of the wall time each worker spent stepping (the
rest is waiting for the round trip). Each variant first steps its envs with random actions (the raw env rate), then collects the
same rollouts (same seeds, so the same steps); the figures are env steps/s of the raw env, of
collection, of the PPO update, and of a whole iteration (collect + update).
Run it on an otherwise idle machine: a worker process only pays when a core is free for it.

    python benchmarks/vector_env.py --env MakeStonePickaxe --iterations 3
    python benchmarks/vector_env.py --env MakeStonePickaxe --method llm4teach   # oracle teacher
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from ihac_cli.algos.ppo import PPO, RolloutState
from ihac_cli.config import resolve_config
from ihac_cli.envs import get_task
from ihac_cli.runstate import env_seeds
from ihac_cli.trainer import make_teacher


def _merge_infos(parts: list[dict[str, Any]], sizes: list[int]) -> dict[str, Any]:
    """Concatenate vector-env info dicts of consecutive shards (a key missing from a shard
    gets zeros / False there, as gymnasium's own masks do)."""
    keys = {k for p in parts for k in p}
    out: dict[str, Any] = {}
    for key in keys:
        sample = next(p[key] for p in parts if key in p)
        if isinstance(sample, dict):
            out[key] = _merge_infos([p.get(key, {}) for p in parts], sizes)
            continue
        chunks = []
        for p, n in zip(parts, sizes):
            if key in p:
                chunks.append(np.asarray(p[key]))
            else:
                arr = np.asarray(sample)
                chunks.append(np.zeros((n, *arr.shape[1:]), dtype=arr.dtype))
        out[key] = np.concatenate(chunks)
    return out


def _worker(conn: Any, env_name: str, n: int) -> None:
    task = get_task(env_name)
    envs = SyncVectorEnv([task.make_env] * n, autoreset_mode=AutoresetMode.SAME_STEP)
    busy, since = 0.0, time.perf_counter()  # seconds spent stepping, and since when
    while True:
        cmd, arg = conn.recv()
        start = time.perf_counter()
        if cmd == "reset":
            out = envs.reset(seed=arg)
        elif cmd == "step":
            out = envs.step(arg)
        else:  # close: report the share of the wall time this worker was busy
            envs.close()
            conn.send(busy / (start - since))
            conn.close()
            return
        busy += time.perf_counter() - start
        conn.send(out)


class ShardedVectorEnv:
    """N envs split over ``workers`` processes; steps them in parallel. Only what
    ``PPO.collect`` needs (reset, step, close)."""

    def __init__(self, env_name: str, n: int, workers: int):
        self.sizes = [len(s) for s in np.array_split(np.arange(n), workers)]
        ctx = mp.get_context("fork")
        self.conns, self.procs = [], []
        for size in self.sizes:
            here, there = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(there, env_name, size), daemon=True)
            proc.start()
            self.conns.append(here)
            self.procs.append(proc)

    def _split(self, values: Any) -> list[Any]:
        bounds = np.cumsum([0, *self.sizes])
        return [values[a:b] for a, b in zip(bounds[:-1], bounds[1:])]

    def reset(self, seed: list[int]) -> tuple[np.ndarray, dict]:
        for conn, part in zip(self.conns, self._split(seed)):
            conn.send(("reset", list(part)))
        outs = [conn.recv() for conn in self.conns]
        return np.concatenate([o[0] for o in outs]), _merge_infos([o[1] for o in outs], self.sizes)

    def step(self, actions: np.ndarray):
        for conn, part in zip(self.conns, self._split(actions)):
            conn.send(("step", part))
        outs = [conn.recv() for conn in self.conns]
        return (*(np.concatenate([o[i] for o in outs]) for i in range(4)),
                _merge_infos([o[4] for o in outs], self.sizes))

    def close(self) -> None:
        """Stops the workers; ``busy`` holds the share of the wall time each spent stepping."""
        self.busy = []
        for conn, proc in zip(self.conns, self.procs):
            conn.send(("close", None))
            self.busy.append(conn.recv())
            proc.join()


def make(kind: str, env_name: str, n: int):
    task = get_task(env_name)
    if kind == "sync":
        return SyncVectorEnv([task.make_env] * n, autoreset_mode=AutoresetMode.SAME_STEP)
    if kind == "async":
        return AsyncVectorEnv([task.make_env] * n, autoreset_mode=AutoresetMode.SAME_STEP, context="fork")
    return ShardedVectorEnv(env_name, n, int(kind.split("-")[1]))


def measure(kind: str, args: argparse.Namespace) -> dict[str, float]:
    cfg = resolve_config(env=args.env, method=args.method, iterations=args.iterations, seed=0,
                         llm_backend="oracle")
    torch.manual_seed(0)
    task = get_task(cfg.env).configured(cfg.reward, cfg.encoder)
    probe = task.make_env()
    algo = PPO(cfg, probe.observation_space.shape, task.n_actions, task.max_steps)
    probe.close()
    teacher = make_teacher(cfg, task)
    envs = make(kind, cfg.env, cfg.num_envs)
    envs.reset(seed=env_seeds(1, cfg.num_envs))
    rng, t = np.random.default_rng(0), time.perf_counter()
    for _ in range(args.raw_steps // cfg.num_envs):
        envs.step(rng.integers(0, task.n_actions, size=cfg.num_envs))
    raw = args.raw_steps // cfg.num_envs * cfg.num_envs / (time.perf_counter() - t)
    obs, _ = envs.reset(seed=env_seeds(0, cfg.num_envs))
    state = RolloutState(obs=obs, ep_return=np.zeros(cfg.num_envs, np.float32),
                         ep_length=np.zeros(cfg.num_envs, np.int64))
    steps, t_collect, t_update, returns = 0, 0.0, 0.0, []
    for it in range(args.iterations):
        t = time.perf_counter()
        stats = algo.collect(envs, state, teacher, 0.0)
        t_collect += time.perf_counter() - t
        t = time.perf_counter()
        algo.update(cfg.method_plugin.distill_coef(cfg, it))  # LLM4Teach's distillation term; 0 for PPO
        t_update += time.perf_counter() - t
        steps += stats.steps
        returns += stats.returns
    envs.close()
    busy = getattr(envs, "busy", None)  # sharded: each worker's busy share of the wall time
    return {"steps": steps, "busy": busy, "raw": raw, "collect": steps / t_collect, "update": steps / t_update,
            "iteration": steps / (t_collect + t_update), "returns": float(np.sum(returns))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="MakeStonePickaxe")
    parser.add_argument("--method", default="ppo", help="ppo (no teacher) or llm4teach (oracle every step)")
    parser.add_argument("--iterations", type=int, default=3, help="iterations timed per variant")
    parser.add_argument("--raw-steps", type=int, default=4000, help="random-action steps timed per variant")
    parser.add_argument("--kinds", default="sync,async,sharded-2")
    parser.add_argument("--json", default="", help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = {kind: measure(kind, args) for kind in args.kinds.split(",")}
    base = rows["sync"]
    print(f"{args.env} {args.method}, {args.iterations} iterations per variant, env steps/s")
    cols = ("raw", "collect", "update", "iteration")
    print(f"{'vector env':12}" + "".join(f" {c:>10} {'x sync':>7}" for c in cols))
    for kind, r in rows.items():
        print(f"{kind:12}" + "".join(f" {r[c]:10.0f} {r[c] / base[c]:7.2f}" for c in cols))
    for kind, r in rows.items():
        if r["busy"]:
            print(f"{kind}: workers busy stepping " + ", ".join(f"{b:.0%}" for b in r["busy"]) + " of the wall time")
    same = len({(r["steps"], round(r["returns"], 6)) for r in rows.values()}) == 1
    print("same rollouts in every variant:", same)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "rows": rows, "same_rollouts": same}, fh, indent=1)


if __name__ == "__main__":
    import _entry

    _entry.run(main)
