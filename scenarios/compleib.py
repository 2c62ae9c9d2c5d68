"""COMPleib: benchmark plants from outside this project, as H2 design problems.

F. Leibfritz, "COMPleib: COnstrained Matrix-optimization Problem library - a
collection of test examples for nonlinear semidefinite programs, control
system design and related problems", Tech. report, Univ. Trier, 2004; version
1.1 (09.03.2005). The 60 problems in ``data/compleib_v1_1_subset.json`` were
transcribed from ``COMPleib.m`` (its ``_meta`` names the source repository,
commit and the file's SHA-256); they are data, kept as transcribed.

Each model is ``x' = A x + B1 w + B u, z = C1 x + D11 w + D12 u,
y = C x + D21 w`` and is designed for the H2 norm of the closed loop
(:mod:`mecc_nlp.forms.h2`: ``Q = C1'C1, R = D12'D12, N = C1'D12, X0 = B1 B1'``).
COMPleib writes the feedback ``u = +K y``; mecc_nlp's gain is ``C = -K``
(:func:`compleib_gain` converts).

Several models at once (``model="WEC1,WEC2,WEC3"``: the wind-energy converter
at three operating points, which share every matrix except A) are a
multi-model problem: one gain for the mean squared H2 norm of the three.

The discrete-time models (AC5, REA4, DIS5) are designed for the discrete H2
norm with dt = 1 (COMPleib gives no sample time; margins read per sample).
Measurement noise (D21 != 0) and a feedthrough (D11 != 0) in continuous time: the
gain is constrained to the finite-norm set D12 K D21 = D11 (:mod:`mecc_nlp.forms.h2`);
a model where that fixes the gain raises :class:`~mecc_nlp.forms.h2.ForcedGain` with
the forced gain and, if its loop is stable, its norm. In discrete time the gain-dependent
disturbance input and feedthrough are part of the cost (REA4, DIS5). Refused with the
reason: D11 outside the range of D12, singular D12'D12 (see :func:`status`).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mecc_nlp.errors import ProblemError, ScenarioError, did_you_mean
from mecc_nlp.forms.h2 import ForcedGain, h2_problem
from mecc_nlp.model.plant import _matrix
from mecc_nlp.model.problem import Problem
from mecc_nlp.model.scenario import feedback_mask

NAME = "compleib"
DATA = Path(__file__).with_name("data") / "compleib_v1_1_subset.json"
#: The multi-model sets the library suggests (every matrix but A shared).
SETS = {"WEC": ("WEC1", "WEC2", "WEC3")}


@functools.cache
def _library() -> dict:
    with open(DATA) as f:
        return json.load(f)


def meta() -> dict:
    """The data's source note (repository, commit, SHA-256, conventions)."""
    return dict(_library()["_meta"])


def names() -> list[str]:
    """Every model in the bundled data, in COMPleib's order."""
    return list(_library()["_meta"]["problems"])


def model(name: str) -> dict:
    """One model's matrices as numpy arrays (empty blocks as n x 0 or 0 x n arrays)."""
    lib = _library()
    if not isinstance(name, str):
        raise ScenarioError(f"a COMPleib model is named by a string (e.g. 'AC15'); got {name!r}")
    if name not in lib or name == "_meta":
        raise ScenarioError(
            f"unknown COMPleib model {name!r}{did_you_mean([name], names())}; the bundled ones are: "
            f"{', '.join(names())}"
        )
    P = lib[name]
    d = P["dims"]
    shapes = {
        "A": (d["nx"], d["nx"]),
        "B1": (d["nx"], d["nw"]),
        "B": (d["nx"], d["nu"]),
        "C1": (d["nz"], d["nx"]),
        "C": (d["ny"], d["nx"]),
        "D11": (d["nz"], d["nw"]),
        "D12": (d["nz"], d["nu"]),
        "D21": (d["ny"], d["nw"]),
    }
    out = {k: np.asarray(P[k], dtype=float).reshape(shape) for k, shape in shapes.items()}
    out["time_domain"] = P["time_domain"]
    out["dims"] = dict(d)
    return out


