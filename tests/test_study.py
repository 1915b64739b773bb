"""Studies end to end on the IDM planner: same rows whatever the workers or the backend,
resume after an interruption, failed episodes recorded, tables round-trip through CSV
and Parquet, report and figures."""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import pandas as pd
import pytest

from sumo_branch.cli import main
from sumo_branch.planners import Observation, Plan, planner_names, register_planner
from sumo_branch.scenario import load_scenario
from sumo_branch.study import (
    WALL_CLOCK_COLUMNS,
    StudyResults,
    load_study,
    load_study_file,
    read_table,
    run_study,
)
from sumo_branch.study.backends import BackendError
from sumo_branch.study.figures import cost_per_variant, cycle_figures
from sumo_branch.study.plan import plan_study
from sumo_branch.study.report import format_report, traffic_effect, with_traffic_measures
from sumo_branch.study.runner import status_of

pytestmark = pytest.mark.sumo

TINY = """
name = "tiny"
scenarios = ["merge"]
seed = 7
seeds = 2
overrides = { duration_s = 3.0 }
planners = ["idm"]
[grid]
"human.s_br_m" = [249.6, 259.6]
[initial]
"ego.depart_speed_mps" = [11.0, 13.0]
"human.depart_speed_mps" = [11.0, 13.0]
"""


# -- test-only planners, registered in the workers through the study's `plugins` ------
class _Raises:
    name = "study_test_raises"

    def __init__(self, scenario: object) -> None:
        pass

    def plan(self, observation: Observation) -> Plan:
        raise RuntimeError("planner exploded on purpose")


class _KillsItsWorker:
    name = "study_test_kills_worker"

    def __init__(self, scenario: object) -> None:
        pass

    def plan(self, observation: Observation) -> Plan:
        os._exit(3)  # a worker process that dies, as with a crashed SUMO


def register_test_planners() -> None:
    """Study plugin: planners that fail (only the workers ever run them)."""
    for factory in (_Raises, _KillsItsWorker):
        if factory.name not in planner_names():
            register_planner(factory.name, "test only")(factory)


PLUGIN = f"{__name__}:register_test_planners"


# -- helpers ------------------------------------------------------------------------
def write_study(tmp_path: Path, text: str = TINY) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(text, encoding="utf-8")
    return path


def comparable(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=[c for c in WALL_CLOCK_COLUMNS if c in table]).reset_index(drop=True)


def assert_same_rows(a: StudyResults, b: StudyResults) -> None:
    pd.testing.assert_frame_equal(comparable(a.episodes), comparable(b.episodes))
    pd.testing.assert_frame_equal(a.trips, b.trips)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> StudyResults:
    """The tiny study run in one worker process."""
    tmp_path = tmp_path_factory.mktemp("reference")
    outcome = run_study(
        load_study_file(write_study(tmp_path)), tmp_path / "out", workers=1, progress=False
    )
    assert (outcome.ran, outcome.ok, outcome.failed) == (4, 4, 0)
    return load_study(tmp_path / "out")


