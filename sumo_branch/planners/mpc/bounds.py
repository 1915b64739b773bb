"""Lower bounds on the cost of an order combination: a dual bound of a convex relaxation.

For a combination the tree's objective is ``sum_j P_j J_j + tie`` (the tie regularisation
is non-negative and dropped). With the observation ties kept as a substitution, the AV's
inputs are an *independent-input* vector ``z`` (the shared inputs once, the free ones of
each branch) and ``sum_j P_j J_j = Q(z) = z'Hz / 2 + g'z + c``, a strictly convex
quadratic (the AV's speed and position are linear in its inputs). Relax the problem:

- drop the input and speed bounds, the safety rows inside the prediction steps and the
  terminal stopping rows;
- replace each branch's safety rows at the step ends by their relaxation
  (:mod:`.pruning`): linear bounds ``a_r'z >= b_r`` on the AV's position that every
  feasible trajectory satisfies;
- for an interaction-aware ``follow`` HV that the AV must get ahead of while it is still
  ahead of the AV: the AV must *lead* it first, at some step ``L`` (``xi_A[L] >=
  xi_H[L]``, the HV driving freely until then), no earlier than its greedy profile can
  and no later than the free HV reaches the merge point (after that the AV would have to
  be ``L_A + d`` ahead of an HV that has not reacted yet, so it would have led at the
  step before). That is a disjunction over ``L``.

Any ``lambda >= 0`` gives a lower bound on the relaxation's minimum (weak duality):
``D(lambda) = Q(z0) + lambda'(b - A'z0) - lambda'G lambda / 2`` with ``z0`` the
unconstrained minimiser and ``G = A H^-1 A'``; a projected gradient ascent on ``lambda``
makes it tight, and every iterate is valid. A disjunction adds one row per option: with
``lambda`` fixed, the best multiplier of the extra row adds ``max(0, b_L - a_L'z)^2 /
(2 a_L'H^-1 a_L)`` at the primal point ``z`` of ``lambda``, and the bound is the smallest
over the options. With decision-model probabilities (``P_cross`` depends on the AV's
state) the objective is ``P Q_cross + (1 - P) Q_stop`` with ``P`` within the range the
model allows at the HV's (fixed) state at the branching step; the bound is the smaller
of the two ends'. Because the relaxation's feasible set contains the combination's, the
bound holds for *every* feasible point of the combination, in particular for whatever a
local solver would return for it: a combination whose bound exceeds the cost of one
already solved cannot win and is not solved.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from typing import Any

import casadi as ca
import numpy as np

from ...models.decision import ct_stop
from ...models.sym import sigmoid
from ...tree import ScenarioTree
from .numeric import NumericFunction
from .parameters import CycleParameters
from .problem import AHEAD, SAFETY_MARGIN_M, Orders, ProblemSpec
from .pruning import FREE_M, OrderRelaxations

#: A bound must exceed the incumbent by this (relative, absolute) to prune: covers the
#: solvers' tolerances on both values and rounding in the bound.
BOUND_SLACK = (1e-5, 1e-6)
#: Projected-gradient iterations of the dual ascent (each one a small matrix-vector).
DUAL_ITERATIONS = 400
#: The bound is evaluated (and the ascent may stop) every this many iterations.
CHECK_EVERY = 25
#: ... and given up when it gained less than this fraction of the distance left to the
#: incumbent since the last evaluation (any iterate is a valid bound; this only decides
#: when solving the combination is cheaper than tightening its bound).
STALL_FRACTION = 0.02


def prunes(bound: float, incumbent: float) -> bool:
    """The bound proves a combination no better than the incumbent's cost."""
    relative, absolute = BOUND_SLACK
    return bound > incumbent + relative * abs(incumbent) + absolute


#: A hard row of the bounds: ``(branch, order, "low" / "high", prediction step)``.
Label = tuple[int, str, str, int]


