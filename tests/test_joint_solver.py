"""The joint tree's SQP route (:mod:`sumo_branch.planners.mpc.joint_problem`): a start that
is already a solution converges at once (full steps, ``joint_sqp_line_search_iter = 0``)."""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from benchmarks.problems import load_cases
from sumo_branch.kinds.safety import AHEAD, BEHIND
from sumo_branch.planners import make_planner
from sumo_branch.planners.mpc import joint_problem
from sumo_branch.planners.mpc.joint_problem import RELAX_M, SAFETY_MARGIN_M, JointProblem
from sumo_branch.planners.mpc.solver import SQP, NlpResult


def _first_cycle_calls(
    monkeypatch: pytest.MonkeyPatch, case_prefix: str, deadline_ms: float
) -> list[tuple[JointProblem, np.ndarray, np.ndarray, str, NlpResult]]:
    """Every joint NLP solve of a recorded multi-HV episode's first cycle: its problem,
    parameters, start, method and result."""
    calls: list[tuple[JointProblem, np.ndarray, np.ndarray, str, NlpResult]] = []
    original = JointProblem.solve

    def spy(self: JointProblem, p: np.ndarray, x0: np.ndarray, method: str = SQP) -> NlpResult:
        result = original(self, p, x0, method)
        calls.append(
            (self, np.asarray(p, dtype=float), np.asarray(x0, dtype=float), method, result)
        )
        return result

    monkeypatch.setattr(joint_problem.JointProblem, "solve", spy)
    case = next(c for c in load_cases(joint=True) if c.name.startswith(case_prefix))
    scenario = case.load_scenario().with_overrides(**{"planner.deadline_ms": deadline_ms})
    make_planner("branch", scenario).plan(case.observations[0])
    monkeypatch.setattr(joint_problem.JointProblem, "solve", original)
    return calls


def _first_cycle_solves(
    monkeypatch: pytest.MonkeyPatch,
) -> list[tuple[JointProblem, np.ndarray, NlpResult]]:
    """Every successful full SQP solve of the recorded crossing episode's first cycle (the
    exhaustive search: 4 scenarios over 2 HVs), with its problem and parameters."""
    calls = _first_cycle_calls(monkeypatch, "intersection_two_way", math.inf)
    return [
        (problem, p, result)
        for problem, p, _, method, result in calls
        if method == SQP and result.success
    ]


def _iterations_from_own_solutions(
    solves: list[tuple[JointProblem, np.ndarray, NlpResult]], line_search_iter: int
) -> list[int]:
    """SQP iterations to re-solve each problem from its own solution (duals at zero),
    where the re-solve succeeds."""
    built: dict[object, JointProblem] = {}
    iterations = []
    for problem, p, result in solves:
        if problem.spec not in built:
            settings = replace(problem.settings, joint_sqp_line_search_iter=line_search_iter)
            built[problem.spec] = JointProblem(problem.spec, settings)
        again = built[problem.spec].solve(p, result.x, SQP)
        if again.success:
            assert again.f == pytest.approx(result.f, rel=1e-6, abs=1e-9)
            iterations.append(again.iterations)
    return iterations


