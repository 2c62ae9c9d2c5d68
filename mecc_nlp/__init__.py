"""mecc_nlp: minimum (discrete) expected cost control by one CasADi/Ipopt NLP.

Design one constant gain C (u = -C y, with structural zeros for partial state
feedback) for a family of linear plants over a set of design points, by
minimising the weighted mean of the LQ costs Tr(S_i X0).
"""

from .analysis import Envelope, PostCheck, Spec, postcheck
from .errors import DimensionError, MeccError, MeccWarning, OptionError, ProblemError, ScenarioError, StartError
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
    "Result",
    "ScenarioError",
    "Spec",
    "StartError",
    "design",
    "nearest_psd",
    "postcheck",
    "uniform_grid",
]


def design(problem: Problem, *, method: str | None = None, start=None, options: dict | None = None) -> Result:
    """Design a gain for ``problem`` by the NLP (default) or the paper's gradient method.

    Parameters
    ----------
    problem : Problem
    method : {"nlp", "gradient"}, optional
        Default ``"nlp"``.
    start : array_like or Result, optional
        A start gain stabilizing every design point; default found automatically.
    options : dict, optional
        Options of the chosen method (see :func:`mecc_nlp.nlp.solve_nlp` and
        :func:`mecc_nlp.gradient.solve_gradient`).
    """
    method = "nlp" if method is None else method
    if method == "nlp":
        from .nlp import solve_nlp

        return solve_nlp(problem, start=start, options=options)
    if method == "gradient":
        from .gradient import solve_gradient

        return solve_gradient(problem, start=start, options=options)
    raise OptionError(f"unknown method {method!r}; choose one of: nlp, gradient")
