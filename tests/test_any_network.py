"""Routes of any length on networks nobody here wrote (issue 11, items 3 and 4).

The lane rule and the three conflict finders of :mod:`sumo_branch.sumo.geometry` against
hand computations on the shipped networks, the netgenerate grid and the OSM import; the
refusals (file, field, reason; exit status 2); and one SUMO episode per new scenario with
every MPC planner.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sumo_branch.cli import main
from sumo_branch.scenario import SCENARIOS_DIR, ScenarioError, load_scenario
from sumo_branch.sumo.geometry import (
    SHIPPED_ROUTES,
    conflict_point,
    find_crossing,
    find_merge,
    find_signal,
    read_net,
    route_geometry,
    route_path,
)
from sumo_branch.sumo.netbuild import network_path

#: [m] below net.xml's 0.01 m resolution (the hand values are exact sums of its numbers).
TOL_M = 1e-3
#: Lane width of every network here [m] (netconvert's default 3.2, set for the grid).
W_M = 3.2

GRID = network_path("grid")
OSM = network_path("osm")
GRID_EGO = SHIPPED_ROUTES["grid"]["ego"]  # A1B1 B1C1 C1D1 D1E1: junctions B1, C1, D1
GRID_HUMAN = SHIPPED_ROUTES["grid"]["human"]  # D0D1 D1D2: north through D1
#: A street parallel to the AV's, one row south: never meets it.
GRID_PARALLEL = ("A0B0", "B0C0", "C0D0")
OSM_EGO = SHIPPED_ROUTES["osm"]["ego"]
OSM_HUMAN = SHIPPED_ROUTES["osm"]["human"]

# The grid by hand (grid.netgcfg): columns 80 m apart, rows 170 m, two 3.2 m lanes per
# direction. A junction reaches 2 * 2 * 3.2 / 2 + 4 (netconvert's default radius) = 10.4 m
# from its centre, so an internal straight lane is 20.8 m and an x edge 80 - 20.8 m.
COLUMN_M = 80.0
ROW_M = 170.0
JUNCTION_HALF_M = 2 * W_M + 4.0
X_EDGE_M = COLUMN_M - 2 * JUNCTION_HALF_M
Y_EDGE_M = ROW_M - 2 * JUNCTION_HALF_M
THROUGH_M = 2 * JUNCTION_HALF_M


# -- the lane rule -----------------------------------------------------------------------
def test_route_path_reproduces_route_geometry_on_the_shipped_networks() -> None:
    for name in ("merge", "intersection", "traffic_light"):
        for edges in SHIPPED_ROUTES[name].values():
            path = route_path(network_path(name), edges)
            geometry = route_geometry(network_path(name), edges)
            (passage,) = path.passages
            assert path.length_m == geometry.length_m  # same sums, bit for bit
            assert passage.entry_m == geometry.junction_entry_m
            assert passage.exit_m == geometry.junction_exit_m
            assert passage.junction_id == geometry.junction_id
            assert path.depart_lane == 0


def test_grid_route_through_three_junctions() -> None:
    path = route_path(GRID, GRID_EGO)
    assert [p.junction_id for p in path.passages] == ["B1", "C1", "D1"]
    for k, passage in enumerate(path.passages):
        assert passage.entry_m == pytest.approx((k + 1) * X_EDGE_M + k * THROUGH_M, abs=TOL_M)
        assert passage.exit_m - passage.entry_m == pytest.approx(THROUGH_M, abs=TOL_M)
    assert path.length_m == pytest.approx(4 * X_EDGE_M + 3 * THROUGH_M, abs=TOL_M)
    # Straight on: the rightmost lane all the way; lanes are contiguous in path length.
    assert path.depart_lane == 0
    assert [s.lane_id for s in path.lanes if not s.internal] == [f"{e}_0" for e in GRID_EGO]
    for before, after in zip(path.lanes, path.lanes[1:], strict=False):
        assert after.start_m == before.end_m


def test_lane_rule_takes_the_lane_that_continues() -> None:
    # netgenerate gives left turns from the left lane only: a route turning left at C1
    # departs on lane 1 and keeps it (the straight connection keeps the lane index).
    path = route_path(GRID, ("A1B1", "B1C1", "C1C2"))
    assert path.depart_lane == 1
    assert [s.lane_id for s in path.lanes if not s.internal] == ["A1B1_1", "B1C1_1", "C1C2_1"]
    # A left turn arrives on the left lane; the right turn after it leaves from lane 0 only.
    with pytest.raises(ValueError, match="needs a lane change on edge 'B1B2'"):
        route_path(GRID, ("A1B1", "B1B2", "B2C2"))
    with pytest.raises(ValueError, match="'A1B1' \\(position 0\\) is not connected to edge 'C1D1'"):
        route_path(GRID, ("A1B1", "C1D1"))
    # A left turn at a priority junction waits inside it: two internal lanes, one passage.
    (passage,) = route_path(GRID, ("C0D0", "D0D1")).passages
    assert len(passage.internal_lanes) == 2


@pytest.mark.sumo
def test_sumo_drives_the_lanes_of_the_lane_rule(tmp_path: Path) -> None:
    """With departLane from the rule and lane-change mode 0, SUMO's vehicle visits exactly
    the rule's lanes, and its odometer is the rule's path length at every step."""
    from sumo_branch.sumo.routes import ControlledVehicle, write_route_file
    from sumo_branch.sumo.session import SumoRun, SumoSession

    edges = ("A1B1", "B1C1", "C1C2")
    path = route_path(GRID, edges)
    vehicle = ControlledVehicle("ego", edges, 1.0, 8.0, 5.0, "255,0,0", path.depart_lane)
    routes = write_route_file(tmp_path / "v.rou.xml", [vehicle])
    run = SumoRun(net_file=GRID, route_files=(routes,), step_s=0.1, seed=0, end_s=60.0)
    visited: list[str] = []
    with SumoSession(run) as sim:
        sim.step()
        sim.take_control("ego")
        while "ego" in sim.vehicle_ids():
            sim.set_speed("ego", 8.0)
            lane = sim.api.vehicle.getLaneID("ego")
            s = 1.0 + sim.api.vehicle.getDistance("ego")
            span = next(x for x in path.lanes if x.lane_id == lane)
            assert span.start_m - TOL_M <= s <= span.end_m + TOL_M, (lane, s)
            if not visited or visited[-1] != lane:
                visited.append(lane)
            sim.step()
    assert visited == [x.lane_id for x in path.lanes]


# -- the finders against hand computations -------------------------------------------------
def test_find_merge_on_the_shipped_merge() -> None:
    net = network_path("merge")
    merge = find_merge(net, SHIPPED_ROUTES["merge"]["ego"], SHIPPED_ROUTES["merge"]["human"])
    assert merge.lane_id == "out_0"
    # The merge point is where `out` starts: each route's junction exit.
    assert merge.ego_m == route_geometry(net, SHIPPED_ROUTES["merge"]["ego"]).junction_exit_m
    assert merge.human_m == route_geometry(net, SHIPPED_ROUTES["merge"]["human"]).junction_exit_m
    assert (merge.ego_m, merge.human_m) == pytest.approx((303.88, 304.57), abs=TOL_M)


def test_find_merge_on_the_grid() -> None:
    # The HV comes up column C and turns right onto the AV's row at C1: they share C1D1_0.
    merge = find_merge(GRID, GRID_EGO, ("C0C1", "C1D1", "D1E1"))
    assert merge.lane_id == "C1D1_0"
    assert merge.ego_m == pytest.approx(2 * X_EDGE_M + 2 * THROUGH_M, abs=TOL_M)
    right_turn = read_net(GRID).getLane(":C1_0_0").getLength()  # 9.03 m on the curve
    assert merge.human_m == pytest.approx(Y_EDGE_M + right_turn, abs=TOL_M)


def test_find_crossing_on_the_shipped_intersection_keeps_the_old_zone() -> None:
    net = network_path("intersection")
    ego, human = SHIPPED_ROUTES["intersection"]["ego"], SHIPPED_ROUTES["intersection"]["human"]
    crossing = find_crossing(net, ego, human)
    ego_g, human_g = route_geometry(net, ego), route_geometry(net, human)
    # The zone is each route's whole passage, as before (296.0 .. 307.2 and 292.8 .. 304.0).
    assert (crossing.ego_entry_m, crossing.ego_exit_m) == (
        ego_g.junction_entry_m,
        ego_g.junction_exit_m,
    )
    assert (crossing.human_entry_m, crossing.human_exit_m) == (
        human_g.junction_entry_m,
        human_g.junction_exit_m,
    )
    assert crossing.ego_entry_m == pytest.approx(296.0, abs=TOL_M)
    assert crossing.ego_exit_m - crossing.ego_entry_m == pytest.approx(11.2, abs=TOL_M)
    assert crossing.human_entry_m == pytest.approx(292.8, abs=TOL_M)
    # Perpendicular: the overlap interval is the centerline crossing +- w / 2, inside it.
    point = conflict_point(net, ego, human)
    assert point is not None
    assert crossing.angle_deg == pytest.approx(90.0, abs=1e-6)
    assert crossing.ego_overlap_m == pytest.approx(
        (point.s_a_m - W_M / 2, point.s_a_m + W_M / 2), abs=TOL_M
    )
    assert crossing.human_overlap_m == pytest.approx(
        (point.s_b_m - W_M / 2, point.s_b_m + W_M / 2), abs=TOL_M
    )


def test_find_crossing_on_the_grid() -> None:
    crossing = find_crossing(GRID, GRID_EGO, GRID_HUMAN)
    assert crossing.junction_id == "D1"
    # D1 is at (3 columns, 1 row); the AV's lane 0 runs at y = 170 - w/2 - w (south of the
    # centre line of a 2+2 road), the HV's at x = 240 + w/2 + w.
    d1_x, d1_y = 3 * COLUMN_M, ROW_M
    assert (crossing.x_m, crossing.y_m) == pytest.approx(
        (d1_x + 1.5 * W_M, d1_y - 1.5 * W_M), abs=TOL_M
    )
    ego_entry = 3 * X_EDGE_M + 2 * THROUGH_M
    human_entry = Y_EDGE_M
    assert (crossing.ego_entry_m, crossing.ego_exit_m) == pytest.approx(
        (ego_entry, ego_entry + THROUGH_M), abs=TOL_M
    )
    assert (crossing.human_entry_m, crossing.human_exit_m) == pytest.approx(
        (human_entry, human_entry + THROUGH_M), abs=TOL_M
    )
    # Centerline crossing: the AV enters D1 at x = 240 - 10.4 and meets x = 244.8.
    s_ego = ego_entry + (d1_x + 1.5 * W_M) - (d1_x - JUNCTION_HALF_M)
    s_human = human_entry + (d1_y - 1.5 * W_M) - (d1_y - JUNCTION_HALF_M)
    assert crossing.ego_overlap_m == pytest.approx((s_ego - W_M / 2, s_ego + W_M / 2), abs=TOL_M)
    assert crossing.human_overlap_m == pytest.approx(
        (s_human - W_M / 2, s_human + W_M / 2), abs=TOL_M
    )


def test_find_crossing_on_the_osm_import() -> None:
    crossing = find_crossing(OSM, OSM_EGO, OSM_HUMAN)
    assert crossing.junction_id == "4"
    # Schraegweg crosses at 60 degrees in the OSM file (UTM moves it by < 0.1 deg).
    assert crossing.angle_deg == pytest.approx(60.0, abs=0.1)
    theta = math.radians(crossing.angle_deg)
    half = (W_M / 2 + W_M / 2 * math.cos(theta)) / math.sin(theta)  # 2.77 m at 60 deg
    for low, high in (crossing.ego_overlap_m, crossing.human_overlap_m):
        assert high - low == pytest.approx(2 * half, abs=TOL_M)
    # The zone is the passage through junction 4, the overlap inside it.
    (_, at_4) = route_path(OSM, OSM_EGO).passages
    assert (crossing.ego_entry_m, crossing.ego_exit_m) == (at_4.entry_m, at_4.exit_m)
    assert at_4.entry_m < crossing.ego_overlap_m[0] < crossing.ego_overlap_m[1] < at_4.exit_m


def test_find_signal() -> None:
    signal = find_signal(network_path("traffic_light"), SHIPPED_ROUTES["traffic_light"]["ego"])
    assert (signal.tls_id, signal.lane_id, signal.link_index) == ("light", "approach_0", 0)
    assert signal.stop_line_m == pytest.approx(296.0, abs=TOL_M)
    # OSM: through junction 4 to the light at 5; the line ends 100#1, :4_10_0 and 100#2.
    signal = find_signal(OSM, ("100#1", "100#2", "100#3"))
    net = read_net(OSM)
    hand = sum(net.getLane(lane).getLength() for lane in ("100#1_0", ":4_10_0", "100#2_0"))
    assert (signal.tls_id, signal.junction_id, signal.lane_id) == ("5", "5", "100#2_0")
    assert signal.stop_line_m == pytest.approx(hand, abs=TOL_M)


# -- refusals ----------------------------------------------------------------------------
def test_finders_refuse_routes_that_do_not_meet_their_way() -> None:
    with pytest.raises(ValueError, match=r"never cross .* pass no common junction"):
        find_crossing(GRID, GRID_EGO, GRID_PARALLEL)
    with pytest.raises(ValueError, match="never share a lane"):
        find_merge(GRID, GRID_EGO, GRID_PARALLEL)
    with pytest.raises(ValueError, match=r"share lane 'out_0' .* that is a merge"):
        find_crossing(
            network_path("merge"), SHIPPED_ROUTES["merge"]["ego"], SHIPPED_ROUTES["merge"]["human"]
        )
    with pytest.raises(ValueError, match="share lane 'A1B1_0' from the start"):
        find_merge(GRID, GRID_EGO, ("A1B1", "B1B0"))
    with pytest.raises(ValueError, match="part again"):  # merge at C1, HV turns off at D1
        find_merge(GRID, GRID_EGO, ("C0C1", "C1D1", "D1D0"))
    with pytest.raises(ValueError, match=r"passes no traffic light .*B1 \(priority\)"):
        find_signal(GRID, GRID_EGO)
    with pytest.raises(ValueError, match="cross at 2 junctions"):  # meets the AV at B1 and D1
        find_crossing(GRID, GRID_EGO, ("B0B1", "B1B2", "B2C2", "C2D2", "D2D1", "D1D0"))


def _variant(tmp_path: Path, base: str, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(f'extends = "{(SCENARIOS_DIR / base).as_posix()}.toml"\n{text}')
    return path


def _error(path: Path) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return info.value


def test_parallel_streets_are_refused_not_a_phantom_zone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The user's report: parallel grid streets used to load as a crossing."""
    path = _variant(
        tmp_path, "grid_crossing", '[human]\nroute = ["A0B0", "B0C0", "C0D0"]\ns_br_m = 60.0\n'
    )
    err = _error(path)
    assert err.file == str(path)
    assert err.field == "human.route"
    assert "never cross" in err.reason and "grid.net.xml" in err.reason
    for command in (["check", str(path)], ["run", str(path), "--planner", "idm", "--json"]):
        assert main(command) == 2
        captured = capsys.readouterr()
        assert captured.out == ""
        (line,) = captured.err.strip().splitlines()
        assert line.startswith(f"sumo-branch: {path}: human.route: ")
        assert "never cross" in line


