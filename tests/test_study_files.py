"""Study files and plans: validation (file: field: reason), expansion into episodes,
stable ids and reproducible random initial conditions. No simulation runs here."""

from __future__ import annotations

from pathlib import Path

import pytest

from sumo_branch.cli import main
from sumo_branch.scenario import load_scenario
from sumo_branch.study import StudyError, load_study_file, plan_study, shipped_studies
from sumo_branch.study.plan import draw_initial, run_order

MPC = {"branch", "robust", "prescient", "contingency"}

TINY = """
name = "tiny"
scenarios = ["merge"]
seeds = 2
overrides = { duration_s = 2.0 }
planners = ["idm"]
[grid]
"human.s_br_m" = [249.6, 259.6]
[initial]
"ego.depart_speed_mps" = [11.0, 13.0]
"""


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_shipped_studies_load_and_plan() -> None:
    expected = {
        "smoke": 6,
        # both colours at the 9 inner values of p_red, one at 0 and 1
        "traffic_light_probabilities": 4 * (9 * 2 + 2) * 20,
        "merge_driver_types": 5 * 4 * 10,
        "intersection_assertiveness": 4 * 3 * 10,
    }
    assert set(shipped_studies()) >= set(expected)
    for name, count in expected.items():
        study = load_study_file(name, check_planners=False)
        specs = plan_study(study)
        assert len(specs) == count, name
        assert len({s.episode_id for s in specs}) == count, name
        assert {v.planner for v in study.variants} <= MPC | {"idm"}


def test_traffic_light_study_matches_the_paper() -> None:
    study = load_study_file("traffic_light_probabilities", check_planners=False)
    assert [v.planner for v in study.variants] == ["robust", "prescient", "contingency", "branch"]
    assert [p.values["decision.p_red"] for p in study.grid] == pytest.approx(
        [i / 10 for i in range(11)]
    )
    for spec in plan_study(study):
        assumed = spec.overrides.get("decision.assumed_p_red")
        assert assumed == (0.5 if spec.planner == "branch" else None)


def test_presets_and_switch_lists_expand() -> None:
    merge = load_study_file("merge_driver_types", check_planners=False)
    paper = merge.grid[0]
    assert paper.values == {"decision.types": "paper"}
    assert [t["probability"] for t in paper.overrides["decision.types"]] == [0.3, 0.4, 0.3]
    crossing = load_study_file("intersection_assertiveness", check_planners=False)
    switches = {(v.interaction, v.fixed_probabilities) for v in crossing.variants}
    assert switches == {(True, False), (True, True), (False, False), (False, True)}
    assert len({v.label for v in crossing.variants}) == 4
    spec = plan_study(crossing)[0]
    assert spec.overrides["planner.interaction"] is spec.interaction


def test_initial_conditions_are_reproducible_and_shared_by_planners(tmp_path: Path) -> None:
    text = TINY.replace('planners = ["idm"]', 'planners = ["idm", {name = "idm", label = "b"}]')
    study = load_study_file(write(tmp_path, text))
    specs = plan_study(study)
    by_point: dict[tuple[int, int], set[float]] = {}
    for spec in specs:
        speed = spec.initial["ego.depart_speed_mps"]
        assert 11.0 <= speed <= 13.0  # TINY's [initial] range [m/s]
        assert spec.overrides["ego.depart_speed_mps"] == speed
        assert draw_initial(study, spec.grid_index, spec.seed) == {"ego.depart_speed_mps": speed}
        by_point.setdefault((spec.grid_index, spec.seed), set()).add(speed)
    assert all(len(speeds) == 1 for speeds in by_point.values())  # same for every planner
    assert len({next(iter(s)) for s in by_point.values()}) == len(by_point)
    again = plan_study(load_study_file(write(tmp_path, text)))
    assert [s.fingerprint() for s in again] == [s.fingerprint() for s in specs]
    assert [s.seed for s in run_order(specs)] == sorted(s.seed for s in specs)
    # The human's initial state is in every row, unchanged from the scenario (12 m/s).
    human = load_scenario("merge").settings.human
    assert {s.initial["human.depart_speed_mps"] for s in specs} == {human.depart_speed_mps}


