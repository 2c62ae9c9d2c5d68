"""Fixed-order dynamic compensators, as static output feedback on an augmented plant.

The paper's conclusion: the same method designs a controller with dynamics.
A compensator of order n_c,

    xc' = Ac xc + Bc y,        u = -(Dc y + Cc xc),

is a static gain on the plant augmented with the compensator's state, whose
derivative v = xc' becomes an extra input and whose state an extra output:

    [x; xc]' = [[A, 0], [0, 0]] [x; xc] + [[B, 0], [0, I]] [u; v],
    [y; xc]  = [[H, 0], [0, I]] [x; xc],
    [u; v]   = -Ca [y; xc],     Ca = [[Dc, Cc], [-Bc, -Ac]].

In discrete time (``problem.dt``) the same augmentation holds with
``xc[k+1] = v[k] = Ac xc[k] + Bc y[k]``; sampling a compensator problem
samples its plant and keeps the compensator digital, so the compensator form
and sampling commute (:class:`CompensatorForm`, :class:`mecc_nlp.forms.discrete.Sampling`).
The augmented plant is padded on the plant's stacks (:class:`Augmented`): a
dense grid costs one evaluation of the plant, as for the static problem.

The cost is the plant's: Q and R act on x and u only (v is unweighted, R is
zero there), and the compensator starts at rest (X0 = blkdiag(X0, X0c),
X0c = 0 by default), so the expected cost is directly comparable with the
static designs': order 0 is the static problem itself, and any compensator
with Cc = 0 reproduces a static gain. The structural zeros of Ca encode the
compensator's structure (which outputs feed its state, which of its entries
are free).

The compensator's realisation is not unique: (T Ac T^-1, T Bc, Cc T^-1, Dc)
gives the same closed loop and the same cost for any invertible T, so the
optimal Ac, Bc, Cc are one of a family (the cost and the closed loop are
unique; compare those).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import block_diag

from mecc_nlp.errors import DimensionError, OptionError, ProblemError, compact, shown
from mecc_nlp.forms.transform import Transform
from mecc_nlp.lq.cost import spectral_abscissa
from mecc_nlp.model.disturbance import Disturbance
from mecc_nlp.model.plant import Plant, PlantTransform, _matrix, real_array
from mecc_nlp.model.problem import Problem

if TYPE_CHECKING:
    from mecc_nlp.result import Result


@dataclass(frozen=True)
class Compensator:
    """``xc' = Ac xc + Bc y, u = -(Dc y + Cc xc)`` (order n_c = Ac's size)."""

    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray

    @property
    def order(self) -> int:
        """The compensator's order (its number of states)."""
        return self.Ac.shape[0]

    def to_dict(self) -> dict:
        """The matrices Ac, Bc, Cc and Dc as nested lists."""
        return {k: np.asarray(getattr(self, k)).tolist() for k in ("Ac", "Bc", "Cc", "Dc")}


