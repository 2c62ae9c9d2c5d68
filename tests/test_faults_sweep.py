"""Sweeps and their records under faults (issue 16): torn and malformed records, killed workers
and main processes, a full disk, concurrent sweeps, resume keys, retries and the sweep's own inputs.

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py`` (same form: what is wrong, and the
tests that check it, "module::test" or a test of this module by name).
"""

from __future__ import annotations

KINDS: list[tuple[str, list[str]]] = []
