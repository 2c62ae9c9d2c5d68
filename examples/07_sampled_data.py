"""A sampled-data (digital) autopilot.

A digital controller holds u constant between samples. ``rpv_lateral.problem(dt=...)``
samples the RPV with a zero-order hold every dt seconds (the weights per sample,
Q dt and R dt) and the design minimises the discrete-time expected cost (Stein equations;
stability inside the unit circle). As dt shrinks the cost tends to the continuous design's.
Any problem can be sampled the same way: ``problem.derive(dt=...)`` takes the sampled plant's
matrices, ``mecc_nlp.forms.discrete.discretize(problem, dt)`` samples a continuous one.
"""

import os
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from mecc_nlp import MeccWarning, design
from mecc_nlp.forms.discrete import discretize
from mecc_nlp.scenarios import rpv_lateral

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go
warnings.simplefilter("ignore", MeccWarning)  # Q as printed (indefinite by rounding): warned once, quiet here

N = 4 if FAST else 9
steps = [0.2, 0.05] if FAST else [0.4, 0.2, 0.1, 0.05, 0.02, 0.01]
continuous = design(rpv_lateral.problem(points=N))
print(f"continuous time, N = {N}: J = {continuous.cost:.1f}")
costs = []
for dt in steps:
    res = design(rpv_lateral.problem(points=N, dt=dt))
    costs.append(res.cost)
    zmax = max(np.abs(ev).max() for ev in res.eigenvalues)  # z-plane eigenvalues
    print(
        f"dt = {dt:5.2f} s: J = {res.cost:9.1f} ({res.status}), largest |z| {zmax:.4f}, post-check ok "
        f"{res.postcheck.meets_spec}"
    )

# the same problem sampled by hand: discretize() is what problem(dt=...) does
same = design(discretize(rpv_lateral.problem(points=N), steps[-1]))
assert np.isclose(same.cost, costs[-1], rtol=1e-8)

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.semilogx(steps, costs, "o-", label="sampled (zero-order hold)")
ax.axhline(continuous.cost, color="k", ls="--", lw=0.8, label="continuous time")
ax.set_xlabel("sample time dt (s)")
ax.set_ylabel(f"expected cost J (N = {N})")
ax.legend()
fig.tight_layout()
fig.savefig(OUT / "sampled_cost_vs_dt.png", dpi=100)
