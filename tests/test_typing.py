"""The package is typed (issue 19, item 5): py.typed ships with it and mypy finds no error in it; and the faults
that mypy's check brought to light."""

from __future__ import annotations

import importlib.resources
import importlib.util
from pathlib import Path

import pytest

from mecc_nlp import ScenarioError
from mecc_nlp.cli import EXIT_INPUT, main
from mecc_nlp.model.scenario import load

ROOT = Path(__file__).resolve().parents[1]

KINDS: list[tuple[str, list[str]]] = [
    (
        "a scenario file that Python cannot import (a path not ending in .py)",
        [
            "test_typing::test_a_scenario_file_python_cannot_import_is_refused_by_name",
            "test_typing::test_the_cli_refuses_a_scenario_file_python_cannot_import_with_exit_2",
        ],
    ),
]


def test_py_typed_ships_with_the_package():
    marker = importlib.resources.files("mecc_nlp") / "py.typed"
    assert marker.is_file(), "mecc_nlp/py.typed (the PEP 561 marker) is missing"
    data = (ROOT / "pyproject.toml").read_text()
    assert '"py.typed"' in data.split("[tool.setuptools.package-data]")[1].split("\n[")[0], (
        "py.typed is not package data of mecc_nlp in pyproject.toml"
    )


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed (pip install -e '.[dev]')")
def test_mypy_finds_no_error_in_the_package(monkeypatch):
    from mypy import api

    monkeypatch.chdir(ROOT)  # the configuration, pyproject.toml's [tool.mypy], names the package
    out, err, status = api.run(["--config-file", str(ROOT / "pyproject.toml"), "--no-incremental"])
    assert status == 0, f"mypy reports errors:\n{out}{err}"
    assert "Success: no issues found" in out, out


# a scenario file importlib has no loader for (spec_from_file_location gives None): it raised AttributeError
# ('NoneType' object has no attribute 'loader'), an internal error, before mypy's check named the None
def test_a_scenario_file_python_cannot_import_is_refused_by_name(tmp_path):
    path = tmp_path / "my_scenario.txt"
    path.write_text("def problem(**options):\n    raise AssertionError('not to be run')\n")
    with pytest.raises(ScenarioError, match=r"my_scenario\.txt.* is not a Python module; give a scenario's \.py"):
        load(str(path))


def test_the_cli_refuses_a_scenario_file_python_cannot_import_with_exit_2(tmp_path, capsys):
    path = tmp_path / "my_scenario.txt"
    path.write_text("def problem(**options):\n    raise AssertionError('not to be run')\n")
    code = main(["design", str(path)])
    err = capsys.readouterr().err
    assert code == EXIT_INPUT, err
    assert err.startswith("mecc-nlp: error: ") and "is not a Python module" in err and "internal" not in err, err
