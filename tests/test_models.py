"""Pure models against hand computations, on floats and on CasADi symbols."""

from __future__ import annotations

import math

import casadi as ca
import pytest

from sumo_branch.models import decision, humans, vehicle
from sumo_branch.models.cost import CostWeights, stage_cost
from sumo_branch.models.humans import DriverParams, HumanPolicy, PolicyKind

PARAMS = DriverParams(k_v=0.5, k_d=0.25, d_ref_m=10.0, accel_max_mps2=2.0, brake_limit_mps2=3.0)
DT = 0.1


def test_ballistic_step_by_hand() -> None:
    s, v = vehicle.step(10.0, 8.0, 2.0, 0.5)
    assert v == pytest.approx(9.0)
    assert s == pytest.approx(10.0 + (8.0 + 9.0) / 2 * 0.5)


def test_ballistic_steps_compose_for_constant_input() -> None:
    s, v = 0.0, 5.0
    for _ in range(4):
        s, v = vehicle.step(s, v, -1.5, 0.05)
    s_once, v_once = vehicle.step(0.0, 5.0, -1.5, 0.2)
    # equal in exact arithmetic; measured 0 m and 9e-16 m/s apart (round-off of 4 steps)
    assert (s, v) == pytest.approx((s_once, v_once), abs=1e-12)


def test_no_reverse_limits_braking_at_standstill() -> None:
    assert vehicle.no_reverse(0.2, -5.0, DT) == pytest.approx(-0.2 / DT)  # max(-5, -v/dt) = -2
    assert vehicle.no_reverse(0.0, -5.0, DT) == pytest.approx(0.0)  # -v/dt = 0
    assert vehicle.no_reverse(3.0, -5.0, DT) == pytest.approx(-5.0)  # -v/dt = -30 < -5


def test_velocity_tracking_by_hand() -> None:
    assert humans.velocity_tracking(8.0, 12.0, PARAMS) == pytest.approx(0.5 * 4.0)
    assert humans.velocity_tracking(14.0, 12.0, PARAMS) == pytest.approx(0.5 * -2.0)


def test_vehicle_following_close_leader_dominates() -> None:
    # gap 6 m, leader 2 m/s slower: 0.5 * (-2) + 0.25 * (6 - 10) = -2
    u = humans.vehicle_following(10.0, 12.0, 6.0, 8.0, PARAMS)
    assert u == pytest.approx(-2.0)


def test_vehicle_following_far_leader_is_velocity_tracking() -> None:
    # A far-away vehicle ahead does not make the driver accelerate past its reference.
    u = humans.vehicle_following(10.0, 12.0, 500.0, 10.0, PARAMS)
    assert u == pytest.approx(humans.velocity_tracking(10.0, 12.0, PARAMS))


def test_policy_bounds_courtesy_limit_and_accel() -> None:
    follow = HumanPolicy("keep", PolicyKind.FOLLOW, v_ref_mps=12.0)
    # AV just ahead and much slower: raw -0.5*10 + 0.25*(2-10) = -7, limited to -3
    u = humans.policy_acceleration(follow, PARAMS, 0.0, 12.0, 2.0, 2.0, DT, av_ahead=True)
    assert u == pytest.approx(-3.0)
    # AV behind: the follow policy ignores it and tracks: 0.5 * (12 - 12) = 0
    u = humans.policy_acceleration(follow, PARAMS, 0.0, 12.0, -2.0, 2.0, DT, av_ahead=False)
    assert u == pytest.approx(0.0)
    # Far below reference: raw 0.5 * 12 = 6, limited to accel_max = 2
    u = humans.policy_acceleration(follow, PARAMS, 0.0, 0.0, -50.0, 0.0, DT)
    assert u == pytest.approx(2.0)


def test_stop_policy_by_hand_and_at_standstill() -> None:
    stop = HumanPolicy("stop", PolicyKind.STOP, xi_stop_m=-2.0)
    # 10 m/s, 25 m before the stop point: v^2 / (2 d) = 100 / 50 = 2
    u = humans.policy_acceleration(stop, PARAMS, -27.0, 10.0, 0.0, 0.0, DT)
    assert u == pytest.approx(-2.0)
    # v -> 0 at the line: finite, and never reverses
    u = humans.policy_acceleration(stop, PARAMS, -2.0, 0.0, 0.0, 0.0, DT)
    assert u == pytest.approx(0.0)
    u = humans.policy_acceleration(stop, PARAMS, -2.0, 0.05, 0.0, 0.0, DT)
    assert -0.05 / DT <= u <= 0.0  # no_reverse's floor -v/dt = -0.5; measured -0.0025 m/s^2


def test_policy_symbolic_equals_float() -> None:
    follow = HumanPolicy("keep", PolicyKind.FOLLOW, v_ref_mps=12.0)
    xh, vh, xa, va = ca.SX.sym("xh"), ca.SX.sym("vh"), ca.SX.sym("xa"), ca.SX.sym("va")
    expr = humans.policy_acceleration(follow, PARAMS, xh, vh, xa, va, DT, av_ahead=xa >= xh)
    f = ca.Function("u", [xh, vh, xa, va], [expr])
    for state in [(-30.0, 11.0, -20.0, 9.0), (-30.0, 11.0, -40.0, 9.0), (0.0, 0.3, 4.0, 0.0)]:
        xh_f, vh_f, xa_f, va_f = state
        expected = humans.policy_acceleration(
            follow, PARAMS, xh_f, vh_f, xa_f, va_f, DT, av_ahead=xa_f >= xh_f
        )
        assert float(f(*state)) == pytest.approx(expected, abs=1e-12)  # measured 0 apart


