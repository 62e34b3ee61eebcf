"""What the wheel holds, read from pyproject.toml: every folder of code is a package it finds and
every data file beside the code (schedules, parameter sets, the validated region, objectives: all
read at run time through ``Path(__file__)``) is declared as package data. ``.ci/run`` builds the
wheel itself, installs it without -e and flies it from outside the tree."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SETUPTOOLS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
TOP = ("autopilot", "sim_bridge", "tools")


def _files() -> list[Path]:
    return sorted(p for top in TOP for p in (ROOT / top).rglob("*")
                  if p.is_file() and "__pycache__" not in p.relative_to(ROOT).parts)


def test_every_folder_of_code_is_a_package_of_the_wheel():
    include = SETUPTOOLS["packages"]["find"]["include"]
    folders = {p.parent.relative_to(ROOT).as_posix().replace("/", ".") for p in _files() if p.suffix == ".py"}
    assert {"autopilot.core", "autopilot.gcs", "tools.logs"} <= folders
    assert sorted(f for f in folders if not any(fnmatch.fnmatchcase(f, pat) for pat in include)) == []
    assert sorted(f for f in folders if not (ROOT / f.replace(".", "/") / "__init__.py").exists()) == []


def test_every_data_file_beside_the_code_is_package_data():
    declared = {path for package, patterns in SETUPTOOLS["package-data"].items() for pattern in patterns
                for path in (ROOT / package.replace(".", "/")).glob(pattern)}
    data = [p for p in _files() if p.suffix != ".py"]
    assert {ROOT / "autopilot/schedules/T38.json", ROOT / "tools/objectives/default.json"} <= set(data)
    assert [p.relative_to(ROOT).as_posix() for p in data if p not in declared] == []


def test_every_folder_of_tests_is_on_pytests_path():
    """Tests mirror the code's folders and import shared rigs by name: a new folder must join the list."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["pythonpath"])
    folders = {p.parent.relative_to(ROOT).as_posix() for p in (ROOT / "tests").rglob("test_*.py")}
    assert folders <= listed and "tests" in listed