class Augmented(PlantTransform):
    """A plant augmented with a compensator's state: ``[[A, 0], [0, 0]]``, ``[[B, 0], [0, I]]``,
    ``[[H, 0], [0, I]]`` (n_c extra states, inputs and outputs), padded on the stacks.

    Parameters
    ----------
    plant : Plant
        The plant (continuous or discrete time: the same augmentation).
    order : int
        n_c >= 0.
    """

    def __init__(self, plant: Plant, order: int):
        self.plant, self.order = plant, int(order)

    @property
    def internal_inputs(self) -> int:
        """The last inputs are the compensator's state derivatives, inside the controller: the loop
        margins are taken at the plant's own inputs (:func:`mecc_nlp.analysis.margins.plant_inputs`)."""
        return self.order

    def stack(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A, B, H = self.plant.stack(W)
        N, n, m = B.shape
        mp, nc = H.shape[1], self.order
        eye = np.broadcast_to(np.eye(nc), (N, nc, nc))
        Aa = np.zeros((N, n + nc, n + nc))
        Aa[:, :n, :n] = A
        Ba = np.zeros((N, n + nc, m + nc))
        Ba[:, :n, :m], Ba[:, n:, m:] = B, eye
        Ha = np.zeros((N, mp + nc, n + nc))
        Ha[:, :mp, :n], Ha[:, mp:, n:] = H, eye
        return Aa, Ba, Ha

    def closed_loops(self, W: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``[[A - B Dc H, -B Cc], [Bc H, Ac]]`` for ``C = [[Dc, Cc], [-Bc, -Ac]]``: the plant's own
        closed loops of Dc (a constant B and H are not stacked), bordered by the compensator."""
        nc = self.order
        m, mp = C.shape[0] - nc, C.shape[1] - nc
        Dc, Cc, Bc, Ac = C[:m, :mp], C[:m, mp:], -C[m:, :mp], -C[m:, mp:]
        BH = self.plant.constant_input_output()
        if BH is not None:
            top = self.plant.closed_loops(W, Dc)
            B, H = BH[0][None], BH[1][None]
        else:
            A, B, H = self.plant.stack(W)
            top = A - B @ Dc @ H
        N, n = top.shape[0], top.shape[1]
        out = np.empty((N, n + nc, n + nc))
        out[:, :n, :n] = top
        out[:, :n, n:] = -B @ Cc
        out[:, n:, :n] = Bc @ H
        out[:, n:, n:] = Ac
        return out

    def sampled(self, dt: float) -> Augmented:
        """The plant sampled, the compensator digital (``xc[k+1] = v[k]``): the augmentation of the
        sampled plant."""
        from mecc_nlp.forms.discrete import sampled_plant

        return Augmented(sampled_plant(self.plant, dt), self.order)

    def __repr__(self) -> str:
        return f"Augmented({self.plant!r}, order={self.order})"


def augmented_disturbance(d: Disturbance, order: int) -> Disturbance:
    """A disturbance through the measurement on the augmented plant: ``[B1; 0]``, ``[D21; 0]`` (the
    compensator's own state, fed back as an output, is noise-free) and ``[D12, 0]`` (its state
    derivatives do not reach z). With ``C = [[Dc, Cc], [-Bc, -Ac]]`` the closed loop's disturbance
    input is then ``[B1 - B Dc D21; Bc D21]`` and its feedthrough ``D11 - D12 Dc D21``."""
    nc, nw = int(order), d.B1.shape[1]
    return Disturbance(
        np.vstack([d.B1, np.zeros((nc, nw))]),
        np.vstack([d.D21, np.zeros((nc, nw))]),
        d.D11,
        None if d.D12 is None else np.hstack([d.D12, np.zeros((d.D12.shape[0], nc))]),
    )


def augmented_plant(plant: Plant, order: int) -> Plant:
    """The plant augmented with an order-``order`` compensator's state (:class:`Augmented`), its names
    and units extended by the compensator's (states and outputs ``xc1, ...``, inputs ``xc1', ...``)."""
    nc = int(order)
    xc = [f"xc{i + 1}" for i in range(nc)]

    def more(names: Sequence[str] | None, extra: Sequence[str]) -> list[str] | None:
        return None if names is None else [*names, *extra]

    return Plant.from_model(
        Augmented(plant, nc),
        state_names=more(plant.state_names, xc),
        input_names=more(plant.input_names, [f"{s}'" for s in xc]),
        output_names=more(plant.output_names, xc),
        state_units=more(plant.state_units, [""] * nc),
        input_units=more(plant.input_units, [""] * nc),
        output_units=more(plant.output_units, [""] * nc),
        dt=plant.dt,  # discrete time: xc[k+1] = v[k], the same augmentation
    )


class CompensatorForm(Transform):
    """The static output feedback problem whose gain is a compensator of the given order.

    The plant is augmented (:func:`augmented_plant`), Q, R and the cross weight
    are padded with zeros, X0 with X0c, the gain's structure is that of
    ``[[Dc, Cc], [-Bc, -Ac]]``; everything else is carried.
    :meth:`gain_back` is :func:`compensator_of`, :meth:`gain_forward`
    :func:`augmented_gain`.

    Parameters
    ----------
    order : int
        n_c >= 0; 0 gives the static problem back (with the same structure).
    Dc_mask, Cc_mask, Bc_mask, Ac_mask : array_like of bool, optional
        Free entries of Dc (m x m'), Cc (m x n_c), Bc (n_c x m'), Ac
        (n_c x n_c). Defaults: Dc as the problem's mask; Cc and Ac free;
        Bc free in the columns of the outputs the problem feeds back (the
        compensator sees what the static gain sees).
    X0c : array_like, optional
        Covariance of the compensator's initial state; default 0 (at rest).
    """

    def __init__(self, order: int, *, Dc_mask: Any = None, Cc_mask: Any = None, Bc_mask: Any = None,
                 Ac_mask: Any = None, X0c: Any = None):  # fmt: skip
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
            raise ProblemError(f"the compensator order must be a whole number >= 0; got {shown(order)}")
        self.order = int(order)
        self.masks = {"Dc_mask": Dc_mask, "Cc_mask": Cc_mask, "Bc_mask": Bc_mask, "Ac_mask": Ac_mask}
        self.X0c = X0c

    def apply(self, problem: Problem) -> Problem:
        if not isinstance(problem, Problem):
            raise ProblemError(f"a compensator needs a mecc_nlp.Problem; got {type(problem).__name__}")
        nc = self.order
        top = MAX_ORDER_FACTOR * problem.n_states
        if nc > top:
            raise ProblemError(
                f"the compensator order {compact(nc)} is beyond {MAX_ORDER_FACTOR} x the plant's "
                f"{problem.n_states} states: "
                f"the augmented problem ({problem.n_states + min(nc, 10**9):,} states, as many more free gains) is "
                f"beyond what the methods solve in reasonable time, and an order beyond the plant's own states rarely "
                f"lowers the cost further; give an order in 0..{top}"
            )
        if self.order and str(problem.info.get("feedthrough", "")).startswith(NOISE_CONSTRAINT):
            raise ProblemError(
                "a compensator for a continuous-time H2 problem with measurement noise (D21 != 0) is not supported: "
                "the noise also drives the compensator's state (through Bc D21), which this problem's fixed X0 "
                "leaves out, so its cost would not be the closed loop's H2 norm; design the static gain (whose cost is "
                "that norm); in discrete time a compensator carries the noise"
            )
        m, mp = problem.n_inputs, problem.n_outputs
        fed = problem.mask.any(axis=0)

        def mask(name: str, shape: tuple[int, int], default: np.ndarray) -> np.ndarray:
            given = self.masks[name]
            if given is None:
                M = default
            else:
                M = real_array(name, given, what="an array of booleans (True = free entry)")
                if not np.isin(M, (0, 1)).all():
                    raise ProblemError(f"{name} must hold booleans (True = free entry, False = structural zero)")
                M = np.atleast_2d(M.astype(bool))
            if M.shape != shape:
                raise DimensionError(f"{name} must be {shape[0]}x{shape[1]}; got {M.shape[0]}x{M.shape[1]}")
            return M

        Dm = mask("Dc_mask", (m, mp), problem.mask)
        Cm = mask("Cc_mask", (m, nc), np.ones((m, nc), dtype=bool))
        Bm = mask("Bc_mask", (nc, mp), np.broadcast_to(fed, (nc, mp)).copy())
        Am = mask("Ac_mask", (nc, nc), np.ones((nc, nc), dtype=bool))
        X0c = np.zeros((nc, nc)) if self.X0c is None else _matrix("X0c", self.X0c)
        if X0c.shape != (nc, nc):
            raise DimensionError(f"X0c must be {nc}x{nc} (n_c x n_c); got {X0c.shape}")
        zero = np.zeros((nc, nc))
        noise = {}
        if problem.disturbance is not None:  # the compensator sees the noise of y, not of its own state
            noise = {"disturbance": augmented_disturbance(problem.disturbance, nc)}
            if np.any(X0c != 0):
                raise ProblemError(
                    "X0c must be zero (the compensator at rest) for a problem with a disturbance through the "
                    "measurement: its covariance is the disturbance's, (B1 - B K D21)(B1 - B K D21)', which gives "
                    "the compensator's state no covariance of its own"
                )
        return problem.derive(
            augmented_plant(problem.labelled_plant(), nc),
            Q=block_diag(problem.Q, zero),
            R=block_diag(problem.R, zero),
            X0=block_diag(problem.X0, X0c),
            mask=np.block([[Dm, Cm], [Bm, Am]]),
            cross=None if problem.cross is None else block_diag(problem.cross, zero),
            unweighted_inputs=[*problem.unweighted_inputs, *range(m, m + nc)],  # v, the state derivative
            name=f"{problem.name}, order-{nc} compensator",
            info={**problem.info, "compensator_order": nc},
            quiet=("X0 is singular",),  # by construction: the compensator starts at rest
            **noise,
        )

    def gain_back(self, gain: Any) -> Compensator:
        return _split(gain, self.order)

    def gain_forward(self, obj: Any) -> np.ndarray:
        return augmented_gain(obj) if isinstance(obj, Compensator) else np.asarray(obj, dtype=float)

    def __repr__(self) -> str:
        return f"CompensatorForm(order={self.order})"


def compensator_problem(
    problem: Problem,
    order: int,
    *,
    Dc_mask: Any = None,
    Cc_mask: Any = None,
    Bc_mask: Any = None,
    Ac_mask: Any = None,
    X0c: Any = None,
) -> Problem:
    """The static output feedback problem whose gain is a compensator of the given order:
    ``CompensatorForm(order, ...).apply(problem)`` (the parameters are :class:`CompensatorForm`'s)."""
    form = CompensatorForm(order, Dc_mask=Dc_mask, Cc_mask=Cc_mask, Bc_mask=Bc_mask, Ac_mask=Ac_mask, X0c=X0c)
    return form.apply(problem)


def _split(gain: Any, nc: int) -> Compensator:
    Ca = np.asarray(gain, dtype=float)
    m, mp = Ca.shape[0] - nc, Ca.shape[1] - nc
    return Compensator(Ac=-Ca[m:, mp:], Bc=-Ca[m:, :mp], Cc=Ca[:m, mp:], Dc=Ca[:m, :mp])


def compensator_of(problem: Problem, gain: Any) -> Compensator:
    """Split the augmented gain ``Ca = [[Dc, Cc], [-Bc, -Ac]]`` of :func:`compensator_problem`."""
    return _split(gain, int(problem.info.get("compensator_order", 0)))


def augmented_gain(comp: Compensator) -> np.ndarray:
    """``[[Dc, Cc], [-Bc, -Ac]]``, the static gain of the augmented plant."""
    return np.block([[comp.Dc, comp.Cc], [-comp.Bc, -comp.Ac]])


def balanced(comp: Compensator) -> Compensator:
    """The same compensator (the same closed loop and cost) with each state scaled so that its
    row of Bc and its column of Cc have equal norms: xc -> T xc, T diagonal.

    The cost is flat along T, so the solvers may drift along it (Bc growing while Cc
    shrinks), which spoils the scaling; a solve restarted from the balanced
    realisation converges where the drifting one did not. A diagonal T keeps every
    structural zero.
    """
    rb = np.linalg.norm(comp.Bc, axis=1)
    cc = np.linalg.norm(comp.Cc, axis=0)
    seen = (rb > 0) & (cc > 0)  # a state not fed or not seen is left as it is
    t = np.ones_like(rb)
    t[seen] = np.sqrt(cc[seen] / rb[seen])
    T, Ti = np.diag(t), np.diag(1.0 / t)
    return Compensator(T @ comp.Ac @ Ti, T @ comp.Bc, comp.Cc @ Ti, comp.Dc)


def static_start(problem: Problem, static_gain: Any, pole: float = -1.0, coupling: float = 0.01) -> np.ndarray:
    """A start for the compensator problem from a static gain, with its states told apart.

    Dc = the gain; Ac = diag(pole * (1, 2, ..., n_c)) (discrete time: their z-plane images
    exp(pole k dt), k = 1, ..., n_c); a weak coupling on the free entries of Bc (``coupling``)
    and of Cc (``coupling * max(1, max|Dc|)``, the sign alternating from one state's column
    to the next, the first positive).

    With Bc = Cc = 0 (the static gain exactly) the compensator is neither excited nor
    seen, the gradient in Bc and Cc vanishes and every method stops there at once: a
    saddle of the cost. The weak coupling leaves it; it keeps the loop stable wherever
    the static gain stabilizes it for small enough ``coupling`` (the loop is then a small
    perturbation of a block-triangular one, whose compensator block has the stable poles
    of Ac). The states must also differ: with one pole and one coupling for all of them
    (the start before issue 14) the n_c states stay identical along every descent path
    (swapping two identical states leaves the point and the cost unchanged, so their
    gradients, and every update, are equal too), and the
    methods converge to the order-1 optimum, a saddle of the order-n_c problem (RPV, p, r,
    N = 25: 11,303.2 at order 5 against 11,191.0 at order 4). Distinct poles and
    alternating signs put the start off every such symmetric set.
    """
    nc = int(problem.info.get("compensator_order", 0))
    if pole >= 0:
        raise ProblemError(f"the start's compensator pole must be negative; got {pole}")
    m, mp = problem.n_inputs - nc, problem.n_outputs - nc
    Dc = np.asarray(static_gain, dtype=float)
    if Dc.shape != (m, mp):
        raise DimensionError(f"the static gain must be {m}x{mp} (m x m'); got {Dc.shape[0]}x{Dc.shape[1]}")
    scale = max(float(np.abs(Dc).max()), 1.0)
    k = np.arange(nc)
    # a linear spread: a geometric one (pole * 2^k) reached the same optima on the RPV at orders 2-6
    # where both converged (neither converged everywhere), with its fastest pole at -32 for n_c = 6
    poles = pole * (1.0 + k)
    ac = np.exp(poles * problem.dt) if problem.dt is not None else poles  # the poles' z-plane images in discrete time
    # each state's contribution of its own sign (choosing each state's sign so that its coupling lowers
    # the cost to second order did no better on the same RPV cases: which optimum a start reaches varies)
    Cc = coupling * scale * np.broadcast_to((-1.0) ** k, (m, nc))
    comp = Compensator(np.diag(ac), np.full((nc, mp), coupling), Cc, Dc)
    return np.where(problem.mask, augmented_gain(comp), 0.0)


def design_compensator(
    problem: Problem, order: int, *, method: str | None = None, options: dict | None = None, **masks: Any
) -> Result:
    """Design an order-``order`` compensator for ``problem`` (see :func:`compensator_problem`).

    Starts from the static design on the problem's structure (the reduced
    method) with a weak coupling (:func:`static_start`); if no static gain on
    that structure stabilizes, from the augmented problem's own start search.
    Returns the :class:`~mecc_nlp.Result` of the augmented problem; its
    compensator is ``compensator_of(res.problem, res.gain)``.
    """
    from mecc_nlp.driver import design

    known = ("Dc_mask", "Cc_mask", "Bc_mask", "Ac_mask", "X0c")
    unknown = sorted(set(masks) - set(known))
    if unknown:
        raise OptionError(
            f"design_compensator: unknown argument {', '.join(unknown)}; the masks are {', '.join(known)}"
        )
    if order and isinstance(options, dict) and options.get("max_sensitivity") is not None:
        raise OptionError(
            "the sensitivity constraint (max_sensitivity) is not implemented for dynamic compensators yet: on the "
            "augmented plant it would bound the sensitivity at [u; xc'], not at the plant's input u"
        )
    aug = compensator_problem(problem, order, **masks)
    if order == 0:
        res = design(aug, method=method, options=options)
        return dataclasses.replace(res, compensator=None if res.gain is None else compensator_of(aug, res.gain))
    static = design(problem, method="reduced")
    start = static_start(aug, static.gain) if static.status != "not_stabilizing" else None
    if start is not None and spectral_abscissa(aug, start).max() >= 0:
        start = None  # the coupling destabilized a marginal static design: search instead
    res = design(aug, method=method, start=start, options=options)
    how = (
        "the static design on the same structure, weakly coupled (compensator.static_start)"
        if start is not None
        else None
    )
    for _ in range(BALANCE_RESTARTS):
        if res.success or res.status == "not_stabilizing":
            break
        restart = augmented_gain(balanced(compensator_of(aug, res.gain)))
        if not spectral_abscissa(aug, restart).max() < 0:
            break
        again = design(aug, method=method, start=restart, options=options)
        if not (again.success or again.fun < res.fun):
            break
        res = again.counting(res)  # the effort of every solve, not only the last
        how = "a balanced restart of the previous solve (compensator.balanced)"
    start_record = res.start if how is None else {**res.start, "how": how}
    compensator = None if res.gain is None else compensator_of(aug, res.gain)
    return dataclasses.replace(res, start=start_record, compensator=compensator)


#: How :func:`mecc_nlp.forms.h2.h2_problem` marks (``info["feedthrough"]``) a continuous-time problem
#: whose gain is constrained by measurement noise, K D21 = D12^+ D11.
NOISE_CONSTRAINT = "D12 K D21 = D11 imposed"

#: The largest compensator order, as a multiple of the plant's states (:meth:`CompensatorForm.apply`).
MAX_ORDER_FACTOR = 2

#: Restarts of design_compensator from the balanced realisation of an unconverged solve.
BALANCE_RESTARTS = 2
