"""What a conflict kind is: the interface every kind module implements.

A kind (merge onto a shared lane, crossing inside a junction, a signal on the AV's route)
owns its decision's settings schema, how it finds its conflict on the network, the
world's decision, the policies of its branches, its nominal branch and one declarative
safety rule (:mod:`.safety`). Everything else in the package asks the kind object; none
of it compares kind names.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..models.humans import HumanPolicy
from ..schema import Settings
from .safety import AHEAD, BEHIND, YieldRule, pair_gap_m

if TYPE_CHECKING:
    from pathlib import Path

    from ..agents import TrafficLightAgent
    from ..models.decision import DecisionParams
    from ..planners.base import Observation
    from ..scenario import HumanSettings, HumanVehicle, Scenario, ScenarioFile

#: When the world tells the AV which policy an HV took, after it branched (the paper's
#: ``dt_obs``; each decision's ``reveal_after_s`` defaults to it) [s].
REVEAL_AFTER_S = 0.6


@dataclass(frozen=True)
class Outcome:
    """One outcome of a decision the episode's draw alone fixes, and the draws that give it.

    The world picks the outcome whose interval ``[u_low, u_high)`` holds the episode's
    uniform draw ``u``, so the outcome's probability is the interval's length.

    Attributes:
        branch: the branch (light colour, driver type).
        probability: its probability, ``u_high - u_low`` [-].
        u_low: lower end of its interval of draws [-].
        u_high: upper end (excluded) [-].
    """

    branch: str
    probability: float
    u_low: float
    u_high: float

    @property
    def u(self) -> float:
        """A draw that gives this outcome: the interval's midpoint [-]."""
        return 0.5 * (self.u_low + self.u_high)


def outcomes_by_cdf(names: list[str], probabilities: list[float]) -> tuple[Outcome, ...]:
    """The outcomes of an inverse-CDF choice (``u < cumulative probability``), in order.

    The last interval ends at 1 (the choice gives the last name to any ``u`` beyond the
    sum); outcomes of probability 0 are left out (no draw gives them).
    """
    outcomes = []
    low = 0.0
    for index, (name, probability) in enumerate(zip(names, probabilities, strict=True)):
        high = 1.0 if index == len(names) - 1 else min(1.0, low + probability)
        if high > low:
            outcomes.append(Outcome(name, high - low, low, high))
        low = high
    return tuple(outcomes)


@dataclass(frozen=True)
class RouteConflict:
    """Where a route meets the conflict, from the network geometry.

    Attributes:
        s_conflict_m: path length of the conflict point: merge point, start of the
            intersection's conflict zone (including the margin) or the stop line [m].
        zone_length_m: length of the conflict zone along the route (0 for a merge point
            or a stop line) [m].
        route_length_m: total path length of the route [m].
    """

    s_conflict_m: float
    zone_length_m: float
    route_length_m: float


@dataclass(frozen=True)
class PairGeometry:
    """The constants a safety rule is stated in.

    Attributes:
        ego_length_m: AV length ``L_A`` [m].
        ego_zone_m: conflict-zone length along the AV's route ``Z_A`` [m].
        human_length_m: HV length ``L_H`` [m].
        human_zone_m: along the HV's route ``Z_H`` [m].
        d_safe_m: bumper distance kept on a shared lane [m].
        stop_offset_m: the AV's front stays this far before a red light's line [m].
    """

    ego_length_m: float
    ego_zone_m: float
    human_length_m: float = 0.0
    human_zone_m: float = 0.0
    d_safe_m: float = 0.0
    stop_offset_m: float = 0.5

    @classmethod
    def of(cls, spec: Any) -> PairGeometry:
        """The geometry of anything carrying these attributes (a ``ProblemSpec``)."""
        return cls(
            ego_length_m=spec.ego_length_m,
            ego_zone_m=spec.ego_zone_m,
            human_length_m=spec.human_length_m,
            human_zone_m=spec.human_zone_m,
            d_safe_m=spec.d_safe_m,
            stop_offset_m=spec.stop_offset_m,
        )

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> PairGeometry:
        """The geometry of a loaded scenario (what the closed-loop metrics use)."""
        settings = scenario.settings
        human = settings.human
        return cls(
            ego_length_m=settings.ego.length_m,
            ego_zone_m=scenario.ego_conflict.zone_length_m,
            human_length_m=0.0 if human is None else human.length_m,
            human_zone_m=0.0
            if scenario.human_conflict is None
            else scenario.human_conflict.zone_length_m,
            d_safe_m=settings.planner.d_safe_m,
        )


