"""The benchmark's quick mode: it runs, its JSON has the documented structure, and the
answers of both routes match the tight-tolerance solutions (nothing about time)."""

from __future__ import annotations

import argparse
import json
import math
from datetime import datetime
from pathlib import Path

import pytest

from benchmarks import bench
from benchmarks.problems import PROBLEM_DIR, load_cases, observation_from_dict, observation_to_dict
from sumo_branch.scenario import load_scenario

# timing: bench --quick's deadline check and the multi-HV case's overruns need the machine
# to themselves, and so does whichever test sets up the module's `quick` document first
pytestmark = [pytest.mark.sumo, pytest.mark.slow, pytest.mark.timing]

ROUTE_KEYS = {
    "cycles",
    "median_ms",
    "p95_ms",
    "p99_ms",
    "max_ms",
    "iterations_median",
    "iterations_total",
    "fallbacks",
    "checked_cycles",
    "answer_mismatches",
    "failures",
    "max_du0_mps2",
    "max_dcost_rel",
    "mismatched",
}


def test_recorded_problems_cover_every_branch() -> None:
    cases = load_cases()
    assert {(c.scenario, c.branch) for c in cases} == {
        ("merge", "fast"),
        ("merge", "keep"),
        ("merge", "slow"),
        ("intersection", "cross"),
        ("intersection", "stop"),
        ("traffic_light", "red"),
        ("traffic_light", "green"),
    }
    assert len({c.name for c in cases}) == len(cases) == 8
    assert not any(c.joint for c in cases)  # the one-HV benchmark's cases only
    study = next(c for c in cases if c.name == "merge_keep_study")
    # the depart speed drawn for merge-branch-g000-s000 [m/s], as the case's file stores it
    assert dict(study.overrides)["ego.depart_speed_mps"] == pytest.approx(12.547847)
    assert study.load_scenario().settings.ego.depart_speed_mps == pytest.approx(12.547847)
    for case in cases:
        settings = case.load_scenario().settings
        # one whole episode: one observation per planning period (20 s / 0.2 s = 100)
        assert len(case.observations) == round(settings.duration_s / settings.planner.period_s)
        # a budget for committed files: measured 27.3 to 32.7 kB, so a 3x margin
        assert (PROBLEM_DIR / f"{case.name}.json").stat().st_size < 100_000
        first = case.observations[0]
        assert observation_from_dict(observation_to_dict(first)) == first


def test_recorded_multi_hv_cases_round_trip_every_hv() -> None:
    """One episode per multi-HV scenario, every HV's observation kept in the file."""
    cases = load_cases(joint=True)
    assert {(c.scenario, len(c.observations[0].humans)) for c in cases} == {
        ("merge_stream", 3),
        ("intersection_two_way", 2),
    }
    assert len(load_cases(joint=None)) == len(load_cases()) + len(cases)
    for case in cases:
        settings = case.load_scenario().settings
        assert len(case.observations) == round(settings.duration_s / settings.planner.period_s)
        assert (PROBLEM_DIR / f"{case.name}.json").stat().st_size < 100_000  # 64 / 83 kB
        # the label is every HV's policy as the AV knows it at the end
        assert case.branch == "-".join(h.branch for h in case.observations[-1].humans)
        for observation in (case.observations[0], case.observations[-1]):
            again = observation_from_dict(json.loads(json.dumps(observation_to_dict(observation))))
            assert again == observation
            assert len(again.humans) == len(settings.humans)


def _cycle(index: int, ms: float, cost: float, u0: float, cut: bool = False) -> bench.CycleRecord:
    fallback = not math.isfinite(cost)
    return bench.CycleRecord(index, 0.2 * index, ms, 1, fallback, u0, cost, "", cut, [], False, [])


