"""Tree MPC planners on constructed observations (no SUMO).

Every returned plan is checked numerically against its own constraints: bounds, the AV's
dynamics re-integrated with ``models.vehicle.step``, the HV's prediction re-evaluated
with ``models.humans.policy_acceleration``, the safety constraint of each branch's order
and the observation ties. Then the paper's single-cycle claims (traffic light, merge),
order optimality and the fallback.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_branch.agents import HumanAgent
from sumo_branch.models.humans import PolicyKind, policy_acceleration
from sumo_branch.models.vehicle import step
from sumo_branch.planners import Observation, Plan, VehicleState, make_planner, planner_names
from sumo_branch.planners.mpc import CONFIGS, TreeMpcPlanner
from sumo_branch.scenario import Scenario, load_scenario

TOL = 1e-4


@pytest.fixture(scope="module")
def merge() -> Scenario:
    return load_scenario("merge")


@pytest.fixture(scope="module")
def intersection() -> Scenario:
    return load_scenario("intersection")


@pytest.fixture(scope="module")
def light() -> Scenario:
    return load_scenario("traffic_light")


def _xi_br_human(scenario: Scenario) -> float:
    return scenario.settings.human.s_br_m - scenario.human_conflict.s_conflict_m  # type: ignore[union-attr]


def _xi_br_light(scenario: Scenario) -> float:
    return scenario.settings.decision.s_br_m - scenario.ego_conflict.s_conflict_m  # type: ignore[union-attr]


def merge_before_branching(scenario: Scenario, **changes: object) -> Observation:
    """One cycle before s_br: the HV reaches it within the period; the AV 5 m behind it."""
    xi_h = _xi_br_human(scenario) - 0.5 * 12.0 * scenario.settings.planner.period_s
    fields: dict[str, object] = {
        "t_s": 3.0,
        "ego": VehicleState(xi_h - 5.0, 12.0),
        "ego_u_prev_mps2": 0.0,
        "human": VehicleState(xi_h, 12.0),
    }
    fields.update(changes)
    return Observation(**fields)  # type: ignore[arg-type]


def light_before_branching(scenario: Scenario) -> Observation:
    """One cycle before s_br: the AV at v_ref reaches s_br within the period."""
    v = scenario.settings.ego.v_ref_mps
    xi = _xi_br_light(scenario) - 0.5 * v * scenario.settings.planner.period_s
    return Observation(t_s=2.0, ego=VehicleState(xi, v), ego_u_prev_mps2=0.0)


def intersection_start(scenario: Scenario) -> Observation:
    """The scenario's initial states."""
    ego, human = scenario.settings.ego, scenario.settings.human
    assert human is not None and scenario.human_conflict is not None
    return Observation(
        t_s=0.0,
        ego=VehicleState(
            ego.depart_pos_m - scenario.ego_conflict.s_conflict_m, ego.depart_speed_mps
        ),
        ego_u_prev_mps2=0.0,
        human=VehicleState(
            human.depart_pos_m - scenario.human_conflict.s_conflict_m, human.depart_speed_mps
        ),
    )


# -- the numerical check of a plan ----------------------------------------------------
def safety_margin(scenario: Scenario, order: str, policy: str, xi_a: float, xi_h: float) -> float:
    """The paper-form safety expression of one step, ``<= 0`` when satisfied."""
    settings = scenario.settings
    ego = settings.ego
    if scenario.kind == "traffic_light":
        return xi_a + 0.5 if policy == "red" else -math.inf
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
    """Assert that a plan satisfies the constraints it claims to."""
    assert plan.status == "ok" and not plan.fallback, plan.status
    assert math.isfinite(plan.cost) and plan.solve_ms > 0.0
    settings = scenario.settings
    ego = settings.ego
    dt = settings.planner.dt_s
    n = round(settings.planner.horizon_s / dt)
    k_branch, k_known = plan.info["k_branch"], plan.info["k_known"]
    known = plan.info["phase"] == "known"
    assert plan.info["combinations"] and plan.info["iterations"] > 0
    for branch in plan.branches:
        av = branch.av
        assert len(av.xi_m) == len(av.v_mps) == n + 1 and len(av.u_mps2) == n
        np.testing.assert_allclose(av.t_s, obs.t_s + dt * np.arange(n + 1))
        assert av.u_mps2.min() >= -ego.brake_max_mps2 - TOL
        assert av.u_mps2.max() <= ego.accel_max_mps2 + TOL
        assert av.v_mps.min() >= -TOL and av.v_mps.max() <= ego.v_max_mps + TOL
        s, v = obs.ego.xi_m, obs.ego.v_mps
        for k, u in enumerate(av.u_mps2):
            s, v = step(s, v, float(u), dt)
            assert av.xi_m[k + 1] == pytest.approx(s, abs=1e-5)
            assert av.v_mps[k + 1] == pytest.approx(v, abs=1e-5)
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
    """Position ``tau`` into a step of constant input."""
    return xi + v * tau_s + 0.5 * u * tau_s**2