# -- tests --------------------------------------------------------------------------
def test_rows_carry_grid_point_switches_seed_and_initial_state(reference: StudyResults) -> None:
    episodes = reference.episodes
    assert len(episodes) == 4 and list(episodes["status"]) == ["ok"] * 4
    assert list(episodes["human.s_br_m"]) == [249.6, 249.6, 259.6, 259.6]
    assert list(episodes["seed"]) == [0, 1, 0, 1]
    assert set(episodes["variant"]) == {"idm"} and not episodes["interaction"].isna().any()
    for column in ("ego.depart_speed_mps", "human.depart_speed_mps"):
        assert episodes[column].between(11.0, 13.0).all()  # TINY's [initial] range [m/s]
    # not drawn by TINY: the merge scenario's own departure (214 m)
    merge = load_scenario("merge").settings
    assert (episodes["ego.depart_pos_m"] == merge.ego.depart_pos_m).all()
    for column in ("closed_loop_cost", "solve_ms_median", "solve_ms_p95", "planning_cycles"):
        assert episodes[column].notna().all(), column
    assert (episodes["planning_cycles"] == 15).all()  # 3 s at a 0.2 s period
    # SUMO's tripinfo per vehicle and episode, the XML kept with the per-run prefix.
    trips = reference.trips
    assert set(trips["id"]) == {"ego", "human"} and len(trips) == 2 * len(episodes)
    for column in ("duration", "routeLength", "timeLoss", "waitingTime", "departDelay"):
        assert trips[column].notna().all(), column
    # complete trips: SUMO's drivers finish them after the 3 s window, each with its role
    assert (trips["arrival"] > 3.0).all() and not trips["unfinished"].any()
    assert dict(zip(trips["id"], trips["role"], strict=True)) == {
        "ego": "av",
        "human": "deciding_hv",
    }
    assert "trips: 8, 0 unfinished (av 0/4, deciding_hv 0/4 unfinished)" in format_report(reference)
    for episode_id in episodes["episode_id"]:
        assert (reference.directory / "sumo" / f"{episode_id}_tripinfo.xml").is_file()
        record = json.loads((reference.directory / "episodes" / f"{episode_id}.json").read_text())
        assert record["status"] == "ok" and record["spec"]["episode_id"] == episode_id


def test_two_workers_and_resume_give_the_same_rows(tmp_path: Path, reference: StudyResults) -> None:
    study = load_study_file(write_study(tmp_path))
    out = tmp_path / "out"
    first = run_study(study, out, workers=2, max_episodes=1, progress=False)
    assert (first.ran, first.remaining) == (1, 3)
    assert len(load_study(out).episodes) == 1 and len(load_study(out).missing) == 3
    second = run_study(study, out, workers=2, progress=False)
    assert (second.already_done, second.ran, second.remaining) == (1, 3, 0)
    assert_same_rows(load_study(out), reference)
    # Lose two episodes (as a killed study would): only those two run again.
    done = sorted((out / "episodes").glob("*.json"))
    kept = {p.name: p.stat().st_mtime_ns for p in done[2:]}
    for path in done[:2]:
        path.unlink()
    third = run_study(study, out, workers=2, progress=False)
    assert (third.already_done, third.ran, third.ok) == (2, 2, 2)
    assert {p.name: p.stat().st_mtime_ns for p in done[2:]} == kept
    assert_same_rows(load_study(out), reference)
    assert run_study(study, out, workers=2, progress=False).ran == 0


def test_changed_settings_are_run_again(tmp_path: Path, reference: StudyResults) -> None:
    out = tmp_path / "out"
    run_study(load_study_file(write_study(tmp_path)), out, workers=1, progress=False)
    text = TINY.replace('[11.0, 13.0]\n"human', '[11.0, 12.0]\n"human')
    changed = load_study_file(write_study(tmp_path, text))
    outcome = run_study(changed, out, workers=1, progress=False, max_episodes=1)
    assert outcome.ran == 1
    assert len(load_study(out).episodes) == 1  # the three of the old settings are left out
    assert run_study(changed, out, workers=1, progress=False).ran == 3


def test_a_moved_checkout_keeps_its_finished_episodes(tmp_path: Path) -> None:
    """Records name the scenario file by its absolute path; a study run again from a
    moved checkout (another path, the same file name) finds them done, another scenario
    file does not."""
    study = load_study_file(write_study(tmp_path))
    out = tmp_path / "out"
    run_study(study, out, workers=1, progress=False, max_episodes=2)
    specs = plan_study(study)
    for path in (out / "episodes").glob("*.json"):
        record = json.loads(path.read_text())
        record["spec"]["scenario_file"] = "/elsewhere/sumo_branch/scenarios/merge.toml"
        path.write_text(json.dumps(record))
    assert sorted(status_of(specs, out).values()) == ["done", "done", "missing", "missing"]
    assert len(load_study(out).episodes) == 2  # the tables read them too
    assert run_study(study, out, workers=1, progress=False, max_episodes=0).already_done == 2
    for path in (out / "episodes").glob("*.json"):
        record = json.loads(path.read_text())
        record["spec"]["scenario_file"] = "/elsewhere/sumo_branch/scenarios/merge_stream.toml"
        path.write_text(json.dumps(record))
    assert sorted(status_of(specs, out).values()) == ["changed", "changed", "missing", "missing"]


