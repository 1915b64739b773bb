"""The recorded planning problems: observation sequences of closed-loop episodes.

A *case* is one episode of a scenario (``merge`` with the fast, keep and slow driver,
the intersection with the HV crossing and stopping, the light red and green), recorded
with the Branch MPC driving, as the sequence of every :class:`Observation` its planner
saw. Replayed in order, a planner meets the same problems with the same warm-start
history as in the closed loop. One JSON file per case in ``benchmarks/problems/``;
``python -m benchmarks.record`` writes them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sumo_branch.planners.base import Observation, VehicleState
from sumo_branch.scenario import Scenario, load_scenario

PROBLEM_DIR = Path(__file__).resolve().parent / "problems"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Case:
    """One recorded episode.

    Attributes:
        name: file stem, ``<scenario>_<realised branch>``.
        scenario: shipped scenario name.
        seed: episode seed.
        branch: the branch the episode realised (driver type, cross/stop, colour).
        observations: every planning cycle's observation, in order.
        recorded: what the recording planner returned per cycle (``u0``, ``cost``,
            ``status``), for information only.
        overrides: scenario settings the episode ran with (a study's episode: e.g. its
            depart speeds), ``load_scenario(scenario, **overrides)``.
    """

    name: str
    scenario: str
    seed: int
    branch: str
    observations: tuple[Observation, ...]
    recorded: tuple[dict[str, Any], ...] = ()
    overrides: tuple[tuple[str, Any], ...] = ()

    def load_scenario(self) -> Scenario:
        """The scenario the case was recorded in (its overrides applied)."""
        return load_scenario(self.scenario, **dict(self.overrides))


def observation_to_dict(observation: Observation) -> dict[str, Any]:
    """JSON-ready form of an observation (states as ``[xi_m, v_mps]``)."""
    human = observation.human
    return {
        "t_s": observation.t_s,
        "ego": [observation.ego.xi_m, observation.ego.v_mps],
        "ego_u_prev_mps2": observation.ego_u_prev_mps2,
        "human": None if human is None else [human.xi_m, human.v_mps],
        "human_branched": observation.human_branched,
        "t_branch_s": observation.t_branch_s,
        "branch": observation.branch,
        "light_red": observation.light_red,
        "oracle_branch": observation.oracle_branch,
    }


def observation_from_dict(data: dict[str, Any]) -> Observation:
    """The inverse of :func:`observation_to_dict`."""
    human = data["human"]
    return Observation(
        t_s=float(data["t_s"]),
        ego=VehicleState(float(data["ego"][0]), float(data["ego"][1])),
        ego_u_prev_mps2=float(data["ego_u_prev_mps2"]),
        human=None if human is None else VehicleState(float(human[0]), float(human[1])),
        human_branched=bool(data["human_branched"]),
        t_branch_s=None if data["t_branch_s"] is None else float(data["t_branch_s"]),
        branch=data["branch"],
        light_red=data["light_red"],
        oracle_branch=data["oracle_branch"],
    )


def save_case(case: Case, directory: Path = PROBLEM_DIR) -> Path:
    """Write a case as ``<directory>/<name>.json``."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{case.name}.json"
    document = {
        "format": FORMAT_VERSION,
        "name": case.name,
        "scenario": case.scenario,
        "seed": case.seed,
        "branch": case.branch,
        "overrides": dict(case.overrides),
        "observations": [observation_to_dict(o) for o in case.observations],
        "recorded": list(case.recorded),
    }
    path.write_text(json.dumps(document, indent=None, separators=(",", ":")) + "\n")
    return path


def load_case(path: Path) -> Case:
    """Read one case file."""
    document = json.loads(path.read_text())
    if document.get("format") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: problem format {document.get('format')}, expected {FORMAT_VERSION}"
        )
    return Case(
        name=document["name"],
        scenario=document["scenario"],
        seed=int(document["seed"]),
        branch=document["branch"],
        observations=tuple(observation_from_dict(o) for o in document["observations"]),
        recorded=tuple(document.get("recorded", ())),
        overrides=tuple(document.get("overrides", {}).items()),
    )


def load_cases(directory: Path = PROBLEM_DIR) -> list[Case]:
    """Every recorded case, by name."""
    paths = sorted(directory.glob("*.json"))
    if not paths:
        raise FileNotFoundError(
            f"no recorded problems in {directory}: run `python -m benchmarks.record`"
        )
    return [load_case(p) for p in paths]
