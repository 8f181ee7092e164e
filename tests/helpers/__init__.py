"""Test helpers shared by the planner tests: an independent optimal oracle and plan checks."""

from .joint_astar import joint_astar, plan_violations, true_soc

__all__ = ["joint_astar", "plan_violations", "true_soc"]