DP = decision.DecisionParams(
    a_per_s=1.0,
    b_per_s=-1.0,
    w=0.7,
    accel_max_mps2=2.0,
    decel_max_mps2=4.0,
    v_limit_mps=15.0,
    v_eps_mps=0.5,
)


def test_time_to_cover_by_hand() -> None:
    # reaches the limit: from 10 m/s at 2 m/s^2 to 15 m/s takes 2.5 s over 31.25 m
    assert decision.time_to_cover(31.25, 10.0, 2.0, 15.0) == pytest.approx(2.5)
    assert decision.time_to_cover(61.25, 10.0, 2.0, 15.0) == pytest.approx(4.5)
    # does not reach it: 10 t + t^2 = 11 -> t = 1
    assert decision.time_to_cover(11.0, 10.0, 2.0, 15.0) == pytest.approx(1.0)
    # from standstill: t^2 = 16 -> t = 4
    assert decision.time_to_cover(16.0, 0.0, 2.0, 15.0) == pytest.approx(4.0)


def test_ct_stop_by_hand_and_as_v_goes_to_zero() -> None:
    # d = 40, v = 10: (40 - 100/8) / sqrt(100 + 0.25)
    assert decision.ct_stop(40.0, 10.0, DP) == pytest.approx(27.5 / math.sqrt(100.25))
    # standing HV: finite, large (it has all the time it wants to stop): 40 / sqrt(0 + 0.25)
    assert decision.ct_stop(40.0, 0.0, DP) == pytest.approx(40.0 / 0.5)


def test_ct_cross_by_hand() -> None:
    # AV 50 m away at 10 m/s: 50/sqrt(100.25); HV must cover 11 m from 10 m/s: 1 s
    expected = 50.0 / math.sqrt(100.25) - 1.0
    assert decision.ct_cross(50.0, 10.0, 11.0, 10.0, DP) == pytest.approx(expected)


def test_p_cross_by_hand() -> None:
    ct_c = 50.0 / math.sqrt(100.25) - 1.0
    ct_s = 27.5 / math.sqrt(100.25)
    expected = 0.7 / (1 + math.exp(-ct_c)) + 0.3 / (1 + math.exp(ct_s))
    assert decision.p_cross(50.0, 10.0, 40.0, 11.0, 10.0, DP) == pytest.approx(expected)


def test_p_cross_limits() -> None:
    # Standing AV far away: the HV almost surely crosses (up to the stop affordance).
    far = decision.p_cross(500.0, 0.0, 40.0, 58.0, 10.0, DP)
    assert far == pytest.approx(0.7 + 0.3 / (1 + math.exp(decision.ct_stop(40.0, 10.0, DP))))
    # AV arriving right now at speed: crossing unlikely.
    close = decision.p_cross(5.0, 15.0, 40.0, 58.0, 10.0, DP)
    # CT_cross = 0.33 - 4.28 = -3.95 s, CT_stop = 2.75 s: 0.7 sig(-3.95) + 0.3 sig(-2.75) = 0.031
    assert close < 0.1
    # HV that can no longer stop (CT_stop < 0) and AV far: crossing almost sure.
    committed = decision.p_cross(500.0, 0.0, 5.0, 23.0, 14.0, DP)
    ct_s = (5.0 - 14.0**2 / 8.0) / math.sqrt(14.0**2 + 0.25)
    assert ct_s < 0.0
    # CT_cross = 500 / 0.5 - 1.55 = 998.45 s: its sigmoid is 1 - e^-998, 1.0 in double precision
    assert committed == pytest.approx(0.7 + 0.3 / (1 + math.exp(ct_s)), abs=1e-12)
    assert committed > 0.9  # 0.7 + 0.3 sig(1.39) = 0.940; any CT_stop < 0 gives > 0.85
    for value in (far, close, committed):
        assert 0.0 <= value <= 1.0


def test_p_cross_monotone_in_av_speed_and_differentiable() -> None:
    va = ca.SX.sym("va")
    p = decision.p_cross(45.0, va, 40.0, 58.0, 10.0, DP)
    f = ca.Function("p", [va], [p, ca.gradient(p, va)])
    values = [float(f(v)[0]) for v in (4.0, 8.0, 12.0, 16.0)]
    assert values == sorted(values, reverse=True)  # faster AV -> less crossing
    for v in (0.0, 4.0, 12.0):
        assert float(f(v)[1]) <= 0.0  # 0 at v = 0, where sqrt(v^2 + eps^2) is flat
        assert float(f(v)[0]) == pytest.approx(decision.p_cross(45.0, v, 40.0, 58.0, 10.0, DP))


def test_stage_cost_by_hand() -> None:
    w = CostWeights(q_v=1.0, r_u=2.0, r_j=0.5)
    # dt 0.2: 0.2 * (1*(10-12)^2 + 2*1^2 + 0.5*((1-0)/0.2)^2) = 0.2 * (4 + 2 + 12.5)
    assert stage_cost(10.0, 1.0, 0.0, 12.0, w, 0.2) == pytest.approx(3.7)


def test_symbolic_sigmoid_stays_finite_far_out() -> None:
    x = ca.SX.sym("x")
    from sumo_branch.models.sym import sigmoid

    f = ca.Function("s", [x], [sigmoid(x), ca.gradient(sigmoid(x), x)])
    for value, expected in ((-2000.0, 0.0), (2000.0, 1.0), (0.3, sigmoid(0.3))):
        out, slope = (float(v) for v in f(value))
        assert out == pytest.approx(expected, abs=1e-12)  # measured 0 apart at all three
        assert math.isfinite(slope)
