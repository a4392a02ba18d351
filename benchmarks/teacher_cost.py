"""The teacher's per-step cost alone (issue 11: Trans, options, ActionNet plans, cache lookup),
for one or more checkouts of ihac side by side.

A phase-I-like stream of observations is recorded once (8 envs; each step takes the expert's
action with probability 0.5, else a random one: the student of early phase I), then every
checkout's ``Teacher.batch`` is timed on that same stream, each in a fresh process, the
checkouts alternating ``--rounds`` times. Times are CPU seconds of the timing process
(``time.process_time``), so other work on the machine matters less than for wall-clock
figures; the best round is reported. The teacher answers from the embedded model's shipped
answer set (score mode: the ActionNet plans for every option the model gives weight), or is
the expert (``--teacher oracle``).

    python benchmarks/teacher_cost.py --code . --code /path/to/older/checkout [--env TwoDoorKey]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TEACHERS = {"answers": "answers:smollm2-135m", "oracle": "oracle"}


def record(env: str, steps: int, num_envs: int, out: Path) -> None:
    """The observation stream: expert actions half of the time, random ones otherwise."""
    import numpy as np

    from ihac_cli.envs import get_task

    task = get_task(env)
    rng = np.random.default_rng(0)
    envs = [task.make_env() for _ in range(num_envs)]
    obs = [e.reset(seed=i)[0] for i, e in enumerate(envs)]
    stream = []
    for _ in range(steps // num_envs):
        stream.append(np.stack(obs))
        for i, e in enumerate(envs):
            if rng.random() < 0.5:
                action = int(np.argmax(task.action_net(task.expert(obs[i]), obs[i])))
            else:
                action = int(rng.integers(task.n_actions))
            obs[i], _, term, trunc, _ = e.step(action)
            if term or trunc:
                obs[i] = e.reset(seed=int(rng.integers(1 << 30)))[0]
    np.save(out, np.stack(stream))  # plain arrays: the worker loads data, never pickled objects


def time_teacher(stream_file: Path, env: str, backend: str) -> dict[str, float]:
    """CPU seconds of a fresh teacher over the whole stream (run inside the checkout)."""
    import numpy as np

    from ihac_cli.algos.teacher import Teacher
    from ihac_cli.envs import get_task
    from ihac_cli.llm.gateway import LLMSettings

    try:
        from ihac_cli.llm.sources import make_source
    except ImportError:  # a checkout before the oracle left the gateway
        from ihac_cli.llm.gateway import Gateway as make_source

    stream = np.load(stream_file, allow_pickle=False)
    task = get_task(env)
    with tempfile.TemporaryDirectory() as cache:
        fields = {f.name for f in dataclasses.fields(LLMSettings)}  # older checkouts lack on_miss
        extra = {"on_miss": "uniform"} if "on_miss" in fields else {}
        settings = LLMSettings(backend=backend, cache_dir=cache, **extra).validate()
        teacher = Teacher(task, make_source(settings), prompt_task="ihac")
        teacher.batch(stream[0])  # imports, compilation, the answer set's loading
        start = time.process_time()
        for obs in stream[1:]:
            teacher.batch(obs)
        seconds = time.process_time() - start
    n = sum(len(obs) for obs in stream[1:])
    return {"observations": n, "us_per_observation": 1e6 * seconds / n}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--code", action="append", help="a checkout of ihac to time (repeatable; default: .)")
    parser.add_argument("--env", default="SimpleDoorKey")
    parser.add_argument("--steps", type=int, default=16000, help="observations in the stream")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--teacher", default="answers", choices=tuple(TEACHERS))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--worker", nargs=3, metavar=("STREAM", "ENV", "BACKEND"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(time_teacher(Path(args.worker[0]), args.worker[1], args.worker[2])))
        return
    codes = [str(Path(c).resolve()) for c in (args.code or ["."])]
    with tempfile.TemporaryDirectory() as tmp:
        stream = Path(tmp) / "stream.npy"
        record(args.env, args.steps, args.num_envs, stream)
        best: dict[str, float] = {}
        for _ in range(args.rounds):
            for code in codes:
                env = {**os.environ, "PYTHONPATH": code, "OMP_NUM_THREADS": "1"}
                out = subprocess.run([sys.executable, __file__, "--worker", str(stream), args.env, TEACHERS[args.teacher]],
                                     env=env, capture_output=True, text=True, check=True, cwd=code)
                figure = json.loads(out.stdout.strip().splitlines()[-1])["us_per_observation"]
                best[code] = min(best.get(code, float("inf")), figure)
    print(f"{args.env}, teacher {args.teacher}, {args.steps:,} observations, best of {args.rounds} rounds (CPU time)")
    first = best[codes[0]]
    for code in codes:
        print(f"  {code:<40} {best[code]:8.1f} us per observation   {best[code] / first:5.2f}x the first")
    if args.json:
        args.json.write_text(json.dumps({"env": args.env, "teacher": args.teacher, "steps": args.steps,
                                         "rounds": args.rounds, "us_per_observation": best}, indent=1))


if __name__ == "__main__":
    import _entry

    _entry.run(main)
