"""The tree NLP: one CasADi/Ipopt problem per order combination, built once and reused.

Decision variables, per branch ``j`` (``N`` prediction steps of ``dt``):

- ``W[k, j]``: the AV's free input [m/s^2], bounds ``[-brake_max, accel_max]``. The input
  actually applied in branch ``j`` is ``u[k, j] = tied[k, j] W[k, anchor] + (1 - tied[k, j])
  W[k, j]``, so the observation (non-anticipativity) constraints are a substitution with
  the tree's masks as parameters, not equality rows that degenerate when switched off;
  a tied free input is pulled to the anchor's by a ``1e-6`` weight so it stays determined;
- ``XA, VA[k, j]``, ``k = 1..N``: the AV's states (multiple shooting with
  :func:`~sumo_branch.models.vehicle.step`), ``0 <= v <= v_max``;
- ``XH, VH[k, j]`` (with an HV): the HV's predicted states, constrained to the HV model
  ``step(xi_h, v_h, u_h)`` with ``u_h = policy_acceleration(...)`` — ``pi_before`` where
  ``hv_before[k, j]``, else ``pi^j`` — the function the simulator drives the HV with.
  ``follow`` reacts to the AV (``av_ahead = xi_a >= xi_h``) only in the *ahead* order and
  only for the interaction-aware model; the courtesy braking bound is inside the policy;
- ``XB`` (intersection): the AV's and HV's states at the branching step, tied to the
  trajectories by linear equalities, so ``P_cross`` depends on four variables (selected
  from the whole horizon by a parametric one-hot, the Hessian of ``P_cross J_j`` would be
  dense: 7x slower).

Orders (structural, one NLP each): per branch ``ahead`` (AV first) or ``behind``; the
safety constraints ``g + margin <= 0`` (``margin`` = 1 cm, above Ipopt's tolerance), imposed
at every SUMO step inside each prediction step (exact positions of the constant-input
step, so the executed trajectory is checked where the simulator samples it; with
``dt = 2 step`` that is the midpoint and the end of each step), relaxed by ``relax[j]``
(inactive branch or no HV) through ``- relax * 1e4``:

- merge behind: ``xi_A <= fmax(0, xi_H - L_H - d_safe)``;
- merge ahead:  ``xi_H <= fmax(0, xi_A - L_A - d_safe)``;
- intersection ahead:  ``fmin(xi_H, Z_A + L_A - xi_A) <= 0`` (HV not in the zone yet, or
  the AV has cleared it); behind: ``fmin(xi_A, Z_H + L_H - xi_H) <= 0``;
- traffic light, red branch: ``xi_A <= -stop_offset`` (stop before the line); green: none;
- terminal (red light, intersection behind): the AV can still stop before the line with
  its comfortable braking after the horizon (see :meth:`TreeProblem._terminal_constraint`).

Objective ``sum_j P_j sum_k stage_cost(v[k, j], u[k, j], u[k-1, j])`` (paper eq.
``optimization_objective``; ``u[-1]`` is the input applied last period) with
``P_j = from_model P_model_j + (1 - from_model) p_fixed_j``; at the intersection
``P_model = [P_cross, 1 - P_cross]``, ``P_cross`` of the AV's and HV's predicted states at
the branching step (selected by the ``branch_onehot`` parameter from the anchor branch,
which all children equal there).

Built once per ``(spec, orders)`` and process (:func:`tree_problem`) and shared by the
planners; parameters (changed every cycle without rebuilding): ``x0_a``, ``x0_h``, ``u_prev``,
``v_ref``, ``hv_before``, ``tied``, ``anchor``, ``relax``, ``p_fixed``, ``from_model``,
``branch_onehot``, ``v_ref_h``, ``xi_stop_h``, ``v_ref_before``.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ...models.cost import CostWeights, stage_cost
from ...models.decision import DecisionParams, p_cross
from ...models.humans import DriverParams, HumanPolicy, PolicyKind, policy_acceleration
from ...models.vehicle import step
from ...scenario import CrossingDecision, Scenario
from .solver import NlpResult, SolverSettings, make_solver, solve

#: Added to a relaxed constraint's bound [m].
RELAX_M = 1.0e4
#: Safety constraints hold with this margin, above Ipopt's constraint tolerance, so a
#: plan on a boundary never reads as a (zero-depth) overlap in the metrics [m].
SAFETY_MARGIN_M = 0.01
#: Weight pulling a tied free input onto the shared one [1/(m/s^2)^2].
TIE_REGULARISATION = 1.0e-6

AHEAD = "ahead"
BEHIND = "behind"
NO_ORDER = "none"

LIGHT_BRANCHES = ("green", "red")

Orders = tuple[str, ...]


@dataclass(frozen=True)
class ProblemSpec:
    """What is fixed for a planner's episode: structure and constants of the NLP.

    Attributes:
        kind: ``driver_type`` (merge), ``crossing`` (intersection) or ``traffic_light``.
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
        if scenario.kind == "traffic_light":
            return cls(branches=LIGHT_BRANCHES, policy_kinds=(None, None), **common)
        human = settings.human
        if human is None or scenario.human_conflict is None:
            raise ValueError(f"scenario {scenario.name}: a '{scenario.kind}' tree needs an HV")
        policies = scenario.human_policies
        decision = settings.decision
        return cls(
            branches=tuple(p.name for p in policies),
            policy_kinds=tuple(p.kind for p in policies),
            driver=human.driver.params(),
            human_length_m=human.length_m,
            d_safe_m=planner.d_safe_m,
            human_zone_m=scenario.human_conflict.zone_length_m,
            decision=decision.params() if isinstance(decision, CrossingDecision) else None,
            **common,
        )

    @property
    def has_human(self) -> bool:
        """The tree predicts an HV."""
        return self.kind != "traffic_light"

    @property
    def n_branches(self) -> int:
        """``J``."""
        return len(self.branches)

    def order_combinations(self) -> list[Orders]:
        """Every order combination (``2^J``; one, ``none``, for the light)."""
        if not self.has_human:
            return [(NO_ORDER,) * self.n_branches]
        return list(itertools.product((BEHIND, AHEAD), repeat=self.n_branches))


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
            if array.ndim == 1 and array.size == rows * cols:
                array = array.reshape((rows, cols), order="F")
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


