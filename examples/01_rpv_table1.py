"""The paper's Table 1: the RPV's full-state designs for several N.

The RPV lateral autopilot (`mecc_nlp.scenarios.rpv_lateral`) is designed on the paper's
uniform N-point grids of the flight envelope (airspeed x altitude). The expected cost falls
as the grid fills the envelope; each design is post-checked on a dense grid of the whole
envelope. The paper's printed costs are beside ours: where ours are lower, the paper's
optimizer had not converged (docs/rpv.md).
"""

import os
import warnings
from pathlib import Path

import matplotlib.pyplot as plt

from mecc_nlp import MeccWarning, design
from mecc_nlp.scenarios import rpv_lateral

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go

# Q is used as printed in the paper (indefinite by rounding): the scenario warns once; quiet here
warnings.simplefilter("ignore", MeccWarning)

Ns = [4, 9] if FAST else [4, 9, 16, 25, 36, 49, 64, 81, 100]
rows = []
for N in Ns:
    res = design(rpv_lateral.problem(points=N))  # the paper's sqrt(N) x sqrt(N) grid
    paper_gain, paper_cost, _, _ = rpv_lateral.PAPER_TABLE1[N]
    rows.append((N, res, paper_cost))
    pc = res.postcheck  # the closed loop on a dense grid of the whole envelope
    print(
        f"N = {N:3d}: J = {res.cost:9.1f} (paper {paper_cost:6d}, {100 * (res.cost / paper_cost - 1):+5.2f} %)"
        f"  {res.status}; envelope grid: max Re(eig) {pc.max_real_eig:.4f}, meets spec {pc.meets_spec}"
    )

# the gains, in the states' units (u = -C x), beside the paper's
print()
print("  N  " + "".join(f"{s:>10s}" for s in rpv_lateral.STATES))
for N, res, _ in rows:
    print(f"{N:3d}  " + "".join(f"{g:10.5f}" for g in res.gain[0]))
    print("pap  " + "".join(f"{g:10.5f}" for g in rpv_lateral.PAPER_TABLE1[N][0]))

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot([r[0] for r in rows], [r[1].cost for r in rows], "o-", label="design cost (ours)")
ax.plot([r[0] for r in rows], [r[2] for r in rows], "s--", label="Table 1 (paper)")
ax.plot([r[0] for r in rows], [r[1].envelope_cost.value for r in rows], "^:", label="envelope cost (ours)")
ax.set_xlabel("N design points")
ax.set_ylabel("expected cost J")
ax.set_title("RPV, full-state feedback")
ax.legend()
fig.tight_layout()
fig.savefig(OUT / "table1_cost_vs_n.png", dpi=100)
