"""The robustness study's table and figure: each world against the nominal one.

Usage (after ``sumo-branch study robustness --out runs/robustness``)::

    python analysis/robustness.py runs/robustness --out docs/figures/

Prints a Markdown table, one row per planner variant and world (the study's ``world``
grid key): finished episodes (and failed ones: a cell with failures is incomplete),
collisions with their one-sided 95 % upper bound and how many of them could be a
contact (at a crossing the gap includes the zone margin: a gap inside it cannot),
safety-layer overrides and fallbacks per 100 planning cycles, the smallest gap, mode
inference's wrong decisions, its median time to decide and the share decided within
``dt_obs``, the mean closed-loop cost and its paired difference from the nominal world
(same variant, same seeds) with a 95 % CI.
Writes ``<study>_robustness.png`` and ``.pdf``: that difference per world, one marker per
variant, collisions written above.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

from sumo_branch.study import load_study
from sumo_branch.study.report import mean_ci, rate_upper_95

WORLD_KEY = "world"
NOMINAL = "nominal"
#: The shipped scenarios' observation window: when the oracle label comes [s].
DT_OBS_S = 0.6


def robustness_table(episodes: pd.DataFrame, margin_m: float = 0.0) -> pd.DataFrame:
    """One row per variant x world (see the module docstring for the columns).

    Args:
        episodes: the study's episode rows.
        margin_m: the margin the gap includes (the crossing's ``zone_margin_m``: its gap
            is measured on zones widened by it, so a gap above ``-margin_m`` is inside
            the margin and cannot be a contact; 0 at a merge: the bumper gap).
    """
    ok = episodes[episodes["status"] == "ok"]
    rows = []
    for (variant, world), every in episodes.groupby(["variant", WORLD_KEY], sort=False):
        group = every[every["status"] == "ok"]
        if group.empty:  # every episode of the cell failed: say so, do not drop it
            rows.append(
                {
                    "variant": variant,
                    "world": world,
                    "episodes": 0,
                    "failed": len(every),
                    "collisions": 0,
                    "contacts": 0,
                    "collision_ub95_pct": math.nan,
                    "overrides_per_100": math.nan,
                    "fallbacks_per_100": math.nan,
                    "min_gap_m": math.nan,
                    "inference_wrong": 0,
                    "inference_delay_s": math.nan,
                    "cost": math.nan,
                    "cost_ci95": math.nan,
                    "vs_nominal": math.nan,
                    "vs_nominal_ci95": math.nan,
                    "pairs": 0,
                }
            )
            continue
        nominal = ok[(ok["variant"] == variant) & (ok[WORLD_KEY] == NOMINAL)]
        paired = group.set_index("seed")["closed_loop_cost"].sub(
            nominal.set_index("seed")["closed_loop_cost"]
        )
        diff, diff_ci, pairs = mean_ci(paired.dropna())
        cost, cost_ci, _ = mean_ci(group["closed_loop_cost"])
        cycles = pd.to_numeric(group["planning_cycles"]).sum()
        collisions = int(group["collision"].astype(bool).sum())
        row = {
            "variant": variant,
            "world": world,
            "episodes": len(group),
            "failed": len(every) - len(group),
            "collisions": collisions,
            # collisions not inside the crossing's margin (there the gap stayed above
            # -margin and SUMO saw no contact); at a merge every collision
            "contacts": _contacts(group, margin_m),
            "collision_ub95_pct": 100 * rate_upper_95(collisions, len(group)),
            "overrides_per_100": 100 * _sum(group, "safety_overrides") / cycles,
            "fallbacks_per_100": 100 * _sum(group, "fallbacks") / cycles,
            "min_gap_m": float(pd.to_numeric(group["min_gap_m"]).min()),
            "inference_wrong": _sum(group, "inference_wrong"),
            "inference_delay_s": _delays(group).median(),
            "within_dt_obs_pct": 100 * (_delays(group) <= DT_OBS_S + 1e-9).mean()
            if _delays(group).size
            else math.nan,
            "cost": cost,
            "cost_ci95": cost_ci,
            "vs_nominal": diff,
            "vs_nominal_ci95": diff_ci,
            "pairs": pairs,
        }
        rows.append(row)
    return pd.DataFrame(rows)


def _contacts(group: pd.DataFrame, margin_m: float) -> int:
    """Collisions that may be a contact: all of them without a margin, else those whose
    gap went past ``-margin_m`` or that SUMO saw."""
    collided = group["collision"].astype(bool)
    if margin_m <= 0.0:
        return int(collided.sum())
    sumo = (
        pd.to_numeric(
            group.get("sumo_collisions", pd.Series(0, index=group.index)), errors="coerce"
        ).fillna(0)
        > 0
    )
    inside = (pd.to_numeric(group["min_gap_m"]) >= -margin_m) & ~sumo
    return int((collided & ~inside).sum())


def _delays(group: pd.DataFrame) -> pd.Series:
    """Each episode's time from branching to the inference's first sure policy [s]."""
    if "inference_delay_s" not in group:
        return pd.Series([], dtype=float)
    return pd.to_numeric(group["inference_delay_s"], errors="coerce").dropna()


def _sum(group: pd.DataFrame, column: str) -> float:
    if column not in group:
        return 0.0
    return float(pd.to_numeric(group[column], errors="coerce").fillna(0).sum())


def markdown(table: pd.DataFrame) -> str:
    """The table as Markdown."""
    head = (
        "| variant | world | n (failed) | collisions (95 % ub) / possible contacts "
        "| overrides / fallbacks per 100 cycles | min gap [m] "
        "| inference wrong / median delay [s] / ≤ dt_obs | cost | vs nominal |"
    )
    lines = [head, "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for _, r in table.iterrows():
        delay = (
            "-"
            if math.isnan(r["inference_delay_s"])
            else f"{r['inference_delay_s']:.2f} / {r['within_dt_obs_pct']:.0f} %"
        )
        wrong = int(r["inference_wrong"])
        lines.append(
            f"| {r['variant']} | {r['world']} | {r['episodes']} ({r['failed']}) "
            f"| {r['collisions']} (≤ {r['collision_ub95_pct']:.1f} %) / {r['contacts']} "
            f"| {r['overrides_per_100']:.1f} / {r['fallbacks_per_100']:.1f} "
            f"| {r['min_gap_m']:.2f} | {wrong} / {delay} "
            f"| {r['cost']:.1f} ± {r['cost_ci95']:.1f} "
            f"| {r['vs_nominal']:+.1f} ± {r['vs_nominal_ci95']:.1f} |"
        )
    return "\n".join(lines)


def figure(table: pd.DataFrame, path: Path, scenario: str) -> list[Path]:
    """The cost difference from the nominal world per world and variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worlds = list(dict.fromkeys(table["world"]))
    variants = list(dict.fromkeys(table["variant"]))
    fig, ax = plt.subplots(figsize=(9.0, 4.2))
    width = 0.8 / max(1, len(variants))
    for v, variant in enumerate(variants):
        part = table[table["variant"] == variant].set_index("world").reindex(worlds)
        x = np.arange(len(worlds)) + (v - (len(variants) - 1) / 2) * width
        ax.errorbar(
            x, part["vs_nominal"], yerr=part["vs_nominal_ci95"], fmt="o", capsize=3, label=variant
        )
        for xi, (_, r) in zip(x, part.iterrows(), strict=True):
            if r["collisions"] > 0:
                ax.annotate(f"{int(r['collisions'])} coll.", (xi, r["vs_nominal"]), color="red")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_xticks(np.arange(len(worlds)), worlds, rotation=20)
    n = int(table["episodes"].min())
    collisions = int(table["collisions"].sum())
    ax.set_ylabel("closed-loop cost − nominal world (paired)")
    ax.set_title(
        f"World vs belief, {scenario}: {collisions} collisions in "
        f"{int(table['episodes'].sum())} episodes (≥ {n} per cell)"
    )
    ax.legend()
    fig.tight_layout()
    from sumo_branch.figures import save_figure

    return save_figure(fig, path.with_suffix(".png"))


def _margin_m(results: object) -> float:
    """The crossing's zone margin of the study's scenario (0 for other kinds)."""
    from sumo_branch.scenario import load_scenario

    files = {str(f) for f in results.episodes.get("scenario", pd.Series(dtype=str)).dropna()}  # type: ignore[attr-defined]
    margins = []
    for name in files:
        scenario = load_scenario(name)
        kind = scenario.conflict_kind
        crossing = kind.needs_human and not kind.shares_lane_after
        margins.append(scenario.settings.planner.zone_margin_m if crossing else 0.0)
    return min(margins, default=0.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path, help="robustness study directory")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="figure folder")
    args = parser.parse_args()
    results = load_study(args.directory)
    table = robustness_table(results.episodes, _margin_m(results))
    print(markdown(table))
    scenario = ", ".join(dict.fromkeys(results.episodes["scenario"].astype(str)))
    for path in figure(table, args.out / f"{results.name}_robustness", scenario):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
