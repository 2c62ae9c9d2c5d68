"""Stability certified on the continuous envelope, not only on a grid.

The post-check (:mod:`mecc_nlp.analysis.postcheck`) looks at the closed loop at the
points of a grid; between them it says nothing. :func:`certify` covers the whole
envelope box with cells and proves every closed loop ``A_cl(w) = A(w) - B(w) C H(w)``
over each cell Hurwitz (optionally ``A_cl + alpha I`` Hurwitz: a decay rate alpha):

1. At the cell's centre x_c (envelope coordinates, w_c = to_w(x_c)) the closed loop
   ``A_c = A_cl(w_c)`` is computed; an unstable one is a counterexample.
2. ``delta``, an upper bound of ``||A_cl(w) - A_cl(w_c)||_2`` over the cell, is formed
   (:func:`affine_delta` for a family affine in w; a Lipschitz bound; or an estimate
   from samples, labelled so).
3. Every matrix within distance ``r(A_c) = min_omega sigma_min(A_c - j omega I)`` (the
   complex stability radius) of A_c is Hurwitz, so ``delta < r(A_c)`` proves the cell.
   The comparison is Byers' test, not a frequency grid: ``sigma_min(A - j omega I) =
   delta`` for some real omega iff the Hamiltonian ``[[A, -delta I], [delta I, -A']]``
   has an eigenvalue j omega (:func:`radius_exceeds`).
4. For a family affine in w, a cell the radius test leaves is tried by a structured test
   (:func:`lyapunov_bound`): P with ``A_c' P + P A_c = -I`` at the balanced centre is a common
   Lyapunov function of the cell if ``lambda_max(A(w)' P + P A(w))`` stays below 0, which its
   convex affine part's maximum over the parameter box's vertices plus ``2 ||P||`` times the
   product term's bound (and a rounding allowance, :data:`LYAP_TOL`) shows. A cell is proved by
   either test; each certified cell records which (``Cell.test``).
5. A cell not proved is bisected along its longest side (scaled by the envelope's
   widths), up to a budget of cells.

Numerical rules (the tolerance the test states): a Hamiltonian eigenvalue counts as
imaginary when ``|Re| <= IMAG_TOL (||A||_2 + delta)``; the test runs at
``delta (1 + DELTA_MARGIN)``; near-imaginary eigenvalues (``|Re| <= sqrt(IMAG_TOL) (...)``)
are checked again by ``sigma_min(A - j Im(lambda) I) > delta`` directly, and so is omega = 0;
delta is inflated by ``BOUND_ROUNDING`` for the rounding of its norms. Each rule can
only refuse a cell, never prove one the exact test would not.

Continuous time only: a discrete-time problem (stability is the unit circle) is refused.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from mecc_nlp.errors import DimensionError, MeccError, OptionError, ProblemError, shown
from mecc_nlp.model.plant import Affine, Stacked, _matrix
from mecc_nlp.model.points import format_point

if TYPE_CHECKING:
    from mecc_nlp.model.problem import Problem
    from mecc_nlp.result import Result

#: Cells examined at most unless told otherwise.
DEFAULT_BUDGET = 20_000
#: Cells per envelope coordinate of the starting grid unless told otherwise.
DEFAULT_INITIAL = 2
#: A Hamiltonian eigenvalue counts as imaginary when ``|Re| <= IMAG_TOL (||A||_2 + delta)``.
IMAG_TOL = 1e-7
#: The radius test runs at delta (1 + DELTA_MARGIN): a cell is proved with that much room.
DELTA_MARGIN = 1e-6
#: delta is inflated by this relative amount for the rounding of the norms it sums.
BOUND_ROUNDING = 1e-9
#: And by ROUNDING_ABS (n + m + m') eps times the size of the centre's closed-loop terms (a family
#: affine in w: ``||A0|| + sum |w_k| ||A_k|| + ||B|| ||C|| ||H||``), the rounding of that matrix itself.
ROUNDING_ABS = 32
#: The range of w over a cell (its corners' values, or the declared bounds) is widened by this
#: relative amount (of ``|w| + 1``) for the rounding of to_w.
RANGE_ROUNDING = 1e-13
#: Up to this many parameters the linear part of the affine bound is the exact maximum over the
#: parameter box's 2^k vertices; beyond, the triangle inequality over the parameters.
MAX_VERTEX_PARAMS = 10
#: The structured test's rounding allowance: ``lambda_max(A(w)' P + P A(w))`` at a vertex is counted
#: LYAP_TOL (||S|| + 2 ||P|| ||A||) higher (S the symmetric matrix, A the vertex's loop), and P must
#: have ``lambda_min(P) > LYAP_TOL ||P||``.
LYAP_TOL = 1e-9
#: Up to this many states the Lyapunov equations are one batched Kronecker solve, beyond one by one.
KRONECKER_MAX_N = 10
#: The similarities (True: the balancing, False: the identity) under which the structured test is tried
#: (on the RPV's Table 3 designs the identity proved no cell the balancing left).
LYAP_SCALES = (True,)
#: Relative precision of the stability radius reported (bisection on Byers' test).
RADIUS_RTOL = 1e-4
#: A non-affine family without a Lipschitz bound: delta is the largest sampled deviation times this.
ESTIMATE_SAFETY = 1.5
#: Random points per cell added to the sampled estimates (the corners and a 3^d lattice besides).
ESTIMATE_RANDOM = 4
#: Cells evaluated together (vectorised).
BATCH = 512

#: The keys of a per-matrix Lipschitz bound.
LIPSCHITZ_KEYS = ("A", "B", "H")


# ------------------------------------------------------------------ Byers' test and the radius
def _norm2(M: np.ndarray) -> np.ndarray:
    """Spectral norms of a stack of matrices (... x p x q)."""
    if M.shape[-1] == 0 or M.shape[-2] == 0:
        return np.zeros(M.shape[:-2])
    return np.linalg.norm(M, ord=2, axis=(-2, -1))


def _sigma_min(M: np.ndarray) -> np.ndarray:
    return np.linalg.svd(M, compute_uv=False)[..., -1]


def _stack(A: Any) -> tuple[np.ndarray, bool]:
    A = np.asarray(A, dtype=float)
    one = A.ndim == 2
    A = A[None] if one else A
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise DimensionError(f"the test takes a square matrix or a stack of them; got shape {np.shape(A)}")
    return A, one


def _shifted(A: np.ndarray, decay: float | None) -> np.ndarray:
    return A if not decay else A + decay * np.eye(A.shape[-1])


def _clear(A: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Byers' test, batched: whether no ``sigma_min(A_i - j omega I)`` equals ``delta_i`` (for Hurwitz
    A_i: the stability radius exceeds delta_i), with the module's tolerances."""
    M, n, _ = A.shape
    eye = np.eye(n)
    d = delta[:, None, None]
    Hm = np.empty((M, 2 * n, 2 * n))
    Hm[:, :n, :n] = A
    Hm[:, :n, n:] = -d * eye
    Hm[:, n:, :n] = d * eye
    Hm[:, n:, n:] = -np.swapaxes(A, 1, 2)
    ev = np.linalg.eigvals(Hm)
    scale = (_norm2(A) + delta)[:, None]
    clear = ~(np.abs(ev.real) <= IMAG_TOL * scale).any(axis=1)
    clear &= _sigma_min(A) > delta  # omega = 0 directly
    near = (np.abs(ev.real) <= math.sqrt(IMAG_TOL) * scale) & clear[:, None]
    if near.any():  # a computed eigenvalue close to the axis: sigma_min there, directly
        cells, cols = np.nonzero(near)
        omega = ev.imag[cells, cols]
        S = _sigma_min(A[cells] - 1j * omega[:, None, None] * eye)
        bad = np.unique(cells[S <= delta[cells]])
        clear[bad] = False
    return clear


def _abscissa(A: np.ndarray) -> np.ndarray:
    return np.linalg.eigvals(A).real.max(axis=1)


