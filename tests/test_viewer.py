"""sumo-gui shows the tree: a short episode under Xvfb, sumo-gui's own screenshot holds
every branch's colour; the previous cycle's drawings are gone; the pace and the options.

The sumo-gui test needs an X server: it starts Xvfb (Debian package ``xvfb``, which
``.ci/run`` installs) on a free display and skips, saying so, where there is none.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sumo_branch.cli import main
from sumo_branch.cosim import run_episode
from sumo_branch.palette import BRANCH_RGB
from sumo_branch.plan_record import plans_header
from sumo_branch.planners.base import Observation, Plan
from sumo_branch.scenario import load_scenario
from sumo_branch.sumo.drawing import Scene, tree_drawing
from sumo_branch.sumo.session import SumoRun, SumoSession, sumo_command
from sumo_branch.sumo.viewer import ID_PREFIX, GuiViewer

pytestmark = pytest.mark.sumo


@pytest.fixture
def xvfb_display(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A private Xvfb server; ``DISPLAY`` points at it for SUMO's child processes."""
    binary = shutil.which("Xvfb")
    if binary is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb; .ci/run installs it)")
    read, write = os.pipe()
    server = subprocess.Popen(
        [binary, "-displayfd", str(write), "-screen", "0", "1400x900x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    try:
        with os.fdopen(read) as stream:
            number = stream.readline().strip()
        if not number:
            pytest.skip("Xvfb did not start (no display number reported)")
        monkeypatch.setenv("DISPLAY", f":{number}")
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(timeout=10)


def _pixels_near(image: np.ndarray, rgb: tuple[int, int, int], tolerance: int = 3) -> int:
    return int(np.all(np.abs(image[:, :, :3].astype(int) - rgb) <= tolerance, axis=2).sum())


def test_sumo_gui_draws_every_branch_and_only_the_current_cycle(
    xvfb_display: str, tmp_path: Path
) -> None:
    from PIL import Image

    scenario = load_scenario("merge", **{"planner.name": "branch"})
    viewer = GuiViewer(Scene.from_header(plans_header(scenario, "branch", 0)), delay_ms=0)
    shot = tmp_path / "merge.png"
    seen: dict[float, tuple[set[str], set[str], set[str]]] = {}

    def on_plan(observation: Observation, plan: Plan) -> None:
        t = round(observation.t_s, 1)
        if t == 2.0:
            viewer.screenshot(shot, 1200, 700)
        if t in (2.0, 2.4):
            api = viewer.api
            drawn = {
                i
                for i in api.polygon.getIDList()
                if i.startswith(ID_PREFIX) and api.polygon.getType(i) != "dot"
            }
            marks = {i for i in api.poi.getIDList() if i.startswith(ID_PREFIX)}
            drawing = tree_drawing(viewer.scene, observation.t_s, plan)
            expected = {ID_PREFIX + line.key for line in drawing.lines}
            seen[t] = (drawn, marks, expected)
            labels = {api.poi.getType(i) for i in marks}
            assert any(label.startswith("HV belief:") for label in labels)
            assert {f"{b.policy} P={b.probability:.2f}" for b in plan.branches} <= {
                label.split(",")[0] for label in labels
            }

    started = time.perf_counter()
    result = run_episode(scenario, gui=True, viewer=viewer, on_plan=on_plan, stop_at_s=2.6)
    wall = time.perf_counter() - started
    assert result.summary["planning_cycles"] == 13 and viewer.cycles_drawn == 13
    # Each cycle shows its own plan and nothing of the previous one.
    for drawn, marks, expected in seen.values():
        assert drawn == expected and len(drawn) == 6  # 3 branches x (AV, HV)
        assert len(marks) == len(viewer._pois)
    image = np.asarray(Image.open(shot).convert("RGB"))
    assert image.shape[:2] == (700, 1200)
    for policy in ("fast", "keep", "slow"):
        count = _pixels_near(image, BRANCH_RGB[policy])
        assert count > 200, f"branch {policy}: {count} pixels of its colour in the screenshot"
    assert wall < 60.0


def test_step_delay_paces_the_simulation() -> None:
    scenario = load_scenario("traffic_light")
    run = SumoRun(scenario.network_file, (), 0.1, 0, 10.0)
    with SumoSession(run) as sim:
        sim.set_step_delay(40.0)
        started = time.perf_counter()
        for _ in range(6):
            sim.step()
        elapsed = time.perf_counter() - started
    assert elapsed >= 5 * 0.040 - 1e-3  # the first step does not wait


def test_gui_command_line_leaves_passed_through_options_alone() -> None:
    scenario = load_scenario("merge")
    viewer = GuiViewer(Scene.from_header(plans_header(scenario, "branch", 0)), keep_open=True)
    ours = viewer.sumo_args(())
    assert "--gui-settings-file" in ours and ours[-2:] == ("--quit-on-end", "false")
    theirs = ("--gui-settings-file", "mine.xml", "--window-size", "800,600")
    assert viewer.sumo_args(theirs) == ("--quit-on-end", "false")
    run = SumoRun(scenario.network_file, (), 0.1, 0, 1.0, gui=True, extra_args=ours)
    command = sumo_command(run)
    assert command.count("--quit-on-end") == 1 and command.count("--start") == 1
    viewer.finish()  # removes the view settings file
    assert not Path(ours[ours.index("--gui-settings-file") + 1]).exists()


def test_gui_options_need_gui(capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "merge", "--gui-delay", "10"]) == 2
    assert "need --gui" in capsys.readouterr().err
