"""The faults that a static type check (mypy, issue 19 item 5) of the package brought to light."""

from __future__ import annotations

import pytest

from mecc_nlp import ScenarioError
from mecc_nlp.cli import EXIT_INPUT, main
from mecc_nlp.model.scenario import load

KINDS: list[tuple[str, list[str]]] = [
    (
        "a scenario file that Python cannot import (a path not ending in .py)",
        [
            "test_typing::test_a_scenario_file_python_cannot_import_is_refused_by_name",
            "test_typing::test_the_cli_refuses_a_scenario_file_python_cannot_import_with_exit_2",
        ],
    ),
]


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
