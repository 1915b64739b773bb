"""Re-record the benchmark's planning problems from closed-loop episodes.

::

    python -m benchmarks.record            # every case below -> benchmarks/problems/

Each case runs one episode of a shipped scenario with the Branch MPC driving and stores
every planning cycle's observation (and what the planner returned, for information).
The seeds are chosen so that every branch of every scenario is realised once.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from sumo_branch.cosim import run_episode
from sumo_branch.planners import Observation, Plan, make_planner
from sumo_branch.scenario import load_scenario

from .problems import PROBLEM_DIR, Case, observation_to_dict, save_case

#: (scenario, seed, the branch the seed realises): every branch once.
CASES: tuple[tuple[str, int, str], ...] = (
    ("merge", 2, "fast"),
    ("merge", 0, "keep"),
    ("merge", 4, "slow"),
    ("intersection", 3, "cross"),
    ("intersection", 0, "stop"),
    ("traffic_light", 2, "red"),
    ("traffic_light", 0, "green"),
)

RECORDING_PLANNER = "branch"


def record_case(scenario_name: str, seed: int, branch: str) -> Case:
    """Run one closed-loop episode and collect its observations.

    Raises:
        RuntimeError: the episode realised another branch than ``branch``.
    """
    scenario = load_scenario(scenario_name)
    planner = make_planner(RECORDING_PLANNER, scenario)
    observations: list[Observation] = []
    recorded: list[dict[str, object]] = []

    def keep(observation: Observation, plan: Plan) -> None:
        observations.append(observation)
        recorded.append(
            {
                "u0": plan.u0_mps2,
                "cost": plan.cost if plan.cost == plan.cost else None,
                "status": plan.status,
            }
        )

    result = run_episode(scenario, planner, seed=seed, on_plan=keep)
    realised = result.summary["hv_decision"]
    if realised != branch:
        raise RuntimeError(f"{scenario_name} seed {seed} realised '{realised}', not '{branch}'")
    json_ready = [observation_to_dict(o) for o in observations]  # validates the fields
    assert len(json_ready) == len(observations)
    return Case(
        name=f"{scenario_name}_{branch}",
        scenario=scenario_name,
        seed=seed,
        branch=branch,
        observations=tuple(observations),
        recorded=tuple(recorded),
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Record every case (or the named ones)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.record", description=__doc__)
    parser.add_argument("names", nargs="*", help="case names (default: all), e.g. merge_fast")
    parser.add_argument("--out", type=Path, default=PROBLEM_DIR, help="output folder")
    args = parser.parse_args(argv)
    for scenario_name, seed, branch in CASES:
        name = f"{scenario_name}_{branch}"
        if args.names and name not in args.names:
            continue
        case = record_case(scenario_name, seed, branch)
        path = save_case(case, args.out)
        print(f"wrote {path} ({len(case.observations)} cycles)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
