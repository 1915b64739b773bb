"""The typed cycle parameters: layout, packing blocks, the one-branch reduction (pure)."""

from __future__ import annotations

import numpy as np

from sumo_branch.planners.mpc.cycle import CombinationRecord, SolverRoute
from sumo_branch.planners.mpc.parameters import CycleParameters

N, J = 4, 3


def _parameters(**extra: object) -> CycleParameters:
    return CycleParameters(
        x0_a=[-40.0, 12.0],
        u_prev=0.5,
        v_ref=13,
        hv_before=np.ones((N, J)),
        tied=np.ones((N, J)),
        anchor=[0.0, 1.0, 0.0],
        relax=[0.0, 0.0, 1.0],
        p_fixed=[0.3, 0.4, 0.3],
        from_model=False,
        branch_onehot=np.eye(N + 1)[2],
        **extra,  # type: ignore[arg-type]
    )


def test_layout_covers_every_field_once() -> None:
    names = [name for name, _rows, _cols in CycleParameters.layout(N, J)]
    assert sorted(names) == sorted(_parameters().__dataclass_fields__)
    sizes = {name: rows * cols for name, rows, cols in CycleParameters.layout(N, J)}
    assert sizes["hv_before"] == N * J and sizes["branch_onehot"] == N + 1


def test_values_are_floats_and_missing_hv_blocks_are_not_packed() -> None:
    values = _parameters()
    assert isinstance(values.v_ref, float) and values.from_model == 0.0
    assert values.x0_a.dtype == float and values.anchor_branch == 1
    assert set(values.blocks()) == set(values.__dataclass_fields__) - {
        "x0_h",
        "v_ref_h",
        "xi_stop_h",
        "v_ref_before",
        "tube_ahead_m",
        "tube_behind_m",
    }


def test_single_branch_keeps_its_column_and_drops_ties_and_model() -> None:
    values = _parameters(x0_h=[-30.0, 11.0], v_ref_h=[15.0, 12.0, 8.0], xi_stop_h=[0, 0, -2])
    single = values.single(2)
    assert single.hv_before.shape == (N, 1) and not single.tied.any()
    assert single.anchor.tolist() == [1.0] and single.from_model == 0.0
    assert single.relax.tolist() == [1.0] and single.p_fixed.tolist() == [0.3]
    assert single.v_ref_h.tolist() == [8.0] and single.xi_stop_h.tolist() == [-2.0]
    assert single.x0_h.tolist() == [-30.0, 11.0]  # shared by every branch


def test_combination_record_totals_two_rounds() -> None:
    first = CombinationRecord(("ahead",), "Maximum_Iterations_Exceeded", None, 9, 2, 3.0, "sqp")
    later = CombinationRecord(("ahead",), "Solve_Succeeded", 12.5, 11, 1, 4.0, "ipopt")
    merged = first.then(later)
    assert merged.to_dict() == {
        "orders": ["ahead"],
        "status": "Solve_Succeeded",
        "cost": 12.5,
        "iterations": 20,
        "attempts": 3,
        "solve_ms": 7.0,
        "method": "ipopt",
    }
    assert SolverRoute("sqp+ipopt") is SolverRoute.SQP_THEN_IPOPT
