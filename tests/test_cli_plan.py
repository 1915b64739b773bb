"""``sumo-branch plan`` for every planner and scenario: one cycle as JSON, and the figure."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sumo_branch.cli import main

pytestmark = pytest.mark.sumo

PLANNERS = ("branch", "robust", "prescient", "contingency")


@pytest.mark.parametrize("scenario", ["merge", "intersection", "traffic_light"])
def test_plan_json_for_every_planner(scenario: str, capsys: pytest.CaptureFixture) -> None:
    for planner in PLANNERS:
        assert main(["plan", scenario, "--planner", planner, "--at", "1.0", "--json"]) == 0
        plan = json.loads(capsys.readouterr().out)
        assert plan["planner"] == planner and plan["t"] == pytest.approx(1.0)
        assert plan["status"] == "ok", (scenario, planner, plan["status"])
        assert plan["solve_ms"] > 0.0 and plan["cost"] is not None
        branches = plan["branches"]
        assert branches, (scenario, planner)
        weights = sorted(b["probability"] for b in branches)
        if planner == "contingency" and len(branches) > 1:
            # the nominal branch carries the cost, the contingencies a token weight
            assert weights[-1] == pytest.approx(1.0) and weights[-2] < 0.01
        else:
            assert sum(weights) == pytest.approx(1.0)
        for branch in branches:
            assert {"policy", "probability", "order", "av", "hv"} <= set(branch)
            av = branch["av"]
            assert len(av["t"]) == len(av["s"]) == len(av["v"]) >= 30  # >= 6 s at 0.2 s
            assert av["t"][0] == pytest.approx(1.0)
            if scenario != "traffic_light":
                assert branch["order"] in ("ahead", "behind")
                assert len(branch["hv"]["s"]) == len(av["s"])
        assert plan["u0"] == pytest.approx(branches[0]["av"]["u"][0], abs=1e-9)


def test_plan_plot_writes_png_and_pdf(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    target = tmp_path / "merge_cycle.png"
    assert main(["plan", "merge", "--planner", "branch", "--at", "2.0", "--plot", str(target)]) == 0
    assert target.stat().st_size > 10_000
    assert target.with_suffix(".pdf").stat().st_size > 5_000
    assert "wrote" in capsys.readouterr().out
