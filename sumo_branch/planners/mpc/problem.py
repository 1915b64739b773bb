"""The tree NLP: one CasADi problem per order combination, built once and reused.

Decision variables, stage by stage (``N`` prediction steps of ``dt``; stage ``k`` holds the
inputs of step ``k`` and the states they lead to, the order HPIPM's Riccati recursion and
every OCP solver expects: ``[W_0, X_1, W_1, X_2, ..., W_{N-1}, X_N]``):

- ``W[k, j]``: the AV's free input [m/s^2] of branch ``j``, bounds ``[-brake_max,
  accel_max]``. The input actually applied in branch ``j`` is ``u[k, j] = tied[k, j]
  W[k, anchor] + (1 - tied[k, j]) W[k, j]``, so the observation (non-anticipativity)
  constraints are a substitution with the tree's masks as parameters, not equality rows
  that degenerate when switched off; a tied free input is pulled to the anchor's by a
  ``1e-6`` weight so it stays determined;
- ``X[k]``, per branch: the AV's position and speed (``0 <= v <= v_max``), with an HV the
  HV's predicted position and speed, and the input applied in the step before (for the
  jerk term, so the objective's Hessian is stage-wise block-diagonal). The dynamics are
  multiple-shooting rows ``X[k+1] - F(X[k], W[k]) = 0`` with
  :func:`~sumo_branch.models.vehicle.step`; the HV's input is ``policy_acceleration(...)``
  — ``pi_before`` where ``hv_before[k, j]``, else ``pi^j`` — the function the simulator
  drives the HV with. ``follow`` reacts to the AV (``av_leads``: ``xi_a >= xi_h``, the
  simulator's rule too) only in the *ahead* order and only for the interaction-aware
  model; the courtesy braking bound is inside the policy;
- at the intersection also ``hold`` (4 states): the anchor branch's AV and HV states at
  the branching step, a sample-and-hold ``hold[k+1] = hold[k] + e[k+1] s[k+1]`` with the
  one-hot ``branch_onehot`` parameter ``e``; ``P_cross`` is evaluated on ``hold[N]``.

Orders (structural, one NLP each): per branch ``ahead`` (AV first) or ``behind``; the
safety constraints ``g + margin <= 0`` (``margin`` = 1 cm, above the solvers'
tolerances, plus the step's tube, ``tube_ahead_m`` or ``tube_behind_m`` by the order,
against a world that departs from the belief, :mod:`sumo_branch.models.disturbance`),
imposed at every SUMO step inside each
prediction step (exact positions of the constant-input step, so the executed trajectory
is checked where the simulator samples it; with ``dt = 2 step`` that is the midpoint and
the end of each step), relaxed by ``relax[j]`` (inactive branch or no HV) through
``- relax * 1e4``. The rows are the conflict kind's declarative rule
(:mod:`sumo_branch.kinds.safety`), rendered on the symbols:

- merge behind: ``xi_A <= fmax(0, xi_H - L_H - d_safe)``;
- merge ahead:  ``xi_H <= fmax(0, xi_A - L_A - d_safe)``;
- intersection ahead:  ``fmin(xi_H, Z_A + L_A - xi_A) <= 0`` (HV not in the zone yet, or
  the AV has cleared it); behind: ``fmin(xi_A, Z_H + L_H - xi_H) <= 0``;
- traffic light, red branch: ``xi_A <= -stop_offset`` (stop before the line); green: none;
- terminal (red light, intersection behind): the AV can still stop before the line with
  its comfortable braking after the horizon (see :func:`terminal_constraint`).

Objective ``sum_j P_j sum_k stage_cost(v[k, j], u[k, j], u[k-1, j])`` (paper eq.
``optimization_objective``; ``u[-1]`` is the input applied last period) with
``P_j = from_model P_model_j + (1 - from_model) p_fixed_j``; at the intersection
``P_model = [P_cross, 1 - P_cross]``, ``P_cross`` of the AV's and HV's predicted states at
the branching step.

Built once per ``(spec, orders)`` and process (:func:`tree_problem`) and shared by the
planners; the parameters (changed every cycle without rebuilding) are the blocks of
:class:`~.parameters.CycleParameters`, in the order of its ``layout``. Two solvers per problem,
made on first use (:mod:`.solver`): SQP with a Gauss-Newton Hessian and HPIPM (the stage
order above is its OCP structure), and Ipopt.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from ...kinds import ConflictKind, PairGeometry, YieldRule, conflict_kind
from ...kinds.light import LIGHT_BRANCHES
from ...kinds.safety import AHEAD, BEHIND, NO_ORDER
from ...models.cost import CostWeights, stage_cost
from ...models.decision import DecisionParams, p_cross_at
from ...models.humans import (
    DriverParams,
    HumanPolicy,
    PolicyKind,
    av_leads,
    policy_acceleration,
)
from ...models.vehicle import step
from ...scenario import Scenario
from .numeric import NumericFunction
from .parameters import CycleParameters
from .solver import (
    IPOPT,
    SQP,
    SQP_QUICK,
    NlpResult,
    SolverSettings,
    make_ipopt,
    make_sqp,
    solve,
)

#: Added to a relaxed constraint's bound [m].
RELAX_M = 1.0e4
#: Safety constraints hold with this margin, above the solvers' constraint tolerance, so
#: a plan on a boundary never reads as a (zero-depth) overlap in the metrics [m].
SAFETY_MARGIN_M = 0.01
#: Weight pulling a tied free input onto the shared one [1/(m/s^2)^2].
TIE_REGULARISATION = 1.0e-6

__all__ = ["AHEAD", "BEHIND", "LIGHT_BRANCHES", "NO_ORDER", "ProblemSpec", "TreeProblem"]

Orders = tuple[str, ...]


@dataclass(frozen=True)
class ProblemSpec:
    """What is fixed for a planner's episode: structure and constants of the NLP.

    Attributes:
        kind: the conflict kind's name (:mod:`sumo_branch.kinds`; ask
            :attr:`conflict_kind`).
        branches: branch names (HV policies, or ``green`` / ``red``).
        policy_kinds: each branch's HV policy kind (``None`` for the light).
        n_steps: prediction steps ``N`` = ``horizon / dt``.
        dt_s: prediction step [s].
        accel_max_mps2: AV input upper bound [m/s^2].
        brake_max_mps2: AV braking bound (> 0) [m/s^2].
        v_max_mps: AV speed bound [m/s].
        ego_length_m: AV length ``L_A`` [m].
        weights: stage-cost weights.
        interaction: the HV's ``follow`` policy reacts to the AV in the prediction.
        driver: HV gains and limits (``None`` without HV).
        human_length_m: HV length ``L_H`` [m].
        d_safe_m: merge bumper gap [m].
        ego_zone_m: conflict-zone length along the AV's route ``Z_A`` [m].
        human_zone_m: along the HV's route ``Z_H`` [m].
        decision: the crossing-probability model (intersection only).
        stop_offset_m: red light: the AV's front stays this far before the line [m].
        comfort_brake_mps2: braking of the terminal stopping constraint (> 0) [m/s^2].
        substeps: the safety constraints are imposed at this many equally spaced instants
            per prediction step (the SUMO steps inside it), not only at its end.
    """

    kind: str
    branches: tuple[str, ...]
    policy_kinds: tuple[PolicyKind | None, ...]
    n_steps: int
    dt_s: float
    accel_max_mps2: float
    brake_max_mps2: float
    v_max_mps: float
    ego_length_m: float
    weights: CostWeights
    interaction: bool
    driver: DriverParams | None = None
    human_length_m: float = 0.0
    d_safe_m: float = 0.0
    ego_zone_m: float = 0.0
    human_zone_m: float = 0.0
    decision: DecisionParams | None = None
    stop_offset_m: float = 0.5
    comfort_brake_mps2: float = 4.0
    substeps: int = 1

    @classmethod
    def from_scenario(cls, scenario: Scenario, interaction: bool) -> ProblemSpec:
        """The spec of a scenario's tree problem."""
        settings = scenario.settings
        planner = settings.planner
        ego = settings.ego
        n_steps = round(planner.horizon_s / planner.dt_s)
        if n_steps < 2:
            raise ValueError(
                f"planner.horizon_s = {planner.horizon_s:g} s gives {n_steps} steps of "
                f"{planner.dt_s:g} s; at least 2 are needed"
            )
        common: dict[str, Any] = {
            "kind": scenario.kind,
            "n_steps": n_steps,
            "dt_s": planner.dt_s,
            "accel_max_mps2": ego.accel_max_mps2,
            "brake_max_mps2": ego.brake_max_mps2,
            "v_max_mps": ego.v_max_mps,
            "ego_length_m": ego.length_m,
            "weights": planner.weights.weights(),
            "interaction": interaction,
            "ego_zone_m": scenario.ego_conflict.zone_length_m,
            "comfort_brake_mps2": ego.comfort_brake_mps2,
            "substeps": max(1, round(planner.dt_s / settings.step_s)),
        }
        kind = scenario.conflict_kind
        if not kind.needs_human:
            branches = kind.branch_names(scenario)
            return cls(branches=branches, policy_kinds=(None,) * len(branches), **common)
        human = settings.human
        if human is None or scenario.human_conflict is None:
            raise ValueError(f"scenario {scenario.name}: a '{scenario.kind}' tree needs an HV")
        policies = scenario.human_policies
        return cls(
            branches=tuple(p.name for p in policies),
            policy_kinds=tuple(p.kind for p in policies),
            driver=human.driver.params(),
            human_length_m=human.length_m,
            d_safe_m=planner.d_safe_m,
            human_zone_m=scenario.human_conflict.zone_length_m,
            decision=kind.decision_model(settings.decision),
            **common,
        )

    @property
    def conflict_kind(self) -> ConflictKind:
        """The conflict kind object."""
        return conflict_kind(self.kind)

    @property
    def has_human(self) -> bool:
        """The tree predicts an HV."""
        return self.conflict_kind.needs_human

    @property
    def geometry(self) -> PairGeometry:
        """The constants the safety rules are stated in."""
        return PairGeometry.of(self)

    def rule(self, order: str, branch: str) -> YieldRule | None:
        """The safety rule of one branch under one order (``None``: unconstrained)."""
        return self.conflict_kind.rule(self.geometry, order, branch)

    @property
    def n_branches(self) -> int:
        """``J``."""
        return len(self.branches)

    def order_combinations(self) -> list[Orders]:
        """Every order combination (``2^J``; one, ``none``, for the light)."""
        return list(itertools.product(self.conflict_kind.orders, repeat=self.n_branches))

    def single(self, branch: int) -> ProblemSpec:
        """The spec of a one-branch tree: branch ``branch`` alone (no decision model).

        Once the realised branch is known the other branches carry no cost and no
        constraints, so the tree problem reduces to this one (:mod:`.planner`).
        """
        return replace(
            self,
            branches=(self.branches[branch],),
            policy_kinds=(self.policy_kinds[branch],),
            decision=None,
        )


