"""The reference route: the tree problem written with CasADi ``Opti`` from the paper.

This is the yardstick of the benchmark: the planning cycle as a user would first write it
from the paper — every cycle, for every order combination, a new ``Opti`` problem (inputs
and states of every branch as variables, the dynamics, the HV policies, the observation
ties and the safety rows as constraints in the paper's ``fmax``/``fmin`` form, the
probability-weighted stage costs as the objective), solved by Ipopt with its default
options (only its printing silenced), warm-started from the same combination's
solution last cycle or else from the same order-aware guess as the project's planner,
and the cheapest feasible combination kept. It shares with the project only what a user
would: the models (``sumo_branch.models``), the scenario tree and the cycle's set-up
(the tree, the parameter values, which combinations matter: the planner's own code, so
both routes solve the same problems), and the ``Plan`` it returns.

:func:`tight_solution` is the answer both routes are checked against: every combination
of the cycle solved with Ipopt to a tolerance of 1e-10 from several starting points
(both routes' solutions and the order-aware guesses), the best kept.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from sumo_branch.models.cost import stage_cost
from sumo_branch.models.decision import p_cross_at
from sumo_branch.models.humans import HumanPolicy, PolicyKind, av_leads, policy_acceleration
from sumo_branch.models.vehicle import step
from sumo_branch.planners.base import Observation
from sumo_branch.planners.mpc.cycle import CombinationRecord, Cycle, Solved
from sumo_branch.planners.mpc.numeric import NumericFunction
from sumo_branch.planners.mpc.parameters import CycleParameters
from sumo_branch.planners.mpc.planner import TreeMpcConfig, TreeMpcPlanner
from sumo_branch.planners.mpc.problem import (
    AHEAD,
    SAFETY_MARGIN_M,
    NlpResult,
    Orders,
    Prediction,
    ProblemSpec,
    tree_problem,
)
from sumo_branch.planners.mpc.solver import IPOPT, SolverSettings
from sumo_branch.scenario import Scenario

#: Ipopt's options for the reference route: its defaults, printing silenced.
DEFAULT_OPTIONS: dict[str, Any] = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
#: A solution violating the paper's constraints by more than this is not accepted [m].
FEASIBILITY_TOL = 1e-4


@dataclass(frozen=True)
class PaperSolution:
    """One combination solved by :class:`PaperProblem`.

    Attributes:
        success: Ipopt converged to a feasible point.
        status: Ipopt's return status.
        cost: the objective ``sum_j P_j J_j`` (``inf`` on failure).
        u: applied inputs ``(N, J)`` [m/s^2].
        prediction: the trajectories (``None`` on failure).
        iterations: Ipopt iterations.
    """

    success: bool
    status: str
    cost: float
    u: np.ndarray
    prediction: Prediction | None
    iterations: int


class PaperProblem:
    """One order combination of one cycle as an ``Opti`` problem (rebuilt per cycle).

    Args:
        spec: the tree problem's constants (horizon, limits, weights, geometry).
        values: the cycle's parameter values (initial states, masks, probabilities).
        orders: the combination.
    """

    def __init__(self, spec: ProblemSpec, values: CycleParameters, orders: Orders) -> None:
        self.spec = spec
        self.orders = orders
        n, n_br, dt = spec.n_steps, spec.n_branches, spec.dt_s
        human = spec.has_human
        opti = ca.Opti()
        self.opti = opti
        self.U = opti.variable(n, n_br)
        self.XA = opti.variable(n + 1, n_br)
        self.VA = opti.variable(n + 1, n_br)
        self.XH = opti.variable(n + 1, n_br) if human else None
        self.VH = opti.variable(n + 1, n_br) if human else None
        x0_a = np.asarray(values.x0_a, dtype=float).ravel()
        tied = np.asarray(values.tied, dtype=float) > 0.5
        anchor = int(np.argmax(values.anchor))
        relax = np.asarray(values.relax, dtype=float).ravel() > 0.5
        hv_before = np.asarray(values.hv_before, dtype=float) > 0.5
        u_prev, v_ref = float(values.u_prev), float(values.v_ref)
        opti.subject_to(self.XA[0, :] == x0_a[0])
        opti.subject_to(self.VA[0, :] == x0_a[1])
        opti.subject_to(opti.bounded(-spec.brake_max_mps2, ca.vec(self.U), spec.accel_max_mps2))
        opti.subject_to(opti.bounded(0.0, ca.vec(self.VA[1:, :]), spec.v_max_mps))
        if human:
            x0_h = np.asarray(values.x0_h, dtype=float).ravel()
            opti.subject_to(self.XH[0, :] == x0_h[0])
            opti.subject_to(self.VH[0, :] == x0_h[1])
            before = HumanPolicy("before", PolicyKind.TRACK, float(values.v_ref_before))
            v_ref_h = np.asarray(values.v_ref_h, dtype=float).ravel()
            xi_stop = np.asarray(values.xi_stop_h, dtype=float).ravel()
        self.uh = [[None] * n_br for _ in range(n)]
        costs = []
        for j in range(n_br):
            cost_j = 0
            if human:
                kind = spec.policy_kinds[j]
                assert kind is not None and spec.driver is not None
                after = HumanPolicy(spec.branches[j], kind, float(v_ref_h[j]), float(xi_stop[j]))
                reacts = spec.interaction and orders[j] == AHEAD and kind is PolicyKind.FOLLOW
            for k in range(n):
                u = self.U[k, j]
                if tied[k, j]:  # observation constraints (paper eq. observation_constraints)
                    opti.subject_to(u == self.U[k, anchor])
                xa_next, va_next = step(self.XA[k, j], self.VA[k, j], u, dt)
                opti.subject_to(self.XA[k + 1, j] == xa_next)
                opti.subject_to(self.VA[k + 1, j] == va_next)
                previous = u_prev if k == 0 else self.U[k - 1, j]
                cost_j += stage_cost(self.VA[k, j], u, previous, v_ref, spec.weights, dt)
                if human:
                    xh, vh, xa, va = self.XH[k, j], self.VH[k, j], self.XA[k, j], self.VA[k, j]
                    if hv_before[k, j]:
                        uh = policy_acceleration(before, spec.driver, xh, vh, xa, va, dt)
                    else:
                        ahead = av_leads(xh, xa) if reacts else False
                        uh = policy_acceleration(
                            after, spec.driver, xh, vh, xa, va, dt, av_ahead=ahead
                        )
                    self.uh[k][j] = uh
                    xh_next, vh_next = step(xh, vh, uh, dt)
                    opti.subject_to(self.XH[k + 1, j] == xh_next)
                    opti.subject_to(self.VH[k + 1, j] == vh_next)
                if not relax[j]:
                    self._safety(j, k)
            if not relax[j]:
                self._terminal(j)
            costs.append(cost_j)
        weights = self._weights(values, anchor)
        self.cost = sum(weights[j] * costs[j] for j in range(n_br))
        self.weights = weights
        opti.minimize(self.cost)

    def _weights(self, values: CycleParameters, anchor: int) -> list[Any]:
        """The branch probabilities: fixed, or ``[P_cross, 1 - P_cross]`` at branching."""
        spec = self.spec
        fixed = [float(p) for p in np.asarray(values.p_fixed, dtype=float).ravel()]
        if float(values.from_model) < 0.5:
            return fixed
        assert spec.decision is not None and self.XH is not None and self.VH is not None
        k = int(np.argmax(values.branch_onehot))
        xa, va = self.XA[k, anchor], self.VA[k, anchor]
        xh, vh = self.XH[k, anchor], self.VH[k, anchor]
        crossing = p_cross_at(xa, va, xh, vh, spec.human_zone_m, spec.human_length_m, spec.decision)
        return spec.conflict_kind.model_probabilities(spec.branches, crossing)

    def _safety(self, j: int, k: int) -> None:
        """The paper's safety rows at every SUMO step inside prediction step ``k``."""
        spec = self.spec
        for m in range(1, spec.substeps + 1):
            tau = spec.dt_s * m / spec.substeps
            xa = self.XA[k, j] + self.VA[k, j] * tau + 0.5 * self.U[k, j] * tau * tau
            xh = 0.0
            if self.XH is not None:
                xh = self.XH[k, j] + self.VH[k, j] * tau + 0.5 * self.uh[k][j] * tau * tau
            row = _paper_row(spec, self.orders[j], spec.branches[j], xa, xh)
            if row is not None:
                self.opti.subject_to(row + SAFETY_MARGIN_M <= 0)

    def _terminal(self, j: int) -> None:
        """The kind's terminal stopping row on the horizon's last states."""
        spec = self.spec
        n = spec.n_steps
        rule = spec.rule(self.orders[j], spec.branches[j])
        xh = 0.0 if self.XH is None else self.XH[n, j]
        row = None
        if rule is not None:
            row = rule.terminal_row(self.XA[n, j], self.VA[n, j], xh, spec.comfort_brake_mps2)
        if row is not None:
            self.opti.subject_to(row + SAFETY_MARGIN_M <= 0)

    # -- solving ------------------------------------------------------------------------
    def initial_guess(self, u: np.ndarray, values: CycleParameters) -> None:
        """Set the initial point: inputs ``u`` and the states they lead to."""
        xa, va, xh, vh, u_applied = _rollout(self.spec, values, self.orders, u)
        self.opti.set_initial(self.U, u_applied)
        self.opti.set_initial(self.XA, xa)
        self.opti.set_initial(self.VA, va)
        if self.XH is not None:
            self.opti.set_initial(self.XH, xh)
            self.opti.set_initial(self.VH, vh)

    def solve(self, options: Mapping[str, Any]) -> PaperSolution:
        """Solve with Ipopt; failures are a result, not an exception."""
        opti = self.opti
        opti.solver("ipopt", dict(options))
        try:
            solution = opti.solve()
            value = solution.value
            stats = solution.stats()
        except RuntimeError:
            value = opti.debug.value
            stats = opti.stats()
            status = str(stats.get("return_status", "error"))
            n, n_br = self.spec.n_steps, self.spec.n_branches
            return PaperSolution(
                False,
                status,
                float("inf"),
                np.zeros((n, n_br)),
                None,
                int(stats.get("iter_count", 0)),
            )
        status = str(stats.get("return_status", "unknown"))
        prediction = self._prediction(value)
        violation = self._violation()
        success = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        success = success and violation <= FEASIBILITY_TOL
        return PaperSolution(
            success,
            status if violation <= FEASIBILITY_TOL else "Constraint_Violation",
            float(value(self.cost)) if success else float("inf"),
            prediction.u,
            prediction,
            int(stats.get("iter_count", 0)),
        )

    def _violation(self) -> float:
        g = np.asarray(self.opti.debug.value(self.opti.g)).ravel()
        lbg = np.asarray(self.opti.debug.value(self.opti.lbg)).ravel()
        ubg = np.asarray(self.opti.debug.value(self.opti.ubg)).ravel()
        over = np.concatenate([lbg - g, g - ubg])
        over = over[np.isfinite(over)]
        return float(max(0.0, over.max())) if over.size else 0.0

    def _prediction(self, value: Any) -> Prediction:
        spec = self.spec
        n, n_br = spec.n_steps, spec.n_branches

        def matrix(x: Any, rows: int) -> np.ndarray:
            return np.asarray(value(x), dtype=float).reshape(rows, n_br)

        zeros = np.zeros((n + 1, n_br))
        vh = None if self.VH is None else matrix(self.VH, n + 1)
        uh = np.zeros((n, n_br)) if vh is None else np.diff(vh, axis=0) / spec.dt_s
        weights = np.array([w if isinstance(w, float) else float(value(w)) for w in self.weights])
        return Prediction(
            u=matrix(self.U, n),
            xi_a=matrix(self.XA, n + 1),
            v_a=matrix(self.VA, n + 1),
            xi_h=zeros if self.XH is None else matrix(self.XH, n + 1),
            v_h=zeros if vh is None else vh,
            u_h=uh,
            probability=weights,
            branch_cost=np.full(n_br, np.nan),
            p_model=weights,
        )


