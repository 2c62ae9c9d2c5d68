"""The paper's Table 3: partial state feedback on the RPV.

Not every state of the RPV need be fed back: ``feedback="p,r"`` designs a gain on the roll
and yaw rates only (the other entries are structural zeros, exactly 0). Each structure of
the paper's Table 3 is designed at N = 25 and compared with the printed cost and with full
state feedback, which no sub-structure can beat at true optima.
"""

import os
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from mecc_nlp import MeccWarning, design
from mecc_nlp.scenarios import rpv_lateral

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go
warnings.simplefilter("ignore", MeccWarning)  # Q as printed (indefinite by rounding): warned once, quiet here

structures = list(rpv_lateral.PAPER_TABLE3)  # "p", "p,r", ..., "v,p,r,phi"
if FAST:
    structures = ["p,r", "v,p,r"]

full = design(rpv_lateral.problem(points=25))
print(f"full state: J = {full.cost:.1f} (paper {rpv_lateral.PAPER_TABLE1[25][1]})")
ours, paper = [], []
for fb in structures:
    res = design(rpv_lateral.problem(points=25, feedback=fb))
    printed_gain, printed_cost = rpv_lateral.PAPER_TABLE3[fb]
    ours.append(res.cost)
    paper.append(printed_cost)
    gain = ", ".join(f"{s}={g:.4g}" for s, g in zip(rpv_lateral.STATES, res.gain[0]) if g != 0)
    print(
        f"{fb:>10s}: J = {res.cost:8.1f} (paper {printed_cost:6d}) {res.status:8s} post-check ok: "
        f"{res.postcheck.meets_spec}; C: {gain}"
    )
    assert res.cost >= full.cost * (1 - 1e-9)  # a sub-structure never beats full state

x = np.arange(len(structures))
fig, ax = plt.subplots(figsize=(7, 3.5))
ax.bar(x - 0.2, ours, 0.4, label="ours")
ax.bar(x + 0.2, paper, 0.4, label="Table 3 (paper)")
ax.axhline(full.cost, color="k", lw=0.8, ls="--", label="full state (ours)")
ax.set_xticks(x, structures)
ax.set_xlabel("states fed back")
ax.set_ylabel("expected cost J (N = 25)")
ax.legend()
fig.tight_layout()
fig.savefig(OUT / "table3_costs.png", dpi=100)