@pytest.mark.sumo
def test_a_start_at_a_solution_converges_in_one_or_two_iterations(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """From its own solution with zero multipliers, a crossing tree's SQP only has the
    multipliers to find: one full step. With CasADi's backtracking (3 tries) the merit
    function cannot decrease there, every try fails and the multipliers move by a
    fraction per iteration (measured: 11 iterations on one of these problems; an
    8-scenario iteration is 20-45 ms)."""
    solves = _first_cycle_solves(monkeypatch)
    assert len(solves) >= 5
    default = _iterations_from_own_solutions(
        solves, JointProblem(solves[0][0].spec).settings.joint_sqp_line_search_iter
    )
    assert len(default) >= 5
    assert max(default) <= 2, default
    backtracking = _iterations_from_own_solutions(solves, 3)
    assert max(backtracking) > 5, backtracking  # why full steps are the default


@pytest.mark.sumo
def test_the_stream_trees_jacobians_are_finite_in_every_column(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every SQP start of the recorded merge_stream episode's first cycle has a finite
    constraint Jacobian, padding columns included (their reacting-HV parameters are
    zeros: a model term dividing by the driver's braking limit made it NaN there, and the
    joint SQPs that met it failed, CasADi: "NaN detected for output jac_g_x")."""
    starts = [
        (problem, p, x0)
        for problem, p, x0, _, _ in _first_cycle_calls(monkeypatch, "merge_stream", 100.0)
    ]
    assert starts
    jacobians: dict[object, ca.Function] = {}
    for problem, p, x0 in starts:
        if problem.spec not in jacobians:
            nlp = problem.nlp
            jacobians[problem.spec] = ca.Function(
                "jac_g", [nlp["x"], nlp["p"]], [ca.jacobian(nlp["g"], nlp["x"])]
            )
        jac = np.asarray(jacobians[problem.spec](x0.ravel(), p.ravel()).full())
        assert np.all(np.isfinite(jac)), np.argwhere(~np.isfinite(jac))[:3]


@pytest.mark.sumo
def test_a_crossing_row_is_the_row_of_the_order_its_option_picks(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The crossing NLP has one row per HV, scenario and SUMO step (not one per order with
    the other relaxed): at every start of the recorded crossing episode's first cycle,
    each row equals, by the kind's rule on floats, the row of the order ``fixed_ahead``
    picks for that HV, minus the margin; ``1e4`` lower where the slot is off."""
    calls = _first_cycle_calls(monkeypatch, "intersection_two_way", math.inf)
    assert len(calls) >= 5
    checked = {"ahead": 0, "behind": 0, "off": 0}
    for problem, p, x0, _, _ in calls:
        spec = problem.spec
        n, s_n, h_n, m_n = spec.n_steps, spec.n_columns, spec.n_humans, spec.substeps
        g = np.asarray(problem._constraints(x0.ravel(), p.ravel())[0]).ravel()
        blocks = {
            name: block.ravel() if block.shape[1] == 1 else block
            for name, block in problem.params.unpack(p.ravel()).items()
        }
        prediction = problem.predict(x0.ravel(), p.ravel())
        n_state = problem.structure[0][1]
        stage_ng = problem.structure[2]
        assert stage_ng[0] == s_n * m_n * h_n  # one row per HV, not two
        row = 0
        for k in range(n):
            row += n_state  # the dynamics rows come first
            for s in range(s_n):
                xa, va, u = prediction.xi_a[k, s], prediction.v_a[k, s], prediction.u[k, s]
                for m in range(1, m_n + 1):
                    tau = spec.dt_s * m / m_n
                    xi_a = xa + va * tau + 0.5 * u * tau * tau
                    for i, human in enumerate(spec.humans):
                        col = s * h_n + i
                        ahead = blocks["fixed_ahead"][col] > 0.5
                        on = blocks["fixed_on"][col] > 0.5
                        order = AHEAD if ahead else BEHIND
                        tube = (
                            blocks["tube_early"][k * m_n + m, i]
                            if ahead
                            else -blocks["tube_late"][k * m_n + m, i]
                        )
                        rule = problem.kind.rule(human.geometry, order, None)
                        xi_h = blocks["fixed_xi"][k * m_n + m, col] + tube
                        expected = (
                            float(rule.row(xi_a + human.ego_offset_m, xi_h, SAFETY_MARGIN_M))
                            + SAFETY_MARGIN_M
                            - (0.0 if on else RELAX_M)
                        )
                        assert g[row] == pytest.approx(expected, abs=1e-6), (k, s, m, i)
                        checked["off" if not on else order] += 1
                        row += 1
    assert min(checked.values()) > 0, checked


def test_the_joint_qps_iteration_limit_is_its_own_and_validated() -> None:
    """The joint tree's QPs have their own HPIPM limit (20: a hard 8-scenario QP ran to
    the shared limit of 60 in one 183 ms step); both limits must be positive."""
    from sumo_branch.planners.mpc.solver import SolverSettings

    settings = SolverSettings()
    assert settings.joint_hpipm_iter_max < settings.hpipm_iter_max
    hessian = ca.Function("h", [ca.SX.sym("x")], [ca.SX(1)])
    structure = ([0, 1], [1, 0], [0, 0])
    for limit in (None, settings.joint_hpipm_iter_max):
        options = settings.sqp_options(structure, hessian, hpipm_iter_max=limit)
        expected = settings.hpipm_iter_max if limit is None else limit
        assert options["qpsol_options"]["hpipm"]["iter_max"] == expected
    for name in ("hpipm_iter_max", "joint_hpipm_iter_max"):
        with pytest.raises(ValueError, match=name):
            SolverSettings(**{name: 0})
