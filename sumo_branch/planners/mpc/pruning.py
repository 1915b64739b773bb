"""Sound pruning of order combinations: a relaxation per branch and order.

Enumerating the ``2^J`` order combinations is the costly part of a cycle, and most of
them are either infeasible (the AV cannot get ahead of a fast HV) or far costlier than
the best one. A combination is dropped without solving it only when that is *proven*:

1. **Infeasible**: some active branch cannot satisfy its order's safety rows whatever
   the AV does;
2. **Bounded**: a lower bound on its cost is no better than a combination already
   solved (see :mod:`.bounds` for the bound).

Both rest on one relaxation of each branch ``j`` under order ``o``, computed here: the
branch on its own (the observation ties dropped, which only enlarges the feasible set),
with every safety row replaced by a bound on the AV's position at that instant that any
feasible AV trajectory satisfies (accepting, like the solvers' feasibility check,
violations up to :attr:`~.solver.SolverSettings.feasibility_tol`):

- **Behind**, and the red light: the HV never reacts to the AV in this order, so its
  trajectory is fixed by the parameters; ``xi_A - fmax(0, xi_H - L_H - d) <= 0`` is
  ``xi_A <= fmax(0, xi_H - L_H - d)``, ``fmin(xi_A, Z_H + L_H - xi_H) <= 0`` is ``xi_A <= 0``
  while the HV has not cleared the zone, and the terminal stopping rows keep their
  ``+ v_A^2 / (2 b)``: upper bounds, exact.
- **Ahead**: ``xi_H - fmax(0, xi_A - L_A - d) <= 0`` is ``xi_A >= xi_H + L_A + d`` once the
  HV is past the merge point, ``fmin(xi_H, Z_A + L_A - xi_A) <= 0`` is ``xi_A >= Z_A + L_A``
  once the HV is in the zone: lower bounds, exact for an HV that does not react (``track``
  / ``stop`` policies, the non-interactive model, steps under ``pi_before``). An
  interaction-aware ``follow`` HV reacts only at steps where the AV is ahead of it.
  Before the first step at which even the AV's greedy profile (below) is ahead of the
  HV's free trajectory, no AV trajectory is, so the HV drives freely for every AV input
  and the bound is exact; from that step on the HV may brake, but never harder than its
  courtesy limit, so its position is at least that of braking at the limit from there,
  and that position gives the (relaxed) bound.

Every AV trajectory within the NLP's bounds (``-brake_max <= u <= accel_max``, ``0 <= v
<= v_max`` at the step ends) has, at every instant, a speed between that of the
*braking* profile ``u = max(-brake_max, -v / dt)`` and that of the *greedy* profile ``u =
min(accel_max, (v_max - v) / dt)`` (by induction over the steps: within a step both
speeds are linear in time and their ends are ordered), hence a position between theirs.
A relaxed branch has only upper bounds (behind) or only lower bounds (ahead), so it is
feasible exactly when the braking, respectively the greedy, profile satisfies them: the
infeasibility test is a rollout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...kinds.safety import FREE_M
from ...models.humans import HumanPolicy, PolicyKind
from ...models.vehicle import step
from .parameters import CycleParameters
from .problem import AHEAD, NO_ORDER, SAFETY_MARGIN_M, Orders, ProblemSpec
from .rollouts import blind_rollout

#: Rounding allowance on top of the feasibility tolerance [m].
_ROUNDING_M = 1e-9

#: How far every row of an order must hold, for every AV trajectory, beyond the safety
#: margin and the largest tube, before the order is taken not to matter [m]
#: (:meth:`OrderRelaxations.inactive`; far more than the rounding between the NLP's
#: symbolic HV rollout and this module's float one).
INACTIVE_SPARE_M = 0.5


@dataclass(frozen=True)
class Relaxation:
    """One branch under one order, relaxed to bounds on the AV's position.

    Attributes:
        branch: branch index.
        order: ``ahead`` / ``behind`` / ``none``.
        lower_m: ``(N, S)`` lower bounds on the AV's position at the ``S`` SUMO steps of
            each prediction step [m] (``-FREE_M``: none).
        upper_m: ``(N, S)`` upper bounds [m] (``FREE_M``: none).
        terminal_m: upper bound on ``xi_A + v_A^2 / (2 b)`` at the horizon's end [m]
            (``FREE_M``: none).
        feasible: the relaxation is feasible (else no AV trajectory satisfies the order).
        reason: why it is infeasible (empty when feasible).
        constrained: any bound binds at all (else the branch is free of constraints).
    """

    branch: int
    order: str
    lower_m: np.ndarray
    upper_m: np.ndarray
    terminal_m: float
    feasible: bool
    reason: str = ""

    @property
    def constrained(self) -> bool:
        """Any bound binds."""
        return bool(
            (self.lower_m > -FREE_M).any()
            or (self.upper_m < FREE_M).any()
            or self.terminal_m < FREE_M
        )


class OrderRelaxations:
    """The relaxations of every active branch and order of one cycle.

    Args:
        spec: the tree problem's spec.
        values: the cycle's parameter values (as packed into the NLP).
        feasibility_tol: violations up to this are accepted as feasible [m].
    """

    def __init__(self, spec: ProblemSpec, values: CycleParameters, feasibility_tol: float):
        self.spec = spec
        self.tolerance = feasibility_tol + _ROUNDING_M
        n = spec.n_steps
        self._relax = np.broadcast_to(np.asarray(values.relax, dtype=float), (spec.n_branches,))
        x0_a = np.asarray(values.x0_a, dtype=float).ravel()
        self.greedy = av_profile(spec, x0_a[0], x0_a[1], accelerate=True)
        self.braking = av_profile(spec, x0_a[0], x0_a[1], accelerate=False)
        self._taus = spec.dt_s * np.arange(1, spec.substeps + 1) / spec.substeps
        self._greedy_at = self.greedy.positions(self._taus)
        self._braking_at = self.braking.positions(self._taus)
        self._hv_before = np.broadcast_to(
            np.asarray(values.hv_before, dtype=float), (n, spec.n_branches)
        )
        self._values = values
        self._cache: dict[tuple[int, str], Relaxation] = {}
        self._free: dict[int, Profile] = {}

    def get(self, branch: int, order: str) -> Relaxation:
        """The relaxation of ``branch`` under ``order`` (computed once per cycle)."""
        key = (branch, order)
        if key not in self._cache:
            self._cache[key] = self._relaxation(branch, order)
        return self._cache[key]

    def infeasible(self, orders: Orders) -> str | None:
        """Why the combination ``orders`` is infeasible, ``None`` if it is not proven."""
        for j, order in enumerate(orders):
            relaxation = self.get(j, order)
            if not relaxation.feasible:
                return relaxation.reason
        return None

    # -- one branch and order -----------------------------------------------------------
    def _relaxation(self, j: int, order: str) -> Relaxation:
        spec = self.spec
        n, s = spec.n_steps, spec.substeps
        lower = np.full((n, s), -FREE_M)
        upper = np.full((n, s), FREE_M)
        terminal = FREE_M
        if self._relax[j] <= 0.5:
            hv = self._human_bound(j, order) if spec.has_human else None
            tol, margin = self.tolerance, SAFETY_MARGIN_M
            xi_h = hv.positions(self._taus) if hv is not None else np.zeros((n, s))
            lower, upper = _position_bounds(spec, order, spec.branches[j], xi_h, tol, margin)
            xi_h_end = float(hv.xi[n]) if hv is not None else 0.0
            terminal = _terminal_bound(spec, order, spec.branches[j], xi_h_end, tol, margin)
        feasible, reason = self._check(j, order, lower, upper, terminal)
        return Relaxation(j, order, lower, upper, terminal, feasible, reason)

    def _check(
        self, j: int, order: str, lower: np.ndarray, upper: np.ndarray, terminal: float
    ) -> tuple[bool, str]:
        """Feasibility of the bounds by the extreme profiles (exact for the relaxation)."""
        spec = self.spec
        name = f"{spec.branches[j]} {order}" if order != NO_ORDER else spec.branches[j]
        n = spec.n_steps
        for violated, what in (
            (self._greedy_at < lower, "cannot be ahead"),
            (self._braking_at > upper, "cannot stay behind"),
        ):
            if violated.any():
                k, m = np.argwhere(violated)[0]
                t = k * spec.dt_s + self._taus[m]
                return False, f"{name}: {what} at t+{t:.1f} s"
        v_end = float(self.braking.v[n])
        stopping = v_end * v_end / (2.0 * spec.comfort_brake_mps2)
        if float(self.braking.xi[n]) + stopping > terminal:
            return False, f"{name}: cannot stop in time"
        return True, ""

    def inactive(self, j: int, order: str) -> bool:
        """No row of branch ``j`` under ``order`` can bind, whatever the AV does.

        True when the HV does not react to the AV in this order (its trajectory is
        fixed by the parameters) and every safety row and the terminal row hold with
        :data:`INACTIVE_SPARE_M` to spare beyond the safety margin and the cycle's
        largest tube, at every sample, for the braking and the greedy profile and so
        (the bounds are exact given the HV's positions, and every AV trajectory lies
        between the two profiles) for every AV trajectory within the NLP's bounds —
        e.g. both vehicles past a crossing. Two orders that are both inactive give the
        branch the same feasible set and the same cost.
        """
        spec = self.spec
        if self.relaxed(j) or not spec.has_human:
            return True
        if self.reacts(j, order):
            return False
        rule = spec.rule(order, spec.branches[j])
        if rule is None:
            return True
        values = self._values
        tubes = [t for t in (values.tube_ahead_m, values.tube_behind_m) if t is not None]
        tube = max((float(np.max(t)) for t in tubes if np.size(t)), default=0.0)
        spare = INACTIVE_SPARE_M + tube
        hv = self.free_human(j)
        lower, upper = rule.av_bounds(hv.positions(self._taus), -spare, SAFETY_MARGIN_M)
        if (self._braking_at < lower).any() or (self._greedy_at > upper).any():
            return False
        n = spec.n_steps
        v_end = float(self.greedy.v[n])
        farthest_stop = float(self.greedy.xi[n]) + v_end * v_end / (2.0 * spec.comfort_brake_mps2)
        return farthest_stop <= rule.terminal_bound(float(hv.xi[n]), -spare, SAFETY_MARGIN_M)

    def relaxed(self, j: int) -> bool:
        """Branch ``j``'s constraints are switched off (inactive branch, no HV)."""
        return bool(self._relax[j] > 0.5)

    def reacts(self, j: int, order: str) -> bool:
        """Branch ``j``'s HV reacts to the AV under ``order`` (interaction-aware follow)."""
        spec = self.spec
        return order == AHEAD and spec.interaction and spec.policy_kinds[j] is PolicyKind.FOLLOW

    def first_lead(self, j: int) -> int | None:
        """First step at which the AV's greedy profile reaches branch ``j``'s free HV.

        No AV trajectory is level with or ahead of the free HV at an earlier step;
        ``None`` if the greedy profile never reaches it within the horizon.
        """
        n = self.spec.n_steps
        hits = np.nonzero(self.greedy.xi[: n + 1] >= self.free_human(j).xi[: n + 1])[0]
        return int(hits[0]) if hits.size else None

    def _human_bound(self, j: int, order: str) -> Profile:
        """The HV trajectory the bounds use: the free one, or a lower bound if it reacts."""
        free = self.free_human(j)
        if not self.reacts(j, order):
            return free
        n = self.spec.n_steps
        could_lead = (self.greedy.xi[:n] >= free.xi[:n]) & (self._hv_before[:, j] < 0.5)
        hits = np.nonzero(could_lead)[0]
        if not hits.size:
            return free
        return _braking_from(self.spec, free, int(hits[0]))

    def free_human(self, j: int) -> Profile:
        """The HV of branch ``j`` blind to the AV: ``pi_before`` where masked, else ``pi^j``."""
        if j not in self._free:
            self._free[j] = self._roll_human(j)
        return self._free[j]

    def _roll_human(self, j: int) -> Profile:
        spec = self.spec
        values = self._values
        assert spec.driver is not None
        x0_h = np.asarray(values.x0_h, dtype=float).ravel()
        before = HumanPolicy("before", PolicyKind.TRACK, v_ref_mps=float(values.v_ref_before))
        v_ref = np.broadcast_to(np.asarray(values.v_ref_h, dtype=float), (spec.n_branches,))
        xi_stop = np.broadcast_to(np.asarray(values.xi_stop_h, dtype=float), (spec.n_branches,))
        kind = spec.policy_kinds[j]
        assert kind is not None
        after = HumanPolicy(spec.branches[j], kind, float(v_ref[j]), float(xi_stop[j]))
        rolled = blind_rollout(
            [float(x0_h[0])],
            [float(x0_h[1])],
            [True],
            [spec.driver],
            [before],
            [after],
            (self._hv_before[:, j] > 0.5)[:, None],
            [-1],
            spec.dt_s,
        )
        xi, v, u = rolled.xi_m[:, 0], rolled.v_mps[:, 0], rolled.u_mps2[:, 0]
        return Profile(xi, v, u)


