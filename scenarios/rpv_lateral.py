"""Lateral autopilot of a rudderless remotely piloted vehicle (the paper's example).

Eqs. (15)-(24) of the paper: states x = [v, p, r, phi, delta_a] (sideslip
velocity in ft/s, roll rate and yaw rate in rad/s, roll angle and aileron
deflection in rad), one input (commanded aileron deflection, rad),

    A(w) = A0 + w1 A1 + w2 A2,   B = [0 0 0 0 20]^T,
    w1 = rho V / (rho_nom V_nom) - 1,   w2 = rho V^2 / (rho_nom V_nom^2) - 1,

over the envelope 290-425 kt by 20,000-36,000 ft, nominal 400 kt at 25,000 ft
(where w = 0). The weights are eq. (23)-(24) and X0 = I (eq. 12).

Design points are the paper's: a sqrt(N) x sqrt(N) grid, uniform in airspeed
and altitude, corners included, equal weights.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence

import numpy as np

from mecc_nlp import Envelope, MeccWarning, Plant, PointSet, Problem
from mecc_nlp.errors import OptionError, ProblemError, did_you_mean
from mecc_nlp.forms.discrete import discretize
from mecc_nlp.model.points import check_problem_size, grid_side, uniform_grid
from mecc_nlp.model.scenario import feedback_mask
from mecc_nlp.scenarios.atmosphere import density_ratio

NAME = "rpv_lateral"
STATES = ("v", "p", "r", "phi", "delta_a")
STATE_UNITS = ("ft/s", "rad/s", "rad/s", "rad", "rad")
INPUTS = ("delta_a_c",)
INPUT_UNITS = ("rad",)

#: Outputs a step command may be given on (``mecc-nlp response --step phi=0.1``):
#: the roll-angle command phi_c, entering as u = -C (y - y_c) (or about the trim).
COMMANDS = {"phi": "roll-angle command phi_c (rad)"}

AIRSPEED_KT = (290.0, 425.0)
ALTITUDE_FT = (20_000.0, 36_000.0)
NOMINAL = (400.0, 25_000.0)  # kt, ft
COORD_NAMES = ("airspeed", "altitude")
COORD_UNITS = ("kt", "ft")

#: Table 2's flight conditions (kt, ft): the nominal point and the four corners.
FLIGHT_CONDITIONS = ((400.0, 25_000.0), (290.0, 20_000.0), (290.0, 36_000.0), (425.0, 20_000.0), (425.0, 36_000.0))

# eq. (17)
A0 = np.array(
    [
        [-0.3031, 40.58, -672.8, 31.87, 0.0],
        [-0.1824, -3.087, 1.004, 0.0, 19.73],
        [0.0079, -0.201, -0.4221, 0.0, 1.875],
        [0.0, 1.0, 0.1365, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, -20.0],
    ]
)
# eq. (18): the aerodynamic block scales with rho V
A1 = np.zeros((5, 5))
A1[:3, :3] = A0[:3, :3]
# eq. (19): the aileron effectiveness scales with rho V^2
A2 = np.zeros((5, 5))
A2[1, 4], A2[2, 4] = 19.73, 1.875
# eq. (20)
B = np.array([[0.0], [0.0], [0.0], [0.0], [20.0]])
# eq. (23), as printed (slightly indefinite: smallest eigenvalue -0.0035, from rounding)
Q_PRINTED = np.array(
    [
        [0.14, 0.94, -15.58, 0.52, -0.41],
        [0.94, 16.48, -273.87, 12.60, -0.57],
        [-15.58, -273.87, 4553.7, -213.90, 2.02],
        [0.52, 12.60, -213.90, 23.54, 22.83],
        [-0.41, -0.57, 2.02, 22.83, 38.96],
    ]
)
R = np.array([[2500.0]])  # eq. (24)
X0 = np.eye(5)  # eq. (12)

Q_CHOICES = {"printed": "keep", "psd": "nearest"}

# ---------------------------------------------------------------- the paper's printed results
# Signs restored where the text extraction lost them (every Table 1 gain on v is
# negative, and so are the LQR row's gains on v and p; docs/rpv.md).

#: Table 1: N -> (gains on v, p, r, phi, delta_a; J(C); normalised J; CPU time s on an IBM 370/3032).
PAPER_TABLE1 = {
    4: ((-0.01544, 0.2922, 1.4271, 0.1525, 0.1663), 12_987, 1.171, 1.99),
    9: ((-0.01350, 0.1795, 1.5346, 0.05511, 0.1757), 11_970, 1.079, 5.90),
    16: ((-0.01266, 0.1557, 1.5738, 0.03179, 0.1908), 11_592, 1.045, 22.51),
    25: ((-0.01163, 0.09010, 1.4628, 0.03126, 0.1081), 11_411, 1.029, 11.54),
    36: ((-0.01155, 0.09836, 1.5050, 0.01804, 0.09175), 11_298, 1.019, 10.56),
    49: ((-0.01127, 0.07832, 1.5080, 0.02283, 0.08694), 11_223, 1.012, 10.69),
    64: ((-0.01121, 0.07608, 1.5084, 0.02092, 0.08634), 11_165, 1.007, 57.88),
    81: ((-0.01113, 0.07252, 1.5090, 0.02043, 0.08549), 11_122, 1.003, 22.78),
    100: ((-0.01106, 0.06954, 1.5094, 0.02018, 0.08477), 11_089, 1.000, 31.04),
}
#: Table 1, last row: the nominal LQR gain (its expected cost is infinite).
PAPER_LQR_GAIN = (-0.0045, -0.0678, 1.333, 0.00952, 0.0638)

#: Table 3 (N = 25): states fed back -> (gains on v, p, r, phi, delta_a; J(C)).
PAPER_TABLE3 = {
    "p": ((0.0, 0.6076, 0.0, 0.0, 0.0), 20_576),
    "p,r": ((0.0, 1.193, 2.650, 0.0, 0.0), 13_320),
    "p,phi": ((0.0, 2.497, 0.0, 0.3559, 0.0), 14_618),
    "v,p": ((0.01510, 2.114, 0.0, 0.0, 0.0), 19_344),
    "v,p,r": ((-0.01001, 0.1175, 1.407, 0.0, 0.0), 11_401),
    "v,p,phi": ((-0.02736, 1.161, 0.0, 1.163, 0.0), 12_832),
    "p,r,phi": ((0.0, 1.178, 2.663, -0.01648, 0.0), 13_319),
    "v,p,r,phi": ((-0.01020, 0.1252, 1.406, 0.01485, 0.0), 11_400),
}

#: Table 2: flight condition (kt, ft) -> closed-loop eigenvalues for the LQR and the
#: N = 25 design. The extraction lost the column alignment and most minus signs: each
#: design has a real eigenvalue near -20, two more real ones and a complex pair
#: (docs/rpv.md); at 425 kt / 20,000 ft the N = 25 design's fast pair reads
#: "-12.58 +- 6 4.646 i" and is taken as -12.58 +- 4.646j (uncertain).
PAPER_TABLE2 = {
    (400.0, 25_000.0): {
        "lqr": (-20.15, -3.38, complex(-0.523, 3.74), complex(-0.523, -3.74), -0.517),
        "mdec": (-15.75, -8.77, complex(-0.58, 3.97), complex(-0.58, -3.97), -0.287),
    },
    (290.0, 20_000.0): {
        "lqr": (-20.58, -2.91, complex(-0.313, 3.22), complex(-0.313, -3.22), -0.435),
        "mdec": (-18.98, -5.40, complex(-0.39, 3.92), complex(-0.39, -3.92), -0.280),
    },
    (290.0, 36_000.0): {
        "lqr": (-20.88, -1.52, complex(0.012, 1.86), complex(0.012, -1.86), -0.781),
        "mdec": (-20.53, -2.77, complex(-0.139, 1.908), complex(-0.139, -1.908), -0.468),
    },
    (425.0, 20_000.0): {
        "lqr": (-19.75, -4.40, complex(-0.75, 4.77), complex(-0.75, -4.77), -0.429),
        "mdec": (
            complex(-12.58, 4.646),
            complex(-12.58, -4.646),
            complex(-0.778, 5.05),
            complex(-0.778, -5.05),
            -0.248,
        ),
    },
    (425.0, 36_000.0): {
        "lqr": (-20.41, -2.19, complex(-0.29, 2.65), complex(-0.29, -2.65), -0.850),
        "mdec": (-18.07, -5.65, complex(-0.403, 2.81), complex(-0.403, -2.81), -0.393),
    },
}


def omega(airspeed_kt, altitude_ft, atmosphere: str = "exponential") -> np.ndarray:
    """The parameters (w1, w2) of eqs. (21)-(22) at airspeeds and altitudes (broadcast); shape (..., 2)."""
    V = np.asarray(airspeed_kt, dtype=float)
    rho = density_ratio(altitude_ft, atmosphere) / density_ratio(NOMINAL[1], atmosphere)
    q1 = rho * V / NOMINAL[0]
    q2 = rho * V**2 / NOMINAL[0] ** 2
    return np.stack(np.broadcast_arrays(q1 - 1.0, q2 - 1.0), axis=-1)


def plant() -> Plant:
    """The plant family of eqs. (16)-(20); H is the identity (states are measured, the mask selects)."""
    return Plant.affine(A0, (A1, A2), B).relabel(
        state_names=STATES, input_names=INPUTS, state_units=STATE_UNITS, input_units=INPUT_UNITS
    )


def parse_feedback(feedback: str | Sequence[str] | None) -> np.ndarray:
    """The 1 x 5 gain mask for the states fed back, e.g. ``"v,p,r"``; None means full state."""
    if feedback is not None and (
        not isinstance(feedback, (str, list, tuple)) or not all(isinstance(s, str) for s in feedback)
    ):
        raise ProblemError(f"feedback must name states ('v,p,r' or a list of names); got {feedback!r}")
    return feedback_mask(feedback, STATES, 1, "state")


def cruise_density(coords) -> np.ndarray:
    """Most flight time near cruise: a Gaussian bump at 400 kt, 25,000 ft (sd 30 kt, 4,000 ft)."""
    c = np.atleast_2d(coords)
    return np.exp(-0.5 * (((c[:, 0] - NOMINAL[0]) / 30.0) ** 2 + ((c[:, 1] - NOMINAL[1]) / 4_000.0) ** 2))


#: Named densities of the operating point over the envelope (None: uniform).
DENSITIES = {"uniform": None, "cruise": cruise_density}


def resolve_density(density):
    """A density by name (``uniform``, ``cruise``), a ``module:function`` path, or a callable."""
    if density is None or callable(density):
        return density
    if density in DENSITIES:
        return DENSITIES[density]
    if isinstance(density, str) and ":" in density:
        import importlib

        mod, _, fn = density.partition(":")
        try:
            return getattr(importlib.import_module(mod), fn)
        except (ImportError, AttributeError) as exc:
            raise ProblemError(f"density {density!r} could not be loaded: {exc}") from None
    hint = did_you_mean([density], DENSITIES) if isinstance(density, str) else ""
    raise ProblemError(
        f"unknown density {density!r}{hint}; choose one of: {', '.join(DENSITIES)}, or give module:function"
    )


def density_label(density) -> str | None:
    """The density as the problem's info records it: its name, a callable's name, or None (uniform)."""
    return density if isinstance(density, str) or density is None else getattr(density, "__name__", "callable")


def envelope_to_w(coords, atmosphere: str = "exponential") -> np.ndarray:
    """w of eqs. (21)-(22) at M x 2 (airspeed kt, altitude ft) points: the envelope's map (a module
    function, so that problems and results pickle: a process pool can take them)."""
    c = np.atleast_2d(coords)
    return omega(c[:, 0], c[:, 1], atmosphere)


def dynamic_pressure(coords, atmosphere: str = "exponential") -> np.ndarray:
    """The dynamic pressure rho V^2 / 2 relative to the nominal point's, at M x 2 (airspeed kt,
    altitude ft) points (``1 + w2``): a scheduling variable (``--schedule dynamic_pressure``)."""
    c = np.atleast_2d(coords)
    return omega(c[:, 0], c[:, 1], atmosphere)[:, 1] + 1.0


def schedule_functions(atmosphere: str = "exponential") -> dict:
    """The computed scheduling variables this scenario offers (name -> f(coords))."""
    return {"dynamic_pressure": functools.partial(dynamic_pressure, atmosphere=atmosphere)}


def envelope(atmosphere: str = "exponential", density=None) -> Envelope:
    """The flight envelope 290-425 kt by 20,000-36,000 ft, mapped to w by eqs. (21)-(22)."""
    return Envelope(
        COORD_NAMES,
        COORD_UNITS,
        (AIRSPEED_KT, ALTITUDE_FT),
        functools.partial(envelope_to_w, atmosphere=atmosphere),
        resolve_density(density),
        # w1 = rho(h) V / V0 - 1 and w2 = rho(h) V^2 / V0^2 - 1 with rho > 0 decreasing in altitude (both
        # atmospheres) and V > 0: each increases with airspeed and decreases with altitude over the whole
        # box, so the range of w over a sub-box is spanned by its corners (the certificate's rigorous range)
        monotone=True,
    )


def grid_points(N: int, atmosphere: str = "exponential") -> PointSet:
    """The paper's point set: sqrt(N) x sqrt(N), uniform in airspeed and altitude, corners included."""
    side = grid_side(N)
    coords = uniform_grid([AIRSPEED_KT, ALTITUDE_FT], side)
    return PointSet(
        omega(coords[:, 0], coords[:, 1], atmosphere),
        None,
        coords,
        COORD_NAMES,
        COORD_UNITS,
        rule="uniform",
    )


