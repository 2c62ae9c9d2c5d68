"""Studies built from designs: the LQR baseline, refinement, sweeps, convergence."""
