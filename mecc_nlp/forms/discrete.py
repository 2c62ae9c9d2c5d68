"""Discrete time: a continuous-time problem sampled with a zero-order hold.

``discretize(problem, dt)`` (the transform :class:`Sampling`) returns the
problem of the sampled plant

    x[k+1] = Ad(w) x[k] + Bd(w) u[k],    y[k] = H(w) x[k],
    [Ad, Bd; 0, I] = expm([A, B; 0, 0] dt)     (zero-order hold),

with the per-sample weights ``Q dt``, ``R dt`` (and ``N dt``): the sum
``sum_k x'Q x dt + u'R u dt`` is the rectangle rule of the continuous cost,
so for a sample time short against the closed loop's time constants the
discrete design approaches the continuous one (the tests check it). X0 is
kept. Stability is then ``|z| < 1`` for every closed-loop eigenvalue; the
post-check and the reports read margins and damping from the equivalent
continuous eigenvalues ``ln(z) / dt`` (:meth:`mecc_nlp.Problem.s_plane`).

The sampled plant is a :class:`~mecc_nlp.model.plant.PlantModel`: its stacks at
any number of points take one batched matrix exponential (:func:`batched_expm`).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from mecc_nlp.errors import MeccWarning, ProblemError
from mecc_nlp.forms.transform import Transform
from mecc_nlp.model.plant import Plant, PlantTransform
from mecc_nlp.model.problem import Problem

# Higham (2005), "The scaling and squaring method for the matrix exponential revisited":
# the [13/13] Pade coefficients and the 1-norm up to which that approximant is accurate
# to double precision without squaring.
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0, 129060195264000.0,
           10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0,
           1.0)  # fmt: skip
_THETA13 = 5.371920351148152


def batched_expm(M: Any) -> np.ndarray:
    """The matrix exponential of every matrix of a stack (..., n, n), vectorised over the stack.

    Scaling and squaring with the [13/13] Pade approximant (Higham 2005), each
    matrix scaled by its own power of two; the products and the solve run on
    the whole stack at once. scipy's ``expm`` takes stacks too but loops over
    them in Python, which dominated the post-check of a sampled plant.
    Non-finite matrices give NaN.
    """
    M = np.asarray(M, dtype=float)
    shape = M.shape
    n = shape[-1]
    A = M.reshape((-1, n, n))
    norm = np.abs(A).sum(axis=1).max(axis=1, initial=0.0)  # the 1-norm of each matrix
    finite = np.isfinite(norm)
    with np.errstate(divide="ignore"):
        s = np.where(finite, np.ceil(np.log2(np.where(finite, norm, 1.0) / _THETA13)), 0.0)
    s = np.maximum(s, 0).astype(int)
    A = np.where(finite[:, None, None], A, 0.0) * np.ldexp(1.0, -s)[:, None, None]
    b, eye = _PADE13, np.eye(n)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    E = np.linalg.solve(V - U, V + U)
    for k in range(int(s.max(initial=0))):
        more = s > k
        if more.all():
            E = E @ E
        else:
            E[more] = E[more] @ E[more]
    E[~finite] = np.nan
    return E.reshape(shape)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero-order-hold sampling ``(Ad, Bd)`` of ``(A, B)`` with sample time ``dt``; A and B may
    be stacks (..., n, n) and (..., n, m), sampled by one :func:`batched_expm`."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, m = B.shape[-2:]
    M = np.zeros(B.shape[:-2] + (n + m, n + m))
    M[..., :n, :n], M[..., :n, n:] = A, B
    E = batched_expm(M * dt)
    return E[..., :n, :n], E[..., :n, n:]


class Sampled(PlantTransform):
    """The zero-order-hold sampling of a plant family: one batched matrix exponential per stack.

    Parameters
    ----------
    plant : Plant
        The continuous-time plant.
    dt : float
        The sample time (s).
    """

    expensive = True  # a matrix exponential per point, whatever the plant

    def __init__(self, plant: Plant, dt: float):
        self.plant, self.dt = plant, dt

    def stack(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A, B, H = self.plant.stack(W)
        Ad, Bd = zoh(A, B, self.dt)
        return Ad, Bd, H

    def __repr__(self) -> str:
        return f"Sampled({self.plant!r}, dt={self.dt:g})"


def _sample_time(dt: Any) -> float:
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.number)) or not np.isfinite(dt) or dt <= 0:
        raise ProblemError(f"dt must be a sample time > 0 in seconds; got {dt!r}")
    return float(dt)


def sampled_plant(plant: Plant, dt: float) -> Plant:
    """The plant sampled every ``dt`` seconds with a zero-order hold, its names and units kept.

    A plant model that knows its sampled form gives it (:meth:`~mecc_nlp.model.plant.PlantModel.sampled`:
    a compensator's augmentation samples its plant and keeps the compensator
    digital); any other plant is sampled as a whole (:class:`Sampled`).
    """
    dt = _sample_time(dt)
    if plant.dt is not None:
        raise ProblemError(f"the plant is already discrete-time (dt = {plant.dt:g} s)")
    model = plant.model
    sampled = model.sampled(dt) if model is not None else None
    return Plant.from_model(Sampled(plant, dt) if sampled is None else sampled, **{**plant.labels, "dt": dt})


#: The largest growth per sample of an open-loop mode, exp(dt Re(lambda)), a sampled plant is built
#: for: beyond it the hold's matrix exponential spans more than eight orders of magnitude, and the
#: sampled plant's controllability and Lyapunov solves are lost to rounding (PBH tests then name
#: modes "uncontrollable" that are only swamped).
MAX_GROWTH_PER_SAMPLE = 1e8


#: Below this ``|lambda| dt`` for the plant's fastest mode a sampled plant is the identity to within
#: rounding's reach: the Stein equations lose about ``log10(1 / (|lambda| dt))`` digits (a warning).
MIN_PHASE_PER_SAMPLE = 1e-6
#: Below this ``|lambda| dt`` the sampled plant equals the identity to within 1e-12 and the Stein
#: equations keep fewer than four digits: refused (an error) rather than solved into noise.
MIN_PHASE_REFUSED = 1e-12


def check_sample_time(problem: Problem, dt: float) -> None:
    """Refuse a sample time too long against the plant's time constants: an unstable mode growing
    by more than :data:`MAX_GROWTH_PER_SAMPLE` per sample at some design point; warn about one far
    too short (:data:`MIN_PHASE_PER_SAMPLE`) and refuse one so short that the sampled plant is the
    identity in double precision (:data:`MIN_PHASE_REFUSED`)."""
    ev = np.linalg.eigvals(problem.A)
    fastest_all = float(np.abs(ev).max())
    if 0 < fastest_all * dt < MIN_PHASE_REFUSED:
        raise ProblemError(
            f"the sample time dt = {dt:g} s is too short against the plant's fastest mode (|lambda| = "
            f"{fastest_all:.4g} /s, |lambda| dt = {fastest_all * dt:.2g}): the sampled plant is the identity to "
            f"within {MIN_PHASE_REFUSED:.0e} and the Stein equations keep fewer than four of the 16 digits. Sample "
            f"slower: dt >= {MIN_PHASE_PER_SAMPLE / fastest_all:.3g} s keeps ten digits (a tenth of the shortest "
            "time constant is usual), or design in continuous time"
        )
    if 0 < fastest_all * dt < MIN_PHASE_PER_SAMPLE:
        warnings.warn(
            f"the sample time dt = {dt:g} s is very short against the plant's fastest mode (|lambda| = "
            f"{fastest_all:.4g} /s, |lambda| dt = {fastest_all * dt:.2g}): the sampled plant is the identity to within "
            f"{fastest_all * dt:.0e}, and the Stein equations lose about {-np.log10(fastest_all * dt):.0f} of the 16 "
            "digits; a failed or inaccurate solve is likely due to it. Sample slower, or design in continuous time",
            MeccWarning,
            stacklevel=4,  # the caller of discretize
        )
    growth_rate = float(np.max(ev.real))
    if growth_rate * dt <= np.log(MAX_GROWTH_PER_SAMPLE):
        return
    i = int(np.argmax(ev.real.max(axis=1)))
    fastest = float(np.abs(ev).max())
    suggest = min(np.log(MAX_GROWTH_PER_SAMPLE) / growth_rate, 1.0 / fastest) if fastest > 0 else 1.0
    raise ProblemError(
        f"the sample time dt = {dt:g} s is too long against the plant's time constants: at design point {i} "
        f"({problem.points.label(i)}) an unstable mode of rate {growth_rate:.4g} /s (time constant "
        f"{1 / growth_rate:.4g} s) grows by a factor of about {np.exp(min(growth_rate * dt, 700)):.3g} per sample, "
        f"beyond the {MAX_GROWTH_PER_SAMPLE:.0e} for which the sampled plant can be computed and controlled in double "
        f"precision; the fastest mode has |lambda| {fastest:.4g} /s. Sample faster: dt <= {suggest:.3g} s "
        "(a tenth of the shortest time constant is usual)"
    )


class Sampling(Transform):
    """Sample a continuous-time problem every ``dt`` seconds (zero-order hold, weights per sample).

    The plant is sampled (:func:`sampled_plant`), Q, R and the cross weight
    are scaled by ``dt``, everything else is carried. The gain is the same
    matrix before and after (:meth:`gain_back` is the identity). Sampling a
    compensator problem samples its plant, the compensator being digital: the
    same problem as the compensator of the sampled problem
    (:class:`mecc_nlp.forms.compensator.CompensatorForm`).

    Parameters
    ----------
    dt : float
        The sample time (s), > 0.
    """

    def __init__(self, dt: float):
        self.dt = _sample_time(dt)

    def apply(self, problem: Problem) -> Problem:
        if problem.discrete:
            raise ProblemError(f"the problem is already discrete-time (dt = {problem.dt:g} s)")
        dt = self.dt
        check_sample_time(problem, dt)
        return problem.derive(
            sampled_plant(problem.labelled_plant(), dt),
            Q=problem.Q * dt,
            R=problem.R * dt,
            cross=None if problem.cross is None else problem.cross * dt,
            name=f"{problem.name}, sampled at {dt:g} s",
            info={**problem.info, "dt": dt, "hold": "zero-order"},
            quiet=("X0 is singular", "the gain is not unique"),  # X0, H and the mask are kept: said once
        )

    def __repr__(self) -> str:
        return f"Sampling(dt={self.dt:g})"


def discretize(problem: Problem, dt: float) -> Problem:
    """The discrete-time problem of ``problem`` sampled every ``dt`` seconds (zero-order hold):
    ``Sampling(dt).apply(problem)``."""
    if problem.discrete:
        raise ProblemError(f"the problem is already discrete-time (dt = {problem.dt:g} s)")
    return Sampling(dt).apply(problem)
