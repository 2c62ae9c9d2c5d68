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