def test_joint_figures_by_hand() -> None:
    """A multi-HV case at the deadline against its exhaustive replay: answers within the
    tolerances, the same first input, overruns past the slack, a cut into a fallback
    where the exhaustive search planned."""
    slack = bench.DEADLINE_SLACK_MS
    tol = bench.U0_TOL_MPS2
    run_ = bench.CaseRun("m", "merge_stream", "branch")
    run_.cycles = [
        _cycle(0, 20.0, 10.0, 0.5),  # the same answer
        _cycle(1, 100.0 + slack + 1.0, 12.0, 0.5, cut=True),  # cut: costlier, an overrun
        _cycle(2, 99.0, math.inf, -2.0, cut=True),  # cut into a fallback
        _cycle(3, 5.0, 7.0, 0.5 + 2 * tol),  # not cut, another first input: a mismatch
        _cycle(4, 100.0, 5.0, 0.1, cut=True),  # cut and cheaper: a gain
        _cycle(5, 3.0, math.inf, -2.0),  # both fell back: a match
        _cycle(6, 4.0, 3.0, 0.0),  # planned where the exhaustive search fell back
    ]
    exhaustive = [
        {"index": 0, "ms": 900.0, "cost": 10.0 * (1 + 0.5 * bench.COST_TOL_REL), "u0": 0.5},
        {"index": 1, "ms": 800.0, "cost": 11.0, "u0": 0.5},
        {"index": 2, "ms": 700.0, "cost": 4.0, "u0": 0.3},
        {"index": 3, "ms": 600.0, "cost": 7.0, "u0": 0.5},
        {"index": 4, "ms": 500.0, "cost": 6.5, "u0": 0.2},
        {"index": 5, "ms": 400.0, "cost": math.inf, "u0": -2.0},
        {"index": 6, "ms": 300.0, "cost": math.inf, "u0": -2.0},
    ]
    for record in exhaustive:
        record["fallback"] = not math.isfinite(record["cost"])
    row = bench.joint_row(run_, exhaustive, 3, 100.0)
    assert row["overruns"] == 1 and row["cut_cycles"] == 3 and row["fallbacks"] == 2
    assert row["checked_cycles"] == 7
    assert [m[0] for m in row["mismatched"]] == [1, 2, 3, 4, 6]
    assert [c["answer"] for c in row["default_cycles"]] == [
        "match", "mismatch", "mismatch", "mismatch", "mismatch", "match", "mismatch"
    ]  # fmt: skip
    # the first input within the tolerance where both planned: cycles 0 and 1 (2, 5, 6: a
    # fallback on one side or both; 3 and 4 another input)
    assert row["same_first_input"] == 2
    assert row["cut_fallbacks"] == 1
    assert "cost_lost" not in row  # a cut cycle's cost may be of the reduced tree
    assert row["exhaustive"]["median_ms"] == pytest.approx(600.0)
    targets = bench._joint_targets([row])
    # median of 3, 4, 5, 20, 99, 100, 151 ms
    assert targets["joint_3hv_median_ms<=10"]["value"] == pytest.approx(20.0)
    assert targets["joint_3hv_median_ms<=10"]["met"] is False
    assert targets["joint_3hv_overruns==0"] == {"value": 1, "met": False}
    assert targets["joint_3hv_answers_match_fraction>=0.99"]["value"] == pytest.approx(2 / 7)
    assert bench._joint_targets([{**row, "n_humans": 2}]) == {}  # targets are for 3 HVs
    lines = bench._joint_lines({"joint": [row]})
    assert lines[-1].startswith("| m | branch | 3 | 20.0 |") and "| 2 / 7 |" in lines[-1]


@pytest.fixture(scope="module")
def quick() -> dict:
    return bench.run(quick=True, workers=2, progress=False)