def status(name: str) -> str:
    """``"ok"`` if mecc_nlp can design ``name`` (a model or a comma-separated set), else the reason."""
    try:
        problem(model=name)
    except (ProblemError, ScenarioError) as exc:
        return str(exc)
    return "ok"


def _members(spec: str | Sequence[str]) -> list[str]:
    if not isinstance(spec, (str, list, tuple)) or not all(isinstance(s, str) for s in spec):
        raise ScenarioError(
            f"model must be a COMPleib model name (e.g. 'AC15'), several separated by commas, or a list of names; "
            f"got {spec!r}"
        )
    if isinstance(spec, str):
        spec = SETS.get(spec.strip().upper(), [s.strip() for s in spec.split(",") if s.strip()])
    members = list(spec)
    if not members:
        raise ScenarioError("model names no COMPleib model; give one (e.g. AC15) or several separated by commas")
    return members


def problem(*, model: str | Sequence[str] = "AC15", feedback: str | Sequence[str] | None = None) -> Problem:
    """The H2 design problem of one COMPleib model or of a multi-model set.

    Parameters
    ----------
    model : str or sequence of str
        A model name (``"AC15"``), several separated by commas
        (``"WEC1,WEC2,WEC3"``) or ``"WEC"``; several must share every
        matrix except A (they are the design points, equally weighted).
    feedback : str or sequence of str, optional
        The measured outputs fed back (``"y1,y3"``); default all.
    """
    members = _members(model)
    if feedback is not None and (
        not isinstance(feedback, (str, list, tuple)) or not all(isinstance(s, str) for s in feedback)
    ):
        raise ProblemError(f"feedback must name outputs ('y1,y3' or a list of names); got {feedback!r}")
    mats = [globals()["model"](name) for name in members]
    first = mats[0]
    kinds = {M["time_domain"] == "continuous" for M in mats}
    if len(kinds) > 1:
        raise ProblemError(f"the set {','.join(members)} mixes continuous- and discrete-time models")
    discrete = kinds == {False}  # COMPleib gives no sample time: designed per sample (dt = 1)
    for name, M in zip(members[1:], mats[1:]):
        for k in ("B1", "B", "C1", "C", "D11", "D12", "D21"):
            if M[k].shape != first[k].shape or not np.array_equal(M[k], first[k]):
                raise ProblemError(
                    f"COMPleib models {members[0]} and {name} differ in {k}: a multi-model set must share every "
                    "matrix except A"
                )
    label = ",".join(members)
    d = first["dims"]
    outputs = [f"y{i + 1}" for i in range(d["ny"])]
    mask = None if feedback is None else feedback_mask(feedback, outputs, d["nu"], "output")
    As = [M["A"] for M in mats]
    try:
        return _h2(first, As, mats, mask, label, feedback, d, discrete)
    except ForcedGain as exc:
        raise ForcedGain(f"COMPleib model {label}: {exc}", exc.gain, exc.stable, exc.h2, exc.problem) from None
    except ProblemError as exc:
        raise ProblemError(f"COMPleib model {label}: {exc}") from None


def _h2(first, As, mats, mask, label, feedback, d, discrete) -> Problem:
    outputs = [f"y{i + 1}" for i in range(d["ny"])]
    return h2_problem(
        As if len(mats) > 1 else As[0],
        first["B1"],
        first["B"],
        first["C1"],
        first["C"],
        first["D12"],
        D11=first["D11"],
        D21=first["D21"],
        mask=mask,
        name=f"COMPleib {label}",
        state_names=[f"x{i + 1}" for i in range(d["nx"])],
        input_names=[f"u{i + 1}" for i in range(d["nu"])],
        output_names=outputs,
        info={"scenario": NAME, "model": label, **({"feedback": feedback} if isinstance(feedback, str) else {})},
        dt=1.0 if discrete else None,
    )


def compleib_gain(C: np.ndarray) -> np.ndarray:
    """COMPleib's ``K`` (u = +K y) of mecc_nlp's gain ``C`` (u = -C y)."""
    return -_matrix("C", C)
