"""The typed pieces of one planning cycle: its data, the solver route, what each gave.

- :class:`Cycle`: the tree, the parameter values and the combinations of a cycle;
- :class:`SolverRoute`: which solvers a combination gets this cycle;
- :class:`CombinationRecord`: what happened to one combination (its line in
  ``Plan.info["combinations"]``);
- :class:`Solved`: a solved combination, the cycle's best so far.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from ...tree import ScenarioTree
    from .parameters import CycleParameters
    from .problem import Orders, Prediction
    from .solver import NlpResult


@dataclass(frozen=True)
class Cycle:
    """The data of one planning cycle shared by every order combination.

    Attributes:
        tree: the cycle's scenario tree.
        values: the parameter values of the tree problems.
        combinations: the order combinations that matter this cycle.
        human_present: the HV is observed.
        p: the packed parameter vector.
    """

    tree: ScenarioTree
    values: CycleParameters
    combinations: list[Orders]
    human_present: bool
    p: np.ndarray


class SolverRoute(Enum):
    """Which solvers a combination gets this cycle (see ``TreeMpcPlanner._attempts``)."""

    SQP_THEN_IPOPT = "sqp+ipopt"
    """SQP from every guess (short tries, then a long one), then the Ipopt rescue."""
    SQP = "sqp"
    """The SQP attempts only."""
    SQP_QUICK = "sqp_quick"
    """Short SQP tries only on the whole tree (a one-branch problem, cheap, gets the
    ``SQP`` route's tries)."""
    SQP_LONG = "sqp_long"
    """The long SQP from the last guess only: the second pass of a staged first cycle
    (finite budget), after every contender's short tries."""
    IPOPT = "ipopt"
    """Ipopt from the first guess only."""


#: ``method`` of a combination that was not solved (pruned or bounded).
NOT_SOLVED = "none"


@dataclass(frozen=True)
class CombinationRecord:
    """What happened to one order combination in a cycle.

    Attributes:
        orders: the combination.
        status: the solver's status, ``pruned: <reason>`` or ``bounded: <b> >= <best>``.
        cost: its objective when solved (``None``: not solved).
        iterations: solver iterations over its attempts.
        attempts: solves tried.
        solve_ms: their time [ms].
        method: the solver route of the last attempt (``none``: not solved).
    """

    orders: Orders
    status: str
    cost: float | None = None
    iterations: int = 0
    attempts: int = 0
    solve_ms: float = 0.0
    method: str = NOT_SOLVED

    def then(self, later: CombinationRecord) -> CombinationRecord:
        """This record after a second round of attempts (``later``): totals of both."""
        return replace(
            later,
            iterations=self.iterations + later.iterations,
            attempts=self.attempts + later.attempts,
            solve_ms=self.solve_ms + later.solve_ms,
        )

    def to_dict(self) -> dict[str, Any]:
        """Its line in ``Plan.info["combinations"]`` (JSON-ready)."""
        return {
            "orders": list(self.orders),
            "status": self.status,
            "cost": self.cost,
            "iterations": self.iterations,
            "attempts": self.attempts,
            "solve_ms": self.solve_ms,
            "method": self.method,
        }


@dataclass(frozen=True)
class Solved:
    """A solved combination.

    Attributes:
        orders: the combination.
        result: the solver's result.
        prediction: its trajectories, probabilities and costs.
    """

    orders: Orders
    result: NlpResult
    prediction: Prediction

    @property
    def cost(self) -> float:
        """Its objective."""
        return float(self.result.f)
