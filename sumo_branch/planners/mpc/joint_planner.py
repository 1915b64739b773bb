"""Tree MPC against several deciding HVs: the joint tree, its order search, the plan.

Each cycle:

1. **The tree** (:class:`~sumo_branch.joint_tree.JointTree`): per HV its modes — all its
   policies while it may still branch within the horizon and is not identified, else one
   (known, beyond the horizon, or gone) — its branching step (predicted by rolling its
   ``pi_before`` forward) and the step it is identified (``dt_obs`` later); the joint
   scenarios, the most probable ``planner.max_scenarios`` kept.
2. **The fixed HVs**: per scenario, every HV rolled forward under that scenario's modes
   with the simulator's policy function, blind to the AV, each keeping its distance to
   the HV ahead on its lane (:func:`_roll_stream`).
3. **The order search**: per scenario an order *option* — in a stream, the AV's gap
   (``N_HV + 1`` choices: ahead of the stream's head ... behind its tail); at a crossing,
   ahead / behind per HV. One NLP per tree size (:mod:`.joint_problem`) takes any
   combination of options as parameters. The search is local and anytime: last cycle's
   options (by scenario modes), then every option for all scenarios at once, then
   one-scenario moves (a neighbouring gap, one HV's order flipped) from the best so far,
   most probable scenario first, until no move improves or the deadline
   (``planner.deadline_ms``) stops it. It is not exhaustive (``(N_HV + 1)^S``
   combinations): ``Plan.info`` says how many it solved and whether the deadline cut it.
   A combination with an option no AV trajectory can take (in a stream behind a leader
   it cannot stay behind or ahead of a follower it cannot pass; at a crossing ahead of or
   behind a fixed HV: :mod:`.joint_pruning`) is listed as ``pruned``, not solved.
4. **The plan**: the first input (shared by every scenario), each scenario's predicted
   AV and HV trajectories with its probability, options and tied steps. Without a solved
   combination: last cycle's plan shifted while it lasts, else comfortable braking
   (``fallback``), counted like the one-HV planner's.

Variants are the one-HV planner's configurations (:class:`.planner.TreeMpcConfig`):
Robust ties every scenario over the horizon; Contingency weights the most probable
scenario 1 and the others ``1e-3``; Prescient knows every HV's drawn mode.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...joint_tree import HumanModes, JointTree
from ...kinds.safety import AHEAD, BEHIND
from ...models.humans import HumanPolicy, PolicyKind
from ...scenario import HumanVehicle, Scenario, index_ahead
from ...tree import branching_step, observation_steps, predict_before, steps_left
from ..base import BranchPlan, HumanBranchPlan, HumanObservation, Observation, Plan, Trajectory
from .deadline import Budget, collector_paused
from .joint_problem import DRIVER_FIELDS, JointPrediction, JointProblem, JointSpec, joint_problem
from .joint_pruning import CrossingProof, GapProof, StreamHv
from .planner import TreeMpcConfig
from .rollouts import blind_rollout, prepare_blind_rollout
from .solver import (
    IPOPT,
    SQP,
    SQP_QUICK,
    STOPPED_STATUS,
    NlpResult,
    SolverSettings,
    set_wall_deadline,
)
from .tube import ObservedTubes
from .variants import CONTINGENCY_WEIGHT

#: Where an absent HV is put in the fixed trajectories (its rows are off) [m].
_ABSENT_XI_M = -1.0e3
#: Where "no HV ahead" is put for the reacting slot's following term [m].
_NOBODY_AHEAD_M = 1.0e4

Option = tuple[int, ...]
"""One scenario's order option: in a stream ``(gap,)``; at a crossing, per HV 1 (AV
ahead) or 0 (AV behind)."""


@dataclass(frozen=True)
class _Cycle:
    """One cycle's tree and the numbers every combination shares."""

    tree: JointTree
    problem: JointProblem
    base: dict[str, Any]
    fixed_xi: np.ndarray  # (N + 1 at substeps..., S, H) positions at every SUMO step
    fixed_v: np.ndarray  # (N + 1, S, H) speeds at the prediction steps
    allowed: list[Option]  # the options the vehicles' positions still allow
    n_real: int  # the tree's scenarios (the rest pad it to a built NLP's size)
    proof: GapProof | CrossingProof | None = None  # of infeasible options (None: none)

    def infeasible(self, options: tuple[Option, ...]) -> str | None:
        """Why the combination cannot be feasible (``None``: not proven), every column
        with its option (a padding column is a copy of the first scenario with its
        option: proven with it)."""
        if self.proof is None:
            return None
        for column, option in enumerate(options[: self.n_real]):
            reason = self.proof.reason(column, option)
            if reason is not None:
                return f"scenario {column}: {reason}"
        return None


@dataclass
class _Solved:
    options: tuple[Option, ...]
    result: NlpResult
    prediction: JointPrediction
    p: np.ndarray

    @property
    def cost(self) -> float:
        return float(self.result.f)