def test_scenario_refusals_name_file_field_reason(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "grid_crossing", '[ego]\nroute = ["A1B1", "C1D1"]\n'))
    assert err.field == "ego.route" and "not connected" in err.reason
    err = _error(_variant(tmp_path, "grid_crossing", '[human]\nroute = ["D0D1", "D1E1"]\n'))
    assert err.field == "human.route" and "that is a merge" in err.reason
    grid = str(GRID)
    merge = f'network = "{grid}"\n[ego]\nroute = {list(GRID_EGO)!r}\ndepart_pos_m = 10.0\n'
    merge += '[human]\nroute = ["A0B0", "B0C0", "C0D0"]\ndepart_pos_m = 5.0\ns_br_m = 20.0\n'
    err = _error(_variant(tmp_path, "merge", merge.replace("'", '"')))
    assert err.field == "human.route" and "never share a lane" in err.reason
    light = f'network = "{grid}"\n[ego]\nroute = {list(GRID_EGO)!r}\ndepart_pos_m = 10.0\n'
    err = _error(_variant(tmp_path, "traffic_light", light.replace("'", '"')))
    assert err.field == "ego.route" and "passes no traffic light" in err.reason


def test_light_on_the_osm_import_checks_or_fills_the_tls_id(tmp_path: Path) -> None:
    route = '[ego]\nroute = ["100#1", "100#2", "100#3"]\ndepart_pos_m = 20.0\n'
    base = f'network = "{OSM}"\n{route}[decision]\ns_br_m = 300.0\n'
    err = _error(_variant(tmp_path, "traffic_light", base))  # the base file says "light"
    assert err.field == "decision.tls_id" and "that is '5'" in err.reason
    # A file without tls_id gets the route's first light.
    path = tmp_path / "osm_light.toml"
    path.write_text(
        f'name = "osm_light"\nnetwork = "{OSM}"\n{route}v_ref_mps = 12.0\n'
        "depart_speed_mps = 12.0\n"
        '[decision]\nkind = "traffic_light"\np_red = 0.5\ns_br_m = 300.0\n'
    )
    scenario = load_scenario(path)
    assert scenario.settings.decision.tls_id == "5"  # type: ignore[union-attr]
    stop_line = find_signal(OSM, ("100#1", "100#2", "100#3")).stop_line_m
    assert scenario.ego_conflict.s_conflict_m == stop_line


