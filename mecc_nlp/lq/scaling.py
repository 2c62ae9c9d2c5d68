"""Diagonal scaling of states, inputs and outputs, shared by all three methods.

Physical units can make a problem badly conditioned: the RPV's sideslip v is in
ft/s and the rest in rad and rad/s, so Q's diagonal spans 0.14 to 4,554. All three
methods work in scaled coordinates

    x = Tx xs,   u = Tu us,   y = Ty ys,

chosen so that Q and R have unit diagonals (``Tx = diag(Q)^-1/2``,
``Tu = diag(R)^-1/2``) and H maps scaled states to outputs of unit size
(``Ty = diag`` of the row norms of ``H Tx``). Then

    As = Tx^-1 A Tx,  Bs = Tx^-1 B Tu,  Hs = Ty^-1 H Tx,
    Qs = Tx Q Tx,     Rs = Tu R Tu,     X0s = Tx^-1 X0 Tx^-1,   Ns = Tx N Tu,
    Cs = Tu^-1 C Ty,  Ss = Tx S Tx,     Ls = Tx^-1 L Tx^-1,

and every cost ``Tr(S X0) = Tr(Ss X0s)`` is unchanged. The structural zeros of
C stay where they are, as all scalings are diagonal. Users never see scaled
quantities: results are unscaled by the solvers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mecc_nlp.model.gains import GainMap
from mecc_nlp.model.problem import Problem

#: Diagonal weights below this fraction of the largest count as unweighted for the scaling: a
#: weight of 1e-14 next to 1 would scale its state by 1e7 and wreck the conditioning it is for.
SCALE_FLOOR = 1e-8
#: The largest factor a state, input or output is scaled by (and the smallest, inverted).
SCALE_LIMIT = 1e50


def _positive_scale(d: np.ndarray) -> np.ndarray:
    """``d**-1/2`` where d > 0 (at least :data:`SCALE_FLOOR` x the largest); unweighted entries get
    the geometric mean of the others."""
    d = np.asarray(d, dtype=float)
    out = np.ones_like(d)
    pos = d > SCALE_FLOOR * d.max(initial=0.0)
    if pos.any():
        out[pos] = 1.0 / np.sqrt(d[pos])
        out[~pos] = np.exp(np.mean(np.log(out[pos])))
    # a weight near the smallest doubles (1e-320) would scale by 1e160 and overflow the scaled gains
    return np.clip(out, 1.0 / SCALE_LIMIT, SCALE_LIMIT)


@dataclass(frozen=True)
class Scaling:
    tx: np.ndarray
    tu: np.ndarray
    ty: np.ndarray

    @classmethod
    def for_problem(cls, problem: Problem) -> Scaling:
        tx = _positive_scale(np.diag(problem.Q))
        tu = _positive_scale(np.diag(problem.R))
        HT = problem.H.mean(axis=0) * tx[None, :]
        ty = np.linalg.norm(HT, axis=1)
        ty[ty == 0] = 1.0
        return cls(tx, tu, ty)

    @classmethod
    def identity(cls, problem: Problem) -> Scaling:
        return cls(np.ones(problem.n_states), np.ones(problem.n_inputs), np.ones(problem.n_outputs))

    # ------------------------------------------------------------- plants
    def plants(self, problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tx, tu, ty = self.tx, self.tu, self.ty
        As = problem.A * tx[None, None, :] / tx[None, :, None]
        Bs = problem.B * tu[None, None, :] / tx[None, :, None]
        Hs = problem.H * tx[None, None, :] / ty[None, :, None]
        return As, Bs, Hs

    def weights(self, problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tx, tu = self.tx, self.tu
        Qs = problem.Q * np.outer(tx, tx)
        Rs = problem.R * np.outer(tu, tu)
        X0s = problem.X0 / np.outer(tx, tx)
        return Qs, Rs, X0s

    def cross(self, problem: Problem) -> np.ndarray | None:
        """The scaled cross weight ``Ns = Tx N Tu`` (None without one)."""
        if problem.cross is None:
            return None
        return problem.cross * np.outer(self.tx, self.tu)

    # -------------------------------------------------------------- gains
    def gain_to_scaled(self, C: np.ndarray) -> np.ndarray:
        return np.asarray(C, dtype=float) * self.ty[None, :] / self.tu[:, None]

    def gain_from_scaled(self, Cs: np.ndarray) -> np.ndarray:
        return np.asarray(Cs, dtype=float) * self.tu[:, None] / self.ty[None, :]

    def gain_map(self, problem: Problem) -> GainMap:
        """The problem's gain structure in scaled coordinates (parameters the scaled independent entries)."""
        return problem.gains.scaled(self.ty[None, :] / self.tu[:, None])

    def gradient_to_scaled(self, G: np.ndarray) -> np.ndarray:
        """dJ/dCs from dJ/dC (the chain rule of ``C = Tu Cs Ty^-1``)."""
        return np.asarray(G, dtype=float) * self.tu[:, None] / self.ty[None, :]

    def S_from_scaled(self, Ss: np.ndarray) -> np.ndarray:
        return Ss / np.outer(self.tx, self.tx)

    def L_from_scaled(self, Ls: np.ndarray) -> np.ndarray:
        return Ls * np.outer(self.tx, self.tx)
