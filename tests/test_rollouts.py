"""The compiled blind rollout against the simulator's float loop, bit for bit."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sumo_branch.models.humans import DriverParams, HumanPolicy, PolicyKind, policy_acceleration
from sumo_branch.models.vehicle import step
from sumo_branch.planners.mpc.rollouts import blind_rollout

ABSENT_XI_M = -1.0e3


def float_loop(xi0, v0, present, drivers, before, after, mask, ahead_of, dt_s):
    """The rollout as the simulator's models compute it on Python floats."""
    n, h = mask.shape
    xi, v = list(xi0), list(v0)
    xs, vs, us = [list(xi)], [list(v)], []
    for k in range(n):
        u = [0.0] * h
        for i in range(h):
            if not present[i]:
                continue
            j = ahead_of[i]
            lead = (xi[j], v[j]) if j >= 0 and present[j] else None
            policy = before[i] if mask[k, i] else after[i]
            u[i] = float(
                policy_acceleration(policy, drivers[i], xi[i], v[i], 0.0, 0.0, dt_s, hv_ahead=lead)
            )
        for i in range(h):
            if present[i]:
                xi[i], v[i] = step(xi[i], v[i], u[i], dt_s)
        us.append(u)
        xs.append(list(xi))
        vs.append(list(v))
    return np.array(xs), np.array(vs), np.array(us)


def random_case(rng: np.random.Generator, h_n: int, n_steps: int):
    xi0 = list(rng.uniform(-80.0, 10.0, h_n))
    v0 = list(rng.uniform(0.0, 15.0, h_n))
    present = [bool(p) for p in rng.random(h_n) > 0.15]
    for i in range(h_n):
        if not present[i]:
            xi0[i], v0[i] = ABSENT_XI_M, 0.0
    drivers = [
        DriverParams(
            k_v=float(rng.uniform(0.3, 1.0)),
            k_d=float(rng.uniform(0.1, 0.4)),
            d_ref_m=float(rng.uniform(8.0, 15.0)),
            accel_max_mps2=float(rng.uniform(1.5, 3.0)),
            brake_limit_mps2=float(rng.uniform(2.0, 5.0)),
            safe_distance_m=float(rng.uniform(5.0, 9.0)),
        )
        for _ in range(h_n)
    ]
    before = [
        HumanPolicy("before", PolicyKind.TRACK, float(rng.uniform(5.0, 15.0))) for _ in range(h_n)
    ]
    after = [
        HumanPolicy(
            "after",
            PolicyKind(rng.choice([k.value for k in PolicyKind])),
            float(rng.uniform(5.0, 15.0)),
            float(rng.uniform(-20.0, -2.0)),
            float(rng.choice([0.5, 0.1])),
        )
        for _ in range(h_n)
    ]
    k_branch = rng.integers(0, n_steps + 1, h_n)
    mask = (np.arange(n_steps)[:, None] < k_branch[None, :]).astype(float)
    order = [int(i) for i in rng.permutation(h_n)]
    ahead_of = [-1] * h_n
    for leader, follower in itertools.pairwise(order):
        if rng.random() < 0.8:
            ahead_of[follower] = leader
    return xi0, v0, present, drivers, before, after, mask, ahead_of, 0.2


@pytest.mark.parametrize("h_n", [1, 2, 3, 5])
def test_the_compiled_rollout_is_the_float_loop_bit_for_bit(h_n: int) -> None:
    """Random states, drivers, policies (stop, track, follow), branching steps, lanes and
    absent HVs: every position, speed and input equal to the last bit."""
    rng = np.random.default_rng(h_n)
    stops = leads = 0
    for _ in range(40):
        case = random_case(rng, h_n, 40)
        xs, vs, us = float_loop(*case)
        rolled = blind_rollout(*case)
        np.testing.assert_array_equal(rolled.xi_m, xs)
        np.testing.assert_array_equal(rolled.v_mps, vs)
        np.testing.assert_array_equal(rolled.u_mps2, us)
        stops += sum(p.kind is PolicyKind.STOP for p in case[5])
        leads += sum(j >= 0 for j in case[7])
    assert stops > 0 and (h_n == 1 or leads > 0)  # the cases exercise both switches


def test_one_step_by_hand() -> None:
    """Velocity tracking from 10 m/s towards 12 m/s, and a follower capped by the gap."""
    driver = DriverParams(k_v=0.5, k_d=0.2, d_ref_m=12.0, accel_max_mps2=2.5)
    track = HumanPolicy("keep", PolicyKind.TRACK, v_ref_mps=12.0)
    rolled = blind_rollout(
        [0.0, -8.0],
        [10.0, 10.0],
        [True, True],
        [driver, driver],
        [track, track],
        [track, track],
        np.ones((1, 2)),
        [-1, 0],
        0.2,
    )
    # leader: u = 0.5 (12 - 10) = 1.0; v+ = 10.2, xi+ = 0.2 (10 + 10.2) / 2 = 2.02
    assert rolled.u_mps2[0, 0] == pytest.approx(1.0)
    assert rolled.v_mps[1, 0] == pytest.approx(10.2)
    assert rolled.xi_m[1, 0] == pytest.approx(2.02)
    # follower 8 m behind: gap keeping 0.5 (10 - 10) + 0.2 (8 - 12) = -0.8 < 1.0
    assert rolled.u_mps2[0, 1] <= -0.8 + 1e-12


def test_an_absent_hv_stays_put_and_leads_nobody() -> None:
    driver = DriverParams()
    track = HumanPolicy("keep", PolicyKind.TRACK, v_ref_mps=12.0)
    rolled = blind_rollout(
        [ABSENT_XI_M, -30.0],
        [0.0, 10.0],
        [False, True],
        [driver, driver],
        [track, track],
        [track, track],
        np.ones((5, 2)),
        [-1, 0],
        0.2,
    )
    assert np.all(rolled.xi_m[:, 0] == ABSENT_XI_M) and np.all(rolled.u_mps2[:, 0] == 0.0)
    # the follower tracks its reference as if alone (the absent HV 970 m ahead ignored)
    alone = blind_rollout(
        [-30.0], [10.0], [True], [driver], [track], [track], np.ones((5, 1)), [-1], 0.2
    )
    np.testing.assert_array_equal(rolled.xi_m[:, 1], alone.xi_m[:, 0])
