"""Atmospheric density models, as density ratios rho(h) / rho(0).

Two named models:

- ``"exponential"``: ``rho ~ exp(-h / 29,000 ft)``. The paper does not say which
  density it used in eqs. (21)-(22); this model reproduces its Tables 1-3
  (nominal LQR eigenvalues at the envelope corners to about two digits, optimal
  costs to a few tenths of a percent).
- ``"isa"``: the 1976 U.S. Standard Atmosphere (troposphere and the
  isothermal layer to 20 km / 65,617 ft).
"""

from __future__ import annotations

import numpy as np

from mecc_nlp.errors import OptionError, ProblemError

FT = 0.3048  # m per ft
SCALE_HEIGHT_FT = 29_000.0

_T0 = 288.15  # K
_LAPSE = 0.0065  # K/m
_G0 = 9.80665  # m/s^2
_R_AIR = 287.05287  # J/(kg K)
_H_TROPOPAUSE = 11_000.0  # m
_H_TOP = 20_000.0  # m
_EXPONENT = _G0 / (_R_AIR * _LAPSE) - 1.0  # 4.2559


def exponential(h_ft):
    """Density ratio of the exponential atmosphere, scale height 29,000 ft."""
    return np.exp(-np.asarray(h_ft, dtype=float) / SCALE_HEIGHT_FT)


def isa(h_ft):
    """Density ratio of the 1976 U.S. Standard Atmosphere, 0 to 65,617 ft."""
    h = np.asarray(h_ft, dtype=float) * FT
    if np.any(h < -610) or np.any(h > _H_TOP):
        raise ProblemError(
            f"the isa atmosphere is implemented from -2,000 ft to {_H_TOP / FT:,.0f} ft; "
            f"got altitudes from {h.min() / FT:,.0f} to {h.max() / FT:,.0f} ft"
        )
    T11 = _T0 - _LAPSE * _H_TROPOPAUSE
    tropo = (1.0 - _LAPSE * np.minimum(h, _H_TROPOPAUSE) / _T0) ** _EXPONENT
    strat = np.exp(-_G0 * np.maximum(h - _H_TROPOPAUSE, 0.0) / (_R_AIR * T11))
    return tropo * strat


MODELS = {"exponential": exponential, "isa": isa}


def density_ratio(h_ft, model: str = "exponential"):
    """rho(h) / rho(0) by the named model (``"exponential"`` or ``"isa"``)."""
    try:
        f = MODELS[model]
    except KeyError:
        raise OptionError(f"unknown atmosphere {model!r}; choose one of: {', '.join(MODELS)}") from None
    return f(h_ft)