def _check_human(branch, scenario: Scenario, obs: Observation, k_branch: int, interaction: bool):
    assert branch.hv is not None and obs.human is not None
    params = scenario.settings.human.driver.params()  # type: ignore[union-attr]
    dt = scenario.settings.planner.dt_s
    policy = {p.name: p for p in scenario.human_policies}[branch.policy]
    before = scenario.human_policy_before
    reacts = interaction and branch.order == "ahead" and policy.kind is PolicyKind.FOLLOW
    s, v = obs.human.xi_m, obs.human.v_mps
    av = branch.av
    for k in range(len(av.u_mps2)):
        xi_a, v_a = av.xi_m[k], av.v_mps[k]
        active = before if k < k_branch else policy
        u = float(
            policy_acceleration(active, params, s, v, xi_a, v_a, dt, av_ahead=reacts and xi_a >= s)
        )
        assert branch.hv.u_mps2[k] == pytest.approx(u, abs=1e-5)
        s, v = step(s, v, u, dt)
        assert branch.hv.xi_m[k + 1] == pytest.approx(s, abs=1e-5)
        assert branch.hv.v_mps[k + 1] == pytest.approx(v, abs=1e-5)


# -- registry and configuration -------------------------------------------------------
def test_registered_as_configurations_of_one_planner(light: Scenario) -> None:
    names = planner_names()
    for name in ("branch", "robust", "prescient", "contingency"):
        assert name in names
        planner = make_planner(name, light)
        assert isinstance(planner, TreeMpcPlanner) and planner.name == name
        assert planner.config is CONFIGS[name]
    off = light.with_overrides(
        **{"planner.interaction": False, "planner.fixed_probabilities": True}
    )
    planner = make_planner("branch", off)
    assert planner.interaction is False and planner.fixed_probabilities is True  # type: ignore[attr-defined]


# -- traffic light: the paper's single planning cycle ---------------------------------
def test_traffic_light_single_cycle(light: Scenario) -> None:
    obs = light_before_branching(light)
    plans = {
        name: make_planner(name, light).plan(obs) for name in ("branch", "robust", "contingency")
    }
    for plan in plans.values():
        check_plan(plan, light, obs)
        assert plan.info["k_branch"] == 1
    brake = light.settings.ego.comfort_brake_mps2

    def by_policy(plan: Plan) -> dict[str, object]:
        return {b.policy: b for b in plan.branches}

    # Robust: one velocity profile, a stop before the line
    robust = by_policy(plans["robust"])
    np.testing.assert_allclose(robust["green"].av.u_mps2, robust["red"].av.u_mps2, atol=1e-6)
    stop = robust["red"].av
    assert stop.xi_m[-1] + stop.v_mps[-1] ** 2 / (2 * brake) <= -0.5 + TOL
    assert plans["robust"].u0_mps2 < -1.0
    # Contingency: the nominal green plan keeps v_ref, the red contingency brakes harder
    contingency = by_policy(plans["contingency"])
    v_ref = light.settings.ego.v_ref_mps
    assert abs(plans["contingency"].u0_mps2) < 0.05
    assert contingency["green"].av.v_mps.min() > v_ref - 0.1
    red_c = -contingency["red"].av.u_mps2.min()
    assert red_c > 3.0
    # Branch: slows down now; its red branch brakes more gently than Contingency's
    branch = by_policy(plans["branch"])
    assert plans["branch"].u0_mps2 < plans["contingency"].u0_mps2 - 0.5
    red_b = -branch["red"].av.u_mps2.min()
    assert red_b < red_c
    assert plans["branch"].info["branch_costs"][1] < plans["contingency"].info["branch_costs"][1]


