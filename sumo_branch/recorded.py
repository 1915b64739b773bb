"""A recorded episode: its plans and trajectory, from ``run --out`` or from a study.

``run --out DIR`` writes ``<prefix>plans.jsonl`` and ``<prefix>trajectory.csv`` (prefix
``<scenario>_<planner>_seed<N>_``); :func:`load_run_dir` reads them back. A study keeps
per episode only its summary and SUMO's outputs (a plans file is about 2 MB per 20 s
episode, too much for studies of thousands of episodes), so :func:`load_study_episode`
runs the episode again from its stored spec — the same seed gives the same episode bit
for bit — and checks that it ends with the recorded closed-loop cost.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from .plan_record import read_plans
from .planners.base import Plan

PLANS_SUFFIX = "plans.jsonl"
TRAJECTORY_SUFFIX = "trajectory.csv"


class RecordingError(ValueError):
    """A run or study directory does not hold what was asked for."""


@dataclass(frozen=True)
class RecordedEpisode:
    """What an episode recorded.

    Attributes:
        name: the episode's name (file prefix without its ``_``, or the study's id).
        header: the plans file's header (:func:`sumo_branch.plan_record.plans_header`).
        plans: ``(time [s], Plan)`` of every planning cycle.
        records: the step-by-step trajectory (``run --out``'s ``trajectory.csv``).
    """

    name: str
    header: dict[str, Any]
    plans: list[tuple[float, Plan]]
    records: pd.DataFrame


def run_names(run_dir: Path) -> list[str]:
    """Names of the episodes a ``run --out`` directory holds (those with plans)."""
    return sorted(p.name[: -len("_" + PLANS_SUFFIX)] for p in run_dir.glob(f"*_{PLANS_SUFFIX}"))


def load_run_dir(run_dir: Path, name: str | None = None) -> RecordedEpisode:
    """An episode of a ``run --out`` directory.

    Args:
        run_dir: the directory.
        name: the episode (its file prefix without the trailing ``_``, e.g.
            ``merge_branch_seed0``); may be left out when the directory holds one.

    Raises:
        RecordingError: no such episode, several and no name, or a file missing.
    """
    names = run_names(run_dir)
    if not names:
        raise RecordingError(
            f"{run_dir} holds no *_{PLANS_SUFFIX}: record an episode with "
            "`sumo-branch run SCENARIO --out DIR`"
        )
    if name is None:
        if len(names) > 1:
            raise RecordingError(
                f"{run_dir} holds {len(names)} episodes: choose one with --episode "
                f"({', '.join(names[:6])}{', ...' if len(names) > 6 else ''})"
            )
        name = names[0]
    if name not in names:
        raise RecordingError(f"{run_dir} has no episode {name!r} (it has: {', '.join(names)})")
    trajectory = run_dir / f"{name}_{TRAJECTORY_SUFFIX}"
    if not trajectory.is_file():
        raise RecordingError(f"{trajectory} is missing (written by run --out with the plans)")
    try:
        header, plans = read_plans(run_dir / f"{name}_{PLANS_SUFFIX}")
    except ValueError as err:
        raise RecordingError(str(err)) from None
    return RecordedEpisode(name, header, plans, pd.read_csv(trajectory))


def is_study_dir(directory: Path) -> bool:
    """Whether a directory is a study's output (``study.json`` and ``episodes/``)."""
    return (directory / "study.json").is_file() and (directory / "episodes").is_dir()


def load_study_episode(study_dir: Path, episode_id: str | None) -> RecordedEpisode:
    """An episode of a study, run again from its stored spec (see the module docstring).

    Args:
        study_dir: the study directory (``sumo-branch study --out``).
        episode_id: the episode (``<scenario>-<variant>-g<grid point>-s<seed>``).

    Raises:
        RecordingError: no id, an unknown or failed episode, or the run again ended with
            another closed-loop cost than the recorded one (code or files changed).
    """
    episodes = sorted(p.stem for p in (study_dir / "episodes").glob("*.json"))
    if episode_id is None:
        raise RecordingError(
            f"{study_dir} is a study: choose an episode with --episode "
            f"({', '.join(episodes[:4])}{', ...' if len(episodes) > 4 else ''})"
        )
    path = study_dir / "episodes" / f"{episode_id}.json"
    if not path.is_file():
        raise RecordingError(f"{study_dir} has no episode {episode_id!r}")
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
        status, spec_data = record.get("status"), record["spec"]
    except (OSError, ValueError, KeyError, AttributeError) as err:
        raise RecordingError(f"{path}: not an episode record ({err!r})") from None
    if status != "ok":
        raise RecordingError(f"episode {episode_id} failed in the study: {record.get('error')}")
    from .study.episode import run_spec_episode
    from .study.plan import EpisodeSpec

    spec = EpisodeSpec.from_dict(spec_data)
    with tempfile.TemporaryDirectory(prefix="sumo_branch_animate_") as scratch:
        result = run_spec_episode(spec, Path(scratch), record_plans=True)
        recorded = load_run_dir(Path(scratch))
    cost, expected = result.summary["closed_loop_cost"], record["summary"]["closed_loop_cost"]
    if not math.isclose(cost, expected, rel_tol=1e-6, abs_tol=1e-9):
        raise RecordingError(
            f"episode {episode_id} run again ends with closed-loop cost {cost:.6g}, the study "
            f"recorded {expected:.6g}: the code or the scenario changed since the study ran"
        )
    return RecordedEpisode(episode_id, recorded.header, recorded.plans, recorded.records)
