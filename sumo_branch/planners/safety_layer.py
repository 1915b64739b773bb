"""A safety layer behind any planner, for a world that differs from the belief.

The planners keep their constraints against the HVs *as predicted*; when the world's
drivers differ (``[world]``: a follower that keeps a shorter distance, a slower reaction,
SUMO's own drivers), a plan can be infeasible or unsafe although the prediction said
otherwise. :class:`SafetyLayer` checks, every cycle, two rules on the lane the AV and
the HVs share after a merge (conflict kinds with ``shares_lane_after``), with the
observed states and the belief's limits only:

- **Front invariant** (an HV ahead of the AV on the shared lane, or on it while the AV
  still approaches): after this period's input the AV can still brake at
  ``brake_max_mps2`` and stay at least ``MIN_GAP_M`` behind the HV all the way to both
  standstills, the HV braking at the hardest the belief allows (its
  ``brake_limit_mps2``) from now. A plan that breaks it
  is overridden by braking at ``brake_max_mps2``.
- **Rear rule** (an HV behind the AV on the shared lane, both past the merge point; or
  behind the AV while the AV is *committed*: it cannot stop before the merge point at
  ``brake_max_mps2`` and the HV could not stop behind it if it braked): braking is the
  wrong way out when a follower is closer than the planner's model allows — it is what
  makes a tailgater hit the AV. When the planner has no plan (its fallback), the AV
  instead drives on: at ``accel_max_mps2`` while a follower within the planner's
  ``d_safe_m`` bumper gap (or beside it) closes in or is within half of it, else
  tracking the faster of ``v_ref`` and the followers' speeds within its comfort limits
  (a follower that keeps its distance is not run away from); always bounded by the
  front invariant.
  A planner's own plan is never changed by this rule. A tailgater the AV cannot escape
  this way (one that would hit it at any speed the AV may drive) is not escaped: the
  episode's records show it.

At a crossing (kinds with an HV and no shared lane) one rule, the crossing's rear rule:

- **Clear the zone once committed**: when the planner has no plan (its fallback) while
  the AV cannot stop before a conflict zone (its entry, margin included, at
  ``brake_max_mps2``) and has not cleared it, and that zone's HV has not entered its own,
  braking only stretches the AV's time in the zone towards the HV's arrival — the AV
  drives on at ``accel_max_mps2`` instead, unless an HV is inside a zone the AV has not
  cleared (then the fallback's braking stays).

- **Entry rule** (before both): an input that would commit the AV to the shared lane
  (after this period it could no longer stop before the merge point at
  ``brake_max_mps2``) while an HV will be *beside* it as its front reaches the merge
  point (the input held for the period, then its speed; the HV's front at its speed
  between the AV's rear and its own length ahead of the AV's front, ``MIN_GAP_M`` on
  both sides) is replaced by the braking that stops the AV before the merge point: no
  driver model makes that entry safe. Like the rear rule it acts on the planner's
  fallback only: a planner's own plan may merge ahead of an HV its prediction has
  braking for the AV (an HV at constant speed would be beside it), and is not changed.

Every override is counted (the plan's ``info["safety"]``, the episode's
``safety_overrides``). The light passes through unchanged; its safety rests on the
planners' own constraints.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from .base import Observation, Plan, Planner, PlannerWrapper, observed_humans

if TYPE_CHECKING:
    from ..scenario import Scenario

__all__ = ["MIN_GAP_M", "SafetyLayer", "stops_behind"]

#: Bumper gap the front invariant keeps at a standstill [m].
MIN_GAP_M = 0.5


def _time_to_reach(
    distance_m: float, v_mps: float, u_mps2: float, period_s: float, v_next_mps: float
) -> float:
    """When a vehicle covers ``distance_m`` holding ``u`` for ``period_s``, then its speed
    ``v_next`` [s] (``inf`` if it stops first)."""
    a = 0.5 * u_mps2
    if abs(a) < 1e-12:
        t = distance_m / v_mps if v_mps > 0.0 else math.inf
    else:
        disc = v_mps * v_mps + 4.0 * a * distance_m
        t = (-v_mps + math.sqrt(disc)) / (2.0 * a) if disc >= 0.0 else math.inf
    if 0.0 <= t <= period_s:
        return t
    covered = 0.5 * (v_mps + v_next_mps) * period_s
    if v_next_mps <= 0.0:
        return math.inf
    return period_s + (distance_m - covered) / v_next_mps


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
    ``brake_a``, stays ``min_gap_m`` behind the HV's rear all the way to both standstills,
    the HV braking at ``brake_h`` from now.

    The gap is smallest where the speeds meet or at a standstill; both motions are
    piecewise quadratic, so the gap is checked at every such instant (the ends of the
    phases and the moments the speeds are equal within one).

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
        min_gap_m: bumper gap to keep [m].
    """
    av = _phases(xi_a_m, v_a_mps, [(u_a_mps2, period_s), (-brake_a_mps2, math.inf)])
    hv = _phases(xi_h_m, v_h_mps, [(-brake_h_mps2, math.inf)])
    instants = {0.0, *(t for t, _, _, _ in av), *(t for t, _, _, _ in hv)}
    # where the speeds are equal inside a pair of phases
    for t0, _, v0, a0 in av:
        for s0, _, w0, b0 in hv:
            if a0 != b0:
                # v0 + a0 (t - t0) = w0 + b0 (t - s0)
                t = (w0 - b0 * s0 - v0 + a0 * t0) / (a0 - b0)
                if t > 0.0 and math.isfinite(t):
                    instants.add(t)
    return all(
        _position(hv, t) - length_h_m - _position(av, t) >= min_gap_m - 1e-9 for t in instants
    )