def test_failed_episodes_are_recorded_and_retried(tmp_path: Path) -> None:
    text = (
        TINY.replace("[249.6, 259.6]", "[259.6, 400.0]")  # 400 m: past the merge point
        .replace('planners = ["idm"]', 'planners = ["idm", "study_test_raises"]')
        .replace("seeds = 2", f'seeds = 2\nplugins = ["{PLUGIN}"]')
    )
    study = load_study_file(write_study(tmp_path, text))
    out = tmp_path / "out"
    outcome = run_study(study, out, workers=2, progress=False)
    # 2 planners x 2 grid points x 2 seeds; only idm at 259.6 m can run
    assert (outcome.ran, outcome.ok, outcome.failed) == (8, 2, 6)
    episodes = load_study(out).episodes
    failed = episodes[episodes["status"] == "failed"]
    assert len(failed) == 6 and failed["closed_loop_cost"].isna().all()
    invalid = failed[failed["human.s_br_m"] == 400.0]["error"]
    assert len(invalid) == 4
    assert invalid.str.contains("ScenarioError: .*human.s_br_m: 400 m must lie", regex=True).all()
    valid = failed["human.s_br_m"] == 259.6  # the grid point before the merge point
    raised = failed[(failed["planner"] == "study_test_raises") & valid]
    assert raised["error"].str.contains("RuntimeError: planner exploded on purpose").all()
    assert episodes[episodes["status"] == "ok"]["planner"].eq("idm").all()
    # A rerun retries exactly the failed ones.
    again = run_study(study, out, workers=2, progress=False)
    assert (again.already_done, again.ran, again.failed) == (2, 6, 6)


def test_a_dead_worker_is_recorded_and_spares_the_others(tmp_path: Path) -> None:
    text = TINY.replace(
        'planners = ["idm"]', 'planners = ["idm", "study_test_kills_worker"]'
    ).replace("seeds = 2", f'seeds = 2\nplugins = ["{PLUGIN}"]')
    out = tmp_path / "out"
    outcome = run_study(
        load_study_file(write_study(tmp_path, text)), out, workers=2, progress=False
    )
    assert (outcome.ran, outcome.ok, outcome.failed) == (8, 4, 4)
    episodes = load_study(out).episodes
    dead = episodes[episodes["planner"] == "study_test_kills_worker"]
    assert (dead["status"] == "failed").all()
    assert dead["error"].str.contains("worker process died").all()
    assert (episodes[episodes["planner"] == "idm"]["status"] == "ok").all()


def test_export_round_trips(tmp_path: Path, reference: StudyResults) -> None:
    written = reference.export(tmp_path / "tables")
    assert sorted(p.name for p in written) == [
        "episodes.csv", "episodes.parquet", "trips.csv", "trips.parquet",
    ]  # fmt: skip
    for name in ("episodes", "trips"):
        table = getattr(reference, name)
        for suffix in (".csv", ".parquet"):
            pd.testing.assert_frame_equal(
                read_table(tmp_path / "tables" / f"{name}{suffix}"), table
            )
            # ... and the study directory holds the same tables.
            pd.testing.assert_frame_equal(
                read_table(reference.directory / f"{name}{suffix}"), table
            )


def test_ray_backend_gives_the_same_rows(tmp_path: Path, reference: StudyResults) -> None:
    ray = pytest.importorskip(
        "ray", reason="the ray extra is not installed: pip install 'sumo_branch[ray]'"
    )
    study = load_study_file(write_study(tmp_path))
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        outcome = run_study(study, tmp_path / "out", backend="ray", workers=2, progress=False)
    finally:
        ray.shutdown()
    assert (outcome.ran, outcome.ok) == (4, 4)
    assert_same_rows(load_study(tmp_path / "out"), reference)


def test_cli_study_report_and_figures(
    tmp_path: Path, reference: StudyResults, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("matplotlib")
    path = write_study(tmp_path)
    out = tmp_path / "out"
    args = ["study", str(path), "--out", str(out), "--workers", "2", "--max-episodes", "3"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "4 episodes planned, 0 already done, 3 run now: 3 ok, 0 failed" in captured.out
    assert "episodes/min" in captured.out and "run the same command again" in captured.out
    assert main([*args[:-2], "--quiet"]) == 0
    assert "4 episodes planned, 3 already done, 1 run now" in capsys.readouterr().out
    assert_same_rows(load_study(out), reference)

    assert main(["report", str(out), "--csv", str(tmp_path / "report.csv")]) == 0
    report = capsys.readouterr().out
    assert "study tiny: 4 episodes (0 failed)" in report
    lines = [line for line in report.splitlines() if line.startswith("merge ")]
    assert len(lines) == 2 and all("±" in line for line in lines)  # one per grid point
    aggregate = pd.read_csv(tmp_path / "report.csv")
    assert list(aggregate["episodes"]) == [2, 2]  # TINY's 2 seeds per grid point

    figures = tmp_path / "figures"
    assert main(["figures", str(out), "--out", str(figures)]) == 0
    names = sorted(p.name for p in figures.iterdir())
    assert names == ["tiny_cost_vs_s_br_m.pdf", "tiny_cost_vs_s_br_m.png"]
    # The other studies' figure: cost per planner variant (and grid point).
    names += [p.name for p in cost_per_variant(reference, figures / "boxes.png")]
    assert sorted(p.name for p in figures.iterdir()) == sorted(names)
    # more than blank axes: 14.6 / 5.0 kB (PNG / PDF), measured 31-38 / 14-17 kB for these
    blank = _blank_axes_sizes(tmp_path / "blank")
    assert all((figures / n).stat().st_size > blank[Path(n).suffix] for n in names)


def _blank_axes_sizes(directory: Path) -> dict[str, int]:
    """File sizes [B] per suffix of one empty axes at matplotlib's default size (6.4 x 4.8
    in, larger than the tiny study's 6.4 x 4.2 and 6.4 x 4.4 in), saved as the figures are."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sumo_branch.figures import save_figure

    fig, _ = plt.subplots()
    return {p.suffix: p.stat().st_size for p in save_figure(fig, directory / "blank.png")}


def test_another_study_in_the_same_directory_is_refused(
    tmp_path: Path, reference: StudyResults, capsys: pytest.CaptureFixture[str]
) -> None:
    other = write_study(tmp_path, TINY.replace('name = "tiny"', 'name = "other"'))
    assert main(["study", str(other), "--out", str(reference.directory)]) == 2
    assert "holds the results of study 'tiny'" in capsys.readouterr().err


def test_a_missing_ray_extra_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if not installed
    study = load_study_file(write_study(tmp_path))
    with pytest.raises(BackendError, match=r"pip install 'sumo_branch\[ray\]'"):
        run_study(study, tmp_path / "out", backend="ray", progress=False)
    assert not (tmp_path / "out").exists()


def test_single_cycle_figures_are_skipped_without_their_planners(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sumo_branch.planners as planners

    monkeypatch.setattr(planners, "planner_names", lambda: {"idm": "baseline"})
    notes: list[str] = []
    assert cycle_figures(tmp_path, note=notes.append) == []
    assert len(notes) == 4 and all("not registered" in n for n in notes)
    assert "planner(s) branch, contingency, robust" in notes[0]


def test_a_pool_that_breaks_between_two_submissions_spares_the_queue(monkeypatch) -> None:
    """A worker can die after one wait and before the next submission: ``submit`` then
    raises ``BrokenProcessPool`` itself. The spec it could not submit never ran (back
    to the queue), the ones in flight are the suspects, and the study goes on."""
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    from sumo_branch.study import backends

    class Pool:
        """Runs every spec at once in this process, until ``breaks_at`` submissions."""

        submissions = 0
        breaks_at = 2

        def __init__(self, *args: object, **kwargs: object) -> None:
            pass

        def submit(self, fn: object, spec: str) -> Future:
            Pool.submissions += 1
            if Pool.submissions == Pool.breaks_at:
                raise BrokenProcessPool("a worker died")
            future: Future = Future()
            future.set_result({"spec": spec})
            return future

        def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
            pass

    monkeypatch.setattr(backends, "ProcessPoolExecutor", Pool)
    monkeypatch.setattr(backends, "failed_record", lambda spec, why: {"failed": spec, "why": why})
    emitted: list[dict] = []
    backends.ProcessBackend(workers=1).run(["a", "b", "c"], emitted.append)
    # "a" ran; submitting "b" found the pool broken with nothing in flight, so "b" went
    # back to the queue and ran in the next pool, as did "c": nothing lost, no crash
    assert emitted == [{"spec": "a"}, {"spec": "b"}, {"spec": "c"}]


def test_traffic_effect_by_hand() -> None:
    """Two seeds, Branch and IDM: the HV's and the background's summed timeLoss per
    episode, Branch minus IDM on the same seed; an episode with an unfinished trip is
    left out of the pairs."""

    rows = [
        {"episode_id": f"{v}-{s}", "scenario": "m", "grid_index": 0, "variant": v,
         "planner": v, "seed": s, "status": "ok"}
        for v in ("branch", "idm") for s in (0, 1, 2)
    ]  # fmt: skip
    loss = {  # (variant, seed): (HV, background a, background b)
        ("branch", 0): (3.0, 1.0, 2.0), ("idm", 0): (5.0, 1.5, 2.5),
        ("branch", 1): (4.0, 0.0, 1.0), ("idm", 1): (4.5, 2.0, 2.0),
        ("branch", 2): (1.0, 0.0, 0.0), ("idm", 2): (9.0, 9.0, 9.0),
    }  # fmt: skip
    trips = []
    for (variant, seed), (hv, a, b) in loss.items():
        for vid, role, t in (
            ("ego", "av", 0.0),
            ("human", "deciding_hv", hv),
            ("bg.0", "background", a),
            ("bg.1", "background", b),
        ):
            arrival = -1.0 if (variant, seed, vid) == ("idm", 2, "bg.1") else 30.0
            trips.append({"episode_id": f"{variant}-{seed}", "id": vid, "role": role,
                          "timeLoss": t, "duration": 20.0 + t, "arrival": arrival})  # fmt: skip
    results = StudyResults(Path("x"), {"variants": ["branch", "idm"]}, pd.DataFrame(rows),
                           pd.DataFrame(trips), [])  # fmt: skip
    measured = with_traffic_measures(results).episodes.set_index("episode_id")
    assert measured.loc["branch-0", "background_time_loss_s"] == 3.0
    assert math.isnan(measured.loc["idm-2", "hv_time_loss_s"])  # its bg.1 never arrived
    table = traffic_effect(results).set_index("measure")
    hv = table.loc["hv_time_loss_s"]
    assert hv["variant"] == "branch" and hv["reference"] == "idm" and hv["pairs"] == 2
    assert hv["difference_mean"] == pytest.approx(((3 - 5) + (4 - 4.5)) / 2)
    bg = table.loc["background_time_loss_s"]
    assert bg["difference_mean"] == pytest.approx(((3 - 4) + (1 - 4)) / 2)
    assert table.loc["hv_duration_s", "difference_mean"] == pytest.approx(-1.25)
