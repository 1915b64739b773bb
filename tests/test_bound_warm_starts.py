"""The bounds' dual ascent from last cycle's multipliers (planners with a deadline)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.problems import load_cases
from sumo_branch.planners.mpc import CONFIGS, TreeMpcPlanner
from sumo_branch.planners.mpc import bounds as bounds_module
from sumo_branch.planners.mpc.bounds import DualWarmStarts


def test_a_row_starts_from_its_multiplier_one_step_later() -> None:
    warm = DualWarmStarts(dt_s=0.2)
    key = (0, ("behind", "ahead"))
    labels = [(1, "ahead", "low", 3), (1, "ahead", "low", 4), (0, "behind", "high", 5)]
    warm.keep(key, 1.0, labels, np.array([2.0, 5.0, 1.5]))
    assert warm.start(key, 1.0, labels).tolist() == [2.0, 5.0, 1.5]
    later = [(1, "ahead", "low", 3), (1, "ahead", "low", 2), (0, "behind", "high", 9)]
    # one step (0.2 s) later row k takes row k + 1's multiplier; a new row starts at 0
    assert warm.start(key, 1.2, later).tolist() == [5.0, 2.0, 0.0]
    assert warm.start((1, ("behind", "ahead")), 1.2, later) is None  # no record


def _cycles(warm: bool, monkeypatch: pytest.MonkeyPatch, n_cycles: int):
    """Plan a recorded merge case with a budget that never runs out (warm starts on, no
    cycle cut, so the same combinations are bounded on any host); the plans and the
    FISTA iterations run."""
    case = next(c for c in load_cases() if c.name == "merge_keep_study")
    scenario = case.load_scenario().with_overrides(**{"planner.deadline_ms": 1e9})
    planner = TreeMpcPlanner(scenario, CONFIGS["branch"])
    if not warm:
        monkeypatch.setattr(planner._bound_duals, "start", lambda *args: None)
    iterations = [0]
    ascent = bounds_module._dual_ascent

    def counted(gram, residual, initial=None):
        for multipliers in ascent(gram, residual, initial):
            iterations[0] += bounds_module.CHECK_EVERY
            yield multipliers

    planner.prepare(case.observations[0])  # untimed, no deadline: from zero
    monkeypatch.setattr(bounds_module, "_dual_ascent", counted)
    plans = [(o, planner.plan(o)) for o in case.observations[:n_cycles]]
    monkeypatch.setattr(bounds_module, "_dual_ascent", ascent)
    return scenario, plans, iterations[0]


def test_warm_started_bounds_hold_and_cost_fewer_iterations(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Before the HV decides, where the merge's bounds work hardest: every combination
    bounded from a warm start solves, alone and without a deadline, no cheaper than its
    bound, and the warm starts need far fewer dual iterations than starts from zero."""
    scenario, plans, warm_iterations = _cycles(True, monkeypatch, 8)
    _, _, cold_iterations = _cycles(False, monkeypatch, 8)
    assert warm_iterations < 0.5 * cold_iterations, (warm_iterations, cold_iterations)
    exact = scenario.with_overrides(**{"planner.deadline_ms": float("inf")})
    checked = 0
    for observation, plan in plans[1:]:  # the first timed cycle has no record to start from
        for entry in plan.info["combinations"]:
            if not entry["status"].startswith("bounded"):
                continue
            bound = float(entry["status"].split()[1])
            orders = tuple(entry["orders"])
            alone = TreeMpcPlanner(exact, CONFIGS["branch"], combinations=[orders])
            result = alone.plan(observation)
            if not result.fallback:
                assert result.cost >= bound - 1e-6 * max(1.0, abs(bound)), (orders, bound)
                checked += 1
    assert checked >= 10
