"""python-control interoperability (the optional ``control`` extra).

In: one ``control.StateSpace``, one per design point, or a family
``w -> control.StateSpace`` straight into a problem
(:meth:`mecc_nlp.Problem.from_control`: the models' signal labels become the
problem's names, their sample time its ``dt``; a family is a
:class:`~mecc_nlp.model.plant.StateSpaceFamily`); the older :func:`plant_from_statespace` and
:func:`problem_from_statespace` are the same conversions for a plant, and for a
list of models. Out: the closed loops of any gain at any
parameter or envelope points as ``control.StateSpace`` (:func:`closed_loops`,
also :meth:`mecc_nlp.Result.closed_loops`), for the user's own analysis
(Bode plots, margins, time responses, ...).

The closed loop handed back has the plant's states, one external input per
plant input added to the feedback (``u = v - C y``, inputs named ``<u>_ext``)
and the outputs ``y`` and ``u``::

    x' = (A - B C H) x + B v,    [y; u] = [H; -C H] x + [0; I] v

Only models without direct feedthrough (D = 0) fit the method (u = -C y with
y = H x); anything else is refused with the reason, as is a transfer function (its
states, which Q weighs, are not defined). Discrete-time models (dt > 0) make a
discrete-time problem; the closed loops handed back keep the problem's sample time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mecc_nlp.errors import DimensionError, ProblemError
from mecc_nlp.model.plant import (
    Plant,
    StateSpaceFamily,
    _python_control,
    _signal_labels,
    _statespace_matrices,
    real_array,
)
from mecc_nlp.model.problem import Problem, _problem_from_models


def plant_from_statespace(model: Any) -> Plant:
    """A :class:`Plant` from a ``control.StateSpace``, or from a callable ``w -> control.StateSpace``.

    A single model is a plant that does not depend on the parameters; it
    carries the model's signal names. The callable is evaluated once per point
    (A, B and H from the same call, :class:`StateSpaceFamily`); its models must be
    continuous-time (:meth:`Problem.from_control` also takes a discrete-time family
    and carries the models' names).
    """
    control = _python_control()
    if callable(model) and not isinstance(model, control.InputOutputSystem):
        origin = "plant_from_statespace makes continuous-time families; Problem.from_control takes discrete ones"
        return Plant.from_model(StateSpaceFamily(model, origin=origin))
    A, B, H = _statespace_matrices(model, "plant")
    if control.isdtime(model, strict=True):
        raise ProblemError(
            f"plant: the model is discrete-time (dt = {model.dt}); plant_from_statespace makes continuous-time "
            f"plant families: use Problem.from_control (it carries the sample time to the problem's dt), or "
            f"Plant(..., dt={model.dt}) with this model's matrices"
        )
    identity = H.shape == A.shape and np.array_equal(H, np.eye(A.shape[0]))
    return Plant(A, B, None if identity else H, **_signal_labels(model))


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
    over), with the models' signal labels as its names and their sample time as
    its ``dt``; names given here override them. ``X0`` defaults to the identity.
    There is no envelope: the post-check looks at the design points themselves.
    Other keyword arguments go to :class:`Problem`. The same as
    :meth:`Problem.from_control` with a list (one model is a list of one here).
    """
    control = _python_control()
    if isinstance(systems, control.InputOutputSystem) or hasattr(
        systems, "A"
    ):  # one model (a StateSpace is not a list of them)
        systems = [systems]
    return _problem_from_models(systems, Q, R, X0, weights, name, {"mask": mask, **kwargs}, "problem_from_statespace")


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
    control = _python_control()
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
