"""Sound pruning of the joint tree's order options: the one-HV relaxation
(:mod:`.pruning`) per scenario and option.

In a stream (the merge kind) a scenario's option is the AV's gap ``g``: behind the
stream's HV ``g - 1`` (the *leader*, whose trajectory the planner fixes before the solve)
and ahead of HV ``g`` (the *follower*, which reacts to the AV). Every AV trajectory within
the NLP's bounds lies between the braking and the greedy profile
(:func:`~.pruning.av_profile`), so:

- **behind the leader**: the leader's rows are upper bounds on the AV's position, exact
  given its fixed positions (``YieldRule.av_bounds``); if the braking profile violates
  one, every AV trajectory does;
- **ahead of the follower**: the follower drives as the fixed trajectory says until the
  AV could first lead it — the first step at which the greedy profile is level with it
  after its ``s_br`` (before, it is blind to the AV, and an AV behind it changes nothing)
  — and from then on brakes at most at its courtesy limit; that braking trajectory is a
  lower bound on its positions, and the rows' lower bounds on the AV's position are
  monotone in the HV's, so the greedy profile failing them proves the gap infeasible.

At a crossing (:class:`CrossingProof`) every HV's trajectory is fixed: its rows under the
option's order (with the tube the NLP adds) are exact bounds on the AV's position, upper
(behind: the braking profile must meet them, and the terminal row its stopping point)
or lower (ahead: the greedy profile must).

A combination is skipped when any column's option is proven infeasible (a padding
column is a copy of the first scenario with its option); the proof accepts
violations up to the solver's feasibility tolerance, like its own check, so no
combination a solve could return as feasible is skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...kinds import ConflictKind, PairGeometry
from ...kinds.safety import AHEAD, BEHIND
from ...models.vehicle import step
from .joint_problem import JointSpec
from .problem import SAFETY_MARGIN_M
from .pruning import Profile, av_profile

#: Rounding allowance on top of the feasibility tolerance [m] (as :mod:`.pruning`).
_ROUNDING_M = 1e-9


@dataclass(frozen=True)
class StreamHv:
    """What the proof needs of one stream HV.

    Attributes:
        present: it is on the network (else its rows are off).
        brake_limit_mps2: its courtesy braking limit [m/s^2].
        length_shift_m: its length minus the first HV's [m] (a leader's positions enter
            the rule shifted by it).
        offset_m: the AV's position in its frame minus the AV's own [m].
    """

    present: bool
    brake_limit_mps2: float
    length_shift_m: float
    offset_m: float


class GapProof:
    """Which gaps of which scenarios no AV trajectory can take (one cycle).

    Args:
        spec: the joint NLP's spec (the AV's bounds, the horizon).
        kind: the conflict kind (its rules).
        geometry: the stream's rule constants (the first HV's, as the NLP's rows).
        x0_a: the AV's position [m] and speed [m/s] now.
        fixed_xi: ``(N * substeps + 1, S, H)`` every HV's fixed positions [m].
        fixed_v: ``(N + 1, S, H)`` their speeds [m/s].
        hv_before: ``(N, S, H)`` HV ``i`` is still under ``pi_before`` at step ``k``.
        stream: the HVs from the stream's head to its tail.
        humans: per HV (scenario order), :class:`StreamHv`.
        feasibility_tol: violations up to this are accepted as feasible [m].
    """

    def __init__(
        self,
        spec: JointSpec,
        kind: ConflictKind,
        geometry: PairGeometry,
        x0_a: tuple[float, float],
        fixed_xi: np.ndarray,
        fixed_v: np.ndarray,
        hv_before: np.ndarray,
        stream: list[int],
        humans: list[StreamHv],
        feasibility_tol: float,
    ) -> None:
        self.spec = spec
        self._behind = kind.rule(geometry, BEHIND, None)
        self._ahead = kind.rule(geometry, AHEAD, None)
        self._fixed_xi, self._fixed_v, self._hv_before = fixed_xi, fixed_v, hv_before
        self._stream, self._humans = stream, humans
        self._tol = feasibility_tol + _ROUNDING_M
        n, m = spec.n_steps, spec.substeps
        taus = spec.dt_s * np.arange(1, m + 1) / m
        self._greedy = av_profile(spec, x0_a[0], x0_a[1], accelerate=True)
        self._greedy_at = self._greedy.positions(taus).ravel()  # (N * m,) SUMO steps 1..
        self._braking_at = (
            av_profile(spec, x0_a[0], x0_a[1], accelerate=False).positions(taus).ravel()
        )
        self._taus = taus
        self._n, self._m = n, m
        self._cache: dict[tuple[int, int], str | None] = {}

    def reason(self, column: int, option: tuple[int, ...]) -> str | None:
        """Why the gap ``option[0]`` is infeasible in scenario ``column`` (``None``: not
        proven)."""
        gap = option[0]
        key = (column, gap)
        if key not in self._cache:
            self._cache[key] = self._prove(column, gap)
        return self._cache[key]

    def _prove(self, s: int, gap: int) -> str | None:
        tol, margin = self._tol, SAFETY_MARGIN_M
        if gap > 0 and self._behind is not None:
            leader = self._stream[gap - 1]
            hv = self._humans[leader]
            if hv.present:
                xi_l = self._fixed_xi[1:, s, leader] - hv.length_shift_m
                upper = self._behind.av_bounds(xi_l, tol, margin)[1]
                violated = self._braking_at > upper
                if violated.any():
                    return f"cannot stay behind HV {leader} ({self._when(violated)})"
        if gap < len(self._stream) and self._ahead is not None:
            follower = self._stream[gap]
            hv = self._humans[follower]
            if hv.present:
                xi_r = self._follower_lower_bound(s, follower, hv)
                lower = self._ahead.av_bounds(xi_r[1:], tol, margin)[0] - hv.offset_m
                violated = self._greedy_at < lower
                if violated.any():
                    return f"cannot be ahead of HV {follower} ({self._when(violated)})"
        return None

    def _when(self, violated: np.ndarray) -> str:
        row = int(np.argmax(violated)) + 1
        return f"at t+{row * self.spec.dt_s / self._m:.1f} s"

    def _follower_lower_bound(self, s: int, i: int, hv: StreamHv) -> np.ndarray:
        """The follower's positions at every SUMO step [m], a lower bound whatever the AV
        does: its fixed trajectory until the AV could first lead it, then braking at its
        courtesy limit (no reversing)."""
        n, m, dt = self._n, self._m, self.spec.dt_s
        xi_sub = self._fixed_xi[:, s, i]
        xi_steps = xi_sub[::m]
        v_steps = self._fixed_v[:, s, i]
        greedy = self._greedy.xi[:n] + hv.offset_m
        could_lead = (greedy >= xi_steps[:n]) & (self._hv_before[:, s, i] < 0.5)
        hits = np.nonzero(could_lead)[0]
        if not hits.size:
            return xi_sub
        k0 = int(hits[0])
        out = xi_sub.copy()
        # the braking on Python floats, its positions within the steps by the one
        # profile helper (the same operations per element as step by step)
        xi_k, v_k = float(xi_steps[k0]), float(v_steps[k0])
        xi, v, u = [xi_k], [v_k], []
        for _ in range(k0, n):
            u.append(max(-hv.brake_limit_mps2, -v_k / dt))
            xi_k, v_k = step(xi_k, v_k, u[-1], dt)
            xi.append(xi_k)
            v.append(v_k)
        braking = Profile(np.array(xi), np.array(v), np.array(u))
        out[k0 * m + 1 : n * m + 1] = braking.positions(self._taus).ravel()
        return out


class CrossingProof:
    """Which order options of which scenarios no AV trajectory satisfies, at crossings
    (one cycle; every HV's trajectory fixed by the parameters).

    Args:
        spec: the joint NLP's spec.
        kind: the conflict kind (its rules).
        x0_a: the AV's position [m] and speed [m/s] now.
        fixed_xi: ``(N * substeps + 1, S, H)`` every HV's fixed positions [m].
        present: per HV, on the network (else its rows are off).
        tube_early: ``(N * substeps + 1, H)`` the tube the rows add ahead [m] (``None``: 0).
        tube_late: the same behind [m] (``None``: 0).
        feasibility_tol: violations up to this are accepted as feasible [m].
    """

    def __init__(
        self,
        spec: JointSpec,
        kind: ConflictKind,
        x0_a: tuple[float, float],
        fixed_xi: np.ndarray,
        present: list[bool],
        tube_early: np.ndarray | None,
        tube_late: np.ndarray | None,
        feasibility_tol: float,
    ) -> None:
        self.spec = spec
        self._kind = kind
        self._fixed_xi = fixed_xi
        self._present = present
        zeros = np.zeros((fixed_xi.shape[0], len(present)))
        self._tube = {
            AHEAD: zeros if tube_early is None else tube_early,
            BEHIND: zeros if tube_late is None else -tube_late,
        }
        self._tol = feasibility_tol + _ROUNDING_M
        m = spec.substeps
        taus = spec.dt_s * np.arange(1, m + 1) / m
        greedy = av_profile(spec, x0_a[0], x0_a[1], accelerate=True)
        braking = av_profile(spec, x0_a[0], x0_a[1], accelerate=False)
        self._greedy_at = greedy.positions(taus).ravel()
        self._braking_at = braking.positions(taus).ravel()
        v_end = float(braking.v[spec.n_steps])
        # the nearest stopping point any AV trajectory can have at the horizon's end
        self._stop_end = float(braking.xi[spec.n_steps]) + v_end * v_end / (
            2.0 * spec.comfort_brake_mps2
        )
        self._m = m
        self._cache: dict[tuple[int, int, int], str | None] = {}

    def reason(self, column: int, option: tuple[int, ...]) -> str | None:
        """Why ``option`` (per HV 1: the AV ahead, 0: behind) is infeasible in scenario
        ``column`` (``None``: not proven)."""
        for i, ahead in enumerate(option):
            if not self._present[i]:
                continue
            key = (column, i, ahead)
            if key not in self._cache:
                self._cache[key] = self._prove(column, i, AHEAD if ahead else BEHIND)
            if self._cache[key] is not None:
                return self._cache[key]
        return None

    def _prove(self, s: int, i: int, order: str) -> str | None:
        human = self.spec.humans[i]
        rule = self._kind.rule(human.geometry, order, None)
        if rule is None:
            return None
        tol, margin = self._tol, SAFETY_MARGIN_M
        xi_t = self._fixed_xi[:, s, i] + self._tube[order][:, i]
        lower, upper = rule.av_bounds(xi_t[1:], tol, margin)
        offset = human.ego_offset_m
        for violated, what in (
            (self._greedy_at + offset < lower, "cannot be ahead of"),
            (self._braking_at + offset > upper, "cannot stay behind"),
        ):
            if violated.any():
                row = int(np.argmax(violated)) + 1
                return f"{what} HV {i} at t+{row * self.spec.dt_s / self._m:.1f} s"
        if self._stop_end + offset > rule.terminal_bound(float(xi_t[-1]), tol, margin):
            return f"cannot stop before HV {i}'s conflict in time"
        return None
