"""The Ipopt wrapper: one options set, one result type, never an exception on failure."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

#: Ipopt return statuses accepted as a solution.
SUCCESS_STATUSES = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})


@dataclass(frozen=True)
class SolverSettings:
    """Ipopt settings of the tree problems.

    Attributes:
        max_iter: iteration limit per solve.
        tol: Ipopt's convergence tolerance.
        acceptable_tol: tolerance of an "acceptable" solution.
        max_cpu_time_s: wall limit per solve [s].
        feasibility_tol: a solution whose constraints are violated by more than this is
            rejected, whatever Ipopt says [m, m/s].

    The planner warm-starts the primal point (the previous solution's inputs, shifted and
    rolled out); Ipopt's dual warm start (``warm_start_init_point``) with the previous
    multipliers changed the iteration count by under 10 % in closed-loop runs, so it is
    not used.
    """

    max_iter: int = 100
    tol: float = 1e-6
    acceptable_tol: float = 1e-4
    max_cpu_time_s: float = 5.0
    feasibility_tol: float = 1e-4

    def ipopt_options(self) -> dict[str, Any]:
        """``nlpsol`` options."""
        options: dict[str, Any] = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.mu_strategy": "adaptive",
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.acceptable_tol": self.acceptable_tol,
            "ipopt.max_cpu_time": self.max_cpu_time_s,
        }
        return options


@dataclass(frozen=True)
class NlpResult:
    """One solve.

    Attributes:
        status: Ipopt's return status (or ``Constraint_Violation`` when rejected after).
        success: the solution is usable.
        x: primal solution.
        f: objective value.
        lam_x: bound multipliers.
        lam_g: constraint multipliers.
        iterations: Ipopt iterations.
        solve_ms: wall time [ms].
        violation: largest constraint violation [m, m/s] (``nan`` if not checked).
    """

    status: str
    success: bool
    x: np.ndarray
    f: float
    lam_x: np.ndarray
    lam_g: np.ndarray
    iterations: int
    solve_ms: float
    violation: float = float("nan")

    def checked(self, violation: float, tolerance: float) -> NlpResult:
        """This result with its constraint violation, rejected above ``tolerance``."""
        if violation > tolerance:
            return replace(self, violation=violation, success=False, status="Constraint_Violation")
        return replace(self, violation=violation)


def make_solver(name: str, nlp: dict[str, ca.SX], settings: SolverSettings) -> ca.Function:
    """An Ipopt ``nlpsol`` for the NLP ``{x, p, f, g}``."""
    return ca.nlpsol(name, "ipopt", nlp, settings.ipopt_options())


def solve(
    solver: ca.Function,
    x0: np.ndarray,
    p: np.ndarray,
    lbx: np.ndarray,
    ubx: np.ndarray,
    lbg: np.ndarray,
    ubg: np.ndarray,
    lam_x0: np.ndarray | None = None,
    lam_g0: np.ndarray | None = None,
) -> NlpResult:
    """Run the solver; a failure is a result with ``success=False``, not an exception."""
    args: dict[str, Any] = {"x0": x0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    if lam_x0 is not None and lam_g0 is not None:
        args["lam_x0"] = lam_x0
        args["lam_g0"] = lam_g0
    start = time.perf_counter()
    try:
        out = solver(**args)
    except RuntimeError as err:  # CasADi raises on evaluation errors (NaN in a function)
        elapsed = (time.perf_counter() - start) * 1e3
        nan = np.full(len(x0), np.nan)
        return NlpResult(f"Error: {err}".splitlines()[0], False, nan, np.inf, nan, nan, 0, elapsed)
    elapsed = (time.perf_counter() - start) * 1e3
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    x = np.asarray(out["x"]).ravel()
    f = float(out["f"])
    success = status in SUCCESS_STATUSES and bool(np.all(np.isfinite(x))) and np.isfinite(f)
    return NlpResult(
        status=status,
        success=success,
        x=x,
        f=f,
        lam_x=np.asarray(out["lam_x"]).ravel(),
        lam_g=np.asarray(out["lam_g"]).ravel(),
        iterations=int(stats.get("iter_count", 0)),
        solve_ms=elapsed,
    )