class ConflictKind(ABC):
    """One kind of conflict. Subclasses set the class attributes and the rule.

    Attributes:
        name: the ``decision.kind`` tag of scenario files.
        decision: the decision's settings schema (a pydantic model with a ``kind``
            literal).
        needs_human: the conflict is with an HV (else with the world itself: a light).
        orders: the orders the planner chooses among, per branch.
        branches_at_ego: the tree branches where the AV (not the HV) reaches ``s_br``.
        shares_lane_after: the AV and the HV drive one lane after the conflict point (a
            merge): the safety layer's rules (:mod:`..planners.safety_layer`) apply.
        why_not_enumerable: why :meth:`outcomes` is ``None`` (for error messages).
    """

    name: ClassVar[str]
    decision: ClassVar[type[Settings]]
    needs_human: ClassVar[bool] = True
    orders: ClassVar[tuple[str, ...]] = (BEHIND, AHEAD)
    branches_at_ego: ClassVar[bool] = False
    shares_lane_after: ClassVar[bool] = False
    why_not_enumerable: ClassVar[str] = "its outcome is not fixed by the draw alone"

    # -- the network ----------------------------------------------------------------
    @abstractmethod
    def route_conflict(
        self,
        network_file: Path,
        settings: ScenarioFile,
        human: HumanSettings | None,
        ego: bool,
        length_m: float,
    ) -> RouteConflict:
        """The conflict along the AV's (``ego``) or the HV's route, found on the network
        from both routes' lane shapes (:mod:`..sumo.geometry`'s finders).

        Args:
            network_file: the ``.net.xml``.
            settings: the scenario's settings (routes, margins).
            human: the HV the AV meets there (``None`` for kinds without HV).
            ego: the AV's route, else the HV's.
            length_m: the route's whole path length [m].

        Raises:
            ValueError: the routes do not meet the way this kind needs (the reason).
        """

    def check(
        self, path: Path, settings: ScenarioFile, ego_conflict: RouteConflict
    ) -> ScenarioFile:
        """Checks of the decision against the network (raise ``ScenarioError``); returns
        the settings, completed where the network tells what the file left out."""
        return settings

    # -- branches and the safety rule ---------------------------------------------------
    def human_policies(self, decision: Any) -> tuple[HumanPolicy, ...]:
        """The HV's policies after ``s_br`` (the tree's child branches; none: no HV)."""
        return ()

    def branch_names(self, scenario: Scenario) -> tuple[str, ...]:
        """The tree's branches in order."""
        return tuple(p.name for p in scenario.human_policies)

    @abstractmethod
    def rule(self, geometry: PairGeometry, order: str, branch: str | None) -> YieldRule | None:
        """The safety rule of one branch under one order (``None``: unconstrained)."""

    def gap_m(self, geometry: PairGeometry, xi_a: float, xi_h: float) -> float | None:
        """The closed-loop gap of the pair [m] (< 0: a collision), from the rules."""
        rules = [self.rule(geometry, order, None) for order in self.orders]
        return pair_gap_m(rules, xi_a, xi_h)

    # -- probabilities ----------------------------------------------------------------
    @abstractmethod
    def prior_probabilities(
        self, decision: Any, branches: tuple[str, ...], fixed: bool
    ) -> np.ndarray | None:
        """The planner's branch probabilities, ``None``: from the decision model.

        Args:
            decision: the scenario's decision settings.
            branches: the tree's branches.
            fixed: the ``--fixed-probabilities`` switch.
        """

    def decision_model(self, decision: Any) -> DecisionParams | None:
        """The crossing-probability model the planner differentiates (``None``: none)."""
        return None

    def model_probabilities(self, branches: tuple[str, ...], p_cross: Any) -> list[Any]:
        """The branches' probabilities from the decision model's ``P_cross``."""
        raise TypeError(f"a '{self.name}' conflict has no decision model")

    def nominal_branch(self, branches: tuple[str, ...], probability: np.ndarray) -> int:
        """The branch Contingency MPC optimises for: the most probable one."""
        return int(np.argmax(probability))

    # -- what the world reveals ---------------------------------------------------------
    def reveal_after_s(self, decision: Any) -> float:
        """How long after branching the world tells the AV the branch [s]."""
        return float(decision.reveal_after_s)

    def observation_window_s(self, scenario: Scenario) -> float:
        """The planner's belief of that delay ``dt_obs`` [s] (default: the world's)."""
        planner = scenario.settings.planner.dt_obs_s
        return self.reveal_after_s(scenario.settings.decision) if planner is None else planner

    def xi_branch_ego(self, scenario: Scenario) -> float:
        """Where the AV's tree branches, ``s_br - s_conflict`` on its route [m]
        (kinds with ``branches_at_ego``)."""
        raise TypeError(f"a '{self.name}' conflict branches at the HV")

    def realised_branch(self, observation: Observation, name: str | None) -> str | None:
        """The branch the planner takes as known, given the observed (or oracle) one."""
        return name

    # -- the world's decision -------------------------------------------------------------
    def prescient_branch(
        self,
        observation: Observation,
        name: str | None,
        accel_mps2: float,
        v_max_mps: float,
        margin_s: float = 0.0,
    ) -> str | None:
        """The branch Prescient MPC plans for, knowing the world's whole future decision
        (default: the realised one, ``name``); ``margin_s`` [s] of timing margin."""
        return name

    def predetermined_branch(self, decision: Any, u_decision: float) -> str | None:
        """The branch the draw alone fixes (shown to Prescient), ``None``: not fixed."""
        return None

    def outcomes(self, decision: Any) -> tuple[Outcome, ...] | None:
        """Every outcome the draw alone fixes, with its probability and its draws
        (what a study with ``outcomes = "enumerate"`` runs); ``None`` when the outcome
        also depends on the episode (see ``why_not_enumerable``)."""
        return None

    def decide(
        self,
        scenario: Scenario,
        u_decision: float,
        states: tuple[float, float, float, float],
        human: HumanVehicle | None = None,
    ) -> tuple[str, float | None]:
        """The HV's branch at ``s_br``: ``(name, P_cross or None)``.

        Args:
            scenario: the scenario.
            u_decision: the HV's uniform draw.
            states: ``(xi_h, v_h, xi_a, v_a)`` then [m, m/s], in the HV's conflict frame.
            human: the deciding HV (default: the first).
        """
        raise ValueError(f"a '{self.name}' decision has no human driver")

    def resumed_policy(self, decision: Any) -> HumanPolicy | None:
        """What a stopped HV drives once the AV has cleared (``None``: it stays)."""
        return None

    def crossing_probability(
        self,
        scenario: Scenario,
        xi_h: float,
        v_h: float,
        xi_a: float,
        v_a: float,
        human: HumanVehicle | None = None,
    ) -> float:
        """The decision model on the actual states [m, m/s] (kinds with a model)."""
        raise TypeError(f"a '{self.name}' conflict has no decision model")

    def light_agent(self, scenario: Scenario, u_decision: float) -> TrafficLightAgent | None:
        """The uncertain light the world drives (``None``: no light)."""
        return None

    # -- the IDM baseline's yield rule -------------------------------------------------
    @abstractmethod
    def idm_acceleration(
        self,
        idm: Any,
        observation: Observation,
        yielding: bool,
        human: HumanVehicle | None = None,
    ) -> tuple[float, bool]:
        """The IDM planner's acceleration [m/s^2] and whether it yields now.

        ``observation.human`` and ``observation.ego`` are in the conflict frame of
        ``human`` (default: the scenario's first HV); with several HVs the IDM planner
        asks once per HV and takes the smallest acceleration.
        """
