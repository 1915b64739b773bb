"""Aggregates of a study: per scenario, planner variant and grid point.

Means come with the half-width of their 95 % confidence interval (Student's t over the
initial states, i.e. the seeds); counts are summed; solve times are the median of the
episodes' median and the 95th percentile of their p95.

The value of one initial state (one seed at one grid point) is its episode's, or, in a
study that enumerates the decision's outcomes, the probability-weighted mean of its
outcomes' episodes: the exact expectation over the decision, given the initial state.

Paired differences (:func:`paired_differences`) compare each variant with a reference
variant on the same initial states (and the same draws or outcomes): the mean of the
per-seed differences with its own 95 % interval, much narrower than the difference of
two independent intervals when both planners meet the same hard and easy cases.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pandas as pd

from .studyfile import StudyError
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


def rate_upper_95(events: int, trials: int) -> float:
    """One-sided 95 % upper confidence bound of a rate from ``events`` in ``trials``
    (Clopper-Pearson, exact): the ``p`` at which seeing ``events`` or fewer has
    probability 5 %; ``1 - 0.05^(1/n)`` (about ``3 / n``) with no event."""
    if trials <= 0:
        return math.nan
    if events >= trials:
        return 1.0

    def tail(p: float) -> float:  # P(X <= events), X ~ Binomial(trials, p), in log space
        if p <= 0.0:
            return 1.0
        log_p, log_q = math.log(p), math.log1p(-p) if p < 1.0 else -math.inf
        return sum(
            math.exp(
                math.lgamma(trials + 1)
                - math.lgamma(i + 1)
                - math.lgamma(trials - i + 1)
                + i * log_p
                + (trials - i) * log_q
            )
            for i in range(events + 1)
        )

    low, high = events / trials, 1.0
    for _ in range(60):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if tail(mid) > 0.05 else (low, mid)
    return high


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


#: How far the weights of an initial state's outcomes may sum from 1 (else one is missing).
_WEIGHT_TOLERANCE = 1e-9


def is_enumerated(table: pd.DataFrame) -> bool:
    """Whether the episodes enumerate the decision's outcomes (a ``weight`` per row)."""
    return "weight" in table.columns and bool(table["weight"].notna().any())


def initial_state_values(group: pd.DataFrame, measure: str) -> pd.Series:
    """A measure per initial state of one scenario × variant × grid point, by seed.

    Sampled episodes: the value of each finished episode. Enumerated outcomes: per seed
    ``sum_k w_k x_k / sum_k w_k`` over its outcomes' episodes, NaN (left out of means)
    when one of them failed, is missing (the weights do not sum to 1) or has no value.

    Args:
        group: episode rows (``seed``, ``status``, the measure and, when enumerated,
            ``weight``).
        measure: the column.

    Returns:
        The values, indexed by seed (sampled: in the rows' order).
    """
    if measure not in group:
        return pd.Series(dtype="float64")
    if not is_enumerated(group):
        ok = group[group["status"] == "ok"]
        return pd.Series(
            pd.to_numeric(ok[measure], errors="coerce").to_numpy(dtype=float),
            index=ok["seed"].to_numpy(),
            dtype="float64",
        )
    values = {}
    for seed, outcomes in group.groupby("seed", sort=False):
        x = pd.to_numeric(outcomes[measure], errors="coerce").to_numpy(dtype=float)
        w = outcomes["weight"].to_numpy(dtype=float)
        complete = (outcomes["status"] == "ok").all() and abs(w.sum() - 1.0) <= _WEIGHT_TOLERANCE
        if complete and not np.isnan(x).any():
            values[seed] = float(np.dot(w, x) / w.sum())
        else:
            values[seed] = math.nan
    return pd.Series(values, dtype="float64")


def group_columns(results: StudyResults) -> list[str]:
    """Columns that name an aggregate's group: scenario, variant, switches, grid point."""
    columns = ["scenario", "variant", "planner", "interaction", "fixed_probabilities"]
    return columns + [k for k in results.grid_keys if k in results.episodes.columns]