class _Blocks:
    """Named blocks of one flat CasADi symbol vector (column-major, like ``ca.vec``)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.shapes: dict[str, tuple[int, int]] = {}
        self.offsets: dict[str, int] = {}
        self.symbols: list[ca.SX] = []
        self.size = 0

    def add(self, name: str, rows: int, cols: int = 1) -> ca.SX:
        symbol = ca.SX.sym(f"{self.prefix}{name}", rows, cols)
        self.shapes[name] = (rows, cols)
        self.offsets[name] = self.size
        self.symbols.append(symbol)
        self.size += rows * cols
        return symbol

    def vector(self) -> ca.SX:
        return ca.vertcat(*[ca.vec(s) for s in self.symbols])

    def pack(self, values: Mapping[str, Any], default: float = 0.0) -> np.ndarray:
        flat = np.full(self.size, default, dtype=float)
        for name, value in values.items():
            rows, cols = self.shapes[name]
            start = self.offsets[name]
            array = np.asarray(value, dtype=float)
            if array.size == rows * cols and (array.ndim == 1 or cols == 1):
                flat[start : start + rows * cols] = array.reshape(-1)
                continue
            if array.size == 1:
                flat[start : start + rows * cols] = float(array.reshape(-1)[0])
                continue
            array = np.broadcast_to(array, (rows, cols))
            flat[start : start + rows * cols] = array.reshape(-1, order="F")
        return flat

    def unpack(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        out = {}
        for name, (rows, cols) in self.shapes.items():
            start = self.offsets[name]
            out[name] = np.asarray(flat[start : start + rows * cols]).reshape(
                (rows, cols), order="F"
            )
        return out


@dataclass(frozen=True)
class Prediction:
    """The numbers of one solved (or rolled-out) tree, all ``(steps, J)`` arrays.

    Attributes:
        u: AV inputs ``(N, J)`` [m/s^2].
        xi_a, v_a: AV states ``(N + 1, J)`` [m], [m/s].
        xi_h, v_h: HV states ``(N + 1, J)`` (zeros without HV).
        u_h: HV inputs ``(N, J)``.
        probability: ``(J,)`` the branches' cost weights.
        branch_cost: ``(J,)`` each branch's unweighted cost.
        p_model: ``(J,)`` the decision model's probabilities (intersection; else ``p_fixed``).
    """

    u: np.ndarray
    xi_a: np.ndarray
    v_a: np.ndarray
    xi_h: np.ndarray
    v_h: np.ndarray
    u_h: np.ndarray
    probability: np.ndarray
    branch_cost: np.ndarray
    p_model: np.ndarray

    @property
    def expected_cost(self) -> float:
        """``sum_j P_j J_j`` (the objective without the tie regularisation)."""
        return float(self.probability @ self.branch_cost)


@dataclass
class _State:
    """The symbolic state of every branch at one step (lists over branches)."""

    xa: list[Any]
    va: list[Any]
    xh: list[Any]
    vh: list[Any]
    up: list[Any]
    hold: list[Any] = field(default_factory=list)

    def vector(self, hv_variables: list[bool]) -> ca.SX:
        """The stage's decision variables (an HV's states only where they are variables)."""
        parts: list[Any] = []
        for j in range(len(self.xa)):
            parts += [self.xa[j], self.va[j]]
            if hv_variables[j]:
                parts += [self.xh[j], self.vh[j]]
            parts.append(self.up[j])
        return ca.vertcat(*parts, *self.hold)


class TreeProblem:
    """The NLP of one order combination (see the module docstring)."""

    def __init__(
        self, spec: ProblemSpec, orders: Orders, settings: SolverSettings | None = None
    ) -> None:
        if len(orders) != spec.n_branches:
            raise ValueError(f"{spec.n_branches} branches but orders {orders}")
        self.spec = spec
        self.orders = tuple(orders)
        self.settings = settings or SolverSettings()
        self._size_stages()
        p, pvec = self._declare_parameters()
        self._policy_before, self._policy_after = self._policies(p)
        stages = self._build_stages(p)
        weight, p_model = self._weights(p, stages.final)
        objective = ca.dot(weight, stages.branch_cost) + stages.tie_reg
        self._assemble(stages, pvec, objective)
        self._hessian = self._gauss_newton_hessian(stages, pvec, weight)
        report = [*stages.traj.report(), weight, stages.branch_cost, p_model]
        # one output (split in NumPy): a single conversion per call
        self._report_shapes = [(r.shape[0], r.shape[1]) for r in report]
        x = self.nlp["x"]
        self._report = NumericFunction(
            ca.Function("report", [x, pvec], [ca.vertcat(*[ca.vec(r) for r in report])])
        )
        self._constraints = NumericFunction(ca.Function("constraints", [x, pvec], [self.nlp["g"]]))
        self._objective = NumericFunction(ca.Function("objective", [x, pvec], [self.nlp["f"]]))
        self._rollout = NumericFunction(self._build_rollout(p, pvec))
        index = np.arange(self.n_x).reshape(spec.n_steps, self.stage_size)
        self._w_index = index[:, : spec.n_branches]
        self._solvers: dict[str, NumericFunction] = {}

    # -- the construction, step by step ---------------------------------------------
    def _size_stages(self) -> None:
        """Which HV states are variables, and the sizes of the stages."""
        spec = self.spec
        n, n_br = spec.n_steps, spec.n_branches
        self.human = spec.has_human
        self.decides = spec.decision is not None
        # An HV that does not react to the AV (track / stop policies, the behind order,
        # the non-interactive model) has a trajectory fixed by the parameters: it is an
        # expression, not a variable, which keeps the stages small for the QP solver.
        self.hv_variables = [self.human and self.reacts(j) for j in range(n_br)]
        self._branch_sizes = [5 if var else 3 for var in self.hv_variables]
        self._branch_offsets = np.concatenate([[0], np.cumsum(self._branch_sizes)[:-1]])
        self.n_state = sum(self._branch_sizes) + (4 if self.decides else 0)
        self.stage_size = n_br + self.n_state
        self.n_x = n * self.stage_size

    def _declare_parameters(self) -> tuple[dict[str, ca.SX], ca.SX]:
        """The parameter blocks (:meth:`CycleParameters.layout`) and their vector."""
        self.params = _Blocks("p_")
        p = {
            name: self.params.add(name, rows, cols)
            for name, rows, cols in CycleParameters.layout(self.spec.n_steps, self.spec.n_branches)
        }
        return p, self.params.vector()

    def _build_stages(self, p: Mapping[str, ca.SX]) -> _Stages:
        """The NLP stage by stage: variables, dynamics rows, safety rows, stage costs."""
        n, n_br = self.spec.n_steps, self.spec.n_branches
        stages = _Stages(costs=[0] * n_br, traj=_Trajectories(n, n_br))
        state = self._initial_state(p)
        stages.traj.store(0, state)
        for k in range(n):
            w = ca.SX.sym(f"W_{k}", n_br)
            u, uh, following, stage_costs, tie = self._transition(k, state, w, p, clip=False)
            x_next = ca.SX.sym(f"X_{k + 1}", self.n_state)
            stages.variables += [w, x_next]
            gap = x_next - following.vector(self.hv_variables)
            path = self._path_constraints(k, state, u, uh, p)
            stages.rows += [*ca.vertsplit(gap), *path]
            stages.equality += [True] * self.n_state + [False] * len(path)
            stages.ng.append(len(path))
            for j in range(n_br):
                stages.costs[j] += stage_costs[j]
            stages.tie_reg += tie
            stages.traj.store_inputs(k, u, uh)
            state = self._unpack(x_next, following)
            stages.traj.store(k + 1, state)
        stages.terminal = self._terminal_constraints(state, p)
        stages.rows += stages.terminal
        stages.equality += [False] * len(stages.terminal)
        stages.ng.append(len(stages.terminal))
        stages.branch_cost = ca.vertcat(*stages.costs)
        stages.final = state
        return stages

    def _weights(self, p: Mapping[str, ca.SX], final: _State) -> tuple[Any, Any]:
        """The branches' cost weights and the decision model's probabilities.

        ``P_j = from_model P_model_j + (1 - from_model) p_fixed_j``; ``P_model`` of the
        held state at the branching step where the kind has a decision model, else
        ``p_fixed``.
        """
        p_model = self._model_probabilities(ca.vertcat(*final.hold)) if self.decides else None
        if p_model is None:
            p_model = p["p_fixed"]
        weight = p["from_model"] * p_model + (1 - p["from_model"]) * p["p_fixed"]
        return weight, p_model

    def _assemble(self, stages: _Stages, pvec: ca.SX, objective: Any) -> None:
        """The ``nlpsol`` problem, its bounds and its OCP structure."""
        n, n_br = self.spec.n_steps, self.spec.n_branches
        x = ca.vertcat(*stages.variables)
        g = ca.vertcat(*stages.rows)
        self.nlp = {"x": x, "p": pvec, "f": objective, "g": g}
        self.equality = np.array(stages.equality, dtype=bool)
        self.n_g = len(stages.rows)
        self.lbg = np.where(self.equality, 0.0, -np.inf)
        self.ubg = np.zeros(self.n_g)
        self.lbx, self.ubx = self._variable_bounds()
        self.bounds = (self.lbx, self.ubx, self.lbg, self.ubg)
        self._lower = np.concatenate([self.lbg, self.lbx])  # of (g, x), -inf: none
        self._upper = np.concatenate([self.ubg, self.ubx])
        self.structure = (
            [0] + [self.n_state] * n,
            [n_br] * n + [0],
            stages.ng,
        )

    def _gauss_newton_hessian(self, stages: _Stages, pvec: ca.SX, weight: Any) -> ca.Function:
        """The stage costs' Hessian at the current weights, plus the terminal rows' curvature.

        The dynamics and the safety rows are piecewise linear in the variables; the
        terminal rows are convex (multipliers of ``<= 0`` rows are >= 0).
        """
        x = self.nlp["x"]
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", self.n_g)
        hessian = ca.hessian(stages.tie_reg, x)[0]
        for j in range(self.spec.n_branches):
            hessian += weight[j] * ca.hessian(stages.costs[j], x)[0]
        hessian = lam_f * hessian
        terminal = stages.terminal
        for i, row in enumerate(terminal):
            hessian += ca.fmax(lam_g[self.n_g - len(terminal) + i], 0) * ca.hessian(row, x)[0]
        return ca.Function(
            "gn_hessian",
            [x, pvec, lam_f, lam_g],
            [hessian],
            ["x", "p", "lam_f", "lam_g"],
            ["hess_gamma_x_x"],
        )

    # -- pieces of the problem --------------------------------------------------------
    def _initial_state(self, p: Mapping[str, ca.SX]) -> _State:
        n_br = self.spec.n_branches
        hold = []
        if self.decides:
            e0 = p["branch_onehot"][0]
            hold = [e0 * p["x0_a"][0], e0 * p["x0_a"][1], e0 * p["x0_h"][0], e0 * p["x0_h"][1]]
        return _State(
            xa=[p["x0_a"][0]] * n_br,
            va=[p["x0_a"][1]] * n_br,
            xh=[p["x0_h"][0]] * n_br,
            vh=[p["x0_h"][1]] * n_br,
            up=[p["u_prev"]] * n_br,
            hold=hold,
        )

    def _unpack(self, x_stage: ca.SX, following: _State) -> _State:
        """The state of a stage's variables; fixed HV trajectories come from ``following``."""
        entries = ca.vertsplit(x_stage)
        out = _State([], [], [], [], [], list(entries[sum(self._branch_sizes) :]))
        for j, offset in enumerate(self._branch_offsets):
            block = entries[offset : offset + self._branch_sizes[j]]
            out.xa.append(block[0])
            out.va.append(block[1])
            if self.hv_variables[j]:
                out.xh.append(block[2])
                out.vh.append(block[3])
            else:
                out.xh.append(following.xh[j])
                out.vh.append(following.vh[j])
            out.up.append(block[-1])
        return out

    def _transition(
        self, k: int, state: _State, w: Any, p: Mapping[str, ca.SX], clip: bool
    ) -> tuple[list[Any], list[Any], _State, list[Any], Any]:
        """Step ``k``: applied inputs, HV inputs, the next state, stage costs, tie term.

        Args:
            k: the step.
            state: the state at ``k``.
            w: the free inputs ``W[k, :]``.
            p: parameters.
            clip: clip the applied inputs to the speed bounds (rollouts).
        """
        spec = self.spec
        n_br = spec.n_branches
        dt = spec.dt_s
        anchor_w = ca.dot(w, p["anchor"])
        tied = p["tied"]
        u = [tied[k, j] * anchor_w + (1 - tied[k, j]) * w[j] for j in range(n_br)]
        if clip:  # no reversing, no speeding (the tied branches share states, so inputs)
            u = [
                ca.fmin(ca.fmax(u[j], -state.va[j] / dt), (spec.v_max_mps - state.va[j]) / dt)
                for j in range(n_br)
            ]
        tie = TIE_REGULARISATION * sum(tied[k, j] * (w[j] - anchor_w) ** 2 for j in range(n_br))
        uh: list[Any] = [0.0] * n_br
        nxt = _State([], [], [], [], [])
        costs = []
        for j in range(n_br):
            costs.append(stage_cost(state.va[j], u[j], state.up[j], p["v_ref"], spec.weights, dt))
            xa, va = step(state.xa[j], state.va[j], u[j], dt)
            nxt.xa.append(xa)
            nxt.va.append(va)
            if self.human:
                uh[j] = self._human_input(j, k, state, p)
                xh, vh = step(state.xh[j], state.vh[j], uh[j], dt)
            else:
                xh = vh = 0.0
            nxt.xh.append(xh)
            nxt.vh.append(vh)
            nxt.up.append(u[j])
        if self.decides:
            e = p["branch_onehot"][k + 1]
            anchor = p["anchor"]
            s_next = [
                sum(anchor[j] * values[j] for j in range(n_br))
                for values in (nxt.xa, nxt.va, nxt.xh, nxt.vh)
            ]
            nxt.hold = [state.hold[i] + e * s_next[i] for i in range(4)]
        return u, uh, nxt, costs, tie

    def _policies(self, p: Mapping[str, ca.SX]) -> tuple[HumanPolicy, list[HumanPolicy]]:
        before = HumanPolicy("before", PolicyKind.TRACK, v_ref_mps=p["v_ref_before"])
        after = [
            HumanPolicy(name, kind, v_ref_mps=p["v_ref_h"][j], xi_stop_m=p["xi_stop_h"][j])
            for j, (name, kind) in enumerate(
                zip(self.spec.branches, self.spec.policy_kinds, strict=True)
            )
        ]
        return before, after  # type: ignore[return-value]

    def reacts(self, j: int) -> bool:
        """Branch ``j``'s HV reacts to the AV (interaction-aware ``follow``, AV ahead)."""
        spec = self.spec
        return (
            spec.interaction
            and self.orders[j] == AHEAD
            and spec.policy_kinds[j] is PolicyKind.FOLLOW
        )

    def _human_input(self, j: int, k: int, state: _State, p: Mapping[str, ca.SX]) -> Any:
        spec = self.spec
        assert spec.driver is not None
        xh, vh, xa, va = state.xh[j], state.vh[j], state.xa[j], state.va[j]
        av_ahead = av_leads(xh, xa) if self.reacts(j) else False
        u_before = policy_acceleration(self._policy_before, spec.driver, xh, vh, xa, va, spec.dt_s)
        u_after = policy_acceleration(
            self._policy_after[j], spec.driver, xh, vh, xa, va, spec.dt_s, av_ahead=av_ahead
        )
        mask = p["hv_before"][k, j]
        return mask * u_before + (1 - mask) * u_after

    def _path_constraints(
        self, k: int, state: _State, u: list[Any], uh: list[Any], p: Mapping[str, ca.SX]
    ) -> list[Any]:
        """Safety rows ``g <= 0`` of step ``k``: at every SUMO step inside it."""
        spec = self.spec
        rows: list[Any] = []
        for j, order in enumerate(self.orders):
            tube = self._tube(p, order, k)
            fixed = self._fixed_margin(j, tube)
            relax = RELAX_M * p["relax"][j] - SAFETY_MARGIN_M - tube
            for m in range(1, spec.substeps + 1):
                tau = spec.dt_s * m / spec.substeps
                xi_a = _position(state.xa[j], state.va[j], u[j], tau)
                xi_h = _position(state.xh[j], state.vh[j], uh[j], tau)
                g = order_constraint(spec, order, spec.branches[j], xi_a, xi_h, fixed)
                if g is not None:
                    rows.append(g - relax)
        return rows

    @staticmethod
    def _tube(p: Mapping[str, ca.SX], order: str, k: int) -> Any:
        """The tube of step ``k`` for a branch of ``order`` (the AV first: against an HV
        ahead of its prediction; else one behind it)."""
        return p["tube_ahead_m"][k] if order == AHEAD else p["tube_behind_m"][k]

    def _fixed_margin(self, j: int, tube: Any) -> Any:
        """Branch ``j``'s safety margin (with ``tube``) where the HV's trajectory is
        fixed, else ``None``."""
        return None if self.hv_variables[j] else SAFETY_MARGIN_M + tube

    def _terminal_constraints(self, state: _State, p: Mapping[str, ca.SX]) -> list[Any]:
        rows: list[Any] = []
        for j, order in enumerate(self.orders):
            tube = self._tube(p, order, self.spec.n_steps - 1)
            relax = RELAX_M * p["relax"][j] - SAFETY_MARGIN_M - tube
            g = terminal_constraint(
                self.spec,
                order,
                self.spec.branches[j],
                state.xa[j],
                state.va[j],
                state.xh[j],
                self._fixed_margin(j, tube),
            )
            if g is not None:
                rows.append(g - relax)
        return rows

    def _model_probabilities(self, state: ca.SX) -> ca.SX:
        """``[P_cross, 1 - P_cross]`` (in branch order) of the state at branching."""
        spec = self.spec
        assert spec.decision is not None
        xi_a, v_a, xi_h, v_h = ca.vertsplit(state)
        crossing = p_cross_at(
            xi_a, v_a, xi_h, v_h, spec.human_zone_m, spec.human_length_m, spec.decision
        )
        return ca.vertcat(*spec.conflict_kind.model_probabilities(spec.branches, crossing))

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        spec = self.spec
        n_br = spec.n_branches
        lower = np.full((spec.n_steps, self.stage_size), -np.inf)
        upper = np.full((spec.n_steps, self.stage_size), np.inf)
        lower[:, :n_br] = -spec.brake_max_mps2
        upper[:, :n_br] = spec.accel_max_mps2
        speed = n_br + self._branch_offsets + 1
        lower[:, speed] = 0.0
        upper[:, speed] = spec.v_max_mps
        return lower.ravel(), upper.ravel()

    def _build_rollout(self, p: Mapping[str, ca.SX], pvec: ca.SX) -> ca.Function:
        """Forward simulation ``(W, p) -> x``: a consistent initial guess for any input.

        The applied inputs are clipped to the speed bounds (no reversing, no speeding) and
        stored as the free inputs, so the guess satisfies the dynamics and the bounds.
        """
        spec = self.spec
        n, n_br = spec.n_steps, spec.n_branches
        w_all = ca.SX.sym("W_roll", n, n_br)
        state = self._initial_state(p)
        blocks = []
        for k in range(n):
            u, _uh, state, _costs, _tie = self._transition(k, state, w_all[k, :].T, p, clip=True)
            blocks += [ca.vertcat(*u), state.vector(self.hv_variables)]
        return ca.Function("rollout", [w_all, pvec], [ca.vertcat(*blocks)])

    # -- use --------------------------------------------------------------------------
    def pack_parameters(self, values: CycleParameters) -> np.ndarray:
        """The flat parameter vector of a cycle's values (see the module docstring)."""
        return self.params.pack(values.blocks())

    def rollout(self, w: np.ndarray, p: Any) -> np.ndarray:
        """A primal guess: the states that the free inputs ``w`` (``(N, J)``) produce."""
        return self._rollout(w, p)[0]

    def solver(self, method: str) -> NumericFunction:
        """The ``nlpsol`` of a route (see :mod:`.solver`), made on first use."""
        if method not in self._solvers:
            name = f"tree_{'_'.join(self.orders)}_{method}"
            if method in (SQP, SQP_QUICK):
                self._solvers[method] = make_sqp(
                    name,
                    self.nlp,
                    self.settings,
                    self.structure,
                    self._hessian,
                    method == SQP_QUICK,
                )
            else:
                self._solvers[method] = make_ipopt(name, self.nlp, self.settings)
        return self._solvers[method]

    def solve(
        self,
        p: ca.DM,
        x0: ca.DM,
        method: str = IPOPT,
        lam_x0: ca.DM | None = None,
        lam_g0: ca.DM | None = None,
    ) -> NlpResult:
        """Solve from a primal (and optionally dual) guess, then check feasibility."""
        result = solve(self.solver(method), method, x0, p, self.bounds, lam_x0, lam_g0)
        if result.success:
            violation = self.violation(result.x, p)
            result = result.checked(violation, self.settings.feasibility_tol)
        return result

    def violation(self, x: np.ndarray, p: Any) -> float:
        """Largest violation of the constraints and bounds at ``x`` [m or m/s]."""
        return largest_violation(self._constraints, x, p, self._lower, self._upper)

    def objective(self, x: Any, p: Any) -> float:
        """The objective at a primal point (the solvers' ``f``)."""
        return float(self._objective(x, p)[0][0])

    def predict(self, x: np.ndarray, p: Any) -> Prediction:
        """The trajectories, probabilities and costs at a primal point."""
        out = split_report(self._report(x, p)[0], self._report_shapes)
        return Prediction(
            u=out[0],
            xi_a=out[1],
            v_a=out[2],
            xi_h=out[3],
            v_h=out[4],
            u_h=out[5],
            probability=out[6].ravel(),
            branch_cost=out[7].ravel(),
            p_model=out[8].ravel(),
        )

    def free_inputs(self, x: np.ndarray) -> np.ndarray:
        """The ``W`` block of a primal point, ``(N, J)``."""
        return np.asarray(x).ravel()[self._w_index]


