"""Aggregates of a study: per scenario, planner variant and grid point.

Means come with the half-width of their 95 % confidence interval (Student's t over the
episodes, i.e. the seeds); counts are summed; solve times are the median of the
episodes' median and the 95th percentile of their p95.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from .tables import StudyResults

# Two-sided 95 % quantiles of Student's t for 1..30 degrees of freedom.
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip
_Z975 = 1.959964

#: The measures with a mean and a confidence interval: column -> (heading, unit).
MEASURES = {
    "closed_loop_cost": ("cost", ""),
    "travel_time_s": ("travel time", "s"),
    "min_gap_m": ("min gap", "m"),
}


def t_quantile_975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom."""
    if dof < 1:
        return math.nan
    if dof <= len(_T975):
        return _T975[dof - 1]
    z = _Z975  # Cornish-Fisher expansion, better than 1e-3 beyond 30 dof
    return z + (z**3 + z) / (4 * dof) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * dof**2)


def mean_ci(values: pd.Series | Sequence[float]) -> tuple[float, float, int]:
    """Mean, half-width of its 95 % confidence interval, number of values (NaNs dropped)."""
    array = np.asarray(pd.Series(values, dtype="float64").dropna(), dtype=float)
    n = int(array.size)
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(array.mean())
    if n == 1:
        return mean, math.nan, 1
    half = t_quantile_975(n - 1) * float(array.std(ddof=1)) / math.sqrt(n)
    return mean, half, n


def group_columns(results: StudyResults) -> list[str]:
    """Columns that name an aggregate's group: scenario, variant, switches, grid point."""
    columns = ["scenario", "variant", "planner", "interaction", "fixed_probabilities"]
    return columns + [k for k in results.grid_keys if k in results.episodes.columns]


def aggregate(results: StudyResults) -> pd.DataFrame:
    """One row per scenario × variant × grid point.

    Columns: the group columns, ``episodes``, ``failed_episodes``, for each measure
    ``<measure>_mean``, ``<measure>_ci95``, ``<measure>_n``, ``collisions``,
    ``red_light_violations``, ``solver_failures``, ``deadline_cuts`` (cycles the planning
    deadline cut, summed), ``solve_ms_median``, ``solve_ms_p95``.
    """
    table = results.episodes
    keys = group_columns(results)
    rows = []
    if table.empty:
        return pd.DataFrame(columns=keys)
    ordered = table.assign(_order=range(len(table)))
    for _, group in ordered.groupby(keys, sort=False, dropna=False):
        ok = group[group["status"] == "ok"]
        row = {key: group[key].iloc[0] for key in keys}
        row["episodes"] = len(group)
        row["failed_episodes"] = int((group["status"] != "ok").sum())
        for measure in MEASURES:
            column = ok[measure] if measure in ok else pd.Series(dtype="float64")
            mean, half, n = mean_ci(column)
            row[f"{measure}_mean"], row[f"{measure}_ci95"], row[f"{measure}_n"] = mean, half, n
        row["collisions"] = _count(ok, "collision")
        row["red_light_violations"] = _count(ok, "red_light_violation")
        row["solver_failures"] = _count(ok, "solver_failures")
        row["deadline_cuts"] = _count(ok, "deadline_cuts")
        row["solve_ms_median"] = _quantile(ok, "solve_ms_median", 0.5)
        row["solve_ms_p95"] = _quantile(ok, "solve_ms_p95", 0.95)
        row["_order"] = group["_order"].min()
        rows.append(row)
    return pd.DataFrame(rows).sort_values("_order").drop(columns="_order").reset_index(drop=True)


def _count(table: pd.DataFrame, column: str) -> int:
    if column not in table:
        return 0
    return int(pd.to_numeric(table[column].astype("Float64"), errors="coerce").fillna(0).sum())


def _quantile(table: pd.DataFrame, column: str, q: float) -> float:
    if column not in table:
        return math.nan
    values = pd.to_numeric(table[column], errors="coerce").dropna()
    return float(values.quantile(q)) if len(values) else math.nan


def format_report(results: StudyResults) -> str:
    """The aggregate table as text, one line per scenario × variant × grid point."""
    summary = aggregate(results)
    episodes = results.episodes
    failed = int((episodes["status"] != "ok").sum()) if len(episodes) else 0
    head = (
        f"study {results.name}: {len(episodes)} episodes ({failed} failed"
        + (f", {len(results.missing)} not run yet" if results.missing else "")
        + "); mean ± 95% CI over seeds"
    )
    if summary.empty:
        return head + "\n(no episodes)"
    grid_keys = [k for k in results.grid_keys if k in summary.columns]
    headings = ["scenario", "variant", *grid_keys, "n", "failed"]
    headings += [f"{name}" + (f" [{unit}]" if unit else "") for name, unit in MEASURES.values()]
    headings += ["collisions", "red-light", "solver fail", "solve ms med/p95"]
    lines = []
    for _, row in summary.iterrows():
        cells = [str(row["scenario"]), str(row["variant"])]
        cells += [_cell(row[k]) for k in grid_keys]
        cells += [str(row["episodes"]), str(row["failed_episodes"])]
        for measure in MEASURES:
            cells.append(_pm(row[f"{measure}_mean"], row[f"{measure}_ci95"]))
        cells += [str(row["collisions"]), str(row["red_light_violations"])]
        cells += [str(row["solver_failures"])]
        cells.append(f"{_num(row['solve_ms_median'])}/{_num(row['solve_ms_p95'])}")
        lines.append(cells)
    widths = [max(len(h), *(len(line[i]) for line in lines)) for i, h in enumerate(headings)]
    numeric_from = 2 + len(grid_keys)

    def render(cells: Sequence[str]) -> str:
        return "  ".join(
            c.ljust(w) if i < numeric_from else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    out = [head, render(headings), render(["-" * w for w in widths])]
    out += [render(line) for line in lines]
    return "\n".join(out)


def _cell(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _num(value: float, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def _pm(mean: float, half: float) -> str:
    if mean is None or math.isnan(mean):
        return "-"
    if half is None or math.isnan(half):
        return f"{mean:.2f}"
    return f"{mean:.2f} ± {half:.2f}"
