"""What the AV knows and what the world does (issue 14): ``[world]`` settings, the
world's reaction delay and noise, SUMO-driven HVs, mode inference, the safety layer and
a Prescient that knows when the red light turns green."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sumo_branch.agents import WorldResponse
from sumo_branch.cosim import run_episode
from sumo_branch.kinds.light import earliest_arrival_s
from sumo_branch.models.humans import DriverParams, HumanPolicy, PolicyKind
from sumo_branch.models.inference import ModePosterior, floored, predicted_accelerations
from sumo_branch.planners.base import (
    HumanObservation,
    Observation,
    Plan,
    VehicleState,
    innermost,
)
from sumo_branch.planners.registry import make_planner
from sumo_branch.planners.safety_layer import SafetyLayer, stops_behind
from sumo_branch.scenario import ScenarioError, load_scenario
from tests.conftest import ScriptedPlanner

TAILGATER = {"world.human.driver.d_ref_m": 8.0}


# -- [world] settings -----------------------------------------------------------------
def test_world_changes_only_the_simulated_hv() -> None:
    scenario = load_scenario("merge", **TAILGATER)
    assert scenario.humans[0].settings.driver.d_ref_m == 12.0  # the planner's belief
    assert scenario.simulated.humans[0].settings.driver.d_ref_m == 8.0
    # a random initial state moves the world's vehicles with the belief's
    drawn = scenario.with_random_initial(3)
    assert drawn.simulated.humans[0].settings.depart_pos_m == drawn.humans[0].settings.depart_pos_m
    assert drawn.simulated.humans[0].settings.driver.d_ref_m == 8.0
    assert load_scenario("merge").world is None


def test_the_world_drives_the_simulated_hv() -> None:
    """At 0 s the HV tracks v_ref_before with the world's gain: u = K_v (v_ref - v)."""
    over = {"world.human.driver.k_v": 1.1, "human.depart_speed_mps": 10.0}
    result = run_episode(
        load_scenario("merge", **over), ScriptedPlanner(lambda t: 0.0), stop_at_s=0.5
    )
    u0 = float(result.records["human_u_mps2"].iloc[0])
    assert u0 == pytest.approx(1.1 * (12.0 - 10.0))  # the belief's 0.6 would give 1.2


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"world.ego.v_ref_mps": 3.0}, "world"),
        ({"world.human.driver.d_ref_m": -1.0}, "world.human.driver.d_ref_m"),
        ({"world.human.reaction_delay_s": 0.05}, "world.human.reaction_delay_s"),
        ({"human.reaction_delay_s": 0.5}, "human.reaction_delay_s"),
        ({"human.accel_noise_mps2": 0.5}, "human.accel_noise_mps2"),
        ({"world.decision.kind": "crossing"}, "world.decision.v_cross_mps"),
    ],
)
def test_bad_world_settings_name_the_field(overrides: dict[str, object], field: str) -> None:
    with pytest.raises(ScenarioError) as err:
        load_scenario("merge", **overrides)
    assert err.value.field == field
    assert "merge.toml" in str(err.value)


def test_world_response_delays_by_whole_steps_and_adds_noise() -> None:
    delayed = WorldResponse(0.2, 0.0, 0.1, np.random.default_rng(0))
    applied = [delayed(u, 10.0, 0.1) for u in (1.0, 2.0, 3.0, 4.0, 5.0)]
    assert applied == [1.0, 1.0, 1.0, 2.0, 3.0]  # command k applied at step k + 2
    noisy = WorldResponse(0.0, 0.5, 0.1, np.random.default_rng(0))
    draws = np.array([noisy(0.0, 50.0, 0.1) for _ in range(4000)])
    assert abs(draws.mean()) < 0.03 and draws.std() == pytest.approx(0.5, rel=0.05)
    stopped = WorldResponse(0.0, 0.5, 0.1, np.random.default_rng(1))
    assert min(stopped(-1.0, 0.05, 0.1) for _ in range(200)) >= -0.05 / 0.1  # never reverses