@dataclass
class _Stages:
    """What the stage-by-stage construction collects (see ``TreeProblem._build_stages``)."""

    costs: list[Any]
    traj: _Trajectories
    variables: list[ca.SX] = field(default_factory=list)
    rows: list[Any] = field(default_factory=list)
    equality: list[bool] = field(default_factory=list)
    ng: list[int] = field(default_factory=list)
    tie_reg: Any = 0
    terminal: list[Any] = field(default_factory=list)
    branch_cost: Any = None
    final: Any = None


class _Trajectories:
    """Collects the symbolic trajectories of every branch while the NLP is built."""

    def __init__(self, n: int, n_br: int) -> None:
        self.u = ca.SX.zeros(n, n_br)
        self.uh = ca.SX.zeros(n, n_br)
        self.xa = ca.SX.zeros(n + 1, n_br)
        self.va = ca.SX.zeros(n + 1, n_br)
        self.xh = ca.SX.zeros(n + 1, n_br)
        self.vh = ca.SX.zeros(n + 1, n_br)

    def store(self, k: int, state: _State) -> None:
        for j in range(len(state.xa)):
            self.xa[k, j] = state.xa[j]
            self.va[k, j] = state.va[j]
            self.xh[k, j] = state.xh[j]
            self.vh[k, j] = state.vh[j]

    def store_inputs(self, k: int, u: list[Any], uh: list[Any]) -> None:
        for j in range(len(u)):
            self.u[k, j] = u[j]
            self.uh[k, j] = uh[j]

    def report(self) -> list[ca.SX]:
        """``u, xi_a, v_a, xi_h, v_h, u_h`` (the order of :class:`Prediction`)."""
        return [self.u, self.xa, self.va, self.xh, self.vh, self.uh]