# -- the new scenarios ---------------------------------------------------------------------
def test_new_scenarios_load_with_conflicts_from_the_finders() -> None:
    grid = load_scenario("grid_crossing")
    margin = grid.settings.planner.zone_margin_m
    crossing = find_crossing(GRID, GRID_EGO, GRID_HUMAN)
    assert tuple(grid.settings.ego.route) == GRID_EGO
    assert grid.ego_conflict.s_conflict_m == pytest.approx(crossing.ego_entry_m - margin)
    # By hand: the AV enters D1 after three x edges and two junctions, the HV after a y edge.
    ego_s = 3 * X_EDGE_M + 2 * THROUGH_M - margin
    human_s = Y_EDGE_M - margin
    assert grid.ego_conflict.s_conflict_m == pytest.approx(ego_s, abs=TOL_M)
    assert grid.ego_conflict.s_conflict_m == pytest.approx(218.2, abs=TOL_M)  # the comment
    assert grid.human_conflict is not None
    assert grid.human_conflict.s_conflict_m == pytest.approx(human_s, abs=TOL_M)
    assert grid.human_conflict.s_conflict_m == pytest.approx(148.2, abs=TOL_M)
    assert grid.ego_conflict.zone_length_m == pytest.approx(THROUGH_M + 2 * margin, abs=TOL_M)
    # Two junctions before the conflict, from the departure (the random one's too).
    ego_path = route_path(GRID, GRID_EGO)
    before = [p for p in ego_path.passages if p.exit_m <= grid.ego_conflict.s_conflict_m]
    assert [p.junction_id for p in before] == ["B1", "C1"]
    latest = grid.settings.initial["ego.depart_pos_m"][1]
    assert grid.settings.ego.depart_pos_m <= latest < before[0].entry_m
    # The route outlasts the episode at v_ref from the latest departure: it never ends early.
    left = ego_path.length_m - latest
    assert ego_path.length_m == pytest.approx(4 * X_EDGE_M + 3 * THROUGH_M, abs=TOL_M)
    assert left >= grid.settings.ego.v_ref_mps * grid.settings.duration_s
    # The HV would reach the zone 1 s before the AV (both at their reference speeds).
    ego_t = (ego_s - grid.settings.ego.depart_pos_m) / grid.settings.ego.v_ref_mps
    human = grid.settings.human
    human_t = (human_s - human.depart_pos_m) / human.v_ref_before_mps
    assert ego_t - human_t == pytest.approx(1.0, abs=0.05)
    osm = load_scenario("osm_crossing")
    assert osm.ego_conflict.s_conflict_m == pytest.approx(440.34, abs=TOL_M)
    assert osm.human_conflict is not None
    assert osm.human_conflict.s_conflict_m == pytest.approx(220.39, abs=TOL_M)
    assert osm.ego_conflict.zone_length_m == pytest.approx(21.1, abs=TOL_M)
    assert osm.settings.ego.depart_pos_m < route_path(OSM, OSM_EGO).passages[0].entry_m


