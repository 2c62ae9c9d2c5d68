"""A disturbance that reaches the control through the measurement: X0 depends on the gain.

For ``x[k+1] = A x + B1 w + B u``, ``y = H x + D21 w`` (w white, unit covariance) and
``u = -C y``, the closed loop's disturbance input is ``W(C) = B1 - B C D21``, so the
covariance that weighs the cost is ``X0(C) = W(C) W(C)'`` at every point (B varies with
the point). With a performance feedthrough ``z = ... + D11 w + D12 u`` the discrete H2
norm has the further term ``||D11 - D12 C D21||_F^2``. Discrete time only: in continuous
time a finite H2 norm needs ``D12 C D21 = D11``, a linear constraint on the gain on which
X0 is fixed (:func:`mecc_nlp.forms.h2.h2_problem` imposes it).

The expected cost of a gain is then ``sum_i p_i [Tr(S_i(C) X0_i(C)) + ||D11 - D12 C D21||^2]``,
its gradient (on top of eq. 13 with L_i from X0_i(C)) ``-2 sum_i p_i B_i' S_i W_i D21'
- 2 D12' (D11 - D12 C D21) D21'``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mecc_nlp.errors import DimensionError, ProblemError
from mecc_nlp.model.plant import check_scale, real_array


@dataclass(frozen=True)
class Disturbance:
    """``B1`` (n x nw), ``D21`` (m' x nw) and, for the feedthrough term, ``D11`` (nz x nw) and
    ``D12`` (nz x m), or neither."""

    B1: np.ndarray
    D21: np.ndarray
    D11: np.ndarray | None = None
    D12: np.ndarray | None = None

    @classmethod
    def checked(cls, value: Any, n: int, m: int, mp: int) -> Disturbance:
        if not isinstance(value, Disturbance):
            raise ProblemError(
                f"disturbance must be a mecc_nlp.model.disturbance.Disturbance(B1, D21, D11, D12); got "
                f"{type(value).__name__}"
            )
        B1, D21 = real_array("the disturbance's B1", value.B1), real_array("the disturbance's D21", value.D21)
        if B1.ndim != 2 or B1.shape[0] != n:
            raise DimensionError(f"the disturbance's B1 must be n x nw with n = {n}; got shape {B1.shape}")
        nw = B1.shape[1]
        if D21.shape != (mp, nw):
            raise DimensionError(f"the disturbance's D21 must be {mp}x{nw} (m' x nw); got shape {D21.shape}")
        D11 = D12 = None
        if (value.D11 is None) != (value.D12 is None):
            raise ProblemError("the disturbance's D11 and D12 go together (the feedthrough D11 - D12 C D21)")
        if value.D11 is not None:
            D11, D12 = real_array("the disturbance's D11", value.D11), real_array("the disturbance's D12", value.D12)
            if D11.ndim != 2 or D11.shape[1] != nw or D12.shape != (D11.shape[0], m):
                raise DimensionError(
                    f"the disturbance's D11 must be nz x {nw} and D12 nz x {m}; got {D11.shape} and {D12.shape}"
                )
        for name, M in (("B1", B1), ("D21", D21), ("D11", D11), ("D12", D12)):
            if M is not None and not np.isfinite(M).all():
                raise ProblemError(f"the disturbance's {name} has non-finite entries")
            if M is not None:
                check_scale(f"the disturbance's {name}", M)
        return cls(B1, D21, D11, D12)

    def input(self, B: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``W_i = B1 - B_i C D21`` at stacked B (N x n x m) and a gain C (m x m'): N x n x nw."""
        return self.B1[None] - B @ (np.asarray(C, dtype=float) @ self.D21)[None]

    def covariance(self, B: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``X0_i(C) = W_i W_i'``: N x n x n."""
        W = self.input(B, C)
        return W @ np.swapaxes(W, 1, 2)

    def feedthrough(self, C: np.ndarray) -> float:
        """``||D11 - D12 C D21||_F^2`` (0 without a feedthrough)."""
        if self.D11 is None:
            return 0.0
        E = self.D11 - self.D12 @ np.asarray(C, dtype=float) @ self.D21
        return float(np.sum(E * E))

    def gradient(
        self, B: np.ndarray, S: np.ndarray, C: np.ndarray, w: np.ndarray, feed: float = 1.0, W: np.ndarray | None = None
    ) -> np.ndarray:
        """The gradient of ``sum_i w_i Tr(S_i X0_i(C)) + feed * feedthrough(C)`` in C with S held: m x m'
        (``W``: :meth:`input` at B and C, when the caller has it)."""
        W = self.input(B, C) if W is None else W
        G = -2.0 * np.einsum("i,iam,ian,bn->mb", w, B, S @ W, self.D21)
        if self.D11 is not None and self.D12 is not None and feed:  # (D11 and D12 go together)
            E = self.D11 - self.D12 @ C @ self.D21
            G = G - 2.0 * feed * self.D12.T @ E @ self.D21.T
        return G

    def scaled(self, tx: np.ndarray, tu: np.ndarray, ty: np.ndarray) -> Disturbance:
        """In the scaled coordinates of :mod:`mecc_nlp.lq.scaling`: ``Tx^-1 B1``, ``Ty^-1 D21``, ``D12 Tu``."""
        return Disturbance(
            self.B1 / tx[:, None],
            self.D21 / ty[:, None],
            self.D11,
            None if self.D12 is None else self.D12 * tu[None, :],
        )
