"""The stronger reference route: the project's NLPs, Ipopt warm-started, no selection.

What a competent user writes without the project's pruning, bounds and SQP route: the
same tree problems (:class:`~sumo_branch.planners.mpc.problem.TreeProblem`, an ``nlpsol``
built once per process, the cycle's data passed as parameters — so CasADi's build time
is not in the ratio), every order combination of the cycle solved on the whole tree by
Ipopt (the project's options) from that combination's solution last cycle shifted by
the elapsed steps, else the order-aware guess; the cheapest feasible one kept. The ratio
warm-Ipopt / default measures the project's route (order selection, SQP with HPIPM),
not CasADi's construction.
"""

from __future__ import annotations

from sumo_branch.planners.base import Observation
from sumo_branch.planners.mpc.cycle import CombinationRecord, Cycle, Solved
from sumo_branch.planners.mpc.planner import TreeMpcConfig, TreeMpcPlanner
from sumo_branch.planners.mpc.problem import AHEAD
from sumo_branch.planners.mpc.solver import IPOPT
from sumo_branch.scenario import Scenario


class WarmIpoptPlanner(TreeMpcPlanner):
    """The stronger reference (see the module docstring).

    Args:
        scenario: the scenario (its ``planner.deadline_ms`` is ignored: no deadline).
        config: the tree MPC variant.
    """

    def __init__(self, scenario: Scenario, config: TreeMpcConfig) -> None:
        super().__init__(scenario, config)
        self.name = f"{config.name}-warm-ipopt"
        self.deadline_ms = float("inf")

    def sync_from(self, planner: TreeMpcPlanner) -> None:
        """Take over another planner's history and its solutions of last cycle (the warm
        starts), so both solve the same tree from the same history."""
        self.adopt_history(planner)
        self._warm = dict(planner.warm_solutions())

    def _solve_all(
        self, observation: Observation, cycle: Cycle
    ) -> tuple[Solved | None, list[CombinationRecord]]:
        best: Solved | None = None
        tried = []
        for orders in cycle.combinations:
            problem = self.problem(orders)
            w = self._warm_inputs(orders, observation.t_s)
            if w is None:
                w = self._order_inputs(orders, cycle.tree.k_known, shared=AHEAD)
            result = problem.solve(cycle.p, problem.rollout(w, cycle.p), IPOPT)
            cost = float(result.f) if result.success else None
            tried.append(
                CombinationRecord(
                    orders, result.status, cost, result.iterations, 1, result.solve_ms, IPOPT
                )
            )
            if not result.success:
                self._warm.pop(orders, None)
                continue
            prediction = problem.predict(result.x, cycle.p)
            self._warm[orders] = (observation.t_s, prediction.u)
            if best is None or result.f < best.result.f:
                best = Solved(orders, result, prediction)
        return best, tried