def _phases(
    x_m: float, v_mps: float, pieces: list[tuple[float, float]]
) -> list[tuple[float, float, float, float]]:
    """Constant-acceleration phases ``(t_start, x, v, a)`` until the standstill (a last
    phase with ``a = 0``), each given as ``(acceleration, duration)``."""
    phases: list[tuple[float, float, float, float]] = []
    t = 0.0
    for accel, duration in pieces:
        if v_mps <= 0.0 and accel <= 0.0:
            break
        if accel < 0.0 and v_mps + accel * duration < 0.0:
            duration = v_mps / -accel  # stops within it
        phases.append((t, x_m, v_mps, accel))
        if not math.isfinite(duration):
            break
        x_m += v_mps * duration + 0.5 * accel * duration * duration
        v_mps = max(0.0, v_mps + accel * duration)
        t += duration
    phases.append((t, x_m, max(0.0, v_mps), 0.0))  # at rest (or cruising on: never here)
    return phases


def _position(phases: list[tuple[float, float, float, float]], t: float) -> float:
    """Position [m] at time ``t`` [s] of piecewise constant-acceleration motion."""
    start, x, v, a = phases[0]
    for phase in phases:
        if phase[0] <= t:
            start, x, v, a = phase
    tau = t - start
    if a < 0.0:
        tau = min(tau, v / -a)  # no reversing
    return x + v * tau + 0.5 * a * tau * tau