def _paper_row(spec: ProblemSpec, order: str, branch: str, xa: Any, xh: Any) -> Any:
    """The paper's safety expression ``g`` (``g + margin <= 0``) of one branch and instant.

    The kind's rule in its ``fmax`` / ``fmin`` form
    (:meth:`~sumo_branch.kinds.safety.YieldRule.row`): the merge's
    ``xi_A - fmax(0, xi_H - L_H - d)``, the intersection's "never both in the conflict
    zone" ``fmin(xi_A, Z_H + L_H - xi_H)``, the red light's ``xi_A + stop_offset``.
    """
    rule = spec.rule(order, branch)
    return None if rule is None else rule.row(xa, xh)


def _rollout(
    spec: ProblemSpec, values: CycleParameters, orders: Orders, u: np.ndarray
) -> tuple[np.ndarray, ...]:
    """States of inputs ``u`` (clipped to the speed bounds), on floats."""
    n, n_br, dt = spec.n_steps, spec.n_branches, spec.dt_s
    xa, va = np.zeros((n + 1, n_br)), np.zeros((n + 1, n_br))
    xh, vh = np.zeros((n + 1, n_br)), np.zeros((n + 1, n_br))
    applied = np.array(u, dtype=float, copy=True)
    x0_a = np.asarray(values.x0_a, dtype=float).ravel()
    xa[0], va[0] = x0_a
    hv_before = np.asarray(values.hv_before, dtype=float) > 0.5
    if spec.has_human:
        x0_h = np.asarray(values.x0_h, dtype=float).ravel()
        xh[0], vh[0] = x0_h
        before = HumanPolicy("before", PolicyKind.TRACK, float(values.v_ref_before))
        v_ref_h = np.asarray(values.v_ref_h, dtype=float).ravel()
        xi_stop = np.asarray(values.xi_stop_h, dtype=float).ravel()
    for j in range(n_br):
        for k in range(n):
            applied[k, j] = min(
                max(applied[k, j], -va[k, j] / dt), (spec.v_max_mps - va[k, j]) / dt
            )
            xa[k + 1, j], va[k + 1, j] = step(xa[k, j], va[k, j], applied[k, j], dt)
            if spec.has_human:
                kind = spec.policy_kinds[j]
                assert kind is not None and spec.driver is not None
                after = HumanPolicy(spec.branches[j], kind, float(v_ref_h[j]), float(xi_stop[j]))
                reacts = spec.interaction and orders[j] == AHEAD and kind is PolicyKind.FOLLOW
                policy = before if hv_before[k, j] else after
                ahead = bool(reacts and av_leads(xh[k, j], xa[k, j]))
                uh = float(
                    policy_acceleration(
                        policy,
                        spec.driver,
                        xh[k, j],
                        vh[k, j],
                        xa[k, j],
                        va[k, j],
                        dt,
                        av_ahead=ahead,
                    )
                )
                xh[k + 1, j], vh[k + 1, j] = step(xh[k, j], vh[k, j], uh, dt)
    return xa, va, xh, vh, applied


