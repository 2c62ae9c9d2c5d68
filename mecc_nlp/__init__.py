"""mecc_nlp: minimum (discrete) expected cost control by one CasADi/Ipopt NLP.

Design one constant gain C (u = -C y, with structural zeros for partial state
feedback) for a family of linear plants over a set of design points, by
minimising the weighted mean of the LQ costs Tr(S_i X0).
"""

from .analysis import Envelope, PostCheck, Spec, postcheck
from .errors import (
    DimensionError,
    MeccError,
    MeccWarning,
    OptionError,
    ProblemError,
    ResourceError,
    ScenarioError,
    StartError,
)
from .points import PointSet, uniform_grid
from .problem import Affine, Plant, Problem, nearest_psd
from .result import Result

__version__ = "0.1.0"

__all__ = [
    "Affine",
    "DimensionError",
    "Envelope",
    "MeccError",
    "MeccWarning",
    "OptionError",
    "Plant",
    "PointSet",
    "PostCheck",
    "Problem",
    "ProblemError",
    "ResourceError",
    "Result",
    "ScenarioError",
    "Spec",
    "StartError",
    "choose_method",
    "design",
    "nearest_psd",
    "postcheck",
    "uniform_grid",
]


#: Options the reduced-space method takes; any other option selects the full-space NLP under "auto".
_REDUCED_OPTIONS = {"grid", "spec", "tol", "max_iter", "chunk", "hessian"}
METHODS = ("auto", "nlp", "reduced", "gradient")


def choose_method(options: dict | None) -> str:
    """What ``method="auto"`` runs for these options.

    The reduced-space Newton method for the plain expected-cost problem (it is
    the fastest at every size measured, ``benchmarks/RESULTS.md``); the
    full-space NLP as soon as anything needs it: decay or damping constraints,
    the max or blend objectives, multi-start, or Ipopt options.
    """
    opts = {k: v for k, v in (options or {}).items() if v is not None}
    if opts.get("objective", "mean") == "mean":
        opts.pop("objective", None)
    if opts.get("starts", 1) == 1:
        opts.pop("starts", None)
    return "reduced" if set(opts) <= _REDUCED_OPTIONS else "nlp"


def design(problem: Problem, *, method: str | None = None, start=None, options: dict | None = None) -> Result:
    """Design a gain for ``problem``.

    Parameters
    ----------
    problem : Problem
    method : {"auto", "nlp", "reduced", "gradient"}, optional
        ``"nlp"``: the full-space CasADi/Ipopt NLP (:mod:`mecc_nlp.nlp`);
        ``"reduced"``: Newton's method on the gains with the Lyapunov matrices
        eliminated (:mod:`mecc_nlp.reduced`); ``"gradient"``: the paper's
        method (:mod:`mecc_nlp.gradient`). Default ``"auto"``: the reduced
        method for the plain expected-cost problem, the NLP when the options
        ask for constraints, another objective, multi-start or Ipopt settings
        (:func:`choose_method`). ``Result.method`` says which ran.
    start : array_like or Result, optional
        A start gain stabilizing every design point; default found automatically.
    options : dict, optional
        Options of the chosen method (see :func:`mecc_nlp.nlp.solve_nlp`,
        :func:`mecc_nlp.reduced.solve_reduced` and
        :func:`mecc_nlp.gradient.solve_gradient`).
    """
    method = "auto" if method is None else method
    if method == "auto":
        method = choose_method(options)
    if method == "nlp":
        from .nlp import solve_nlp

        return solve_nlp(problem, start=start, options=options)
    if method == "gradient":
        from .gradient import solve_gradient

        return solve_gradient(problem, start=start, options=options)
    if method == "reduced":
        from .reduced import solve_reduced

        return solve_reduced(problem, start=start, options=options)
    raise OptionError(f"unknown method {method!r}; choose one of: {', '.join(METHODS)}")
