"""Closed-loop SUMO episodes: each scenario end to end, safety checks that can fail,
determinism, outputs, and the HV's decision sampling."""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sumo_branch.agents import HumanAgent
from sumo_branch.cli import main
from sumo_branch.cosim import run_episode
from sumo_branch.scenario import load_scenario
from tests.conftest import ScriptedPlanner

pytestmark = pytest.mark.sumo

LOOP = {"planner.name": "idm"}
"""These tests are about the loop, not the planner: the fast IDM baseline drives."""

SUMMARY_FIELDS = {
    "scenario", "planner", "seed", "hv_decision", "collision", "red_light_violation",
    "min_gap_m", "closed_loop_cost", "travel_time_s", "max_decel_mps2", "solve_ms",
    "solver_failures", "outputs",
}  # fmt: skip


@pytest.mark.parametrize("name", ["merge", "intersection", "traffic_light"])
def test_episode_per_scenario_is_safe_and_complete(name: str) -> None:
    scenario = load_scenario(name, **LOOP)
    for seed in range(4):
        summary = run_episode(scenario, seed=seed).summary
        assert set(summary) >= SUMMARY_FIELDS
        assert not summary["collision"], (seed, summary)
        assert not summary["red_light_violation"], (seed, summary)
        assert summary["travel_time_s"] is not None and summary["travel_time_s"] > 0
        assert summary["closed_loop_cost"] >= 0.0
        assert summary["hv_decision"] is not None
        assert summary["planning_cycles"] == 100  # 20 s at a 0.2 s period


def test_blind_av_collides_with_a_crossing_hv() -> None:
    """Our conflict-zone check sees what SUMO cannot at an unregulated junction."""
    scenario = load_scenario("intersection")
    crossing_seeds = []
    for seed in range(12):
        summary = run_episode(scenario, ScriptedPlanner(lambda t: 0.0), seed=seed).summary
        if summary["hv_decision"] == "cross":
            crossing_seeds.append(seed)
            assert summary["collision"]
            assert summary["min_gap_m"] < 0.0
        else:
            assert not summary["collision"]
    assert crossing_seeds, "no seed made the HV cross"


def test_running_a_red_light_is_a_violation() -> None:
    scenario = load_scenario("traffic_light", **{"decision.p_red": 1.0})
    summary = run_episode(scenario, ScriptedPlanner(lambda t: 0.0), seed=0).summary
    assert summary["hv_decision"] == "red"
    assert summary["red_light_violation"]
    green = load_scenario("traffic_light", **{"decision.p_red": 0.0})
    assert not run_episode(green, ScriptedPlanner(lambda t: 0.0), seed=0).summary[
        "red_light_violation"
    ]


def test_the_light_is_revealed_only_at_s_br() -> None:
    scenario = load_scenario("traffic_light", **{"decision.p_red": 1.0})
    planner = ScriptedPlanner(lambda t: 0.0)
    run_episode(scenario, planner, seed=0, stop_at_s=10.0)
    xi_br = scenario.settings.decision.s_br_m - scenario.ego_conflict.s_conflict_m
    for observation in planner.seen:
        if observation.ego.xi_m < xi_br - 1.5:  # more than one step before s_br
            assert observation.light_red is None and observation.branch is None
        if observation.ego.xi_m > xi_br + 1e-6:
            assert observation.light_red is True and observation.branch == "red"


def test_hv_policy_is_observed_dt_obs_after_branching() -> None:
    scenario = load_scenario("merge")
    planner = ScriptedPlanner(lambda t: 0.0)
    run_episode(scenario, planner, seed=0)
    branched = [o for o in planner.seen if o.human_branched]
    assert branched, "the HV never reached s_br"
    t_br = branched[0].t_branch_s
    dt_obs = scenario.settings.planner.dt_obs_s
    for observation in branched:
        known = observation.t_s >= t_br + dt_obs - 1e-9
        assert (observation.branch is not None) == known


def test_same_seed_same_episode_bit_for_bit() -> None:
    scenario = load_scenario("intersection", **LOOP)
    first = run_episode(scenario, seed=5)
    second = run_episode(scenario, seed=5)
    columns = [c for c in first.records.columns if c != "solve_ms"]
    pd.testing.assert_frame_equal(first.records[columns], second.records[columns])
    strip = {"solve_ms", "outputs"}
    assert {k: v for k, v in first.summary.items() if k not in strip} == {
        k: v for k, v in second.summary.items() if k not in strip
    }


