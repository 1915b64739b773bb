"""Route and junction geometry of SUMO networks, read with sumolib.

This module only reads ``.net.xml`` files (sumolib); it never starts SUMO and must not
import libsumo or traci, so planners and scenario loaders can use it without a running
simulation.

Path lengths follow SUMO's odometer (``vehicle.getDistance``): they are measured along lane
*lengths* (the ``length`` attribute of each lane, which is what SUMO's movement uses) from
position 0 of a route's first edge, through the internal junction lane(s), to the end of its
last edge.

Routes of any length (:func:`route_path`) drive one lane per edge and never change lanes
(the controlled vehicles have lane-change mode 0). The lane on each edge is fixed by the
*lane rule*: the vehicle departs on the rightmost lane of the first edge from which a chain
of connections follows the whole route without a lane change, and at every junction it
takes the rightmost target lane of its lane's connections to the next route edge from which
that chain continues (a depth-first search, rightmost first). Only lanes that allow
passenger cars count. On one-lane roads this is lane 0, as in the two-edge
:func:`route_geometry`.

Three conflict finders read a pair of routes (or one route) and return path lengths along
each route, raising ``ValueError`` with a readable reason when the routes do not meet the
way the finder needs: :func:`find_merge` (first shared lane), :func:`find_crossing` (first
crossing of the routes' internal lanes) and :func:`find_signal` (first traffic light).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import sumolib

__all__ = [
    "SHIPPED_ROUTES",
    "ConflictPoint",
    "Crossing",
    "LaneSpan",
    "Merge",
    "Passage",
    "RouteGeometry",
    "RoutePath",
    "Signal",
    "conflict_point",
    "find_crossing",
    "find_merge",
    "find_signal",
    "network_shapes",
    "network_summary",
    "read_net",
    "route_geometry",
    "route_internal_lanes",
    "route_path",
    "route_polyline",
    "route_xy",
    "summary_differences",
]

Point = tuple[float, float]

#: Routes used by the scenarios, per network name: role -> edge ids.
SHIPPED_ROUTES: dict[str, dict[str, tuple[str, ...]]] = {
    "merge": {"ego": ("av_in", "out"), "human": ("hv_in", "out")},
    "intersection": {"ego": ("av_in", "av_out"), "human": ("hv_in", "hv_out")},
    # A one-way road across a two-way road: an HV from each side.
    "intersection_two_way": {
        "ego": ("av_in", "av_out"),
        "human": ("sn_in", "sn_out"),
        "human_2": ("ns_in", "ns_out"),
    },
    "traffic_light": {"ego": ("approach", "exit")},
    # Through junctions B1 and C1 to the crossing at D1; the HV crosses northwards at D1.
    "grid": {"ego": ("A1B1", "B1C1", "C1D1", "D1E1"), "human": ("D0D1", "D1D2")},
    # traffic_flows: the AV along row 1; the first place's route (southbound through C1)
    "grid_flows": {
        "ego": ("A1B1", "B1C1", "C1D1", "D1E1", "E1F1", "F1G1", "G1H1"),
        "human": ("C2C1", "C1C0"),
    },
    # Hauptstrasse eastwards through junction 3 to the 60-degree crossing at junction 4.
    "osm": {"ego": ("100#0", "100#1", "100#2"), "human": ("300#0", "300#1")},
}

#: Default tolerance on lengths when comparing two network summaries [m].
LENGTH_TOLERANCE_M = 1e-3


@dataclass(frozen=True)
class RouteGeometry:
    """Path-length description of a route crossing exactly one junction.

    All lengths are odometer distances from position 0 of the first edge.

    Attributes:
        edges: Edge ids of the route (normal edges only, no internal edges).
        length_m: Total path length from the start of the first edge to the end of the last
            edge, including the internal junction lane(s) [m].
        junction_entry_m: Path length at which the route leaves its incoming edge and enters
            the junction's first internal lane [m].
        junction_exit_m: Path length at which the route leaves the last internal lane and
            reaches the outgoing edge [m].
        junction_id: Id of the crossed junction.
        junction_type: SUMO type of that junction (e.g. ``"unregulated"``,
            ``"traffic_light"``).
    """

    edges: tuple[str, ...]
    length_m: float
    junction_entry_m: float
    junction_exit_m: float
    junction_id: str
    junction_type: str


@dataclass(frozen=True)
class ConflictPoint:
    """First point where the junction centerlines of two routes meet.

    Attributes:
        x_m: x coordinate of the point in network coordinates [m].
        y_m: y coordinate of the point in network coordinates [m].
        s_a_m: Path length of route A at the point (same odometer convention as
            :class:`RouteGeometry`) [m].
        s_b_m: Path length of route B at the point [m].
    """

    x_m: float
    y_m: float
    s_a_m: float
    s_b_m: float


# --------------------------------------------------------------------------------------
# Reading networks


@functools.lru_cache(maxsize=32)
def _read_net_cached(resolved_path: str, mtime_ns: int) -> sumolib.net.Net:
    """Reads a network once per (path, modification time); see :func:`read_net`."""
    del mtime_ns  # only part of the cache key
    return sumolib.net.readNet(resolved_path, withInternal=True, withPrograms=True)


def read_net(net_file: Path | str) -> sumolib.net.Net:
    """Reads a SUMO network with its internal lanes, cached per file.

    The cache is keyed on the resolved path *and* the file's modification time, so a network
    rebuilt in place is read again instead of served stale.

    Args:
        net_file: Path to a ``.net.xml`` file.

    Returns:
        The sumolib network (shared between callers: treat it as read-only).

    Raises:
        FileNotFoundError: If the file does not exist.
    """
    path = Path(net_file).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"SUMO network not found: {path}")
    return _read_net_cached(str(path), path.stat().st_mtime_ns)


def _get_edge(net: sumolib.net.Net, net_file: Path | str, edge_id: str) -> Any:
    """Returns a normal (non-internal) edge, or raises a ValueError naming file and edge."""
    if not net.hasEdge(edge_id):
        raise ValueError(f"{net_file}: edge {edge_id!r} does not exist")
    edge = net.getEdge(edge_id)
    if edge.getFunction() == "internal":
        raise ValueError(
            f"{net_file}: edge {edge_id!r} is an internal junction edge; "
            "give routes as normal edges only"
        )
    return edge


def _internal_chain(
    net: sumolib.net.Net, net_file: Path | str, from_edge: Any, to_edge: Any
) -> list[Any]:
    """Internal lanes driven from ``from_edge`` to ``to_edge`` (chained via lanes included).

    With several lanes, the connection from the lowest-index lane is used (the shipped
    networks have one lane per edge).
    """
    connections = sorted(
        from_edge.getConnections(to_edge),
        key=lambda c: (c.getFromLane().getIndex(), c.getToLane().getIndex()),
    )
    if not connections:
        raise ValueError(
            f"{net_file}: edge {from_edge.getID()!r} is not connected to edge {to_edge.getID()!r}"
        )
    lanes: list[Any] = []
    via_id = connections[0].getViaLaneID()
    while via_id:
        lane = net.getLane(via_id)
        lanes.append(lane)
        # An internal lane split at an internal junction continues with another via lane.
        onward = [c for c in lane.getOutgoing() if c.getTo() is to_edge]
        if not onward:
            raise ValueError(
                f"{net_file}: internal lane {via_id!r} does not lead to edge {to_edge.getID()!r}"
            )
        via_id = onward[0].getViaLaneID()
        if len(lanes) > 16:
            raise ValueError(
                f"{net_file}: internal lane chain from {from_edge.getID()!r} "
                f"to {to_edge.getID()!r} does not end"
            )
    if not lanes:
        raise ValueError(
            f"{net_file}: connection {from_edge.getID()!r} -> {to_edge.getID()!r} has no "
            "internal lane (network built with --no-internal-links?)"
        )
    return lanes


def _check_route(edges: Sequence[str], net_file: Path | str) -> tuple[str, str]:
    """Validates that a route has exactly two edges (one junction)."""
    if isinstance(edges, str) or len(edges) != 2:
        shown = edges if isinstance(edges, str) else tuple(edges)
        raise ValueError(
            f"{net_file}: route {shown!r} must consist of exactly two edges (one junction)"
        )
    return edges[0], edges[1]


def route_internal_lanes(net_file: Path | str, edges: Sequence[str]) -> tuple[str, ...]:
    """Ids of the internal lanes a two-edge route drives through, in order.

    Args:
        net_file: Path to a ``.net.xml`` file.
        edges: The route: incoming edge id, outgoing edge id.

    Returns:
        Internal lane ids (e.g. ``(":merge_0_0",)``).

    Raises:
        ValueError: If an edge does not exist or the edges are not connected.
    """
    net = read_net(net_file)
    first, last = _check_route(edges, net_file)
    lanes = _internal_chain(
        net, net_file, _get_edge(net, net_file, first), _get_edge(net, net_file, last)
    )
    return tuple(lane.getID() for lane in lanes)


def route_geometry(net_file: Path | str, edges: Sequence[str]) -> RouteGeometry:
    """Path lengths of a route that crosses exactly one junction.

    Args:
        net_file: Path to a ``.net.xml`` file built with internal links.
        edges: The route: incoming edge id, outgoing edge id.

    Returns:
        The route's geometry; lengths in [m] from position 0 of the first edge.

    Raises:
        ValueError: If the route does not have two edges, an edge does not exist, or the two
            edges are not connected.
    """
    net = read_net(net_file)
    first_id, last_id = _check_route(edges, net_file)
    first = _get_edge(net, net_file, first_id)
    last = _get_edge(net, net_file, last_id)
    internal = _internal_chain(net, net_file, first, last)
    # Lane lengths (not edge lengths): an edge's lanes all have the same length in SUMO.
    entry = first.getLanes()[0].getLength()
    exit_ = entry + sum(lane.getLength() for lane in internal)
    total = exit_ + last.getLanes()[0].getLength()
    junction = first.getToNode()
    return RouteGeometry(
        edges=(first_id, last_id),
        length_m=total,
        junction_entry_m=entry,
        junction_exit_m=exit_,
        junction_id=junction.getID(),
        junction_type=junction.getType(),
    )


# --------------------------------------------------------------------------------------
# Conflict points


def _segment_intersection(
    p1: Point, p2: Point, q1: Point, q2: Point, eps: float = 1e-9
) -> tuple[float, float] | None:
    """Intersection of segments p1-p2 and q1-q2 as parameters (t on p, u on q) in [0, 1].

    Touching endpoints count as an intersection; for collinear overlapping segments the
    overlap point earliest along p is returned. Returns None if they do not meet.
    """
    rx, ry = p2[0] - p1[0], p2[1] - p1[1]
    sx, sy = q2[0] - q1[0], q2[1] - q1[1]
    qpx, qpy = q1[0] - p1[0], q1[1] - p1[1]
    denom = rx * sy - ry * sx
    scale = max(math.hypot(rx, ry) * math.hypot(sx, sy), eps)
    if abs(denom) <= eps * scale:
        if abs(qpx * ry - qpy * rx) > eps * max(math.hypot(rx, ry), eps):
            return None  # parallel, not collinear
        rr = rx * rx + ry * ry
        ss = sx * sx + sy * sy
        if rr <= eps or ss <= eps:
            return None
        t0 = (qpx * rx + qpy * ry) / rr
        t1 = t0 + (sx * rx + sy * ry) / rr
        lo, hi = max(0.0, min(t0, t1)), min(1.0, max(t0, t1))
        if lo > hi + eps:
            return None
        t = lo
        px, py = p1[0] + t * rx, p1[1] + t * ry
        u = ((px - q1[0]) * sx + (py - q1[1]) * sy) / ss
        return t, min(max(u, 0.0), 1.0)
    t = (qpx * sy - qpy * sx) / denom
    u = (qpx * ry - qpy * rx) / denom
    if -eps <= t <= 1 + eps and -eps <= u <= 1 + eps:
        return min(max(t, 0.0), 1.0), min(max(u, 0.0), 1.0)
    return None


def _lane_segments(lane: Any, s_start: float) -> list[tuple[Point, Point, float, float]]:
    """Segments of a lane shape with the path length at each segment start and its scale.

    Returns (start point, end point, path length at start [m], path length per unit of
    segment parameter [m]). Shape distances are scaled by length/shape-length as SUMO does.
    """
    shape = [(float(x), float(y)) for x, y in lane.getShape()]
    geom = sum(math.dist(a, b) for a, b in itertools.pairwise(shape))
    factor = lane.getLength() / geom if geom > 0 else 1.0
    out = []
    s = s_start
    for a, b in itertools.pairwise(shape):
        ds = math.dist(a, b) * factor
        out.append((a, b, s, ds))
        s += ds
    return out


def conflict_point(
    net_file: Path | str, route_a: Sequence[str], route_b: Sequence[str]
) -> ConflictPoint | None:
    """First meeting point of two routes' internal-lane centerlines in their junction.

    Crossing routes (intersection) give the centerline crossing; merging routes give the
    point where both internal lanes join the common outgoing lane (the start of that lane).
    Only centerlines are used: vehicle widths make the physical conflict zone start earlier.

    Args:
        net_file: Path to a ``.net.xml`` file.
        route_a: First two-edge route.
        route_b: Second two-edge route.

    Returns:
        The meeting point earliest along route A, or None if the centerlines never meet.

    Raises:
        ValueError: As :func:`route_geometry`.
    """
    net = read_net(net_file)
    segs = []
    for route in (route_a, route_b):
        geometry = route_geometry(net_file, route)
        s = geometry.junction_entry_m
        route_segs = []
        for lane_id in route_internal_lanes(net_file, route):
            lane = net.getLane(lane_id)
            route_segs.extend(_lane_segments(lane, s))
            s += lane.getLength()
        segs.append(route_segs)
    best: ConflictPoint | None = None
    for a1, a2, sa, dsa in segs[0]:
        for b1, b2, sb, dsb in segs[1]:
            hit = _segment_intersection(a1, a2, b1, b2)
            if hit is None:
                continue
            t, u = hit
            s_a = sa + t * dsa
            if best is None or s_a < best.s_a_m:
                best = ConflictPoint(
                    x_m=a1[0] + t * (a2[0] - a1[0]),
                    y_m=a1[1] + t * (a2[1] - a1[1]),
                    s_a_m=s_a,
                    s_b_m=sb + u * dsb,
                )
    return best


# --------------------------------------------------------------------------------------
# Routes of any length


#: Vehicle class whose permissions decide which lanes a controlled vehicle may drive.
VEHICLE_CLASS = "passenger"

#: Crossings flatter than this are refused: their overlap formula grows as 1/sin(angle)
#: and two lanes meeting that flat are a merge rather than a crossing [deg].
MIN_CROSSING_ANGLE_DEG = 10.0


@dataclass(frozen=True)
class LaneSpan:
    """One lane a route drives, with the path lengths where it starts and ends.

    Attributes:
        lane_id: SUMO lane id (``edge_index`` for normal lanes, ``:junction_...`` inside).
        index: lane index on its edge (0 is the rightmost).
        internal: whether it is an internal (junction) lane.
        junction_id: the junction it lies in (internal lanes), else ``None``.
        start_m: path length at its start [m].
        end_m: path length at its end [m] (start plus the lane's ``length``).
        width_m: lane width [m].
    """

    lane_id: str
    index: int
    internal: bool
    junction_id: str | None
    start_m: float
    end_m: float
    width_m: float


@dataclass(frozen=True)
class Passage:
    """How a route passes one junction: from its incoming lane to its outgoing lane.

    Attributes:
        junction_id: the junction.
        junction_type: its SUMO type (``priority``, ``traffic_light``, ...).
        incoming_lane: the normal lane the route arrives on.
        entry_m: path length at the end of the incoming lane (the stop line) [m].
        exit_m: path length at the start of the outgoing lane [m].
        internal_lanes: ids of the internal lanes driven, in order.
        tls_id: the traffic light controlling the connection (``""``: none).
        link_index: the connection's index in that light's state string (-1: none).
    """

    junction_id: str
    junction_type: str
    incoming_lane: str
    entry_m: float
    exit_m: float
    internal_lanes: tuple[str, ...]
    tls_id: str
    link_index: int


@dataclass(frozen=True)
class RoutePath:
    """Path-length description of a route of any number of edges (see the lane rule).

    Attributes:
        edges: the route's (normal) edge ids.
        lanes: every lane driven, normal and internal, in order; contiguous in path length.
        passages: one per junction crossed, in order.
        length_m: total path length [m].
        depart_lane: index of the lane on the first edge (the route file's ``departLane``).
    """

    edges: tuple[str, ...]
    lanes: tuple[LaneSpan, ...]
    passages: tuple[Passage, ...]
    length_m: float
    depart_lane: int


@dataclass(frozen=True)
class Merge:
    """The first lane two routes share; its start is the merge point.

    Attributes:
        lane_id: the first shared lane.
        ego_m: path length of its start along the first (AV's) route [m].
        human_m: path length of its start along the second (HV's) route [m].
    """

    lane_id: str
    ego_m: float
    human_m: float


@dataclass(frozen=True)
class Crossing:
    """The first crossing of two routes' internal lanes, and its conflict zone.

    The zone along each route (``*_entry_m`` to ``*_exit_m``) is the route's whole passage
    through the junction of the crossing (incoming lane's end to outgoing lane's start),
    extended if needed to cover the *overlap interval* ``s* - h .. s* + h`` around the
    centerline crossing ``s*``, with, for crossing angle ``theta`` and lane widths
    ``w_a`` (own) and ``w_b`` (other)::

        h = (w_b / 2 + (w_a / 2) |cos theta|) / sin theta

    the distance along the route over which a body as wide as its lane touches the other
    lane's strip (straight lanes near the crossing). The overlap interval is kept in
    ``*_overlap_m``.

    Attributes:
        junction_id: junction of the crossing.
        x_m, y_m: centerline crossing point in network coordinates [m].
        angle_deg: crossing angle of the centerlines, in (0, 90] [deg].
        ego_lane, human_lane: the internal lanes that cross.
        ego_entry_m, ego_exit_m: conflict zone along the first (AV's) route [m].
        human_entry_m, human_exit_m: conflict zone along the second (HV's) route [m].
        ego_overlap_m, human_overlap_m: the overlap intervals ``(s* - h, s* + h)`` [m].
    """

    junction_id: str
    x_m: float
    y_m: float
    angle_deg: float
    ego_lane: str
    human_lane: str
    ego_entry_m: float
    ego_exit_m: float
    human_entry_m: float
    human_exit_m: float
    ego_overlap_m: tuple[float, float]
    human_overlap_m: tuple[float, float]


@dataclass(frozen=True)
class Signal:
    """The first traffic-light-controlled junction on a route.

    Attributes:
        tls_id: id of the traffic light.
        junction_id: the junction it controls on this route.
        stop_line_m: path length of the end of the incoming lane (the stop line) [m].
        lane_id: the incoming lane.
        link_index: the route's connection in the light's state string.
    """

    tls_id: str
    junction_id: str
    stop_line_m: float
    lane_id: str
    link_index: int


def _allowed(lane: Any) -> bool:
    return bool(lane.allows(VEHICLE_CLASS))


def _via_chain(net: sumolib.net.Net, net_file: Path | str, connection: Any) -> list[Any]:
    """Internal lanes of one connection (a lane split at an internal junction included)."""
    to_lane = connection.getToLane()
    lanes: list[Any] = []
    via_id = connection.getViaLaneID()
    while via_id:
        lane = net.getLane(via_id)
        lanes.append(lane)
        onward = [c for c in lane.getOutgoing() if c.getToLane() is to_lane] or [
            c for c in lane.getOutgoing() if c.getTo() is to_lane.getEdge()
        ]
        if not onward:
            raise ValueError(
                f"{net_file}: internal lane {via_id!r} does not lead to lane {to_lane.getID()!r}"
            )
        via_id = onward[0].getViaLaneID()
        if len(lanes) > 16:
            raise ValueError(f"{net_file}: internal lane chain to {to_lane.getID()!r} does not end")
    if not lanes:
        raise ValueError(
            f"{net_file}: connection {connection.getFromLane().getID()!r} -> "
            f"{to_lane.getID()!r} has no internal lane (network built with --no-internal-links?)"
        )
    return lanes


def _lane_chain(
    net_file: Path | str, edges: Sequence[Any], route: tuple[str, ...]
) -> list[tuple[Any, Any | None]]:
    """The lane rule: ``(lane, connection to the next edge)`` per edge (see the module)."""
    # Connections per edge position, from each allowed lane to an allowed lane of the next.
    steps: list[dict[Any, list[Any]]] = []
    for position, (here, there) in enumerate(itertools.pairwise(edges)):
        connections = here.getConnections(there)
        if not connections:
            raise ValueError(
                f"{net_file}: route {route!r}: edge {here.getID()!r} (position {position}) is "
                f"not connected to edge {there.getID()!r}"
            )
        by_lane: dict[Any, list[Any]] = {}
        for c in sorted(connections, key=lambda c: c.getToLane().getIndex()):
            if _allowed(c.getFromLane()) and _allowed(c.getToLane()):
                by_lane.setdefault(c.getFromLane(), []).append(c)
        if not by_lane:
            raise ValueError(
                f"{net_file}: route {route!r}: no {VEHICLE_CLASS} lane of {here.getID()!r} "
                f"connects to {there.getID()!r}"
            )
        steps.append(by_lane)

    @functools.cache
    def rest(position: int, lane: Any) -> tuple[tuple[Any, Any | None], ...] | None:
        if position == len(steps):
            return ((lane, None),)
        for connection in steps[position].get(lane, []):
            tail = rest(position + 1, connection.getToLane())
            if tail is not None:
                return ((lane, connection), *tail)
        return None

    first = sorted(
        (lane for lane in edges[0].getLanes() if _allowed(lane)), key=lambda lane: lane.getIndex()
    )
    for lane in first:
        chain = rest(0, lane)
        if chain is not None:
            return list(chain)
    # Name the first junction the route cannot pass without a lane change.
    reachable = set(first)
    for position, by_lane in enumerate(steps):
        onward = {c.getToLane() for lane in reachable for c in by_lane.get(lane, [])}
        if not onward:
            here, there = edges[position].getID(), edges[position + 1].getID()
            lanes = ", ".join(sorted(lane.getID() for lane in reachable))
            raise ValueError(
                f"{net_file}: route {route!r} needs a lane change on edge {here!r}: none of "
                f"the lanes it can be on there ({lanes}) connects to {there!r}, and the "
                "controlled vehicles never change lanes"
            )
        reachable = onward
    raise ValueError(f"{net_file}: route {route!r}: no lane chain follows it")  # unreachable


@functools.lru_cache(maxsize=256)
def _route_path_cached(resolved: str, mtime_ns: int, route: tuple[str, ...]) -> RoutePath:
    net = _read_net_cached(resolved, mtime_ns)
    if len(route) < 1:
        raise ValueError(f"{resolved}: a route needs at least one edge")
    edges = [_get_edge(net, resolved, edge_id) for edge_id in route]
    chain = _lane_chain(resolved, edges, route)
    lanes: list[LaneSpan] = []
    passages: list[Passage] = []
    s = 0.0
    for lane, connection in chain:
        lanes.append(
            LaneSpan(
                lane.getID(), lane.getIndex(), False, None, s, s + lane.getLength(), lane.getWidth()
            )
        )
        s += lane.getLength()
        if connection is None:
            continue
        junction = lane.getEdge().getToNode()
        entry = s
        internal = _via_chain(net, resolved, connection)
        for via in internal:
            lanes.append(
                LaneSpan(
                    via.getID(),
                    via.getIndex(),
                    True,
                    junction.getID(),
                    s,
                    s + via.getLength(),
                    via.getWidth(),
                )
            )
            s += via.getLength()
        passages.append(
            Passage(
                junction_id=junction.getID(),
                junction_type=junction.getType(),
                incoming_lane=lane.getID(),
                entry_m=entry,
                exit_m=s,
                internal_lanes=tuple(via.getID() for via in internal),
                tls_id=connection.getTLSID() or "",
                link_index=int(connection.getTLLinkIndex()) if connection.getTLSID() else -1,
            )
        )
    return RoutePath(
        edges=route,
        lanes=tuple(lanes),
        passages=tuple(passages),
        length_m=s,
        depart_lane=chain[0][0].getIndex(),
    )


def route_path(net_file: Path | str, edges: Sequence[str]) -> RoutePath:
    """Lanes, junction passages and path lengths of a route of any number of edges.

    Consecutive edges must be connected in the network; the lane on each edge follows the
    lane rule (module docstring). Results are cached per file (and its modification time).

    Args:
        net_file: Path to a ``.net.xml`` file built with internal links.
        edges: the route's normal edge ids, in driving order.

    Returns:
        The route's path; lengths in [m] from position 0 of the first edge.

    Raises:
        ValueError: an edge does not exist or is internal, two consecutive edges are not
            connected, or the route needs a lane change.
    """
    if isinstance(edges, str):
        raise ValueError(f"{net_file}: a route is a list of edge ids, got the string {edges!r}")
    path = Path(net_file).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"SUMO network not found: {path}")
    try:
        return _route_path_cached(str(path), path.stat().st_mtime_ns, tuple(edges))
    except ValueError as err:
        # Name the file as the caller gave it (the cache works on resolved paths).
        raise ValueError(str(err).replace(str(path), str(net_file))) from None


# --------------------------------------------------------------------------------------
# Path length -> network coordinates (drawing)


@functools.lru_cache(maxsize=256)
def _route_polyline_cached(
    resolved: str, mtime_ns: int, route: tuple[str, ...]
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    net = _read_net_cached(resolved, mtime_ns)
    path = _route_path_cached(resolved, mtime_ns, route)
    s_out: list[float] = []
    x_out: list[float] = []
    y_out: list[float] = []
    for span in path.lanes:
        for a, b, s0, ds in _lane_segments(net.getLane(span.lane_id), span.start_m):
            for point, s in ((a, s0), (b, s0 + ds)):
                if s_out and s <= s_out[-1]:
                    continue  # a lane's first point is the previous lane's last one
                s_out.append(s)
                x_out.append(point[0])
                y_out.append(point[1])
    return tuple(s_out), tuple(x_out), tuple(y_out)


def route_polyline(
    net_file: Path | str, edges: Sequence[str]
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The centreline of the lanes a route drives, with the path length at each vertex.

    The lanes are those of :func:`route_path` (normal and internal); along each lane the
    shape distance is scaled to the lane's ``length``, as SUMO's odometer measures it.

    Args:
        net_file: Path to a ``.net.xml`` file built with internal links.
        edges: the route's normal edge ids, in driving order.

    Returns:
        ``(s, x, y)``: increasing path lengths [m] from position 0 of the first edge and
        the network coordinates [m] of the vertices.
    """
    route_path(net_file, edges)  # checks the route, names the file in errors
    path = Path(net_file).resolve()
    return _route_polyline_cached(str(path), path.stat().st_mtime_ns, tuple(edges))


def route_xy(
    net_file: Path | str,
    edges: Sequence[str],
    s_m: Sequence[float] | Any,
    offset_m: float = 0.0,
) -> Any:
    """Network coordinates of path lengths along a route (for drawing).

    Positions between vertices are interpolated on the lane centrelines; path lengths
    before the route's start or past its end are clipped to them.

    Args:
        net_file: Path to a ``.net.xml`` file built with internal links.
        edges: the route's normal edge ids, in driving order.
        s_m: path lengths along the route [m] (from position 0 of its first edge).
        offset_m: lateral offset to the left of the driving direction [m] (to draw
            several paths along one lane side by side).

    Returns:
        A ``numpy`` array of shape ``(n, 2)``: ``x``, ``y`` [m].
    """
    import numpy as np

    s_v, x_v, y_v = (np.asarray(a, dtype=float) for a in route_polyline(net_file, edges))
    s = np.clip(np.atleast_1d(np.asarray(s_m, dtype=float)), s_v[0], s_v[-1])
    xy = np.column_stack([np.interp(s, s_v, x_v), np.interp(s, s_v, y_v)])
    if offset_m:
        # Direction of the segment each point lies on (the next one at a vertex).
        segment = np.clip(np.searchsorted(s_v, s, side="right") - 1, 0, len(s_v) - 2)
        dx = x_v[segment + 1] - x_v[segment]
        dy = y_v[segment + 1] - y_v[segment]
        norm = np.hypot(dx, dy)
        norm[norm == 0.0] = 1.0
        xy += offset_m * np.column_stack([-dy / norm, dx / norm])
    return xy


def network_shapes(net_file: Path | str) -> list[tuple[tuple[Point, ...], float, bool]]:
    """Every lane's shape, for drawing a network from above.

    Args:
        net_file: Path to a ``.net.xml`` file.

    Returns:
        ``(shape, width [m], internal)`` per lane; shapes in network coordinates [m].
    """
    net = read_net(net_file)
    shapes = []
    for edge in net.getEdges(withInternal=True):
        internal = edge.getFunction() == "internal"
        for lane in edge.getLanes():
            shape = tuple((float(x), float(y)) for x, y in lane.getShape())
            shapes.append((shape, float(lane.getWidth()), internal))
    return shapes


def _show(value: float) -> str:
    return f"{value:.1f} m"


def find_merge(net_file: Path | str, ego_route: Sequence[str], human_route: Sequence[str]) -> Merge:
    """The merge point of two routes: the start of the first lane they share.

    Args:
        net_file: Path to a ``.net.xml`` file.
        ego_route: the AV's edges.
        human_route: the HV's edges.

    Returns:
        The shared lane and the path length of its start along each route [m].

    Raises:
        ValueError: the routes share no lane, share their first lane (no merge ahead),
            or part again after merging (the merge kind keeps both on one lane).
    """
    ego = route_path(net_file, ego_route)
    human = route_path(net_file, human_route)
    human_index = {span.lane_id: i for i, span in enumerate(human.lanes)}
    for i, span in enumerate(ego.lanes):
        j = human_index.get(span.lane_id)
        if j is None:
            continue
        if i == 0 or j == 0:
            whose = "AV's" if i == 0 else "HV's"
            raise ValueError(
                f"{net_file}: the routes share lane {span.lane_id!r} from the start of the "
                f"{whose} route: one follows the other from the start, there is no merge "
                "point ahead"
            )
        ego_rest = [s.lane_id for s in ego.lanes[i:]]
        human_rest = [s.lane_id for s in human.lanes[j:]]
        common = min(len(ego_rest), len(human_rest))
        if ego_rest[:common] != human_rest[:common]:
            k = next(k for k in range(common) if ego_rest[k] != human_rest[k])
            raise ValueError(
                f"{net_file}: the routes merge onto lane {span.lane_id!r} but part again "
                f"after {ego_rest[k - 1]!r} (AV to {ego_rest[k]!r}, HV to {human_rest[k]!r}); "
                "a merge keeps both on one lane to the end of the shorter route"
            )
        return Merge(span.lane_id, span.start_m, human.lanes[j].start_m)
    raise ValueError(
        f"{net_file}: the routes never share a lane (AV {tuple(ego_route)!r}, "
        f"HV {tuple(human_route)!r}): there is no merge point"
    )


def _unit(a: Point, b: Point) -> Point:
    d = math.dist(a, b)
    return ((b[0] - a[0]) / d, (b[1] - a[1]) / d) if d > 0 else (0.0, 0.0)


def _passage_hits(
    net: sumolib.net.Net, a_spans: Sequence[LaneSpan], b_spans: Sequence[LaneSpan]
) -> list[tuple[float, float, Point, Point, Point, LaneSpan, LaneSpan]]:
    """Centerline meetings of two lists of internal lanes: ``(s_a, s_b, point, dir_a,
    dir_b, span_a, span_b)``."""
    hits = []
    for span_a in a_spans:
        segs_a = _lane_segments(net.getLane(span_a.lane_id), span_a.start_m)
        for span_b in b_spans:
            segs_b = _lane_segments(net.getLane(span_b.lane_id), span_b.start_m)
            for a1, a2, sa, dsa in segs_a:
                for b1, b2, sb, dsb in segs_b:
                    hit = _segment_intersection(a1, a2, b1, b2)
                    if hit is None:
                        continue
                    t, u = hit
                    point = (a1[0] + t * (a2[0] - a1[0]), a1[1] + t * (a2[1] - a1[1]))
                    hits.append(
                        (
                            sa + t * dsa,
                            sb + u * dsb,
                            point,
                            _unit(a1, a2),
                            _unit(b1, b2),
                            span_a,
                            span_b,
                        )
                    )
    return sorted(hits, key=lambda h: h[0])


def find_crossing(
    net_file: Path | str, ego_route: Sequence[str], human_route: Sequence[str]
) -> Crossing:
    """The conflict zone where two routes cross: first crossing of their internal lanes.

    Centerline meetings are found as by :func:`conflict_point`, per junction both routes
    pass; the first one along the AV's route is the crossing. Its zone along each route is
    the route's passage through that junction, covering the overlap interval (formula in
    :class:`Crossing`).

    Args:
        net_file: Path to a ``.net.xml`` file.
        ego_route: the AV's edges.
        human_route: the HV's edges.

    Returns:
        The crossing with its zone along each route [m].

    Raises:
        ValueError: the routes never cross (e.g. parallel streets), share a lane (a merge,
            or a second meeting the crossing kind does not handle), cross at more than one
            junction, or cross flatter than :data:`MIN_CROSSING_ANGLE_DEG`.
    """
    ego = route_path(net_file, ego_route)
    human = route_path(net_file, human_route)
    human_lanes = {span.lane_id: span for span in human.lanes}
    shared = [span for span in ego.lanes if span.lane_id in human_lanes]
    if shared:
        first = shared[0]
        raise ValueError(
            f"{net_file}: the routes share lane {first.lane_id!r} (from {_show(first.start_m)} "
            f"on the AV's route, {_show(human_lanes[first.lane_id].start_m)} on the HV's): "
            "that is a merge (decision kind 'driver_type'), not a crossing"
        )
    net = read_net(net_file)
    human_passages = {p.junction_id: p for p in human.passages}
    found: list[tuple[Passage, Passage, tuple[Any, ...]]] = []
    for passage in ego.passages:
        other = human_passages.get(passage.junction_id)
        if other is None:
            continue
        a_spans = [s for s in ego.lanes if s.lane_id in passage.internal_lanes]
        b_spans = [s for s in human.lanes if s.lane_id in other.internal_lanes]
        hits = _passage_hits(net, a_spans, b_spans)
        if hits:
            found.append((passage, other, hits[0]))
    if not found:
        common = sorted(set(human_passages) & {p.junction_id for p in ego.passages})
        where = (
            f"they pass junction(s) {', '.join(common)} without their lanes crossing"
            if common
            else "they pass no common junction"
        )
        raise ValueError(
            f"{net_file}: the routes never cross (AV {tuple(ego_route)!r}, HV "
            f"{tuple(human_route)!r}): {where}; there is no crossing zone"
        )
    if len(found) > 1:
        junctions = ", ".join(p.junction_id for p, _, _ in found)
        raise ValueError(
            f"{net_file}: the routes cross at {len(found)} junctions ({junctions}); the "
            "crossing kind handles one crossing per pair of routes"
        )
    passage, other, (s_a, s_b, point, dir_a, dir_b, span_a, span_b) = found[0]
    sin = abs(dir_a[0] * dir_b[1] - dir_a[1] * dir_b[0])
    cos = abs(dir_a[0] * dir_b[0] + dir_a[1] * dir_b[1])
    angle = math.degrees(math.atan2(sin, cos))
    if angle < MIN_CROSSING_ANGLE_DEG:
        raise ValueError(
            f"{net_file}: the routes' lanes {span_a.lane_id!r} and {span_b.lane_id!r} meet at "
            f"{angle:.1f} deg in junction {passage.junction_id!r} (below "
            f"{MIN_CROSSING_ANGLE_DEG:g} deg): that is a merge, not a crossing"
        )
    h_a = (span_b.width_m / 2 + span_a.width_m / 2 * cos) / sin
    h_b = (span_a.width_m / 2 + span_b.width_m / 2 * cos) / sin
    return Crossing(
        junction_id=passage.junction_id,
        x_m=point[0],
        y_m=point[1],
        angle_deg=angle,
        ego_lane=span_a.lane_id,
        human_lane=span_b.lane_id,
        ego_entry_m=min(passage.entry_m, s_a - h_a),
        ego_exit_m=max(passage.exit_m, s_a + h_a),
        human_entry_m=min(other.entry_m, s_b - h_b),
        human_exit_m=max(other.exit_m, s_b + h_b),
        ego_overlap_m=(s_a - h_a, s_a + h_a),
        human_overlap_m=(s_b - h_b, s_b + h_b),
    )


def find_signal(net_file: Path | str, ego_route: Sequence[str]) -> Signal:
    """The first traffic-light-controlled junction on a route and its stop line.

    Args:
        net_file: Path to a ``.net.xml`` file.
        ego_route: the AV's edges.

    Returns:
        The light, its junction and the path length of the stop line (end of the incoming
        lane) [m].

    Raises:
        ValueError: no connection on the route is controlled by a traffic light.
    """
    path = route_path(net_file, ego_route)
    for passage in path.passages:
        if passage.tls_id:
            return Signal(
                passage.tls_id,
                passage.junction_id,
                passage.entry_m,
                passage.incoming_lane,
                passage.link_index,
            )
    junctions = ", ".join(f"{p.junction_id} ({p.junction_type})" for p in path.passages)
    raise ValueError(
        f"{net_file}: route {tuple(ego_route)!r} passes no traffic light "
        f"(junctions: {junctions or 'none'})"
    )


# --------------------------------------------------------------------------------------
# Summaries


def _shipped_routes_for(net_file: Path | str) -> dict[str, tuple[str, ...]]:
    """Shipped routes of the network named like the file (``merge.net.xml`` -> ``merge``)."""
    return SHIPPED_ROUTES.get(Path(net_file).name.removesuffix(".net.xml"), {})


def network_summary(
    net_file: Path | str, routes: dict[str, Sequence[str]] | None = None
) -> dict[str, Any]:
    """Stable, JSON-serialisable description of a network for comparisons.

    Args:
        net_file: Path to a ``.net.xml`` file.
        routes: Routes to describe (role -> edges). Defaults to the :data:`SHIPPED_ROUTES`
            of the network named like the file stem (``<name>.net.xml``), or none.

    Returns:
        A dict with keys ``"edges"`` (edge id -> ``{"function", "length_m"}``, internal edges
        included, lengths of lane 0 [m]), ``"junctions"`` (id -> ``{"type"}``),
        ``"traffic_lights"`` (id -> ``{"links", "programs"}``, programs as phase lists with
        ``duration_s`` [s] and ``state``), ``"routes"`` (role ->
        :class:`RouteGeometry` as a dict for two-edge routes, else the lanes and passages
        of :func:`route_path`) and ``"conflicts"`` (``"roleA/roleB"`` ->
        :class:`ConflictPoint` as a dict, or None, for two two-edge routes; else
        ``{"merge": ..., "crossing": ...}``, each the finder's result as a dict or None).
    """
    net = read_net(net_file)
    if routes is None:
        routes = _shipped_routes_for(net_file)
    edges = {
        e.getID(): {"function": e.getFunction(), "length_m": e.getLanes()[0].getLength()}
        for e in sorted(net.getEdges(withInternal=True), key=lambda e: e.getID())
    }
    junctions = {
        n.getID(): {"type": n.getType()} for n in sorted(net.getNodes(), key=lambda n: n.getID())
    }
    tls = {
        t.getID(): {
            "links": len(t.getLinks()),
            "programs": {
                program_id: [
                    {"duration_s": float(phase.duration), "state": phase.state}
                    for phase in program.getPhases()
                ]
                for program_id, program in sorted(t.getPrograms().items())
            },
        }
        for t in sorted(net.getTrafficLights(), key=lambda t: t.getID())
    }
    route_summary: dict[str, Any] = {}
    for role in sorted(routes):
        if len(routes[role]) != 2:  # any length: lanes and passages of the lane rule
            route_summary[role] = _path_summary(route_path(net_file, routes[role]))
            continue
        geometry = asdict(route_geometry(net_file, routes[role]))
        geometry["edges"] = list(geometry["edges"])
        geometry["internal_lanes"] = list(route_internal_lanes(net_file, routes[role]))
        route_summary[role] = geometry
    conflicts: dict[str, Any] = {}
    for role_a, role_b in itertools.combinations(sorted(routes), 2):
        route_a, route_b = routes[role_a], routes[role_b]
        if len(route_a) == 2 and len(route_b) == 2:
            point = conflict_point(net_file, route_a, route_b)
            conflicts[f"{role_a}/{role_b}"] = None if point is None else asdict(point)
            continue
        found: dict[str, Any] = {}
        for kind, finder in (("merge", find_merge), ("crossing", find_crossing)):
            try:
                found[kind] = asdict(finder(net_file, route_a, route_b))
            except ValueError:  # the reason names the file: not comparable across builds
                found[kind] = None
        conflicts[f"{role_a}/{role_b}"] = found
    return {
        "edges": edges,
        "junctions": junctions,
        "traffic_lights": tls,
        "routes": route_summary,
        "conflicts": conflicts,
    }


def _path_summary(path: RoutePath) -> dict[str, Any]:
    """A :class:`RoutePath` as plain lists and dicts."""
    return {
        "edges": list(path.edges),
        "length_m": path.length_m,
        "depart_lane": path.depart_lane,
        "lanes": [[span.lane_id, span.start_m, span.end_m] for span in path.lanes],
        "passages": [
            {
                "junction_id": p.junction_id,
                "junction_type": p.junction_type,
                "entry_m": p.entry_m,
                "exit_m": p.exit_m,
                "tls_id": p.tls_id,
            }
            for p in path.passages
        ],
    }


def summary_differences(
    expected: Any, actual: Any, tol_m: float = LENGTH_TOLERANCE_M, path: str = ""
) -> list[str]:
    """Differences between two :func:`network_summary` results.

    Floats are compared with an absolute tolerance, everything else exactly.

    Args:
        expected: Reference summary (e.g. of the committed network).
        actual: Summary to check (e.g. of a fresh rebuild).
        tol_m: Absolute tolerance on floating-point values (lengths, coordinates) [m].
        path: Key path prefix used in the messages.

    Returns:
        Human-readable difference messages; empty if the summaries agree.
    """
    where = path or "<summary>"
    if isinstance(expected, dict) and isinstance(actual, dict):
        diffs: list[str] = []
        for key in sorted(set(expected) | set(actual), key=str):
            sub = f"{path}.{key}" if path else str(key)
            if key not in actual:
                diffs.append(f"{sub}: missing (expected {expected[key]!r})")
            elif key not in expected:
                diffs.append(f"{sub}: unexpected (got {actual[key]!r})")
            else:
                diffs.extend(summary_differences(expected[key], actual[key], tol_m, sub))
        return diffs
    if isinstance(expected, (list, tuple)) and isinstance(actual, (list, tuple)):
        if len(expected) != len(actual):
            return [f"{where}: expected {list(expected)!r}, got {list(actual)!r}"]
        diffs = []
        for i, (e, a) in enumerate(zip(expected, actual, strict=True)):
            diffs.extend(summary_differences(e, a, tol_m, f"{path}[{i}]"))
        return diffs
    numeric = (int, float)
    if (
        isinstance(expected, numeric)
        and isinstance(actual, numeric)
        and not isinstance(expected, bool)
        and not isinstance(actual, bool)
        and (isinstance(expected, float) or isinstance(actual, float))
    ):
        if abs(expected - actual) > tol_m:
            return [
                f"{where}: expected {expected:.4f}, got {actual:.4f} "
                f"(|diff| {abs(expected - actual):.4f} > {tol_m:g})"
            ]
        return []
    if expected != actual:
        return [f"{where}: expected {expected!r}, got {actual!r}"]
    return []
