"""Physical examples for mecc_nlp, one module each.

Installed as ``mecc_nlp.scenarios`` (see docs/guide.md, "Scenarios"). Each module exposes
``problem(**options) -> mecc_nlp.Problem`` and may expose more (envelope,
nominal point, flight conditions).
"""
