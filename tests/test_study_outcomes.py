"""Exact expectations over a decision's outcomes and paired comparisons in studies: the
kinds' outcome intervals, enumerated plans (weights, draws, shared initial states), the
weighted means and the paired intervals against hand computations on hand-made rows,
the refusal for the crossing kind, and one small enumerated study run end to end."""

from __future__ import annotations

import importlib.util
import math
from collections import Counter
from pathlib import Path

import pandas as pd
import pytest

from sumo_branch.cli import main
from sumo_branch.kinds.light import LightKind, TrafficLightDecision
from sumo_branch.kinds.merge import DriverTypeDecision, MergeKind
from sumo_branch.study import StudyError, StudyResults, load_study, load_study_file, plan_study
from sumo_branch.study.report import (
    aggregate,
    format_paired,
    initial_state_values,
    paired_differences,
    reference_variant,
)
from sumo_branch.study.tables import normalise_dtypes

LIGHT = """
name = "lights"
scenarios = ["traffic_light"]
seeds = 3
outcomes = "enumerate"
planners = ["idm", "robust"]
[grid]
"decision.p_red" = [0.0, 0.25, 1.0]
[initial]
"ego.depart_speed_mps" = [10.0, 13.0]
"""

MERGE = """
name = "mix"
scenarios = ["merge"]
seeds = 2
outcomes = "enumerate"
planners = ["idm"]
[grid]
"decision.types" = ["paper", "two"]
[presets."decision.types"]
paper = [
    { name = "fast", v_ref_mps = 15.0, probability = 0.3 },
    { name = "keep", v_ref_mps = 12.0, probability = 0.4 },
    { name = "slow", v_ref_mps = 8.0, probability = 0.3 },
]
two = [
    { name = "fast", v_ref_mps = 15.0, probability = 0.0 },
    { name = "keep", v_ref_mps = 12.0, probability = 0.5 },
    { name = "slow", v_ref_mps = 8.0, probability = 0.5 },
]
"""


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# -- the kinds' outcomes ---------------------------------------------------------------
def test_light_outcomes_are_the_draws_intervals() -> None:
    kind = LightKind()
    decision = TrafficLightDecision(kind="traffic_light", p_red=0.3, s_br_m=256.0)
    red, green = kind.outcomes(decision)
    assert (red.branch, red.u_low, red.u_high, red.u) == ("red", 0.0, 0.3, 0.15)
    assert (green.branch, green.u_low, green.u_high) == ("green", 0.3, 1.0)
    assert green.probability == pytest.approx(0.7) and green.u == pytest.approx(0.65)
    for outcome in (red, green):
        assert kind.predetermined_branch(decision, outcome.u) == outcome.branch
    # a colour that no draw gives is no outcome
    never_red = decision.model_copy(update={"p_red": 0.0})
    assert [(o.branch, o.probability) for o in kind.outcomes(never_red)] == [("green", 1.0)]
    always_red = decision.model_copy(update={"p_red": 1.0})
    assert [(o.branch, o.probability) for o in kind.outcomes(always_red)] == [("red", 1.0)]


def test_driver_type_outcomes_follow_pick_by_probability() -> None:
    kind = MergeKind()
    types = [
        {"name": "fast", "v_ref_mps": 15.0, "probability": 0.333334},
        {"name": "keep", "v_ref_mps": 12.0, "probability": 0.333333},
        {"name": "slow", "v_ref_mps": 8.0, "probability": 0.333333},
    ]
    decision = DriverTypeDecision(kind="driver_type", types=types)
    outcomes = kind.outcomes(decision)
    assert [o.branch for o in outcomes] == ["fast", "keep", "slow"]
    assert outcomes[-1].u_high == 1.0  # the last type takes every draw beyond the sum
    assert sum(o.probability for o in outcomes) == pytest.approx(1.0, abs=1e-15)
    for outcome in outcomes:
        assert kind.predetermined_branch(decision, outcome.u) == outcome.branch
        assert outcome.u_low < outcome.u < outcome.u_high