def test_traffic_light_known_red_stops_and_green_cruises(light: Scenario) -> None:
    planner = make_planner("branch", light)
    xi = _xi_br_light(light) + 1.0
    red = Observation(
        t_s=3.0,
        ego=VehicleState(xi, 12.0),
        ego_u_prev_mps2=0.0,
        human_branched=True,
        t_branch_s=2.9,
        branch="red",
        light_red=True,
    )
    plan = planner.plan(red)
    check_plan(plan, light, red)
    assert [b.probability for b in plan.branches] == [0.0, 1.0]
    assert len(plan.info["combinations"]) == 1
    turned_green = Observation(
        t_s=3.2,
        ego=VehicleState(xi + 2.3, 11.5),
        ego_u_prev_mps2=plan.u0_mps2,
        human_branched=True,
        t_branch_s=2.9,
        branch="red",
        light_red=False,
    )
    plan = planner.plan(turned_green)
    check_plan(plan, light, turned_green)
    assert [b.probability for b in plan.branches] == [1.0, 0.0]
    green = plan.branches[0].av
    assert green.xi_m[-1] > 50.0 and green.v_mps[-1] > 11.5  # through the line, back to v_ref


# -- merge: the paper's multi-modality cycle ------------------------------------------
def test_merge_branch_squeezes_between_policies_robust_goes_behind_all(merge: Scenario) -> None:
    obs = merge_before_branching(merge)
    branch = make_planner("branch", merge).plan(obs)
    robust = make_planner("robust", merge).plan(obs)
    check_plan(branch, merge, obs)
    check_plan(robust, merge, obs)
    assert branch.info["phase"] == "before" and branch.info["k_branch"] == 1
    assert len(branch.info["combinations"]) == 8
    orders = {b.policy: b.order for b in branch.branches}
    assert orders == {"fast": "behind", "keep": "behind", "slow": "ahead"}
    assert {b.order for b in robust.branches} == {"behind"}
    assert branch.cost < robust.cost
    assert [b.probability for b in branch.branches] == pytest.approx([0.3, 0.4, 0.3])


@pytest.mark.parametrize("scenario_name", ["merge", "intersection"])
def test_returned_orders_are_the_best_combination(scenario_name: str) -> None:
    scenario = load_scenario(scenario_name)
    if scenario_name == "merge":
        obs = merge_before_branching(scenario)
    else:
        obs = intersection_start(scenario)
    plan = TreeMpcPlanner(scenario, CONFIGS["branch"]).plan(obs)
    check_plan(plan, scenario, obs)
    solved = 0
    for orders in TreeMpcPlanner(scenario, CONFIGS["branch"]).combinations:
        alone = TreeMpcPlanner(scenario, CONFIGS["branch"], combinations=[orders]).plan(obs)
        if alone.fallback:
            continue
        solved += 1
        check_plan(alone, scenario, obs)
        assert plan.cost <= alone.cost + 1e-6 * max(1.0, abs(alone.cost)), orders
        if tuple(b.order for b in alone.branches) == tuple(plan.info["orders"]):
            assert plan.cost == pytest.approx(alone.cost, rel=1e-6)
    assert solved >= 2


def test_merge_known_branch_keeps_only_it(merge: Scenario) -> None:
    xi_h = _xi_br_human(merge) + 10.0
    obs = Observation(
        t_s=5.0,
        ego=VehicleState(xi_h - 6.0, 12.0),
        ego_u_prev_mps2=0.0,
        human=VehicleState(xi_h, 12.0),
        human_branched=True,
        t_branch_s=4.0,
        branch="keep",
    )
    plan = make_planner("branch", merge).plan(obs)
    check_plan(plan, merge, obs)
    assert plan.info["phase"] == "known"
    assert [b.probability for b in plan.branches] == [0.0, 1.0, 0.0]
    assert len(plan.info["combinations"]) == 2  # only the realised branch's order varies
    for b in plan.branches:  # the inactive branches are tied to the realised one
        np.testing.assert_allclose(b.av.u_mps2, plan.branches[1].av.u_mps2, atol=1e-6)


