"""Several interacting HVs (issue 13): ``[[humans]]`` files, the HV-ahead term of the
policies, and the simulator driving a stream in which each HV follows what is ahead."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sumo_branch.cosim import decision_draw, decision_draws, run_episode
from sumo_branch.models.humans import (
    DriverParams,
    HumanPolicy,
    PolicyKind,
    gap_keeping,
    policy_acceleration,
    safe_following,
)
from sumo_branch.models.vehicle import step
from sumo_branch.scenario import SCENARIOS_DIR, ScenarioError, load_scenario
from tests.conftest import ScriptedPlanner

NETWORK = (SCENARIOS_DIR / "../networks/merge/merge.net.xml").resolve()

TWO_HUMANS = """
name = "two"
network = "NETWORK"
[ego]
route = ["av_in", "out"]
depart_pos_m = 214.0
depart_speed_mps = 12.0
v_ref_mps = 13.0
[[humans]]
route = ["hv_in", "out"]
depart_pos_m = 239.6
depart_speed_mps = 12.0
s_br_m = 259.6
v_ref_before_mps = 12.0
[[humans]]
id = "tail"
route = ["hv_in", "out"]
depart_pos_m = 219.6
depart_speed_mps = 12.0
s_br_m = S_BR
v_ref_before_mps = 12.0
[humans.driver]
d_ref_m = 10.0
[decision]
kind = "driver_type"
types = [{ name = "slow", v_ref_mps = 8.0, probability = 0.5 },
         { name = "fast", v_ref_mps = 16.0, probability = 0.5 }]
[planner]
name = "idm"
"""


def _write(tmp_path: Path, s_br: float = 259.6, text: str = TWO_HUMANS) -> Path:
    """The two-HV merge file with the tail's ``s_br`` [m]."""
    path = tmp_path / "two.toml"
    path.write_text(text.replace("NETWORK", str(NETWORK)).replace("S_BR", f"{s_br:g}"))
    return path


def test_humans_list_loads_with_ids_conflicts_and_own_settings(tmp_path: Path) -> None:
    scenario = load_scenario(_write(tmp_path))
    assert [h.vehicle_id for h in scenario.humans] == ["human", "tail"]
    first, tail = scenario.humans
    # one merge point: the same conflict for both, and the AV's along its own route
    assert first.conflict == tail.conflict == scenario.human_conflict
    assert first.ego_conflict == tail.ego_conflict == scenario.ego_conflict
    assert tail.settings.driver.d_ref_m == 10.0  # [humans.driver] is the last entry's
    assert first.settings.driver.d_ref_m == DriverParams.d_ref_m
    assert [p.name for p in tail.policies] == ["slow", "fast"]
    assert tail.xi_branch_m == pytest.approx(259.6 - tail.conflict.s_conflict_m)


def test_single_human_is_an_alias_of_the_first_entry(tmp_path: Path) -> None:
    merge = load_scenario("merge")
    assert merge.n_humans == 1 and merge.humans[0].vehicle_id == "human"
    moved = merge.with_overrides(**{"human.depart_pos_m": 215.0})
    assert moved.settings.humans[0].depart_pos_m == 215.0 == moved.settings.human.depart_pos_m
    two = load_scenario(_write(tmp_path), **{"humans.1.depart_speed_mps": 9.0})
    assert two.humans[1].settings.depart_speed_mps == 9.0
    again = two.with_overrides(**{"human.depart_speed_mps": 11.0})
    assert [h.settings.depart_speed_mps for h in again.humans] == [11.0, 9.0]


def test_a_humans_entry_is_named_in_its_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"humans\[1\]\.s_br_m: 310 m must lie after"):
        load_scenario(_write(tmp_path, 310.0))
    taken = TWO_HUMANS.replace('id = "tail"', 'id = "human"')
    with pytest.raises(ScenarioError, match=r"humans\[1\]\.id: 'human' is taken"):
        load_scenario(_write(tmp_path, text=taken))


