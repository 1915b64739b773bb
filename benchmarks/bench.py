"""The planning-time benchmark: the project's route against the reference, same problems.

::

    python -m benchmarks.bench [--json] [--quick] [--planners branch,robust] [--workers 2]
    sumo-branch bench [--json] [--quick]            # the same

It replays the recorded planning problems (:mod:`benchmarks.problems`: every observation
of closed-loop episodes of each scenario, in order, so warm starts are realistic) and
reports, per scenario and planner:

- for the **default** route (the project's planner) and the **reference** route
  (:mod:`benchmarks.reference`: ``Opti`` + default Ipopt, rebuilt every cycle): the
  median, 95th percentile and maximum planning-cycle time (the whole ``plan()`` call:
  tree set-up, order selection, solves, fallback), the solver iterations, the failures
  (fallback plans, and cycles whose answer differs from the tight solution), and the
  largest difference in first input and in cost from the tight-tolerance solution of
  the same problem (:func:`benchmarks.reference.tight_solution`);
- the ratio reference / default, cycle by cycle on the cycles both ran (median of the
  ratios);
- on the multi-HV cases (the joint tree, Branch MPC), the deadline route against the
  exhaustive search (``deadline_ms = inf``) cycle by cycle: times, cuts, overruns, the
  cycles with its answer (:func:`joint_row`);
- the closed-loop real-time factor of one episode per scenario (Branch MPC, SUMO in the
  loop; median wall time of :data:`LOOP_REPEATS` runs of the same episode) and the peak
  memory (``ru_maxrss``) of the worker that ran them.

The default route is timed in this process, alone. The reference route is expensive
(default Ipopt runs up to 3000 iterations on the infeasible combinations), so it runs on
every ``--reference-every``-th cycle, with the tree state and warm starts of the
default route at that cycle (so both solve the same problem from the same history), in
``--workers`` worker processes (one solver thread each). The tight solutions of every
cycle are computed in the workers too. ``--quick`` (CI) runs Branch MPC on one case per
scenario, checks a few cycles against the tight solution and the reference on one: it
asserts nothing about time.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import resource
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .problems import PROBLEM_DIR, Case, load_cases

#: An answer matches the tight solution within these.
U0_TOL_MPS2 = 1e-3
COST_TOL_REL = 1e-4
#: Planners benchmarked by default (all the tree MPCs).
PLANNERS = ("branch", "robust", "prescient", "contingency")
#: The targets (issue 12; evaluated on the Branch MPC rows of a full run).
TARGETS = {
    "merge_median_ms": 2.0,
    "merge_p99_ms": 40.0,
    "intersection_median_ms": 2.0,
    "traffic_light_median_ms": 2.0,
    # the cost the deadline lost, summed over every recorded cycle, over the exhaustive
    # search's total
    "cost_lost_rel": 0.005,
    # cycles whose (exhaustive) answer matches the tight solution
    "answers_match_fraction": 0.995,
    "real_time_factor_min": 20.0,
    # against the warm-started Ipopt reference (merge): at the median, and the ratio of
    # the two routes' p99 cycle times
    "warm_ratio_median": 20.0,
    "warm_ratio_p99_time": 5.0,
    # issue 13, the joint tree with 3 HVs: its median cycle, and the cycles whose answer
    # at the deadline is the exhaustive search's (no deadline)
    "joint_3hv_median_ms": 10.0,
    "joint_answers_match_fraction": 0.99,
}
#: Constant accelerations the tight check also starts from, for every combination: a
#: multi-start that owes nothing to the planner (its solutions or its guesses) [m/s^2].
INDEPENDENT_STARTS_MPS2 = (0.0, 1.0)
QUICK_CASES = ("merge_keep", "intersection_cross", "traffic_light_red")
#: Planners replayed on the multi-HV cases (the joint tree: Branch MPC over joint modes).
JOINT_PLANNERS = ("branch",)
#: The default route's time budget per cycle [ms] (the planner's default,
#: ``planner.deadline_ms``: half the 0.2 s period); ``--deadline-ms inf`` is exhaustive.
DEADLINE_MS = 100.0
#: A cycle that ends later than ``deadline + DEADLINE_SLACK_MS`` is an overrun [ms]. The
#: planner checks the budget between solves and Ipopt after each iteration, so a cycle
#: may end one SQP solve after it (up to 12 QPs of ~1.6 ms, more on a loaded host) plus
#: one Ipopt iteration and the cut cycle's incumbent check (1-10 ms). Measured: at most
#: 4.3 ms after the deadline in ``--quick`` at a load average of 2-4 on 2 cores (103 ms
#: before Ipopt stopped at the deadline).
DEADLINE_SLACK_MS = 50.0
#: Runs of the calibration solve (:func:`calibrate`); the document keeps their median.
CALIBRATION_RUNS = 5


@dataclass
class CycleRecord:
    """One planning cycle of one route."""

    index: int
    t_s: float
    ms: float
    iterations: int
    fallback: bool
    u0: float
    cost: float
    phase: str
    deadline_cut: bool = False
    unsolved: list[list[str]] = field(default_factory=list)
    incumbent_used: bool = False
    combinations: list[dict[str, Any]] = field(default_factory=list)


def combination_outcome(status: str, cost: float | None) -> str:
    """``solved``, ``pruned``, ``bounded``, ``cut`` (the deadline) or ``failed``."""
    for outcome in ("pruned", "bounded", "cut"):
        if status.startswith(outcome):
            return outcome
    return "solved" if cost is not None else "failed"


@dataclass
class CaseRun:
    """A route's replay of one case."""

    case: str
    scenario: str
    planner: str
    cycles: list[CycleRecord] = field(default_factory=list)


# -- workers ----------------------------------------------------------------------------
def _single_threaded() -> None:
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")


def _record(index: int, t_s: float, plan: Any) -> CycleRecord:
    cost = float(plan.cost) if math.isfinite(plan.cost) else float("nan")
    combinations = [
        {
            # the one-HV tree's orders, or the joint tree's gap options (one per lane)
            "orders": list(c["orders"]) if "orders" in c else list(c.get("options", [])),
            "outcome": combination_outcome(str(c["status"]), c.get("cost")),
            "ms": float(c.get("solve_ms", 0.0)),
            "cost": c.get("cost"),
        }
        for c in plan.info.get("combinations", [])
    ]
    return CycleRecord(
        index,
        t_s,
        float(plan.solve_ms),
        int(plan.info.get("iterations", 0)),
        bool(plan.fallback),
        float(plan.u0_mps2),
        cost,
        str(plan.info.get("phase", "")),
        bool(plan.info.get("deadline_cut", False)),
        [list(o) for o in plan.info.get("unsolved", [])],
        bool(plan.info.get("incumbent_used", False)),
        combinations,
    )