def test_merge_observation_window(merge: Scenario) -> None:
    xi_h = _xi_br_human(merge) + 3.0
    obs = Observation(
        t_s=4.2,
        ego=VehicleState(xi_h - 5.0, 12.0),
        ego_u_prev_mps2=0.0,
        human=VehicleState(xi_h, 12.0),
        human_branched=True,
        t_branch_s=4.0,
    )
    plan = make_planner("contingency", merge).plan(obs)
    check_plan(plan, merge, obs)
    assert plan.info["phase"] == "observing"
    assert plan.info["k_branch"] == 0 and plan.info["k_known"] == 2  # 0.4 s left of 0.6 s
    weights = {b.policy: b.probability for b in plan.branches}
    assert weights == {"fast": 1e-3, "keep": 1.0, "slow": 1e-3}  # nominal: most probable


def test_prescient_uses_the_oracle(merge: Scenario) -> None:
    obs = merge_before_branching(merge, oracle_branch="slow")
    plan = make_planner("prescient", merge).plan(obs)
    check_plan(plan, merge, obs)  # includes pi_before until k_branch, then pi^slow
    assert plan.info["phase"] == "known" and plan.info["k_branch"] == 1
    assert {b.policy: b.probability for b in plan.branches}["slow"] == 1.0
    assert {b.policy: b.order for b in plan.branches}["slow"] == "ahead"


def test_interaction_switch(merge: Scenario) -> None:
    """Interaction-aware: the HV that the AV is ahead of yields; non-interactive: never."""
    obs = merge_before_branching(merge)
    obs = Observation(obs.t_s, VehicleState(obs.human.xi_m + 1.0, 12.0), 0.0, obs.human)
    ahead = [("ahead", "ahead", "ahead")]
    aware = TreeMpcPlanner(merge, CONFIGS["branch"], interaction=True, combinations=ahead)
    blind = TreeMpcPlanner(merge, CONFIGS["branch"], interaction=False, combinations=ahead)
    plan_aware, plan_blind = aware.plan(obs), blind.plan(obs)
    check_plan(plan_aware, merge, obs, interaction=True)
    check_plan(plan_blind, merge, obs, interaction=False)
    fast_aware, fast_blind = plan_aware.branches[0].hv, plan_blind.branches[0].hv
    assert fast_aware.u_mps2.min() < -1.0  # brakes behind the AV (within its courtesy bound)
    assert fast_aware.u_mps2.min() >= -merge.settings.human.driver.brake_limit_mps2 - TOL
    assert fast_blind.u_mps2.min() >= 0.0  # blind to the AV: speeds up to 15 m/s
    assert fast_aware.xi_m[-1] < fast_blind.xi_m[-1] - 5.0
    # the AV that knows the HV yields merges ahead far more cheaply
    assert plan_aware.cost < 0.2 * plan_blind.cost


# -- intersection: decision-model probabilities --------------------------------------
def test_intersection_probabilities_follow_the_decision_model(intersection: Scenario) -> None:
    obs = intersection_start(intersection)
    plan = make_planner("branch", intersection).plan(obs)
    check_plan(plan, intersection, obs)
    p = {b.policy: b.probability for b in plan.branches}
    assert p["cross"] + p["stop"] == pytest.approx(1.0)
    # the NLP's P_cross equals the simulator's on the predicted states at the branching
    k = plan.info["k_branch"]
    av, hv = plan.branches[0].av, plan.branches[0].hv
    agent = HumanAgent(intersection, 0.0)
    expected = agent.crossing_probability(hv.xi_m[k], hv.v_mps[k], av.xi_m[k], av.v_mps[k])
    assert p["cross"] == pytest.approx(expected, abs=1e-6)
    fixed = intersection.with_overrides(**{"planner.fixed_probabilities": True})
    plan_fixed = make_planner("branch", fixed).plan(obs)
    check_plan(plan_fixed, fixed, obs)
    assert [b.probability for b in plan_fixed.branches] == pytest.approx([0.5, 0.5])
    # assertive: the decision model lets the AV make crossing less likely, at lower cost
    assert p["cross"] < 0.5 and plan.cost < plan_fixed.cost


