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

#: Depart speeds of the ``merge_driver_types`` study's seed 0 (its ``initial`` draw).
STUDY_MERGE_SEED0 = (("ego.depart_speed_mps", 12.547847), ("human.depart_speed_mps", 11.079147))

#: (scenario, seed, the branch the seed realises, overrides, name suffix): every branch
#: once, the merge study's episode ``merge-branch-g000-s000``, whose second cycle has a
#: cheaper combination only Ipopt solves (it caught a rescue policy that missed it), and
#: one episode of each multi-HV scenario (its HVs' policies joined by ``-``, as the AV
#: knows them at the end).
CASES: tuple[tuple[str, int, str, tuple[tuple[str, object], ...], str], ...] = (
    ("merge", 2, "fast", (), ""),
    ("merge", 0, "keep", (), ""),
    ("merge", 4, "slow", (), ""),
    ("merge", 0, "keep", STUDY_MERGE_SEED0, "study"),
    ("intersection", 3, "cross", (), ""),
    ("intersection", 0, "stop", (), ""),
    ("traffic_light", 2, "red", (), ""),
    ("traffic_light", 0, "green", (), ""),
    ("merge_stream", 0, "keep-keep-fast", (), ""),
    ("intersection_two_way", 0, "stop-cross", (), ""),
)


def realised_label(summary: dict[str, object], last: Observation | None) -> str:
    """The branch an episode realised: the HV's decision, or every HV's policy joined."""
    if last is not None and len(last.humans) > 1:
        return "-".join(h.branch or "none" for h in last.humans)
    return str(summary["hv_decision"])


def case_name(scenario_name: str, branch: str, suffix: str = "") -> str:
    """``<scenario>_<branch>[_<suffix>]``: the case's name and file stem."""
    return f"{scenario_name}_{branch}" + (f"_{suffix}" if suffix else "")


RECORDING_PLANNER = "branch"


def record_case(
    scenario_name: str,
    seed: int,
    branch: str,
    overrides: tuple[tuple[str, object], ...] = (),
    suffix: str = "",
) -> Case:
    """Run one closed-loop episode and collect its observations.

    Raises:
        RuntimeError: the episode realised another branch than ``branch``.
    """
    scenario = load_scenario(scenario_name, **dict(overrides))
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
    realised = realised_label(result.summary, observations[-1] if observations else None)
    if realised != branch:
        raise RuntimeError(f"{scenario_name} seed {seed} realised '{realised}', not '{branch}'")
    json_ready = [observation_to_dict(o) for o in observations]  # validates the fields
    assert len(json_ready) == len(observations)
    return Case(
        name=case_name(scenario_name, branch, suffix),
        scenario=scenario_name,
        seed=seed,
        branch=branch,
        observations=tuple(observations),
        recorded=tuple(recorded),
        overrides=overrides,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Record every case (or the named ones)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.record", description=__doc__)
    parser.add_argument("names", nargs="*", help="case names (default: all), e.g. merge_fast")
    parser.add_argument("--out", type=Path, default=PROBLEM_DIR, help="output folder")
    args = parser.parse_args(argv)
    for scenario_name, seed, branch, overrides, suffix in CASES:
        name = case_name(scenario_name, branch, suffix)
        if args.names and name not in args.names:
            continue
        case = record_case(scenario_name, seed, branch, overrides, suffix)
        path = save_case(case, args.out)
        print(f"wrote {path} ({len(case.observations)} cycles)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
