"""mecc_nlp: minimum (discrete) expected cost control by one CasADi/Ipopt NLP.

Design one constant gain C (u = -C y, with structural zeros for partial state
feedback) for a family of linear plants over a set of design points, by
minimising the weighted mean of the LQ costs Tr(S_i X0).
"""

from .analysis import PostCheck, Spec, postcheck
from .driver import choose_method, design, method_names, methods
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
from .method import Method, Outcome, StartPoint, register, unregister
from .points import Envelope, PointSet, uniform_grid
from .problem import Affine, Plant, Problem, nearest_psd
from .result import Result, Termination, Verdict
from .spec import Checks, Constraints, DesignSpec, Objective

__version__ = "0.1.0"

__all__ = [
    "Affine",
    "Checks",
    "Constraints",
    "DesignSpec",
    "Method",
    "Objective",
    "Outcome",
    "StartPoint",
    "Termination",
    "Verdict",
    "method_names",
    "methods",
    "register",
    "unregister",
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
