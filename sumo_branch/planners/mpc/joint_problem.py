"""The tree NLP over several HVs: one CasADi problem per tree size, orders as parameters.

Columns are the joint scenarios of a :class:`~sumo_branch.joint_tree.JointTree` (``S``
of them). What the AV must respect in a scenario splits in two:

- **fixed HVs**: every HV whose motion does not depend on the AV in that scenario (one
  that drives ahead of the AV's gap, a crossing HV, an HV before its ``s_br``) follows a
  trajectory the planner rolls out *before* the solve with
  :func:`~sumo_branch.models.humans.policy_acceleration` — the function the simulator
  drives it with, each HV keeping its distance to the HV directly ahead — and passes in
  as parameters: its positions at every SUMO step of the horizon. The AV's rows against
  it are the kind's rule with the HV's position fixed (linear in the AV's position);
- **the reacting HV**: in a stream the one HV directly behind the AV's gap reacts to the
  AV (interaction-aware ``follow``, :func:`~sumo_branch.models.humans.av_leads`) and to
  the HV ahead of it (a fixed trajectory); its position and speed are variables with
  multiple-shooting rows. The HVs further back follow it and never meet the AV first,
  so they do not enter the problem.

Decision variables per stage ``k`` (the order HPIPM and every OCP solver expects):
``W[k, s]``, the AV's free input [m/s^2] in ``[-brake_max, accel_max]`` — the input
applied in scenario ``s`` is ``u[k, s] = sum_r T[k, s, r] W[k, r]`` with the tree's
one-hot tie matrix ``T`` (a parameter), the observation ties as a substitution, as in
the one-HV problem (:mod:`.problem`); ``X[k]``, per scenario: the AV's position and
speed (``0 <= v <= v_max``), the input applied in the step before (jerk), and where the
kind has a reacting HV (a stream) its position and speed.

Orders are parameters, not structure: per fixed HV and scenario both rows of the kind's
rule (:mod:`sumo_branch.kinds.safety`) are present, the chosen order's active and the
other relaxed by ``1e4`` (as the one-HV problem relaxes an inactive branch), so one NLP
serves every order combination — their number grows as ``(N_HV + 1)^S`` in a stream —
and a new one costs no construction. Rows hold at every SUMO step inside each
prediction step with a 1 cm margin; a kind's terminal rows at the horizon's end. The
AV's position enters HV ``i``'s rows in HV ``i``'s conflict frame, ``xi_A + offset_i``
(the two sides of a crossing lie at two places on the AV's route).

Objective ``sum_s P_s sum_k stage_cost`` (paper eq. ``optimization_objective``) with the
tree's probabilities as parameters. Solved with Ipopt (:mod:`.solver`, stopped at the
cycle's deadline like every solve of the package).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields
from typing import Any

import casadi as ca
import numpy as np

from ...kinds import PairGeometry, conflict_kind
from ...kinds.safety import AHEAD, BEHIND
from ...models.cost import CostWeights, stage_cost
from ...models.humans import DriverParams, HumanPolicy, PolicyKind, av_leads, policy_acceleration
from ...models.vehicle import step
from ...scenario import Scenario
from .numeric import NumericFunction
from .problem import (
    RELAX_M,
    SAFETY_MARGIN_M,
    TIE_REGULARISATION,
    _Blocks,
    _position,
    largest_violation,
    split_report,
)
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


@dataclass(frozen=True)
class JointHuman:
    """What the joint NLP fixes of one HV.

    Attributes:
        vehicle_id: its SUMO id (a name only: specs that differ in ids alone are equal,
            so that places of like geometry share one NLP).
        driver: its gains and limits.
        geometry: the AV-HV pair's safety-rule constants (its zone, the AV's zone with it).
        ego_offset_m: the AV's position in this HV's conflict frame is ``xi_A + offset``
            (``xi_A`` relative to the scenario's first conflict) [m].
        ahead: index of the HV directly ahead on its lane (``-1``: none).
    """

    vehicle_id: str = field(compare=False)
    driver: DriverParams
    geometry: PairGeometry
    ego_offset_m: float
    ahead: int


@dataclass(frozen=True)
class JointSpec:
    """Structure and constants of the joint NLP (hashable: one problem per spec).

    Attributes:
        kind: the conflict kind's name.
        humans: per HV.
        n_columns: scenarios ``S``.
        n_steps: prediction steps ``N``.
        dt_s: prediction step [s].
        accel_max_mps2, brake_max_mps2, v_max_mps: the AV's bounds.
        weights: stage-cost weights.
        comfort_brake_mps2: braking of the terminal stopping rows [m/s^2].
        substeps: safety rows per prediction step (the SUMO steps inside it).
        reacting: the kind's HVs react to the AV (``follow`` policies: a stream), so each
            scenario has a reacting slot.
    """

    kind: str
    humans: tuple[JointHuman, ...]
    n_columns: int
    n_steps: int
    dt_s: float
    accel_max_mps2: float
    brake_max_mps2: float
    v_max_mps: float
    weights: CostWeights
    comfort_brake_mps2: float
    substeps: int
    reacting: bool = False

    @property
    def n_humans(self) -> int:
        """``H``."""
        return len(self.humans)

    @classmethod
    def from_scenario(cls, scenario: Scenario, n_columns: int) -> JointSpec:
        """The spec of a scenario's joint tree with ``n_columns`` scenarios."""
        settings = scenario.settings
        planner, ego = settings.planner, settings.ego
        n_steps = round(planner.horizon_s / planner.dt_s)
        order = _stream_order(scenario)
        humans = []
        for i, human in enumerate(scenario.humans):
            geometry = PairGeometry(
                ego_length_m=ego.length_m,
                ego_zone_m=human.ego_conflict.zone_length_m,
                human_length_m=human.settings.length_m,
                human_zone_m=human.conflict.zone_length_m,
                d_safe_m=planner.d_safe_m,
            )
            humans.append(
                JointHuman(
                    vehicle_id=human.vehicle_id,
                    driver=human.settings.driver.params(),
                    geometry=geometry,
                    ego_offset_m=scenario.ego_conflict.s_conflict_m
                    - human.ego_conflict.s_conflict_m,
                    ahead=order[i],
                )
            )
        return cls(
            kind=scenario.kind,
            humans=tuple(humans),
            n_columns=n_columns,
            n_steps=n_steps,
            dt_s=planner.dt_s,
            accel_max_mps2=ego.accel_max_mps2,
            brake_max_mps2=ego.brake_max_mps2,
            v_max_mps=ego.v_max_mps,
            weights=planner.weights.weights(),
            comfort_brake_mps2=ego.comfort_brake_mps2,
            substeps=max(1, round(planner.dt_s / settings.step_s)),
            reacting=any(
                p.kind is PolicyKind.FOLLOW for human in scenario.humans for p in human.policies
            ),
        )


def _stream_order(scenario: Scenario) -> list[int]:
    """Per HV, the HV directly ahead of it on its lane at departure (``-1``: none).

    HVs on one lane keep their order (no overtaking on a single lane), so the
    predecessor map of the departure holds for the whole episode.
    """
    ahead = []
    for i, human in enumerate(scenario.humans):
        own = human.settings.depart_pos_m - human.conflict.s_conflict_m
        best, best_xi = -1, np.inf
        for j, other in enumerate(scenario.humans):
            xi = other.settings.depart_pos_m - other.conflict.s_conflict_m
            if j != i and other.lane_key == human.lane_key and own < xi < best_xi:
                best, best_xi = j, xi
        ahead.append(best)
    return ahead


@dataclass(frozen=True)
class JointPrediction:
    """The numbers of one solved joint tree.

    Attributes:
        u: AV inputs ``(N, S)`` [m/s^2].
        xi_a, v_a: AV states ``(N + 1, S)`` [m], [m/s] (the first HV's conflict frame).
        xi_r, v_r: the reacting HV's states ``(N + 1, S)`` (its own frame; unused where a
            scenario has none).
        u_r: its inputs ``(N, S)``.
        column_cost: ``(S,)`` each scenario's unweighted cost.
    """

    u: np.ndarray
    xi_a: np.ndarray
    v_a: np.ndarray
    xi_r: np.ndarray
    v_r: np.ndarray
    u_r: np.ndarray
    column_cost: np.ndarray


#: Driver parameters of the reacting slot, in the ``react_driver`` block's order.
DRIVER_FIELDS = tuple(f.name for f in fields(DriverParams))


class JointProblem:
    """The joint NLP of one :class:`JointSpec` (see the module docstring)."""

    def __init__(self, spec: JointSpec, settings: SolverSettings | None = None) -> None:
        self.spec = spec
        self.settings = settings or SolverSettings()
        self.kind = conflict_kind(spec.kind)
        n, s_n = spec.n_steps, spec.n_columns
        self.params = _Blocks("p_")
        p = {name: self.params.add(name, rows, cols) for name, rows, cols in self.layout()}
        pvec = self.params.vector()
        self.state_names = _STATE_NAMES if spec.reacting else _STATE_NAMES[:3]
        column_size = len(self.state_names)
        self.stage_size = s_n + s_n * column_size
        state = self._initial_state(p)
        variables, rows, equality = [], [], []
        stage_ng: list[int] = []
        costs: list[Any] = [0] * s_n
        tie_reg: Any = 0
        report: dict[str, list[Any]] = {"u": [], "ur": [], "x": [state]}
        for k in range(n):
            w = ca.SX.sym(f"W_{k}", s_n)
            u, ur, nxt, stage_costs, tie = self._transition(k, state, w, p, clip=False)
            x_next = ca.SX.sym(f"X_{k + 1}", s_n * column_size)
            variables += [w, x_next]
            gap = x_next - _flatten(nxt, self.state_names)
            path = self._path_rows(k, state, u, ur, p)
            rows += [*ca.vertsplit(gap), *path]
            equality += [True] * gap.numel() + [False] * len(path)
            stage_ng.append(len(path))
            costs = [c + sc for c, sc in zip(costs, stage_costs, strict=True)]
            tie_reg += tie
            state = _unflatten(x_next, s_n, self.state_names)
            report["u"].append(u)
            report["ur"].append(ur)
            report["x"].append(state)
        terminal = self._terminal_rows(state, p)
        rows += terminal
        equality += [False] * len(terminal)
        stage_ng.append(len(terminal))
        column_cost = ca.vertcat(*costs)
        objective = ca.dot(p["weight"], column_cost) + tie_reg
        x = ca.vertcat(*variables)
        g = ca.vertcat(*rows)
        self.nlp = {"x": x, "p": pvec, "f": objective, "g": g}
        n_state = s_n * column_size
        self.structure = ([0] + [n_state] * n, [s_n] * n + [0], stage_ng)
        self.n_x = x.numel()
        self.n_g = g.numel()
        self._hessian = self._gauss_newton_hessian(objective, terminal, x, pvec)
        eq = np.array(equality, dtype=bool)
        lbg = np.where(eq, 0.0, -np.inf)
        ubg = np.zeros(self.n_g)
        lbx, ubx = self._variable_bounds()
        self.bounds = (lbx, ubx, lbg, ubg)
        self._lower = np.concatenate([lbg, lbx])
        self._upper = np.concatenate([ubg, ubx])

        def table(values: list[list[Any]]) -> ca.SX:
            return ca.horzcat(*[ca.vertcat(*row) for row in values]).T

        outputs = [
            table(report["u"]),
            table([st["xa"] for st in report["x"]]),
            table([st["va"] for st in report["x"]]),
            table([st["xr"] for st in report["x"]]),
            table([st["vr"] for st in report["x"]]),
            table(report["ur"]),
            column_cost,
        ]
        self._report_shapes = [(r.shape[0], r.shape[1]) for r in outputs]
        self._report = NumericFunction(
            ca.Function("joint_report", [x, pvec], [ca.vertcat(*[ca.vec(r) for r in outputs])])
        )
        self._constraints = NumericFunction(ca.Function("joint_g", [x, pvec], [g]))
        self._objective = NumericFunction(ca.Function("joint_f", [x, pvec], [objective]))
        self._rollout = NumericFunction(self._build_rollout(p, pvec))
        index = np.arange(self.n_x).reshape(n, self.stage_size)
        self._w_index = index[:, :s_n]
        self._solvers: dict[str, NumericFunction] = {}

    # -- parameters ---------------------------------------------------------------------
    def layout(self) -> tuple[tuple[str, int, int], ...]:
        """The parameter blocks ``(name, rows, cols)``; per-(scenario, fixed HV) blocks
        are indexed ``s * H + i``; ``fixed_xi`` holds the fixed HVs' positions at every
        SUMO step of the horizon (row ``k * substeps + m``)."""
        spec = self.spec
        n, s_n, h_n, m = spec.n_steps, spec.n_columns, spec.n_humans, spec.substeps
        sh = 0 if spec.reacting else s_n * h_n  # a stream has a leader slot instead
        return (
            ("x0_a", 2, 1),
            ("u_prev", 1, 1),
            ("v_ref", 1, 1),
            ("tie", n, s_n * s_n),
            ("weight", s_n, 1),
            ("fixed_xi", n * m + 1, sh),
            ("fixed_on", sh, 1),
            ("fixed_ahead", sh, 1),
            ("tube_early", n * m + 1, 0 if spec.reacting else h_n),
            ("tube_late", n * m + 1, 0 if spec.reacting else h_n),
            ("leader_xi", n * m + 1, s_n if spec.reacting else 0),
            ("leader_on", s_n if spec.reacting else 0, 1),
            ("react_on", s_n, 1),
            ("react_x0", 2, s_n),
            ("react_before", n, s_n),
            ("react_v_ref_before", s_n, 1),
            ("react_v_ref", s_n, 1),
            ("react_follow", s_n, 1),
            ("react_driver", len(DRIVER_FIELDS), s_n),
            ("react_offset", s_n, 1),
            ("lead_xi", n + 1, s_n),
            ("lead_v", n + 1, s_n),
        )

    def pack(self, values: dict[str, Any]) -> np.ndarray:
        """The flat parameter vector of named block values (absent blocks: zeros)."""
        return self.params.pack(values)

    # -- construction -------------------------------------------------------------------
    def _initial_state(self, p: dict[str, ca.SX]) -> dict[str, list[Any]]:
        s_n = self.spec.n_columns
        reacting = self._reacting
        return {
            "xa": [p["x0_a"][0]] * s_n,
            "va": [p["x0_a"][1]] * s_n,
            "up": [p["u_prev"]] * s_n,
            "xr": [p["react_x0"][0, s] if reacting else 0.0 for s in range(s_n)],
            "vr": [p["react_x0"][1, s] if reacting else 0.0 for s in range(s_n)],
        }

    def _transition(
        self, k: int, state: dict[str, list[Any]], w: Any, p: dict[str, ca.SX], clip: bool
    ) -> tuple[list[Any], list[Any], dict[str, list[Any]], list[Any], Any]:
        spec = self.spec
        s_n, dt = spec.n_columns, spec.dt_s
        tie = p["tie"]
        u = [sum(tie[k, s * s_n + r] * w[r] for r in range(s_n)) for s in range(s_n)]
        if clip:
            u = [
                ca.fmin(ca.fmax(u[s], -state["va"][s] / dt), (spec.v_max_mps - state["va"][s]) / dt)
                for s in range(s_n)
            ]
        tie_term = TIE_REGULARISATION * sum(
            (1 - tie[k, s * s_n + s]) * (w[s] - u[s]) ** 2 for s in range(s_n)
        )
        nxt: dict[str, list[Any]] = {"xa": [], "va": [], "up": [], "xr": [], "vr": []}
        ur_all: list[Any] = []
        costs = []
        for s in range(s_n):
            xa, va = state["xa"][s], state["va"][s]
            costs.append(stage_cost(va, u[s], state["up"][s], p["v_ref"], spec.weights, dt))
            xa1, va1 = step(xa, va, u[s], dt)
            nxt["xa"].append(xa1)
            nxt["va"].append(va1)
            nxt["up"].append(u[s])
            if not self._reacting:  # no HV reacts: no reacting HV's states
                ur_all.append(0.0)
                nxt["xr"].append(0.0)
                nxt["vr"].append(0.0)
                continue
            ur = self._reacting_input(k, s, state, p)
            ur_all.append(ur)
            xr1, vr1 = step(state["xr"][s], state["vr"][s], ur, dt)
            nxt["xr"].append(xr1)
            nxt["vr"].append(vr1)
        return u, ur_all, nxt, costs, tie_term

    def _reacting_input(
        self, k: int, s: int, state: dict[str, list[Any]], p: dict[str, ca.SX]
    ) -> Any:
        """The reacting HV's input: ``pi_before`` or its scenario's ``follow``, keeping
        its distance to the (fixed) HV ahead; ``follow`` reacts to the AV."""
        driver = DriverParams(*[p["react_driver"][f, s] for f in range(len(DRIVER_FIELDS))])
        xr, vr = state["xr"][s], state["vr"][s]
        xa = state["xa"][s] + p["react_offset"][s]
        va = state["va"][s]
        ahead = (p["lead_xi"][k, s], p["lead_v"][k, s])
        dt = self.spec.dt_s
        before = HumanPolicy("before", PolicyKind.TRACK, v_ref_mps=p["react_v_ref_before"][s])
        u_before = policy_acceleration(before, driver, xr, vr, xa, va, dt, hv_ahead=ahead)
        follow = HumanPolicy("after", PolicyKind.FOLLOW, v_ref_mps=p["react_v_ref"][s])
        reacts = p["react_follow"][s] * av_leads(xr, xa)
        u_after = policy_acceleration(
            follow, driver, xr, vr, xa, va, dt, av_ahead=reacts, hv_ahead=ahead
        )
        mask = p["react_before"][k, s]
        return p["react_on"][s] * (mask * u_before + (1 - mask) * u_after)

    def _relax(self, on: Any, ahead: Any, order: str | None) -> Any:
        """``1e4`` where a row does not apply (the other order, slot off), minus the margin;
        ``order=None``: the row of the option's own order (off only with the slot)."""
        off = 0.0 if order is None else (1 - ahead) if order == AHEAD else ahead
        return RELAX_M * (off + 1 - on) - SAFETY_MARGIN_M

    def _path_rows(
        self,
        k: int,
        state: dict[str, list[Any]],
        u: list[Any],
        ur: list[Any],
        p: dict[str, ca.SX],
    ) -> list[Any]:
        spec = self.spec
        m_n, h_n = spec.substeps, spec.n_humans
        rows: list[Any] = []
        for s in range(spec.n_columns):
            for m in range(1, m_n + 1):
                tau = spec.dt_s * m / m_n
                xi_a = _position(state["xa"][s], state["va"][s], u[s], tau)
                if self._reacting:  # behind the gap's leader, ahead of its follower
                    leader = self.kind.rule(self._react_geometry, BEHIND, None)
                    relax = self._relax(p["leader_on"][s], 0.0, BEHIND)
                    xi_l = p["leader_xi"][k * m_n + m, s]
                    rows.append(leader.row(xi_a, xi_l, SAFETY_MARGIN_M) - relax)
                    xi_r = _position(state["xr"][s], state["vr"][s], ur[s], tau)
                    rule = self.kind.rule(self._react_geometry, AHEAD, None)
                    relax = self._relax(p["react_on"][s], 1.0, AHEAD)
                    rows.append(rule.row(xi_a + p["react_offset"][s], xi_r) - relax)
                    continue
                for i, human in enumerate(spec.humans):
                    col = s * h_n + i
                    xi_h = p["fixed_xi"][k * m_n + m, col]
                    by_order = {}
                    for order in (BEHIND, AHEAD):
                        rule = self.kind.rule(human.geometry, order, None)
                        if rule is None:
                            continue
                        xi_t = xi_h + self._tube(p, order, k * m_n + m, i)
                        by_order[order] = rule.row(xi_a + human.ego_offset_m, xi_t, SAFETY_MARGIN_M)
                    if by_order:
                        rows.append(
                            self._order_row(by_order, p["fixed_on"][col], p["fixed_ahead"][col])
                        )
        return rows

    def _order_row(self, by_order: dict[str, Any], on: Any, ahead: Any) -> Any:
        """One row for an HV's two orders: the option's (``ahead`` is 0 or 1) selects it,
        and ``1e4`` relaxes it where the slot is off. One row, not one per order with the
        other relaxed: HPIPM's time per QP grows with a stage's rows (measured at four
        scenarios and four HVs: 8.7 to 5.8 ms per QP, the same solutions)."""
        if len(by_order) == 1:
            ((order, row),) = by_order.items()
            return row - self._relax(on, ahead, order)
        selected = ahead * by_order[AHEAD] + (1 - ahead) * by_order[BEHIND]
        return selected - self._relax(on, ahead, None)

    @staticmethod
    def _tube(p: dict[str, ca.SX], order: str, row: int, i: int) -> Any:
        """HV ``i``'s shift at SUMO step ``row`` of the horizon against a world that
        departs from the belief (:mod:`sumo_branch.models.disturbance`): ahead of its
        prediction where the AV passes first, behind it where the AV waits."""
        return p["tube_early"][row, i] if order == AHEAD else -p["tube_late"][row, i]

    @property
    def _reacting(self) -> bool:
        """The kind has HVs that react to the AV (a ``follow`` policy: the merge)."""
        return self.spec.reacting

    @property
    def _react_geometry(self) -> PairGeometry:
        """A stream's rule constants: the AV's length, ``d_safe`` and the first HV's length
        (the leader's positions come shifted by its length's difference to it)."""
        return self.spec.humans[0].geometry

    def _terminal_rows(self, state: dict[str, list[Any]], p: dict[str, ca.SX]) -> list[Any]:
        spec = self.spec
        end = spec.n_steps * spec.substeps
        rows: list[Any] = []
        if spec.reacting:
            return rows  # the merge's rules have no terminal rows
        for s in range(spec.n_columns):
            for i, human in enumerate(spec.humans):
                col = s * spec.n_humans + i
                for order in (BEHIND, AHEAD):
                    rule = self.kind.rule(human.geometry, order, None)
                    if rule is None:
                        continue
                    g = rule.terminal_row(
                        state["xa"][s] + human.ego_offset_m,
                        state["va"][s],
                        p["fixed_xi"][end, col] + self._tube(p, order, end, i),
                        spec.comfort_brake_mps2,
                        SAFETY_MARGIN_M,
                    )
                    if g is not None:
                        relax = self._relax(p["fixed_on"][col], p["fixed_ahead"][col], order)
                        rows.append(g - relax)
        return rows

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        spec = self.spec
        s_n = spec.n_columns
        lower = np.full((spec.n_steps, self.stage_size), -np.inf)
        upper = np.full((spec.n_steps, self.stage_size), np.inf)
        lower[:, :s_n] = -spec.brake_max_mps2
        upper[:, :s_n] = spec.accel_max_mps2
        speed = s_n + np.arange(s_n) * len(self.state_names) + 1
        lower[:, speed] = 0.0
        upper[:, speed] = spec.v_max_mps
        return lower.ravel(), upper.ravel()

    def _build_rollout(self, p: dict[str, ca.SX], pvec: ca.SX) -> ca.Function:
        """``(W, p) -> x``: the states the free inputs produce (clipped to the speed bounds)."""
        spec = self.spec
        w_all = ca.SX.sym("W_roll", spec.n_steps, spec.n_columns)
        state = self._initial_state(p)
        blocks = []
        for k in range(spec.n_steps):
            u, _ur, state, _c, _t = self._transition(k, state, w_all[k, :].T, p, clip=True)
            blocks += [ca.vertcat(*u), _flatten(state, self.state_names)]
        return ca.Function("joint_rollout", [w_all, pvec], [ca.vertcat(*blocks)])

    def _gauss_newton_hessian(
        self, objective: Any, terminal: list[Any], x: ca.SX, pvec: ca.SX
    ) -> ca.Function:
        """The objective's Hessian (quadratic in the AV's states and inputs) plus the
        terminal rows' curvature; the dynamics' and safety rows' curvature is left out
        (as the one-HV problem's SQP route does)."""
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", self.n_g)
        hessian = lam_f * ca.hessian(objective, x)[0]
        for i, row in enumerate(terminal):
            hessian += ca.fmax(lam_g[self.n_g - len(terminal) + i], 0) * ca.hessian(row, x)[0]
        return ca.Function(
            "joint_gn_hessian",
            [x, pvec, lam_f, lam_g],
            [hessian],
            ["x", "p", "lam_f", "lam_g"],
            ["hess_gamma_x_x"],
        )

    # -- use ----------------------------------------------------------------------------
    def rollout(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """A primal guess from free inputs ``w`` ``(N, S)``."""
        return self._rollout(w, p)[0]

    def solver(self, method: str) -> NumericFunction:
        """The ``nlpsol`` of a route (``sqp``: Gauss-Newton SQP with HPIPM; ``sqp_quick``:
        the same with the short iteration limit; ``ipopt``), made on first use."""
        if method not in self._solvers:
            name = f"joint_{self.spec.kind}_{self.spec.n_columns}x{self.spec.n_humans}_{method}"
            if method == IPOPT:
                self._solvers[method] = make_ipopt(name, self.nlp, self.settings)
            else:
                self._solvers[method] = make_sqp(
                    name,
                    self.nlp,
                    self.settings,
                    self.structure,
                    self._hessian,
                    quick=method == SQP_QUICK,
                    line_search_iter=self.settings.joint_sqp_line_search_iter,
                    hpipm_iter_max=self.settings.joint_hpipm_iter_max,
                )
        return self._solvers[method]

    def solve(self, p: np.ndarray, x0: Any, method: str = SQP) -> NlpResult:
        """Solve from a primal guess, then our own feasibility check."""
        result = solve(self.solver(method), method, x0, p, self.bounds)
        if result.success:
            result = result.checked(self.violation(result.x, p), self.settings.feasibility_tol)
        return result

    def violation(self, x: np.ndarray, p: np.ndarray) -> float:
        """Largest violation of the constraints and bounds at ``x`` [m or m/s]."""
        return largest_violation(self._constraints, x, p, self._lower, self._upper)

    def objective(self, x: Any, p: Any) -> float:
        """The objective at a primal point."""
        return float(self._objective(x, p)[0][0])

    def predict(self, x: np.ndarray, p: np.ndarray) -> JointPrediction:
        """The trajectories and costs at a primal point."""
        out = split_report(self._report(x, p)[0], self._report_shapes)
        return JointPrediction(
            u=out[0],
            xi_a=out[1],
            v_a=out[2],
            xi_r=out[3],
            v_r=out[4],
            u_r=out[5],
            column_cost=out[6].ravel(),
        )

    def free_inputs(self, x: np.ndarray) -> np.ndarray:
        """The ``W`` block of a primal point, ``(N, S)``."""
        return np.asarray(x).ravel()[self._w_index]


#: Per scenario and stage: the AV's position, speed, last input; the reacting HV's
#: position and speed (only where the kind has a reacting HV: a crossing problem's
#: stage has three states per scenario, not five — HPIPM's Riccati step is cubic in a
#: stage's size).
_STATE_NAMES = ("xa", "va", "up", "xr", "vr")


def _flatten(state: dict[str, list[Any]], names: tuple[str, ...]) -> ca.SX:
    """A stage's state variables, per scenario in the order of ``names``."""
    parts: list[Any] = []
    for s in range(len(state["xa"])):
        parts += [state[name][s] for name in names]
    return ca.vertcat(*parts)


def _unflatten(x: ca.SX, n_columns: int, names: tuple[str, ...]) -> dict[str, list[Any]]:
    """The state of a stage's variables; the reacting HV's states are ``0`` where
    ``names`` leaves them out."""
    entries = ca.vertsplit(x)
    state: dict[str, list[Any]] = {name: [] for name in _STATE_NAMES}
    size = len(names)
    for s in range(n_columns):
        block = dict(zip(names, entries[s * size : (s + 1) * size], strict=True))
        for name in _STATE_NAMES:
            state[name].append(block.get(name, 0.0))
    return state


@functools.lru_cache(maxsize=16)
def joint_problem(spec: JointSpec, settings: SolverSettings | None = None) -> JointProblem:
    """The problem of a spec, built once per process and shared by the planners."""
    return JointProblem(spec, settings)
