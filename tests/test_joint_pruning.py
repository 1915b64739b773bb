"""The stream's gap proof (:mod:`sumo_branch.planners.mpc.joint_pruning`): hand cases with
one HV at constant speed, and soundness on the recorded merge-stream episode (no
combination a solve returned as feasible is proven infeasible)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.problems import load_cases
from sumo_branch.kinds import conflict_kind
from sumo_branch.planners import make_planner
from sumo_branch.planners.mpc import joint_planner
from sumo_branch.planners.mpc.joint_problem import JointSpec
from sumo_branch.planners.mpc.joint_pruning import CrossingProof, GapProof, StreamHv
from sumo_branch.scenario import load_scenario


def _proof(xi_a: float, v_a: float, xi_h: float, v_h: float, blind: bool) -> GapProof:
    """One HV at constant speed ``v_h`` from ``xi_h``; the AV at ``(xi_a, v_a)``."""
    spec = JointSpec.from_scenario(load_scenario("merge_stream"), 1)
    # the numbers below are computed for these bounds and this geometry
    assert (spec.n_steps, spec.dt_s, spec.substeps) == (40, 0.2, 2)
    assert (spec.accel_max_mps2, spec.v_max_mps) == (3.0, 25.0)
    geometry = spec.humans[0].geometry
    assert geometry.ego_length_m + geometry.d_safe_m == 9.0
    t_sub = 0.1 * np.arange(spec.n_steps * spec.substeps + 1)
    t_steps = 0.2 * np.arange(spec.n_steps + 1)
    return GapProof(
        spec,
        conflict_kind(spec.kind),
        geometry,
        (xi_a, v_a),
        (xi_h + v_h * t_sub)[:, None, None],
        np.full((t_steps.size, 1, 1), v_h),
        np.full((spec.n_steps, 1, 1), 1.0 if blind else 0.0),
        [0],
        [StreamHv(present=True, brake_limit_mps2=4.0, length_shift_m=0.0, offset_m=0.0)],
        1e-4,
    )


def test_an_hv_far_ahead_cannot_be_passed() -> None:
    """HV at -20 m, 10 m/s, past the merge point at 2 s; the AV at -100 m, 10 m/s, at
    most 3 m/s^2 gets to -100 + 20 + 6 = -74 m by then, not the 9 m ahead it needs.
    Behind it (gap 1) the braking AV always is."""
    proof = _proof(-100.0, 10.0, -20.0, 10.0, blind=False)
    reason = proof.reason(0, (0,))
    assert reason is not None and reason.startswith("cannot be ahead of HV 0")
    assert proof.reason(0, (1,)) is None


def test_an_av_past_the_merge_point_cannot_fall_behind() -> None:
    """AV at +30 m: behind an HV still 80 m before the merge point, the rule wants the AV
    before the merge point (``xi_A <= 0`` until the HV is ``L + d`` past it) from the
    first step, and no braking takes the AV back 30 m. Ahead of it (gap 0) it is."""
    proof = _proof(30.0, 10.0, -80.0, 10.0, blind=False)
    reason = proof.reason(0, (1,))
    assert reason is not None and reason.startswith("cannot stay behind HV 0 (at t+0.1 s)")
    assert proof.reason(0, (0,)) is None


def test_the_hv_that_may_brake_for_the_av_is_not_taken_as_blind() -> None:
    """AV at -56 m at 10 m/s, HV at -40 m at 10 m/s. Blind to the AV (before its s_br) the
    HV is at the merge point at 4.0 s, where the greedy AV is at -56 + 40 + 24 = 8 m, not
    the 9 m ahead it needs: infeasible. After its s_br it may brake for the AV once the
    greedy AV could lead it (1.5 t^2 >= 16: from step 17, 3.4 s, the HV at -6 m), and
    braking at 4 m/s^2 from there it reaches the merge point at 4.1 s when the AV is at
    10.2 m: not proven."""
    assert _proof(-56.0, 10.0, -40.0, 10.0, blind=True).reason(0, (0,)) is not None
    assert _proof(-56.0, 10.0, -40.0, 10.0, blind=False).reason(0, (0,)) is None


def _crossing(xi_a: float, v_a: float, xi_h: float, v_h: float) -> CrossingProof:
    """``intersection_two_way``'s first HV at constant speed; the second off the rows."""
    spec = JointSpec.from_scenario(load_scenario("intersection_two_way"), 1)
    assert (spec.n_steps, spec.dt_s, spec.substeps, spec.accel_max_mps2) == (40, 0.2, 2, 3.0)
    zone_m = spec.humans[0].geometry.ego_zone_m  # 16.4 m of the AV's path in the crossing
    assert 16.0 < zone_m < 17.0
    t_sub = 0.1 * np.arange(spec.n_steps * spec.substeps + 1)
    fixed = np.stack([xi_h + v_h * t_sub, np.full(t_sub.size, -500.0)], axis=1)[:, None, :]
    return CrossingProof(
        spec, conflict_kind(spec.kind), (xi_a, v_a), fixed, [True, False], None, None, 1e-4
    )


