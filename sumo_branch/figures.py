"""Figures of single planning cycles (matplotlib, imported only when drawing).

``plan_figure`` draws the paper's single-cycle views: the planned AV and predicted HV
velocity profiles per branch, and (with an HV) the path lengths relative to the HV's
reference branch (``keep`` at the merge), with the instants each vehicle crosses its
conflict point marked. With several HVs it draws every scenario's AV plan and each HV's
predicted path in the conflict frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .palette import BRANCH_RGB, branch_hex
from .planners.base import Plan

#: Colour of each branch policy (the same in sumo-gui and in the animations).
BRANCH_COLOURS = {policy: branch_hex(policy) for policy in BRANCH_RGB}


def _crossing_time(t: np.ndarray, xi: np.ndarray) -> float | None:
    above = np.nonzero(xi >= 0.0)[0]
    if above.size == 0 or above[0] == 0:
        return None
    k = int(above[0])
    return float(t[k - 1] + (0.0 - xi[k - 1]) / (xi[k] - xi[k - 1]) * (t[k] - t[k - 1]))


def plan_figure(plan: Plan, title: str = "", reference_policy: str = "keep") -> Any:
    """A matplotlib figure of one plan.

    Args:
        plan: the plan to draw (its branches).
        title: figure title.
        reference_policy: HV branch whose predicted path is subtracted in the path plot
            (falls back to the first branch with an HV prediction).

    Returns:
        The ``matplotlib.figure.Figure``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if any(b.humans for b in plan.branches):
        return _joint_plan_figure(plan, title)
    has_hv = any(b.hv is not None for b in plan.branches)
    rows = 2 if has_hv else 1
    fig, axes = plt.subplots(rows, 1, figsize=(7.0, 3.2 * rows), sharex=True, squeeze=False)
    ax_v = axes[-1, 0]
    for branch in plan.branches:
        colour = BRANCH_COLOURS.get(branch.policy)
        label = f"{branch.policy} (P={branch.probability:.2f}"
        label += f", AV {branch.order})" if branch.order != "none" else ")"
        ax_v.plot(branch.av.t_s, branch.av.v_mps, "-", color=colour, label=f"AV, {label}")
        if branch.hv is not None:
            ax_v.plot(
                branch.hv.t_s, branch.hv.v_mps, "--", color=colour, label=f"HV {branch.policy}"
            )
    ax_v.set_xlabel("time [s]")
    ax_v.set_ylabel("velocity [m/s]")
    ax_v.grid(True, alpha=0.3)
    ax_v.legend(fontsize=7, ncol=2)
    if has_hv:
        ax_s = axes[0, 0]
        with_hv = [b for b in plan.branches if b.hv is not None]
        reference = next((b for b in with_hv if b.policy == reference_policy), with_hv[0])
        ref_xi = reference.hv.xi_m  # type: ignore[union-attr]
        for branch in with_hv:
            colour = BRANCH_COLOURS.get(branch.policy)
            ax_s.plot(branch.av.t_s, branch.av.xi_m - ref_xi, "-", color=colour)
            ax_s.plot(branch.hv.t_s, branch.hv.xi_m - ref_xi, "--", color=colour)  # type: ignore[union-attr]
            for trajectory in (branch.av, branch.hv):
                t_cross = _crossing_time(trajectory.t_s, trajectory.xi_m)  # type: ignore[union-attr]
                if t_cross is not None:
                    offset = np.interp(t_cross, trajectory.t_s, trajectory.xi_m - ref_xi)  # type: ignore[union-attr]
                    ax_s.plot([t_cross], [offset], "o", color=colour, markersize=6)
        ax_s.set_ylabel(f"path length - HV '{reference.policy}' [m]")
        ax_s.grid(True, alpha=0.3)
        ax_s.set_title(
            "solid: AV plan, dashed: HV prediction, o: conflict point crossed", fontsize=8
        )
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


#: Colours of the HVs in a plan over several (by their order in the scenario).
HUMAN_COLOURS = ("#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2")


def _joint_plan_figure(plan: Plan, title: str) -> Any:
    """A plan over several HVs: per scenario (branch) the AV's planned path and speed,
    and each HV's predicted path, in the conflict frame (``xi = 0``: the conflict point).

    Line widths follow the scenarios' probabilities; the AV's colour is the scenario's,
    each HV has one colour (dashed).
    """
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_v) = plt.subplots(2, 1, figsize=(8.0, 7.0), sharex=True)
    cmap = plt.get_cmap("viridis")
    n = len(plan.branches)
    ids = [h.vehicle_id for h in plan.branches[0].humans]
    for index, branch in enumerate(plan.branches):
        colour = cmap(index / max(n - 1, 1))
        width = 0.8 + 3.0 * branch.probability
        label = f"{branch.policy} (P={branch.probability:.2f}, {branch.order})"
        ax_s.plot(branch.av.t_s, branch.av.xi_m, "-", color=colour, lw=width, label=label)
        ax_v.plot(branch.av.t_s, branch.av.v_mps, "-", color=colour, lw=width)
        for i, human in enumerate(branch.humans):
            if not human.present:
                continue
            hv = human.trajectory
            ax_s.plot(
                hv.t_s,
                hv.xi_m,
                "--",
                color=HUMAN_COLOURS[i % len(HUMAN_COLOURS)],
                lw=0.6 + 1.5 * branch.probability,
                alpha=0.7,
                label=f"HV {human.vehicle_id}" if index == 0 else None,
            )
    ax_s.axhline(0.0, color="0.4", lw=0.8, ls=":")
    ax_s.set_ylabel("path length to the conflict point [m]")
    ax_s.set_title(
        f"solid: AV plan per scenario ({n} of them), dashed: HVs {', '.join(ids)}; "
        "dotted: conflict point",
        fontsize=8,
    )
    ax_s.grid(True, alpha=0.3)
    ax_s.legend(fontsize=6, ncol=2, loc="upper left")
    ax_v.set_xlabel("time [s]")
    ax_v.set_ylabel("AV velocity [m/s]")
    ax_v.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def save_figure(fig: Any, path: Path) -> list[Path]:
    """Save as ``path`` (its suffix decides the format; ``.png`` also writes a ``.pdf``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    written = [path]
    if path.suffix == ".png":
        pdf = path.with_suffix(".pdf")
        fig.savefig(pdf)
        written.append(pdf)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return written
