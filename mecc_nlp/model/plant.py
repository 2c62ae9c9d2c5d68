"""Plant families: ``x' = A(w) x + B(w) u, y = H(w) x`` at any number of parameter vectors.

A matrix of the family is a constant, an :class:`Affine` matrix (the paper's
form), a per-model table (:class:`ByModel`), any batched :class:`Stacked` spec,
or a callable ``w -> matrix``; a :class:`PlantModel` gives all three matrices
together (a sampled plant, a compensator-augmented one, a python-control model).
:class:`Plant` evaluates them at a stack of parameter vectors, checks their
shapes with messages that name the matrix and the point, and may carry the
signal names, units and sample time of the model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Sequence, Sized
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mecc_nlp.errors import DimensionError, MeccError, ProblemError

#: The largest magnitude of a matrix entry the computations carry: the cost, its gradient and the
#: Newton steps multiply the plant and weight matrices together (squares and higher products), so
#: an entry beyond about 1e100 overflows double precision (1.8e308) on the way. Rescale the states,
#: inputs or time instead (the optimal gain scales with them).
MAX_ENTRY = 1e100


def real_array(name: str, value: Any, where: str = "", what: str = "a real matrix") -> np.ndarray:
    """``value`` as a float array, refused with a message naming ``name`` when it is not real numbers.

    Refused: complex values (a complex numpy array is never cast to its real part), ragged nested
    lists (rows of unequal length), generators and iterators (give a list or an array), strings,
    and anything else numpy cannot read as real numbers.
    """
    if isinstance(value, (str, bytes)):
        raise ProblemError(f"{name}{where} must be {what}; got a string {value!r}")
    if value is None:
        raise ProblemError(f"{name}{where} must be {what}; got None (give its value)")
    if isinstance(value, np.ma.MaskedArray) and np.ma.getmaskarray(value).any():
        raise ProblemError(f"{name}{where} must be {what}; got a masked array with masked entries (no value there)")
    if isinstance(value, (set, frozenset, dict)):
        raise ProblemError(
            f"{name}{where} must be {what}; got a {type(value).__name__}, which has no order of entries "
            "(give a list or a numpy array)"
        )
    if not isinstance(value, np.ndarray) and (
        isinstance(value, Iterator) or (isinstance(value, Iterable) and not isinstance(value, Sized))
    ):
        raise ProblemError(
            f"{name}{where} must be {what}; got a {type(value).__name__}, which numpy cannot read "
            "(give a list or a numpy array, e.g. list(...))"
        )
    try:
        a = np.asarray(value)
        if a.dtype == object:  # numbers of other types (Fraction, Decimal, ...): read them as real
            if any(v is None for v in a.reshape(-1)):
                raise ProblemError(f"{name}{where} must be {what}; it holds None where a number belongs")
            a = np.asarray(value, dtype=complex if any(isinstance(v, complex) for v in a.reshape(-1)) else float)
    except ProblemError:
        raise
    except OverflowError:  # a Python int beyond double precision (10**400)
        raise ProblemError(
            f"{name}{where} must be {what}; got a number too large for double precision (|x| < 1.8e308): rescale it"
        ) from None
    except (TypeError, ValueError) as exc:
        text = str(exc)
        ragged = "inhomogeneous" in text or "sequence" in text
        hint = "its rows have unequal lengths: every row must have the same number of entries" if ragged else text
        raise ProblemError(f"{name}{where} must be {what}; got a {type(value).__name__} ({hint})") from None
    if np.iscomplexobj(a):
        flat = a.reshape(-1)
        bad = np.flatnonzero(flat.imag != 0)
        detail = (
            f"entry {tuple(int(i) for i in np.unravel_index(bad[0], a.shape))} is {flat[bad[0]]}"
            if bad.size
            else "an array of complex type"
        )
        raise ProblemError(
            f"{name}{where} must be {what}; got complex values ({detail}). Give real numbers: a complex "
            "array is not cast to its real part (for a complex model give its real form)"
        )
    if a.dtype.kind not in "biuf":
        raise ProblemError(f"{name}{where} must be {what}; got an array of {a.dtype} values")
    return np.asarray(a, dtype=float)


def check_scale(name: str, a: np.ndarray, where: str = "") -> None:
    """Refuse entries beyond :data:`MAX_ENTRY` in magnitude, naming the matrix and the entry."""
    big = np.abs(a) > MAX_ENTRY
    if big.any():
        idx = tuple(int(i) for i in np.argwhere(big)[0])
        raise ProblemError(
            f"{name}{where} has an entry {a[idx]:.3g} at {idx}, beyond what double precision carries through "
            f"the cost's products (|entry| <= {MAX_ENTRY:.0e}: squares and products overflow 1.8e308); "
            "rescale the states, inputs or weights (the optimal gain scales with them)"
        )


@contextmanager
def _at_point(i: int) -> Iterator[None]:
    """Mark an error raised while evaluating the plant at row ``i`` of W with ``err.point = i``, so
    that a caller evaluating other points than the design points (the post-check's grid) can name
    the point in its own terms (:func:`relocate`)."""
    try:
        yield
    except MeccError as err:
        if getattr(err, "point", None) is None:
            err.point = i
        raise


def relocate(err: MeccError, offset: int, label: Callable[[int], str]) -> MeccError:
    """The error ``err`` of a plant evaluated at rows ``offset + err.point`` of some W, its
    "at point i" replaced by ``label(offset + i)`` (the post-check: a grid point by its
    coordinates, not a design point's number); ``err`` itself when it names no point."""
    import re

    i = getattr(err, "point", None)
    if i is None:
        return err
    text = re.sub(rf" at point {i}\b( \(w = \[[^\]]*\]\))?", "", str(err), count=1)
    text = text.replace(f"at point {i} it", "there it")
    new = type(err)(f"{label(offset + i)}: {text}")
    new.point = offset + i
    return new


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _shape(a: np.ndarray) -> str:
    return "x".join(str(s) for s in a.shape) if a.ndim else "a scalar"


def _matrix(name: str, value: Any, where: str = "") -> np.ndarray:
    a = real_array(name, value, where)
    if a.ndim == 0:
        a = a.reshape(1, 1)
    if a.ndim != 2:
        raise DimensionError(f"{name}{where} must be a 2-D matrix; got an array of shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise ProblemError(
            f"{name}{where} has a non-finite entry {a[bad]} at {bad}; every entry must be a finite number"
        )
    check_scale(name, a, where)
    return a


class Stacked(ABC):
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

    @abstractmethod
    def stack(self, W: np.ndarray) -> np.ndarray:
        """The matrix at every row of ``W`` (N x k): an N x rows x cols array."""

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
        """The number of parameters k (the matrices beside the constant one)."""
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
        if isinstance(matrices, (str, bytes, set, frozenset, dict)) or not np.iterable(matrices):
            raise ProblemError(
                f"{name}: by_model takes a list of matrices, one per model; got {type(matrices).__name__}"
            )
        self.matrices = list(matrices)
        self.name = name
        if not self.matrices:
            raise ProblemError(f"{name}: by_model needs at least one matrix (one per model)")
        # anything irregular (not numbers, a scalar, a shape changing between models, a non-finite
        # entry) goes the per-point way of _stack_spec, whose messages name the matrix and the point
        try:
            arrays = [real_array(name, M) for M in self.matrices]
        except ProblemError:
            arrays = []
        uniform = bool(arrays) and all(a.ndim == 2 and a.shape == arrays[0].shape for a in arrays)
        regular = uniform and all(np.isfinite(a).all() and not (np.abs(a) > MAX_ENTRY).any() for a in arrays)
        self._stacked = np.stack(arrays) if regular else None

    def _index(self, W: np.ndarray) -> np.ndarray:
        """The model numbers of the rows of W: whole numbers in 0..K-1, else a ProblemError (a point
        between two models, or a negative number, would silently pick some model)."""
        K = len(self.matrices)
        x = W[:, 0] if W.shape[1] else np.zeros(W.shape[0])
        bad = (x != np.rint(x)) | (x < 0) | (x > K - 1)
        if bad.any():
            i = int(np.argmax(bad))
            raise ProblemError(
                f"{self.name} is given per model (models 0..{K - 1}, numbered by the first parameter); point {i} "
                f"has w = {x[i]:g}, which is no model's number"
            )
        return x.astype(int)

    def __call__(self, w: Any) -> Any:
        return self.matrices[int(self._index(np.atleast_2d(np.asarray(w, dtype=float)))[0])]

    def stack(self, W: np.ndarray) -> np.ndarray:
        W = np.atleast_2d(np.asarray(W, dtype=float))
        index = self._index(W)
        if self._stacked is None:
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
            M = real_array(f"{name}.stack(W)", spec.stack(W), what="a real array")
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
        out: list[np.ndarray] = []
        for i in range(N):
            with _at_point(i):
                try:
                    value = spec(W[i].copy())
                except Exception as exc:  # the user's function failed: say where
                    raise ProblemError(
                        f"{name}(w) raised {type(exc).__name__} at point {i} (w = {W[i].tolist()}): {exc}"
                    ) from exc
                M = _matrix(name, value, f" at point {i}")
                if out and M.shape != out[0].shape:
                    raise DimensionError(
                        f"{name} at point {i} must be {_shape(out[0])} like at point 0; got {_shape(M)}"
                    )
            out.append(M)
        return np.stack(out)
    M = _matrix(name, spec)
    return np.broadcast_to(M, (N,) + M.shape).copy()


class PlantModel(ABC):
    """A plant family evaluated jointly and batched: A, B and H from one :meth:`stack` call.

    The form of the plant transforms (the sampled plant of
    :mod:`mecc_nlp.forms.discrete`, the plant augmented with a compensator of
    :mod:`mecc_nlp.forms.compensator`) and of :meth:`Plant.from_function`; a
    :class:`Plant` holds one through :meth:`Plant.from_model`. The attributes
    ``thread_safe`` and ``expensive`` mean what they mean for :class:`Stacked`.
    """

    thread_safe: bool = False
    expensive: bool = True

    @abstractmethod
    def stack(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """A, B, H at every row of ``W`` (N x k): N x n x n, N x n x m and N x m' x n (or None: H = I)."""

    def closed_loops(self, W: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``A - B C H`` at every row of ``W``; a model may form it without the full stacks."""
        A, B, H = Plant._checked(*self.stack(W), W.shape[0])
        return A - B @ C @ H

    def sampled(self, dt: float) -> PlantModel | None:
        """This model sampled with a zero-order hold when it knows a better form than the hold of
        its stacks (the compensator's augmentation: its plant sampled, the compensator digital);
        None: sample the stacks (:func:`mecc_nlp.forms.discrete.sampled_plant`)."""
        return None


class PlantTransform(PlantModel):
    """A :class:`PlantModel` made from another plant (``self.plant``): as thread-safe and as
    expensive as that plant (the transforms of :mod:`mecc_nlp.forms`)."""

    plant: Plant

    @property
    def thread_safe(self) -> bool:  # type: ignore[override]  # read-only here: it follows self.plant
        return self.plant.thread_safe

    @property
    def expensive(self) -> bool:  # type: ignore[override]  # read-only here: it follows self.plant
        return self.plant.expensive


class _Joint(PlantModel):
    """A function ``w -> (A, B[, H])`` behind :meth:`Plant.from_function`, evaluated once per point."""

    def __init__(self, function: Callable[[np.ndarray], Any]):
        self.function = function

    def stack(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        parts: list[list[np.ndarray]] = [[], [], []]
        for i in range(W.shape[0]):
            with _at_point(i):
                try:
                    value = self.function(W[i].copy())
                except Exception as exc:  # the user's function failed: say where
                    raise ProblemError(
                        f"the plant function raised {type(exc).__name__} at point {i} (w = {W[i].tolist()}): {exc}"
                    ) from exc
                if isinstance(value, tuple | list) and len(value) == 3 and value[2] is None:
                    value = value[:2]  # H None: the identity, as for Plant(A, B)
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
        A, B, H = (np.stack(p) if p else None for p in parts)
        assert A is not None and B is not None  # every point gave A and B
        return A, B, H


class _Part(Stacked):
    """One matrix of a :class:`PlantModel` (stacked on its own, or jointly by :meth:`Plant.stack`)."""

    def __init__(self, joint: PlantModel, k: int):
        self.joint, self.k = joint, k

    @property
    def thread_safe(self) -> bool:  # type: ignore[override]  # read-only here: it follows self.joint
        return self.joint.thread_safe

    @property
    def expensive(self) -> bool:  # type: ignore[override]  # read-only here: it follows self.joint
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
    def affine(
        cls,
        A0: ArrayLike,
        A_k: Sequence[ArrayLike] = (),
        B0: ArrayLike | None = None,
        B_k: Sequence[ArrayLike] = (),
        H0: ArrayLike | None = None,
        H_k: Sequence[ArrayLike] = (),
    ) -> Plant:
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
    def _checked(
        A: np.ndarray, B: np.ndarray, H: np.ndarray | None, N: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A, B = real_array("A", A, what="a real array"), real_array("B", B, what="a real array")
        H = None if H is None else real_array("H", H, what="a real array")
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


# ------------------------------------------------------------ python-control models (the control extra)


def _python_control() -> Any:
    """The python-control package (the optional ``control`` extra), or an ImportError saying how to install it."""
    try:
        import control
    except ImportError as exc:  # pragma: no cover - the extra is installed for the tests
        raise ImportError(
            "python-control is not installed; it is an optional extra: pip install 'mecc_nlp[control]'"
        ) from exc
    return control


def _refuse_other(sys: Any, where: str) -> None:
    """Refuse anything that is not a ``control.StateSpace``, with what to do instead."""
    control = _python_control()
    if isinstance(sys, control.StateSpace):
        return
    if isinstance(sys, control.TransferFunction):
        raise ProblemError(
            f"{where}: got a control.TransferFunction; a design needs a state-space model, since Q weighs its "
            "states and a transfer function's realisation (its states) is not unique. Convert it yourself with "
            "control.ss(G), then choose Q for the states of that realisation (or build the model in state space)"
        )
    if isinstance(sys, control.InputOutputSystem):  # a nonlinear system
        raise ProblemError(
            f"{where}: got a {type(sys).__name__}, not a linear control.StateSpace; linearise it at the operating "
            "point, control.linearize(sys, xeq, ueq) (a family: one linearisation per w)"
        )
    raise ProblemError(f"{where}: expected a control.StateSpace; got {type(sys).__name__} (use control.ss(...))")


def _sample_time(sys: Any, where: str) -> float | None:
    """The model's sample time: None for continuous time (python-control's dt = 0, or None:
    either), a float > 0 for discrete time; an unspecified one (dt = True) is refused."""
    dt = sys.dt
    if dt is True:
        raise ProblemError(
            f"{where}: the model is discrete-time with an unspecified sample time (dt = True); give it, "
            "e.g. control.ss(A, B, C, D, dt=0.05): the problem's dt is that sample time"
        )
    return None if dt in (0, None) else float(dt)


def _statespace_matrices(sys: Any, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B and H (the model's C) of a ``control.StateSpace`` without feedthrough; anything else refused."""
    _refuse_other(sys, where)
    A, B, C, D = (real_array(f"{where}: {k}", getattr(sys, k)) for k in "ABCD")
    if np.any(D != 0):
        raise ProblemError(
            f"{where} has a direct feedthrough (D != 0, largest |D| = {np.abs(D).max():.3g}); "
            f"with u = -C y and y = H x + D u this closes an algebraic loop, which the LQ problem here "
            f"(y = H x) does not have. Give y = H x (D = 0), e.g. by adding the feedthrough's actuator state; "
            f"a feedthrough into a performance output (D12) or from measurement noise (D21) is the H2 form's "
            f"(mecc_nlp.forms.h2.h2_problem)"
        )
    return A, B, C


def _signal_labels(sys: Any) -> dict[str, Any]:  # (Any: the lists go to Plant as keywords)
    return {
        "state_names": list(sys.state_labels),
        "input_names": list(sys.input_labels),
        "output_names": list(sys.output_labels),
    }


def _dims(A: np.ndarray, B: np.ndarray, H: np.ndarray) -> tuple[int, int, int]:
    return A.shape[0], B.shape[1], H.shape[0]


def _dim_text(d: tuple[int, int, int]) -> str:
    return f"{d[0]} states, {d[1]} inputs, {d[2]} outputs"


class StateSpaceFamily(PlantModel):
    """A plant family given as a callable ``w -> control.StateSpace``, called once per point.

    Each model is checked where it is evaluated (a design point or, for the post-check, an
    envelope grid point): a ``control.StateSpace``, D = 0, the family's sample time ``dt``
    (None: continuous) and the dimensions ``dims`` (states, inputs, outputs) of the first.
    An error names the point (``at point i (w = [...])``, which the post-check turns into
    the grid point's coordinates).
    """

    def __init__(
        self,
        function: Any,
        dt: float | None = None,
        dims: tuple[int, int, int] | None = None,
        origin: str = "that of the model at the first design point",
    ):
        self.function, self.dt, self.dims, self.origin = function, dt, dims, origin

    def stack(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        parts: list[list[np.ndarray]] = [[], [], []]
        dims = self.dims
        for i in range(W.shape[0]):
            where = f"the model at point {i} (w = {W[i].tolist()})"
            with _at_point(i):
                try:
                    sys = self.function(W[i].copy())
                except MeccError:
                    raise
                except Exception as exc:  # the user's function failed: say where
                    raise ProblemError(f"{where}: the model function raised {type(exc).__name__}: {exc}") from exc
                mats = _statespace_matrices(sys, where)
                dt = _sample_time(sys, where)
                if dt != self.dt:
                    raise ProblemError(
                        f"{where}: the model's sample time is {_dt_text(dt)} but the family's is {_dt_text(self.dt)} "
                        f"({self.origin}): every model needs the same time base"
                    )
                if dims is None:
                    dims = _dims(*mats)
                elif _dims(*mats) != dims:
                    raise DimensionError(
                        f"{where}: the model has {_dim_text(_dims(*mats))}; the family has {_dim_text(dims)} "
                        "(its model at the first point evaluated): every point needs the same dimensions"
                    )
            for k in range(3):
                parts[k].append(mats[k])
        return np.stack(parts[0]), np.stack(parts[1]), np.stack(parts[2])


def _dt_text(dt: float | None) -> str:
    return "continuous (dt = 0)" if dt is None else f"dt = {dt:g}"
