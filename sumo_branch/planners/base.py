"""The planner interface: ``Observation -> Plan`` (the registry is :mod:`.registry`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    """A vehicle's longitudinal state.

    Attributes:
        xi_m: position relative to its conflict point, ``s - s_conflict`` [m].
        v_mps: speed [m/s].
    """

    xi_m: float
    v_mps: float


@dataclass(frozen=True)
class HumanObservation:
    """What the AV knows of one interacting HV (of several).

    Attributes:
        vehicle_id: its SUMO id.
        state: its state relative to its conflict point (``None``: left the network).
        ego_xi_m: the AV's position relative to the same conflict along the AV's route [m].
        branched: it has passed its ``s_br``.
        t_branch_s: when [s] (``None`` before).
        branch: its policy once the AV can tell it (``dt_obs`` after branching, or once
            mode inference is sure of it).
        oracle_branch: its policy where the draw has fixed it (Prescient only).
        posterior: mode inference's probabilities of its policies after branching, in
            the scenario's policy order (``None``: no inference; the planner's own).
    """

    vehicle_id: str
    state: VehicleState | None
    ego_xi_m: float
    branched: bool = False
    t_branch_s: float | None = None
    branch: str | None = None
    oracle_branch: str | None = None
    posterior: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Observation:
    """What the AV knows at a planning cycle.

    Attributes:
        t_s: time [s].
        ego: the AV's state.
        ego_u_prev_mps2: the acceleration applied over the last period [m/s^2].
        human: the HV's state (``None``: no HV, or it has left the network).
        human_branched: the HV has passed ``s_br`` (visible from its position).
        t_branch_s: when it passed ``s_br`` [s] (``None`` before).
        branch: the realised branch once the AV can tell it: the HV's policy ``dt_obs``
            after branching, the light's colour from the AV's ``s_br`` on.
        light_red: the light's current state once revealed, ``None`` before.
        oracle_branch: the true branch where the episode has fixed it in advance (merge
            driver type, light colour) — only the Prescient planner may read it.
        humans: every interacting HV, in the scenario's order (``human`` and the fields
            after it are the first one's, as a one-HV planner reads them).
        branch_posterior: the first HV's ``posterior`` (mode inference), ``None`` without.
        oracle_green_at_s: when the world's red light turns green [s], once revealed
            (``None``: not red, or not revealed yet) — only the Prescient planner may
            read it.
    """

    t_s: float
    ego: VehicleState
    ego_u_prev_mps2: float
    human: VehicleState | None = None
    human_branched: bool = False
    t_branch_s: float | None = None
    branch: str | None = None
    light_red: bool | None = None
    oracle_branch: str | None = None
    humans: tuple[HumanObservation, ...] = ()
    branch_posterior: tuple[float, ...] | None = None
    oracle_green_at_s: float | None = None


@dataclass(frozen=True)
class Trajectory:
    """A predicted trajectory on the planner's time grid.

    Attributes:
        t_s: times [s] (absolute).
        xi_m: positions relative to the conflict point [m].
        v_mps: speeds [m/s].
        u_mps2: accelerations [m/s^2] (one fewer than states, or equal when padded).
    """

    t_s: np.ndarray
    xi_m: np.ndarray
    v_mps: np.ndarray
    u_mps2: np.ndarray

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready arrays ``t``, ``s`` (= ``xi``), ``v``, ``u``."""
        return {
            "t": [float(x) for x in self.t_s],
            "s": [float(x) for x in self.xi_m],
            "v": [float(x) for x in self.v_mps],
            "u": [float(x) for x in self.u_mps2],
        }


