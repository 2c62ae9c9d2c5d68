"""Test configuration: the ``slow`` marker (cases of a few seconds; still run by default)."""


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: a case that takes a few seconds (run by default; deselect with -m 'not slow')"
    )