# -- mode inference -------------------------------------------------------------------
def test_one_bayes_update_by_hand() -> None:
    """Two modes, equal prior, the observation on mode 0's prediction:
    p0 = 1 / (1 + exp(-(u0 - u1)^2 / (2 sigma^2)))."""
    posterior = ModePosterior.start(("a", "b"), (0.5, 0.5), 0.5, 0.0, 0.95)
    posterior.update(1.0, np.array([1.0, 0.4]))
    expected = 1.0 / (1.0 + math.exp(-(0.6**2) / (2 * 0.5**2)))
    assert posterior.probability[0] == pytest.approx(expected)
    assert posterior.known is None  # 0.67 < 0.95
    for _ in range(5):
        posterior.update(1.0, np.array([1.0, 0.4]))
    assert posterior.known == "a"


def test_the_floor_keeps_every_mode_alive() -> None:
    posterior = ModePosterior.start(("a", "b", "c"), (0.3, 0.4, 0.3), 0.3, 0.01, 0.95)
    for _ in range(30):
        posterior.update(2.0, np.array([2.0, -1.0, -3.0]))
    assert posterior.probability.min() == pytest.approx(0.01)
    assert posterior.probability.sum() == pytest.approx(1.0)
    for _ in range(30):  # the evidence turns: the floored mode comes back
        posterior.update(-3.0, np.array([2.0, -1.0, -3.0]))
    assert posterior.known == "c"
    # the others keep their ratio: 0.98 and 0.02 share the 0.99 left
    assert floored(np.array([0.98, 0.02, 0.0]), 0.01) == pytest.approx([0.9702, 0.0198, 0.01])


def test_a_late_switch_by_hand() -> None:
    """Two modes, a late switch of at most 0.4 s, two updates of 0.2 s. First: hazard
    0.2 / 0.4 = 0.5 moves half of ``pending`` to the modes in the prior's proportions,
    then Bayes: the observation is pi_before's (0) and mode a's (0), not b's (2)."""
    posterior = ModePosterior.start(("a", "b"), (0.5, 0.5), 0.5, 0.0, 0.95, 0.4)
    assert posterior.pending == 1.0 and posterior.known is None
    posterior.update(0.0, np.array([0.0, 2.0]), 0.2, 0.0)
    lb = math.exp(-0.5 * (2.0 / 0.5) ** 2)
    # joint before Bayes: pending 0.5, a 0.25, b 0.25; after: x likelihoods (1, 1, lb)
    total = 0.5 + 0.25 + 0.25 * lb
    assert posterior.pending == pytest.approx(0.5 / total)
    assert posterior.probability == pytest.approx([1 / (1 + lb), lb / (1 + lb)])
    assert posterior.known is None  # a looks like pi_before: not taken for a yet
    # the second update reaches 0.4 s: every HV has switched (hazard 1)
    posterior.update(0.0, np.array([0.0, 2.0]), 0.2, 0.0)
    assert posterior.pending == 0.0
    assert posterior.known == "a"
    # without a late switch the first update already decides a (0.9997 >= 0.95)
    plain = ModePosterior.start(("a", "b"), (0.5, 0.5), 0.5, 0.0, 0.95)
    plain.update(0.0, np.array([0.0, 2.0]))
    assert plain.known == "a"


def test_a_late_switch_is_not_taken_for_the_mode_that_looks_alike() -> None:
    """pi_before predicts 0 and so does mode a, but the HV is b (-1) once switched
    at 0.5 s: with a late switch allowed (0.6 s) a is never known."""
    for delay_max, wrong in ((0.0, True), (0.6, False)):
        posterior = ModePosterior.start(("a", "b"), (0.5, 0.5), 0.5, 0.01, 0.95, delay_max)
        known = []
        for k in range(10):  # 0.1 s steps; the HV drives pi_before (0) until 0.5 s
            observed = 0.0 if k < 5 else -1.0
            posterior.update(observed, np.array([0.0, -1.0]), 0.1, 0.0)
            known.append(posterior.known)
        assert ("a" in known) is wrong, (delay_max, known)
        assert known[-1] == "b"


