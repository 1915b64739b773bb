"""The registered tree MPC planners: four configurations of one builder."""

from __future__ import annotations

from ...scenario import Scenario
from ..base import register_planner
from .planner import TreeMpcConfig, TreeMpcPlanner

#: Weight of a contingency branch in Contingency MPC's objective (nominal: 1).
CONTINGENCY_WEIGHT = 1e-3

BRANCH = TreeMpcConfig("branch")
ROBUST = TreeMpcConfig("robust", tie_all=True)
PRESCIENT = TreeMpcConfig("prescient", prescient=True)
CONTINGENCY = TreeMpcConfig("contingency", contingency_weight=CONTINGENCY_WEIGHT)

CONFIGS: dict[str, TreeMpcConfig] = {c.name: c for c in (BRANCH, ROBUST, PRESCIENT, CONTINGENCY)}


@register_planner(
    "branch",
    "Branch MPC (paper): scenario tree over the HV's policies, probability-weighted cost",
)
def _make_branch(scenario: Scenario) -> TreeMpcPlanner:
    return TreeMpcPlanner(scenario, BRANCH)


@register_planner("robust", "Robust MPC: one AV trajectory safe for every HV branch")
def _make_robust(scenario: Scenario) -> TreeMpcPlanner:
    return TreeMpcPlanner(scenario, ROBUST)


@register_planner(
    "prescient", "Prescient MPC: knows the realised branch in advance (oracle lower bound)"
)
def _make_prescient(scenario: Scenario) -> TreeMpcPlanner:
    return TreeMpcPlanner(scenario, PRESCIENT)


@register_planner(
    "contingency",
    "Contingency MPC: the nominal branch carries the cost, the others only constraints",
)
def _make_contingency(scenario: Scenario) -> TreeMpcPlanner:
    return TreeMpcPlanner(scenario, CONTINGENCY)
