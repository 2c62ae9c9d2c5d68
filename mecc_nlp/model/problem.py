"""Plant families, weights, design points and gain structure: the problem.

A design problem is the family of linear plants

    x' = A(w) x + B(w) u,    y = H(w) x,    u = -C y,

evaluated at N design points w_1 ... w_N with weights p_1 ... p_N (non-negative,
summing to one), the quadratic cost weights Q (n x n, positive semidefinite),
R (m x m, positive definite), the initial-state covariance X0 (n x n, positive
definite) and a boolean mask over C (m x m') whose False entries are structural
zeros of the gain. The expected cost of a gain C is

    J(C) = sum_i p_i Tr(S_i X0),

where S_i solves the Lyapunov equation (7) of the paper at point i.

The problem is an immutable value, validated once when built; every array is
stored as a read-only float array. Solvers (:mod:`mecc_nlp.methods.nlp`,
:mod:`mecc_nlp.methods.gradient`) read only the stacked matrices ``A``, ``B``, ``H``
at the design points and the weights.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mecc_nlp.errors import DimensionError, MeccWarning, OptionError, ProblemError
from mecc_nlp.model.points import Envelope, PointSet

#: Q counts as "indefinite by rounding" (warning, not error) when its smallest
#: eigenvalue is at least ``-Q_ROUNDING_TOL`` times its largest: a matrix printed
#: to three or four significant digits lands inside this band, a genuinely
#: indefinite weight does not.
Q_ROUNDING_TOL = 1e-3
#: X0's eigenvalues below this fraction of its largest count as zero (a singular X0 is warned about).
SINGULAR_TOL = 1e-12
#: Relative asymmetry accepted (and removed) in Q, R and X0.
SYMMETRY_TOL = 1e-9

Q_REPAIRS = ("keep", "nearest")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _shape(a: np.ndarray) -> str:
    return "x".join(str(s) for s in a.shape) if a.ndim else "a scalar"


def _matrix(name: str, value: Any, where: str = "") -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{name}{where} must be a real matrix; got {type(value).__name__} ({exc})") from None
    if a.ndim == 0:
        a = a.reshape(1, 1)
    if a.ndim != 2:
        raise DimensionError(f"{name}{where} must be a 2-D matrix; got an array of shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise ProblemError(
            f"{name}{where} has a non-finite entry {a[bad]} at {bad}; every entry must be a finite number"
        )
    return a


class Stacked:
    """A matrix spec evaluated at all the points at once: the batched protocol.

    A subclass implements :meth:`stack`, ``W`` (N x k) to an N x rows x cols
    array; calling the spec at one point evaluates a stack of one. The plant
    transforms (:mod:`mecc_nlp.forms.discrete`, :mod:`mecc_nlp.forms.compensator`) and the
    per-model matrices (:func:`by_model`) are stacked this way, so that no
    Python function runs once per point of a dense grid.

    Attributes
    ----------
    thread_safe : bool
        Whether :meth:`stack` may run on worker threads (numpy only): the
        dense-grid post-check then evaluates batches of the grid in parallel.
        Default False, since a user's code need not be thread-safe.
    expensive : bool
        Whether one evaluation costs more than forming the closed loops from
        stored stacks (a matrix exponential, a user's function): the post-check
        then keeps the stacks of a grid for the next gain checked on it.
        Default True.
    """

    thread_safe: bool = False
    expensive: bool = True

    def stack(self, W: np.ndarray) -> np.ndarray:
        """The matrix at every row of ``W`` (N x k): an N x rows x cols array."""
        raise NotImplementedError

    def __call__(self, w: Any) -> np.ndarray:
        return self.stack(np.atleast_2d(np.asarray(w, dtype=float)))[0]


class Affine(Stacked):
    """A matrix affine in the parameters: ``M(w) = M0 + sum_k w_k M_k``.

    Parameters
    ----------
    M0 : array_like
        The value at ``w = 0``.
    *Mk : array_like
        One sensitivity matrix per parameter, each of the shape of ``M0``.
    """

    thread_safe = True
    expensive = False

    def __init__(self, M0: Any, *Mk: Any):
        self.M0 = _readonly(_matrix("M0", M0))
        mats = []
        for k, M in enumerate(Mk, start=1):
            M = _matrix(f"M{k}", M)
            if M.shape != self.M0.shape:
                raise DimensionError(f"sensitivity M{k} must be {_shape(self.M0)} like M0; got {_shape(M)}")
            mats.append(M)
        self.Mk = _readonly(np.stack(mats) if mats else np.zeros((0,) + self.M0.shape))

    @property
    def n_params(self) -> int:
        return self.Mk.shape[0]

    def __call__(self, w: Any) -> np.ndarray:
        w = np.asarray(w, dtype=float).reshape(-1)
        return self.M0 + np.tensordot(w, self.Mk, axes=1)

    def stack(self, W: np.ndarray) -> np.ndarray:
        """Evaluate at every row of ``W`` (N x k) at once: an N x rows x cols array."""
        return self.M0[None] + np.tensordot(W, self.Mk, axes=(1, 0))

    def __repr__(self) -> str:
        return f"Affine({_shape(self.M0)}, {self.n_params} parameter(s))"


class ByModel(Stacked):
    """One matrix per model, ``matrices[i]`` at ``w = (i,)``: a spec of a multi-model problem
    (its points numbered 0..K-1), stacked by indexing.

    Parameters
    ----------
    matrices : sequence of array_like
        The matrix of each model.
    name : str, optional
        The matrix's name in error messages (``"A"``, ``"B"``, ``"H"``).
    """

    thread_safe = True
    expensive = False

    def __init__(self, matrices: Sequence[Any], name: str = "M"):
        self.matrices = list(matrices)
        self.name = name
        # anything irregular (not numbers, a scalar, a shape changing between models, a non-finite
        # entry) goes the per-point way of _stack_spec, whose messages name the matrix and the point
        try:
            arrays = [np.asarray(M, dtype=float) for M in self.matrices]
        except (TypeError, ValueError):
            arrays = []
        uniform = bool(arrays) and all(a.ndim == 2 and a.shape == arrays[0].shape for a in arrays)
        self._stacked = np.stack(arrays) if uniform and all(np.isfinite(a).all() for a in arrays) else None

    def __call__(self, w: Any) -> Any:
        return self.matrices[int(round(float(np.asarray(w, dtype=float).reshape(-1)[0])))]

    def stack(self, W: np.ndarray) -> np.ndarray:
        W = np.atleast_2d(np.asarray(W, dtype=float))
        K = len(self.matrices)
        index = np.rint(W[:, 0]).astype(int) if W.shape[1] else np.zeros(W.shape[0], dtype=int)
        if self._stacked is None or index.size and not (-K <= index.min() and index.max() < K):
            return _stack_spec(self.name, self.__call__, W)  # the bound method: point by point
        return self._stacked[index]

    def __repr__(self) -> str:
        return f"ByModel({len(self.matrices)} model(s))"


MatrixSpec = np.ndarray | Sequence | Affine | Stacked | Callable[[np.ndarray], Any]


def _stack_spec(name: str, spec: MatrixSpec, W: np.ndarray) -> np.ndarray:
    """Evaluate a constant, affine, stacked or callable matrix at every design point."""
    N, k = W.shape
    if isinstance(spec, Affine):
        if spec.n_params not in (0, k):
            raise DimensionError(
                f"{name} is affine in {spec.n_params} parameter(s) but the design points have {k}; "
                f"give one sensitivity matrix per parameter"
            )
        if spec.n_params == 0:
            return np.broadcast_to(spec.M0, (N,) + spec.M0.shape).copy()
        return spec.stack(W)
    if isinstance(spec, Stacked):
        try:
            M = np.asarray(spec.stack(W), dtype=float)
        except (DimensionError, ProblemError):
            raise
        except Exception as exc:  # the user's stack failed: say which matrix
            raise ProblemError(f"{name}.stack(W) raised {type(exc).__name__}: {exc}") from exc
        if M.ndim != 3 or M.shape[0] != N:
            raise DimensionError(
                f"{name}.stack(W) must return an array of shape ({N}, rows, cols); got shape {M.shape}"
            )
        return M
    if callable(spec):
        out = []
        for i in range(N):
            try:
                value = spec(W[i].copy())
            except Exception as exc:  # the user's function failed: say where
                raise ProblemError(
                    f"{name}(w) raised {type(exc).__name__} at point {i} (w = {W[i].tolist()}): {exc}"
                ) from exc
            M = _matrix(name, value, f" at point {i}")
            if out and M.shape != out[0].shape:
                raise DimensionError(f"{name} at point {i} must be {_shape(out[0])} like at point 0; got {_shape(M)}")
            out.append(M)
        return np.stack(out)
    M = _matrix(name, spec)
    return np.broadcast_to(M, (N,) + M.shape).copy()


class PlantModel:
    """A plant family evaluated jointly and batched: A, B and H from one :meth:`stack` call.

    The form of the plant transforms (the sampled plant of
    :mod:`mecc_nlp.forms.discrete`, the plant augmented with a compensator of
    :mod:`mecc_nlp.forms.compensator`) and of :meth:`Plant.from_function`; a
    :class:`Plant` holds one through :meth:`Plant.from_model`. The attributes
    ``thread_safe`` and ``expensive`` mean what they mean for :class:`Stacked`.
    """

    thread_safe: bool = False
    expensive: bool = True

    def stack(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """A, B, H at every row of ``W`` (N x k): N x n x n, N x n x m and N x m' x n (or None: H = I)."""
        raise NotImplementedError

    def closed_loops(self, W: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``A - B C H`` at every row of ``W``; a model may form it without the full stacks."""
        A, B, H = Plant._checked(*self.stack(W), W.shape[0])
        return A - B @ C @ H

    def sampled(self, dt: float) -> PlantModel | None:
        """This model sampled with a zero-order hold when it knows a better form than the hold of
        its stacks (the compensator's augmentation: its plant sampled, the compensator digital);
        None: sample the stacks (:func:`mecc_nlp.forms.discrete.sampled_plant`)."""
        return None


class _Joint(PlantModel):
    """A function ``w -> (A, B[, H])`` behind :meth:`Plant.from_function`, evaluated once per point."""

    def __init__(self, function: Callable[[np.ndarray], Any]):
        self.function = function

    def stack(self, W: np.ndarray) -> list[np.ndarray]:
        parts: list[list[np.ndarray]] = [[], [], []]
        for i in range(W.shape[0]):
            try:
                value = self.function(W[i].copy())
            except Exception as exc:  # the user's function failed: say where
                raise ProblemError(
                    f"the plant function raised {type(exc).__name__} at point {i} (w = {W[i].tolist()}): {exc}"
                ) from exc
            if not isinstance(value, tuple | list) or len(value) not in (2, 3):
                raise ProblemError(
                    f"the plant function must return (A, B) or (A, B, H); at point {i} it returned "
                    f"{type(value).__name__}"
                )
            for k, name in enumerate("ABH"[: len(value)]):
                M = _matrix(name, value[k], f" at point {i}")
                if parts[k] and M.shape != parts[k][0].shape:
                    raise DimensionError(
                        f"{name} at point {i} must be {_shape(parts[k][0])} like at point 0; got {_shape(M)}"
                    )
                parts[k].append(M)
        if parts[2] and len(parts[2]) != W.shape[0]:
            raise ProblemError("the plant function returned H at some points but not at others")
        return [np.stack(p) if p else None for p in parts]


class _Part(Stacked):
    """One matrix of a :class:`PlantModel` (stacked on its own, or jointly by :meth:`Plant.stack`)."""

    def __init__(self, joint: PlantModel, k: int):
        self.joint, self.k = joint, k

    @property
    def thread_safe(self) -> bool:
        return self.joint.thread_safe

    @property
    def expensive(self) -> bool:
        return self.joint.expensive

    def stack(self, W: np.ndarray) -> np.ndarray:
        A, B, H = self.joint.stack(np.atleast_2d(np.asarray(W, dtype=float)))
        M = (A, B, H)[self.k]
        return np.broadcast_to(np.eye(A.shape[1]), A.shape).copy() if M is None else M


#: The fields a :class:`Plant` and a :class:`Problem` share: the plant model's names, units and
#: sample time, which the problem takes from its plant unless given its own.
PLANT_LABELS = ("state_names", "input_names", "output_names", "state_units", "input_units", "output_units", "dt")


def _constant(M: Any) -> bool:
    """Whether a matrix spec does not depend on the parameters (None is H's identity)."""
    if M is None or isinstance(M, np.ndarray):
        return True
    return isinstance(M, Affine) and M.n_params == 0


def _value(M: Any) -> np.ndarray:
    return M.M0 if isinstance(M, Affine) else np.asarray(M, dtype=float)


@dataclass(frozen=True)
class Plant:
    """A plant family ``x' = A(w)x + B(w)u, y = H(w)x``.

    Each of ``A``, ``B``, ``H`` is a constant matrix, an :class:`Affine`
    matrix, a :class:`Stacked` spec or a callable ``w -> matrix``. ``H``
    defaults to the identity (full state feedback). A plant evaluated jointly
    is a :class:`PlantModel` (:meth:`from_model`, :meth:`from_function`).

    The names, units and sample time are the plant model's, all optional: a
    :class:`Problem` takes them from its plant unless given its own
    (``state_names``, ..., ``dt``), and the plant transforms carry them (the
    compensator adds its states ``xc1, ...``, sampling sets ``dt``).
    """

    A: MatrixSpec
    B: MatrixSpec
    H: MatrixSpec | None = None
    state_names: Sequence[str] | None = None
    input_names: Sequence[str] | None = None
    output_names: Sequence[str] | None = None
    state_units: Sequence[str] | None = None
    input_units: Sequence[str] | None = None
    output_units: Sequence[str] | None = None
    dt: float | None = None

    @classmethod
    def affine(cls, A0, A_k=(), B0=None, B_k=(), H0=None, H_k=()) -> Plant:
        """The paper's form: ``A(w) = A0 + sum_k w_k A_k`` and likewise B and H."""
        if B0 is None:
            raise ProblemError("Plant.affine needs B0, the input matrix at w = 0")
        return cls(Affine(A0, *A_k), Affine(B0, *B_k), None if H0 is None else Affine(H0, *H_k))

    @classmethod
    def from_function(cls, function: Callable[[np.ndarray], Any]) -> Plant:
        """A plant from one function ``w -> (A, B)`` or ``w -> (A, B, H)``, called once per point.

        For models that produce all matrices together (a linearisation, a
        python-control model, a table lookup).
        """
        if not callable(function):
            raise ProblemError(f"Plant.from_function needs a callable w -> (A, B[, H]); got {type(function).__name__}")
        return cls.from_model(_Joint(function))

    @classmethod
    def from_model(cls, model: PlantModel, **labels: Any) -> Plant:
        """A plant evaluated jointly by a :class:`PlantModel` (one ``stack`` call gives A, B and H).

        Parameters
        ----------
        model : PlantModel
        **labels
            Names, units and ``dt`` (the fields of :data:`PLANT_LABELS`).
        """
        return cls(_Part(model, 0), _Part(model, 1), _Part(model, 2), **labels)

    @property
    def model(self) -> PlantModel | None:
        """The :class:`PlantModel` behind A, B and H, if the plant is evaluated jointly."""
        return self.A.joint if isinstance(self.A, _Part) else None

    @property
    def labels(self) -> dict:
        """The names, units and sample time (:data:`PLANT_LABELS`) as keyword arguments."""
        return {k: getattr(self, k) for k in PLANT_LABELS}

    def relabel(self, **labels: Any) -> Plant:
        """The same plant with other names, units or sample time."""
        return replace(self, **labels)

    @property
    def thread_safe(self) -> bool:
        """Whether evaluating the plant is numpy only (safe on the post-check's worker threads)."""
        if self.model is not None:
            return bool(self.model.thread_safe)
        return all(M is None or not callable(M) or (isinstance(M, Stacked) and M.thread_safe)
                   for M in (self.A, self.B, self.H))  # fmt: skip

    @property
    def expensive(self) -> bool:
        """Whether evaluating the plant costs more than forming closed loops from stored stacks."""
        if self.model is not None:
            return bool(self.model.expensive)
        return any(callable(M) and not (isinstance(M, Stacked) and not M.expensive) for M in (self.A, self.B, self.H))

    def constant_input_output(self) -> tuple[np.ndarray, np.ndarray] | None:
        """B and H as matrices when neither depends on the parameters (H None: the identity), else None."""
        if self.model is not None or not (_constant(self.B) and _constant(self.H)):
            return None
        B = _value(self.B)
        if B.ndim != 2:
            return None
        return B, (np.eye(B.shape[0]) if self.H is None else _value(self.H))

    def stack(self, W: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A, B, H at every row of ``W``: arrays N x n x n, N x n x m, N x m' x n.

        Shapes are checked with messages that name the matrix and the point.
        """
        W = np.atleast_2d(np.asarray(W, dtype=float))
        if self.model is not None:
            A, B, H = self.model.stack(W)
            return self._checked(A, B, H, W.shape[0])
        A = _stack_spec("A", self.A, W)
        B = _stack_spec("B", self.B, W)
        H = None if self.H is None else _stack_spec("H", self.H, W)
        return self._checked(A, B, H, W.shape[0])

    @staticmethod
    def _checked(A: np.ndarray, B: np.ndarray, H: np.ndarray | None, N: int):
        _, n, n2 = A.shape
        if n != n2:
            raise DimensionError(f"A at point 0 must be square (n x n); got {n}x{n2}")
        if B.shape[1] != n:
            raise DimensionError(f"B at point 0 must be {n}x{B.shape[2]} (n x m); got {B.shape[1]}x{B.shape[2]}")
        if H is None:
            H = np.broadcast_to(np.eye(n), (N, n, n)).copy()
        elif H.shape[2] != n:
            raise DimensionError(f"H at point 0 must be {H.shape[1]}x{n} (m' x n); got {H.shape[1]}x{H.shape[2]}")
        return A, B, H

    def closed_loops(self, W: Any, C: Any) -> np.ndarray:
        """``A(w) - B(w) C H(w)`` at every row of ``W`` (N x n x n), without stacking what is constant.

        When B and H do not depend on the parameters, ``B C H`` is formed once
        and an affine A is evaluated by one tensor product: the dense-grid
        post-check of a million points relies on this. A plant model forms its
        closed loops itself (:meth:`PlantModel.closed_loops`).
        """
        W = np.atleast_2d(np.asarray(W, dtype=float))
        C = np.asarray(C, dtype=float)
        if self.model is not None:
            return self.model.closed_loops(W, C)
        BH = self.constant_input_output()
        if BH is not None and (isinstance(self.A, Affine) or _constant(self.A)):
            A0 = _value(self.A)
            B, H = BH
            if A0.ndim != 2 or B.shape[0] != A0.shape[0] or H.ndim != 2 or H.shape[1] != A0.shape[0]:
                A, B_, H_ = self.stack(W)  # let the general path give the shape error
                return A - B_ @ C @ H_
            base = A0 - B @ C @ H
            if isinstance(self.A, Affine) and self.A.n_params:
                if self.A.n_params != W.shape[1]:
                    self.stack(W)  # raises the parameter-count error
                out = np.tensordot(W, self.A.Mk, axes=(1, 0))
                out += base
                return out
            return np.broadcast_to(base, (W.shape[0],) + base.shape).copy()
        A, B, H = self.stack(W)
        return A - B @ C @ H

    def at(self, w: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A, B, H at a single parameter vector ``w``."""
        A, B, H = self.stack(np.atleast_2d(np.asarray(w, dtype=float)))
        return A[0], B[0], H[0]


def nearest_psd(M: np.ndarray) -> np.ndarray:
    """Nearest symmetric positive semidefinite matrix in the Frobenius norm (Higham 1988).

    The symmetric part with its negative eigenvalues set to zero.
    """
    M = 0.5 * (np.asarray(M, dtype=float) + np.asarray(M, dtype=float).T)
    lam, V = np.linalg.eigh(M)
    out = (V * np.clip(lam, 0.0, None)) @ V.T
    return 0.5 * (out + out.T)


def by_model(matrices: Sequence[Any], name: str = "M") -> ByModel:
    """A matrix spec for one model per design point: ``matrices[i]`` at ``w = (i,)`` (the points
    of a multi-model problem are numbered 0..K-1); batched (:class:`ByModel`)."""
    return ByModel(matrices, name)


def loop_weight(Q, R, N, CH) -> np.ndarray:
    """``Q + (CH)'R CH - N CH - (N CH)'`` for CH of shape (..., m, n); N (n x m) may be None."""
    CHt = np.swapaxes(CH, -1, -2)
    M = Q + CHt @ R @ CH
    if N is not None:
        NCH = N @ CH
        M = M - NCH - np.swapaxes(NCH, -1, -2)
    return M


def gain_weight(R, N, CH) -> np.ndarray:
    """``R C H - N'`` (..., m x n): the factor of the closed-loop weight's derivative in C (eq. 13's R C H)."""
    E = R @ CH
    return E if N is None else E - N.T


def _symmetric(name: str, M: np.ndarray) -> np.ndarray:
    scale = max(np.abs(M).max(), np.finfo(float).tiny)
    asym = np.abs(M - M.T)
    if asym.max() > SYMMETRY_TOL * scale:
        i, j = np.unravel_index(np.argmax(asym), asym.shape)
        raise ProblemError(
            f"{name} must be symmetric; {name}[{i},{j}] = {M[i, j]:.6g} but {name}[{j},{i}] = {M[j, i]:.6g}"
        )
    return 0.5 * (M + M.T)


def _names(
    kind: str, given: Sequence[str] | None, count: int, default: Sequence[str], distinct: bool = True
) -> tuple[str, ...]:
    if given is None:
        return tuple(default)
    names = (given,) if isinstance(given, str) else tuple(str(s) for s in given)
    if len(names) != count:
        raise DimensionError(f"{kind} names must number {count}; got {len(names)}: {list(names)}")
    if distinct and len(set(names)) != len(names):
        raise ProblemError(f"{kind} names must be distinct; got {list(names)}")
    return names


@dataclass(frozen=True)
class Problem:
    """A minimum (discrete) expected cost design problem.

    Parameters
    ----------
    plant : Plant
        The plant family.
    Q, R, X0 : array_like
        State weight (n x n, symmetric positive semidefinite), input weight
        (m x m, symmetric positive definite), initial-state covariance (n x n,
        symmetric positive definite; the paper's choice is the identity).
    points : PointSet
        Design points and their weights.
    mask : array_like of bool, optional
        m x m' gain structure; False entries are structural zeros of C.
        Default: every entry free.
    state_names, input_names, output_names : sequence of str, optional
        Names used in results and reports; default the plant's
        (:class:`Plant` carries them), else ``x1, ...``, ``u1, ...`` and, with
        H the identity, the state names (``y1, ...`` otherwise).
    state_units, input_units, output_units : sequence of str, optional
        Units of each state, input and output (for reports); default the plant's.
    q_repair : {"keep", "nearest"}, optional
        What to do when Q is indefinite by rounding only (smallest eigenvalue
        at least ``-Q_ROUNDING_TOL`` times the largest): ``"keep"`` (default)
        uses Q as given and warns, ``"nearest"`` replaces it by its nearest
        positive semidefinite matrix. A more indefinite Q is an error.
    name : str, optional
        A short name for reports.
    info : dict, optional
        Free-form description (scenario options, atmosphere, ...), carried into results.
    envelope : Envelope, optional
        The region in physical coordinates the design must work over; every
        design is post-checked on a dense grid of it (:mod:`mecc_nlp.analysis.postcheck`).
        Design points given in the same coordinates must lie inside it.
    cross : array_like, optional
        The state-input cross weight N (n x m) of the cost
        ``x'Q x + 2 x'N u + u'R u`` (MATLAB's ``lqr(A, B, Q, R, N)``); the
        joint weight ``[[Q, N], [N', R]]`` must be positive semidefinite.
        Default: none. The H2 form sets it (:func:`mecc_nlp.forms.h2.h2_problem`).
    unweighted_inputs : sequence of int, optional
        Inputs with no weight in R (their rows and columns zero; R positive
        definite on the others): the compensator's state derivatives in the
        augmented problem of :mod:`mecc_nlp.forms.compensator`. Default: none.
    dt : float, optional
        Sample time (s) of a discrete-time plant ``x[k+1] = A x[k] + B u[k]``:
        the cost is then ``sum_k x'Q x + 2 x'N u + u'R u`` and eq. (7)
        becomes the Stein equation ``Ac' S Ac - S + M = 0``. Stability means
        every closed-loop eigenvalue inside the unit circle; margins and
        damping are read from the equivalent continuous eigenvalues
        ``ln(z) / dt`` (:meth:`s_plane`). Default: the plant's ``dt``
        (continuous time if it has none).
    """

    plant: Plant
    Q: Any
    R: Any
    X0: Any
    points: PointSet
    mask: Any = None
    state_names: Sequence[str] | None = None
    input_names: Sequence[str] | None = None
    output_names: Sequence[str] | None = None
    state_units: Sequence[str] | None = None
    input_units: Sequence[str] | None = None
    output_units: Sequence[str] | None = None
    q_repair: str | None = None
    name: str = "problem"
    info: dict = field(default_factory=dict)
    envelope: Envelope | None = None
    cross: Any = None
    unweighted_inputs: Sequence[int] | None = None
    dt: float | None = None
    # derived, set in __post_init__
    A: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    H: np.ndarray = field(init=False, repr=False)
    q_min_eig: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        def put(name, value):
            object.__setattr__(self, name, value)

        if not isinstance(self.plant, Plant):
            raise ProblemError(f"plant must be a mecc_nlp.Plant; got {type(self.plant).__name__}")

        def given(name):  # the problem's own argument, else the plant's
            value = getattr(self, name)
            return getattr(self.plant, name) if value is None else value

        if given("dt") is not None:
            raw = given("dt")
            numeric = isinstance(raw, (int, float, np.number)) and not isinstance(raw, bool)
            dt = float(raw) if numeric else None
            if dt is None or not np.isfinite(dt) or dt <= 0:
                raise ProblemError(f"dt must be a sample time > 0 in seconds (None: continuous time); got {raw!r}")
            put("dt", dt)
        if not isinstance(self.points, PointSet):
            raise ProblemError(f"points must be a mecc_nlp.PointSet; got {type(self.points).__name__}")
        env = self.envelope
        if env is not None:
            if not isinstance(env, Envelope):
                raise ProblemError(f"envelope must be a mecc_nlp.Envelope; got {type(env).__name__}")
            if tuple(self.points.coord_names) == env.names:
                outside = ~env.contains(self.points.coords)
                if outside.any():
                    i = int(np.argmax(outside))
                    box = " by ".join(f"{lo:,.6g}-{hi:,.6g} {u}".strip() for (lo, hi), u in zip(env.bounds, env.units))
                    raise ProblemError(f"design point {i} ({self.points.label(i)}) lies outside the envelope {box}")
        A, B, H = self.plant.stack(self.points.w)
        N, n, m = B.shape
        mp = H.shape[1]
        for name, M in (("A", A), ("B", B), ("H", H)):
            bad = ~np.isfinite(M).reshape(N, -1).all(axis=1)
            if bad.any():
                raise ProblemError(f"{name} at point {int(np.argmax(bad))} has non-finite entries")
        put("A", _readonly(A))
        put("B", _readonly(B))
        put("H", _readonly(H))

        Q = _symmetric("Q", _matrix("Q", self.Q))
        R = _symmetric("R", _matrix("R", self.R))
        X0 = _symmetric("X0", _matrix("X0", self.X0))
        for name, M, k, what in (("Q", Q, n, "n x n"), ("R", R, m, "m x m"), ("X0", X0, n, "n x n")):
            if M.shape != (k, k):
                raise DimensionError(f"{name} must be {k}x{k} ({what}); got {_shape(M)}")
        free_u = sorted({int(i) for i in (self.unweighted_inputs or ())})
        if any(not 0 <= i < m for i in free_u):
            raise DimensionError(f"unweighted_inputs must be input indices in 0..{m - 1}; got {free_u}")
        keep = [i for i in range(m) if i not in free_u]
        if free_u and np.any(R[free_u, :] != 0):
            raise ProblemError(f"R must be zero in the rows and columns of the unweighted inputs {free_u}")
        try:
            np.linalg.cholesky(R[np.ix_(keep, keep)])
        except np.linalg.LinAlgError:
            raise ProblemError(
                f"R must be positive definite; its smallest eigenvalue is {np.linalg.eigvalsh(R)[0]:.6g}"
            ) from None
        put("unweighted_inputs", tuple(free_u))
        lam_x = np.linalg.eigvalsh(X0)
        if not lam_x[-1] > 0 or lam_x[0] < -Q_ROUNDING_TOL * lam_x[-1]:
            raise ProblemError(
                f"X0 must be positive semidefinite and non-zero; its smallest eigenvalue is {lam_x[0]:.6g} "
                f"(use the identity when nothing is known about the initial state)"
            )
        if lam_x[0] <= SINGULAR_TOL * lam_x[-1]:
            rank = int((lam_x > SINGULAR_TOL * lam_x[-1]).sum())
            warnings.warn(
                f"X0 is singular (rank {rank} of {n}, as X0 = B1 B1' with fewer disturbances than states): "
                "the modes it does not excite do not enter the cost, so the optimal gain may not be unique; "
                "stability is still required at every design point",
                MeccWarning,
                stacklevel=3,
            )
            X0 = nearest_psd(X0)
        cross = None
        if self.cross is not None:
            cross = _matrix("cross", self.cross)
            if cross.shape != (n, m):
                raise DimensionError(f"cross (N) must be {n}x{m} (n x m); got {_shape(cross)}")
            if not np.any(cross):
                cross = None

        repair = "keep" if self.q_repair is None else self.q_repair
        if repair not in Q_REPAIRS:
            raise OptionError(f"q_repair must be one of {', '.join(Q_REPAIRS)}; got {repair!r}")
        lam = np.linalg.eigvalsh(Q)
        put("q_min_eig", float(lam[0]))
        top = max(abs(lam[-1]), np.finfo(float).tiny)
        if lam[0] < -Q_ROUNDING_TOL * top:
            raise ProblemError(
                f"Q must be positive semidefinite; its smallest eigenvalue is {lam[0]:.6g} "
                f"(largest {lam[-1]:.6g}), more than rounding can explain "
                f"(threshold {Q_ROUNDING_TOL:g} x largest)"
            )
        if lam[0] < 0:
            if repair == "nearest":
                Q = nearest_psd(Q)
            else:
                warnings.warn(
                    f"Q is indefinite by rounding: smallest eigenvalue {lam[0]:.4g} "
                    f"(largest {lam[-1]:.4g}); using Q as given. Pass q_repair='nearest' "
                    f"to use its nearest positive semidefinite matrix instead",
                    MeccWarning,
                    stacklevel=3,
                )
        if cross is not None and self.unweighted_inputs and np.any(cross[:, list(self.unweighted_inputs)] != 0):
            raise ProblemError("the cross weight N must be zero in the columns of the unweighted inputs")
        if cross is not None:
            # every closed-loop weight Q - N C H - H'C'N' + H'C'R C H is PSD iff the joint weight is
            schur = Q - cross @ np.linalg.pinv(R) @ cross.T
            lam_s = np.linalg.eigvalsh(0.5 * (schur + schur.T))
            top_j = max(abs(lam[-1]), float(np.abs(np.linalg.eigvalsh(R)).max()), np.finfo(float).tiny)
            if lam_s[0] < -Q_ROUNDING_TOL * top_j:
                raise ProblemError(
                    "the joint weight [[Q, N], [N', R]] must be positive semidefinite; Q - N R^-1 N' has "
                    f"smallest eigenvalue {lam_s[0]:.6g} (threshold {Q_ROUNDING_TOL:g} x {top_j:.6g})"
                )
            put("cross", _readonly(cross))
        else:
            put("cross", None)
        put("Q", _readonly(Q))
        put("R", _readonly(R))
        put("X0", _readonly(X0))
        put("q_repair", repair)

        if self.mask is None:
            mask = np.ones((m, mp), dtype=bool)
        else:
            mask = np.asarray(self.mask)
            if mask.dtype != bool:
                if not np.isin(mask, (0, 1)).all():
                    raise ProblemError("mask must hold booleans (True = free gain entry, False = structural zero)")
                mask = mask.astype(bool)
            if mask.ndim == 1 and m == 1:
                mask = mask.reshape(1, -1)
            if mask.shape != (m, mp):
                raise DimensionError(f"mask must be {m}x{mp} (m x m', like C); got {_shape(mask)}")
        if not mask.any():
            raise ProblemError("mask has no free entry: at least one gain entry must be free")
        mask = mask.copy()
        mask.setflags(write=False)
        put("mask", mask)

        put("state_names", _names("state", given("state_names"), n, [f"x{j + 1}" for j in range(n)]))
        put("input_names", _names("input", given("input_names"), m, [f"u{j + 1}" for j in range(m)]))
        identity_h = mp == n and np.allclose(H, np.eye(n)[None])
        default_out = self.state_names if identity_h else [f"y{j + 1}" for j in range(mp)]
        put("output_names", _names("output", given("output_names"), mp, default_out))
        put("state_units", _names("state unit", given("state_units"), n, [""] * n, False))
        put("input_units", _names("input unit", given("input_units"), m, [""] * m, False))
        default_out_units = self.state_units if identity_h else [""] * mp
        put("output_units", _names("output unit", given("output_units"), mp, default_out_units, False))
        put("info", dict(self.info))
        self._warn_if_gain_not_unique()

    def _warn_if_gain_not_unique(self) -> None:
        """Warn when the cost cannot tell some gains apart: it sees C only through C H_i.

        For input a with free outputs F_a, a change D_a of those gains leaves every
        C H_i unchanged iff D_a H_i[F_a, :] = 0 at every point, i.e. iff the rows
        H_i[F_a, :], stacked over the points, are linearly dependent (for example
        more outputs fed back than states). The optimum is then a flat set of equal
        gains; the reduced and gradient methods return one of them, the full-space
        NLP's Newton systems become singular.
        """
        for a in range(self.mask.shape[0]):
            free = np.flatnonzero(self.mask[a])
            if free.size < 2:
                continue
            stacked = np.concatenate(list(self.H[:, free, :]), axis=1)  # |F_a| x (N n)
            sv = np.linalg.svd(stacked, compute_uv=False)
            if int(np.sum(sv > 1e-10 * max(sv[0], 1e-300))) < free.size:
                names = ", ".join(self.output_names[j] for j in free)
                warnings.warn(
                    f"the gain is not unique: the outputs {names} fed back to input {self.input_names[a]} are "
                    f"linearly dependent at every design point (the cost sees C only through C H); many gains "
                    f"give the same cost. Feed back fewer outputs (method='reduced' or 'gradient' still returns one "
                    f"of them; the full-space NLP may fail)",
                    MeccWarning,
                    stacklevel=3,
                )

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        return self.A.shape[1]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[2]

    @property
    def n_outputs(self) -> int:
        return self.H.shape[1]

    @property
    def n_points(self) -> int:
        return self.A.shape[0]

    @property
    def weights(self) -> np.ndarray:
        return self.points.weights

    @property
    def n_free(self) -> int:
        return int(self.mask.sum())

    # ------------------------------------------------------------ gains
    def gain_from_free(self, values: Any) -> np.ndarray:
        """The full m x m' gain with ``values`` in the free entries (row-major) and exact zeros elsewhere."""
        values = np.asarray(values, dtype=float).reshape(-1)
        if values.size != self.n_free:
            raise DimensionError(f"the gain has {self.n_free} free entries; got {values.size} values")
        C = np.zeros(self.mask.shape)
        C[self.mask] = values
        return C

    def gain_matrix(self, C: Any, name: str = "gain") -> np.ndarray:
        """Any m x m' gain as a float array (a single input's gain may be given flat); the
        structure is not checked (see :meth:`check_gain`)."""
        if np.ndim(C) == 1:  # a single input's gain given flat
            C = np.reshape(C, (1, -1))
        C = _matrix(name, C)
        if C.shape != self.mask.shape:
            if self.n_inputs == 1 and C.size == self.mask.size:
                return C.reshape(self.mask.shape)
            raise DimensionError(f"{name} must be {self.mask.shape[0]}x{self.mask.shape[1]} (m x m'); got {_shape(C)}")
        return C

    def check_gain(self, C: Any, name: str = "gain") -> np.ndarray:
        """Validate a full gain against the structure; return it as a float array."""
        C = self.gain_matrix(C, name)
        off = (~self.mask) & (C != 0)
        if off.any():
            i, j = np.argwhere(off)[0]
            raise ProblemError(
                f"{name}[{i},{j}] = {C[i, j]:.6g} but that entry is a structural zero "
                f"(input {self.input_names[i]}, output {self.output_names[j]} is not fed back)"
            )
        return C

    @property
    def discrete(self) -> bool:
        return self.dt is not None

    def s_plane(self, ev: Any) -> np.ndarray:
        """Continuous-equivalent eigenvalues: ``ev`` itself in continuous time, ``ln(z) / dt`` in
        discrete time (so Re < 0 means |z| < 1, and decay rates and damping read as usual)."""
        ev = np.asarray(ev)
        if self.dt is None:
            return ev
        out = np.empty(ev.shape, dtype=complex)
        with np.errstate(divide="ignore"):  # z = 0 (a deadbeat mode): Re = -inf
            out.real = np.log(np.abs(ev)) / self.dt
        out.imag = np.angle(ev) / self.dt
        return out

    def loop_eigvals(self, Acl: Any) -> np.ndarray:
        """The continuous-equivalent eigenvalues (:meth:`s_plane`) of closed-loop matrices."""
        return self.s_plane(np.linalg.eigvals(Acl))

    def shift_loop(self, Acl: np.ndarray, sigma: float) -> np.ndarray:
        """Closed loops whose eigenvalues move by ``-sigma`` in the s-plane: ``Acl - sigma I``
        (continuous) or ``exp(-sigma dt) Acl`` (discrete); used by the start-up homotopy."""
        if not sigma:
            return Acl
        if self.dt is None:
            return Acl - sigma * np.eye(Acl.shape[-1])
        return Acl * np.exp(-sigma * self.dt)

    def closed_loop_weight(self, C: Any) -> np.ndarray:
        """The state weight of the closed loop at every design point (N x n x n):
        ``Q + H'C'R C H - N C H - H'C'N'`` (N the cross weight, if any)."""
        return loop_weight(self.Q, self.R, self.cross, np.asarray(C, dtype=float) @ self.H)

    def closed_loop(self, C: Any) -> np.ndarray:
        """Closed-loop matrices ``A_i - B_i C H_i`` at every design point (N x n x n)."""
        C = np.asarray(C, dtype=float)
        return self.A - self.B @ C @ self.H

    def _replace(self, **changes) -> Problem:
        # the user has been warned about Q once, when this problem was built
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeccWarning)
            return replace(self, **changes)

    def labelled_plant(self) -> Plant:
        """The plant carrying this problem's names, units and sample time (what a plant transform
        starts from: the problem's own names override the plant's)."""
        return self.plant.relabel(**{k: getattr(self, k) for k in PLANT_LABELS})

    def derive(self, plant: Plant | None = None, *, quiet: Sequence[str] = (), **changes: Any) -> Problem:
        """The problem of a transform: ``changes`` replaced, every other field carried.

        Parameters
        ----------
        plant : Plant, optional
            A transformed plant; the names, units and ``dt`` are then the new
            plant's (:data:`PLANT_LABELS`: a transform transforms them on the
            plant, :meth:`labelled_plant`) unless ``changes`` gives them.
        quiet : sequence of str
            Beginnings of further :class:`MeccWarning` messages not to repeat
            (a transform's known consequences, e.g. ``"X0 is singular"``).
        **changes
            Any other constructor arguments (Q, R, X0, mask, name, info, ...).

        Notes
        -----
        The warning that Q is indefinite by rounding is not repeated: it was
        given when this problem was built.
        """
        if plant is not None:
            changes = {**{k: None for k in PLANT_LABELS}, "plant": plant, **changes}
        with warnings.catch_warnings():
            for message in ("Q is indefinite by rounding", *quiet):
                warnings.filterwarnings("ignore", message=message, category=MeccWarning)
            return replace(self, **changes)

    def with_points(self, points: PointSet) -> Problem:
        """The same problem at other design points."""
        return self._replace(points=points)

    def with_mask(self, mask: Any) -> Problem:
        """The same problem with another gain structure."""
        return self._replace(mask=mask)

    def describe(self) -> dict:
        """A JSON-friendly summary of the problem."""
        return {
            "name": self.name,
            "n_states": self.n_states,
            "n_inputs": self.n_inputs,
            "n_outputs": self.n_outputs,
            "n_points": self.n_points,
            "states": list(self.state_names),
            "inputs": list(self.input_names),
            "outputs": list(self.output_names),
            "mask": self.mask.astype(int).tolist(),
            "q_repair": self.q_repair,
            "q_min_eig": self.q_min_eig,
            "cross_weight": self.cross is not None,
            "dt": self.dt,
            **self.info,
        }
