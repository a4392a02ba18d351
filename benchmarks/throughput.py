"""Training throughput on SimpleDoorKey, measured side by side in one run:

1. raw env steps/s of the same vector env with random actions (the ceiling),
2. ihac PPO training steps/s (the real trainer: rollouts + updates, env steps / time),
3. IHAC's phase I (the teacher asked about every step, eq. 1 updates),
4. LLM4Teach (the teacher asked about every step, PPO + distillation),
5. Stable-Baselines3 PPO training steps/s with the same hyperparameters and network.

The guided rows use the embedded model's answers from a prompt cache warmed by a probe run
(the model is loaded and asked once per distinct prompt before timing starts), so they time
what a step costs on the teacher's side: Trans, options, ActionNet plans and the cache
lookup. ``--teacher oracle`` times the expert instead (no cache at all).

    pip install -e '.[bench]'
    python benchmarks/throughput.py --steps 100000

Goals (issue 11): PPO >= 0.5x the raw env ceiling and >= 1.3x SB3; the teacher's per-step
overhead (1/guided - 1/PPO, per env step) at most half of ihac 0.1's. The "env + network"
row times the network alone (acting and the PPO update at these hyperparameters) and adds it
to the raw env's step. The "FLOP floor" row is the dense maths' multiply-adds per env step
(acting, the update's forward and backward passes, Adam) at the GEMM rate this machine
measures: what the network costs if every input column counts; skipping the inputs' exact
zeros (``algos/networks.SPARSE_INPUT_SHARE``) computes the same sums with fewer of them.

Side by side with other checkouts (``--code PATH``, repeatable; e.g. a worktree of ihac
0.4.2): each checkout's PPO training steps/s in fresh processes, the checkouts alternating
``--rounds`` times (the median is reported, every round is recorded), and whether the first
``--same-iterations`` iterations of a fixed seed take the same actions in every checkout
(episodes, their lengths, returns and successes equal row for row):

    git worktree add --detach ../ihac-0.4.2 cf5ab5f
    python benchmarks/throughput.py --env TwoDoorKey --code . --code ../ihac-0.4.2 --json out.json
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ihac_cli import rundir
from ihac_cli.config import TrainConfig, resolve_config
from ihac_cli.envs import get_task
from ihac_cli.trainer import train

#: The columns of metrics.csv that only the actions taken decide.
ACTION_COLUMNS = ("env_steps", "episodes", "mean_length", "mean_return", "success_rate")


def raw_env(task, num_envs: int, steps: int) -> float:
    from ihac_cli.runstate import make_vector_env

    envs = make_vector_env(task, num_envs)
    envs.reset(seed=list(range(num_envs)))
    rng = np.random.default_rng(0)
    n = 0
    start = time.perf_counter()
    while n < steps:
        envs.step(rng.integers(0, task.n_actions, size=num_envs))
        n += num_envs
    return n / (time.perf_counter() - start)


def network_floor(task, cfg, steps: int) -> dict[str, float]:
    """The network's own cost per env step at these hyperparameters, nothing else: ihac's
    ``PPO.act`` on a batch of ``num_envs`` observations, and ``PPO.update`` (``epochs`` passes
    of ``minibatch_size`` minibatches, backward, clipping, Adam) over a rollout of real
    observations. ``env + network`` is what a PPO with nothing but these two would reach."""
    from ihac_cli.algos.ppo import PPO
    from ihac_cli.runstate import make_vector_env

    torch.set_flush_denormal(True)  # as the trainer does
    envs = make_vector_env(task, cfg.num_envs)
    obs, _ = envs.reset(seed=list(range(cfg.num_envs)))
    algo = PPO(cfg, obs.shape[1:], task.n_actions, task.max_steps)
    rng = np.random.default_rng(0)
    rollout = min(algo.buffer.capacity, max(1, 4096 // cfg.num_envs))
    for _ in range(rollout):  # random actions: the data's content does not change the cost
        actions = rng.integers(0, task.n_actions, size=cfg.num_envs)
        next_obs, rewards, terminated, truncated, _ = envs.step(actions)
        out = algo.act(obs)  # ihac < 0.4 returns (actions, logp, values, enc), later ones add log mu
        logp, values, enc = out[1], out[-2], out[-1]
        algo.buffer.add(enc, torch.from_numpy(actions), logp, values, rewards, terminated | truncated)
        obs = next_obs
    algo.buffer.compute_returns_and_advantages(torch.zeros(cfg.num_envs), cfg.gamma, cfg.gae_lambda)
    acts = max(1, steps // cfg.num_envs)
    start = time.perf_counter()
    for _ in range(acts):
        algo.act(obs)
    act_us = 1e6 * (time.perf_counter() - start) / (acts * cfg.num_envs)
    updates = max(1, steps // (rollout * cfg.num_envs))
    start = time.perf_counter()
    for _ in range(updates):
        algo.update()
    update_us = 1e6 * (time.perf_counter() - start) / (updates * rollout * cfg.num_envs)
    envs.close()
    return {"network_act_us_per_step": act_us, "network_update_us_per_step": update_us}


def flop_floor(task, cfg) -> dict[str, float]:
    """Multiply-adds of the dense maths per env step and the time they take at the GEMM rate
    measured here (one core, the first layer's shape): acting (one forward pass per step),
    the update (``epochs`` forward + backward passes: 3 forward passes' work, backward
    computing the weights' and the hidden layers' gradients) and Adam (~10 flops per weight
    per minibatch step)."""
    from ihac_cli.algos.networks import ActorCritic

    # One core, as training runs: --code mode reaches here in the parent, at torch's default
    # thread count (the throughput-0.5 and memory-map records' floors were timed that way).
    torch.set_num_threads(1)
    probe = task.make_env()
    net = ActorCritic(probe.observation_space.shape, task.n_actions, cfg.hidden, cfg.encoder,
                      critic=cfg.switches.critic)
    probe.close()
    weights = sum(p.numel() for p in net.parameters())
    forward = 2.0 * weights  # a multiply and an add per weight per sample
    act = forward
    update = cfg.epochs * 3.0 * forward
    adam = 10.0 * weights * cfg.epochs / cfg.minibatch_size  # minibatch steps per sample
    a = torch.randn(cfg.minibatch_size, net.enc.n_features)
    w = torch.randn(net.enc.n_features, cfg.hidden)
    for _ in range(20):
        a @ w
    n, start = 200, time.perf_counter()
    for _ in range(n):
        a @ w
    rate = 2.0 * a.shape[0] * a.shape[1] * w.shape[1] * n / (time.perf_counter() - start)
    total = act + update + adam
    return {"flops_per_step_act": act, "flops_per_step_update": update, "flops_per_step_adam": adam,
            "gemm_flops_per_s": rate, "flop_floor_us_per_step": 1e6 * total / rate}


def ihac_ppo(cfg, steps: int) -> float:
    # Iterations collect a variable number of steps; estimate how many reach `steps`. The
    # probe also loads the teacher's model and warms the prompt cache for the guided methods.
    probe = resolve_config(**{**cfg.to_dict(), "iterations": 3})
    with tempfile.TemporaryDirectory() as tmp:
        first = train(probe, rundir.create_run_dir(Path(tmp), "probe", probe), progress=False)
        iterations = max(3, int(steps / (first["env_steps"] / 3)))
        full = resolve_config(**{**cfg.to_dict(), "iterations": iterations})
        result = train(full, rundir.create_run_dir(Path(tmp), "bench", full), progress=False)
    return result["env_steps"] / result["train_time_s"]


def sb3_ppo(task, cfg, steps: int, n_steps: int) -> float:
    from gymnasium import spaces
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import DummyVecEnv
    from torch import nn

    from ihac_cli.algos.networks import ActorCritic

    probe = task.make_env()
    obs_shape = probe.observation_space.shape
    probe.close()
    ours = ActorCritic(obs_shape, task.n_actions, cfg.hidden, cfg.encoder)

    class Features(BaseFeaturesExtractor):
        """ihac's parameter-free input encoding, shared by actor and critic as in ihac."""

        def __init__(self, observation_space: spaces.Box):
            super().__init__(observation_space, ours.actor[0].in_features)
            # SB3 takes a (W, H, 4) uint8 box for an image and hands it over channel-first.
            self.channel_first = observation_space.shape != obs_shape

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            if self.channel_first:
                obs = obs.permute(0, 2, 3, 1)
            return ours.features(obs.round().to(torch.uint8))

    class Latent(nn.Module):
        """ihac's actor and critic bodies (all but their output layers, which SB3 adds)."""

        latent_dim_pi = latent_dim_vf = cfg.hidden

        def __init__(self):
            super().__init__()
            self.pi, self.vf = ours.actor[:-1], ours.critic[:-1]

        def forward(self, x):
            return self.forward_actor(x), self.forward_critic(x)

        def forward_actor(self, x):
            return self.pi(x)

        def forward_critic(self, x):
            return self.vf(x)

    class Policy(ActorCriticPolicy):
        def _build_mlp_extractor(self) -> None:
            self.mlp_extractor = Latent()

    venv = DummyVecEnv([task.make_env] * cfg.num_envs)
    model = PPO(Policy, venv, n_steps=n_steps, batch_size=cfg.minibatch_size, n_epochs=cfg.epochs,
                learning_rate=cfg.learning_rate, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip,
                ent_coef=cfg.entropy_coef, vf_coef=cfg.value_coef, max_grad_norm=cfg.max_grad_norm,
                normalize_advantage=cfg.normalize_advantages,
                policy_kwargs={"features_extractor_class": Features, "normalize_images": False,
                               "optimizer_kwargs": {"eps": cfg.adam_eps}},
                seed=cfg.seed, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model.num_timesteps / (time.perf_counter() - start)


def _bench_cfg(env: str, num_envs: int, iterations: int | None = None):
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    extra = {"final_eval_episodes": 1} if "final_eval_episodes" in fields else {}  # absent in ihac 0.1
    if iterations:
        extra["iterations"] = iterations
    return resolve_config(env=get_task(env).name, num_envs=num_envs, eval_every=10**9, eval_episodes=1,
                          checkpoint_every=10**9, **extra)


def worker(kind: str, env: str, num_envs: int, amount: int) -> dict:
    """In a fresh process of one checkout (PYTHONPATH): its PPO training steps/s over about
    ``amount`` env steps (``speed``), or the action columns of ``amount`` iterations of seed 0
    (``actions``)."""
    torch.set_num_threads(1)
    import ihac_cli

    if kind == "speed":  # the package's path says which checkout was timed
        cpu = time.process_time()
        steps_per_s = ihac_ppo(_bench_cfg(env, num_envs), amount)
        return {"steps_per_s": steps_per_s, "cpu_s": time.process_time() - cpu, "package": ihac_cli.__file__}
    cfg = _bench_cfg(env, num_envs, iterations=amount)
    with tempfile.TemporaryDirectory() as tmp:
        run = rundir.create_run_dir(Path(tmp), "actions", cfg)
        train(cfg, run, progress=False)
        with (run / "metrics.csv").open() as fh:
            rows = list(csv.DictReader(fh))
    return {"rows": [[row[c] for c in ACTION_COLUMNS] for row in rows]}


def side_by_side(args) -> dict:
    import subprocess
    import sys

    def run(code: Path, kind: str, amount: int) -> dict:
        env = {**os.environ, "PYTHONPATH": str(code.resolve())}
        out = subprocess.run([sys.executable, __file__, "--worker", kind, args.env, str(args.num_envs), str(amount)],
                             env=env, capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    import _entry

    get_task(args.env)  # an unknown task is one line here, not a failed worker per checkout
    _entry.require_checkouts(args.code, example="git worktree add /tmp/v042 cf5ab5f")
    codes = [Path(c) for c in args.code]
    versions = {str(c): subprocess.run(["git", "-C", str(c), "rev-parse", "--short", "HEAD"], capture_output=True,
                                       text=True).stdout.strip() for c in codes}
    rounds: dict[str, list[float]] = {str(c): [] for c in codes}
    cpu: dict[str, list[float]] = {str(c): [] for c in codes}  # CPU seconds of each round's process
    for _ in range(args.rounds):
        for code in codes:
            got = run(code, "speed", args.steps)
            if not Path(got["package"]).resolve().is_relative_to(code.resolve()):
                raise SystemExit(f"{code}: the worker imported {got['package']}, not this checkout's ihac_cli")
            rounds[str(code)].append(got["steps_per_s"])
            cpu[str(code)].append(got["cpu_s"])
    actions = {str(c): run(c, "actions", args.same_iterations)["rows"] for c in codes}
    first = actions[str(codes[0])]
    figures = {"env": get_task(args.env).name, "num_envs": args.num_envs, "steps": args.steps, "rounds": rounds,
               "commits": versions, "same_iterations": args.same_iterations,
               "median_steps_per_s": {c: float(np.median(r)) for c, r in rounds.items()},
               "same_actions": {c: a == first for c, a in actions.items()}}
    base = figures["median_steps_per_s"][str(codes[-1])]
    figures["ratio_to_last"] = {c: v / base for c, v in figures["median_steps_per_s"].items()}
    # The same work in every round of a checkout (the probe and the run), so CPU seconds compare
    # directly, and are less sensitive than wall time to what else the machine runs.
    figures["cpu_s"] = cpu
    figures["median_cpu_s"] = {c: float(np.median(v)) for c, v in cpu.items()}
    figures["cpu_ratio_to_last"] = {c: figures["median_cpu_s"][str(codes[-1])] / v
                                    for c, v in figures["median_cpu_s"].items()}
    cfg = _bench_cfg(args.env, args.num_envs)
    figures.update(flop_floor(get_task(args.env), cfg))
    print(f"{figures['env']}, {args.num_envs} envs, PPO training, {args.steps:,} steps per measurement, "
          f"{args.rounds} rounds alternating (median):")
    for code in codes:
        c = str(code)
        print(f"  {c:<28} {versions[c]:<9} {figures['median_steps_per_s'][c]:>8,.0f} steps/s  "
              f"{figures['ratio_to_last'][c]:5.2f}x {codes[-1]} (CPU time: {figures['cpu_ratio_to_last'][c]:4.2f}x)   rounds "
              f"{', '.join(f'{v:,.0f}' for v in rounds[c])}   same actions over {args.same_iterations} "
              f"iterations: {figures['same_actions'][c]}")
    print(f"  network FLOP floor (dense maths at {figures['gemm_flops_per_s'] / 1e9:.0f} GFLOP/s): "
          f"{figures['flop_floor_us_per_step']:.0f} us per env step "
          f"(acting {figures['flops_per_step_act'] / 1e6:.2f} + update {figures['flops_per_step_update'] / 1e6:.2f} "
          f"+ Adam {figures['flops_per_step_adam'] / 1e6:.2f} MFLOP)")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="SimpleDoorKey")
    parser.add_argument("--steps", type=int, default=100_000, help="env steps per measurement")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--encoder", default=None, help="network input encoder (default: the config's)")
    parser.add_argument("--sb3-n-steps", type=int, default=256, help="SB3 rollout length per env")
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument("--teacher", default="local", choices=("local", "oracle"),
                        help="the guided rows' teacher: the embedded model (warm cache) or the expert")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--code", action="append", help="a checkout to time side by side (repeatable; the "
                                                        "ratios are to the last one)")
    parser.add_argument("--rounds", type=int, default=3, help="--code: alternating rounds")
    parser.add_argument("--same-iterations", type=int, default=5, help="--code: iterations of the actions check")
    parser.add_argument("--worker", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        kind, env, num_envs, amount = args.worker
        print(json.dumps(worker(kind, env, int(num_envs), int(amount))))
        return
    if args.code:
        figures = side_by_side(args)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({**figures, "versions": rundir.versions()}, indent=2))
        return

    torch.set_num_threads(1)
    task = get_task(args.env)
    overrides = {"encoder": args.encoder} if args.encoder else {}
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    if "final_eval_episodes" in fields:  # absent in ihac 0.1, which the benchmark also times
        overrides["final_eval_episodes"] = 1
    cfg = resolve_config(env=task.name, num_envs=args.num_envs, eval_every=10**9, eval_episodes=1,
                         checkpoint_every=10**9, **overrides)
    figures = {"env": task.name, "num_envs": args.num_envs, "encoder": cfg.encoder, "steps": args.steps}
    figures["raw_env_steps_per_s"] = raw_env(task, args.num_envs, args.steps)
    figures["ihac_ppo_steps_per_s"] = ihac_ppo(cfg, args.steps)
    figures.update(network_floor(task, cfg, args.steps))
    net_us = figures["network_act_us_per_step"] + figures["network_update_us_per_step"]
    figures["env_plus_network_steps_per_s"] = 1e6 / (1e6 / figures["raw_env_steps_per_s"] + net_us)
    with tempfile.TemporaryDirectory() as cache:
        teacher = {"llm_backend": args.teacher, "llm_cache": cache}
        # Phase I for the whole run: every step asks the teacher and trains with eq. 1.
        phase1 = resolve_config(**{**cfg.to_dict(), "method": "ihac", "pretrain_fraction": 0.999, **teacher})
        figures["ihac_phase1_steps_per_s"] = ihac_ppo(phase1, args.steps)
        l4t = resolve_config(**{**cfg.to_dict(), "method": "llm4teach", **teacher})
        figures["llm4teach_steps_per_s"] = ihac_ppo(l4t, args.steps)
    for name in ("ihac_phase1", "llm4teach"):
        figures[f"{name}_teacher_us_per_step"] = 1e6 * (1 / figures[f"{name}_steps_per_s"]
                                                         - 1 / figures["ihac_ppo_steps_per_s"])
    if not args.skip_sb3:
        figures["sb3_ppo_steps_per_s"] = sb3_ppo(task, cfg, args.steps, args.sb3_n_steps)
        figures["ihac_over_sb3"] = figures["ihac_ppo_steps_per_s"] / figures["sb3_ppo_steps_per_s"]
    figures["ihac_over_raw_env"] = figures["ihac_ppo_steps_per_s"] / figures["raw_env_steps_per_s"]

    print(f"{task.name}, {args.num_envs} envs, encoder {cfg.encoder}, {args.steps:,} steps each")
    raw = figures["raw_env_steps_per_s"]
    sb3 = figures.get("sb3_ppo_steps_per_s")

    def row(label: str, value: float, extra: str = "") -> None:
        ratios = f"{value / raw:5.2f}x raw env" + (f", {value / sb3:5.2f}x SB3" if sb3 else "")
        print(f"  {label:<34} {value:>9,.0f} steps/s   {ratios}{extra}")

    print(f"  {'raw env (random actions)':<34} {raw:>9,.0f} steps/s")
    row("env + network timed alone", figures["env_plus_network_steps_per_s"],
        f"   network {figures['network_act_us_per_step']:,.0f} us/step acting"
        f" + {figures['network_update_us_per_step']:,.0f} updating")
    row("ihac PPO training", figures["ihac_ppo_steps_per_s"], "   (goals: >= 0.5x raw env, >= 1.3x SB3)")
    for name, label in (("ihac_phase1", f"IHAC phase I ({args.teacher} teacher)"),
                        ("llm4teach", f"LLM4Teach ({args.teacher} teacher)")):
        row(label, figures[f"{name}_steps_per_s"],
            f"   teacher overhead {figures[f'{name}_teacher_us_per_step']:,.0f} us/step")
    if sb3:
        row("SB3 PPO training", sb3)
    if args.json:
        from importlib import metadata

        figures["versions"] = rundir.versions()
        if not args.skip_sb3:
            figures["versions"]["stable-baselines3"] = metadata.version("stable-baselines3")
        figures["git"] = rundir.git_commit()
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    import _entry

    _entry.run(main)