def test_the_hv_ahead_bounds_every_policy_by_hand() -> None:
    params = DriverParams(k_v=0.6, k_d=0.2, d_ref_m=12.0)
    dt = 0.1
    track = HumanPolicy("before", PolicyKind.TRACK, v_ref_mps=14.0)
    # free: 0.6 (14 - 12) = 1.2; 20 m behind a car at 10 m/s: 0.6 (10 - 12) + 0.2 (20 - 12)
    assert gap_keeping(12.0, 20.0, 10.0, params) == pytest.approx(0.4)
    u = policy_acceleration(track, params, 0.0, 12.0, 0.0, 0.0, dt, hv_ahead=(20.0, 10.0))
    assert u == pytest.approx(0.4)
    # far ahead: the policy's own law
    u_far = policy_acceleration(track, params, 0.0, 12.0, 0.0, 0.0, dt, hv_ahead=(500.0, 10.0))
    assert u_far == pytest.approx(1.2)
    # follow with the AV ahead too: the smaller of the two laws
    follow = HumanPolicy("keep", PolicyKind.FOLLOW, v_ref_mps=14.0)
    u_both = policy_acceleration(
        follow, params, 0.0, 12.0, 30.0, 12.0, dt, av_ahead=True, hv_ahead=(20.0, 10.0)
    )
    assert u_both == pytest.approx(0.4)  # the HV ahead binds (AV: min(1.2, 0.2 * 18) = 1.2)
    # a stopped car 30 m ahead: the linear law, -0.6 * 12 + 0.2 * 18 = -3.6, binds
    stop = HumanPolicy("stop", PolicyKind.STOP, xi_stop_m=100.0)
    u_stop = policy_acceleration(stop, params, 0.0, 12.0, 0.0, 0.0, dt, hv_ahead=(30.0, 0.0))
    assert u_stop == pytest.approx(-3.6)


def test_the_safe_following_cap_by_hand() -> None:
    params = DriverParams(brake_limit_mps2=4.0, safe_distance_m=7.0)
    dt = 0.1
    # 10 m behind a car at 10 m/s, at 12 m/s: R = 10 - 7 + 100 / 8 - 0.6 = 14.9 m,
    # w = -0.2 + sqrt(0.04 + 8 * 14.9) = 10.7197 m/s, cap (w - 12) / 0.1 = -12.80 m/s^2
    assert safe_following(12.0, 10.0, 10.0, params, dt) == pytest.approx(-12.803, abs=1e-3)
    track = HumanPolicy("before", PolicyKind.TRACK, v_ref_mps=14.0)
    u = policy_acceleration(track, params, 0.0, 12.0, 0.0, 0.0, dt, hv_ahead=(10.0, 10.0))
    assert u == pytest.approx(-4.0)  # the linear law says -1.6; the limit applies
    # the speed it leaves satisfies the stopping condition with equality
    w = 12.0 - 12.803 * dt
    assert dt * (12.0 + w) / 2 + w * w / 8.0 == pytest.approx(10.0 - 7.0 + 100.0 / 8.0, abs=1e-3)
    # steady following at d_ref: the cap does not bind
    assert safe_following(12.0, 12.0, 12.0, params, dt) > 0.0
    # far too close: the root's floor keeps it finite, far below the limit
    assert safe_following(12.0, 6.0, 0.0, params, dt) < -100.0


def test_a_queue_braking_to_a_stop_line_never_touches() -> None:
    """HVs queueing behind a leader that stops at a line, at random gaps and speeds: with
    the safe-following cap no bumper gap goes below zero (the linear law alone, the
    leader braking at ~1.5 m/s^2, leaves the follower |a| / K_d = 7.6 m short of d_ref)."""
    params = DriverParams()
    dt, length = 0.1, 5.0
    rng = np.random.default_rng(3)
    smallest = []
    for _ in range(40):
        n = 4
        gaps = rng.uniform(9.0, 30.0, n - 1)  # front to front
        xi = [-40.0 - rng.uniform(0.0, 10.0)]
        for g in gaps:
            xi.append(xi[-1] - g)
        v = list(rng.uniform(8.0, 14.0, n))
        stop = HumanPolicy("stop", PolicyKind.STOP, xi_stop_m=-2.0)
        cross = HumanPolicy("cross", PolicyKind.TRACK, v_ref_mps=12.0)
        least = np.inf
        for _k in range(int(30.0 / dt)):
            u = []
            for i in range(n):
                ahead = None if i == 0 else (xi[i - 1], v[i - 1])
                policy = stop if i == 0 else cross
                u.append(
                    policy_acceleration(policy, params, xi[i], v[i], 0.0, 0.0, dt, hv_ahead=ahead)
                )
            for i in range(n):
                xi[i], v[i] = step(xi[i], v[i], u[i], dt)
            least = min(least, min(xi[i - 1] - length - xi[i] for i in range(1, n)))
        smallest.append(least)
    assert min(smallest) > 0.0, min(smallest)
    # and they do come close: the cap, not a loose start, keeps them apart
    assert min(smallest) < 3.0