def radius_exceeds(A: Any, delta: Any, *, decay: float | None = None) -> np.ndarray | bool:
    """Whether the complex stability radius of A (of ``A + decay I``) exceeds ``delta``: every
    complex perturbation E with ``||E||_2 <= delta`` leaves ``A + E`` Hurwitz (its eigenvalues left
    of ``-decay``).

    False for a matrix that is not Hurwitz itself. Byers' test at ``delta (1 + DELTA_MARGIN)``
    with the module's tolerance (:data:`IMAG_TOL`). ``A`` one matrix (a bool is returned) or a
    stack (one answer per matrix; ``delta`` a number or one per matrix).
    """
    A, one = _stack(A)
    A = _shifted(A, decay)
    delta = np.broadcast_to(np.asarray(delta, dtype=float), (A.shape[0],)).copy()
    if not np.isfinite(delta).all() or (delta < 0).any():
        raise ProblemError(f"delta must be finite numbers >= 0; got {shown(delta.tolist())}")
    ok = _abscissa(A) < 0
    if ok.any():
        ok[ok] = _clear(A[ok], delta[ok] * (1 + DELTA_MARGIN))
    return bool(ok[0]) if one else ok


def stability_radius(A: Any, *, decay: float | None = None) -> np.ndarray | float:
    """The complex stability radius ``min_omega sigma_min(A - j omega I)`` of a Hurwitz A (of
    ``A + decay I``): the largest delta :func:`radius_exceeds` clears, by bisection to
    :data:`RADIUS_RTOL` (a lower bound, to that precision). 0 for a matrix that is not Hurwitz."""
    A, one = _stack(A)
    r = _radius(_shifted(A, decay))
    return float(r[0]) if one else r


def _radius(A: np.ndarray, cleared: np.ndarray | None = None) -> np.ndarray:
    """:func:`stability_radius` of a stack; ``cleared``: a delta per matrix the test has cleared
    already (the bisection starts there)."""
    r = np.zeros(A.shape[0])
    ok = _abscissa(A) < 0
    if ok.any():
        As = A[ok]
        hi = np.minimum(_sigma_min(As), -_abscissa(As))  # omega = 0, and the shift onto the axis
        lo = np.zeros_like(hi) if cleared is None else np.minimum(np.asarray(cleared, dtype=float)[ok], hi)
        for _ in range(200):
            open_ = hi - lo > RADIUS_RTOL * hi
            if not open_.any():
                break
            mid = 0.5 * (lo + hi)
            c = _clear(As[open_], mid[open_] * (1 + DELTA_MARGIN))
            idx = np.flatnonzero(open_)
            lo[idx[c]] = mid[idx[c]]
            hi[idx[~c]] = mid[idx[~c]]
        r[ok] = lo
    return r


# ------------------------------------------------------------------ the plant family's bound
@dataclass(frozen=True)
class AffineFamily:
    """``A(w) = A0 + sum_k w_k A_k`` and likewise B and H (H0 the identity when the plant has none)."""

    A0: np.ndarray
    Ak: np.ndarray  # k x n x n
    B0: np.ndarray
    Bk: np.ndarray  # k x n x m
    H0: np.ndarray
    Hk: np.ndarray  # k x m' x n

    @property
    def k(self) -> int:
        """The number of parameters."""
        return self.Ak.shape[0]

    def at(self, W: np.ndarray):
        """The matrices A, B and H at the parameter points ``W`` (rows): three stacks."""

        def ev(M0, Mk):
            return M0[None] + np.tensordot(W, Mk, axes=(1, 0))

        return ev(self.A0, self.Ak), ev(self.B0, self.Bk), ev(self.H0, self.Hk)

    def closed_loops(self, W: np.ndarray, C: np.ndarray) -> np.ndarray:
        """The closed-loop matrices ``A - B C H`` at the parameter points ``W``."""
        A, B, H = self.at(W)
        return A - B @ C @ H


_NOT_AFFINE = object()


def _coefficients(spec: Any, k: int, name: str):
    """(M0, Mk) of one matrix spec, or _NOT_AFFINE (a callable or a batched spec other than Affine)."""
    if isinstance(spec, Affine):
        if spec.n_params == 0:
            return spec.M0, np.zeros((k,) + spec.M0.shape)
        if spec.n_params != k:
            raise DimensionError(
                f"{name} is affine in {spec.n_params} parameter(s) but the envelope maps to {k}; give one "
                "sensitivity matrix per parameter"
            )
        return spec.M0, spec.Mk
    if isinstance(spec, Stacked) or callable(spec):
        return _NOT_AFFINE
    M = _matrix(name, spec)
    return M, np.zeros((k,) + M.shape)


def affine_family(plant, k: int) -> AffineFamily | None:
    """The plant's coefficient matrices when A, B and H are each constant or :class:`Affine` in the k
    parameters (the paper's form, :meth:`Plant.affine`), also augmented with a compensator's state
    (:class:`~mecc_nlp.forms.compensator.Augmented`, a constant padding); None otherwise."""
    from mecc_nlp.forms.compensator import Augmented

    model = plant.model
    if model is not None:
        if not isinstance(model, Augmented):
            return None
        inner = affine_family(model.plant, k)
        if inner is None:
            return None
        nc = model.order

        def pad(M0, Mk, eye: bool):
            r, c = M0.shape
            P0 = np.zeros((r + nc, c + nc))
            P0[:r, :c] = M0
            if eye:
                P0[r:, c:] = np.eye(nc)
            Pk = np.zeros((Mk.shape[0], r + nc, c + nc))
            Pk[:, :r, :c] = Mk
            return P0, Pk

        A0, Ak = pad(inner.A0, inner.Ak, False)
        B0, Bk = pad(inner.B0, inner.Bk, True)
        H0, Hk = pad(inner.H0, inner.Hk, True)
        return AffineFamily(A0, Ak, B0, Bk, H0, Hk)
    parts = []
    for name, spec in (("A", plant.A), ("B", plant.B)):
        c = _coefficients(spec, k, name)
        if c is _NOT_AFFINE:
            return None
        parts.append(c)
    n = parts[0][0].shape[0]
    if plant.H is None:
        parts.append((np.eye(n), np.zeros((k, n, n))))
    else:
        c = _coefficients(plant.H, k, "H")
        if c is _NOT_AFFINE:
            return None
        parts.append(c)
    (A0, Ak), (B0, Bk), (H0, Hk) = parts
    if A0.shape != (n, n) or B0.shape[0] != n or H0.shape[1] != n:
        return None  # let the plant's own stack give the shape error
    return AffineFamily(A0, Ak, B0, Bk, H0, Hk)


def scheduled_family(plant):
    """For a scheduled gain's plant (:class:`~mecc_nlp.forms.schedule.Scheduled`: outputs
    ``phi(sigma) (x) H``) whose plant is affine in w with H constant and whose basis is the schedule's
    polynomial in coordinates: the family affine in ``p = (w, phi)`` (``A(w)``, ``B(w)``,
    ``H_t = sum_j phi_j (e_j (x) H)``), and the bound schedule; else None."""
    from mecc_nlp.forms.schedule import Scheduled

    model = plant.model
    if not isinstance(model, Scheduled):
        return None
    bound = model.bound
    if bound.schedule.basis is not None or any(j is None for j in bound.columns):
        return None  # a user's basis, or a computed variable: no range known for phi
    inner = affine_family(model.plant, model.k)
    if inner is None or np.any(inner.Hk):
        return None
    from mecc_nlp.forms.schedule import monomials

    J = len(monomials(len(bound.columns), int(bound.schedule.degree)))
    kw = inner.k
    mp, n = inner.H0.shape

    def pad(Mk):
        return np.concatenate([Mk, np.zeros((J,) + Mk.shape[1:])])

    H0 = np.zeros((J * mp, n))
    Hk = np.zeros((kw + J, J * mp, n))
    for j in range(J):
        Hk[kw + j, j * mp : (j + 1) * mp] = inner.H0
    return AffineFamily(inner.A0, pad(inner.Ak), inner.B0, pad(inner.Bk), H0, Hk), bound