class ReferencePlanner(TreeMpcPlanner):
    """The reference route (see the module docstring): the project's cycle set-up,
    every combination solved by a new ``Opti`` problem with default Ipopt.

    Args:
        scenario: the scenario.
        config: the tree MPC variant.
        options: Ipopt's options (default: its defaults, printing silenced).
    """

    def __init__(
        self,
        scenario: Scenario,
        config: TreeMpcConfig,
        options: Mapping[str, Any] | None = None,
    ) -> None:
        self.options = dict(DEFAULT_OPTIONS if options is None else options)
        self._solutions: dict[Orders, tuple[float, np.ndarray]] = {}
        #: per combination of the last cycle: the applied inputs of its solution
        self.last_solutions: dict[Orders, np.ndarray] = {}
        super().__init__(scenario, config)
        self.name = f"{config.name}-reference"

    def _build(self) -> None:
        """Nothing is built ahead: the reference rebuilds every problem every cycle."""

    def sync_from(self, planner: TreeMpcPlanner) -> None:
        """Take over another planner's history: its last plan, the state its trees depend
        on, and its solutions of last cycle as warm starts (so both plan the same tree
        from the same history when the reference runs on a sample of the cycles)."""
        self.adopt_history(planner)
        self._solutions = dict(planner.warm_solutions())

    def _solve_all(
        self, observation: Observation, cycle: Cycle
    ) -> tuple[Solved | None, list[CombinationRecord]]:
        best: Solved | None = None
        tried = []
        self.last_solutions = {}
        for orders in cycle.combinations:
            start = time.perf_counter()
            problem = PaperProblem(self.spec, cycle.values, orders)
            problem.initial_guess(self._reference_guess(orders, observation, cycle), cycle.values)
            solution = problem.solve(self.options)
            elapsed = (time.perf_counter() - start) * 1e3
            tried.append(
                CombinationRecord(
                    orders,
                    solution.status,
                    solution.cost if solution.success else None,
                    solution.iterations,
                    1,
                    elapsed,
                    "opti-ipopt",
                )
            )
            if not solution.success or solution.prediction is None:
                self._solutions.pop(orders, None)
                continue
            self._solutions[orders] = (observation.t_s, solution.u)
            self.last_solutions[orders] = solution.u
            if best is None or solution.cost < best.result.f:
                result = NlpResult(
                    solution.status,
                    True,
                    solution.u.ravel(),
                    solution.cost,
                    np.zeros(0),
                    np.zeros(0),
                    solution.iterations,
                    elapsed,
                    "opti",
                )
                best = Solved(orders, result, solution.prediction)
        return best, tried

    def _reference_guess(
        self, orders: Orders, observation: Observation, cycle: Cycle
    ) -> np.ndarray:
        """Last cycle's solution of the combination shifted, else the order-aware guess."""
        source = self._solutions.get(orders)
        if source is not None:
            t_prev, u_prev = source
            shift = max(0, round((observation.t_s - t_prev) / self.dt_s))
            if shift < self.spec.n_steps:
                return np.vstack([u_prev[shift:], np.repeat(u_prev[-1:], shift, axis=0)])
        return self._order_inputs(orders, cycle.tree.k_known, shared=AHEAD)


