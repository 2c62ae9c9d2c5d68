"""Robustness: stability margins over the envelope, a certificate, and a sensitivity bound.

The expected-cost design says nothing directly about margins. This example takes the RPV
with roll and yaw rate feedback (``feedback="p,r"``, a Table 3 structure) and

1. post-checks its design on a dense envelope grid against classical margin requirements
   at the plant input (6 dB gain, 45 deg phase: the command line's
   ``--check-margins 6dB,45deg``) and draws the margins over the envelope;
2. proves the closed loop stable on the whole continuous envelope, not only on the grid
   (``mecc_nlp.certify``);
3. designs again with a bound on the peak input sensitivity at every design point
   (``Constraints(max_sensitivity=...)``, ``--max-sensitivity``), which guarantees disk
   margins at the input, and shows what that costs and what it buys.
"""

import os
import warnings
from pathlib import Path

from mecc_nlp import Checks, Constraints, DesignSpec, MeccWarning, Spec, certify, design
from mecc_nlp.report.plots import margin_maps
from mecc_nlp.scenarios import rpv_lateral

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go
warnings.simplefilter("ignore", MeccWarning)  # Q as printed (indefinite by rounding): warned once, quiet here

N = 9 if FAST else 25
grid = 21 if FAST else 101  # post-check grid points per envelope coordinate
problem = rpv_lateral.problem(points=N, feedback="p,r")
margins = Spec(gain_margin_db=6.0, phase_margin_deg=45.0)  # what the post-check requires
checks = Checks(grid=grid, spec=margins)


def report(title, res):
    print(f"{title}: J = {res.cost:.1f}, status {res.status}")
    print("  " + res.postcheck.verdict())
    for line in res.postcheck.margins.report_lines(margins):  # the worst of each margin over the grid, and where
        print("  " + line)


# 1. the expected-cost design and its margins over the envelope
res = design(problem, DesignSpec(checks=checks))
report(f"p, r feedback, N = {N}", res)
margin_maps(res, OUT / "robustness_margin_map.png", title=f"RPV, p and r fed back, N = {N}")

# 2. a certificate on the continuous envelope (the RPV is affine in w, its envelope map monotone)
print(certify(res).describe())

# 3. the same structure with ||S_u||_inf <= gamma at every design point
gamma = 1.3
robust = design(problem, DesignSpec(constraints=Constraints(max_sensitivity=gamma), checks=checks))
print()
report(f"with the input sensitivity bound {gamma}", robust)
print(f"the bound costs {100 * (robust.cost / res.cost - 1):.2f} % in J")
margin_maps(robust, OUT / "robustness_margin_map_bounded.png", title=f"the same with ||S_u|| <= {gamma}")
