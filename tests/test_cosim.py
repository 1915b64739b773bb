"""Closed-loop SUMO episodes: each scenario end to end, safety checks that can fail,
determinism, outputs, and the HV's decision sampling."""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
from dataclasses import replace
from pathlib import Path
from xml.etree import ElementTree

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from sumo_branch.agents import HumanAgent
from sumo_branch.cli import main
from sumo_branch.cosim import decision_draw, run_episode
from sumo_branch.models.humans import av_leads, policy_acceleration
from sumo_branch.scenario import load_scenario
from sumo_branch.sumo.binaries import sumo_home
from sumo_branch.sumo.geometry import conflict_point, route_geometry, route_path
from sumo_branch.sumo.netbuild import NETWORKS_DIR, find_netconvert
from tests.conftest import ScriptedPlanner

pytestmark = pytest.mark.sumo

LOOP = {"planner.name": "idm"}
"""These tests are about the loop, not the planner: the fast IDM baseline drives."""

SUMMARY_FIELDS = {
    "scenario", "planner", "seed", "hv_decision", "collision", "red_light_violation",
    "min_gap_m", "closed_loop_cost", "travel_time_s", "max_decel_mps2", "solve_ms",
    "solver_failures", "outputs",
}  # fmt: skip


BRANCHES = {
    "merge": {"fast", "keep", "slow"},
    "intersection": {"cross", "stop"},
    "traffic_light": {"red", "green"},
}
"""Every outcome of each scenario's decision (``hv_decision``)."""


@pytest.mark.parametrize("name", sorted(BRANCHES))
def test_episode_per_scenario_is_safe_and_complete(name: str) -> None:
    scenario = load_scenario(name, **LOOP)
    settings = scenario.settings
    dt = settings.step_s
    weights = settings.planner.weights
    goal_xi = scenario.ego_conflict.zone_length_m + settings.goal_after_conflict_m
    decisions = set()
    # Seeds 0-4 draw u = 0.64, 0.51, 0.26, 0.09, 0.94: every branch of every scenario at
    # least once (asserted at the end), so "safe" is checked on each branch.
    for seed in range(5):
        result = run_episode(scenario, seed=seed)
        summary, records = result.summary, result.records
        assert set(summary) >= SUMMARY_FIELDS
        decisions.add(summary["hv_decision"])
        assert not summary["collision"], (seed, summary)
        if scenario.human_conflict is not None:  # a gap was measured: "no collision" is not
            assert summary["min_gap_m"] is not None, (seed, summary)  # for want of a check
        assert not summary["red_light_violation"], (seed, summary)
        # Travel time: the AV is short of the goal before it and past the goal from then on.
        travel = summary["travel_time_s"]
        assert travel is not None, (seed, summary)
        before = records["t_s"] < travel
        assert (records.loc[before, "ego_xi_m"] < goal_xi).all(), (seed, travel)
        assert (~before).any() and (records.loc[~before, "ego_xi_m"] >= goal_xi).all()
        # Closed-loop cost recomputed from the step records, written out by hand:
        # sum_k dt (q_v (v_k - v_ref)^2 + r_u u_k^2 + r_j ((u_k - u_{k-1}) / dt)^2), u_{-1} = 0.
        v = records["ego_v_mps"].to_numpy()
        u = records["ego_u_mps2"].to_numpy()
        u_prev = np.concatenate(([0.0], u[:-1]))
        stage = (
            weights.q_v * (v - settings.ego.v_ref_mps) ** 2
            + weights.r_u * u**2
            + weights.r_j * ((u - u_prev) / dt) ** 2
        )
        # rel 1e-9: the same float operations summed in another order (round-off ~1e-15).
        assert summary["closed_loop_cost"] == pytest.approx(float((stage * dt).sum()), rel=1e-9)
        assert summary["planning_cycles"] == round(settings.duration_s / settings.planner.period_s)
    assert decisions == BRANCHES[name]


def test_blind_av_collides_with_a_crossing_hv() -> None:
    """Our conflict-zone check sees what SUMO cannot at an unregulated junction."""
    scenario = load_scenario("intersection")
    crossing_seeds, stopping_seeds = [], []
    # The blind AV keeps 10 m/s, so P_cross at s_br is 0.49 for every seed; seeds 0-11 draw
    # u below it four times (2, 3, 8, 11) and above it eight times: both branches are seen.
    for seed in range(12):
        summary = run_episode(scenario, ScriptedPlanner(lambda t: 0.0), seed=seed).summary
        if summary["hv_decision"] == "cross":
            crossing_seeds.append(seed)
            assert summary["collision"]
            assert summary["min_gap_m"] < 0.0
        else:
            stopping_seeds.append(seed)
            assert not summary["collision"]
    assert crossing_seeds, "no seed made the HV cross"
    assert stopping_seeds, "no seed made the HV stop"