@dataclass(frozen=True)
class TightAnswer:
    """The tight-tolerance solution of one cycle.

    Attributes:
        orders: the best combination (``None``: no combination solved).
        cost: its objective.
        u0: its first input [m/s^2].
        solves: Ipopt solves made.
        start: where the best solve started: ``route`` (a route's solution), ``guess``
            (the planner's order-aware guess) or ``independent`` (a start that owes
            nothing to the planner).
    """

    orders: Orders | None
    cost: float
    u0: float
    solves: int
    start: str = "-"


#: Ipopt settings of the tight solution (on the project's NLP of the cycle).
TIGHT_SETTINGS = SolverSettings(
    method=IPOPT, tol=1e-10, acceptable_tol=1e-9, max_iter=300, max_cpu_time_s=60.0, mu_init=0.1
)
#: ... and, from a route's solution, options that keep Ipopt at that point (a tiny barrier
#: and no push into the interior): an interior-point method started with the default
#: barrier leaves a non-smooth local minimum for another basin.
POLISH_OPTIONS: dict[str, Any] = {
    "ipopt.mu_init": 1e-8,
    "ipopt.mu_strategy": "monotone",
    "ipopt.bound_push": 1e-10,
    "ipopt.bound_frac": 1e-10,
    "ipopt.slack_bound_push": 1e-10,
    "ipopt.slack_bound_frac": 1e-10,
}
_POLISHERS: dict[tuple[ProblemSpec, Orders], NumericFunction] = {}


