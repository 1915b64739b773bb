"""Plan: expand a study into episode specs, one per scenario × variant × grid point × seed.

A spec holds everything a worker needs to run the episode and everything its table row
shows about it, so it can be run anywhere (a local worker process, a Ray node) and
compared with what a study directory already holds.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..scenario import draw_uniform
from .studyfile import Study, get_setting, set_setting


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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        data = asdict(self)
        data["plugins"] = list(self.plugins)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeSpec:
        """The spec of :meth:`to_dict`."""
        return cls(**{**data, "plugins": tuple(data.get("plugins", ()))})

    def fingerprint(self) -> str:
        """Canonical JSON: equal for two specs that run the same episode."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    def digest(self) -> str:
        """A short hash of :meth:`fingerprint`."""
        return hashlib.sha256(self.fingerprint().encode()).hexdigest()[:16]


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

    The order is scenario, variant, grid point, seed; :func:`run_order` gives the order
    they are run in.
    """
    specs = []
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
                    specs.append(
                        EpisodeSpec(
                            episode_id=f"{scenario.name}-{variant.slug}-g{point.index:03d}"
                            f"-s{seed:03d}",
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
                    )
    return specs


def run_order(specs: list[EpisodeSpec]) -> list[EpisodeSpec]:
    """The order episodes are run in: seed first, so a study stopped half-way holds
    complete lower seeds over the whole grid and every variant."""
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
