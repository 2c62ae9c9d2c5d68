"""The JSON output as data: its JSON Schemas (mecc_nlp/schemas/, mecc_nlp.report.schema) and schema_version.

Every design or check the command line prints with --json, whatever its outcome (verified, not
stabilizing, a solver failure, a forced gain, a failed post-check, with margins, a sensitivity bound
or a certificate), every sweep record and every convergence row validates against its schema; and
the schemas are precise enough that a drifted object (a key missing, renamed or added, a type or a
status word changed, a null without its note) fails, naming where.
"""

from __future__ import annotations

import copy
import json
from importlib import resources
from pathlib import Path

import pytest

from mecc_nlp import OptionError
from mecc_nlp.cli import EXIT_FAILED, EXIT_NOT_STABILIZING, EXIT_OK, EXIT_SOLVER, main
from mecc_nlp.methods.base import REGISTRY
from mecc_nlp.report.schema import BASELINE_METHODS, SCHEMA_VERSION, SchemaError, schema, validate
from mecc_nlp.report.schema import KINDS as SCHEMA_KINDS
from mecc_nlp.result import STATUSES

from .helpers import cli_json, strict_json_loads, valid

ROOT = Path(__file__).resolve().parents[1]

#: Kinds of bad input this module covers (tests/test_bad_inputs.py's catalogue).
KINDS: list[tuple[str, list[str]]] = [
    (
        "a JSON object that does not match its schema (a key missing or unknown, a wrong type, a status word not "
        "in the vocabulary, a null without its note, a method that is neither registered nor a baseline)",
        [
            "test_schema::test_a_drifted_result_fails_naming_the_path",
            "test_schema::test_a_drifted_sweep_record_or_convergence_row_fails_naming_the_path",
        ],
    ),
    ("an unknown JSON kind asked of the schema helpers", ["test_schema::test_an_unknown_kind_is_refused_with_a_hint"]),
]


# ------------------------------------------------------------------ the schemas themselves


