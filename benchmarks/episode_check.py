"""Closed-loop episodes bit for bit: record what a few episodes produce, compare two records.

A change that should not change behaviour (a refactor, a generalisation such as several
HVs) is shown not to: record before and after, compare. Each episode's record is the
MD5 of its step records without the wall-clock column (``solve_ms``) and its summary
without timings and output paths. Quicker than :mod:`benchmarks.replay_check` (which
replays planner answers cycle by cycle): six episodes, about a minute::

    PYTHONPATH=. python -m benchmarks.episode_check record before.json
    PYTHONPATH=. python -m benchmarks.episode_check record after.json
    PYTHONPATH=. python -m benchmarks.episode_check compare before.json after.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from sumo_branch.cosim import run_episode
from sumo_branch.scenario import load_scenario

#: (scenario, planner, seed) of the recorded episodes: every paper scenario, every MPC
#: configuration and IDM at least once.
EPISODES = (
    ("merge", "branch", 3),
    ("intersection", "branch", 1),
    ("traffic_light", "branch", 0),
    ("merge", "idm", 2),
    ("merge", "contingency", 5),
    ("intersection", "robust", 4),
)

#: Summary fields that depend on the host (times) or on where outputs went.
_VOLATILE = ("solve_ms", "outputs")


def record() -> dict[str, Any]:
    """Run the episodes; per episode the records' MD5 and the summary."""
    out: dict[str, Any] = {}
    for name, planner, seed in EPISODES:
        scenario = load_scenario(name, **{"planner.name": planner})
        result = run_episode(scenario, seed=seed, record_plans=False)
        steps = result.records.drop(columns=["solve_ms"]).to_csv(index=False)
        summary = {k: v for k, v in result.summary.items() if k not in _VOLATILE}
        out[f"{name}-{planner}-{seed}"] = {
            "records_md5": hashlib.md5(steps.encode()).hexdigest(),
            "summary": summary,
        }
    return out


def compare(before: dict[str, Any], after: dict[str, Any]) -> list[str]:
    """The differences (empty: the same episodes bit for bit)."""
    problems = []
    for key in sorted(set(before) | set(after)):
        if key not in before or key not in after:
            problems.append(f"{key}: only in {'after' if key not in before else 'before'}")
            continue
        if before[key]["records_md5"] != after[key]["records_md5"]:
            problems.append(f"{key}: step records differ")
        for field in sorted(set(before[key]["summary"]) & set(after[key]["summary"])):
            if before[key]["summary"][field] != after[key]["summary"][field]:
                problems.append(
                    f"{key}: {field} {before[key]['summary'][field]!r} -> "
                    f"{after[key]['summary'][field]!r}"
                )
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="run the episodes and write their record")
    rec.add_argument("out", type=Path)
    cmp_ = sub.add_parser("compare", help="compare two records (exit 1 on a difference)")
    cmp_.add_argument("before", type=Path)
    cmp_.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.command == "record":
        args.out.write_text(json.dumps(record(), indent=1, default=str) + "\n")
        print(f"wrote {args.out} ({len(EPISODES)} episodes)")
        return 0
    problems = compare(json.loads(args.before.read_text()), json.loads(args.after.read_text()))
    for line in problems:
        print(line)
    print("identical" if not problems else f"{len(problems)} differences")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