def aggregate(results: StudyResults) -> pd.DataFrame:
    """One row per scenario × variant × grid point.

    Columns: the group columns, ``episodes``, ``failed_episodes``, for each measure
    ``<measure>_mean``, ``<measure>_ci95``, ``<measure>_n`` (over the initial states,
    see :func:`initial_state_values`), ``collisions`` (episodes with one),
    ``collision_rate_ub95`` (its one-sided 95 % upper bound, :func:`rate_upper_95`),
    ``safety_overrides`` and ``fallbacks`` (cycles, summed),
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
            mean, half, n = mean_ci(initial_state_values(group, measure))
            row[f"{measure}_mean"], row[f"{measure}_ci95"], row[f"{measure}_n"] = mean, half, n
        row["collisions"] = _count(ok, "collision")
        row["collision_rate_ub95"] = rate_upper_95(row["collisions"], len(ok))
        row["safety_overrides"] = _count(ok, "safety_overrides")
        row["fallbacks"] = _count(ok, "fallbacks")
        row["red_light_violations"] = _count(ok, "red_light_violation")
        row["solver_failures"] = _count(ok, "solver_failures")
        row["deadline_cuts"] = _count(ok, "deadline_cuts")
        row["solve_ms_median"] = _quantile(ok, "solve_ms_median", 0.5)
        row["solve_ms_p95"] = _quantile(ok, "solve_ms_p95", 0.95)
        row["_order"] = group["_order"].min()
        rows.append(row)
    return pd.DataFrame(rows).sort_values("_order").drop(columns="_order").reset_index(drop=True)


def unfinished_trips(trips: pd.DataFrame) -> pd.Series:
    """Per trip row: SUMO's run ended before it arrived (``arrival = -1``, or none)."""
    return pd.to_numeric(trips["arrival"], errors="coerce").fillna(-1.0) < 0


def trips_line(trips: pd.DataFrame) -> str:
    """``trips: N, U unfinished`` (per role), the line under a report's head ("" when
    the study wrote no trips). A trip is unfinished when SUMO's run ended before it
    arrived (``arrival = -1``): at the window's end, or at ``sumo.trip_cap_s``."""
    if trips.empty or "arrival" not in trips:
        return ""
    unfinished = unfinished_trips(trips)
    line = f"\ntrips: {len(trips)}, {int(unfinished.sum())} unfinished"
    if "role" in trips and trips["role"].notna().any():
        roles = trips.assign(_unfinished=unfinished).groupby("role", sort=True)["_unfinished"]
        line += (
            " ("
            + ", ".join(f"{role} {int(n.sum())}/{len(n)}" for role, n in roles)
            + " unfinished)"
        )
    return line


def _count(table: pd.DataFrame, column: str) -> int:
    if column not in table:
        return 0
    return int(pd.to_numeric(table[column].astype("Float64"), errors="coerce").fillna(0).sum())


def _quantile(table: pd.DataFrame, column: str, q: float) -> float:
    if column not in table:
        return math.nan
    values = pd.to_numeric(table[column], errors="coerce").dropna()
    return float(values.quantile(q)) if len(values) else math.nan


def format_report(results: StudyResults, *, markdown: bool = False) -> str:
    """The aggregate table as text (or Markdown), one line per scenario × variant × grid
    point."""
    summary = aggregate(results)
    episodes = results.episodes
    failed = int((episodes["status"] != "ok").sum()) if len(episodes) else 0
    over = (
        "probability-weighted over the enumerated outcomes, then mean ± 95% CI over seeds"
        if is_enumerated(episodes)
        else "mean ± 95% CI over seeds"
    )
    head = (
        f"study {results.name}: {len(episodes)} episodes ({failed} failed"
        + (f", {len(results.missing)} not run yet" if results.missing else "")
        + f"); {over}"
        + trips_line(results.trips)
    )
    if summary.empty:
        return head + "\n(no episodes)"
    grid_keys = [k for k in results.grid_keys if k in summary.columns]
    enumerated = is_enumerated(episodes)
    headings = ["scenario", "variant", *grid_keys, "n", "failed"]
    headings += ["seeds"] if enumerated else []  # initial states with every outcome finished
    headings += [f"{name}" + (f" [{unit}]" if unit else "") for name, unit in MEASURES.values()]
    headings += ["collisions", "≤95%", "red-light", "solver fail", "solve ms med/p95"]
    lines = []
    for _, row in summary.iterrows():
        cells = [str(row["scenario"]), str(row["variant"])]
        cells += [_cell(row[k]) for k in grid_keys]
        cells += [str(row["episodes"]), str(row["failed_episodes"])]
        cells += [str(row["closed_loop_cost_n"])] if enumerated else []
        for measure in MEASURES:
            cells.append(_pm(row[f"{measure}_mean"], row[f"{measure}_ci95"]))
        cells += [str(row["collisions"]), f"{100 * row['collision_rate_ub95']:.1f}%"]
        cells += [str(row["red_light_violations"])]
        cells += [str(row["solver_failures"])]
        cells.append(f"{_num(row['solve_ms_median'])}/{_num(row['solve_ms_p95'])}")
        lines.append(cells)
    return head + "\n" + render_table(headings, lines, 2 + len(grid_keys), markdown=markdown)


