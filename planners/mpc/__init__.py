"""Conformal MPC: problem, OSQP and CasADi back ends, and the planner."""

from .planner import ConformalMPC, make_solver
from .problem import BACKENDS, MPCConfig, MPCResult, StepData

__all__ = ["BACKENDS", "ConformalMPC", "MPCConfig", "MPCResult", "StepData", "make_solver"]