def explicit_points(coords, weights=None, atmosphere: str = "exponential") -> PointSet:
    """Design points at given (airspeed kt, altitude ft) pairs, which must lie in the envelope."""
    coords = np.atleast_2d(np.asarray(coords, dtype=float))
    if coords.shape[1] != 2:
        raise ProblemError(f"points must be (airspeed kt, altitude ft) pairs; got shape {coords.shape}")
    out = ~envelope(atmosphere).contains(coords)
    if out.any():
        i = int(np.argmax(out))
        raise ProblemError(
            f"point {i} ({coords[i, 0]:g} kt, {coords[i, 1]:,.0f} ft) lies outside the envelope "
            f"{AIRSPEED_KT[0]:g}-{AIRSPEED_KT[1]:g} kt by {ALTITUDE_FT[0]:,.0f}-{ALTITUDE_FT[1]:,.0f} ft"
        )
    return PointSet(omega(coords[:, 0], coords[:, 1], atmosphere), weights, coords, COORD_NAMES, COORD_UNITS)


def rule_points(N: int, rule: str, atmosphere: str = "exponential", density=None) -> PointSet:
    """N points of a rule over the envelope: ``uniform`` (the paper's), ``gauss`` or ``sobol``."""
    from mecc_nlp.model.points import box_rule

    coords, w = box_rule([AIRSPEED_KT, ALTITUDE_FT], N, rule, resolve_density(density))
    return PointSet(omega(coords[:, 0], coords[:, 1], atmosphere), w, coords, COORD_NAMES, COORD_UNITS, rule=rule)


