"""Planning time against the number of HVs: merge streams of 1-5 deciding HVs.

For each N the stream is ``scenarios/merge_stream.toml`` with N HVs 25 m apart (the
first N of its three, more appended behind the tail), from the file's fixed initial
state: a seed re-draws only the HVs' decisions. Two runs per N and seed:

- at the default deadline (100 ms), the whole episode: the closed-loop cost, collisions,
  fallbacks, cycles the deadline cut, and the cycle times (median, p95, max);
- without a deadline (``inf``, the whole tree searched every cycle), the first
  ``--inf-until`` seconds (the cycles before the HVs decide, the hardest): the cycle
  times and the number of NLP solves per cycle, i.e. what the search costs as N grows.

``--deadlines 70 100 130`` adds, per N and seed, the whole episode at each of those
deadlines [ms] (closed-loop cost, cut cycles, fallbacks): what a slower or a faster host
would do with the default 100 ms, since the cuts follow the host's speed.

With N = 1 the one-HV planner runs (its exact search with bounds). A calibration time
(one fixed Ipopt solve, :func:`benchmarks.bench.calibrate`) is recorded
so that runs on different hosts compare by ratio. Run it with nothing else on the
machine::

    PYTHONPATH=. python -m benchmarks.multi_hv --out docs/benchmark/multi_hv.json --markdown
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from sumo_branch.cosim import run_episode
from sumo_branch.planners.mpc.joint_planner import PRUNED_METHOD
from sumo_branch.planners.registry import make_planner
from sumo_branch.scenario import Scenario, build_scenario, load_scenario

#: Spacing of the HVs appended behind the shipped stream's tail [m].
SPACING_M = 25.0


def stream(n_humans: int, deadline_ms: float) -> Scenario:
    """``merge_stream`` with ``n_humans`` HVs (1-5) at the given deadline [ms]."""
    base = load_scenario("merge_stream")
    humans = [h.model_dump() for h in base.settings.humans]
    while len(humans) < n_humans:
        tail = dict(humans[-1])
        tail["depart_pos_m"] = tail["depart_pos_m"] - SPACING_M
        tail["id"] = None
        humans.append(tail)
    data = base.settings.model_dump()
    data["humans"] = humans[:n_humans]
    data["initial"] = {}
    data["planner"]["deadline_ms"] = deadline_ms
    return build_scenario(base.file, data)


def _times(plans: list[Any]) -> dict[str, float]:
    ms = np.array([p.solve_ms for _, p in plans])
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
    }


def _at_deadline(n_humans: int, seed: int, deadline_ms: float) -> tuple[Any, dict[str, Any]]:
    """The whole episode of one N and seed at a deadline [ms]: its result, and its
    closed-loop cost, collisions, fallbacks, cut cycles and cycles."""
    scenario = stream(n_humans, deadline_ms)
    planner = make_planner("branch", scenario)
    result = run_episode(scenario, planner, seed=seed, record_plans=False)
    summary = result.summary
    return result, {
        "cost": summary["closed_loop_cost"],
        "collision": summary["collision"],
        "fallbacks": summary["fallbacks"],
        "deadline_cuts": sum(1 for _, p in result.plans if p.info.get("deadline_cut")),
        "cycles": len(result.plans),
    }


def sweep(n_humans: int, seed: int, deadlines_ms: list[float]) -> list[dict[str, Any]]:
    """The whole episode of one N and seed at each deadline [ms]."""
    return [
        {"deadline_ms": deadline_ms, **_at_deadline(n_humans, seed, deadline_ms)[1]}
        for deadline_ms in deadlines_ms
    ]


def measure(
    n_humans: int, seed: int, inf_until_s: float, deadlines_ms: list[float] | None = None
) -> dict[str, Any]:
    """The two runs of one N and seed (see the module docstring), and the deadline
    sweep when ``deadlines_ms`` are given."""
    row: dict[str, Any] = {"n_humans": n_humans, "seed": seed}
    result, outcome = _at_deadline(n_humans, seed, 100.0)
    row["deadline"] = {
        **outcome,
        "over_deadline": sum(1 for _, p in result.plans if p.solve_ms > 100.0),
        **_times(result.plans),
    }
    scenario = stream(n_humans, math.inf)
    planner = make_planner("branch", scenario)
    result = run_episode(scenario, planner, seed=seed, record_plans=False, stop_at_s=inf_until_s)
    solves = [  # the NLP solves: combinations proven infeasible are listed, not solved
        sum(c.get("method") != PRUNED_METHOD for c in p.info.get("combinations", []))
        for _, p in result.plans
    ]
    row["inf"] = {
        "cycles": len(result.plans),
        "scenarios_max": max(int(p.info.get("scenarios", 1) or 1) for _, p in result.plans),
        "solves_median": float(np.median(solves)),
        **_times(result.plans),
    }
    if deadlines_ms:
        row["sweep"] = sweep(n_humans, seed, deadlines_ms)
    return row


def calibration_ms() -> float:
    """The benchmark's calibration: one fixed Ipopt solve [ms] (median of 5)."""
    from benchmarks.bench import calibrate

    return float(calibrate()["ms"])


