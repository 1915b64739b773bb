"""Deciding humans from SUMO's own traffic (issue 15, items 1 and 2).

The places' bookkeeping against SUMO's own positions, the refusals of bad place settings
(file, field, reason), the clusters of places along the AV's route by hand, the joint
planner's rules for HVs that cannot meet the AV (by hand, and shown not to change a
plan), and a closed loop of ``traffic_flows`` with Branch MPC.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from sumo_branch.cli import main
from sumo_branch.cosim import _controlled_vehicles, run_episode
from sumo_branch.planners.base import HumanObservation, Observation, VehicleState
from sumo_branch.planners.clusters import ClusteredPlanner, clusters
from sumo_branch.planners.mpc.joint_planner import JointTreeMpcPlanner
from sumo_branch.planners.mpc.variants import CONFIGS
from sumo_branch.planners.registry import make_planner
from sumo_branch.scenario import SCENARIOS_DIR, ScenarioError, load_scenario
from sumo_branch.sumo.geometry import route_path
from sumo_branch.sumo.routes import write_route_file
from sumo_branch.sumo.session import SPEED_MODE_DEFAULT, SumoRun, SumoSession
from sumo_branch.traffic_places import TrafficPlaces, traffic_draw

#: [m] positions from the odometer against SUMO's lane positions (straight lanes)
TOL_M = 1e-6


def _flows():  # type: ignore[no-untyped-def]
    return load_scenario("traffic_flows")


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    """traffic_flows.toml with its first ``old`` replaced by ``new`` (paths made absolute)."""
    text = (SCENARIOS_DIR / "traffic_flows.toml").read_text()
    assert old in text
    text = text.replace(old, new, 1)
    text = text.replace('"../networks/', f'"{(SCENARIOS_DIR.parent / "networks").as_posix()}/')
    text = text.replace(
        '"traffic_flows.rou.xml"', f'"{(SCENARIOS_DIR / "traffic_flows.rou.xml").as_posix()}"'
    )
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def _error(path: Path) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return info.value


# -- settings ------------------------------------------------------------------------------
def test_a_place_needs_route_files_to_take_vehicles_from(tmp_path: Path) -> None:
    error = _error(
        _edited(tmp_path, 'additional_routes = ["traffic_flows.rou.xml"]', "additional_routes = []")
    )
    assert error.field == "humans[0].from_traffic"
    assert "additional_routes" in error.reason


def test_a_place_names_which_vehicles_it_takes(tmp_path: Path) -> None:
    error = _error(_edited(tmp_path, 'vtype = "crossing", ', ""))
    assert error.field == "humans[0].from_traffic"
    assert "vtype or id_pattern" in error.reason


def test_a_place_decides_inside_its_area(tmp_path: Path) -> None:
    error = _error(_edited(tmp_path, "s_br_m = 95.0", "s_br_m = 20.0"))
    assert error.field == "humans[0].s_br_m"
    assert "inside the area" in error.reason


def test_places_are_refused_at_a_merge(tmp_path: Path) -> None:
    text = (SCENARIOS_DIR / "merge_stream.toml").read_text()
    text = text.replace('"../networks/', f'"{(SCENARIOS_DIR.parent / "networks").as_posix()}/')
    text = text.replace(
        "v_ref_before_mps = 12.0\n",
        'v_ref_before_mps = 12.0\nfrom_traffic = { vtype = "background" }\n',
        1,
    )
    routes = (SCENARIOS_DIR / "merge_traffic.rou.xml").as_posix()
    text = text.replace("[ego]", f'[sumo]\nadditional_routes = ["{routes}"]\n\n[ego]', 1)
    path = tmp_path / "merge_places.toml"
    path.write_text(text)
    error = _error(path)
    assert error.field == "humans[0].from_traffic"
    assert "crossings" in error.reason


def test_a_decision_draw_belongs_to_the_vehicle_and_the_seed() -> None:
    assert traffic_draw(3, "south_C.0") == traffic_draw(3, "south_C.0")
    assert traffic_draw(3, "south_C.0") != traffic_draw(4, "south_C.0")
    assert traffic_draw(3, "south_C.0") != traffic_draw(3, "south_C.1")
    assert 0.0 <= traffic_draw(0, "x") < 1.0


# -- clusters by hand ----------------------------------------------------------------------
def test_places_cluster_by_their_windows_along_the_avs_route() -> None:
    scenario = _flows()
    # zones start at 184.6 / 384.6 / 584.6 m along the AV's route, 16.4 m long; a window
    # is ego_within_m (150) before the zone to the AV's rear (5 m) past it
    windows = {}
    for human in scenario.humans:
        conflict = human.ego_conflict
        windows.setdefault(round(conflict.s_conflict_m, 1), []).append(human.index)
        assert conflict.zone_length_m == pytest.approx(16.4, abs=0.01)
    assert sorted(windows) == [184.6, 384.6, 584.6]
    # 184.6 + 16.4 + 5 = 206 < 384.6 - 150 = 234.6: the windows do not overlap
    assert clusters(scenario) == [windows[184.6], windows[384.6], windows[584.6]]
    assert clusters(load_scenario("intersection_two_way")) == [[0, 1]]
    planner = make_planner("branch", scenario)
    assert isinstance(planner, ClusteredPlanner)
    assert [len(sub.humans) for sub in planner.subs] == [4, 4, 4]


# -- the places against SUMO ---------------------------------------------------------------
@pytest.mark.sumo
def test_place_positions_follow_sumo_and_vehicles_go_back_past_the_zone() -> None:
    scenario = _flows()
    places = TrafficPlaces(scenario, seed=1, dt_s=0.1)
    run = SumoRun(
        net_file=scenario.network_file,
        route_files=scenario.additional_routes,
        step_s=0.1,
        seed=1,
        end_s=80.0,
    )
    near_c = scenario.humans[0].ego_conflict.s_conflict_m - 20.0  # the AV near column C
    paths = {h.index: route_path(scenario.network_file, h.settings.route) for h in scenario.humans}
    checked = 0
    counted = {True: 0, False: 0}  # unplanned vehicle-steps, shielded or not
    released: list[str] = []
    with SumoSession(run) as sim:
        for k in range(600):
            sim.step()
            places.update(sim, k * 0.1, near_c)
            for index in places.places:
                state = places.state(sim, index)
                occupant = places.occupant(index)
                if state is None or occupant is None:
                    continue
                sim.set_speed(occupant.vehicle_id, 8.0)
                lane = sim.api.vehicle.getLaneID(occupant.vehicle_id)
                span = next((x for x in paths[index].lanes if x.lane_id == lane), None)
                assert span is not None, (occupant.vehicle_id, lane)
                truth = span.start_m + sim.api.vehicle.getLanePosition(occupant.vehicle_id)
                human = scenario.humans[index]
                assert state[0] + human.conflict.s_conflict_m == pytest.approx(truth, abs=TOL_M)
                checked += 1
            # an unplanned vehicle is shielded when SUMO's own leader chain ahead of it
            # holds a vehicle a place holds that has not entered its zone yet
            for vehicle_id in places.unplanned_now:
                shielded = _held_ahead(sim, places, vehicle_id)
                assert shielded != (vehicle_id in places.unshielded_now), (k, vehicle_id)
                counted[shielded] += 1
            for served in places.served():
                if served.released_s is not None and served.vehicle_id not in released:
                    released.append(served.vehicle_id)
                    if served.vehicle_id in sim.vehicle_ids():
                        mode = sim.api.vehicle.getSpeedMode(served.vehicle_id)
                        assert mode == SPEED_MODE_DEFAULT
    assert checked > 100
    assert released  # some went back to SUMO past their zone
    assert counted[True] > 0  # vehicles queued behind held ones: not counted as exposed
    assert (places.unshielded_max > 0) == (counted[False] > 0)
    # only column C's places were active: every vehicle taken came from C's flows
    served = places.served()
    assert served and all(s.vehicle_id.split(".")[0] in ("south_C", "north_C") for s in served)
    # two places per approach: a vehicle and the one behind it, nearest first
    assert {s.place for s in served} <= {h.vehicle_id for h in scenario.humans[:4]}


def _held_ahead(sim: SumoSession, places: TrafficPlaces, vehicle_id: str) -> bool:
    """SUMO's leaders of ``vehicle_id`` (up to 10 ahead) include a held vehicle that has
    not entered its zone."""
    before_zone = {
        places.occupant(i).vehicle_id  # type: ignore[union-attr]
        for i in places.places
        if (state := places.state(sim, i)) is not None and state[0] <= 0.0
    }
    current = vehicle_id
    for _ in range(10):
        leader = sim.api.vehicle.getLeader(current, 300.0)
        if not leader or not leader[0]:
            return False
        current = leader[0]
        if current in before_zone:
            return True
    return False


# -- the joint planner's rules -------------------------------------------------------------
def _observation(scenario, ego_xi: float, states: dict[int, tuple[float, float]]) -> Observation:  # type: ignore[no-untyped-def]
    humans = tuple(
        HumanObservation(
            vehicle_id=h.vehicle_id,
            state=None if h.index not in states else VehicleState(*states[h.index]),
            ego_xi_m=ego_xi + scenario.ego_conflict.s_conflict_m - h.ego_conflict.s_conflict_m,
            branched=False,
        )
        for h in scenario.humans
    )
    return Observation(t_s=0.0, ego=VehicleState(ego_xi, 10.0), ego_u_prev_mps2=0.0, humans=humans)


@pytest.mark.sumo
def test_an_hv_that_cannot_meet_the_av_within_the_horizon_is_left_out() -> None:
    scenario = load_scenario("intersection_two_way", **{"planner.deadline_ms": float("inf")})
    planner = JointTreeMpcPlanner(scenario, CONFIGS["branch"])
    horizon = planner.n_steps * planner.dt_s  # 8 s
    a_av = scenario.settings.ego.accel_max_mps2
    a_hv = scenario.humans[1].settings.driver.params().accel_max_mps2
    reach_av = 10.0 * horizon + 0.5 * a_av * horizon**2
    reach_hv = 10.0 * horizon + 0.5 * a_hv * horizon**2
    h1 = scenario.humans[1]
    cases = {
        # (AV xi, HV xi): may they meet?
        (-50.0, -30.0): True,
        (-(10.0 * horizon + 1.0), -30.0): True,  # it can, accelerating
        (-50.0, -(10.0 * horizon + 1.0)): True,
        (-(reach_av + 1.0), -30.0): False,  # the AV cannot reach the zone
        (-50.0, -(reach_hv + 1.0)): False,  # the HV cannot
        (-50.0, h1.conflict.zone_length_m + h1.settings.length_m + 0.1): False,  # HV passed
    }
    for (xi_a, xi_h), expected in cases.items():
        observation = _observation(scenario, xi_a, {1: (xi_h, 10.0)})
        seen = observation.humans[1]
        assert planner._may_meet(h1, seen, observation) is expected, (xi_a, xi_h)
    passed = h1.ego_conflict.zone_length_m + scenario.settings.ego.length_m + 0.1
    observation = _observation(scenario, 0.0, {1: (-30.0, 10.0)})
    seen = replace(observation.humans[1], ego_xi_m=passed)
    assert planner._may_meet(h1, seen, observation) is False  # the AV passed


@pytest.mark.sumo
def test_the_free_road_bound_does_not_change_a_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    """Stopping the search at the free road's optimum gives the exhaustive plan."""
    scenario = load_scenario("intersection_two_way", **{"planner.deadline_ms": float("inf")})

    def plans() -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        run_episode(
            scenario,
            make_planner("branch", scenario),
            stop_at_s=5.0,
            on_plan=lambda o, p: out.append((p.u0_mps2, p.cost)),
            record_plans=False,
        )
        return out

    bounded = plans()
    monkeypatch.setattr(JointTreeMpcPlanner, "_free_road_cost", lambda *a: float("-inf"))
    exhaustive = plans()
    assert len(bounded) == len(exhaustive) == 25
    for (u, cost), (u_ref, cost_ref) in zip(bounded, exhaustive, strict=True):
        assert cost == pytest.approx(cost_ref, rel=1e-6, abs=1e-6)
        assert u == pytest.approx(u_ref, abs=1e-4)


