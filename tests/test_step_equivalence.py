"""One SUMO step equals one model step: the prediction model and SUMO integrate alike."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_branch.cosim import run_episode
from sumo_branch.models import vehicle
from sumo_branch.scenario import load_scenario
from tests.conftest import ScriptedPlanner

pytestmark = pytest.mark.sumo


def _profile(t: float) -> float:
    """Accelerate, cruise, brake hard, then come to rest (exercises no_reverse)."""
    if t < 2.0:
        return 1.5
    if t < 3.0:
        return 0.0
    return -6.0


def test_sumo_step_equals_model_step_for_the_av_and_the_hv() -> None:
    scenario = load_scenario("intersection", **{"planner.period_s": 0.1})
    result = run_episode(scenario, ScriptedPlanner(_profile), seed=3, stop_at_s=6.0)
    r = result.records
    dt = scenario.settings.step_s
    assert r["ego_v_mps"].iloc[-1] == 0.0  # it did come to rest
    for prefix in ("ego_xi_m", "human_xi_m"):
        speed = prefix.replace("xi_m", "v_mps")
        accel = prefix.replace("xi_m", "u_mps2")
        s_next, v_next = vehicle.step(
            r[prefix].to_numpy()[:-1], r[speed].to_numpy()[:-1], r[accel].to_numpy()[:-1], dt
        )
        # measured <= 2.8e-14 m; an Euler step would be off by u dt^2 / 2 = 7.5e-3 m at 1.5 m/s^2
        np.testing.assert_allclose(r[prefix].to_numpy()[1:], s_next, atol=1e-6)
        # measured 0 m/s: SUMO is given setSpeed(v + u dt) and applies it as is
        np.testing.assert_allclose(r[speed].to_numpy()[1:], v_next, atol=1e-9)


def test_two_sumo_steps_equal_one_model_step_of_twice_the_length() -> None:
    scenario = load_scenario("merge", **{"planner.period_s": 0.2})
    result = run_episode(scenario, ScriptedPlanner(_profile), seed=0, stop_at_s=3.0)
    r = result.records.iloc[::2].reset_index(drop=True)  # the planner's 0.2 s grid
    s_next, v_next = vehicle.step(
        r["ego_xi_m"].to_numpy()[:-1],
        r["ego_v_mps"].to_numpy()[:-1],
        r["ego_u_mps2"].to_numpy()[:-1],
        0.2,
    )
    # measured <= 1.4e-14 m and 0 m/s; Euler at 0.2 s would be off by 1.5 * 0.2^2 / 2 = 0.03 m
    np.testing.assert_allclose(r["ego_xi_m"].to_numpy()[1:], s_next, atol=1e-6)
    np.testing.assert_allclose(r["ego_v_mps"].to_numpy()[1:], v_next, atol=1e-9)
