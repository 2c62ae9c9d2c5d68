"""A model family from python-control.

Three python-control state-space models of a DC motor's position loop, for a light, a
nominal and a heavy load (the inertia changes), go straight into one problem with
``Problem.from_control``: one design point per model, weighted by how often each load
occurs. The designed gain's closed loops come back as python-control models
(``Result.closed_loops``) for the usual analysis: poles, step and initial responses.
Needs the ``control`` extra (``pip install 'mecc-nlp[control]'``).
"""

import os
from pathlib import Path

import control
import matplotlib.pyplot as plt
import numpy as np

from mecc_nlp import Problem, design

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size (this example is small anyway)
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go


def motor(inertia: float) -> control.StateSpace:
    """theta'' = (-b theta' + kt u) / inertia, states (angle, rate), both measured."""
    b, kt = 0.1, 1.0  # friction (N m s) and torque constant (N m / V)
    A = [[0.0, 1.0], [0.0, -b / inertia]]
    B = [[0.0], [kt / inertia]]
    return control.ss(A, B, np.eye(2), 0, states=["theta", "omega"], inputs=["volts"], outputs=["theta", "omega"])


inertias = [0.5, 1.0, 2.0]  # kg m^2: light, nominal, heavy load
models = [motor(J) for J in inertias]
Q = np.diag([1.0, 0.1])
R = np.array([[0.1]])
problem = Problem.from_control(models, Q, R, weights=[0.25, 0.5, 0.25])

res = design(problem)
print(res)
print("gain u = -C y:", {y: round(g, 4) for y, g in res.gain_table()["volts"].items()})
print("cost per model:", np.round(res.per_point_cost, 4))

# the closed loops, as python-control models: one per design point (u = v - C y, outputs y and u)
loops = res.closed_loops()
for J, loop in zip(inertias, loops):
    print(f"inertia {J}: closed-loop poles {np.round(control.poles(loop), 3)}")

t = np.linspace(0, 6 if FAST else 10, 200 if FAST else 500)
fig, ax = plt.subplots(figsize=(6, 3.5))
for J, loop in zip(inertias, loops):
    resp = control.initial_response(loop, T=t, X0=[1.0, 0.0])  # start 1 rad off
    ax.plot(resp.time, resp.outputs[0], label=f"inertia {J} kg m$^2$")
ax.set_xlabel("t (s)")
ax.set_ylabel("angle theta (rad)")
ax.set_title("one gain, three loads: initial-condition responses")
ax.legend()
fig.tight_layout()
fig.savefig(OUT / "python_control_responses.png", dpi=100)