# -- failures -------------------------------------------------------------------------
def test_infeasible_start_gives_braking_fallback(intersection: Scenario) -> None:
    inside = Observation(
        t_s=6.0, ego=VehicleState(3.0, 6.0), ego_u_prev_mps2=0.0, human=VehicleState(3.0, 6.0)
    )
    plan = make_planner("branch", intersection).plan(inside)
    assert plan.fallback and plan.status.startswith("fallback: ")
    assert plan.status != "fallback: " and plan.info["fallback"] == "comfortable braking"
    assert plan.u0_mps2 == -intersection.settings.ego.comfort_brake_mps2
    assert all(c["status"] != "Solve_Succeeded" for c in plan.info["combinations"])


def test_failure_after_a_feasible_plan_shifts_it(intersection: Scenario) -> None:
    planner = make_planner("branch", intersection)
    first = intersection_start(intersection)
    good = planner.plan(first)
    assert not good.fallback
    bad = Observation(
        t_s=first.t_s + intersection.settings.planner.period_s,
        ego=VehicleState(3.0, 6.0),
        ego_u_prev_mps2=good.u0_mps2,
        human=VehicleState(3.0, 6.0),
    )
    plan = planner.plan(bad)
    assert plan.fallback and "shifted" in plan.info["fallback"]
    likeliest = max(good.branches, key=lambda b: b.probability)
    assert plan.u0_mps2 == pytest.approx(likeliest.av.u_mps2[1])
    # a second failure in a row: the previous plan was a fallback, so brake
    later = Observation(
        t_s=bad.t_s + 0.2,
        ego=VehicleState(4.0, 6.0),
        ego_u_prev_mps2=plan.u0_mps2,
        human=VehicleState(4.0, 6.0),
    )
    assert planner.plan(later).info["fallback"] == "comfortable braking"


def test_plan_never_raises(light: Scenario) -> None:
    planner = make_planner("branch", light)
    odd = Observation(t_s=0.0, ego=VehicleState(-50.0, 10.0), ego_u_prev_mps2=0.0, branch="blue")
    plan = planner.plan(odd)
    assert plan.fallback and "ValueError" in plan.status
    nan = Observation(t_s=0.0, ego=VehicleState(float("nan"), 10.0), ego_u_prev_mps2=0.0)
    assert planner.plan(nan).fallback


@pytest.mark.parametrize("scenario_name", ["merge", "intersection"])
def test_without_an_observed_hv_the_av_drives_freely(scenario_name: str) -> None:
    """The HV has left (or is not observed): constraints relaxed, one combination."""
    scenario = load_scenario(scenario_name)
    for branched in (False, True):
        obs = Observation(
            t_s=10.0,
            ego=VehicleState(20.0, 11.0),
            ego_u_prev_mps2=0.0,
            human=None,
            human_branched=branched,
            t_branch_s=4.0 if branched else None,
        )
        plan = make_planner("branch", scenario).plan(obs)
        assert plan.status == "ok", plan.status
        assert len(plan.info["combinations"]) == 1
        assert all(b.hv is None for b in plan.branches)
        assert plan.u0_mps2 > 0.0  # back towards v_ref


# -- the fast route: pruning, bounds, one-branch reduction, SQP vs Ipopt -----------------
def _relaxations_of(planner: TreeMpcPlanner, obs: Observation):
    from sumo_branch.planners.mpc.pruning import OrderRelaxations

    cycle = planner._cycle(obs, planner._branching_estimate(obs))
    return cycle, OrderRelaxations(planner.spec, cycle.values, 1e-4)