class TreeProblem:
    """The NLP of one order combination (see the module docstring)."""

    def __init__(
        self, spec: ProblemSpec, orders: Orders, settings: SolverSettings | None = None
    ) -> None:
        if len(orders) != spec.n_branches:
            raise ValueError(f"{spec.n_branches} branches but orders {orders}")
        self.spec = spec
        self.orders = tuple(orders)
        n, n_br = spec.n_steps, spec.n_branches
        self.variables = _Blocks("")
        w = self.variables.add("W", n, n_br)
        xa_var = self.variables.add("XA", n, n_br)
        va_var = self.variables.add("VA", n, n_br)
        if spec.has_human:
            xh_var = self.variables.add("XH", n, n_br)
            vh_var = self.variables.add("VH", n, n_br)
        decides = spec.kind == "crossing" and spec.decision is not None
        if decides:
            xb_var = self.variables.add("XB", 4, 1)
        self.params = _Blocks("p_")
        p = {
            name: self.params.add(name, rows, cols)
            for name, rows, cols in (
                ("x0_a", 2, 1),
                ("x0_h", 2, 1),
                ("u_prev", 1, 1),
                ("v_ref", 1, 1),
                ("hv_before", n, n_br),
                ("tied", n, n_br),
                ("anchor", n_br, 1),
                ("relax", n_br, 1),
                ("p_fixed", n_br, 1),
                ("from_model", 1, 1),
                ("branch_onehot", n + 1, 1),
                ("v_ref_h", n_br, 1),
                ("xi_stop_h", n_br, 1),
                ("v_ref_before", 1, 1),
            )
        }
        u = self._inputs(w, p)
        xa = ca.vertcat(ca.repmat(p["x0_a"][0], 1, n_br), xa_var)
        va = ca.vertcat(ca.repmat(p["x0_a"][1], 1, n_br), va_var)
        defects = []
        for j in range(n_br):
            for k in range(n):
                s_next, v_next = step(xa[k, j], va[k, j], u[k, j], spec.dt_s)
                defects += [xa[k + 1, j] - s_next, va[k + 1, j] - v_next]
        if spec.has_human:
            xh = ca.vertcat(ca.repmat(p["x0_h"][0], 1, n_br), xh_var)
            vh = ca.vertcat(ca.repmat(p["x0_h"][1], 1, n_br), vh_var)
            uh = self._human_inputs(xh, vh, xa, va, p)
            for j in range(n_br):
                for k in range(n):
                    s_next, v_next = step(xh[k, j], vh[k, j], uh[k, j], spec.dt_s)
                    defects += [xh[k + 1, j] - s_next, vh[k + 1, j] - v_next]
        else:
            xh = vh = ca.SX.zeros(n + 1, n_br)
            uh = ca.SX.zeros(n, n_br)
        safety = self._safety(xa, va, u, xh, vh, uh, p)
        branch_cost = self._branch_costs(u, va, p)
        if decides:
            # The states at the branching step, lifted into 4 variables by linear
            # equalities, so that P_cross * J_j couples only them with the branches'
            # variables (selected from the whole horizon, the Hessian would be dense).
            defects += list(ca.vertsplit(xb_var - self._branching_state(xa, va, xh, vh, p)))
            p_model = self._model_probabilities(xb_var)
        else:
            p_model = p["p_fixed"]
        weight = p["from_model"] * p_model + (1 - p["from_model"]) * p["p_fixed"]
        anchor_w = ca.mtimes(w, p["anchor"])
        tie_reg = TIE_REGULARISATION * ca.sum1(
            ca.sum2(p["tied"] * (w - ca.repmat(anchor_w, 1, n_br)) ** 2)
        )
        objective = ca.dot(weight, branch_cost) + tie_reg

        x = self.variables.vector()
        pvec = self.params.vector()
        g = ca.vertcat(*defects, *safety)
        self.n_defects = len(defects)  # equalities: dynamics (and the branching state)
        self.n_safety = len(safety)
        self.lbg = np.concatenate([np.zeros(self.n_defects), np.full(self.n_safety, -np.inf)])
        self.ubg = np.zeros(self.n_defects + self.n_safety)
        self.lbx = self.variables.pack({"W": -spec.brake_max_mps2, "VA": 0.0}, default=-np.inf)
        self.ubx = self.variables.pack(
            {"W": spec.accel_max_mps2, "VA": spec.v_max_mps}, default=np.inf
        )
        self.settings = settings or SolverSettings()
        self.solver = make_solver(
            f"tree_{'_'.join(self.orders)}",
            {"x": x, "p": pvec, "f": objective, "g": g},
            self.settings,
        )
        self._report = ca.Function(
            "report",
            [x, pvec],
            [u, xa, va, xh, vh, uh, weight, branch_cost, p_model],
        )
        self._constraints = ca.Function("constraints", [x, pvec], [g])
        self._rollout = self._build_rollout(p, pvec)

    # -- pieces of the problem --------------------------------------------------------
    @staticmethod
    def _inputs(w: ca.SX, p: Mapping[str, ca.SX]) -> ca.SX:
        n_br = w.shape[1]
        anchor_w = ca.repmat(ca.mtimes(w, p["anchor"]), 1, n_br)
        return p["tied"] * anchor_w + (1 - p["tied"]) * w

    def _policies(self, p: Mapping[str, ca.SX]) -> tuple[HumanPolicy, list[HumanPolicy]]:
        before = HumanPolicy("before", PolicyKind.TRACK, v_ref_mps=p["v_ref_before"])
        after = [
            HumanPolicy(name, kind, v_ref_mps=p["v_ref_h"][j], xi_stop_m=p["xi_stop_h"][j])
            for j, (name, kind) in enumerate(
                zip(self.spec.branches, self.spec.policy_kinds, strict=True)
            )
        ]
        return before, after  # type: ignore[return-value]

    def _human_input(
        self,
        j: int,
        k: int,
        xh: Any,
        vh: Any,
        xa: Any,
        va: Any,
        p: Mapping[str, ca.SX],
    ) -> Any:
        spec = self.spec
        before, after = self._policies(p)
        reacts = (
            spec.interaction
            and self.orders[j] == AHEAD
            and spec.policy_kinds[j] is PolicyKind.FOLLOW
        )
        av_ahead = xa >= xh if reacts else False
        assert spec.driver is not None
        u_before = policy_acceleration(before, spec.driver, xh, vh, xa, va, spec.dt_s)
        u_after = policy_acceleration(
            after[j], spec.driver, xh, vh, xa, va, spec.dt_s, av_ahead=av_ahead
        )
        mask = p["hv_before"][k, j]
        return mask * u_before + (1 - mask) * u_after

    def _human_inputs(
        self, xh: ca.SX, vh: ca.SX, xa: ca.SX, va: ca.SX, p: Mapping[str, ca.SX]
    ) -> ca.SX:
        n, n_br = self.spec.n_steps, self.spec.n_branches
        uh = ca.SX.zeros(n, n_br)
        for j in range(n_br):
            for k in range(n):
                uh[k, j] = self._human_input(j, k, xh[k, j], vh[k, j], xa[k, j], va[k, j], p)
        return uh

    def _safety(
        self,
        xa: ca.SX,
        va: ca.SX,
        u: ca.SX,
        xh: ca.SX,
        vh: ca.SX,
        uh: ca.SX,
        p: Mapping[str, ca.SX],
    ) -> list[ca.SX]:
        """Safety rows ``g <= 0``: every SUMO step of every prediction step, and terminal."""
        spec = self.spec
        rows: list[ca.SX] = []
        for j, order in enumerate(self.orders):
            relax = RELAX_M * p["relax"][j] - SAFETY_MARGIN_M
            for k in range(spec.n_steps):
                for m in range(1, spec.substeps + 1):
                    tau = spec.dt_s * m / spec.substeps
                    xi_a = _position(xa[k, j], va[k, j], u[k, j], tau)
                    xi_h = _position(xh[k, j], vh[k, j], uh[k, j], tau)
                    g = self._order_constraint(order, spec.branches[j], xi_a, xi_h)
                    if g is not None:
                        rows.append(g - relax)
            n = spec.n_steps
            g = self._terminal_constraint(order, spec.branches[j], xa[n, j], va[n, j], xh[n, j])
            if g is not None:
                rows.append(g - relax)
        return rows

    def _order_constraint(self, order: str, branch: str, xi_a: ca.SX, xi_h: ca.SX) -> Any:
        """The ``<= 0`` safety expression of one branch and step (``None``: none)."""
        spec = self.spec
        if spec.kind == "traffic_light":
            return xi_a + spec.stop_offset_m if branch == "red" else None
        if spec.kind == "driver_type":
            if order == AHEAD:
                return xi_h - ca.fmax(0, xi_a - spec.ego_length_m - spec.d_safe_m)
            return xi_a - ca.fmax(0, xi_h - spec.human_length_m - spec.d_safe_m)
        if order == AHEAD:
            return ca.fmin(xi_h, spec.ego_zone_m + spec.ego_length_m - xi_a)
        return ca.fmin(xi_a, spec.human_zone_m + spec.human_length_m - xi_h)

    def _terminal_constraint(
        self, order: str, branch: str, xi_a: ca.SX, v_a: ca.SX, xi_h: ca.SX
    ) -> Any:
        """Where the AV must wait before a line, it can still stop there after the horizon.

        Red light: ``xi_A + v_A^2 / (2 b) <= -stop_offset``; intersection behind:
        ``fmin(xi_A + v_A^2 / (2 b), Z_H + L_H - xi_H) <= 0`` (the HV has cleared, or the
        AV can stop before the zone) with the comfortable braking ``b``. Without it the
        cheapest plan reaches the line at speed at the end of the horizon and the next
        cycle is infeasible.
        """
        spec = self.spec
        stopping_m = v_a * v_a / (2.0 * spec.comfort_brake_mps2)
        if spec.kind == "traffic_light" and branch == "red":
            return xi_a + stopping_m + spec.stop_offset_m
        if spec.kind == "crossing" and order == BEHIND:
            return ca.fmin(xi_a + stopping_m, spec.human_zone_m + spec.human_length_m - xi_h)
        return None

    def _branch_costs(self, u: ca.SX, va: ca.SX, p: Mapping[str, ca.SX]) -> ca.SX:
        spec = self.spec
        costs = []
        for j in range(spec.n_branches):
            total = 0
            for k in range(spec.n_steps):
                u_prev = p["u_prev"] if k == 0 else u[k - 1, j]
                total += stage_cost(va[k, j], u[k, j], u_prev, p["v_ref"], spec.weights, spec.dt_s)
            costs.append(total)
        return ca.vertcat(*costs)

    @staticmethod
    def _branching_state(
        xa: ca.SX, va: ca.SX, xh: ca.SX, vh: ca.SX, p: Mapping[str, ca.SX]
    ) -> ca.SX:
        """``[xi_a, v_a, xi_h, v_h]`` at the branching step, from the anchor branch."""
        pick = p["branch_onehot"]

        def at_branching(states: ca.SX) -> ca.SX:
            return ca.dot(pick, ca.mtimes(states, p["anchor"]))

        return ca.vertcat(at_branching(xa), at_branching(va), at_branching(xh), at_branching(vh))

    def _model_probabilities(self, state: ca.SX) -> ca.SX:
        """``[P_cross, 1 - P_cross]`` (in branch order) of the state at branching."""
        spec = self.spec
        assert spec.decision is not None
        params = spec.decision
        xi_a, v_a, xi_h, v_h = ca.vertsplit(state)
        # The arguments of p_cross as in HumanAgent.crossing_probability.
        crossing = p_cross(
            -xi_a, v_a, -xi_h, spec.human_zone_m + spec.human_length_m - xi_h, v_h, params
        )
        index = {name: j for j, name in enumerate(spec.branches)}
        out = ca.SX.zeros(spec.n_branches, 1)
        out[index["cross"]] = crossing
        out[index["stop"]] = 1 - crossing
        return out

    def _build_rollout(self, p: Mapping[str, ca.SX], pvec: ca.SX) -> ca.Function:
        """Forward simulation ``(W, p) -> x``: a consistent initial guess for any input."""
        spec = self.spec
        n, n_br = spec.n_steps, spec.n_branches
        w = ca.SX.sym("W_roll", n, n_br)
        u = self._inputs(w, p)
        xa = ca.SX.zeros(n + 1, n_br)
        va = ca.SX.zeros(n + 1, n_br)
        xh = ca.SX.zeros(n + 1, n_br)
        vh = ca.SX.zeros(n + 1, n_br)
        for j in range(n_br):
            xa[0, j], va[0, j] = p["x0_a"][0], p["x0_a"][1]
            xh[0, j], vh[0, j] = p["x0_h"][0], p["x0_h"][1]
            for k in range(n):
                # the guess respects the speed bounds: no reversing, no speeding
                u_kj = ca.fmin(
                    ca.fmax(u[k, j], -va[k, j] / spec.dt_s),
                    (spec.v_max_mps - va[k, j]) / spec.dt_s,
                )
                xa[k + 1, j], va[k + 1, j] = step(xa[k, j], va[k, j], u_kj, spec.dt_s)
                if spec.has_human:
                    uh = self._human_input(j, k, xh[k, j], vh[k, j], xa[k, j], va[k, j], p)
                    xh[k + 1, j], vh[k + 1, j] = step(xh[k, j], vh[k, j], uh, spec.dt_s)
        blocks = [w, xa[1:, :], va[1:, :]]
        if spec.has_human:
            blocks += [xh[1:, :], vh[1:, :]]
        if "XB" in self.variables.shapes:
            blocks.append(self._branching_state(xa, va, xh, vh, p))
        x = ca.vertcat(*[ca.vec(b) for b in blocks])
        return ca.Function("rollout", [w, pvec], [x])

    # -- use --------------------------------------------------------------------------
    def pack_parameters(self, values: Mapping[str, Any]) -> np.ndarray:
        """The flat parameter vector from named blocks (see the module docstring)."""
        return self.params.pack(values)

    def rollout(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """A primal guess: the states that the free inputs ``w`` (``(N, J)``) produce."""
        return np.asarray(self._rollout(w, p)).ravel()

    def solve(
        self,
        p: np.ndarray,
        x0: np.ndarray,
        lam_x0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
    ) -> NlpResult:
        """Solve from a primal (and optionally dual) guess."""
        result = solve(self.solver, x0, p, self.lbx, self.ubx, self.lbg, self.ubg, lam_x0, lam_g0)
        if result.success:
            violation = self.violation(result.x, p)
            result = result.checked(violation, self.settings.feasibility_tol)
        return result

    def violation(self, x: np.ndarray, p: np.ndarray) -> float:
        """Largest violation of the constraints and bounds at ``x`` [m or m/s]."""
        g = np.asarray(self._constraints(x, p)).ravel()
        over = np.concatenate([self.lbg - g, g - self.ubg, self.lbx - x, x - self.ubx])
        over = over[np.isfinite(over)]
        return float(max(0.0, over.max())) if over.size else 0.0

    def predict(self, x: np.ndarray, p: np.ndarray) -> Prediction:
        """The trajectories, probabilities and costs at a primal point."""
        out = [np.asarray(v) for v in self._report(x, p)]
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
        return self.variables.unpack(x)["W"]


def _position(xi: Any, v: Any, u: Any, tau_s: float) -> Any:
    """Position ``tau`` into a step of constant input (ballistic, exact) [m]."""
    return xi + v * tau_s + 0.5 * u * tau_s * tau_s


@functools.lru_cache(maxsize=64)
def tree_problem(
    spec: ProblemSpec, orders: Orders, settings: SolverSettings | None = None
) -> TreeProblem:
    """The problem of ``(spec, orders)``, built once per process and shared.

    A :class:`TreeProblem` holds no per-episode state (warm starts live in the planner),
    so every planner of the same scenario and model switches reuses it.
    """
    return TreeProblem(spec, orders, settings)