def test_a_crossing_hv_about_to_enter_cannot_be_beaten() -> None:
    """HV 5 m before its zone at 10 m/s: in the zone within 0.5 s, when the AV from 60 m
    before its own must be past its zone and length (21.4 m) to go first: it cannot;
    waiting (option 0) it can. HV 1 is off the rows: either order."""
    proof = _crossing(-60.0, 10.0, -5.0, 10.0)
    reason = proof.reason(0, (1, 0))
    assert reason is not None and reason.startswith("cannot be ahead of HV 0")
    assert proof.reason(0, (0, 0)) is None and proof.reason(0, (0, 1)) is None


def test_an_av_inside_the_crossing_cannot_wait_for_the_hv() -> None:
    """The AV 3 m into its zone: waiting for an HV that has not crossed means standing
    before the line (``xi_A <= -0.5``), from the first step; going first it can."""
    proof = _crossing(3.0, 10.0, -80.0, 10.0)
    reason = proof.reason(0, (0, 0))
    assert reason is not None and reason.startswith("cannot stay behind HV 0 at t+0.1 s")
    assert proof.reason(0, (1, 0)) is None


@pytest.mark.parametrize("scenario", ["merge_stream", "intersection_two_way"])
def test_no_combination_a_solve_found_feasible_is_proven_infeasible(
    monkeypatch, scenario: str
) -> None:
    """The recorded multi-HV episodes at the default deadline, every combination solved
    (the proof computed but not applied): none it proves infeasible solved, and it
    proves some of the failed ones (the time it saves)."""
    counts = {"solved": 0, "solved_proven": 0, "failed": 0, "failed_proven": 0}
    solve = joint_planner.JointTreeMpcPlanner._solve

    def spy(self, cycle, options, best, t_s, method=joint_planner.SQP):  # type: ignore[no-untyped-def]
        solved = solve(self, cycle, options, best, t_s, method)
        padded = options + (options[0],) * (cycle.tree.n_columns - len(options))
        proven = any(cycle.proof.reason(c, o) for c, o in enumerate(padded))
        outcome = "solved" if solved.result.success else "failed"
        counts[outcome] += 1
        counts[f"{outcome}_proven"] += proven
        return solved

    monkeypatch.setattr(joint_planner.JointTreeMpcPlanner, "_solve", spy)
    monkeypatch.setattr(joint_planner._Cycle, "infeasible", lambda self, options: None)
    case = next(c for c in load_cases(joint=True) if c.scenario == scenario)
    planner = make_planner("branch", case.load_scenario())
    for observation in case.observations:
        planner.plan(observation)
    assert counts["solved"] > 50 and counts["solved_proven"] == 0, counts
    # measured: 86 of 158 failed solves (merge_stream), 72 of 116 (intersection_two_way)
    assert counts["failed_proven"] > 10, counts


@pytest.mark.parametrize("prune", [True, False])
def test_a_proven_gap_is_recorded_not_solved(prune: bool) -> None:
    """The first cycle of the recorded episode: the AV 35 m behind the stream's head
    cannot merge ahead of it; with the proof that combination is listed as pruned."""
    case = next(c for c in load_cases(joint=True) if c.scenario == "merge_stream")
    planner = make_planner("branch", case.load_scenario())
    joint = planner
    while not isinstance(joint, joint_planner.JointTreeMpcPlanner):
        joint = joint.inner
    joint.prune_infeasible = prune
    plan = planner.plan(case.observations[0])
    ahead = [c for c in plan.info["combinations"] if c["options"] == [[0]]]
    assert ahead, plan.info["combinations"]
    if prune:
        assert ahead[0]["status"].startswith("pruned: scenario 0: cannot be ahead of HV 0")
        assert ahead[0]["method"] == joint_planner.PRUNED_METHOD
    else:
        assert not ahead[0]["status"].startswith("pruned")
