"""Classical loop margins at the plant input, defined so that they hold for unstable open loops too.

The loop is broken at the plant input u of ``x' = A x + B u, y = H x, u = -C y``: its return
ratio is ``L(s) = C H (sI - A)^{-1} B`` (one input; issue 18, item 1). For a stabilizing gain:

- **gain margins**: the real factors k nearest to 1 above (``upper``) and below (``lower``)
  for which the loop closed with ``k C`` has a pole on the imaginary axis. They are the real
  generalized eigenvalues of the pencil ``(A (+) A, b c (+) b c)`` (``(+)`` the Kronecker sum:
  ``A - k b c`` has eigenvalues ``lambda, -lambda`` exactly when ``(A - k b c) (+) (A - k b c)``
  is singular, and that matrix is affine in k), kept where ``A - k b c`` really has an
  eigenvalue on the axis. None above means no finite upper margin (the loop stays stable for
  every larger gain); a lower factor at or below 0 means the gain can be cut to zero and past.
- **phase margin**: the smallest phase rotation ``|phi|`` for which the loop closed with
  ``exp(-j phi) C`` has a pole on the axis, taken over the gain crossovers ``|L(j w)| = 1``,
  found as the imaginary eigenvalues of the Hamiltonian ``[[A, b b'], [-c' c, -A']]``.
- **delay margin**: the smallest ``phi_k / w_k`` over those crossovers (a pure delay tau
  rotates the loop by ``w tau`` at w).

Open-loop stability is not assumed anywhere: the margins are the distances, in gain and in
phase, to the first closed-loop pole on the imaginary axis. In discrete time the same holds
with the unit circle (not implemented yet: refused).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigvals

from mecc_nlp.errors import ProblemError

#: An eigenvalue counts as on the imaginary axis within this (relative to the plant's scale).
AXIS_TOL = 1e-7
#: Gain factors beyond this (120 dB) are no margin: there the closed-loop poles sit at the loop's
#: zeros and a zero on the axis would read as a crossing in rounding.
MAX_FACTOR = 1e6
#: A factor is a crossing when the loop is stable on its side of it and unstable on the other,
#: this far (relative) away.
CROSS_STEP = 1e-6


@dataclass(frozen=True)
class Margins:
    """One loop's margins (see the module): factors, radians, seconds, rad/s; None where there is none."""

    gain_upper: float | None  # the smallest factor k > 1 with a pole on the axis
    gain_lower: float | None  # the largest factor k < 1 with a pole on the axis (<= 0: none above zero)
    w_gain_upper: float | None
    w_gain_lower: float | None
    phase: float | None  # radians
    w_phase: float | None
    delay: float | None  # seconds

    @staticmethod
    def db(k: float | None) -> float | None:
        """A gain factor in dB (None for none, -inf for a factor at or below 0)."""
        if k is None:
            return None
        return float(20 * np.log10(k)) if k > 0 else float("-inf")


def _axis_frequency(M: np.ndarray, scale: float) -> float | None:
    """|Im| of the eigenvalue of M nearest the imaginary axis if it lies on it, else None."""
    ev = np.linalg.eigvals(M)
    i = int(np.argmin(np.abs(ev.real)))
    return float(abs(ev[i].imag)) if abs(ev[i].real) <= AXIS_TOL * scale else None


