"""Shared test helpers."""

from __future__ import annotations

from dataclasses import dataclass, field

from sumo_branch.planners.base import Observation, Plan


@dataclass
class ScriptedPlanner:
    """A planner that applies ``accel(t)`` regardless of the world (to test the loop)."""

    accel: object
    name: str = "scripted"
    seen: list[Observation] = field(default_factory=list)

    def plan(self, observation: Observation) -> Plan:
        self.seen.append(observation)
        return Plan(u0_mps2=float(self.accel(observation.t_s)))  # type: ignore[operator]