def test_quick_json_structure(quick: dict) -> None:
    document = json.loads(json.dumps(quick, allow_nan=False))  # one JSON object, no NaN
    for key in (
        "mode",
        "settings",
        "machine",
        "tolerances",
        "results",
        "closed_loop",
        "peak_memory_mb",
        "answers_match",
        "targets",
    ):
        assert key in document, key
    assert document["mode"] == "quick"
    assert datetime.fromisoformat(document["machine"]["measured_at"]).tzinfo is not None
    assert {row["scenario"] for row in document["results"]} == {
        "merge",
        "intersection",
        "traffic_light",
    }
    cases = {c.scenario: c for c in load_cases() if c.name in document["settings"]["cases"]}
    for row in document["results"]:
        assert row["planner"] == "branch"
        assert set(row["default"]) == ROUTE_KEYS
        assert set(row["reference"]) == ROUTE_KEYS
        # quick mode: the default route replays the whole case, the reference one cycle of it
        assert row["default"]["cycles"] == len(cases[row["scenario"]].observations)
        assert row["ratio_pairs"] == row["reference"]["cycles"] == 1
        assert row["warm_ratio_pairs"] == row["warm_reference"]["cycles"] == 1
        assert set(row["warm_reference"]) == ROUTE_KEYS
        # the reference is slower (the claim, not a timing target): 173x to 1807x in a quick run
        assert row["ratio_median"] > 1.0
    assert {loop["scenario"] for loop in document["closed_loop"]} == {
        "merge",
        "intersection",
        "traffic_light",
    }
    for loop in document["closed_loop"]:
        settings = load_scenario(loop["scenario"]).settings
        # the whole episode ran (20 s, 100 cycles), timed: simulated over wall time
        assert loop["duration_s"] == pytest.approx(settings.duration_s)
        assert loop["planning_cycles"] == round(settings.duration_s / settings.planner.period_s)
        assert loop["real_time_factor"] == pytest.approx(loop["duration_s"] / loop["wall_s"])
        assert not loop["collision"]
        # the control loop without the engagement solve: a real solve with a deadline
        # (the first problem, ~0.1-0.5 s), a no-op without one
        assert 0.0 < loop["loop_wall_s"] <= max(loop["wall_s_runs"])
        assert loop["loop_real_time_factor"] == pytest.approx(
            loop["duration_s"] / loop["loop_wall_s"]
        )
        if loop["deadline_ms"] is None:
            assert loop["prepare_s"] < 1e-3
        else:
            assert 1e-3 < loop["prepare_s"] < max(loop["wall_s_runs"])
    # the closed loops ran in one worker, one after the other: its peak is theirs (435 MB)
    peaks = [loop["peak_rss_mb"] for loop in document["closed_loop"]]
    assert document["peak_memory_mb"]["worker"] == max(peaks) > 0.0
    # every target of the issue is evaluated (the merge and the closed-loop ones per scenario)
    assert {"merge_p99_ms<=40", "merge_warm_ratio_median>=20", "overruns==0"} <= set(
        document["targets"]
    )
    for row in document["results"]:
        default = row["default"]
        assert default["median_ms"] <= default["p95_ms"] <= default["p99_ms"] <= default["max_ms"]
        assert len(default["mismatched"]) == default["answer_mismatches"]
    lines = bench.format_table(document).splitlines()
    # a default and a reference line per result, a line per closed loop and per target
    scenarios = {row["scenario"] for row in document["results"]}
    route_lines = [line for line in lines if line.split(" ", 1)[0] in scenarios]
    assert len(route_lines) == 3 * len(document["results"])  # default, reference, warm
    assert sum(line.startswith("closed loop ") for line in lines) == len(document["closed_loop"])
    assert sum(line.startswith("target ") for line in lines) == len(document["targets"])
    table = bench.format_markdown(document)
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert len(rows) == 1 + len(document["results"])  # header + one row per result
    assert table.count("real-time factor") == len(document["closed_loop"])


def test_quick_answers_match_the_tight_solution(quick: dict) -> None:
    assert quick["answers_match"]
    tolerances = quick["tolerances"]
    for row in quick["results"]:
        for route in ("default", "reference"):
            stats = row[route]
            # quick mode checks the default route on cycles 0, 2 and the reference's one
            # cycle (the exhaustive search's answers: the deadline's cuts depend on the load)
            assert stats["checked_cycles"] == (3 if route == "default" else stats["cycles"])
            assert stats["answer_mismatches"] == 0, (row["scenario"], route)
            assert stats["max_du0_mps2"] <= tolerances["u0_mps2"]
            assert stats["max_dcost_rel"] <= tolerances["cost_rel"]
            assert not math.isnan(stats["median_ms"])


