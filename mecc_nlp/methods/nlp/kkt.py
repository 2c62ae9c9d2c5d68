"""The NLP's linear solver: the block KKT solver of ``blockkkt.c`` when it is built, else MUMPS.

Ipopt spends most of an iteration of the full-space NLP on its KKT system, which is block bordered:
each design point's S_i and Lyapunov equation form a block, coupled to the others only through the
free gains (and an epigraph variable, certificates' shared parts). ``blockkkt.c`` factors that
structure directly: every block densely (Bunch-Kaufman LDL^T), then the Schur complement on the
shared variables, with the inertia Ipopt's inertia correction needs. It exposes HSL MA27's calling
sequence, so Ipopt loads it through its own options (``hsllib``, ``linear_solver="ma27"``); the
structure is found from the sparsity pattern, so every form of the NLP uses it. The iterates are
MUMPS's to rounding (benchmarks/NLP.md compares the two).

The library is built at install time when a C compiler is present (``setup.py``, an optional
extension). Ipopt's MUMPS is used without it, when the caller names a linear solver, when a point's
block is larger than :data:`BLOCK_MAX_ORDER`, and for a call the block solver failed
(``Session._call`` makes it again with MUMPS).
"""

from __future__ import annotations

import ctypes
import functools
import importlib.machinery
from pathlib import Path
from typing import Any

#: Ipopt's options for the block solver (the library's path is added): no MC19 scaling (the library
#: provides MA27's routines only), and the workspace exactly what the analysis asks for (MA27's
#: default over-allocates five times, for its own fill-in estimates; this solver's are exact).
BLOCK_OPTIONS: dict[str, Any] = {
    "linear_solver": "ma27",
    "linear_system_scaling": "none",
    "ma27_la_init_factor": 1.0,
    "ma27_liw_init_factor": 1.0,
}

#: The MUMPS options the block solver replaces (they would be ignored by it; left out so that the
#: options Ipopt is given say which solver runs).
MUMPS_ONLY = ("mumps_permuting_scaling", "mumps_scaling", "mumps_pivot_order")

#: The largest per-point block (variables, constraints and inequality slacks of one point,
#: ``NLPGraph.block_order``) the block solver takes. It factors a block densely, about order^3 / 3 flops,
#: where MUMPS exploits the sparsity inside the block (the Lyapunov operator's rows have about 2n
#: nonzeros of n(n+1)/2): measured at N = 25 (build + solve, block / MUMPS), full state 0.74 at n = 5
#: (order 30), 0.87-0.90 at n = 8-12, 0.79 at n = 14 (210), 1.03 at n = 16 (272); output feedback with
#: 3 outputs 0.92 at n = 14, 1.19 at n = 16, 1.69 at n = 20 (420).
BLOCK_MAX_ORDER = 240

_SYMBOLS = ("ma27id", "ma27ad", "ma27bd", "ma27cd")


@functools.lru_cache(maxsize=1)
def library() -> str | None:
    """The built block solver's path, or None when it was not built (no C compiler at install time)
    or does not provide MA27's four routines."""
    here = Path(__file__).resolve().parent
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = here / f"_blockkkt{suffix}"
        if not path.is_file():
            continue
        try:
            lib = ctypes.CDLL(str(path))
        except OSError:
            continue
        if all(hasattr(lib, name) for name in _SYMBOLS):
            return str(path)
    return None


def linear_solver_options(ipopt: dict[str, Any], user: dict[str, Any] | None, block_order: int) -> dict[str, Any]:
    """Ipopt's options with the block solver put in, unless the caller chose a linear solver (or an HSL
    library), the block solver is not built or the NLP's per-point blocks are larger than
    :data:`BLOCK_MAX_ORDER`; ``ipopt`` is the defaults with the caller's options, returned itself (the
    same object) where nothing is put in, which is how ``Session._call`` tells the two apart."""
    user = user or {}
    path = library()
    if path is None or "linear_solver" in user or "hsllib" in user or block_order > BLOCK_MAX_ORDER:
        return ipopt
    out = {k: v for k, v in ipopt.items() if k not in MUMPS_ONLY or k in user}
    out.update(BLOCK_OPTIONS)
    out["hsllib"] = path
    return out


def solver_name(ipopt: dict[str, Any]) -> str:
    """The linear solver the options name, as a report says it."""
    path = library()
    if path is not None and ipopt.get("linear_solver") == "ma27" and ipopt.get("hsllib") == path:
        return "block KKT"
    return str(ipopt.get("linear_solver", "mumps"))