@pytest.mark.parametrize("scenario_name", ["merge", "intersection", "traffic_light"])
def test_relaxed_bounds_are_the_safety_rows_solved_for_the_av(scenario_name: str) -> None:
    """``lower <= xi_A <= upper`` iff the row holds (an HV that does not react)."""
    from sumo_branch.planners.mpc.problem import SAFETY_MARGIN_M, order_constraint
    from sumo_branch.planners.mpc.pruning import _position_bounds

    scenario = load_scenario(scenario_name)
    spec = TreeMpcPlanner(scenario, CONFIGS["branch"]).spec
    rng = np.random.default_rng(1)
    tol = 1e-4
    orders = ("none",) if scenario_name == "traffic_light" else ("ahead", "behind")
    for order in orders:
        for branch in spec.branches:
            xi_a = rng.uniform(-40.0, 40.0, 400)
            xi_h = rng.uniform(-40.0, 40.0, 400)
            lower, upper = _position_bounds(spec, order, branch, xi_h, tol, SAFETY_MARGIN_M)
            for a, h, lo, hi in zip(xi_a, xi_h, lower, upper, strict=True):
                row = order_constraint(spec, order, branch, a, h)
                holds = True if row is None else row + SAFETY_MARGIN_M <= tol
                assert holds == (lo <= a <= hi), (order, branch, a, h, lo, hi)


def test_extreme_profiles_bound_every_admissible_trajectory(merge: Scenario) -> None:
    planner = TreeMpcPlanner(merge, CONFIGS["branch"])
    obs = merge_before_branching(merge)
    _cycle, relaxations = _relaxations_of(planner, obs)
    spec = planner.spec
    taus = spec.dt_s * np.arange(1, spec.substeps + 1) / spec.substeps
    greedy, braking = relaxations.greedy.positions(taus), relaxations.braking.positions(taus)
    rng = np.random.default_rng(2)
    for _ in range(50):
        xi, v = obs.ego.xi_m, obs.ego.v_mps
        for k in range(spec.n_steps):
            u = rng.uniform(-spec.brake_max_mps2, spec.accel_max_mps2)
            u = min(max(u, -v / spec.dt_s), (spec.v_max_mps - v) / spec.dt_s)
            at = xi + v * taus + 0.5 * u * taus**2
            assert (at <= greedy[k] + 1e-9).all() and (at >= braking[k] - 1e-9).all()
            xi, v = step(xi, v, u, spec.dt_s)


@pytest.mark.parametrize("scenario_name", ["merge", "intersection"])
def test_pruning_and_bounds_never_drop_a_better_combination(scenario_name: str) -> None:
    """A pruned combination does not solve alone; a bounded one solves no better."""
    from sumo_branch.planners.mpc.problem import AHEAD
    from sumo_branch.planners.mpc.solver import IPOPT, SQP

    scenario = load_scenario(scenario_name)
    if scenario_name == "merge":
        obs = merge_before_branching(scenario)
    else:
        obs = intersection_start(scenario)
    planner = TreeMpcPlanner(scenario, CONFIGS["branch"])
    plan = planner.plan(obs)
    cycle = planner.last_cycle
    statuses = [entry["status"].split(":")[0] for entry in plan.info["combinations"]]
    assert "pruned" in statuses or "bounded" in statuses
    for entry in plan.info["combinations"]:
        orders = tuple(entry["orders"])
        if entry["status"].startswith("pruned"):  # no solver finds a feasible point
            problem = planner.problem(orders)
            for shared in (AHEAD, None):
                w = planner.order_guess(orders, cycle.tree.k_known, shared)
                for method in (SQP, IPOPT):
                    result = problem.solve(cycle.p, problem.rollout(w, cycle.p), method)
                    assert not result.success, (orders, method, result.status)
        elif entry["status"].startswith("bounded"):  # alone: no incumbent, no bound
            bound = float(entry["status"].split()[1])
            alone = TreeMpcPlanner(scenario, CONFIGS["branch"], combinations=[orders])
            result = alone.plan(obs)
            if not result.fallback:
                assert result.cost >= bound - 1e-6 * max(1.0, abs(bound)), orders
                assert result.cost >= plan.cost - 1e-6 * max(1.0, abs(plan.cost)), orders