def test_cli_bench_takes_the_benchmarks_options() -> None:
    """``sumo-branch bench`` declares its options itself (``benchmarks`` is not importable
    when the parser is built): they must stay those of ``python -m benchmarks.bench``."""
    from sumo_branch import bench_cli

    ours = argparse.ArgumentParser()
    bench.add_arguments(ours)
    top = argparse.ArgumentParser()
    bench_cli.add_commands(top.add_subparsers())
    cli = top._subparsers._group_actions[0].choices["bench"]  # type: ignore[union-attr]

    def options(parser: argparse.ArgumentParser) -> dict[str, object]:
        return {a.option_strings[-1]: a.default for a in parser._actions if a.option_strings}

    assert options(cli) == options(ours)


def _bench_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(argv)


def test_readme_shows_the_committed_benchmark_document() -> None:
    """The README's table is ``--from docs/benchmark/latest.json --markdown``, verbatim."""
    root = Path(__file__).resolve().parents[1]
    document = bench.load_document(root / "docs" / "benchmark" / "latest.json")
    assert bench.format_markdown(document) in (root / "README.md").read_text()


@pytest.mark.parametrize(
    ("content", "reason"),
    [(None, "cannot read"), ("not json", "not JSON"), ('{"mode": "full"}', "no field settings")],
)
def test_from_a_bad_file_names_the_file_and_the_reason(
    tmp_path, capsys, content: str | None, reason: str
) -> None:
    path = tmp_path / "saved.json"
    if content is not None:
        path.write_text(content)
    assert bench.run_from_args(_bench_args("--from", str(path))) == 2
    error = capsys.readouterr().err
    assert str(path) in error and reason in error


def test_an_unknown_case_is_refused_before_anything_runs(capsys) -> None:
    assert bench.run_from_args(_bench_args("--cases", "merge_keep,merge_nope")) == 2
    error = capsys.readouterr().err
    assert "--cases: no recorded case merge_nope" in error and "merge_keep_study" in error


def test_from_a_saved_document_prints_it_without_running(tmp_path, capsys, quick: dict) -> None:
    path = tmp_path / "saved.json"
    path.write_text(json.dumps(quick, allow_nan=False))
    assert bench.run_from_args(_bench_args("--from", str(path), "--markdown")) == 0
    assert capsys.readouterr().out.strip() == bench.format_markdown(quick).strip()


OUTCOMES = {"solved", "pruned", "bounded", "cut", "failed"}


def test_quick_runs_with_the_deadline_and_keeps_every_cycle(quick: dict) -> None:
    """Per-cycle records, the deadline's figures, the calibration; no overrun beyond the
    slack (what ``bench --quick`` exits 1 on: the budget is checked between solves and
    Ipopt stops at it, so only a solve in flight can overrun)."""
    deadline = quick["deadline"]
    assert deadline["deadline_ms"] == bench.DEADLINE_MS == quick["settings"]["deadline_ms"]
    assert deadline["overruns"] == 0, deadline
    calibration = quick["calibration"]
    assert len(calibration["runs_ms"]) == bench.CALIBRATION_RUNS
    assert calibration["ms"] == pytest.approx(sorted(calibration["runs_ms"])[2])
    for row in quick["results"]:
        cycles = row["default_cycles"]
        assert len(cycles) == row["default"]["cycles"]
        assert row["deadline"]["cut_cycles"] == sum(c["deadline_cut"] for c in cycles)
        for cycle in cycles:
            assert cycle["answer"] in {"match", "mismatch", "-"}
            assert not cycle["overrun"]
            assert {c["outcome"] for c in cycle["combinations"]} <= OUTCOMES
            assert cycle["deadline_cut"] == any(
                c["outcome"] == "cut" for c in cycle["combinations"]
            )
        assert (
            sum(c["answer"] in ("match", "mismatch") for c in cycles)
            == (row["default"]["checked_cycles"])
        )


