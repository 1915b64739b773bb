"""Aggregates of study tables on hand-made rows (no simulation): confidence intervals,
counts, grouping per variant and grid point."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from sumo_branch.study import StudyResults
from sumo_branch.study.report import aggregate, format_report, mean_ci, t_quantile_975
from sumo_branch.study.tables import normalise_dtypes


@pytest.mark.parametrize(
    ("dof", "quantile"), [(1, 12.706), (9, 2.262), (30, 2.042), (40, 2.021), (120, 1.980)]
)
def test_t_quantiles(dof: int, quantile: float) -> None:
    # 5e-4: the 3-decimal table values; 1e-3: the expansion's error beyond 30 dof (7e-5 here)
    assert t_quantile_975(dof) == pytest.approx(quantile, abs=1.5e-3)


def test_mean_ci_by_hand() -> None:
    mean, half, n = mean_ci([1.0, 2.0, 3.0, 4.0, float("nan")])
    assert (mean, n) == (2.5, 4)
    # t(3 dof) is the table's 3.182 (exact 3.18245 is 1.4e-4 off, beyond rel 1e-4); measured 0
    assert half == pytest.approx(3.182 * math.sqrt(5.0 / 3.0) / 2.0, rel=1e-4)
    assert math.isnan(mean_ci([5.0])[1]) and mean_ci([])[2] == 0


def _results() -> StudyResults:
    rows = []
    for variant in ("branch", "robust"):
        for p_red in (0.0, 1.0):
            for seed in range(3):
                failed = variant == "robust" and p_red == 1.0 and seed == 2
                rows.append(
                    {
                        "episode_id": f"x-{variant}-{p_red}-{seed}",
                        "study": "hand",
                        "scenario": "traffic_light",
                        "variant": variant,
                        "planner": variant,
                        "interaction": True,
                        "fixed_probabilities": False,
                        "grid_index": int(p_red),
                        "decision.p_red": p_red,
                        "seed": seed,
                        "status": "failed" if failed else "ok",
                        "error": "boom" if failed else None,
                        "closed_loop_cost": None if failed else 10.0 * seed + p_red,
                        "travel_time_s": None if failed else 12.0,
                        "min_gap_m": None,
                        "collision": None if failed else seed == 1,
                        "red_light_violation": None if failed else False,
                        "solver_failures": None if failed else seed,
                        "solve_ms_median": None if failed else 1.0 + seed,
                        "solve_ms_p95": None if failed else 2.0 + seed,
                    }
                )
    table = normalise_dtypes(pd.DataFrame(rows))
    meta = {"study": "hand", "grid_keys": ["decision.p_red"]}
    return StudyResults(Path("."), meta, table, pd.DataFrame())


def test_aggregate_per_variant_and_grid_point() -> None:
    table = aggregate(_results())
    assert list(zip(table["variant"], table["decision.p_red"], strict=True)) == [
        ("branch", 0.0), ("branch", 1.0), ("robust", 0.0), ("robust", 1.0),
    ]  # fmt: skip
    last = table.iloc[3]
    assert (last["episodes"], last["failed_episodes"], last["closed_loop_cost_n"]) == (3, 1, 2)
    # costs 1 and 11 (seed 2 failed): mean 6, variance (5^2 + 5^2) / 1 = 50, t(1 dof) = 12.706
    assert last["closed_loop_cost_mean"] == pytest.approx(6.0)
    assert last["closed_loop_cost_ci95"] == pytest.approx(12.706 * math.sqrt(50.0) / math.sqrt(2))
    first = table.iloc[0]
    assert (first["collisions"], first["solver_failures"]) == (1, 3)  # seed 1; 0 + 1 + 2
    assert first["solve_ms_median"] == 2.0  # median of 1, 2, 3 ms
    assert first["solve_ms_p95"] == pytest.approx(3.9)  # p95 of 2, 3, 4 ms: 3 + 0.9 * (4 - 3)
    assert math.isnan(first["min_gap_m_mean"])


def test_format_report_lists_every_group() -> None:
    text = format_report(_results())
    assert text.splitlines()[0].startswith("study hand: 12 episodes (1 failed)")
    rows = [line for line in text.splitlines() if line.startswith("traffic_light")]
    assert len(rows) == 4
    assert "10.00 ± " in rows[0]  # branch at p_red 0: mean of 0, 10, 20


def test_traffic_density_table_by_hand() -> None:
    """analysis/traffic_density.py: per planner and number of HVs, the cost paired with
    Branch, the HVs' summed timeLoss paired with IDM, deadline cuts per 100 cycles."""
    import importlib.util

    from sumo_branch.scenario import REPO_ROOT

    spec = importlib.util.spec_from_file_location(
        "traffic_density", REPO_ROOT / "analysis" / "traffic_density.py"
    )
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    rows, trips = [], []
    for variant in ("branch", "idm"):
        for n in (1, 2):
            for seed in range(2):
                episode = f"d-{variant}-{n}-{seed}"
                rows.append(
                    {"episode_id": episode, "study": "hand", "scenario": "merge_dense",
                     "variant": variant, "planner": variant, "grid_index": n - 1,
                     "active_humans": n, "seed": seed, "status": "ok",
                     "closed_loop_cost": 100.0 * n + seed + (7.0 if variant == "idm" else 0.0),
                     "collision": False, "sumo_collisions": 0, "min_gap_m": 3.0 + seed,
                     "min_hv_gap_m": 2.0,
                     "planning_cycles": 100, "deadline_cuts": 5 * seed, "fallbacks": 0,
                     "solve_ms_median": 2.0, "solve_ms_p95": 10.0 + seed,
                     "solve_ms_max": 50.0 + seed}
                )  # fmt: skip
                for i in range(n):  # each HV loses 1 s behind Branch, 0.5 s behind IDM
                    loss = 1.0 if variant == "branch" else 0.5
                    trips.append({"episode_id": episode, "id": f"hv{i}", "role": "deciding_hv",
                                  "timeLoss": loss, "duration": 20.0, "arrival": 20.0})  # fmt: skip
    results = StudyResults(
        Path("."),
        {"study": "hand", "grid_keys": ["active_humans"]},
        normalise_dtypes(pd.DataFrame(rows)),
        pd.DataFrame(trips),
    )
    table = module.density_table(results).set_index(["variant", "n_humans"])
    two = table.loc[("idm", 2)]
    assert two["cost"] == pytest.approx(207.5) and two["cost_vs_branch"] == pytest.approx(7.0)
    branch = table.loc[("branch", 2)]
    assert branch["hv_time_loss_s"] == pytest.approx(2.0)
    assert branch["loss_vs_idm"] == pytest.approx(1.0)  # 2 HVs x 0.5 s more
    assert branch["deadline_cuts_per_100"] == pytest.approx(2.5)  # 5 of 200 cycles
    assert branch["solve_ms_max"] == 51.0 and branch["unfinished"] == 0
    assert "| branch | 2 | 2 (0) | 0 / 0 / 0 |" in module.markdown(table.reset_index())
