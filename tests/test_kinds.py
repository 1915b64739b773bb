"""Conflict kinds: the registry, and every consumer's form of the one safety rule.

Pure tests (no SUMO): each derived form is checked against the rule as the paper writes
it, on a grid of positions that crosses every boundary.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sumo_branch.kinds import AHEAD, BEHIND, NO_ORDER, PairGeometry, conflict_kind, kind_names
from sumo_branch.kinds.safety import FREE_M, Vehicle
from sumo_branch.scenario import load_scenario, shipped_scenarios

GEOMETRY = PairGeometry(
    ego_length_m=4.5, ego_zone_m=7.3, human_length_m=5.2, human_zone_m=6.1, d_safe_m=4.0
)
#: Positions from well before to well past every conflict point [m].
GRID_M = np.linspace(-30.0, 30.0, 121)


def paper_row(kind: str, order: str, branch: str, xa: float, xh: float) -> float | None:
    """The rules as written in the paper (and in the README)."""
    g = GEOMETRY
    if kind == "traffic_light":
        return xa + g.stop_offset_m if branch == "red" else None
    if kind == "driver_type":
        if order == AHEAD:
            return xh - max(0.0, xa - g.ego_length_m - g.d_safe_m)
        return xa - max(0.0, xh - g.human_length_m - g.d_safe_m)
    if order == AHEAD:
        return min(xh, g.ego_zone_m + g.ego_length_m - xa)
    return min(xa, g.human_zone_m + g.human_length_m - xh)


CASES = [
    ("driver_type", AHEAD, "keep"),
    ("driver_type", BEHIND, "keep"),
    ("crossing", AHEAD, "cross"),
    ("crossing", BEHIND, "stop"),
    ("traffic_light", NO_ORDER, "red"),
    ("traffic_light", NO_ORDER, "green"),
]


def test_every_shipped_scenario_has_a_registered_kind() -> None:
    assert set(kind_names()) == {"driver_type", "crossing", "traffic_light"}
    for name in shipped_scenarios():
        scenario = load_scenario(name)
        assert scenario.conflict_kind is conflict_kind(scenario.kind)
    with pytest.raises(ValueError, match="unknown conflict kind 'roundabout'"):
        conflict_kind("roundabout")


@pytest.mark.parametrize(("kind", "order", "branch"), CASES)
def test_rule_rows_are_the_paper_rows(kind: str, order: str, branch: str) -> None:
    rule = conflict_kind(kind).rule(GEOMETRY, order, branch)
    for xa, xh in itertools.product(GRID_M, GRID_M):
        expected = paper_row(kind, order, branch, xa, xh)
        if expected is None:
            assert rule is None
            return
        assert rule is not None
        assert rule.row(xa, xh) == expected  # the same operations: bit for bit
        # the fixed-HV form has the same feasible set, for any margin
        for margin in (0.0, 0.01):
            fixed = rule.row(xa, xh, fixed_margin=margin)
            assert (fixed + margin <= 0.0) == (expected + margin <= 0.0)


@pytest.mark.parametrize(("kind", "order", "branch"), CASES)
def test_av_bounds_are_the_rule_solved_for_the_av(kind: str, order: str, branch: str) -> None:
    rule = conflict_kind(kind).rule(GEOMETRY, order, branch)
    if rule is None:
        return
    tol, margin = 1e-6, 0.01
    lower, upper = rule.av_bounds(GRID_M, tol, margin)
    assert (lower == -FREE_M).all() or (upper == FREE_M).all()  # one side only
    for i, xh in enumerate(GRID_M):
        for xa in GRID_M:
            feasible = rule.row(xa, xh) + margin <= tol
            assert feasible == (lower[i] <= xa <= upper[i]), (xa, xh)


def test_terminal_rows_hold_on_the_stopping_point() -> None:
    brake = 4.0
    for kind, order, branch in CASES:
        rule = conflict_kind(kind).rule(GEOMETRY, order, branch)
        terminal = rule is not None and rule.terminal
        assert terminal == ((kind, order) == ("crossing", BEHIND) or branch == "red")
        if not terminal:
            continue
        assert rule.yielder is Vehicle.AV
        for xa, xh, v in itertools.product(GRID_M[::6], GRID_M[::6], (0.0, 5.0, 12.0)):
            stop = xa + v * v / (2.0 * brake)
            row = rule.terminal_row(xa, v, xh, brake)
            assert row == rule.row(stop, xh)
            bound = rule.terminal_bound(xh, 1e-6, 0.01)
            assert (row + 0.01 <= 1e-6) == (stop <= bound)


def test_gaps_are_the_collision_distances() -> None:
    g = GEOMETRY
    merge, crossing = conflict_kind("driver_type"), conflict_kind("crossing")
    for xa, xh in itertools.product(GRID_M, GRID_M):
        # shared lane: the follower's distance to the leader's rear, once on the lane
        lead, lead_length, follow = (
            (xa, g.ego_length_m, xh) if xa >= xh else (xh, g.human_length_m, xa)
        )
        expected = None if follow < 0.0 else lead - lead_length - follow
        assert merge.gap_m(g, xa, xh) == expected
        # crossing: one of the two is outside its zone
        outside_a = max(-xa, xa - g.ego_length_m - g.ego_zone_m)
        outside_h = max(-xh, xh - g.human_length_m - g.human_zone_m)
        assert crossing.gap_m(g, xa, xh) == max(outside_a, outside_h)
    assert conflict_kind("traffic_light").gap_m(g, 1.0, 2.0) is None


def test_gap_is_negative_exactly_where_the_collision_rule_fails() -> None:
    # Without the safety distance the rule of the order in effect is the collision test.
    g = PairGeometry(ego_length_m=4.5, ego_zone_m=7.3, human_length_m=5.2, human_zone_m=6.1)
    crossing = conflict_kind("crossing")
    for xa, xh in itertools.product(GRID_M, GRID_M):
        rows = [crossing.rule(g, order, None).row(xa, xh) for order in (AHEAD, BEHIND)]
        assert (crossing.gap_m(g, xa, xh) < 0.0) == (min(rows) > 0.0)


def test_world_reveal_defaults_to_the_planner_window_and_back() -> None:
    merge = load_scenario("merge")
    assert merge.settings.decision.reveal_after_s == 0.6
    assert merge.dt_obs_s == 0.6
    crossing = load_scenario("intersection", **{"decision.reveal_after_s": 1.0})
    assert crossing.settings.planner.dt_obs_s is None
    assert crossing.dt_obs_s == 1.0  # the planner believes the world unless told otherwise
    believed = crossing.with_overrides(**{"planner.dt_obs_s": 0.4})
    assert believed.dt_obs_s == 0.4
    assert load_scenario("traffic_light").dt_obs_s == 0.0  # the AV sees the colour itself
