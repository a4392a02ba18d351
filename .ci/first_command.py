"""Run the README's first command the way a new user does, in a given fresh virtual env.

Reads the first ```bash block of README.md, runs its install steps with the venv's pip, then
its ``ihac train`` with a shorter ``--iterations``, an empty prompt cache and a scratch runs
directory, and checks that the run finished with the embedded model really answering
(requests sent > 0) and that its closing lines report the final test and the tokens.

With ``--wheel`` the package goes in as a regular install instead, as ``pip install ./main``,
a wheel or ``pip install git+...`` put it: a wheel is built from a copy of the checkout's
files (git's tracked and untracked, not ignored), replaces the README's ``pip install -e .``
(an ihac-cli already in the venv is uninstalled first, so the venv's other packages are
reused), and the job runs from an empty folder outside the checkout with nothing pointing
back into it; the package and its prompt templates must come from the venv.
Standard library only: it runs before anything is installed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path


def first_command(readme: Path) -> str:
    match = re.search(r"```bash\n(.+?)\n", readme.read_text())
    if not match:
        sys.exit("README.md has no ```bash block")
    return match.group(1)


#: Left out of the copy when the checkout is no git repository (an export), after .gitignore:
#: at its top, and anywhere.
NOT_SOURCES_TOP = {".git", "build", "dist", ".venv", "runs", "reports", ".pytest_cache", ".ruff_cache"}
NOT_SOURCES = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")


def checkout_files(checkout: Path) -> list[Path]:
    """The files a build of the checkout sees: git's tracked and untracked, not ignored."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                                cwd=checkout, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return []
    return [Path(name) for name in listed.decode().split("\0") if name and (checkout / name).is_file()]


def build_wheel(python: Path, checkout: Path, scratch: Path) -> Path:
    """A wheel of the checkout, built from a copy (setuptools leaves build/ next to its sources)."""
    src, dist = scratch / "wheel-src", scratch / "dist"
    files = checkout_files(checkout)
    for name in files:
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(checkout / name, src / name)
    if not files:
        def ignore(folder: str, names: list[str]) -> set[str]:
            top = NOT_SOURCES_TOP if Path(folder).resolve() == checkout else set()
            return set(NOT_SOURCES(folder, names)) | (top & set(names))
        shutil.copytree(checkout, src, ignore=ignore)
    subprocess.run([str(python), "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(dist), str(src)],
                   check=True)
    wheels = list(dist.glob("ihac_cli-*.whl"))
    if len(wheels) != 1:
        sys.exit(f"expected one ihac_cli wheel in {dist}, found {len(wheels)}")
    print(f"built {wheels[0].name}", flush=True)
    return wheels[0]


def check_installed_from_venv(python: Path, venv: Path, cwd: Path, env: dict) -> None:
    """ihac_cli and its prompt templates load from the venv's own copy, not from the checkout."""
    probe = ("import json, importlib.resources as r, ihac_cli\n"
             "print(json.dumps([ihac_cli.__file__, str(r.files('ihac_cli.prompts'))]))")
    done = subprocess.run([str(python), "-c", probe], cwd=cwd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"the installed package does not import: {done.stderr[-2000:]}")
    for where in json.loads(done.stdout.strip().splitlines()[-1]):
        if not Path(where).resolve().is_relative_to(venv):
            sys.exit(f"the regular install loads {where} from outside its venv {venv}")
    print(f"installed from the wheel: {done.stdout.strip().splitlines()[-1]}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--venv", type=Path, required=True)
    ap.add_argument("--scratch", type=Path, required=True)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--wheel", action="store_true",
                    help="install a wheel of the checkout in place of `pip install -e .`, run from outside it")
    args = ap.parse_args()
    args.venv, args.scratch = args.venv.resolve(), args.scratch.resolve()
    checkout = Path.cwd().resolve()
    command = first_command(Path("README.md"))
    print(f"README's first command: {command}", flush=True)
    bin_dir = args.venv / "bin"
    python = bin_dir / "python"
    train, wheel = None, None
    for step in command.split(" && "):
        words = shlex.split(step)
        if words[:2] == ["pip", "install"]:
            targets = words[2:]
            if args.wheel and "." in targets:
                wheel = build_wheel(python, checkout, args.scratch)
                subprocess.run([str(python), "-m", "pip", "uninstall", "--quiet", "--yes", "ihac-cli"], check=True)
                targets = [str(wheel) if t == "." else t for t in targets if t not in ("-e", "--editable")]
            subprocess.run([str(python), "-m", "pip", "install", "--quiet", *targets], check=True)
        elif words[:2] == ["ihac", "train"]:
            train = words
        else:
            sys.exit(f"unexpected step in the README's first command: {step!r}")
    if train is None:
        sys.exit("the README's first command runs no 'ihac train'")
    if args.wheel and wheel is None:
        sys.exit("--wheel: the README's first command installs no '.' to replace by the wheel")
    if "--iterations" in train:
        train[train.index("--iterations") + 1] = str(args.iterations)
    runs, cache = args.scratch / "runs", args.scratch / "empty-cache"
    train = [str(bin_dir / "ihac"), *train[1:], "--runs-dir", str(runs), "--llm-cache", str(cache), "--quiet",
             "--set", "final_eval_episodes=20"]
    cwd, env = checkout, None
    if args.wheel:
        cwd, env = args.scratch / "elsewhere", {k: v for k, v in os.environ.items()
                                               if k not in ("PYTHONPATH", "IHAC_PROMPTS_DIR")}
        cwd.mkdir(parents=True, exist_ok=True)
        check_installed_from_venv(python, args.venv, cwd, env)
    print(f"running in {cwd}:", " ".join(train), flush=True)
    done = subprocess.run(train, capture_output=True, text=True, cwd=cwd, env=env)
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
