"""One planner per stretch of the AV's route: crossings far apart are planned apart.

A scenario whose HVs come from SUMO's traffic (``from_traffic`` places) may hold many
places at junctions all along the AV's route (``traffic_flows``: twelve places at three
junctions). A place only takes vehicles while the AV is within its ``ego_within_m``
before the place's zone and until the AV has passed it (:mod:`sumo_branch.traffic_places`);
outside that *window* along the AV's route the place is empty. Places whose windows
overlap form a *cluster*; :class:`ClusteredPlanner` builds the scenario's planner (the
named one, with its inference and safety layer) for each cluster alone, and each cycle
hands the observation of the cluster the AV is in (else the next one ahead, else the
last) to that cluster's planner. So the joint NLP holds the HVs that can be there
together, not every place of the route, and a cycle's time depends on the traffic at one
junction, not on the route's length.

The cluster's planner works in the frame of its first conflict; the observation is
moved into it and the plan's AV trajectories moved back.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

from .base import Observation, Plan, VehicleState

if TYPE_CHECKING:
    from collections.abc import Callable

    from ..scenario import HumanVehicle, Scenario
    from .base import Planner

__all__ = ["ClusteredPlanner", "clusters"]


def clusters(scenario: Scenario) -> list[list[int]]:
    """The scenario's HVs grouped by overlapping windows along the AV's route, in route
    order (an HV not from the traffic is always there: its window is the whole route).

    Returns:
        Lists of HV indices.
    """
    windows = sorted((_window(scenario, human), human.index) for human in scenario.humans)
    groups: list[list[int]] = []
    end = float("-inf")
    for (start, stop), index in windows:
        if not groups or start > end:
            groups.append([index])
            end = stop
        else:
            groups[-1].append(index)
            end = max(end, stop)
    return [sorted(g) for g in groups]


def _window(scenario: Scenario, human: HumanVehicle) -> tuple[float, float]:
    """Where along the AV's route [m] the HV can be in the AV's tree."""
    source = human.settings.from_traffic
    if source is None:
        return float("-inf"), float("inf")
    conflict = human.ego_conflict
    length = scenario.settings.ego.length_m
    return (
        conflict.s_conflict_m - source.ego_within_m,
        conflict.s_conflict_m + conflict.zone_length_m + length,
    )


def _sub_scenario(scenario: Scenario, members: list[int]) -> Scenario:
    """The scenario with only ``members``' HVs (renumbered), in its first's frame."""

    def keep(of: Scenario) -> tuple[HumanVehicle, ...]:
        return tuple(replace(of.humans[i], index=k) for k, i in enumerate(members))

    humans = keep(scenario)
    world = (
        None
        if scenario.world is None
        else replace(
            scenario.world, humans=keep(scenario.world), ego_conflict=humans[0].ego_conflict
        )
    )
    return replace(scenario, humans=humans, ego_conflict=humans[0].ego_conflict, world=world)


class ClusteredPlanner:
    """The planner of the cluster the AV is in (see the module docstring).

    Args:
        scenario: the whole scenario.
        make: builds the planner of one (sub-)scenario (the registry's, with its layers).
    """

    def __init__(self, scenario: Scenario, make: Callable[[Scenario], Planner]) -> None:
        self.scenario = scenario
        self.groups = clusters(scenario)
        self.subs = [_sub_scenario(scenario, g) for g in self.groups]
        self.planners = [make(sub) for sub in self.subs]
        self.name = self.planners[0].name
        # the AV's route position where each cluster's window ends [m]
        self._ends = [max(_window(scenario, scenario.humans[i])[1] for i in g) for g in self.groups]
        self.active = 0

    @property
    def deadline_ms(self) -> float:
        """The clusters' planners' deadline [ms] (one for all)."""
        return float(getattr(self.planners[0], "deadline_ms", float("inf")))

    @deadline_ms.setter
    def deadline_ms(self, value: float) -> None:
        for planner in self.planners:
            planner.deadline_ms = value  # type: ignore[attr-defined]

    def plan(self, observation: Observation) -> Plan:
        """Plan with the cluster the AV is in, or the next one ahead."""
        s_a = observation.ego.xi_m + self.scenario.ego_conflict.s_conflict_m
        while self.active < len(self.groups) - 1 and s_a > self._ends[self.active]:
            self.active += 1
        members = self.groups[self.active]
        sub = self.subs[self.active]
        shift = self.scenario.ego_conflict.s_conflict_m - sub.ego_conflict.s_conflict_m
        humans = tuple(observation.humans[i] for i in members)
        first = humans[0]
        inner = replace(
            observation,
            ego=VehicleState(observation.ego.xi_m + shift, observation.ego.v_mps),
            humans=humans,
            human=first.state,
            human_branched=first.branched,
            t_branch_s=first.t_branch_s,
            branch=first.branch,
            oracle_branch=first.oracle_branch,
        )
        plan = self.planners[self.active].plan(inner)
        # the AV's paths in the whole scenario's frame; ``hv`` (the one-HV drawing's
        # path, along the scenario's first HV's route) only for the first HV itself
        first_hv = members[0] == 0
        branches = tuple(
            replace(
                b,
                av=replace(b.av, xi_m=b.av.xi_m - shift),
                hv=b.hv if first_hv else None,
            )
            for b in plan.branches
        )
        info: dict[str, Any] = {**plan.info, "cluster": self.active}
        return replace(plan, branches=branches, info=info)