def test_predictions_are_the_policies_of_the_simulator() -> None:
    params = DriverParams()
    fast = HumanPolicy("fast", PolicyKind.FOLLOW, v_ref_mps=15.0)
    slow = HumanPolicy("slow", PolicyKind.FOLLOW, v_ref_mps=8.0)
    u = predicted_accelerations((fast, slow), params, -40.0, 12.0, -80.0, 12.0, 0.1)
    assert u == pytest.approx([params.k_v * 3.0, -min(params.k_v * 4.0, params.brake_limit_mps2)])


@pytest.mark.slow
@pytest.mark.parametrize("scenario_name", ["merge", "intersection"])
def test_inference_identifies_the_policy_in_the_belief_s_own_world(scenario_name: str) -> None:
    """Noise-free world = belief: the inferred policy is never wrong, and it is known
    within the episode for every seed where the HV branched."""
    scenario = load_scenario(
        scenario_name, **{"planner.name": "branch", "planner.observation": "inferred"}
    )
    # seeds whose HVs take every policy: keep / fast / slow; stop x 3 / cross
    seeds = {"merge": (0, 3, 4), "intersection": (0, 1, 3)}[scenario_name]
    decided = 0
    for seed in seeds:
        summary = run_episode(scenario.with_random_initial(seed), seed=seed).summary
        assert not summary["collision"]
        assert summary["inference_wrong"] == 0
        assert summary["inference_wrong_cycles"] == 0
        decided += summary["inference_delay_s"] is not None
    assert decided == 3


# -- SUMO-driven HVs ------------------------------------------------------------------
@pytest.mark.slow
def test_a_sumo_driven_hv_interacts_and_is_inferred() -> None:
    scenario = load_scenario("merge", **{"planner.name": "branch", "world.human.driver": "sumo"})
    assert scenario.simulated.humans[0].settings.sumo is not None
    result = run_episode(scenario, seed=0)
    summary, records = result.summary, result.records
    assert summary["hv_decision"] == "sumo"
    assert not summary["collision"] and not summary["sumo_collisions"]
    assert set(records["human_policy"]) == {"sumo"}
    # SUMO moved it (it is not frozen) and no label reached the planner: inferred
    assert records["human_xi_m"].max() > records["human_xi_m"].iloc[0] + 100.0
    assert "inference" in summary and summary["inference"]["human"]["truth"] is None


# -- the safety layer -----------------------------------------------------------------
def test_front_invariant_by_hand() -> None:
    """AV 20 m/s braking 8 m/s^2 stops in 25 m; HV 20 m/s braking 4 m/s^2 in 50 m."""
    # HV front 30 m ahead, 5 m long: its rear stops at 30 + 50 - 5 = 75 m; the AV,
    # holding 0 m/s^2 for 0.2 s, stops at 4 + 25 = 29 m: holds.
    assert stops_behind(0.0, 20.0, 0.0, 0.2, 8.0, 30.0, 20.0, 4.0, 5.0)
    # a stopped HV 20 m ahead: rear at 15 m; the AV stops at 29 m: broken
    assert not stops_behind(0.0, 20.0, 0.0, 0.2, 8.0, 20.0, 0.0, 4.0, 5.0)
    # braking now: 20^2 / 16 = 25 m minus what the 0.2 s at -8 saves: 25 m - still broken
    assert not stops_behind(0.0, 20.0, -8.0, 0.2, 8.0, 20.0, 0.0, 4.0, 5.0)
    assert stops_behind(0.0, 20.0, -8.0, 0.2, 8.0, 31.0, 0.0, 4.0, 5.0)  # rear 26 m
    # at rest 0.5 m apart but closer on the way (the AV brakes harder than the HV):
    # AV 14 m/s holds 0.2 s, stops at 2.8 + 14^2/16 = 15.05 m; HV 10 m/s from 8.05 m
    # stops at 8.05 + 10^2/8 = 20.55 m, rear 15.55 m. Speeds meet at t = 1.4 s: AV at
    # 2.8 + 14 * 1.2 - 4 * 1.2^2 = 13.84 m, HV rear at 8.05 + 14 - 2 * 1.4^2 - 5 = 13.13 m
    assert not stops_behind(0.0, 14.0, 0.0, 0.2, 8.0, 8.05, 10.0, 4.0, 5.0)
    assert stops_behind(0.0, 14.0, 0.0, 0.2, 8.0, 8.05 + 1.22, 10.0, 4.0, 5.0)  # +0.71 m +0.5


