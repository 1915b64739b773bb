"""Which QP solver for the joint tree's SQP: HPIPM against CasADi's sparse QP solvers.

Replays the first cycles of a recorded multi-HV episode by the exhaustive search, keeps
every full SQP solve of the widest tree (8 scenarios on ``merge_stream``), and solves each
again from the same start with the same ``sqpmethod`` and another ``qpsol``. Prints per
solver the median and largest time per SQP iteration [ms], how many outcomes (success or
failure) agree with HPIPM's, and the largest difference of the first input [m/s^2]::

    PYTHONPATH=. python -m benchmarks.joint_qp_solvers --case merge_stream --cycles 20

Timing: run it with nothing else on the machine (measured 2026-12-24, calibration ~20 ms:
HPIPM 42 ms per iteration, OSQP 339, ProxQP 365; see docs/benchmark.md).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import casadi as ca
import numpy as np

from benchmarks.problems import load_cases
from sumo_branch.planners import make_planner
from sumo_branch.planners.mpc import joint_problem
from sumo_branch.planners.mpc.joint_problem import JointProblem
from sumo_branch.planners.mpc.numeric import NumericFunction
from sumo_branch.planners.mpc.solver import SQP, NlpResult, solve

#: The alternatives: ``qpsol`` plugin and its options (tolerances near HPIPM's answers).
ALTERNATIVES: dict[str, dict[str, Any]] = {
    "osqp": {
        "osqp": {
            "eps_abs": 1e-7,
            "eps_rel": 1e-7,
            "polish": True,
            "max_iter": 20000,
            "verbose": False,
        },
        "warm_start_primal": True,
    },
    "proxqp": {"proxqp": {"backend": "sparse", "eps_abs": 1e-8, "verbose": False}},
}


def captured_solves(
    case_prefix: str, cycles: int
) -> list[tuple[JointProblem, np.ndarray, np.ndarray, NlpResult]]:
    """The full SQP solves of the widest tree over the episode's first ``cycles``."""
    solves: list[tuple[JointProblem, np.ndarray, np.ndarray, NlpResult]] = []
    original = JointProblem.solve

    def spy(self: JointProblem, p: np.ndarray, x0: np.ndarray, method: str = SQP) -> NlpResult:
        result = original(self, p, x0, method)
        if method == SQP:
            solves.append((self, np.asarray(p), np.asarray(x0), result))
        return result

    joint_problem.JointProblem.solve = spy  # type: ignore[method-assign]
    try:
        case = next(c for c in load_cases(joint=True) if c.name.startswith(case_prefix))
        scenario = case.load_scenario().with_overrides(**{"planner.deadline_ms": math.inf})
        planner = make_planner("branch", scenario)
        for observation in case.observations[:cycles]:
            planner.plan(observation)
    finally:
        joint_problem.JointProblem.solve = original  # type: ignore[method-assign]
    widest = max(problem.spec.n_columns for problem, *_ in solves)
    return [s for s in solves if s[0].spec.n_columns == widest]


def sqp_with(problem: JointProblem, qpsol: str, options: dict[str, Any]) -> NumericFunction:
    """The problem's SQP route with another QP solver."""
    sqp = problem.settings.sqp_options(
        problem.structure,
        problem._hessian,
        line_search_iter=problem.settings.joint_sqp_line_search_iter,
    )
    sqp["qpsol"] = qpsol
    sqp["qpsol_options"] = {"error_on_fail": False, **options}
    return NumericFunction(ca.nlpsol(f"joint_{qpsol}", "sqpmethod", problem.nlp, sqp))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="merge_stream", help="recorded multi-HV case (prefix)")
    parser.add_argument("--cycles", type=int, default=20, help="first cycles replayed")
    parser.add_argument("--solves", type=int, default=12, help="captured solves re-solved")
    args = parser.parse_args(argv)
    solves = captured_solves(args.case, args.cycles)[: args.solves]
    problem = solves[0][0]
    print(f"{len(solves)} solves of {problem.spec.n_columns} scenarios, {problem.n_x} variables")
    routes = {"hpipm": problem.solver(SQP)}
    routes |= {name: sqp_with(problem, name, options) for name, options in ALTERNATIVES.items()}
    for name, route in routes.items():
        per_iteration, agree, du0 = [], 0, [0.0]
        for each, p, x0, reference in solves:
            result = solve(route, SQP, x0, p, each.bounds)
            per_iteration.append(result.solve_ms / max(result.iterations, 1))
            agree += result.success == reference.success
            if result.success and reference.success:
                first = each.free_inputs(result.x)[0, 0] - each.free_inputs(reference.x)[0, 0]
                du0.append(abs(float(first)))
        print(
            f"{name:7s} ms per SQP iteration: median {np.median(per_iteration):7.2f} "
            f"max {max(per_iteration):7.2f}; outcomes as HPIPM's {agree} / {len(solves)}; "
            f"largest first-input difference {max(du0):.1e} m/s^2"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
