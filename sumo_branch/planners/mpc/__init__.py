"""Tree MPC planners (Branch, Robust, Prescient, Contingency) over one problem builder.

- :mod:`.problem` — the NLP of one order combination, built once with CasADi/Ipopt;
- :mod:`.solver` — Ipopt options and the result type;
- :mod:`.planner` — the planner: tree of the cycle, order enumeration, fallback;
- :mod:`.variants` — the four configurations, registered by name.
"""

from __future__ import annotations

from .planner import TreeMpcConfig, TreeMpcPlanner
from .problem import ProblemSpec, TreeProblem
from .variants import CONFIGS

__all__ = ["CONFIGS", "ProblemSpec", "TreeMpcConfig", "TreeMpcPlanner", "TreeProblem"]
