"""The RPV lateral autopilot with the plant given directly in airspeed and altitude.

The paper makes A affine in w = (rho V / rho_nom V_nom - 1, rho V^2 / rho_nom V_nom^2 - 1)
"merely as a convenience". Here the plant family's parameters are the physical
coordinates themselves, w = (airspeed kt, altitude ft), and A(w) is a callable
that goes through the atmosphere: a non-affine dependence, handled by the same
machinery. The designs equal those of :mod:`mecc_nlp.scenarios.rpv_lateral` (same plant, same points).
"""

from __future__ import annotations

import functools
import warnings

import numpy as np

from mecc_nlp import Envelope, MeccWarning, Plant, PointSet, Problem
from mecc_nlp.model.points import box_rule, check_problem_size
from mecc_nlp.scenarios import rpv_lateral as affine

COMMANDS = affine.COMMANDS

NAME = "rpv_lateral_direct"


def state_matrix(w, atmosphere: str = "exponential") -> np.ndarray:
    """A at w = (airspeed kt, altitude ft) through eqs. (16)-(22) (a module function, so that the
    problem pickles)."""
    w1, w2 = affine.omega(w[0], w[1], atmosphere)
    return affine.A0 + w1 * affine.A1 + w2 * affine.A2


def physical(coords):
    """The envelope's map: the parameters are the physical coordinates themselves."""
    return coords


def plant(atmosphere: str = "exponential") -> Plant:
    """A(airspeed, altitude) through eqs. (16)-(22); B constant; all states measured."""
    return Plant(functools.partial(state_matrix, atmosphere=atmosphere), affine.B)


def problem(
    *,
    points: int | PointSet | None = None,
    feedback: str | None = None,
    atmosphere: str | None = None,
    q: str | None = None,
    rule: str | None = None,
    density=None,
) -> Problem:
    """As :func:`mecc_nlp.scenarios.rpv_lateral.problem` (without ``dt``), with w = (airspeed kt, altitude ft)."""
    atmosphere = "exponential" if atmosphere is None else atmosphere
    q = "printed" if q is None else q
    if isinstance(points, (int, np.integer)) and not isinstance(points, bool) and points > 0:
        check_problem_size(int(points), len(affine.STATES), len(affine.INPUTS), len(affine.STATES))
    dens = affine.resolve_density(density)
    env = Envelope(affine.COORD_NAMES, affine.COORD_UNITS, (affine.AIRSPEED_KT, affine.ALTITUDE_FT), physical, dens)
    if isinstance(points, PointSet):
        pts = points
    else:
        coords, w = box_rule(env.bounds, 25 if points is None else points, rule or "uniform", dens)
        pts = PointSet(coords, w, coords, affine.COORD_NAMES, affine.COORD_UNITS, rule=rule or "uniform")
    if q not in affine.Q_CHOICES:
        raise affine.OptionError(f"q must be one of: {', '.join(affine.Q_CHOICES)}; got {q!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeccWarning)  # said by rpv_lateral; the same Q
        return Problem(
            plant(atmosphere),
            affine.Q_PRINTED,
            affine.R,
            affine.X0,
            pts,
            mask=affine.parse_feedback(feedback),
            state_names=affine.STATES,
            input_names=affine.INPUTS,
            state_units=affine.STATE_UNITS,
            input_units=affine.INPUT_UNITS,
            q_repair=affine.Q_CHOICES[q],
            name=NAME,
            info={
                "scenario": NAME,
                "atmosphere": atmosphere,
                "q": q,
                "rule": pts.rule,
                "density": affine.density_label(density),
            },
            envelope=env,
        )
