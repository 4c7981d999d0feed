"""The names of the solvers that label a state, the one place they are spelled."""

NMPC, LMPC, NONE = "nmpc", "lmpc", "none"
"""The nonlinear MPC, its linear fallback, and none (no solver could label the state)."""
LABEL_SOLVERS = (NMPC, LMPC, NONE)