def test_the_safety_layer_wraps_the_kinds_with_an_hv() -> None:
    merge = make_planner("branch", load_scenario("merge", **{"planner.deadline_ms": math.inf}))
    assert isinstance(merge, SafetyLayer) and merge.active and not merge.crossing
    off = load_scenario("merge", **{"planner.safety_layer": False})
    assert not isinstance(make_planner("idm", off), SafetyLayer)
    crossing = make_planner("idm", load_scenario("intersection"))
    assert isinstance(crossing, SafetyLayer) and crossing.crossing and not crossing.active
    assert not isinstance(make_planner("idm", load_scenario("traffic_light")), SafetyLayer)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 12])
def test_the_tailgater_no_longer_hits_the_av(seed: int) -> None:
    """The issue's case: an HV keeping 8 m instead of the believed 12 m. Without the
    layer the fallback's braking makes it rear-end the AV; with it, the AV drives on."""
    over = {**TAILGATER, "planner.name": "branch"}
    without = load_scenario("merge", **over, **{"planner.safety_layer": False})
    assert run_episode(without.with_random_initial(seed), seed=seed).summary["collision"]
    with_layer = load_scenario("merge", **over).with_random_initial(seed)
    summary = run_episode(with_layer, seed=seed).summary
    assert not summary["collision"] and not summary["sumo_collisions"]
    assert summary["safety_overrides"] > 0
    assert summary["min_gap_m"] > 0.0


#: The robustness study's two tailgater collisions before the committed-AV rule
#: (seeds 167 with labels, 107 inferred; initial states as the study drew them): the
#: planner found no plan 1 s before the merge point, the AV 4 m ahead of the HV and
#: unable to stop before it, and its fallback braked in front of the tailgater.
STUDY_TAILGATER_CASES = {
    "s167_labels": (167, "oracle", 208.592939, 11.690169, 210.963259, 12.733629,
                    261.619099, 12.476603),
    "s107_inferred": (107, "inferred", 216.480884, 11.429187, 224.899, 10.473243,
                      251.847185, 10.634169),
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(STUDY_TAILGATER_CASES))
def test_a_committed_av_drives_on_ahead_of_the_tailgater(case: str) -> None:
    """Committed to the merge ahead of the HV, the AV's fallback drives on instead of
    braking in front of it: no collision, and without the layer the case is real.

    The planner is the one the study ran (the nudged warm start only): with the second
    warm start (``unnudged_start``, 867fbf1) seed 107 no longer ends up committed in
    front of the tailgater at all (4.4 m clear without the layer), which would leave
    nothing for the layer to do. With the layer the current planner is safe too."""
    seed, observation, *state = STUDY_TAILGATER_CASES[case]
    keys = ("ego.depart_pos_m", "ego.depart_speed_mps", "human.depart_pos_m",
            "human.depart_speed_mps", "human.s_br_m", "human.v_ref_before_mps")  # fmt: skip
    over = {**dict(zip(keys, state, strict=True)), "planner.observation": observation}

    def episode(scenario_overrides: dict[str, object], as_studied: bool) -> dict:
        scenario = load_scenario("merge_tailgater", **over, **scenario_overrides)
        planner = make_planner(scenario.settings.planner.name, scenario)
        if as_studied:
            mpc = innermost(planner)
            mpc.solver_settings = replace(mpc.solver_settings, unnudged_start=False)
        return run_episode(scenario, planner, seed=seed, stop_at_s=10.0).summary

    # both collisions came at 7.2-7.5 s; by 10 s the AV is 20 m past the merge point
    assert episode({"planner.safety_layer": False}, as_studied=True)["collision"]
    for as_studied in (True, False):
        summary = episode({}, as_studied)
        assert not summary["collision"] and not summary["sumo_collisions"], as_studied
        assert summary["min_gap_m"] > 1.0
        assert summary["safety_overrides"] > 0


