"""Your own plant family, from scratch.

A mass on a spring with a damper, whose stiffness k and damping c are only known to lie in
a range: x = (position, velocity), u = force, and only the position and the velocity are
measured. The plant is affine in the parameters w = (k - k0, c - c0), so
``Plant.affine(A0, (A1, A2), B)`` states it; the envelope is the box of (k, c); the design
points are a uniform grid of it. One constant gain u = -C y is designed for the whole
family, then post-checked on a dense grid of the envelope, and its expected cost is
recomputed independently with scipy.
"""

import os
from pathlib import Path

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from mecc_nlp import Envelope, Plant, PointSet, Problem, design, evaluate, uniform_grid
from mecc_nlp.report.plots import stability_maps

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go

# the plant: m x'' = -k x - c x' + u with m = 1, k in [1, 4] N/m, c in [0.05, 0.5] N s/m
k0, c0 = 2.5, 0.275  # the middle of the envelope: w = 0 there
A0 = np.array([[0.0, 1.0], [-k0, -c0]])
A1 = np.array([[0.0, 0.0], [-1.0, 0.0]])  # dA/dk
A2 = np.array([[0.0, 0.0], [0.0, -1.0]])  # dA/dc
B = np.array([[0.0], [1.0]])
plant = Plant.affine(A0, (A1, A2), B)  # H omitted: every state is measured

# the envelope in physical coordinates and its map to the plant's parameters
bounds = ((1.0, 4.0), (0.05, 0.5))
envelope = Envelope(
    names=("k", "c"),
    units=("N/m", "N s/m"),
    bounds=bounds,
    to_w=lambda coords: np.asarray(coords) - [k0, c0],
    monotone=True,  # to_w is monotone in each coordinate: the certificate may use the box's corners
)

# the design points: a 3 x 3 (fast: 2 x 2) uniform grid of the envelope, equal weights
coords = uniform_grid(bounds, 2 if FAST else 3)
points = PointSet(w=coords - [k0, c0], coords=coords, coord_names=("k", "c"), coord_units=("N/m", "N s/m"))

Q = np.diag([10.0, 1.0])  # position error weighs more than velocity
R = np.array([[1.0]])
X0 = np.eye(2)  # initial-state covariance: E[J] = mean over the points of Tr(S_i X0)
problem = Problem(plant, Q, R, X0, points, envelope=envelope, state_names=("x", "v"), input_names=("F",))

res = design(problem)
print(res)
print("gain u = -C x:", res.gain_table())
print("post-check:", res.postcheck.verdict())
print(f"envelope cost: {res.envelope_cost.value:.4f} (quadrature error {res.envelope_cost.error:.1e})")

# an independent check of the expected cost: one Lyapunov equation per design point (scipy)
C = res.gain
costs = []
for w in points.w:
    A = A0 + w[0] * A1 + w[1] * A2
    Acl = A - B @ C
    S = solve_continuous_lyapunov(Acl.T, -(Q + C.T @ R @ C))  # Acl' S + S Acl + Q + C'RC = 0
    costs.append(np.trace(S @ X0))
J_scipy = float(np.mean(costs))
print(f"J by the design: {res.cost:.10g}; by scipy: {J_scipy:.10g}")
assert abs(J_scipy - res.cost) <= 1e-8 * res.cost

# any other gain can be evaluated the same way, e.g. a hand-tuned PD gain
pd = evaluate(problem, np.array([[2.0, 1.0]]))
print(f"hand-tuned C = [2, 1]: J = {pd.cost:.4f} (the design: {res.cost:.4f})")

stability_maps([("designed gain", res)], OUT / "own_plant_stability_map.png")