def siso_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> Margins:
    """The margins of the loop ``x' = A x + b u, u = -c x`` broken at u (b: n, c: n).

    ``A - b c`` must be stable (the nominal closed loop); the open loop A need not be.
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1, 1)
    c = np.asarray(c, dtype=float).reshape(1, -1)
    n = A.shape[0]
    if np.linalg.eigvals(A - b @ c).real.max() >= 0:
        raise ProblemError("margins need a stable nominal closed loop (A - B C H)")
    scale = max(1.0, float(np.abs(A).max()), float(np.abs(b @ c).max()))
    eye = np.eye(n)
    bc = b @ c
    # gain: det((A - k bc) (+) (A - k bc)) = 0, a pencil linear in k
    ks = eigvals(np.kron(A, eye) + np.kron(eye, A), np.kron(bc, eye) + np.kron(eye, bc))
    ks = ks[np.isfinite(ks) & (np.abs(ks.imag) <= 1e-8 * np.maximum(1.0, np.abs(ks)))].real
    up, lo = None, None

    def absc(k):
        return float(np.linalg.eigvals(A - k * bc).real.max())

    for k in np.unique(np.round(ks, 12)):
        if abs(k) > MAX_FACTOR or k == 1:
            continue
        w = _axis_frequency(A - k * bc, scale * max(1.0, abs(k)))
        if w is None:
            continue
        d = CROSS_STEP * max(1.0, abs(k))
        if k > 1 and (up is None or k < up[0]) and absc(k - d) < 0 < absc(k + d):
            up = (float(k), w)
        if k < 1 and (lo is None or k > lo[0]) and absc(k + d) < 0 < absc(k - d):
            lo = (float(k), w)
    # phase: gain crossovers |L(jw)| = 1, imaginary eigenvalues of the Hamiltonian
    Ham = np.block([[A, b @ b.T], [-c.T @ c, -A.T]])
    ev = np.linalg.eigvals(Ham)
    ws = np.unique(np.round(np.abs(ev[np.abs(ev.real) <= AXIS_TOL * scale].imag), 10))
    pm, wpm, delay = None, None, None
    for w in ws:
        L = complex((c @ np.linalg.solve(1j * w * eye - A, b))[0, 0])
        if not np.isfinite(L) or abs(abs(L) - 1) > 1e-6:
            continue
        phi = float(np.angle(-L))  # the rotation exp(-j phi) L = -1
        if pm is None or abs(phi) < pm:
            pm, wpm = abs(phi), float(w)
        if w > 0:
            tau = (phi if phi >= 0 else phi + 2 * np.pi) / w  # a delay tau rotates L by exp(-j w tau)
            delay = tau if delay is None else min(delay, tau)
    return Margins(
        None if up is None else up[0],
        None if lo is None else lo[0],
        None if up is None else up[1],
        None if lo is None else lo[1],
        pm,
        wpm,
        delay,
    )


def loop_margins(problem, C, W: np.ndarray | None = None) -> list[Margins]:
    """:func:`siso_margins` of the loop broken at the plant input at every row of W (default: the
    design points) for a one-input problem and its gain C."""
    if problem.n_inputs != 1:
        raise ProblemError(
            f"loop margins are computed for one input here; this problem has {problem.n_inputs} "
            "(the disk margins of several inputs are not implemented yet)"
        )
    if problem.discrete:
        raise ProblemError("loop margins are computed in continuous time here (the unit circle is not implemented yet)")
    C = problem.gain_matrix(C)
    A, B, H = problem.plant.stack(problem.points.w if W is None else np.atleast_2d(W))
    return [siso_margins(A[i], B[i][:, 0], (C @ H[i])[0]) for i in range(A.shape[0])]


@dataclass(frozen=True)
class EnvelopeMargins:
    """The worst margins of a gain over a grid of the envelope, and where (coordinates)."""

    n_points: int
    gain_upper: float | None  # the smallest upper factor over the grid (None: none anywhere)
    gain_upper_at: tuple | None
    gain_lower: float | None  # the largest lower factor below 1 over the grid
    gain_lower_at: tuple | None
    phase: float | None  # the smallest phase margin (radians)
    phase_at: tuple | None
    delay: float | None  # the smallest delay margin (seconds)
    delay_at: tuple | None


def envelope_margins(problem, C, *, grid=None) -> EnvelopeMargins:
    """:func:`loop_margins` at every point of the post-check's grid of the envelope, and the worst of
    each (``grid`` as :func:`mecc_nlp.analysis.postcheck.postcheck`'s). The gain must stabilize
    every grid point (the margins of an unstable loop are not defined)."""
    from mecc_nlp.analysis.postcheck import postcheck

    if problem.envelope is None:
        raise ProblemError("envelope margins need a problem with an envelope")
    pc = postcheck(problem, C, grid=grid)
    if pc.unstable_fraction > 0:
        raise ProblemError(
            f"the gain is unstable on {100 * pc.unstable_fraction:.3g} % of the envelope grid: its margins are not "
            "defined there"
        )
    coords = pc.coords
    ms = loop_margins(problem, C, problem.envelope.parameters(coords))

    def worst(values, pick):
        idx = [i for i, v in enumerate(values) if v is not None]
        if not idx:
            return None, None
        i = pick(idx, key=lambda j: values[j])
        return float(values[i]), tuple(float(x) for x in coords[i])

    up = worst([m.gain_upper for m in ms], min)
    lo = worst([m.gain_lower for m in ms], max)
    ph = worst([m.phase for m in ms], min)
    de = worst([m.delay for m in ms], min)
    return EnvelopeMargins(len(ms), up[0], up[1], lo[0], lo[1], ph[0], ph[1], de[0], de[1])