def test_blind_av_collides_at_the_merge_in_sumo() -> None:
    """An AV that ignores the HV and reaches the merge point with it is flagged by our gap
    check in the SUMO loop; one that brakes early and lets the HV pass is not."""
    scenario = load_scenario("merge")
    settings = scenario.settings
    ego, human = settings.ego, settings.human
    assert human is not None
    seed = 0  # decision_draw(0) = 0.64 lies in "keep"'s interval [0.3, 0.7)
    keep = next(t for t in settings.decision.types if t.name == "keep")  # type: ignore[union-attr]
    # The HV holds its depart speed all along: pi_before and "keep" both track it, and it
    # ignores an AV that stays behind it.
    assert human.depart_speed_mps == human.v_ref_before_mps == keep.v_ref_mps
    v_h = human.depart_speed_mps
    xi_a0 = ego.depart_pos_m - scenario.ego_conflict.s_conflict_m  # -89.9 m from the merge
    xi_h0 = human.depart_pos_m - scenario.human_conflict.s_conflict_m  # type: ignore[union-attr]
    t_h = -xi_h0 / v_h  # the HV's front reaches the merge point (85.0 m at 12 m/s: 7.1 s)
    # Constant acceleration until t_h, so that the AV's front is half an HV length behind
    # the HV's front then: xi_a(t_h) = -L_h / 2 (it gains on the HV all along, never
    # passing it before the merge). Its front then reaches the shared lane inside the HV
    # (bumper gap -L_h / 2, with L_h / 2 = 2.5 m of margin either way): a = 0.096 m/s^2.
    a = 2.0 * (-xi_a0 - human.length_m / 2 - ego.depart_speed_mps * t_h) / t_h**2
    hit = run_episode(scenario, ScriptedPlanner(lambda t: a if t < t_h else 0.0), seed=seed)
    assert hit.summary["hv_decision"] == "keep"
    # SUMO's lane check also reports this overlap (after the merge both share a lane), so
    # `collision` alone would not show our check working: the gap itself must be negative.
    on_lane = hit.records[hit.records["ego_xi_m"] >= 0.0]
    assert on_lane["gap_m"].iloc[0] < 0.0, on_lane.head()  # from the first step on the lane
    assert hit.summary["min_gap_m"] is not None and hit.summary["min_gap_m"] < 0.0
    assert hit.summary["collision"]
    # Control: comfortable braking to half speed in 2 s (a multiple of the 0.2 s period),
    # then holding 6 m/s: the AV reaches the merge point at about 14 s, the HV passed it at
    # 7.1 s, so the gap is about 78 m (measured 77.9 m).
    t_brake = 2.0
    brake = ego.depart_speed_mps / (2.0 * t_brake)  # 3 m/s^2 <= comfort_brake_mps2
    assert brake <= ego.comfort_brake_mps2
    control = run_episode(
        scenario, ScriptedPlanner(lambda t: -brake if t < t_brake else 0.0), seed=seed
    ).summary
    assert control["hv_decision"] == "keep"
    assert not control["collision"], control
    assert control["min_gap_m"] is not None and control["min_gap_m"] > 0.0  # the AV merged


def _priority_intersection(out_dir: Path) -> Path:
    """The shipped intersection network rebuilt with a priority junction (same edge ids).

    Args:
        out_dir: where the node file and the network are written.

    Returns:
        The ``.net.xml``.
    """
    source = NETWORKS_DIR / "intersection"
    nodes = (source / "intersection.nod.xml").read_text()
    assert nodes.count('type="unregulated"') == 1
    node_file = out_dir / "intersection_priority.nod.xml"
    node_file.write_text(nodes.replace('type="unregulated"', 'type="priority"'))
    net_file = out_dir / "intersection_priority.net.xml"
    env = dict(os.environ)
    home = sumo_home()
    if home is not None:
        env.setdefault("SUMO_HOME", str(home))
    # The shipped configuration (edges, connections, options: its relative paths resolve
    # next to it) with the node file and the output replaced.
    subprocess.run(
        [
            str(find_netconvert()),
            "-c",
            str(source / "intersection.netccfg"),
            "--node-files",
            str(node_file),
            "--output-file",
            str(net_file),
        ],
        check=True,
        capture_output=True,
        env=env,
        timeout=60,  # netconvert takes ~0.3 s here
    )
    return net_file


