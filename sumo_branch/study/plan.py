"""Plan: expand a study into episode specs, one per scenario × variant × grid point × seed
(× outcome of the decision, when the study enumerates them).

A spec holds everything a worker needs to run the episode and everything its table row
shows about it, so it can be run anywhere (a local worker process, a Ray node) and
compared with what a study directory already holds.
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

from ..scenario import draw_uniform
from .studyfile import Study, StudyError, get_setting, set_setting

if TYPE_CHECKING:
    from ..kinds.base import Outcome
    from ..scenario import Scenario


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a study.

    Attributes:
        episode_id: stable id ``<scenario>-<variant>-g<grid point>-s<seed>``; names the
            episode's files.
        study: study name.
        scenario: scenario name.
        scenario_file: absolute path of the scenario file.
        variant: planner variant label.
        planner: registered planner name.
        interaction: the ``planner.interaction`` switch.
        fixed_probabilities: the ``planner.fixed_probabilities`` switch.
        grid_index: index of the grid point.
        grid: the grid point's dotted keys and values as written (preset names kept).
        seed: episode seed (SUMO's ``--seed`` and the decision draw).
        initial: the episode's initial state (dotted keys), random ones drawn.
        overrides: every dotted scenario setting applied for this episode.
        plugins: modules imported in the worker before planning.
        outcome: with ``outcomes = "enumerate"``, the decision's outcome this episode
            runs (``None``: sampled from the seed).
        weight: the outcome's probability [-] (``None``: sampled).
        u_decision: the decision draw that gives the outcome, in place of the seed's
            :func:`~sumo_branch.cosim.decision_draw` (``None``: the seed's).
    """

    episode_id: str
    study: str
    scenario: str
    scenario_file: str
    variant: str
    planner: str
    interaction: bool
    fixed_probabilities: bool
    grid_index: int
    grid: Mapping[str, Any]
    seed: int
    initial: Mapping[str, float | None]
    overrides: Mapping[str, Any]
    plugins: tuple[str, ...] = field(default_factory=tuple)
    outcome: str | None = None
    weight: float | None = None
    u_decision: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (a sampled episode without the enumeration's keys, so its
        fingerprint is the one it had before they existed)."""
        data = asdict(self)
        data["plugins"] = list(self.plugins)
        for key in _ENUMERATION_KEYS:
            if data[key] is None:
                del data[key]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeSpec:
        """The spec of :meth:`to_dict`."""
        return cls(**{**data, "plugins": tuple(data.get("plugins", ()))})

    def fingerprint(self) -> str:
        """Canonical JSON: equal for two specs that run the same episode."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    def moved_fingerprint(self) -> str:
        """:meth:`fingerprint` with the scenario file's name in place of its path: a
        checkout moved, or a study run from another clone, runs the same episodes (the
        scenario file's name, the scenario and every setting still have to match)."""
        return replace(self, scenario_file=Path(self.scenario_file).name).fingerprint()

    def same_episode(self, other: EpisodeSpec) -> bool:
        """Whether ``other`` runs the same episode, wherever the scenario file lies."""
        return self.moved_fingerprint() == other.moved_fingerprint()

    def digest(self) -> str:
        """A short hash of :meth:`moved_fingerprint` (what ``study.json`` records)."""
        return hashlib.sha256(self.moved_fingerprint().encode()).hexdigest()[:16]

    def digests(self) -> tuple[str, str]:
        """:meth:`digest` and the one studies recorded before it ignored the path."""
        return self.digest(), hashlib.sha256(self.fingerprint().encode()).hexdigest()[:16]


#: The spec's keys of an enumerated outcome (absent from a sampled spec's dict).
_ENUMERATION_KEYS = ("outcome", "weight", "u_decision")


def draw_initial(study: Study, grid_index: int, seed: int) -> dict[str, float]:
    """The random initial conditions of an episode.

    Drawn from a generator seeded by (study seed, grid point index, episode seed), one
    uniform number per ``[initial]`` key in sorted order: the same for every planner
    and whatever the order or the worker the episodes run in.
    """
    rng = np.random.default_rng([study.settings.seed, grid_index, seed])
    return draw_uniform(study.settings.initial, rng)


