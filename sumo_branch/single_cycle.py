"""One planning cycle at time ``T`` of a scenario: simulate to ``T``, plan once.

Used by ``sumo-branch plan`` and by the figures of single planning cycles.
"""

from __future__ import annotations

from dataclasses import dataclass

from .cosim import run_episode
from .planners.base import Observation, Plan, Planner
from .scenario import Scenario


@dataclass(frozen=True)
class PlanningCycle:
    """A planning cycle and what the planner saw.

    Attributes:
        observation: the observation at the cycle.
        plan: the planner's result.
    """

    observation: Observation
    plan: Plan


def plan_at(
    scenario: Scenario, planner: Planner, at_s: float, seed: int | None = None
) -> PlanningCycle:
    """Simulate the scenario in closed loop up to ``at_s`` and return that cycle's plan.

    Args:
        scenario: the scenario.
        planner: the planner (it also drives the AV up to ``at_s``).
        at_s: time of the cycle [s]; rounded down to the planning grid.
        seed: episode seed (default: the scenario's).

    Raises:
        ValueError: ``at_s`` is negative or past the episode.
    """
    settings = scenario.settings
    if not 0.0 <= at_s < settings.duration_s:
        raise ValueError(f"--at {at_s:g} s is outside the episode [0, {settings.duration_s:g}) s")
    period = settings.planner.period_s
    cycle_t = period * int(at_s / period + 1e-9)
    cycles: list[PlanningCycle] = []

    def keep(observation: Observation, plan: Plan) -> None:
        if abs(observation.t_s - cycle_t) < 1e-6:
            cycles.append(PlanningCycle(observation, plan))

    run_episode(scenario, planner, seed=seed, stop_at_s=cycle_t + settings.step_s, on_plan=keep)
    if not cycles:
        raise ValueError(f"the episode ended before {cycle_t:g} s (the AV left the network)")
    return cycles[-1]