class DualWarmStarts:
    """Each combination's last dual multipliers, to start the next cycle's ascent from.

    With a deadline the bounds of the merge's pre-decision cycles took 5-11 ms of every
    cycle (up to ``DUAL_ITERATIONS`` FISTA iterations per contender, from zero), while
    the combinations they bound change little from one cycle to the next. A row is known
    by its label; a cycle ``s`` steps (``dt``) later starts row ``(j, o, side, k)`` from
    the multiplier of ``(j, o, side, k + s)`` (0 for a row new to the combination). Any
    ``lambda >= 0`` gives a valid bound, so a warm start changes how fast the bound rises,
    never its soundness; a combination bounded last cycle with room to spare is bounded
    again by its first evaluation, at no iteration.

    Args:
        dt_s: prediction step [s].
    """

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self._multipliers: dict[Any, tuple[float, dict[Label, float]]] = {}

    def start(self, key: Any, t_s: float, labels: list[Label]) -> np.ndarray | None:
        """The starting multipliers of ``labels`` at ``t_s`` [s] (``None``: no record)."""
        record = self._multipliers.get(key)
        if record is None:
            return None
        t_prev, by_label = record
        shift = max(0, round((t_s - t_prev) / self.dt_s))
        return np.array([by_label.get((j, o, side, k + shift), 0.0) for j, o, side, k in labels])

    def keep(self, key: Any, t_s: float, labels: list[Label], multipliers: np.ndarray) -> None:
        """Record the multipliers a bound at ``t_s`` [s] ended with."""
        self._multipliers[key] = (t_s, dict(zip(labels, multipliers.tolist(), strict=True)))


