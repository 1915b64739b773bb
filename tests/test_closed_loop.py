"""Closed loop in SUMO with every MPC planner and scenario over randomised episodes (slow;
run by CI): the paper's scenarios and the networks nobody here wrote with one HV, and the
multi-HV scenarios (at the end of this file). One file, so that one pytest-xdist worker
runs the two process pools one after the other: at most three busy processes on two
cores, as a study beside the rest of the suite.

Each seed draws its own initial state from the scenario's ``[initial]`` ranges
(``Scenario.with_random_initial``: both vehicles' departure positions and speeds, the
HV's reference speed before ``s_br`` and its branching point; the light's ``s_br``), as
``sumo-branch run --random-initial`` does, and its own decision draw. So every seed is
its own episode, not a re-draw of the decision on one fixed start. The planner is built
for each drawn scenario (its NLPs are cached per model, so this costs no rebuild).

Every episode must be collision-free (our gap check and SUMO's own list), respect the red
light, have no unhandled solver failure (a failed cycle must be handled by the safe
fallback, ``Plan.fallback``) and need no fallback at all.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import pytest

PLANNERS = ("branch", "robust", "prescient", "contingency")
SCENARIOS = ("merge", "intersection", "traffic_light")
SEEDS = int(os.environ.get("SUMO_BRANCH_CLOSED_LOOP_SEEDS", "30"))
#: Scenarios on networks nobody here wrote (netgenerate grid, OSM import), fewer seeds.
NETWORK_SCENARIOS = ("grid_crossing", "osm_crossing")
NETWORK_SEEDS = int(os.environ.get("SUMO_BRANCH_NETWORK_SEEDS", "10"))

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def _episodes(
    scenario_name: str, planner_name: str, seeds: range, name_planner: bool = False
) -> list[dict]:
    """Run randomised episodes in one worker process (one libsumo per process): per
    episode its summary, the draw, the unhandled failures and the first recorded states
    (``name_planner``: the scenario's ``planner.name`` set to the planner, as the
    multi-HV runs of ``tests/test_joint.py`` do)."""
    from sumo_branch.cosim import run_episode
    from sumo_branch.planners import make_planner
    from sumo_branch.scenario import load_scenario

    base = load_scenario(scenario_name, **({"planner.name": planner_name} if name_planner else {}))
    summaries = []
    for seed in seeds:
        initial = base.random_initial(seed)
        scenario = base.with_overrides(**initial)
        planner = make_planner(planner_name, scenario)  # NLPs are shared per process
        result = run_episode(scenario, planner, seed=seed)
        unhandled = sum(1 for _, p in result.plans if p.status != "ok" and not p.fallback)
        first = result.records.iloc[0]
        summaries.append(
            {
                **result.summary,
                "initial": initial,
                "unhandled_failures": unhandled,
                "first_ego_s_m": float(first["ego_s_m"]),
                "first_ego_v_mps": float(first["ego_v_mps"]),
                "first_human_s_m": (
                    None
                    if scenario.human_conflict is None
                    else float(first["human_xi_m"]) + scenario.human_conflict.s_conflict_m
                ),
                "first_human_v_mps": float(first["human_v_mps"]),
                # every recorded vehicle's, in the summary's role order (ego first)
                "first_speeds_mps": [
                    float(first[f"{vehicle}_v_mps"])
                    for vehicle in result.summary["roles"]
                    if f"{vehicle}_v_mps" in first.index
                ],
                "roles": list(result.summary["roles"]),
            }
        )
    return summaries


@pytest.fixture(scope="module")
def closed_loop() -> dict[tuple[str, str], list[dict]]:
    jobs = [(s, p, SEEDS) for s in SCENARIOS for p in PLANNERS]
    jobs += [(s, p, NETWORK_SEEDS) for s in NETWORK_SCENARIOS for p in PLANNERS]
    with ProcessPoolExecutor(
        max_workers=min(2, os.cpu_count() or 1), mp_context=get_context("spawn")
    ) as pool:
        futures = {(s, p): pool.submit(_episodes, s, p, range(n)) for s, p, n in jobs}
        return {job: future.result() for job, future in futures.items()}


@pytest.mark.parametrize("scenario_name", SCENARIOS)
def test_every_seed_draws_its_own_initial_state(
    closed_loop: dict[tuple[str, str], list[dict]], scenario_name: str
) -> None:
    """The draws differ from seed to seed, are the same for every planner (paired
    comparisons), lie in the stated ranges, and are what SUMO actually started from."""
    from sumo_branch.scenario import load_scenario

    ranges = load_scenario(scenario_name).settings.initial
    per_planner = [closed_loop[(scenario_name, p)] for p in PLANNERS]
    draws = [tuple(sorted(s["initial"].items())) for s in per_planner[0]]
    assert len(set(draws)) == SEEDS, f"{scenario_name}: repeated initial states"
    for summaries in per_planner[1:]:
        assert [tuple(sorted(s["initial"].items())) for s in summaries] == draws
    for summaries in per_planner:
        for s in summaries:
            assert set(s["initial"]) == set(ranges)
            for key, value in s["initial"].items():
                low, high = ranges[key]
                assert low <= value <= high, (key, value)
            # The AV's first recorded state is the drawn departure (SUMO inserted it
            # there, at that speed; 1e-6: the draw's rounding).
            ego_pos = s["initial"].get("ego.depart_pos_m")
            if ego_pos is not None:
                assert s["first_ego_s_m"] == pytest.approx(ego_pos, abs=1e-6)
            assert s["first_ego_v_mps"] == pytest.approx(s["initial"]["ego.depart_speed_mps"])
            human_pos = s["initial"].get("human.depart_pos_m")
            if human_pos is not None:  # the HV too (1e-6 m: the draw's rounding)
                assert s["first_human_s_m"] == pytest.approx(human_pos, abs=1e-6)
                speed = s["initial"]["human.depart_speed_mps"]
                assert s["first_human_v_mps"] == pytest.approx(speed)


@pytest.mark.parametrize("scenario_name", SCENARIOS)
@pytest.mark.parametrize("planner_name", PLANNERS)
def test_every_planner_is_safe_over_randomised_episodes(
    closed_loop: dict[tuple[str, str], list[dict]], scenario_name: str, planner_name: str
) -> None:
    summaries = closed_loop[(scenario_name, planner_name)]
    assert len(summaries) == SEEDS
    for s in summaries:
        label = f"{scenario_name}/{planner_name}/seed {s['seed']} {s['initial']}"
        assert not s["collision"], (label, s["min_gap_m"], s["sumo_collisions"])
        assert not s["red_light_violation"], label
        assert s["unhandled_failures"] == 0, label
        # No fallback at all: measured 0 in 36 000 cycles of these 360 episodes
        # (2026-12-16). A fallback is a cycle no combination solved; the fallback itself is
        # tested on constructed failures in test_mpc.py, here the planner must not need it.
        assert s["fallbacks"] == 0, (label, s["fallbacks"], s["solver_failures"])
        if s["hv_decision"] != "red":  # a red light may hold the AV past the episode's end
            assert s["travel_time_s"] is not None, f"{label}: the AV never got through"
    if SEEDS >= 30:  # the rarest outcome has p >= 0.15: 30 seeds all alike has p < 0.01
        decisions = {s["hv_decision"] for s in summaries}
        assert len(decisions) > 1, f"{scenario_name}: all {SEEDS} seeds drew {decisions}"


@pytest.mark.parametrize("scenario_name", NETWORK_SCENARIOS)
@pytest.mark.parametrize("planner_name", PLANNERS)
def test_every_planner_is_safe_on_networks_nobody_here_wrote(
    closed_loop: dict[tuple[str, str], list[dict]], scenario_name: str, planner_name: str
) -> None:
    """The grid (the AV passes two junctions first) and the OSM import, randomised as
    above. Travel time is not asserted: the goal (zone end + 30 m) lies ~18 s away at
    v_ref on the grid, so an AV that yields to a crossing HV may not reach it in 20 s."""
    summaries = closed_loop[(scenario_name, planner_name)]
    assert len(summaries) == NETWORK_SEEDS
    assert len({tuple(sorted(s["initial"].items())) for s in summaries}) == NETWORK_SEEDS
    for s in summaries:
        label = f"{scenario_name}/{planner_name}/seed {s['seed']} {s['initial']}"
        assert not s["collision"], (label, s["min_gap_m"], s["sumo_collisions"])
        assert s["unhandled_failures"] == 0, label
        assert s["fallbacks"] == 0, (label, s["fallbacks"], s["solver_failures"])  # as above
        assert s["planning_cycles"] == 100, label  # the route outlasts the 20 s episode


# -- several HVs (issue 13) ---------------------------------------------------------
#
# Safety with several HVs in SUMO (issue 13; slow, run by CI): every MPC planner on every
# shipped multi-HV scenario over randomised episodes, at the default deadline — 10 per
# planner and scenario in CI (80 episodes, 137 s on 2 cores alone), 50 with
# ``SUMO_BRANCH_MULTI_HV_SEEDS=50`` (400 episodes, 9 min alone on 2026-12-24: all safe).
#
# Each seed draws its own initial state from the scenario's ``[initial]`` ranges
# (``Scenario.with_random_initial``: the AV's and every HV's departure position and speed —
# so the gaps of the stream — and every HV's driver parameters, its reference speed before
# ``s_br`` and its branching point) and its own decisions. The episodes run in two worker
# processes (one libsumo each), as a study's would.
#
# Every episode must be collision-free (our gap checks, AV–HV and HV–HV, and SUMO's own
# list), have no unhandled solver failure (a failed cycle is handled by the safe fallback)
# (a failed cycle is handled by the safe fallback). Fallbacks are counted, not bounded: a
# fallback is a cycle the deadline cut before any combination solved, so how many an
# episode has follows the host's speed and the load beside it (Branch, merge_stream seed 6,
# alone: 11, 11 and 0 in three replays on 2026-12-24, no collision, smallest gap 3.8 m).
# More seeds: ``studies/safety_merge_stream.toml``, ``studies/safety_intersection_two_way.toml``.

MULTI_HV_SCENARIOS = ("merge_stream", "intersection_two_way")
#: Seeds per planner and scenario. 50 (the issue's count) take 9 min on this host's two
#: cores alone, ~2.4 s of CPU per episode (the pre-decision cycles use their whole
#: budget): more than the suite's 15-minute budget leaves; the studies run 50.
MULTI_HV_SEEDS = int(os.environ.get("SUMO_BRANCH_MULTI_HV_SEEDS", "10"))


@pytest.fixture(scope="module")
def multi_hv() -> dict[tuple[str, str], list[dict]]:
    jobs = [(s, p) for s in MULTI_HV_SCENARIOS for p in PLANNERS]
    with ProcessPoolExecutor(
        max_workers=min(2, os.cpu_count() or 1), mp_context=get_context("spawn")
    ) as pool:
        seeds = range(MULTI_HV_SEEDS)
        futures = {job: pool.submit(_episodes, *job, seeds, True) for job in jobs}
        return {job: future.result() for job, future in futures.items()}


@pytest.mark.parametrize("scenario_name", MULTI_HV_SCENARIOS)
def test_every_seed_draws_its_own_gaps_and_driver_parameters(
    multi_hv: dict[tuple[str, str], list[dict]], scenario_name: str
) -> None:
    """The draws differ from seed to seed, are the same for every planner (paired), cover
    every HV's departure and driver parameters, and are what SUMO started from."""
    from sumo_branch.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    ranges = scenario.settings.initial
    for i in range(len(scenario.humans)):
        for field in ("depart_pos_m", "depart_speed_mps", "v_ref_before_mps", "s_br_m"):
            assert f"humans.{i}.{field}" in ranges, (scenario_name, i, field)
    per_planner = [multi_hv[(scenario_name, p)] for p in PLANNERS]
    draws = [tuple(sorted(s["initial"].items())) for s in per_planner[0]]
    assert len(set(draws)) == MULTI_HV_SEEDS, f"{scenario_name}: repeated initial states"
    for summaries in per_planner:
        assert [tuple(sorted(s["initial"].items())) for s in summaries] == draws
        for s in summaries:
            assert set(s["initial"]) == set(ranges)
            for key, value in s["initial"].items():
                low, high = ranges[key]
                assert low <= value <= high, (key, value)
            # SUMO inserted the AV at the drawn position (1e-6 m: the draw's rounding) and
            # every vehicle at its drawn speed (ego first, then the HVs in file order)
            assert s["first_ego_s_m"] == pytest.approx(s["initial"]["ego.depart_pos_m"], abs=1e-6)
            drawn = [s["initial"]["ego.depart_speed_mps"]] + [
                s["initial"][f"humans.{i}.depart_speed_mps"] for i in range(len(scenario.humans))
            ]
            assert s["roles"][0] == "ego"
            assert s["first_speeds_mps"] == pytest.approx(drawn), s["seed"]


