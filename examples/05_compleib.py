"""A COMPleib problem: one H2 gain for three operating points of a wind-energy converter.

COMPleib (Leibfritz's library of control design problems; its data are bundled, with their
source note) poses H2 static output feedback problems ``x' = A x + B1 w + B u,
z = C1 x + D12 u, y = C x``. ``compleib.problem(model="WEC")`` takes its three
wind-energy-converter models WEC1-3 as the design points of one problem: the gain minimises
the mean squared H2 norm over the three. COMPleib writes ``u = +K y``; mecc_nlp ``u = -C y``.
"""

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from mecc_nlp import design
from mecc_nlp.forms.h2 import h2_norms_squared
from mecc_nlp.scenarios import compleib

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go

name = "AC15" if FAST else "WEC"  # AC15: one aircraft model, smaller
problem = compleib.problem(model=name)
print(
    f"COMPleib {name}: {problem.n_states} states, {problem.n_inputs} inputs, {problem.n_outputs} outputs, "
    f"{problem.n_points} model(s)"
)
res = design(problem)
print(res)
K = compleib.compleib_gain(res.gain)  # COMPleib's sign convention, u = +K y
print("COMPleib's K (u = +K y):")
print(np.array2string(K, precision=4, suppress_small=True))

# an independent check: the squared H2 norm of each closed loop by its Gramian (scipy)
norms = h2_norms_squared(problem, res.gain)
print("squared H2 norm per model:", np.round(norms, 4), f"mean {np.mean(norms):.6g} (design: {res.cost:.6g})")
assert np.isclose(np.mean(norms), res.cost, rtol=1e-8)

fig, ax = plt.subplots(figsize=(5, 4))
for i, ev in enumerate(res.eigenvalues):
    ax.plot(ev.real, ev.imag, "x", label=f"model {i + 1}")
ax.axvline(0, color="k", lw=0.8)
ax.set_xlabel("Re")
ax.set_ylabel("Im")
ax.set_title(f"COMPleib {name}: closed-loop eigenvalues")
ax.legend()
fig.tight_layout()
fig.savefig(OUT / "compleib_eigenvalues.png", dpi=100)