@functools.lru_cache(maxsize=8)
def _branch_maps(n: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear maps of one branch's inputs ``u_0..u_{N-1}``.

    Returns:
        ``S_v`` (speed at ``k = 0..N-1`` minus ``v_0``), ``S_x`` (position at ``k = 1..N``
        minus ``xi_0 + v_0 k dt``) and the difference matrix ``D`` (``u_k - u_{k-1}``).
    """
    k = np.arange(n)[:, None]
    i = np.arange(n)[None, :]
    speed = np.where(i < k, dt, 0.0)
    steps = np.arange(1, n + 1)[:, None]
    position = np.where(i < steps, dt * dt * (steps - i - 0.5), 0.0)
    difference = np.eye(n) - np.eye(n, k=-1)
    return speed, position, difference


@functools.lru_cache(maxsize=8)
def _branch_quadratic(
    n: int, dt: float, q_v: float, r_u: float, r_j: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One branch's cost ``J(u)`` per unit weight: its Hessian and the two gradient terms.

    ``J = dt sum_k q_v (v_k - v_ref)^2 + r_u u_k^2 + r_j ((u_k - u_{k-1}) / dt)^2`` with
    ``v = v_0 + S_v u`` and ``u_{-1}`` the previous input: ``J = u'Hu / 2 + g'u + c`` with
    ``g = (v_0 - v_ref) g_v + u_prev g_j``.
    """
    speed, _position, difference = _branch_maps(n, dt)
    hessian = (
        2.0
        * dt
        * (q_v * speed.T @ speed + r_u * np.eye(n) + (r_j / dt**2) * difference.T @ difference)
    )
    g_v = 2.0 * dt * q_v * speed.T @ np.ones(n)
    first = np.zeros(n)
    first[0] = -1.0 / dt
    g_j = 2.0 * dt * r_j * (difference / dt).T @ first
    return hessian, g_v, g_j


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` by matrix-vector products.

    The matrices here are small (about 100 x 100); a multi-threaded BLAS matrix product
    can take 100 times longer than this on a loaded machine, a matrix-vector product is
    never threaded.
    """
    if b.ndim == 1:
        return a @ b
    out = np.empty((a.shape[0], b.shape[1]))
    for column in range(b.shape[1]):
        out[:, column] = a @ b[:, column]
    return out


class CombinationBounds:
    """Lower bounds of one cycle's combinations (see the module docstring).

    Args:
        spec: the tree problem's spec.
        tree: the cycle's scenario tree.
        values: the cycle's parameter values.
        relaxations: the cycle's branch relaxations.
    """

    def __init__(
        self,
        spec: ProblemSpec,
        tree: ScenarioTree,
        values: CycleParameters,
        relaxations: OrderRelaxations,
        warm: DualWarmStarts | None = None,
        t_s: float = 0.0,
    ) -> None:
        self.spec = spec
        self.relaxations = relaxations
        self._tree = tree
        self._values = values
        self._warm = warm
        self._t_s = t_s
        self._cache: dict[Orders, tuple[float, bool]] = {}
        self._rows: dict[tuple[int, str], tuple[_Rows, _Rows | None]] = {}

    @functools.cached_property
    def _layout(self) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """Zero-input positions, the index of every input in ``z``, branch position rows.

        Built on first use: a cycle with a single contender needs no bound.
        """
        spec, tree = self.spec, self._tree
        n, n_br, dt = spec.n_steps, spec.n_branches, spec.dt_s
        x0_a = np.asarray(self._values.x0_a, dtype=float).ravel()
        x_free = x0_a[0] + x0_a[1] * dt * np.arange(1, n + 1)  # zero-input positions
        # independent inputs: the anchor's input at every step, an untied branch's own
        index = np.empty((n, n_br), dtype=int)
        count = 0
        for k in range(n):
            index[k, tree.anchor] = count
            count += 1
            for j in range(n_br):
                if j == tree.anchor:
                    continue
                if tree.tied[k, j]:
                    index[k, j] = index[k, tree.anchor]
                else:
                    index[k, j] = count
                    count += 1
        _speed, position, _difference = _branch_maps(n, dt)
        rows_of_branch = []
        for j in range(n_br):  # the branch's positions as rows over z
            rows = np.zeros((n, count))
            np.add.at(rows.T, index[:, j], position.T)
            rows_of_branch.append(rows)
        return x_free, index, rows_of_branch

    @property
    def n_z(self) -> int:
        """Number of independent inputs."""
        return int(self._layout[1].max()) + 1

    @property
    def _x_free(self) -> np.ndarray:
        return self._layout[0]

    @property
    def _index(self) -> np.ndarray:
        return self._layout[1]

    @property
    def _position(self) -> list[np.ndarray]:
        return self._layout[2]

    @functools.cached_property
    def _cases(self) -> list[_Quadratic]:
        x0_a = np.asarray(self._values.x0_a, dtype=float).ravel()
        return [
            self._quadratic(weights, x0_a[1], self._values)
            for weights in self._weight_cases(self._tree, self._values)
        ]

    # -- set-up -------------------------------------------------------------------------
    def _weight_cases(self, tree: ScenarioTree, values: CycleParameters) -> list[np.ndarray]:
        """The branch weights to bound with: fixed, or both ends of ``P_cross``'s range."""
        if not tree.from_model:
            return [np.asarray(tree.probability, dtype=float)]
        low, high = self._crossing_range(tree, values)
        kind, branches = self.spec.conflict_kind, self.spec.branches
        return [np.array(kind.model_probabilities(branches, p), dtype=float) for p in (low, high)]

    def _crossing_range(self, tree: ScenarioTree, values: CycleParameters) -> tuple[float, float]:
        """``P_cross`` bounds given the HV's state at the branching step.

        ``P_cross = w s(a CT_cross) + (1 - w) s(b CT_stop)``: ``CT_stop`` depends only on
        the HV, whose state at the branching step is fixed (the intersection's HV policies
        do not react to the AV), and ``s(.)`` is in ``(0, 1)``.
        """
        decision = self.spec.decision
        assert decision is not None
        hv = self.relaxations.free_human(0)
        k = min(tree.k_branch, self.spec.n_steps)
        stop = float(sigmoid(decision.b_per_s * ct_stop(-hv.xi[k], hv.v[k], decision)))
        return (1.0 - decision.w) * stop, decision.w + (1.0 - decision.w) * stop

    def _quadratic(self, weights: np.ndarray, v0: float, values: CycleParameters) -> _Quadratic:
        """``sum_j P_j J_j`` as a quadratic over ``z`` (the branches' costs scattered)."""
        spec = self.spec
        cost = spec.weights
        hessian_u, g_v, g_j = _branch_quadratic(
            spec.n_steps, spec.dt_s, cost.q_v, cost.r_u, cost.r_j
        )
        gradient_u = (v0 - float(values.v_ref)) * g_v + float(values.u_prev) * g_j
        dt = spec.dt_s
        u_prev = float(values.u_prev)
        constant_u = dt * (
            cost.q_v * spec.n_steps * (v0 - float(values.v_ref)) ** 2
            + cost.r_j * (u_prev / dt) ** 2
        )
        hessian = np.zeros((self.n_z, self.n_z))
        gradient = np.zeros(self.n_z)
        constant = 0.0
        for j, weight in enumerate(weights):
            if weight <= 0.0:
                continue
            index = self._index[:, j]
            np.add.at(hessian, (index[:, None], index[None, :]), weight * hessian_u)
            np.add.at(gradient, index, weight * gradient_u)
            constant += weight * constant_u
        return _Quadratic(hessian, gradient, constant)

    # -- bounds -------------------------------------------------------------------------
    def of(self, orders: Orders) -> float:
        """The combination's lower bound (``-inf`` when nothing can be said)."""
        if orders not in self._cache or not self._cache[orders][1]:
            self._cache[orders] = (self._bound(orders, None), True)
        return self._cache[orders][0]

    def exceeds(self, orders: Orders, incumbent: float) -> bool:
        """The bound proves ``orders`` no better than a combination of cost ``incumbent``.

        Stops the dual ascent as soon as the bound is high enough.
        """
        if orders in self._cache:
            value, complete = self._cache[orders]
            if complete or prunes(value, incumbent):
                return prunes(value, incumbent)
        relative, absolute = BOUND_SLACK
        threshold = incumbent + relative * abs(incumbent) + absolute
        value = self._bound(orders, threshold)
        self._cache[orders] = (value, value <= threshold)
        return prunes(value, incumbent)

    def value(self, orders: Orders) -> float:
        """The bound computed so far for ``orders`` (``-inf`` if none)."""
        return self._cache.get(orders, (float("-inf"), False))[0]

    def _bound(self, orders: Orders, threshold: float | None) -> float:
        keys = list(enumerate(orders))
        values = []
        for number, case in enumerate(self._cases):
            start = None
            if self._warm is not None:
                start = functools.partial(self._warm.start, (number, orders), self._t_s)
            value, labels, multipliers = case.bound(keys, self._branch_rows, threshold, start)
            if self._warm is not None and labels:
                self._warm.keep((number, orders), self._t_s, labels, multipliers)
            values.append(value)
        return min(values)

    def _branch_rows(self, j: int, order: str) -> tuple[_Rows, _Rows | None]:
        """Branch ``j``'s hard rows ``A z >= b`` under ``order``, and its disjunction."""
        key = (j, order)
        if key not in self._rows:
            relaxation = self.relaxations.get(j, order)
            lower, upper = relaxation.lower_m[:, -1], relaxation.upper_m[:, -1]
            position = self._position[j]
            low, high = lower > -FREE_M, upper < FREE_M
            a = np.vstack([position[low], -position[high]])
            b = np.concatenate([lower[low] - self._x_free[low], self._x_free[high] - upper[high]])
            labels = [(j, order, "low", int(k)) for k in np.nonzero(low)[0]]
            labels += [(j, order, "high", int(k)) for k in np.nonzero(high)[0]]
            options = self._lead_options(j) if order == AHEAD else None
            self._rows[key] = (_Rows(a, b, labels), options)
        return self._rows[key]

    def _lead_options(self, j: int) -> _Rows | None:
        """``xi_A[L] >= xi_H[L]`` for every step ``L`` at which the AV may first lead.

        ``None`` when no disjunction applies (the HV does not react, or the AV may lead
        already); an option with zero rows stands for "never needs to lead".
        """
        relaxations = self.relaxations
        spec = self.spec
        if not relaxations.reacts(j, AHEAD) or relaxations.relaxed(j):
            return None
        n, dt = spec.n_steps, spec.dt_s
        free = relaxations.free_human(j)
        first = relaxations.first_lead(j)
        if first is None or first == 0:
            return None
        tol = relaxations.tolerance
        passed = [
            k * dt + dt * (m + 1) / spec.substeps
            for k in range(n)
            for m in range(spec.substeps)
            if free.position(k, dt * (m + 1) / spec.substeps) + SAFETY_MARGIN_M > tol
        ]
        gap_m = spec.ego_length_m + spec.d_safe_m + SAFETY_MARGIN_M - tol
        if not passed:
            last = n  # the HV never reaches the merge point: leading is optional
        elif float(np.max(free.v)) * dt < gap_m:
            last = min(n, int(np.ceil(passed[0] / dt - 1e-9)))
        else:  # the argument for the latest lead needs the HV slower than that
            return None
        steps = np.arange(first, last + 1)
        if steps.size == 0:
            return None
        a = self._position[j][steps - 1]
        b = free.xi[steps] - self._x_free[steps - 1]
        options = _Rows(a, b)
        options.optional = not passed
        return options


class _Rows:
    """Rows ``A z >= b`` (for a disjunction: one option per row); ``labels``: per row
    ``(branch, order, "low" / "high", step)`` (hard rows, for warm starts)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, labels: list[Label] | None = None) -> None:
        self.a = a
        self.b = b
        self.labels = labels or []
        self.optional = False


class _Quadratic:
    """``Q(z) = z'Hz / 2 + g'z + c`` with its unconstrained minimum."""

    def __init__(self, hessian: np.ndarray, gradient: np.ndarray, constant: float) -> None:
        # Inputs with no cost (a branch of weight 0) are free: rows that involve them can
        # always be satisfied and are dropped.
        self.active = np.diag(hessian) > 0.0
        h = hessian[np.ix_(self.active, self.active)]
        self.inverse = _symmetric_inverse(h)
        g = gradient[self.active]
        self.z0 = -(self.inverse @ g)
        self._blocks: dict[tuple[int, str], tuple[Any, ...]] = {}
        # ``A_p H^-1 A_q'`` per pair of (branch, order) blocks: the combinations of a
        # cycle share their branches' blocks, so each pair is multiplied once per cycle
        self._grams: dict[tuple[tuple[int, str], tuple[int, str]], np.ndarray] = {}
        self._h_inv_ats: dict[tuple[int, str], np.ndarray] = {}
        self.v0 = float(0.5 * self.z0 @ (h @ self.z0) + g @ self.z0 + constant)

    def _solve(self, rhs: np.ndarray) -> np.ndarray:
        """``H^-1 rhs`` (``rhs`` may have no columns)."""
        if rhs.size == 0:
            return np.zeros(rhs.shape)
        return _matmul(self.inverse, rhs)

    def _usable(self, a: np.ndarray) -> np.ndarray:
        return ~np.any(a[:, ~self.active] != 0.0, axis=1)

    def bound(
        self,
        keys: list[tuple[int, str]],
        rows_of: Any,
        threshold: float | None,
        start: Any = None,
    ) -> tuple[float, list[Label], np.ndarray]:
        """The dual bound of the branches' hard rows, raised by the strongest disjunction.

        Args:
            keys: ``(branch, order)`` of the combination.
            rows_of: ``(branch, order) -> (hard rows, disjunction or None)``.
            threshold: stop as soon as the bound exceeds this (``None``: run to the end).
            start: ``labels -> multipliers >= 0 or None``, the ascent's starting point
                (:class:`DualWarmStarts`; ``None``: from zero).

        Returns:
            ``(bound, the rows' labels, the last multipliers)``.
        """
        blocks = [self._block(key, rows_of) for key in keys]
        a = np.vstack([block[0] for block in blocks])
        b = np.concatenate([block[1] for block in blocks])
        options = [block[2] for block in blocks if block[2] is not None]
        labels = [label for block in blocks for label in block[3]]
        if not a.shape[0]:
            return self.v0 + self._disjunctions(self.z0, options), [], np.zeros(0)
        residual = b - a @ self.z0
        best = previous = -np.inf
        initial = None if start is None else start(labels)
        if initial is not None:
            # the warm start's bound without the Gram matrix (three matrix-vector
            # products): a combination bounded last cycle with room to spare costs no more
            initial = np.maximum(0.0, initial)
            shift = self.inverse @ (a.T @ initial)  # H^-1 A' lambda
            value = self.v0 + initial @ residual - 0.5 * (a @ shift) @ initial
            best = previous = float(value + self._disjunctions(self.z0 + shift, options))
            if threshold is not None and best > threshold:
                return best, labels, initial
        gram = np.vstack([np.hstack([self._gram(p, q, rows_of) for q in keys]) for p in keys])
        h_inv_at = np.hstack([self._h_inv_at(key, rows_of) for key in keys])
        multipliers = initial if initial is not None else np.zeros(0)
        for multipliers in _dual_ascent(gram, residual, initial):
            value = self.v0 + multipliers @ residual - 0.5 * multipliers @ gram @ multipliers
            z = self.z0 + h_inv_at @ multipliers
            best = max(best, float(value + self._disjunctions(z, options)))
            if threshold is not None:
                if best > threshold:
                    break
                # hopeless: the bound creeps towards the threshold too slowly to reach it
                if best - previous < STALL_FRACTION * (threshold - best):
                    break
            previous = best
        return best, labels, multipliers

    def _gram(self, p: tuple[int, str], q: tuple[int, str], rows_of: Any) -> np.ndarray:
        """The block ``A_p H^-1 A_q'`` of the Gram matrix (computed once per cycle)."""
        key = (p, q)
        if key not in self._grams:
            a_p = self._block(p, rows_of)[0]
            self._grams[key] = _matmul(a_p, self._h_inv_at(q, rows_of))
        return self._grams[key]

    def _h_inv_at(self, key: tuple[int, str], rows_of: Any) -> np.ndarray:
        """``H^-1 A'`` of a branch's usable rows (computed once per cycle, when needed)."""
        if key not in self._h_inv_ats:
            self._h_inv_ats[key] = self._solve(self._block(key, rows_of)[0].T)
        return self._h_inv_ats[key]

    def _block(self, key: tuple[int, str], rows_of: Any) -> tuple[Any, ...]:
        """A branch's usable rows on the costed inputs, ``b``, its options, the labels."""
        if key not in self._blocks:
            rows, disjunction = rows_of(*key)
            keep = self._usable(rows.a)
            a = rows.a[keep][:, self.active]
            option = None
            if disjunction is not None and not disjunction.optional:
                if self._usable(disjunction.a).all():
                    a_l = disjunction.a[:, self.active]
                    curvature = np.einsum("ij,ji->i", a_l, self._solve(a_l.T))
                    option = (a_l, disjunction.b, curvature)
            labels = [label for label, kept in zip(rows.labels, keep, strict=True) if kept]
            self._blocks[key] = (a, rows.b[keep], option, labels)
        return self._blocks[key]

    @staticmethod
    def _disjunctions(z: np.ndarray, options: list[tuple[np.ndarray, ...]]) -> float:
        """The strongest disjunction's increase of the bound at the primal point ``z``."""
        extra = 0.0
        for a_l, b_l, curvature in options:
            violation = np.maximum(0.0, b_l - a_l @ z)
            extra = max(extra, float(np.min(violation * violation / (2.0 * curvature))))
        return extra


#: Inverses of the bounds' Hessians already computed, by the Hessian's bytes: the
#: Hessian depends only on the tree's ties and weights and the cost weights, which stay
#: the same over many cycles, and each inverse cost ~0.5 ms (most of it CasADi's
#: conversion of the matrix).
_INVERSES: dict[tuple[tuple[int, ...], bytes], np.ndarray] = {}
_INVERSES_MAX = 256


def _symmetric_inverse(h: np.ndarray) -> np.ndarray:
    """``H^-1`` made exactly symmetric, by CasADi's LAPACK QR (single-threaded, unlike
    NumPy's on a busy host); computed once per distinct ``H`` (a read-only array)."""
    key = (h.shape, np.ascontiguousarray(h).tobytes())
    inverse = _INVERSES.get(key)
    if inverse is None:
        n = h.shape[0]
        inverse = _inverse_function(n)(h)[0].reshape((n, n), order="F")
        inverse = 0.5 * (inverse + inverse.T)
        inverse.flags.writeable = False
        if len(_INVERSES) >= _INVERSES_MAX:
            _INVERSES.pop(next(iter(_INVERSES)))
        _INVERSES[key] = inverse
    return inverse


@functools.cache
def _inverse_function(n: int) -> NumericFunction:
    """``H -> H^-1`` for ``n x n`` matrices (LAPACK QR) on raw buffers: the same numbers
    as ``ca.solve(ca.DM(H), I, "lapackqr")`` without converting ``H`` to a ``DM`` and
    back (1.2 of that call's 1.7 ms at ``n = 100``); built in ~1 ms per size."""
    matrix = ca.MX.sym("H", n, n)
    return NumericFunction(
        ca.Function("bound_inverse", [matrix], [ca.solve(matrix, ca.MX.eye(n), "lapackqr")])
    )


def _dual_ascent(
    gram: np.ndarray, residual: np.ndarray, initial: np.ndarray | None = None
) -> Iterator[np.ndarray]:
    """Iterates towards ``argmax_{lambda >= 0} lambda'r - lambda'G lambda / 2`` (FISTA).

    Yields every ``CHECK_EVERY``-th iterate and the last one, starting from ``initial``
    (``>= 0``; ``None``: zero). Every iterate is feasible (``>= 0``), so its dual value is
    a valid bound however far from the maximum it is.
    """
    lipschitz = float(np.max(np.sum(np.abs(gram), axis=1)))
    lam = np.zeros_like(residual) if initial is None else np.maximum(0.0, initial)
    if lipschitz <= 0.0:
        yield lam
        return
    step = 1.0 / lipschitz
    y = lam.copy()
    t = 1.0
    for iteration in range(1, DUAL_ITERATIONS + 1):
        new = np.maximum(0.0, y + step * (residual - gram @ y))
        t_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        y = new + ((t - 1.0) / t_new) * (new - lam)
        lam, t = new, t_new
        if iteration % CHECK_EVERY == 0 or iteration == DUAL_ITERATIONS:
            yield lam
