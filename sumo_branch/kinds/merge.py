"""Merge: the HV becomes a fast / keep / slow driver at ``s_br``; one lane after the merge.

Safety (AV behind): ``xi_A <= fmax(0, xi_H - L_H - d_safe)``; ahead: the roles swapped.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from ..models.humans import HumanPolicy, PolicyKind
from ..schema import NonNegativeFloat, PositiveFloat, Probability, Settings, check_probabilities
from .base import (
    REVEAL_AFTER_S,
    ConflictKind,
    Outcome,
    PairGeometry,
    RouteConflict,
    outcomes_by_cdf,
)
from .safety import AHEAD, Behind, Vehicle, YieldRule

if TYPE_CHECKING:
    from pathlib import Path

    from ..planners.base import Observation
    from ..scenario import HumanSettings, HumanVehicle, Scenario, ScenarioFile


class DriverTypeOption(Settings):
    """One merge driver type: a vehicle-following policy with its reference speed."""

    name: str = Field(min_length=1)
    v_ref_mps: PositiveFloat
    probability: Probability


class DriverTypeDecision(Settings):
    """Merge: at ``s_br`` the HV becomes a fast / keep / slow driver.

    Attributes:
        types: the driver types and their probabilities.
        reveal_after_s: the world tells the AV the type this long after branching [s]
            (the planner assumes ``planner.dt_obs_s``, by default this).
    """

    kind: Literal["driver_type"]
    types: list[DriverTypeOption] = Field(min_length=1)
    reveal_after_s: NonNegativeFloat = REVEAL_AFTER_S

    @model_validator(mode="after")
    def _check(self) -> DriverTypeDecision:
        check_probabilities({t.name: t.probability for t in self.types}, "types")
        return self


def pick_by_probability(names: list[str], probabilities: list[float], u: float) -> str:
    """Inverse-CDF choice: the name whose cumulative probability interval holds ``u``."""
    cumulative = 0.0
    for name, probability in zip(names, probabilities, strict=True):
        cumulative += probability
        if u < cumulative:
            return name
    return names[-1]


class MergeKind(ConflictKind):
    """Merge onto a shared lane (see the module docstring)."""

    name = "driver_type"
    decision = DriverTypeDecision
    shares_lane_after = True

    def route_conflict(
        self,
        network_file: Path,
        settings: ScenarioFile,
        human: HumanSettings | None,
        ego: bool,
        length_m: float,
    ) -> RouteConflict:
        """The merge point: the start of the first lane both routes drive."""
        from ..sumo.geometry import find_merge

        merge = find_merge(network_file, settings.ego.route, human.route)  # type: ignore[union-attr]
        return RouteConflict(merge.ego_m if ego else merge.human_m, 0.0, length_m)

    def human_policies(self, decision: Any) -> tuple[HumanPolicy, ...]:
        """One vehicle-following policy per driver type."""
        return tuple(
            HumanPolicy(t.name, PolicyKind.FOLLOW, v_ref_mps=t.v_ref_mps) for t in decision.types
        )

    def rule(self, geometry: PairGeometry, order: str, branch: str | None) -> YieldRule:
        """The follower keeps ``d_safe`` behind the leader's rear once past the merge point."""
        if order == AHEAD:
            return YieldRule(Vehicle.HV, clearance=Behind(geometry.ego_length_m, geometry.d_safe_m))
        return YieldRule(Vehicle.AV, clearance=Behind(geometry.human_length_m, geometry.d_safe_m))

    def prior_probabilities(
        self, decision: Any, branches: tuple[str, ...], fixed: bool
    ) -> np.ndarray:
        """The driver types' probabilities."""
        by_name = {t.name: t.probability for t in decision.types}
        return np.array([by_name[b] for b in branches])

    def predetermined_branch(self, decision: Any, u_decision: float) -> str:
        """The driver type is fixed by the draw alone."""
        return pick_by_probability(
            [t.name for t in decision.types], [t.probability for t in decision.types], u_decision
        )

    def outcomes(self, decision: Any) -> tuple[Outcome, ...]:
        """The driver types' intervals of :func:`pick_by_probability`, in file order."""
        return outcomes_by_cdf(
            [t.name for t in decision.types], [t.probability for t in decision.types]
        )

    def decide(
        self,
        scenario: Scenario,
        u_decision: float,
        states: tuple[float, float, float, float],
        human: HumanVehicle | None = None,
    ) -> tuple[str, float | None]:
        """The drawn driver type (of ``human``'s decision; default the first HV's)."""
        decision = scenario.settings.decision if human is None else human.decision
        return self.predetermined_branch(decision, u_decision), None

    def idm_acceleration(
        self,
        idm: Any,
        observation: Observation,
        yielding: bool,
        human: HumanVehicle | None = None,
    ) -> tuple[float, bool]:
        """Yield (follow the HV) unless the AV reaches the merge point first with a margin."""
        ego, observed = observation.ego, observation.human
        if observed is None or ego.xi_m > observed.xi_m + 2.0 * idm.length:
            return idm.idm(ego.v_mps), False
        if not yielding:
            t_ego = idm.time_to(-ego.xi_m, ego.v_mps)
            t_human = idm.time_to(-observed.xi_m, observed.v_mps)
            # Ahead only counts on the shared lane: an AV still on the ramp is ahead along
            # xi whenever its ramp is shorter, and an HV that reaches the merge point first
            # does not yield to it (the simulated HV follows it only once it leads).
            ahead_now = ego.xi_m >= 0.0 and ego.xi_m > observed.xi_m
            yielding = not (ahead_now or t_ego + idm.params.gap_time_s < t_human)
        if yielding:
            vehicle = idm.scenario.humans[0] if human is None else human
            human_length = vehicle.settings.length_m
            gap = observed.xi_m - human_length - ego.xi_m
            u = idm.idm(ego.v_mps, gap, observed.v_mps)
            # Side by side on separate lanes the projected gap is near zero; there is room
            # to open it comfortably while the merge point is far.
            far_m = ego.v_mps**2 / (2.0 * idm.b_comf) + idm.params.standstill_m
            return (max(u, -idm.b_comf) if -ego.xi_m > far_m else u), True
        return idm.idm(ego.v_mps), False
