"""Figures of studies (matplotlib, imported only when drawing).

- :func:`cost_vs_parameter`: the average closed-loop cost against one numeric grid key
  (the paper's cost against the red-light probability) per planner variant, with 95 %
  confidence bands, and below it each variant's paired difference from a reference;
- :func:`cost_per_variant`: box plots of the cost per planner variant, grouped by grid
  point, with the means marked;
- :func:`study_figures`: the right one(s) for a study directory;
- :func:`cycle_figures`: the paper's single planning cycles (needs the MPC planners).

Every figure is written as PNG and PDF.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .report import (
    initial_state_values,
    is_enumerated,
    mean_ci,
    paired_differences,
    reference_variant,
)
from .tables import StudyResults

#: Axis labels of grid keys (others: the key, with the unit its suffix names).
AXIS_LABELS = {
    "decision.p_red": "probability of a red light $p_{red}$ [-]",
    "decision.types": "HV driver-type probabilities (preset of decision.types)",
    "decision.assumed_p_red": "red probability assumed by the planner [-]",
    "decision.w": "decision-model weight $w$ [-]",
    "decision.a_per_s": "decision-model gain $a$ [1/s]",
    "decision.b_per_s": "decision-model gain $b$ [1/s]",
}
_UNITS = (("_mps2", "m/s²"), ("_mps", "m/s"), ("_per_s", "1/s"), ("_m", "m"), ("_s", "s"))
COST_LABEL = "closed-loop cost [-]"
_PALETTE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
            "tab:pink", "tab:gray", "tab:olive", "tab:cyan")  # fmt: skip


class PlotDependencyError(RuntimeError):
    """matplotlib is not installed."""


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise PlotDependencyError(
            "figures need matplotlib: pip install 'sumo_branch[plot]'"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def axis_label(key: str) -> str:
    """A readable axis label with units for a dotted scenario key."""
    if key in AXIS_LABELS:
        return AXIS_LABELS[key]
    for suffix, unit in _UNITS:
        if key.endswith(suffix):
            return f"{key} [{unit}]"
    return key


def _save(fig: Any, path: Path) -> list[Path]:
    from ..figures import save_figure

    return save_figure(fig, path.with_suffix(".png"))


def _ok(results: StudyResults) -> pd.DataFrame:
    """The finished episodes' costs; a study that enumerates the decision's outcomes
    gives one row per initial state, its cost the probability-weighted mean of its
    outcomes' (the report's values)."""
    episodes = results.episodes
    if not is_enumerated(episodes):
        return episodes[(episodes["status"] == "ok") & episodes["closed_loop_cost"].notna()]
    keys = ["scenario", "variant", "grid_index"]
    keys += [k for k in results.grid_keys if k in episodes.columns]
    rows = []
    for values, group in episodes.groupby(keys, sort=False, dropna=False):
        for seed, cost in initial_state_values(group, "closed_loop_cost").dropna().items():
            rows.append({**dict(zip(keys, values, strict=True)), "seed": seed,
                         "closed_loop_cost": cost})  # fmt: skip
    return pd.DataFrame(rows, columns=[*keys, "seed", "closed_loop_cost"])


def _over(results: StudyResults) -> str:
    if is_enumerated(results.episodes):
        return "seeds, outcomes probability-weighted"
    return "seeds"


def cost_vs_parameter(
    results: StudyResults, key: str, path: Path, reference: str | None = None
) -> list[Path]:
    """Average closed-loop cost against a numeric grid key, one line per variant; with
    several variants, below it each variant's paired difference from the reference.

    Args:
        results: the study's tables.
        key: the grid key on the x axis (e.g. ``decision.p_red``).
        path: output file (``.png``; a ``.pdf`` is written beside it).
        reference: the variant of the lower panel's zero line (see
            :func:`~sumo_branch.study.report.reference_variant`).

    Returns:
        The files written.
    """
    plt = _pyplot()
    ok = _ok(results)
    groups = list(ok.groupby(["scenario", "variant"], sort=False))
    paired = len(groups) > 1 and ok["scenario"].nunique() == 1
    if paired:
        fig, (ax, below) = plt.subplots(
            2, 1, figsize=(6.4, 6.6), sharex=True, gridspec_kw={"height_ratios": [3, 2]}
        )
    else:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
    colours = {}
    for index, ((scenario, variant), group) in enumerate(groups):
        points = []
        for x, at_x in group.groupby(key, sort=True):
            mean, half, _ = mean_ci(at_x["closed_loop_cost"])
            points.append((float(x), mean, 0.0 if math.isnan(half) else half))
        x, mean, half = (np.array(v) for v in zip(*points, strict=True))
        colour = colours[variant] = _PALETTE[index % len(_PALETTE)]
        label = variant if ok["scenario"].nunique() == 1 else f"{scenario}: {variant}"
        ax.plot(x, mean, "o-", color=colour, label=label, markersize=4)
        ax.fill_between(x, mean - half, mean + half, color=colour, alpha=0.2, linewidth=0)
    ax.set_ylabel(f"average {COST_LABEL}")
    ax.set_title(f"{results.name}: mean, 95% band over {_over(results)}", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, title="planner", title_fontsize=8)
    if paired:
        ref = reference_variant(results, reference)
        table = paired_differences(results, ref)
        below.axhline(0.0, color=colours.get(ref, "black"), linewidth=1.2, label=ref)
        for variant, rows in table.groupby("variant", sort=False):
            rows = rows.sort_values(key)
            x = rows[key].to_numpy(dtype=float)
            mean = rows["difference_mean"].to_numpy(dtype=float)
            half = np.nan_to_num(rows["difference_ci95"].to_numpy(dtype=float))
            colour = colours.get(variant, "gray")
            below.plot(x, mean, "o-", color=colour, label=variant, markersize=3)
            below.fill_between(x, mean - half, mean + half, color=colour, alpha=0.2, linewidth=0)
        below.set_ylabel(f"cost - {ref}'s, paired [-]", fontsize=9)
        below.set_title(f"paired difference from {ref} (same initial states), 95% CI", fontsize=9)
        below.grid(True, alpha=0.3)
        ax = below
    ax.set_xlabel(axis_label(key))
    fig.tight_layout()
    return _save(fig, path)


def cost_per_variant(results: StudyResults, path: Path) -> list[Path]:
    """Box plots of the closed-loop cost per planner variant, grouped by grid point.

    Args:
        results: the study's tables.
        path: output file (``.png``; a ``.pdf`` is written beside it).

    Returns:
        The files written.
    """
    plt = _pyplot()
    ok = _ok(results)
    variants = list(dict.fromkeys(ok["variant"]))
    keys = [k for k in results.grid_keys if k in ok.columns]
    ok = ok.assign(_point=ok.apply(lambda r: _point_label(r, keys), axis=1) if keys else "")
    points = list(dict.fromkeys(ok["_point"]))
    width = 0.8 / max(1, len(variants))
    boxes_wide = 0.55 * len(points) * max(1, len(variants))
    fig, ax = plt.subplots(figsize=(min(14.0, max(6.4, boxes_wide)), 4.4))
    for v_index, variant in enumerate(variants):
        colour = _PALETTE[v_index % len(_PALETTE)]
        data, positions = [], []
        for p_index, point in enumerate(points):
            values = ok[(ok["variant"] == variant) & (ok["_point"] == point)]["closed_loop_cost"]
            if len(values):
                data.append(values.to_numpy(dtype=float))
                positions.append(p_index + (v_index - (len(variants) - 1) / 2) * width)
        if not data:
            continue
        boxes = ax.boxplot(
            data, positions=positions, widths=width * 0.85, patch_artist=True, showfliers=True,
            medianprops={"color": "black"}, flierprops={"markersize": 3},
        )  # fmt: skip
        for box in boxes["boxes"]:
            box.set_facecolor(colour)
            box.set_alpha(0.6)
        means = [float(np.mean(d)) for d in data]
        ax.plot(positions, means, "D", color="black", markersize=3)
        ax.plot([], [], "s", color=colour, alpha=0.6, label=variant)
    ax.plot([], [], "D", color="black", markersize=3, label="mean")
    ax.set_xticks(range(len(points)))
    ax.set_xticklabels(points if keys else [""], fontsize=8)
    ax.set_xlabel(", ".join(axis_label(k) for k in keys) if keys else "planner variant")
    ax.set_ylabel(COST_LABEL)
    ax.set_title(f"{results.name}: closed-loop cost per planner variant", fontsize=9)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8, title="planner", title_fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _point_label(row: pd.Series, keys: Sequence[str]) -> str:
    parts = []
    for key in keys:
        value = row[key]
        text = f"{value:g}" if isinstance(value, float) else str(value)
        parts.append(text if len(keys) == 1 else f"{key.split('.')[-1]}={text}")
    return "\n".join(parts)


def study_figures(results: StudyResults, out_dir: Path) -> list[Path]:
    """The figure of a study: cost against its grid key when the grid is one numeric key
    with several values (e.g. ``decision.p_red``), box plots of cost per variant and
    grid point otherwise."""
    out_dir = Path(out_dir)
    if _ok(results).empty:
        return []
    episodes = results.episodes
    keys = results.grid_keys
    if (
        len(keys) == 1
        and keys[0] in episodes.columns
        and pd.api.types.is_numeric_dtype(episodes[keys[0]])
        and episodes[keys[0]].nunique() > 1
    ):
        name = f"{results.name}_cost_vs_{keys[0].split('.')[-1]}"
        return cost_vs_parameter(results, keys[0], out_dir / f"{name}.png")
    return cost_per_variant(results, out_dir / f"{results.name}_cost_per_variant.png")


# -- the paper's single planning cycles -------------------------------------------------
def _cycle_cases() -> list[tuple[str, set[str], Callable[[Path], list[Path]]]]:
    return [
        ("traffic light: Robust, Contingency and Branch one cycle before s_br",
         {"robust", "contingency", "branch"}, _light_cycles),
        ("merge: Branch vs Robust", {"branch", "robust"}, _merge_cycles),
        ("merge from standstill: non-interactive vs interaction-aware", {"branch"},
         _interaction_cycles),
        ("intersection: fixed vs adaptive probabilities", {"branch"}, _intersection_cycles),
    ]  # fmt: skip


def cycle_figures(out_dir: Path, note: Callable[[str], None] = print) -> list[Path]:
    """The paper's single-cycle figures, each skipped with a note when its planners are
    not registered or it cannot be drawn.

    Args:
        out_dir: where to write them.
        note: receives one line per skipped figure.

    Returns:
        The files written.
    """
    from ..planners import planner_names

    known = planner_names()
    written: list[Path] = []
    for title, needed, draw in _cycle_cases():
        missing = sorted(needed - set(known))
        if missing:
            note(f"skipped single-cycle figure ({title}): planner(s) {', '.join(missing)} "
                 "not registered")  # fmt: skip
            continue
        try:
            written += draw(Path(out_dir))
        except Exception as err:  # one figure that fails does not stop the others
            note(f"skipped single-cycle figure ({title}): {type(err).__name__}: {err}")
    return written


def _cycle(scenario_name: str, planner: str, at_s: float, **overrides: Any) -> Any:
    from ..planners import make_planner
    from ..scenario import load_scenario
    from ..single_cycle import plan_at

    scenario = load_scenario(scenario_name, **{"planner.name": planner, **overrides})
    return plan_at(scenario, make_planner(planner, scenario), at_s).plan


def _plan_files(plans: dict[str, Any], stem: str, title: str, out_dir: Path) -> list[Path]:
    from ..figures import plan_figure

    written = []
    for variant, plan in plans.items():
        fig = plan_figure(plan, f"{title}: {variant}")
        written += _save(fig, out_dir / f"{stem}_{variant.replace(' ', '_')}.png")
    return written


def _light_cycles(out_dir: Path) -> list[Path]:
    from ..scenario import load_scenario

    plt = _pyplot()
    # Identical initial states for every planner, one planning period before s_br: the
    # AV knows the light is there but not its colour.
    settings = load_scenario("traffic_light").settings
    before = settings.ego.depart_speed_mps * settings.planner.period_s + 0.5
    start = {"ego.depart_pos_m": settings.decision.s_br_m - before}  # type: ignore[union-attr]
    plans = {
        "Robust": _cycle("traffic_light", "robust", 0.0, **start),
        "Contingency": _cycle("traffic_light", "contingency", 0.0, **start),
        "Branch": _cycle(
            "traffic_light", "branch", 0.0, **start, **{"decision.assumed_p_red": 0.5}
        ),
    }
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    styles = {"green": "-", "red": "--"}
    for index, (name, plan) in enumerate(plans.items()):
        colour = _PALETTE[index]
        for branch in plan.branches:
            style = styles.get(branch.policy, ":")
            label = f"{name}, {branch.policy} (P={branch.probability:.2f})"
            ax.plot(branch.av.t_s, branch.av.v_mps, style, color=colour, label=label)
    ax.ticklabel_format(axis="y", useOffset=False)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("planned AV velocity [m/s]")
    ax.set_title(
        f"traffic light: one planning cycle before s_br ({before:.1f} m before it), "
        "colour not yet seen",
        fontsize=9,
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, title="planner, branch (solid: green, dashed: red)", title_fontsize=7)
    fig.tight_layout()
    return _save(fig, out_dir / "cycle_traffic_light.png")


def _merge_cycles(out_dir: Path) -> list[Path]:
    plans = {name: _cycle("merge", name, 1.0) for name in ("branch", "robust")}
    return _plan_files(plans, "cycle_merge", "merge, t = 1 s", out_dir)


def _interaction_cycles(out_dir: Path) -> list[Path]:
    # The paper's interaction case (scenario merge_standstill): the AV starts from a
    # standstill before the merge point, the HV comes faster than the AV's cruise speed.
    plans = {
        kind: _cycle("merge_standstill", "branch", 0.0, **{"planner.interaction": on})
        for kind, on in (("non-interactive", False), ("interaction-aware", True))
    }
    return _plan_files(plans, "cycle_merge_standstill", "merge from standstill", out_dir)


def _intersection_cycles(out_dir: Path) -> list[Path]:
    plans = {
        kind: _cycle("intersection", "branch", 0.0, **{"planner.fixed_probabilities": on})
        for kind, on in (("fixed probabilities", True), ("adapting probabilities", False))
    }
    return _plan_files(plans, "cycle_intersection", "intersection", out_dir)
