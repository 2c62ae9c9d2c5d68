"""The design problem: a plant family (:mod:`mecc_nlp.model.plant`), weights, design points and gain structure.

A design problem is the family of linear plants

    x' = A(w) x + B(w) u,    y = H(w) x,    u = -C y,

evaluated at N design points w_1 ... w_N with weights p_1 ... p_N (non-negative,
summing to one), the quadratic cost weights Q (n x n, positive semidefinite),
R (m x m, positive definite), the initial-state covariance X0 (n x n, positive
semidefinite and non-zero; a singular X0 is warned about) and a boolean mask
over C (m x m') whose False entries are structural zeros of the gain. The
expected cost of a gain C is

    J(C) = sum_i p_i Tr(S_i X0),

where S_i solves the Lyapunov equation (7) of the paper at point i.

The problem is an immutable value, validated once when built; every array is
stored as a read-only float array. The methods (:mod:`mecc_nlp.methods.reduced`,
:mod:`mecc_nlp.methods.nlp`, :mod:`mecc_nlp.methods.gradient`) read only the
stacked matrices ``A``, ``B``, ``H`` at the design points and the weights.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from mecc_nlp.errors import DimensionError, MeccError, MeccWarning, OptionError, ProblemError
from mecc_nlp.model.disturbance import Disturbance
from mecc_nlp.model.gains import GainMap, constraint_rows, gain_map
from mecc_nlp.model.plant import (
    MAX_ENTRY,
    PLANT_LABELS,
    Affine,
    Plant,
    Stacked,
    StateSpaceFamily,
    _dim_text,
    _dims,
    _dt_text,
    _matrix,
    _python_control,
    _readonly,
    _refuse_other,
    _sample_time,
    _shape,
    _signal_labels,
    _statespace_matrices,
    by_model,
    check_scale,
    nearest_psd,
    real_array,
)
from mecc_nlp.model.points import Envelope, PointSet, check_problem_memory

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


def loop_weight(Q: np.ndarray, R: np.ndarray, N: np.ndarray | None, CH: np.ndarray) -> np.ndarray:
    """``Q + (CH)'R CH - N CH - (N CH)'`` for CH of shape (..., m, n); N (n x m) may be None."""
    CHt = np.swapaxes(CH, -1, -2)
    M = Q + CHt @ R @ CH
    if N is not None:
        NCH = N @ CH
        M = M - NCH - np.swapaxes(NCH, -1, -2)
    return M


def gain_weight(R: np.ndarray, N: np.ndarray | None, CH: np.ndarray) -> np.ndarray:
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
    if isinstance(given, (set, frozenset, dict)) or not (isinstance(given, str) or np.iterable(given)):
        raise ProblemError(
            f"{kind} names must be a list of {count} strings, in order; got a {type(given).__name__} {given!r}"
        )
    names = (given,) if isinstance(given, str) else tuple(str(s) for s in given)
    if len(names) != count:
        raise DimensionError(f"{kind} names must number {count}; got {len(names)}: {list(names)}")
    if distinct and len(set(names)) != len(names):
        raise ProblemError(f"{kind} names must be distinct; got {list(names)}")
    return names


def _indices(what: str, given: Any, m: int) -> list[int]:
    """Input indices: None (none), one whole number, or a list of them (each in 0..m-1)."""
    if given is None:
        return []
    if isinstance(given, (int, np.integer)) and not isinstance(given, bool):
        given = [given]
    if isinstance(given, (str, bytes, set, frozenset, dict)) or not np.iterable(given):
        raise ProblemError(f"{what} must be a list of input indices (whole numbers 0..{m - 1}); got {given!r}")
    out = []
    for i in list(given):
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < m:
            raise DimensionError(f"{what} must be input indices, whole numbers in 0..{m - 1}; got {i!r}")
        out.append(int(i))
    return out


def _single_model(plant: Plant) -> PointSet:
    """The point set of a problem given without one: its plant's one model, weight 1 (a plant
    of constant matrices; a plant that depends on parameters needs its design points)."""

    def constant(M: Any) -> bool:
        return (isinstance(M, Affine) and M.n_params == 0) or not (callable(M) or isinstance(M, Stacked))

    if plant.model is not None or not all(constant(M) for M in (plant.A, plant.B, plant.H)):
        raise ProblemError(
            "points is needed: the plant depends on parameters (affine, callable or a plant model), so give the "
            "design points, e.g. points=PointSet(w=[[...], ...]); a plant of constant matrices may leave it out "
            "(one design point of weight 1)"
        )
    return PointSet(np.zeros((1, 0)), rule="one model")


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
        symmetric positive semidefinite and non-zero, a singular one with a warning;
        the paper's choice is the identity).
    points : PointSet, optional
        Design points and their weights. Optional for a single model: a plant of
        constant matrices without points is one design point of weight 1
        (``PointSet(np.zeros((1, 0)))``, no parameters); a plant that depends on
        parameters needs them.
    mask : array_like of bool, optional
        m x m' gain structure; False entries are structural zeros of C.
        Default: every entry free.
    ties : list, optional
        Free entries tied together: ``(a, b)`` for ``C[a] = C[b]``, ``(a, b, r)``
        for ``C[a] = r C[b]``; an entry is ``(input, output)``, each an index or a
        name (:mod:`mecc_nlp.model.gains`).
    fixed : dict or list, optional
        Free entries with a fixed value: ``{entry: value}`` or ``[(entry, value)]``.
    equations : list, optional
        Linear equalities on the entries: ``[({entry: coefficient, ...}, rhs)]``.
        With ties and fixed values they make the gain affine in its parameters,
        ``C = C0 + sum_k theta_k E_k`` (:attr:`gains`), what every method designs.
    cost_offset : float, optional
        A constant added to every point's cost (default 0): the discrete-time
        H2 norm's feedthrough ``||D11||_F^2`` (:func:`mecc_nlp.forms.h2.h2_problem`).
        It changes no design, only the costs reported.
    disturbance : Disturbance, optional
        Discrete time: a disturbance that reaches the control through the
        measurement, ``y = H x + D21 w``, so that every point's covariance is
        ``X0_i(C) = (B1 - B_i C D21)(B1 - B_i C D21)'`` (and, with D11 and D12,
        the feedthrough term ``||D11 - D12 C D21||_F^2``); X0 must then be
        ``B1 B1'`` (:mod:`mecc_nlp.model.disturbance`).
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
    # A field typed without None but defaulting to None is one that __post_init__ always fills in (from the plant,
    # else a default): the type is the attribute's, what every user reads; the constructor takes None for it.
    points: PointSet = None  # type: ignore[assignment]  # filled in by __post_init__
    mask: Any = None
    state_names: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    input_names: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    output_names: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    state_units: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    input_units: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    output_units: Sequence[str] = None  # type: ignore[assignment]  # filled in by __post_init__
    q_repair: str = None  # type: ignore[assignment]  # filled in by __post_init__ ("keep" by default)
    name: str = "problem"
    info: dict = field(default_factory=dict)
    envelope: Envelope | None = None
    cross: Any = None
    unweighted_inputs: Sequence[int] = None  # type: ignore[assignment]  # filled in by __post_init__
    dt: float | None = None
    ties: Any = None
    fixed: Any = None
    equations: Any = None
    cost_offset: Any = 0.0
    disturbance: Any = None
    # derived, set in __post_init__
    gains: GainMap = field(init=False, repr=False)
    A: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    H: np.ndarray = field(init=False, repr=False)
    q_min_eig: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        if not isinstance(self.plant, Plant):
            raise ProblemError(f"plant must be a mecc_nlp.Plant; got {type(self.plant).__name__}")

        def given(name: str) -> Any:  # the problem's own argument, else the plant's
            value = getattr(self, name)
            return getattr(self.plant, name) if value is None else value

        if given("dt") is not None:
            raw = given("dt")
            numeric = isinstance(raw, (int, float, np.integer, np.floating)) and not isinstance(raw, bool)
            try:
                dt = float(raw) if numeric else None
            except OverflowError:  # an int beyond double precision
                dt = None
            if dt is None or not np.isfinite(dt) or dt <= 0:
                raise ProblemError(f"dt must be a sample time > 0 in seconds (None: continuous time); got {raw!r}")
            put("dt", dt)
        if self.points is None:
            put("points", _single_model(self.plant))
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
        check_problem_memory(self.plant, self.points)
        A, B, H = self.plant.stack(self.points.w)
        N, n, m = B.shape
        if n < 1 or m < 1:  # (numpy's own error comes later, about a zero-size reduction)
            raise DimensionError(f"the plant has {n} state(s) and {m} input(s); a design needs at least one of each")
        mp = H.shape[1]
        for name, M in (("A", A), ("B", B), ("H", H)):
            bad = ~np.isfinite(M).reshape(N, -1).all(axis=1)
            if bad.any():
                raise ProblemError(f"{name} at point {int(np.argmax(bad))} has non-finite entries")
            big = (np.abs(M) > MAX_ENTRY).reshape(N, -1).any(axis=1)
            if big.any():
                i = int(np.argmax(big))
                check_scale(name, M[i], f" at point {i}" if N > 1 else "")
        put("A", _readonly(A))
        put("B", _readonly(B))
        put("H", _readonly(H))

        Q = _symmetric("Q", _matrix("Q", self.Q))
        R = _symmetric("R", _matrix("R", self.R))
        X0 = _symmetric("X0", _matrix("X0", self.X0))
        for name, M, k, what in (("Q", Q, n, "n x n"), ("R", R, m, "m x m"), ("X0", X0, n, "n x n")):
            if M.shape != (k, k):
                raise DimensionError(f"{name} must be {k}x{k} ({what}); got {_shape(M)}")
        free_u = sorted(set(_indices("unweighted_inputs", self.unweighted_inputs, m)))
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
            if isinstance(self.mask, np.ndarray) and self.mask.dtype == bool:
                mask = self.mask
            else:
                mask = real_array("mask", self.mask, what="an m x m' array of booleans (True = free gain entry)")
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
        if not isinstance(self.info, dict):
            raise ProblemError(f"info must be a dict (a free-form description); got {type(self.info).__name__}")
        put("info", dict(self.info))
        off = self.cost_offset
        if isinstance(off, bool) or not isinstance(off, (int, float, np.integer, np.floating)) or not np.isfinite(off):
            raise ProblemError(
                f"cost_offset must be a finite number (a constant added to every point's cost); got {off!r}"
            )
        put("cost_offset", float(off))
        if self.disturbance is not None:
            dist = Disturbance.checked(self.disturbance, n, m, mp)
            if self.dt is None:
                raise ProblemError(
                    "a disturbance through the measurement (D21) is supported in discrete time; in continuous time a "
                    "finite H2 norm needs D12 C D21 = D11, on which X0 is fixed: use mecc_nlp.forms.h2.h2_problem, "
                    "which imposes it"
                )
            if not np.allclose(dist.B1 @ dist.B1.T, self.X0, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(self.X0).max())):
                raise ProblemError("with a disturbance, X0 must be B1 B1' (the covariance at the zero gain)")
            put("disturbance", dist)
        rows = constraint_rows(mask, self.input_names, self.output_names, self.ties, self.fixed, self.equations)
        put("gains", gain_map(mask, rows))
        self._warn_if_gain_not_unique()
        self._warn_if_plant_looks_continuous()

    @classmethod
    def from_control(
        cls,
        model: Any,
        Q: Any = None,
        R: Any = None,
        X0: Any = None,
        *,
        points: PointSet | None = None,
        weights: Any = None,
        envelope: Envelope | None = None,
        **kwargs: Any,
    ) -> Problem:
        """A design problem from python-control models (the ``control`` extra, python-control >= 0.10).

        A constructor beside ``Problem(plant, ...)`` rather than a second meaning of its
        ``plant`` argument: the problem stays one value with one field per argument (what
        :meth:`derive` and ``dataclasses.replace`` rebuild it from), the models' signal names
        and sample time are read once here, and ``X0`` can default to the identity, which
        ``Problem`` itself asks for explicitly.

        Parameters
        ----------
        model : control.StateSpace, list of them, or callable
            One model (one design point of weight 1); a list of models, one per design point
            (numbered 0..N-1, the same states, inputs, outputs and sample time; an error names
            the model that differs); or a callable ``w -> control.StateSpace``, evaluated at the
            design points and, for the post-check, on the envelope grid (once per point, the
            batched :class:`~mecc_nlp.model.plant.StateSpaceFamily`: a point whose model is not a
            StateSpace, has D != 0 or another time base or size is named). Discrete-time models
            (dt > 0) make a discrete-time problem of that ``dt``. A transfer function is refused
            (its states, which Q weighs, are not defined: convert it with ``control.ss``).
        Q, R : array_like
            The LQ weights, required (they are the design's choice, not the model's).
        X0 : array_like, optional
            The initial-state covariance; default the identity (the paper's choice).
        points : PointSet
            The design points of a callable family (required there, refused otherwise).
        weights : array_like, optional
            The weights of a list's models (default equal).
        envelope : Envelope, optional
            A callable family's envelope: the post-check's grid.
        **kwargs
            Any other argument of :class:`Problem` (mask, names overriding the models' labels, ...).

        The models' ``state_labels``, ``input_labels`` and ``output_labels`` become the
        problem's names (what the reports and the gain table print). The models must have
        D = 0 (``u = -C y`` with ``y = H x``): a feedthrough is refused with the reason.
        """
        return _problem_from_control(model, Q, R, X0, points=points, weights=weights, envelope=envelope, **kwargs)

    def _warn_if_plant_looks_continuous(self) -> None:
        """Warn when ``dt`` is this problem's own (the plant was not sampled) and A is stable as a
        continuous-time matrix at every point but not as a discrete-time one: ``Problem(..., dt=...)``
        takes A and B as the sampled plant's, so a continuous plant given this way is a silent error."""
        if self.dt is None or self.plant.dt is not None:
            return
        ev = np.linalg.eigvals(self.A)
        if (ev.real < 0).all() and (np.abs(ev) >= 1).any():
            warnings.warn(
                f"dt = {self.dt:g} s makes A and B the matrices of a sampled plant (x[k+1] = A x[k] + B u[k]); this "
                "A is stable as a continuous-time matrix but not as a discrete-time one, so it may be a continuous "
                "plant given by mistake: sample a continuous plant with "
                "mecc_nlp.forms.discrete.discretize(problem, dt) (a zero-order hold) instead",
                MeccWarning,
                stacklevel=4,
            )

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
                names = ", ".join(self.output_names[int(j)] for j in free)
                warnings.warn(
                    f"the gain is not unique: the outputs {names} fed back to input {self.input_names[a]} are "
                    f"linearly dependent at every design point (the cost sees C only through C H); many gains "
                    f"give the same cost. Feed back fewer outputs (method='reduced' or 'gradient' still returns one "
                    f"of them; the full-space NLP may fail)",
                    MeccWarning,
                    stacklevel=3,
                )

    def __getstate__(self) -> dict:
        # pickled without the post-check's cached grid plants (recomputed when asked for)
        state = dict(self.__dict__)
        state.pop("_grid_plants", None)
        return state

    def weight_ratio(self) -> float:
        """How much Q outweighs R against the plant, a dimensionless number: ``lambda_max(Q) |B|^2 /
        (lambda_min(R) rate^2)`` (rate: the plants' fastest open-loop rate, ``|B|`` the largest input
        matrix norm). About 1 for balanced weights; the optimal gain grows like its square root.
        Beyond about 1e12 (or below 1e-12) the weights are extreme for double precision."""
        keep = [i for i in range(self.n_inputs) if i not in self.unweighted_inputs]
        r = float(np.linalg.eigvalsh(self.R[np.ix_(keep, keep)])[0]) if keep else 1.0
        q = float(np.linalg.eigvalsh(self.Q)[-1])
        b = float(np.linalg.norm(self.B, 2, axis=(1, 2)).max())
        ev = np.abs(self.s_plane(np.linalg.eigvals(self.A)))
        ev = ev[np.isfinite(ev)]
        rate = float(ev.max()) if ev.size and ev.max() > 0 else 1.0
        if not (r > 0 and q > 0):
            return 1.0
        # discrete time: the equivalent continuous weights and input matrix are Q/dt, R/dt and B/dt (a
        # sampled plant's B and weights per sample scale with dt), hence the dt^2
        per = 1.0 if self.dt is None else self.dt * self.dt
        with np.errstate(over="ignore", divide="ignore", under="ignore"):
            # in numpy floats: a rate whose square underflows gives inf, not ZeroDivisionError
            return float(np.float64(q) * b * b / (np.float64(r) * rate * rate * per))

    def weight_note(self) -> str:
        """``""``, or a sentence saying the weights are extreme (:meth:`weight_ratio` beyond 1e12)."""
        ratio = self.weight_ratio()
        if 1e-12 <= ratio <= 1e12 or not 0 < ratio < np.inf:  # 0: no input reaches the states (B = 0)
            return ""
        which = "Q outweighs R" if ratio > 1 else "R outweighs Q"
        return (
            f"the weights are extreme: {which} by a factor of about {ratio if ratio > 1 else 1 / ratio:.1e} against "
            "the plant (lambda_max(Q) |B|^2 / (lambda_min(R) rate^2), about 1 when balanced), beyond the 1e12 that "
            "double precision carries through the cost's solves; rescale Q or R"
        )

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        """The number of plant states n."""
        return self.A.shape[1]

    @property
    def n_inputs(self) -> int:
        """The number of plant inputs m."""
        return self.B.shape[2]

    @property
    def n_outputs(self) -> int:
        """The number of measured outputs (rows of H)."""
        return self.H.shape[1]

    @property
    def n_points(self) -> int:
        """The number of design points N."""
        return self.A.shape[0]

    @property
    def weights(self) -> np.ndarray:
        """The design points' weights (summing to 1)."""
        return self.points.weights

    @property
    def n_free(self) -> int:
        """The number of gain parameters: the free entries, less those the ties, fixed values and
        equations determine."""
        return self.gains.n

    def covariances(self, C: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
        """X0 at every point (N x n x n) for the gain C: ``X0`` itself, or with a
        :attr:`disturbance` ``X0_i(C)``; ``B`` other stacked input matrices (quadrature nodes)."""
        B = self.B if B is None else B
        if self.disturbance is None:
            return np.broadcast_to(self.X0, (B.shape[0],) + self.X0.shape)
        return self.disturbance.covariance(B, C)

    def feedthrough_cost(self, C: np.ndarray) -> float:
        """The constant part of every point's cost: ``cost_offset``, plus with a disturbance its
        feedthrough term ``||D11 - D12 C D21||_F^2``."""
        return self.cost_offset + (0.0 if self.disturbance is None else self.disturbance.feedthrough(C))

    @property
    def structured(self) -> bool:
        """Whether the gain has ties, fixed values or equations beyond its mask."""
        return bool(self.gains.constraints)

    # ------------------------------------------------------------ gains
    def gain_from_free(self, values: Any) -> np.ndarray:
        """The full m x m' gain of the parameters ``values``: the free entries (row-major) and exact
        zeros elsewhere; with ties, fixed values or equations the independent entries
        (``gains.independent``), the others following from them."""
        values = real_array("the free gain values", values, what="numbers, one per free gain entry").reshape(-1)
        if values.size != self.n_free:
            raise DimensionError(f"the gain has {self.n_free} free parameters; got {values.size} values")
        return self.gains.gain(values)

    def gain_matrix(self, C: Any, name: str = "gain") -> np.ndarray:
        """Any m x m' gain as a float array (a single input's gain may be given flat); the
        structure is not checked (see :meth:`check_gain`)."""
        C = real_array(name, C, what=f"a matrix of numbers, m x m' = {self.mask.shape[0]} x {self.mask.shape[1]}")
        if C.ndim == 1:  # a single input's gain given flat
            C = C.reshape(1, -1)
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
        if self.structured:
            r = self.gains.residual(C)
            if np.abs(r).max() > 1e-9 * max(1.0, np.abs(C).max()):
                i, j = np.unravel_index(int(np.argmax(np.abs(r))), r.shape)
                raise ProblemError(
                    f"{name} does not satisfy the gain structure's ties, fixed values or equations: entry "
                    f"({self.input_names[int(i)]}, {self.output_names[int(j)]}) is off by {r[i, j]:.3g} "
                    f"(Problem.gains.project(C) gives the nearest gain that does)"
                )
        return C

    @property
    def discrete(self) -> bool:
        """Whether the problem is in discrete time (``dt`` is set)."""
        return self.dt is not None

    def s_plane(self, ev: Any) -> np.ndarray:
        """Continuous-equivalent eigenvalues: ``ev`` itself in continuous time, ``ln(z) / dt`` in
        discrete time (so Re < 0 means ``|z| < 1``, and decay rates and damping read as usual)."""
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

    def _replace(self, **changes: Any) -> Problem:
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
            **(
                {
                    "gain_structure": {
                        "parameters": self.n_free,
                        "constraints": list(self.gains.constraints),
                        "offset": self.gains.offset.tolist(),
                        "independent": self.gains.independent.tolist(),
                    }
                }
                if self.structured
                else {}
            ),
            **({"cost_offset": self.cost_offset} if self.cost_offset else {}),
            **({} if self.disturbance is None else {"disturbance": "through the measurement: X0 depends on the gain"}),
            "q_repair": self.q_repair,
            "q_min_eig": self.q_min_eig,
            "cross_weight": self.cross is not None,
            "dt": self.dt,
            **self.info,
        }


# ------------------------------------------------------------ Problem.from_control


def _weights_needed(Q: Any, R: Any, n: int, m: int) -> None:
    missing = [k for k, v in (("Q", Q), ("R", R)) if v is None]
    if missing:
        raise ProblemError(
            f"{' and '.join(missing)} {'is' if len(missing) == 1 else 'are'} needed: the LQ weights are the "
            f"design's choice, not the model's (Q n x n = {n} x {n} on the states, R m x m = {m} x {m} on the "
            "inputs; np.eye(n) and np.eye(m) weigh every state and input alike)"
        )


def _problem_from_models(
    systems: Sequence[Any], Q: Any, R: Any, X0: Any, weights: Any, name: str, kwargs: dict, who: str
) -> Problem:
    if isinstance(systems, (str, bytes, set, frozenset, dict)) or not np.iterable(systems):
        raise ProblemError(
            f"{who} takes a control.StateSpace or a list of them (one per design point, in order)"
            f"{' or a callable w -> control.StateSpace' if who == 'Problem.from_control' else ''}; got a "
            f"{type(systems).__name__}"
        )
    systems = list(systems)
    if not systems:
        raise ProblemError(f"{who} needs at least one model")
    mats = [_statespace_matrices(s, f"model {i}") for i, s in enumerate(systems)]
    dts = [_sample_time(s, f"model {i}") for i, s in enumerate(systems)]
    for i, dt in enumerate(dts):
        if dt != dts[0]:
            raise ProblemError(
                f"model {i} has {_dt_text(dt)} but model 0 has {_dt_text(dts[0])}: the models must share one "
                "time base (sample the continuous ones with control.c2d(sys, dt), or give them all continuous)"
            )
    dims = _dims(*mats[0])
    for i, M in enumerate(mats):
        if _dims(*M) != dims:
            raise DimensionError(
                f"model {i} has {_dim_text(_dims(*M))}; model 0 has {_dim_text(dims)}: every design point needs "
                "the same dimensions"
            )
    labels = _signal_labels(systems[0])
    for i, s in enumerate(systems[1:], start=1):
        for key, value in _signal_labels(s).items():
            if value != labels[key] and kwargs.get(key) is None:
                kind = key.split("_")[0]
                raise ProblemError(
                    f"model {i}'s {kind} labels {value} differ from model 0's {labels[key]}: the design points must "
                    f"describe the same signals in the same order (give {key}=[...] to name them yourself)"
                )
    _weights_needed(Q, R, dims[0], dims[1])
    n = dims[0]
    A, B, H = (by_model([M[k] for M in mats], "ABH"[k]) for k in range(3))
    plant = Plant(A, B, H, **labels, dt=dts[0])
    points = PointSet(np.arange(len(systems), dtype=float), weights, coord_names=("model",), rule="statespace")
    return Problem(plant, Q, R, np.eye(n) if X0 is None else X0, points, name=name, **kwargs)


def _problem_from_control(
    model: Any,
    Q: Any = None,
    R: Any = None,
    X0: Any = None,
    *,
    points: PointSet | None = None,
    weights: Any = None,
    envelope: Envelope | None = None,
    name: str = "statespace",
    **kwargs: Any,
) -> Problem:
    """A design problem from python-control models: the implementation of :meth:`Problem.from_control`."""
    control = _python_control()
    who = "Problem.from_control"
    if "dt" in kwargs:
        raise ProblemError(
            f"{who} takes the sample time from the models (a discrete-time StateSpace carries its dt), not dt=: "
            f"sample a continuous model with control.c2d(sys, {kwargs['dt']!r}) (a zero-order hold)"
        )
    known = {f.name for f in fields(Problem) if f.init} - {"plant", "Q", "R", "X0", "points", "envelope", "dt"}
    unknown = sorted(set(kwargs) - known)
    if unknown:
        raise ProblemError(
            f"{who} takes no argument {', '.join(map(repr, unknown))} (the plant is the model's); Problem's "
            f"other arguments are: {', '.join(sorted(known))}"
        )
    if isinstance(model, control.InputOutputSystem) or not callable(model):
        if points is not None or envelope is not None:
            raise ProblemError(
                f"{who}: points and envelope belong to a family given as a callable w -> control.StateSpace; a "
                "model or a list of models is its own design points (weights= weighs a list's models)"
            )
        if isinstance(model, control.InputOutputSystem) or hasattr(model, "A"):
            _refuse_other(model, "the model")
            if weights is not None:
                raise ProblemError(f"{who}: one model is one design point of weight 1; weights= is for a list")
            A, B, H = _statespace_matrices(model, "the model")
            dt = _sample_time(model, "the model")
            _weights_needed(Q, R, A.shape[0], B.shape[1])
            plant = Plant(A, B, H, **_signal_labels(model), dt=dt)
            return Problem(plant, Q, R, np.eye(A.shape[0]) if X0 is None else X0, name=name, **kwargs)
        return _problem_from_models(model, Q, R, X0, weights, name, kwargs, who)
    # a family w -> StateSpace
    if not isinstance(points, PointSet):
        raise ProblemError(
            f"{who}: a family w -> control.StateSpace needs its design points, points=PointSet(w=[[...], ...]) "
            f"(got {'none' if points is None else type(points).__name__}); an envelope adds the post-check grid"
        )
    if weights is not None:
        raise ProblemError(f"{who}: the family's weights are its PointSet's (PointSet(w, weights))")
    w0 = points.w[0].copy()
    where = f"the model at point 0 (w = {w0.tolist()})"
    try:  # the first design point's model gives the family's names, sample time and dimensions
        sys0 = model(w0)
    except MeccError:
        raise
    except Exception as exc:
        raise ProblemError(f"{where}: the model function raised {type(exc).__name__}: {exc}") from exc
    mats = _statespace_matrices(sys0, where)
    first = StateSpaceFamily(model, _sample_time(sys0, where), _dims(*mats))
    _weights_needed(Q, R, mats[0].shape[0], mats[1].shape[1])
    plant = Plant.from_model(first, **_signal_labels(sys0), dt=first.dt)
    X0 = np.eye(mats[0].shape[0]) if X0 is None else X0
    return Problem(plant, Q, R, X0, points, name=name, envelope=envelope, **kwargs)
