"""sumo-gui shows the tree: each cycle's plan drawn with TraCI polygons and POIs.

:class:`GuiViewer` is the closed loop's viewer hook (``run_episode(viewer=...)``): it
adds its sumo-gui options to the command line, paces the steps (``--gui-delay``), zooms
onto the conflict, and each planning cycle removes the previous cycle's drawings and adds
the new ones (:func:`.drawing.tree_drawing`): every branch's predicted AV and HV paths
as polylines in the branch's colour, as wide as its probability, a dot (a small filled
polygon) per predicted second, labels (POIs) with each branch's probability and the AV's
order, the HV's mode belief and the cycle's time and input. Labels are POI types, shown
by the view scheme this module writes (``--gui-settings-file``) unless the pass-through
options name their own.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .drawing import Scene, TreeDrawing, tree_drawing

if TYPE_CHECKING:
    from ..planners.base import Observation, Plan
    from .session import SumoSession

#: The view sumo-gui opens.
VIEW_ID = "View #0"

#: Prefix of every polygon and POI id this module adds.
ID_PREFIX = "sumo_branch."

#: Drawing layers: above the roads, labels above the paths.
LINE_LAYER = 20
MARK_LAYER = 21

#: The view scheme: POI types (our labels) shown, at a constant size on screen.
GUI_SETTINGS = """<viewsettings>
    <scheme name="sumo_branch">
        <pois poiType_show="1" poiType_size="{size}" poiType_color="black"
              poiType_bgColor="255,255,255,190" poiType_constantSize="1"
              poiName_show="0" poiText_show="0"/>
    </scheme>
</viewsettings>
"""


def _circle(x_m: float, y_m: float, radius_m: float, n: int = 10) -> list[tuple[float, float]]:
    """A polygon approximating a circle [m]."""
    angles = [2.0 * math.pi * k / n for k in range(n)]
    return [(x_m + radius_m * math.cos(a), y_m + radius_m * math.sin(a)) for a in angles]


class GuiViewer:
    """Draws each cycle's plan in sumo-gui (TraCI) and paces the simulation.

    Args:
        scene: the roads (e.g. ``Scene.from_header(plans_header(scenario, ...))``).
        delay_ms: wall time per simulation step [ms] (``None``: the step length, i.e.
            real time; 0: as fast as possible).
        keep_open: leave sumo-gui open when the episode ends (the run ends when its
            window is closed).
        window_size: sumo-gui's window ``(width, height)`` [px].
        label_size: label text size [px].
        view_box: what the view shows at first, ``(x_min, y_min, x_max, y_max)`` [m]
            (``None``: :meth:`Scene.view_box`, the conflict and the roads to it).
    """

    def __init__(
        self,
        scene: Scene,
        *,
        delay_ms: float | None = None,
        keep_open: bool = False,
        window_size: tuple[int, int] = (1280, 800),
        label_size: float = 70.0,
        view_box: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.scene = scene
        self.delay_ms = delay_ms
        self.keep_open = keep_open
        self.window_size = window_size
        self.label_size = label_size
        self.view_box = view_box
        self._sim: SumoSession | None = None
        self._polygons: list[str] = []
        self._pois: list[str] = []
        self._settings_file: Path | None = None
        self.cycles_drawn = 0

    # -- the hook ---------------------------------------------------------------------
    def sumo_args(self, passthrough: Sequence[str]) -> tuple[str, ...]:
        """sumo-gui options of the viewer, leaving out what ``passthrough`` sets itself."""
        args: list[str] = []
        given = {arg.split("=", 1)[0] for arg in passthrough}  # "--opt value" or "--opt=value"
        if not {"--gui-settings-file", "-g"} & given:
            handle, name = tempfile.mkstemp(prefix="sumo_branch_view_", suffix=".xml")
            with os.fdopen(handle, "w") as stream:
                stream.write(GUI_SETTINGS.format(size=f"{self.label_size:g}"))
            self._settings_file = Path(name)
            args += ["--gui-settings-file", name]
        if "--window-size" not in given:
            args += ["--window-size", f"{self.window_size[0]},{self.window_size[1]}"]
        if self.keep_open and "--quit-on-end" not in given:
            args += ["--quit-on-end", "false"]
        return tuple(args)

    def attach(self, sim: SumoSession) -> None:
        """The session has started: pace it and zoom onto the conflict."""
        self._sim = sim
        step_ms = 1e3 * float(sim.run.step_s)
        sim.set_step_delay(step_ms if self.delay_ms is None else self.delay_ms)
        with contextlib.suppress(Exception):  # a view that cannot zoom still draws
            box = self.scene.view_box() if self.view_box is None else self.view_box
            sim.api.gui.setBoundary(VIEW_ID, *box)

    def show(self, observation: Observation, plan: Plan) -> None:
        """Replace the previous cycle's drawings with this cycle's plan."""
        self.draw(tree_drawing(self.scene, observation.t_s, plan))

    def finish(self) -> None:
        """The episode is over (sumo-gui closes, or stays open with ``keep_open``)."""
        if self._settings_file is not None:
            with contextlib.suppress(OSError):
                self._settings_file.unlink()
            self._settings_file = None
        if self.keep_open:
            print("sumo-branch: sumo-gui stays open; close its window to end", file=sys.stderr)

    # -- drawing ----------------------------------------------------------------------
    @property
    def api(self) -> Any:
        """The TraCI module of the session."""
        if self._sim is None:
            raise RuntimeError("the viewer is not attached to a session")
        return self._sim.api

    def clear(self) -> None:
        """Remove every polygon and POI the viewer added."""
        api = self.api
        for polygon_id in self._polygons:
            api.polygon.remove(polygon_id)
        for poi_id in self._pois:
            api.poi.remove(poi_id)
        self._polygons, self._pois = [], []

    def draw(self, drawing: TreeDrawing) -> None:
        """Draw one plan's shapes (after removing the previous ones)."""
        self.clear()
        api = self.api
        for line in drawing.lines:
            polygon_id = ID_PREFIX + line.key
            shape = [(float(x), float(y)) for x, y in line.xy]
            api.polygon.add(
                polygon_id,
                shape,
                (*line.rgb, 255),
                fill=False,
                polygonType=f"{line.vehicle} {line.policy}",
                layer=LINE_LAYER,
                lineWidth=line.width_m,
            )
            self._polygons.append(polygon_id)
        for mark in drawing.marks:
            poi_id = ID_PREFIX + mark.key
            if not mark.text:  # a dot: a filled polygon (a POI would get a label box)
                api.polygon.add(
                    poi_id,
                    _circle(mark.x_m, mark.y_m, mark.size_m / 2.0),
                    (*mark.rgb, 255),
                    fill=True,
                    polygonType="dot",
                    layer=MARK_LAYER,
                )
                self._polygons.append(poi_id)
                continue
            api.poi.add(
                poi_id,
                mark.x_m,
                mark.y_m,
                (*mark.rgb, 255),
                poiType=mark.text,
                layer=MARK_LAYER,
                width=mark.size_m,
                height=mark.size_m,
            )
            self._pois.append(poi_id)
        self.cycles_drawn += 1

    def screenshot(self, path: Path, width: int = -1, height: int = -1) -> None:
        """Ask sumo-gui for a screenshot of its view (written at the next step).

        Args:
            path: the image file (``.png``).
            width: image width [px] (-1: the view's).
            height: image height [px] (-1: the view's).
        """
        self.api.gui.screenshot(VIEW_ID, str(path), width, height)
