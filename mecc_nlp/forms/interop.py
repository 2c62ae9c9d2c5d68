"""python-control interoperability (the optional ``control`` extra).

In: a plant family, or a plant at each design point, given as
``control.StateSpace`` models (:func:`plant_from_statespace`,
:func:`problem_from_statespace`). Out: the closed loops of any gain at any
parameter or envelope points as ``control.StateSpace`` (:func:`closed_loops`,
also :meth:`mecc_nlp.Result.closed_loops`), for the user's own analysis
(Bode plots, margins, time responses, ...).

The closed loop handed back has the plant's states, one external input per
plant input added to the feedback (``u = v - C y``, inputs named ``<u>_ext``)
and the outputs ``y`` and ``u``::

    x' = (A - B C H) x + B v,    [y; u] = [H; -C H] x + [0; I] v

Only models without direct feedthrough (D = 0) fit the method (u = -C y with
y = H x); anything else is refused with the reason. Discrete-time models (dt > 0)
make a discrete-time problem (:func:`problem_from_statespace`); the closed loops
handed back keep the problem's sample time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mecc_nlp.errors import DimensionError, ProblemError
from mecc_nlp.model.plant import Plant, by_model, real_array
from mecc_nlp.model.points import PointSet
from mecc_nlp.model.problem import Problem


def _control():
    try:
        import control
    except ImportError as exc:  # pragma: no cover - the extra is installed for the tests
        raise ImportError(
            "python-control is not installed; it is an optional extra: pip install 'mecc_nlp[control]'"
        ) from exc
    return control


def _matrices(sys: Any, where: str, discrete_ok: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    control = _control()
    if not isinstance(sys, control.StateSpace):
        raise ProblemError(f"{where}: expected a control.StateSpace; got {type(sys).__name__} (use control.ss(...))")
    if control.isdtime(sys, strict=True) and not discrete_ok:
        raise ProblemError(
            f"{where}: the model is discrete-time (dt = {sys.dt}); plant_from_statespace makes continuous-time "
            f"plant families: use problem_from_statespace, or Plant(..., dt={sys.dt}) with this model's matrices"
        )
    A, B, C, D = (real_array(f"{where}: {k}", getattr(sys, k)) for k in "ABCD")
    if np.any(D != 0):
        raise ProblemError(
            f"{where}: the model has a direct feedthrough (D != 0, largest |D| = {np.abs(D).max():.3g}); "
            f"with u = -C y this closes an algebraic loop. Give y = H x (D = 0), e.g. by adding the "
            f"feedthrough's actuator state"
        )
    return A, B, C


def _labels(sys: Any) -> dict[str, list[str]]:
    return {
        "state_names": list(sys.state_labels),
        "input_names": list(sys.input_labels),
        "output_names": list(sys.output_labels),
    }


def plant_from_statespace(model: Any) -> Plant:
    """A :class:`Plant` from a ``control.StateSpace``, or from a callable ``w -> control.StateSpace``.

    A single model is a plant that does not depend on the parameters; it
    carries the model's signal names. The callable is evaluated once per point
    (A, B and H from the same call, :meth:`Plant.from_function`).
    """
    if callable(model) and not isinstance(model, _control().StateSpace):
        return Plant.from_function(lambda w: _matrices(model(w), f"the model at w = {w.tolist()}"))
    A, B, H = _matrices(model, "plant")
    return Plant(A, B, None if H.shape == A.shape and np.array_equal(H, np.eye(A.shape[0])) else H, **_labels(model))


def problem_from_statespace(
    systems: Sequence[Any],
    Q: Any,
    R: Any,
    X0: Any = None,
    *,
    weights: Any = None,
    mask: Any = None,
    name: str = "statespace",
    **kwargs: Any,
) -> Problem:
    """A design problem whose design points are given as one ``control.StateSpace`` each.

    The points are numbered 0..N-1 (a one-parameter family ``w = i``); their
    weights default to equal. The plant is the models' matrices stacked
    (:func:`~mecc_nlp.model.plant.by_model`: a grid of them is indexed, not looped
    over), with the first model's signal labels as its names and the models'
    sample time as its ``dt``; names given here override them. ``X0`` defaults
    to the identity. There is no envelope: the post-check looks at the design
    points themselves. Other keyword arguments go to :class:`Problem`.
    """
    if hasattr(systems, "A") or hasattr(systems, "num"):  # one model (a StateSpace is not a list of them)
        systems = [systems]
    if isinstance(systems, (str, bytes, set, frozenset, dict)) or not np.iterable(systems):
        raise ProblemError(
            "problem_from_statespace takes a control.StateSpace or a list of them (one per design point, in "
            f"order); got a {type(systems).__name__}"
        )
    systems = list(systems)
    if not systems:
        raise ProblemError("problem_from_statespace needs at least one model")
    mats = [_matrices(s, f"model {i}", discrete_ok=True) for i, s in enumerate(systems)]
    dts = {0.0 if s.dt in (0, None) else (None if s.dt is True else float(s.dt)) for s in systems}
    if len(dts) > 1 or None in dts:
        raise ProblemError(
            f"the models must share one time base with a known sample time; got dt = {sorted(map(str, dts))}"
        )
    dt = dts.pop() or None  # 0: continuous
    n, m, mp = mats[0][0].shape[0], mats[0][1].shape[1], mats[0][2].shape[0]
    for i, (A, B, H) in enumerate(mats):
        if (A.shape[0], B.shape[1], H.shape[0]) != (n, m, mp):
            raise DimensionError(
                f"model {i} has {A.shape[0]} states, {B.shape[1]} inputs, {H.shape[0]} outputs; "
                f"model 0 has {n}, {m}, {mp}: every design point needs the same dimensions"
            )

    plant = Plant(*(by_model([M[k] for M in mats], "ABH"[k]) for k in range(3)), **_labels(systems[0]), dt=dt)
    points = PointSet(np.arange(len(systems), dtype=float), weights, coord_names=("model",), rule="statespace")
    return Problem(plant, Q, R, np.eye(n) if X0 is None else X0, points, mask=mask, name=name, **kwargs)


def closed_loops(problem: Problem, C: Any, *, w: Any = None, at: Any = None) -> list[Any]:
    """The closed loops of gain ``C`` as ``control.StateSpace`` models.

    Parameters
    ----------
    w : array_like, M x k, optional
        Parameter vectors.
    at : array_like, M x d, optional
        Points in the envelope's physical coordinates (needs ``problem.envelope``);
        points outside it are refused.
    Default: the problem's design points.
    """
    control = _control()
    C = problem.gain_matrix(C)
    if w is not None and at is not None:
        raise ProblemError("give the points as parameters (w) or envelope coordinates (at), not both")
    labels: list[str]
    if at is not None:
        env = problem.envelope
        if env is None:
            raise ProblemError("at= needs a problem with an envelope; give parameter vectors as w= instead")
        at = np.atleast_2d(real_array("at", at, what="envelope coordinates, one row a point"))
        if at.shape[1] != len(env.names):
            raise DimensionError(f"at= needs {len(env.names)} coordinates ({', '.join(env.names)}); got {at.shape[1]}")
        outside = ~env.contains(at)
        if outside.any():
            raise ProblemError(f"point {env.label(at[np.argmax(outside)])} lies outside the envelope")
        W = env.parameters(at)
        labels = [env.label(a) for a in at]
    elif w is not None:
        W = np.atleast_2d(real_array("w", w, what="parameter vectors, one row a point"))
        labels = [f"parameter point {i}" for i in range(W.shape[0])]
    else:
        W = problem.points.w
        labels = [f"design point {i}" for i in range(W.shape[0])]
    A, B, H = problem.plant.stack(W)
    m = problem.n_inputs
    out = []
    for i in range(W.shape[0]):
        Acl = A[i] - B[i] @ C @ H[i]
        Cout = np.vstack([H[i], -C @ H[i]])
        Dout = np.vstack([np.zeros((problem.n_outputs, m)), np.eye(m)])
        out.append(
            control.ss(
                Acl,
                B[i],
                Cout,
                Dout,
                states=list(problem.state_names),
                inputs=[f"{u}_ext" for u in problem.input_names],
                outputs=list(problem.output_names) + list(problem.input_names),
                name=f"{problem.name} closed loop at {labels[i]}".replace(".", "p"),  # python-control: no '.'
                dt=0 if problem.dt is None else problem.dt,
            )
        )
    return out
