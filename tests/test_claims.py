"""The paper's qualitative claims on our scenarios, in the SUMO loop (issue: Branch MPC).

The single-cycle claims of the traffic light and the three-type merge are in
``test_mpc.py``; here are the ones that need the closed loop up to a cycle: the merge from
a standstill (non-interactive vs interaction-aware) and the intersection with fixed vs
decision-model probabilities.
"""

from __future__ import annotations

import numpy as np
import pytest

from sumo_branch.cosim import run_episode
from sumo_branch.planners import Observation, Plan, make_planner
from sumo_branch.scenario import load_scenario
from sumo_branch.single_cycle import plan_at

pytestmark = pytest.mark.sumo


def test_merge_from_standstill_interaction_aware_goes_ahead() -> None:
    cycles = {}
    for interaction in (False, True):
        scenario = load_scenario("merge_standstill", **{"planner.interaction": interaction})
        cycles[interaction] = plan_at(scenario, make_planner("branch", scenario), 0.0)
    blind, aware = cycles[False].plan, cycles[True].plan
    assert blind.status == aware.status == "ok"
    # Non-interactive: the HV keeps 16 m/s, so the AV waits for it and goes behind.
    assert [b.order for b in blind.branches] == ["behind"]
    assert np.min(blind.branches[0].hv.u_mps2) == pytest.approx(0.0, abs=1e-6)
    # Interaction-aware: it merges ahead, expecting the HV to adapt ...
    assert [b.order for b in aware.branches] == ["ahead"]
    assert aware.u0_mps2 > blind.u0_mps2 + 0.5
    assert aware.cost < blind.cost
    # ... by braking, but no harder than the courtesy limit.
    limit = scenario.settings.human.driver.brake_limit_mps2
    hv_u = aware.branches[0].hv.u_mps2
    assert hv_u.min() < -1.0
    assert hv_u.min() >= -limit - 1e-6


def _cycles_before_branching(fixed: bool) -> list[tuple[Observation, Plan]]:
    scenario = load_scenario("intersection", **{"planner.fixed_probabilities": fixed})
    cycles: list[tuple[Observation, Plan]] = []

    def keep(observation: Observation, plan: Plan) -> None:
        if not observation.human_branched:
            cycles.append((observation, plan))

    run_episode(scenario, make_planner("branch", scenario), stop_at_s=4.0, on_plan=keep)
    return cycles


def test_intersection_decision_model_makes_the_av_assertive() -> None:
    fixed = _cycles_before_branching(fixed=True)
    model = _cycles_before_branching(fixed=False)
    assert len(fixed) >= 10 and len(model) >= 10
    v0 = fixed[0][0].ego.v_mps
    v_fixed = max(o.ego.v_mps for o, _ in fixed)
    v_model = max(o.ego.v_mps for o, _ in model)
    # Fixed 0.5 / 0.5: the AV hedges and does not speed up before the HV decides.
    assert v_fixed <= v0 + 0.5
    assert all(p.branches[0].probability == pytest.approx(0.5) for _, p in fixed)
    # Decision model: it speeds up to show intent ...
    assert v_model >= v_fixed + 1.5
    # ... and the predicted probability that the HV stops rises above 0.5.
    p_stop = [next(b.probability for b in p.branches if b.policy == "stop") for _, p in model]
    assert all(p > 0.5 for p in p_stop[1:])
    assert p_stop[-1] > p_stop[0]
    for _, plan in model:
        assert sum(b.probability for b in plan.branches) == pytest.approx(1.0)
