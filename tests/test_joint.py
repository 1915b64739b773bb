"""The tree over several HVs (issue 13): its masks against the one-HV tree and by hand,
plans checked against the stream's rules, and closed loops over random streams."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sumo_branch.cosim import run_episode
from sumo_branch.joint_tree import HumanModes, JointTree
from sumo_branch.kinds.safety import AHEAD
from sumo_branch.planners.registry import make_planner
from sumo_branch.scenario import load_scenario
from sumo_branch.tree import ScenarioTree

N = 12
TYPES = ("fast", "keep", "slow")
PRIOR = np.array([0.3, 0.4, 0.3])


def _representative(tree: ScenarioTree) -> np.ndarray:
    """The one-HV tree's ties as representatives: the anchor where tied, else itself."""
    own = np.broadcast_to(np.arange(tree.n_branches), tree.tied.shape)
    return np.where(tree.tied, tree.anchor, own)


@pytest.mark.parametrize(
    ("k_branch", "k_known", "single"),
    [(5, 8, ScenarioTree.before(TYPES, N, 5, 3, PRIOR)), (0, 2, None)],
)
def test_the_joint_tree_of_one_hv_is_the_scenario_tree(
    k_branch: int, k_known: int, single: ScenarioTree | None
) -> None:
    if single is None:
        single = ScenarioTree.observing(TYPES, N, 2, PRIOR)
    joint = JointTree.build([HumanModes("h", TYPES, PRIOR, k_branch, k_known)], N, 8)
    # the joint tree orders scenarios by probability: map them onto the branches
    order = [TYPES.index(joint.modes(s)[0]) for s in range(joint.n_columns)]
    assert sorted(order) == [0, 1, 2]
    np.testing.assert_allclose(joint.probability, PRIOR[order])
    np.testing.assert_array_equal(joint.hv_before[:, :, 0], single.hv_before[:, order])
    # the same steps tied, all to one shared input (the anchor differs: the most
    # probable branch here, the first one there)
    tied = joint.representative != np.arange(joint.n_columns)[None, :]
    np.testing.assert_array_equal(tied.sum(axis=1), single.tied.sum(axis=1))
    np.testing.assert_array_equal(tied.any(axis=1), single.tied.any(axis=1))
    assert set(np.unique(joint.representative[tied])) <= {0}
    shared = _representative(single)
    assert (shared[single.tied.any(axis=1)] == single.anchor).all()


def test_two_hvs_tie_by_what_is_identified_by_hand() -> None:
    first = HumanModes("a", ("x", "y"), np.array([0.6, 0.4]), k_branch=1, k_known=3)
    second = HumanModes("b", ("u", "v"), np.array([0.7, 0.3]), k_branch=4, k_known=6)
    tree = JointTree.build([first, second], N, 8)
    assert [tree.label(s) for s in range(4)] == ["x/u", "y/u", "x/v", "y/v"]
    np.testing.assert_allclose(tree.probability, [0.42, 0.28, 0.18, 0.12])
    rep = tree.representative
    assert (rep[:3] == 0).all()  # nobody identified: one input
    # a identified from step 3: x/* share x/u's input, y/* share y/u's
    np.testing.assert_array_equal(rep[3:6], np.tile([0, 1, 0, 1], (3, 1)))
    np.testing.assert_array_equal(rep[6:], np.tile([0, 1, 2, 3], (N - 6, 1)))
    assert tree.hv_before[:, 0, 0].sum() == 1 and tree.hv_before[:, 0, 1].sum() == 4
    robust = JointTree.build([first, second], N, 8, tie_all=True)
    assert (robust.representative == 0).all()


def test_kept_scenarios_cover_every_policy_of_every_hv() -> None:
    humans = [HumanModes(f"h{i}", TYPES, PRIOR, 2 + i, 5 + i) for i in range(3)]
    tree = JointTree.build(humans, N, 3)
    assert tree.n_columns == 3 and tree.dropped == 24
    for i in range(3):
        assert {tree.modes(s)[i] for s in range(3)} == set(TYPES)
    np.testing.assert_allclose(tree.probability.sum(), 1.0)
    padded = tree.padded(4)
    assert padded.n_columns == 4 and padded.probability[3] == 0.0
    assert (padded.representative[:, 3] == 0).all()


