"""The time budget of one planning cycle (``planner.deadline_ms``).

The planner checks the budget between solves, and every solve checks it after each of
its iterations (:func:`.solver.set_wall_deadline`: an Ipopt iteration, or one SQP step,
one HPIPM QP of ~2 ms). Before a solve the planner also asks whether the last measured
time of the same kind of solve still fits (:meth:`Budget.fits`). With an infinite
budget no clock is read and nothing changes: the exhaustive search of the planner
without a deadline, bit for bit. With a budget Python's cyclic garbage collector waits
for the cycle's end (:class:`collector_paused`).
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field

from .problem import Orders
from .solver import set_wall_deadline

#: ``status`` prefix of a combination the deadline left (partly) unsolved.
CUT = "cut"
#: What stopped a running solve, in its ``status`` (:func:`stopped_status`).
DEADLINE_STOP = "deadline stopped"
SHARE_STOP = "rescue share stopped"
UNPROMISING_STOP = "unpromising share stopped"
#: ``status`` of an unpromising contender its share left no room for.
UNPROMISING_CUT = "unpromising share"


class collector_paused:  # a context manager, named like contextlib.suppress
    """Python's cyclic garbage collector off for the block (a planning cycle with a
    deadline), back on at its very end if it was on: a full collection in a study's
    worker took 36-50 ms, inside a cycle that is a cycle that much past its deadline
    (measured in ``safety_traffic_flows``: a 141 ms cycle, 104 ms when the episode was
    replayed alone). The collector is switched back on as the block's last action, so a
    collection it then owes runs at the caller's next allocation, between cycles, in the
    rest of the planning period. Reference counting frees everything else as usual;
    nothing is computed differently.

    Args:
        active: pause it at all (``False``: the block runs as it is).
    """

    def __init__(self, active: bool = True) -> None:
        self._paused = active and gc.isenabled()

    def __enter__(self) -> None:
        if self._paused:
            gc.disable()

    def __exit__(self, *exc: object) -> None:
        if self._paused:
            gc.enable()


def stopped_status(method: str, iterations: int) -> str:
    """``status`` of a solve the deadline stopped: ``cut: deadline stopped <method> after
    <n> iterations`` (``rescue share stopped`` instead, where the share's end stopped it)."""
    return f"{CUT}: {DEADLINE_STOP} {method} after {iterations} iterations"


def stopped_method(status: str) -> str | None:
    """The route a stopped solve ran (``sqp``, ``sqp_quick``, ``ipopt``), ``None`` if the
    status is not a stopped solve's."""
    for stop in (DEADLINE_STOP, SHARE_STOP, UNPROMISING_STOP):
        prefix = f"{CUT}: {stop} "
        if status.startswith(prefix):
            return status[len(prefix) :].split(" ", 1)[0]
    return None


@dataclass
class Budget:
    """The clock of one cycle.

    Attributes:
        start_s: ``time.perf_counter()`` (monotonic) at the start of ``plan()`` [s].
        budget_ms: the time budget [ms] (``inf``: none).
        unsolved: the combinations the deadline left unsolved, in visiting order.
        end_ms: an earlier end for the work in progress [ms after the start] (``inf``:
            none; :meth:`ending`).
    """

    start_s: float
    budget_ms: float = math.inf
    unsolved: list[Orders] = field(default_factory=list)
    end_ms: float = math.inf

    def ending(self, end_ms: float) -> _Ending:
        """A block during which the budget ends at ``end_ms`` [ms after the start] if
        that is sooner, running solves included (:func:`.solver.set_wall_deadline`)."""
        return _Ending(self, end_ms)

    @property
    def finite(self) -> bool:
        """There is a budget at all."""
        return math.isfinite(self.budget_ms)

    def elapsed_ms(self) -> float:
        """Time since the start of the cycle [ms]."""
        return (time.perf_counter() - self.start_s) * 1e3

    def fits(self, expected_ms: float = 0.0, limit_ms: float | None = None) -> bool:
        """A step expected to take ``expected_ms`` [ms] ends within the budget (or within
        ``limit_ms`` [ms] of the cycle's start, when given and sooner).

        Always true with an infinite budget (no clock read).
        """
        if not self.finite:
            return True
        limit = min(self.budget_ms, self.end_ms)
        if limit_ms is not None:
            limit = min(limit, limit_ms)
        return self.elapsed_ms() + expected_ms < limit

    def wall_time_s(self, limit_ms: float | None = None) -> float:
        """``time.perf_counter()`` at the budget's end (or at ``limit_ms`` [ms] after the
        start, when given and sooner) [s]; ``inf`` without a budget."""
        if not self.finite:
            return math.inf
        limit = min(self.budget_ms, self.end_ms)
        if limit_ms is not None:
            limit = min(limit, limit_ms)
        return self.start_s + limit * 1e-3

    def cut(self, orders: Orders) -> None:
        """Record a combination the deadline leaves unsolved."""
        if orders not in self.unsolved:
            self.unsolved.append(orders)

    @property
    def was_cut(self) -> bool:
        """The deadline cut the search."""
        return bool(self.unsolved)

    def to_info(self) -> dict[str, object]:
        """The cycle's deadline fields of ``Plan.info`` (JSON-ready; ``inf`` as ``None``)."""
        return {
            "deadline_ms": self.budget_ms if self.finite else None,
            "deadline_cut": self.was_cut,
            "unsolved": [list(orders) for orders in self.unsolved],
            "budget_used_ms": self.elapsed_ms(),
        }


class _Ending:
    """:meth:`Budget.ending`'s block (a class: no generator to allocate at its exit)."""

    def __init__(self, budget: Budget, end_ms: float) -> None:
        self._budget = budget
        self._end_ms = end_ms
        self._outer_ms = budget.end_ms

    def __enter__(self) -> None:
        self._budget.end_ms = min(self._outer_ms, self._end_ms)
        set_wall_deadline(self._budget.wall_time_s())

    def __exit__(self, *exc: object) -> None:
        self._budget.end_ms = self._outer_ms
        set_wall_deadline(self._budget.wall_time_s())