def order_constraint(
    spec: ProblemSpec,
    order: str,
    branch: str,
    xi_a: Any,
    xi_h: Any,
    fixed_margin: float | None = None,
) -> Any:
    """The ``<= 0`` safety expression of one branch at one instant (``None``: none).

    The kind's rule (:meth:`~sumo_branch.kinds.safety.YieldRule.row`) on floats or CasADi
    symbols (the NLP rows and the pruning rollouts use this one definition); pass the
    row's ``fixed_margin`` where the HV's position is fixed by the parameters.
    """
    rule = spec.rule(order, branch)
    return None if rule is None else rule.row(xi_a, xi_h, fixed_margin)


def terminal_constraint(
    spec: ProblemSpec,
    order: str,
    branch: str,
    xi_a: Any,
    v_a: Any,
    xi_h: Any,
    fixed_margin: float | None = None,
) -> Any:
    """Where the AV must wait before a line, it can still stop there after the horizon.

    The kind's rule on the AV's stopping point ``xi_A + v_A^2 / (2 b)`` with the
    comfortable braking ``b`` (:meth:`~sumo_branch.kinds.safety.YieldRule.terminal_row`):
    red light ``xi_A + v_A^2 / (2 b) <= -stop_offset``; intersection behind
    ``fmin(xi_A + v_A^2 / (2 b), Z_H + L_H - xi_H) <= 0``. ``None`` where there is no
    such row; ``fixed_margin`` as in :func:`order_constraint`.
    """
    rule = spec.rule(order, branch)
    if rule is None:
        return None
    return rule.terminal_row(xi_a, v_a, xi_h, spec.comfort_brake_mps2, fixed_margin)


