"""Route and junction geometry of the shipped SUMO networks, read with sumolib.

This module only reads ``.net.xml`` files (sumolib); it never starts SUMO and must not
import libsumo or traci, so planners and scenario loaders can use it without a running
simulation.

Path lengths follow SUMO's odometer (``vehicle.getDistance``): they are measured along lane
*lengths* (the ``length`` attribute of each lane, which is what SUMO's movement uses) from
position 0 of a route's first edge, through the internal junction lane(s), to the end of its
last edge.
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
    "RouteGeometry",
    "conflict_point",
    "network_summary",
    "read_net",
    "route_geometry",
    "route_internal_lanes",
    "summary_differences",
]

Point = tuple[float, float]

#: Routes used by the scenarios, per network name: role -> edge ids.
SHIPPED_ROUTES: dict[str, dict[str, tuple[str, ...]]] = {
    "merge": {"ego": ("av_in", "out"), "human": ("hv_in", "out")},
    "intersection": {"ego": ("av_in", "av_out"), "human": ("hv_in", "hv_out")},
    "traffic_light": {"ego": ("approach", "exit")},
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
        :class:`RouteGeometry` as a dict) and ``"conflicts"`` (``"roleA/roleB"`` ->
        :class:`ConflictPoint` as a dict, or None).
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
        geometry = asdict(route_geometry(net_file, routes[role]))
        geometry["edges"] = list(geometry["edges"])
        geometry["internal_lanes"] = list(route_internal_lanes(net_file, routes[role]))
        route_summary[role] = geometry
    conflicts: dict[str, Any] = {}
    for role_a, role_b in itertools.combinations(sorted(routes), 2):
        point = conflict_point(net_file, routes[role_a], routes[role_b])
        conflicts[f"{role_a}/{role_b}"] = None if point is None else asdict(point)
    return {
        "edges": edges,
        "junctions": junctions,
        "traffic_lights": tls,
        "routes": route_summary,
        "conflicts": conflicts,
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
