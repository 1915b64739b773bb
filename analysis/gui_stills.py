"""Stills of the tree in sumo-gui (its own screenshots) and of the animation, for the README.

Usage (sumo-gui needs a display; on a machine without one, under Xvfb)::

    xvfb-run -a -s "-screen 0 1400x900x24" python analysis/gui_stills.py --out docs/figures/

Writes ``gui_<scenario>.png`` (sumo-gui at the cycle given below, Branch MPC, seed 0)
per shipped scenario and ``animate_merge.png`` (one frame of ``sumo-branch
animate``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from sumo_branch.animation import still
from sumo_branch.cosim import run_episode
from sumo_branch.plan_record import plans_header
from sumo_branch.planners.base import Observation, Plan
from sumo_branch.recorded import load_run_dir
from sumo_branch.scenario import load_scenario
from sumo_branch.sumo.drawing import Scene
from sumo_branch.sumo.viewer import GuiViewer

#: Scenario -> time of the cycle shown [s] (before each decision: the whole tree) and how
#: far the view reaches along each route before and after its conflict point [m].
STILLS = {
    "merge": (2.0, (130.0, 70.0)),
    "intersection": (1.0, (90.0, 30.0)),
    "traffic_light": (1.0, (130.0, 70.0)),
    "merge_standstill": (0.0, (90.0, 90.0)),
    "merge_traffic": (2.0, (130.0, 70.0)),
    "grid_crossing": (1.0, (180.0, 40.0)),
    "osm_crossing": (1.0, (130.0, 40.0)),
    "traffic_flows": (15.0, (70.0, 30.0)),
}


def gui_still(
    name: str, at_s: float, reach_m: tuple[float, float], path: Path, window: tuple[int, int]
) -> Path:
    """sumo-gui's screenshot (of its whole view) at the cycle ``at_s`` of a Branch MPC
    episode, in a window of ``window`` pixels."""
    scenario = load_scenario(name, **{"planner.name": "branch"})
    scene = Scene.from_header(plans_header(scenario, "branch", 0))
    viewer = GuiViewer(scene, delay_ms=0, window_size=window, view_box=scene.view_box(*reach_m))

    def on_plan(observation: Observation, plan: Plan) -> None:
        if abs(observation.t_s - at_s) < 1e-6:
            viewer.screenshot(path)

    run_episode(scenario, gui=True, viewer=viewer, on_plan=on_plan, stop_at_s=at_s + 0.3)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures"), help="figure folder")
    parser.add_argument("names", nargs="*", help="scenarios (default: every one above)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.names or list(STILLS):
        at_s, reach_m = STILLS[name]
        path = gui_still(name, at_s, reach_m, args.out / f"gui_{name}.png", (1100, 700))
        print(f"wrote {path}")
    if args.names:
        return
    with tempfile.TemporaryDirectory() as scratch:
        scenario = load_scenario("merge", **{"planner.name": "branch"})
        run_episode(scenario, out_dir=Path(scratch), stop_at_s=3.0)
        path = still(load_run_dir(Path(scratch)), args.out / "animate_merge.png", 2.0, (1200, 520))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