class SafetyLayer(PlannerWrapper):
    """Any planner, with the front invariant and the rear rule applied to its input.

    Args:
        inner: the planner.
        scenario: its scenario (the belief: limits, lengths, the conflicts).
    """

    OWN = PlannerWrapper.OWN | {
        "scenario",
        "active",
        "crossing",
        "period_s",
        "brake_max",
        "comfort_brake",
        "accel_max",
        "v_ref",
        "length",
        "d_safe",
        "overrides",
    }

    def __init__(self, inner: Planner, scenario: Scenario) -> None:
        super().__init__(inner)
        self.scenario = scenario
        kind = scenario.conflict_kind
        self.active = bool(scenario.humans) and kind.shares_lane_after
        self.crossing = bool(scenario.humans) and kind.needs_human and not kind.shares_lane_after
        ego = scenario.settings.ego
        self.period_s = scenario.settings.planner.period_s
        self.brake_max = ego.brake_max_mps2
        self.comfort_brake = ego.comfort_brake_mps2
        self.accel_max = ego.accel_max_mps2
        self.v_ref = ego.v_ref_mps
        self.length = ego.length_m
        self.d_safe = scenario.settings.planner.d_safe_m
        self.overrides = 0

    def plan(self, observation: Observation) -> Plan:
        """The inner planner's plan, its first input overridden where a rule says so."""
        plan = self.inner.plan(observation)
        if self.crossing and plan.fallback and self._clear_the_zone(observation):
            return self._override(
                plan, self.accel_max, "crossing: committed to the zone, clear it instead of braking"
            )
        if not self.active:
            return plan
        u0 = float(plan.u0_mps2)
        leaders, followers = self._neighbours(observation)
        rule = None
        u = u0
        if plan.fallback and followers:
            u = self._drive_on(observation, followers)
            rule = "rear: drive on instead of braking with a follower behind"
        if not self._front_holds(observation, leaders, u):
            if rule is not None and self._front_holds(observation, leaders, u0):
                u, rule = u0, None  # driving on would break the front invariant
            elif not self._front_holds(observation, leaders, u0):
                u, rule = -self.brake_max, "front: cannot stop behind the HV ahead"
        stop = self._stop_before_entering_beside(observation, u) if plan.fallback else None
        if stop is not None:
            u, rule = stop, "entry: an HV beside the merge point, wait for it to pass"
        return plan if rule is None else self._override(plan, u, rule)

    def _stop_before_entering_beside(self, observation: Observation, u: float) -> float | None:
        """The entry rule (see the module): the braking that keeps the AV before the merge
        point when ``u`` would commit it to the shared lane and an HV will be beside it
        as its front reaches the merge point, else ``None``."""
        v_a, dt = observation.ego.v_mps, self.period_s
        for human, seen in zip(self.scenario.humans, observed_humans(observation), strict=False):
            if seen.state is None:
                continue
            xi_a = seen.ego_xi_m
            if xi_a >= 0.0 or xi_a + v_a * v_a / (2.0 * self.brake_max) >= 0.0:
                return None  # on the shared lane, or committed already: braking cannot help
            v_next = max(0.0, v_a + u * dt)
            xi_next = xi_a + 0.5 * (v_a + v_next) * dt
            if xi_next + v_next * v_next / (2.0 * self.brake_max) < 0.0:
                continue  # it can still stop before the merge point after this period
            t_enter = _time_to_reach(-xi_a, v_a, u, dt, v_next)
            xi_h = seen.state.xi_m + seen.state.v_mps * t_enter  # the HV's front then
            if -self.length - MIN_GAP_M < xi_h < human.settings.length_m + MIN_GAP_M:
                remaining = max(-xi_a, 0.05)
                return max(-self.brake_max, min(0.0, -v_a * v_a / (2.0 * remaining)))
        return None

    def _override(self, plan: Plan, u: float, rule: str) -> Plan:
        """``plan`` with its first input ``u`` [m/s^2], counted, the rule in its info."""
        u0 = float(plan.u0_mps2)
        if u == u0:
            return plan
        self.overrides += 1
        info = {**plan.info, "safety": {"rule": rule, "u_planned_mps2": u0, "u_mps2": u}}
        return replace(plan, u0_mps2=u, info=info)

    def _clear_the_zone(self, observation: Observation) -> bool:
        """The crossing's rear rule (see the module): committed to a zone whose HV is
        still outside it, and no HV inside a zone the AV has yet to clear."""
        v_a = observation.ego.v_mps
        stop_m = v_a * v_a / (2.0 * self.brake_max)
        committed = False
        for human, seen in zip(self.scenario.humans, observed_humans(observation), strict=False):
            if seen.state is None:
                continue
            xi_a, xi_h = seen.ego_xi_m, seen.state.xi_m
            cleared = xi_a - self.length >= human.ego_conflict.zone_length_m
            hv_inside = (
                xi_h >= 0.0 and xi_h - human.settings.length_m < human.conflict.zone_length_m
            )
            if hv_inside and not cleared:
                return False
            committed |= xi_a + stop_m > 0.0 and not cleared and xi_h < 0.0
        return committed

    def _drive_on(
        self, observation: Observation, followers: list[tuple[float, float, float]]
    ) -> float:
        """Away from the followers ``(xi_a, xi_h, v_h)``: full acceleration while one
        within ``d_safe`` of the AV's rear closes in (faster than the AV) or is within
        half of it, else track the faster of ``v_ref`` and their speeds within the
        comfort limits (velocity tracking, gain 1/s): a follower that keeps its distance
        is not run away from."""
        v = observation.ego.v_mps
        for xi_a, xi_h, v_h in followers:
            gap = xi_a - self.length - xi_h
            if gap < self.d_safe and (v_h > v or gap < 0.5 * self.d_safe):
                return self.accel_max
        v_target = max(self.v_ref, *(v_h for _, _, v_h in followers))
        return max(-self.comfort_brake, min(self.accel_max, v_target - v))

    def _neighbours(
        self, observation: Observation
    ) -> tuple[list[tuple[float, float, float, float, float]], list[tuple[float, float, float]]]:
        """HVs on the shared lane ahead of the AV ``(xi_a, xi_h, v_h, length, brake)``
        and the followers braking would endanger ``(xi_a, xi_h, v_h)``, in each pair's
        frame (the merge point at 0)."""
        leaders: list[tuple[float, float, float, float, float]] = []
        followers: list[tuple[float, float, float]] = []
        v_a = observation.ego.v_mps
        for human, seen in zip(
            # an observation without HVs (none left, none seen) has no neighbours
            self.scenario.humans,
            observed_humans(observation),
            strict=False,
        ):
            if seen.state is None:
                continue
            xi_h, v_h, xi_a = seen.state.xi_m, seen.state.v_mps, seen.ego_xi_m
            brake_h = human.settings.driver.brake_limit_mps2
            if xi_h >= 0.0 and xi_h > xi_a:
                leaders.append((xi_a, xi_h, v_h, human.settings.length_m, brake_h))
            elif xi_a > xi_h and xi_h >= 0.0 and xi_a >= 0.0:
                followers.append((xi_a, xi_h, v_h))
            elif xi_a > xi_h and xi_a + v_a * v_a / (2.0 * self.brake_max) >= 0.0:
                # committed (the AV cannot stop before the merge point: it will be on
                # the shared lane), the HV behind: does it stop behind the AV braking
                # at its comfort limit (the fallback's), reacting one period late?
                if not stops_behind(
                    xi_h,
                    v_h,
                    0.0,
                    self.period_s,
                    brake_h,
                    xi_a,
                    v_a,
                    self.comfort_brake,
                    self.length,
                ):
                    followers.append((xi_a, xi_h, v_h))
        return leaders, followers

    def _front_holds(self, observation: Observation, leaders: list[Any], u: float) -> bool:
        v_a = observation.ego.v_mps
        return all(
            stops_behind(xi_a, v_a, u, self.period_s, self.brake_max, xi_h, v_h, brake_h, length)
            for xi_a, xi_h, v_h, length, brake_h in leaders
        )
