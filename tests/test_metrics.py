"""Safety measures against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_branch.metrics import (
    crossed_on_red,
    first_time_reaching,
    merge_gap_m,
    outside_zone_m,
    percentiles_ms,
    zone_gap_m,
)


def test_merge_gap_only_counts_on_the_shared_lane() -> None:
    assert merge_gap_m(-3.0, 5.0, -1.0, 5.0) is None  # follower (AV) still on the ramp
    assert merge_gap_m(12.0, 5.0, 2.0, 5.0) == pytest.approx(5.0)  # AV leads: 12 - 5 - 2 = 5 m
    assert merge_gap_m(2.0, 5.0, 12.0, 5.0) == pytest.approx(5.0)  # HV leads: 12 - 5 - 2 = 5 m
    assert merge_gap_m(3.0, 5.0, 1.0, 5.0) == pytest.approx(-3.0)  # 3 - 5 - 1: collision


def test_zone_gap_negative_iff_both_inside() -> None:
    assert outside_zone_m(-4.0, 5.0, 10.0) == pytest.approx(4.0)  # 4 m before the zone
    assert outside_zone_m(3.0, 5.0, 10.0) == pytest.approx(-3.0)  # 3 m into the zone
    assert outside_zone_m(18.0, 5.0, 10.0) == pytest.approx(3.0)  # rear left it: 18 - 5 - 10
    assert zone_gap_m(3.0, 5.0, 10.0, 2.0, 5.0, 10.0) < 0.0  # both inside: max(-3, -2) = -2 m
    assert zone_gap_m(3.0, 5.0, 10.0, -1.0, 5.0, 10.0) == pytest.approx(1.0)  # HV 1 m before


def test_crossed_on_red() -> None:
    assert crossed_on_red(-0.1, 0.3, True)
    assert not crossed_on_red(-0.1, 0.3, False)
    assert not crossed_on_red(-1.0, -0.2, True)


def test_first_time_reaching_interpolates() -> None:
    t = np.array([0.0, 1.0, 2.0])
    xi = np.array([0.0, 10.0, 20.0])
    assert first_time_reaching(t, xi, 15.0) == pytest.approx(1.5)  # halfway from 10 to 20 m
    assert math.isnan(first_time_reaching(t, xi, 25.0))


def test_percentiles() -> None:
    stats = percentiles_ms([1.0, 2.0, 3.0, 4.0, 100.0])
    assert stats["median"] == 3.0 and stats["max"] == 100.0
    assert percentiles_ms([]) == {"median": None, "p95": None, "max": None}
