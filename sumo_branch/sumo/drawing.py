"""What to draw of one plan, in network coordinates: the tree on the roads.

Pure (sumolib through :mod:`.geometry`, numpy): sumo-gui's viewer
(:mod:`.viewer`) turns these shapes into polygons and POIs, the animations
(:mod:`sumo_branch.animation`) into matplotlib lines.

Each branch's predicted AV path (and HV path) is a polyline along its vehicle's route,
coloured by the branch's policy, as wide as its probability, shifted sideways per branch
(AV paths left of the lane's centre, HV paths right of it) so branches that share the
road stay visible side by side; a dot marks every second of
the prediction. Labels: each AV branch's end (policy, probability, the AV's order), the
HV's mode belief at the HV (the light's at the stop line), the cycle's time and input at
the AV. A plan over several HVs (``BranchPlan.humans``) draws every HV on the network
along its own road (the scene's ``humans``), each labelled with its own belief (its
policies' probabilities summed over the joint branches).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ..palette import branch_rgb, line_width
from ..planners.base import BranchPlan, HumanBranchPlan, Plan, Trajectory
from .geometry import route_xy

#: Sideways spacing of branches drawn along one road [m]: the AV's paths to the left of
#: the lane's centre, the HV's to the right, so where the routes share a lane both show.
BRANCH_SPACING_M = 0.55

#: Line widths of a branch of probability 0 and of probability 1 [m].
WIDTH_RANGE_M = (0.2, 0.7)

#: Labels beside the road: distance of the first row from the lane's centre and between
#: rows [m].
LABEL_OFFSET_M = 7.0
LABEL_ROW_M = 6.0

#: Time between the dots on a predicted path [s].
DOT_EVERY_S = 1.0


@dataclass(frozen=True)
class HumanRoad:
    """The road of one HV of a scenario with several.

    Attributes:
        vehicle_id: how the plans name it (``HumanBranchPlan.vehicle_id``).
        route: its edges.
        s_conflict_m: its conflict point along its route [m] (``xi = s - this``).
    """

    vehicle_id: str
    route: tuple[str, ...]
    s_conflict_m: float


@dataclass(frozen=True)
class Scene:
    """The roads a plan is drawn on.

    Attributes:
        network_file: the ``.net.xml``.
        ego_route: the AV's edges.
        human_route: the HV's edges (``None`` without HV).
        ego_s_conflict_m: the AV's conflict point along its route [m] (``xi = s - this``).
        human_s_conflict_m: the HV's (``None`` without HV) [m].
        kind: the conflict kind (``driver_type``, ``crossing``, ``traffic_light``).
        humans: every HV's road, for plans over several HVs (empty: draw ``hv`` only).
    """

    network_file: Path
    ego_route: tuple[str, ...]
    human_route: tuple[str, ...] | None
    ego_s_conflict_m: float
    human_s_conflict_m: float | None
    kind: str
    humans: tuple[HumanRoad, ...] = ()

    @classmethod
    def from_header(cls, header: Mapping[str, Any]) -> Scene:
        """The scene of a plans file's header (:mod:`sumo_branch.plan_record`)."""
        human_route = header.get("human_route")
        return cls(
            network_file=Path(header["network_file"]),
            ego_route=tuple(header["ego_route"]),
            human_route=None if human_route is None else tuple(human_route),
            ego_s_conflict_m=float(header["ego_s_conflict_m"]),
            human_s_conflict_m=(
                None
                if header.get("human_s_conflict_m") is None
                else float(header["human_s_conflict_m"])
            ),
            kind=str(header["kind"]),
            humans=tuple(
                HumanRoad(str(h["id"]), tuple(h["route"]), float(h["s_conflict_m"]))
                for h in header.get("humans") or ()
            ),
        )

    @property
    def decider(self) -> str:
        """Who the tree's branches are about: the HV, or (without one) the light."""
        return "HV" if self.human_route is not None else "light"

    def ego_xy(self, xi_m: Sequence[float] | np.ndarray, offset_m: float = 0.0) -> np.ndarray:
        """Network coordinates ``(n, 2)`` [m] of the AV's positions ``xi`` [m]."""
        s = np.asarray(xi_m, dtype=float) + self.ego_s_conflict_m
        return route_xy(self.network_file, self.ego_route, s, offset_m)

    def human_xy(self, xi_m: Sequence[float] | np.ndarray, offset_m: float = 0.0) -> np.ndarray:
        """Network coordinates ``(n, 2)`` [m] of the HV's positions ``xi`` [m]."""
        if self.human_route is None or self.human_s_conflict_m is None:
            raise ValueError("the scene has no HV")
        s = np.asarray(xi_m, dtype=float) + self.human_s_conflict_m
        return route_xy(self.network_file, self.human_route, s, offset_m)

    def road_of(self, vehicle_id: str) -> HumanRoad | None:
        """The road of the HV the plans call ``vehicle_id`` (``None``: not in the scene)."""
        return next((road for road in self.humans if road.vehicle_id == vehicle_id), None)

    def road_xy(
        self, road: HumanRoad, xi_m: Sequence[float] | np.ndarray, offset_m: float = 0.0
    ) -> np.ndarray:
        """Network coordinates ``(n, 2)`` [m] of positions ``xi`` [m] of one HV of several."""
        s = np.asarray(xi_m, dtype=float) + road.s_conflict_m
        return route_xy(self.network_file, road.route, s, offset_m)

    def view_box(self, before_m: float = 130.0, after_m: float = 70.0) -> tuple[float, ...]:
        """``(x_min, y_min, x_max, y_max)`` [m] around the conflict: each route from
        ``before_m`` before its conflict point to ``after_m`` past it."""
        xi = np.linspace(-before_m, after_m, 60)
        points = [self.ego_xy(xi)]
        if self.human_route is not None:
            points.append(self.human_xy(xi))
        xy = np.vstack(points)
        margin = 10.0
        return (
            float(xy[:, 0].min() - margin),
            float(xy[:, 1].min() - margin),
            float(xy[:, 0].max() + margin),
            float(xy[:, 1].max() + margin),
        )