#: Seed 3 draws u = 0.086 (cosim.decision_draw): the HV crosses at both (P_cross > 0.086
#: on these states), the case where the planner must actually keep the zone clear.
CROSSING_SEED = 3


@pytest.mark.sumo
@pytest.mark.parametrize("name", ["grid_crossing", "osm_crossing"])
def test_every_mpc_planner_drives_the_new_scenarios_safely(name: str) -> None:
    from sumo_branch.cosim import run_episode
    from sumo_branch.planners import make_planner

    scenario = load_scenario(name)
    for planner_name in ("branch", "robust", "prescient", "contingency"):
        result = run_episode(scenario, make_planner(planner_name, scenario), seed=CROSSING_SEED)
        summary = result.summary
        assert summary["hv_decision"] == "cross", planner_name
        assert not summary["collision"], (planner_name, summary)
        assert summary["sumo_collisions"] == [], planner_name
        assert not summary["red_light_violation"], planner_name
        assert summary["min_gap_m"] >= 0.0, planner_name
        assert summary["solver_failures"] == 0 and summary["fallbacks"] == 0, planner_name
        # The AV got through the crossing (past the zone): the episode is not vacuous.
        zone_end = scenario.ego_conflict.s_conflict_m + scenario.ego_conflict.zone_length_m
        assert result.records["ego_s_m"].max() > zone_end, planner_name