def markdown(rows: list[dict[str, Any]]) -> str:
    """The README table: one line per N (means over seeds, max of maxima)."""
    lines = [
        "| HVs | cost (100 ms) | collisions | fallbacks | cut cycles | median / p95 / max [ms] "
        "| no deadline, first seconds: median / max [ms], solves per cycle |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in sorted({r["n_humans"] for r in rows}):
        group = [r for r in rows if r["n_humans"] == n]
        d = [r["deadline"] for r in group]
        i = [r["inf"] for r in group]
        lines.append(
            f"| {n} | {np.mean([x['cost'] for x in d]):.2f} | "
            f"{sum(x['collision'] for x in d)} | {sum(x['fallbacks'] for x in d)} | "
            f"{sum(x['deadline_cuts'] for x in d)} / {sum(x['cycles'] for x in d)} | "
            f"{np.median([x['median_ms'] for x in d]):.1f} / "
            f"{max(x['p95_ms'] for x in d):.0f} / {max(x['max_ms'] for x in d):.0f} | "
            f"{np.median([x['median_ms'] for x in i]):.0f} / {max(x['max_ms'] for x in i):.0f}, "
            f"{np.median([x['solves_median'] for x in i]):.0f} |"
        )
    swept = [r for r in rows if r.get("sweep")]
    if swept:
        deadlines = [run["deadline_ms"] for run in swept[0]["sweep"]]
        lines += [
            "",
            "| HVs | seed | "
            + " | ".join(f"cost at {d:g} ms (cut cycles)" for d in deadlines)
            + " | collisions | fallbacks |",
            "|---|---|" + "---|" * len(deadlines) + "---|---|",
        ]
        for r in swept:
            runs = r["sweep"]
            cells = " | ".join(f"{run['cost']:.1f} ({run['deadline_cuts']})" for run in runs)
            lines.append(
                f"| {r['n_humans']} | {r['seed']} | {cells} | "
                f"{sum(run['collision'] for run in runs)} | "
                f"{sum(run['fallbacks'] for run in runs)} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--humans", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--inf-until", type=float, default=2.0, help="[s] of the inf run")
    parser.add_argument(
        "--deadlines", type=float, nargs="*", default=[], help="[ms] of the deadline sweep"
    )
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--markdown", action="store_true")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    calibration = calibration_ms()
    rows = []
    for n in args.humans:
        for seed in range(args.seeds):
            rows.append(measure(n, seed, args.inf_until, args.deadlines))
            print(json.dumps(rows[-1]), flush=True)
    document = {
        "calibration_ms": calibration,
        "host": platform.node(),
        "python": platform.python_version(),
        "wall_s": time.perf_counter() - start,
        "rows": rows,
    }
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(document, indent=1) + "\n")
    if args.markdown:
        print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