@pytest.mark.slow
def test_a_committed_av_clears_the_crossing_instead_of_braking_in_it() -> None:
    """robustness_intersection's noise_0.5 cell, seed 142 (the initial state as the study
    drew it): the noisy HV comes early, the planner finds no plan while the AV is inside
    the zone, and its fallback braked there (0.57 m into the margin); the layer drives
    it on through the zone."""
    state = {"ego.depart_pos_m": 224.848481, "ego.depart_speed_mps": 11.421534,
             "human.depart_pos_m": 224.04683, "human.depart_speed_mps": 11.974294,
             "human.s_br_m": 249.629007, "human.v_ref_before_mps": 8.629626}  # fmt: skip
    # the layer's rule alone: without the tube (which keeps this AV out of the trouble)
    world = {"world.human.accel_noise_mps2": 0.5, "planner.name": "branch",
             "planner.tube.kappa": 0.0}  # fmt: skip
    without = load_scenario("intersection", **state, **world, **{"planner.safety_layer": False})
    assert run_episode(without, seed=142, stop_at_s=8.0).summary["min_gap_m"] < -0.5
    summary = run_episode(load_scenario("intersection", **state, **world), seed=142,
                          stop_at_s=8.0).summary  # fmt: skip
    assert not summary["collision"] and summary["min_gap_m"] > 0.0
    assert summary["safety_overrides"] > 0


@pytest.mark.slow
def test_the_tube_keeps_a_planned_exit_clear_of_a_noisy_hv() -> None:
    """robustness_intersection's noise_0.5 cell, seed 195: the plan leaves the zone with
    the constraint's centimetre to spare, the noisy HV comes 3 cm early (2.6 cm into the
    zone's margin, the layer's drive-through too late); with the tube measured from the
    HV's speeds the AV keeps clear. In the belief's world the tube changes nothing."""
    state = {"ego.depart_pos_m": 222.732801, "ego.depart_speed_mps": 10.637184,
             "human.depart_pos_m": 224.616884, "human.depart_speed_mps": 11.035401,
             "human.s_br_m": 252.75564, "human.v_ref_before_mps": 11.74445,
             "planner.name": "branch"}  # fmt: skip
    noise = {"world.human.accel_noise_mps2": 0.5}
    no_tube = {"planner.tube.kappa": 0.0}
    without = run_episode(load_scenario("intersection", **state, **noise, **no_tube), seed=195)
    assert without.summary["collision"] and without.summary["min_gap_m"] < 0.0
    summary = run_episode(load_scenario("intersection", **state, **noise), seed=195).summary
    assert not summary["collision"] and summary["min_gap_m"] > 0.05
    nominal = [
        run_episode(load_scenario("intersection", **state, **extra), seed=195, stop_at_s=8.0)
        for extra in ({}, no_tube)
    ]
    a, b = (r.records.drop(columns=["solve_ms"]) for r in nominal)
    assert a.equals(b)


@pytest.mark.slow
@pytest.mark.parametrize(
    "world",
    [
        {"world.human.reaction_delay_s": 0.5},
        {"world.human.accel_noise_mps2": 0.5},
        {"world.human.driver.brake_limit_mps2": 2.0},
    ],
    ids=["delay", "noise", "courtesy"],
)
def test_robustness_cells_without_collision(world: dict[str, float]) -> None:
    """A subset of the robustness study's cells: Branch, 3 random initial states each."""
    scenario = load_scenario("merge", **world, **{"planner.name": "branch"})
    for seed in range(3):
        summary = run_episode(scenario.with_random_initial(seed), seed=seed).summary
        assert not summary["collision"], (world, seed, summary["min_gap_m"])