def test_the_schemas_are_draft_2020_12_package_data_and_carry_the_version():
    from jsonschema import Draft202012Validator

    for kind in SCHEMA_KINDS:
        path = resources.files("mecc_nlp").joinpath("schemas", f"{kind}.schema.json")
        stored = json.loads(path.read_text(encoding="utf-8"))  # found where the package is installed
        assert stored == schema(kind)
        assert stored["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        Draft202012Validator.check_schema(stored)
        assert stored["$defs"]["schema_version"] == {
            "const": SCHEMA_VERSION,
            "description": stored["$defs"]["schema_version"]["description"],
        }
    # installed with the package (pyproject's package data) and checked by the dev extra
    text = (ROOT / "pyproject.toml").read_text()
    assert '"mecc_nlp" = ["schemas/*.schema.json"' in text  # (py.typed follows: tests/test_typing.py)
    dev = next(line for line in text.splitlines() if line.startswith("dev = "))
    assert "jsonschema" in dev
    assert sorted(p.name for p in (ROOT / "mecc_nlp" / "schemas").iterdir()) == sorted(
        f"{k}.schema.json" for k in SCHEMA_KINDS
    )


def test_the_enums_are_the_package_vocabulary():
    """A status word added to mecc_nlp.result.STATUSES, or a built-in method, without the schema: caught here."""
    res = schema("result")
    assert res["$defs"]["status"]["enum"] == list(STATUSES)
    assert schema("sweep")["properties"]["status"]["enum"] == [*STATUSES, "error"]
    assert res["$defs"]["objective"]["properties"]["kind"]["enum"] == ["mean", "max", "blend"]
    assert {"nlp", "reduced", "gradient"} <= set(REGISTRY) and set(BASELINE_METHODS) == {"lqr", "given", "forced"}
    # the top level is closed: every key Result.to_dict and the command line write is listed
    assert res["additionalProperties"] is False
    assert set(res["required"]) | {"warnings", "certificate"} <= set(res["properties"])


def test_schema_returns_a_copy():
    s = schema("result")
    s["properties"].clear()
    assert schema("result")["properties"]


def test_an_unknown_kind_is_refused_with_a_hint():
    with pytest.raises(OptionError, match=r"unknown JSON kind 'results' \(did you mean 'result'\?\); choose one of"):
        schema("results")
    with pytest.raises(OptionError, match="unknown JSON kind 'swep'"):
        validate({}, "swep")


def test_validating_without_jsonschema_says_what_to_install(monkeypatch):
    import sys

    import mecc_nlp.report.schema as sch

    monkeypatch.setitem(sys.modules, "jsonschema", None)
    monkeypatch.setattr(sch, "_validator", sch._validator.__wrapped__)  # not the cached validator
    with pytest.raises(OptionError, match=r"needs the jsonschema package: pip install jsonschema"):
        validate({}, "result")
    assert schema("result")["title"]  # the schema itself needs nothing


# ------------------------------------------------------------------ every outcome of the command line validates


def _run(capsys, argv, code):
    got = main([*argv, "--json", "-q"])
    out = capsys.readouterr().out
    assert got == code, out[-2000:]
    return cli_json(out)  # strict JSON, validated against the result schema, counted


RPV4 = ["design", "rpv_lateral", "--points", "4"]

#: (name, argv, exit code, what the JSON must show: a function of it): a representative set of outcomes.
CASES = [
    ("full_state", ["design", "rpv_lateral"], EXIT_OK, lambda d: d["success"] and d["problem"]["n_points"] == 25),
    ("feedback_p", [*RPV4, "--feedback", "p"], EXIT_OK, lambda d: d["problem"]["mask"] == [[0, 1, 0, 0, 0]]),
    (
        "margins",
        [*RPV4, "--check-margins", "6dB,45deg", "--grid", "21"],
        EXIT_OK,
        lambda d: d["postcheck"]["margins"]["gain_lower_db"] > 6 and d["postcheck"]["spec"]["gain_margin_db"] == 6,
    ),
    ("certify", [*RPV4, "--certify"], EXIT_OK, lambda d: d["certificate"]["certified"]),
    (
        "sensitivity",
        [*RPV4, "--max-sensitivity", "2", "--feedback", "p,phi,delta_a"],
        EXIT_OK,
        lambda d: d["checks"]["sensitivity"]["met"] and d["start"]["history"],
    ),
    ("order_1", [*RPV4, "--feedback", "p,r", "--order", "1"], EXIT_OK, lambda d: len(d["compensator"]["Ac"]) == 1),
    (
        "schedule",
        ["design", "rpv_lateral", "--points", "9", "--schedule", "airspeed", "--degree", "1"],
        EXIT_OK,
        lambda d: d["schedule"]["variables"] == ["airspeed"] and "constant_design" in d["schedule"],
    ),
    ("discrete", [*RPV4, "--set", "dt=0.05"], EXIT_OK, lambda d: d["problem"]["dt"] == 0.05),
    ("compleib_NN2", ["design", "compleib", "--set", "model=NN2"], EXIT_OK, lambda d: d["postcheck"]["where"]),
    ("compleib_AC5_discrete", ["design", "compleib", "--set", "model=AC5"], EXIT_OK, lambda d: d["problem"]["dt"]),
    (
        "compleib_HE1_two_inputs",
        ["design", "compleib", "--set", "model=HE1", "--check-margins", "disk=0.5"],
        EXIT_OK,
        lambda d: d["postcheck"]["margins"]["inputs"] == 2,
    ),
    ("forced_gain", ["design", "compleib", "--set", "model=EB1"], EXIT_OK, lambda d: d["method"] == "forced"),
    (
        "not_stabilizing",
        [*RPV4, "--feedback", "r"],
        EXIT_NOT_STABILIZING,
        lambda d: d["gain"] is None and d["best_gain"] and d["cost"] is None and d["start"]["tried"]["candidates"],
    ),
    (
        "check_lqr",
        ["check", "rpv_lateral", "--gain", "lqr"],
        EXIT_FAILED,
        lambda d: d["method"] == "lqr" and d["non_finite"] == {"checks.gradient_norm": "inf"} and d["cost_note"],
    ),
    (
        "check_given_margins_certificate",
        [
            "check",
            "rpv_lateral",
            "--points",
            "4",
            "--gain",
            "lqr",
            "--check-margins",
            "6dB",
            "--grid",
            "21",
            "--certify",
        ],
        EXIT_FAILED,
        lambda d: not d["certificate"]["certified"] and d["certificate"]["unstable_cells"],
    ),
    (
        "postcheck_failed_refined",
        [*RPV4, "--feedback", "v,p,r", "--check-damping", "0.3", "--refine", "--max-rounds", "2"],
        EXIT_FAILED,
        lambda d: d["status"] == "postcheck_failed" and len(d["refinement"]) == 2,
    ),
    (
        "iteration_limit",
        [*RPV4, "--method", "nlp", "--ipopt", "max_iter=2"],
        EXIT_SOLVER,
        lambda d: d["status"] == "iteration_limit" and not d["success"],
    ),
    ("gradient_method", [*RPV4, "--method", "gradient"], EXIT_OK, lambda d: d["method"] == "gradient"),
    ("two_starts", [*RPV4, "--starts", "2"], EXIT_OK, lambda d: d["start"]["starts"]["tried"] == 2),
    (
        "max_objective_decay",
        [*RPV4, "--objective", "max", "--decay", "0.2"],
        EXIT_OK,
        lambda d: d["objective"]["kind"] == "max" and d["postcheck"]["spec"]["min_decay"] == 0.2,
    ),
]
#: the cases that take over about 3 s on two cores
SLOW = {"certify", "sensitivity", "check_given_margins_certificate"}


@pytest.mark.parametrize(
    "name, argv, code, shows",
    [pytest.param(*c, id=c[0], marks=[pytest.mark.slow] if c[0] in SLOW else []) for c in CASES],
)
def test_every_outcome_of_design_and_check_validates(capsys, name, argv, code, shows):
    d = _run(capsys, argv, code)
    assert d["schema_version"] == SCHEMA_VERSION
    assert shows(d), name


def test_sweep_records_and_convergence_rows_validate(tmp_path, capsys):
    from mecc_nlp.studies import sweep as sw

    out = tmp_path / "sw"
    argv = ["sweep", "rpv_lateral", "--states", "p,r", "--points", "4", "--jobs", "1", "--out", str(out), "--json"]
    assert main(argv) == EXIT_OK
    printed = strict_json_loads(capsys.readouterr().out, "sweep")
    lines = [strict_json_loads(x, "sweep") for x in (out / "results.jsonl").read_text().splitlines()]
    assert {r["status"] for r in printed} == {"optimal", "not_stabilizing"} and len(lines) == 3
    assert all(r["schema_version"] == SCHEMA_VERSION for r in lines)
    # a row that raised: its error and traceback, no design fields
    broken = tmp_path / "broken.py"
    broken.write_text("def problem(**kw):\n    raise RuntimeError('typo in my matrices')\n")
    rec = sw.run_one(str(broken), "x1", {}, {}, "k")
    assert rec["status"] == "error" and "traceback" in rec
    valid(rec, "sweep")
    valid(sw._error_record("k", "x1", "worker killed"), "sweep")
    # the convergence study: a rule that does not take N (skipped), a design, one without a stabilizing gain
    argv = ["convergence", "rpv_lateral", "--rules", "uniform", "--points", "4,5", "--json"]
    assert main(argv) == EXIT_OK
    rows = strict_json_loads(capsys.readouterr().out, "convergence")
    assert "skipped" in rows[1] and rows[0]["success"]
    argv = ["convergence", "rpv_lateral", "--rules", "gauss", "--points", "4", "--feedback", "delta_a", "--json"]
    assert main(argv) == EXIT_FAILED
    (row,) = strict_json_loads(capsys.readouterr().out, "convergence")
    assert row["design_cost"] is None and row["design_cost_note"] and row["gain"] is None


def test_the_schema_version_changes_the_sweep_keys(monkeypatch):
    """A record written under another schema version is designed anew, not reused with other fields."""
    import mecc_nlp.studies.sweep as sw

    before = sw.scenario_identity("rpv_lateral")
    monkeypatch.setattr(sw, "SCHEMA_VERSION", "9.9")
    assert sw.scenario_identity("rpv_lateral") != before


# ------------------------------------------------------------------ drift is caught, and said where


@pytest.fixture(scope="module")
def result_json():
    from .helpers import rpv_design

    return valid(rpv_design(4, method="reduced"))


def _fails(obj, kind, where, what=""):
    with pytest.raises(SchemaError) as info:
        validate(obj, kind)
    msg = str(info.value)
    assert f"does not match its schema at {where}:" in msg, msg
    assert what in msg, msg
    return msg


def test_a_drifted_result_fails_naming_the_path(result_json):
    d = copy.deepcopy(result_json)

    def drift(change):
        x = copy.deepcopy(d)
        change(x)
        return x

    _fails(drift(lambda x: x.pop("schema_version")), "result", "(top level)", "'schema_version' is a required")
    _fails(drift(lambda x: x.update(schema_version="0.9")), "result", "schema_version", "'1.0' was expected")
    _fails(drift(lambda x: x.update(costs=1.0)), "result", "(top level)", "'costs' was unexpected")
    _fails(drift(lambda x: x.pop("envelope_cost_error")), "result", "(top level)", "'envelope_cost_error'")
    _fails(drift(lambda x: x.update(status="converged")), "result", "status", "'converged' is not one of")
    _fails(drift(lambda x: x["postcheck"].update(unstable_fraction="0")), "result", "postcheck.unstable_fraction")
    _fails(drift(lambda x: x["postcheck"]["spec"].update(min_decay="fast")), "result", "postcheck.spec.min_decay")
    _fails(drift(lambda x: x["postcheck"]["spec"].update(decay=0.1)), "result", "postcheck.spec", "'decay'")
    _fails(drift(lambda x: x["points"][2].update(airspeed="290")), "result", "points[2].airspeed")
    _fails(drift(lambda x: x["termination"].update(iterations=-1)), "result", "termination.iterations")
    _fails(drift(lambda x: x["verdict"].update(word="ok")), "result", "verdict.word")
    _fails(drift(lambda x: x["checks"].update(gradient=0.0)), "result", "checks", "'gradient' was unexpected")
    _fails(drift(lambda x: x["checks"]["second_order"].pop("n_free")), "result", "checks.second_order", "'n_free'")
    _fails(drift(lambda x: x["timings"].update(solve="1 s")), "result", "timings.solve")
    _fails(drift(lambda x: x["problem"].pop("n_states")), "result", "problem", "'n_states' is a required")
    # a null that stands for infinity carries its note, and no note without the null
    _fails(drift(lambda x: x.update(cost=None)), "result", "(top level)", "'cost_note' is a required")
    _fails(drift(lambda x: x.update(cost_note="why")), "result", "(top level)", "should not be valid")
    _fails(drift(lambda x: x["per_point_cost"].__setitem__(0, None)), "result", "(top level)", "per_point_cost_note")
    # the verdict's logic: success only verified; no gain offered when none stabilizes
    _fails(drift(lambda x: x.update(status="not_stabilizing", success=False)), "result", "gain", "not of type 'null'")
    _fails(drift(lambda x: x.update(success=True, status="saddle")), "result", "status", "'saddle' is not one of")
    _fails(drift(lambda x: x.update(best_gain=x["gain"])), "result", "best_gain", "is not of type 'null'")
    # a method neither registered nor a baseline
    _fails(drift(lambda x: x.update(method="toy")), "result", "method", "'toy' is neither a registered method")


def test_the_margins_record_is_closed(capsys):
    d = _run(
        capsys,
        ["check", "rpv_lateral", "--points", "4", "--gain", "lqr", "--check-margins", "6dB", "--grid", "11"],
        EXIT_FAILED,
    )
    margins = d["postcheck"]["margins"]
    assert {"gain_lower_db", "gain_lower_db_at", "gain_lower_db_frequency", "delay", "delay_at"} <= set(margins)
    bad = copy.deepcopy(d)
    bad["postcheck"]["margins"]["delay_frequency"] = 1.0  # the delay margin has no frequency of its own
    _fails(bad, "result", "postcheck.margins", "'delay_frequency' was unexpected")
    bad = copy.deepcopy(d)
    bad["postcheck"]["margins"]["phase_deg_at"] = [290.0, 20000.0]
    _fails(bad, "result", "postcheck.margins.phase_deg_at")


def test_a_drifted_sweep_record_or_convergence_row_fails_naming_the_path():
    rec = {
        "schema_version": SCHEMA_VERSION,
        "key": "0123456789abcdef",
        "structure": "p,r",
        "status": "optimal",
        "success": True,
        "message": "converged",
        "cost": 1.0,
        "envelope_cost": None,
        "gain": [[1.0, 2.0]],
        "gain_columns": ["p", "r"],
        "max_real_eig": -0.1,
        "min_damping": 0.5,
        "meets_spec": True,
        "iterations": 3,
        "time_s": 0.5,
    }
    validate(rec, "sweep")
    validate([rec, rec], "sweep")
    _fails([rec, {**rec, "cost": "high"}], "sweep", "[1].cost", "is not of type 'number', 'null'")
    _fails({**rec, "status": "error"}, "sweep", "(top level)", "should not be valid")  # an error has no design
    _fails({**rec, "traceback": "..."}, "sweep", "(top level)", "should not be valid")
    _fails({**rec, "success": True, "status": "saddle"}, "sweep", "status")
    _fails({k: v for k, v in rec.items() if k != "time_s"}, "sweep", "(top level)", "'time_s' is a required")
    _fails({**rec, "extra": 1}, "sweep", "(top level)", "'extra' was unexpected")
    row = {"schema_version": SCHEMA_VERSION, "rule": "gauss", "N": 4, "skipped": "not a square"}
    validate(row, "convergence")
    _fails({**row, "N": 0}, "convergence", "N")
    _fails({**row, "rule": "halton"}, "convergence", "rule")
    _fails({**row, "skipped": None}, "convergence", "skipped")
