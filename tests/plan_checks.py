"""The numerical check of a plan against the constraints it claims to satisfy.

Shared by the planner tests on constructed observations (``test_mpc.py``) and the
``sumo-branch plan --json`` tests (``test_cli_plan.py``): bounds, the AV's dynamics
re-integrated with ``models.vehicle.step`` from the observed state, the HV's prediction
re-evaluated with ``models.humans.policy_acceleration``, the paper-form safety expression
of each branch's order at every SUMO step, and the observation ties.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_branch.models.humans import PolicyKind, av_leads, policy_acceleration
from sumo_branch.models.vehicle import step
from sumo_branch.planners.base import BranchPlan, Observation, Plan
from sumo_branch.scenario import Scenario

#: Constraint tolerance [m, m/s, m/s^2]: the planners' feasibility tolerance (1e-4,
#: ``SolverSettings.feasibility_tol`` and ``benchmarks.reference.FEASIBILITY_TOL``).
TOL = 1e-4
#: Re-integration tolerance [m, m/s]: 1e-5, ten times below TOL; the planner's states are
#: the NLP's multiple-shooting variables, equal to the rollout up to the solver tolerance.
STATE_TOL = 1e-5


def safety_margin(scenario: Scenario, order: str, policy: str, xi_a: float, xi_h: float) -> float:
    """The paper-form safety expression of one instant, ``<= 0`` when satisfied [m].

    Args:
        scenario: the scenario (geometry, lengths, ``d_safe``).
        order: ``ahead`` / ``behind`` (AV relative to the HV) or ``none``.
        policy: the branch's HV policy or light colour.
        xi_a: AV position relative to its conflict point [m].
        xi_h: HV position relative to its conflict point [m] (ignored at the light).
    """
    settings = scenario.settings
    ego = settings.ego
    if scenario.kind == "traffic_light":
        return xi_a + 0.5 if policy == "red" else -math.inf  # stop 0.5 m before the line
    human = settings.human
    assert human is not None and scenario.human_conflict is not None
    d_safe = settings.planner.d_safe_m
    if scenario.kind == "driver_type":
        if order == "ahead":
            return xi_h - max(0.0, xi_a - ego.length_m - d_safe)
        return xi_a - max(0.0, xi_h - human.length_m - d_safe)
    if order == "ahead":
        return min(xi_h, scenario.ego_conflict.zone_length_m + ego.length_m - xi_a)
    return min(xi_a, scenario.human_conflict.zone_length_m + human.length_m - xi_h)


def check_plan(plan: Plan, scenario: Scenario, obs: Observation, interaction: bool = True) -> None:
    """Assert that a plan satisfies the constraints it claims to.

    Args:
        plan: the plan (from the API, or rebuilt from JSON by :func:`plan_from_dict`).
        scenario: the scenario it was planned for.
        obs: the observation it was planned from.
        interaction: the HV prediction is interaction-aware.
    """
    assert plan.status == "ok" and not plan.fallback, plan.status
    assert math.isfinite(plan.cost) and plan.solve_ms > 0.0
    settings = scenario.settings
    ego = settings.ego
    dt = settings.planner.dt_s
    n = round(settings.planner.horizon_s / dt)
    k_branch, k_known = plan.info["k_branch"], plan.info["k_known"]
    known = plan.info["phase"] == "known"
    # the plan is a solved combination's (iterations may be 0: a warm start that is
    # already optimal, e.g. Prescient at the light at 1.0 s)
    if not plan.info.get("incumbent_used"):  # the deadline's incumbent is no solve
        chosen = [e for e in plan.info["combinations"] if e["orders"] == plan.info["orders"]]
        assert any(e["cost"] == pytest.approx(plan.cost, rel=1e-9) for e in chosen), chosen
    for branch in plan.branches:
        av = branch.av
        assert len(av.xi_m) == len(av.v_mps) == n + 1 and len(av.u_mps2) == n
        np.testing.assert_allclose(av.t_s, obs.t_s + dt * np.arange(n + 1))
        assert av.u_mps2.min() >= -ego.brake_max_mps2 - TOL
        assert av.u_mps2.max() <= ego.accel_max_mps2 + TOL
        assert av.v_mps.min() >= -TOL and av.v_mps.max() <= ego.v_max_mps + TOL
        s, v = obs.ego.xi_m, obs.ego.v_mps
        assert av.xi_m[0] == pytest.approx(s, abs=STATE_TOL)  # starts where the AV is
        assert av.v_mps[0] == pytest.approx(v, abs=STATE_TOL)
        for k, u in enumerate(av.u_mps2):
            s, v = step(s, v, float(u), dt)
            assert av.xi_m[k + 1] == pytest.approx(s, abs=STATE_TOL)
            assert av.v_mps[k + 1] == pytest.approx(v, abs=STATE_TOL)
        active = not (known and branch.probability == 0.0)
        if scenario.human_conflict is not None:
            _check_human(branch, scenario, obs, k_branch, interaction)
        if active:  # at every SUMO step inside each prediction step
            substeps = round(dt / settings.step_s)
            hv = branch.hv
            for k in range(n):
                for m in range(1, substeps + 1):
                    tau = dt * m / substeps
                    xi_a = _at(av.xi_m[k], av.v_mps[k], av.u_mps2[k], tau)
                    xi_h = 0.0 if hv is None else _at(hv.xi_m[k], hv.v_mps[k], hv.u_mps2[k], tau)
                    margin = safety_margin(scenario, branch.order, branch.policy, xi_a, xi_h)
                    assert margin <= TOL, (branch.policy, branch.order, k, m, margin)
    u0 = plan.branches[0].av.u_mps2
    if not known:  # observation ties: every branch shares the inputs of root + window
        for branch in plan.branches:
            np.testing.assert_allclose(branch.av.u_mps2[:k_known], u0[:k_known], atol=1e-6)
    assert plan.u0_mps2 == pytest.approx(
        max(plan.branches, key=lambda b: b.probability).av.u_mps2[0], abs=1e-6
    )


def _at(xi: float, v: float, u: float, tau_s: float) -> float:
    """Position [m] ``tau_s`` [s] into a step of constant input ``u`` [m/s^2]."""
    return xi + v * tau_s + 0.5 * u * tau_s**2


def _check_human(
    branch: BranchPlan, scenario: Scenario, obs: Observation, k_branch: int, interaction: bool
) -> None:
    """The branch's HV prediction is the HV policy re-evaluated step by step."""
    assert branch.hv is not None and obs.human is not None
    params = scenario.settings.human.driver.params()  # type: ignore[union-attr]
    dt = scenario.settings.planner.dt_s
    policy = {p.name: p for p in scenario.human_policies}[branch.policy]
    before = scenario.human_policy_before
    reacts = interaction and branch.order == "ahead" and policy.kind is PolicyKind.FOLLOW
    s, v = obs.human.xi_m, obs.human.v_mps
    assert branch.hv.xi_m[0] == pytest.approx(s, abs=STATE_TOL)
    assert branch.hv.v_mps[0] == pytest.approx(v, abs=STATE_TOL)
    av = branch.av
    for k in range(len(av.u_mps2)):
        xi_a, v_a = av.xi_m[k], av.v_mps[k]
        active = before if k < k_branch else policy
        ahead = reacts and bool(av_leads(s, xi_a))
        u = float(policy_acceleration(active, params, s, v, xi_a, v_a, dt, av_ahead=ahead))
        assert branch.hv.u_mps2[k] == pytest.approx(u, abs=STATE_TOL)
        s, v = step(s, v, u, dt)
        assert branch.hv.xi_m[k + 1] == pytest.approx(s, abs=STATE_TOL)
        assert branch.hv.v_mps[k + 1] == pytest.approx(v, abs=STATE_TOL)
