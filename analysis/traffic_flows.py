"""The tables of the traffic_flows studies: deciding humans taken from SUMO's flows.

Usage (after ``sumo-branch study safety_traffic_flows --out runs/safety_traffic_flows``,
or ``traffic_flows_density``)::

    python analysis/traffic_flows.py runs/safety_traffic_flows

Prints a Markdown table, one row per planner variant (and demand, ``sumo.traffic_scale``,
where the study varies it): finished episodes (and failed ones), collisions
(ours: the AV within the zone margin of a place's vehicle, two HVs overlapping; SUMO's,
in the window; SUMO's after it, when SUMO's drivers finish the trips), the smallest
gap, the mean closed-loop cost with its paired difference from Branch (same seeds), the
AV's travel time past the first junction, solve times (median of the episodes' medians,
the largest p95, the largest cycle), deadline cuts and fallbacks per 100 cycles, the
vehicles the places took per episode, the most vehicles at once in the active places'
areas and of them the most not held by a place (``unplanned``) and the most with no
held vehicle ahead of them before the zone (``unshielded``), and the whole traffic's
summed timeLoss (every vehicle but the AV: which vehicles become deciding HVs depends on
the AV, so the roles are summed) with its paired difference from IDM.
"""

from __future__ import annotations

import argparse
import ast
import math
from dataclasses import replace
from pathlib import Path

import pandas as pd

from sumo_branch.study import load_study
from sumo_branch.study.report import (
    column_sum,
    mean_ci,
    paired_differences,
    per_100_cycles,
    signed_pm,
    with_traffic_measures,
)
from sumo_branch.study.tables import StudyResults

DEMAND_KEY = "sumo.traffic_scale"
COST_REFERENCE = "branch"
TRAFFIC_REFERENCE = "idm"


def _demand(scale: object) -> str:
    """``x<scale>`` of a ``sumo.traffic_scale`` value (``x1``: as shipped)."""
    try:
        return f"x{float(scale):g}"  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "x1"


def flows_table(results: StudyResults) -> pd.DataFrame:
    """One row per variant (x demand); see the module docstring for the columns."""
    measured = with_traffic_measures(results)
    episodes = measured.episodes.copy()
    if DEMAND_KEY in episodes:
        episodes["demand"] = episodes[DEMAND_KEY].map(_demand)
    else:
        episodes["demand"] = "x1"
    loss = pd.to_numeric(episodes["hv_time_loss_s"], errors="coerce").fillna(0.0) + pd.to_numeric(
        episodes["background_time_loss_s"], errors="coerce"
    )
    episodes["traffic_time_loss_s"] = loss.where(episodes["background_time_loss_s"].notna())
    measured = replace(measured, episodes=episodes)
    cost = _paired(measured, COST_REFERENCE, "closed_loop_cost")
    traffic = _paired(measured, TRAFFIC_REFERENCE, "traffic_time_loss_s")
    rows = []
    for (variant, demand), every in episodes.groupby(["variant", "demand"], sort=False):
        group = every[every["status"] == "ok"]
        cycles = float(group["planning_cycles"].sum())
        c_mean, c_half, _ = mean_ci(group["closed_loop_cost"])
        key = (str(variant), str(demand))
        rows.append(
            {
                "variant": variant,
                "demand": demand,
                "episodes": len(group),
                "failed": len(every) - len(group),
                "av_collisions": int((pd.to_numeric(group["min_gap_m"]) < 0.0).sum()),
                "hv_collisions": int((pd.to_numeric(group["min_hv_gap_m"]) < 0.0).sum()),
                "sumo_collisions": int(column_sum(group, "sumo_collisions")),
                "trip_collisions": int(column_sum(group, "trip_collisions")),
                "min_gap_m": float(pd.to_numeric(group["min_gap_m"]).min()),
                "cost": c_mean,
                "cost_ci95": c_half,
                "cost_vs_branch": cost.get(key, (math.nan, math.nan))[0],
                "cost_vs_branch_ci95": cost.get(key, (math.nan, math.nan))[1],
                "travel_s": float(pd.to_numeric(group["travel_time_s"]).mean()),
                "no_travel": int(group["travel_time_s"].isna().sum()),
                "solve_ms_median": float(group["solve_ms_median"].median()),
                "solve_ms_p95": float(group["solve_ms_p95"].max()),
                "solve_ms_max": float(group["solve_ms_max"].max()),
                "deadline_cuts_per_100": per_100_cycles(group, "deadline_cuts", cycles),
                "fallbacks_per_100": per_100_cycles(group, "fallbacks", cycles),
                "served": float(group["traffic_served"].map(_count).mean()),
                "in_area_max": int(pd.to_numeric(group["traffic_in_area_max"]).max()),
                "unplanned_max": int(pd.to_numeric(group["traffic_unplanned_max"]).max()),
                # (studies run before it was counted have no column: nan, shown "-")
                "unshielded_max": (
                    float(pd.to_numeric(group["traffic_unshielded_max"]).max())
                    if "traffic_unshielded_max" in group
                    else math.nan
                ),
                "traffic_time_loss_s": float(group["traffic_time_loss_s"].mean()),
                "loss_vs_idm": traffic.get(key, (math.nan, math.nan))[0],
                "loss_vs_idm_ci95": traffic.get(key, (math.nan, math.nan))[1],
            }
        )
    return pd.DataFrame(rows).sort_values(["demand", "variant"], kind="stable")


