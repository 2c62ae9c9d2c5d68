"""The full-space NLP: gains and Lyapunov matrices together, solved by Ipopt.

:mod:`.graph` builds the CasADi problem (the math is in its docstring), :mod:`.session`
scales a problem and solves it from a stabilizing gain, :mod:`.continuation` reaches
decay and damping constraints, and :mod:`.method` is the plug-in of the driver.
"""

from mecc_nlp.methods.nlp.graph import CERT_TRACE_MAX, NLPGraph
from mecc_nlp.methods.nlp.method import IPOPT_STATUS, NLPMethod, NLPSettings, ipopt_status
from mecc_nlp.methods.nlp.session import IPOPT_DEFAULTS, PROX_MAX_ROUNDS, Session, Solve

__all__ = [
    "CERT_TRACE_MAX",
    "IPOPT_DEFAULTS",
    "IPOPT_STATUS",
    "NLPGraph",
    "NLPMethod",
    "NLPSettings",
    "PROX_MAX_ROUNDS",
    "Session",
    "Solve",
    "ipopt_status",
]
