"""Crossing: inside a junction the HV crosses or stops, sampled from ``P_cross`` at ``s_br``.

Safety (AV behind): ``fmin(xi_A, Z_H + L_H - xi_H) <= 0`` — "I am not in the zone, or the
other has left it" — and the AV can still stop before the zone at the horizon's end;
ahead: ``fmin(xi_H, Z_A + L_A - xi_A) <= 0``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from ..models.decision import DecisionParams, p_cross_at
from ..models.humans import HumanPolicy, PolicyKind
from ..schema import NonNegativeFloat, PositiveFloat, Probability, Settings, check_probabilities
from .base import REVEAL_AFTER_S, ConflictKind, PairGeometry, RouteConflict
from .safety import AHEAD, Cleared, Vehicle, YieldRule

if TYPE_CHECKING:
    from pathlib import Path

    from ..planners.base import Observation
    from ..scenario import HumanSettings, HumanVehicle, Scenario, ScenarioFile


class CrossingDecision(Settings):
    """Intersection: at ``s_br`` the HV crosses or stops, sampled from ``P_cross``.

    Attributes:
        v_cross_mps: reference speed of the ``cross`` policy (keeps its speed) [m/s].
        stop_margin_m: the ``stop`` policy halts this far before the conflict zone [m].
        stop_standstill_m: the ``stop`` policy's floor of the distance left [m]
            (:func:`~sumo_branch.models.humans.stopping`): its constant-deceleration law
            overshoots its line in discrete time, then creeps on, ever slower, at about
            ``v^2 / (2 * floor)`` of braking; with the default 0.5 m a stopped HV creeps
            into the zone within about 20 s, with 0.1 m it is still 0.8 m before it after
            60 s (a scenario where HVs wait long, ``traffic_flows``).
        a_per_s, b_per_s, w, accel_max_mps2, decel_max_mps2, v_limit_mps, v_eps_mps:
            parameters of the decision model (:class:`DecisionParams`; assumptions, see
            the README).
        fixed_probabilities: the probabilities the ``--fixed-probabilities`` planner
            variant assumes, ``{cross = .., stop = ..}``.
        reveal_after_s: the world tells the AV the HV's choice this long after branching
            [s] (the planner assumes ``planner.dt_obs_s``, by default this).
    """

    kind: Literal["crossing"]
    v_cross_mps: PositiveFloat
    stop_margin_m: NonNegativeFloat = 2.0
    stop_standstill_m: PositiveFloat = 0.5
    a_per_s: float = DecisionParams.a_per_s
    b_per_s: float = DecisionParams.b_per_s
    w: Probability = DecisionParams.w
    accel_max_mps2: PositiveFloat = DecisionParams.accel_max_mps2
    decel_max_mps2: PositiveFloat = DecisionParams.decel_max_mps2
    v_limit_mps: PositiveFloat = DecisionParams.v_limit_mps
    v_eps_mps: PositiveFloat = DecisionParams.v_eps_mps
    fixed_probabilities: dict[str, Probability] = Field(
        default_factory=lambda: {"cross": 0.5, "stop": 0.5}
    )
    reveal_after_s: NonNegativeFloat = REVEAL_AFTER_S

    @model_validator(mode="after")
    def _check(self) -> CrossingDecision:
        if set(self.fixed_probabilities) != {"cross", "stop"}:
            raise ValueError(
                "fixed_probabilities must name exactly 'cross' and 'stop', got "
                f"{sorted(self.fixed_probabilities)}"
            )
        check_probabilities(self.fixed_probabilities, "fixed_probabilities")
        return self

    def params(self) -> DecisionParams:
        """The pure-model parameters."""
        return DecisionParams(
            a_per_s=self.a_per_s,
            b_per_s=self.b_per_s,
            w=self.w,
            accel_max_mps2=self.accel_max_mps2,
            decel_max_mps2=self.decel_max_mps2,
            v_limit_mps=self.v_limit_mps,
            v_eps_mps=self.v_eps_mps,
        )


def crossing_probability(
    scenario: Scenario,
    xi_h: float,
    v_h: float,
    xi_a: float,
    v_a: float,
    human: HumanVehicle | None = None,
) -> float:
    """``P_cross`` on the given states [m, m/s]; 1 once the AV has left the conflict zone.

    Args:
        scenario: the scenario.
        xi_h, v_h: the HV's state, relative to its conflict point [m, m/s].
        xi_a, v_a: the AV's, relative to the same conflict along its route [m, m/s].
        human: the HV (default: the first).
    """
    human = scenario.humans[0] if human is None else human
    decision = human.decision
    if xi_a - scenario.settings.ego.length_m > human.ego_conflict.zone_length_m:
        return 1.0
    zone = human.conflict.zone_length_m
    length = human.settings.length_m
    return float(p_cross_at(xi_a, v_a, xi_h, v_h, zone, length, decision.params()))


class CrossingKind(ConflictKind):
    """Crossing zones inside a junction (see the module docstring)."""

    name = "crossing"
    decision = CrossingDecision
    why_not_enumerable = (
        "its outcome (cross / stop) is drawn against P_cross on the AV's state when the HV "
        "reaches s_br, so its probability is not known before the episode runs"
    )

    def route_conflict(
        self,
        network_file: Path,
        settings: ScenarioFile,
        human: HumanSettings | None,
        ego: bool,
        length_m: float,
    ) -> RouteConflict:
        """The route's passage through the junction where the routes first cross,
        widened by ``planner.zone_margin_m`` on each side."""
        from ..sumo.geometry import find_crossing

        zone = find_crossing(network_file, settings.ego.route, human.route)  # type: ignore[union-attr]
        entry, exit_ = (
            (zone.ego_entry_m, zone.ego_exit_m) if ego else (zone.human_entry_m, zone.human_exit_m)
        )
        margin = settings.planner.zone_margin_m
        return RouteConflict(entry - margin, exit_ - entry + 2.0 * margin, length_m)

    def human_policies(self, decision: Any) -> tuple[HumanPolicy, ...]:
        """``cross`` (keep the crossing speed) and ``stop`` (before the zone)."""
        return (
            HumanPolicy("cross", PolicyKind.TRACK, v_ref_mps=decision.v_cross_mps),
            HumanPolicy(
                "stop",
                PolicyKind.STOP,
                xi_stop_m=-decision.stop_margin_m,
                standstill_m=decision.stop_standstill_m,
            ),
        )

    def rule(self, geometry: PairGeometry, order: str, branch: str | None) -> YieldRule:
        """The yielder stays out of its zone until the other has left its own."""
        if order == AHEAD:
            ego_zone = Cleared(geometry.ego_zone_m, geometry.ego_length_m)
            return YieldRule(Vehicle.HV, clearance=ego_zone)
        return YieldRule(
            Vehicle.AV,
            clearance=Cleared(geometry.human_zone_m, geometry.human_length_m),
            terminal=True,
        )

    def prior_probabilities(
        self, decision: Any, branches: tuple[str, ...], fixed: bool
    ) -> np.ndarray | None:
        """The fixed probabilities with ``--fixed-probabilities``, else the model's."""
        if not fixed:
            return None
        return np.array([decision.fixed_probabilities[b] for b in branches])

    def decision_model(self, decision: Any) -> DecisionParams:
        """The crossing-probability model."""
        return decision.params()

    def model_probabilities(self, branches: tuple[str, ...], p_cross: Any) -> list[Any]:
        """``P_cross`` for ``cross``, ``1 - P_cross`` for ``stop``."""
        return [p_cross if b == "cross" else 1 - p_cross for b in branches]

    def crossing_probability(
        self,
        scenario: Scenario,
        xi_h: float,
        v_h: float,
        xi_a: float,
        v_a: float,
        human: HumanVehicle | None = None,
    ) -> float:
        """See :func:`crossing_probability`."""
        return crossing_probability(scenario, xi_h, v_h, xi_a, v_a, human)

    def decide(
        self,
        scenario: Scenario,
        u_decision: float,
        states: tuple[float, float, float, float],
        human: HumanVehicle | None = None,
    ) -> tuple[str, float | None]:
        """Cross with probability ``P_cross`` on the actual states at ``s_br``."""
        probability = crossing_probability(scenario, *states, human)
        return ("cross" if u_decision < probability else "stop"), probability

    def resumed_policy(self, decision: Any) -> HumanPolicy:
        """A stopped HV goes on at the crossing speed once the AV has cleared."""
        return HumanPolicy("go", PolicyKind.TRACK, v_ref_mps=decision.v_cross_mps)

    def idm_acceleration(
        self,
        idm: Any,
        observation: Observation,
        yielding: bool,
        human: HumanVehicle | None = None,
    ) -> tuple[float, bool]:
        """Go when the HV has cleared, waits, or arrives later by a margin; else stop."""
        ego, observed = observation.ego, observation.human
        vehicle = idm.scenario.humans[0] if human is None else human
        zone_ego = vehicle.ego_conflict.zone_length_m
        if observed is None or ego.xi_m >= 0.0:
            return idm.idm(ego.v_mps), False
        zone_human = vehicle.conflict.zone_length_m
        human_length = vehicle.settings.length_m
        cleared = observed.xi_m - human_length > zone_human
        waiting = observed.xi_m < 0.0 and observed.v_mps < 0.3 and observation.branch == "stop"
        t_clear = idm.time_to_clear(zone_ego + idm.length - ego.xi_m, ego.v_mps)
        t_human = idm.time_to(-observed.xi_m, observed.v_mps) if observed.xi_m < 0.0 else 0.0
        go = cleared or waiting or t_clear + idm.params.gap_time_s < t_human
        if go:
            return idm.idm(ego.v_mps), False
        return idm.stop_at(ego.v_mps, ego.xi_m, -0.5), True