# -- the closed loop -----------------------------------------------------------------------
@pytest.mark.sumo
@pytest.mark.slow
def test_branch_mpc_crosses_the_flows_of_column_c_without_collision() -> None:
    scenario = _flows().with_random_initial(2)
    summary = run_episode(scenario, seed=2, stop_at_s=25.0, record_plans=False).summary
    assert not summary["collision"], summary
    assert summary["min_gap_m"] is None or summary["min_gap_m"] > 0.0
    served = summary["traffic"]["served"]
    assert served, "no vehicle of the flows was taken"
    assert all(summary["roles"][s["vehicle_id"]] == "deciding_hv" for s in served)
    assert all(s["place"] in {h.vehicle_id for h in scenario.humans} for s in served)
    assert summary["travel_time_s"] is not None  # it passed column C
    # what it did not plan against is counted, and fits within the vehicles seen
    traffic = summary["traffic"]
    assert 0 <= traffic["unplanned_max"] <= traffic["in_area_max"]


# -- demand ----------------------------------------------------------------------------------
def _departed(run: SumoRun, steps: int = 600) -> list[str]:
    departed: list[str] = []
    with SumoSession(run) as sim:
        for _ in range(steps):
            sim.step()
            departed += list(sim.api.simulation.getDepartedIDList())
    return departed


