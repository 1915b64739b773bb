"""Tree MPC planners (Branch, Robust, Prescient, Contingency) over one problem builder.

- :mod:`.problem` — the NLP of one order combination, stage-structured, built once;
- :mod:`.parameters` — the typed parameter values of a cycle and their layout in the NLP;
- :mod:`.cycle` — a cycle's data, solver routes, per-combination records, the best solved;
- :mod:`.solver` — the solvers (SQP with HPIPM, Ipopt), their settings, the result type;
- :mod:`.pruning` — relaxations that prove an order combination infeasible;
- :mod:`.bounds` — lower bounds that prove a combination no better than one solved;
- :mod:`.planner` — the planner: tree of the cycle, order selection, warm starts, fallback;
- :mod:`.variants` — the four configurations (named in ``planners.registry``).
"""

from __future__ import annotations

from .planner import TreeMpcConfig, TreeMpcPlanner
from .problem import ProblemSpec, TreeProblem
from .variants import CONFIGS

__all__ = ["CONFIGS", "ProblemSpec", "TreeMpcConfig", "TreeMpcPlanner", "TreeProblem"]
