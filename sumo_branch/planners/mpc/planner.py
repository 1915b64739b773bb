"""Tree MPC planners: Branch, Robust, Prescient and Contingency as configurations of one builder.

Every planning cycle the planner

1. builds the :class:`~sumo_branch.tree.ScenarioTree` of the cycle from the observation
   (phase, branching step, observation window, probabilities);
2. fills the parameters of the problems built once in the constructor (one
   :class:`~.problem.TreeProblem` per order combination, and per branch and order the
   one-branch problem used once the branch is known) and selects the order combination
   without solving all ``2^J`` of them, soundly: a combination that provably cannot be
   feasible (:mod:`.pruning`) or whose lower bound is no better than a combination
   already solved (:mod:`.bounds`) is not solved. Last cycle's best combination is
   solved first, then the others cheapest-last-cycle first; once the branch is known,
   only the realised branch's order varies and it is solved as that branch's one-branch
   problem (the other branches carry neither cost nor constraints), then expanded to the
   whole tree by a rollout;
3. solves each contender by SQP with a Gauss-Newton Hessian and HPIPM (:mod:`.solver`),
   warm-started from its own previous solution shifted by the elapsed time, then from
   order-aware guesses. Last cycle's best combination falls back to Ipopt when SQP fails
   from every guess; the other contenders get short SQP tries only, and Ipopt in a
   second pass only if SQP solved nothing at all (on the recorded merge problems Ipopt
   failed on ~95 % of such contenders, ~100 ms each). With decision-model probabilities
   Ipopt is the first choice (see :meth:`TreeMpcPlanner._attempts`). Every solution is
   checked against the constraints;
4. keeps the feasible combination with the lowest objective and returns it as a
   :class:`~sumo_branch.planners.base.Plan`; when every combination fails, a safe
   fallback: the previous plan shifted by one period if it was feasible, else the
   comfortable braking ``-ego.comfort_brake_mps2``. ``plan()`` never raises.

The cycle has a time budget (``planner.deadline_ms``, :mod:`.deadline`), checked between
solves: once it is spent the remaining combinations are left (``cut``) and the plan is
the best that passes the constraint check: a solved combination, last cycle's plan
shifted (the *incumbent*, checked on this cycle's problem), else the fallback's
comfortable braking, checked too. With a finite budget, once a plan is in hand the
expensive tries (Ipopt rescues, a first cycle's long SQP) get
``SolverSettings.rescue_share`` of it only, counted from the first of them; an
*unpromising* contender (SQP failed on it last cycle, or it cost more than the plan in
hand by ``promising_margin``) is tried only until ``unpromising_share`` of it has
passed; and a first cycle gives every contender its
short SQP tries before any gets the long one; otherwise the visiting order is the
exhaustive search's, and ``deadline_ms = inf`` gives its plans bit for bit.

``Plan.info["combinations"]`` lists every combination of the cycle with what happened to
it: solved (status, cost, iterations, attempts, time, solver), ``pruned: <reason>``,
``bounded: <bound> >= <best cost>`` or ``cut: ...`` (the deadline).

The variants differ only in how they fill the tree (:class:`TreeMpcConfig`):

- Branch (paper): root + children tied for ``dt_obs``, probabilities fixed or from the
  decision model;
- Robust: one AV trajectory for every branch (tied over the whole horizon until the
  branch is known; at the light this is "red until ``s_br``");
- Prescient: the realised branch from the start (``observation.oracle_branch``),
  probability 1; where the episode does not fix it in advance (the intersection's
  decision depends on the AV), it behaves like Branch until the branch is known;
- Contingency: the nominal branch (most probable; green at the light) carries the cost,
  the contingency branches a weight of ``contingency_weight`` (only their constraints
  matter; the tiny weight keeps their free inputs determined).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ...kinds.safety import Vehicle
from ...scenario import Scenario
from ...tree import (
    Phase,
    ScenarioTree,
    branching_step,
    observation_steps,
    predict_before,
    steps_left,
)
from ..base import BranchPlan, Observation, Plan, Trajectory
from .bounds import CombinationBounds, DualWarmStarts
from .cycle import NOT_SOLVED, CombinationRecord, Cycle, Solved, SolverRoute
from .deadline import (
    CUT,
    DEADLINE_STOP,
    SHARE_STOP,
    UNPROMISING_CUT,
    UNPROMISING_STOP,
    Budget,
    collector_paused,
    stopped_method,
    stopped_status,
)
from .parameters import CycleParameters
from .problem import (
    AHEAD,
    BEHIND,
    NlpResult,
    Orders,
    Prediction,
    ProblemSpec,
    TreeProblem,
    tree_problem,
)
from .pruning import OrderRelaxations
from .rollouts import prepare_blind_rollout
from .solver import IPOPT, SQP, SQP_QUICK, STOPPED_STATUS, SolverSettings, set_wall_deadline
from .tube import ObservedTubes

#: Order-aware initial guess: fractions of the AV's acceleration / comfortable braking.
GUESS_ACCEL_FRACTION = 0.8
GUESS_BRAKE_FRACTION = 0.6
#: Acceleration added to a shifted solution for a second warm start [m/s^2].
WARM_NUDGE_MPS2 = 0.2
#: HV state used when the HV is not observed (left the network) [m], [m/s].
_ABSENT_HV = (-1.0e3, 0.0)


@dataclass(frozen=True)
class TreeMpcConfig:
    """How a planner fills the tree.

    Attributes:
        name: registry name.
        tie_all: tie every branch's AV inputs over the whole horizon until the branch is
            known (Robust MPC).
        prescient: use ``observation.oracle_branch`` as the known branch (Prescient MPC).
        contingency_weight: if set, the nominal (most probable) branch gets weight 1 and
            the others this weight (Contingency MPC).
    """

    name: str
    tie_all: bool = False
    prescient: bool = False
    contingency_weight: float | None = None


class TreeMpcPlanner:
    """A tree MPC planner (see the module docstring).

    Args:
        scenario: the scenario (network geometry, vehicles, weights, planner settings).
        config: the variant.
        interaction: interaction-aware HV prediction (default
            ``scenario.settings.planner.interaction``).
        fixed_probabilities: fixed branch probabilities at the intersection instead of
            the decision model (default ``scenario.settings.planner.fixed_probabilities``).
        solver_settings: Ipopt settings.
        combinations: the order combinations to enumerate (default: all ``2^J``); a
            restriction for analysis and tests.
    """

    def __init__(
        self,
        scenario: Scenario,
        config: TreeMpcConfig,
        *,
        interaction: bool | None = None,
        fixed_probabilities: bool | None = None,
        solver_settings: SolverSettings | None = None,
        combinations: Sequence[Orders] | None = None,
    ) -> None:
        if scenario.n_humans > 1:
            raise ValueError(
                f"scenario {scenario.name} has {scenario.n_humans} HVs: this planner plans "
                "against one (the joint tree planner, JointTreeMpcPlanner, against several)"
            )
        planner = scenario.settings.planner
        self.scenario = scenario
        self.config = config
        self.name = config.name
        self.interaction = planner.interaction if interaction is None else interaction
        self.fixed_probabilities = (
            planner.fixed_probabilities if fixed_probabilities is None else fixed_probabilities
        )
        self.period_s = planner.period_s
        self.dt_s = planner.dt_s
        self.spec = ProblemSpec.from_scenario(scenario, self.interaction)
        every = self.spec.order_combinations()
        chosen = every if combinations is None else [tuple(c) for c in combinations]
        unknown = [c for c in chosen if c not in every]
        if unknown or not chosen:
            raise ValueError(f"order combinations {unknown or chosen} not among {every}")
        self.combinations: list[Orders] = chosen
        self.solver_settings = solver_settings or SolverSettings()
        # (solver_settings, its for_problems()): see _problem_settings
        self._problem_settings_of: tuple[SolverSettings, SolverSettings] | None = None
        self._index = {name: j for j, name in enumerate(self.spec.branches)}
        self.kind = scenario.conflict_kind
        self._decides = self.kind.decision_model(scenario.settings.decision) is not None
        self._warm: dict[Orders, tuple[float, np.ndarray]] = {}
        # the free inputs of a solve the deadline stopped (finite budgets only)
        self._stopped: dict[Orders, tuple[float, np.ndarray]] = {}
        # the multipliers of each problem's last solution (key: orders, realised column)
        self._duals: dict[tuple[Orders, int | None], tuple[np.ndarray, np.ndarray]] = {}
        self._failed: set[Orders] = set()
        self._best_orders: Orders | None = None
        self._costs: dict[Orders, float] = {}
        self._ipopt_failed: set[Orders] = set()
        self._last_plan: Plan | None = None
        self._pre_branch: Observation | None = None
        self._frozen_p: np.ndarray | None = None
        # the crossing's tube against an HV that departs from the belief
        self._tubes = ObservedTubes(scenario)
        #: The cycle's time budget [ms] (``planner.deadline_ms``; ``inf``: exhaustive).
        self.deadline_ms: float = planner.budget_ms
        self._budget = Budget(time.perf_counter())
        self._rescues_from_ms: float | None = None
        # the last measured time of a solve per (method, whole tree) [ms]
        self._solve_time_ms: dict[tuple[str, bool], float] = {}
        # with a budget: (orders, plain shift, duals) of the second starts still to run
        self._plain_pending: list[tuple[Orders, np.ndarray, Any]] = []
        # with a budget: the bounds' dual multipliers of last cycle (warm starts)
        self._bound_duals = DualWarmStarts(self.dt_s)
        #: The tree and parameter values of the last cycle (for analysis and benchmarks).
        self.last_cycle: Cycle | None = None
        self._build()

    def _build(self) -> None:
        """Build every problem a cycle may need (shared per process), and its solvers.

        So the first cycle of each phase does not pay for the construction.
        """
        methods = (SQP, SQP_QUICK, IPOPT) if self.solver_settings.method == SQP else (IPOPT,)
        problems = [self.problem(orders) for orders in self.combinations]
        if self.spec.has_human:
            for j in range(self.spec.n_branches):
                for order in {c[j] for c in self.combinations}:
                    problems.append(self._reduced(tuple(order for _ in self.spec.branches), j))
        else:
            problems += [
                self._reduced(self.combinations[0], j) for j in range(self.spec.n_branches)
            ]
        for problem in problems:
            for method in methods:
                problem.solver(method)
        if self.spec.has_human:  # the pruning's free HV (:class:`.pruning.OrderRelaxations`)
            prepare_blind_rollout(1, self.spec.n_steps, self.spec.dt_s)

    # -- the interface ----------------------------------------------------------------
    def plan(self, observation: Observation) -> Plan:
        """One planning cycle; never raises (failures give a fallback plan). With a
        deadline the garbage collector waits for the cycle's end
        (:class:`.deadline.collector_paused`)."""
        with collector_paused(math.isfinite(self.deadline_ms)):
            return self._one_cycle(observation)

    def _one_cycle(self, observation: Observation) -> Plan:
        start = time.perf_counter()
        self.last_cycle = None
        self._tubes.observe(observation)
        self._budget = Budget(start, self.deadline_ms)
        self._rescues_from_ms = None
        self._plain_pending = []
        if self._budget.finite:
            set_wall_deadline(start + self.deadline_ms * 1e-3)
        try:
            plan = self._plan(observation, start)
        except Exception as err:  # the loop must go on: report, fall back
            reason = f"error: {type(err).__name__}: {err}".splitlines()[0]
            plan = self._fallback(observation, reason, start, {"error": reason})
        finally:
            set_wall_deadline(float("inf"))
        if self._budget.finite:
            plan.info.update(self._budget.to_info())
        self._last_plan = plan
        if not observation.human_branched:
            self._pre_branch = observation
        return plan

    def prepare(self, observation: Observation) -> None:
        """Before the AV is under control: solve the first problem without the deadline.

        A cycle without last cycle's solutions (the first) needs several budgets on the
        merge (its exhaustive search: 100-350 ms on the benchmark's hosts), and an MPC
        engaged without an initial solution starts by braking (the benchmark's first
        merge cycles were cut into braking on a host 1.5x slower than the one before).
        So with a finite deadline the planner plans ``observation`` once without it,
        untimed, and keeps what a cycle keeps: warm starts, the best combination, the
        plan as the incumbent of the first timed cycle. No-op without a deadline (the
        first cycle is the exhaustive search anyway: episodes stay bit for bit) and once
        the HV has branched. :func:`~sumo_branch.planners.base.prepare` calls it; the
        closed loop does so before its first cycle, the benchmark before its first
        timed one.
        """
        if math.isinf(self.deadline_ms) or observation.human_branched:
            return
        deadline, self.deadline_ms = self.deadline_ms, math.inf
        try:
            self.plan(observation)
        finally:
            self.deadline_ms = deadline

    # -- the tube ---------------------------------------------------------------------
    def _tube_margins(self, early: bool) -> np.ndarray | None:
        """The tube of this cycle's steps [m] against an HV ahead of (``early``) or
        behind its prediction (``None``: none)."""
        times = self.dt_s * np.arange(1, self.spec.n_steps + 1)
        margins = self._tubes.margins(0, times, early)  # zeros without an HV (inactive)
        return margins if np.any(margins > 0.0) else None

    # -- one cycle --------------------------------------------------------------------
    def _plan(self, observation: Observation, start: float) -> Plan:
        cycle = self._cycle(observation, self._branching_estimate(observation))
        incumbent_orders = self._best_orders
        best, tried = self._solve_all(observation, cycle)
        budget = self._budget
        if (
            best is not None
            and self.kind.branches_at_ego
            and cycle.tree.phase is Phase.BEFORE
            and budget.fits()
        ):
            # The light branches when the AV reaches s_br, which depends on the plan:
            # re-solve once if the plan moves the branching step.
            k_plan = self._light_step(best.prediction.xi_a[:, cycle.tree.anchor])
            if k_plan != cycle.tree.k_branch:
                moved = self._cycle(observation, k_plan)
                again, tried_again = self._solve_all(observation, moved)
                tried += tried_again
                if again is not None:
                    best, cycle = again, moved
        self.last_cycle = cycle
        info: dict[str, Any] = {
            "phase": cycle.tree.phase.value,
            "k_branch": cycle.tree.k_branch,
            "k_known": cycle.tree.k_known,
            "combinations": [c.to_dict() for c in tried],
            "iterations": int(sum(c.iterations for c in tried)),
        }
        if budget.was_cut:
            best = self._with_incumbent(best, observation, cycle, info)
            if self._best_orders is None:  # keep last cycle's best first next cycle
                self._best_orders = incumbent_orders if best is None else best.orders
        if best is None:
            if budget.was_cut:
                return self._fallback(observation, CUT + ": deadline", start, info, cycle)
            statuses = Counter(c.status for c in tried)
            reason = statuses.most_common(1)[0][0] if statuses else "no combination solved"
            return self._fallback(observation, reason, start, info)
        info["orders"] = list(best.orders)
        info["p_model"] = [float(p) for p in best.prediction.p_model]
        return self._to_plan(observation, cycle, best, start, info)

    # -- for analysis and benchmarks ----------------------------------------------------
    def warm_solutions(self) -> dict[Orders, tuple[float, np.ndarray]]:
        """Per combination solved in its latest cycle: ``(time [s], applied inputs (N, J))``."""
        return dict(self._warm)

    def order_guess(self, orders: Orders, k_known: int, shared: str | None) -> np.ndarray:
        """The order-aware initial guess ``W`` of a combination (see :meth:`_guesses`)."""
        return self._order_inputs(orders, k_known, shared)

    def adopt_history(self, other: TreeMpcPlanner) -> None:
        """Take over the state another planner's trees depend on (its last plan, the
        observation before the branching, the frozen probabilities)."""
        self._last_plan = other._last_plan
        self._pre_branch = other._pre_branch
        self._frozen_p = other._frozen_p
        self._tubes.adopt(other._tubes)

    def problem(self, orders: Orders) -> TreeProblem:
        """The tree problem of a combination (built on first use, shared per process)."""
        return tree_problem(self.spec, orders, self._problem_settings())

    def _reduced(self, orders: Orders, realised: int) -> TreeProblem:
        """The one-branch problem of the realised branch's order in ``orders``."""
        settings = self._problem_settings()
        return tree_problem(self.spec.single(realised), (orders[realised],), settings)

    def _problem_settings(self) -> SolverSettings:
        """``solver_settings.for_problems()``, made once per settings object (a cycle asks
        for its problems many times; ``replace`` and hashing cost ~12 µs each)."""
        settings = self.solver_settings
        cached = self._problem_settings_of
        if cached is None or cached[0] is not settings:
            cached = (settings, settings.for_problems())
            self._problem_settings_of = cached
        return cached[1]

    def _solve_all(
        self, observation: Observation, cycle: Cycle
    ) -> tuple[Solved | None, list[CombinationRecord]]:
        """Solve the combinations that can win; keep the cheapest feasible one.

        A combination is not solved when it is provably infeasible or when a lower bound
        on its cost is no better than a combination already solved (:mod:`.pruning`,
        :mod:`.bounds`): last cycle's best combination is solved first, then the others
        in increasing order of their bounds. Once the branch is known, the other
        branches carry neither cost nor constraints and are tied to it: the combination
        is solved as the realised branch's one-branch problem and expanded to the whole
        tree by a rollout.
        """
        best: Solved | None = None
        entries: dict[Orders, CombinationRecord] = {}
        relaxations = OrderRelaxations(
            self.spec, cycle.values, self.solver_settings.feasibility_tol
        )
        contenders = []
        for orders in cycle.combinations:
            reason = relaxations.infeasible(orders)
            if reason is None:
                contenders.append(orders)
                continue
            entries[orders] = CombinationRecord(orders, f"pruned: {reason}")
            self._warm.pop(orders, None)
            self._stopped.pop(orders, None)
        contenders = self._drop_equivalent(contenders, cycle, relaxations, entries)
        # with a budget the dual ascents start from last cycle's multipliers (at ``inf``
        # from zero, as ever: the exhaustive search's bounds stay bit for bit)
        warm = self._bound_duals if self._budget.finite else None
        bound = CombinationBounds(
            self.spec, cycle.tree, cycle.values, relaxations, warm, observation.t_s
        )
        queue = list(contenders)
        if self._best_orders in queue:
            queue.remove(self._best_orders)
            queue = [self._best_orders, *sorted(queue, key=self._last_cost)]
        elif len(queue) > 1 and self._budget.fits():  # the bounds cost ~5 ms each
            queue.sort(key=bound.of)
        every = self.solver_settings.rescue_every_combination
        unsolved: list[Orders] = []
        budget = self._budget
        # Without last cycle's best (a first cycle) and with a finite budget, every
        # contender gets its short SQP tries before any gets the long one: cheap work
        # first, so the deadline cuts the expensive tries, not the untried combinations.
        staged = budget.finite and self._best_orders is None
        for orders in queue:
            if not budget.fits():  # before the bound: it costs time too
                entries[orders] = CombinationRecord(orders, f"{CUT}: deadline")
                budget.cut(orders)
                continue
            end_ms = self._unpromising_end_ms(orders, best)
            if not budget.fits(0.0, end_ms):  # unpromising, its share spent: not even a bound
                entries[orders] = CombinationRecord(orders, f"{CUT}: {UNPROMISING_CUT}")
                budget.cut(orders)
                continue
            if best is not None and bound.exceeds(orders, best.result.f):
                status = f"bounded: {bound.value(orders):.6g} >= {best.result.f:.6g}"
                entries[orders] = CombinationRecord(orders, status)
                continue
            if orders == self._best_orders:
                route = SolverRoute.SQP_THEN_IPOPT
            elif self._best_orders is None and not staged:  # no incumbent: long SQP too
                route = SolverRoute.SQP
            else:
                route = SolverRoute.SQP_QUICK
            with budget.ending(end_ms):
                best, solved = self._try(orders, observation, cycle, best, entries, route)
            if end_ms < budget.budget_ms:
                self._mark_unpromising_stop(orders, entries)
            entry = entries[orders]
            if entry.status.startswith(CUT):
                budget.cut(orders)
                # last cycle's best, whose SQP tries all failed before the deadline
                # stopped its Ipopt attempt: SQP failed on it all the same (not so when
                # the deadline stopped an SQP try itself)
                sqp_stopped = stopped_method(entry.status) in (SQP, SQP_QUICK)
                if entry.attempts > 0 and route is SolverRoute.SQP_THEN_IPOPT and not sqp_stopped:
                    unsolved.append(orders)
            elif not solved:
                unsolved.append(orders)
        # The long SQP of a staged first cycle, and the Ipopt rescues below, are the
        # expensive tries: with a plan in hand they are improvements and get a share of
        # the budget only (``SolverSettings.rescue_share``). (On a one-branch problem,
        # and for a combination that failed last cycle, the first pass already made
        # every try the exhaustive search makes.)
        whole_tree = cycle.tree.realised is None
        sqp_route = self.solver_settings.method == SQP and not cycle.tree.from_model
        if staged and whole_tree and sqp_route:
            for orders in list(unsolved):
                if orders in self._failed or entries[orders].status.startswith(CUT):
                    continue
                if best is not None and bound.exceeds(orders, best.result.f):
                    continue
                best, solved = self._second_try(
                    orders, observation, cycle, best, entries, SolverRoute.SQP_LONG
                )
                if solved:
                    unsolved.remove(orders)
        # The Ipopt rescue of the contenders SQP could not solve, after the SQP pass and
        # in the same order, each only while its bound is below the cycle's best cost
        # (which the SQP pass has made as low as it can): always when SQP solved nothing,
        # otherwise by default too (``rescue_every_combination``). Also for a contender
        # Ipopt could not solve last cycle: skipping it for a cycle missed the cheapest
        # combination of cycle 2 of the benchmark case ``merge_keep_study``.
        # (Where the first pass used Ipopt already, a second try would repeat it.)
        tried = self.solver_settings.method == IPOPT or cycle.tree.from_model
        if (best is None or every) and not tried:
            for orders in unsolved:
                if orders == self._best_orders or entries[orders].status.startswith(CUT):
                    continue  # it had its Ipopt attempt, or the deadline left it
                if best is not None and bound.exceeds(orders, best.result.f):
                    continue
                best, _ = self._second_try(
                    orders, observation, cycle, best, entries, SolverRoute.IPOPT
                )
        best = self._plain_shift_pass(observation, cycle, best, entries)
        # SQP failed on these (each was tried in the SQP pass); a rescue the deadline cut
        # afterwards does not make that failure less real
        for orders in unsolved:
            if entries[orders].cost is None:
                self._warm.pop(orders, None)
                self._failed.add(orders)
                self._costs.pop(orders, None)
        self._best_orders = None if best is None else best.orders
        return best, [entries[orders] for orders in cycle.combinations]

    def _drop_equivalent(
        self,
        contenders: list[Orders],
        cycle: Cycle,
        relaxations: OrderRelaxations,
        entries: dict[Orders, CombinationRecord],
    ) -> list[Orders]:
        """Once the branch is known, one contender when no order of it can matter.

        The combinations then differ only in the realised branch's order; when no row of
        any of them can bind (:meth:`~.pruning.OrderRelaxations.inactive`, e.g. both
        vehicles past the crossing) their problems are the same, and only last cycle's
        best (else the first) is solved. The others are recorded as pruned.
        """
        realised = cycle.tree.realised
        if realised is None or len(contenders) < 2 or not self.solver_settings.drop_equivalent:
            return contenders
        if not all(relaxations.inactive(realised, orders[realised]) for orders in contenders):
            return contenders
        kept = self._best_orders if self._best_orders in contenders else contenders[0]
        for orders in contenders:
            if orders != kept:
                status = f"pruned: the same problem as {'/'.join(kept)} (no row can bind)"
                entries[orders] = CombinationRecord(orders, status)
        return [kept]

    def _second_try(
        self,
        orders: Orders,
        observation: Observation,
        cycle: Cycle,
        best: Solved | None,
        entries: dict[Orders, CombinationRecord],
        route: SolverRoute,
    ) -> tuple[Solved | None, bool]:
        """An expensive try after the SQP pass (the staged long SQP, an Ipopt rescue).

        With a plan in hand it is an improvement, not a need: the cycle's expensive tries
        share ``SolverSettings.rescue_share`` of the budget from the first of them on,
        and are stopped at its end (SQP and Ipopt alike). Records both rounds in
        ``entries[orders]`` (the first's status kept under ``cut:`` when the budget left
        no room for it) and any cut in the budget.

        Returns:
            The cycle's best so far, and whether this try solved the combination.
        """
        budget = self._budget
        first = entries[orders]
        limit = self._share_limit_ms(best is not None)
        end_ms = self._unpromising_end_ms(orders, best)
        method = IPOPT if route is SolverRoute.IPOPT else SQP
        with budget.ending(min(end_ms, math.inf if limit is None else limit)):
            if not budget.fits(self._expected_ms(method, cycle.tree.realised is None)):
                entries[orders] = replace(first, status=f"{CUT}: {first.status}")
                budget.cut(orders)
                return best, False
            best, solved = self._try(orders, observation, cycle, best, entries, route)
        later = entries[orders]
        if later.status.startswith(CUT):
            if later.status == f"{CUT}: deadline":  # no room left for it after all
                later = replace(later, status=f"{CUT}: {first.status}")
            elif end_ms < min(limit or math.inf, budget.budget_ms):  # its own share's end
                stopped = later.status.replace(DEADLINE_STOP, UNPROMISING_STOP)
                later = replace(later, status=stopped)
            elif limit is not None:  # stopped at the share
                stopped = later.status.replace(DEADLINE_STOP, SHARE_STOP)
                later = replace(later, status=stopped)
            budget.cut(orders)
        entries[orders] = first.then(later)
        return best, solved

    def _unpromising_end_ms(self, orders: Orders, best: Solved | None) -> float:
        """When the tries of ``orders`` must end [ms after the cycle's start]: ``inf``
        unless there is a budget, a plan is in hand and ``orders`` is unpromising — SQP
        could not solve it last cycle, or it then cost more than the plan in hand's cost
        by ``promising_margin`` (relative) — then ``unpromising_share`` of the budget.
        A contender never solved nor failed, and last cycle's best, are promising.
        """
        settings = self.solver_settings
        if best is None or not self._budget.finite or settings.unpromising_share >= 1.0:
            return math.inf
        if orders == self._best_orders:
            return math.inf
        cost = best.result.f
        last = self._costs.get(orders)
        failed = orders in self._failed
        costly = last is not None and last > cost + settings.promising_margin * abs(cost)
        if not (failed or costly):
            return math.inf
        return settings.unpromising_share * self._budget.budget_ms

    def _mark_unpromising_stop(
        self, orders: Orders, entries: dict[Orders, CombinationRecord]
    ) -> None:
        """Name the unpromising share, not the deadline, where its end stopped a try."""
        entry = entries[orders]
        if entry.status.startswith(f"{CUT}: {DEADLINE_STOP}"):
            status = entry.status.replace(DEADLINE_STOP, UNPROMISING_STOP)
            entries[orders] = replace(entry, status=status)
        elif entry.status == f"{CUT}: deadline" and self._budget.fits():
            entries[orders] = replace(entry, status=f"{CUT}: {UNPROMISING_CUT}")

    def _share_limit_ms(self, plan_in_hand: bool) -> float | None:
        """When the cycle's expensive tries must end [ms after the cycle's start]:
        ``rescue_share`` of the budget after the first of them started (``None``: no
        limit but the budget, without a plan in hand or without a budget)."""
        budget = self._budget
        if not plan_in_hand or not budget.finite:
            return None
        if self._rescues_from_ms is None:
            self._rescues_from_ms = budget.elapsed_ms()
        return self._rescues_from_ms + self.solver_settings.rescue_share * budget.budget_ms

    def _try(
        self,
        orders: Orders,
        observation: Observation,
        cycle: Cycle,
        best: Solved | None,
        entries: dict[Orders, CombinationRecord],
        route: SolverRoute,
    ) -> tuple[Solved | None, bool]:
        """Solve one combination and record it: the cycle's best so far, and if it solved.

        A failure's bookkeeping (warm start dropped) is left to the caller, which may
        still try Ipopt from that warm start.
        """
        result, prediction, entry = self._solve_combination(orders, observation, cycle, route)
        entries[orders] = entry
        if result is None or not result.success:
            return best, False
        assert prediction is not None
        self._failed.discard(orders)
        self._stopped.pop(orders, None)
        self._warm[orders] = (observation.t_s, prediction.u)
        self._costs[orders] = float(result.f)
        if best is None or result.f < best.result.f:
            return Solved(orders, result, prediction), True
        return best, True

    def _last_cost(self, orders: Orders) -> float:
        """The combination's cost when it was last solved (``inf``: never, or it failed)."""
        return self._costs.get(orders, float("inf"))

    def _solve_combination(
        self,
        orders: Orders,
        observation: Observation,
        cycle: Cycle,
        route: SolverRoute = SolverRoute.SQP_THEN_IPOPT,
    ) -> tuple[NlpResult | None, Prediction | None, CombinationRecord]:
        """Solve one combination (see :meth:`_attempts`); its result, prediction and record.

        Once the branch is known the realised branch's one-branch problem is solved and
        its inputs applied in every branch of the tree (the others are tied to it).
        """
        realised = cycle.tree.realised
        if realised is None:
            problem, p, column = self.problem(orders), cycle.p, None
        else:
            problem = self._reduced(orders, realised)
            p, column = problem.pack_parameters(cycle.values.single(realised)), realised
        guesses = list(self._guesses(orders, observation.t_s, cycle.tree.k_known))
        plan = self._attempts(
            orders, guesses, cycle.tree.from_model, whole_tree=column is None, route=route
        )
        result: NlpResult | None = None
        attempts, iterations, elapsed = 0, 0, 0.0
        # From the shifted previous solution SQP also starts from that solution's
        # multipliers (unshifted: they still name the active constraints; measured on
        # the recorded problems, 12-25 % fewer QPs and the same answers).
        warm_start = (
            self.solver_settings.warm_start_duals
            and self._warm_inputs(orders, observation.t_s) is not None
        )
        duals = self._duals.get((orders, column)) if warm_start else None
        budget = self._budget
        for method, w in plan:
            if not budget.fits(self._expected_ms(method, column is None)):
                status = f"{CUT}: deadline" if result is None else f"{CUT}: {result.status}"
                entry = CombinationRecord(
                    orders, status, None, iterations, attempts, elapsed, NOT_SOLVED
                )
                return None, None, entry
            start = w if column is None else w[:, [column]]
            lam = duals if attempts == 0 and method != IPOPT else None
            result = problem.solve(p, problem.rollout(start, p), method, *(lam or ()))
            attempts += 1
            iterations += result.iterations
            elapsed += result.solve_ms
            if result.status == STOPPED_STATUS:  # the deadline stopped the solve
                if column is None and np.all(np.isfinite(result.x)):
                    self._stopped[orders] = (observation.t_s, problem.free_inputs(result.x))
                status = stopped_status(method, result.iterations)
                entry = CombinationRecord(
                    orders, status, None, iterations, attempts, elapsed, NOT_SOLVED
                )
                return None, None, entry
            if budget.finite:
                self._solve_time_ms[(method, column is None)] = result.solve_ms
            if result.success:
                break
        assert result is not None
        # the second warm start, for a whole-tree combination SQP solved at its first try
        first_try = result.success and attempts == 1 and result.method in (SQP, SQP_QUICK)
        plain = self._plain_shift(orders, observation) if first_try and column is None else None
        if plain is not None:
            if budget.finite:  # after the rest of the search (see _plain_shift_pass)
                self._plain_pending.append((orders, plain, duals))
            else:
                second = self._unnudged_try(problem, p, duals, plain)
                if second is not None:
                    attempts += 1
                    iterations += second.iterations
                    elapsed += second.solve_ms
                    if second.success and second.f < result.f:
                        result = second
        if result.method == IPOPT and not result.success:
            self._ipopt_failed.add(orders)
        entry = CombinationRecord(
            orders,
            result.status,
            float(result.f) if result.success else None,
            iterations,
            attempts,
            elapsed,
            result.method,
        )
        if not result.success:
            self._duals.pop((orders, column), None)
            return result, None, entry
        self._duals[(orders, column)] = (result.lam_x, result.lam_g)
        if column is None:
            return result, problem.predict(result.x, p), entry
        # the realised branch's inputs, applied in every (tied, inactive) branch
        w_full = np.repeat(problem.free_inputs(result.x), self.spec.n_branches, axis=1)
        full = self.problem(orders)
        return result, full.predict(full.rollout(w_full, cycle.p), cycle.p), entry

    def _plain_shift_pass(
        self,
        observation: Observation,
        cycle: Cycle,
        best: Solved | None,
        entries: dict[Orders, CombinationRecord],
    ) -> Solved | None:
        """With a finite budget, the second starts (:meth:`_unnudged_try`) come last.

        They are improvements of combinations already solved: at the deadline they must
        not crowd out the search and the rescues (measured: run in place, at 100 ms,
        ``merge_driver_types_deadline``'s Branch mean rose from 15.95 to 19.59, the
        cheap combinations of the early cycles cut). Cheapest combination first, while
        the budget lasts; a cheaper solution replaces the combination's (and the cycle's
        best when it is cheaper). Without a budget they ran in place.
        """
        pending, self._plain_pending = self._plain_pending, []
        pending.sort(key=lambda item: entries[item[0]].cost or float("inf"))
        for orders, plain, duals in pending:
            first = entries[orders]
            assert first.cost is not None
            problem, p = self.problem(orders), cycle.p
            with self._budget.ending(self._unpromising_end_ms(orders, best)):
                second = self._unnudged_try(problem, p, duals, plain)
            if second is None:
                continue  # no room left for it (or the deadline stopped it)
            better = second.success and second.f < first.cost
            record = CombinationRecord(
                orders,
                second.status if better else first.status,
                float(second.f) if better else first.cost,
                second.iterations,
                1,
                second.solve_ms,
                second.method if better else first.method,
            )
            entries[orders] = first.then(record)
            if not better:
                continue
            prediction = problem.predict(second.x, p)
            self._warm[orders] = (observation.t_s, prediction.u)
            self._costs[orders] = float(second.f)
            self._duals[(orders, None)] = (second.lam_x, second.lam_g)
            if best is None or second.f < best.result.f:
                best = Solved(orders, second, prediction)
        return best

    def _plain_shift(self, orders: Orders, observation: Observation) -> np.ndarray | None:
        """Last cycle's solution of ``orders`` shifted, *not* nudged, when this cycle's
        first guess for it was the nudged shift (see :meth:`_guesses`); ``None``
        otherwise, or with ``SolverSettings.unnudged_start`` off."""
        if not self.solver_settings.unnudged_start or AHEAD not in orders:
            return None
        return self._warm_inputs(orders, observation.t_s)

    def _unnudged_try(
        self,
        problem: TreeProblem,
        p: np.ndarray,
        duals: tuple[np.ndarray, np.ndarray] | None,
        plain: np.ndarray,
    ) -> NlpResult | None:
        """The quick SQP from ``plain``, last cycle's solution shifted and *not* nudged.

        The nudge gives the solver a gradient towards "ahead" where a shifted plan sits
        on a kink, and then finds the cheaper of two local minima as often as the plain
        shift does (the recorded case ``merge_keep_study``: the plain shift alone misses
        cycles 4, 5 and 11, the nudge alone cycles 12 to 18; docs/benchmark.md): on the
        whole tree both starts are solved and the cheaper solution kept. ``None`` when
        the budget has no room for it or the deadline stopped it.
        """
        if not self._budget.fits(self._expected_ms(SQP_QUICK, True)):
            return None
        result = problem.solve(p, problem.rollout(plain, p), SQP_QUICK, *(duals or ()))
        if result.status == STOPPED_STATUS:
            return None
        if self._budget.finite:
            self._solve_time_ms[(SQP_QUICK, True)] = result.solve_ms
        return result

    def _expected_ms(self, method: str, whole_tree: bool) -> float:
        """The last measured time of a solve of this kind [ms] (``0``: none yet)."""
        return self._solve_time_ms.get((method, whole_tree), 0.0)

    def _with_incumbent(
        self,
        best: Solved | None,
        observation: Observation,
        cycle: Cycle,
        info: dict[str, Any],
    ) -> Solved | None:
        """The better of the cycle's best and the incumbent (last plan shifted, if it
        passes the constraint check on this cycle's problem); records the check."""
        incumbent = self._incumbent(observation, cycle)
        if incumbent is None:
            info["incumbent"] = "none"
            return best
        solved, shift, violation = incumbent
        passed = violation <= self.solver_settings.feasibility_tol
        info["incumbent"] = (
            f"previous plan shifted by {shift} step(s): violation {violation:.3g}"
            + ("" if passed else " (rejected)")
        )
        if not passed or (best is not None and best.result.f <= solved.result.f):
            return best
        info["incumbent_used"] = True
        return solved

    def _incumbent(
        self, observation: Observation, cycle: Cycle
    ) -> tuple[Solved, int, float] | None:
        """Last cycle's plan shifted to this cycle and evaluated on its problem.

        The shifted plan's missing last steps hold its last input, or else brake
        comfortably (which keeps a terminal "can stop before the line" row that held:
        the stopping point does not move); the first that passes the check is taken.

        Returns:
            ``(solved, shift [steps], largest constraint violation [m, m/s])``; ``None``
            without a last plan from the optimiser.
        """
        previous = self._last_plan
        if previous is None or previous.fallback or not previous.branches:
            return None
        orders = tuple(previous.info.get("orders", ()))
        if orders not in self.combinations or len(previous.branches) != self.spec.n_branches:
            return None
        n = self.spec.n_steps
        shift = int(np.searchsorted(previous.branches[0].av.t_s, observation.t_s - 1e-9))
        if shift >= n:
            return None
        problem = self.problem(orders)
        brake = -self.scenario.settings.ego.comfort_brake_mps2
        found: tuple[Solved, int, float] | None = None
        for tail in (None, brake):
            w = np.empty((n, self.spec.n_branches))
            for j, branch in enumerate(previous.branches):
                u = np.asarray(branch.av.u_mps2, dtype=float)[shift:n]
                pad = np.full(n - len(u), u[-1] if tail is None else tail)
                w[:, j] = np.concatenate([u, pad])
            start = time.perf_counter()
            x = np.asarray(problem.rollout(w, cycle.p)).ravel()
            violation = problem.violation(x, cycle.p)
            if found is not None and violation >= found[2]:
                continue
            f = problem.objective(x, cycle.p)
            elapsed = (time.perf_counter() - start) * 1e3
            empty = np.zeros(0)
            result = NlpResult("incumbent", True, x, f, empty, empty, 0, elapsed, "incumbent")
            found = (Solved(orders, result, problem.predict(x, cycle.p)), shift, violation)
            if violation <= self.solver_settings.feasibility_tol:
                break
        return found

    def _attempts(
        self,
        orders: Orders,
        guesses: list[np.ndarray],
        from_model: bool,
        whole_tree: bool,
        route: SolverRoute = SolverRoute.SQP_THEN_IPOPT,
    ) -> list[tuple[str, np.ndarray]]:
        """The (solver, guess) pairs to try in turn until one solves.

        SQP from every guess, a short try from all but the last, then Ipopt (the robust
        route) from the first (:class:`~.cycle.SolverRoute`: ``SQP_THEN_IPOPT``; ``SQP``:
        no Ipopt; ``SQP_QUICK``: only short SQP tries on the whole tree; ``SQP_LONG``:
        the long SQP from the last guess only; ``IPOPT``: only Ipopt from the first).
        On the whole tree (the expensive problems), a combination
        that failed last cycle gets only one short SQP try, and Ipopt not two cycles in a
        row once even Ipopt could not solve it (such combinations rarely solve the next
        cycle either; SQP still tries every cycle); the one-branch problems are cheap and
        get every attempt. With decision-model probabilities ``P_cross`` couples the
        whole horizon: the Gauss-Newton SQP then converges only linearly, Ipopt with its
        exact Hessian in a dozen iterations, so those cycles use Ipopt from the first two
        guesses.
        """
        if self.solver_settings.method == IPOPT:
            return [(IPOPT, w) for w in guesses]
        if from_model:
            return [(IPOPT, w) for w in guesses[:2]]
        if route is SolverRoute.IPOPT:
            return [(IPOPT, guesses[0])]
        if route is SolverRoute.SQP_LONG:
            return [(SQP, guesses[-1])]
        if whole_tree and orders in self._failed:  # a short try: it rarely solves now
            attempts = [(SQP_QUICK, guesses[0])]
        elif route is SolverRoute.SQP_QUICK and whole_tree:
            attempts = [(SQP_QUICK, w) for w in guesses]
        else:
            attempts = [(SQP_QUICK, w) for w in guesses[:-1]] + [(SQP, guesses[-1])]
        if route in (SolverRoute.SQP, SolverRoute.SQP_QUICK):
            return attempts
        if whole_tree and orders in self._ipopt_failed:
            self._ipopt_failed.discard(orders)
        else:
            attempts.append((IPOPT, guesses[0]))
        return attempts

    def _guesses(self, orders: Orders, t_s: float, k_known: int) -> Iterator[np.ndarray]:
        """Free-input guesses ``W`` (``(N, J)``) to try in turn until one solves.

        The interaction switch (the HV follows only once the AV is ahead) and the
        ``fmax``/``fmin`` safety forms give a solver no gradient towards "ahead" while
        the AV is behind, whereas from ahead it can always back off. So: this
        combination's previous solution shifted (if it solved last cycle), nudged forward
        where a branch must be ahead (a shifted plan often sits exactly on such a kink,
        where the linearisation is flat); then a guess that accelerates through the
        shared steps and
        realises each branch's order after them; on a combination's first cycle also one
        whose shared steps follow the anchor branch's order. A combination that failed
        last cycle gets one attempt.
        """
        warm = self._warm_inputs(orders, t_s)
        if warm is not None:
            if AHEAD in orders:
                warm = np.minimum(warm + WARM_NUDGE_MPS2, self.spec.accel_max_mps2)
            yield warm
        else:
            # a solve the deadline stopped last cycle goes on from where it was
            # (anytime across cycles; only with a finite budget)
            stopped = self._shifted(self._stopped.get(orders), t_s)
            if stopped is not None:
                yield stopped
        yield self._order_inputs(orders, k_known, shared=AHEAD)
        if warm is None and orders not in self._failed:
            yield self._order_inputs(orders, k_known, shared=None)

    def _warm_inputs(self, orders: Orders, t_s: float) -> np.ndarray | None:
        """This combination's previous applied inputs, shifted by the elapsed steps."""
        return self._shifted(self._warm.get(orders), t_s)

    def _shifted(self, source: tuple[float, np.ndarray] | None, t_s: float) -> np.ndarray | None:
        """Inputs ``(t [s], (N, J))`` of an earlier cycle, shifted to ``t_s`` [s] (the
        last row held); ``None`` without any, or when they are older than the horizon."""
        if source is None:
            return None
        t_prev, u_prev = source
        shift = max(0, round((t_s - t_prev) / self.dt_s))
        if shift >= self.spec.n_steps:
            return None
        return np.vstack([u_prev[shift:], np.repeat(u_prev[-1:], shift, axis=0)])

    def _order_inputs(self, orders: Orders, k_known: int, shared: str | None) -> np.ndarray:
        """A guess realising the orders: accelerate (ahead) or brake (behind, red).

        Args:
            orders: the combination.
            k_known: the shared (tied) steps are ``k < k_known``.
            shared: order the shared steps realise (``None``: the anchor branch's).
        """
        n, n_br = self.spec.n_steps, self.spec.n_branches
        accel = GUESS_ACCEL_FRACTION * self.spec.accel_max_mps2
        brake = -GUESS_BRAKE_FRACTION * self.scenario.settings.ego.comfort_brake_mps2
        w = np.zeros((n, n_br))
        first = slice(0, n // 2)
        for j, order in enumerate(orders):
            rule = self.spec.rule(order, self.spec.branches[j])
            if order == AHEAD:
                w[first, j] = accel
            elif rule is not None and rule.yielder is Vehicle.AV:  # behind, or a red light
                w[first, j] = brake
        if shared == AHEAD:
            w[:k_known, :] = accel
        return w

    # -- the tree of a cycle ----------------------------------------------------------
    def _cycle(self, observation: Observation, k_branch: int) -> Cycle:
        spec = self.spec
        names = spec.branches
        n = spec.n_steps
        human_present = (not spec.has_human) or observation.human is not None
        realised = self._realised(observation)
        if realised is not None:
            tree = ScenarioTree.known(
                names, n, realised, k_branch=0 if observation.human_branched else k_branch
            )
        else:
            probability, from_model = self._probabilities(observation, k_branch)
            if not observation.human_branched:
                n_obs = self._n_obs()
                tree = ScenarioTree.before(
                    names,
                    n,
                    k_branch,
                    n_obs,
                    probability,
                    from_model=from_model,
                    tie_all=self.config.tie_all,
                )
            else:
                t_branch = (
                    observation.t_s if observation.t_branch_s is None else observation.t_branch_s
                )
                dt_obs = self.scenario.dt_obs_s
                n_left = steps_left(t_branch + dt_obs - observation.t_s, self.dt_s)
                if observation.branch_posterior is not None:
                    # inferred, still unsure: expect to know dt_obs from now at the soonest
                    n_left = max(n_left, self._n_obs())
                tree = ScenarioTree.observing(
                    names,
                    n,
                    n_left,
                    probability,
                    from_model=from_model,
                    tie_all=self.config.tie_all,
                )
        values = self._values(observation, tree, human_present)
        combinations = self._combinations(tree, human_present)
        p = self.problem(combinations[0]).pack_parameters(values)
        return Cycle(tree, values, combinations, human_present, p)

    def _realised(self, observation: Observation) -> int | None:
        """Index of the branch known this cycle (``None``: not known)."""
        name = observation.branch
        if name is None and self.config.prescient:
            name = observation.oracle_branch
        if self.config.prescient:  # it knows the world's whole future decision
            name = self.kind.prescient_branch(
                observation, name, self.spec.accel_max_mps2, self.spec.v_max_mps, self.dt_s
            )
        name = self.kind.realised_branch(observation, name)
        if name is None:
            return None
        if name not in self._index:
            raise ValueError(f"observed branch '{name}' is not one of {list(self._index)}")
        return self._index[name]

    def _n_obs(self) -> int:
        return observation_steps(self.scenario.dt_obs_s, self.dt_s)

    def _branching_estimate(self, observation: Observation) -> int:
        """Steps until the branching (``0`` once branched, ``> N``: beyond the horizon)."""
        if observation.human_branched:
            return 0
        n = self.spec.n_steps
        if self.kind.branches_at_ego:
            return self._light_step(self._previous_av_positions(observation))
        if observation.human is None:
            return n + 1
        xi_h, _ = self._hv_before(observation)
        return branching_step(xi_h, self._xi_branch_h())

    def _hv_before(self, observation: Observation) -> tuple[np.ndarray, np.ndarray]:
        human = observation.human
        assert human is not None and self.scenario.human_policy_before is not None
        assert self.spec.driver is not None
        return predict_before(
            self.scenario.human_policy_before,
            self.spec.driver,
            human.xi_m,
            human.v_mps,
            self.spec.n_steps,
            self.dt_s,
        )

    def _xi_branch_h(self) -> float:
        human = self.scenario.settings.human
        assert human is not None and self.scenario.human_conflict is not None
        return human.s_br_m - self.scenario.human_conflict.s_conflict_m

    def _light_step(self, xi_a: np.ndarray) -> int:
        """The AV's branching step on predicted positions ``xi_a`` (it sees the light)."""
        return branching_step(xi_a, self.kind.xi_branch_ego(self.scenario))

    def _previous_av_positions(self, observation: Observation) -> np.ndarray:
        """The AV's positions on this cycle's grid from the last plan, else constant speed."""
        n = self.spec.n_steps
        t = observation.t_s + self.dt_s * np.arange(n + 1)
        ego = observation.ego
        previous = self._last_plan
        if previous is None or previous.fallback or not previous.branches:
            return ego.xi_m + ego.v_mps * (t - observation.t_s)
        av = previous.branches[0].av
        xi = np.interp(t, av.t_s, av.xi_m)
        beyond = t > av.t_s[-1]
        xi[beyond] = av.xi_m[-1] + av.v_mps[-1] * (t[beyond] - av.t_s[-1])
        return xi - xi[0] + ego.xi_m

    # -- probabilities ----------------------------------------------------------------
    def _base_probabilities(
        self, observation: Observation, k_branch: int
    ) -> tuple[np.ndarray, bool]:
        if observation.human_branched and observation.branch_posterior is not None:
            return np.asarray(observation.branch_posterior, dtype=float), False  # inferred
        decision = self.scenario.settings.decision
        branches, fixed = self.spec.branches, self.fixed_probabilities
        prior = self.kind.prior_probabilities(decision, branches, fixed)
        if prior is not None:
            return prior, False
        if observation.human_branched:
            # The HV decided between the last cycles: its probability is a number now,
            # evaluated on the last states before the decision.
            if self._frozen_p is None:
                self._frozen_p = self._crossing_numbers(self._pre_branch or observation)
            return self._frozen_p, False
        self._frozen_p = None
        return self._crossing_numbers_predicted(observation, k_branch), True

    def _probabilities(self, observation: Observation, k_branch: int) -> tuple[np.ndarray, bool]:
        probability, from_model = self._base_probabilities(observation, k_branch)
        weight = self.config.contingency_weight
        if weight is None:
            return probability, from_model
        nominal = self.kind.nominal_branch(self.spec.branches, probability)
        weights = np.full(self.spec.n_branches, weight)
        weights[nominal] = 1.0
        return weights, False

    def _crossing_numbers(self, observation: Observation) -> np.ndarray:
        if observation.human is None or not self._decides:
            return np.full(self.spec.n_branches, 1.0 / self.spec.n_branches)
        p = self.kind.crossing_probability(
            self.scenario,
            observation.human.xi_m,
            observation.human.v_mps,
            observation.ego.xi_m,
            observation.ego.v_mps,
        )
        return self._cross_stop(p)

    def _crossing_numbers_predicted(self, observation: Observation, k_branch: int) -> np.ndarray:
        """``P_cross`` on the predicted states at the branching step (guess / Contingency)."""
        if observation.human is None or not self._decides:
            return np.full(self.spec.n_branches, 1.0 / self.spec.n_branches)
        xi_h, v_h = self._hv_before(observation)
        xi_a = self._previous_av_positions(observation)
        k = min(k_branch, self.spec.n_steps)
        v_a = observation.ego.v_mps
        previous = self._last_plan
        if previous is not None and previous.branches and not previous.fallback:
            av = previous.branches[0].av
            v_a = float(np.interp(observation.t_s + k * self.dt_s, av.t_s, av.v_mps))
        p = self.kind.crossing_probability(
            self.scenario, float(xi_h[k]), float(v_h[k]), float(xi_a[k]), v_a
        )
        return self._cross_stop(p)

    def _cross_stop(self, p_cross: float) -> np.ndarray:
        return np.array(self.kind.model_probabilities(self.spec.branches, p_cross), dtype=float)

    # -- parameters and combinations --------------------------------------------------
    def _values(
        self, observation: Observation, tree: ScenarioTree, human_present: bool
    ) -> CycleParameters:
        ego = observation.ego
        settings = self.scenario.settings
        relax = (~tree.active).astype(float)
        if not human_present:
            relax[:] = 1.0
        common = {
            "x0_a": [ego.xi_m, ego.v_mps],
            "u_prev": observation.ego_u_prev_mps2,
            "v_ref": settings.ego.v_ref_mps,
            "hv_before": tree.hv_before.astype(float),
            "tied": tree.tied.astype(float),
            "anchor": tree.anchor_onehot(),
            "relax": relax,
            "p_fixed": tree.probability,
            "from_model": float(tree.from_model),
            "branch_onehot": tree.onehot_branch_state(),
        }
        if not self.spec.has_human:
            return CycleParameters(**common)
        human = observation.human
        policies = self.scenario.human_policies
        assert settings.human is not None
        return CycleParameters(
            **common,
            x0_h=list(_ABSENT_HV) if human is None else [human.xi_m, human.v_mps],
            v_ref_h=[p.v_ref_mps for p in policies],
            xi_stop_h=[p.xi_stop_m for p in policies],
            v_ref_before=settings.human.v_ref_before_mps,
            tube_ahead_m=self._tube_margins(early=True),
            tube_behind_m=self._tube_margins(early=False),
        )

    def _combinations(self, tree: ScenarioTree, human_present: bool) -> list[Orders]:
        """The order combinations worth solving this cycle.

        Once the branch is known (or without an HV) the relaxed branches' orders do not
        matter: one combination per order of the realised branch is enough.
        """
        if not self.spec.has_human:
            return list(self.combinations)
        if not human_present:
            return [self.combinations[0]]
        if tree.realised is None:
            return list(self.combinations)
        by_order: dict[str, Orders] = {}
        for combination in sorted(self.combinations, key=lambda c: c.count(BEHIND), reverse=True):
            by_order.setdefault(combination[tree.realised], combination)
        return [c for c in self.combinations if c in by_order.values()]

    # -- results ----------------------------------------------------------------------
    def _to_plan(
        self,
        observation: Observation,
        cycle: Cycle,
        best: Solved,
        start: float,
        info: dict[str, Any],
    ) -> Plan:
        orders, prediction = best.orders, best.prediction
        n = self.spec.n_steps
        t = observation.t_s + self.dt_s * np.arange(n + 1)
        branches = []
        for j, name in enumerate(self.spec.branches):
            av = Trajectory(t, prediction.xi_a[:, j], prediction.v_a[:, j], prediction.u[:, j])
            hv = None
            if self.spec.has_human and cycle.human_present:
                hv = Trajectory(
                    t, prediction.xi_h[:, j], prediction.v_h[:, j], prediction.u_h[:, j]
                )
            branches.append(BranchPlan(name, float(prediction.probability[j]), orders[j], av, hv))
        info["expected_cost"] = prediction.expected_cost
        info["branch_costs"] = [float(c) for c in prediction.branch_cost]
        return Plan(
            u0_mps2=float(prediction.u[0, cycle.tree.anchor]),
            status="ok",
            solve_ms=(time.perf_counter() - start) * 1e3,
            cost=float(best.result.f),
            branches=tuple(branches),
            fallback=False,
            info=info,
        )

    def _fallback(
        self,
        observation: Observation,
        reason: str,
        start: float,
        info: dict[str, Any],
        cycle: Cycle | None = None,
    ) -> Plan:
        """The previous plan shifted by one period if it was feasible, else comfort braking.

        With ``cycle`` (the deadline cut the search and the shifted plan, the incumbent,
        did not pass the constraint check on it): comfortable braking, checked against
        every combination of the cycle (``info["braking_check"]``).
        """
        previous = self._last_plan
        branches: tuple[BranchPlan, ...] = ()
        u0 = None
        if cycle is not None:
            check = self._braking_check(observation, cycle)
            info["braking_check"] = check
            if check["passed"] and check["hold_mps2"] is not None:
                u0 = check["hold_mps2"]
                info["fallback"] = (
                    f"hold {u0:.3g} m/s^2 for one period: comfortable braking after it passes"
                )
        elif previous is not None and not previous.fallback and previous.branches:
            branch = self._fallback_branch(observation, previous)
            shift = int(np.searchsorted(branch.av.t_s, observation.t_s - 1e-9))
            if shift < len(branch.av.u_mps2):
                u0 = float(branch.av.u_mps2[shift])
                branches = (_shifted(branch, shift),)
                info["fallback"] = f"previous plan shifted by {shift} step(s)"
        if u0 is None:
            brake = self.scenario.settings.ego.comfort_brake_mps2
            u0 = -brake if observation.ego.v_mps > 0.0 else 0.0
            info["fallback"] = "comfortable braking"
        return Plan(
            u0_mps2=u0,
            status=f"fallback: {reason}",
            solve_ms=(time.perf_counter() - start) * 1e3,
            cost=float("nan"),
            branches=branches,
            fallback=True,
            info=info,
        )

    def _braking_check(self, observation: Observation, cycle: Cycle) -> dict[str, Any]:
        """The gentlest checked way out of a cut cycle without a plan.

        Profiles tried in turn, each evaluated on every combination of the cycle: hold
        the last applied input for one planning period, then brake comfortably to a
        standstill; hold the speed (0 m/s²) for one period, then brake; brake now. The
        first whose constraints hold for some combination (within the feasibility
        tolerance) is taken: the AV can still brake comfortably after it, so the next
        cycle starts from a state the braking still saves.

        Returns:
            ``passed`` (a profile passed), ``hold_mps2`` (the input held for one period,
            ``None``: brake now), ``orders`` (the combination with the smallest
            violation of the profile taken, or of braking now when none passed) and
            ``violation`` [m, m/s].
        """
        n, n_br = self.spec.n_steps, self.spec.n_branches
        brake = self.scenario.settings.ego.comfort_brake_mps2
        hold_steps = max(1, round(self.period_s / self.dt_s))
        u_prev = float(np.clip(observation.ego_u_prev_mps2, -brake, self.spec.accel_max_mps2))
        candidates: list[float | None] = [u_prev] + ([0.0] if u_prev != 0.0 else []) + [None]
        found: dict[str, Any] = {}
        for hold in candidates:
            u = np.empty(n)
            v = observation.ego.v_mps
            for step in range(n):  # the profile, its speed kept non-negative
                want = -brake if hold is None or step >= hold_steps else hold
                u[step] = max(want, -v / self.dt_s) if v > 0.0 else max(want, 0.0)
                v = max(0.0, v + u[step] * self.dt_s)
            w = np.repeat(u[:, None], n_br, axis=1)
            best: tuple[float, Orders] | None = None
            for orders in cycle.combinations:
                problem = self.problem(orders)
                x = np.asarray(problem.rollout(w, cycle.p)).ravel()
                violation = problem.violation(x, cycle.p)
                if best is None or violation < best[0]:
                    best = (violation, orders)
            assert best is not None
            found = {
                "passed": bool(best[0] <= self.solver_settings.feasibility_tol),
                "hold_mps2": hold,
                "orders": list(best[1]),
                "violation": float(best[0]),
            }
            if found["passed"]:
                break
        return found

    def _fallback_branch(self, observation: Observation, previous: Plan) -> BranchPlan:
        if observation.branch is not None:
            for branch in previous.branches:
                if branch.policy == observation.branch:
                    return branch
        return max(previous.branches, key=lambda b: b.probability)


def _shifted(branch: BranchPlan, shift: int) -> BranchPlan:
    def cut(trajectory: Trajectory | None) -> Trajectory | None:
        if trajectory is None:
            return None
        return Trajectory(
            trajectory.t_s[shift:],
            trajectory.xi_m[shift:],
            trajectory.v_mps[shift:],
            trajectory.u_mps2[shift:],
        )

    av = cut(branch.av)
    assert av is not None
    return BranchPlan(branch.policy, branch.probability, branch.order, av, cut(branch.hv))