def _power(a: np.ndarray, b: np.ndarray, e: int) -> tuple[np.ndarray, np.ndarray]:
    """The exact range of x^e over intervals [a, b]."""
    if e == 0:
        return np.ones_like(a), np.ones_like(b)
    pa, pb = a**e, b**e
    if e % 2:
        return pa, pb
    lo = np.where((a <= 0) & (b >= 0), 0.0, np.minimum(pa, pb))
    return lo, np.maximum(pa, pb)


def phi_range(bound, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval ranges of the schedule's monomials over cells (coordinates ``lo``..``hi``, M x d): each
    scaled variable's range is exact (affine in its coordinate), a power's and a product's follow by
    interval arithmetic (rigorous), widened by RANGE_ROUNDING for rounding. M x J each."""
    from mecc_nlp.forms.schedule import monomials

    cols = list(bound.columns)
    scale = 2.0 / (bound.hi - bound.lo)
    a = (lo[:, cols] - bound.lo) * scale - 1.0
    b = (hi[:, cols] - bound.lo) * scale - 1.0
    out_lo, out_hi = [], []
    for e in monomials(len(cols), int(bound.schedule.degree)):
        plo, phi = np.ones(lo.shape[0]), np.ones(lo.shape[0])
        for i, ei in enumerate(e):
            flo, fhi = _power(a[:, i], b[:, i], int(ei))
            cands = np.stack([plo * flo, plo * fhi, phi * flo, phi * fhi])
            plo, phi = cands.min(axis=0), cands.max(axis=0)
        out_lo.append(plo)
        out_hi.append(phi)
    plo, phi = np.stack(out_lo, axis=1), np.stack(out_hi, axis=1)
    pad = RANGE_ROUNDING * (np.maximum(np.abs(plo), np.abs(phi)) + 1.0)
    return plo - pad, phi + pad


def _vertices(dlo: np.ndarray, dhi: np.ndarray) -> np.ndarray:
    """The 2^k vertices of each parameter box [dlo_i, dhi_i]: M x 2^k x k."""
    M, k = dlo.shape
    bits = ((np.arange(2**k)[:, None] >> np.arange(k)[None, :]) & 1).astype(bool)
    return np.where(bits[None], dhi[:, None, :], dlo[:, None, :])


def affine_delta(
    family: AffineFamily,
    C: np.ndarray,
    Wc: np.ndarray,
    dlo: np.ndarray,
    dhi: np.ndarray,
    scale: np.ndarray | None = None,
) -> np.ndarray:
    """An upper bound of ``||D^-1 (A_cl(w_c + d) - A_cl(w_c)) D||_2`` over ``dlo <= d <= dhi``, per row
    of Wc (``D = diag(scale_i)``, one row of ``scale`` per cell; default the identity).

    With ``Bc = B(w_c)``, ``Hc = H(w_c)`` and ``dB = sum d_k B_k`` (likewise dA, dH),
    ``A_cl(w_c + d) - A_cl(w_c) = sum_k d_k L_k - dB C dH``, ``L_k = A_k - B_k C Hc - Bc C H_k``
    (each matrix scaled: ``D^-1 A_k D``, ``D^-1 B_k``, ``H_k D``).
    The norm of the linear part is convex in d, so its maximum over the box is attained at a vertex:
    the exact maximum over the 2^k vertices (k <= MAX_VERTEX_PARAMS; beyond, ``sum h_k ||L_k||``
    with ``h_k = max(|dlo_k|, |dhi_k|)``). The quadratic part is bounded by the smaller of
    ``sum_kl h_k h_l ||B_k C H_l||`` and ``max_vertex ||dB C|| max_vertex ||dH||``. Every norm is a
    spectral norm; the sum is inflated by BOUND_ROUNDING for their rounding.
    """
    t = _affine_terms(family, C, Wc, dlo, dhi, scale)
    return (t.lin + t.quad) * (1 + BOUND_ROUNDING) + t.rounding


@dataclass(frozen=True)
class _Terms:
    """The pieces of the affine bound over a stack of cells (scaled coordinates)."""

    L: np.ndarray  # M x k x n x n: the linear part's coefficient matrices L_k
    V: np.ndarray | None  # M x 2^k x k: the parameter box's vertices (None beyond MAX_VERTEX_PARAMS)
    h: np.ndarray  # M x k: max(|dlo|, |dhi|)
    lin: np.ndarray  # M: the bound on ||sum d_k L_k||
    quad: np.ndarray  # M: the bound on ||dB C dH|| (the product term)
    rounding: np.ndarray  # M: the centre's closed loop's rounding, as a perturbation
    rounding_L: np.ndarray  # M: sum_k h_k times the rounding of L_k


def _affine_terms(family, C, Wc, dlo, dhi, scale) -> _Terms:
    k = family.k
    M = Wc.shape[0]
    n = family.A0.shape[0]
    if k == 0:
        z = np.zeros(M)
        return _Terms(np.zeros((M, 0, n, n)), np.zeros((M, 1, 0)), np.zeros((M, 0)), z, z, z, z)
    s = np.ones((M, n)) if scale is None else np.asarray(scale, dtype=float)
    _, Bc, Hc = family.at(Wc)
    Ak = family.Ak[None] * (s[:, None, None, :] / s[:, None, :, None])  # M x k x n x n
    Bk = family.Bk[None] / s[:, None, :, None]
    Hk = family.Hk[None] * s[:, None, None, :]
    Bc, Hc = Bc / s[:, :, None], Hc * s[:, None, :]
    BkC = Bk @ C  # M x k x n x m'
    L = Ak - BkC @ Hc[:, None] - (Bc @ C)[:, None] @ Hk
    h = np.maximum(np.abs(dlo), np.abs(dhi))
    V = None
    if k <= MAX_VERTEX_PARAMS:
        V = _vertices(dlo, dhi)  # M x 2^k x k
        lin = _norm2(np.einsum("mvk,mkab->mvab", V, L)).max(axis=1)
        dBC = _norm2(np.einsum("mvk,mkab->mvab", V, BkC)).max(axis=1)
        dH = _norm2(np.einsum("mvk,mkab->mvab", V, Hk)).max(axis=1)
    else:
        lin = np.einsum("mk,mk->m", h, _norm2(L))
        dBC = np.einsum("mk,mk->m", h, _norm2(BkC))
        dH = np.einsum("mk,mk->m", h, _norm2(Hk))
    N = _norm2(BkC[:, :, None] @ Hk[:, None])  # M x k x k: ||B_k C H_l||
    quad = np.minimum(np.einsum("mk,mkl,ml->m", h, N, h), dBC * dH)
    # the centre's closed loop is itself computed in floating point: its rounding, as a perturbation
    A0 = family.A0[None] * (s[:, None, :] / s[:, :, None])
    nC = _norm2(C)
    terms = _norm2(A0) + np.einsum("mk,mk->m", np.abs(Wc), _norm2(Ak)) + _norm2(Bc) * nC * _norm2(Hc)
    eps = ROUNDING_ABS * (n + C.shape[0] + C.shape[1]) * np.finfo(float).eps
    sizes = _norm2(Ak) + _norm2(Bk) * nC * _norm2(Hc)[:, None] + (_norm2(Bc) * nC)[:, None] * _norm2(Hk)
    return _Terms(L, V, h, lin, quad, eps * terms, eps * np.einsum("mk,mk->m", h, sizes))


# ------------------------------------------------------------------ the structured test (a common Lyapunov function)
def _take(t: _Terms, mask: np.ndarray) -> _Terms:
    V = None if t.V is None else t.V[mask]
    return _Terms(t.L[mask], V, t.h[mask], t.lin[mask], t.quad[mask], t.rounding[mask], t.rounding_L[mask])


def lyapunov_solve(A: np.ndarray) -> np.ndarray:
    """Per matrix of a stack (M x n x n, Hurwitz), the symmetric P with ``A' P + P A = -I``: a batched
    Kronecker solve ``(I (x) A' + A' (x) I) vec P = -vec I`` up to KRONECKER_MAX_N states, scipy's
    Bartels-Stewart per matrix beyond. Its accuracy matters for how many cells are proved, not for the
    proof: :func:`lyapunov_bound` uses the computed P as it is."""
    M, n, _ = A.shape
    if n <= KRONECKER_MAX_N:
        eye = np.eye(n)
        At = np.swapaxes(A, 1, 2)
        K = np.einsum("ij,mkl->mikjl", eye, At).reshape(M, n * n, n * n)
        K += np.einsum("mij,kl->mikjl", At, eye).reshape(M, n * n, n * n)
        rhs = np.broadcast_to(-eye.reshape(1, n * n, 1), (M, n * n, 1))
        try:
            P = np.linalg.solve(K, rhs).reshape(M, n, n)
        except np.linalg.LinAlgError:
            P = np.stack([_lyap1(a) for a in A])
    else:
        P = np.stack([_lyap1(a) for a in A])
    return 0.5 * (P + np.swapaxes(P, 1, 2))  # exactly symmetric


def _lyap1(A: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_continuous_lyapunov

    try:
        return solve_continuous_lyapunov(A.T, -np.eye(A.shape[0]))
    except (ValueError, np.linalg.LinAlgError):
        return np.full(A.shape, np.nan)


def lyapunov_bound(Ash: np.ndarray, terms: _Terms, P: np.ndarray | None = None) -> np.ndarray:
    """Per cell, an upper bound of ``lambda_max(A(w)' P + P A(w))`` over the cell's parameter box, P
    from :func:`lyapunov_solve` at the (scaled, shifted) centre ``Ash``, less the rounding allowance;
    +inf where P is not positive definite. A value < 0 proves every ``A(w)`` of the cell Hurwitz (a
    common quadratic Lyapunov function ``x' P x``).

    ``A(w) = Ash + sum_k d_k L_k + R(d)``, ``||R|| <= q`` (the product term, ``terms.quad``), so
    ``A(w)' P + P A(w) = S(d) + R' P + P R`` with ``S(d) = A_L(d)' P + P A_L(d)`` affine in d:
    ``lambda_max(S(d))`` is convex, its maximum over the box at a vertex, and ``||R' P + P R|| <=
    2 ||P|| q``. The bound is ``max_v lambda_max(S(d_v)) + 2 ||P|| (q + e)`` (e: the rounding of the
    centre's loop and of the L_k) ``+ LYAP_TOL (||S(d_v)|| + 2 ||P|| ||A_L(d_v)||)`` for the rounding
    of the products and the eigenvalues. Beyond MAX_VERTEX_PARAMS parameters
    ``lambda_max(S(0)) + sum_k h_k ||L_k' P + P L_k||`` stands for the vertex maximum.
    """
    M, n, _ = Ash.shape
    if P is None:
        P = lyapunov_solve(Ash)
    out = np.full(M, np.inf)
    finite = np.isfinite(P).reshape(M, -1).all(axis=1)
    if not finite.any():
        return out
    idx = np.flatnonzero(finite)
    P = P[idx]
    evP = np.linalg.eigvalsh(P)
    nP = np.abs(evP).max(axis=1) * (1 + LYAP_TOL)
    pd = evP.min(axis=1) > LYAP_TOL * nP
    L, V = terms.L[idx], None if terms.V is None else terms.V[idx]
    if V is not None:
        Av = Ash[idx, None] + np.einsum("mvk,mkab->mvab", V, L)  # M x 2^k x n x n
    else:
        Av = Ash[idx, None]
    G = P[:, None] @ Av
    S = G + np.swapaxes(G, 2, 3)  # exactly symmetric
    sane = np.isfinite(S).all(axis=(1, 2, 3))  # (an overflow: no proof)
    pd &= sane
    S[~sane] = 0.0
    ev = np.linalg.eigvalsh(S)
    top = ev[..., -1] + LYAP_TOL * (np.abs(ev).max(axis=-1) + 2 * nP[:, None] * _norm2(Av))
    top = top.max(axis=1)
    if V is None and L.shape[1]:
        GL = P[:, None] @ L
        top = top + np.einsum("mk,mk->m", terms.h[idx], _norm2(GL + np.swapaxes(GL, 2, 3)))
    e = terms.quad[idx] + terms.rounding[idx] + terms.rounding_L[idx] + BOUND_ROUNDING * terms.lin[idx]
    top = top + 2 * nP * e * (1 + BOUND_ROUNDING)
    out[idx] = np.where(pd, top, np.inf)
    return out


def balancing(A: np.ndarray) -> np.ndarray:
    """Per matrix of a stack, a diagonal similarity ``D = diag(s)`` of powers of two that balances it
    (LAPACK's gebal, without permutations): ``D^-1 A D`` has the same eigenvalues and is usually
    much nearer normal, so its stability radius is larger. Powers of two scale exactly in floating
    point, so the scaled family is the same family to the last bit."""
    from scipy.linalg import matrix_balance

    out = np.ones(A.shape[:2])
    for i in range(A.shape[0]):
        try:
            _, (s, _) = matrix_balance(A[i], permute=False, separate=True)
        except (ValueError, np.linalg.LinAlgError):
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.rint(np.log2(s))
        out[i] = np.where(np.isfinite(e), np.exp2(np.clip(e, -300, 300)), 1.0)
    return out


# ------------------------------------------------------------------ the result
def _interval(lo: float, hi: float, unit: str) -> str:
    """``290-323.8 kt``: as many digits as tell the ends apart (format_point's for a wide interval)."""
    if hi - lo <= 0 or abs(hi - lo) >= 1e-3 * max(abs(lo), abs(hi), 1e-300) and max(abs(lo), abs(hi)) >= 100:
        return f"{format_point([lo], [''])}-{format_point([hi], [unit])}"
    sig = min(15, max(4, math.ceil(math.log10(max(abs(lo), abs(hi)) / (hi - lo))) + 2))
    return f"{lo:,.{sig}g}-{hi:,.{sig}g} {unit}".rstrip()


@dataclass(frozen=True)
class Cell:
    """One cell of the cover: its box in envelope coordinates and what was found there."""

    lo: tuple
    hi: tuple
    centre: tuple
    status: str  # "certified", "uncertified", "unstable", "unexamined"
    delta: float | None = None  # the bound on ||A_cl(w) - A_cl(w_c)|| over the cell
    radius: float | None = None  # the stability radius at the centre (not computed where the Lyapunov test proved)
    abscissa: float | None = None  # max Re eig at the centre (of A_cl + decay I)
    test: str | None = None  # a certified cell: "radius" (delta < r) or "lyapunov" (the vertex test)
    lyapunov: float | None = None  # the vertex test's bound on lambda_max(A(w)' P + P A(w)) (< 0)

    @property
    def ratio(self) -> float | None:
        """delta / r (< 1 on a cell the radius test proved; None on one the Lyapunov test proved, where the
        radius is not computed: it is below delta there)."""
        if self.delta is None or self.radius is None:
            return None
        return math.inf if self.radius <= 0 else self.delta / self.radius

    def contains(self, point: Sequence[float]) -> bool:
        """Whether the point lies in the cell's box (bounds included)."""
        return all(lo <= x <= hi for lo, x, hi in zip(self.lo, point, self.hi))

    def box(self, units: Sequence[str]) -> str:
        """``290-323.8 kt by 20,000-24,000 ft``."""
        return " by ".join(_interval(lo, hi, u) for lo, hi, u in zip(self.lo, self.hi, units))

    def to_dict(self) -> dict:
        """The cell as plain JSON types (non-finite numbers as None)."""

        def num(x):
            return None if x is None or not np.isfinite(x) else float(x)

        return {
            "lo": [float(v) for v in self.lo],
            "hi": [float(v) for v in self.hi],
            "centre": [float(v) for v in self.centre],
            "status": self.status,
            "delta": num(self.delta),
            "radius": num(self.radius),
            "ratio": num(self.ratio),
            "max_real_eig_centre": num(self.abscissa),
            "test": self.test,
            "lyapunov": num(self.lyapunov),
        }


@dataclass(frozen=True)
class Certificate:
    """What :func:`certify` proved (or estimated) over the envelope box.

    ``certified``: every cell of a cover of the box was proved (no unstable centre, none left);
    ``rigorous``: the bound used is a proof under ``assumption`` (else an estimate, labelled).
    """

    certified: bool
    rigorous: bool
    assumption: str
    basis: str  # the short label: "affine family, monotone envelope map"
    decay: float | None
    cells: int  # examined
    budget: int
    certified_cells: tuple = field(repr=False)
    uncertified_cells: tuple = field(repr=False)
    unstable_cells: tuple = field(repr=False)
    seconds: float = 0.0
    stopped: str = ""  # "", "budget", "time", "unstable"
    names: tuple = ()
    units: tuple = ()

    @property
    def worst(self) -> Cell | None:
        """The cell proved by the radius test with the largest delta / r (the least room)."""
        cells = [c for c in self.certified_cells if c.test != "lyapunov"]
        if not cells:
            return None
        return max(cells, key=lambda c: c.ratio)

    @property
    def worst_lyapunov(self) -> Cell | None:
        """The cell proved by the structured (vertex) test with the least room: the largest bound on
        ``lambda_max(A(w)' P + P A(w))`` (< 0; ``A_c' P + P A_c = -I`` at its centre)."""
        cells = [c for c in self.certified_cells if c.test == "lyapunov"]
        if not cells:
            return None
        return max(cells, key=lambda c: c.lyapunov)

    @property
    def n_lyapunov(self) -> int:
        """Cells proved by the structured test (a common Lyapunov function) the radius test could not."""
        return sum(1 for c in self.certified_cells if c.test == "lyapunov")

    @property
    def n_radius(self) -> int:
        """Cells proved by the radius test (delta < r)."""
        return len(self.certified_cells) - self.n_lyapunov

    @property
    def worst_ratio(self) -> float | None:
        """The worst cell's ratio of its bound to its stability radius (below 1: certified), or None."""
        w = self.worst
        return None if w is None else w.ratio

    def _what(self) -> str:
        return "stable" if not self.decay else f"decays at rate >= {self.decay:g} 1/s"

    def _label(self) -> str:
        kind = "rigorous" if self.rigorous else "an estimate, not a proof"
        text = f"{kind}: {self.basis}; {self.cells:,} cell{'s' if self.cells != 1 else ''}, {self.seconds:.2g} s"
        if self.n_lyapunov:
            text += (
                f"; {self.n_radius:,} cell{'s' if self.n_radius != 1 else ''} proved by the stability radius, "
                f"{self.n_lyapunov:,} by a common Lyapunov function"
            )
        return text

    def describe(self, limit: int = 8) -> str:
        """One paragraph: the verdict, its basis, the cells it could not certify."""
        if self.certified:
            w, v = self.worst, self.worst_lyapunov
            tail = f"; worst delta/r {w.ratio:.4f} on {w.box(self.units)}" if w is not None else ""
            if v is not None:
                tail += f"; least Lyapunov room {v.lyapunov:.4g} on {v.box(self.units)}"
            return f"certified {self._what()} on the whole envelope ({self._label()}){tail}"
        lines = []
        if self.unstable_cells:
            c = self.unstable_cells[0]
            where = format_point(c.centre, self.units)
            if self.decay:
                lines.append(
                    f"not certified: decay rate below {self.decay:g} 1/s at {where} (max Re(eig) "
                    f"{c.abscissa - self.decay:+.4g}; cell {c.box(self.units)})"
                )
            else:
                lines.append(
                    f"not certified: unstable at {where} (max Re(eig) {c.abscissa:+.4g}; cell {c.box(self.units)})"
                )
        else:
            why = {"budget": f"within the budget of {self.budget:,} cells", "time": "within the time limit"}
            lines.append(
                f"not certified: {len(self.uncertified_cells):,} cell(s) could not be certified "
                f"{why.get(self.stopped, '')}".rstrip()
            )
        lines[0] += f" ({self._label()})"
        rest = [c for c in self.uncertified_cells]
        if rest:
            lines.append("cells not certified:" if self.unstable_cells else "they are:")
            for c in rest[:limit]:
                extra = f"delta/r {c.ratio:.3g}" if c.ratio is not None else "not examined"
                lines.append(f"  {c.box(self.units)} ({extra})")
            if len(rest) > limit:
                lines.append(f"  ... and {len(rest) - limit:,} more")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """The certificate as plain JSON types (the CLI's ``certificate`` object)."""
        w = self.worst
        return {
            "certified": bool(self.certified),
            "rigorous": bool(self.rigorous),
            "assumption": self.assumption,
            "basis": self.basis,
            "decay": self.decay,
            "cells": int(self.cells),
            "budget": int(self.budget),
            "stopped": self.stopped,
            "seconds": float(self.seconds),
            "coordinates": list(self.names),
            "units": list(self.units),
            "worst_ratio": None if w is None or w.ratio is None else float(w.ratio),
            "worst_cell": None if w is None else w.to_dict(),
            "n_radius": self.n_radius,
            "n_lyapunov": self.n_lyapunov,
            "worst_lyapunov_cell": None if self.worst_lyapunov is None else self.worst_lyapunov.to_dict(),
            "n_certified": len(self.certified_cells),
            "n_uncertified": len(self.uncertified_cells),
            "n_unstable": len(self.unstable_cells),
            "unstable_cells": [c.to_dict() for c in self.unstable_cells],
            "uncertified_cells": [c.to_dict() for c in self.uncertified_cells],
            "certified_cells": [[list(map(float, c.lo)), list(map(float, c.hi))] for c in self.certified_cells],
            "describe": self.describe(),
        }


# ------------------------------------------------------------------ options
def _whole(name: str, value: Any, least: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise OptionError(f"{name} must be a whole number >= {least}; got {shown(value)}")
    return int(value)


def _rate(name: str, value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise OptionError(f"{name} must be a rate >= 0 (1/s) or None; got {shown(value)}")
    if not (np.isfinite(value) and value >= 0):
        raise OptionError(f"{name} must be a finite rate >= 0 (1/s); got {shown(value)}")
    return float(value) or None


def _lipschitz(value: Any):
    """None; a closed-loop bound L; or {"A": L_A, "B": L_B, "H": L_H} (missing keys: 0). Each bound is
    a number (for the Euclidean norm of the change of w) or one number per parameter (a tuple: the
    bound ``sum_k L_k |w_k - w'_k|``)."""
    if value is None:
        return None

    def number(key, x):
        if (
            isinstance(x, bool)
            or not isinstance(x, (int, float, np.integer, np.floating))
            or not (np.isfinite(x) and x >= 0)
        ):
            raise OptionError(
                f"the Lipschitz bound{key} must be a finite number >= 0 (or one per parameter); got {shown(x)}"
            )
        return float(x)

    def bound(key, x):
        if isinstance(x, (list, tuple, np.ndarray)):
            if len(x) == 0:
                raise OptionError(f"the Lipschitz bound{key} per parameter needs one number per parameter; got none")
            return tuple(number(key, v) for v in x)
        return number(key, x)

    if isinstance(value, dict):
        bad = sorted(set(map(str, value)) - set(LIPSCHITZ_KEYS))
        if bad:
            raise OptionError(
                f"a per-matrix Lipschitz bound takes the keys A, B, H (the plant's matrices); got {', '.join(bad)}"
            )
        return {k: bound(f" of {k}", value.get(k, 0.0)) for k in LIPSCHITZ_KEYS}
    return bound("", value)


def _text(L) -> str:
    return f"{L:g}" if isinstance(L, float) else "(" + ", ".join(f"{v:g}" for v in L) + ") per parameter"


def _spread(L, h: np.ndarray) -> np.ndarray:
    """The bound ``L ||h||_2`` (a number) or ``sum_k L_k h_k`` (one per parameter) per row of h."""
    if isinstance(L, float):
        return L * np.linalg.norm(h, axis=1)
    return h @ np.asarray(L)


def _initial(initial: Any, d: int) -> list[int]:
    if initial is None:
        return [DEFAULT_INITIAL] * d
    given = [initial] * d if np.isscalar(initial) else list(initial)
    if len(given) != d:
        raise DimensionError(f"initial needs one count of cells per envelope coordinate ({d}); got {len(given)}")
    return [_whole("initial (cells per coordinate)", k) for k in given]


# ------------------------------------------------------------------ the cells' bounds
def _corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """M x 2^d x d corners of the boxes."""
    return _vertices(lo, hi)


def _lattice(lo: np.ndarray, hi: np.ndarray, seed: int) -> np.ndarray:
    """Sample points of each box for the estimates: a 3^d lattice (corners, edge and face midpoints,
    centre; 2^d corners beyond 5 coordinates) and ESTIMATE_RANDOM random points: M x P x d."""
    M, d = lo.shape
    if d <= 5:
        t = np.array(np.meshgrid(*[[0.0, 0.5, 1.0]] * d, indexing="ij")).reshape(d, -1).T
    else:
        t = ((np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1).astype(float)
    rng = np.random.default_rng(seed)
    t = np.vstack([t, rng.random((ESTIMATE_RANDOM, d))])
    return lo[:, None, :] + t[None] * (hi - lo)[:, None, :]


class _Bounder:
    """delta per cell, and how it is known (rigorous or estimated)."""

    def __init__(self, problem, C: np.ndarray, lipschitz):
        self.problem, self.C = problem, C
        self.env = problem.envelope
        k = problem.points.w.shape[1]
        self.family = affine_family(problem.plant, k)
        self.schedule = None
        if self.family is None:
            sched = scheduled_family(problem.plant)
            if sched is not None:
                self.family, self.schedule = sched
        self.lipschitz = lipschitz
        if lipschitz is None and self.family is None:
            declared = getattr(problem.plant.model, "lipschitz", None)
            self.lipschitz = _lipschitz(declared) if declared is not None else None
        self.needs_range = self.family is not None or self.lipschitz is not None
        env = self.env
        if not self.needs_range:
            self.range_rigorous, range_text = True, ""
        elif env.w_bounds is not None:
            self.range_rigorous, range_text = True, "the envelope's declared w_bounds"
        elif env.monotone:
            self.range_rigorous, range_text = True, "monotone envelope map"
        else:
            self.range_rigorous, range_text = False, "envelope map's range sampled"
        if self.schedule is not None:
            fam = "scheduled gain, affine family"
            fam_long = (
                "the plant is affine in w with H constant and the gain a polynomial schedule in coordinates, so "
                "the closed loop is affine in (w, phi), phi the schedule's monomials (their range over a cell by "
                "interval arithmetic), and the bound on ||A_cl - A_cl(centre)||_2 is exact arithmetic on its "
                "coefficient matrices"
            )
            self.family_rigorous = True
        elif self.family is not None:
            fam = "affine family"
            fam_long = (
                "the family is affine in w (A, B, H each constant or Affine), so the bound on "
                "||A_cl(w) - A_cl(w_c)||_2 is exact arithmetic on its coefficient matrices"
            )
            self.family_rigorous = True
        elif self.lipschitz is not None:
            L = self.lipschitz
            for v in L.values() if isinstance(L, dict) else (L,):
                if not isinstance(v, float) and len(v) != k:
                    raise DimensionError(
                        f"a Lipschitz bound per parameter needs {k} numbers (one per parameter of w); got {len(v)}"
                    )
            if isinstance(L, dict):
                text = ", ".join(f"L_{key} = {_text(v)}" for key, v in L.items())
                fam = f"Lipschitz bound ({text})"
                fam_long = (
                    f"the plant family's matrices are Lipschitz in w with {text} as given (a number: for the "
                    "Euclidean norm of the change of w; per parameter: sum_k L_k |dw_k|; a matrix not given: 0, "
                    "i.e. constant), so ||A_cl(w) - A_cl(w_c)||_2 <= e_A + ||C|| (e_B (||H_c|| + e_H) + ||B_c|| e_H), "
                    "e_M the bound of matrix M over the cell"
                )
            else:
                fam = f"Lipschitz bound L = {_text(L)}"
                fam_long = f"||A_cl(w) - A_cl(w')||_2 <= L ||w - w'|| with L = {_text(L)} as given, for this gain"
            self.family_rigorous = True
        else:
            fam = "non-affine family, delta sampled"
            fam_long = (
                f"the family is not affine and no Lipschitz bound was given, so delta is the largest "
                f"||A_cl - A_cl(w_c)||_2 at a 3^d lattice and {ESTIMATE_RANDOM} random points of each cell, "
                f"times {ESTIMATE_SAFETY:g}"
            )
            self.family_rigorous = False
        self.rigorous = self.family_rigorous and self.range_rigorous
        range_long = {
            "the envelope's declared w_bounds": "the range of w over a cell is the envelope's w_bounds, as declared",
            "monotone envelope map": (
                "the envelope declares to_w monotone in each coordinate, so the range of w over a cell is "
                "spanned by its corners"
            ),
            "envelope map's range sampled": (
                "the envelope map is not declared monotone (Envelope(monotone=True)) and has no w_bounds, so the "
                f"range of w over a cell is sampled (a 3^d lattice and {ESTIMATE_RANDOM} random points)"
            ),
            "": "",
        }[range_text]
        self.basis = ", ".join(x for x in (fam, range_text) if x)
        self.assumption = (
            ("Rigorous: " if self.rigorous else "An estimate, not a proof: ")
            + "; ".join(x for x in (fam_long, range_long) if x)
            + "; and every matrix within the complex stability radius of a Hurwitz matrix is Hurwitz (Byers' "
            f"Hamiltonian test, eigenvalues with |Re| <= {IMAG_TOL:g} (||A||_2 + delta) counted imaginary, run at "
            f"delta (1 + {DELTA_MARGIN:g}))"
            + (
                "; or, for a cell the radius test leaves, the common quadratic Lyapunov function x' P x "
                "(A_c' P + P A_c = -I at the balanced centre, P > 0): lambda_max(A(w)' P + P A(w)) is at most its "
                "convex affine part's maximum over the parameter box's vertices plus 2 ||P|| times the product "
                f"term's bound, with a rounding allowance of {LYAP_TOL:g} (||S|| + 2 ||P|| ||A||), and < 0 proves "
                "every loop of the cell Hurwitz"
                if self.family is not None
                else ""
            )
            + "."
        )

    def closed(self, W: np.ndarray) -> np.ndarray:
        if self.family is not None:
            return self.family.closed_loops(W, self.C)
        return self.problem.plant.closed_loops(W, self.C)

    def parameters(self, X: np.ndarray) -> np.ndarray:
        """The family's parameters at coordinates X: w, or for a scheduled gain (w, phi)."""
        W = self.env.parameters(X)
        if self.schedule is None:
            return W
        kw = self.problem.plant.model.k
        return np.concatenate([W[:, :kw], self.schedule.phi(X)], axis=1)

    def w_range(self, lo, hi, Wc, seed):
        env = self.env
        M = lo.shape[0]
        if env.w_bounds is not None:
            try:
                out = env.w_bounds(lo.copy(), hi.copy())
                wlo, whi = (np.asarray(v, dtype=float) for v in out)
            except MeccError:
                raise
            except Exception as exc:
                raise ProblemError(
                    f"the envelope's w_bounds(lo, hi) must return (w_lo, w_hi), two M x k arrays; it raised "
                    f"{type(exc).__name__}: {exc}"
                ) from exc
            wlo, whi = wlo.reshape(M, -1), whi.reshape(M, -1)
            if wlo.shape != Wc.shape or whi.shape != Wc.shape:
                raise DimensionError(
                    f"the envelope's w_bounds must return two {M} x {Wc.shape[1]} arrays; got shapes {wlo.shape}, "
                    f"{whi.shape}"
                )
            if not (np.isfinite(wlo).all() and np.isfinite(whi).all()) or (wlo > whi).any():
                raise ProblemError(
                    "the envelope's w_bounds must return finite ranges w_lo <= w_hi for every cell; got "
                    + (
                        "non-finite values"
                        if not (np.isfinite(wlo).all() and np.isfinite(whi).all())
                        else "w_lo > w_hi"
                    )
                )
        else:
            if env.monotone:
                P = _corners(lo, hi)
            else:
                P = _lattice(lo, hi, seed)
            Wp = self.env.parameters(P.reshape(-1, P.shape[2])).reshape(M, P.shape[1], -1)
            wlo, whi = Wp.min(axis=1), Wp.max(axis=1)
            if not env.monotone:
                wlo, whi = np.minimum(wlo, Wc), np.maximum(whi, Wc)
        scale = np.maximum(np.abs(wlo), np.abs(whi)) + 1.0
        outside = ((Wc < wlo - 1e-12 * scale) | (Wc > whi + 1e-12 * scale)).any(axis=1)
        if outside.any():
            i = int(np.argmax(outside))
            how = "the corners' range (declared monotone)" if env.w_bounds is None else "the range its w_bounds give"
            raise ProblemError(
                f"the envelope's to_w at the centre of the cell {format_point(lo[i], env.units)} to "
                f"{format_point(hi[i], env.units)} lies outside {how}: w = {Wc[i].tolist()}, range "
                f"{wlo[i].tolist()}..{whi[i].tolist()}; the declaration is wrong: fix Envelope(monotone=..., "
                "w_bounds=...)"
            )
        pad = RANGE_ROUNDING * (np.maximum(np.abs(wlo), np.abs(whi)) + 1.0)
        return np.minimum(wlo, Wc) - pad, np.maximum(whi, Wc) + pad

    def delta(self, lo, hi, Xc, Wc, Ac, seed, scale) -> np.ndarray:
        """The bound on ``||D^-1 (A_cl(w) - A_cl(w_c)) D||_2`` over each cell, ``D = diag(scale)``."""
        return self.bounds(lo, hi, Xc, Wc, Ac, seed, scale)[0]

    def bounds(self, lo, hi, Xc, Wc, Ac, seed, scale) -> tuple[np.ndarray, _Terms | None]:
        """delta per cell, and for an affine family the terms of its bound (for the structured test)."""
        if self.schedule is not None:  # p = (w, phi): w's range from the envelope, phi's by intervals
            kw = self.problem.plant.model.k
            We = self.env.parameters(Xc)
            wlo, whi = self.w_range(lo, hi, We, seed)
            plo, phi = phi_range(self.schedule, lo, hi)
            plo, phi = np.minimum(plo, Wc[:, kw:]), np.maximum(phi, Wc[:, kw:])
            wlo = np.concatenate([wlo[:, :kw], plo], axis=1)
            whi = np.concatenate([whi[:, :kw], phi], axis=1)
            t = _affine_terms(self.family, self.C, Wc, wlo - Wc, whi - Wc, scale)
            return (t.lin + t.quad) * (1 + BOUND_ROUNDING) + t.rounding, t
        if self.family is not None:
            wlo, whi = self.w_range(lo, hi, Wc, seed)
            t = _affine_terms(self.family, self.C, Wc, wlo - Wc, whi - Wc, scale)
            return (t.lin + t.quad) * (1 + BOUND_ROUNDING) + t.rounding, t
        if self.lipschitz is not None:  # the constants are for the unscaled norm: times cond(D)
            wlo, whi = self.w_range(lo, hi, Wc, seed)
            h = np.maximum(Wc - wlo, whi - Wc)
            L = self.lipschitz
            if isinstance(L, dict):
                _, Bc, Hc = self.problem.plant.stack(Wc)
                nC = float(_norm2(self.C))
                eA, eB, eH = (_spread(L[key], h) for key in LIPSCHITZ_KEYS)
                d = eA + nC * (eB * (_norm2(Hc) + eH) + _norm2(Bc) * eH)
            else:
                d = _spread(L, h)
            return d * (scale.max(axis=1) / scale.min(axis=1)) * (1 + BOUND_ROUNDING) + _rounding(Ac, scale), None
        P = _lattice(lo, hi, seed)
        M, S, dd = P.shape
        Wp = self.parameters(P.reshape(-1, dd))
        Ap = self.closed(Wp).reshape(M, S, *Ac.shape[1:])
        _finite(Ap.reshape(M * S, *Ac.shape[1:]), P.reshape(-1, dd), self.env)
        E = (Ap - Ac[:, None]) * (scale[:, None, None, :] / scale[:, None, :, None])
        return ESTIMATE_SAFETY * _norm2(E).max(axis=1) + _rounding(Ac, scale), None


def _rounding(Ac: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """ROUNDING_ABS n eps ||D^-1 A_c D||: the rounding of the centre's loop as a perturbation (for a family
    that is not affine, whose terms are not known), so that a loop whose eigenvalue rounding put on the
    wrong side of the axis is never cleared."""
    n = Ac.shape[1]
    return ROUNDING_ABS * n * np.finfo(float).eps * _norm2(Ac * (scale[:, None, :] / scale[:, :, None]))


def _floats(x) -> tuple:
    return tuple(float(v) for v in x)


def _finite(Acl: np.ndarray, X: np.ndarray, env) -> None:
    bad = ~np.isfinite(Acl).reshape(Acl.shape[0], -1).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ProblemError(
            f"the plant is not finite at {format_point(X[i], env.units)} (A, B or H has a NaN or Inf entry there); "
            "check the plant's model over the whole envelope"
        )


# ------------------------------------------------------------------ the cover
def certifiable(problem: object) -> None:
    """Refuse (:class:`ProblemError`) a problem the certificate cannot take: not a Problem, without an
    envelope, or in discrete time (continuous time only for now)."""
    from mecc_nlp.model.problem import Problem

    if not isinstance(problem, Problem):
        raise ProblemError(f"certify needs a mecc_nlp.Problem (or a Result) first; got {type(problem).__name__}")
    if problem.envelope is None:
        raise ProblemError(
            "certify needs a problem with an envelope (the region to certify); this one has design points only, "
            "which the post-check already covers: give the problem an Envelope"
        )
    if problem.discrete:
        raise ProblemError(
            f"the envelope certificate is for continuous time only for now; this problem is discrete-time "
            f"(dt = {problem.dt:g} s: stability is the unit circle). Certify the continuous plant's design, or "
            "rely on the post-check's grid"
        )


def certify(
    problem: Problem | Result,
    C: Any = None,
    *,
    decay: float | None = None,
    budget: int = DEFAULT_BUDGET,
    initial: int | Sequence[int] | None = None,
    time_limit: float | None = None,
    lipschitz: Any = None,
) -> Certificate:
    """Prove the closed loop of gain C stable (or decaying at rate ``decay``) on the whole envelope box.

    Parameters
    ----------
    problem : Problem or Result
        A continuous-time problem with an envelope; a :class:`~mecc_nlp.Result` stands for its
        problem and gain.
    C : array_like, m x m', optional
        The gain (a Result's by default).
    decay : float, optional
        Require every eigenvalue's real part below ``-decay`` (``A_cl + decay I`` Hurwitz).
    budget : int
        Cells examined at most (default :data:`DEFAULT_BUDGET`).
    initial : int or sequence of int
        Cells per coordinate of the starting grid (default 2).
    time_limit : float, optional
        Seconds at most; cells left then are reported not certified.
    lipschitz : float or dict, optional
        For a family that is not affine: ``||A_cl(w) - A_cl(w')||_2 <= L ||w - w'||`` (a number, for
        this gain), or per matrix ``{"A": L_A, "B": L_B, "H": L_H}`` (missing: 0). A plant model may
        declare the dict as its attribute ``lipschitz``. Without either the bound is estimated from
        samples and the certificate says so.

    Returns
    -------
    Certificate
    """
    started = time.perf_counter()
    if hasattr(problem, "judged_gain") and hasattr(problem, "problem"):  # a Result
        res = problem
        problem = res.problem
        if C is None:
            C = res.judged_gain
            if C is None:
                raise ProblemError("certify was given a Result without a gain")
    certifiable(problem)
    if C is None:
        raise ProblemError("certify needs a gain C (m x m'), or a Result that carries one")
    if hasattr(C, "judged_gain"):
        C = C.judged_gain
    env = problem.envelope
    assert env is not None  # (certifiable refused a problem without one)
    C = problem.gain_matrix(C)
    decay = _rate("decay", decay)
    budget = _whole("the certificate's budget (cells)", budget)
    if time_limit is not None and (
        isinstance(time_limit, bool)
        or not isinstance(time_limit, (int, float, np.integer, np.floating))
        or not (np.isfinite(time_limit) and time_limit > 0)
    ):
        raise OptionError(f"time_limit must be a number of seconds > 0; got {shown(time_limit)}")
    lipschitz = _lipschitz(lipschitz)
    d = len(env.bounds)
    per = _initial(initial, d)
    n_start = math.prod(per)
    if n_start > budget:
        raise OptionError(
            f"the starting grid has {n_start:,} cells, more than the budget of {budget:,}; give a larger budget or "
            "fewer cells per coordinate (initial)"
        )
    bounder = _Bounder(problem, C, lipschitz)
    B_lo = np.array([b[0] for b in env.bounds])
    B_hi = np.array([b[1] for b in env.bounds])
    width = B_hi - B_lo
    inv = np.where(width > 0, 1.0 / np.where(width > 0, width, 1.0), 0.0)

    edges = [np.linspace(lo, hi, k + 1) for (lo, hi), k in zip(env.bounds, per)]
    idx = np.array(np.meshgrid(*[np.arange(k) for k in per], indexing="ij")).reshape(d, -1).T
    queue: deque = deque()
    for row in idx:
        lo = np.array([edges[j][i] for j, i in enumerate(row)])
        hi = np.array([edges[j][i + 1] for j, i in enumerate(row)])
        queue.append((lo, hi))

    certified: list[Cell] = []
    uncertified: list[Cell] = []
    unstable: list[Cell] = []
    examined, stopped, batch_no = 0, "", 0
    while queue:
        if time_limit is not None and time.perf_counter() - started > time_limit:
            stopped = "time"
            break
        take = min(len(queue), BATCH)
        batch = [queue.popleft() for _ in range(take)]
        lo = np.array([b[0] for b in batch])
        hi = np.array([b[1] for b in batch])
        Xc = 0.5 * (lo + hi)
        Wc = bounder.parameters(Xc)
        Ac = bounder.closed(Wc)
        _finite(Ac, Xc, env)
        As = _shifted(Ac, decay)
        absc = _abscissa(As)
        stable = absc < 0
        delta = np.full(take, np.nan)
        n = Ac.shape[1]
        shown_A, cleared = np.zeros((take, n, n)), np.zeros(take)  # the matrix whose radius is reported
        ok = np.zeros(take, dtype=bool)
        test = np.zeros(take, dtype=int)  # 1: the radius test proved it, 2: the structured (Lyapunov) test
        lyap = np.full(take, np.nan)
        if stable.any():
            s = np.flatnonzero(stable)
            # two similarities: the balancing D (usually far better) and, where it fails, the identity
            for balance in (True, False):
                scale = balancing(Ac[s]) if balance else np.ones((s.size, Ac.shape[1]))
                dl, terms = bounder.bounds(lo[s], hi[s], Xc[s], Wc[s], Ac[s], batch_no, scale)
                if not np.isfinite(dl).all():
                    raise ProblemError("the perturbation bound is not finite over a cell; check the plant's model")
                Ash = As[s] * (scale[:, None, :] / scale[:, :, None])
                good = _clear(Ash, dl * (1 + DELTA_MARGIN))
                first = np.isnan(delta[s])
                take_it = first | good
                delta[s[take_it]] = dl[take_it]
                shown_A[s[take_it]] = Ash[take_it]
                cleared[s[take_it]] = np.where(good, dl, 0.0)[take_it]
                ok[s[good]] = True
                test[s[good]] = 1
                if terms is not None and balance in LYAP_SCALES and not good.all():
                    rest = ~good
                    lb = lyapunov_bound(Ash[rest], _take(terms, rest))
                    proved = lb < 0
                    j = np.flatnonzero(rest)[proved]
                    ok[s[j]] = True
                    test[s[j]] = 2
                    lyap[s[j]] = lb[proved]
                    good = good.copy()
                    good[j] = True
                s = s[~good]
                if not s.size:
                    break
        examined += take
        batch_no += 1
        # the cells recorded (certified, or left uncertified): their radius is computed below
        kept: list[tuple[list[Cell], int, dict]] = []
        for i in range(take):
            rec: dict = dict(lo=_floats(lo[i]), hi=_floats(hi[i]), centre=_floats(Xc[i]), abscissa=float(absc[i]))
            if not stable[i]:
                unstable.append(Cell(status="unstable", radius=0.0, **rec))
                continue
            rec.update(delta=float(delta[i]))
            if ok[i]:
                how = {1: "radius", 2: "lyapunov"}[int(test[i])]
                lv = float(lyap[i]) if test[i] == 2 else None
                kept.append((certified, i, dict(status="certified", test=how, lyapunov=lv, **rec)))
                continue
            scaled = (hi[i] - lo[i]) * inv
            ax = int(np.argmax(scaled))
            mid = 0.5 * (lo[i, ax] + hi[i, ax])
            splits = scaled[ax] > 0 and lo[i, ax] < mid < hi[i, ax]  # (not once the side is a few ulps)
            if unstable or not splits or examined + len(queue) + 2 > budget:
                kept.append((uncertified, i, dict(status="uncertified", **rec)))
                if not unstable and splits:
                    stopped = stopped or "budget"
                continue
            a_hi, b_lo = hi[i].copy(), lo[i].copy()
            a_hi[ax], b_lo[ax] = mid, mid
            queue.append((lo[i].copy(), a_hi))
            queue.append((b_lo, hi[i].copy()))
        if kept:  # the radius of a cell the Lyapunov test proved is not computed (it is below delta)
            idx = np.array([i for _, i, rec in kept if rec.get("test") != "lyapunov"], dtype=int)
            radius = dict(zip(idx.tolist(), _radius(shown_A[idx], cleared[idx]).tolist())) if idx.size else {}
            for where, i, rec in kept:
                where.append(Cell(radius=radius.get(i), **rec))
        if unstable:
            stopped = "unstable"
            break
    for lo_, hi_ in queue:  # left when stopped (an unstable cell found, or the time limit)
        uncertified.append(
            Cell(lo=_floats(lo_), hi=_floats(hi_), centre=_floats(0.5 * (lo_ + hi_)), status="unexamined")
        )
    done = not uncertified and not unstable
    return Certificate(
        certified=done,
        rigorous=bounder.rigorous,
        assumption=bounder.assumption,
        basis=bounder.basis,
        decay=decay,
        cells=examined,
        budget=budget,
        certified_cells=tuple(certified),
        uncertified_cells=tuple(uncertified),
        unstable_cells=tuple(unstable),
        seconds=time.perf_counter() - started,
        stopped="" if done else stopped,
        names=tuple(env.names),
        units=tuple(env.units),
    )
