"""Scenario files: the shipped ones load; every bad one stops with file, field and reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sumo_branch.cli import main
from sumo_branch.scenario import SCENARIOS_DIR, ScenarioError, load_scenario, shipped_scenarios

NETWORKS = SCENARIOS_DIR.parent / "networks"


@pytest.mark.parametrize("name", ["merge", "intersection", "traffic_light"])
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
