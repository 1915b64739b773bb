"""The crossing's tube: the HV's departure from the belief, measured, and its margin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_branch.agents import HumanAgent
from sumo_branch.models.disturbance import DeviationTube, replayed_speed
from sumo_branch.models.humans import DriverParams, HumanPolicy, PolicyKind
from sumo_branch.models.vehicle import step
from sumo_branch.scenario import load_scenario

TRACK = HumanPolicy("cross", PolicyKind.TRACK, v_ref_mps=12.0)


def test_the_replay_by_hand() -> None:
    """Velocity tracking, K_v 0.6, from 10 m/s towards 12 over two steps of 0.1 s:
    1.2 m/s^2 (10.12 m/s), then 0.6 * 1.88 = 1.128 m/s^2 (10.2328 m/s)."""
    v = replayed_speed(TRACK, DriverParams(), -30.0, 10.0, -20.0, 10.0, 0.0, 2, 0.1)
    assert v == pytest.approx(10.2328, abs=1e-12)


def test_the_replay_is_the_simulators_hv() -> None:
    """The simulator's agent, stepped as the co-simulation steps it (the AV braking),
    ends where the replay says, for the intersection's policies."""
    scenario = load_scenario("intersection")
    human = scenario.humans[0]
    params = human.settings.driver.params()
    for policy in (human.policy_before, *human.policies):
        agent = HumanAgent(scenario, 0.5)
        agent.policy, agent.event = policy, object()  # decided: no switch inside
        xi_h, v_h, xi_a, v_a = -12.0, 9.0, -15.0, 11.0
        start = (xi_h, v_h, xi_a, v_a)
        for _ in range(4):
            u_h = agent.acceleration(0.0, xi_h, v_h, xi_a, v_a, 0.1)
            xi_h, v_h = step(xi_h, v_h, u_h, 0.1)
            xi_a, v_a = step(xi_a, v_a, -2.0, 0.1)
        replay = replayed_speed(policy, params, *start, -2.0, 4, 0.1)
        assert replay == pytest.approx(v_h, abs=1e-12), policy.name


def test_no_departure_no_tube() -> None:
    tube = DeviationTube(2.0, 0.1)
    for _ in range(12):
        tube.add(1e-9, 2)  # SUMO's arithmetic
    for early in (True, False):
        assert tube.sigma_mps2(early) == 0.0
        assert not np.any(tube.margins(np.array([0.2, 1.0, 5.0]), early))


def test_one_policy_switch_is_not_a_departure() -> None:
    """A switch inside a period leaves one residual: fewer than a quarter of the window."""
    tube = DeviationTube(2.0, 0.1, window=10)
    for r in [0.0] * 9 + [0.4]:
        tube.add(r, 2)
    assert tube.sigma_mps2(early=True) == 0.0


def test_the_noise_is_estimated_on_both_sides() -> None:
    """White noise of 0.5 m/s^2 per 0.1 s step, two steps per period: the speed
    residual is 0.1 * sqrt(2) * 0.5 * z; each side's estimate within 5 %."""
    rng = np.random.default_rng(3)
    tube = DeviationTube(2.0, 0.1, window=4000)
    for z in rng.normal(size=4000):
        tube.add(0.1 * math.sqrt(2.0) * 0.5 * z, 2)
    assert tube.sigma_mps2(early=True) == pytest.approx(0.5, rel=0.05)
    assert tube.sigma_mps2(early=False) == pytest.approx(0.5, rel=0.05)


def test_a_driver_that_is_only_slower_widens_only_the_late_tube() -> None:
    """Residuals all negative (the HV always behind its prediction): the AV waiting for
    it gets a tube, the AV passing ahead of it none."""
    tube = DeviationTube(2.0, 0.1, window=10)
    for r in np.linspace(-0.05, -0.15, 10):
        tube.add(float(r), 2)
    assert tube.sigma_mps2(early=True) == 0.0
    assert tube.sigma_mps2(early=False) > 0.0


def test_the_tube_by_hand() -> None:
    """kappa sigma sqrt(h t^3 / 3): 2 * 0.5 * sqrt(0.1 / 3) at 1 s, capped at 2 s."""
    tube = DeviationTube(2.0, 0.1, cap_s=2.0, window=4)
    r = 0.6744897501960817 * 0.1 * math.sqrt(2.0) * 0.5  # sigma = 0.5 exactly
    for sign in (1.0, 1.0, -1.0, -1.0):
        tube.add(sign * r, 2)
    for early in (True, False):
        margins = tube.margins(np.array([1.0, 2.0, 3.0]), early)
        assert margins[0] == pytest.approx(math.sqrt(0.1 / 3.0))
        assert margins[1] == pytest.approx(math.sqrt(0.8 / 3.0))
        assert margins[2] == margins[1]


def test_bad_tube_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="kappa"):
        DeviationTube(-1.0, 0.1)


@pytest.mark.slow
def test_the_joint_planner_measures_each_hv_and_changes_nothing_in_the_beliefs_world() -> None:
    """intersection_two_way (two HVs, the joint tree): with noise in the world both HVs'
    tubes open and change the AV's inputs; in the belief's world the episode is bit for
    bit the one without tubes."""
    from sumo_branch.cosim import run_episode
    from sumo_branch.planners import make_planner

    exhaustive = {"planner.deadline_ms": math.inf}  # no timing in the comparisons
    noise = {"world.humans.0.accel_noise_mps2": 0.5, "world.humans.1.accel_noise_mps2": 0.5}
    no_tube = {"planner.tube.kappa": 0.0}
    noisy = load_scenario("intersection_two_way", **noise, **exhaustive)
    planner = make_planner("branch", noisy)
    with_tube = run_episode(noisy, planner, seed=3, stop_at_s=8.0)
    while hasattr(planner, "inner"):  # the safety layer, the inference
        planner = planner.inner
    tubes = planner._tubes
    assert tubes.active
    assert all(t.sigma_mps2(early=True) > 0.0 for t in tubes.tubes)
    without = run_episode(
        load_scenario("intersection_two_way", **noise, **exhaustive, **no_tube),
        seed=3,
        stop_at_s=8.0,
    )
    assert not with_tube.records["ego_u_mps2"].equals(without.records["ego_u_mps2"])
    nominal = [
        run_episode(
            load_scenario("intersection_two_way", **exhaustive, **extra), seed=3, stop_at_s=6.0
        )
        for extra in ({}, no_tube)
    ]
    a, b = (r.records.drop(columns=["solve_ms"]) for r in nominal)
    assert a.equals(b)