class JointTreeMpcPlanner:
    """A tree MPC planner against several HVs (see the module docstring).

    Args:
        scenario: a scenario with at least one HV (the merge or the crossing kind).
        config: the variant (Branch, Robust, Contingency, Prescient).
        interaction: interaction-aware prediction (default the scenario's).
        solver_settings: Ipopt settings.
    """

    def __init__(
        self,
        scenario: Scenario,
        config: TreeMpcConfig,
        *,
        interaction: bool | None = None,
        solver_settings: SolverSettings | None = None,
    ) -> None:
        if not scenario.humans:
            raise ValueError(f"scenario {scenario.name}: a joint tree needs HVs")
        planner = scenario.settings.planner
        self.scenario = scenario
        self.config = config
        self.name = config.name
        self.kind = scenario.conflict_kind
        self.interaction = planner.interaction if interaction is None else interaction
        self.dt_s = planner.dt_s
        self.n_steps = round(planner.horizon_s / planner.dt_s)
        self.max_scenarios = 1 if config.prescient else planner.max_scenarios
        self.deadline_ms: float = planner.budget_ms
        self.solver_settings = solver_settings or SolverSettings()
        #: skip combinations with an option proven infeasible (:mod:`.joint_pruning`)
        self.prune_infeasible = True
        self.humans = scenario.humans
        spec = JointSpec.from_scenario(scenario, 1)
        self.reacting = spec.reacting
        self.ahead_of = [h.ahead for h in spec.humans]
        self.stream = _front_to_back(self.ahead_of) if self.reacting else []
        if self.reacting and len(self.stream) != len(self.humans):
            raise ValueError(
                f"scenario {scenario.name}: the HVs of a merge must drive one lane (one "
                "route) so that they keep their order"
            )
        self._tubes = ObservedTubes(scenario)  # each HV's, at a crossing
        self._last_plan: Plan | None = None
        self._last_solved: Plan | None = None  # the last plan that is not a fallback
        self._last_options: dict[tuple[str, ...], Option] = {}
        # this cycle's AV inputs ``(N,)`` of the most probable scenario's tree alone, per
        # option it solved (with a deadline: the reduced search runs first)
        self._reduced_inputs: dict[Option, np.ndarray] = {}
        # per HV: the crossing probabilities frozen at its branching, and whose they are
        self._frozen: dict[int, tuple[str, np.ndarray]] = {}
        self._solve_ms: dict[int, float] = {}
        # the last measured time of the whole tree's rollouts (_cycle) [ms]
        self._rollout_ms = 0.0
        # an SQP step's time per tree size to plan for [ms]: the slowest seen, decaying
        # by STEP_DECAY per cycle, first the warm-up's QP times QP_WARMUP_FACTOR
        self._qp_worst_ms: dict[int, float] = {}
        # an Ipopt solve's longest step per tree size (its set-up, before the first
        # deadline check, is the longest) [ms], decaying like the SQP step's
        self._ipopt_step_ms: dict[int, float] = {}
        # the slowest making of a plan after its search (decaying like a step's) [ms],
        # and when this cycle's search ended (``time.perf_counter()`` [s])
        self._finish_ms = 0.0
        self._searched_at: float | None = None
        self._incumbent_options: tuple[Option, ...] | None = None
        self._incumbent_cost = math.inf
        # this cycle's rollouts by (modes, pi_before mask, predecessors): the same
        # scenario in the reduced and the whole tree, and a padding copy, rolls once
        self._rolled: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray]] = {}
        prepare_blind_rollout(len(self.humans), self.n_steps, self.dt_s)
        #: the tree sizes with a built NLP: powers of two up to max_scenarios (a tree is
        #: padded to the next one), built now so that no cycle pays for a construction
        self.sizes = sorted({min(2**i, self.max_scenarios) for i in range(8)})
        self.sizes = [n for n in self.sizes if n <= self.max_scenarios]
        for size in self.sizes:
            problem = self.problem(size)
            for method in (SQP, SQP_QUICK, IPOPT):
                problem.solver(method)
            self._qp_worst_ms[size] = QP_WARMUP_FACTOR * self._warm_up(problem)

    def _warm_up(self, problem: JointProblem) -> float:
        """One QP's time of a tree size [ms]: the best of three solves of a free road
        (every HV's rows off) from a standing start; also records an Ipopt solve's longest
        step there."""
        size, n = problem.spec.n_columns, self.n_steps
        tie = np.zeros((n, size, size))
        tie[:, np.arange(size), np.arange(size)] = 1.0
        tie[:3, :, :] = 0.0
        tie[:3, :, 0] = 1.0  # the first three steps shared, as in a tree
        p = problem.pack(
            {
                "x0_a": [-50.0, 0.0],
                "v_ref": self.scenario.settings.ego.v_ref_mps,
                "tie": tie.reshape(n, size * size),
                "weight": np.full(size, 1.0 / size),
            }
        )
        times = []
        start = problem.rollout(np.zeros((n, size)), p)
        for _ in range(3):
            result = problem.solve(p, start, SQP)
            times.append(result.solve_ms / max(1, result.iterations))
        # an Ipopt rescue's longest step (its set-up) before the first rescue needs it
        self._ipopt_step_ms[size] = problem.solve(p, start, IPOPT).longest_step_ms
        return min(times)

    def problem(self, n_columns: int) -> JointProblem:
        """The joint NLP with ``n_columns`` scenarios (built once per process)."""
        spec = JointSpec.from_scenario(self.scenario, n_columns)
        return joint_problem(spec, self.solver_settings)

    # -- the interface ----------------------------------------------------------------
    def plan(self, observation: Observation) -> Plan:
        """One planning cycle; never raises (failures give a fallback plan). With a
        deadline the garbage collector waits for the cycle's end
        (:class:`.deadline.collector_paused`)."""
        with collector_paused(math.isfinite(self.deadline_ms)):
            return self._one_cycle(observation)

    def _one_cycle(self, observation: Observation) -> Plan:
        start = time.perf_counter()
        budget = Budget(start, self.deadline_ms)
        if budget.finite:
            set_wall_deadline(start + self.deadline_ms * 1e-3)
            for steps in (self._qp_worst_ms, self._ipopt_step_ms):
                for size in steps:
                    steps[size] *= STEP_DECAY
            self._finish_ms *= STEP_DECAY
        try:
            self._tubes.observe(observation)
            plan = self._plan(observation, start, budget)
        except Exception as err:  # the loop must go on: report, fall back
            reason = f"error: {type(err).__name__}: {err}".splitlines()[0]
            plan = self._fallback(observation, reason, start, {"error": reason})
        finally:
            set_wall_deadline(math.inf)
        if budget.finite:
            plan.info["deadline_ms"] = self.deadline_ms
            plan.info["budget_used_ms"] = budget.elapsed_ms()
            if self._searched_at is not None:  # the plan's making after the search
                finish_ms = (time.perf_counter() - self._searched_at) * 1e3
                self._finish_ms = max(finish_ms, self._finish_ms)
        self._last_plan = plan
        if not plan.fallback:
            self._last_solved = plan
        return plan

    # -- one cycle ----------------------------------------------------------------------
    def _plan(self, observation: Observation, start: float, budget: Budget) -> Plan:
        self._rolled = {}  # this cycle's stream rollouts (_fixed_trajectories)
        self._reduced_inputs = {}
        self._searched_at = None
        modes = self._all_modes(observation)
        whole_tree = JointTree.build(
            modes, self.n_steps, self.max_scenarios, tie_all=self.config.tie_all
        )
        whole = whole_tree.n_columns
        searches: list[tuple[_Cycle, _Solved | None, list[dict[str, Any]], bool]] = []
        if budget.finite and whole > 1:
            # a plan in hand first: the tree of the most probable scenario alone (a few
            # milliseconds), then the whole tree while the budget lasts
            reduced = self._cycle(observation, modes, 1)
            searches.append((reduced, *self._search(reduced, budget, observation.t_s, quick=True)))
            if budget.fits(self._expected_ms(whole) + self._rollout_ms):
                rolled = time.perf_counter()
                full = self._cycle(observation, modes, self.max_scenarios, whole_tree)
                self._rollout_ms = (time.perf_counter() - rolled) * 1e3
                searches.append((full, *self._search(full, budget, observation.t_s)))
            else:
                searches.append((reduced, None, [], True))
        else:
            full = self._cycle(observation, modes, self.max_scenarios, whole_tree)
            searches.append((full, *self._search(full, budget, observation.t_s)))
        self._searched_at = time.perf_counter()
        tried = [c for _, _, combos, _ in searches for c in combos]
        cut = any(was_cut for _, _, _, was_cut in searches)
        chosen = next(((c, b) for c, b, _, _ in reversed(searches) if b is not None), None)
        info: dict[str, Any] = {
            "scenarios": whole,
            "combinations": tried,
            "solved": sum(1 for c in tried if c["cost"] is not None),
            "deadline_cut": cut,
            "iterations": int(sum(c["iterations"] for c in tried)),
        }
        if chosen is None:
            return self._fallback(observation, self._reason(tried, cut), start, info)
        cycle, best = chosen
        # the tree the plan comes from (smaller than the whole one: the deadline cut it)
        info["planned_scenarios"] = cycle.n_real
        info["dropped_scenarios"] = cycle.tree.dropped
        self._remember(cycle, best, observation.t_s)
        info["options"] = [list(o) for o in best.options]
        return self._to_plan(observation, cycle, best, start, info)

    def _search(
        self, cycle: _Cycle, budget: Budget, t_s: float, quick: bool = False
    ) -> tuple[_Solved | None, list[dict[str, Any]], bool]:
        """The order search of one tree: ``(best, tried, cut by the deadline)``; ``quick``:
        every SQP try with the short iteration limit (the reduced tree's tries are
        speculative: a combination that converges does so in one to three QPs)."""
        tree = cycle.tree
        tried: list[dict[str, Any]] = []
        best: _Solved | None = None
        self._incumbent_options, self._incumbent_cost = None, math.inf
        # a solve stops after the QP in flight once the clock passes its deadline: end it
        # one QP (its slowest) early, and early enough to make the plan after; a solve
        # started with less than that left would stop before its first QP
        reserve_ms = self._qp_worst_ms.get(tree.n_columns, 0.0) + self._finish_ms
        if budget.finite:
            set_wall_deadline(budget.wall_time_s() - reserve_ms * 1e-3)
        free_cost: float | None = None  # the free road's optimum: no combination is lower
        for options in self._candidates(cycle):
            reason = cycle.infeasible(options)
            if reason is not None:
                tried.append(_pruned_record(tree, options, reason))
                continue
            if best is not None and not budget.fits(self._expected_ms(tree.n_columns)):
                return best, tried, True
            if not budget.fits(reserve_ms):
                return best, tried, True
            solved = self._solve(cycle, options, best, t_s, SQP_QUICK if quick else SQP)
            tried.append(self._record(tree, solved))
            if solved.result.success and (best is None or solved.cost < best.cost - 1e-9):
                best = solved
                if not self.reacting and len(cycle.allowed) > 1:
                    # the bound costs a solve too: only while one more step fits
                    one_step = self._qp_worst_ms.get(tree.n_columns, 0.0)
                    if free_cost is None and budget.fits(one_step):
                        free_cost = self._free_road_cost(cycle, best)
                    if free_cost is not None and (
                        best.cost <= free_cost + 1e-6 * max(1.0, abs(free_cost))
                    ):
                        return best, tried, False  # the HVs cost nothing: optimal
        solves = [c for c in tried if c["method"] != PRUNED_METHOD]
        ipopt_step_ms = self._ipopt_step_ms.get(tree.n_columns, 0.0)
        if best is None and solves and budget.fits(ipopt_step_ms):
            # no SQP try solved: Ipopt (robust from any guess, slower) on the first, if
            # its longest step (its set-up: no deadline check before it) fits the budget
            first = tuple(tuple(o) for o in solves[0]["options"])
            if budget.finite:
                set_wall_deadline(budget.wall_time_s() - (ipopt_step_ms + self._finish_ms) * 1e-3)
            solved = self._solve(cycle, first, None, t_s, IPOPT)
            tried.append(self._record(tree, solved))
            if solved.result.success:
                best = solved
            return best, tried, is_stopped(solved.result)
        return best, tried, False

    def _free_road_cost(self, cycle: _Cycle, best: _Solved) -> float:
        """The tree's optimum with every HV's rows off (a crossing's: the AV's dynamics,
        bounds and cost only, a convex QP), warm-started from ``best``: a lower bound on
        every combination's cost (``-inf`` if it does not solve)."""
        values = self._option_values(cycle, best.options)
        values["fixed_on"] = np.zeros_like(values["fixed_on"])
        p = cycle.problem.pack({**cycle.base, **values})
        result = cycle.problem.solve(p, best.result.x, SQP)
        return float(result.f) if result.success else -math.inf

    @staticmethod
    def _record(tree: JointTree, solved: _Solved) -> dict[str, Any]:
        """One try as ``Plan.info["combinations"]`` lists it."""
        return {
            "scenarios": tree.n_columns,
            "options": [list(o) for o in solved.options],
            "status": solved.result.status,
            "method": solved.result.method,
            "cost": solved.cost if solved.result.success else None,
            "solve_ms": solved.result.solve_ms,
            "iterations": solved.result.iterations,
        }

    def _reason(self, tried: list[dict[str, Any]], cut: bool) -> str:
        if not tried:
            return "cut: deadline before any solve" if cut else "no combination to solve"
        statuses = [c["status"] for c in tried]
        return max(set(statuses), key=statuses.count)

    def _expected_ms(self, n_columns: int) -> float:
        """The time to plan for a solve of a tree of ``n_columns`` scenarios [ms]: its
        last measured solve, and at least one QP at its slowest (a QP in flight is not
        interrupted: a tree whose one QP does not fit the budget left is not started)."""
        size = next(n for n in self.sizes if n >= n_columns)
        return max(self._solve_ms.get(size, 0.0), self._qp_worst_ms.get(size, 0.0))

    # -- the tree ----------------------------------------------------------------------
    def _all_modes(self, observation: Observation) -> list[HumanModes]:
        """Every HV's modes this cycle."""
        humans = observation.humans or ()
        if len(humans) != len(self.humans):
            raise ValueError(
                f"observation has {len(humans)} HVs, scenario {self.scenario.name} "
                f"{len(self.humans)}"
            )
        return [
            self._modes(observation, i, human, seen)
            for i, (human, seen) in enumerate(zip(self.humans, humans, strict=True))
        ]

    def _cycle(
        self,
        observation: Observation,
        modes: list[HumanModes],
        max_scenarios: int,
        real: JointTree | None = None,
    ) -> _Cycle:
        """The cycle's tree of at most ``max_scenarios`` scenarios (``real``: already
        built), its NLP, fixed HV trajectories, parameters and proof."""
        humans = observation.humans
        if real is None:
            real = JointTree.build(modes, self.n_steps, max_scenarios, tie_all=self.config.tie_all)
        size = next(n for n in self.sizes if n >= real.n_columns)
        tree = real.padded(size)
        problem = self.problem(size)
        fixed_xi, fixed_v = self._fixed_trajectories(tree, humans)
        weight = tree.probability
        if self.config.contingency_weight is not None:
            weight = np.where(tree.probability > 0.0, CONTINGENCY_WEIGHT, 0.0)
            weight[0] = 1.0  # the most probable scenario is the nominal one
        s_n, h_n = tree.n_columns, len(self.humans)
        n = self.n_steps
        ego = observation.ego
        base: dict[str, Any] = {
            "x0_a": [ego.xi_m, ego.v_mps],
            "u_prev": observation.ego_u_prev_mps2,
            "v_ref": self.scenario.settings.ego.v_ref_mps,
            "tie": tree.tie_matrix().reshape(n, s_n * s_n),
            "weight": weight,
        }
        if not self.reacting:
            base["fixed_xi"] = fixed_xi.reshape(fixed_xi.shape[0], s_n * h_n)
            base.update(self._tube_values(fixed_xi.shape[0]))
        allowed = self._allowed(observation, real)
        proof = self._proof(problem, observation, tree, base, fixed_xi, fixed_v)
        return _Cycle(tree, problem, base, fixed_xi, fixed_v, allowed, real.n_columns, proof)

    def _proof(
        self,
        problem: JointProblem,
        observation: Observation,
        tree: JointTree,
        base: dict[str, Any],
        fixed_xi: np.ndarray,
        fixed_v: np.ndarray,
    ) -> GapProof | CrossingProof | None:
        """The cycle's proof of infeasible options (:mod:`.joint_pruning`): a stream's
        gaps, a crossing's orders; ``None`` with the proof switched off."""
        if not self.prune_infeasible:
            return None
        ego = observation.ego
        if not self.reacting:
            return CrossingProof(
                problem.spec,
                problem.kind,
                (ego.xi_m, ego.v_mps),
                fixed_xi,
                [bool(modes.present) for modes in tree.humans],  # the NLP's fixed_on
                base.get("tube_early"),
                base.get("tube_late"),
                self.solver_settings.feasibility_tol,
            )
        length_0 = self.humans[0].settings.length_m
        hvs = [
            StreamHv(
                present=bool(modes.present),  # the NLP's leader_on / react_on
                brake_limit_mps2=human.settings.driver.params().brake_limit_mps2,
                length_shift_m=human.settings.length_m - length_0,
                offset_m=self.scenario.ego_conflict.s_conflict_m - human.ego_conflict.s_conflict_m,
            )
            for human, modes in zip(self.humans, tree.humans, strict=True)
        ]
        return GapProof(
            problem.spec,
            problem.kind,
            problem.spec.humans[0].geometry,
            (ego.xi_m, ego.v_mps),
            fixed_xi,
            fixed_v,
            tree.hv_before,
            self.stream,
            hvs,
            self.solver_settings.feasibility_tol,
        )

    def _tube_values(self, rows: int) -> dict[str, np.ndarray]:
        """Every HV's tube at the horizon's SUMO steps (``rows`` of ``fixed_xi``), against
        it ahead of its prediction and behind it (:mod:`.tube`); none where all are 0."""
        times = np.arange(rows) * (self.n_steps * self.dt_s / (rows - 1))
        values = {}
        for name, early in (("tube_early", True), ("tube_late", False)):
            tube = np.stack(
                [self._tubes.margins(i, times, early) for i in range(len(self.humans))], axis=1
            )
            if np.any(tube > 0.0):
                values[name] = tube
        return values

    def _modes(
        self, observation: Observation, i: int, human: HumanVehicle, seen: HumanObservation
    ) -> HumanModes:
        names = tuple(p.name for p in human.policies)
        if seen.state is None:
            return HumanModes.single(human.vehicle_id, names[0], 0, present=False)
        if not self.reacting and not self._may_meet(human, seen, observation):
            # at a crossing no row of it can bind within the horizon: left out (its
            # order is fixed, :meth:`_allowed`), like an HV not on the network
            return HumanModes.single(human.vehicle_id, names[0], 0, present=False)
        known = seen.branch
        if known is None and self.config.prescient:
            known = seen.oracle_branch
        before = self._roll_before(human, seen)  # pi_before, blind to the AV
        k_branch = 0 if seen.branched else branching_step(before[0], human.xi_branch_m)
        if known is not None:
            return HumanModes.single(human.vehicle_id, known, k_branch)
        if seen.branched and seen.posterior is not None:  # mode inference's
            prior = np.asarray(seen.posterior, dtype=float)
        else:
            prior = self._probability(i, human, seen, observation, before, k_branch)
        if k_branch >= self.n_steps:  # decides beyond the horizon: one policy suffices
            return HumanModes.single(human.vehicle_id, names[int(np.argmax(prior))], k_branch)
        n_obs = observation_steps(self.scenario.dt_obs_s, self.dt_s)
        if seen.branched:
            t_branch = observation.t_s if seen.t_branch_s is None else seen.t_branch_s
            k_known = steps_left(t_branch + self.scenario.dt_obs_s - observation.t_s, self.dt_s)
            if seen.posterior is not None:  # inferred, still unsure: dt_obs from now at best
                k_known = max(k_known, n_obs)
        else:
            k_known = k_branch + n_obs
        return HumanModes(human.vehicle_id, names, prior, k_branch, max(1, k_known))

    def _may_meet(
        self, human: HumanVehicle, seen: HumanObservation, observation: Observation
    ) -> bool:
        """Whether the AV and a crossing HV may both be in their conflict zone within the
        horizon: not when either has left it (its rear past the zone's end) or cannot
        reach it (from its speed at its largest acceleration, at most the road's
        ``v_limit`` for the HV) before the horizon's end."""
        assert seen.state is not None
        ego = self.scenario.settings.ego
        horizon_s = self.n_steps * self.dt_s
        xi_a, v_a = seen.ego_xi_m, observation.ego.v_mps
        if xi_a - ego.length_m > human.ego_conflict.zone_length_m:
            return False  # the AV has passed this crossing
        xi_h, v_h = seen.state.xi_m, seen.state.v_mps
        if xi_h - human.settings.length_m > human.conflict.zone_length_m:
            return False  # the HV has passed it
        a_h = human.settings.driver.params().accel_max_mps2
        return (
            _reach_m(v_a, ego.accel_max_mps2, horizon_s) >= -xi_a
            and _reach_m(v_h, a_h, horizon_s) >= -xi_h
        )

    def _probability(
        self,
        i: int,
        human: HumanVehicle,
        seen: HumanObservation,
        observation: Observation,
        before: tuple[np.ndarray, np.ndarray],
        k_branch: int,
    ) -> np.ndarray:
        """The HV's mode probabilities: the fixed ones, or the crossing model's.

        With several HVs the crossing model is evaluated on the states at the HV's
        branching step (predicted: its ``pi_before``, the AV at constant speed) and held
        fixed within the solve; at the branching it is frozen on the observed states.
        """
        names = tuple(p.name for p in human.policies)
        fixed = self.scenario.settings.planner.fixed_probabilities
        prior = self.kind.prior_probabilities(human.decision, names, fixed)
        if prior is not None:
            return np.asarray(prior, dtype=float)
        assert seen.state is not None
        if seen.branched:
            if i not in self._frozen or self._frozen[i][0] != seen.vehicle_id:
                self._frozen[i] = (
                    seen.vehicle_id,
                    self._crossing(
                        human,
                        seen.state.xi_m,
                        seen.state.v_mps,
                        seen.ego_xi_m,
                        observation.ego.v_mps,
                        names,
                    ),
                )
            return self._frozen[i][1]
        self._frozen.pop(i, None)
        k = min(k_branch, self.n_steps)
        xi_h, v_h = before
        xi_a = seen.ego_xi_m + observation.ego.v_mps * k * self.dt_s
        return self._crossing(
            human, float(xi_h[k]), float(v_h[k]), xi_a, observation.ego.v_mps, names
        )

    def _crossing(
        self,
        human: HumanVehicle,
        xi_h: float,
        v_h: float,
        xi_a: float,
        v_a: float,
        names: tuple[str, ...],
    ) -> np.ndarray:
        p_cross = self.kind.crossing_probability(self.scenario, xi_h, v_h, xi_a, v_a, human)
        return np.array(self.kind.model_probabilities(names, p_cross), dtype=float)

    def _roll_before(
        self, human: HumanVehicle, seen: HumanObservation
    ) -> tuple[np.ndarray, np.ndarray]:
        """The HV's ``pi_before`` rolled over the horizon (the one-HV tree's function)."""
        assert seen.state is not None
        driver = human.settings.driver.params()
        return predict_before(
            human.policy_before, driver, seen.state.xi_m, seen.state.v_mps, self.n_steps, self.dt_s
        )

    # -- fixed HV trajectories -----------------------------------------------------------
    def _fixed_trajectories(
        self, tree: JointTree, humans: tuple[HumanObservation, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per scenario, every HV rolled forward blind to the AV (see :func:`_roll_stream`).

        Returns:
            Positions ``(N * substeps + 1, S, H)`` at every SUMO step and speeds
            ``(N + 1, S, H)`` at the prediction steps.
        """
        substeps = max(1, round(self.dt_s / self.scenario.settings.step_s))
        s_n, h_n = tree.n_columns, len(self.humans)
        xi = np.full((self.n_steps * substeps + 1, s_n, h_n), _ABSENT_XI_M)
        v = np.zeros((self.n_steps + 1, s_n, h_n))
        ahead_of = self.ahead_of
        if not self.reacting:  # at crossings by the positions now (places' vehicles change)
            positions = [None if seen.state is None else seen.state.xi_m for seen in humans]
            ahead_of = [
                -1 if (j := index_ahead(self.humans, i, positions)) is None else j
                for i in range(h_n)
            ]
        for s in range(s_n):
            modes = tree.modes(s)
            before = tree.hv_before[:, s, :]
            # a scenario already rolled this cycle (the reduced tree's, a padding copy)
            key = (modes, before.tobytes(), tuple(ahead_of))
            rolled = self._rolled.get(key)
            if rolled is None:
                policies = []
                for human, mode in zip(self.humans, modes, strict=True):
                    policies.append(next(p for p in human.policies if p.name == mode))
                rolled = _roll_stream(
                    self.humans,
                    humans,
                    policies,
                    before,
                    ahead_of,
                    self.n_steps,
                    self.dt_s,
                    substeps,
                )
                self._rolled[key] = rolled
            xi[:, s, :], v[:, s, :] = rolled
        return xi, v

    # -- the search ---------------------------------------------------------------------
    def _options(self) -> list[Option]:
        """Every order option of one scenario."""
        if self.reacting:
            return [(g,) for g in range(len(self.stream) + 1)]
        return [tuple(o) for o in np.ndindex(*(2,) * len(self.humans))]  # type: ignore[misc]

    def _neighbours(self, option: Option, allowed: list[Option]) -> list[Option]:
        """The options one move away: the neighbouring gaps, one HV's order flipped."""
        if self.reacting:
            out = [(g,) for g in (option[0] - 1, option[0] + 1)]
        else:
            out = []
            for i in range(len(option)):
                flipped = list(option)
                flipped[i] = 1 - flipped[i]
                out.append(tuple(flipped))
        return [o for o in out if o in allowed]

    def _allowed(self, observation: Observation, tree: JointTree) -> list[Option]:
        """The options the positions still allow: on one lane nobody overtakes, so an HV
        already on the shared lane ahead of the AV (or merged while the AV is not) stays
        ahead, and one behind an AV that has merged stays behind (a gone HV is ahead).
        At a crossing an HV left out of the rows (gone, or it cannot meet the AV within
        the horizon) has one order only: its rows are off either way."""
        every = self._options()
        if not self.reacting:
            out = [h for h, modes in enumerate(tree.humans) if not modes.present]
            return [o for o in every if all(o[h] == 0 for h in out)]
        xi_a = observation.ego.xi_m
        low, high = 0, len(self.stream)
        for place, i in enumerate(self.stream):
            state = observation.humans[i].state
            xi_h = None if state is None else state.xi_m
            ahead = xi_h is None or (xi_h >= 0.0 and xi_h > xi_a)
            behind = xi_h is not None and xi_a >= 0.0 and xi_h < xi_a
            if ahead:
                low = max(low, place + 1)
            elif behind:
                high = min(high, place)
        allowed = [o for o in every if low <= o[0] <= high]
        return allowed or every

    def _candidates(self, cycle: _Cycle):  # type: ignore[no-untyped-def]
        """Combinations in visiting order (a generator: the search reads the results)."""
        tree = cycle.tree
        s_n = cycle.n_real
        seen: set[tuple[Option, ...]] = set()
        every = cycle.allowed
        last = tuple(self._last_options.get(tree.modes(s), None) for s in range(s_n))
        first: list[tuple[Option, ...]] = []
        if all(o is not None for o in last):
            first.append(last)  # type: ignore[arg-type]
        first += [tuple([o] * s_n) for o in every]
        for combination in first:
            if combination not in seen:
                seen.add(combination)
                yield combination
        while True:  # one-scenario moves from the incumbent, until none improves
            incumbent = self._incumbent_options
            if incumbent is None:
                return
            improved = False
            for s in range(s_n):
                for option in self._neighbours(incumbent[s], cycle.allowed):
                    combination = tuple(option if c == s else incumbent[c] for c in range(s_n))
                    if combination in seen:
                        continue
                    seen.add(combination)
                    before = self._incumbent_cost
                    yield combination
                    if self._incumbent_cost < before - 1e-9:
                        improved = True
                        incumbent = self._incumbent_options
                        assert incumbent is not None
            if not improved:
                return

    def _solve(
        self,
        cycle: _Cycle,
        options: tuple[Option, ...],
        best: _Solved | None,
        t_s: float,
        method: str = SQP,
    ) -> _Solved:
        problem = cycle.problem
        p = problem.pack({**cycle.base, **self._option_values(cycle, options)})
        x0 = self._guess(cycle, p, best, t_s, options)
        result = problem.solve(p, x0, method)
        size = cycle.tree.n_columns
        step_ms = result.longest_step_ms
        if not math.isfinite(step_ms):  # not measured: a step's average
            step_ms = result.solve_ms / max(1, result.iterations)
        if method == IPOPT:
            self._ipopt_step_ms[size] = max(step_ms, self._ipopt_step_ms.get(size, 0.0))
        elif result.iterations > 0:
            self._qp_worst_ms[size] = max(step_ms, self._qp_worst_ms.get(size, 0.0))
        if method == SQP and cycle.tree.n_columns > 1:
            self._solve_ms[cycle.tree.n_columns] = result.solve_ms
        prediction = problem.predict(result.x, p) if result.success else None
        if prediction is not None and size == 1:
            self._reduced_inputs[options[0]] = np.asarray(prediction.u)[:, 0].copy()
        solved = _Solved(options, result, prediction, p)  # type: ignore[arg-type]
        if result.success and result.f < self._incumbent_cost - 1e-9:
            self._incumbent_options, self._incumbent_cost = options, float(result.f)
        return solved

    def _guess(
        self,
        cycle: _Cycle,
        p: np.ndarray,
        best: _Solved | None,
        t_s: float,
        options: tuple[Option, ...] = (),
    ) -> Any:
        """A primal guess for ``options`` on the cycle's tree.

        One option for every scenario of a larger tree that the most probable scenario's
        tree alone solved this cycle (with a deadline; :meth:`_plan`): that solution in
        every scenario. Else the incumbent's solution, else the last solved plan shifted:
        each scenario starts from the inputs of the branch with its modes (else the
        first branch), held at the last input past the old horizon.

        (From the incumbent, a gap far from the incumbent's needed more SQP steps than a
        cycle leaves: in ``merge_stream`` with 3 HVs at an 80 ms deadline the whole tree's
        gap 2 was stopped after 3-4 steps every cycle from 3.8 s on, while the one-scenario
        tree solved it, and the AV waited behind the stream's tail for 20 s.)
        """
        problem = cycle.problem
        tree = cycle.tree
        if tree.n_columns > 1 and options and all(o == options[0] for o in options):
            reduced = self._reduced_inputs.get(options[0])
            if reduced is not None:
                return problem.rollout(np.repeat(reduced[:, None], tree.n_columns, axis=1), p)
        if best is not None:
            return best.result.x
        w = np.zeros((self.n_steps, tree.n_columns))
        previous = self._last_solved
        if previous is not None and previous.branches:
            by_label = {b.policy: b for b in previous.branches}
            for s in range(tree.n_columns):
                branch = by_label.get(tree.label(s), previous.branches[0])
                u = np.asarray(branch.av.u_mps2, dtype=float)[: self.n_steps]
                shift = max(0, round((t_s - float(branch.av.t_s[0])) / self.dt_s))
                if shift < len(u):
                    kept = u[shift:]
                    w[: len(kept), s] = kept
                    w[len(kept) :, s] = kept[-1]
        return problem.rollout(w, p)

    def _option_values(self, cycle: _Cycle, options: tuple[Option, ...]) -> dict[str, Any]:
        tree = cycle.tree
        s_n, h_n, n = tree.n_columns, len(self.humans), self.n_steps
        options = options + (options[0],) * (s_n - len(options))  # the padding's
        fixed_on = np.zeros((s_n, h_n))
        fixed_ahead = np.zeros((s_n, h_n))
        present = np.array([h.present for h in tree.humans], dtype=float)
        react: dict[str, np.ndarray] = {
            "react_on": np.zeros(s_n),
            "react_x0": np.zeros((2, s_n)),
            "react_before": np.zeros((n, s_n)),
            "react_v_ref_before": np.zeros(s_n),
            "react_v_ref": np.zeros(s_n),
            "react_follow": np.zeros(s_n),
            "react_driver": np.ones((len(DRIVER_FIELDS), s_n)),
            "react_offset": np.zeros(s_n),
            "lead_xi": np.full((n + 1, s_n), _NOBODY_AHEAD_M),
            "lead_v": np.zeros((n + 1, s_n)),
        }
        substeps = (cycle.fixed_xi.shape[0] - 1) // n
        leader_on = np.zeros(s_n)
        leader_xi = np.full((cycle.fixed_xi.shape[0], s_n), _ABSENT_XI_M)
        length_0 = self.humans[0].settings.length_m
        for s, option in enumerate(options):
            if not self.reacting:
                fixed_on[s] = present
                fixed_ahead[s] = option
                continue
            gap = option[0]
            if gap > 0:  # the AV behind the stream's HV just ahead of the gap
                leader = self.stream[gap - 1]
                leader_on[s] = present[leader]
                # shifted so that the rule's rear (the first HV's length) is its rear
                shift = self.humans[leader].settings.length_m - length_0
                leader_xi[:, s] = cycle.fixed_xi[:, s, leader] - shift
            if gap < len(self.stream):
                follower = self.stream[gap]
                if present[follower]:
                    leader_present = gap > 0 and bool(present[self.stream[gap - 1]])
                    self._reacting_slot(react, cycle, s, follower, gap, substeps, leader_present)
                    fixed_ahead[s, follower] = 1.0
        if self.reacting:
            return {"leader_on": leader_on, "leader_xi": leader_xi, **react}
        return {
            "fixed_on": fixed_on.ravel(),
            "fixed_ahead": fixed_ahead.ravel(),
            **react,
        }

    def _reacting_slot(
        self,
        react: dict[str, np.ndarray],
        cycle: _Cycle,
        s: int,
        follower: int,
        gap: int,
        substeps: int,
        leader_present: bool,
    ) -> None:
        """The reacting follower's parameters in column ``s``; the HV ahead of it is the
        gap's leader when that one is present (a gone leader is nobody ahead, not a car at
        ``_ABSENT_XI_M``: the follower would brake at its limit for it in the
        prediction, an optimistic gap)."""
        tree = cycle.tree
        human = self.humans[follower]
        mode = tree.modes(s)[follower]
        policy = next(p for p in human.policies if p.name == mode)
        driver = human.settings.driver.params()
        react["react_on"][s] = 1.0
        react["react_x0"][:, s] = [cycle.fixed_xi[0, s, follower], cycle.fixed_v[0, s, follower]]
        react["react_before"][:, s] = tree.hv_before[:, s, follower]
        react["react_v_ref_before"][s] = human.settings.v_ref_before_mps
        react["react_v_ref"][s] = policy.v_ref_mps
        react["react_follow"][s] = float(self.interaction and policy.kind is PolicyKind.FOLLOW)
        react["react_driver"][:, s] = [getattr(driver, f) for f in DRIVER_FIELDS]
        react["react_offset"][s] = (
            self.scenario.ego_conflict.s_conflict_m - human.ego_conflict.s_conflict_m
        )
        if leader_present:
            leader = self.stream[gap - 1]
            react["lead_xi"][:, s] = cycle.fixed_xi[::substeps, s, leader]
            react["lead_v"][:, s] = cycle.fixed_v[:, s, leader]

    def _remember(self, cycle: _Cycle, best: _Solved, t_s: float) -> None:
        tree = cycle.tree
        for s, option in enumerate(best.options[: cycle.n_real]):
            self._last_options[tree.modes(s)] = option

    # -- results ------------------------------------------------------------------------
    def _to_plan(
        self,
        observation: Observation,
        cycle: _Cycle,
        best: _Solved,
        start: float,
        info: dict[str, Any],
    ) -> Plan:
        tree, prediction = cycle.tree, best.prediction
        n = self.n_steps
        t = observation.t_s + self.dt_s * np.arange(n + 1)
        substeps = (cycle.fixed_xi.shape[0] - 1) // n
        branches = []
        for s in range(cycle.n_real):
            option = best.options[s]
            av = Trajectory(t, prediction.xi_a[:, s], prediction.v_a[:, s], prediction.u[:, s])
            humans = []
            for i, human in enumerate(self.humans):
                order = self._order_of(option, i)
                xi_h = cycle.fixed_xi[::substeps, s, i]
                v_h = cycle.fixed_v[:, s, i]
                if self.reacting and option[0] < len(self.stream) and self.stream[option[0]] == i:
                    xi_h, v_h = prediction.xi_r[:, s], prediction.v_r[:, s]
                u_h = np.diff(v_h) / self.dt_s
                humans.append(
                    HumanBranchPlan(
                        vehicle_id=human.vehicle_id,
                        policy=tree.modes(s)[i],
                        order=order,
                        trajectory=Trajectory(t, xi_h, v_h, u_h),
                        present=tree.humans[i].present,
                    )
                )
            branches.append(
                BranchPlan(
                    policy=tree.label(s),
                    probability=float(tree.probability[s]),
                    order=self._option_label(option),
                    av=av,
                    hv=humans[0].trajectory,
                    humans=tuple(humans),
                    tied_steps=tree.tied_steps(s),
                )
            )
        u0 = float(prediction.u[0, 0])
        return Plan(
            u0_mps2=u0,
            status="ok",
            solve_ms=(time.perf_counter() - start) * 1e3,
            cost=best.cost,
            branches=tuple(branches),
            info=info,
        )

    def _order_of(self, option: Option, i: int) -> str:
        if self.reacting:
            return AHEAD if self.stream.index(i) >= option[0] else BEHIND
        return AHEAD if option[i] else BEHIND

    def _option_label(self, option: Option) -> str:
        if self.reacting:
            return f"gap {option[0]}"
        return ",".join(AHEAD if o else BEHIND for o in option)

    def _fallback(
        self, observation: Observation, reason: str, start: float, info: dict[str, Any]
    ) -> Plan:
        """The last solved plan's inputs while they last — of its branch that agrees with
        every HV identified since (the plan was feasible against each of its branches'
        predictions; braking in front of an HV is not safe) — else comfortable braking."""
        ego = self.scenario.settings.ego
        u0 = -ego.comfort_brake_mps2
        source = "braking"
        solved = self._last_solved
        if solved is not None:
            known = {h.vehicle_id: h.branch for h in observation.humans if h.branch}
            branch = next(
                (
                    b
                    for b in solved.branches
                    if all(known.get(h.vehicle_id, h.policy) == h.policy for h in b.humans)
                ),
                solved.branches[0],
            )
            av = branch.av
            k = round((observation.t_s - av.t_s[0]) / self.dt_s)
            if 0 < k < len(av.u_mps2):
                u0, source = float(av.u_mps2[k]), f"last solved plan ({branch.policy})"
        info = {**info, "fallback": source}
        return Plan(
            u0_mps2=u0,
            status=f"fallback: {reason}",
            solve_ms=(time.perf_counter() - start) * 1e3,
            fallback=True,
            info=info,
        )


#: ``Plan.info["combinations"]``'s method of a combination proven infeasible (not solved).
PRUNED_METHOD = "none"


def _pruned_record(tree: JointTree, options: tuple[Option, ...], reason: str) -> dict[str, Any]:
    """A combination skipped by the proof, as ``Plan.info["combinations"]`` lists it."""
    return {
        "scenarios": tree.n_columns,
        "options": [list(o) for o in options],
        "status": f"pruned: {reason}",
        "method": PRUNED_METHOD,
        "cost": None,
        "solve_ms": 0.0,
        "iterations": 0,
    }


def _front_to_back(ahead_of: list[int]) -> list[int]:
    """The stream's HVs from its head to its tail (from the predecessor map)."""
    heads = [i for i, a in enumerate(ahead_of) if a < 0]
    if len(heads) != 1:
        return []
    order = [heads[0]]
    while True:
        follower = [i for i, a in enumerate(ahead_of) if a == order[-1]]
        if not follower:
            return order
        order.append(follower[0])


def _roll_stream(
    humans: tuple[HumanVehicle, ...],
    seen: tuple[HumanObservation, ...],
    policies: list[HumanPolicy],
    before: np.ndarray,
    ahead_of: list[int],
    n_steps: int,
    dt_s: float,
    substeps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll every HV forward blind to the AV under its policies, each keeping its distance
    to the HV ahead on its lane (the simulator's
    :func:`~sumo_branch.models.humans.policy_acceleration`).

    Args:
        humans: the scenario's HVs.
        seen: their observed states (``None``: gone, left at ``_ABSENT_XI_M``).
        policies: each HV's policy after branching in this scenario.
        before: ``(N, H)`` HV ``i`` follows ``pi_before`` at step ``k``.
        ahead_of: per HV, the HV directly ahead on its lane (``-1``: none).
        n_steps: prediction steps ``N``.
        dt_s: prediction step [s].
        substeps: SUMO steps per prediction step.

    Returns:
        Positions at every SUMO step ``(N * substeps + 1, H)`` (exact for the constant
        input of each step) and speeds ``(N + 1, H)``.
    """
    h_n = len(humans)
    present = [observed.state is not None for observed in seen]
    xi0 = [_ABSENT_XI_M if o.state is None else o.state.xi_m for o in seen]
    v0 = [0.0 if o.state is None else o.state.v_mps for o in seen]
    rolled = blind_rollout(
        xi0,
        v0,
        present,
        [h.settings.driver.params() for h in humans],
        [h.policy_before for h in humans],
        policies,
        before[:n_steps],
        ahead_of,
        dt_s,
    )
    # the positions within each step by one array expression
    xi_k = rolled.xi_m[:-1, None, :]  # (N, 1, H)
    v_k = rolled.v_mps[:-1, None, :]
    u_k = rolled.u_mps2[:, None, :]
    tau = (dt_s * np.arange(1, substeps + 1) / substeps)[None, :, None]  # (1, S, 1)
    inside = np.where(
        np.array(present)[None, None, :], xi_k + v_k * tau + 0.5 * u_k * tau * tau, _ABSENT_XI_M
    )
    xs = np.empty((n_steps * substeps + 1, h_n))
    xs[0] = rolled.xi_m[0]
    xs[1:] = inside.reshape(n_steps * substeps, h_n)
    return xs, rolled.v_mps


#: The first QP of a tree with active safety rows took up to 3.6 times as long as the
#: free-road warm-up's (``traffic_flows``, 8 scenarios x 4 HVs: 135 ms against 37 ms):
#: a tree size is planned for at this many warm-up QPs until one is measured.
QP_WARMUP_FACTOR = 4.0
#: Per cycle the slowest step planned for (per tree size: an SQP step, an Ipopt step;
#: the plan's making after the search) decays by this factor, so that one slow outlier
#: (the host's) does not rule a size out for the whole episode (half-life 34 cycles,
#: 3.4 s at 0.1 s). Per cycle, not per solve: decaying per solve, a run of easy solves
#: (1-2 ms steps) let the planned step fall below a hard solve's next one (6-7 ms at 4
#: scenarios x 4 HVs) within a few cycles, and that solve ended past the deadline.
STEP_DECAY = 0.98


def _reach_m(v_mps: float, accel_mps2: float, horizon_s: float) -> float:
    """The farthest a vehicle gets within ``horizon_s`` from speed ``v_mps`` at constant
    acceleration ``accel_mps2`` [m] (an upper bound: no speed limit)."""
    return v_mps * horizon_s + 0.5 * accel_mps2 * horizon_s * horizon_s


def is_stopped(result: NlpResult) -> bool:
    """The deadline stopped the solve (it did not fail on its own)."""
    return result.status == STOPPED_STATUS
