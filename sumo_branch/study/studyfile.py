"""Study files: typed, validated definitions of batch Monte Carlo studies (TOML).

A study file (``studies/<name>.toml``) names the scenario(s), the planner variants (a
registered planner with the ``interaction`` and ``fixed_probabilities`` switches and
its own overrides), a grid of scenario parameters as dotted keys with lists of values,
ranges of randomised initial conditions and the seeds run at every grid point::

    name = "traffic_light_probabilities"
    scenarios = ["traffic_light"]
    seeds = 20                                   # seeds 0..19 at every grid point
    outcomes = "enumerate"                       # red and green per seed, weighted
    planners = ["robust", "prescient", { name = "branch", overrides = { ... } }]

    [grid]
    "decision.p_red" = [0.0, 0.5, 1.0]

    [initial]
    "ego.depart_speed_mps" = [10.0, 14.0]        # uniform, drawn per episode

Every problem is one :class:`StudyError` (a :class:`ScenarioError`) naming the file,
the field and the reason, e.g.::

    studies/bad.toml: grid."decision.p_rd": no such setting in scenario traffic_light
"""

from __future__ import annotations

import copy
import importlib
import itertools
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import tomllib
from pydantic import Field, ValidationError, field_validator

from ..scenario import (
    REPO_ROOT,
    Scenario,
    ScenarioError,
    _Settings,
    dotted_value,
    load_scenario,
    resolve_named_toml,
    set_dotted,
    shipped_names,
)

STUDIES_DIR = REPO_ROOT / "studies"

#: Scenario settings a study may not set through ``grid`` or ``overrides``: they belong
#: to the planner variants (``[[planners]]``).
_VARIANT_KEYS = ("planner.name", "planner.interaction", "planner.fixed_probabilities")

#: The initial state every episode row carries (when the scenario has the vehicle).
INITIAL_STATE_KEYS = (
    "ego.depart_pos_m",
    "ego.depart_speed_mps",
    "human.depart_pos_m",
    "human.depart_speed_mps",
)


class StudyError(ScenarioError):
    """A study file (or study directory) that cannot be used: file, field, reason."""


# -- schema ---------------------------------------------------------------------------
class PlannerVariant(_Settings):
    """One planner variant of a study (``planners = [...]``; a bare name is allowed).

    Attributes:
        name: registered planner name (checked against the registry when the study runs).
        label: name of the variant in tables and figures (default: the planner name
            with the switches set here).
        interaction: predict the HV as interaction-aware; a list runs each value
            (default: the scenario's).
        fixed_probabilities: use the fixed branch probabilities instead of the decision
            model; a list runs each value (default: the scenario's).
        overrides: dotted scenario settings for this variant only, e.g.
            ``{"decision.assumed_p_red" = 0.5}``.
    """

    name: str = Field(min_length=1)
    label: str | None = Field(default=None, min_length=1)
    interaction: bool | list[bool] | None = None
    fixed_probabilities: bool | list[bool] | None = None
    overrides: dict[str, Any] = Field(default_factory=dict)

    @field_validator("interaction", "fixed_probabilities")
    @classmethod
    def _non_empty(cls, value: bool | list[bool] | None) -> bool | list[bool] | None:
        if isinstance(value, list) and (not value or len(set(value)) != len(value)):
            raise ValueError("a list of switch values must be non-empty and without repeats")
        return value


class SeedRange(_Settings):
    """``seeds = { start = 100, count = 20 }``: seeds ``start .. start + count - 1``."""

    start: Annotated[int, Field(ge=0)] = 0
    count: Annotated[int, Field(ge=1)]


