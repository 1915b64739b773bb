"""The planner's fast route: numpy calls of CasADi functions, orders that cannot matter,
and the second warm start.

Each is checked against what it replaces: the buffer call against CasADi's own call (bit
for bit), an order declared irrelevant against every admissible AV trajectory and
against solving it anyway, the second start against the nudged start alone.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from benchmarks.problems import Case, load_cases
from sumo_branch.models.vehicle import step
from sumo_branch.planners import make_planner
from sumo_branch.planners.base import innermost
from sumo_branch.planners.mpc import TreeMpcPlanner
from sumo_branch.planners.mpc.numeric import NumericFunction
from sumo_branch.planners.mpc.problem import AHEAD, BEHIND, SAFETY_MARGIN_M, order_constraint
from sumo_branch.planners.mpc.pruning import INACTIVE_SPARE_M, OrderRelaxations
from tests.plan_checks import TOL


@pytest.fixture(scope="module")
def cases() -> dict[str, Case]:
    return {case.name: case for case in load_cases()}


def _planner(case: Case) -> TreeMpcPlanner:
    planner = innermost(make_planner("branch", case.load_scenario()))
    assert isinstance(planner, TreeMpcPlanner)
    return planner


# -- NumericFunction --------------------------------------------------------------------
def test_the_buffer_call_is_casadis_call_bit_for_bit() -> None:
    x = ca.SX.sym("x", 3, 2)  # a matrix input: read in column-major order
    p = ca.SX.sym("p", 4)
    f = ca.Function("f", [x, p], [ca.vec(ca.sin(x) * p[0] + x**2), ca.sum1(p) * x[1, 0]])
    fast = NumericFunction(f)
    rng = np.random.default_rng(0)
    for _ in range(20):
        xv, pv = rng.normal(size=(3, 2)), rng.normal(size=4)
        expected = [np.asarray(out).ravel(order="F") for out in f(xv, pv)]
        got = fast(xv, pv)
        for e, g in zip(expected, got, strict=True):
            assert np.array_equal(e, g)
    first = fast(np.ones((3, 2)), np.ones(4))[0]
    fast(np.zeros((3, 2)), np.zeros(4))
    assert first[0] == pytest.approx(np.sin(1.0) + 1.0)  # a result survives the next call
    with pytest.raises(ValueError, match="input i1 has 3 entries, expected 4"):
        fast(np.ones((3, 2)), np.ones(3))


def test_an_nlpsol_through_the_buffer_solves_and_reports_like_casadis_call() -> None:
    x = ca.SX.sym("x", 2)
    p = ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + x[1] ** 2, "g": x[0] + x[1]}
    options = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
    solver = ca.nlpsol("s", "ipopt", nlp, options)
    fast = NumericFunction(ca.nlpsol("s_fast", "ipopt", nlp, options))
    args = dict(x0=[0.0, 0.0], p=3.0, lbx=[-10, -10], ubx=[10, 10], lbg=-1.0, ubg=1.0)
    expected = solver(**args)
    out = fast(*args.values(), np.zeros(2), np.zeros(1))
    assert np.array_equal(np.asarray(expected["x"]).ravel(), out[0])
    assert np.array_equal(np.asarray(expected["lam_g"]).ravel(), out[4])
    assert fast.stats()["return_status"] == solver.stats()["return_status"] == "Solve_Succeeded"
    assert fast.stats()["iter_count"] == solver.stats()["iter_count"]


# -- orders that cannot matter --------------------------------------------------------------
def _cycle_at(case: Case, index: int) -> tuple[TreeMpcPlanner, OrderRelaxations]:
    planner = _planner(case)
    for observation in case.observations[: index + 1]:
        planner.plan(observation)
    cycle = planner.last_cycle
    assert cycle is not None
    return planner, OrderRelaxations(planner.spec, cycle.values, TOL)


def _admissible_positions(planner: TreeMpcPlanner, rng: np.random.Generator) -> np.ndarray:
    """``(N, S)`` AV positions of a random input sequence within the NLP's bounds."""
    spec = planner.spec
    cycle = planner.last_cycle
    assert cycle is not None
    xi, v = (float(c) for c in np.asarray(cycle.values.x0_a, dtype=float).ravel())
    taus = spec.dt_s * np.arange(1, spec.substeps + 1) / spec.substeps
    out = np.empty((spec.n_steps, spec.substeps))
    for k in range(spec.n_steps):
        u = rng.choice([-spec.brake_max_mps2, spec.accel_max_mps2, rng.uniform(-4.0, 2.0)])
        u = min(max(u, -v / spec.dt_s), (spec.v_max_mps - v) / spec.dt_s)
        out[k] = xi + v * taus + 0.5 * u * taus**2
        xi, v = step(xi, v, u, spec.dt_s)
    return out