@dataclass(frozen=True)
class Profile:
    """A rolled-out trajectory: states ``(N + 1,)`` and inputs ``(N,)``."""

    xi: np.ndarray
    v: np.ndarray
    u: np.ndarray

    def position(self, k: int, tau_s: float) -> float:
        """Position ``tau`` into step ``k`` [m]."""
        return float(self.xi[k] + self.v[k] * tau_s + 0.5 * self.u[k] * tau_s * tau_s)

    def positions(self, taus_s: np.ndarray) -> np.ndarray:
        """``(N, S)`` positions at ``taus`` into every step [m]."""
        taus = taus_s[None, :]
        n = self.u.size
        return self.xi[:n, None] + self.v[:n, None] * taus + 0.5 * self.u[:, None] * taus**2


def av_profile(spec: ProblemSpec, xi0: float, v0: float, accelerate: bool) -> Profile:
    """The greedy (``accelerate``) or braking AV profile within the NLP's bounds."""
    n, dt = spec.n_steps, spec.dt_s
    a_max, b_max, v_max = spec.accel_max_mps2, spec.brake_max_mps2, spec.v_max_mps
    xi, v, u = [float(xi0)], [float(v0)], []
    for k in range(n):  # on Python floats: ~5x faster than element-wise numpy here
        u_k = min(a_max, (v_max - v[k]) / dt) if accelerate else max(-b_max, -v[k] / dt)
        u_k = min(max(u_k, -b_max), a_max)
        xi_next, v_next = step(xi[k], v[k], u_k, dt)
        u.append(u_k)
        xi.append(xi_next)
        v.append(v_next)
    return Profile(np.array(xi), np.array(v), np.array(u))


