"""Closed loop in SUMO with every planner and scenario over many seeds (slow; run by CI).

The HV's decision is sampled as in the simulator (one draw per seed). Every episode must
be collision-free, respect the red light and have no unhandled solver failure: a cycle
whose solve failed must have been handled by the safe fallback (``Plan.fallback``), and
the fallback must stay rare.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import pytest

PLANNERS = ("branch", "robust", "prescient", "contingency")
SCENARIOS = ("merge", "intersection", "traffic_light")
SEEDS = int(os.environ.get("SUMO_BRANCH_CLOSED_LOOP_SEEDS", "30"))

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def _episodes(scenario_name: str, planner_name: str, seeds: range) -> list[dict]:
    """Run episodes in one worker process (one libsumo per process)."""
    from sumo_branch.cosim import run_episode
    from sumo_branch.planners import make_planner
    from sumo_branch.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    planner = make_planner(planner_name, scenario)  # built once, warm across episodes
    summaries = []
    for seed in seeds:
        result = run_episode(scenario, planner, seed=seed)
        unhandled = sum(1 for _, p in result.plans if p.status != "ok" and not p.fallback)
        summaries.append({**result.summary, "unhandled_failures": unhandled})
    return summaries


@pytest.fixture(scope="module")
def closed_loop() -> dict[tuple[str, str], list[dict]]:
    jobs = [(s, p) for s in SCENARIOS for p in PLANNERS]
    with ProcessPoolExecutor(
        max_workers=min(2, os.cpu_count() or 1), mp_context=get_context("spawn")
    ) as pool:
        futures = {job: pool.submit(_episodes, *job, range(SEEDS)) for job in jobs}
        return {job: future.result() for job, future in futures.items()}


@pytest.mark.parametrize("scenario_name", SCENARIOS)
@pytest.mark.parametrize("planner_name", PLANNERS)
def test_every_planner_is_safe_over_many_seeds(
    closed_loop: dict[tuple[str, str], list[dict]], scenario_name: str, planner_name: str
) -> None:
    summaries = closed_loop[(scenario_name, planner_name)]
    assert len(summaries) == SEEDS
    for s in summaries:
        label = f"{scenario_name}/{planner_name}/seed {s['seed']}"
        assert not s["collision"], (label, s["min_gap_m"])
        assert not s["red_light_violation"], label
        assert s["unhandled_failures"] == 0, label
        assert s["fallbacks"] <= 0.05 * s["planning_cycles"], (label, s["fallbacks"])
        if s["hv_decision"] != "red":  # a red light may hold the AV past the episode's end
            assert s["travel_time_s"] is not None, f"{label}: the AV never got through"
    if SEEDS >= 30:  # the rarest outcome has p > 0.15: 30 seeds all alike has p < 0.01
        decisions = {s["hv_decision"] for s in summaries}
        assert len(decisions) > 1, f"{scenario_name}: all {SEEDS} seeds drew {decisions}"