def plan_study(study: Study) -> list[EpisodeSpec]:
    """Every episode of a study, in the order the tables show them.

    The order is scenario, variant, grid point, seed (then outcome, when the study
    enumerates them); :func:`run_order` gives the order they are run in.

    Raises:
        StudyError: an enumerated study whose grid point gives an invalid decision.
    """
    specs = []
    enumerate_outcomes = study.settings.outcomes == "enumerate"
    plugins = tuple(study.settings.plugins)
    for scenario in study.scenarios:
        base = scenario.settings.model_dump()
        for variant in study.variants:
            interaction = (
                scenario.settings.planner.interaction
                if variant.interaction is None
                else variant.interaction
            )
            fixed = (
                scenario.settings.planner.fixed_probabilities
                if variant.fixed_probabilities is None
                else variant.fixed_probabilities
            )
            for point in study.grid:
                for seed in study.seeds:
                    random_initial = draw_initial(study, point.index, seed)
                    overrides: dict[str, Any] = {
                        **copy.deepcopy(dict(study.settings.overrides)),
                        **copy.deepcopy(dict(point.overrides)),
                        **copy.deepcopy(dict(variant.overrides)),
                        **random_initial,
                        "planner.name": variant.planner,
                        "planner.interaction": interaction,
                        "planner.fixed_probabilities": fixed,
                    }
                    spec = EpisodeSpec(
                        episode_id=f"{scenario.name}-{variant.slug}-g{point.index:03d}-s{seed:03d}",
                        study=study.name,
                        scenario=scenario.name,
                        scenario_file=str(scenario.file.resolve()),
                        variant=variant.label,
                        planner=variant.planner,
                        interaction=interaction,
                        fixed_probabilities=fixed,
                        grid_index=point.index,
                        grid=dict(point.values),
                        seed=seed,
                        initial=_initial_state(study, base, overrides),
                        overrides=overrides,
                        plugins=plugins,
                    )
                    if not enumerate_outcomes:
                        specs.append(spec)
                        continue
                    for outcome in episode_outcomes(study, scenario, base, spec, point.index):
                        specs.append(
                            replace(
                                spec,
                                episode_id=f"{spec.episode_id}-{_slug(outcome.branch)}",
                                outcome=outcome.branch,
                                weight=outcome.probability,
                                u_decision=outcome.u,
                            )
                        )
    return specs


def episode_outcomes(
    study: Study, scenario: Scenario, base: dict[str, Any], spec: EpisodeSpec, grid_index: int
) -> tuple[Outcome, ...]:
    """The outcomes of an episode's decision (its settings after every override).

    Raises:
        StudyError: the overrides give an invalid decision, or a draw that does not
            give its outcome (a kind whose intervals and choice disagree).
    """
    data = copy.deepcopy(base)
    for key, value in spec.overrides.items():
        set_setting(data, key, value)
    kind = scenario.conflict_kind
    try:
        decision = kind.decision.model_validate(data["decision"])
    except ValidationError as err:
        problem = err.errors(include_url=False)[0]
        where = ".".join(str(part) for part in problem["loc"])
        raise StudyError(
            study.file,
            f"grid point {grid_index}",
            f"decision.{where}: {problem['msg']} (scenario {scenario.name}, variant "
            f"{spec.variant})",
        ) from None
    outcomes = kind.outcomes(decision)
    if outcomes is None:  # load_study_file refuses these; a Study built another way
        raise StudyError(study.file, "outcomes", f"'{kind.name}' {kind.why_not_enumerable}")
    for outcome in outcomes:
        if kind.predetermined_branch(decision, outcome.u) != outcome.branch:
            raise StudyError(
                study.file,
                "outcomes",
                f"the draw {outcome.u:g} does not give '{outcome.branch}' in the "
                f"'{kind.name}' decision of scenario {scenario.name}",
            )
    return outcomes


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "outcome"


def run_order(specs: list[EpisodeSpec]) -> list[EpisodeSpec]:
    """The order episodes are run in: seed first, so a study stopped half-way holds
    complete lower seeds over the whole grid and every variant (and every outcome)."""
    return sorted(specs, key=lambda s: (s.seed, s.grid_index))


def _initial_state(
    study: Study, base: dict[str, Any], overrides: Mapping[str, Any]
) -> dict[str, float | None]:
    data = copy.deepcopy(base)
    for key, value in overrides.items():
        set_setting(data, key, value)
    state: dict[str, float | None] = {}
    for key in study.initial_keys:
        value = get_setting(data, key)
        state[key] = float(value) if isinstance(value, (int, float)) else None
    return state
