"""A safety layer behind any planner, for a world that differs from the belief.

The planners keep their constraints against the HVs *as predicted*; when the world's
drivers differ (``[world]``: a follower that keeps a shorter distance, a slower reaction,
SUMO's own drivers), a plan can be infeasible or unsafe although the prediction said
otherwise. :class:`SafetyLayer` checks, every cycle, two rules on the lane the AV and
the HVs share after a merge (conflict kinds with ``shares_lane_after``), with the
observed states and the belief's limits only:

- **Front invariant** (an HV ahead of the AV on the shared lane, or on it while the AV
  still approaches): after this period's input the AV can still stop at least
  ``MIN_GAP_M`` behind where the HV would stop braking at the hardest the belief allows
  (its ``brake_limit_mps2``), braking itself at ``brake_max_mps2``. A plan that breaks it
  is overridden by braking at ``brake_max_mps2``.
- **Rear rule** (an HV behind the AV on the shared lane): braking is the wrong way out
  when a follower is closer than the planner's model allows — it is what makes a
  tailgater hit the AV. When the planner has no plan (its fallback), the AV instead
  drives on: it tracks ``v_ref`` with its comfort limits, still bounded by the front
  invariant; a planner's own plan is never changed by this rule. A tailgater the AV
  cannot escape this way (one that would hit it at any speed the AV may drive) is not
  escaped: the episode's records show it.

Every override is counted (the plan's ``info["safety"]``, the episode's
``safety_overrides``). Kinds without a shared lane (the crossing, the light) pass through
unchanged; their safety rests on the planners' own constraints.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

from .base import Observation, Plan, Planner, PlannerWrapper, observed_humans

if TYPE_CHECKING:
    from ..scenario import Scenario

__all__ = ["MIN_GAP_M", "SafetyLayer", "stops_behind"]

#: Bumper gap the front invariant keeps at a standstill [m].
MIN_GAP_M = 0.5


def stops_behind(
    xi_a_m: float,
    v_a_mps: float,
    u_a_mps2: float,
    period_s: float,
    brake_a_mps2: float,
    xi_h_m: float,
    v_h_mps: float,
    brake_h_mps2: float,
    length_h_m: float,
    min_gap_m: float = MIN_GAP_M,
) -> bool:
    """The front invariant: the AV, holding ``u_a`` for ``period_s`` then braking at
    ``brake_a``, stops ``min_gap_m`` behind the HV's rear, the HV braking at
    ``brake_h`` from now.

    Args:
        xi_a_m: AV front position in the shared coordinate [m].
        v_a_mps: AV speed [m/s].
        u_a_mps2: AV acceleration held over the period [m/s^2].
        period_s: how long it is held [s].
        brake_a_mps2: the AV's hardest braking (positive) [m/s^2].
        xi_h_m: HV front position [m].
        v_h_mps: HV speed [m/s].
        brake_h_mps2: the HV's hardest braking the belief allows (positive) [m/s^2].
        length_h_m: HV length [m].
        min_gap_m: gap kept at the standstill [m].
    """
    if u_a_mps2 < 0.0 and v_a_mps + u_a_mps2 * period_s < 0.0:
        t_move = v_a_mps / -u_a_mps2  # it stops within the period
    else:
        t_move = period_s
    v1 = max(0.0, v_a_mps + u_a_mps2 * t_move)
    x1 = xi_a_m + 0.5 * (v_a_mps + v1) * t_move
    stop_a = x1 + v1 * v1 / (2.0 * brake_a_mps2)
    stop_h = xi_h_m + v_h_mps * v_h_mps / (2.0 * brake_h_mps2)
    return stop_a + min_gap_m <= stop_h - length_h_m


class SafetyLayer(PlannerWrapper):
    """Any planner, with the front invariant and the rear rule applied to its input.

    Args:
        inner: the planner.
        scenario: its scenario (the belief: limits, lengths, the conflicts).
    """

    OWN = PlannerWrapper.OWN | {
        "scenario",
        "active",
        "period_s",
        "brake_max",
        "comfort_brake",
        "accel_max",
        "v_ref",
        "overrides",
    }

    def __init__(self, inner: Planner, scenario: Scenario) -> None:
        super().__init__(inner)
        self.scenario = scenario
        self.active = bool(scenario.humans) and scenario.conflict_kind.shares_lane_after
        ego = scenario.settings.ego
        self.period_s = scenario.settings.planner.period_s
        self.brake_max = ego.brake_max_mps2
        self.comfort_brake = ego.comfort_brake_mps2
        self.accel_max = ego.accel_max_mps2
        self.v_ref = ego.v_ref_mps
        self.overrides = 0

    def plan(self, observation: Observation) -> Plan:
        """The inner planner's plan, its first input overridden where a rule says so."""
        plan = self.inner.plan(observation)
        if not self.active:
            return plan
        u0 = float(plan.u0_mps2)
        leaders, followers = self._neighbours(observation)
        rule = None
        u = u0
        if plan.fallback and followers:
            u = self._drive_on(observation)
            rule = "rear: drive on instead of braking with a follower behind"
        if not self._front_holds(observation, leaders, u):
            if rule is not None and self._front_holds(observation, leaders, u0):
                u, rule = u0, None  # driving on would break the front invariant
            elif not self._front_holds(observation, leaders, u0):
                u, rule = -self.brake_max, "front: cannot stop behind the HV ahead"
        if rule is None or u == u0:
            return plan
        self.overrides += 1
        info = {**plan.info, "safety": {"rule": rule, "u_planned_mps2": u0, "u_mps2": u}}
        return replace(plan, u0_mps2=u, info=info)

    def _drive_on(self, observation: Observation) -> float:
        """Track ``v_ref`` within the comfort limits (velocity tracking, gain 1/s)."""
        v = observation.ego.v_mps
        return max(-self.comfort_brake, min(self.accel_max, self.v_ref - v))

    def _neighbours(
        self, observation: Observation
    ) -> tuple[list[tuple[float, float, float, float]], list[int]]:
        """HVs on the shared lane ahead of the AV ``(xi_a, xi_h, v_h, length, brake)``
        in each pair's frame, and the indices of those behind it."""
        leaders: list[tuple[float, float, float, float]] = []
        followers: list[int] = []
        for i, (human, seen) in enumerate(
            # an observation without HVs (none left, none seen) has no neighbours
            zip(self.scenario.humans, observed_humans(observation), strict=False)
        ):
            if seen.state is None:
                continue
            xi_h, xi_a = seen.state.xi_m, seen.ego_xi_m
            if xi_h >= 0.0 and xi_h > xi_a:
                driver = human.settings.driver
                leaders.append(
                    (xi_a, xi_h, seen.state.v_mps, human.settings.length_m, driver.brake_limit_mps2)
                )
            elif xi_a >= 0.0 and xi_a > xi_h:
                followers.append(i)
        return leaders, followers  # type: ignore[return-value]

    def _front_holds(self, observation: Observation, leaders: list[Any], u: float) -> bool:
        v_a = observation.ego.v_mps
        return all(
            stops_behind(xi_a, v_a, u, self.period_s, self.brake_max, xi_h, v_h, brake_h, length)
            for xi_a, xi_h, v_h, length, brake_h in leaders
        )
