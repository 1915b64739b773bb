"""``sumo-branch plan`` for every planner and scenario: one cycle as JSON, and the figure.

The JSON plan is rebuilt into a ``Plan`` and run through the same numerical check as the
API's plans (``tests/plan_checks.py``), against the observation the command planned from.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

import sumo_branch.single_cycle as single_cycle
from sumo_branch.cli import main
from sumo_branch.plan_record import plan_from_dict
from sumo_branch.planners.mpc import CONFIGS
from sumo_branch.scenario import load_scenario
from tests.plan_checks import check_plan

pytestmark = pytest.mark.sumo

PLANNERS = ("branch", "robust", "prescient", "contingency")


@pytest.mark.parametrize("scenario", ["merge", "intersection", "traffic_light"])
def test_plan_json_for_every_planner(
    scenario: str, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[single_cycle.PlanningCycle] = []
    plan_at = single_cycle.plan_at

    def recording(*args, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(plan_at(*args, **kwargs))
        return seen[-1]

    monkeypatch.setattr(single_cycle, "plan_at", recording)  # to see the observation
    loaded = load_scenario(scenario)
    for planner in PLANNERS:
        assert main(["plan", scenario, "--planner", planner, "--at", "1.0", "--json"]) == 0
        document = json.loads(capsys.readouterr().out)
        assert document["planner"] == planner and document["t"] == pytest.approx(1.0)
        observation = seen[-1].observation
        assert observation.t_s == pytest.approx(document["t"])
        plan = plan_from_dict(document)
        check_plan(plan, loaded, observation, loaded.settings.planner.interaction)
        weights = sorted(b.probability for b in plan.branches)
        weight = CONFIGS["contingency"].contingency_weight
        if planner == "contingency" and len(plan.branches) > 1:
            # the nominal branch carries the cost, the contingencies the token weight
            assert weights == pytest.approx([weight] * (len(weights) - 1) + [1.0])
        else:
            assert sum(weights) == pytest.approx(1.0)


def test_plan_json_round_trip() -> None:
    """``plan_from_dict`` rebuilds what ``Plan.to_dict`` wrote (so the check above sees the
    JSON's plan, field for field)."""
    from sumo_branch.planners import make_planner
    from tests.test_mpc import merge_before_branching

    scenario = load_scenario("merge")
    plan = make_planner("branch", scenario).plan(merge_before_branching(scenario))
    document = json.loads(json.dumps(plan.to_dict(), allow_nan=False))
    assert plan_from_dict(document).to_dict() == plan.to_dict()


def test_plan_plot_writes_png_and_pdf(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from sumo_branch.figures import plan_figure, save_figure
    from sumo_branch.planners.base import Plan

    target = tmp_path / "merge_cycle.png"
    assert main(["plan", "merge", "--planner", "branch", "--at", "2.0", "--plot", str(target)]) == 0
    assert "wrote" in capsys.readouterr().out
    # the plan is drawn: both files are larger than the same figure without branches
    # (measured 116 vs 21 kB PNG, 23 vs 10 kB PDF)
    empty = tmp_path / "empty.png"
    with warnings.catch_warnings():  # an empty legend, as intended
        warnings.simplefilter("ignore", UserWarning)
        save_figure(plan_figure(Plan(u0_mps2=0.0), "merge, branch, t = 2.0 s"), empty)
    assert target.stat().st_size > empty.stat().st_size
    assert target.with_suffix(".pdf").stat().st_size > empty.with_suffix(".pdf").stat().st_size
