"""mecc_nlp: minimum (discrete) expected cost control by reduced-space Newton, a CasADi/Ipopt NLP or BFGS.

Design one constant gain C (u = -C y, with structural zeros for partial state
feedback) for a family of linear plants over a set of design points, by
minimising the weighted mean of the LQ costs Tr(S_i X0): ``design(problem)``.
``evaluate(problem, gain)`` gives the expected cost of any given gain (a
:class:`CostEvaluation`).
"""

from mecc_nlp.analysis.certificate import Certificate, certify
from mecc_nlp.analysis.postcheck import PostCheck, Spec, envelope_margins, postcheck
from mecc_nlp.driver import available_methods, choose_method, design, method_names
from mecc_nlp.errors import (
    DimensionError,
    MeccError,
    MeccWarning,
    OptionError,
    ProblemError,
    ResourceError,
    ScenarioError,
    StartError,
)
from mecc_nlp.lq.cost import CostEvaluation
from mecc_nlp.lq.cost import evaluate_gain as evaluate
from mecc_nlp.methods.base import Method, Outcome, StartPoint, register, unregister
from mecc_nlp.model.gains import GainMap
from mecc_nlp.model.plant import Affine, Plant, nearest_psd
from mecc_nlp.model.points import Envelope, PointSet, uniform_grid
from mecc_nlp.model.problem import Problem
from mecc_nlp.result import Result, Termination, Verdict
from mecc_nlp.spec import Checks, Constraints, DesignSpec, Objective

__version__ = "0.1.0"

__all__ = [
    "Affine",
    "Certificate",
    "Checks",
    "CostEvaluation",
    "Constraints",
    "DesignSpec",
    "Method",
    "Objective",
    "Outcome",
    "StartPoint",
    "Termination",
    "Verdict",
    "method_names",
    "available_methods",
    "register",
    "unregister",
    "DimensionError",
    "Envelope",
    "GainMap",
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
    "certify",
    "choose_method",
    "design",
    "envelope_margins",
    "evaluate",
    "nearest_psd",
    "postcheck",
    "uniform_grid",
]