def render_table(
    headings: Sequence[str],
    lines: Sequence[Sequence[str]],
    numeric_from: int,
    *,
    markdown: bool = False,
) -> str:
    """Columns aligned as text (numbers right-aligned from ``numeric_from`` on), or a
    Markdown table."""
    if markdown:
        rule = ["---" if i < numeric_from else "---:" for i in range(len(headings))]
        return "\n".join("| " + " | ".join(cells) + " |" for cells in (headings, rule, *lines))
    widths = [max(len(h), *(len(line[i]) for line in lines)) for i, h in enumerate(headings)]

    def render(cells: Sequence[str]) -> str:
        return "  ".join(
            c.ljust(w) if i < numeric_from else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    out = [render(headings), render(["-" * w for w in widths])]
    out += [render(line) for line in lines]
    return "\n".join(out)


# -- paired differences ---------------------------------------------------------------
def variant_labels(results: StudyResults) -> list[str]:
    """The study's planner variants, in study order (those with episodes)."""
    present = list(dict.fromkeys(results.episodes["variant"].dropna()))
    ordered = [v for v in results.meta.get("variants", []) if v in present]
    return ordered + [v for v in present if v not in ordered]


def reference_variant(results: StudyResults, reference: str | None = None) -> str:
    """The variant the others are compared with.

    Args:
        results: the study's tables.
        reference: a variant label (or, when one variant has it, a planner name);
            ``None``: the first variant of planner ``branch``, else the first variant.

    Raises:
        StudyError: no such variant.
    """
    labels = variant_labels(results)
    if not labels:
        raise StudyError(results.directory, None, "no episodes to compare")
    planners = {
        label: str(planner)
        for label, planner in zip(
            results.episodes["variant"], results.episodes["planner"], strict=True
        )
    }
    if reference is None:
        return next((label for label in labels if planners.get(label) == "branch"), labels[0])
    if reference in labels:
        return reference
    by_planner = [label for label in labels if planners.get(label) == reference]
    by_case = [label for label in labels if label.lower() == reference.lower()]
    for candidates in (by_case, by_planner):
        if len(candidates) == 1:
            return candidates[0]
    raise StudyError(
        results.directory,
        "--reference",
        f"no planner variant '{reference}' (variants: {', '.join(labels)})",
    )


def paired_differences(
    results: StudyResults, reference: str | None = None, measure: str = "closed_loop_cost"
) -> pd.DataFrame:
    """Each variant minus the reference variant, paired on the same initial states.

    Pairs are the seeds of a grid point both variants finished (the same initial state,
    SUMO seed and decision draw; with enumerated outcomes, the same outcomes, each
    variant's value its probability-weighted mean). The difference's mean comes with
    the half-width of its 95 % interval, Student's t over the pairs.

    Args:
        results: the study's tables.
        reference: see :func:`reference_variant`.
        measure: the column compared (default: the closed-loop cost).

    Returns:
        One row per scenario × variant (other than the reference) × grid point: the
        grid keys, ``variant``, ``reference``, ``pairs``, ``mean`` and ``reference_mean``
        (over the pairs), ``difference_mean``, ``difference_ci95``.

    Raises:
        StudyError: an unknown reference.
    """
    ref = reference_variant(results, reference)
    table = results.episodes
    grid_keys = [k for k in results.grid_keys if k in table.columns]
    columns = ["scenario", *grid_keys, "variant", "reference", "pairs", "mean", "reference_mean",
               "difference_mean", "difference_ci95"]  # fmt: skip
    values: dict[tuple[str, int, str], pd.Series] = {}
    points: dict[tuple[str, int], dict[str, object]] = {}
    for (scenario, grid_index, variant), group in table.groupby(
        ["scenario", "grid_index", "variant"], sort=False
    ):
        values[(scenario, grid_index, variant)] = initial_state_values(group, measure)
        points.setdefault((scenario, grid_index), {k: group[k].iloc[0] for k in grid_keys})
    rows = []
    for variant in variant_labels(results):
        if variant == ref:
            continue
        for (scenario, grid_index), shown in points.items():
            mine = values.get((scenario, grid_index, variant))
            theirs = values.get((scenario, grid_index, ref))
            if mine is None or theirs is None:
                continue
            pairs = pd.concat([mine.rename("x"), theirs.rename("r")], axis=1, join="inner")
            pairs = pairs.dropna()
            mean, half, n = mean_ci(pairs["x"] - pairs["r"])
            rows.append(
                {
                    "scenario": scenario,
                    **shown,
                    "variant": variant,
                    "reference": ref,
                    "pairs": n,
                    "mean": float(pairs["x"].mean()) if n else math.nan,
                    "reference_mean": float(pairs["r"].mean()) if n else math.nan,
                    "difference_mean": mean,
                    "difference_ci95": half,
                }
            )
    return pd.DataFrame(rows, columns=columns)


def format_paired(
    results: StudyResults, reference: str | None = None, *, markdown: bool = False
) -> str:
    """The paired differences of the closed-loop cost as text (or Markdown); empty
    with fewer than two variants."""
    if len(variant_labels(results)) < 2:
        return ""
    table = paired_differences(results, reference)
    ref = reference_variant(results, reference)
    pairs = "seeds, every outcome weighted" if is_enumerated(results.episodes) else "seeds"
    head = (
        f"paired differences of the closed-loop cost, variant - {ref} over the same "
        f"{pairs}: mean ± 95% CI (Student's t over the pairs); < 0: cheaper than {ref}"
    )
    if table.empty:
        return head + "\n(no pairs)"
    grid_keys = [k for k in results.grid_keys if k in table.columns]
    headings = ["scenario", "variant", *grid_keys, "pairs", "cost", f"{ref} cost", "difference"]
    lines = []
    for _, row in table.iterrows():
        cells = [str(row["scenario"]), str(row["variant"])]
        cells += [_cell(row[k]) for k in grid_keys]
        cells += [str(row["pairs"]), _num(row["mean"]), _num(row["reference_mean"])]
        cells.append(_pm(row["difference_mean"], row["difference_ci95"]))
        lines.append(cells)
    return head + "\n" + render_table(headings, lines, 2 + len(grid_keys), markdown=markdown)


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


def signed_pm(mean: float, half: float, digits: int = 1) -> str:
    """A paired difference as text: ``+1.2 ± 0.3`` (``-`` without a mean)."""
    if mean is None or math.isnan(mean):
        return "-"
    if half is None or math.isnan(half):
        return f"{mean:+.{digits}f}"
    return f"{mean:+.{digits}f} ± {half:.{digits}f}"


def column_sum(group: pd.DataFrame, column: str) -> float:
    """The sum of a numeric column, gaps as 0 (0 without the column)."""
    if column not in group:
        return 0.0
    return float(pd.to_numeric(group[column], errors="coerce").fillna(0).sum())


def per_100_cycles(group: pd.DataFrame, column: str, cycles: float) -> float:
    """A count column per 100 planning cycles (``nan`` without cycles)."""
    return 100.0 * column_sum(group, column) / cycles if cycles else math.nan


# -- the AV's effect on traffic -------------------------------------------------------
#: Per-episode traffic measures from the trips table: column -> (roles, tripinfo field).
TRAFFIC_MEASURES = {
    "hv_time_loss_s": (("deciding_hv", "sumo_hv"), "timeLoss"),
    "hv_duration_s": (("deciding_hv", "sumo_hv"), "duration"),
    "background_time_loss_s": (("background",), "timeLoss"),
    "background_duration_s": (("background",), "duration"),
}


def with_traffic_measures(results: StudyResults) -> StudyResults:
    """``results`` with the episodes' traffic measures as columns: per episode the sum,
    over the HVs' (deciding or SUMO-driven) and the background vehicles' trips, of
    their timeLoss and duration [s] (:data:`TRAFFIC_MEASURES`). An episode with an
    unfinished trip, or none of a role, has NaN there (left out of the pairs): a partial
    trip's time loss is not comparable."""
    episodes = results.episodes.copy()
    trips = results.trips
    if episodes.empty or trips.empty or "role" not in trips:
        for column in TRAFFIC_MEASURES:
            episodes[column] = math.nan
        return replace(results, episodes=episodes)
    incomplete = set(trips.loc[unfinished_trips(trips), "episode_id"])
    for column, (roles, field) in TRAFFIC_MEASURES.items():
        mine = trips[trips["role"].isin(roles)]
        sums = pd.to_numeric(mine[field], errors="coerce").groupby(mine["episode_id"]).sum()
        values = episodes["episode_id"].map(sums).astype(float)
        values[episodes["episode_id"].isin(incomplete)] = math.nan
        episodes[column] = values
    return replace(results, episodes=episodes)


def traffic_effect(results: StudyResults, baseline: str = "idm") -> pd.DataFrame:
    """Each variant's traffic measures minus the ``baseline`` variant's (default the IDM
    planner), paired on the same initial states (:func:`paired_differences`): how much
    time the AV's planner costs the HVs and the background traffic.

    Returns:
        :func:`paired_differences`' rows with a ``measure`` column, one per measure of
        :data:`TRAFFIC_MEASURES`; empty when the study has no such variant.
    """
    measured = with_traffic_measures(results)
    try:
        ref = reference_variant(measured, baseline)
    except StudyError:
        return pd.DataFrame()
    tables = [
        paired_differences(measured, ref, measure).assign(measure=measure)
        for measure in TRAFFIC_MEASURES
    ]
    return pd.concat(tables, ignore_index=True)


def format_traffic_effect(
    results: StudyResults, baseline: str = "idm", *, markdown: bool = False
) -> str:
    """:func:`traffic_effect` as text (or Markdown): per variant and grid point the HVs'
    and the background's summed timeLoss, and the paired difference from the baseline;
    empty without trips or a baseline variant."""
    table = traffic_effect(results, baseline)
    if table.empty or table["pairs"].sum() == 0:
        return ""
    ref = str(table["reference"].iloc[0])
    grid_keys = [k for k in results.grid_keys if k in table.columns]
    head = (
        "the AV's effect on traffic: summed timeLoss [s] of the HVs' and of the "
        f"background vehicles' complete trips per episode, variant - {ref} over the same "
        "seeds (episodes with an unfinished trip left out): mean ± 95% CI; > 0: the "
        f"traffic loses more time than with {ref}"
    )
    loss = table[table["measure"].isin(("hv_time_loss_s", "background_time_loss_s"))]
    headings = ["scenario", "variant", *grid_keys, "pairs"]
    headings += ["HV timeLoss", f"vs {ref}", "background timeLoss", f"vs {ref}"]
    lines = []
    keys = ["scenario", "variant", *grid_keys]
    for _, group in loss.groupby(keys, sort=False, dropna=False):
        hv = group[group["measure"] == "hv_time_loss_s"].iloc[0]
        bg = group[group["measure"] == "background_time_loss_s"].iloc[0]
        cells = [str(hv["scenario"]), str(hv["variant"])] + [_cell(hv[k]) for k in grid_keys]
        cells.append(str(hv["pairs"]))
        for row in (hv, bg):
            cells += [_num(row["mean"]), _pm(row["difference_mean"], row["difference_ci95"])]
        lines.append(cells)
    return head + "\n" + render_table(headings, lines, 2 + len(grid_keys), markdown=markdown)