# -- enumerated plans --------------------------------------------------------------------
def test_an_enumerated_light_study_plans_every_colour_once_per_initial_state(
    tmp_path: Path,
) -> None:
    study = load_study_file(write(tmp_path, LIGHT), check_planners=False)
    specs = plan_study(study)
    # per variant and seed: green only at p_red 0, red and green at 0.25, red only at 1
    assert len(specs) == 2 * 3 * (1 + 2 + 1)
    assert len({s.episode_id for s in specs}) == len(specs)
    by_state: dict[tuple[str, int, int], list] = {}
    for spec in specs:
        by_state.setdefault((spec.variant, spec.grid_index, spec.seed), []).append(spec)
    expected = {0: {"green": 1.0}, 1: {"red": 0.25, "green": 0.75}, 2: {"red": 1.0}}
    for (_, grid_index, _), state in by_state.items():
        assert Counter(s.outcome for s in state) == Counter(list(expected[grid_index]))
        assert {s.outcome: s.weight for s in state} == pytest.approx(expected[grid_index])
        assert math.fsum(s.weight for s in state) == pytest.approx(1.0, abs=1e-12)
        assert len({tuple(s.initial.items()) for s in state}) == 1  # one initial state
        for spec in state:
            p_red = spec.overrides["decision.p_red"]
            assert (spec.u_decision < p_red) == (spec.outcome == "red")
            assert spec.episode_id.endswith(f"-s{spec.seed:03d}-{spec.outcome}")
    # every planner meets the same initial state at the same grid point and seed
    for grid_index in range(3):
        for seed in range(3):
            states = {tuple(by_state[(v, grid_index, seed)][0].initial.items())
                      for v in ("idm", "robust")}  # fmt: skip
            assert len(states) == 1


def test_an_enumerated_merge_study_plans_every_driver_type(tmp_path: Path) -> None:
    specs = plan_study(load_study_file(write(tmp_path, MERGE), check_planners=False))
    paper = [s for s in specs if s.grid_index == 0 and s.seed == 0]
    assert [s.outcome for s in paper] == ["fast", "keep", "slow"]
    assert [s.weight for s in paper] == pytest.approx([0.3, 0.4, 0.3])
    two = [s for s in specs if s.grid_index == 1 and s.seed == 1]
    assert [s.outcome for s in two] == ["keep", "slow"]  # fast has probability 0


def test_a_sampled_spec_has_no_enumeration_keys(tmp_path: Path) -> None:
    """So its fingerprint, and the digests of existing study directories, are unchanged."""
    sampled = write(tmp_path, LIGHT.replace('outcomes = "enumerate"\n', ""), "sampled.toml")
    specs = plan_study(load_study_file(sampled, check_planners=False))
    assert len(specs) == 2 * 3 * 3
    assert all(s.outcome is s.weight is s.u_decision is None for s in specs)
    assert not {"outcome", "weight", "u_decision"} & set(specs[0].to_dict())
    enumerated = plan_study(load_study_file(write(tmp_path, LIGHT), check_planners=False))
    assert type(specs[0]).from_dict(enumerated[0].to_dict()) == enumerated[0]


def test_enumeration_is_refused_for_the_crossing_kind(tmp_path: Path) -> None:
    text = """
name = "crossing"
scenarios = ["intersection"]
outcomes = "enumerate"
planners = ["idm"]
"""
    path = write(tmp_path, text)
    with pytest.raises(StudyError) as caught:
        load_study_file(path)
    err = caught.value
    assert (err.file, err.field) == (str(path), "outcomes")
    assert "scenario intersection" in err.reason and "'crossing' decision" in err.reason
    assert "P_cross" in err.reason and 'use outcomes = "sample"' in err.reason
    with pytest.raises(StudyError, match=r"outcomes: Input should be 'sample' or 'enumerate'"):
        load_study_file(write(tmp_path, text.replace('"enumerate"', '"all"')))


def test_an_invalid_decision_at_a_grid_point_names_it(tmp_path: Path) -> None:
    path = write(tmp_path, LIGHT.replace("[0.0, 0.25, 1.0]", "[0.0, 1.5]"))
    with pytest.raises(StudyError) as caught:
        plan_study(load_study_file(path, check_planners=False))
    assert (caught.value.file, caught.value.field) == (str(path), "grid point 1")
    assert caught.value.reason.startswith("decision.p_red: Input should be less than or equal")


