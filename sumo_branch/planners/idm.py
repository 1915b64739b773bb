"""An honest non-MPC baseline: IDM car following with a yield rule at the conflict.

Not an optimiser — it returns a :class:`Plan` with no branches. The AV follows the
Intelligent Driver Model (Treiber et al. 2000) towards its cruise speed, with a virtual
leader standing in for what it must respect — each conflict kind's yield rule
(:meth:`~sumo_branch.kinds.base.ConflictKind.idm_acceleration`):

- traffic light: a standing obstacle at the stop line while the light is red (the
  light is only seen from ``s_br`` on);
- merge: the HV, projected onto the shared lane, whenever the AV cannot reach the merge
  point ``gap_time_s`` earlier than the HV (a decision kept once the AV yields);
- intersection: a standing obstacle at the zone's start while the HV may still enter
  the zone first (it has not cleared it, is not waiting before it, and the AV cannot
  clear the zone ``gap_time_s`` before the HV arrives).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

from ..scenario import Scenario
from .base import Observation, Plan, VehicleState


@dataclass(frozen=True)
class IdmParams:
    """IDM parameters.

    Attributes:
        time_headway_s: desired time headway ``T`` [s].
        standstill_m: minimum bumper gap ``s0`` [m].
        delta: acceleration exponent.
        gap_time_s: time margin to go first at the conflict [s].
    """

    time_headway_s: float = 1.2
    standstill_m: float = 3.0
    delta: float = 4.0
    gap_time_s: float = 2.0


class IdmPlanner:
    """IDM with a yield rule (see module docstring)."""

    name = "idm"

    def __init__(self, scenario: Scenario, params: IdmParams | None = None) -> None:
        self.scenario = scenario
        self.params = params or IdmParams()
        ego = scenario.settings.ego
        self.v0 = ego.v_ref_mps
        self.a_max = ego.accel_max_mps2
        self.b_comf = ego.comfort_brake_mps2
        self.b_max = ego.brake_max_mps2
        self.length = ego.length_m
        self._yielding = False
        # with several HVs: whether it yields to each (the one-HV rule per HV)
        self._yielding_to: dict[str, bool] = {}

    def idm(self, v: float, gap_m: float = math.inf, v_lead: float = 0.0) -> float:
        """IDM acceleration [m/s^2] for a bumper gap and leader speed (free road if inf)."""
        p = self.params
        free = 1.0 - (v / self.v0) ** p.delta
        if math.isinf(gap_m):
            return self.a_max * free
        desired = p.standstill_m + max(
            0.0,
            v * p.time_headway_s + v * (v - v_lead) / (2.0 * math.sqrt(self.a_max * self.b_comf)),
        )
        return self.a_max * (free - (desired / max(gap_m, 0.1)) ** 2)

    def plan(self, observation: Observation) -> Plan:
        """One cycle."""
        start = time.perf_counter()
        ego = observation.ego
        kind = self.scenario.conflict_kind
        if len(observation.humans) <= 1:
            u, self._yielding = kind.idm_acceleration(self, observation, self._yielding)
        else:  # each HV's rule in its own conflict frame, the most cautious one applies
            u = math.inf
            for human, seen in zip(self.scenario.humans, observation.humans, strict=True):
                view = replace(
                    observation,
                    ego=VehicleState(seen.ego_xi_m, ego.v_mps),
                    human=seen.state,
                    human_branched=seen.branched,
                    t_branch_s=seen.t_branch_s,
                    branch=seen.branch,
                )
                yielding = self._yielding_to.get(human.vehicle_id, False)
                u_i, yielding = kind.idm_acceleration(self, view, yielding, human)
                self._yielding_to[human.vehicle_id] = yielding
                u = min(u, u_i)
            self._yielding = any(self._yielding_to.values())
        u = max(-self.b_max, min(self.a_max, u))
        return Plan(
            u0_mps2=u,
            status="ok",
            solve_ms=(time.perf_counter() - start) * 1e3,
            info={"yielding": self._yielding, "v_mps": ego.v_mps},
        )

    def stop_at(self, v: float, xi: float, xi_stop: float) -> float:
        """IDM acceleration [m/s^2] to stop with the front at ``xi_stop`` [m]."""
        return self.idm(v, xi_stop - xi)

    @staticmethod
    def time_to(distance_m: float, v_mps: float) -> float:
        """Time to cover a distance at the current speed [s] (inf when standing)."""
        return _time_to(distance_m, v_mps)

    def time_to_clear(self, distance_m: float, v_mps: float) -> float:
        """The AV's time to cover a distance [s]: at its current speed, or from a
        standstill (below 0.1 m/s) at its largest acceleration, so that a stopped AV
        can still find that it has the time to go."""
        if v_mps > 0.1 or distance_m <= 0.0:
            return _time_to(distance_m, v_mps)
        return math.sqrt(2.0 * distance_m / self.a_max)


def _time_to(distance_m: float, v_mps: float) -> float:
    """Time to cover a distance at the current speed [s] (inf when standing)."""
    if distance_m <= 0.0:
        return 0.0
    return distance_m / v_mps if v_mps > 0.1 else math.inf
