"""Batched Lyapunov solves for many small closed loops at once (numpy, no Python loop).

For stacks of stable matrices ``A_i`` (N x n x n) one eigendecomposition per
point, ``A = V diag(lam) V^-1``, solves both kinds of equation for any number
of right-hand sides:

    A X + X A^T + M = 0   ->  X = V  [-(V^-1 M V^-T) / (lam_j + lam_k)] V^T
    A^T X + X A + M = 0   ->  X = V^-T [-(V^T M V) / (lam_j + lam_k)] V^-1

(the second is the first for A^T, whose eigenvectors are V^-T), and with
``discrete=True`` the Stein equations of a discrete-time loop,

    A X A^T - X + M = 0   ->  X = V  [(V^-1 M V^-T) / (1 - lam_j lam_k)] V^T
    A^T X A - X + M = 0   ->  X = V^-T [(V^T M V) / (1 - lam_j lam_k)] V^-1.

Each solve is
four batched matrix products. This is what makes the reduced-space method and
the envelope cost cheap for thousands of points; scipy's Bartels-Stewart
solver, one point at a time, stays the independent reference (:mod:`mecc_nlp.lq.cost`).

The eigenvector basis can be ill-conditioned (nearly defective closed loops);
the error of a solve grows like ``cond(V)^2 * eps``. Points whose basis is
worse than ``COND_LIMIT`` are solved by scipy instead, so the result is
always accurate; :attr:`EigLyapunov.fallback` counts them.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.linalg import solve_continuous_lyapunov, solve_discrete_lyapunov

#: Largest cond(V) (2-norm estimate) for which the eigenvector solve is used.
COND_LIMIT = 1e6


class EigLyapunov:
    """Solves for a stack of stable matrices ``A`` (N x n x n), factored once."""

    def __init__(self, A: np.ndarray, discrete: bool = False):
        A = np.asarray(A, dtype=float)
        self.A = A
        self.discrete = bool(discrete)
        self.N, self.n = A.shape[0], A.shape[1]
        lam, V = np.linalg.eig(A)
        self.lam = lam
        with np.errstate(all="ignore"):
            Vi = np.linalg.inv(V)
            cond = np.linalg.norm(V, axis=(1, 2)) * np.linalg.norm(Vi, axis=(1, 2))
        bad = ~np.isfinite(cond) | (cond > COND_LIMIT)
        self.bad = np.flatnonzero(bad)
        if self.bad.size:
            V[bad], Vi[bad] = np.eye(self.n), np.eye(self.n)  # placeholders; those points go to scipy
        self.V, self.Vi = V, Vi
        self.VT, self.ViT = np.swapaxes(V, 1, 2), np.swapaxes(Vi, 1, 2)
        # a zero denominator (lam_i + lam_j = 0, or lam_i lam_j = 1: a loop on its stability boundary,
        # as extreme weights give) has no finite solution: inf, which the callers read as unstable
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.discrete:
                denom = 1.0 - lam[:, :, None] * lam[:, None, :]
                denom[bad] = 1.0
                self.inv_denom = 1.0 / denom
            else:
                denom = lam[:, :, None] + lam[:, None, :]
                denom[bad] = 1.0
                self.inv_denom = -1.0 / denom
        self.fallback = int(self.bad.size)

    def _fix(self, X: np.ndarray, M: np.ndarray, transposed: bool) -> np.ndarray:
        for i in self.bad:
            for idx in np.ndindex(M.shape[:-3]):
                Ai = self.A[i].T if transposed else self.A[i]
                if self.discrete:
                    X[idx + (i,)] = solve_discrete_lyapunov(Ai, M[idx + (i,)])
                else:
                    X[idx + (i,)] = solve_continuous_lyapunov(Ai, -M[idx + (i,)])
        return X

    def _stack(self, M: np.ndarray) -> np.ndarray:
        M = np.asarray(M, dtype=float)
        return np.broadcast_to(M, (self.N, self.n, self.n)) if M.ndim == 2 else M

    def stable(self) -> bool:
        """Every matrix stable: Re(lam) < 0, or |lam| < 1 when discrete."""
        if self.discrete:
            return bool(np.abs(self.lam).max() < 1.0)
        return bool(self.lam.real.max() < 0)

    def solve(self, M: np.ndarray, symmetric: bool = False) -> np.ndarray:
        """X with ``A X + X A^T + M = 0`` (discrete: ``A X A^T - X + M = 0``); ``M`` is (..., N, n, n),
        or (n, n) for every point."""
        M = self._stack(M)
        X = (self.V @ ((self.Vi @ M @ self.ViT) * self.inv_denom) @ self.VT).real
        if symmetric:
            X = 0.5 * (X + np.swapaxes(X, -1, -2))
        return self._fix(X, M, False) if self.bad.size else X

    def solve_transposed(self, M: np.ndarray, symmetric: bool = False) -> np.ndarray:
        """X with ``A^T X + X A + M = 0`` (discrete: ``A^T X A - X + M = 0``); ``M`` as in :meth:`solve`."""
        M = self._stack(M)
        X = (self.ViT @ ((self.VT @ M @ self.V) * self.inv_denom) @ self.Vi).real
        if symmetric:
            X = 0.5 * (X + np.swapaxes(X, -1, -2))
        return self._fix(X, M, True) if self.bad.size else X


#: Largest state dimension solved in the vectorised form by :class:`KronLyapunov`: its operator and
#: LU grow like ``(n (n + 1) / 2)^2`` and ``^3`` per point against Bartels-Stewart's ``25 n^3`` plus a
#: Python call. Measured per point and equation (continuous time): n = 5, 4.8 us against scipy's 46;
#: n = 8, 24 against 56; n = 12, 159 against 67 (the discrete operator, dense, costs more).
KRON_MAX_STATES = 8
#: Operator entries per batch of :class:`KronLyapunov` (32 MB of them, with as much again in temporaries).
KRON_CHUNK_ENTRIES = 4_000_000


@functools.cache
def _symmetric_operator_maps(n: int) -> tuple[tuple[tuple[np.ndarray, np.ndarray], ...], tuple[np.ndarray, ...]]:
    """Index arrays of the Lyapunov operators on symmetric matrices, as gathers from ``vec(A^T)``.

    With vec column-major, ``A^T X + X A`` has ``K[(a,b),(c,d)] = AT[a,c] [b=d] + [a=c] AT[b,d]``
    and ``A^T X A`` has ``AT[a,c] AT[b,d]`` (AT = A^T). The equations are the upper triangle
    (a <= b), the unknowns ``s_(c,d)`` (c <= d) stand for both ``X_cd`` and ``X_dc``: an
    unknown off the diagonal also collects the column (d,c).

    Returns ``(continuous, discrete)``: for the continuous operator, which is sparse (about 2n
    entries per row), four (positions in the flattened nt x nt operator, sources in the
    flattened AT) pairs, each position once per pair; for the discrete one, which is dense,
    the four source arrays over every position: ``AT[a,c] AT[b,d] + [c<d] AT[a,d] AT[b,c]``.
    """
    iu, ju = np.triu_indices(n)
    grid = np.meshgrid(np.arange(iu.size), np.arange(iu.size), indexing="ij")
    q, r = grid[0].reshape(-1), grid[1].reshape(-1)
    a, b, c, d = iu[q], ju[q], iu[r], ju[r]
    off = c != d

    def flat(i: np.ndarray, j: np.ndarray) -> np.ndarray:  # AT[i, j] in AT flattened row-major
        return i * n + j

    terms = (
        (b == d, flat(a, c)),
        (a == c, flat(b, d)),
        (off & (b == c), flat(a, d)),
        (off & (a == d), flat(b, c)),
    )
    continuous = tuple((np.flatnonzero(mask), src[mask]) for mask, src in terms)
    offd = np.flatnonzero(off)
    discrete = (flat(a, c), flat(b, d), offd, flat(a, d)[offd], flat(b, c)[offd])
    return continuous, discrete


class KronLyapunov:
    """Solves for a stack of stable matrices ``A`` (N x n x n) in the vectorised form: the operator
    ``X -> A^T X + X A`` (discrete: ``A^T X A - X``) restricted to symmetric X as an
    ``n(n+1)/2``-square matrix per point, factored by LU with partial pivoting.

    A different algorithm from :class:`EigLyapunov` (no eigenvectors, so no ill-conditioned basis)
    and from scipy's Bartels-Stewart (no Schur form): the batched independent check of the other
    solvers. Every matrix of the stack is solved, stable or not; a singular operator (a loop on its
    stability boundary) gives inf or NaN.
    """

    def __init__(self, A: np.ndarray, discrete: bool = False):
        A = np.asarray(A, dtype=float)
        if A.ndim != 3 or A.shape[1] != A.shape[2]:
            raise ValueError(f"KronLyapunov takes a stack of square matrices (N x n x n); got shape {A.shape}")
        self.A, self.discrete = A, bool(discrete)
        self.N, self.n = A.shape[0], A.shape[1]

    def _operators(self, A: np.ndarray) -> np.ndarray:
        """The symmetric operators of ``X -> A^T X + X A`` (or ``A^T X A - X``) for a batch, (b, nt, nt)."""
        n = self.n
        nt = n * (n + 1) // 2
        continuous, discrete = _symmetric_operator_maps(n)
        ATf = np.ascontiguousarray(np.swapaxes(A, 1, 2)).reshape(A.shape[0], n * n)
        if self.discrete:
            ac, bd, offd, ad, bc = discrete
            K = np.take(ATf, ac, axis=1) * np.take(ATf, bd, axis=1)
            K[:, offd] += np.take(ATf, ad, axis=1) * np.take(ATf, bc, axis=1)
            K = K.reshape(-1, nt, nt)
            K -= np.eye(nt)
        else:
            K = np.zeros((A.shape[0], nt * nt))
            for pos, src in continuous:
                K[:, pos] += np.take(ATf, src, axis=1)
            K = K.reshape(-1, nt, nt)
        return K

    def solve_transposed(self, M: np.ndarray) -> np.ndarray:
        """X with ``A^T X + X A + M = 0`` (discrete: ``A^T X A - X + M = 0``) for symmetric ``M``
        ((N, n, n), or (n, n) for every point); X symmetric."""
        return self._solve(self.A, M)

    def solve(self, M: np.ndarray) -> np.ndarray:
        """X with ``A X + X A^T + M = 0`` (discrete: ``A X A^T - X + M = 0``) for symmetric ``M``."""
        return self._solve(np.swapaxes(self.A, 1, 2), M)

    def _solve(self, A: np.ndarray, M: np.ndarray) -> np.ndarray:
        n, N = self.n, self.N
        iu, ju = np.triu_indices(n)
        M = np.broadcast_to(np.asarray(M, dtype=float), (N, n, n))
        X = np.empty((N, n, n))
        step = max(1, KRON_CHUNK_ENTRIES // (n * (n + 1) // 2) ** 2)
        for a in range(0, N, step):
            b = min(N, a + step)
            K = self._operators(A[a:b])
            rhs = -M[a:b, iu, ju]
            with np.errstate(all="ignore"):
                try:
                    s = np.linalg.solve(K, rhs[..., None])[..., 0]
                except np.linalg.LinAlgError:  # a singular operator somewhere in the batch: one by one
                    s = np.full_like(rhs, np.nan)
                    for k in range(b - a):
                        try:
                            s[k] = np.linalg.solve(K[k], rhs[k])
                        except np.linalg.LinAlgError:
                            s[k] = np.inf
            X[a:b, iu, ju] = s
            X[a:b, ju, iu] = s
        return X