# -- weighted means and paired differences on hand-made rows -----------------------------
def _row(variant: str, seed: int, cost: float | None, **extra: object) -> dict[str, object]:
    return {
        "episode_id": f"light-{variant}-g000-s{seed:03d}-{extra.get('outcome', '')}",
        "study": "hand",
        "scenario": "traffic_light",
        "variant": variant,
        "planner": variant,
        "interaction": True,
        "fixed_probabilities": False,
        "grid_index": 0,
        "decision.p_red": 0.3,
        "seed": seed,
        "status": "ok" if cost is not None else "failed",
        "closed_loop_cost": cost,
        "travel_time_s": 10.0 if cost is not None else None,
        "min_gap_m": None,
        **extra,
    }


def _results(rows: list[dict[str, object]]) -> StudyResults:
    meta = {"study": "hand", "grid_keys": ["decision.p_red"], "variants": ["branch", "robust"]}
    return StudyResults(Path("hand"), meta, normalise_dtypes(pd.DataFrame(rows)), pd.DataFrame())


#: (seed, red cost, green cost) per variant; p_red = 0.3, so the weights are 0.3 / 0.7.
COSTS = {
    "branch": [(0, 100.0, 10.0), (1, 200.0, 20.0), (2, 150.0, 40.0), (3, 120.0, 0.0)],
    "robust": [(0, 110.0, 30.0), (1, 190.0, 50.0), (2, 160.0, 60.0), (3, None, 5.0)],
}


def _enumerated() -> StudyResults:
    rows = []
    for variant, costs in COSTS.items():
        for seed, red, green in costs:
            rows.append(_row(variant, seed, red, outcome="red", weight=0.3, u_decision=0.15))
            rows.append(_row(variant, seed, green, outcome="green", weight=0.7, u_decision=0.65))
    return _results(rows)


def test_weighted_means_per_initial_state_then_over_seeds_by_hand() -> None:
    results = _enumerated()
    branch = results.episodes[results.episodes["variant"] == "branch"]
    # 0.3 * red + 0.7 * green per seed
    expected = [0.3 * 100 + 0.7 * 10, 0.3 * 200 + 0.7 * 20, 0.3 * 150 + 0.7 * 40, 0.3 * 120]
    values = initial_state_values(branch, "closed_loop_cost")
    assert list(values.index) == [0, 1, 2, 3]
    assert list(values) == pytest.approx(expected)  # 37, 74, 73, 36
    table = aggregate(results).set_index("variant")
    mean = sum(expected) / 4  # 55
    sd = math.sqrt(sum((x - mean) ** 2 for x in expected) / 3)
    assert table.loc["branch", "closed_loop_cost_mean"] == pytest.approx(mean)
    assert table.loc["branch", "closed_loop_cost_ci95"] == pytest.approx(3.182 * sd / 2)
    assert table.loc["branch", "closed_loop_cost_n"] == 4  # initial states, not episodes
    assert table.loc["branch", "episodes"] == 8
    # robust, seed 3: its red episode failed, so that initial state has no expectation
    robust = [0.3 * 110 + 0.7 * 30, 0.3 * 190 + 0.7 * 50, 0.3 * 160 + 0.7 * 60]
    assert table.loc["robust", "closed_loop_cost_n"] == 3
    assert table.loc["robust", "closed_loop_cost_mean"] == pytest.approx(sum(robust) / 3)
    # an outcome not run yet (its row absent): the weights sum to 0.7, no expectation
    partial = branch[~((branch["seed"] == 0) & (branch["outcome"] == "red"))]
    assert math.isnan(initial_state_values(partial, "closed_loop_cost")[0])


def test_paired_differences_by_hand() -> None:
    results = _enumerated()
    table = paired_differences(results)  # reference: the Branch variant
    assert len(table) == 1
    row = table.iloc[0]
    assert (row["variant"], row["reference"], row["pairs"]) == ("robust", "branch", 3)
    # robust - branch per seed, seed 3 left out (robust's red episode failed):
    # seed 0: 54 - 37 = 17; seed 1: 92 - 74 = 18; seed 2: 90 - 73 = 17
    diffs = [17.0, 18.0, 17.0]
    mean = sum(diffs) / 3
    sd = math.sqrt(sum((d - mean) ** 2 for d in diffs) / 2)
    assert row["difference_mean"] == pytest.approx(mean)
    assert row["difference_ci95"] == pytest.approx(4.303 * sd / math.sqrt(3))
    assert row["mean"] == pytest.approx((54 + 92 + 90) / 3)
    assert row["reference_mean"] == pytest.approx((37 + 74 + 73) / 3)
    # the reverse: the same interval, the sign flipped
    reverse = paired_differences(results, reference="robust").iloc[0]
    assert reverse["variant"] == "branch"
    assert reverse["difference_mean"] == pytest.approx(-mean)
    assert reverse["difference_ci95"] == pytest.approx(row["difference_ci95"])
    text = format_paired(results, markdown=True)
    assert "| traffic_light | robust | 0.3 | 3 | 78.67 | 61.33 | 17.33 ± 1.43 |" in text