def test_crossing_frequency_matches_p_cross_in_sumo() -> None:
    """Over many seeds, the HV crosses as often as P_cross (on the real AV state) says."""
    scenario = load_scenario("intersection", **LOOP)
    decisions, probabilities = [], []
    for seed in range(80):
        summary = run_episode(scenario, seed=seed).summary
        decisions.append(summary["hv_decision"] == "cross")
        probabilities.append(summary["p_cross_at_branch"])
    p = np.asarray(probabilities)
    expected, sigma = p.sum(), math.sqrt((p * (1 - p)).sum())
    # 4 standard deviations of the Poisson-binomial count: fails by chance < 1e-4.
    assert abs(sum(decisions) - expected) <= 4 * sigma, (sum(decisions), expected, sigma)


def test_crossing_frequency_matches_p_cross_over_many_draws() -> None:
    """The same draw as the co-simulation, on many seeds at a fixed state."""
    scenario = load_scenario("intersection")
    xi_br = scenario.settings.human.s_br_m - scenario.human_conflict.s_conflict_m
    n = 4000
    crossed = 0
    probability = None
    for seed in range(n):
        agent = HumanAgent(scenario, float(np.random.default_rng(seed).random()))
        agent.acceleration(0.0, xi_br + 0.01, 10.0, -45.0, 10.0, 0.1)
        crossed += agent.event.policy == "cross"
        probability = agent.event.p_cross
    sigma = math.sqrt(probability * (1 - probability) / n)
    assert abs(crossed / n - probability) <= 4 * sigma


def test_cli_run_json_writes_outputs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    status = main(
        ["run", "merge", "--planner", "idm", "--seed", "2", "--json", "--out", str(tmp_path)]
    )
    assert status == 0
    out = capsys.readouterr().out
    summary = json.loads(out)  # exactly one JSON object on stdout
    assert set(summary) >= SUMMARY_FIELDS
    assert summary["seed"] == 2
    outputs = summary["outputs"]
    for kind in ("trajectory_csv", "trajectory_parquet", "tripinfo", "statistics", "summary"):
        assert Path(outputs[kind]).is_file(), kind
        assert Path(outputs[kind]).name.startswith("merge_idm_seed2_")
    csv = pd.read_csv(outputs["trajectory_csv"])
    parquet = pd.read_parquet(outputs["trajectory_parquet"])
    assert len(csv) == len(parquet) == 200
    tripinfo = Path(outputs["tripinfo"]).read_text()
    assert 'id="ego"' in tripinfo and 'id="human"' in tripinfo


def test_cli_passes_sumo_options_through(capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "traffic_light", "--json", "--", "--no-such-option", "1"]) == 1
    err = capsys.readouterr().err
    assert "no-such-option" in err


def test_background_traffic_runs_on_sumo_models(tmp_path: Path) -> None:
    scenario = load_scenario("merge_traffic", **LOOP)
    summary = run_episode(scenario, seed=0, out_dir=tmp_path).summary
    tripinfo = Path(summary["outputs"]["tripinfo"]).read_text()
    assert tripinfo.count('id="main_road.') >= 3
    assert not summary["collision"] and summary["sumo_collisions"] == []


def test_gui_switch_builds_the_same_command_for_sumo_gui(tmp_path: Path) -> None:
    from sumo_branch.sumo.session import SumoRun, sumo_command

    run = SumoRun(Path("n.net.xml"), (Path("r.rou.xml"),), 0.1, 4, 20.0, tmp_path, "p_")
    headless, gui = sumo_command(run), sumo_command(replace(run, gui=True))
    assert Path(headless[0]).name == "sumo" and Path(gui[0]).name == "sumo-gui"
    assert gui[1 : len(headless)] == headless[1:]
    assert headless[headless.index("--seed") : headless.index("--seed") + 2] == ["--seed", "4"]
    assert "--step-method.ballistic" in headless and "--start" in gui


def test_run_json_stdout_holds_only_the_json(capfd: pytest.CaptureFixture) -> None:
    """Whatever C code prints to fd 1 during the run (Ipopt, SUMO) goes to stderr."""
    import os

    from sumo_branch.planners.base import Plan, register_planner

    class Noisy:
        name = "noisy"

        def plan(self, observation: object) -> Plan:
            os.write(1, b"banner from a C library\n")
            return Plan(u0_mps2=0.0)

    with contextlib.suppress(ValueError):  # registered by an earlier run in this process
        register_planner("noisy", "test planner that prints")(lambda scenario: Noisy())
    assert main(["run", "traffic_light", "--planner", "noisy", "--json"]) == 0
    captured = capfd.readouterr()
    assert json.loads(captured.out)["planner"] == "noisy"
    assert "banner from a C library" in captured.err