# -- Prescient knows the light's switch ---------------------------------------------------
def test_earliest_arrival_by_hand() -> None:
    assert earliest_arrival_s(0.0, 10.0, 3.0, 25.0) == 0.0
    # 10 m/s, 3 m/s^2: 10 t + 1.5 t^2 = 26 m at t = 2 s
    assert earliest_arrival_s(26.0, 10.0, 3.0, 25.0) == pytest.approx(2.0)
    # capped at 12 m/s after 2/3 s (7.33 m): the rest at 12 m/s
    assert earliest_arrival_s(31.3333333, 10.0, 3.0, 12.0) == pytest.approx(2 / 3 + 2.0)


@pytest.mark.slow
def test_prescient_is_a_lower_bound_at_a_sure_red_light() -> None:
    """p_red = 1 with Branch assuming 0.5: Prescient, knowing when the red turns green,
    is never worse than Branch (before, it planned as if red lasted forever)."""
    over = {"decision.p_red": 1.0, "decision.assumed_p_red": 0.5}
    for seed in range(2):
        costs = {}
        for name in ("prescient", "branch"):
            scenario = load_scenario("traffic_light", **over, **{"planner.name": name})
            summary = run_episode(scenario.with_random_initial(seed), seed=seed).summary
            assert not summary["red_light_violation"]
            costs[name] = summary["closed_loop_cost"]
        assert costs["prescient"] <= costs["branch"] + 1e-6, costs


# -- the study's collision bound --------------------------------------------------------
def test_collision_upper_bound_is_clopper_pearson() -> None:
    from sumo_branch.study.report import rate_upper_95

    assert rate_upper_95(0, 200) == pytest.approx(1 - 0.05 ** (1 / 200))  # ~3 / n
    assert rate_upper_95(1, 10) == pytest.approx(0.3942, abs=1e-4)  # the table value
    assert rate_upper_95(5, 5) == 1.0
    assert math.isnan(rate_upper_95(0, 0))


def test_a_wrapped_planner_s_settings_are_the_inner_planner_s() -> None:
    """``make_planner`` may wrap (inference, safety layer): setting the deadline on
    what it returns must set the planner's, not a copy on the wrapper."""
    scenario = load_scenario("merge", **{"planner.observation": "inferred"})
    planner = make_planner("branch", scenario)
    inner = planner.inner.inner  # SafetyLayer(InferringPlanner(TreeMpcPlanner))
    planner.deadline_ms = 12.5
    assert inner.deadline_ms == 12.5 and planner.deadline_ms == 12.5
    assert "deadline_ms" not in vars(planner)


@pytest.mark.parametrize("observation", ["oracle", "inferred"])
def test_wrapping_leaves_the_inner_planner_s_state_alone(observation: str) -> None:
    """The wrappers' own state (posteriors, settings ...) stays on the wrappers."""
    from sumo_branch.planners.base import innermost
    from sumo_branch.planners.mpc import TreeMpcPlanner

    scenario = load_scenario("merge", **{"planner.observation": observation})
    reference = vars(TreeMpcPlanner(scenario, make_planner("branch", scenario).config))
    planner = make_planner("branch", scenario)
    inner = innermost(planner)
    assert set(vars(inner)) == set(reference)  # nothing added to the MPC
    wrapper = planner
    while wrapper is not inner:
        assert set(vars(wrapper)) <= type(wrapper).OWN
        wrapper = wrapper.inner
    with pytest.raises(AttributeError, match="neither its own"):
        planner.no_such_setting = 1
    # a patch of the MPC through the wrapper, and its undo (what monkeypatch does)
    patch = pytest.MonkeyPatch()
    patch.setattr(planner, "_cycle", lambda *args: None)
    assert inner._cycle(None) is None
    patch.undo()
    assert inner._cycle.__func__ is TreeMpcPlanner._cycle  # the method again


