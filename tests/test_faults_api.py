"""The Python API and the model under bad input (issue 16): complex, ragged and generator inputs,
extreme scalings and their diagnoses, memory-sized grids and point sets, pickling, one model
without a point set, the Result's vocabulary.

:data:`KINDS` joins the catalogue of ``tests/test_bad_inputs.py`` (same form: what is wrong, and the
tests that check it, "module::test" or a test of this module by name).
"""

from __future__ import annotations

KINDS: list[tuple[str, list[str]]] = []
