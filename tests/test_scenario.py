"""Scenario files: the shipped ones load; every bad one stops with file, field and reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sumo_branch.cli import main
from sumo_branch.scenario import (
    SCENARIOS_DIR,
    ScenarioError,
    dotted_value,
    load_scenario,
    shipped_scenarios,
)

NETWORKS = SCENARIOS_DIR.parent / "networks"


@pytest.mark.parametrize(
    "name", ["merge", "intersection", "traffic_light", "grid_crossing", "osm_crossing"]
)
def test_shipped_scenarios_load(name: str) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.network_file.is_file()
    assert scenario.ego_conflict.s_conflict_m > scenario.settings.ego.depart_pos_m
    assert name in shipped_scenarios()


def test_conflict_geometry_comes_from_the_network() -> None:
    merge = load_scenario("merge")
    assert merge.ego_conflict.s_conflict_m == pytest.approx(303.88, abs=0.01)
    assert merge.human_conflict.s_conflict_m == pytest.approx(304.57, abs=0.01)
    crossing = load_scenario("intersection")
    margin = crossing.settings.planner.zone_margin_m
    assert crossing.ego_conflict.s_conflict_m == pytest.approx(296.0 - margin, abs=0.01)
    assert crossing.ego_conflict.zone_length_m == pytest.approx(11.2 + 2 * margin, abs=0.01)
    assert load_scenario("traffic_light").ego_conflict.s_conflict_m == pytest.approx(296.0)


def _variant(tmp_path: Path, base: str, text: str, name: str = "bad.toml") -> Path:
    """A file that extends a shipped scenario and overrides some keys."""
    path = tmp_path / name
    path.write_text(f'extends = "{(SCENARIOS_DIR / base).as_posix()}.toml"\n{text}')
    return path


def _error(path: Path) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return info.value


def test_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('name = "x"\nseed = \n')
    err = _error(path)
    assert err.file == str(path)
    assert "TOML syntax error" in err.reason and "line 2" in err.reason


def test_unknown_key(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", "[ego]\nspeed_limit = 3\n"))
    assert err.field == "ego.speed_limit"
    assert err.reason == "unknown key"


def test_wrong_type(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", '[ego]\ndepart_speed_mps = "fast"\n'))
    assert err.field == "ego.depart_speed_mps"
    assert "number" in err.reason and "'fast'" in err.reason


def test_negative_step(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", "step_s = -0.1\n"))
    assert err.field == "step_s"
    assert "greater than 0" in err.reason


def test_period_not_a_multiple_of_the_step(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", "[planner]\nperiod_s = 0.25\n"))
    assert err.field == "planner.period_s"
    assert "multiple" in err.reason


def test_probabilities_not_summing_to_one(tmp_path: Path) -> None:
    text = (
        "[decision]\ntypes = [\n"
        '  { name = "fast", v_ref_mps = 15.0, probability = 0.5 },\n'
        '  { name = "slow", v_ref_mps = 8.0, probability = 0.4 },\n]\n'
    )
    err = _error(_variant(tmp_path, "merge", text))
    assert err.field == "decision"
    assert "sum to 0.9, not 1" in err.reason


def test_probability_out_of_range(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "traffic_light", "[decision]\np_red = 1.5\n"))
    assert err.field == "decision.p_red"
    assert "less than or equal to 1" in err.reason


def test_s_br_past_the_conflict_point(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", "[human]\ns_br_m = 310.0\n"))
    assert err.field == "human.s_br_m"
    assert "before the conflict point at 304.6 m" in err.reason


def test_light_s_br_past_the_stop_line(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "traffic_light", "[decision]\ns_br_m = 300.0\n"))
    assert err.field == "decision.s_br_m"
    assert "stop line" in err.reason


def test_missing_network(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", 'network = "nowhere.net.xml"\n'))
    assert err.field == "network"
    assert "not found" in err.reason


def test_unknown_edge_in_route(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", '[ego]\nroute = ["ramp", "out"]\n'))
    assert err.field == "ego.route"
    assert "ramp" in err.reason


def test_missing_required_field(tmp_path: Path) -> None:
    path = tmp_path / "empty.toml"
    path.write_text('name = "x"\nnetwork = "x.net.xml"\n')
    err = _error(path)
    assert err.field in ("ego", "decision")
    assert "Field required" in err.reason


def test_unknown_scenario_name() -> None:
    with pytest.raises(ScenarioError, match="no such scenario file or shipped name"):
        load_scenario("roundabout")


def test_extends_overrides_only_what_it_sets(tmp_path: Path) -> None:
    scenario = load_scenario(_variant(tmp_path, "merge", "seed = 7\n[ego]\nv_ref_mps = 9.0\n"))
    base = load_scenario("merge")
    assert scenario.settings.seed == 7
    assert scenario.settings.ego.v_ref_mps == 9.0
    assert scenario.settings.ego.route == base.settings.ego.route
    assert scenario.settings.decision == base.settings.decision


def test_cli_reports_one_line_and_exit_status(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = _variant(tmp_path, "merge", "step_s = -0.1\n")
    status = main(["run", str(path), "--json"])
    captured = capsys.readouterr()
    assert status == 2
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"sumo-branch: {path}: step_s: ")


def test_cli_unknown_planner(capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "merge", "--planner", "magic"]) == 2
    assert "unknown planner 'magic'" in capsys.readouterr().err


def test_console_script_exit_status(tmp_path: Path) -> None:
    path = _variant(tmp_path, "merge", "[ego]\nspeed_limit = 3\n")
    done = subprocess.run(
        [sys.executable, "-m", "sumo_branch.cli", "check", str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert "ego.speed_limit: unknown key" in done.stderr


# -- random initial states ([initial]) -------------------------------------------------
@pytest.mark.parametrize(
    "name",
    ["merge", "merge_standstill", "intersection", "traffic_light", "grid_crossing", "osm_crossing"],
)
def test_shipped_scenarios_draw_valid_distinct_initial_states(name: str) -> None:
    scenario = load_scenario(name)
    ranges = scenario.settings.initial
    assert ranges, f"{name} ships no [initial] ranges"
    draws = [scenario.random_initial(seed) for seed in range(20)]
    assert scenario.random_initial(7) == draws[7]  # same seed, same state
    # 20 continuous draws coincide with probability 0; the ranges that are not a point
    # give a distinct state for every seed.
    assert len({tuple(sorted(d.items())) for d in draws}) == len(draws)
    for draw in draws:
        for key, value in draw.items():
            assert ranges[key][0] <= value <= ranges[key][1], (key, value)
        drawn = scenario.with_random_initial(draws.index(draw))
        data = drawn.settings.model_dump()
        for key, value in draw.items():
            assert dotted_value(data, key) == (True, value), key


def test_merge_standstill_keeps_its_standstill_under_random_initial() -> None:
    """``extends`` merges [initial] key by key: a derived file must set every key again."""
    scenario = load_scenario("merge_standstill")
    merge = load_scenario("merge")
    assert set(scenario.settings.initial) == set(merge.settings.initial)
    for seed in range(5):
        assert scenario.with_random_initial(seed).settings.ego.depart_speed_mps == 0.0


def test_initial_draws_apart_from_the_decision_draw() -> None:
    """The initial state's generator is not the decision's ``default_rng(seed)``: with the
    same stream the first uniform number would set both."""
    from sumo_branch.cosim import decision_draw

    scenario = load_scenario("traffic_light")
    low, high = scenario.settings.initial["decision.s_br_m"]
    for seed in range(5):
        first = decision_draw(seed)
        s_br = scenario.random_initial(seed)["decision.s_br_m"]  # first key in sorted order
        assert s_br != pytest.approx(low + first * (high - low), abs=1e-5)


def test_initial_unknown_key(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", '[initial]\n"ego.depart_spd" = [1.0, 2.0]\n'))
    assert err.field == 'initial."ego.depart_spd"' and "no such" in err.reason


def test_initial_not_a_number(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", '[initial]\n"planner.name" = [1.0, 2.0]\n'))
    assert err.field == 'initial."planner.name"' and "not a number" in err.reason


def test_initial_low_above_high(tmp_path: Path) -> None:
    err = _error(_variant(tmp_path, "merge", '[initial]\n"ego.depart_speed_mps" = [14.0, 10.0]\n'))
    assert err.field == 'initial."ego.depart_speed_mps"' and "low <= high" in err.reason


def test_initial_corner_outside_the_scenario(tmp_path: Path) -> None:
    """A range whose corner breaks a check (s_br before the departure) is refused at load,
    not when a seed happens to draw it."""
    text = '[initial]\n"human.depart_pos_m" = [209.6, 229.6]\n"human.s_br_m" = [225.0, 260.0]\n'
    err = _error(_variant(tmp_path, "merge", text))
    assert err.field == "initial"
    assert "human.s_br_m = 225" in err.reason and "human.depart_pos_m = 229.6" in err.reason


def test_initial_nested_tables_read_as_dotted_keys(tmp_path: Path) -> None:
    path = _variant(tmp_path, "traffic_light", "[initial.ego]\ndepart_speed_mps = [11.0, 12.0]\n")
    ranges = load_scenario(path).settings.initial
    assert ranges["ego.depart_speed_mps"] == (11.0, 12.0)


def test_random_initial_without_ranges(tmp_path: Path) -> None:
    path = tmp_path / "plain.toml"
    text = (SCENARIOS_DIR / "traffic_light.toml").read_text()
    path.write_text(text[: text.index("[initial]")].replace("../networks", str(NETWORKS)))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path).random_initial(0)
    assert info.value.field == "initial"


def test_cli_random_initial_json(capsys: pytest.CaptureFixture) -> None:
    import json

    args = ["run", "traffic_light", "--planner", "idm", "--seed", "4", "--random-initial"]
    assert main([*args, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["initial"] == load_scenario("traffic_light").random_initial(4)
    assert main(["run", "traffic_light", "--planner", "idm", "--seed", "4", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert "initial" not in plain
    assert plain["closed_loop_cost"] != summary["closed_loop_cost"]


def test_cli_plan_random_initial_json(capsys: pytest.CaptureFixture) -> None:
    import json

    args = ["plan", "traffic_light", "--planner", "idm", "--seed", "4", "--random-initial"]
    assert main([*args, "--at", "0.0", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["initial"] == load_scenario("traffic_light").random_initial(4)


@pytest.mark.parametrize("seed", ["-1", "x"])
def test_cli_refuses_a_bad_seed_before_any_work(seed: str, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as info:
        main(["run", "merge", "--seed", seed])
    assert info.value.code == 2
    assert "--seed" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["study", "smoke", "--workers", "0"], "--workers"),
        (["study", "smoke", "--max-episodes", "-2"], "--max-episodes"),
        (["study", "smoke", "--seeds", "0"], "--seeds"),
        (["run", "merge", "--out", "/proc/no/such/folder"], "--out"),
    ],
)
def test_cli_refuses_bad_counts_and_folders_before_any_work(
    argv: list[str], option: str, capsys: pytest.CaptureFixture
) -> None:
    """Exit 2 from argparse, so nothing ran (a run takes seconds, a study minutes)."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert f"argument {option}:" in capsys.readouterr().err