BAD = [
    ("colour = 1", "colour", "unknown key"),
    ("x = [", None, "TOML syntax error"),
    ('planners = ["idm"]|planners = ["nope"]', "planners[0].name", "unknown planner 'nope'"),
    ('planners = ["idm"]|planners = ["idm", "idm"]', "planners[1].label", "same as planners[0]"),
    ('planners = ["idm"]|planners = [{ name = "idm", speed = 2 }]', "planners[0].speed", "unknown"),
    ("seeds = 2|seeds = 0", "seeds", "greater than or equal to 1"),
    ("seeds = 2|seeds = [1, 1]", "seeds", "without repeats"),
    ('scenarios = ["merge"]|scenarios = ["nowhere"]', "scenarios[0]", "no such scenario"),
    ('"human.s_br_m" = [249.6, 259.6]|"human.s_br_mm" = [1.0]', 'grid."human.s_br_mm"',
     "no such setting in scenario merge"),
    ('"human.s_br_m" = [249.6, 259.6]|"human.s_br_m" = 250.0', 'grid."human.s_br_m"',
     "valid list"),
    ('"human.s_br_m" = [249.6, 259.6]|"human.s_br_m" = []', 'grid."human.s_br_m"',
     "at least 1 item"),
    ('"human.s_br_m" = [249.6, 259.6]|"planner.interaction" = [true, false]',
     'grid."planner.interaction"', "set it in [[planners]]"),
    ("[11.0, 13.0]|[13.0, 11.0]", 'initial."ego.depart_speed_mps"', "low <= high"),
    ('"ego.depart_speed_mps" = [11.0, 13.0]|"ego.depart_speed_mps" = { low = 1.0 }',
     'initial."ego.depart_speed_mps"', "need both low and high"),
    ('overrides = { duration_s = 2.0 }|overrides = { duration_s = -2.0 }', "scenarios[0]",
     "duration_s: Input should be greater than 0"),
    ('name = "tiny"|name = "tiny"\nplugins = ["no_such_module_here"]', "plugins[0]",
     "cannot import no_such_module_here"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "field", "reason"), BAD)
def test_bad_study_files_name_file_field_and_reason(
    tmp_path: Path, edit: str, field: str | None, reason: str
) -> None:
    if "|" in edit:
        old, new = edit.split("|")
        assert old in TINY
        text = TINY.replace(old, new, 1)
    else:
        text = edit + "\n" + TINY
    path = write(tmp_path, text)
    with pytest.raises(StudyError) as caught:
        load_study_file(path)
    err = caught.value
    assert err.file == str(path)
    assert err.field == field
    assert reason in err.reason
    prefix = f"{path}: {field}: " if field else f"{path}: "
    assert str(err).startswith(prefix)


def test_grid_presets_must_exist(tmp_path: Path) -> None:
    text = """
name = "mix"
scenarios = ["merge"]
planners = ["idm"]
[grid]
"decision.types" = ["paper", "nope"]
[presets."decision.types"]
paper = [{ name = "keep", v_ref_mps = 12.0, probability = 1.0 }]
"""
    with pytest.raises(StudyError, match=r'grid\."decision\.types"\[1\]: no preset \'nope\''):
        load_study_file(write(tmp_path, text))


def test_the_cli_reports_a_bad_study_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, TINY.replace('"human.s_br_m"', '"human.s_brm"'))
    assert main(["study", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f'sumo-branch: {path}: grid."human.s_brm": no such setting in scenario merge'
    assert main(["study", "no_such_study"]) == 2
    assert "no such study file or shipped name" in capsys.readouterr().err


def test_dry_run_prints_the_plan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, TINY)
    assert main(["study", str(path), "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "4 episodes = 1 scenario(s) x 1 variant(s) x 2 grid point(s) x 2 seed(s)" in out
    assert "4 missing" in out


def test_nested_tables_and_inline_values(tmp_path: Path) -> None:
    text = """
name = "mix"
scenarios = ["merge"]
planners = ["idm"]
[grid.decision]
types = [
    [{ name = "keep", v_ref_mps = 12.0, probability = 1.0 }],
    [{ name = "fast", v_ref_mps = 15.0, probability = 0.5 },
     { name = "slow", v_ref_mps = 8.0, probability = 0.5 }],
]
[initial.ego]
depart_speed_mps = { low = 11.0, high = 12.0 }
"""
    study = load_study_file(write(tmp_path, text))
    assert study.grid_keys == ("decision.types",)
    assert study.settings.initial == {"ego.depart_speed_mps": (11.0, 12.0)}
    first = study.grid[0]
    assert first.overrides["decision.types"][0]["name"] == "keep"
    assert first.values["decision.types"].startswith('[{"name": "keep"')  # JSON in the row
    assert len(plan_study(study)) == 2 * 10  # seeds default to 10


def test_a_folder_named_like_a_shipped_study_does_not_shadow_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``sumo-branch study smoke`` in a folder that holds a ``smoke/`` output directory
    (e.g. ``--out smoke``) still means the shipped study."""
    (tmp_path / "smoke").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_study_file("smoke").name == "smoke"
