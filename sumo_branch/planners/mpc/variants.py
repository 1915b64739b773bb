"""The tree MPC planners: four configurations of one builder (registered in ``..registry``)."""

from __future__ import annotations

from .planner import TreeMpcConfig

#: Weight of a contingency branch in Contingency MPC's objective (nominal: 1).
CONTINGENCY_WEIGHT = 1e-3

BRANCH = TreeMpcConfig("branch")
ROBUST = TreeMpcConfig("robust", tie_all=True)
PRESCIENT = TreeMpcConfig("prescient", prescient=True)
CONTINGENCY = TreeMpcConfig("contingency", contingency_weight=CONTINGENCY_WEIGHT)

CONFIGS: dict[str, TreeMpcConfig] = {c.name: c for c in (BRANCH, ROBUST, PRESCIENT, CONTINGENCY)}

#: One line per configuration (``sumo-branch scenarios`` lists them).
DESCRIPTIONS: dict[str, str] = {
    "branch": "Branch MPC (paper): scenario tree over the HV's policies, probability-weighted cost",
    "robust": "Robust MPC: one AV trajectory safe for every HV branch",
    "prescient": "Prescient MPC: knows the realised branch in advance (oracle lower bound)",
    "contingency": "Contingency MPC: the nominal branch carries the cost, the others only "
    "constraints",
}