@pytest.fixture(scope="module")
def stream_plan():  # type: ignore[no-untyped-def]
    """The plan at 2.0 s of the whole tree, searched without a deadline (the cycles
    before it at the default one, so that the fixture takes seconds, not minutes)."""
    # the labels dt_obs after branching (not the scenario's inference, sure within
    # 0.2-0.3 s): at 2.0 s the tree still spans several HVs' modes
    scenario = load_scenario("merge_stream", **{"planner.observation": "oracle"})
    planner = make_planner("branch", scenario)
    plans = {}

    def exhaustive_next(observation, plan):  # type: ignore[no-untyped-def]
        plans[round(observation.t_s, 1)] = plan
        if observation.t_s >= 1.7:
            planner.deadline_ms = float("inf")

    run_episode(scenario, planner, stop_at_s=2.15, on_plan=exhaustive_next, record_plans=False)
    return scenario, plans[2.0]


@pytest.mark.sumo
def test_a_stream_plan_shares_its_first_input_and_keeps_each_gap(stream_plan) -> None:  # type: ignore[no-untyped-def]
    scenario, plan = stream_plan
    assert not plan.fallback, plan.status
    branches = plan.branches
    assert len(branches) >= 2
    assert sum(b.probability for b in branches) == pytest.approx(1.0)
    assert len({tuple(b.policy.split("/")) for b in branches}) == len(branches)
    first = branches[0].av.u_mps2[0]
    geometry_d = scenario.settings.planner.d_safe_m
    length_a = scenario.settings.ego.length_m
    for branch in branches:
        assert branch.av.u_mps2[0] == pytest.approx(first, abs=1e-6)
        k = branch.tied_steps
        np.testing.assert_allclose(branch.av.u_mps2[:k], branches[0].av.u_mps2[:k], atol=1e-5)
        xi_a = branch.av.xi_m
        ahead = [h for h in branch.humans if h.order == AHEAD]
        behind = [h for h in branch.humans if h.order != AHEAD]
        for human in behind:  # the AV stays d_safe behind every HV ahead of its gap
            length = scenario.humans[
                [h.vehicle_id for h in scenario.humans].index(human.vehicle_id)
            ].settings.length_m
            limit = np.maximum(0.0, human.trajectory.xi_m - length - geometry_d)
            assert np.all(xi_a <= limit + 1e-3), (branch.policy, human.vehicle_id)
        for human in ahead[:1]:  # and its gap's follower d_safe behind the AV
            limit = np.maximum(0.0, xi_a - length_a - geometry_d)
            assert np.all(human.trajectory.xi_m <= limit + 1e-3), (branch.policy, human.vehicle_id)


@pytest.mark.sumo
@pytest.mark.slow
@pytest.mark.parametrize("name", ["merge_stream", "intersection_two_way"])
def test_random_multi_hv_episodes_are_collision_free(name: str) -> None:
    """Random initial states, gaps, driver parameters and decisions per seed, IDM (every
    MPC planner over 10 seeds in CI: ``tests/test_closed_loop.py``)."""
    base = load_scenario(name, **{"planner.name": "idm"})
    for seed in range(3):
        scenario = base.with_random_initial(seed)
        planner = make_planner("idm", scenario)
        summary = run_episode(scenario, planner, seed=seed, record_plans=False).summary
        assert not summary["collision"], (seed, summary)
        assert summary["min_gap_m"] is None or summary["min_gap_m"] > 0.0, (seed, summary)
        assert summary["min_hv_gap_m"] is None or summary["min_hv_gap_m"] > 0.0, summary
        assert summary["fallbacks"] <= 5, (seed, summary["fallbacks"])