def _paired(
    results: StudyResults, reference: str, measure: str
) -> dict[tuple[str, str], tuple[float, float]]:
    """(variant, demand) -> paired difference from ``reference`` (mean, 95 % half-width)."""
    try:
        table = paired_differences(results, reference, measure)
    except Exception:  # no such reference variant in the study
        return {}
    out = {}
    for _, r in table.iterrows():
        demand = _demand(r[DEMAND_KEY]) if DEMAND_KEY in table else "x1"
        out[(str(r["variant"]), demand)] = (r["difference_mean"], r["difference_ci95"])
    return out


def _count(value: object) -> float:
    """How many vehicles ``traffic_served`` lists (a count, or the list a study run
    before the flattening of nested lists stored, as text in a CSV)."""
    if isinstance(value, (list, tuple)):
        return float(len(value))
    if isinstance(value, str):
        value = ast.literal_eval(value)
        return float(len(value)) if isinstance(value, (list, tuple)) else float(value)
    return float(value) if value is not None else math.nan


def markdown(table: pd.DataFrame) -> str:
    """The table as Markdown."""
    lines = [
        "| planner | demand | n (failed) | collisions: AV-HV / HV-HV / SUMO's (after) | "
        "min gap [m] | cost | vs branch | travel [s] | solve median / p95 / max [ms] | "
        "cuts / fallbacks per 100 cycles | taken per episode | "
        "in areas (unplanned / none held ahead), most | "
        "traffic timeLoss [s] | vs idm |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for _, r in table.iterrows():
        vs_branch = (
            "—"
            if r["variant"] == COST_REFERENCE
            else signed_pm(r["cost_vs_branch"], r["cost_vs_branch_ci95"])
        )
        vs_idm = (
            "—"
            if r["variant"] == TRAFFIC_REFERENCE
            else signed_pm(r["loss_vs_idm"], r["loss_vs_idm_ci95"])
        )
        unshielded = "-" if math.isnan(r["unshielded_max"]) else f"{r['unshielded_max']:.0f}"
        travel = f"{r['travel_s']:.1f}" + (f" ({r['no_travel']} never)" if r["no_travel"] else "")
        lines.append(
            f"| {r['variant']} | {r['demand']} | {r['episodes']} ({r['failed']}) | "
            f"{r['av_collisions']} / {r['hv_collisions']} / {r['sumo_collisions']} "
            f"({r['trip_collisions']}) | {r['min_gap_m']:.2f} | "
            f"{r['cost']:.1f} ± {r['cost_ci95']:.1f} | {vs_branch} | {travel} | "
            f"{r['solve_ms_median']:.1f} / {r['solve_ms_p95']:.0f} / {r['solve_ms_max']:.0f} | "
            f"{r['deadline_cuts_per_100']:.1f} / {r['fallbacks_per_100']:.1f} | "
            f"{r['served']:.1f} | {r['in_area_max']} ({r['unplanned_max']} / {unshielded}) | "
            f"{r['traffic_time_loss_s']:.0f} | {vs_idm} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path, help="safety_traffic_flows / traffic_flows_density")
    args = parser.parse_args()
    print(markdown(flows_table(load_study(args.directory))))


if __name__ == "__main__":
    main()
