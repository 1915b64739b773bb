"""Safety and performance measures of an episode, on positions ``xi`` (pure functions).

SUMO registers no collisions at unregulated junctions, so safety is our own check, the
gap each conflict kind derives from its safety rule (:mod:`sumo_branch.kinds.safety`):

- merge: after the merge point both vehicles share one lane. The bumper gap of the
  follower to the leader, ``xi_lead - L_lead - xi_follow``, counts once the follower's
  front is on the shared lane (``xi_follow >= 0``); a negative gap there is a collision.
- intersection: each vehicle occupies ``[xi - L, xi]``; its "distance outside" the
  conflict zone ``[0, Z]`` is ``max(-xi, xi - L - Z)`` (negative inside). The pair's gap
  is the larger of the two; a negative gap means both are inside the zone: a collision.
- traffic light: passing the stop line (``xi`` crossing 0) while red is a violation.
"""

from __future__ import annotations

import math

import numpy as np

from .kinds.base import PairGeometry
from .kinds.crossing import CrossingKind
from .kinds.merge import MergeKind


def merge_gap_m(xi_a: float, length_a: float, xi_h: float, length_h: float) -> float | None:
    """Bumper gap on the shared lane [m], or ``None`` while the follower is not on it.

    The merge kind's rule (:meth:`~sumo_branch.kinds.safety.YieldRule.gap_m`).
    """
    geometry = PairGeometry(ego_length_m=length_a, ego_zone_m=0.0, human_length_m=length_h)
    return MergeKind().gap_m(geometry, xi_a, xi_h)


def outside_zone_m(xi: float, length: float, zone_length: float) -> float:
    """Distance of a vehicle from occupying the zone ``[0, zone_length]`` [m] (< 0 inside)."""
    return max(-xi, xi - length - zone_length)


def zone_gap_m(
    xi_a: float,
    length_a: float,
    zone_a: float,
    xi_h: float,
    length_h: float,
    zone_h: float,
) -> float:
    """Intersection gap [m]: negative iff both vehicles are inside their conflict zones.

    The crossing kind's rule: ``max(outside_A, outside_H)`` of :func:`outside_zone_m`.
    """
    geometry = PairGeometry(length_a, zone_a, length_h, zone_h)
    gap = CrossingKind().gap_m(geometry, xi_a, xi_h)
    assert gap is not None
    return gap


def crossed_on_red(xi_before: float, xi_after: float, red: bool) -> bool:
    """Whether a step from ``xi_before`` to ``xi_after`` passed the stop line on red."""
    return red and xi_before < 0.0 <= xi_after


def first_time_reaching(t_s: np.ndarray, xi_m: np.ndarray, goal_xi_m: float) -> float:
    """First time [s] the position reaches ``goal_xi_m``, linearly interpolated (nan: never)."""
    reached = np.nonzero(xi_m >= goal_xi_m)[0]
    if reached.size == 0:
        return math.nan
    k = int(reached[0])
    if k == 0:
        return float(t_s[0])
    x0, x1 = xi_m[k - 1], xi_m[k]
    fraction = (goal_xi_m - x0) / (x1 - x0) if x1 > x0 else 1.0
    return float(t_s[k - 1] + fraction * (t_s[k] - t_s[k - 1]))


def percentiles_ms(samples: list[float]) -> dict[str, float | None]:
    """``median``, ``p95`` and ``max`` of solve times [ms] (``None`` without samples)."""
    if not samples:
        return {"median": None, "p95": None, "max": None}
    values = np.asarray(samples, dtype=float)
    return {
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
        "max": float(values.max()),
    }