@pytest.mark.parametrize("scenario_name", MULTI_HV_SCENARIOS)
@pytest.mark.parametrize("planner_name", PLANNERS)
def test_every_mpc_planner_is_safe_among_several_hvs(
    multi_hv: dict[tuple[str, str], list[dict]], scenario_name: str, planner_name: str
) -> None:
    summaries = multi_hv[(scenario_name, planner_name)]
    assert len(summaries) == MULTI_HV_SEEDS
    for s in summaries:
        label = f"{scenario_name}/{planner_name}/seed {s['seed']} {s['initial']}"
        assert not s["collision"], (label, s["min_gap_m"], s["sumo_collisions"])
        assert not s["sumo_collisions"], label
        assert s["min_gap_m"] is None or s["min_gap_m"] > 0.0, (label, s["min_gap_m"])
        assert s["min_hv_gap_m"] is None or s["min_hv_gap_m"] > 0.0, (label, s["min_hv_gap_m"])
        assert s["unhandled_failures"] == 0, label
    if MULTI_HV_SEEDS >= 10:  # not one joint decision for every seed (3 or 2 deciding HVs)
        decisions = {tuple(sorted(s["hv_decisions"].items())) for s in summaries}
        assert len(decisions) > 1, f"{scenario_name}: all {MULTI_HV_SEEDS} seeds drew {decisions}"
