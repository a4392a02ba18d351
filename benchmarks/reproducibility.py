"""Which CPU settings make a rerun reproduce a committed record, and what they cost.

    python benchmarks/reproducibility.py [RECORD] [--until 160] [--out results/benchmarks/reproducibility]

Reruns the record's exact config (its config.json) from scratch under each setting of torch's
CPU kernels (``ATEN_CPU_CAPABILITY``) and MKL's conditional numerical reproducibility
(``MKL_CBWR``), one after the other on this machine, stops each once its evaluation at
iteration ``--until`` is written, and prints each setting's eval rows beside the record's and
its training speed. Floats depend on the kernels a CPU runs: a setting that gives the same rows
on two kinds of CPU makes their reruns bit-identical.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_RECORD = "results/minigrid-oracle-5000/table1-oracle/env=SimpleDoorKey-method=ihac-seed=0"
SETTINGS = {
    "as installed": {},
    "avx2 kernels": {"ATEN_CPU_CAPABILITY": "avx2"},
    "MKL_CBWR=COMPATIBLE": {"MKL_CBWR": "COMPATIBLE"},
    "default kernels": {"ATEN_CPU_CAPABILITY": "default"},
    "default kernels + MKL_CBWR=COMPATIBLE": {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "COMPATIBLE"},
}
CHILD = """
import json, sys
from pathlib import Path
from ihac_cli import rundir
from ihac_cli.config import TrainConfig, with_added_fields
from ihac_cli.trainer import train
cfg = TrainConfig.from_dict(with_added_fields(json.loads(Path(sys.argv[1]).read_text())["config"])).validate()
cfg.llm_cache = ""
run = rundir.create_run_dir(Path(sys.argv[2]), "rerun", cfg)
train(cfg, run, progress=False)
"""
COLUMNS = ("iteration", "env_steps", "episodes", "avg_steps", "success_rate")


def rerun(record: Path, until: int, env: dict[str, str]) -> tuple[list[dict[str, str]], float, str]:
    with tempfile.TemporaryDirectory() as tmp:
        child_env = {**os.environ, **env}
        probe = subprocess.run([sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
                               env=child_env, capture_output=True, text=True).stdout.strip()
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-c", CHILD, str(record / "config.json"), tmp], env=child_env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        path = Path(tmp) / "rerun" / "eval.csv"
        rows: list[dict[str, str]] = []
        while proc.poll() is None:
            time.sleep(0.5)
            if path.exists():
                with path.open() as fh:
                    rows = list(csv.DictReader(fh))
                if rows and int(rows[-1]["iteration"]) >= until:
                    break
        elapsed = time.perf_counter() - start
        proc.kill()
        proc.wait()
        if not rows or int(rows[-1]["iteration"]) < until:
            sys.exit(f"the rerun ended before iteration {until}: {proc.stderr.read().decode()[-500:]}")
        return [{k: r[k] for k in COLUMNS} for r in rows if int(r["iteration"]) <= until], elapsed, probe


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("record", nargs="?", default=DEFAULT_RECORD)
    parser.add_argument("--until", type=int, default=160)
    parser.add_argument("--repeats", type=int, default=1, help="reruns per setting, interleaved; the time is their minimum")
    parser.add_argument("--out", default="")
    args = parser.parse_args()
    record = Path(args.record)
    with (record / "eval.csv").open() as fh:
        recorded = [{k: r[k] for k in COLUMNS} for r in csv.DictReader(fh) if int(r["iteration"]) <= args.until]
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), "unknown")
    out = {"record": str(record), "until": args.until, "cpu": cpu, "recorded": recorded, "settings": {}}
    print(f"{cpu}; record {record} (its rows up to iteration {args.until})")
    runs: dict[str, list] = {name: [] for name in SETTINGS}
    for _ in range(args.repeats):  # interleaved, so a busy spell slows every setting alike
        for name, env in SETTINGS.items():
            runs[name].append(rerun(record, args.until, env))
    for name, env in SETTINGS.items():
        rows, _, capability = runs[name][0]
        seconds = [t for _, t, _ in runs[name]]
        same = all(r == rows for r, _, _ in runs[name])
        first_diff = next((r["iteration"] for r, x in zip(rows, recorded) if r != x), None)
        out["settings"][name] = {"env": env, "cpu_capability": capability, "rows": rows, "seconds": seconds,
                                 "repeats_agree": same, "equals_record": first_diff is None,
                                 "first_differing_eval": first_diff}
        last = rows[-1]
        print(f"  {name:40s} kernels {capability:8s} {min(seconds):6.1f} s (min of {len(seconds)}) to iteration "
              f"{args.until}; {'equals the record' if first_diff is None else f'differs from evaluation {first_diff}'}"
              f"; row {last['iteration']}: {','.join(last.values())}")
    print(f"  {'the record':40s} row {recorded[-1]['iteration']}: {','.join(recorded[-1].values())}")
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "reproducibility.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    import _entry

    _entry.run(main)
