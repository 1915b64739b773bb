"""Tree MPC planners on constructed observations (no SUMO).

Every returned plan is checked numerically against its own constraints: bounds, the AV's
dynamics re-integrated with ``models.vehicle.step``, the HV's prediction re-evaluated
with ``models.humans.policy_acceleration``, the safety constraint of each branch's order
and the observation ties. Then the paper's single-cycle claims (traffic light, merge),
order optimality and the fallback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from benchmarks.reference import PaperProblem
from sumo_branch.models.vehicle import step
from sumo_branch.planners import Observation, Plan, VehicleState, make_planner, planner_names
from sumo_branch.planners.mpc import CONFIGS, TreeMpcPlanner
from sumo_branch.scenario import Scenario, load_scenario
from tests.plan_checks import TOL, check_plan, safety_margin

# Two solutions of one NLP agree to the planner's Ipopt tolerance (``SolverSettings.tol``
# = 1e-6, relative on costs) and to TOL (the feasibility tolerance) on first inputs.
SAME_RTOL = 1e-6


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
    # half a period's travel at 12 m/s before s_br: the HV branches within this cycle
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
        assert plan.info["k_branch"] == 1  # the observation reaches s_br within the period
    brake = light.settings.ego.comfort_brake_mps2

    def by_policy(plan: Plan) -> dict[str, object]:
        return {b.policy: b for b in plan.branches}

    # Robust: one velocity profile, a stop before the line (0.5 m: the red-light offset)
    robust = by_policy(plans["robust"])
    # tied by substitution in the NLP: equal up to rounding
    np.testing.assert_allclose(robust["green"].av.u_mps2, robust["red"].av.u_mps2, atol=1e-6)
    stop = robust["red"].av
    assert stop.xi_m[-1] + stop.v_mps[-1] ** 2 / (2 * brake) <= -0.5 + TOL
    # First inputs: Robust brakes hardest, Branch less, Contingency keeps v_ref (measured
    # -1.81, -0.92, -0.0019 m/s^2), each apart by more than the tolerance TOL
    u0 = {name: plan.u0_mps2 for name, plan in plans.items()}
    assert u0["robust"] + TOL < u0["branch"] and u0["branch"] + TOL < u0["contingency"]
    # Contingency: the nominal green plan keeps v_ref (the red branch has weight 1e-3);
    # 0.05 m/s^2 is 5 % of Branch's first input (measured |u0| 1.9e-3)
    contingency = by_policy(plans["contingency"])
    v_ref = light.settings.ego.v_ref_mps
    assert abs(plans["contingency"].u0_mps2) < 0.05
    # ... within 0.1 m/s of it over the horizon (measured 7.6e-4 m/s below)
    assert contingency["green"].av.v_mps.min() > v_ref - 0.1
    # its red contingency starts braking late, so harder than the constant deceleration
    # that stops the AV 0.5 m before the line from here (1.77 m/s^2; measured 3.81)
    red_c = -contingency["red"].av.u_mps2.min()
    assert red_c > obs.ego.v_mps**2 / (2.0 * (-obs.ego.xi_m - 0.5))
    # Branch: its red branch brakes more gently than Contingency's
    branch = by_policy(plans["branch"])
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
    assert len(plan.info["combinations"]) == 1  # no HV: the order has no choice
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
    assert green.xi_m[-1] > 0.0  # through the line (at xi = 0)
    # back to v_ref from 11.5 m/s: within 0.01 m/s at the horizon (measured 9.6e-4 above)
    assert green.v_mps[-1] == pytest.approx(light.settings.ego.v_ref_mps, abs=0.01)


# -- merge: the paper's multi-modality cycle ------------------------------------------
def test_merge_branch_squeezes_between_policies_robust_goes_behind_all(merge: Scenario) -> None:
    obs = merge_before_branching(merge)
    branch = make_planner("branch", merge).plan(obs)
    robust = make_planner("robust", merge).plan(obs)
    check_plan(branch, merge, obs)
    check_plan(robust, merge, obs)
    assert branch.info["phase"] == "before" and branch.info["k_branch"] == 1  # within the period
    assert len(branch.info["combinations"]) == 2**3  # ahead / behind for each of 3 types
    orders = {b.policy: b.order for b in branch.branches}
    assert orders == {"fast": "behind", "keep": "behind", "slow": "ahead"}
    assert {b.order for b in robust.branches} == {"behind"}
    assert branch.cost < robust.cost
    types = {t.name: t.probability for t in merge.settings.decision.types}  # type: ignore[union-attr]
    assert [b.probability for b in branch.branches] == pytest.approx(
        [types[b.policy] for b in branch.branches]
    )


#: Ipopt for the independent solve: the paper-form ``Opti`` problem of
#: ``benchmarks.reference`` at the benchmark's tight tolerance (1e-10, README); 100
#: iterations: the converging starts of the two cycles below need 11-69 (measured).
TIGHT_OPTI = {
    "print_time": False,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-10,
    "ipopt.acceptable_tol": 1e-9,
    "ipopt.max_iter": 100,
}
#: The benchmark's answer tolerances (README "The benchmark"): cost relative, first input.
COST_RTOL, U0_ATOL = 1e-4, 1e-3


@dataclass(frozen=True)
class Independent:
    """One combination solved by :func:`_independent_solve`.

    Attributes:
        orders: the combination.
        cost: the best objective over the starts (``inf``: no start solved).
        u0: the first input of that solution [m/s^2].
        witnessed: some start is already feasible (so a solution exists).
    """

    orders: tuple[str, ...]
    cost: float
    u0: float
    witnessed: bool


def _starts(planner: TreeMpcPlanner, orders: tuple[str, ...], tied: np.ndarray, anchor: int):
    """Starting inputs (N, J) that do not come from the planner [m/s^2]: a constant at half
    the AV's acceleration limit, braking at half its braking limit for the first half of
    the horizon (then 0), full acceleration for the first half, and a per-branch profile
    (full acceleration for ``ahead``, half braking otherwise, the tied steps the anchor's).
    (A constant at half braking gave the same answers as the braking profile on both
    cycles, and was dropped for time.)"""
    spec = planner.spec
    n, n_br = spec.n_steps, spec.n_branches
    first = (np.arange(n) < n // 2)[:, None]
    accel, brake = spec.accel_max_mps2, -0.5 * spec.brake_max_mps2
    per_branch = np.array([accel if o == "ahead" else brake for o in orders])[None, :]
    by_order = np.where(first, per_branch, 0.0) * np.ones((n, n_br))
    by_order[tied] = np.repeat(by_order[:, [anchor]], n_br, axis=1)[tied]
    return {
        "constant half acceleration": np.full((n, n_br), 0.5 * accel),
        "braking": np.where(first, brake, 0.0) * np.ones((n, n_br)),
        "accelerating": np.where(first, accel, 0.0) * np.ones((n, n_br)),
        "by order": by_order,
    }


def _violation(opti, initial: bool = False) -> float:  # type: ignore[no-untyped-def]
    """Largest constraint violation of an ``Opti`` problem, at its start or its iterate."""
    value = (lambda x: opti.value(x, opti.initial())) if initial else opti.debug.value
    g, lower, upper = (
        np.asarray(value(x), dtype=float).ravel() for x in (opti.g, opti.lbg, opti.ubg)
    )
    over = np.concatenate([lower - g, g - upper])
    over = over[np.isfinite(over)]
    return max(0.0, float(over.max())) if over.size else 0.0


def _independent_solve(planner: TreeMpcPlanner) -> list[Independent]:
    """Every combination of the planner's last cycle, solved as the paper-form ``Opti``
    problem from each of :func:`_starts`; per combination the cheapest solution.

    Only the cycle's set-up (tree, parameter values) comes from the planner.
    """
    from benchmarks.reference import FEASIBILITY_TOL

    cycle = planner.last_cycle
    assert cycle is not None
    spec = planner.spec
    n, n_br = spec.n_steps, spec.n_branches
    tied = np.asarray(cycle.values.tied, dtype=float) > 0.5
    anchor = int(np.argmax(cycle.values.anchor))
    out = []
    for orders in cycle.combinations:
        problem = PaperProblem(spec, cycle.values, orders)
        opti = problem.opti
        opti.solver("ipopt", TIGHT_OPTI)
        best, u0, witnessed = math.inf, math.nan, False
        for u in _starts(planner, orders, tied, anchor).values():
            problem.initial_guess(u, cycle.values)
            witnessed |= _violation(opti, initial=True) <= FEASIBILITY_TOL
            try:
                solution = opti.solve()
            except RuntimeError:  # Ipopt failed from this start
                continue
            if _violation(opti) > FEASIBILITY_TOL:
                continue
            cost = float(solution.value(problem.cost))
            if cost < best:
                u_opt = np.asarray(solution.value(problem.U), dtype=float).reshape(n, n_br)
                best, u0 = cost, float(u_opt[0, anchor])
        out.append(Independent(orders, best, u0, witnessed))
    return out


@pytest.mark.parametrize("scenario_name", ["merge", "intersection"])
def test_returned_orders_are_the_best_combination(scenario_name: str) -> None:
    """Order optimality against an independent multi-start solve of every combination:
    the paper-form ``Opti`` problem (``benchmarks.reference.PaperProblem``, Ipopt at
    1e-10) from starts that do not come from the planner, the best kept.

    Merge one cycle before the branching (8 combinations; 4 solve from some start: every
    combination with ``fast`` ahead fails from all four, the AV 5 m behind cannot get
    ahead of an HV speeding up to 15 m/s), intersection start (4 of 4). About 17 s
    (merge) + 4 s (intersection) on this 2-core host.
    """
    scenario = load_scenario(scenario_name)
    if scenario_name == "merge":
        obs = merge_before_branching(scenario)
    else:
        obs = intersection_start(scenario)
    planner = TreeMpcPlanner(scenario, CONFIGS["branch"])
    plan = planner.plan(obs)
    check_plan(plan, scenario, obs)
    answers = _independent_solve(planner)
    solved = [a for a in answers if math.isfinite(a.cost)]
    unsolved = [a.orders for a in answers if not math.isfinite(a.cost)]
    print(f"{scenario_name}: not solved from any start: {unsolved}")
    # K: the combinations with a start that is already feasible must be solved
    witnessed = [a.orders for a in answers if a.witnessed]
    assert witnessed and all(o not in unsolved for o in witnessed), (witnessed, unsolved)
    assert len(solved) >= len(witnessed)
    best = min(solved, key=lambda a: a.cost)
    tol = COST_RTOL * max(1.0, abs(best.cost))
    assert plan.cost <= best.cost + tol, (plan.info["orders"], plan.cost, best)
    rivals = [a for a in solved if a.orders != best.orders]
    if not rivals or min(a.cost for a in rivals) > best.cost + tol:  # a unique best
        assert tuple(plan.info["orders"]) == best.orders, (plan.info["orders"], best)
        assert plan.u0_mps2 == pytest.approx(best.u0, abs=U0_ATOL)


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
    for b in plan.branches:  # the inactive branches are tied to the realised one (rollout)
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
    token = CONFIGS["contingency"].contingency_weight
    assert weights == {"fast": token, "keep": 1.0, "slow": token}  # nominal: most probable


def test_prescient_uses_the_oracle(merge: Scenario) -> None:
    obs = merge_before_branching(merge, oracle_branch="slow")
    plan = make_planner("prescient", merge).plan(obs)
    check_plan(plan, merge, obs)  # includes pi_before until k_branch, then pi^slow
    assert plan.info["phase"] == "known" and plan.info["k_branch"] == 1
    assert {b.policy: b.probability for b in plan.branches}["slow"] == 1.0
    assert {b.policy: b.order for b in plan.branches}["slow"] == "ahead"


def test_interaction_switch(merge: Scenario) -> None:
    """Interaction-aware: the HV that the AV is ahead of yields; non-interactive: never.

    (The courtesy bound itself is not asserted here: the prediction clips the HV's input
    at it, see ``models.humans.bounded``; ``check_plan`` re-evaluates that policy.)
    """
    obs = merge_before_branching(merge)
    obs = Observation(obs.t_s, VehicleState(obs.human.xi_m + 1.0, 12.0), 0.0, obs.human)
    ahead = [("ahead", "ahead", "ahead")]
    aware = TreeMpcPlanner(merge, CONFIGS["branch"], interaction=True, combinations=ahead)
    blind = TreeMpcPlanner(merge, CONFIGS["branch"], interaction=False, combinations=ahead)
    plan_aware, plan_blind = aware.plan(obs), blind.plan(obs)
    check_plan(plan_aware, merge, obs, interaction=True)
    check_plan(plan_blind, merge, obs, interaction=False)
    fast_aware, fast_blind = plan_aware.branches[0].hv, plan_blind.branches[0].hv
    # blind to the AV the fast HV only speeds up (12 m/s below its 15 m/s reference, so
    # K_v (v_ref - v) >= 0); aware it brakes behind the AV (measured: -2.17 m/s^2)
    assert fast_blind.u_mps2.min() >= 0.0 > fast_aware.u_mps2.min()
    assert fast_aware.xi_m[-1] < fast_blind.xi_m[-1]  # measured 24.0 m further back
    # The yield is what the aware plan relies on: its AV trajectory against the blind
    # HV's prediction breaks the ahead safety row (the aware plan itself satisfies it).
    av = plan_aware.branches[0].av
    margins = [
        safety_margin(merge, "ahead", "fast", float(xa), float(xh))
        for xa, xh in zip(av.xi_m, fast_blind.xi_m, strict=True)
    ]
    assert max(margins) > TOL
    # the AV that knows the HV yields merges ahead more cheaply (measured 1.56 vs 48.0)
    assert plan_aware.cost < plan_blind.cost


# -- intersection: decision-model probabilities --------------------------------------
def _p_cross_by_hand(scenario: Scenario, xi_a: float, v_a: float, xi_h: float, v_h: float):
    """The paper's P_cross = w / (1 + exp(-a CT_cross)) + (1 - w) / (1 + exp(-b CT_stop)),
    written out from README "Decision model" (no ``sumo_branch.models.decision``).

    Positions are ``xi = s - s_conflict`` [m] (the zone starts at ``xi = 0``), speeds [m/s].
    CT_cross [s] = the AV's time to the zone, ``d_o / sqrt(v_o^2 + eps^2)``, minus the HV's
    minimum time to clear the zone (its rear past the zone end) accelerating at ``A_max`` up
    to ``v_limit``; CT_stop [s] = ``(d - v^2 / (2 D_max)) / sqrt(v^2 + eps^2)``.
    """
    decision = scenario.settings.decision
    human = scenario.settings.human
    assert human is not None and scenario.human_conflict is not None
    a, b, w = decision.a_per_s, decision.b_per_s, decision.w  # type: ignore[union-attr]
    a_max, d_max = decision.accel_max_mps2, decision.decel_max_mps2  # type: ignore[union-attr]
    v_lim, eps = decision.v_limit_mps, decision.v_eps_mps  # type: ignore[union-attr]
    t_av = -xi_a / np.sqrt(v_a**2 + eps**2)
    clear = scenario.human_conflict.zone_length_m + human.length_m - xi_h
    v = min(max(v_h, 0.0), v_lim)
    d_to_limit = (v_lim**2 - v**2) / (2.0 * a_max)
    if clear <= d_to_limit:  # still accelerating when it has cleared the zone
        t_hv = (np.sqrt(v**2 + 2.0 * a_max * clear) - v) / a_max
    else:  # reaches v_lim first, then cruises
        t_hv = (v_lim - v) / a_max + (clear - d_to_limit) / v_lim
    ct_cross = t_av - t_hv
    ct_stop = (-xi_h - v_h**2 / (2.0 * d_max)) / np.sqrt(v_h**2 + eps**2)
    return w / (1.0 + np.exp(-a * ct_cross)) + (1.0 - w) / (1.0 + np.exp(-b * ct_stop))


def test_intersection_probabilities_follow_the_decision_model(intersection: Scenario) -> None:
    obs = intersection_start(intersection)
    plan = make_planner("branch", intersection).plan(obs)
    check_plan(plan, intersection, obs)
    p = {b.policy: b.probability for b in plan.branches}
    assert p["cross"] + p["stop"] == pytest.approx(1.0)
    # the NLP's P_cross is the paper's formula on the predicted states at the branching
    k = plan.info["k_branch"]
    av, hv = plan.branches[0].av, plan.branches[0].hv
    expected = _p_cross_by_hand(intersection, av.xi_m[k], av.v_mps[k], hv.xi_m[k], hv.v_mps[k])
    # 1e-6: the NLP's hold states equal the trajectory's to the solver tolerance, and the
    # model's sqrt regulariser (1e-10 m^2/s^2) moves the HV's time by < 1e-5 s
    assert p["cross"] == pytest.approx(expected, abs=1e-6)
    fixed = intersection.with_overrides(**{"planner.fixed_probabilities": True})
    plan_fixed = make_planner("branch", fixed).plan(obs)
    check_plan(plan_fixed, fixed, obs)
    given = fixed.settings.decision.fixed_probabilities  # type: ignore[union-attr]
    assert [b.probability for b in plan_fixed.branches] == pytest.approx(
        [given[b.policy] for b in plan_fixed.branches]
    )
    # assertive: the decision model lets the AV make crossing less likely than the fixed
    # probability, at lower cost (measured P_cross 0.31 vs 0.5, cost 31.8 vs 40.4)
    assert p["cross"] < given["cross"] and plan.cost < plan_fixed.cost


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
        assert plan.u0_mps2 > 0.0  # back towards v_ref (12-13 m/s, above the 11 m/s here)


# -- the fast route: pruning, bounds, one-branch reduction, SQP vs Ipopt -----------------
def _relaxations_of(planner: TreeMpcPlanner, obs: Observation):
    from sumo_branch.planners.mpc.pruning import OrderRelaxations

    cycle = planner._cycle(obs, planner._branching_estimate(obs))
    return cycle, OrderRelaxations(planner.spec, cycle.values, TOL)


@pytest.mark.parametrize("scenario_name", ["merge", "intersection", "traffic_light"])
def test_relaxed_bounds_are_the_safety_rows_solved_for_the_av(scenario_name: str) -> None:
    """``lower <= xi_A <= upper`` iff the row holds (an HV that does not react)."""
    from sumo_branch.planners.mpc.problem import SAFETY_MARGIN_M, order_constraint
    from sumo_branch.planners.mpc.pruning import _position_bounds

    scenario = load_scenario(scenario_name)
    spec = TreeMpcPlanner(scenario, CONFIGS["branch"]).spec
    rng = np.random.default_rng(1)
    tol = TOL
    orders = ("none",) if scenario_name == "traffic_light" else ("ahead", "behind")
    for order in orders:
        for branch in spec.branches:
            # +-40 m: both sides of every conflict point, beyond the zones (< 20 m long)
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
            # 1e-9 m: float rounding of the same kinematics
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
                slack = SAME_RTOL * max(1.0, abs(bound), abs(plan.cost))
                assert result.cost >= bound - slack, orders
                assert result.cost >= plan.cost - slack, orders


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
        assert fast.u0_mps2 == pytest.approx(robust.u0_mps2, abs=TOL)
        assert fast.cost == pytest.approx(robust.cost, rel=SAME_RTOL)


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
    assert result.f == pytest.approx(plan.cost, rel=SAME_RTOL)
    solved_u0 = full.predict(result.x, cycle.p).u[0, cycle.tree.anchor]
    assert solved_u0 == pytest.approx(plan.u0_mps2, abs=TOL)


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
    assert plan.u0_mps2 == pytest.approx(reference.u0_mps2, abs=U0_ATOL)  # benchmark's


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
    # measured 9.59 (rescued) vs 17.65 (missed); 10 and 15 lie between the two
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
    assert third.cost < 3.2  # the tight solution's 3.09 + 3.5 %; the next best is 9.96