def test_an_order_called_inactive_holds_with_its_spare_for_every_admissible_av(
    cases: dict[str, Case],
) -> None:
    """Cycle 60 of ``intersection_cross``: both vehicles are past the crossing, so no row
    of either order can bind; random AV trajectories within the NLP's bounds keep every
    row ``INACTIVE_SPARE_M`` clear (beyond the margin). Cycle 5, before the crossing: in
    each branch the order matters, so the two orders are never both inactive (one alone
    may be: an HV that stops keeps its rows whatever the AV does)."""
    planner, relaxations = _cycle_at(cases["intersection_cross"], 60)
    spec = planner.spec
    realised = planner.last_cycle.tree.realised
    assert realised is not None
    taus = spec.dt_s * np.arange(1, spec.substeps + 1) / spec.substeps
    hv = relaxations.free_human(realised).positions(taus)
    rng = np.random.default_rng(3)
    for order in (AHEAD, BEHIND):
        assert relaxations.inactive(realised, order)
        for _ in range(30):
            xi_a = _admissible_positions(planner, rng)
            for a, h in zip(xi_a.ravel(), hv.ravel(), strict=True):
                row = order_constraint(spec, order, spec.branches[realised], a, h)
                assert row is None or row + SAFETY_MARGIN_M <= -INACTIVE_SPARE_M + 1e-9
    _planner_early, early = _cycle_at(cases["intersection_cross"], 5)
    for j in range(spec.n_branches):
        assert not (early.inactive(j, AHEAD) and early.inactive(j, BEHIND)), spec.branches[j]


def test_combinations_that_cannot_differ_are_solved_once_with_the_same_plan(
    cases: dict[str, Case],
) -> None:
    """``intersection_cross`` cycles 15-70 with and without dropping the equivalent
    combination (the branch is known from cycle 18, the vehicles are past each other
    from ~44): the same first inputs and costs, one solve fewer where it applied."""
    case = cases["intersection_cross"]
    planners = [_planner(case), _planner(case)]
    planners[1].solver_settings = replace(planners[1].solver_settings, drop_equivalent=False)
    dropped = 0
    for index, observation in enumerate(case.observations[:71]):
        dropping, solving = (p.plan(observation) for p in planners)
        if index < 15:
            continue
        assert dropping.u0_mps2 == pytest.approx(solving.u0_mps2, abs=1e-6)
        assert dropping.cost == pytest.approx(solving.cost, rel=1e-6)
        same = [c for c in dropping.info["combinations"] if "the same problem" in c["status"]]
        if same:
            dropped += 1
            n_solved = sum(c.get("cost") is not None for c in dropping.info["combinations"])
            n_other = sum(c.get("cost") is not None for c in solving.info["combinations"])
            assert n_solved == n_other - 1
    assert dropped >= 20  # the vehicles are past each other from cycle ~44 on


# -- the second warm start ----------------------------------------------------------------
def test_the_plain_shift_finds_the_cheaper_minimum_the_nudged_start_misses(
    cases: dict[str, Case],
) -> None:
    """``merge_keep_study`` cycle 12 (docs/benchmark.md): from the nudged shift SQP lands
    in the dearer of two local minima (0.805 against 0.504 when this was found); with the
    plain shift solved too, the planner keeps the cheaper one, and it is feasible."""
    case = cases["merge_keep_study"]
    planners = [_planner(case), _planner(case)]
    planners[1].solver_settings = replace(planners[1].solver_settings, unnudged_start=False)
    for observation in case.observations[:13]:
        both, nudged = (p.plan(observation) for p in planners)
    assert both.info["orders"] == nudged.info["orders"]
    assert both.cost < nudged.cost - 0.2
    problem = planners[0].problem(tuple(both.info["orders"]))
    cycle = planners[0].last_cycle
    w = np.column_stack([b.av.u_mps2 for b in both.branches])
    x = problem.rollout(w, cycle.p)
    assert problem.violation(x, cycle.p) <= TOL
    assert problem.objective(x, cycle.p) == pytest.approx(both.cost, rel=1e-6)


# -- the first problem solved before the clock starts --------------------------------
def test_a_prepared_planner_starts_warm_where_a_cold_one_brakes(cases: dict[str, Case]) -> None:
    """``merge_keep``'s first cycle at a 1 ms budget: cold, no combination can be solved
    in it and the planner falls back to braking; prepared (the first problem solved
    untimed, as the closed loop does before its first cycle), the cycle keeps the
    prepared plan, which is the exhaustive search's. Without a deadline ``prepare``
    does nothing."""
    from sumo_branch.planners.base import prepare

    case = cases["merge_keep"]
    first = case.observations[0]
    exhaustive = _planner(case).plan(first)
    cold, warm = _planner(case), _planner(case)
    for planner in (cold, warm):
        planner.deadline_ms = 1.0
    prepare(warm, first)
    cold_plan, warm_plan = cold.plan(first), warm.plan(first)
    assert cold_plan.fallback and cold_plan.info.get("deadline_cut")
    assert not warm_plan.fallback and warm_plan.info.get("incumbent_used")
    assert warm_plan.u0_mps2 == pytest.approx(exhaustive.u0_mps2, abs=1e-9)
    assert warm_plan.cost == pytest.approx(exhaustive.cost, rel=1e-9)
    untimed = _planner(case)
    prepare(untimed, first)
    assert untimed._last_plan is None  # inf: the first cycle is the exhaustive search