def _polisher(spec: ProblemSpec, orders: Orders) -> NumericFunction:
    key = (spec, orders)
    if key not in _POLISHERS:
        problem = tree_problem(spec, orders, TIGHT_SETTINGS)
        options = {**TIGHT_SETTINGS.ipopt_options(), **POLISH_OPTIONS}
        name = f"polish_{'_'.join(orders)}"
        _POLISHERS[key] = NumericFunction(ca.nlpsol(name, "ipopt", problem.nlp, options))
    return _POLISHERS[key]


def tight_solution(
    spec: ProblemSpec,
    cycle: Cycle,
    starts: Mapping[Orders, Sequence[np.ndarray]],
    order_guesses: Mapping[Orders, Sequence[np.ndarray]],
    independent: Sequence[np.ndarray] = (),
) -> TightAnswer:
    """The cycle solved with Ipopt to 1e-10 from every given start, the best kept.

    Every combination of the cycle is solved (no pruning, no bounds, the whole tree even
    once the branch is known), as the tree NLP of :mod:`sumo_branch.planners.mpc.problem`
    with Ipopt at a tolerance of 1e-10 (the reference route, on the cycles it runs,
    checks that the project's NLP and the paper's ``Opti`` form agree): from the routes'
    solutions both polished in place (:data:`POLISH_OPTIONS`) and with the default
    barrier, from the order-aware guesses with the default barrier.

    Args:
        spec: the tree problem's constants.
        cycle: the cycle (tree, values, combinations).
        starts: per combination, applied-input matrices ``(N, J)`` to start from (the
            routes' solutions).
        order_guesses: per combination, further guesses (the order-aware ones).
        independent: applied-input matrices ``(N, J)`` tried for every combination,
            owing nothing to the planner (multi-start: constant inputs).
    """
    from sumo_branch.planners.mpc.solver import solve as run_solver

    best: tuple[Orders, float, float, str] | None = None
    solves = 0
    for orders in cycle.combinations:
        problem = tree_problem(spec, orders, TIGHT_SETTINGS)
        routes = starts.get(orders, ())
        runs = [(u, True, "route") for u in routes]
        runs += [(u, False, "route") for u in routes]
        runs += [(u, False, "guess") for u in order_guesses.get(orders, ())]
        runs += [(u, False, "independent") for u in independent]
        for u, polish, source in runs:
            x0 = problem.rollout(u, cycle.p)
            if polish:
                result = run_solver(_polisher(spec, orders), IPOPT, x0, cycle.p, problem.bounds)
                if result.success:
                    violation = problem.violation(result.x, cycle.p)
                    result = result.checked(violation, TIGHT_SETTINGS.feasibility_tol)
            else:
                result = problem.solve(cycle.p, x0, IPOPT)
            solves += 1
            if not result.success:
                continue
            u0 = float(problem.predict(result.x, cycle.p).u[0, cycle.tree.anchor])
            if best is None or result.f < best[1]:
                best = (orders, float(result.f), u0, source)
    if best is None:
        return TightAnswer(None, float("nan"), float("nan"), solves)
    return TightAnswer(best[0], best[1], best[2], solves, best[3])
