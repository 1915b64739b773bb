"""The NLP solvers of the tree problems: one settings type, one result type, no exceptions.

Two routes solve the same NLP (:class:`~.problem.TreeProblem`):

- ``sqp`` (default): CasADi's ``sqpmethod`` with a Gauss-Newton Hessian (the Hessian of
  the quadratic stage costs, weighted by the branch probabilities at the current point,
  plus the convex terminal rows' curvature) and HPIPM, a Riccati-based interior-point
  QP solver that exploits the stage structure of the problem. Warm-started from last
  cycle's solution it converges in one to three QPs. Its solution is accepted only if
  ``sqpmethod`` reports success *and* the point passes our own feasibility check;
  otherwise the planner tries its next guess and finally Ipopt. ``sqp_quick`` is the
  same with a short iteration limit, for tries that may not work out.
- ``ipopt``: Ipopt (MUMPS), with an adaptive barrier and a small initial barrier
  parameter; robust from any initial guess, an order of magnitude slower per solve (and
  the better route when decision-model probabilities couple the horizon).

Measured and not chosen (see the benchmark's report): Ipopt's MUMPS factorisation costs
1.5 ms per iteration at the merge's size, so no Ipopt set-up gets a three-branch cycle
below ~20 ms; FATROP (in CasADi's wheel) needs ~15 interior-point iterations of 0.6 ms
where warm SQP needs one or two QPs; ``qrqp`` is a dense active-set method, 20 ms per QP
here; function evaluation is under 10 % of a solve, so JIT compilation would not pay.

Every solve stops at the planning cycle's deadline (:func:`set_wall_deadline`): a callback
after each Ipopt iteration (~1.5 ms at the merge's size) and after each SQP iteration
(one QP, ~2 ms) ends it with ``User_Requested_Stop`` once the monotonic clock passes the
deadline, so no solve overruns the cycle's budget by more than one iteration. Without a
deadline (``inf``) the callback answers "go on" and changes nothing.

The HPIPM QPs and the SQP steps stop at tolerances well below what the plan needs
(first input 1e-3 m/s^2, cost 1e-4 relative; the benchmark checks both against a
tight-tolerance Ipopt solution of every recorded problem).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from .numeric import NumericFunction

#: Ipopt return statuses accepted as a solution.
SUCCESS_STATUSES = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})

#: Ipopt's status when the deadline stopped it (:func:`set_wall_deadline`).
STOPPED_STATUS = "User_Requested_Stop"

SQP = "sqp"
#: The SQP route with the short iteration limit (a first try from a guess that may fail).
SQP_QUICK = "sqp_quick"
IPOPT = "ipopt"


@dataclass(frozen=True)
class SolverSettings:
    """Settings of the tree problems' solvers.

    Attributes:
        method: ``sqp`` (SQP with HPIPM first, Ipopt when it fails) or ``ipopt`` (Ipopt
            only).
        max_iter: Ipopt's iteration limit per solve (it solves the planner's problems from
            a warm start in 10 to 30 iterations; a problem it has not solved by then
            rarely solves at all).
        tol: Ipopt's convergence tolerance.
        acceptable_tol: tolerance of an Ipopt "acceptable" solution.
        max_cpu_time_s: wall limit per Ipopt solve [s].
        mu_init: Ipopt's initial barrier parameter (small: the guesses are good).
        feasibility_tol: a solution whose constraints are violated by more than this is
            rejected, whatever the solver says [m, m/s].
        sqp_max_iter: SQP iteration limit (each iteration one QP).
        sqp_quick_iter: SQP iteration limit of a first try from a guess that may not work
            out (warm-started SQP converges in one to three iterations when it does).
        sqp_tol_pr: SQP primal feasibility tolerance [m, m/s].
        sqp_tol_du: SQP stationarity tolerance (infinity norm of the Lagrangian's
            gradient).
        hpipm_mode: HPIPM's preset (``speed_abs``, ``speed``, ``balance``, ``robust``):
            ``speed`` gives the same answers as ``balance`` on every recorded benchmark
            problem and takes 15-35 % less time (``speed_abs`` changes answers).
        hpipm_iter_max: HPIPM's iteration limit per QP.
        joint_hpipm_iter_max: the same for the joint tree's QPs (several HVs). Its
            largest QPs (8 stream scenarios, 40 states per stage) take 30-55 ms when
            HPIPM converges; a hard one ran to the limit of 60 in one step of 183 ms,
            past the whole budget, in an SQP that failed anyway (``traffic_density``,
            Robust, 4 HVs, seed 8). At 20: 65 ms there, and the same results on the
            other 40 recorded 8-scenario solves and 60 recorded 4-scenario crossing
            solves (HPIPM converges well within 20).
        joint_sqp_line_search_iter: the joint tree's SQP (several HVs) takes full steps
            (``0``) or backtracks up to this many times (CasADi's default is 3). Its
            crossing problems are QPs but for the terminal rows, and at a start that is
            already the optimum the merit function cannot decrease: every backtrack
            fails, the multipliers move by a fraction per iteration and the solve ran
            to its 12-iteration limit with a step of 1e-7 (an 8-scenario iteration is
            20-45 ms). Full steps converge there in one iteration, and both recorded
            multi-HV episodes' exhaustive replays give the same answer on every cycle
            (200 cycles; ``benchmarks/problems``). The one-HV problems keep CasADi's
            line search (full steps there changed an answer of ``merge_keep_study``'s
            exhaustive replay; docs/benchmark.md).
        rescue_every_combination: Ipopt also for the contenders SQP could not solve once
            another combination of the cycle has solved, after the SQP pass and only
            while a contender's bound is below the cycle's best cost (on by default: off,
            Ipopt rescues only last cycle's best combination, and in the merge study a
            cheaper combination that only Ipopt solves was missed, an episode's cost
            1.13 became 25.9; measured cost of the rescue in the README). Without any
            solved combination the contenders always get the rescue.
        warm_start_duals: SQP from last cycle's solution starts from its multipliers too.
        unnudged_start: on the whole tree, a combination solved from last cycle's
            solution nudged forward (an "ahead" in it) is also solved from the plain
            shift, and the cheaper solution kept (two local minima of one sampled
            disjunction; off: the nudged start only, as up to commit 0a98ec0).
        drop_equivalent: once the branch is known, combinations none of whose rows can
            bind for any AV input (both vehicles past a crossing) are one problem, solved
            once (off: each solved, as up to commit 0a98ec0).
        rescue_share: with a finite deadline and a plan already in hand, the expensive
            tries — the Ipopt rescues and a first cycle's long SQP pass — get this
            fraction of the deadline, counted from the first of them in the cycle (after
            the SQP pass), and are stopped at its end: they are improvements, not needs,
            and on the recorded merge problems the rescues that ran past it failed
            (``Maximum_Iterations_Exceeded``) in the exhaustive search too. (Counted
            from the cycle's start, the SQP pass of 31-39 ms left them nothing on the
            merge study's hard cycles.) Without a plan in hand they may use the whole
            budget. No effect with ``deadline_ms = inf``.
        unpromising_share: with a finite deadline and a plan in hand, a contender that is
            *unpromising* — SQP could not solve it last cycle, or its cost last cycle
            exceeded the plan in hand's by more than ``promising_margin`` — is tried
            (and its bound computed) only until this fraction of the deadline has passed
            since the cycle's start, and stopped then (its iterate kept as next cycle's
            guess): with a plan in hand early, the cycle's tail does not grow with the
            host's slowness. On the recorded merge problems the cycles before the HV
            decides spent 45-90 ms on two such contenders (the AV ahead of the keep and
            the slow HV, 1.3-4 times the winner's cost, or failing) at every cycle (README
            "The deadline"). ``1``: no such limit (as up to this setting). No effect with
            ``deadline_ms = inf``.
        promising_margin: see ``unpromising_share`` (relative).
    """

    method: str = SQP
    max_iter: int = 40
    tol: float = 1e-6
    acceptable_tol: float = 1e-4
    max_cpu_time_s: float = 5.0
    mu_init: float = 1e-2
    feasibility_tol: float = 1e-4
    sqp_max_iter: int = 12
    sqp_quick_iter: int = 5
    sqp_tol_pr: float = 1e-8
    sqp_tol_du: float = 1e-7
    hpipm_mode: str = "speed"
    hpipm_iter_max: int = 60
    joint_hpipm_iter_max: int = 20
    joint_sqp_line_search_iter: int = 0
    rescue_every_combination: bool = True
    warm_start_duals: bool = True
    rescue_share: float = 0.3
    unpromising_share: float = 0.3
    promising_margin: float = 0.25
    unnudged_start: bool = True
    drop_equivalent: bool = True

    def __post_init__(self) -> None:
        if self.method not in (SQP, IPOPT):
            raise ValueError(f"solver method '{self.method}' is not '{SQP}' or '{IPOPT}'")
        if not 0.0 < self.rescue_share <= 1.0:
            raise ValueError(f"rescue_share {self.rescue_share} is not in (0, 1]")
        if not 0.0 < self.unpromising_share <= 1.0:
            raise ValueError(f"unpromising_share {self.unpromising_share} is not in (0, 1]")
        if not self.promising_margin >= 0.0:
            raise ValueError(f"promising_margin {self.promising_margin} is not >= 0")
        if self.joint_sqp_line_search_iter < 0:
            raise ValueError(
                f"joint_sqp_line_search_iter {self.joint_sqp_line_search_iter} is negative"
            )
        for name in ("hpipm_iter_max", "joint_hpipm_iter_max"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} {getattr(self, name)} is not a positive iteration limit")

    def for_problems(self) -> SolverSettings:
        """These settings with the planner's search options at their defaults.

        A tree problem (its NLP, its solvers and their feasibility check) depends only
        on the solver options; the search options (``rescue_every_combination``,
        ``warm_start_duals``, ``rescue_share``, ``unpromising_share``,
        ``promising_margin``, ``unnudged_start``, ``drop_equivalent``)
        are the planner's. Problems are built per these settings, so planners that
        differ only in their search share them.
        """
        default = SolverSettings()
        return replace(
            self,
            rescue_every_combination=default.rescue_every_combination,
            warm_start_duals=default.warm_start_duals,
            rescue_share=default.rescue_share,
            unpromising_share=default.unpromising_share,
            promising_margin=default.promising_margin,
            unnudged_start=default.unnudged_start,
            drop_equivalent=default.drop_equivalent,
        )

    def ipopt_options(self) -> dict[str, Any]:
        """``nlpsol`` options of the Ipopt route."""
        return {
            "print_time": False,
            "error_on_fail": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.mu_strategy": "adaptive",
            "ipopt.mu_init": self.mu_init,
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.acceptable_tol": self.acceptable_tol,
            "ipopt.max_cpu_time": self.max_cpu_time_s,
        }

    def sqp_options(
        self,
        structure: tuple[list[int], list[int], list[int]],
        hessian: ca.Function,
        quick: bool = False,
        line_search_iter: int | None = None,
        hpipm_iter_max: int | None = None,
    ) -> dict[str, Any]:
        """``nlpsol`` options of the SQP route.

        Args:
            structure: ``(nx, nu, ng)`` per stage ``0..N`` (HPIPM's OCP dimensions).
            hessian: the Gauss-Newton Hessian ``(x, p, lam_f, lam_g) -> H``.
            quick: with the short iteration limit.
            line_search_iter: backtracking steps per iteration (``None``: CasADi's
                default).
            hpipm_iter_max: HPIPM's iteration limit (``None``: ``self.hpipm_iter_max``).
        """
        nx, nu, ng = structure
        line_search = {} if line_search_iter is None else {"max_iter_ls": line_search_iter}
        return {
            **line_search,
            "print_time": False,
            "error_on_fail": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "max_iter": self.sqp_quick_iter if quick else self.sqp_max_iter,
            "tol_pr": self.sqp_tol_pr,
            "tol_du": self.sqp_tol_du,
            "hess_lag": hessian,
            "qpsol": "hpipm",
            "qpsol_options": {
                "N": len(nx) - 1,
                "nx": nx,
                "nu": nu,
                "ng": ng,
                "error_on_fail": False,
                # HPIPM bounds every variable; "infinite" bounds of 1e8 stall its
                # convergence, 1e5 is far beyond any state here and beyond the relaxed
                # rows' 1e4 offset.
                "inf": 1e5,
                "hpipm": {
                    "mode": self.hpipm_mode,
                    "iter_max": self.hpipm_iter_max if hpipm_iter_max is None else hpipm_iter_max,
                },
            },
        }


@dataclass(frozen=True)
class NlpResult:
    """One solve.

    Attributes:
        status: the solver's return status (or ``Constraint_Violation`` when rejected).
        success: the solution is usable.
        x: primal solution.
        f: objective value.
        lam_x: bound multipliers.
        lam_g: constraint multipliers.
        iterations: solver iterations (SQP: QPs solved).
        solve_ms: wall time [ms].
        method: the route that produced it (``sqp`` / ``ipopt``).
        violation: largest constraint violation [m, m/s] (``nan`` if not checked).
        longest_step_ms: the solve's longest stretch without a deadline check [ms]: from
            its start to the first iteration callback (Ipopt's set-up), between two
            callbacks (one SQP step: QP and line search; one Ipopt iteration), or from
            the last one to the return (``nan``: not measured). A solve started with
            less time left than this may end that much past its deadline.
    """

    status: str
    success: bool
    x: np.ndarray
    f: float
    lam_x: np.ndarray
    lam_g: np.ndarray
    iterations: int
    solve_ms: float
    method: str = IPOPT
    violation: float = float("nan")
    longest_step_ms: float = float("nan")

    def checked(self, violation: float, tolerance: float) -> NlpResult:
        """This result with its constraint violation, rejected above ``tolerance``."""
        if violation > tolerance:
            return replace(self, violation=violation, success=False, status="Constraint_Violation")
        return replace(self, violation=violation)


#: ``time.perf_counter()`` [s] after which a running Ipopt solve stops (``inf``: never).
_wall_deadline = [math.inf]
#: The deadline callbacks of the Ipopt solvers (CasADi does not keep them alive).
_callbacks: list[ca.Callback] = []
#: The solve in flight's step clock: ``time.perf_counter()`` at its start or its last
#: iteration callback [s], and its longest step so far [s] (:attr:`NlpResult.longest_step_ms`).
_step_clock = [0.0, 0.0]


def set_wall_deadline(t_s: float) -> None:
    """Stop every Ipopt solve after ``time.perf_counter()`` reaches ``t_s`` [s] (``inf``:
    never; the planner sets it for a cycle and resets it to ``inf`` after)."""
    _wall_deadline[0] = t_s


class _DeadlineCallback(ca.Callback):
    """Ipopt's iteration callback: "stop" (1) once the wall deadline has passed."""

    def __init__(self, name: str, nx: int, ng: int, np_: int) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "f": 1, "lam_p": np_}
        self.construct(name, {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        size = self._sizes.get(ca.nlpsol_out(i))
        return ca.Sparsity(0, 0) if size is None else ca.Sparsity.dense(size, 1)

    def eval(self, arg: Any) -> list[int]:
        now = time.perf_counter()
        _step_clock[1] = max(_step_clock[1], now - _step_clock[0])
        _step_clock[0] = now
        return [int(now > _wall_deadline[0])]


def make_ipopt(name: str, nlp: dict[str, ca.SX], settings: SolverSettings) -> NumericFunction:
    """An Ipopt ``nlpsol`` for the NLP ``{x, p, f, g}`` (stopped at the wall deadline)."""
    callback = _DeadlineCallback(
        f"{name}_deadline", nlp["x"].numel(), nlp["g"].numel(), nlp["p"].numel()
    )
    _callbacks.append(callback)
    options = {**settings.ipopt_options(), "iteration_callback": callback}
    return NumericFunction(ca.nlpsol(name, "ipopt", nlp, options))


def make_sqp(
    name: str,
    nlp: dict[str, ca.SX],
    settings: SolverSettings,
    structure: tuple[list[int], list[int], list[int]],
    hessian: ca.Function,
    quick: bool = False,
    line_search_iter: int | None = None,
    hpipm_iter_max: int | None = None,
) -> NumericFunction:
    """An SQP (HPIPM) ``nlpsol`` for a stage-structured NLP ``{x, p, f, g}`` (stopped at the
    wall deadline, like Ipopt: ``sqpmethod`` asks the callback after each QP;
    ``line_search_iter``: :meth:`SolverSettings.sqp_options`)."""
    callback = _DeadlineCallback(
        f"{name}_deadline", nlp["x"].numel(), nlp["g"].numel(), nlp["p"].numel()
    )
    _callbacks.append(callback)
    options = {
        **settings.sqp_options(structure, hessian, quick, line_search_iter, hpipm_iter_max),
        "iteration_callback": callback,
    }
    return NumericFunction(ca.nlpsol(name, "sqpmethod", nlp, options))


def solve(
    solver: NumericFunction,
    method: str,
    x0: Any,
    p: Any,
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    lam_x0: Any | None = None,
    lam_g0: Any | None = None,
) -> NlpResult:
    """Run a solver; a failure is a result with ``success=False``, not an exception.

    Args:
        solver: an ``nlpsol`` (called on numpy arrays, :class:`~.numeric.NumericFunction`).
        method: ``sqp``, ``sqp_quick`` or ``ipopt`` (how to read its statistics).
        x0: primal guess.
        p: parameters.
        bounds: ``(lbx, ubx, lbg, ubg)``.
        lam_x0: bound multipliers guess (with ``lam_g0``; zeros if not given).
        lam_g0: constraint multipliers guess.
    """
    if not isinstance(solver, NumericFunction):  # a bare nlpsol would return DMs
        raise TypeError(f"solve() takes a NumericFunction, not {type(solver).__name__}")
    lbx, ubx, lbg, ubg = bounds
    zero_x = np.zeros(lbx.size) if lam_x0 is None else lam_x0
    zero_g = np.zeros(lbg.size) if lam_g0 is None else lam_g0
    start = time.perf_counter()
    _step_clock[:] = [start, 0.0]
    try:
        out = solver(x0, p, lbx, ubx, lbg, ubg, zero_x, zero_g)
    except RuntimeError as err:  # CasADi raises on evaluation errors (NaN in a function)
        elapsed = (time.perf_counter() - start) * 1e3
        nan = np.full(lbx.size, np.nan)
        status = f"Error: {err}".splitlines()[0]
        return NlpResult(status, False, nan, np.inf, nan, nan, 0, elapsed, method)
    end = time.perf_counter()
    elapsed = (end - start) * 1e3
    longest_ms = max(_step_clock[1], end - _step_clock[0]) * 1e3
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    x = out[0]
    f = float(out[1][0])
    is_sqp = method in (SQP, SQP_QUICK)
    converged = bool(stats.get("success")) if is_sqp else status in SUCCESS_STATUSES
    success = converged and bool(np.all(np.isfinite(x))) and np.isfinite(f)
    return NlpResult(
        status=status,
        success=success,
        x=x,
        f=f,
        lam_x=out[3],
        lam_g=out[4],
        iterations=int(stats.get("iter_count", 0)),
        solve_ms=elapsed,
        method=method,
        longest_step_ms=longest_ms,
    )
