"""Traffic light: red with probability ``p_red``, revealed when the AV reaches ``s_br``.

Safety, red branch: ``xi_A + stop_offset <= 0`` (stop before the line), and the AV can
still stop there at the horizon's end; green: none.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..schema import NonNegativeFloat, PositiveFloat, Probability, ScenarioError, Settings
from .base import ConflictKind, Outcome, PairGeometry, RouteConflict, outcomes_by_cdf
from .safety import NO_ORDER, Vehicle, YieldRule

if TYPE_CHECKING:
    from pathlib import Path

    from ..agents import TrafficLightAgent
    from ..planners.base import Observation
    from ..scenario import HumanSettings, HumanVehicle, Scenario, ScenarioFile

#: The tree's branches: the light's colour at ``s_br``.
LIGHT_BRANCHES = ("green", "red")


class TrafficLightDecision(Settings):
    """Traffic light: red with probability ``p_red``, revealed to the AV at its ``s_br``.

    Attributes:
        tls_id: id of the traffic light in the network; must be the first light on the
            AV's route, which it is set to when the file does not give it.
        p_red: probability that the light is red when the AV reaches ``s_br``.
        s_br_m: path length along the AV's route at which it sees the light [m].
        red_duration_s: a red light turns green this long after it was revealed [s].
        assumed_p_red: the red probability the planners assume (``None``: ``p_red``);
            the paper's Branch MPC assumes 0.5 whatever the true probability.
    """

    kind: Literal["traffic_light"]
    tls_id: str = "light"
    p_red: Probability
    s_br_m: NonNegativeFloat
    red_duration_s: PositiveFloat = 10.0
    assumed_p_red: Probability | None = None


class LightKind(ConflictKind):
    """A signal on the AV's route (see the module docstring)."""

    name = "traffic_light"
    decision = TrafficLightDecision
    needs_human = False
    orders = (NO_ORDER,)
    branches_at_ego = True

    def route_conflict(
        self,
        network_file: Path,
        settings: ScenarioFile,
        human: HumanSettings | None,
        ego: bool,
        length_m: float,
    ) -> RouteConflict:
        """The stop line: the end of the incoming lane at the route's first light."""
        from ..sumo.geometry import find_signal

        return RouteConflict(
            find_signal(network_file, settings.ego.route).stop_line_m, 0.0, length_m
        )

    def check(
        self, path: Path, settings: ScenarioFile, ego_conflict: RouteConflict
    ) -> ScenarioFile:
        """``decision.tls_id`` is the route's first light (filled in when the file leaves
        it out) and ``s_br`` lies between the AV's departure and the stop line."""
        from ..sumo.geometry import find_signal

        decision = settings.decision
        network_file = (path.parent / settings.network).resolve()
        tls_id = find_signal(network_file, settings.ego.route).tls_id
        if "tls_id" not in decision.model_fields_set:  # not given: the route's first light
            decision = decision.model_copy(update={"tls_id": tls_id})
            settings = settings.model_copy(update={"decision": decision})
        elif decision.tls_id != tls_id:  # type: ignore[union-attr]
            raise ScenarioError(
                path,
                "decision.tls_id",
                f"{decision.tls_id!r} is not the first traffic light on the AV's route "  # type: ignore[union-attr]
                f"(that is {tls_id!r})",
            )
        if not settings.ego.depart_pos_m < decision.s_br_m < ego_conflict.s_conflict_m:  # type: ignore[union-attr]
            raise ScenarioError(
                path,
                "decision.s_br_m",
                f"{decision.s_br_m:g} m must lie after the AV's departure "  # type: ignore[union-attr]
                f"({settings.ego.depart_pos_m:g} m) and before the stop line at "
                f"{ego_conflict.s_conflict_m:.1f} m",
            )
        return settings

    def branch_names(self, scenario: Scenario) -> tuple[str, ...]:
        """``green``, ``red``."""
        return LIGHT_BRANCHES

    def rule(self, geometry: PairGeometry, order: str, branch: str | None) -> YieldRule | None:
        """Red: stop ``stop_offset`` before the line; green: free."""
        if branch != "red":
            return None
        return YieldRule(Vehicle.AV, behind_m=geometry.stop_offset_m, terminal=True)

    def gap_m(self, geometry: PairGeometry, xi_a: float, xi_h: float) -> None:
        """No other vehicle: no gap (a red-light violation is counted on its own)."""
        return None

    def prior_probabilities(
        self, decision: Any, branches: tuple[str, ...], fixed: bool
    ) -> np.ndarray:
        """``[1 - p, p]`` with the assumed (else the true) red probability ``p``."""
        p_red = float(decision.p_red if decision.assumed_p_red is None else decision.assumed_p_red)
        return np.array([1.0 - p_red, p_red])

    def nominal_branch(self, branches: tuple[str, ...], probability: np.ndarray) -> int:
        """Green, whatever the probabilities."""
        return branches.index("green")

    def reveal_after_s(self, decision: Any) -> float:
        """The colour is seen at ``s_br``, without delay."""
        return 0.0

    def observation_window_s(self, scenario: Scenario) -> float:
        """No window: the AV sees the colour itself."""
        return 0.0

    def xi_branch_ego(self, scenario: Scenario) -> float:
        """The AV sees the light at ``decision.s_br_m``."""
        return scenario.settings.decision.s_br_m - scenario.ego_conflict.s_conflict_m  # type: ignore[union-attr]

    def realised_branch(self, observation: Observation, name: str | None) -> str | None:
        """A red light that has turned green, or one the AV is past, is green."""
        if observation.branch is not None and observation.light_red is False:
            name = "green"  # a red light that has turned green
        if observation.ego.xi_m >= 0.0 and name is not None:
            name = "green"  # past the line: the light no longer constrains
        return name

    def prescient_branch(
        self,
        observation: Observation,
        name: str | None,
        accel_mps2: float,
        v_max_mps: float,
        margin_s: float = 0.0,
    ) -> str | None:
        """Green once the AV cannot reach the line before the red light turns green
        (``observation.oracle_green_at_s``) plus ``margin_s`` [s] (the simulator checks
        the colour at the start of each step): even at full acceleration it arrives on
        green, so the red light no longer constrains it."""
        green_at = observation.oracle_green_at_s
        if name != "red" or green_at is None:
            return name
        ego = observation.ego
        arrival = earliest_arrival_s(-ego.xi_m, ego.v_mps, accel_mps2, v_max_mps)
        return "green" if observation.t_s + arrival >= green_at + margin_s else name

    def predetermined_branch(self, decision: Any, u_decision: float) -> str:
        """The colour the draw fixes."""
        return "red" if u_decision < decision.p_red else "green"

    def outcomes(self, decision: Any) -> tuple[Outcome, ...]:
        """Red for draws in ``[0, p_red)``, green in ``[p_red, 1)``."""
        return outcomes_by_cdf(["red", "green"], [decision.p_red, 1.0 - decision.p_red])

    def light_agent(self, scenario: Scenario, u_decision: float) -> TrafficLightAgent:
        """The uncertain light the world drives."""
        from ..agents import TrafficLightAgent

        return TrafficLightAgent(scenario, u_decision)

    def idm_acceleration(
        self,
        idm: Any,
        observation: Observation,
        yielding: bool,
        human: HumanVehicle | None = None,
    ) -> tuple[float, bool]:
        """Stop before the line while red, else cruise."""
        ego = observation.ego
        if observation.light_red and ego.xi_m < 0.0:
            return idm.stop_at(ego.v_mps, ego.xi_m, -0.5), True
        return idm.idm(ego.v_mps), False


def earliest_arrival_s(
    distance_m: float, v_mps: float, accel_mps2: float, v_max_mps: float
) -> float:
    """The shortest time to cover ``distance_m`` from speed ``v_mps`` at ``accel_mps2`` up
    to ``v_max_mps`` [s] (``0`` for a distance already covered)."""
    if distance_m <= 0.0:
        return 0.0
    v = min(v_mps, v_max_mps)
    t_full = max(0.0, (v_max_mps - v) / accel_mps2)
    d_full = v * t_full + 0.5 * accel_mps2 * t_full * t_full
    if distance_m <= d_full:
        return (-v + float(np.sqrt(v * v + 2.0 * accel_mps2 * distance_m))) / accel_mps2
    return t_full + (distance_m - d_full) / v_max_mps