def time_default(
    case: Case,
    planner_name: str,
    limit: int | None = None,
    builds: dict[str, float] | None = None,
    deadline_ms: float | None = None,
) -> CaseRun:
    """Replay a case with the project's planner (built first, not timed) and time it.

    Args:
        case: the recorded case.
        planner_name: the planner.
        limit: replay only the first cycles.
        builds: if given, the planner's construction time [s] is stored under the
            scenario's name the first time (the problems are built once per process).
        deadline_ms: the planner's time budget per cycle [ms] (``None``: the scenario's,
            ``inf`` in the shipped ones).
    """
    from sumo_branch.planners import make_planner
    from sumo_branch.planners.base import prepare

    scenario = case.load_scenario()
    if deadline_ms is not None:
        scenario = scenario.with_overrides(**{"planner.deadline_ms": deadline_ms})
    start = time.perf_counter()
    planner = make_planner(planner_name, scenario)
    if builds is not None:
        builds.setdefault(case.scenario, time.perf_counter() - start)
    run = CaseRun(case.name, case.scenario, planner_name)
    if case.observations:  # as the closed loop does before its first cycle (untimed)
        prepare(planner, case.observations[0])
    for index, observation in enumerate(case.observations[:limit]):
        plan = planner.plan(observation)
        run.cycles.append(_record(index, observation.t_s, plan))
    return run


