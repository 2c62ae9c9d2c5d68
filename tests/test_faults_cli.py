"""The command line under bad input and faulty output (issue 16): points files and densities,
gain files, responses, output locations, Ipopt options, scenarios that misbehave, strict JSON,
quiet runs, interrupts.

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py`` (same form: what is wrong, and the
tests that check it, "module::test" or a test of this module by name).
"""

from __future__ import annotations

KINDS: list[tuple[str, list[str]]] = []