@pytest.mark.sumo
def test_traffic_scale_scales_the_route_files_traffic_and_not_the_av(tmp_path: Path) -> None:
    scenario = _flows()
    ours = write_route_file(tmp_path / "ours.rou.xml", _controlled_vehicles(scenario))
    base = SumoRun(
        net_file=scenario.network_file,
        route_files=(ours, *scenario.additional_routes),
        step_s=0.1,
        seed=3,
        end_s=61.0,
    )
    shipped = _departed(base)
    scaled = _departed(replace(base, traffic_scale=2.0))
    cloned = _departed(replace(base, extra_args=("--scale", "2")))
    mine = {v.vehicle_id for v in _controlled_vehicles(scenario)}
    assert mine <= set(shipped) and mine <= set(scaled)
    # SUMO's --scale clones ours too ("ego.1"); traffic_scale does not, and otherwise
    # inserts exactly the vehicles --scale inserts
    assert {f"{v}.1" for v in mine} <= set(cloned)
    assert not any(d.split(".")[0] in mine for d in scaled if d not in mine)
    assert sorted(scaled) == sorted(d for d in cloned if d.split(".")[0] not in mine or d in mine)
    traffic = [d for d in shipped if d not in mine]
    assert 1.6 * len(traffic) < len(scaled) - len(mine) < 2.4 * len(traffic)


def test_sumo_scale_is_refused_with_its_field(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"sumo\.options.*traffic_scale"):
        load_scenario("traffic_flows", **{"sumo.options": ["--scale", "2"]})
    assert main(["run", "traffic_flows", "--", "--scale", "2"]) == 2