def test_sqp_and_ipopt_routes_give_the_same_plans(merge: Scenario, intersection: Scenario) -> None:
    from sumo_branch.planners.mpc.solver import SolverSettings

    cases = [
        (merge, merge_before_branching(merge)),
        (intersection, intersection_start(intersection)),
        (load_scenario("traffic_light"), light_before_branching(load_scenario("traffic_light"))),
    ]
    for scenario, obs in cases:
        fast = TreeMpcPlanner(scenario, CONFIGS["branch"]).plan(obs)
        robust = TreeMpcPlanner(
            scenario, CONFIGS["branch"], solver_settings=SolverSettings(method="ipopt")
        ).plan(obs)
        assert fast.info["orders"] == robust.info["orders"]
        assert fast.u0_mps2 == pytest.approx(robust.u0_mps2, abs=1e-4)
        assert fast.cost == pytest.approx(robust.cost, rel=1e-6)


def test_known_branch_reduction_equals_the_whole_tree(merge: Scenario) -> None:
    """The one-branch problem of the realised branch, expanded, solves the whole tree."""
    from sumo_branch.planners.mpc.solver import IPOPT

    xi_h = _xi_br_human(merge) + 10.0
    obs = Observation(
        t_s=5.0,
        ego=VehicleState(xi_h - 6.0, 12.0),
        ego_u_prev_mps2=0.0,
        human=VehicleState(xi_h, 12.0),
        human_branched=True,
        t_branch_s=4.0,
        branch="keep",
    )
    planner = TreeMpcPlanner(merge, CONFIGS["branch"])
    plan = planner.plan(obs)
    cycle = planner.last_cycle
    orders = tuple(plan.info["orders"])
    full = planner.problem(orders)
    u = np.column_stack([b.av.u_mps2 for b in plan.branches])
    result = full.solve(cycle.p, full.rollout(u, cycle.p), IPOPT)
    assert result.success
    assert result.f == pytest.approx(plan.cost, rel=1e-6)
    solved_u0 = full.predict(result.x, cycle.p).u[0, cycle.tree.anchor]
    assert solved_u0 == pytest.approx(plan.u0_mps2, abs=1e-4)


