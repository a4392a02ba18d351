"""The package's layers hold: ``lint-imports`` (import-linter, in the test extra) checks the
contracts in pyproject.toml's ``[tool.importlinter]`` (docs/architecture.md's layers, bottom
up: errors, envs/, llm/, algos/, methods/, the run, the records and studies, cli)."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _lint_imports() -> str:
    beside = Path(sys.executable).with_name("lint-imports")
    found = str(beside) if beside.exists() else shutil.which("lint-imports")
    assert found, "lint-imports is missing: pip install -e '.[test]' (it brings import-linter)"
    return found


def test_the_import_contracts_are_kept():
    proc = subprocess.run([_lint_imports(), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout
