"""Plans recorded by ``run --out``, drawn on the roads and as movies.

Path lengths map onto the network (the merge point is the shared lane's first point
from both routes); the plans file reads back what the loop planned; ``animate`` writes
one differing frame per cycle for a run directory and for a study's episode; an MP4
without ffmpeg is refused with what to install.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from sumo_branch import animation
from sumo_branch.animation import AnimationError, animate, writer_for
from sumo_branch.cli import main
from sumo_branch.cosim import run_episode
from sumo_branch.plan_record import plans_header, read_plans, write_plans
from sumo_branch.planners.base import BranchPlan, HumanBranchPlan, Plan, Trajectory
from sumo_branch.recorded import RecordingError, load_run_dir
from sumo_branch.scenario import load_scenario
from sumo_branch.sumo.drawing import Scene, tree_drawing
from sumo_branch.sumo.geometry import find_merge, read_net, route_xy


def test_path_lengths_map_onto_the_lanes() -> None:
    scenario = load_scenario("merge")
    net_file, ego, human = (
        scenario.network_file,
        scenario.settings.ego.route,
        scenario.settings.human.route,  # type: ignore[union-attr]
    )
    merge = find_merge(net_file, ego, human)
    first = read_net(net_file).getLane(merge.lane_id).getShape()[0]
    for route, s in ((ego, merge.ego_m), (human, merge.human_m)):
        assert route_xy(net_file, route, [s])[0] == pytest.approx(first, abs=1e-6)
    # 10 m further along the straight shared lane; a sideways offset keeps its distance.
    ahead = route_xy(net_file, ego, [merge.ego_m + 10.0])[0]
    assert np.hypot(*(ahead - np.asarray(first))) == pytest.approx(10.0, abs=1e-6)
    shifted = route_xy(net_file, ego, [merge.ego_m + 10.0], offset_m=1.5)[0]
    assert np.hypot(*(shifted - ahead)) == pytest.approx(1.5, abs=1e-6)
    # Clipped to the route's ends.
    ends = route_xy(net_file, ego, [-50.0, 1e6])
    assert ends[0] == pytest.approx(route_xy(net_file, ego, [0.0])[0])


@pytest.fixture(scope="module")
def merge_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    """A 2 s Branch MPC merge recorded with ``--out`` (10 planning cycles)."""
    out = tmp_path_factory.mktemp("run")
    scenario = load_scenario("merge", **{"planner.name": "branch"})
    result = run_episode(scenario, out_dir=out, stop_at_s=2.0)
    return out, result.plans


@pytest.mark.sumo
def test_run_out_records_every_cycles_plan(merge_run: tuple[Path, list]) -> None:
    out, plans = merge_run
    episode = load_run_dir(out)
    assert episode.name == "merge_branch_seed0"
    assert episode.header["ego_route"] == ["av_in", "out"] and episode.header["kind"] == (
        "driver_type"
    )
    assert [t for t, _ in episode.plans] == pytest.approx([t for t, _ in plans])
    for (_, read), (_, planned) in zip(episode.plans, plans, strict=True):
        assert read.u0_mps2 == planned.u0_mps2 and "combinations" not in read.info
        assert [b.policy for b in read.branches] == ["fast", "keep", "slow"]
        for a, b in zip(read.branches, planned.branches, strict=True):
            assert (a.probability, a.order) == (b.probability, b.order)
            np.testing.assert_array_equal(a.av.xi_m, b.av.xi_m)
            np.testing.assert_array_equal(a.hv.v_mps, b.hv.v_mps)  # type: ignore[union-attr]
    summary = json.loads((out / "merge_branch_seed0_summary.json").read_text())
    assert summary["outputs"]["plans"].endswith("merge_branch_seed0_plans.jsonl")
    # Drawn on the roads: one AV and one HV line per branch, wider when more probable.
    drawing = tree_drawing(Scene.from_header(episode.header), *episode.plans[0])
    widths = {line.policy: line.width_m for line in drawing.lines if line.vehicle == "av"}
    assert len(drawing.lines) == 6 and widths["keep"] > widths["fast"]


@pytest.mark.sumo
def test_animation_has_one_differing_frame_per_cycle(
    merge_run: tuple[Path, list], tmp_path: Path
) -> None:
    from PIL import Image, ImageChops

    out, plans = merge_run
    gif = tmp_path / "merge.gif"
    assert animate(load_run_dir(out), gif, fps=5.0, size_px=(480, 240)) == len(plans) == 10
    with Image.open(gif) as image:
        assert image.n_frames == 10 and image.size == (480, 240)
        frames = []
        for index in range(image.n_frames):
            image.seek(index)
            frames.append(image.convert("RGB"))
    for before, after in itertools.pairwise(frames):
        assert ImageChops.difference(before, after).getbbox() is not None
    # The command: every other cycle.
    assert main(["animate", str(out), "--out", str(tmp_path / "b.gif"), "--every", "2"]) == 0
    with Image.open(tmp_path / "b.gif") as image:
        assert image.n_frames == 5


@pytest.mark.sumo
def test_animate_a_study_episode(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    study = tmp_path / "tiny.toml"
    study.write_text(
        'name = "tiny"\nscenarios = ["traffic_light"]\nseeds = 1\n'
        'overrides = { duration_s = 2.0 }\nplanners = ["idm"]\n'
    )
    out = tmp_path / "study"
    assert main(["study", str(study), "--workers", "1", "--out", str(out), "--quiet"]) == 0
    (episode_id,) = [p.stem for p in (out / "episodes").glob("*.json")]
    capsys.readouterr()
    assert main(["animate", str(out), "--out", str(tmp_path / "s.gif")]) == 2
    assert "--episode" in capsys.readouterr().err
    gif = tmp_path / "s.gif"
    assert main(["animate", str(out), "--episode", episode_id, "--out", str(gif)]) == 0
    assert "10 frames" in capsys.readouterr().out and gif.is_file()


def test_mp4_without_ffmpeg_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib import animation as mpl_animation

    monkeypatch.setattr(animation.shutil, "which", lambda name: None)
    monkeypatch.setattr(mpl_animation.writers, "is_available", lambda name: False)
    with pytest.raises(AnimationError, match="install it"):
        writer_for(Path("episode.mp4"), 5.0)
    with pytest.raises(AnimationError, match=r"\.gif or an \.mp4"):
        writer_for(Path("episode.avi"), 5.0)


def test_run_dir_without_plans_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="run SCENARIO --out"):
        load_run_dir(tmp_path)


def _two_hv_plan(
    ids: tuple[str, str], xi_south: float, xi_north: float, north_present: bool = True
) -> Plan:
    """A hand-made plan over intersection_two_way's two HVs: two joint branches, the HV
    from the south stops in one (P 0.3) and crosses in the other, the one from the north
    crosses in both; a third HV id is off the network."""
    t = np.linspace(0.0, 4.0, 21)

    def path(xi0: float, v: float) -> Trajectory:
        return Trajectory(t, xi0 + v * t, np.full(t.size, v), np.zeros(t.size - 1))

    branches = []
    for policy, probability in (("stop", 0.3), ("cross", 0.7)):
        humans = (
            HumanBranchPlan(ids[0], policy, "ahead", path(xi_south, 8.0)),
            HumanBranchPlan(ids[1], "cross", "behind", path(xi_north, 10.0), north_present),
            HumanBranchPlan("gone", "cross", "ahead", path(0.0, 1.0), present=False),
        )
        branches.append(
            BranchPlan(
                f"{policy}/cross",
                probability,
                "ahead,behind",
                path(-60.0, 9.0),
                humans[0].trajectory,
                humans,
            )
        )
    return Plan(0.5, branches=tuple(branches))


def test_every_hv_of_a_joint_plan_is_drawn_on_its_own_road(tmp_path: Path) -> None:
    from sumolib.geomhelper import positionAtShapeOffset

    scenario = load_scenario("intersection_two_way")
    header = plans_header(scenario, "branch", 0)
    roads = {h["id"]: h for h in header["humans"]}
    south, north = ids = tuple(h.vehicle_id for h in scenario.humans)  # the file's order
    assert list(roads) == list(ids) and len(ids) == 2
    plan = _two_hv_plan(ids, -50.0, -70.0)
    # The plans file keeps each HV's path and the roads.
    path = write_plans(tmp_path / "plans.jsonl", header, [(1.0, plan)])
    read_header, [(_, read)] = read_plans(path)
    assert [h.vehicle_id for h in read.branches[1].humans] == [south, north, "gone"]
    assert read.branches[0].humans[2].present is False
    np.testing.assert_array_equal(
        read.branches[0].humans[1].trajectory.xi_m, plan.branches[0].humans[1].trajectory.xi_m
    )
    drawing = tree_drawing(Scene.from_header(read_header), 1.0, read)
    hv_lines = [line for line in drawing.lines if line.vehicle == "hv"]
    # 2 branches x the 2 HVs on the network; the absent one not drawn
    assert sorted(line.key for line in hv_lines) == ["hv.0.0", "hv.0.1", "hv.1.0", "hv.1.1"]
    net = read_net(scenario.network_file)
    for line in hv_lines:
        vehicle = ids[int(line.key[-1])]
        xi0 = -50.0 if vehicle == south else -70.0
        # its first point: where SUMO puts a vehicle at that lane position (sumolib's own
        # shape offset on its first edge's lane), up to the branch's sideways shift
        lane = net.getEdge(roads[vehicle]["route"][0]).getLane(0)
        expected = positionAtShapeOffset(lane.getShape(), roads[vehicle]["s_conflict_m"] + xi0)
        assert np.hypot(*(line.xy[0] - np.asarray(expected))) < 1.5, line.key
    from_south = next(line for line in hv_lines if line.key == "hv.0.0").xy
    from_north = next(line for line in hv_lines if line.key == "hv.0.1").xy
    assert from_south[-1, 1] > from_south[0, 1] and from_north[-1, 1] < from_north[0, 1]
    labels = {mark.text for mark in drawing.marks if mark.key.startswith("belief")}
    assert labels == {f"{south}: stop 0.30 cross 0.70", f"{north}: cross (known)"}
    # An HV the plan holds as not on the network (an empty place) is not drawn.
    alone = tree_drawing(Scene.from_header(header), 1.0, _two_hv_plan(ids, -50.0, -70.0, False))
    assert sorted(line.key for line in alone.lines if line.vehicle == "hv") == ["hv.0.0", "hv.1.0"]