@dataclass(frozen=True)
class Line:
    """A predicted path.

    Attributes:
        key: stable name (``av.0``, ``hv.1``, ...).
        xy: vertices ``(n, 2)`` [m].
        rgb: colour [0-255].
        width_m: line width [m].
        vehicle: ``av`` or ``hv``.
        policy: the branch's policy.
        probability: the branch's probability.
    """

    key: str
    xy: np.ndarray
    rgb: tuple[int, int, int]
    width_m: float
    vehicle: str
    policy: str
    probability: float


@dataclass(frozen=True)
class Mark:
    """A point: a dot on a path (no text) or a label.

    Attributes:
        key: stable name.
        x_m, y_m: position [m].
        rgb: colour [0-255].
        size_m: dot diameter [m].
        text: label text (``""``: a plain dot).
    """

    key: str
    x_m: float
    y_m: float
    rgb: tuple[int, int, int]
    size_m: float = 1.0
    text: str = ""


@dataclass
class TreeDrawing:
    """Everything drawn of one plan."""

    lines: list[Line] = field(default_factory=list)
    marks: list[Mark] = field(default_factory=list)


def belief_text(plan: Plan, who: str) -> str:
    """The current mode belief about ``who`` (the HV, or the light): each branch's
    probability."""
    if not plan.branches:
        return ""
    if len(plan.branches) == 1:
        return f"{who} mode: {plan.branches[0].policy} (known)"
    parts = " ".join(f"{b.policy} {b.probability:.2f}" for b in plan.branches)
    return f"{who} belief: {parts}"


def human_belief_text(plan: Plan, vehicle_id: str) -> str:
    """One HV's mode belief in a plan over several HVs: each of its policies' probability
    summed over the branches (the joint scenarios) it has that policy in."""
    marginal: dict[str, float] = {}
    for branch in plan.branches:
        for human in branch.humans:
            if human.vehicle_id == vehicle_id:
                marginal[human.policy] = marginal.get(human.policy, 0.0) + branch.probability
    if len(marginal) == 1:
        return f"{vehicle_id}: {next(iter(marginal))} (known)"
    return f"{vehicle_id}: " + " ".join(f"{p} {q:.2f}" for p, q in marginal.items())


def _roads(scene: Scene, branch: BranchPlan) -> list[tuple[HumanBranchPlan, HumanRoad]]:
    """The branch's HVs on the network whose road the scene knows, with that road."""
    roads = []
    for human in branch.humans:
        road = scene.road_of(human.vehicle_id)
        if human.present and road is not None:
            roads.append((human, road))
    return roads


def branch_text(policy: str, probability: float, order: str) -> str:
    """A branch's label: policy, probability and the AV's order."""
    text = f"{policy} P={probability:.2f}"
    return text + (f", AV {order}" if order not in ("none", "") else "")