def largest_violation(
    constraints: NumericFunction, x: np.ndarray, p: Any, lower: np.ndarray, upper: np.ndarray
) -> float:
    """Largest violation of ``g(x, p)`` and of ``x`` against their bounds [m or m/s].

    Args:
        constraints: ``(x, p) -> g``.
        x: primal point.
        p: parameters.
        lower, upper: bounds of ``(g, x)`` stacked (``-inf`` / ``inf``: none).
    """
    values = np.concatenate([constraints(x, p)[0], np.asarray(x, dtype=float).ravel()])
    if not np.all(np.isfinite(values)):
        return float("inf")
    return float(max(0.0, np.max(lower - values), np.max(values - upper)))


def split_report(flat: np.ndarray, shapes: list[tuple[int, int]]) -> list[np.ndarray]:
    """A report function's one output (flat, column-major) split into its blocks."""
    out, start = [], 0
    for rows, cols in shapes:
        out.append(flat[start : start + rows * cols].reshape((rows, cols), order="F"))
        start += rows * cols
    return out


def _position(xi: Any, v: Any, u: Any, tau_s: float) -> Any:
    """Position ``tau`` into a step of constant input (ballistic, exact) [m]."""
    return xi + v * tau_s + 0.5 * u * tau_s * tau_s


@functools.lru_cache(maxsize=128)
def tree_problem(
    spec: ProblemSpec, orders: Orders, settings: SolverSettings | None = None
) -> TreeProblem:
    """The problem of ``(spec, orders)``, built once per process and shared.

    A :class:`TreeProblem` holds no per-episode state (warm starts live in the planner),
    so every planner of the same scenario and model switches reuses it.
    """
    return TreeProblem(spec, orders, settings)