def problem(
    *,
    points: int | PointSet | None = None,
    feedback: str | Sequence[str] | None = None,
    atmosphere: str | None = None,
    q: str | None = None,
    rule: str | None = None,
    density=None,
    dt: float | str | None = None,
) -> Problem:
    """The RPV lateral autopilot design problem.

    Parameters
    ----------
    points : int or PointSet, optional
        N for the paper's uniform grid (a perfect square; default 25), or a
        ready point set (for example from :func:`explicit_points`).
    feedback : str or sequence of str, optional
        The states fed back, e.g. ``"v,p,r"``; default all five.
    atmosphere : {"exponential", "isa"}, optional
        Density model for eqs. (21)-(22); default ``"exponential"``, which
        reproduces the paper.
    q : {"printed", "psd"}, optional
        Q as printed in eq. (23) (default, as the paper did; slightly
        indefinite, so a warning is given) or its nearest positive semidefinite
        matrix (the optimal cost changes by less than 0.05 %).
    rule : {"uniform", "gauss", "sobol"}, optional
        How the N points are chosen: the paper's uniform grid (default),
        tensor Gauss-Legendre, or scaled Sobol points.
    density : str or callable, optional
        The operating point's density over the envelope: ``"uniform"``
        (default), ``"cruise"``, a ``module:function`` path or a callable of
        the (airspeed, altitude) points; it weighs the design points and the
        envelope cost.
    dt : float, optional
        A digital autopilot: the plant sampled every ``dt`` seconds with a
        zero-order hold and the weights per sample (:func:`mecc_nlp.forms.discrete.discretize`);
        default continuous time.
    """
    atmosphere = "exponential" if atmosphere is None else atmosphere
    density_ratio(NOMINAL[1], atmosphere)  # validates the name
    q = "printed" if q is None else q
    if q not in Q_CHOICES:
        raise OptionError(f"q must be one of: {', '.join(Q_CHOICES)}; got {q!r}")
    if points is None:
        points = 25
    if isinstance(points, (int, np.integer)) and not isinstance(points, bool) and points > 0:
        check_problem_size(int(points), len(STATES), len(INPUTS), len(STATES))  # before any point is built
    dens = resolve_density(density)
    if isinstance(points, PointSet):
        pts = points
    elif rule in (None, "uniform") and dens is None:
        pts = grid_points(points, atmosphere)
    else:
        pts = rule_points(points, rule or "uniform", atmosphere, dens)
    mask = parse_feedback(feedback)
    fed = [s for s, k in zip(STATES, mask[0]) if k]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeccWarning)
        prob = Problem(
            plant(),
            Q_PRINTED,
            R,
            X0,
            pts,
            mask=mask,  # the names and units come with the plant
            q_repair=Q_CHOICES[q],
            name=NAME,
            info={
                "scenario": NAME,
                "atmosphere": atmosphere,
                "q": q,
                "feedback": ",".join(fed),
                "rule": pts.rule,
                "density": density_label(density),
            },
            envelope=envelope(atmosphere, dens),
        )
    for w in caught:
        if issubclass(w.category, MeccWarning) and "indefinite by rounding" in str(w.message):
            warnings.warn(
                f"Q as printed in eq. (23) is indefinite by rounding (smallest eigenvalue {prob.q_min_eig:.4g}); "
                f"using it as printed, as the paper did. Choose q='psd' (command line: --q psd) for its nearest "
                f"positive semidefinite matrix (the optimal cost changes by less than 0.05 %)",
                MeccWarning,
                stacklevel=2,
            )
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if dt is not None:
        try:
            dt = float(dt)
        except (TypeError, ValueError, OverflowError):
            raise ProblemError(f"dt must be a sample time in seconds; got {dt!r}") from None
        prob = discretize(prob, dt)
    return prob


def nominal_w(atmosphere: str = "exponential") -> np.ndarray:
    """w at the nominal flight condition (zero by construction)."""
    return omega(*NOMINAL, atmosphere)