@dataclass(frozen=True)
class HumanBranchPlan:
    """One HV in one branch of a plan over several HVs.

    Attributes:
        vehicle_id: its SUMO id.
        policy: its policy in the branch.
        order: ``ahead`` (the AV passes first) or ``behind``.
        trajectory: its predicted trajectory (its own conflict frame).
        present: it is on the network.
    """

    vehicle_id: str
    policy: str
    order: str
    trajectory: Trajectory
    present: bool = True

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``t``, ``s``, ``v``, ``u`` as in :class:`Trajectory`)."""
        return {
            "policy": self.policy,
            "order": self.order,
            "present": self.present,
            **self.trajectory.to_dict(),
        }


@dataclass(frozen=True)
class BranchPlan:
    """One branch of a plan: an HV policy with the AV's plan for it.

    Attributes:
        policy: the HV policy (or light colour) of the branch.
        probability: its probability in the objective.
        order: ``ahead`` / ``behind`` (AV relative to the HV) or ``none``.
        av: the AV's planned trajectory.
        hv: the HV's predicted trajectory (``None`` without HV; the first HV's with several).
        humans: with several HVs, each one's policy, order and trajectory in the branch
            (a branch is then a joint scenario, ``policy`` its policies joined by ``/``).
        tied_steps: with several HVs, how many first steps the branch's AV inputs equal
            the first branch's (the observation ties).
    """

    policy: str
    probability: float
    order: str
    av: Trajectory
    hv: Trajectory | None = None
    humans: tuple[HumanBranchPlan, ...] = ()
    tied_steps: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        out = {
            "policy": self.policy,
            "probability": float(self.probability),
            "order": self.order,
            "av": self.av.to_dict(),
            "hv": None if self.hv is None else self.hv.to_dict(),
        }
        if self.humans:
            out["humans"] = {h.vehicle_id: h.to_dict() for h in self.humans}
            out["tied_steps"] = self.tied_steps
        return out


@dataclass(frozen=True)
class Plan:
    """The result of one planning cycle.

    Attributes:
        u0_mps2: the acceleration to apply now [m/s^2].
        status: ``ok``, or why the planner fell back (``fallback: ...``).
        solve_ms: time the cycle took [ms].
        cost: the plan's objective value (``nan`` when not an optimiser).
        branches: every branch's predicted AV and HV trajectories.
        fallback: the input came from the safe fallback, not from the planner.
        info: planner-specific extras (iterations, order combinations tried, ...).
    """

    u0_mps2: float
    status: str = "ok"
    solve_ms: float = 0.0
    cost: float = float("nan")
    branches: tuple[BranchPlan, ...] = ()
    fallback: bool = False
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "u0": float(self.u0_mps2),
            "status": self.status,
            "solve_ms": float(self.solve_ms),
            "cost": None if not np.isfinite(self.cost) else float(self.cost),
            "fallback": self.fallback,
            "branches": [b.to_dict() for b in self.branches],
            "info": self.info,
        }


class Planner(Protocol):
    """Anything that turns an observation into a plan."""

    name: str

    def plan(self, observation: Observation) -> Plan:
        """Plan one cycle."""
        ...


class PlannerWrapper:
    """A planner around another one (mode inference, the safety layer).

    Attributes it does not hold itself (``OWN``) are the inner planner's, read *and*
    written: ``wrapped.deadline_ms = inf`` sets the inner planner's deadline, as it
    would without the wrapper.
    """

    OWN: frozenset[str] = frozenset({"inner", "name"})

    def __init__(self, inner: Planner) -> None:
        self.inner = inner
        self.name = inner.name

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (copying, unpickling)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in type(self).OWN:
            object.__setattr__(self, name, value)
        elif hasattr(self.inner, name):
            setattr(self.inner, name, value)
        else:  # a wrapper's own state missing from OWN would land on the inner planner
            raise AttributeError(
                f"{type(self).__name__}.{name}: neither its own (OWN) nor the inner planner's"
            )

    def __delattr__(self, name: str) -> None:
        if name in type(self).OWN:
            object.__delattr__(self, name)
        else:  # undoing a patch of the inner planner (pytest's monkeypatch does this)
            delattr(self.inner, name)


def innermost(planner: Planner) -> Planner:
    """The planner inside every :class:`PlannerWrapper` around it."""
    while isinstance(planner, PlannerWrapper):
        planner = planner.inner
    return planner


def prepare(planner: Planner, observation: Observation) -> None:
    """Before the clock starts: let the planner solve its first problem untimed.

    Calls the innermost planner's ``prepare(observation)`` where it has one (the tree
    MPC with a finite deadline: :meth:`~sumo_branch.planners.mpc.TreeMpcPlanner.prepare`);
    others need nothing. ``observation`` is the first cycle's, before any HV has
    branched (the wrappers pass such an observation on unchanged).
    """
    method = getattr(innermost(planner), "prepare", None)
    if callable(method):
        method(observation)


def observed_humans(observation: Observation) -> tuple[HumanObservation, ...]:
    """Every HV of an observation; one built from the one-HV fields (``human`` ...)
    where ``humans`` is empty (an observation made for a one-HV planner)."""
    if observation.humans or observation.human is None:
        return observation.humans
    return (
        HumanObservation(
            vehicle_id="human",
            state=observation.human,
            ego_xi_m=observation.ego.xi_m,
            branched=observation.human_branched,
            t_branch_s=observation.t_branch_s,
            branch=observation.branch,
            oracle_branch=observation.oracle_branch,
            posterior=observation.branch_posterior,
        ),
    )
