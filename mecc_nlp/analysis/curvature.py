"""Second-order verification: is a verified stationary gain a minimum or a saddle?

The independent check of :func:`mecc_nlp.analysis.verify.verify` is first order: the
gradient (13) vanishes. A saddle passes it. The compensator problems have one
by construction, the static gain padded with Bc = Cc = 0 (the compensator
neither excited nor seen: every gradient in Bc, Cc and Ac vanishes), and a
compensator whose n_c states are identical is another (the closed loop is that
of the order-1 compensator, and so is its cost). Descent methods started on
such a symmetric set stay on it.

Here the exact Hessian of the reduced method (:class:`mecc_nlp.methods.reduced.ReducedCost`,
in the scaled free coordinates of :mod:`mecc_nlp.lq.scaling`) is computed at the
answer, of the cost normalised by its value there, ``J(C) / J(C*)``, and the
second-order necessary condition of a local minimum is checked: that Hessian
is positive semidefinite. Semidefinite, not definite: a compensator's
realisation is free (``xc -> T xc`` changes Ac, Bc, Cc and neither the closed
loop nor the cost), which leaves n_c^2 zero eigenvalues at every compensator
optimum. (A semidefinite Hessian does not prove a minimum; an indefinite one
disproves it.)

The test, with ``lam_min``, ``lam_max`` the extreme eigenvalues and ``|g|`` the
normalised gradient's norm at the answer (as :func:`mecc_nlp.analysis.verify.verify`'s),

    lam_min >= -(tol * max(lam_max, tiny) + GRADIENT_CURVATURE * |g|),

reads: no direction has a negative curvature beyond rounding. The first term is
the Hessian's rounding relative to its largest eigenvalue (``tol`` =
:data:`CURVATURE_TOL` = 1e-6). The second is the curvature a first-order
residual puts on a flat direction: along a curve x(s) on which J is constant
(the realisation's orbit ``T(s) = exp(s X)``), ``0 = d^2 J / ds^2 = x'^T H x' +
g^T x''``, so the Hessian there is ``-g^T x''``: negative by an amount set by how
far the solver converged, not by the cost's shape.

Measured (issue 14), ``lam_min / lam_max`` at verified optima:

- static gains, the RPV's Table 3 structures and full state at N = 25 and 29
  COMPleib models and sets, by all three methods: positive definite, the ratio
  at least 1.2e-6 (NN12; the RPV's at least 8.3e-4);
- order-1 compensators, the same nine RPV structures at N = 25, by the reduced
  and the gradient method: between -2.7e-9 (gradient method, p, r, phi, at
  ``|g|`` = 6.9e-8) and +2e-11, the realisation's zero eigenvalue; with Bc, Cc
  rescaled by T from 1e-3 to 1e3 the ratio stays between -1.3e-10 and +6e-11 and
  ``-lam_min / |g|`` below 0.032;
- saddles: between -3.0e-4 and -2.5e-2 (compensators of orders 2 to 6 whose states
  are identical; RPV on p, r; p; all states), -0.044 (the padded static gain on
  p, r, N = 25).

So ``tol`` = 1e-6 sits 370 times above the worst optimum's rounding and 300 times
below the mildest saddle, and the gradient term (factor 1) 30 times above the
largest measured ``-lam_min / |g|``. A stationary point is what this test is
for: away from one the gradient term grows with ``|g|`` and says little.

The cost: the exact Hessian takes 2 + 2p Lyapunov solves per design point (p the
free gains), batched by point, once per verified answer; measured at N = 25:
2 ms at p = 5, 13-20 ms at p = 42 (order-5 compensator on p, r), 55 ms at p = 56.
Above :data:`MAX_FREE` free gains it is not formed (``skipped``, and ``ok``).

:func:`escape_saddle` steps from a saddle along its most negative curvature; the
driver (:func:`mecc_nlp.design`) designs again from there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mecc_nlp.lq.cost import spectral_abscissa
from mecc_nlp.model.problem import Problem

#: Relative tolerance on negative curvature: an eigenvalue below ``-CURVATURE_TOL * lam_max``
#: (of the normalised Hessian) is negative curvature; measured margins in the module docstring.
CURVATURE_TOL = 1e-6
#: Factor on the first-order term of the test (module docstring).
GRADIENT_CURVATURE = 1.0
#: Above this many free gains the Hessian is not formed (its p^2 entries and 2p solves per point).
MAX_FREE = 400
#: escape_saddle's first step length, a fraction of max(1, |x|) in scaled coordinates (as the
#: reduced method's first trust radius, mecc_nlp.methods.reduced.TRUST_START).
ESCAPE_RADIUS = 0.25
#: The step is accepted when it lowers the normalised cost by at least this fraction of the
#: second-order model's decrease ``lam_min t^2 / 2`` ...
ESCAPE_MODEL_FRACTION = 0.1
#: ... and by at least this much relative to J: far above the cost's rounding (1e-13) and the
#: differences between the methods' converged costs (1e-9).
ESCAPE_MIN_DECREASE = 1e-8
#: Halvings of the step length before escape_saddle gives up.
ESCAPE_BACKTRACKS = 40
#: A closed loop whose largest real part is above -BOUNDARY_MARGIN times the plants' fastest rate is
#: on the edge of stability (SecondOrder.describe says so): measured, the extra states of a
#: compensator that cannot improve on a lower order drift to poles near 0 (-7.9e-9 for an order-2
#: compensator of a 2-state plant fed back by position), unseen by the cost.
BOUNDARY_MARGIN = 1e-6


@dataclass(frozen=True)
class SecondOrder:
    """The curvature of the normalised expected cost ``J / J(C)`` at a gain C.

    Attributes
    ----------
    min_eig, max_eig : float
        Extreme eigenvalues of the Hessian of ``J / J(C)`` on the free entries
        in the scaled coordinates of :mod:`mecc_nlp.lq.scaling` (NaN when not
        computed).
    tol : float
        The relative tolerance (:data:`CURVATURE_TOL`).
    threshold : float
        The negative curvature allowed, ``tol * max(max_eig, tiny)`` plus the
        first-order term (module docstring); ``ok`` is ``min_eig >= -threshold``.
    ok : bool
        Positive semidefinite within the threshold.
    n_negative : int
        Eigenvalues below ``-threshold``.
    direction : ndarray or None
        The physical gain (m x m', zero off the mask) of the eigenvector of
        ``min_eig``, of unit norm in scaled coordinates; None when ``ok``.
    n_free : int
    gradient_norm : float
        The normalised gradient's norm in scaled coordinates (as ``verify``'s).
    time : float
        Seconds to form and decompose the Hessian.
    abscissa : float
        The largest closed-loop real part over the design points (continuous
        equivalents in discrete time), relative to the plants' fastest rate
        (``mecc_nlp.methods.start.plant_rate``): near 0, a loop is on the edge of
        stability, where the cost is near-singular and its curvature changes
        over tiny distances (see :meth:`describe`).
    skipped : str or None
        Why no Hessian was formed (then ``ok`` is True and the eigenvalues NaN).
    """

    min_eig: float
    max_eig: float
    tol: float
    threshold: float
    ok: bool
    n_negative: int
    direction: np.ndarray | None
    n_free: int
    gradient_norm: float
    time: float
    abscissa: float = float("nan")
    skipped: str | None = None

    @property
    def ratio(self) -> float:
        """``min_eig / max_eig`` (NaN when max_eig <= 0 or not computed)."""
        return self.min_eig / self.max_eig if self.max_eig > 0 else float("nan")

    def describe(self) -> str:
        """One line: the negative eigenvalues, or why the test passed."""
        if self.skipped:
            return f"second-order check skipped: {self.skipped}"
        if self.ok:
            return f"reduced Hessian positive semidefinite (min/max eigenvalue {self.ratio:.1e})"
        out = (
            f"the reduced Hessian has {self.n_negative} negative eigenvalue{'s' if self.n_negative != 1 else ''} "
            f"(smallest {self.min_eig:.3g}, largest eigenvalue {self.max_eig:.3g}, of J / J(C) in scaled gains; "
            f"allowed -{self.threshold:.1e})"
        )
        if self.abscissa > -BOUNDARY_MARGIN:
            out += (
                f"; a closed loop is on the edge of stability (max Re {self.abscissa:+.1e} of the plants' fastest "
                "rate), where the cost is near-singular: the infimum may lie on the boundary"
            )
        return out

    def to_dict(self) -> dict:
        """JSON-ready, without the time (reproducible from run to run)."""

        def num(v: float) -> float | None:
            return None if not np.isfinite(v) else float(v)

        return {
            "ok": bool(self.ok),
            "min_eig": num(self.min_eig),
            "max_eig": num(self.max_eig),
            "ratio": num(self.ratio),
            "tol": float(self.tol),
            "threshold": num(self.threshold),
            "n_negative": int(self.n_negative),
            "n_free": int(self.n_free),
            "gradient_norm": num(self.gradient_norm),
            "direction": None if self.direction is None else np.asarray(self.direction).tolist(),
            "abscissa": num(self.abscissa),
            "skipped": self.skipped,  # (no time: wall times live in Result.timings only, "second_order")
        }


def second_order(problem: Problem, C: np.ndarray, *, tol: float = CURVATURE_TOL) -> SecondOrder:
    """The second-order check of a stabilizing gain: the exact reduced Hessian's extreme eigenvalues.

    Parameters
    ----------
    problem : Problem
        Any expected-cost problem, continuous or discrete time, with or without a
        cross weight (those :class:`~mecc_nlp.methods.reduced.ReducedCost` evaluates).
    C : ndarray, m x m'
        The gain, stabilizing every design point (entries off the mask are ignored).
    tol : float
        Relative tolerance on negative curvature (default :data:`CURVATURE_TOL`).

    Returns
    -------
    SecondOrder

    Raises
    ------
    ValueError
        If C does not stabilize every design point (the cost is infinite there).
    """
    from mecc_nlp.methods.reduced import ReducedCost

    t0 = time.perf_counter()
    p = problem.n_free
    if p == 0 or p > MAX_FREE:
        why = "no free gains" if p == 0 else f"{p} free gains > {MAX_FREE} (the Hessian's size and cost)"
        nan = float("nan")
        return SecondOrder(nan, nan, tol, nan, True, 0, None, p, nan, time.perf_counter() - t0, skipped=why)
    cost = ReducedCost(problem)
    x = cost.x_of(C)
    J, g, Hm = cost(x, 2)
    if not np.isfinite(J):
        raise ValueError("second_order: the gain does not stabilize every design point")
    from mecc_nlp.methods.start import plant_rate

    lam, U = np.linalg.eigh(Hm / J)
    absc = float(spectral_abscissa(problem, cost.gain(x)).max()) / plant_rate(problem)
    gnorm = float(np.linalg.norm(g) / J)
    lo, hi = float(lam[0]), float(lam[-1])
    threshold = tol * max(hi, 1e-300) + GRADIENT_CURVATURE * gnorm
    n_neg = int(np.sum(lam < -threshold))
    ok = n_neg == 0
    direction = None
    if not ok:
        direction = cost.direction(U[:, 0])
    return SecondOrder(lo, hi, tol, threshold, ok, n_neg, direction, p, gnorm, time.perf_counter() - t0, absc)


def escape_saddle(problem: Problem, C: np.ndarray, sol: SecondOrder) -> np.ndarray | None:
    """A stabilizing gain of lower cost, a step from C along its most negative curvature.

    Steps ``x +- t d`` in scaled coordinates (d the unit eigenvector of
    ``sol.min_eig``), from ``t = ESCAPE_RADIUS * max(1, |x|)``, halved until one
    of the two signs keeps every design point stable (at the end point and, as
    the reduced method's steps, at gains on the way: ``path_stable``) and lowers the normalised cost by
    at least ``ESCAPE_MODEL_FRACTION`` of the second-order model's decrease
    ``|min_eig| t^2 / 2`` and by ``ESCAPE_MIN_DECREASE``; of the two signs the
    lower cost. Both signs are tried because the cubic term lowers the cost along
    one of them (at a symmetric saddle it is zero and either does).

    Parameters
    ----------
    problem : Problem
    C : ndarray
        A stabilizing gain with negative curvature (typically a verified
        stationary point).
    sol : SecondOrder
        :func:`second_order` at C, with a ``direction``.

    Returns
    -------
    ndarray or None
        The new gain (physical, zero off the mask), or None when there is no
        direction or no step along it lowers the cost meaningfully.
    """
    from mecc_nlp.methods.reduced import ReducedCost, path_stable

    if sol.direction is None or not np.isfinite(sol.min_eig) or sol.min_eig >= 0:
        return None
    cost = ReducedCost(problem)
    x = cost.x_of(C)
    J0 = cost(x)
    if not np.isfinite(J0):
        return None
    d = cost.x_of(sol.direction)
    d /= np.linalg.norm(d)
    t = ESCAPE_RADIUS * max(1.0, float(np.linalg.norm(x)))
    for _ in range(ESCAPE_BACKTRACKS):
        need = max(ESCAPE_MODEL_FRACTION * 0.5 * abs(sol.min_eig) * t * t, ESCAPE_MIN_DECREASE)
        best = None
        for sign in (1.0, -1.0):
            xt = x + sign * t * d
            Jt = cost(xt)
            if np.isfinite(Jt) and (J0 - Jt) / J0 >= need and (best is None or Jt < best[0]):
                if path_stable(cost, x, xt):
                    best = (Jt, xt)
        if best is not None:
            Cn = cost.gain(best[1])
            Cn[~problem.mask] = 0.0
            return problem.gains.project(Cn) if problem.structured else Cn
        t *= 0.5
    return None