@pytest.mark.sumo
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="known model deficiency (noticed with two HVs, left alone: changing it changes "
    "every one-HV stop episode): the stop policy -v^2 / (2 max(xi_stop - xi, 0.5)) never "
    "comes to rest - at the floor v decays like 1/t and the position grows like log t - "
    "so an HV that waits long creeps past its stop point; IDM waits ~5 s for the HV from "
    "the south, which by then has crept into the zone's 1 m margin (gap -0.08 m, no "
    "contact in SUMO)",
)
def test_idm_waits_while_a_stopping_hv_creeps_into_the_zone() -> None:
    """The episode that showed it: seed 0 of ``intersection_two_way``'s ``[initial]`` box
    before the HVs' driver parameters were drawn too (2026-12-24), as explicit values."""
    scenario = load_scenario("intersection_two_way", **{"planner.name": "idm"}).with_overrides(
        **{
            "ego.depart_pos_m": 222.794776,
            "ego.depart_speed_mps": 10.228552,
            "humans.0.depart_pos_m": 227.818162,
            "humans.0.depart_speed_mps": 11.826055,
            "humans.1.depart_pos_m": 191.465379,
            "humans.1.depart_speed_mps": 8.945603,
        }
    )
    summary = run_episode(scenario, make_planner("idm", scenario), seed=0, record_plans=False)
    if summary.summary["hv_decisions"] != {"human": "stop", "human_2": "stop"}:
        pytest.fail(f"not the episode of the creep: {summary.summary['hv_decisions']}")
    assert summary.summary["min_gap_m"] > 0.0, summary.summary["min_gap_m"]


@pytest.mark.sumo
def test_a_failed_cycle_follows_the_last_solved_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    """Braking in front of an HV is not safe: without a solution the AV keeps applying the
    last solved plan (its branch that agrees with what has been identified)."""
    scenario = load_scenario("merge_stream")
    planner = make_planner("branch", scenario)
    plans = []
    run_episode(
        scenario,
        planner,
        stop_at_s=1.05,
        on_plan=lambda o, p: plans.append((o, p)),
        record_plans=False,
    )
    observation, solved = plans[-1]
    assert not solved.fallback
    monkeypatch.setattr(planner, "_search", lambda *args, **kwargs: (None, [], False))
    later = replace(observation, t_s=observation.t_s + 0.4)
    fallback = planner.plan(later)
    assert fallback.fallback and fallback.info["fallback"].startswith("last solved plan")
    assert fallback.u0_mps2 == pytest.approx(solved.branches[0].av.u_mps2[2])
    # and again: still the solved plan, not the fallback's own
    again = planner.plan(replace(observation, t_s=observation.t_s + 0.6))
    assert again.u0_mps2 == pytest.approx(solved.branches[0].av.u_mps2[3])


@pytest.mark.sumo
def test_a_gone_leader_is_nobody_ahead_of_the_gaps_follower(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The stream's head has left: in the gap behind it the reacting follower has nobody
    ahead of it but the AV (``lead_xi`` stays far ahead), not a car at the absent
    marker far behind it — for which the HV-HV law would brake it at its limit in the
    prediction, a gap that looks larger than it is."""
    from benchmarks.problems import load_cases
    from sumo_branch.planners.base import innermost
    from sumo_branch.planners.mpc import joint_planner

    case = next(c for c in load_cases(joint=True) if c.name.startswith("merge_stream"))
    scenario = case.load_scenario().with_overrides(**{"planner.deadline_ms": float("inf")})
    planner = innermost(make_planner("branch", scenario))
    assert isinstance(planner, joint_planner.JointTreeMpcPlanner)
    head = planner.stream[0]
    observation = case.observations[0]
    humans = list(observation.humans)
    humans[head] = replace(humans[head], state=None)  # gone
    observation = replace(observation, humans=tuple(humans))
    seen: list[tuple[tuple[tuple[int, ...], ...], dict]] = []
    original = planner._option_values

    def spy(cycle, options):  # type: ignore[no-untyped-def]
        values = original(cycle, options)
        seen.append((options, values))
        return values

    monkeypatch.setattr(planner, "_option_values", spy)
    plan = planner.plan(observation)
    assert not plan.fallback, plan.status
    behind_gone = 0
    for options, values in seen:
        for s, option in enumerate(options):
            if option[0] == 1 and values["react_on"][s] > 0.5:  # the gap just behind it
                behind_gone += 1
                assert np.all(values["lead_xi"][:, s] == joint_planner._NOBODY_AHEAD_M), s
            elif option[0] >= 2 and values["react_on"][s] > 0.5:  # a present leader
                assert np.all(values["lead_xi"][:, s] > joint_planner._ABSENT_XI_M), s
    assert behind_gone > 0