def test_sumo_reports_a_junction_collision_at_a_priority_junction(tmp_path: Path) -> None:
    """SUMO's own collision list (``--collision.check-junctions``, always on in the session)
    flags two controlled vehicles (speed mode 32) that meet inside a priority junction."""
    net = _priority_intersection(tmp_path)
    shipped = load_scenario("intersection")
    # No sumo.options needed: the session already passes --collision.check-junctions true
    # and --collision.action warn (SUMO refuses an option given twice).
    scenario = load_scenario("intersection", network=str(net))
    ego, human = scenario.settings.ego, scenario.settings.human
    assert human is not None
    assert route_geometry(net, ego.route).junction_type == "priority"
    assert route_geometry(shipped.network_file, ego.route).junction_type == "unregulated"
    assert scenario.ego_conflict == shipped.ego_conflict  # same geometry, same zones
    assert scenario.human_conflict == shipped.human_conflict
    # Where the lane centerlines cross (301.6 m on the AV's route, 298.4 m on the HV's).
    point = conflict_point(net, ego.route, human.route)
    assert point is not None
    v_cross = scenario.settings.decision.v_cross_mps  # type: ignore[union-attr]
    assert human.depart_speed_mps == human.v_ref_before_mps == v_cross  # the HV holds 10 m/s
    # The AV's front reaches the crossing point when the HV's middle is on it (HV front
    # half a length past it: 7.9 s), so the bodies overlap there whatever SUMO's exact
    # shapes: constant acceleration a from the depart speed over that time (0.24 m/s^2).
    t_meet = (point.s_b_m - human.depart_pos_m + human.length_m / 2) / v_cross
    a = 2.0 * (point.s_a_m - ego.depart_pos_m - ego.depart_speed_mps * t_meet) / t_meet**2
    planner = ScriptedPlanner(lambda t: a)
    seed = 3  # decision_draw(3) = 0.086 < P_cross = 0.41 on this AV's state at s_br: crosses
    hit = run_episode(scenario, planner, seed=seed).summary
    assert hit["hv_decision"] == "cross"
    assert decision_draw(seed) < hit["p_cross_at_branch"]
    assert hit["sumo_collisions"] == ["ego", "human"], hit
    assert hit["collision"]
    # Control: the same AV, but the HV stops (seed 0 draws 0.64 > 0.41): SUMO lists nothing.
    stop = run_episode(scenario, planner, seed=0).summary
    assert stop["hv_decision"] == "stop"
    assert decision_draw(0) >= stop["p_cross_at_branch"] == hit["p_cross_at_branch"]
    assert stop["sumo_collisions"] == [] and not stop["collision"], stop
    # And why our own check exists: at the shipped unregulated junction SUMO lists nothing
    # for the very same collision, our zone check flags it.
    unregulated = run_episode(shipped, planner, seed=seed).summary
    assert unregulated["hv_decision"] == "cross"
    assert unregulated["sumo_collisions"] == []
    assert unregulated["min_gap_m"] < 0.0 and unregulated["collision"]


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
    # The AV holds 12 m/s from 120 m before the line: it passes s_br (40 m before) at
    # 6.7 s and the light stays red 8 s after that, so 10 s see both sides, red only.
    run_episode(scenario, planner, seed=0, stop_at_s=10.0)
    xi_br = scenario.settings.decision.s_br_m - scenario.ego_conflict.s_conflict_m
    sides = set()
    for observation in planner.seen:
        hidden = observation.ego.xi_m < xi_br  # the same floats the light agent compares
        sides.add(hidden)
        if hidden:
            assert observation.light_red is None and observation.branch is None, observation
        else:
            assert observation.light_red is True and observation.branch == "red", observation
    assert sides == {True, False}