class StudyFile(_Settings):
    """The schema of a study file (see ``studies/*.toml`` for documented examples).

    Attributes:
        name: study name (also the default output folder ``runs/<name>``).
        description: one line for humans.
        scenarios: shipped scenario names or ``.toml`` paths (relative to the study file).
        seed: seed of the study's random initial conditions.
        seeds: episode seeds at every grid point: a count (seeds ``0 .. n-1``), a list,
            or ``{start, count}``; each seed drives SUMO and the HV's (or the light's)
            draw, the same for every planner.
        outcomes: ``sample`` (default): one episode per seed, the decision drawn from
            the seed; ``enumerate``: one episode per seed and outcome of the decision
            (light colour, driver type), each with a draw inside that outcome's interval
            and its probability as the row's ``weight``, so the report's means are exact
            expectations over the decision per initial state. Only for decisions the
            draw alone fixes (not the intersection's cross / stop).
        overrides: dotted scenario settings applied to every episode, e.g.
            ``{duration_s = 20.0}``.
        planners: the planner variants compared.
        grid: dotted scenario keys with lists of values; the study runs their product.
        presets: named grid values, ``[presets."decision.types"] paper = [...]``: a grid
            entry may name one instead of spelling the value out.
        initial: dotted keys with ``[low, high]``: uniform random initial conditions,
            drawn per episode from a generator seeded by (seed, grid point, episode seed).
        plugins: modules (``pkg.mod`` or ``pkg.mod:function``) imported, and function
            called, in every worker before planning: registers extra planners.
    """

    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    scenarios: list[str] = Field(min_length=1)
    seed: Annotated[int, Field(ge=0)] = 0
    seeds: Annotated[int, Field(ge=1)] | list[Annotated[int, Field(ge=0)]] | SeedRange = 10
    outcomes: Literal["sample", "enumerate"] = "sample"
    overrides: dict[str, Any] = Field(default_factory=dict)
    planners: list[PlannerVariant] = Field(min_length=1)
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)
    presets: dict[str, dict[str, Any]] = Field(default_factory=dict)
    initial: dict[str, tuple[float, float]] = Field(default_factory=dict)
    plugins: list[str] = Field(default_factory=list)

    @field_validator("planners", mode="before")
    @classmethod
    def _bare_names(cls, value: Any) -> Any:
        if isinstance(value, list):
            return [{"name": v} if isinstance(v, str) else v for v in value]
        return value

    @field_validator("seeds")
    @classmethod
    def _unique_seeds(cls, value: Any) -> Any:
        if isinstance(value, list) and (not value or len(set(value)) != len(value)):
            raise ValueError("seeds must be a non-empty list without repeats")
        return value

    def seed_list(self) -> tuple[int, ...]:
        """The episode seeds run at every grid point."""
        if isinstance(self.seeds, int):
            return tuple(range(self.seeds))
        if isinstance(self.seeds, SeedRange):
            return tuple(range(self.seeds.start, self.seeds.start + self.seeds.count))
        return tuple(self.seeds)


