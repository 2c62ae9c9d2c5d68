"""Memory limits: a problem too large for the machine is refused before any work.

The full-space NLP's memory is dominated by MUMPS's factorisation of the KKT matrix. Per
design point its block has the point's unknowns and their equations (S_i and eq. (7): n(n+1)
for n states, plus the certificates' n(n+1)/2 for a decay and n^2 for a damping constraint,
twice) and the border of the p free gains; factorised densely that is ``8 k^2`` bytes for a
block of order k, and Ipopt lets MUMPS take its own estimate plus ``mumps_mem_percent`` (1,000 %
by default) as workspace. So the estimate is

    MB  =  BASE_MB + GRAPH_MB + graphs * N * 8 * MUMPS_WORKSPACE * k^2 / 2^20,
    k   =  2 (n(n+1)/2 + certificate unknowns) + p,

an upper bound, also for the block KKT solver that stands in for MUMPS on small blocks
(:mod:`mecc_nlp.methods.nlp.kkt`), which keeps a block's dense factor and its border, ``8 (m^2 + m p)``
bytes for a block of order m < k, and no workspace beyond. Measured with MUMPS
(``benchmarks/memory.py``, n = 6 ... 40, p = 6 and 32, N = 4 ... 2,500): from 1.1 times (n = 30,
N = 16: 1,117 MB, a direct solve that ran to indefinite S_i) to about 30 times the peak resident
memory above the imports.

The reduced method needs no such check: its batches are cut to fit
:data:`mecc_nlp.methods.reduced.HESSIAN_BATCH_BYTES`.
"""

from __future__ import annotations

import os
import resource

from mecc_nlp.errors import ResourceError

#: MUMPS's workspace over the dense factor of a block: its estimate plus Ipopt's mumps_mem_percent (1,000 %).
MUMPS_WORKSPACE = 11.0
#: The per-structure CasADi functions and Ipopt's own vectors (MB).
GRAPH_MB = 50.0
#: Python, numpy, scipy and CasADi imported (MB).
BASE_MB = 100.0


def nlp_memory_mb(n: int, n_free: int, n_points: int, graphs: int = 1, certificate_unknowns: int = 0) -> float:
    """Estimated peak resident memory (MB) of the full-space NLP, imports included (an upper bound).

    ``graphs``: how many NLPs are solved (2 when a constrained solve also solves the plain problem
    for its start); ``certificate_unknowns``: a design point's decay and damping certificate
    unknowns (n(n+1)/2 and n^2).
    """
    k = 2 * (n * (n + 1) / 2 + certificate_unknowns) + max(n_free, 1)
    per_point = 8.0 * MUMPS_WORKSPACE * k * k / 2**20
    return BASE_MB + GRAPH_MB + graphs * n_points * per_point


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


def fitting_points(n: int, n_free: int, limit_mb: float, graphs: int = 1, certificate_unknowns: int = 0) -> int:
    """The most design points whose NLP estimate (:func:`nlp_memory_mb`) stays within ``limit_mb``."""
    per = nlp_memory_mb(n, n_free, 1, graphs, certificate_unknowns) - BASE_MB - GRAPH_MB
    return max(int((limit_mb - BASE_MB - GRAPH_MB) // per), 0) if per > 0 else 0


def check_nlp_memory(
    n: int,
    n_free: int,
    n_points: int,
    limit_mb: float | None = None,
    graphs: int = 1,
    certificate_unknowns: int = 0,
    *,
    plain: bool | None = None,
) -> float:
    """Raise :class:`ResourceError` if the NLP's estimate exceeds ``limit_mb`` (default: what is available).

    The advice is what works for the specification: fewer design points (how many fit), and
    ``method='reduced'`` only for the plain problem (``plain``: the mean cost without decay or
    damping constraints; default: plain unless there are certificate unknowns or two graphs);
    the reduced and gradient methods cannot take constraints or the max and blend objectives.
    Returns the estimate (MB).
    """
    need = nlp_memory_mb(n, n_free, n_points, graphs, certificate_unknowns)
    limit = available_mb() if limit_mb is None else float(limit_mb)
    if plain is None:
        plain = certificate_unknowns == 0 and graphs == 1
    if need > limit:
        fit = fitting_points(n, n_free, limit, graphs, certificate_unknowns)
        fewer = f"at most {fit:,} design points fit" if fit >= 1 else "not even one design point fits"
        if plain:
            advice = (
                f"Use method='reduced' (the Lyapunov matrices eliminated: megabytes, not gigabytes), or fewer design "
                f"points ({fewer})"
            )
        else:
            advice = (
                f"Give fewer design points ({fewer}); the reduced and gradient methods, which need far less memory, "
                "take only the plain problem (the mean cost without decay or damping constraints), so drop the "
                "constraints or the max/blend objective to use them"
            )
        raise ResourceError(
            f"the full-space NLP for n = {n} states, {n_free} free gains and N = {n_points:,} design points "
            f"would need about {_fmt_mb(need)} of memory (an upper bound, mecc_nlp.methods.limits); "
            f"{_fmt_mb(limit)} {'is available' if limit_mb is None else 'is the limit given'}. {advice}. "
            "From Python, options={'max_memory_mb': ...} (NLPSettings.max_memory_mb) tries anyway"
        )
    return need