@pytest.mark.parametrize("reveal_after_s", [0.6, 1.0])
def test_hv_policy_is_revealed_by_the_world_after_branching(reveal_after_s: float) -> None:
    # The world's setting (decision.reveal_after_s), not the planner's belief (dt_obs_s).
    scenario = load_scenario("merge", **{"decision.reveal_after_s": reveal_after_s})
    planner = ScriptedPlanner(lambda t: 0.0)
    run_episode(scenario, planner, seed=0)
    branched = [o for o in planner.seen if o.human_branched]
    assert branched, "the HV never reached s_br"
    t_br = branched[0].t_branch_s
    dt_obs = reveal_after_s
    knowns = set()
    for observation in branched:
        # 1e-9 s: round-off of k * 0.1 s, far below one 0.1 s step.
        known = observation.t_s >= t_br + dt_obs - 1e-9
        knowns.add(known)
        assert (observation.branch is not None) == known
    assert knowns == {True, False}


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
    # 80 seeds (1.4 s): sigma = 4.4 crossings at P_cross = 0.39, so only a crossing rate
    # off by more than 4 sigma / 80 = 0.22 fails here; a wrong rule fails the per-seed check,
    # a non-uniform draw the many-draws test below.
    for seed in range(80):
        summary = run_episode(scenario, seed=seed).summary
        decisions.append(summary["hv_decision"] == "cross")
        probabilities.append(summary["p_cross_at_branch"])
        # Each decision is the model's rule on the simulator's own draw: cross iff u < P_cross.
        assert decisions[-1] == (decision_draw(seed) < probabilities[-1]), (seed, summary)
    p = np.asarray(probabilities)
    expected, sigma = p.sum(), math.sqrt((p * (1 - p)).sum())
    # 4 standard deviations of the Poisson-binomial count: fails by chance < 1e-4.
    assert abs(sum(decisions) - expected) <= 4 * sigma, (sum(decisions), expected, sigma)


def test_crossing_frequency_matches_p_cross_over_many_draws() -> None:
    """The co-simulation's own draw (:func:`decision_draw`), on many seeds at a fixed state."""
    scenario = load_scenario("intersection")
    settings = scenario.settings
    xi_br = settings.human.s_br_m - scenario.human_conflict.s_conflict_m
    n = 4000  # sigma of the frequency <= 0.5 / sqrt(n) = 0.008: a bias > 0.03 fails
    crossed = 0
    probability = None
    for seed in range(n):
        agent = HumanAgent(scenario, decision_draw(seed))
        # The HV 1 cm past s_br (so it decides now) at its depart speed, the AV 45 m before
        # its conflict point at its depart speed: P_cross strictly inside (0, 1), asserted.
        agent.acceleration(
            0.0,
            xi_br + 0.01,
            settings.human.depart_speed_mps,
            -45.0,
            settings.ego.depart_speed_mps,
            settings.step_s,
        )
        crossed += agent.event.policy == "cross"
        probability = agent.event.p_cross
    assert 0.0 < probability < 1.0
    sigma = math.sqrt(probability * (1 - probability) / n)
    # 4 standard deviations of the binomial frequency: fails by chance < 1e-4.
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
    settings = load_scenario("merge").settings
    assert len(csv) == len(parquet) == round(settings.duration_s / settings.step_s)  # a row a step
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
    # Every departure of the flow (begin + k period < end) is inside the episode's 21 s.
    (flow_file,) = scenario.additional_routes
    flow = ElementTree.parse(flow_file).getroot().find("flow")
    assert flow is not None
    begin, end, period = (float(flow.get(key, "nan")) for key in ("begin", "end", "period"))
    assert end <= scenario.settings.duration_s
    departures = np.arange(begin, end, period)  # 2, 6, 10, 14, 18 s
    assert tripinfo.count(f'id="{flow.get("id")}.') == len(departures)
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

    from sumo_branch.planners import Plan, register_planner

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


def test_idm_baseline_yields_to_the_hv_from_a_standstill() -> None:
    """The IDM baseline once counted an AV waiting on the ramp as ahead (it is ahead along
    xi: its ramp is shorter) and drove into the HV (min gap -2.94 m at 4.2 s, seed 0);
    ahead counts only on the shared lane. Over randomised starts: no collision."""
    base = load_scenario("merge_standstill", **LOOP)
    for seed in range(6):
        summary = run_episode(base.with_random_initial(seed), seed=seed).summary
        assert not summary["collision"], (seed, summary["min_gap_m"])
        assert summary["min_gap_m"] is not None and summary["min_gap_m"] > 0.0