def test_robustness_table_pairs_each_world_with_the_nominal() -> None:
    """analysis/robustness.py: per variant and world, the cost minus the nominal world's
    on the same seeds, collisions with their bound, failed episodes kept in view."""
    import importlib.util

    import pandas as pd

    from sumo_branch.scenario import REPO_ROOT

    spec = importlib.util.spec_from_file_location(
        "robustness", REPO_ROOT / "analysis" / "robustness.py"
    )
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    rows = []
    for seed, base in enumerate((10.0, 20.0, 30.0)):
        for world, extra, collision in (
            ("nominal", 0.0, False),
            ("tailgater", 5.0 + seed, seed == 2),
        ):
            rows.append(
                {"variant": "branch", "world": world, "seed": seed, "status": "ok",
                 "closed_loop_cost": base + extra, "collision": collision,
                 "planning_cycles": 100, "safety_overrides": 2, "fallbacks": 4,
                 "min_gap_m": 3.0 - seed}
            )  # fmt: skip
    rows.append({"variant": "branch", "world": "noise", "seed": 0, "status": "failed"})
    table = module.robustness_table(pd.DataFrame(rows)).set_index("world")
    tail = table.loc["tailgater"]
    assert tail["vs_nominal"] == pytest.approx(6.0)  # mean of 5, 6, 7
    assert tail["collisions"] == 1 and tail["collision_ub95_pct"] == pytest.approx(
        100 * 0.8646, abs=0.01
    )  # one in three: the 95 % bound by hand, 1 - 0.05 = (1 - p)^3 + 3 p (1 - p)^2
    assert tail["overrides_per_100"] == pytest.approx(2.0) and tail["min_gap_m"] == 1.0
    assert table.loc["nominal", "vs_nominal"] == 0.0
    assert table.loc["noise", "failed"] == 1 and table.loc["noise", "episodes"] == 0
    assert tail["contacts"] == 1  # the merge's bumper gap: every collision is a contact
    # a crossing's gap includes its 1 m zone margin: -0.5 m is inside it, -1.5 m is not
    crossing = pd.DataFrame(
        [
            {**rows[0], "seed": s, "collision": True, "min_gap_m": g}
            for s, g in enumerate((-0.5, -1.5))
        ]
    )
    inside = module.robustness_table(crossing, margin_m=1.0).iloc[0]
    assert inside["collisions"] == 2 and inside["contacts"] == 1


class _FallingBack:
    """A planner whose every plan is a fallback applying ``u`` [m/s^2]."""

    name = "falling_back"

    def __init__(self, u: float) -> None:
        self.u = u

    def plan(self, observation: Observation) -> Plan:
        return Plan(u0_mps2=self.u, status="fallback: test", fallback=True)


def _merge_view(xi_a: float, v_a: float, hv: tuple[float, float] | None) -> Observation:
    """merge_stream seen with the AV at ``xi_a`` and its tail HV at ``hv`` (the others gone)."""
    scenario = load_scenario("merge_stream")
    humans = tuple(
        HumanObservation(
            vehicle_id=h.vehicle_id,
            state=VehicleState(*hv) if hv is not None and i == 2 else None,
            ego_xi_m=xi_a + scenario.ego_conflict.s_conflict_m - h.ego_conflict.s_conflict_m,
            branched=True,
        )
        for i, h in enumerate(scenario.humans)
    )
    return Observation(t_s=11.2, ego=VehicleState(xi_a, v_a), ego_u_prev_mps2=0.0, humans=humans)


