"""The scenario tree: each phase on its own, and the helpers that place the branching."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_branch.models.humans import DriverParams, HumanPolicy, PolicyKind, policy_acceleration
from sumo_branch.models.vehicle import step
from sumo_branch.tree import (
    Phase,
    ScenarioTree,
    branching_step,
    observation_steps,
    predict_before,
    steps_left,
)

BRANCHES = ("fast", "keep", "slow")
P = (0.3, 0.4, 0.3)
N = 10


class TestBefore:
    def test_root_then_observation_window_then_free_children(self) -> None:
        tree = ScenarioTree.before(BRANCHES, N, k_branch=3, n_obs=2, probability=P)
        assert tree.phase is Phase.BEFORE
        assert (tree.k_branch, tree.k_known, tree.anchor, tree.realised) == (3, 5, 0, None)
        # the HV follows pi_before for the inputs before the branching step, in every branch
        assert tree.hv_before.shape == (N, 3)
        assert tree.hv_before[:3].all() and not tree.hv_before[3:].any()
        # children tied to the anchor's (shared) input through root + window, then free
        assert not tree.tied[:, 0].any()  # the anchor is never tied to itself
        assert tree.tied[:5, 1:].all() and not tree.tied[5:, 1:].any()
        np.testing.assert_allclose(tree.probability, P)
        assert tree.active.all() and not tree.from_model

    def test_branching_beyond_horizon_ties_everything(self) -> None:
        tree = ScenarioTree.before(BRANCHES, N, k_branch=N + 1, n_obs=3, probability=P)
        assert tree.hv_before.all()
        assert tree.tied[:, 1:].all()
        assert tree.k_known == N
        assert tree.onehot_branch_state()[N] == 1.0  # the state selector clips to N

    def test_first_input_is_always_shared(self) -> None:
        tree = ScenarioTree.before(("green", "red"), N, k_branch=0, n_obs=0, probability=(0.5, 0.5))
        assert tree.k_known == 1
        assert tree.tied[0, 1] and not tree.tied[1:, 1].any()
        assert not tree.hv_before.any()

    def test_robust_ties_the_whole_horizon(self) -> None:
        tree = ScenarioTree.before(BRANCHES, N, k_branch=3, n_obs=2, probability=P, tie_all=True)
        assert tree.tied[:, 1:].all()
        assert tree.hv_before[:3].all() and not tree.hv_before[3:].any()

    def test_decision_model_flag_and_state_selector(self) -> None:
        tree = ScenarioTree.before(
            ("cross", "stop"), N, k_branch=4, n_obs=3, probability=(0.5, 0.5), from_model=True
        )
        assert tree.from_model
        selector = tree.onehot_branch_state()
        assert selector.shape == (N + 1,) and selector[4] == 1.0 and selector.sum() == 1.0
        np.testing.assert_array_equal(tree.anchor_onehot(), [1.0, 0.0])

    def test_rejects_bad_input(self) -> None:
        with pytest.raises(ValueError, match="probabilities"):
            ScenarioTree.before(BRANCHES, N, k_branch=3, n_obs=2, probability=(0.5, 0.5))
        with pytest.raises(ValueError, match="k_branch"):
            ScenarioTree.before(BRANCHES, N, k_branch=-1, n_obs=2, probability=P)


class TestObserving:
    def test_children_follow_their_policy_tied_for_the_rest_of_the_window(self) -> None:
        tree = ScenarioTree.observing(BRANCHES, N, n_obs_left=2, probability=P)
        assert tree.phase is Phase.OBSERVING
        assert tree.k_branch == 0 and tree.k_known == 2
        assert not tree.hv_before.any()
        assert tree.tied[:2, 1:].all() and not tree.tied[2:, 1:].any()
        assert tree.active.all() and tree.realised is None

    def test_window_just_over_still_shares_the_first_input(self) -> None:
        tree = ScenarioTree.observing(BRANCHES, N, n_obs_left=0, probability=P)
        assert tree.k_known == 1
        assert tree.tied[0, 1:].all() and not tree.tied[1:, 1:].any()

    def test_robust_stays_tied_until_known(self) -> None:
        tree = ScenarioTree.observing(BRANCHES, N, n_obs_left=1, probability=P, tie_all=True)
        assert tree.tied[:, 1:].all()


class TestKnown:
    def test_only_the_realised_branch_remains(self) -> None:
        tree = ScenarioTree.known(BRANCHES, N, realised=1)
        assert tree.phase is Phase.KNOWN
        assert tree.anchor == 1 and tree.realised == 1 and tree.k_known == 0
        np.testing.assert_array_equal(tree.probability, [0.0, 1.0, 0.0])
        np.testing.assert_array_equal(tree.active, [False, True, False])
        # the others are tied to the realised branch over the whole horizon
        assert tree.tied[:, [0, 2]].all() and not tree.tied[:, 1].any()
        assert not tree.hv_before.any() and not tree.from_model

    def test_prescient_knows_before_the_hv_switches(self) -> None:
        tree = ScenarioTree.known(BRANCHES, N, realised=2, k_branch=4)
        assert tree.hv_before[:4].all() and not tree.hv_before[4:].any()
        np.testing.assert_array_equal(tree.probability, [0.0, 0.0, 1.0])

    def test_rejects_unknown_branch(self) -> None:
        with pytest.raises(ValueError, match="realised"):
            ScenarioTree.known(BRANCHES, N, realised=3)


class TestHelpers:
    @pytest.mark.parametrize(
        ("dt_obs", "dt", "steps"), [(0.6, 0.2, 3), (0.5, 0.2, 3), (0.0, 0.2, 0), (0.2, 0.1, 2)]
    )  # ceil(dt_obs / dt) steps
    def test_observation_steps(self, dt_obs: float, dt: float, steps: int) -> None:
        assert observation_steps(dt_obs, dt) == steps

    def test_steps_left(self) -> None:
        # 1e-12 s is round-off (below the tree's 1e-9 tolerance): it must not add a step
        assert steps_left(0.4 + 1e-12, 0.2) == 2
        assert steps_left(0.3, 0.2) == 2  # ceil(1.5)
        assert steps_left(-0.1, 0.2) == 0

    def test_branching_step(self) -> None:
        xi = [-10.0, -6.0, -2.0, 2.0]
        assert branching_step(xi, -6.0) == 1  # reached exactly: that step already branches
        assert branching_step(xi, -5.0) == 2
        assert branching_step(xi, -11.0) == 0
        assert branching_step(xi, 5.0) == len(xi)

    def test_predict_before_uses_the_shared_policy_function(self) -> None:
        policy = HumanPolicy("before", PolicyKind.TRACK, v_ref_mps=12.0)
        params = DriverParams()
        xi, v = predict_before(policy, params, -50.0, 10.0, 5, 0.2)
        s, speed = -50.0, 10.0
        for k in range(5):
            u = float(policy_acceleration(policy, params, s, speed, 0.0, 0.0, 0.2))
            s, speed = step(s, speed, u, 0.2)
            assert xi[k + 1] == pytest.approx(s) and v[k + 1] == pytest.approx(speed)
        assert len(xi) == len(v) == 6 and xi[0] == -50.0
