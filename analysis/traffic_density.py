"""The traffic_density study's table and figure: every planner against the number of HVs.

Usage (after ``sumo-branch study traffic_density --out runs/traffic_density``)::

    python analysis/traffic_density.py runs/traffic_density --out docs/figures/

Prints a Markdown table, one row per planner variant and number of HVs (the study's
``active_humans`` grid key): finished episodes (and failed ones), collisions (ours /
SUMO's), the mean closed-loop cost and its paired difference from Branch (same seeds)
with a 95 % CI, solve times (median of the episodes' medians, the largest p95 and the
largest cycle), deadline cuts and fallbacks per 100 planning cycles, and the HVs'
summed timeLoss per episode with its paired difference from the IDM baseline.
Writes ``traffic_density.png`` and ``.pdf``: cost, the worst cycle, deadline cuts and
the HVs' timeLoss against the number of HVs, one line per planner.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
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

DENSITY_KEY = "active_humans"
#: The reference of the cost differences, and of the traffic's.
COST_REFERENCE = "branch"
TRAFFIC_REFERENCE = "idm"


def density_table(results: StudyResults) -> pd.DataFrame:
    """One row per variant x number of HVs (see the module docstring for the columns)."""
    measured = with_traffic_measures(results)
    episodes = measured.episodes
    cost = _paired(measured, COST_REFERENCE, "closed_loop_cost")
    loss = _paired(measured, TRAFFIC_REFERENCE, "hv_time_loss_s")
    rows = []
    for (variant, n), every in episodes.groupby(["variant", DENSITY_KEY], sort=False):
        group = every[every["status"] == "ok"]
        cycles = float(group["planning_cycles"].sum())
        c_mean, c_half, _ = mean_ci(group["closed_loop_cost"])
        l_mean, l_half, _ = mean_ci(group["hv_time_loss_s"])
        rows.append(
            {
                "variant": variant,
                "n_humans": int(n),
                "episodes": len(group),
                "failed": len(every) - len(group),
                "collisions": int(group["collision"].astype(bool).sum()),
                # of them: the AV within d_safe / the zone of an HV, two HVs overlapping
                "av_collisions": int((pd.to_numeric(group["min_gap_m"]) < 0.0).sum()),
                "hv_collisions": int(
                    (pd.to_numeric(group.get("min_hv_gap_m", pd.Series(dtype=float))) < 0.0).sum()
                ),
                "sumo_collisions": int(column_sum(group, "sumo_collisions")),
                "min_gap_m": float(group["min_gap_m"].min()) if len(group) else math.nan,
                "cost": c_mean,
                "cost_ci95": c_half,
                "cost_vs_branch": cost.get((variant, n), (math.nan, math.nan))[0],
                "cost_vs_branch_ci95": cost.get((variant, n), (math.nan, math.nan))[1],
                "solve_ms_median": float(group["solve_ms_median"].median()),
                "solve_ms_p95": float(group["solve_ms_p95"].max()),
                "solve_ms_max": float(group["solve_ms_max"].max()),
                "deadline_cuts_per_100": per_100_cycles(group, "deadline_cuts", cycles),
                "fallbacks_per_100": per_100_cycles(group, "fallbacks", cycles),
                "hv_time_loss_s": l_mean,
                "hv_time_loss_ci95": l_half,
                "loss_vs_idm": loss.get((variant, n), (math.nan, math.nan))[0],
                "loss_vs_idm_ci95": loss.get((variant, n), (math.nan, math.nan))[1],
                "unfinished": int(group["hv_time_loss_s"].isna().sum()),
            }
        )
    return pd.DataFrame(rows).sort_values(["variant", "n_humans"], kind="stable")


def _paired(
    results: StudyResults, reference: str, measure: str
) -> dict[tuple[str, int], tuple[float, float]]:
    """(variant, n) -> paired difference from ``reference`` (mean, 95 % half-width)."""
    table = paired_differences(results, reference, measure)
    return {
        (str(r["variant"]), int(r[DENSITY_KEY])): (r["difference_mean"], r["difference_ci95"])
        for _, r in table.iterrows()
    }


def markdown(table: pd.DataFrame) -> str:
    """The table as Markdown."""
    head = (
        "| planner | HVs | n (failed) | collisions: AV-HV / HV-HV / SUMO's | min gap [m] | cost | "
        "vs branch | solve median / p95 / max [ms] | cuts / fallbacks per 100 cycles | "
        "HVs' timeLoss [s] | vs idm |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    lines = [head]
    for _, r in table.iterrows():
        vs_branch = (
            "—"
            if r["variant"] == COST_REFERENCE
            else signed_pm(r["cost_vs_branch"], r["cost_vs_branch_ci95"])
        )
        vs_idm = (
            "—"
            if r["variant"] == TRAFFIC_REFERENCE
            else signed_pm(r["loss_vs_idm"], r["loss_vs_idm_ci95"], 2)
        )
        solve = (
            "-"
            if math.isnan(r["solve_ms_median"])
            else f"{r['solve_ms_median']:.1f} / {r['solve_ms_p95']:.0f} / {r['solve_ms_max']:.0f}"
        )
        lines.append(
            f"| {r['variant']} | {r['n_humans']} | {r['episodes']} ({r['failed']}) | "
            f"{r['av_collisions']} / {r['hv_collisions']} / {r['sumo_collisions']} | "
            f"{r['min_gap_m']:.2f} | "
            f"{r['cost']:.1f} ± {r['cost_ci95']:.1f} | {vs_branch} | {solve} | "
            f"{r['deadline_cuts_per_100']:.1f} / {r['fallbacks_per_100']:.1f} | "
            f"{r['hv_time_loss_s']:.2f} | {vs_idm} |"
        )
    return "\n".join(lines)


def figure(table: pd.DataFrame, path: Path) -> list[Path]:
    """Four panels against the number of HVs, one line per planner; PNG and PDF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10.0, 7.0), sharex=True)
    panels = [
        (axes[0, 0], "cost", "cost_ci95", "closed-loop cost (mean, 95 % CI)", False),
        (axes[0, 1], "solve_ms_max", None, "slowest planning cycle [ms]", True),
        (axes[1, 0], "deadline_cuts_per_100", None, "deadline cuts per 100 cycles", False),
        (axes[1, 1], "hv_time_loss_s", "hv_time_loss_ci95", "HVs' summed timeLoss [s]", False),
    ]
    colors = {v: f"C{i}" for i, v in enumerate(dict.fromkeys(table["variant"]))}
    for ax, column, ci, label, log in panels:
        for variant, group in table.groupby("variant", sort=False):
            if column.startswith(("solve", "deadline")) and variant == "idm":
                continue  # no planning search to time or cut
            x = group["n_humans"].to_numpy()
            y = group[column].to_numpy(dtype=float)
            err = None if ci is None else np.nan_to_num(group[ci].to_numpy(dtype=float))
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=variant, color=colors[variant])
        ax.set_ylabel(label)
        if log:
            ax.set_yscale("log")
            ax.axhline(100.0, color="0.4", linestyle="--", linewidth=1.0)
            ax.text(1.0, 100.0, " deadline 100 ms", va="bottom", fontsize=8, color="0.3")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("deciding HVs in the stream")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        f"traffic_density: merging into 1-6 deciding HVs, {int(table['episodes'].sum())} "
        f"episodes; AV-HV collisions {int(table['av_collisions'].sum())}, episodes with "
        f"an HV-HV collision {int(table['hv_collisions'].sum())}"
    )
    fig.tight_layout()
    from sumo_branch.figures import save_figure

    return save_figure(fig, path.with_suffix(".png"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path, help="traffic_density study directory")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="figure folder")
    args = parser.parse_args()
    results = load_study(args.directory)
    table = density_table(results)
    print(markdown(table))
    for path in figure(table, args.out / results.name):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