@pytest.mark.parametrize(
    ("hv", "stops"),
    [
        ((-0.7, 0.8), True),  # the study's case (merge_stream, tailgater, seed 71): beside
        ((-12.0, 0.8), False),  # well behind: entering ahead of it is the planner's call
        ((8.0, 3.0), False),  # its rear 3 m ahead of the AV's front: no overlap
        (None, False),
    ],
)
def test_the_av_does_not_enter_beside_an_hv(hv: tuple[float, float] | None, stops: bool) -> None:
    """The entry rule by hand: 0.2 m before the merge point at 1.1 m/s, +3 m/s^2 for a
    0.2 s period ends 0.09 m past it (committed); an HV whose front will be between the
    AV's rear and 5.5 m ahead of its front is beside it: brake to stop before the merge
    point (1.1^2 / (2 * 0.2) = 3.0 m/s^2)."""
    scenario = load_scenario("merge_stream")
    layer = SafetyLayer(_FallingBack(3.0), scenario)
    plan = layer.plan(_merge_view(-0.2, 1.1, hv))
    # a planner's own plan is never changed by it (its prediction may have the HV brake)
    own = SafetyLayer(ScriptedPlanner(lambda t: 3.0), scenario).plan(_merge_view(-0.2, 1.1, hv))
    assert own.u0_mps2 == 3.0 and "safety" not in own.info
    # 8.5 m before the merge point at 10 m/s (seed 62's cycle at 8.6 s, inferred) with
    # the tail HV's front 3.8 m behind the AV's: committed after this period, but the AV
    # reaches the merge point 0.82 s later, the HV (7.5 m/s) 6.2 m behind it: not beside
    assert SafetyLayer(_FallingBack(2.0), scenario).plan(
        _merge_view(-8.5, 10.0, (-12.3, 7.5))
    ).u0_mps2 == pytest.approx(2.0)
    if stops:
        assert plan.u0_mps2 == pytest.approx(-(1.1**2) / (2 * 0.2))
        assert plan.info["safety"]["rule"].startswith("entry")
        assert layer.overrides == 1
    else:
        assert plan.u0_mps2 == 3.0 and "safety" not in plan.info
    # from a standstill one period at +3 m/s^2 does not commit it (0.14 m before)
    assert layer.plan(_merge_view(-0.2, 0.0, hv)).u0_mps2 == 3.0


def _side_by_side_at_the_merge(hold: bool) -> tuple[dict[str, str], list[str]]:
    """merge_stream's AV and tail HV standing side by side inside the merge junction (as
    in its tailgater world's window end), handed back to SUMO: with ``hold`` the way the
    loop does it (the one further from its lane's end held until the other has left the
    junction), else both at once. Returns what was held and SUMO's colliding vehicles."""
    from pathlib import Path
    from tempfile import TemporaryDirectory

    from sumo_branch.cosim import _controlled_vehicles, _held_beside, release_when_clear
    from sumo_branch.sumo.routes import write_route_file
    from sumo_branch.sumo.session import SumoRun, SumoSession

    scenario = load_scenario("merge_stream")
    with TemporaryDirectory() as scratch:
        routes = write_route_file(Path(scratch) / "v.rou.xml", _controlled_vehicles(scenario))
        run = SumoRun(scenario.network_file, (routes,), 0.1, 0, 60.0)
        with SumoSession(run) as sim:
            sim.step()
            for vehicle_id in sim.vehicle_ids():
                if vehicle_id in ("ego", "human_3"):
                    sim.take_control(vehicle_id)
                else:
                    sim.api.vehicle.remove(vehicle_id)
            sim.api.vehicle.moveTo("ego", ":merge_0_0", 12.7)
            sim.api.vehicle.moveTo("human_3", ":merge_1_0", 11.8)
            for vehicle_id in ("ego", "human_3"):
                sim.set_speed(vehicle_id, 0.0)
            sim.step()
            held = _held_beside(sim, ["ego", "human_3"]) if hold else {}
            chosen = dict(held)
            for vehicle_id in ("ego", "human_3"):
                if vehicle_id not in held:
                    sim.release(vehicle_id)
            colliding: list[str] = []
            for _ in range(60):
                release_when_clear(sim, held)
                sim.step()
                colliding += sim.colliding_vehicles()
            return chosen, colliding


@pytest.mark.sumo
def test_a_pair_standing_side_by_side_in_a_junction_is_handed_back_one_at_a_time() -> None:
    _, together = _side_by_side_at_the_merge(hold=False)
    assert set(together) == {"ego", "human_3"}  # what the hand-back did before
    held, one_at_a_time = _side_by_side_at_the_merge(hold=True)
    assert held == {"human_3": "ego"}  # the AV is nearer its lane's end: it goes first
    assert one_at_a_time == []