def test_sampled_pairs_are_the_seeds() -> None:
    rows = [_row("branch", s, c) for s, c in enumerate([10.0, 20.0, 30.0])]
    rows += [_row("robust", s, c) for s, c in enumerate([14.0, 21.0, None])]
    row = paired_differences(_results(rows)).iloc[0]
    # seeds 0 and 1 (robust failed seed 2): differences 4 and 1, t(1 dof) = 12.706
    assert row["pairs"] == 2 and row["difference_mean"] == pytest.approx(2.5)
    assert row["difference_ci95"] == pytest.approx(12.706 * math.sqrt(4.5) / math.sqrt(2))


def test_reference_by_label_or_planner_and_a_clear_error() -> None:
    results = _enumerated()
    assert reference_variant(results) == "branch"
    assert reference_variant(results, "ROBUST") == "robust"
    with pytest.raises(StudyError, match=r"--reference: no planner variant 'idm' \(variants: "):
        reference_variant(results, "idm")


# -- end to end --------------------------------------------------------------------------
RUN = """
name = "light_outcomes"
scenarios = ["traffic_light"]
seeds = 2
outcomes = "enumerate"
overrides = { duration_s = 12.0 }
planners = ["idm", { name = "idm", label = "idm again" }]
[grid]
"decision.p_red" = [0.0, 0.4]
[initial]
"ego.depart_speed_mps" = [10.0, 13.0]
"""


@pytest.mark.sumo
def test_a_small_enumerated_study_runs_each_outcome_with_its_weight(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, RUN)
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    episodes = load_study(out).episodes
    assert len(episodes) == 2 * 2 * (1 + 2) and (episodes["status"] == "ok").all()
    # the world ran the outcome the episode was given, not the seed's own draw
    assert list(episodes["hv_decision"]) == list(episodes["outcome"])
    for (_, grid_index, _), state in episodes.groupby(["variant", "grid_index", "seed"]):
        assert Counter(state["outcome"]) == Counter(["green"] if grid_index == 0 else
                                                    ["red", "green"])  # fmt: skip
        assert state["weight"].sum() == pytest.approx(1.0, abs=1e-12)
    red = episodes[episodes["outcome"] == "red"]
    green = episodes[(episodes["outcome"] == "green") & (episodes["grid_index"] == 1)]
    assert (red["closed_loop_cost"].to_numpy() > green["closed_loop_cost"].to_numpy()).all()

    paired_csv = tmp_path / "paired.csv"
    assert main(["report", str(out), "--markdown", "--paired-csv", str(paired_csv)]) == 0
    report = capsys.readouterr().out
    assert "probability-weighted over the enumerated outcomes" in report
    assert "| traffic_light | idm | 0.4 | 4 | 0 | 2 |" in report  # episodes, failed, seeds
    assert "| traffic_light | idm again | 0.4 | 2 |" in report
    paired = pd.read_csv(paired_csv)
    # the same planner twice: every pair's difference is 0 (deterministic episodes)
    assert list(paired["pairs"]) == [2, 2] and (paired["difference_mean"] == 0.0).all()
    assert main(["report", str(out), "--reference", "nope"]) == 2
    assert "--reference: no planner variant 'nope'" in capsys.readouterr().err
    if importlib.util.find_spec("matplotlib") is not None:  # cost and paired panels
        assert main(["figures", str(out), "--out", str(tmp_path / "figures")]) == 0
        names = sorted(p.name for p in (tmp_path / "figures").iterdir())
        assert names == ["light_outcomes_cost_vs_p_red.pdf", "light_outcomes_cost_vs_p_red.png"]
