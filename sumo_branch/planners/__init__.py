"""Planners: each turns an :class:`Observation` into a :class:`Plan`."""

from __future__ import annotations

from .base import (
    BranchPlan,
    Observation,
    Plan,
    Planner,
    Trajectory,
    VehicleState,
)
from .registry import make_planner, planner_names, register_planner

__all__ = [
    "BranchPlan",
    "Observation",
    "Plan",
    "Planner",
    "Trajectory",
    "VehicleState",
    "make_planner",
    "planner_names",
    "register_planner",
]
