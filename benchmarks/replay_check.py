"""Behaviour harness: record what the planners answer, and compare two recordings.

A refactor that must not change behaviour is checked by recording before and after and
comparing the two files::

    PYTHONPATH=. python -m benchmarks.replay_check record /tmp/before.json
    PYTHONPATH=. python -m benchmarks.replay_check record /tmp/after.json
    PYTHONPATH=. python -m benchmarks.replay_check compare /tmp/before.json /tmp/after.json

A recording holds

- ``replay``: every recorded case of ``benchmarks/problems/*.json`` replayed through every
  tree MPC planner the way :func:`benchmarks.bench.time_default` does; per cycle the
  chosen orders, ``u0`` [m/s^2], the cost, the solver status and whether it fell back;
- ``reference``: per case and planner, the benchmark's answers on a few cycles
  (:func:`benchmarks.bench.check_case`: the tight solution and the reference route);
- ``closed_loop``: a fixed sample of closed-loop episodes (every shipped scenario x every
  planner incl. ``idm`` x seeds 0-2, a few study variants, and two random initial states
  per scenario and planner); per episode ``closed_loop_cost``, ``min_gap_m``,
  ``hv_decision`` and the counts of fallbacks and solver failures.

``compare`` prints the largest relative difference per section and every differing
entry, and exits 1 when any number differs by more than ``--rtol`` (default 1e-9) or any
label differs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

#: Tree MPC planners replayed on the recorded cases.
MPC_PLANNERS = ("branch", "robust", "prescient", "contingency")
#: Planners of the closed-loop sample.
LOOP_PLANNERS = (*MPC_PLANNERS, "idm")
#: Episode seeds of the closed-loop sample.
LOOP_SEEDS = (0, 1, 2)
#: Seeds whose random initial state (``Scenario.with_random_initial``) is also run.
RANDOM_SEEDS = (11, 12)
#: Study variants run in closed loop too: (scenario, planner, overrides).
VARIANTS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("intersection", "branch", {"planner.fixed_probabilities": True}),
    ("intersection", "branch", {"planner.interaction": False}),
    ("merge_standstill", "branch", {"planner.interaction": False}),
    ("traffic_light", "branch", {"decision.assumed_p_red": 0.5}),
    ("traffic_light", "contingency", {"decision.p_red": 0.9}),
)
#: Cycles of each case on which the benchmark's answers are recorded: (checked, reference).
REFERENCE_CYCLES = ((0, 40), (40,))


def _number(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return repr(x)
    return x


def _status(plan: Any) -> str:
    combos = plan.info.get("combinations")
    if not combos:
        return str(plan.info.get("status", ""))
    return ";".join(f"{'-'.join(c['orders'])}:{c['status']}" for c in combos)


def record_replay() -> list[dict[str, Any]]:
    """Every recorded case through every tree MPC planner, one row per cycle."""
    from sumo_branch.planners import make_planner

    from .problems import load_cases

    rows = []
    for case in load_cases():
        scenario = case.load_scenario()
        for planner_name in MPC_PLANNERS:
            planner = make_planner(planner_name, scenario)
            for index, observation in enumerate(case.observations):
                plan = planner.plan(observation)
                orders = plan.info.get("orders")
                rows.append(
                    {
                        "key": f"{case.name}/{planner_name}/{index}",
                        "orders": None if orders is None else list(orders),
                        "u0": _number(float(plan.u0_mps2)),
                        "cost": _number(float(plan.cost)),
                        "status": _status(plan),
                        "fallback": bool(plan.fallback),
                    }
                )
    return rows


def record_reference() -> list[dict[str, Any]]:
    """The benchmark's answers (tight solution, reference route) on a few cycles."""
    from .bench import check_case
    from .problems import load_cases

    check, reference_at = REFERENCE_CYCLES
    rows = []
    for case in load_cases():
        for planner_name in MPC_PLANNERS:
            item = check_case((case.name, planner_name, list(check), list(reference_at), None))
            for index, entry in sorted(item["checks"].items()):
                truth = entry["truth"]
                rows.append(
                    {
                        "key": f"{case.name}/{planner_name}/{index}/tight",
                        "orders": truth["orders"],
                        "u0": _number(truth["u0"]),
                        "cost": _number(truth["cost"]),
                    }
                )
            for index, ref in sorted(item["references"].items()):
                rows.append(
                    {
                        "key": f"{case.name}/{planner_name}/{index}/reference",
                        "u0": _number(ref["u0"]),
                        "cost": _number(ref["cost"]),
                        "fallback": ref["fallback"],
                    }
                )
    return rows