def test_deadline_figures_by_hand() -> None:
    """The cost lost to the deadline: cut cycles only, against the exhaustive search's
    cost of the same cycle, over the exhaustive total of every cycle; overruns past the
    slack."""
    slack = bench.DEADLINE_SLACK_MS
    records = [
        {"case": "a", "index": 0, "ms": 20.0, "cost": 10.0, "deadline_cut": False},
        {"case": "a", "index": 1, "ms": 100.0 + slack + 1.0, "cost": 12.0, "deadline_cut": True},
        {"case": "a", "index": 2, "ms": 99.0, "cost": float("inf"), "deadline_cut": True},
        {"case": "a", "index": 3, "ms": 5.0, "cost": 7.0, "deadline_cut": False},
        # cut but cheaper than the exhaustive search: a gain, which pays for no loss
        {"case": "a", "index": 4, "ms": 100.0, "cost": 5.0, "deadline_cut": True},
    ]
    exhaustive = {
        ("a", 0): {"cost": 9.0},  # not cut: a different cost is not the deadline's
        ("a", 1): {"cost": 11.0},
        ("a", 2): {"cost": 4.0},  # cut into a fallback
        ("a", 3): {"cost": 6.0},
        ("a", 4): {"cost": 6.5},
    }
    stats = bench._deadline_stats(records, exhaustive, 100.0)
    assert stats["overruns"] == 1 and [r["overrun"] for r in records] == [0, 1, 0, 0, 0]
    assert stats["cut_cycles"] == stats["cut_cycles_compared"] == 3
    assert stats["cut_fallbacks"] == 1
    assert stats["cost_lost"] == pytest.approx(12.0 - 11.0)
    assert stats["cost_gained"] == pytest.approx(6.5 - 5.0)
    assert stats["cost_exhaustive_total"] == pytest.approx(9.0 + 11.0 + 4.0 + 6.0 + 6.5)
    assert stats["cost_lost_rel"] == pytest.approx(1.0 / 36.5)
    assert stats["cost_lost_max_rel"] == pytest.approx(1.0 / 11.0)


def test_a_multi_hv_case_end_to_end_against_its_exhaustive_replay() -> None:
    """The joint route's pieces on the first cycles of the recorded crossing episode: the
    exhaustive replay in a worker's function, a second exhaustive replay in this process
    (the search is deterministic without a deadline: every answer matches — what the
    comparison rests on), the replay at the deadline, the rows and a table line (the full
    run replays every cycle)."""
    case = next(c for c in load_cases(joint=True) if c.scenario == "intersection_two_way")
    cycles = 3
    exhaustive = bench.exhaustive_case((case.name, "branch", cycles))["cycles"]
    assert [c["index"] for c in exhaustive] == list(range(cycles))
    again = bench.time_default(case, "branch", limit=cycles, deadline_ms=math.inf)
    same = bench.joint_row(again, exhaustive, 2, None)
    assert same["checked_cycles"] == same["same_first_input"] == cycles
    assert same["answer_mismatches"] == 0 and same["cut_cycles"] == 0
    timed = bench.time_default(case, "branch", limit=cycles, deadline_ms=bench.DEADLINE_MS)
    row = bench.joint_row(timed, exhaustive, 2, bench.DEADLINE_MS)
    assert row["checked_cycles"] == cycles and row["n_humans"] == 2
    assert row["overruns"] == 0
    assert bench._joint_lines({"joint": [row]})[-1].startswith(f"| {case.name} | branch | 2 |")


def test_a_saved_multi_hv_only_document_prints_as_markdown(capsys) -> None:
    """A run of only the multi-HV cases has no closed loop (its peak memory of a
    closed-loop worker is none): ``--from ... --markdown`` prints it, with its rows."""
    root = Path(__file__).resolve().parents[1]
    path = root / "docs" / "benchmark" / "joint-3376367.json"
    assert bench.load_document(path)["peak_memory_mb"]["worker"] is None
    assert bench.run_from_args(_bench_args("--from", str(path), "--markdown")) == 0
    out = capsys.readouterr().out
    assert "closed-loop worker - MB" in out
    assert "| merge_stream_keep-keep-fast | branch | 3 | 10.7 |" in out
