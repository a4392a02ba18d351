"""What a regular (non-editable) install gets: the wheel holds every module and every prompt
template (prompts/ at the top of the repository ships as the package ``ihac_cli.prompts``), and
the templates load from the installed package, away from the checkout."""

from __future__ import annotations

import importlib.resources
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from setuptools import find_namespace_packages

from ihac_cli.envs import all_tasks
from ihac_cli.llm import prompts

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
TEMPLATES = sorted(p.name for p in (ROOT / "prompts").glob("*.toml"))


def test_the_package_list_is_every_folder_of_ihac_cli_plus_the_prompts():
    # pyproject.toml lists the packages (a search of ihac_cli/ cannot find the remapped
    # prompts/); a subpackage missing from the list would be missing from every wheel.
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert tool["package-dir"] == {"ihac_cli.prompts": "prompts"}
    assert "*.toml" in tool["package-data"]["ihac_cli.prompts"]
    on_disk = find_namespace_packages(where=str(ROOT), include=["ihac_cli", "ihac_cli.*"],
                                      exclude=["*.__pycache__", "*.__pycache__.*"])
    listed, expected = set(tool["packages"]), {*on_disk, "ihac_cli.prompts"}
    assert not expected - listed, f"add to [tool.setuptools] packages in pyproject.toml: {sorted(expected - listed)}"
    assert not listed - expected, f"listed in pyproject.toml but not on disk: {sorted(listed - expected)}"


def test_the_templates_are_package_data_of_the_installed_package(monkeypatch):
    monkeypatch.delenv("IHAC_PROMPTS_DIR", raising=False)
    installed = importlib.resources.files("ihac_cli.prompts")
    assert TEMPLATES and sorted(p.name for p in installed.iterdir() if p.name.endswith(".toml")) == TEMPLATES
    assert {f"{t.name}.toml" for t in all_tasks()} <= set(TEMPLATES)
    if not os.environ.get("IHAC_PROMPTS_DIR"):  # the module read it at import time
        assert str(prompts.PROMPTS_DIR) == str(installed)
    for task in all_tasks():
        assert prompts.load_template(task.name, installed).title


def test_a_wheel_ships_the_templates_and_loads_them_away_from_the_checkout(tmp_path):
    # Build from a copy (setuptools writes build/ and *.egg-info next to the sources).
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("ihac_cli", "prompts"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = {k: v for k, v in os.environ.items() if k not in ("IHAC_PROMPTS_DIR", "PYTHONPATH")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
                    "-w", str(tmp_path / "dist"), str(src)], check=True, env=env, cwd=tmp_path)
    (wheel,) = (tmp_path / "dist").glob("ihac_cli-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        zf.extractall(tmp_path / "site")
    assert {f"ihac_cli/prompts/{t}" for t in TEMPLATES} <= names
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "ihac_cli").rglob("*.py") if "__pycache__" not in p.parts}
    assert modules <= names, f"modules missing from the wheel: {sorted(modules - names)}"
    assert not any(n.startswith("prompts/") for n in names), "prompts/ must ship inside ihac_cli"

    # The unpacked wheel as the only copy of ihac_cli, run from an empty folder: the
    # templates come from the installed package, not from a path into the repository.
    site, elsewhere = tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = (
        "import json, ihac_cli\n"
        "from ihac_cli.envs import all_tasks\n"
        "from ihac_cli.llm import prompts\n"
        "print(json.dumps({'package': ihac_cli.__file__, 'prompts': str(prompts.PROMPTS_DIR),\n"
        "                  'titles': {t.name: prompts.load_template(t.name).title for t in all_tasks()}}))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=elsewhere,
                          env={**env, "PYTHONPATH": str(site)})
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert Path(seen["package"]).is_relative_to(site)
    assert Path(seen["prompts"]) == site / "ihac_cli" / "prompts"
    assert set(seen["titles"]) == {t.name for t in all_tasks()} and all(seen["titles"].values())


@pytest.mark.parametrize("directory", ["str", "path"])
def test_a_folder_given_as_a_string_or_a_path_still_works(tmp_path, directory):
    shutil.copy2(ROOT / "prompts" / "SimpleDoorKey.toml", tmp_path / "SimpleDoorKey.toml")
    folder = str(tmp_path) if directory == "str" else tmp_path
    assert prompts.load_template("SimpleDoorKey", folder).title