def _dots(
    key: str, trajectory: Trajectory, xy_of: Any, offset_m: float, rgb: tuple[int, int, int]
) -> list[Mark]:
    t = trajectory.t_s
    ticks = np.arange(t[0] + DOT_EVERY_S, t[-1] + 1e-9, DOT_EVERY_S)
    if ticks.size == 0:
        return []
    xy = xy_of(np.interp(ticks, t, trajectory.xi_m), offset_m)
    return [Mark(f"{key}.dot{i}", float(x), float(y), rgb, 0.9) for i, (x, y) in enumerate(xy)]


def tree_drawing(
    scene: Scene, t_s: float, plan: Plan, spacing_m: float = BRANCH_SPACING_M
) -> TreeDrawing:
    """The shapes of one plan (see the module docstring).

    Args:
        scene: the roads.
        t_s: the cycle's time [s].
        plan: the cycle's plan; plans without branches draw only the time label.
        spacing_m: sideways spacing of the branches [m].

    Returns:
        The lines and marks, in network coordinates.
    """
    drawing = TreeDrawing()
    for j, branch in enumerate(plan.branches):
        rgb = branch_rgb(branch.policy, j)
        width = line_width(branch.probability, *WIDTH_RANGE_M)
        offset = (j + 0.5) * spacing_m
        av_xy = scene.ego_xy(branch.av.xi_m, offset)
        drawing.lines.append(
            Line(f"av.{j}", av_xy, rgb, width, "av", branch.policy, branch.probability)
        )
        drawing.marks += _dots(f"av.{j}", branch.av, scene.ego_xy, offset, rgb)
        # Labels stacked beside the road, one row per branch.
        end = scene.ego_xy(branch.av.xi_m[-1:], LABEL_OFFSET_M + LABEL_ROW_M * j)[0]
        drawing.marks.append(
            Mark(
                f"av.{j}.label",
                float(end[0]),
                float(end[1]),
                rgb,
                1.5,
                branch_text(branch.policy, branch.probability, branch.order),
            )
        )
        roads = _roads(scene, branch)
        for k, (human, road) in enumerate(roads):
            along = partial(scene.road_xy, road)  # (xi, offset) -> (n, 2)
            drawing.lines.append(
                Line(
                    f"hv.{j}.{k}",
                    along(human.trajectory.xi_m, -offset),
                    rgb,
                    width,
                    "hv",
                    human.policy,
                    branch.probability,
                )
            )
            drawing.marks += _dots(f"hv.{j}.{k}", human.trajectory, along, -offset, rgb)
        if not roads and branch.hv is not None and scene.human_route is not None:
            hv_xy = scene.human_xy(branch.hv.xi_m, -offset)
            drawing.lines.append(
                Line(f"hv.{j}", hv_xy, rgb, width, "hv", branch.policy, branch.probability)
            )
            drawing.marks += _dots(f"hv.{j}", branch.hv, scene.human_xy, -offset, rgb)
    first_roads = _roads(scene, plan.branches[0]) if plan.branches else []
    several = bool(first_roads)
    if several:  # one label per HV, at the HV: its policies' probabilities
        for k, (human, road) in enumerate(first_roads):
            x, y = scene.road_xy(road, human.trajectory.xi_m[:1], -LABEL_OFFSET_M)[0]
            text = human_belief_text(plan, human.vehicle_id)
            drawing.marks.append(Mark(f"belief.{k}", float(x), float(y), (0, 0, 0), 0.5, text))
    belief = "" if several else belief_text(plan, scene.decider)
    if belief:
        hv = next((b.hv for b in plan.branches if b.hv is not None), None)
        if hv is not None and scene.human_route is not None:
            x, y = scene.human_xy([hv.xi_m[0]], -LABEL_OFFSET_M)[0]
        else:  # the light: at the stop line
            x, y = scene.ego_xy([0.0], -LABEL_OFFSET_M)[0]
        drawing.marks.append(Mark("belief", float(x), float(y), (0, 0, 0), 0.5, belief))
    if plan.branches:
        x, y = scene.ego_xy([plan.branches[0].av.xi_m[0]], -LABEL_OFFSET_M)[0]
        text = f"t={t_s:.1f} s  u0={plan.u0_mps2:+.2f} m/s2"
        drawing.marks.append(Mark("cycle", float(x), float(y), (0, 0, 0), 0.5, text))
    return drawing