# -- the loaded study -----------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    """A planner variant after expanding lists of switch values.

    Attributes:
        label: its name in tables and figures.
        slug: ``label`` as used in episode ids and file names.
        planner: registered planner name.
        interaction: the ``planner.interaction`` switch (``None``: the scenario's).
        fixed_probabilities: the ``planner.fixed_probabilities`` switch (``None``: the
            scenario's).
        overrides: the variant's own dotted scenario settings.
    """

    label: str
    slug: str
    planner: str
    interaction: bool | None
    fixed_probabilities: bool | None
    overrides: Mapping[str, Any]


@dataclass(frozen=True)
class GridPoint:
    """One point of the grid.

    Attributes:
        index: position in the grid's product (seeds the initial conditions).
        values: the dotted keys with the values as written (preset names kept).
        overrides: the dotted keys with the values applied to the scenario.
    """

    index: int
    values: Mapping[str, Any]
    overrides: Mapping[str, Any]


@dataclass(frozen=True)
class Study:
    """A loaded, validated study.

    Attributes:
        file: the study file.
        settings: the validated settings.
        scenarios: the base scenarios (study ``overrides`` applied).
        variants: planner variants, lists of switches expanded.
        grid: the grid points (one point without keys when the grid is empty).
        seeds: episode seeds at every grid point.
    """

    file: Path
    settings: StudyFile
    scenarios: tuple[Scenario, ...]
    variants: tuple[Variant, ...]
    grid: tuple[GridPoint, ...]
    seeds: tuple[int, ...]

    @property
    def name(self) -> str:
        """Study name."""
        return self.settings.name

    @property
    def grid_keys(self) -> tuple[str, ...]:
        """The dotted keys of the grid, in file order."""
        return tuple(self.settings.grid)

    @property
    def initial_keys(self) -> tuple[str, ...]:
        """Every initial-state column of the rows: the standard ones, then the random."""
        keys = list(INITIAL_STATE_KEYS)
        keys += [k for k in sorted(self.settings.initial) if k not in keys]
        return tuple(k for k in keys if k not in self.settings.grid)

    def with_seeds(self, count: int) -> Study:
        """The same study with only its first ``count`` seeds.

        Raises:
            StudyError: ``count`` is not between 1 and the number of seeds.
        """
        if not 1 <= count <= len(self.seeds):
            raise StudyError(
                self.file, "seeds", f"has {len(self.seeds)} seeds, cannot take the first {count}"
            )
        return Study(
            self.file, self.settings, self.scenarios, self.variants, self.grid, self.seeds[:count]
        )


def resolve_study_path(name_or_path: str | Path) -> Path:
    """A shipped study name (``smoke``) or a path to a ``.toml`` file."""
    return resolve_named_toml(name_or_path, STUDIES_DIR, "study", StudyError)


def shipped_studies() -> list[str]:
    """Names of the studies in ``studies/``."""
    return shipped_names(STUDIES_DIR)


def load_study_file(name_or_path: str | Path, *, check_planners: bool = True) -> Study:
    """Load and validate a study file.

    Args:
        name_or_path: a shipped study name or a path to a ``.toml`` file.
        check_planners: check every planner name against the registry (after importing
            the study's plugins); off only to inspect a study whose planners are absent.

    Returns:
        The validated study.

    Raises:
        StudyError: the file, the field and the reason when anything is wrong.
    """
    path = resolve_study_path(name_or_path)
    data = _read_toml(path)
    try:
        settings = StudyFile.model_validate(data)
    except ValidationError as err:
        raise _validation_error(path, err) from None
    for key, (low, high) in settings.initial.items():
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise StudyError(
                path,
                f"initial.{_quote(key)}",
                f"need finite [low, high] with low <= high, got [{low:g}, {high:g}]",
            )
    scenarios = tuple(_load_scenarios(path, settings))
    if settings.outcomes == "enumerate":
        _check_enumerable(path, scenarios)
    grid = tuple(_grid_points(path, settings))
    variants = tuple(_variants(path, settings))
    _check_keys(path, settings, scenarios)
    if check_planners:
        load_plugins(settings.plugins, path)
        check_planner_names(path, settings)
    return Study(path, settings, scenarios, variants, grid, settings.seed_list())


def load_plugins(plugins: Sequence[str], file: Path | str = "study") -> None:
    """Import the study's plugin modules and call their ``:function`` (once each).

    Raises:
        StudyError: a module that cannot be imported or a missing function.
    """
    for index, plugin in enumerate(plugins):
        if plugin in _LOADED_PLUGINS:
            continue
        module_name, _, function_name = plugin.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as err:
            raise StudyError(
                file, f"plugins[{index}]", f"cannot import {module_name}: {err}"
            ) from None
        if function_name:
            function = getattr(module, function_name, None)
            if not callable(function):
                raise StudyError(
                    file, f"plugins[{index}]", f"{module_name} has no {function_name}()"
                )
            function()
        _LOADED_PLUGINS.add(plugin)


_LOADED_PLUGINS: set[str] = set()


def check_planner_names(path: Path, settings: StudyFile) -> None:
    """Every variant names a registered planner.

    Raises:
        StudyError: an unknown planner (the reason lists the known ones).
    """
    from ..planners import planner_names

    known = planner_names()
    for index, variant in enumerate(settings.planners):
        if variant.name not in known:
            raise StudyError(
                path,
                f"planners[{index}].name",
                f"unknown planner '{variant.name}' (registered: {', '.join(sorted(known))})",
            )


# -- reading and flattening -----------------------------------------------------------
def _read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise StudyError(path, None, "file not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise StudyError(path, None, f"TOML syntax error: {err}") from None
    except UnicodeDecodeError as err:
        raise StudyError(path, None, f"not UTF-8 text: {err}") from None
    for table in ("grid", "initial", "overrides"):
        if isinstance(data.get(table), dict):
            data[table] = _flatten(path, table, data[table], leaf=_LEAVES[table])
    if isinstance(data.get("planners"), list):
        for index, variant in enumerate(data["planners"]):
            if isinstance(variant, dict) and isinstance(variant.get("overrides"), dict):
                variant["overrides"] = _flatten(
                    path, f"planners[{index}].overrides", variant["overrides"], leaf=_any_leaf
                )
    return data


def _any_leaf(value: Any) -> bool:
    return not isinstance(value, dict)


def _range_leaf(value: Any) -> bool:
    return not isinstance(value, dict) or set(value) <= {"low", "high"}


_LEAVES = {"grid": _any_leaf, "initial": _range_leaf, "overrides": _any_leaf}


def _flatten(path: Path, table: str, data: Mapping[str, Any], leaf: Any) -> dict[str, Any]:
    """``{"decision": {"p_red": [..]}}`` and ``{"decision.p_red": [..]}`` alike."""
    flat: dict[str, Any] = {}

    def walk(prefix: str, node: Mapping[str, Any]) -> None:
        for key, value in node.items():
            dotted = f"{prefix}.{key}" if prefix else key
            if leaf(value):
                if isinstance(value, dict):  # {low, high}
                    if set(value) != {"low", "high"}:
                        raise StudyError(
                            path, f"{table}.{_quote(dotted)}", "need both low and high"
                        )
                    value = [value["low"], value["high"]]
                if dotted in flat:
                    raise StudyError(path, f"{table}.{_quote(dotted)}", "set twice")
                flat[dotted] = value
            else:
                walk(dotted, value)

    walk("", data)
    return flat


def _quote(key: str) -> str:
    return f'"{key}"' if "." in key else key


_UNION_TAG = re.compile(
    r"^(int|bool|float|str|none|constrained-\w+|list\[.*\]|tuple\[.*\]|SeedRange)$"
)


def _field_name(location: Sequence[int | str]) -> str:
    parts: list[str] = []
    for item in location:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif _UNION_TAG.match(item):
            continue  # pydantic's names of the members of a union
        else:
            parts.append(("." if parts else "") + _quote(item))
    return "".join(parts) or "(top level)"


def _validation_error(path: Path, err: ValidationError) -> StudyError:
    problems = err.errors(include_url=False)
    first = problems[0]
    field = _field_name(first["loc"])
    reason = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        reason = "unknown key"
    elif "input" in first and first["type"] != "missing":
        reason += f" (got {first['input']!r})"
    return StudyError(path, field, reason)


# -- semantic checks and expansion ----------------------------------------------------
def _load_scenarios(path: Path, settings: StudyFile) -> list[Scenario]:
    scenarios = []
    names: set[str] = set()
    for index, entry in enumerate(settings.scenarios):
        field = f"scenarios[{index}]"
        local = path.parent / entry
        source: str | Path = local if local.suffix == ".toml" and local.exists() else entry
        overrides = settings.overrides
        for key in overrides:
            if key in _VARIANT_KEYS:
                raise StudyError(path, f"overrides.{_quote(key)}", "set it in [[planners]]")
        try:
            scenario = load_scenario(source, **overrides)
        except ScenarioError as err:
            raise StudyError(path, field, str(err)) from None
        if scenario.name in names:
            raise StudyError(path, field, f"scenario name '{scenario.name}' appears twice")
        names.add(scenario.name)
        scenarios.append(scenario)
    return scenarios


def _check_enumerable(path: Path, scenarios: Sequence[Scenario]) -> None:
    """Every scenario's decision is fixed by the draw alone (``outcomes = "enumerate"``)."""
    for scenario in scenarios:
        kind = scenario.conflict_kind
        if scenario.n_humans > 1:
            raise StudyError(
                path,
                "outcomes",
                f"cannot enumerate the outcomes of scenario {scenario.name}: it has "
                f"{scenario.n_humans} deciding HVs and enumeration covers one decision; "
                'use outcomes = "sample"',
            )
        if kind.outcomes(scenario.settings.decision) is None:
            raise StudyError(
                path,
                "outcomes",
                f"cannot enumerate the outcomes of scenario {scenario.name}: its "
                f"'{kind.name}' decision cannot be enumerated, {kind.why_not_enumerable}; "
                'use outcomes = "sample"',
            )


def _grid_points(path: Path, settings: StudyFile) -> list[GridPoint]:
    keys = list(settings.grid)
    for key in keys:
        if key in _VARIANT_KEYS:
            raise StudyError(path, f"grid.{_quote(key)}", "set it in [[planners]]")
        if key in settings.initial:
            raise StudyError(path, f"initial.{_quote(key)}", "is also a grid key")
        presets = settings.presets.get(key, {})
        for position, value in enumerate(settings.grid[key]):
            if isinstance(value, str) and presets and value not in presets:
                raise StudyError(
                    path,
                    f"grid.{_quote(key)}[{position}]",
                    f"no preset '{value}' (presets: {', '.join(presets)})",
                )
    for key in settings.presets:
        if key not in settings.grid:
            raise StudyError(path, f"presets.{_quote(key)}", "not a grid key")
    points = []
    for index, values in enumerate(itertools.product(*(settings.grid[k] for k in keys))):
        shown: dict[str, Any] = {}
        applied: dict[str, Any] = {}
        for key, value in zip(keys, values, strict=True):
            presets = settings.presets.get(key, {})
            if isinstance(value, str) and value in presets:
                applied[key] = copy.deepcopy(presets[value])
                shown[key] = value
            else:
                applied[key] = copy.deepcopy(value)
                shown[key] = value if _is_scalar(value) else json.dumps(value, sort_keys=True)
        points.append(GridPoint(index, shown, applied))
    return points


def _is_scalar(value: Any) -> bool:
    return isinstance(value, (bool, int, float, str))


def _variants(path: Path, settings: StudyFile) -> list[Variant]:
    variants: list[Variant] = []
    slugs: dict[str, int] = {}
    for index, variant in enumerate(settings.planners):
        for key in variant.overrides:
            if key in _VARIANT_KEYS:
                raise StudyError(
                    path, f"planners[{index}].overrides.{_quote(key)}", "use name / the switches"
                )
        interactions = _switch_values(variant.interaction)
        fixed_values = _switch_values(variant.fixed_probabilities)
        for interaction, fixed in itertools.product(interactions, fixed_values):
            label = variant.label or variant.name
            suffixes = []
            if interaction is not None and (variant.label is None or len(interactions) > 1):
                suffixes.append("interactive" if interaction else "non-interactive")
            if fixed is not None and (variant.label is None or len(fixed_values) > 1):
                suffixes.append("fixed P" if fixed else "model P")
            if suffixes:
                label += f" ({', '.join(suffixes)})"
            slug = re.sub(r"[^a-z0-9]+", "-", label.lower()).strip("-")
            if slug in slugs:
                raise StudyError(
                    path,
                    f"planners[{index}].label",
                    f"variant '{label}' is the same as planners[{slugs[slug]}]: give a label",
                )
            slugs[slug] = index
            variants.append(
                Variant(
                    label=label,
                    slug=slug,
                    planner=variant.name,
                    interaction=interaction,
                    fixed_probabilities=fixed,
                    overrides=dict(variant.overrides),
                )
            )
    return variants


def _switch_values(value: bool | list[bool] | None) -> list[bool | None]:
    if isinstance(value, list):
        return list(value)
    return [value]


def _check_keys(path: Path, settings: StudyFile, scenarios: Sequence[Scenario]) -> None:
    """Every dotted key names a setting of every scenario (values are checked per episode)."""
    tables: list[tuple[str, Sequence[str]]] = [
        ("grid", list(settings.grid)),
        ("initial", list(settings.initial)),
    ]
    tables += [
        (f"planners[{i}].overrides", list(v.overrides)) for i, v in enumerate(settings.planners)
    ]
    for scenario in scenarios:
        data = scenario.settings.model_dump()
        for table, keys in tables:
            for key in keys:
                if not has_setting(data, key):
                    raise StudyError(
                        path,
                        f"{table}.{_quote(key)}",
                        f"no such setting in scenario {scenario.name}",
                    )


def has_setting(data: Mapping[str, Any], dotted: str) -> bool:
    """Whether a dotted key names a setting in a scenario's dumped settings."""
    return dotted_value(data, dotted)[0]


def get_setting(data: Mapping[str, Any], dotted: str) -> Any:
    """The value of a dotted key (``None`` when absent)."""
    return dotted_value(data, dotted)[1]


def set_setting(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set a dotted key in nested settings (creating tables on the way)."""
    set_dotted(data, dotted.split("."), value)