def check_case(
    task: tuple[str, str, list[int], list[int], int | None],
) -> dict[str, Any]:
    """Worker: tight solutions of a case's cycles, and the reference on some of them.

    Args:
        task: ``(case name, planner, cycles to check, cycles to run the reference on,
            replay limit)``. The default route is replayed (untimed) to reproduce each
            cycle's problem and its solutions.

    Returns:
        Per checked cycle the tight answer, per reference cycle its record.
    """
    _single_threaded()
    from sumo_branch.planners import make_planner
    from sumo_branch.planners.mpc import CONFIGS
    from sumo_branch.planners.mpc.problem import AHEAD

    from .problems import load_case
    from .reference import ReferencePlanner, tight_solution
    from .warm_reference import WarmIpoptPlanner

    case_name, planner_name, check, reference_at, limit = task
    case = load_case(PROBLEM_DIR / f"{case_name}.json")
    scenario = case.load_scenario()
    default = make_planner(planner_name, scenario)
    reference = ReferencePlanner(scenario, CONFIGS[planner_name])
    warm = WarmIpoptPlanner(scenario, CONFIGS[planner_name])
    checks: dict[int, dict[str, Any]] = {}
    references: dict[int, dict[str, Any]] = {}
    warm_references: dict[int, dict[str, Any]] = {}
    wanted = set(check) | set(reference_at)
    last = max(wanted) if wanted else -1
    for index, observation in enumerate(case.observations[:limit]):
        if index > last:
            break
        ref_record = None
        if index in reference_at:
            reference.sync_from(default)
            ref_plan = reference.plan(observation)
            ref_record = _record(index, observation.t_s, ref_plan)
            warm.sync_from(default)
            warm_references[index] = _record(index, observation.t_s, warm.plan(observation))
        plan = default.plan(observation)
        if index not in wanted:
            continue
        cycle = default.last_cycle
        starts: dict[tuple[str, ...], list[np.ndarray]] = {}
        for orders, (t_warm, u) in default.warm_solutions().items():
            if abs(t_warm - observation.t_s) < 1e-9:
                starts.setdefault(orders, []).append(u)
        if ref_record is not None:
            for orders, u in reference.last_solutions.items():
                starts.setdefault(orders, []).append(u)
        answer = None
        if cycle is not None:
            guesses = {
                orders: [default.order_guess(orders, cycle.tree.k_known, AHEAD)]
                for orders in cycle.combinations
            }
            shape = (default.spec.n_steps, default.spec.n_branches)
            independent = [np.full(shape, a) for a in INDEPENDENT_STARTS_MPS2]
            answer = tight_solution(default.spec, cycle, starts, guesses, independent)
        truth = {
            "orders": None if answer is None or answer.orders is None else list(answer.orders),
            "u0": None if answer is None else answer.u0,
            "cost": None if answer is None else answer.cost,
            "start": None if answer is None else answer.start,
        }
        checks[index] = {"truth": truth, "default": _record(index, observation.t_s, plan).__dict__}
        if ref_record is not None:
            references[index] = ref_record.__dict__
    return {
        "case": case_name,
        "planner": planner_name,
        "checks": checks,
        "references": references,
        "warm_references": {i: r.__dict__ for i, r in warm_references.items()},
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def exhaustive_case(task: tuple[str, str, int | None]) -> dict[str, Any]:
    """Worker: a multi-HV case replayed by the exhaustive search (``deadline_ms = inf``).

    Args:
        task: ``(case name, planner, replay limit)``.

    Returns:
        The replay's cycle records (its answers are the deadline route's reference).
    """
    _single_threaded()
    from .problems import load_case

    case_name, planner_name, limit = task
    case = load_case(PROBLEM_DIR / f"{case_name}.json")
    replay = time_default(case, planner_name, limit=limit, deadline_ms=math.inf)
    return {
        "case": case_name,
        "planner": planner_name,
        "cycles": [c.__dict__ for c in replay.cycles],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _joint_matches(record: dict[str, Any], truth: dict[str, Any]) -> tuple[bool, float, float]:
    """A deadline cycle's answer against the exhaustive search's; ``(ok, |du0|, dcost)``.

    Both fell back (no plan either way): a match; one did: a mismatch.
    """
    return _compare(record, truth, not truth["fallback"] and math.isfinite(truth["cost"]))


def joint_row(
    run_: CaseRun, exhaustive: list[dict[str, Any]], n_humans: int, deadline_ms: float | None
) -> dict[str, Any]:
    """One multi-HV case's figures: the deadline route against the exhaustive search.

    Args:
        run_: the timed replay (the default route, at the benchmark's deadline).
        exhaustive: the exhaustive search's cycle records of the same case.
        n_humans: the case's number of HVs.
        deadline_ms: the budget (``None``: none, the timed replay is exhaustive too).
    """
    records = [{**c.__dict__, "case": run_.case} for c in run_.cycles]
    truths = {r["index"]: r for r in exhaustive}
    ms = np.array([r["ms"] for r in records], dtype=float)
    limit = math.inf if deadline_ms is None else deadline_ms + DEADLINE_SLACK_MS
    mismatched: list[list[Any]] = []
    checked = 0
    same_u0 = 0  # both planned, the same first input
    cut_fallbacks = 0
    for r in records:
        r["overrun"] = bool(r["ms"] > limit)
        truth = truths.get(r["index"])
        r["answer"] = "-"
        if truth is None:
            continue
        checked += 1
        ok, du0, dcost = _joint_matches(r, truth)
        r["answer"] = "match" if ok else "mismatch"
        planned = not r["fallback"] and not truth["fallback"] and math.isfinite(truth["cost"])
        same_u0 += bool(planned and du0 <= U0_TOL_MPS2)
        if not ok:
            mismatched.append([r["index"], _finite(round(du0, 6)), _finite(round(dcost, 6))])
        # No cost lost is summed: a cut cycle's plan may come from the reduced tree (the
        # most probable scenario alone), whose cost is not the whole tree's expectation.
        truth_planned = math.isfinite(truth["cost"]) and not truth["fallback"]
        if (
            truth_planned
            and r.get("deadline_cut")
            and (r["fallback"] or not math.isfinite(r["cost"]))
        ):
            cut_fallbacks += 1
    truth_ms = np.array([r["ms"] for r in exhaustive], dtype=float)
    return {
        "case": run_.case,
        "scenario": run_.scenario,
        "planner": run_.planner,
        "n_humans": n_humans,
        "cycles": len(records),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "deadline_ms": deadline_ms,
        "cut_cycles": int(sum(bool(r.get("deadline_cut")) for r in records)),
        "overruns": int(sum(r["overrun"] for r in records)),
        "fallbacks": int(sum(bool(r["fallback"]) for r in records)),
        "checked_cycles": checked,
        "answer_mismatches": len(mismatched),
        "same_first_input": same_u0,
        # [cycle, |du0| [m/s^2], relative cost difference] of each mismatch
        "mismatched": mismatched,
        "cut_fallbacks": cut_fallbacks,
        "exhaustive": {
            "median_ms": float(np.median(truth_ms)) if truth_ms.size else None,
            "p95_ms": float(np.percentile(truth_ms, 95)) if truth_ms.size else None,
            "max_ms": float(truth_ms.max()) if truth_ms.size else None,
            "wall_s": float(truth_ms.sum()) / 1000.0,
        },
        "default_cycles": [_json_ready(r) for r in records],
    }


#: Closed-loop runs of the same episode per scenario; the wall time is their median.
LOOP_REPEATS = 3


def closed_loop(
    scenario_name: str, deadline_ms: float | None = None, repeats: int = LOOP_REPEATS
) -> dict[str, Any]:
    """Worker: one closed-loop episode with Branch MPC (planner built first, not timed),
    run ``repeats`` times (the same episode: same seed, a fresh planner each time); the
    median wall time gives the real-time factor of the episode, and without the
    engagement solve before the first cycle (``prepare``: the first problem solved once
    without the deadline, before the AV is under control; a no-op at ``inf``) that of
    the control loop.

    Args:
        scenario_name: the shipped scenario.
        repeats: episodes timed.
        deadline_ms: the planner's budget per cycle [ms] (``None``: the scenario's own,
            ``inf`` in the shipped ones).
    """
    _single_threaded()
    from sumo_branch.cosim import run_episode
    from sumo_branch.planners import make_planner
    from sumo_branch.scenario import load_scenario

    overrides = {} if deadline_ms is None else {"planner.deadline_ms": deadline_ms}
    scenario = load_scenario(scenario_name, **overrides)
    walls, engagements = [], []
    for _ in range(max(1, repeats)):
        planner = make_planner("branch", scenario)
        engagement = _timed_prepare(planner)
        start = time.perf_counter()
        result = run_episode(scenario, planner)
        walls.append(time.perf_counter() - start)
        engagements.append(engagement[0])
    wall_s = float(np.median(walls))
    loop_wall_s = float(np.median(np.subtract(walls, engagements)))
    duration_s = float(result.summary["duration_s"])
    budget = scenario.settings.planner.budget_ms
    return {
        "scenario": scenario_name,
        "planner": "branch",
        "deadline_ms": budget if math.isfinite(budget) else None,
        "duration_s": duration_s,
        "wall_s": wall_s,
        "wall_s_runs": walls,
        "real_time_factor": duration_s / wall_s,
        "prepare_s": float(np.median(engagements)),
        "loop_wall_s": loop_wall_s,
        "loop_real_time_factor": duration_s / loop_wall_s,
        "planning_cycles": result.summary["planning_cycles"],
        "fallbacks": result.summary["fallbacks"],
        "collision": result.summary["collision"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _timed_prepare(planner: Any) -> list[float]:
    """Time the planner's ``prepare`` (the engagement solve) in the episode: the list's
    one value [s] is what it took (0 where there is none, or it did nothing)."""
    from sumo_branch.planners.base import innermost

    spent = [0.0]
    inner = innermost(planner)
    original = getattr(inner, "prepare", None)
    if callable(original):

        def timed(observation: Any) -> None:
            start = time.perf_counter()
            try:
                original(observation)
            finally:
                spent[0] += time.perf_counter() - start

        inner.prepare = timed
    return spent


def calibrate(runs: int = CALIBRATION_RUNS) -> dict[str, Any]:
    """One fixed Ipopt solve timed ``runs`` times (after one untimed): the host's speed.

    The problem: cycle 0 of the case ``merge_keep`` (three branches, before the
    branching), the first order combination, Ipopt (the project's options) from the
    order-aware guess. Runs on different hosts compare by their ratio to it.
    """
    from sumo_branch.planners import make_planner
    from sumo_branch.planners.mpc.problem import AHEAD
    from sumo_branch.planners.mpc.solver import IPOPT

    from .problems import load_case

    case = load_case(PROBLEM_DIR / "merge_keep.json")
    planner = make_planner("branch", case.load_scenario())
    observation = case.observations[0]
    cycle = planner._cycle(observation, planner._branching_estimate(observation))
    orders = cycle.combinations[0]
    problem = planner.problem(orders)
    x0 = problem.rollout(planner.order_guess(orders, cycle.tree.k_known, AHEAD), cycle.p)
    problem.solve(cycle.p, x0, IPOPT)
    times = []
    for _ in range(max(1, runs)):
        start = time.perf_counter()
        result = problem.solve(cycle.p, x0, IPOPT)
        times.append((time.perf_counter() - start) * 1e3)
    return {
        "problem": f"merge_keep cycle 0, orders {'/'.join(orders)}, Ipopt from the guess",
        "ms": float(np.median(times)),
        "runs_ms": times,
        "iterations": result.iterations,
        "status": result.status,
    }


# -- statistics -------------------------------------------------------------------------
def _matches(record: dict[str, Any], truth: dict[str, Any]) -> tuple[bool, float, float]:
    """Whether a cycle's answer matches the tight solution; ``(ok, |du0|, dcost_rel)``."""
    return _compare(record, truth, truth["orders"] is not None)


def _compare(
    record: dict[str, Any], truth: dict[str, Any], truth_planned: bool
) -> tuple[bool, float, float]:
    """A cycle's answer against a reference answer; ``(ok, |du0|, dcost_rel)``: without a
    reference plan only a fallback matches."""
    solved = not record["fallback"] and math.isfinite(record["cost"])
    if not truth_planned:
        return (not solved), 0.0, 0.0
    if not solved:
        return False, math.inf, math.inf
    du0 = abs(record["u0"] - truth["u0"])
    dcost = abs(record["cost"] - truth["cost"]) / max(abs(truth["cost"]), 1.0)
    return du0 <= U0_TOL_MPS2 and dcost <= COST_TOL_REL, du0, dcost


def _route_stats(
    records: Sequence[dict[str, Any]],
    truths: dict[tuple[str, int], dict[str, Any]],
    answers: dict[tuple[str, int], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """A route's statistics; sets each record's ``answer`` (``match`` / ``mismatch``
    against the tight solution, ``-``: not checked).

    Args:
        records: the route's cycles.
        truths: the tight solutions per (case, cycle).
        answers: the answers to check per (case, cycle) instead of the records' own (the
            default route: the exhaustive search's, replayed by the checking workers —
            with a deadline the timed run's cuts depend on the host's load; what they
            cost is in the deadline's figures).
    """
    ms = np.array([r["ms"] for r in records], dtype=float)
    iterations = np.array([r["iterations"] for r in records], dtype=float)
    checked = mismatches = 0
    max_du0 = max_dcost = 0.0
    mismatched: list[list[Any]] = []
    for r in records:
        key = (r["case"], r["index"])
        truth = truths.get(key)
        answer = r if answers is None else answers.get(key)
        r["answer"] = "-"
        if truth is None or answer is None:
            continue
        ok, du0, dcost = _matches(answer, truth)
        r["answer"] = "match" if ok else "mismatch"
        checked += 1
        mismatches += not ok
        if not ok:
            mismatched.append([r["case"], r["index"], round(du0, 6), round(dcost, 6)])
        max_du0, max_dcost = max(max_du0, du0), max(max_dcost, dcost)
    fallbacks = int(sum(r["fallback"] for r in records))
    return {
        "cycles": len(records),
        "median_ms": float(np.median(ms)) if ms.size else None,
        "p95_ms": float(np.percentile(ms, 95)) if ms.size else None,
        "p99_ms": float(np.percentile(ms, 99)) if ms.size else None,
        "max_ms": float(ms.max()) if ms.size else None,
        "iterations_median": float(np.median(iterations)) if ms.size else None,
        "iterations_total": int(iterations.sum()),
        "fallbacks": fallbacks,
        "checked_cycles": checked,
        "answer_mismatches": mismatches,
        "failures": fallbacks + mismatches,
        # [case, cycle, |du0| [m/s^2], relative cost difference] of each mismatch
        "mismatched": mismatched,
        "max_du0_mps2": _finite(max_du0),
        "max_dcost_rel": _finite(max_dcost),
    }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _ratios(records: Sequence[dict[str, Any]], default_ms: dict[tuple[str, int], float]) -> list:
    """A route's cycle times over the default route's on the same cycles."""
    out = []
    for r in records:
        base = default_ms.get((r["case"], r["index"]))
        if base:
            out.append(r["ms"] / base)
    return out


def _json_ready(record: dict[str, Any]) -> dict[str, Any]:
    """A cycle record with its non-finite numbers as ``None`` (strict JSON)."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()
    }


def _deadline_stats(
    records: Sequence[dict[str, Any]],
    exhaustive: dict[tuple[str, int], dict[str, Any]],
    deadline_ms: float | None,
) -> dict[str, Any]:
    """The default route's deadline figures; sets each record's ``overrun``.

    Args:
        records: the default route's cycles (``ms``, ``cost``, ``deadline_cut``).
        exhaustive: per (case, cycle) the exhaustive search's record (the checking
            workers' replay with ``deadline_ms = inf``).
        deadline_ms: the budget (``None``: none).
    """
    limit = math.inf if deadline_ms is None else deadline_ms + DEADLINE_SLACK_MS
    over = [r["ms"] - deadline_ms for r in records] if deadline_ms is not None else []
    lost, lost_rel, fell_back = 0.0, 0.0, 0
    compared = 0
    gained = 0.0
    total = 0.0  # the exhaustive search's cost summed over every checked cycle
    for r in records:
        r["overrun"] = r["ms"] > limit
        inf_record = exhaustive.get((r["case"], r["index"]))
        if inf_record is not None and math.isfinite(inf_record["cost"]):
            total += abs(inf_record["cost"])
        if inf_record is None or not r.get("deadline_cut"):
            continue
        compared += 1
        if not math.isfinite(r["cost"]) and math.isfinite(inf_record["cost"]):
            fell_back += 1
        elif math.isfinite(r["cost"]) and math.isfinite(inf_record["cost"]):
            # a loss only: a cut cycle that came out cheaper (another local optimum, or
            # a different warm-start history) does not pay for another's loss
            diff = r["cost"] - inf_record["cost"]
            lost += max(diff, 0.0)
            gained += max(-diff, 0.0)
            lost_rel = max(lost_rel, diff / max(abs(inf_record["cost"]), 1.0))
    return {
        "deadline_ms": deadline_ms,
        "slack_ms": DEADLINE_SLACK_MS,
        "cut_cycles": int(sum(bool(r.get("deadline_cut")) for r in records)),
        "overruns": int(sum(r["overrun"] for r in records)),
        "max_over_deadline_ms": float(max(over)) if over else None,
        "cut_cycles_compared": compared,
        "cost_lost": lost,
        "cost_gained": gained,
        "cost_exhaustive_total": total,
        "cost_lost_rel": lost / total if total > 0 else None,
        "cost_lost_max_rel": lost_rel,
        "cut_fallbacks": fell_back,
    }


def summarise(
    default_runs: list[CaseRun],
    checks: list[dict[str, Any]],
    loops: list[dict[str, Any]],
    settings: dict[str, Any],
    calibration: dict[str, Any] | None = None,
    joint: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The benchmark's JSON document (``joint``: the multi-HV cases' rows)."""
    truths: dict[tuple[str, str, int], dict[str, Any]] = {}
    exhaustive: dict[tuple[str, str, int], dict[str, Any]] = {}
    references: dict[tuple[str, str], list[dict[str, Any]]] = {}
    warm_refs: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for item in checks:
        for index, record in item.get("warm_references", {}).items():
            warm_refs.setdefault((item["planner"], item["case"]), []).append(
                {**record, "case": item["case"], "index": int(index)}
            )
        for index, check in item["checks"].items():
            truths[(item["planner"], item["case"], int(index))] = check["truth"]
            exhaustive[(item["planner"], item["case"], int(index))] = check["default"]
        for index, record in item["references"].items():
            references.setdefault((item["planner"], item["case"]), []).append(
                {**record, "case": item["case"], "index": int(index)}
            )
    rows = []
    by_key: dict[tuple[str, str], list[CaseRun]] = {}
    for run in default_runs:
        by_key.setdefault((run.scenario, run.planner), []).append(run)
    for (scenario, planner), runs in sorted(by_key.items()):
        default_records = [{**c.__dict__, "case": run.case} for run in runs for c in run.cycles]
        planner_truths = {
            (case, index): truth for (p, case, index), truth in truths.items() if p == planner
        }
        ref_records = [r for run in runs for r in references.get((planner, run.case), [])]
        warm_records = [r for run in runs for r in warm_refs.get((planner, run.case), [])]
        default_ms = {(r["case"], r["index"]): r["ms"] for r in default_records}
        ratios = _ratios(ref_records, default_ms)
        warm_ratios = _ratios(warm_records, default_ms)
        # the tails compared on the same cycles: warm-Ipopt's p99 over the default's p99
        paired = [
            default_ms[(r["case"], r["index"])]
            for r in warm_records
            if (r["case"], r["index"]) in default_ms
        ]
        warm_p99_time_ratio = (
            float(np.percentile([r["ms"] for r in warm_records], 99) / np.percentile(paired, 99))
            if paired and len(paired) == len(warm_records)
            else None
        )
        ref_stats = _route_stats(ref_records, planner_truths) if ref_records else None
        warm_stats = _route_stats(warm_records, planner_truths) if warm_records else None
        planner_exhaustive = {
            (case, index): r for (p, case, index), r in exhaustive.items() if p == planner
        }
        default_stats = _route_stats(default_records, planner_truths, planner_exhaustive)
        deadline = _deadline_stats(default_records, planner_exhaustive, settings["deadline_ms"])
        rows.append(
            {
                "scenario": scenario,
                "planner": planner,
                "cases": [run.case for run in runs],
                "default": default_stats,
                "deadline": deadline,
                "default_cycles": [_json_ready(r) for r in default_records],
                "reference": ref_stats,
                "ratio_median": float(np.median(ratios)) if ratios else None,
                "ratio_min": float(np.min(ratios)) if ratios else None,
                "ratio_p99": float(np.percentile(ratios, 99)) if ratios else None,
                "ratio_pairs": len(ratios),
                "warm_reference": warm_stats,
                "warm_ratio_median": float(np.median(warm_ratios)) if warm_ratios else None,
                "warm_ratio_p99": float(np.percentile(warm_ratios, 99)) if warm_ratios else None,
                "warm_ratio_pairs": len(warm_ratios),
                "warm_p99_time_ratio": warm_p99_time_ratio,
            }
        )
    document = {
        "benchmark": "sumo_branch planning cycle",
        "mode": settings["mode"],
        "settings": settings,
        "machine": _machine(),
        "tolerances": {"u0_mps2": U0_TOL_MPS2, "cost_rel": COST_TOL_REL},
        "results": rows,
        "closed_loop": loops,
        "peak_memory_mb": {
            # the worker that ran the closed-loop episodes of every scenario (planners,
            # their problems and SUMO): what a study worker needs
            "worker": max((loop["peak_rss_mb"] for loop in loops), default=None),
            # the benchmark process itself (all planners of every scenario)
            "benchmark": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "checking_workers": max((item["peak_rss_mb"] for item in checks), default=None),
        },
    }
    document["answers_match"] = all(
        row["default"]["answer_mismatches"] == 0
        and (row["reference"] is None or row["reference"]["answer_mismatches"] == 0)
        for row in rows
    )
    document["joint"] = joint or []
    document["targets"] = {**_targets(rows, loops), **_joint_targets(document["joint"])}
    document["deadline"] = {
        "deadline_ms": settings["deadline_ms"],
        "slack_ms": DEADLINE_SLACK_MS,
        "cut_cycles": sum(row["deadline"]["cut_cycles"] for row in rows),
        "overruns": sum(row["deadline"]["overruns"] for row in rows),
    }
    document["calibration"] = calibration
    return document


def _targets(rows: list[dict[str, Any]], loops: list[dict[str, Any]]) -> dict[str, Any]:
    """Each target of :data:`TARGETS` with its value and whether it is met."""
    branch = {row["scenario"]: row for row in rows if row["planner"] == "branch"}
    out: dict[str, Any] = {}

    def check(name: str, value: float | None, ok: bool) -> None:
        out[name] = {"value": value, "met": bool(ok) if value is not None else None}

    if "merge" in branch:
        merge = branch["merge"]
        d = merge["default"]
        check("merge_median_ms<=2", d["median_ms"], d["median_ms"] <= TARGETS["merge_median_ms"])
        check("merge_p99_ms<=40", d["p99_ms"], d["p99_ms"] <= TARGETS["merge_p99_ms"])
        ratio = merge.get("warm_ratio_median")
        check(
            "merge_warm_ratio_median>=20",
            ratio,
            ratio is not None and ratio >= TARGETS["warm_ratio_median"],
        )
        tail = merge.get("warm_p99_time_ratio")
        check(
            "merge_warm_p99_time_ratio>=5",
            tail,
            tail is not None and tail >= TARGETS["warm_ratio_p99_time"],
        )
    for scenario in ("intersection", "traffic_light"):
        if scenario in branch:
            median = branch[scenario]["default"]["median_ms"]
            limit = TARGETS[f"{scenario}_median_ms"]
            check(f"{scenario}_median_ms<=2", median, median <= limit)
    ours = list(branch.values())
    timed = bool(ours) and all(row["deadline"]["deadline_ms"] is not None for row in ours)
    overruns = sum(row["deadline"]["overruns"] for row in ours) if timed else None
    check("overruns==0", overruns, overruns == 0)
    fallbacks = sum(row["deadline"]["cut_fallbacks"] for row in ours) if timed else None
    check("cut_fallbacks==0", fallbacks, fallbacks == 0)
    lost = sum(row["deadline"]["cost_lost"] for row in ours)
    total = sum(row["deadline"]["cost_exhaustive_total"] for row in ours)
    lost_rel = lost / total if timed and total > 0 else None
    check(
        "cost_lost_rel<=0.005",
        lost_rel,
        lost_rel is not None and lost_rel <= TARGETS["cost_lost_rel"],
    )
    checked = sum(row["default"]["checked_cycles"] for row in ours)
    matched = checked - sum(row["default"]["answer_mismatches"] for row in ours)
    fraction = matched / checked if checked else None
    check(
        "answers_match_fraction>=0.995",
        fraction,
        fraction is not None and fraction >= TARGETS["answers_match_fraction"],
    )
    # at the deadline when it ran there (the planner users get), else as shipped
    at_deadline = [loop for loop in loops if loop.get("deadline_ms") is not None] or loops
    for loop in at_deadline:  # the control loop's (documents before 2026-12-24: the episode's)
        rtf = loop.get("loop_real_time_factor", loop["real_time_factor"])
        check(
            f"{loop['scenario']}_real_time_factor>=20", rtf, rtf >= TARGETS["real_time_factor_min"]
        )
    return out


def _joint_targets(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Issue 13's targets on the Branch MPC rows of the cases with 3 HVs (none: empty)."""
    three = [r for r in rows if r["planner"] == "branch" and r["n_humans"] == 3]
    if not three:
        return {}
    times = [c["ms"] for r in three for c in r["default_cycles"]]
    median = float(np.median(times))
    timed = all(r["deadline_ms"] is not None for r in three)
    overruns = sum(r["overruns"] for r in three) if timed else None
    checked = sum(r["checked_cycles"] for r in three)
    fraction = (checked - sum(r["answer_mismatches"] for r in three)) / checked if checked else None
    answers_target = TARGETS["joint_answers_match_fraction"]
    return {
        "joint_3hv_median_ms<=10": {
            "value": median,
            "met": median <= TARGETS["joint_3hv_median_ms"],
        },
        "joint_3hv_overruns==0": {
            "value": overruns,
            "met": None if overruns is None else overruns == 0,
        },
        "joint_3hv_answers_match_fraction>=0.99": {
            "value": fraction,
            "met": None if fraction is None else fraction >= answers_target,
        },
    }


def _machine() -> dict[str, Any]:
    import casadi

    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        # when (UTC): machines of the same kind differ in speed from day to day
        "measured_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


# -- the run ----------------------------------------------------------------------------
def run(
    quick: bool = False,
    planners: Sequence[str] = PLANNERS,
    workers: int = 2,
    reference_every: int = 10,
    progress: bool = True,
    deadline_ms: float = DEADLINE_MS,
    case_names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Run the benchmark and return its document (see the module docstring).

    Args:
        quick: the CI mode (Branch MPC, three cases, a few checks).
        planners: the planners.
        workers: worker processes of the checks and the reference.
        reference_every: the reference runs on every n-th cycle.
        progress: progress lines on stderr.
        deadline_ms: the default route's budget per cycle [ms] (``inf``: exhaustive).
        case_names: only these recorded cases (``None``: every one, or the quick ones).

    Raises:
        ValueError: a case name that is not recorded (the message lists the recorded).
    """
    cases = load_cases(joint=None)
    if case_names is not None:
        known = [c.name for c in cases]
        unknown = [name for name in case_names if name not in known]
        if unknown or not case_names:
            raise ValueError(
                f"--cases: no recorded case {', '.join(unknown) or '(none given)'} "
                f"(recorded: {', '.join(known)})"
            )
        cases = [c for c in cases if c.name in case_names]
    if quick:
        cases = [c for c in cases if c.name in QUICK_CASES]
        planners = ("branch",)
    joint_cases = [c for c in cases if c.joint]
    cases = [c for c in cases if not c.joint]
    joint_planners = [p for p in planners if p in JOINT_PLANNERS]
    settings = {
        "mode": "quick" if quick else "full",
        "planners": list(planners),
        "cases": [c.name for c in cases],
        "joint_cases": [c.name for c in joint_cases],
        "reference_every": reference_every,
        "workers": workers,
        "deadline_ms": deadline_ms if math.isfinite(deadline_ms) else None,
    }

    def note(message: str) -> None:
        if progress:
            print(message, file=sys.stderr, flush=True)

    default_runs = []
    builds: dict[str, float] = {}
    for planner_name in planners:
        for case in cases:
            run_ = time_default(case, planner_name, builds=builds, deadline_ms=deadline_ms)
            default_runs.append(run_)
            ms = np.array([c.ms for c in run_.cycles])
            note(f"default {planner_name:<12} {case.name:<22} median {np.median(ms):7.2f} ms")
    joint_runs = []
    for planner_name in joint_planners:
        for case in joint_cases:
            run_ = time_default(case, planner_name, deadline_ms=deadline_ms)
            joint_runs.append(run_)
            ms = np.array([c.ms for c in run_.cycles])
            note(f"joint   {planner_name:<12} {case.name:<30} median {np.median(ms):7.2f} ms")
    tasks = []
    for planner_name in planners:
        for number, case in enumerate(cases):
            n = len(case.observations)
            if quick:
                reference_at = [_first_known(default_runs, planner_name, case.name)]
                check = sorted({0, 2, reference_at[0]})
            else:
                offset = (5 + 3 * number) % reference_every
                reference_at = list(range(offset, n, reference_every))
                check = list(range(n))
            tasks.append((case.name, planner_name, check, reference_at, None))
    calibration = calibrate()
    note(f"calibration: one Ipopt solve {calibration['ms']:.1f} ms (median of 5)")
    scenarios = sorted({c.scenario for c in cases})
    with ProcessPoolExecutor(max_workers=1) as pool:  # a fresh worker, alone
        repeats = 1 if quick else LOOP_REPEATS
        # at the shipped scenarios' setting (the exhaustive search) and at the deadline
        budgets = [None] + ([deadline_ms] if math.isfinite(deadline_ms) else [])
        jobs = [(name, budget) for budget in budgets for name in scenarios]
        loops = list(
            pool.map(
                functools.partial(closed_loop, repeats=repeats),
                [name for name, _ in jobs],
                [budget for _, budget in jobs],
            )
        )
    for loop in loops:
        loop["planner_build_s"] = builds.get(loop["scenario"])
        note(
            f"closed loop {loop['scenario']:<14}{_loop_budget(loop)} "
            f"real-time factor {loop['real_time_factor']:.1f}{_loop_only(loop)}"
        )
    checks = []
    exhaustive_runs = []
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        # the exhaustive joint replays first: they are the longest tasks
        joint_tasks = [(run_.case, run_.planner, None) for run_ in joint_runs]
        joint_futures = [pool.submit(exhaustive_case, task) for task in joint_tasks]
        for item in pool.map(check_case, tasks):
            note(f"checked {item['planner']:<12} {item['case']:<22} ({len(item['checks'])} cycles)")
            checks.append(item)
        for future in joint_futures:
            item = future.result()
            cycles = len(item["cycles"])
            note(f"exhaustive {item['planner']:<9} {item['case']:<30} ({cycles} cycles)")
            exhaustive_runs.append(item)
    joint = _joint_rows(joint_runs, exhaustive_runs, joint_cases, settings["deadline_ms"])
    return summarise(default_runs, checks, loops, settings, calibration, joint)


def _joint_rows(
    runs: list[CaseRun],
    exhaustive_runs: list[dict[str, Any]],
    cases: list[Case],
    deadline_ms: float | None,
) -> list[dict[str, Any]]:
    """The multi-HV cases' rows (:func:`joint_row`), in the order they were timed."""
    n_humans = {c.name: len(c.observations[0].humans) for c in cases}
    truths = {(item["planner"], item["case"]): item["cycles"] for item in exhaustive_runs}
    return [
        joint_row(run_, truths[(run_.planner, run_.case)], n_humans[run_.case], deadline_ms)
        for run_ in runs
    ]


def _first_known(runs: list[CaseRun], planner: str, case: str) -> int:
    """A cycle after the branch is known (cheap for the reference), else the last."""
    for run_ in runs:
        if run_.planner == planner and run_.case == case:
            for cycle in run_.cycles:
                if cycle.phase == "known":
                    return cycle.index + 5
            return len(run_.cycles) - 1
    return 0


#: Keys every benchmark document has (what the formatters read).
DOCUMENT_KEYS = ("mode", "settings", "machine", "results", "closed_loop", "peak_memory_mb")


def load_document(path: Path) -> dict[str, Any]:
    """A benchmark document saved with ``--out``.

    Raises:
        ValueError: the file is missing, not JSON or not a benchmark document (the
            message names the file and the reason).
    """
    try:
        document = json.loads(path.read_text())
    except OSError as err:
        raise ValueError(f"{path}: cannot read: {err.strerror or err}") from err
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not JSON: {err}") from err
    if not isinstance(document, dict):
        raise ValueError(f"{path}: not a benchmark document (a JSON object expected)")
    missing = [key for key in DOCUMENT_KEYS if key not in document]
    if missing:
        raise ValueError(f"{path}: not a benchmark document: no field {', '.join(missing)}")
    return document


def format_markdown(document: dict[str, Any]) -> str:
    """The document's main figures as the README's Markdown table (times in ms)."""
    machine = document["machine"]
    # documents saved before ``measured_at`` existed have no date
    measured = f", measured {machine['measured_at'][:10]}" if "measured_at" in machine else ""
    lines = [
        f"Machine: {machine['cpu']}, {machine['cpus']} CPUs, Python {machine['python']}, "
        f"CasADi {machine['casadi']}{measured}; {document['mode']} run, reference every "
        f"{document['settings']['reference_every']}th cycle.",
        "",
        "| scenario | planner | median | p95 | p99 | max | failures / checked | cut / overruns |"
        " reference median | reference p95 | ratio (median, min) |"
        " warm-Ipopt median | warm ratio (median, p99) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def fmt(x: Any, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    for row in document["results"]:
        default, reference = row["default"], row["reference"] or {}
        # documents saved before the deadline / the warm-Ipopt route have no such figures
        deadline = row.get("deadline") or {}
        warm = row.get("warm_reference") or {}
        lines.append(
            f"| {row['scenario']} | {row['planner']} | {fmt(default['median_ms'], '.2f')} | "
            f"{fmt(default['p95_ms'], '.1f')} | {fmt(default.get('p99_ms'), '.1f')} | "
            f"{fmt(default['max_ms'], '.0f')} | "
            f"{default['failures']} / {default['checked_cycles']} | "
            f"{fmt(deadline.get('cut_cycles'), 'd')} / {fmt(deadline.get('overruns'), 'd')} | "
            f"{fmt(reference.get('median_ms'), '.0f')} | {fmt(reference.get('p95_ms'), '.0f')} | "
            f"{fmt(row['ratio_median'], '.0f')}x, {fmt(row['ratio_min'], '.0f')}x | "
            f"{fmt(warm.get('median_ms'), '.1f')} | {fmt(row.get('warm_ratio_median'), '.1f')}x, "
            f"{fmt(row.get('warm_ratio_p99'), '.1f')}x |"
        )
    lines.append("")
    for loop in document["closed_loop"]:
        lines.append(
            f"- closed loop, {loop['scenario']}{_loop_budget(loop)}: {loop['duration_s']:.0f} s "
            f"simulated in {loop['wall_s']:.2f} s, real-time factor "
            f"{loop['real_time_factor']:.1f}{_loop_only(loop)}"
        )
    memory = document["peak_memory_mb"]
    lines.append(
        f"- peak memory (`ru_maxrss`): closed-loop worker {fmt(memory['worker'], '.0f')} MB, "
        f"benchmark process {fmt(memory['benchmark'], '.0f')} MB"
    )
    lines.extend(_deadline_lines(document, "- ", targets=True))
    joint = _joint_lines(document)
    if joint:
        lines.extend(["", *joint])
    return "\n".join(lines)


def _joint_lines(document: dict[str, Any]) -> list[str]:
    """The multi-HV cases as a Markdown table (none for documents saved before them)."""
    rows = document.get("joint") or []
    if not rows:
        return []
    lines = [
        "| multi-HV case | planner | HVs | median | p95 | p99 | max | cut / overruns "
        "| answers = exhaustive | same first input | exhaustive: median / max |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        matched = r["checked_cycles"] - r["answer_mismatches"]
        lines.append(
            f"| {r['case']} | {r['planner']} | {r['n_humans']} | {r['median_ms']:.1f} | "
            f"{r['p95_ms']:.0f} | {r['p99_ms']:.0f} | {r['max_ms']:.0f} | "
            f"{r['cut_cycles']} / {r['overruns']} | {matched} / {r['checked_cycles']} | "
            f"{r.get('same_first_input', '-')} | "
            f"{r['exhaustive']['median_ms']:.0f} / {r['exhaustive']['max_ms']:.0f} |"
        )
    return lines


def _loop_only(loop: dict[str, Any]) -> str:
    """``; the control loop: ...`` where an engagement solve ran before the first cycle."""
    engagement = loop.get("prepare_s")
    if engagement is None or engagement < 1e-3:  # none, or a no-op (no deadline)
        return ""
    return (
        f"; the control loop {loop['loop_wall_s']:.2f} s, {loop['loop_real_time_factor']:.1f}x, "
        f"after the engagement solve (`prepare`) of {engagement * 1e3:.0f} ms"
    )


def _loop_budget(loop: dict[str, Any]) -> str:
    """`` (deadline 100 ms)`` / `` (deadline inf)`` for a closed-loop line; documents saved
    before the closed loop ran at a deadline say nothing."""
    if "deadline_ms" not in loop:
        return ""
    budget = loop["deadline_ms"]
    return f" (deadline {'inf' if budget is None else f'{budget:g} ms'})"


def _deadline_lines(document: dict[str, Any], prefix: str, targets: bool = False) -> list[str]:
    """The deadline and calibration lines (none for documents saved before them)."""
    lines = []
    deadline = document.get("deadline")
    if deadline is not None:
        budget = deadline["deadline_ms"]
        lines.append(
            f"{prefix}deadline {'inf' if budget is None else f'{budget:g} ms'} (slack "
            f"{deadline['slack_ms']:g} ms): {deadline['cut_cycles']} cycles cut, "
            f"{deadline['overruns']} overruns"
        )
        per_planner: dict[str, list[float]] = {}
        for row in document["results"]:
            figures = row["deadline"]
            if budget is None or "cost_exhaustive_total" not in figures:
                continue  # no deadline, or a document saved before these figures
            sums = per_planner.setdefault(row["planner"], [0.0, 0.0, 0.0])
            sums[0] += figures["cost_lost"]
            sums[1] += figures["cost_exhaustive_total"]
            sums[2] += figures["cut_fallbacks"]
        if per_planner:
            parts = [
                f"{name} {lost:.4g} of {total:.6g} ({100 * lost / total:.3f} %, "
                f"{fallbacks:.0f} cut into braking)"
                for name, (lost, total, fallbacks) in sorted(per_planner.items())
                if total > 0
            ]
            lines.append(
                f"{prefix}cost lost to the deadline against `inf`, summed over every "
                f"recorded cycle: {'; '.join(parts)}"
            )
    mismatched = [
        f"{row['planner']} {case} cycle {index}"
        for row in document["results"]
        for case, index, *_ in row["default"].get("mismatched", [])
    ]
    if mismatched:
        lines.append(f"{prefix}answers off the tight solution: {', '.join(mismatched)}")
    for name, target in (document.get("targets") or {}).items() if targets else ():
        value = target["value"]
        shown = "-" if value is None else f"{value:.4g}"
        state = {True: "met", False: "NOT met", None: "not measured"}[target["met"]]
        lines.append(f"{prefix}target {name}: {shown} ({state})")
    calibration = document.get("calibration")
    if calibration is not None:
        lines.append(
            f"{prefix}calibration (one fixed Ipopt solve, median of "
            f"{len(calibration['runs_ms'])}): {calibration['ms']:.1f} ms"
        )
    return lines


def format_table(document: dict[str, Any]) -> str:
    """The document's main figures as a plain-text table."""
    lines = [
        f"{'scenario':<14}{'planner':<13}{'route':<10}{'median':>9}{'p95':>9}{'max':>9}"
        f"{'iters':>7}{'fail':>6}{'du0':>10}{'dcost':>10}{'ratio':>8}"
    ]

    def fmt(x: Any, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    for row in document["results"]:
        for route, label in (
            ("default", "default"),
            ("reference", "reference"),
            ("warm_reference", "warm"),
        ):
            stats = row.get(route)
            if stats is None:
                continue
            ratio = {
                "reference": fmt(row["ratio_median"], ".0f"),
                "warm_reference": fmt(row.get("warm_ratio_median"), ".1f"),
            }.get(route, "")
            lines.append(
                f"{row['scenario']:<14}{row['planner']:<13}{label:<10}"
                f"{fmt(stats['median_ms'], '.2f'):>9}{fmt(stats['p95_ms'], '.1f'):>9}"
                f"{fmt(stats['max_ms'], '.0f'):>9}{fmt(stats['iterations_median'], '.0f'):>7}"
                f"{stats['failures']:>6}{fmt(stats['max_du0_mps2'], '.1e'):>10}"
                f"{fmt(stats['max_dcost_rel'], '.1e'):>10}{ratio:>8}"
            )
    lines.append("")
    for loop in document["closed_loop"]:
        lines.append(
            f"closed loop {loop['scenario']:<14}{_loop_budget(loop)} {loop['duration_s']:.0f} s "
            "simulated in "
            f"{loop['wall_s']:.2f} s (median of {len(loop.get('wall_s_runs', [0]))}): "
            f"real-time factor {loop['real_time_factor']:.1f}{_loop_only(loop)} "
            f"(planner built once per process in {fmt(loop['planner_build_s'], '.1f')} s)"
        )
    memory = document["peak_memory_mb"]
    lines.append(
        f"peak memory (ru_maxrss): closed-loop worker {fmt(memory['worker'], '.0f')} MB, "
        f"benchmark process {fmt(memory['benchmark'], '.0f')} MB"
    )
    for row in document["results"]:
        deadline = row.get("deadline")
        if deadline is None:
            continue
        lines.append(
            f"deadline {row['scenario']:<14}{row['planner']:<13}cut {deadline['cut_cycles']}, "
            f"overruns {deadline['overruns']}, max over the deadline "
            f"{fmt(deadline['max_over_deadline_ms'], '.1f')} ms, cost lost "
            f"{deadline['cost_lost']:.3g} on {deadline['cut_cycles_compared']} compared cycles "
            f"(max {deadline['cost_lost_max_rel']:.2g} relative), fallbacks "
            f"{deadline['cut_fallbacks']}"
        )
    lines.extend(_deadline_lines(document, ""))
    for r in document.get("joint") or []:
        lines.append(
            f"joint {r['case']:<33}{r['planner']:<8}{r['n_humans']} HVs: median "
            f"{r['median_ms']:.1f} p95 {r['p95_ms']:.0f} max {r['max_ms']:.0f} ms, cut "
            f"{r['cut_cycles']}, overruns {r['overruns']}, answers = exhaustive "
            f"{r['checked_cycles'] - r['answer_mismatches']} / {r['checked_cycles']}, "
            f"exhaustive median {r['exhaustive']['median_ms']:.0f} ms"
        )
    lines.append(f"answers match the tight solution: {document['answers_match']}")
    for name, target in document["targets"].items():
        met = {True: "met", False: "NOT met", None: "-"}[target["met"]]
        lines.append(f"target {name}: {fmt(target['value'], '.2f')} {met}")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The benchmark's options (shared with ``sumo-branch bench``)."""
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="a few problems (CI)")
    parser.add_argument("--markdown", action="store_true", help="print the README's Markdown table")
    parser.add_argument(
        "--planners", default=",".join(PLANNERS), help="comma-separated (default: all)"
    )
    parser.add_argument(
        "--cases",
        metavar="NAMES",
        help="comma-separated recorded cases (benchmarks/problems/; default: all)",
    )
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument(
        "--reference-every",
        type=int,
        default=10,
        metavar="N",
        help="run the reference on every N-th cycle (default 10)",
    )
    parser.add_argument(
        "--deadline-ms",
        type=float,
        default=DEADLINE_MS,
        metavar="MS",
        help=f"the default route's budget per cycle [ms], or inf (default {DEADLINE_MS:g})",
    )
    parser.add_argument("--out", type=Path, help="also write the JSON document here")
    parser.add_argument(
        "--from",
        dest="from_file",
        type=Path,
        metavar="FILE",
        help="show a saved JSON document (table, --markdown or --json) instead of running",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (``python -m benchmarks.bench``)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run_from_args(args)


def run_from_args(args: argparse.Namespace) -> int:
    """Run with parsed options; prints the table (or ``--json``); returns the status."""
    if args.from_file is not None:
        try:
            document = load_document(args.from_file)
        except ValueError as err:
            print(f"benchmark: {err}", file=sys.stderr)
            return 2
    else:
        planners = [p for p in args.planners.split(",") if p]
        names = None if args.cases is None else [c for c in args.cases.split(",") if c]
        try:
            document = run(
                quick=args.quick,
                planners=planners,
                workers=args.workers,
                reference_every=args.reference_every,
                deadline_ms=args.deadline_ms,
                case_names=names,
            )
        except ValueError as err:
            print(f"benchmark: {err}", file=sys.stderr)
            return 2
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(document, allow_nan=False))
    elif args.markdown:
        print(format_markdown(document))
    else:
        print(format_table(document))
    deadline = document.get("deadline") or {}
    if args.from_file is None and deadline.get("overruns"):
        print(
            f"benchmark: {deadline['overruns']} cycle(s) ended more than "
            f"{deadline['slack_ms']:g} ms after the {deadline['deadline_ms']:g} ms deadline",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
