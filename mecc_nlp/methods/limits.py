"""Memory limits: a problem too large for the machine is refused before any work.

The full-space NLP holds CasADi's expression graph of one design point's
Lyapunov residual with its derivatives (built once, grows with the number of
Lyapunov unknowns ``nt = n(n+1)/2`` and free gains ``p``), plus per point the
Jacobian, the Hessian of the Lagrangian and MUMPS' factors of its block. Peak
resident memory above the imports was measured on random families
(``benchmarks/memory.py``: n = 4..24, p = 5..32, N = 4..2,500) and fitted by

    MB  =  0.00938 nt^1.842 p^0.723  +  N * 0.00203 nt^1.492 p^0.647,

within -25 % / +27 % of every measurement. Out of the fit, n = 30, N = 4 took
2,420 MB against 3,052 predicted. The estimate used for the refusal is
:data:`SAFETY` times that, plus the imports (:data:`BASE_MB`).

The reduced method needs no such check: its batches are cut to fit
:data:`mecc_nlp.methods.reduced.HESSIAN_BATCH_BYTES`.
"""

from __future__ import annotations

import os
import resource

from mecc_nlp.errors import ResourceError

#: Fitted coefficients of the NLP's memory (MB): graph ``a nt^p1 p^q1``, per point ``b nt^p2 p^q2``.
NLP_GRAPH = (0.009377, 1.8419, 0.7231)
NLP_PER_POINT = (0.0020297, 1.4918, 0.6473)
#: Margin over the fit (it under-predicted one measurement by 25 %).
SAFETY = 1.35
#: Python, numpy, scipy and CasADi imported (MB).
BASE_MB = 100.0


def nlp_memory_mb(n: int, n_free: int, n_points: int, graphs: int = 1) -> float:
    """Estimated peak resident memory (MB) of the full-space NLP, imports included.

    ``graphs``: how many NLPs are built (2 when a constrained solve also builds the
    plain problem for its start; the NLP method's check passes 2 for max and blend too).
    """
    nt = n * (n + 1) / 2
    p = max(n_free, 1)
    a, p1, q1 = NLP_GRAPH
    b, p2, q2 = NLP_PER_POINT
    return BASE_MB + SAFETY * graphs * (a * nt**p1 * p**q1 + n_points * b * nt**p2 * p**q2)


def available_mb() -> float:
    """Memory this process may still take (MB): the kernel's MemAvailable, capped by RLIMIT_AS."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = float(line.split()[1]) / 1024.0
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**20
        except (ValueError, OSError, AttributeError):
            avail = float("inf")
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        avail = min(avail, soft / 2**20)
    return avail


def _fmt_mb(mb: float) -> str:
    return f"{mb / 1024:.1f} GiB" if mb >= 1024 else f"{mb:.0f} MB"


def check_nlp_memory(n: int, n_free: int, n_points: int, limit_mb: float | None = None, graphs: int = 1) -> float:
    """Raise :class:`ResourceError` if the NLP's estimate exceeds ``limit_mb`` (default: what is available).

    Returns the estimate (MB).
    """
    need = nlp_memory_mb(n, n_free, n_points, graphs)
    limit = available_mb() if limit_mb is None else float(limit_mb)
    if need > limit:
        raise ResourceError(
            f"the full-space NLP for n = {n} states, {n_free} free gains and N = {n_points} design points "
            f"would need about {_fmt_mb(need)} of memory (estimate of mecc_nlp.methods.limits, +-30 %); "
            f"{_fmt_mb(limit)} {'is available' if limit_mb is None else 'is the limit given'}. "
            "Use method='reduced' (the Lyapunov matrices eliminated: megabytes, not gigabytes), "
            "fewer design points, or options={'max_memory_mb': ...} to try anyway"
        )
    return need
