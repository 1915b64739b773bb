"""The declarative safety rule of a conflict, and everything derived from it.

Positions are ``xi = s - s_conflict`` along each vehicle's own route. A kind states, per
order and branch, one :class:`YieldRule`: *the yielding vehicle keeps ``behind_m``
before its conflict point, or a clearance holds*,

``g = min(xi_Y + behind_m, clearance) <= 0``,

where the clearance is linear in the positions and has one of two shapes:

- :class:`Behind` (shared lane): the yielder's front stays ``distance_m`` behind the
  other's rear, ``xi_Y - (xi_O - L_O - d) <= 0``. Since ``min(a, a - b) = a - max(0, b)``
  this is the paper's ``xi_Y <= fmax(0, xi_O - L_O - d)``;
- :class:`Cleared` (crossing zone): the other has left its zone, ``Z_O + L_O - xi_O <= 0``;
- none (a stop line): ``xi_Y + behind_m <= 0``.

With ``terminal`` the rule also holds at the horizon's end with the AV's comfortable
stopping point ``xi_A + v_A^2 / (2 b)`` in place of its position (the AV can still stop
where it must wait). Every consumer derives from this one statement:

- the NLP's rows and the benchmark's ``Opti`` rows: :meth:`YieldRule.row`;
- the pruning's bounds on the AV's position given the HV's: :meth:`YieldRule.av_bounds`
  and :meth:`YieldRule.terminal_bound`;
- the closed-loop gap [m] (negative: a collision; the safety distances ``d`` and
  ``behind_m`` are not part of it): :meth:`YieldRule.gap_m`, :func:`pair_gap_m`.

The derived expressions keep the floating-point operations of the hand-written forms
they replace, so the numbers are the same bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from ..models.sym import fmax, fmin, if_else

AHEAD = "ahead"
"""Order: the AV passes the conflict first (the HV yields)."""
BEHIND = "behind"
"""Order: the HV passes first (the AV yields)."""
NO_ORDER = "none"
"""Order of a conflict without another vehicle (a traffic light)."""

#: A position bound that does not bind [m].
FREE_M = 1.0e4


class Vehicle(Enum):
    """Which vehicle of the pair."""

    AV = "av"
    HV = "hv"


@dataclass(frozen=True)
class Behind:
    """Clearance on a shared lane: the yielder's front ``distance_m`` behind the other's rear.

    Attributes:
        length_m: the other vehicle's length ``L_O`` [m].
        distance_m: the kept bumper distance ``d`` [m].
    """

    length_m: float
    distance_m: float

    def bound(self, xi_other: Any) -> Any:
        """The yielder's largest position, ``xi_O - L_O - d`` [m]."""
        return xi_other - self.length_m - self.distance_m


@dataclass(frozen=True)
class Cleared:
    """Clearance of a crossing zone: the other vehicle has left it, ``xi_O >= Z_O + L_O``.

    Attributes:
        zone_m: the zone's length along the other's route ``Z_O`` [m].
        length_m: the other vehicle's length ``L_O`` [m].
    """

    zone_m: float
    length_m: float

    def to_clear(self, xi_other: Any) -> Any:
        """``Z_O + L_O - xi_O`` [m] (``<= 0``: cleared)."""
        return self.zone_m + self.length_m - xi_other


