"""The planning cycle's time budget (``planner.deadline_ms``, README "Real-time planning").

Structure only, no timing: a budget too small for any solve cuts the whole search and
the plan is the verified incumbent (last plan shifted) or comfortable braking; a budget
that never runs out gives the plans of the exhaustive search bit for bit once a cycle has
solved (a first cycle stages its tries); a rescue share no rescue fits in leaves them.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from benchmarks.problems import Case, load_cases
from sumo_branch.planners import make_planner
from sumo_branch.planners.base import innermost
from sumo_branch.planners.mpc import CONFIGS, TreeMpcPlanner
from sumo_branch.planners.mpc.cycle import SolverRoute
from sumo_branch.planners.mpc.deadline import Budget
from sumo_branch.planners.mpc.problem import AHEAD
from sumo_branch.planners.mpc.solver import IPOPT, SQP, STOPPED_STATUS, set_wall_deadline
from tests.plan_checks import check_plan

#: A budget no solve fits in [ms].
TINY_MS = 1e-3


@pytest.fixture(scope="module")
def cases() -> dict[str, Case]:
    return {case.name: case for case in load_cases()}


def _planner(case: Case, name: str = "branch") -> TreeMpcPlanner:
    planner = innermost(make_planner(name, case.load_scenario()))  # the MPC itself
    assert isinstance(planner, TreeMpcPlanner)
    return planner


def test_shipped_scenarios_plan_without_a_deadline(cases: dict[str, Case]) -> None:
    scenario = cases["merge_keep"].load_scenario()
    assert math.isinf(scenario.settings.planner.budget_ms)
    default = scenario.with_overrides(**{"planner.deadline_ms": None})
    assert default.settings.planner.budget_ms == 0.5 * default.settings.planner.period_s * 1e3
    with pytest.raises(Exception, match="deadline_ms"):
        scenario.with_overrides(**{"planner.deadline_ms": 0.0})


@pytest.mark.parametrize("name", ["merge_keep", "intersection_cross", "traffic_light_red"])
def test_a_tiny_budget_returns_the_shifted_plan_when_it_passes(
    cases: dict[str, Case], name: str
) -> None:
    case = cases[name]
    scenario = case.load_scenario()
    planner = _planner(case)
    first = planner.plan(case.observations[0])
    planner.deadline_ms = TINY_MS
    obs = case.observations[1]
    plan = planner.plan(obs)
    info = plan.info
    assert info["deadline_cut"] and info["deadline_ms"] == TINY_MS
    assert info["budget_used_ms"] > TINY_MS
    every = [c["orders"] for c in info["combinations"]]
    assert sorted(info["unsolved"]) == sorted(every)  # not one solve fitted
    assert all(c["status"].startswith("cut") for c in info["combinations"])
    assert info["incumbent_used"] and info["orders"] == first.info["orders"]
    check_plan(plan, scenario, obs)  # the incumbent passes the constraint check
    likeliest = max(first.branches, key=lambda b: b.probability)
    shift = round((obs.t_s - first.branches[0].av.t_s[0]) / scenario.settings.planner.dt_s)
    assert plan.u0_mps2 == pytest.approx(likeliest.av.u_mps2[shift], abs=1e-9)


@pytest.mark.parametrize("name", ["intersection_cross", "merge_keep"])
def test_a_tiny_budget_without_a_plan_takes_the_gentlest_checked_way_out(
    cases: dict[str, Case], name: str
) -> None:
    """No plan and no incumbent: hold the last input (or the speed) for one period if
    comfortable braking after it passes the constraint check, else brake now."""
    case = cases[name]
    scenario = case.load_scenario()
    planner = _planner(case)
    planner.deadline_ms = TINY_MS
    obs = case.observations[0]
    plan = planner.plan(obs)
    assert plan.fallback and plan.status == "fallback: cut: deadline"
    assert plan.info["deadline_cut"] and plan.info["incumbent"] == "none"
    check = plan.info["braking_check"]
    assert check["passed"]
    brake = scenario.settings.ego.comfort_brake_mps2
    if check["hold_mps2"] is None:
        assert plan.u0_mps2 == -brake
    else:  # far from the conflict at the start of an episode: no need to brake yet
        assert plan.u0_mps2 == check["hold_mps2"] in (obs.ego_u_prev_mps2, 0.0)
        assert plan.u0_mps2 > -brake
    # braking now is checked as well, and passes wherever holding first passed
    cycle = planner._cycle(obs, planner._branching_estimate(obs))
    now = planner._braking_check(replace(obs, ego_u_prev_mps2=-brake), cycle)
    assert now["passed"]
    # the next cycle without a deadline: the planner goes on as if nothing had happened
    planner.deadline_ms = math.inf
    again = planner.plan(case.observations[1])
    assert not again.fallback and "deadline_cut" not in again.info


@pytest.mark.parametrize("name", ["merge_fast", "traffic_light_green"])
def test_a_budget_that_never_runs_out_is_the_exhaustive_search(
    cases: dict[str, Case], name: str
) -> None:
    case = cases[name]
    exhaustive, clocked = _planner(case), _planner(case)
    # The first cycle of a finite budget stages its tries (every contender's short SQP
    # before any long one): a different visiting order, so both start from one
    # exhaustive cycle; from then on every check reads the clock and none cuts.
    first = case.observations[0]
    assert exhaustive.plan(first).u0_mps2 == clocked.plan(first).u0_mps2
    clocked.deadline_ms = 1e9
    for obs in case.observations[1:12]:
        a, b = exhaustive.plan(obs), clocked.plan(obs)
        assert a.u0_mps2 == b.u0_mps2 and a.cost == b.cost
        assert a.info.get("orders") == b.info.get("orders")
        # the same decision for every combination; a bound's value may differ (with a
        # budget the dual ascent starts from last cycle's multipliers: a valid bound
        # either way, tests/test_bound_warm_starts.py)
        assert [_decision(c["status"]) for c in a.info["combinations"]] == [
            _decision(c["status"]) for c in b.info["combinations"]
        ]
        assert "deadline_cut" not in a.info and b.info["deadline_cut"] is False


def _decision(status: str) -> str:
    """A combination's status without a bound's value (``bounded: <bound> >= <cost>``)."""
    if status.startswith("bounded"):
        return "bounded >= " + status.split(">=")[1].strip()
    return status


def test_with_a_plan_in_hand_the_rescues_wait_for_their_share(cases: dict[str, Case]) -> None:
    """``rescue_share``: once a combination has solved, the Ipopt rescues start only
    before that share of the budget. With a share no rescue fits in, every contender SQP
    could not solve is left as cut (its SQP status kept) and the plan is the best solved
    one."""
    case = cases["merge_keep"]
    scenario = case.load_scenario()
    # a share of 1e-12 of a budget that never runs out: 1e-3 ms, less than a cycle's
    # set-up takes before its first solve
    settings = replace(_planner(case).solver_settings, rescue_share=1e-12)
    shared = TreeMpcPlanner(scenario, CONFIGS["branch"], solver_settings=settings)
    shared.deadline_ms = 1e9
    left, previous = 0, None
    for index, obs in enumerate(case.observations[:8]):
        b = shared.plan(obs)
        assert not b.fallback and not b.info.get("incumbent_used")
        check_plan(b, scenario, obs)
        solved = [c for c in b.info["combinations"] if c["cost"] is not None]
        assert b.cost == min(c["cost"] for c in solved)
        for c in b.info["combinations"]:
            # Ipopt only as last cycle's best combination's own route, never a rescue
            assert c["method"] != IPOPT or c["orders"] == previous
            if index > 0:  # (cycle 0 is staged: a cut there may be a long SQP left)
                left += c["status"].startswith("cut: ") and c["attempts"] > 0
        previous = b.info["orders"]
    assert left > 0  # the recorded merge has rescues to leave (cycles 1-5)


def test_an_unpromising_contender_waits_for_its_share(cases: dict[str, Case]) -> None:
    """``unpromising_share``: with a plan in hand, a contender SQP could not solve last
    cycle, or that then cost more than the plan in hand by ``promising_margin``, is tried
    only until its share of the budget has passed. With a share no try fits in, each
    such contender is left as cut before any attempt, the others and last cycle's best
    are solved, and the plan is the best solved one (a budget that never runs out
    otherwise)."""
    case = cases["merge_keep"]
    scenario = case.load_scenario()
    settings = replace(_planner(case).solver_settings, unpromising_share=1e-12)
    planner = TreeMpcPlanner(scenario, CONFIGS["branch"], solver_settings=settings)
    planner.plan(case.observations[0])  # the exhaustive first cycle: costs and failures
    planner.deadline_ms = 1e9
    margin = settings.promising_margin
    left = 0
    for obs in case.observations[1:10]:
        failed, costs = set(planner._failed), dict(planner._costs)
        previous = planner._best_orders
        plan = planner.plan(obs)
        assert not plan.fallback
        check_plan(plan, scenario, obs)
        solved = [c for c in plan.info["combinations"] if c["cost"] is not None]
        assert plan.cost == min(c["cost"] for c in solved)
        for c in plan.info["combinations"]:
            orders = tuple(c["orders"])
            if c["status"] != "cut: unpromising share":
                continue
            left += 1
            assert c["attempts"] == 0 and orders != previous
            # unpromising: failed, or dearer than the plan in hand (>= the cycle's best)
            assert orders in failed or costs[orders] > plan.cost + margin * abs(plan.cost)
    assert left > 0  # the recorded merge's first cycles have unpromising contenders


def test_only_an_unpromising_contender_gets_an_earlier_end(cases: dict[str, Case]) -> None:
    """The rule itself: last cycle's best, a contender never solved nor failed, and one
    within ``promising_margin`` of the plan in hand run to the budget's end; a failed one
    or a dear one ends once ``unpromising_share`` of the budget has passed; nothing ends
    early without a plan in hand or without a budget."""
    planner = _planner(cases["merge_keep"])
    settings = planner.solver_settings
    share, margin = settings.unpromising_share, settings.promising_margin
    a, b, c, d, e = [tuple(x) for x in planner.combinations[:5]]
    planner._best_orders = a
    planner._failed = {b}
    planner._costs = {a: 10.0, c: 10.0 * (1 + margin) + 1e-6, d: 10.0 * (1 + margin)}
    best = type("Best", (), {"result": type("R", (), {"f": 10.0})()})()
    planner._budget = Budget(time.perf_counter(), 100.0)
    end = share * 100.0
    assert planner._unpromising_end_ms(a, best) == math.inf  # last cycle's best
    assert planner._unpromising_end_ms(b, best) == end  # failed last cycle
    assert planner._unpromising_end_ms(c, best) == end  # dearer than the margin
    assert planner._unpromising_end_ms(d, best) == math.inf  # within it
    assert planner._unpromising_end_ms(e, best) == math.inf  # nothing known
    assert planner._unpromising_end_ms(b, None) == math.inf  # no plan in hand
    planner._budget = Budget(time.perf_counter(), math.inf)  # no budget
    assert planner._unpromising_end_ms(b, best) == math.inf
    # the block's end holds for the running solves too, and is lifted after it
    budget = Budget(time.perf_counter(), 100.0)
    with budget.ending(5.0):
        assert budget.wall_time_s() == pytest.approx(budget.start_s + 5e-3)
        assert budget.wall_time_s(limit_ms=50.0) == pytest.approx(budget.start_s + 5e-3)
    assert budget.wall_time_s() == pytest.approx(budget.start_s + 0.1)


@pytest.mark.parametrize("method", [IPOPT, SQP])
def test_a_solve_stops_at_the_wall_deadline(cases: dict[str, Case], method: str) -> None:
    """Ipopt and SQP stop at the wall deadline after their current iteration (an Ipopt
    iteration, one QP), and run as usual under a deadline that has not passed; each
    result measures its longest step between deadline checks."""
    case = cases["merge_keep"]
    planner = _planner(case)
    observation = case.observations[0]
    cycle = planner._cycle(observation, planner._branching_estimate(observation))
    orders = cycle.combinations[0]
    problem = planner.problem(orders)
    x0 = problem.rollout(planner.order_guess(orders, cycle.tree.k_known, AHEAD), cycle.p)
    set_wall_deadline(0.0)  # long past
    try:
        stopped = problem.solve(cycle.p, x0, method)
    finally:
        set_wall_deadline(math.inf)
    assert stopped.status == STOPPED_STATUS and not stopped.success
    assert stopped.iterations <= 1
    free = problem.solve(cycle.p, x0, method)
    assert free.status != STOPPED_STATUS
    if method == SQP:
        assert free.success
    # the longest stretch without a deadline check: one of the solve's iterations + 2
    # pieces (start to first check, between checks, last check to the return)
    for result in (stopped, free):
        assert result.solve_ms / (result.iterations + 2) <= result.longest_step_ms
        assert result.longest_step_ms <= result.solve_ms


@pytest.mark.timing  # a wall-clock budget: the machine to itself
def test_the_rescue_share_counts_from_the_first_rescue(cases: dict[str, Case]) -> None:
    """The expensive tries get ``rescue_share`` of the budget from the first of them on
    (an SQP pass that already used more than the share leaves them their share), none
    without a plan in hand or a budget, and every later try of the cycle the same end."""
    planner = _planner(cases["merge_keep"])
    share = planner.solver_settings.rescue_share
    planner._budget = Budget(time.perf_counter() - 0.050, 100.0)  # 50 ms into a 100 ms cycle
    planner._rescues_from_ms = None
    assert planner._share_limit_ms(plan_in_hand=False) is None
    first = planner._share_limit_ms(plan_in_hand=True)
    assert first is not None
    assert 50.0 + share * 100.0 <= first < 50.0 + share * 100.0 + 20.0
    time.sleep(0.005)
    assert planner._share_limit_ms(plan_in_hand=True) == first
    planner._budget = Budget(time.perf_counter(), math.inf)
    assert planner._share_limit_ms(plan_in_hand=True) is None


def test_cli_deadline_option_sets_the_scenario_setting() -> None:
    from sumo_branch import cli

    parser = cli._parser()
    args = parser.parse_args(["plan", "merge", "--deadline-ms", "inf"])
    assert cli._overrides(args)["planner.deadline_ms"] == math.inf
    args = parser.parse_args(["run", "merge", "--deadline-ms", "40"])
    assert cli._scenario(args)[0].settings.planner.budget_ms == 40.0
    assert "planner.deadline_ms" not in cli._overrides(parser.parse_args(["run", "merge"]))
    with pytest.raises(SystemExit):
        parser.parse_args(["plan", "merge", "--deadline-ms", "0"])


def test_an_episode_counts_the_cycles_its_deadline_cut() -> None:
    """``deadline_cuts`` in the episode summary (and the study tables): every cycle of a
    budget no solve fits in, none as shipped (``inf``)."""
    from sumo_branch.cosim import run_episode
    from sumo_branch.scenario import load_scenario

    shipped = load_scenario("merge", duration_s=2.0)
    tiny = shipped.with_overrides(**{"planner.deadline_ms": TINY_MS})
    summaries = [run_episode(s, make_planner("branch", s)).summary for s in (shipped, tiny)]
    assert summaries[0]["deadline_cuts"] == 0
    assert summaries[1]["deadline_cuts"] == summaries[1]["planning_cycles"] == 10
    assert not summaries[1]["collision"]  # braking or the checked shifted plan, each cycle


def test_an_ipopt_solve_the_deadline_stopped_goes_on_next_cycle(cases: dict[str, Case]) -> None:
    """Anytime across cycles: the iterate of an Ipopt solve stopped at the deadline is the
    combination's first guess next cycle (shifted), when it has no solution to start
    from; a solution replaces it."""
    case = cases["merge_keep"]
    planner = _planner(case)
    planner.deadline_ms = 1e9
    observation = case.observations[0]
    cycle = planner._cycle(observation, planner._branching_estimate(observation))
    orders = (AHEAD,) * planner.spec.n_branches
    set_wall_deadline(0.0)  # long past: Ipopt stops after its first iteration
    try:
        result, _, entry = planner._solve_combination(orders, observation, cycle, SolverRoute.IPOPT)
    finally:
        set_wall_deadline(math.inf)
    assert result is None and entry.status.startswith("cut: deadline stopped ipopt")
    t_stopped, stopped = planner._stopped[orders]
    assert t_stopped == observation.t_s
    later = case.observations[1]
    first_guess = next(planner._guesses(orders, later.t_s, cycle.tree.k_known))
    shift = round((later.t_s - observation.t_s) / planner.dt_s)
    assert shift >= 1
    assert np.array_equal(first_guess[:-shift], stopped[shift:])
    assert np.array_equal(first_guess[-1], stopped[-1])


@pytest.mark.sumo
@pytest.mark.timing  # a wall-clock budget: the machine to itself
def test_the_joint_planner_plans_for_its_slowest_step_decayed_per_cycle() -> None:
    """The joint planner's planned step per tree size (what the search stops early by)
    falls by ``STEP_DECAY`` per cycle, however many solves the cycle runs, and is never
    below the longest step a solve of the cycle measured. Decayed per solve, a cycle of
    easy solves let it fall below the next hard solve's step, which then ended past the
    deadline."""
    from sumo_branch.planners.mpc import joint_planner

    case = next(c for c in load_cases(joint=True) if c.name.startswith("intersection_two_way"))
    scenario = case.load_scenario().with_overrides(**{"planner.deadline_ms": 100.0})
    planner = innermost(make_planner("branch", scenario))
    assert isinstance(planner, joint_planner.JointTreeMpcPlanner)
    measured: dict[int, float] = {}
    original = planner._solve

    def spy(cycle, options, best, t_s, method=SQP):  # type: ignore[no-untyped-def]
        solved = original(cycle, options, best, t_s, method)
        if method != IPOPT and solved.result.iterations > 0:
            size = cycle.tree.n_columns
            measured[size] = max(measured.get(size, 0.0), solved.result.longest_step_ms)
        return solved

    planner._solve = spy  # type: ignore[method-assign]
    solves_per_cycle = []
    for observation in case.observations[:5]:
        before = dict(planner._qp_worst_ms)
        measured.clear()
        plan = planner.plan(observation)
        solves_per_cycle.append(len(plan.info["combinations"]))
        for size, planned in planner._qp_worst_ms.items():
            expected = max(joint_planner.STEP_DECAY * before[size], measured.get(size, 0.0))
            assert planned == pytest.approx(expected, rel=1e-12), (size, planned, expected)
    assert max(solves_per_cycle) >= 3  # cycles of several solves, each one decay


@pytest.mark.sumo
@pytest.mark.parametrize("deadline_ms", [1e9, math.inf])
def test_the_garbage_collector_waits_for_the_cycles_end(
    monkeypatch: pytest.MonkeyPatch, cases: dict[str, Case], deadline_ms: float
) -> None:
    """With a deadline no cyclic garbage collection runs inside a cycle (a full one took
    36-50 ms in a study's worker): the collector is off during every solve of both tree
    planners and on again after ``plan()``; without a deadline it is left alone. The
    deadline is finite but never reached (1e9 ms), so that the cycle solves something on
    any host: at 100 ms, on a loaded machine, the first cycle of a fresh planner once
    solved nothing (CI on 2026-12-24, three busy processes beside it)."""
    import gc

    from sumo_branch.planners.mpc import joint_problem, problem

    seen: list[bool] = []
    for cls in (problem.TreeProblem, joint_problem.JointProblem):

        def spy(self, *args, _original=cls.solve, **kwargs):  # type: ignore[no-untyped-def]
            seen.append(gc.isenabled())
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(cls, "solve", spy)
    joint = next(c for c in load_cases(joint=True) if c.name.startswith("intersection_two_way"))
    for case in (cases["merge_keep"], joint):
        scenario = case.load_scenario().with_overrides(**{"planner.deadline_ms": deadline_ms})
        planner = make_planner("branch", scenario)
        seen.clear()
        assert gc.isenabled()
        planner.plan(case.observations[1])
        assert seen, case.name  # the cycle solved something
        assert set(seen) == {not math.isfinite(deadline_ms)}, case.name
        assert gc.isenabled()