def _braking_from(spec: ProblemSpec, free: Profile, k0: int) -> Profile:
    """``free`` up to step ``k0``, then braking at the HV's courtesy limit (no reversing)."""
    assert spec.driver is not None
    n, dt = spec.n_steps, spec.dt_s
    xi, v, u = free.xi.copy(), free.v.copy(), free.u.copy()
    for k in range(k0, n):
        u[k] = max(-spec.driver.brake_limit_mps2, -v[k] / dt)
        xi[k + 1], v[k + 1] = step(xi[k], v[k], u[k], dt)
    return Profile(xi, v, u)


def _position_bounds(
    spec: ProblemSpec, order: str, branch: str, xi_h: np.ndarray, tol: float, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` on the AV's position implied by the safety rows [m].

    The kind's rule (:meth:`~sumo_branch.kinds.safety.YieldRule.av_bounds`) ``g + margin
    <= tol``, solved for ``xi_A`` given the HV's positions ``xi_h`` (any shape; the
    bounds have its shape).
    """
    rule = spec.rule(order, branch)
    if rule is None:
        return np.full(xi_h.shape, -FREE_M), np.full(xi_h.shape, FREE_M)
    return rule.av_bounds(xi_h, tol, margin)


def _terminal_bound(
    spec: ProblemSpec, order: str, branch: str, xi_h: float, tol: float, margin: float
) -> float:
    """Upper bound on ``xi_A + v_A^2 / (2 b)`` from :func:`~.problem.terminal_constraint`."""
    rule = spec.rule(order, branch)
    return FREE_M if rule is None else rule.terminal_bound(xi_h, tol, margin)