@dataclass(frozen=True)
class YieldRule:
    """``min(xi_Y + behind_m, clearance) <= 0`` (see the module docstring).

    Attributes:
        yielder: the vehicle that waits.
        behind_m: it keeps this far before its conflict point (a stop line's offset) [m].
        clearance: the alternative that lets it pass (``None``: it always waits).
        terminal: the rule also holds at the horizon's end on the AV's comfortable
            stopping point (only for the AV yielding).
    """

    yielder: Vehicle
    behind_m: float = 0.0
    clearance: Behind | Cleared | None = None
    terminal: bool = False

    def __post_init__(self) -> None:
        if self.terminal and self.yielder is not Vehicle.AV:
            raise ValueError("a terminal stopping condition needs the AV as the yielder")

    def _roles(self, xi_a: Any, xi_h: Any) -> tuple[Any, Any]:
        return (xi_a, xi_h) if self.yielder is Vehicle.AV else (xi_h, xi_a)

    def _line(self, xi_y: Any) -> Any:
        return xi_y + self.behind_m if self.behind_m else xi_y

    # -- the constraint row -------------------------------------------------------------
    def row(self, xi_a: Any, xi_h: Any, fixed_margin: float | None = None) -> Any:
        """The ``<= 0`` expression at one instant, on floats or CasADi symbols.

        Args:
            xi_a: the AV's position [m].
            xi_h: the HV's position [m] (ignored without a clearance).
            fixed_margin: where the HV's trajectory is fixed by the parameters (it does
                not react to the AV), the row's margin (the row is ``g + margin <= 0``):
                the disjunction is then decided on the HV's side with ``if_else``, a row
                with the same feasible set that is linear in the AV's position, so a
                linearisation never sees the flat piece.
        """
        xi_y, xi_o = self._roles(xi_a, xi_h)
        line = self._line(xi_y)
        clearance = self.clearance
        if clearance is None:
            return line
        hv_yields = self.yielder is Vehicle.HV
        if isinstance(clearance, Behind):
            bound = clearance.bound(xi_o)
            if fixed_margin is not None and hv_yields:
                return if_else(line + fixed_margin <= 0.0, line, xi_y - bound)
            return xi_y - fmax(-self.behind_m if self.behind_m else 0.0, bound)
        to_clear = clearance.to_clear(xi_o)
        if fixed_margin is not None:
            if hv_yields:
                return if_else(line + fixed_margin <= 0.0, line, to_clear)
            return if_else(to_clear + fixed_margin <= 0.0, to_clear, line)
        return fmin(line, to_clear)

    def terminal_row(
        self,
        xi_a: Any,
        v_a: Any,
        xi_h: Any,
        comfort_brake_mps2: float,
        fixed_margin: float | None = None,
    ) -> Any:
        """The rule on the AV's stopping point at the horizon's end (``None``: no row).

        ``xi_A + v_A^2 / (2 b)`` with the comfortable braking ``b`` in place of ``xi_A``.
        Without it the cheapest plan reaches the line at speed at the end of the horizon
        and the next cycle is infeasible.
        """
        if not self.terminal:
            return None
        stopping_m = v_a * v_a / (2.0 * comfort_brake_mps2)
        return self.row(xi_a + stopping_m, xi_h, fixed_margin)

    # -- bounds on the AV's position --------------------------------------------------
    def av_bounds(
        self, xi_h: np.ndarray, tol: float, margin: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` on the AV's position from ``row + margin <= tol`` [m].

        Exact given the HV's positions ``xi_h`` (any shape; the bounds have its shape):
        an AV yielder gets upper bounds, an HV yielder lower ones (``+-FREE_M``: none).
        """
        xi_h = np.asarray(xi_h, dtype=float)
        free_lower = np.full(xi_h.shape, -FREE_M)
        free_upper = np.full(xi_h.shape, FREE_M)
        clearance = self.clearance
        if self.yielder is Vehicle.AV:
            if clearance is None:
                return free_lower, np.full(xi_h.shape, tol - margin - self.behind_m)
            if isinstance(clearance, Behind):
                line = -self.behind_m if self.behind_m else 0.0
                return free_lower, np.maximum(line, clearance.bound(xi_h)) + tol - margin
            cleared = clearance.to_clear(xi_h) + margin <= tol
            return free_lower, np.where(cleared, FREE_M, tol - margin - self.behind_m)
        waits = self._line(xi_h) + margin <= tol
        if isinstance(clearance, Behind):
            needed = xi_h + margin - tol + clearance.length_m + clearance.distance_m
        elif isinstance(clearance, Cleared):
            needed = np.full(xi_h.shape, clearance.zone_m + clearance.length_m + margin - tol)
        else:
            raise ValueError("an HV that always waits puts no bound on the AV")
        return np.where(waits, -FREE_M, needed), free_upper

    def terminal_bound(self, xi_h: float, tol: float, margin: float) -> float:
        """Upper bound on ``xi_A + v_A^2 / (2 b)`` at the horizon's end [m] (``FREE_M``: none)."""
        if not self.terminal:
            return FREE_M
        return float(self.av_bounds(np.asarray(xi_h, dtype=float), tol, margin)[1])

    # -- the closed-loop gap ------------------------------------------------------------
    def gap_m(self, xi_a: float, xi_h: float) -> float | None:
        """The pair's gap under this order [m] (< 0: a collision), ``None``: not in effect.

        Shared lane: once the follower's front is on it (``xi_Y >= 0``), the bumper gap
        ``xi_O - L_O - xi_Y``; the order is the vehicles' actual order (the AV leads when
        ``xi_A >= xi_H``). Crossing zone: the larger of the yielder's distance before
        the zone and the other's past it. A stop line has no gap.
        """
        clearance = self.clearance
        xi_y, xi_o = self._roles(xi_a, xi_h)
        if isinstance(clearance, Behind):
            av_leads = xi_a >= xi_h
            if av_leads == (self.yielder is Vehicle.AV) or xi_y < 0.0:
                return None
            return xi_o - clearance.length_m - xi_y
        if isinstance(clearance, Cleared):
            return max(-xi_y, xi_o - clearance.length_m - clearance.zone_m)
        return None


def pair_gap_m(rules: Iterable[YieldRule | None], xi_a: float, xi_h: float) -> float | None:
    """The pair's gap [m]: the largest over the orders' rules in effect (``None``: none)."""
    gaps = [g for r in rules if r is not None for g in [r.gap_m(xi_a, xi_h)] if g is not None]
    return max(gaps) if gaps else None