def _episodes() -> Iterator[tuple[str, str, dict[str, Any], int, bool]]:
    from sumo_branch.scenario import shipped_scenarios

    for name in shipped_scenarios():
        for planner in LOOP_PLANNERS:
            for seed in LOOP_SEEDS:
                yield name, planner, {}, seed, False
            for seed in RANDOM_SEEDS:
                yield name, planner, {}, seed, True
    for name, planner, overrides in VARIANTS:
        for seed in LOOP_SEEDS:
            yield name, planner, overrides, seed, False


def record_closed_loop() -> list[dict[str, Any]]:
    """The fixed sample of closed-loop episodes, one row per episode."""
    from sumo_branch.cosim import run_episode
    from sumo_branch.planners import make_planner
    from sumo_branch.scenario import load_scenario

    rows = []
    for name, planner_name, overrides, seed, random_initial in _episodes():
        scenario = load_scenario(name)
        if overrides:
            scenario = scenario.with_overrides(**overrides)
        if random_initial:
            scenario = scenario.with_random_initial(seed)
        result = run_episode(scenario, make_planner(planner_name, scenario), seed=seed)
        summary = result.summary
        tag = ",".join(f"{k}={v}" for k, v in sorted(overrides.items()))
        suffix = "/random" if random_initial else ""
        rows.append(
            {
                "key": f"{name}/{planner_name}/{tag}/seed{seed}{suffix}",
                "closed_loop_cost": _number(summary["closed_loop_cost"]),
                "min_gap_m": _number(summary["min_gap_m"]),
                "hv_decision": summary["hv_decision"],
                "collision": summary["collision"],
                "fallbacks": summary["fallbacks"],
                "solver_failures": summary["solver_failures"],
            }
        )
    return rows


def record(path: Path, sections: Sequence[str]) -> None:
    """Record the chosen sections into ``path`` (JSON)."""
    from .bench import _single_threaded

    _single_threaded()
    recorders = {
        "replay": record_replay,
        "reference": record_reference,
        "closed_loop": record_closed_loop,
    }
    document: dict[str, Any] = {}
    for section in sections:
        start = time.perf_counter()
        document[section] = recorders[section]()
        print(f"{section}: {len(document[section])} rows, {time.perf_counter() - start:.0f} s")
    path.write_text(json.dumps(document, indent=1))


def _relative(a: float, b: float) -> float:
    if a == b:
        return 0.0
    return abs(a - b) / max(abs(a), abs(b), 1e-12)


def _differences(old: dict[str, Any], new: dict[str, Any]) -> Iterator[tuple[str, float, Any, Any]]:
    for field in sorted(set(old) | set(new)):
        if field == "key":
            continue
        a, b = old.get(field), new.get(field)
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
            yield field, _relative(float(a), float(b)), a, b
        elif a != b:
            yield field, math.inf, a, b


def compare(old_path: Path, new_path: Path, rtol: float = 1e-9) -> int:
    """Print the differences between two recordings; 1 when any exceeds ``rtol``."""
    old_doc = json.loads(old_path.read_text())
    new_doc = json.loads(new_path.read_text())
    failed = False
    for section in sorted(set(old_doc) & set(new_doc)):
        old_rows = {r["key"]: r for r in old_doc[section]}
        new_rows = {r["key"]: r for r in new_doc[section]}
        missing = sorted(set(old_rows) ^ set(new_rows))
        worst = 0.0
        differing = []
        for key in sorted(set(old_rows) & set(new_rows)):
            for field, rel, a, b in _differences(old_rows[key], new_rows[key]):
                worst = max(worst, rel)
                if rel > rtol:
                    differing.append(f"  {key} {field}: {a} -> {b} (rel {rel:.3g})")
        print(
            f"{section}: {len(old_rows)} rows, max relative difference {worst:.3g}, "
            f"{len(differing)} beyond {rtol:g}, {len(missing)} rows in one file only"
        )
        for line in differing[:50]:
            print(line)
        failed = failed or bool(differing) or bool(missing)
    return 1 if failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``record OUT [--sections ...]`` or ``compare OLD NEW [--rtol X]``."""
    parser = argparse.ArgumentParser(prog="replay_check", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("out", type=Path)
    rec.add_argument(
        "--sections",
        nargs="+",
        default=["replay", "reference", "closed_loop"],
        choices=["replay", "reference", "closed_loop"],
    )
    cmp_ = sub.add_parser("compare")
    cmp_.add_argument("old", type=Path)
    cmp_.add_argument("new", type=Path)
    cmp_.add_argument("--rtol", type=float, default=1e-9)
    args = parser.parse_args(argv)
    if args.command == "record":
        record(args.out, args.sections)
        return 0
    return compare(args.old, args.new, args.rtol)


if __name__ == "__main__":
    sys.exit(main())
