"""Each cycle's plan of an episode as a file: ``<prefix>plans.jsonl`` beside the trajectory.

One JSON object per line. The first line is the header: what is needed to draw the plans
without the scenario file (network, routes, conflict points)::

    {"header": {"format": 1, "scenario": "merge", "planner": "branch", "seed": 0,
                "kind": "driver_type", "network_file": "/.../merge.net.xml",
                "ego_route": [...], "human_route": [...] or null,
                "ego_s_conflict_m": 303.88, "human_s_conflict_m": ... or null,
                "ego_zone_length_m": 0.0, "human_zone_length_m": ..., "period_s": 0.2,
                "humans": [{"id": ..., "route": [...], "s_conflict_m": ...}, ...]}}

then one line per planning cycle, ``{"t": <time [s]>, "plan": <Plan.to_dict()>}`` with
every branch's probability, policy, order and the AV's and HV's predicted ``t`` [s],
``s`` (= ``xi = s - s_conflict``) [m], ``v`` [m/s], ``u`` [m/s^2] (with several HVs,
each HV's under ``humans``, in its own conflict's frame: the header's ``humans``). The plan's
``info["combinations"]`` (the per-combination solver log) is left out: it is the bulk of
the plan and the solver's business, not the tree's.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .planners.base import BranchPlan, HumanBranchPlan, Plan, Trajectory

if TYPE_CHECKING:
    from .scenario import Scenario

#: Version of the plans file format.
PLANS_FORMAT = 1

#: ``info`` entries not written (bulky solver logs).
_DROPPED_INFO = ("combinations",)


def plans_header(scenario: Scenario, planner_name: str, seed: int) -> dict[str, Any]:
    """The header line of an episode's plans file (see the module docstring)."""
    settings = scenario.settings
    human = settings.human if scenario.human_conflict is not None else None
    return {
        "format": PLANS_FORMAT,
        "scenario": scenario.name,
        "planner": planner_name,
        "seed": seed,
        "kind": scenario.kind,
        "network_file": str(scenario.network_file),
        "ego_route": list(settings.ego.route),
        "human_route": None if human is None else list(human.route),
        "ego_s_conflict_m": scenario.ego_conflict.s_conflict_m,
        "human_s_conflict_m": (
            None if scenario.human_conflict is None else scenario.human_conflict.s_conflict_m
        ),
        "ego_zone_length_m": scenario.ego_conflict.zone_length_m,
        "human_zone_length_m": (
            None if scenario.human_conflict is None else scenario.human_conflict.zone_length_m
        ),
        "period_s": settings.planner.period_s,
        "duration_s": settings.duration_s,
        # every HV's road (a plan over several HVs names them by these ids)
        "humans": [
            {
                "id": human.vehicle_id,
                "route": list(human.settings.route),
                "s_conflict_m": human.conflict.s_conflict_m,
            }
            for human in scenario.humans
        ],
    }


def plan_line(t_s: float, plan: Plan) -> dict[str, Any]:
    """One cycle's line: ``{"t": t, "plan": ...}`` without the bulky solver log."""
    document = plan.to_dict()
    document["info"] = {k: v for k, v in document["info"].items() if k not in _DROPPED_INFO}
    return {"t": float(t_s), "plan": document}


def write_plans(path: Path, header: Mapping[str, Any], plans: Iterable[tuple[float, Plan]]) -> Path:
    """Write an episode's plans file.

    Args:
        path: the ``.jsonl`` file (written whole).
        header: from :func:`plans_header`.
        plans: ``(time [s], Plan)`` of every planning cycle.

    Returns:
        ``path``.
    """
    lines = [json.dumps({"header": dict(header)})]
    lines += [json.dumps(plan_line(t, plan), default=_jsonable) for t, plan in plans]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def read_plans(path: Path) -> tuple[dict[str, Any], list[tuple[float, Plan]]]:
    """Read a plans file.

    Args:
        path: the ``.jsonl`` file of :func:`write_plans`.

    Returns:
        The header and ``(time [s], Plan)`` per cycle.

    Raises:
        ValueError: not a plans file (no header line, or an unknown format).
    """
    try:
        with path.open(encoding="utf-8") as stream:
            lines = [json.loads(line) for line in stream if line.strip()]
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: cannot read it: {err}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: line {err.lineno}: not JSON ({err.msg})") from None
    if not lines or not isinstance(lines[0], dict) or "header" not in lines[0]:
        raise ValueError(f"{path}: not a plans file (its first line is no header)")
    header = lines[0]["header"]
    if header.get("format") != PLANS_FORMAT:
        raise ValueError(f"{path}: plans format {header.get('format')!r}, expected {PLANS_FORMAT}")
    plans = []
    for number, line in enumerate(lines[1:], start=2):
        try:
            plans.append((float(line["t"]), plan_from_dict(line["plan"])))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: line {number}: not a plan ({err!r})") from None
    return header, plans


def plan_from_dict(document: Mapping[str, Any]) -> Plan:
    """Rebuild a :class:`Plan` from its ``Plan.to_dict`` form."""

    def trajectory(d: Mapping[str, list[float]] | None) -> Trajectory | None:
        if d is None:
            return None
        return Trajectory(*(np.asarray(d[key], dtype=float) for key in ("t", "s", "v", "u")))

    def humans(d: Mapping[str, Mapping[str, Any]] | None) -> tuple[HumanBranchPlan, ...]:
        return tuple(
            HumanBranchPlan(
                vehicle_id,
                h["policy"],
                h["order"],
                trajectory(h),  # type: ignore[arg-type]
                bool(h.get("present", True)),
            )
            for vehicle_id, h in (d or {}).items()
        )

    branches = tuple(
        BranchPlan(
            b["policy"],
            float(b["probability"]),
            b["order"],
            trajectory(b["av"]),  # type: ignore[arg-type]
            trajectory(b["hv"]),
            humans(b.get("humans")),
            b.get("tied_steps"),
        )
        for b in document["branches"]
    )
    cost = document.get("cost")
    return Plan(
        u0_mps2=float(document["u0"]),
        status=document.get("status", "ok"),
        solve_ms=float(document.get("solve_ms", 0.0)),
        cost=float("nan") if cost is None else float(cost),
        branches=branches,
        fallback=bool(document.get("fallback", False)),
        info=dict(document.get("info", {})),
    )


def _jsonable(value: Any) -> Any:
    """numpy scalars and arrays in ``info`` as plain JSON."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