def test_decision_draws_keep_the_first_and_differ_per_hv() -> None:
    draws = decision_draws(7, 3)
    assert draws[0] == decision_draw(7)
    assert len(set(draws)) == 3 and all(0.0 <= u < 1.0 for u in draws)
    assert decision_draws(7, 3) == draws


@pytest.mark.sumo
def test_a_stream_follows_its_head_in_sumo_with_the_model_s_law(tmp_path: Path) -> None:
    """The tail, faster than a slow head, closes up and keeps its distance with the policy
    function's HV-ahead term; the AV far behind never matters."""
    scenario = load_scenario(_write(tmp_path))
    scripted = ScriptedPlanner(lambda t: -3.0 if t < 4.0 else 0.0)
    closed_up = False
    for seed in range(2, 5):  # draws: slow/slow, slow/fast, fast/slow
        result = run_episode(scenario, scripted, seed=seed)
        records = result.records
        summary = result.summary
        assert summary["min_hv_gap_m"] is not None and summary["min_hv_gap_m"] > 0.0
        assert not summary["collision"], summary
        decisions = summary["hv_decisions"]
        assert set(decisions) == {"human", "tail"}
        # the simulated tail's input is the policy function on the recorded states
        tail = scenario.humans[1]
        params = tail.settings.driver.params()
        rows = records.iloc[5:150:7]
        for _, row in rows.iterrows():
            policy_name = row["tail_policy"]
            policy = (
                tail.policy_before
                if policy_name == "before"
                else next(p for p in tail.policies if p.name == policy_name)
            )
            expected = policy_acceleration(
                policy,
                params,
                row["tail_xi_m"],
                row["tail_v_mps"],
                row["ego_xi_m"],
                row["ego_v_mps"],
                scenario.settings.step_s,
                av_ahead=bool(row["ego_xi_m"] >= row["tail_xi_m"]),
                hv_ahead=(row["human_xi_m"], row["human_v_mps"]),
            )
            assert row["tail_u_mps2"] == pytest.approx(float(expected), abs=1e-9)
        if decisions == {"human": "slow", "tail": "fast"}:
            # the tail closes up to its d_ref behind the head: gap-keeping binds
            late = records[records["t_s"] > 15.0]
            spacing = late["human_xi_m"] - late["tail_xi_m"]
            assert spacing.max() < 15.0 and spacing.min() > 8.0
            assert late["tail_v_mps"].iloc[-1] == pytest.approx(8.0, abs=0.5)
            closed_up = True
    assert closed_up, "seed 3 draws a slow head and a fast tail"
    assert math.isfinite(float(np.nanmin(records["hv_gap_m"])))


def test_hvs_overlapping_on_one_lane_are_refused(tmp_path: Path) -> None:
    close = TWO_HUMANS.replace("depart_pos_m = 219.6", "depart_pos_m = 236.0")  # 3.6 m apart
    with pytest.raises(ScenarioError, match=r"humans\[1\]\.depart_pos_m: 236 m overlaps"):
        load_scenario(_write(tmp_path, text=close))


def test_the_simulator_follows_the_nearest_hv_ahead_on_the_lane() -> None:
    """Of three HVs on one lane, each follows the one directly in front (not the head)."""
    from sumo_branch.cosim import _Loop

    scenario = load_scenario("merge_stream", **{"planner.name": "idm"})
    loop = _Loop(scenario, ScriptedPlanner(lambda t: 0.0), [0.5, 0.5, 0.5], None)
    states = [(-30.0, 12.0), (-55.0, 11.0), (-80.0, 10.0)]
    assert [loop._index_ahead(i, states) for i in range(3)] == [None, 0, 1]
    states = [(-30.0, 12.0), (-80.0, 11.0), (-55.0, 10.0)]  # listed out of order
    assert [loop._index_ahead(i, states) for i in range(3)] == [None, 2, 0]
    assert loop._index_ahead(1, [None, (-55.0, 11.0), (-80.0, 10.0)]) is None  # head gone
    assert loop._hv_gap(states) == pytest.approx(-55.0 - 5.0 - (-80.0))
