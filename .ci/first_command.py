"""Run the README's first command the way a new user does, in a given fresh virtual env.

Reads the first ```bash block of README.md, runs its install steps with the venv's pip, then
its ``ihac train`` with a shorter ``--iterations``, an empty prompt cache and a scratch runs
directory, and checks that the run finished with the embedded model really answering
(requests sent > 0) and that its closing lines report the final test and the tokens.
Standard library only: it runs before anything is installed.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path


def first_command(readme: Path) -> str:
    match = re.search(r"```bash\n(.+?)\n", readme.read_text())
    if not match:
        sys.exit("README.md has no ```bash block")
    return match.group(1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--venv", type=Path, required=True)
    ap.add_argument("--scratch", type=Path, required=True)
    ap.add_argument("--iterations", type=int, default=6)
    args = ap.parse_args()
    command = first_command(Path("README.md"))
    print(f"README's first command: {command}", flush=True)
    bin_dir = args.venv / "bin"
    train = None
    for step in command.split(" && "):
        words = shlex.split(step)
        if words[:2] == ["pip", "install"]:
            subprocess.run([str(bin_dir / "python"), "-m", "pip", "install", "--quiet", *words[2:]], check=True)
        elif words[:2] == ["ihac", "train"]:
            train = words
        else:
            sys.exit(f"unexpected step in the README's first command: {step!r}")
    if train is None:
        sys.exit("the README's first command runs no 'ihac train'")
    if "--iterations" in train:
        train[train.index("--iterations") + 1] = str(args.iterations)
    runs, cache = args.scratch / "runs", args.scratch / "empty-cache"
    train = [str(bin_dir / "ihac"), *train[1:], "--runs-dir", str(runs), "--llm-cache", str(cache), "--quiet",
             "--set", "final_eval_episodes=20"]
    print("running:", " ".join(train), flush=True)
    done = subprocess.run(train, capture_output=True, text=True)
    sys.stdout.write(done.stdout)
    sys.stderr.write(done.stderr)
    if done.returncode != 0:
        sys.exit(f"the README's main job failed with exit code {done.returncode}")
    results = list(runs.glob("*/result.json"))
    if len(results) != 1:
        sys.exit(f"expected one finished run under {runs}, found {len(results)}")
    result = json.loads(results[0].read_text())
    if not result.get("final_test") or result.get("llm", {}).get("requests", 0) <= 0:
        sys.exit("the main job finished without a final test or without asking the embedded model")
    for needed in ("final test", "tokens billed", "next: ihac eval"):
        if needed not in done.stdout:
            sys.exit(f"the main job's closing lines lack {needed!r}")
    print(f"first command OK: {result['llm']['requests']} requests sent to {result['teacher']}", flush=True)


if __name__ == "__main__":
    main()
