"""The recorded planning problems: observation sequences of closed-loop episodes.

A *case* is one episode of a scenario (``merge`` with the fast, keep and slow driver,
the intersection with the HV crossing and stopping, the light red and green, and the
multi-HV ``merge_stream`` and ``intersection_two_way``), recorded with the Branch MPC
driving, as the sequence of every :class:`Observation` its planner
saw. Replayed in order, a planner meets the same problems with the same warm-start
history as in the closed loop. One JSON file per case in ``benchmarks/problems/``;
``python -m benchmarks.record`` writes them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sumo_branch.planners.base import HumanObservation, Observation, VehicleState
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
        branch: the branch the episode realised (driver type, cross/stop, colour; with
            several HVs their policies in the scenario's order, joined by ``-``).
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

    @property
    def joint(self) -> bool:
        """A multi-HV case (the joint tree plans it)."""
        return bool(self.observations) and len(self.observations[0].humans) > 1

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
        # several HVs (a multi-HV scenario); absent from the one-HV cases' files
        **(
            {"humans": [_human_to_dict(h) for h in observation.humans]}
            if observation.humans
            else {}
        ),
        **(
            {"branch_posterior": list(observation.branch_posterior)}
            if observation.branch_posterior is not None
            else {}
        ),
        **(
            {"oracle_green_at_s": observation.oracle_green_at_s}
            if observation.oracle_green_at_s is not None
            else {}
        ),
    }


def _state(data: list[float] | None) -> VehicleState | None:
    return None if data is None else VehicleState(float(data[0]), float(data[1]))


def _human_to_dict(human: HumanObservation) -> dict[str, Any]:
    state = human.state
    return {
        "id": human.vehicle_id,
        "state": None if state is None else [state.xi_m, state.v_mps],
        "ego_xi": human.ego_xi_m,
        "branched": human.branched,
        "t_branch_s": human.t_branch_s,
        "branch": human.branch,
        "oracle_branch": human.oracle_branch,
        "posterior": None if human.posterior is None else list(human.posterior),
    }


def _human_from_dict(data: dict[str, Any]) -> HumanObservation:
    posterior = data["posterior"]
    return HumanObservation(
        vehicle_id=str(data["id"]),
        state=_state(data["state"]),
        ego_xi_m=float(data["ego_xi"]),
        branched=bool(data["branched"]),
        t_branch_s=None if data["t_branch_s"] is None else float(data["t_branch_s"]),
        branch=data["branch"],
        oracle_branch=data["oracle_branch"],
        posterior=None if posterior is None else tuple(float(p) for p in posterior),
    )


def observation_from_dict(data: dict[str, Any]) -> Observation:
    """The inverse of :func:`observation_to_dict`."""
    posterior = data.get("branch_posterior")
    green_at = data.get("oracle_green_at_s")
    return Observation(
        t_s=float(data["t_s"]),
        ego=VehicleState(float(data["ego"][0]), float(data["ego"][1])),
        ego_u_prev_mps2=float(data["ego_u_prev_mps2"]),
        human=_state(data["human"]),
        human_branched=bool(data["human_branched"]),
        t_branch_s=None if data["t_branch_s"] is None else float(data["t_branch_s"]),
        branch=data["branch"],
        light_red=data["light_red"],
        oracle_branch=data["oracle_branch"],
        humans=tuple(_human_from_dict(h) for h in data.get("humans", ())),
        branch_posterior=None if posterior is None else tuple(float(p) for p in posterior),
        oracle_green_at_s=None if green_at is None else float(green_at),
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


def load_cases(directory: Path = PROBLEM_DIR, joint: bool | None = False) -> list[Case]:
    """The recorded cases, by name.

    Args:
        directory: where the case files are.
        joint: ``False`` the one-HV cases (what the one-HV benchmark and checks replay),
            ``True`` the multi-HV ones (the joint tree's), ``None`` every case.
    """
    paths = sorted(directory.glob("*.json"))
    if not paths:
        raise FileNotFoundError(
            f"no recorded problems in {directory}: run `python -m benchmarks.record`"
        )
    cases = [load_case(p) for p in paths]
    return [c for c in cases if joint is None or c.joint == joint]
