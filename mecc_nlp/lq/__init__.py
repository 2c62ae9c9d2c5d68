"""LQ building blocks: Lyapunov solves, the LQ cost and its derivatives (the scipy reference), scaling."""
