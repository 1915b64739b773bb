"""The paper's qualitative claims on our scenarios, in the SUMO loop (issue: Branch MPC).

The single-cycle claims of the traffic light and the three-type merge are in
``test_mpc.py``; here are the ones that need the closed loop: the merge from a standstill
(non-interactive vs interaction-aware; checked on the simulated HV) and the intersection
with fixed vs decision-model probabilities.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from sumo_branch.cosim import run_episode
from sumo_branch.models.humans import av_leads, vehicle_following, velocity_tracking
from sumo_branch.planners import Observation, Plan, make_planner
from sumo_branch.scenario import Scenario, load_scenario
from sumo_branch.single_cycle import plan_at
from tests.conftest import ScriptedPlanner

pytestmark = pytest.mark.sumo

#: Reconstruction tolerance [m/s^2]: the demand is recomputed from the recorded floats
#: with the simulator's own formula, so only rounding separates the two (measured < 1e-12).
DEMAND_TOL = 1e-9


def merge_ahead_violations(scenario: Scenario, records: pd.DataFrame, collision: bool) -> list[str]:
    """What breaks the claim "the AV merges ahead of the HV, and an HV that brakes no harder
    than its courtesy limit keeps ``d_safe`` behind it", on a closed-loop episode's records.

    The plan is made for an HV whose braking is clipped at the limit (paper: "assumes a
    limit to the HV's braking capabilities"), so the claim is about the outcome: the AV
    ends ahead and the bumper gap on the shared lane never drops below ``d_safe``. The
    HV's *unclipped* demand (the raw policy acceleration, recomputed from the recorded
    states with the simulator's own leader rule) is checked to clip to exactly what SUMO
    applied, so the records are the simulated HV's; how far it saturates is reported.

    Args:
        scenario: the merge scenario.
        records: ``run_episode(...).records``.
        collision: the episode's ``summary["collision"]``.

    Returns:
        One line per broken part (empty: the claim holds).
    """
    human = scenario.settings.human
    assert human is not None
    params = human.driver.params()
    limit = params.brake_limit_mps2
    policies = {p.name: p for p in scenario.human_policies}
    both = records.dropna(subset=["human_xi_m"])
    demand = []
    for row in both.itertuples():
        policy = policies.get(row.human_policy, scenario.human_policy_before)
        v_ref = policy.v_ref_mps  # type: ignore[union-attr]
        leads = av_leads(row.human_xi_m, row.ego_xi_m)
        if row.human_policy != "before" and leads:
            gap = row.ego_xi_m - row.human_xi_m
            raw = vehicle_following(row.human_v_mps, v_ref, gap, row.ego_v_mps, params)
        else:
            raw = velocity_tracking(row.human_v_mps, v_ref, params)
        demand.append(float(raw))
        clipped = min(max(float(raw), -limit), params.accel_max_mps2)
        if row.human_v_mps + clipped * scenario.settings.step_s >= 0.0:  # no_reverse idle
            assert clipped == pytest.approx(row.human_u_mps2, abs=DEMAND_TOL), row.t_s
    broken = []
    if collision:
        broken.append("collision")
    last = both.iloc[-1]
    lead_gap = last.ego_xi_m - scenario.settings.ego.length_m - last.human_xi_m
    if lead_gap < 0.0:
        broken.append(f"the AV ends behind the HV (AV front - L_A - HV front = {lead_gap:.2f} m)")
    d_safe = scenario.settings.planner.d_safe_m
    gaps = both["gap_m"].dropna()
    # 1e-3 m: the plan's constraints hold to the solver's 1e-4 m feasibility tolerance
    # (plus SAFETY_MARGIN_M inside), far below a centimetre.
    if len(gaps) and gaps.min() < d_safe - 1e-3:
        broken.append(f"bumper gap {gaps.min():.2f} m < d_safe {d_safe:g} m")
    print(f"HV demand minimum {min(demand):.3f} m/s^2 (limit -{limit:g})")
    return broken


def test_merge_from_standstill_single_cycle_goes_ahead_when_interaction_aware() -> None:
    """The paper's planning cycle at 0 s: non-interactive behind, interaction-aware ahead."""
    cycles = {}
    for interaction in (False, True):
        scenario = load_scenario("merge_standstill", **{"planner.interaction": interaction})
        cycles[interaction] = plan_at(scenario, make_planner("branch", scenario), 0.0)
    blind, aware = cycles[False].plan, cycles[True].plan
    assert blind.status == aware.status == "ok"
    # Non-interactive: the HV keeps 16 m/s (its reference), so the AV goes behind.
    assert [b.order for b in blind.branches] == ["behind"]
    assert np.min(blind.branches[0].hv.u_mps2) == pytest.approx(0.0, abs=1e-6)  # K_v * 0
    # Interaction-aware: it merges ahead, expecting the HV to brake behind it (measured
    # u0 2.55 vs 1.61 m/s^2, cost 320 vs 361, the HV's predicted minimum -4.0 m/s^2).
    assert [b.order for b in aware.branches] == ["ahead"]
    assert aware.u0_mps2 > blind.u0_mps2
    assert aware.cost < blind.cost
    assert np.min(aware.branches[0].hv.u_mps2) < 0.0


def test_merge_from_standstill_interaction_aware_goes_ahead() -> None:
    """Closed loop, Branch MPC, interaction-aware: the AV ends ahead of the HV, no
    collision, and the simulated HV (braking no harder than its limit) stays d_safe back."""
    scenario = load_scenario("merge_standstill")
    assert scenario.settings.planner.interaction
    result = run_episode(scenario, make_planner("branch", scenario))
    assert merge_ahead_violations(scenario, result.records, result.summary["collision"]) == []


def test_the_merge_claim_rejects_a_reckless_cut_in() -> None:
    """The check above fails for an AV that cuts in where the HV cannot make room: it
    waits 1.5 s on the ramp, then floors it into the merge, ignoring the HV, whose
    courtesy braking limit is 2 m/s^2 here (the HV yields to it, as the prediction
    assumes, but no harder than that): they collide (measured minimum gap -5.0 m; with
    the shipped 4 m/s^2 the HV makes room, minimum gap 16.5 m)."""
    scenario = load_scenario("merge_standstill", **{"human.driver.brake_limit_mps2": 2.0})
    accel = scenario.settings.ego.accel_max_mps2
    result = run_episode(scenario, ScriptedPlanner(lambda t_s: accel if t_s >= 1.5 else 0.0))
    broken = merge_ahead_violations(scenario, result.records, result.summary["collision"])
    print(broken)
    assert "collision" in broken, broken


def _cycles_before_branching(fixed: bool) -> list[tuple[Observation, Plan]]:
    scenario = load_scenario("intersection", **{"planner.fixed_probabilities": fixed})
    cycles: list[tuple[Observation, Plan]] = []

    def keep(observation: Observation, plan: Plan) -> None:
        if not observation.human_branched:
            cycles.append((observation, plan))

    run_episode(scenario, make_planner("branch", scenario), stop_at_s=4.0, on_plan=keep)
    return cycles


def test_intersection_decision_model_makes_the_av_assertive() -> None:
    """Measured (15 cycles before the HV decides at ~3 s):

    - fixed 0.5 / 0.5: P_stop 0.5 at every cycle; the AV's speed 10.0 -> at most 10.18 ->
      9.88 m/s, below its v_ref of 12 m/s throughout (it hedges);
    - decision model: P_stop 0.688 at cycle 0 (orders behind / ahead), 0.803 from cycle 1
      on, when the AV commits to going first in both branches, then 0.803-0.804 (never
      lower) up to the branching; the AV's speed rises at every cycle, 10.0 -> 13.57 m/s,
      past v_ref (it speeds up to show intent).
    """
    scenario = load_scenario("intersection")
    v_ref = scenario.settings.ego.v_ref_mps
    fixed = _cycles_before_branching(fixed=True)
    model = _cycles_before_branching(fixed=False)
    assert len(fixed) == len(model)  # the HV's pi_before ignores the AV: same branching time
    v_fixed = np.array([o.ego.v_mps for o, _ in fixed])
    v_model = np.array([o.ego.v_mps for o, _ in model])
    p_stop = np.array(
        [next(b.probability for b in p.branches if b.policy == "stop") for _, p in model]
    )
    print("v fixed", np.round(v_fixed, 3), "v model", np.round(v_model, 3))
    print("P_stop", np.round(p_stop, 4))
    # Fixed probabilities: the AV hedges, below v_ref at every cycle.
    assert all(p.branches[0].probability == pytest.approx(0.5) for _, p in fixed)
    assert v_fixed.max() < v_ref
    # Decision model: faster at every cycle than with fixed probabilities, faster at every
    # cycle than the one before, and past v_ref before the HV decides.
    assert (v_model >= v_fixed).all() and (np.diff(v_model) > 0.0).all()
    assert v_model[-1] > v_ref
    # P_stop > 0.5 at every cycle; it jumps when the AV commits to ahead in every branch
    # and never falls back below that value (to the feasibility tolerance 1e-4).
    assert (p_stop > 0.5).all()
    commits = [i for i, (_, p) in enumerate(model) if set(p.info["orders"]) == {"ahead"}]
    assert commits, [p.info["orders"] for _, p in model]
    first = commits[0]
    assert commits == list(range(first, len(model)))  # and stays committed
    assert first > 0 and p_stop[first] > p_stop[:first].max()
    assert (p_stop[first:] >= p_stop[first] - 1e-4).all()
    for _, plan in model:
        assert sum(b.probability for b in plan.branches) == pytest.approx(1.0)


def test_the_realised_branch_predicts_the_simulated_hv_input() -> None:
    """Every cycle after the HV's decision: the realised branch's first predicted HV input
    is the input the simulated HV applies from that state (the same policy, one leader
    rule). Merge, Contingency MPC, the study episode merge_driver_types paper seed 2.

    Until the second warm start (``SolverSettings.unnudged_start``) this episode broke
    it: the AV drove alongside the fast HV, 0.06-0.53 m ahead for 2.4 s while braking
    to get behind, and the simulated HV followed it (``av_leads``) where the behind
    order's prediction holds the HV fixed (cost 313). The mismatch can still arise in
    that situation (the behind order's HV never reacts, which bounds and pruning rely
    on); from the cheaper start the AV no longer ends up there (cost 30.2)."""
    scenario = load_scenario(
        "merge", **{"ego.depart_speed_mps": 12.490172, "human.depart_speed_mps": 11.70919}
    )
    cycles: list[tuple[Observation, Plan]] = []
    result = run_episode(
        scenario,
        make_planner("contingency", scenario),
        seed=2,
        on_plan=lambda observation, plan: cycles.append((observation, plan)),
    )
    applied = result.records.set_index(result.records.t_s.round(6))["human_u_mps2"]
    realised = result.summary["hv_decision"]
    wrong = []
    for observation, plan in cycles:
        if not observation.human_branched or plan.fallback:
            continue
        branch = next(b for b in plan.branches if b.policy == realised)
        simulated = float(applied.loc[round(observation.t_s, 6)])
        if abs(branch.hv.u_mps2[0] - simulated) > 1e-6:
            wrong.append((round(observation.t_s, 1), branch.order, branch.hv.u_mps2[0], simulated))
    print(wrong)
    assert wrong == []