def test_the_simulated_hv_yields_to_an_av_waiting_on_the_ramp_as_predicted() -> None:
    """One leader rule (``models.humans.av_leads``) for the simulated HV and the MPC: an
    AV standing on the ramp 35 m ahead along the merged lane's coordinate is the HV's
    leader. By hand (merge_standstill, K_v 0.6, K_d 0.2, d_ref 12 m, HV at its 16 m/s
    reference): ``min(0.6 (16 - 16), 0.6 (0 - 16) + 0.2 (35 - 12)) = -5.0``, bounded by
    the courtesy limit to -4.0 m/s^2; an AV 10 m behind the HV is ignored (0.0)."""
    scenario = load_scenario("merge_standstill")
    agent = HumanAgent(scenario, decision_draw(0))
    step_s = scenario.settings.step_s
    xi_h = agent.xi_br_m + 1.0  # past s_br: decided (one type, "keep" at 16 m/s)
    u_waiting = agent.acceleration(0.0, xi_h, 16.0, xi_h + 35.0, 0.0, step_s)
    assert agent.event is not None and agent.event.policy == "keep"
    assert u_waiting == pytest.approx(-4.0)
    u_behind = agent.acceleration(0.1, xi_h, 16.0, xi_h - 10.0, 16.0, step_s)
    assert u_behind == pytest.approx(0.0)
    # the prediction's expression, symbolic, gives the same on both states
    keep = {p.name: p for p in scenario.human_policies}["keep"]
    params = scenario.settings.human.driver.params()
    xh, vh, xa, va = (ca.SX.sym(n) for n in ("xh", "vh", "xa", "va"))
    predicted = ca.Function(
        "u_h",
        [xh, vh, xa, va],
        [policy_acceleration(keep, params, xh, vh, xa, va, step_s, av_ahead=av_leads(xh, xa))],
    )
    assert float(predicted(xi_h, 16.0, xi_h + 35.0, 0.0)) == pytest.approx(u_waiting, abs=1e-12)
    assert float(predicted(xi_h, 16.0, xi_h - 10.0, 16.0)) == pytest.approx(u_behind, abs=1e-12)


# -- complete trips -------------------------------------------------------------------
def _tripinfo(summary: dict) -> dict[str, dict[str, float]]:
    root = ElementTree.parse(summary["outputs"]["tripinfo"]).getroot()
    return {
        trip.get("id", ""): {k: float(trip.get(k, "nan")) for k in ("arrival", "routeLength")}
        for trip in root.iter("tripinfo")
    }


def test_trips_run_to_arrival_without_changing_the_window(tmp_path: Path) -> None:
    """After the window SUMO's drivers finish every trip: every vehicle of merge_traffic
    (AV, HV, the flow's background cars) arrives, the AV having driven its whole route;
    the window's records, cost and checks are those of a run that stops at its end."""
    scenario = load_scenario("merge_traffic", **LOOP)
    complete = run_episode(scenario, seed=0, out_dir=tmp_path / "complete")
    cut = run_episode(
        scenario.with_overrides(**{"sumo.complete_trips": False}), seed=0, out_dir=tmp_path / "cut"
    )
    trips = _tripinfo(complete.summary)
    assert len(trips) == 7 and all(trip["arrival"] > 0.0 for trip in trips.values())
    assert complete.summary["trips_unfinished"] == 0
    assert complete.summary["trips_end_s"] > scenario.settings.duration_s
    # departed at depart_pos: the rest of its route (junctions' internal lanes included)
    ego_route = route_path(scenario.network_file, scenario.settings.ego.route).length_m
    assert trips["ego"]["routeLength"] == pytest.approx(
        ego_route - scenario.settings.ego.depart_pos_m, abs=0.5
    )
    cut_trips = _tripinfo(cut.summary)
    assert any(trip["arrival"] < 0.0 for trip in cut_trips.values())  # before: unfinished
    assert cut.summary["trips_unfinished"] is None
    pd.testing.assert_frame_equal(
        complete.records.drop(columns="solve_ms"), cut.records.drop(columns="solve_ms")
    )
    for key in ("closed_loop_cost", "min_gap_m", "collision", "travel_time_s"):
        assert complete.summary[key] == cut.summary[key], key


def test_a_trip_unfinished_at_the_cap_is_marked_and_counted(tmp_path: Path) -> None:
    scenario = load_scenario("merge_traffic", **LOOP, **{"sumo.trip_cap_s": 0.5})
    summary = run_episode(scenario, seed=0, out_dir=tmp_path).summary
    unfinished = [i for i, trip in _tripinfo(summary).items() if trip["arrival"] < 0.0]
    assert summary["trips_unfinished"] == len(unfinished) > 0
    assert summary["trips_end_s"] == pytest.approx(scenario.settings.duration_s + 0.5)
