"""What the simulated world decides: the human driver and the uncertain traffic light.

Pure state machines (no SUMO): the co-simulation feeds them the vehicles' states each
step and applies what they return. Each episode draws one uniform number ``u_decision``
from its seeded generator at the start; the decision at ``s_br`` is a deterministic
function of it (and, at the intersection, of the AV's actual state then), so the same
seed gives the same episode bit for bit, and every planner faces the same draw (common
random numbers across planners in a study).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .kinds.merge import pick_by_probability
from .models.humans import HumanPolicy, PolicyKind, av_leads, policy_acceleration
from .scenario import HumanVehicle, Scenario

__all__ = [
    "BranchEvent",
    "HumanAgent",
    "TrafficLightAgent",
    "WorldResponse",
    "pick_by_probability",
]


@dataclass
class BranchEvent:
    """The HV's (or the light's) decision at the branching point.

    Attributes:
        t_s: time of the decision [s].
        policy: name of the branch taken (``fast``, ``cross``, ``red`` ...).
        p_cross: the crossing probability evaluated at that moment (intersection only).
    """

    t_s: float
    policy: str
    p_cross: float | None = None


class HumanAgent:
    """The deciding human driver of the HV.

    Before ``s_br`` it follows ``pi_before`` (velocity tracking, blind to the AV). At
    ``s_br`` it switches to the policy its conflict kind decides
    (:meth:`~sumo_branch.kinds.base.ConflictKind.decide`): merge — the driver type drawn
    from the scenario's probabilities; intersection — cross with probability ``P_cross``
    evaluated on the AV's actual state at that step, else stop (and go on, the kind's
    :meth:`~sumo_branch.kinds.base.ConflictKind.resumed_policy`, once the AV has left the
    conflict zone). After the switch a ``follow`` policy reacts to the AV when the AV is
    the vehicle ahead (:func:`~sumo_branch.models.humans.av_leads`, the rule the MPC
    predicts with).
    """

    def __init__(
        self, scenario: Scenario, u_decision: float, human: HumanVehicle | None = None
    ) -> None:
        if not scenario.humans:
            raise ValueError(f"scenario {scenario.name} has no human vehicle")
        self.human = scenario.humans[0] if human is None else human
        self.scenario = scenario
        self.kind = scenario.conflict_kind
        self.u_decision = u_decision
        self.params = self.human.settings.driver.params()
        self.xi_br_m = self.human.xi_branch_m
        self.policy: HumanPolicy = self.human.policy_before
        self.event: BranchEvent | None = None
        self._resumed = False

    @property
    def predetermined_policy(self) -> str | None:
        """The policy the HV will take, where the draw alone fixes it (merge driver type).

        ``None`` at the intersection, where the decision also depends on the AV's state
        at ``s_br``. Only the Prescient planner is shown this (``Observation.oracle_branch``).
        """
        return self.kind.predetermined_branch(self.human.decision, self.u_decision)

    def _decide(self, t_s: float, xi_h: float, v_h: float, xi_a: float, v_a: float) -> None:
        policies = {p.name: p for p in self.human.policies}
        name, probability = self.kind.decide(
            self.scenario, self.u_decision, (xi_h, v_h, xi_a, v_a), self.human
        )
        self.event = BranchEvent(t_s, name, probability)
        self.policy = policies[name]

    def crossing_probability(self, xi_h: float, v_h: float, xi_a: float, v_a: float) -> float:
        """``P_cross`` on the given states; 1 once the AV has left the conflict zone."""
        return self.kind.crossing_probability(self.scenario, xi_h, v_h, xi_a, v_a, self.human)

    def acceleration(
        self,
        t_s: float,
        xi_h: float,
        v_h: float,
        xi_a: float | None,
        v_a: float,
        dt_s: float,
        hv_ahead: tuple[float, float] | None = None,
    ) -> float:
        """The HV's acceleration for the next step [m/s^2].

        Args:
            t_s: time [s].
            xi_h: HV position relative to its conflict point [m].
            v_h: HV speed [m/s].
            xi_a: AV position relative to the same conflict point [m] (``None``: AV gone).
            v_a: AV speed [m/s].
            dt_s: step length [s].
            hv_ahead: position [m] and speed [m/s] of the HV directly ahead on its lane
                (``None``: none; see :func:`~sumo_branch.models.humans.policy_acceleration`).
        """
        av_xi = float("inf") if xi_a is None else xi_a
        if self.event is None and xi_h >= self.xi_br_m:
            self._decide(t_s, xi_h, v_h, av_xi, v_a)
        if self.policy.kind is PolicyKind.STOP and not self._resumed and self._av_cleared(av_xi):
            resumed = self.kind.resumed_policy(self.human.decision)
            if resumed is not None:
                self.policy = resumed
            self._resumed = True
        av_ahead = xi_a is not None and bool(av_leads(xi_h, av_xi))
        return float(
            policy_acceleration(
                self.policy,
                self.params,
                xi_h,
                v_h,
                av_xi,
                v_a,
                dt_s,
                av_ahead=av_ahead,
                hv_ahead=hv_ahead,
            )
        )

    def _av_cleared(self, xi_a: float) -> bool:
        zone = self.human.ego_conflict.zone_length_m
        return xi_a - self.scenario.settings.ego.length_m > zone


class TrafficLightAgent:
    """The uncertain traffic light.

    Red with probability ``p_red`` (drawn at the start), revealed to the AV when its front
    reaches ``s_br``; a red light turns green ``red_duration_s`` after the reveal.
    """

    def __init__(self, scenario: Scenario, u_decision: float) -> None:
        decision = scenario.settings.decision
        if scenario.conflict_kind.needs_human:
            raise ValueError(f"scenario {scenario.name} has no uncertain traffic light")
        self.decision = decision
        self.is_red = scenario.conflict_kind.predetermined_branch(decision, u_decision) == "red"
        self.xi_br_m = scenario.conflict_kind.xi_branch_ego(scenario)
        self.event: BranchEvent | None = None

    @property
    def truth(self) -> str:
        """``red`` or ``green``: what the AV will see at ``s_br``."""
        return "red" if self.is_red else "green"

    def update(self, t_s: float, xi_a: float | None) -> bool:
        """Advance to time ``t_s``; returns whether the light is red now."""
        if self.event is None and xi_a is not None and xi_a >= self.xi_br_m:
            self.event = BranchEvent(t_s, self.truth)
        return self.red_at(t_s)

    def red_at(self, t_s: float) -> bool:
        """Whether the light is red at ``t_s`` [s]."""
        if not self.is_red:
            return False
        if self.event is None:
            return True
        return t_s < self.event.t_s + self.decision.red_duration_s


class WorldResponse:
    """How the simulated HV carries out its policy's acceleration (``[world]`` settings).

    A reaction delay of ``n`` steps applies the command of ``n`` steps ago (the first
    command until there is one that old); the acceleration noise adds a zero-mean normal
    number per step from the HV's own generator; the result never reverses the HV.
    Without delay and noise the command passes unchanged (the belief's HV).
    """

    def __init__(
        self,
        reaction_delay_s: float,
        accel_noise_mps2: float,
        dt_s: float,
        rng: np.random.Generator,
    ) -> None:
        self.delay_steps = round(reaction_delay_s / dt_s)
        self.noise_mps2 = accel_noise_mps2
        self.rng = rng
        self._commands: deque[float] = deque()

    @property
    def exact(self) -> bool:
        """No delay and no noise: commands pass unchanged."""
        return self.delay_steps == 0 and self.noise_mps2 == 0.0

    def __call__(self, u_mps2: float, v_mps: float, dt_s: float) -> float:
        """The acceleration applied this step [m/s^2] for the policy's ``u_mps2``."""
        if self.exact:
            return u_mps2
        self._commands.append(u_mps2)
        u = self._commands[0]
        if len(self._commands) > self.delay_steps:
            u = self._commands.popleft()
        if self.noise_mps2 > 0.0:
            u += float(self.rng.normal(0.0, self.noise_mps2))
        return max(u, -v_mps / dt_s)