def test_cli_run_out_creates_the_folder(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "new" / "nested"
    assert main(["run", "traffic_light", "--planner", "idm", "--out", str(out)]) == 0
    assert any(out.glob("traffic_light_idm_seed0_*summary.json"))


def test_route_shorter_than_the_episode(tmp_path: Path) -> None:
    """An AV that would leave its route before the episode ends is refused: the closed-loop
    cost is summed over ``duration_s`` so planners compare on equal terms. The light's
    route leaves 550 - 176 = 374 m after the departure; 40 s at 12 m/s need 480 m."""
    err = _error(_variant(tmp_path, "traffic_light", "duration_s = 40.0\n"))
    assert err.field == "ego.route"
    assert "374.0 m of route" in err.reason and "480 m" in err.reason
    # 30 s need 360 m, within the 364 m left after the [initial] range's farthest departure (186 m)
    load_scenario(_variant(tmp_path, "traffic_light", "duration_s = 30.0\n", "ok.toml"))


def test_active_humans_keeps_the_first_hvs_and_their_keys() -> None:
    """merge_dense has six HVs; active_humans = 2 keeps the head two, their [initial]
    ranges and none of the others'."""
    every = load_scenario("merge_dense")
    two = load_scenario("merge_dense", active_humans=2)
    assert every.n_humans == 6 and two.n_humans == 2
    assert [h.vehicle_id for h in two.humans] == [h.vehicle_id for h in every.humans[:2]]
    assert all(not k.startswith(("humans.2.", "humans.5.")) for k in two.settings.initial)
    assert "humans.1.depart_pos_m" in two.settings.initial
    with pytest.raises(ScenarioError, match="active_humans: 7 but the file has 6"):
        load_scenario("merge_dense", active_humans=7)


def test_cli_set_passes_a_setting(capsys: pytest.CaptureFixture) -> None:
    from sumo_branch import cli_args

    assert cli_args.setting("active_humans=4") == ("active_humans", 4)
    assert cli_args.setting('planner.observation="inferred"') == ("planner.observation", "inferred")
    assert cli_args.setting("planner.name=idm") == ("planner.name", "idm")  # a bare word
    with pytest.raises(SystemExit) as stop:
        main(["run", "merge", "--set", "nonsense"])
    assert stop.value.code == 2
    assert "KEY=VALUE" in capsys.readouterr().err
