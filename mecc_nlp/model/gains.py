"""Affine gain structures: ``C = C0 + sum_k theta_k E_k``.

A gain structure is the set of gains a design may choose from. The mask of
structural zeros is the simplest one (every free entry its own parameter);
beside it a :class:`~mecc_nlp.Problem` takes

- **ties**: two free entries equal, or in a fixed ratio (``C[a] = r C[b]``);
- **fixed** values of free entries (a fixed non-zero feedthrough, a gain set by
  another loop);
- **equations**: general linear equalities ``sum_e a_e C[e] = b`` on the entries.

Together they are one linear system on the free entries. :func:`gain_map` solves
it once: some free entries stay *independent* (the parameters theta, each the
value of its entry), the others are *dependent*, affine in theta (which are which is
chosen by partial pivoting, so the dependent entries' coefficients stay small). Every method
works on theta in the scaled coordinates of :mod:`mecc_nlp.lq.scaling`
(:meth:`GainMap.scaled`), so the mask is the special case where every free entry
is independent and nothing is offset.

Entries are named by ``(input, output)``: each an index or a name of the
problem's inputs and outputs.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mecc_nlp.errors import MeccWarning, ProblemError

#: A pivot below this (relative to its row's largest coefficient) counts as zero; an equation
#: whose remainder is below it on the left and above it on the right contradicts the others.
PIVOT_TOL = 1e-10
#: A pivot below this (but above PIVOT_TOL) is a constraint nearly implied by the ones before it: warned.
NEAR_DEPENDENT = 1e-6


@dataclass(frozen=True)
class GainMap:
    """``C(theta) = offset + sum_k theta_k basis[k]``, with ``theta_k = C[independent[k]]``.

    Attributes
    ----------
    offset : ndarray, m x m'
        The gain at theta = 0 (zero at the independent entries).
    basis : ndarray, k x m x m'
        Each parameter's direction: 1 at its independent entry, the dependent
        entries' coefficients elsewhere.
    independent : ndarray of int, k x 2
        The (input, output) entry each parameter is the value of.
    """

    offset: np.ndarray
    basis: np.ndarray
    independent: np.ndarray
    constraints: tuple = ()  # the ties, fixed values and equations it solves, in words

    @classmethod
    def from_mask(cls, mask: np.ndarray) -> GainMap:
        """The map whose free entries are the True entries of ``mask``, each its own variable, the rest zero."""
        mask = np.asarray(mask, dtype=bool)
        idx = np.argwhere(mask)
        E = np.zeros((len(idx),) + mask.shape)
        E[np.arange(len(idx)), idx[:, 0], idx[:, 1]] = 1.0
        return cls(np.zeros(mask.shape), E, idx)

    @property
    def n(self) -> int:
        """The number of parameters."""
        return int(self.basis.shape[0])

    @property
    def is_mask(self) -> bool:
        """Every parameter one entry of its own and no offset: a plain mask of structural zeros."""
        if np.any(self.offset != 0):
            return False
        return bool(np.all(np.count_nonzero(self.basis.reshape(self.n, -1), axis=1) == 1))

    @property
    def support(self) -> np.ndarray:
        """The entries that can be non-zero."""
        return (self.offset != 0) | np.any(self.basis != 0, axis=0)

    def gain(self, theta: np.ndarray) -> np.ndarray:
        """The gain of the parameters theta."""
        return self.offset + np.tensordot(np.asarray(theta, dtype=float), self.basis, axes=1)

    def direction(self, d: np.ndarray) -> np.ndarray:
        """The change of the gain along a change d of the parameters (no offset)."""
        return np.tensordot(np.asarray(d, dtype=float), self.basis, axes=1)

    def theta(self, C: np.ndarray) -> np.ndarray:
        """The parameters of a gain in the structure (the independent entries' values)."""
        return np.asarray(C, dtype=float)[self.independent[:, 0], self.independent[:, 1]]

    def pull(self, G: np.ndarray) -> np.ndarray:
        """The gradient in theta of a function whose gradient in C is G (``E_k : G``)."""
        return np.tensordot(self.basis, np.asarray(G, dtype=float), axes=([1, 2], [-2, -1]))

    def _matrix(self, C: Any, what: str) -> np.ndarray:
        """C as an m x m' float array, or a ProblemError naming the shape wanted (non-finite entries pass: the
        starts project candidates that may be)."""
        m, mp = self.offset.shape
        try:
            A = np.asarray(C, dtype=float)
        except (TypeError, ValueError):
            raise ProblemError(f"{what} takes an m x m' = {m} x {mp} matrix of numbers; got {C!r}") from None
        if A.shape != (m, mp):
            raise ProblemError(f"{what} takes an m x m' = {m} x {mp} matrix; got one of shape {A.shape}")
        return A

    def project(self, C: np.ndarray) -> np.ndarray:
        """The gain of the structure nearest to C (least squares over the entries)."""
        E = self.basis.reshape(self.n, -1)
        r = (self._matrix(C, "GainMap.project") - self.offset).reshape(-1)
        theta = np.linalg.lstsq(E.T, r, rcond=None)[0]
        return self.gain(theta)

    def residual(self, C: np.ndarray) -> np.ndarray:
        """C minus the nearest gain of the structure."""
        return self._matrix(C, "GainMap.residual") - self.project(C)

    def scaled(self, factor: np.ndarray) -> GainMap:
        """The map in scaled coordinates ``Cs = C * factor`` (elementwise, as the diagonal scalings
        of :mod:`mecc_nlp.lq.scaling` act), with ``theta_s,k = Cs[independent[k]]``."""
        i, j = self.independent[:, 0], self.independent[:, 1]
        E = self.basis * factor[None] / factor[i, j][:, None, None]
        return GainMap(self.offset * factor, E, self.independent, self.constraints)


def _entry(e: Any, what: str, inputs: Sequence[str], outputs: Sequence[str]) -> tuple[int, int]:
    """An (input, output) entry from indices or names."""
    if not isinstance(e, (tuple, list)) or len(e) != 2:
        raise ProblemError(f"{what}: an entry is (input, output), each an index or a name; got {e!r}")

    def one(v: Any, names: list[str], kind: str) -> int:
        if isinstance(v, str):
            if v not in names:
                raise ProblemError(f"{what}: there is no {kind} named {v!r}; the {kind}s are {', '.join(names)}")
            return names.index(v)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise ProblemError(f"{what}: a {kind} is an index or a name; got {v!r}")
        if not 0 <= int(v) < len(names):
            raise ProblemError(f"{what}: {kind} index {int(v)} is outside 0..{len(names) - 1}")
        return int(v)

    return one(e[0], list(inputs), "input"), one(e[1], list(outputs), "output")


def _number(v: Any, what: str) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ProblemError(f"{what} must be a real number; got {v!r}")
    x = float(v)
    if not np.isfinite(x) or abs(x) > 1e100:
        raise ProblemError(f"{what} must be a finite number of at most 1e100 in size; got {v!r}")
    return x


def constraint_rows(
    mask: np.ndarray,
    inputs: Sequence[str],
    outputs: Sequence[str],
    ties: Any = None,
    fixed: Any = None,
    equations: Any = None,
) -> list[tuple[str, dict[tuple[int, int], float], float]]:
    """The structure's linear equalities, each ``(label, {entry: coefficient}, rhs)``; entries checked
    to be free in the mask."""
    rows: list[tuple[str, dict[tuple[int, int], float], float]] = []

    def label(e: tuple[int, int]) -> str:
        return f"({inputs[e[0]]}, {outputs[e[1]]})"

    def free(e: tuple[int, int], what: str) -> tuple[int, int]:
        if not mask[e]:
            raise ProblemError(
                f"{what}: entry {label(e)} is a structural zero (mask False); free it in the mask to use it here"
            )
        return e

    if ties is not None:
        if not isinstance(ties, (list, tuple)):
            raise ProblemError(
                f"ties must be a list of (entry, entry) or (entry, entry, ratio); got {type(ties).__name__}"
            )
        for q, t in enumerate(ties):
            what = f"ties[{q}]"
            if not isinstance(t, (list, tuple)) or len(t) not in (2, 3):
                raise ProblemError(
                    f"{what}: a tie is (entry, entry) or (entry, entry, ratio) for C[a] = ratio C[b]; got {t!r}"
                )
            a = free(_entry(t[0], what, inputs, outputs), what)
            b = free(_entry(t[1], what, inputs, outputs), what)
            r = _number(t[2], f"{what}'s ratio") if len(t) == 3 else 1.0
            if a == b:
                raise ProblemError(f"{what} ties entry {label(a)} to itself")
            if r == 0:
                raise ProblemError(
                    f"{what}: a ratio of 0 makes {label(a)} zero; make it a structural zero (mask False) instead"
                )
            text = f"{label(a)} = {r:g} {label(b)}" if r != 1 else f"{label(a)} = {label(b)}"
            rows.append((f"{what} ({text})", {a: 1.0, b: -r}, 0.0))
    if fixed is not None:
        items = fixed.items() if isinstance(fixed, dict) else fixed
        if not isinstance(items, (list, tuple)) and not isinstance(fixed, dict):
            raise ProblemError(
                f"fixed must be a dict {{entry: value}} or a list of (entry, value); got {type(fixed).__name__}"
            )
        for q, item in enumerate(items):
            what = f"fixed[{q}]"
            if not isinstance(item, (list, tuple)) or len(item) != 2:
                raise ProblemError(f"{what}: a fixed value is (entry, value); got {item!r}")
            e = free(_entry(item[0], what, inputs, outputs), what)
            value = _number(item[1], f"{what}'s value")
            rows.append((f"{what} ({label(e)} = {value:g})", {e: 1.0}, value))
    if equations is not None:
        if not isinstance(equations, (list, tuple)):
            raise ProblemError(
                f"equations must be a list of ({{entry: coefficient}}, rhs); got {type(equations).__name__}"
            )
        for q, eq in enumerate(equations):
            what = f"equations[{q}]"
            if not isinstance(eq, (list, tuple)) or len(eq) != 2 or not isinstance(eq[0], dict) or not eq[0]:
                raise ProblemError(
                    f"{what}: an equation is ({{entry: coefficient, ...}}, rhs) for sum a_e C[e] = rhs; got {eq!r}"
                )
            coeffs: dict[tuple[int, int], float] = {}
            for e, a in eq[0].items():
                e = free(_entry(e, what, inputs, outputs), what)
                coeffs[e] = coeffs.get(e, 0.0) + _number(a, f"{what}'s coefficient of {label(e)}")
            if not any(coeffs.values()):
                raise ProblemError(f"{what} has only zero coefficients")
            rhs = _number(eq[1], f"{what}'s right-hand side")
            text = " + ".join(f"{a:g} {label(e)}" for e, a in coeffs.items())
            rows.append((f"{what} ({text} = {rhs:g})", coeffs, rhs))
    return rows


def gain_map(mask: np.ndarray, rows: list) -> GainMap:
    """Solve the structure's equalities on the free entries: :class:`GainMap`.

    Gauss-Jordan elimination over the free entries with partial pivoting: each
    constraint makes its entry of largest coefficient dependent, the last of equal
    ones (so a tie ``(a, b)`` of ratio 1 makes b follow a; ``C[a] = r C[b]``
    makes b follow a for ``|r| > 1`` and a follow b for ``|r| < 1``), rows scaled to
    a largest coefficient of 1. Raises :class:`ProblemError` naming the
    first constraint that contradicts the ones before it, or when no parameter
    is left.
    """
    mask = np.asarray(mask, dtype=bool)
    if not rows:
        return GainMap.from_mask(mask)
    free = [tuple(int(v) for v in e) for e in np.argwhere(mask)]
    col = {e: q for q, e in enumerate(free)}
    f = len(free)
    # incremental elimination: each constraint reduced by the pivots so far
    piv_rows: list[np.ndarray] = []  # rows [coefficients | rhs] with a unit pivot
    piv_cols: list[int] = []
    for text, coeffs, rhs in rows:
        r = np.zeros(f + 1)
        for e, a in coeffs.items():
            r[col[e]] += a
        r[f] = rhs
        scale = np.abs(r[:f]).max()
        r /= scale
        for pr, pc in zip(piv_rows, piv_cols):
            if r[pc] != 0:
                r -= r[pc] * pr
        left = np.abs(r[:f])
        if left.max() <= PIVOT_TOL:
            if abs(r[f]) > PIVOT_TOL * max(1.0, np.abs(rhs) / scale):
                raise ProblemError(
                    f"the gain structure's {text} contradicts the ties, fixed values and equations before it "
                    "(ties first, then fixed values, then equations): drop one of them"
                )
            continue  # implied by the others
        # the pivot (the entry it makes dependent): its largest coefficient, the last of equal ones, so the
        # dependent entries' coefficients stay at most 1 in size (a tie C[a] = 1e-9 C[b] makes a follow b,
        # not b = 1e9 C[a], whose parameter would be badly scaled)
        pc = int(np.flatnonzero(left >= left.max() * (1 - 1e-12))[-1])
        if left.max() < NEAR_DEPENDENT:
            warnings.warn(
                f"the gain structure's {text} is nearly implied by the ties, fixed values and equations before it "
                f"(only {left.max():.1e} of it, relative to its largest coefficient, is independent of them), so the "
                f"entries it determines follow with coefficients of order {1 / left.max():.0e}: if it is meant to be "
                "implied by them, drop it or write it exactly",
                MeccWarning,
                stacklevel=4,
            )
        r /= r[pc]
        for q, pr in enumerate(piv_rows):  # keep the pivots' columns clean (reduced echelon form)
            if pr[pc] != 0:
                piv_rows[q] = pr - pr[pc] * r
        piv_rows.append(r)
        piv_cols.append(pc)
    dep = set(piv_cols)
    indep = [q for q in range(f) if q not in dep]
    if not indep:
        raise ProblemError(
            "the ties, fixed values and equations fix every free gain entry: no gain parameter is left to design "
            "(evaluate the gain with mecc_nlp.evaluate instead, or free more entries)"
        )
    k = len(indep)
    C0 = np.zeros(mask.shape)
    E = np.zeros((k,) + mask.shape)
    for t, q in enumerate(indep):
        E[t][free[q]] = 1.0
    for pr, pc in zip(piv_rows, piv_cols):  # x_pc = rhs - sum_indep pr[q] x_q
        e = free[pc]
        C0[e] = pr[f]
        for t, q in enumerate(indep):
            if pr[q] != 0:
                E[t][e] = -pr[q]
    C0[np.abs(C0) <= 1e-15 * max(1.0, np.abs(C0).max())] = 0.0
    return GainMap(C0, E, np.array([free[q] for q in indep], dtype=int).reshape(-1, 2), tuple(r[0] for r in rows))
