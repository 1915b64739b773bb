"""The whole joint tree's gaps start from the one-scenario tree's solutions (deadline)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from benchmarks.problems import load_cases
from sumo_branch.planners.base import innermost
from sumo_branch.planners.mpc import joint_planner
from sumo_branch.planners.registry import make_planner


def _planner(deadline_ms: float):  # type: ignore[no-untyped-def]
    case = next(c for c in load_cases(joint=True) if c.name.startswith("merge_stream"))
    scenario = case.load_scenario().with_overrides(**{"planner.deadline_ms": deadline_ms})
    planner = innermost(make_planner("branch", scenario))
    assert isinstance(planner, joint_planner.JointTreeMpcPlanner)
    return planner, case.observations


@pytest.mark.sumo
def test_a_gap_for_every_scenario_starts_from_the_one_scenario_trees_solution(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With a budget (here one that never runs out, so nothing depends on the host's
    speed) the most probable scenario's tree is searched first; the whole tree's
    combination with one gap for every scenario then starts from that tree's solution
    of the gap, in every scenario — not from the incumbent of another gap, from which
    in a slow cycle the solve could not converge (an AV that waited behind the stream
    for 20 s). Without a budget there is no first search and nothing changes."""
    planner, observations = _planner(1e9)
    reduced: dict[tuple[int, ...], np.ndarray] = {}
    starts: list[tuple[tuple[tuple[int, ...], ...], np.ndarray, np.ndarray, Any]] = []
    original_solve = planner._solve
    original_guess = planner._guess

    def solve(cycle, options, best, t_s, method=joint_planner.SQP):  # type: ignore[no-untyped-def]
        solved = original_solve(cycle, options, best, t_s, method)
        if cycle.tree.n_columns == 1 and solved.prediction is not None:
            reduced[options[0]] = np.asarray(solved.prediction.u)[:, 0]
        return solved

    def guess(cycle, p, best, t_s, options=()):  # type: ignore[no-untyped-def]
        x0 = original_guess(cycle, p, best, t_s, options)
        starts.append((options, np.asarray(x0).ravel(), p, cycle))
        return x0

    monkeypatch.setattr(planner, "_solve", solve)
    monkeypatch.setattr(planner, "_guess", guess)
    checked = 0
    for observation in observations[:1]:
        reduced.clear()
        starts.clear()
        plan = planner.plan(observation)
        assert not plan.fallback, plan.status
        for options, x0, p, cycle in starts:
            n_columns = cycle.tree.n_columns
            if n_columns == 1 or len(set(options)) != 1 or options[0] not in reduced:
                continue
            u = reduced[options[0]]
            expected = cycle.problem.rollout(np.repeat(u[:, None], n_columns, axis=1), p)
            np.testing.assert_array_equal(x0, np.asarray(expected).ravel())
            checked += 1
    assert checked >= 2



@pytest.mark.sumo
@pytest.mark.parametrize(("deadline_ms", "searched"), [(math.inf, "whole"), (1e9, "one, whole")])
def test_only_a_budget_searches_the_most_probable_scenarios_tree_first(
    monkeypatch: pytest.MonkeyPatch, deadline_ms: float, searched: str
) -> None:
    """Without a budget the whole tree alone is searched (the exhaustive search, whose
    guesses the one-scenario solutions never reach); with one, that tree first."""
    planner, observations = _planner(deadline_ms)
    sizes: list[int] = []

    def search(cycle, budget, t_s, quick=False):  # type: ignore[no-untyped-def]
        sizes.append(cycle.tree.n_columns)
        return None, [], False

    monkeypatch.setattr(planner, "_search", search)
    planner.plan(observations[0])
    whole = max(sizes)
    assert whole > 1
    assert ", ".join("one" if n == 1 else "whole" for n in sizes) == searched
