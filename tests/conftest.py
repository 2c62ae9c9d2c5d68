"""Test configuration: the ``slow`` marker (cases of a few seconds; still run by default)."""


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: a case that takes a few seconds (run by default; deselect with -m 'not slow')"
    )


def pytest_terminal_summary(terminalreporter):
    """How many JSON objects the tests checked against the package's JSON Schemas (tests/helpers.py valid)."""
    from tests.helpers import SCHEMA_CHECKED

    if SCHEMA_CHECKED:
        kinds = ", ".join(f"{n} {kind}" for kind, n in sorted(SCHEMA_CHECKED.items()))
        terminalreporter.write_line(f"JSON Schema: {sum(SCHEMA_CHECKED.values())} objects validated ({kinds})")
