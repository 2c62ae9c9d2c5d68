"""A dynamic compensator for the RPV with roll and yaw rate feedback.

With only p and r measured, a static gain is costly (Table 3). A first-order compensator
``xc' = Ac xc + Bc y, u = -(Dc y + Cc xc)`` fed by the same two outputs recovers most of
the gap to full state feedback. ``design_compensator(problem, order)`` designs it as a
static gain of the plant augmented with the compensator's state; the cost is the plant's,
so it compares directly with the static designs.
"""

import os
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from mecc_nlp import MeccWarning, design
from mecc_nlp.forms.compensator import compensator_of, design_compensator
from mecc_nlp.scenarios import rpv_lateral

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go
warnings.simplefilter("ignore", MeccWarning)  # Q as printed (indefinite by rounding): warned once, quiet here

N = 9 if FAST else 25
static_pr = design(rpv_lateral.problem(points=N, feedback="p,r"))
full = design(rpv_lateral.problem(points=N))
comp_res = design_compensator(rpv_lateral.problem(points=N, feedback="p,r"), 1)
comp = compensator_of(comp_res.problem, comp_res.gain)

print(f"N = {N}")
print(f"static gain on p, r:          J = {static_pr.cost:9.1f} ({static_pr.status})")
print(f"first-order compensator, p, r: J = {comp_res.cost:9.1f} ({comp_res.status}, {comp_res.method})")
print(f"static full-state feedback:   J = {full.cost:9.1f} ({full.status})")
print("post-check of the compensator's loop:", comp_res.postcheck.verdict())
with np.printoptions(precision=4, suppress=True):
    print("Ac =", comp.Ac, " Bc =", comp.Bc, " Cc =", comp.Cc, " Dc =", comp.Dc, sep="\n")
print("(the realisation is not unique: xc -> T xc changes Ac, Bc, Cc, not the loop)")

fig, ax = plt.subplots(figsize=(6, 3.2))
labels = ["static p, r", "compensator p, r", "static full state"]
costs = [static_pr.cost, comp_res.cost, full.cost]
ax.barh(labels, costs, color=["tab:gray", "tab:blue", "tab:green"])
for i, c in enumerate(costs):
    ax.text(c, i, f" {c:,.0f}", va="center")
ax.set_xlim(0, max(costs) * 1.2)
ax.set_xlabel(f"expected cost J (N = {N})")
fig.tight_layout()
fig.savefig(OUT / "compensator_costs.png", dpi=100)