def _failing_sqp(monkeypatch: pytest.MonkeyPatch, calls: list[str]) -> None:
    """Make every SQP solve fail (as an infeasible start would); record the methods."""
    from dataclasses import replace as dc_replace

    from sumo_branch.planners.mpc import problem as problem_module
    from sumo_branch.planners.mpc.solver import IPOPT

    solve = problem_module.TreeProblem.solve

    def failing(self, p, x0, method=IPOPT, *args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(method)
        result = solve(self, p, x0, method, *args, **kwargs)
        if method != IPOPT:
            return dc_replace(result, success=False, status="Maximum_Iterations_Exceeded")
        return result

    monkeypatch.setattr(problem_module.TreeProblem, "solve", failing)


def test_ipopt_rescues_a_cycle_sqp_cannot_solve(
    merge: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With no combination solved by SQP, the second pass solves them with Ipopt and the
    plan is the Ipopt route's (same orders, same first input)."""
    from sumo_branch.planners.mpc.solver import IPOPT, SolverSettings

    obs = merge_before_branching(merge)
    reference = TreeMpcPlanner(
        merge, CONFIGS["branch"], solver_settings=SolverSettings(method="ipopt")
    ).plan(obs)
    calls: list[str] = []
    _failing_sqp(monkeypatch, calls)
    plan = TreeMpcPlanner(merge, CONFIGS["branch"]).plan(obs)
    assert not plan.fallback
    assert IPOPT in calls and calls.index(IPOPT) > 0  # SQP first, then the rescue
    chosen = [c for c in plan.info["combinations"] if c["orders"] == plan.info["orders"]]
    assert chosen[0]["method"] == IPOPT
    assert plan.info["orders"] == reference.info["orders"]
    assert plan.u0_mps2 == pytest.approx(reference.u0_mps2, abs=1e-3)


def test_only_last_cycles_order_gets_the_ipopt_rescue(
    merge: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With ``rescue_every_combination`` off, once a combination has solved the other
    contenders get no Ipopt: with SQP failing everywhere after the first cycle, Ipopt
    runs once per cycle (last cycle's order), and the planner returns that order's plan."""
    from sumo_branch.planners.mpc.solver import IPOPT, SolverSettings

    planner = TreeMpcPlanner(
        merge, CONFIGS["branch"], solver_settings=SolverSettings(rescue_every_combination=False)
    )
    first = merge_before_branching(merge)
    good = planner.plan(first)
    assert not good.fallback
    calls: list[str] = []
    _failing_sqp(monkeypatch, calls)
    later = merge_before_branching(merge, t_s=first.t_s + merge.settings.planner.period_s)
    plan = planner.plan(later)
    assert not plan.fallback and plan.info["orders"] == good.info["orders"]
    assert calls.count(IPOPT) == 1
    assert calls[0] != IPOPT  # the rescue follows the SQP tries


def test_every_unsolved_contender_gets_ipopt_after_the_sqp_pass(
    merge: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """By default a contender SQP cannot solve gets its Ipopt rescue too, after the SQP
    pass (so that it is bounded against the cycle's best SQP solution first): with SQP
    failing everywhere after the first cycle, last cycle's order gets SQP then Ipopt, the
    other contenders SQP, and only then one Ipopt solve each; the plan is the cheapest."""
    from sumo_branch.planners.mpc.solver import IPOPT

    planner = TreeMpcPlanner(merge, CONFIGS["branch"])
    first = merge_before_branching(merge)
    assert not planner.plan(first).fallback
    calls: list[str] = []
    _failing_sqp(monkeypatch, calls)
    later = merge_before_branching(merge, t_s=first.t_s + merge.settings.planner.period_s)
    plan = planner.plan(later)
    assert not plan.fallback
    incumbent = calls.index(IPOPT)
    rest = calls[incumbent + 1 :]
    deferred = rest.count(IPOPT)
    assert deferred >= 1 and IPOPT not in rest[: len(rest) - deferred]
    entries = [e for e in plan.info["combinations"] if e["cost"] is not None]
    assert 1 <= len(entries) <= 1 + deferred  # solved: the incumbent and rescued ones
    assert plan.cost == pytest.approx(min(e["cost"] for e in entries))


@pytest.mark.slow
def test_branch_finds_the_cheaper_combination_sqp_cannot_solve() -> None:
    """Cycles 0 to 2 of the merge study's episode ``merge-branch-g000-s000`` (paper's
    driver-type mix; the benchmark case ``merge_keep_study``): at cycle 1 (behind, ahead,
    ahead) costs 9.59 (Ipopt solves it; SQP does not), and the planner must not settle
    for (behind, behind, ahead) at 17.65, as it did when only last cycle's best
    combination got the Ipopt rescue (the case still tells the two policies apart: if SQP
    learns to solve it, pick another)."""
    from benchmarks.problems import PROBLEM_DIR, load_case
    from sumo_branch.planners.mpc.solver import SolverSettings

    case = load_case(PROBLEM_DIR / "merge_keep_study.json")
    scenario = case.load_scenario()  # the shipped merge with the episode's depart speeds
    first, second, third_observation = case.observations[:3]
    incumbent_only = TreeMpcPlanner(
        scenario,
        CONFIGS["branch"],
        solver_settings=SolverSettings(rescue_every_combination=False),
    )
    default = TreeMpcPlanner(scenario, CONFIGS["branch"])
    for planner in (incumbent_only, default):
        planner.plan(first)
    missed = incumbent_only.plan(second)
    plan = default.plan(second)
    assert not plan.fallback and plan.cost < 10.0
    assert plan.info["orders"] == ["behind", "ahead", "ahead"]
    rescued = next(e for e in plan.info["combinations"] if e["orders"] == plan.info["orders"])
    assert rescued["method"] == "ipopt"
    assert missed.cost > 15.0 and missed.info["orders"] == ["behind", "behind", "ahead"]
    # Cycle 2: (ahead, ahead, ahead), which even Ipopt could not solve in cycle 1, costs
    # 3.09 (the benchmark's tight solution); a contender gets the rescue again.
    (failed,) = [e for e in plan.info["combinations"] if e["orders"] == ["ahead"] * 3]
    assert failed["method"] == "ipopt" and failed["cost"] is None
    third = default.plan(third_observation)
    assert not third.fallback and third.info["orders"] == ["ahead"] * 3
    assert third.cost < 3.2
