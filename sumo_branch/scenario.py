"""Scenario files: typed, validated settings loaded from TOML.

A scenario file (``scenarios/<name>.toml``) names its SUMO network, the vehicles and
their initial states, the human driver's policies and decision model, the planner and
its weights, SUMO options and the seed. ``extends = "other.toml"`` starts from another
file and overrides only the keys it sets (tables are merged key by key), so variants are
overrides of one base file, not copies.

Every problem with a file is reported as one :class:`ScenarioError` naming the file,
the field and the reason, e.g.::

    scenarios/merge.toml: human.s_br_m: 310 m must lie after the departure (219.6 m)
    and before the conflict point at 304.6 m
"""

from __future__ import annotations

import fnmatch
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
import tomllib
from pydantic import Field, ValidationError, field_validator, model_validator

from .kinds import ConflictKind, RouteConflict, conflict_kind, decision_schemas, kind_names
from .kinds.crossing import CrossingDecision
from .kinds.light import TrafficLightDecision
from .kinds.merge import DriverTypeDecision, DriverTypeOption
from .models.cost import CostWeights
from .models.humans import DriverParams, HumanPolicy, PolicyKind
from .schema import NonNegativeFloat, PositiveFloat, Probability, ScenarioError
from .schema import Settings as _Settings

REPO_ROOT = Path(__file__).resolve().parents[1]
SCENARIOS_DIR = REPO_ROOT / "scenarios"

#: Decimals kept of a random initial value (a row or a summary shows exactly what ran).
INITIAL_DECIMALS = 6

#: Second word of the seed of ``run --random-initial``'s generator, ``[seed, stream]``:
#: keeps its draws apart from the decision draw of ``default_rng(seed)``.
RANDOM_INITIAL_STREAM = 1

#: Settings a random initial state may not draw: they are not part of a state.
_NOT_INITIAL = ("seed", "step_s", "duration_s")
#: Up to this many keys every corner of the ranges is checked (else the two extremes).
_MAX_CORNER_KEYS = 10


def refuse_global_scale(options: Sequence[str]) -> None:
    """Raise ``ValueError`` when SUMO options hold ``--scale``: it would clone the
    scenario's own AV and HVs too (``ego.1`` departing inside ``ego``)."""
    if any(option == "--scale" or option.startswith("--scale=") for option in options):
        raise ValueError(
            "--scale multiplies every vehicle, the AV and the HVs too (SUMO clones 'ego' as "
            "'ego.1'); scale the route files' traffic with [sumo] traffic_scale instead"
        )


class SumoSettings(_Settings):
    """SUMO options of the scenario.

    Attributes:
        options: extra SUMO command-line options, passed through as given.
        additional_routes: extra ``.rou.xml`` files (e.g. background traffic driven by
            SUMO's own models), relative to the scenario file.
        complete_trips: after the episode's window (``duration_s``) SUMO runs on, every
            vehicle driven by SUMO's own models (the AV and the HVs handed back), until
            every vehicle has arrived, so tripinfo holds complete trips; the closed-loop
            cost and the safety checks stay those of the window.
        trip_cap_s: at most this long after the window [s]; a trip unfinished then is
            written with ``arrival = -1`` and counted (``trips_unfinished``).
        traffic_scale: demand factor of the route files' traffic (``additional_routes``),
            SUMO's ``--scale`` applied to their vehicle types only (each one's ``scale``,
            set when SUMO starts): the scenario's AV and HVs are never scaled. SUMO's
            own ``--scale`` is refused: it clones every vehicle, ``ego`` as ``ego.1``.
    """

    options: list[str] = Field(default_factory=list)
    additional_routes: list[str] = Field(default_factory=list)
    complete_trips: bool = True
    trip_cap_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 120.0
    traffic_scale: Annotated[float, Field(gt=0.0, le=100.0)] = 1.0

    @field_validator("options")
    @classmethod
    def _no_global_scale(cls, options: list[str]) -> list[str]:
        refuse_global_scale(options)
        return options


class EgoSettings(_Settings):
    """The autonomous vehicle (AV).

    Attributes:
        route: SUMO edge ids of its route.
        depart_pos_m: initial position on the first edge [m].
        depart_speed_mps: initial speed [m/s].
        v_ref_mps: desired cruising speed [m/s].
        length_m: vehicle length [m].
        accel_max_mps2: largest acceleration [m/s^2].
        brake_max_mps2: largest (emergency) braking [m/s^2].
        comfort_brake_mps2: braking of the safe fallback [m/s^2].
        v_max_mps: speed limit of the AV [m/s].
    """

    route: list[str] = Field(min_length=1)
    depart_pos_m: NonNegativeFloat
    depart_speed_mps: NonNegativeFloat
    v_ref_mps: PositiveFloat
    length_m: PositiveFloat = 5.0
    accel_max_mps2: PositiveFloat = 3.0
    brake_max_mps2: PositiveFloat = 8.0
    comfort_brake_mps2: PositiveFloat = 4.0
    v_max_mps: PositiveFloat = 25.0


class DriverSettings(_Settings):
    """Gains and limits of the human driver (see :class:`DriverParams`)."""

    k_v: PositiveFloat = DriverParams.k_v
    k_d: PositiveFloat = DriverParams.k_d
    d_ref_m: PositiveFloat = DriverParams.d_ref_m
    accel_max_mps2: PositiveFloat = DriverParams.accel_max_mps2
    brake_limit_mps2: PositiveFloat = DriverParams.brake_limit_mps2
    safe_distance_m: PositiveFloat = DriverParams.safe_distance_m

    def params(self) -> DriverParams:
        """The pure-model parameters."""
        return DriverParams(**self.model_dump())


#: The decision of a scenario file: one of the registered conflict kinds' schemas,
#: told apart by its ``kind`` tag.
Decision = Annotated[Union[decision_schemas()], Field(discriminator="kind")]  # noqa: UP007

#: The SUMO id of the first HV; the others default to ``human_2``, ``human_3`` ...
FIRST_HUMAN_ID = "human"


class SumoDriverSettings(_Settings):
    """SUMO's own driver model for an interacting HV (``[world]`` only): SUMO's car
    following and junction model drive it, the planner still predicts it with its policies.

    Attributes:
        car_follow_model: SUMO's ``carFollowModel`` (``Krauss`` or ``IDM``).
        sigma: driver imperfection ``sigma`` in ``[0, 1]`` (Krauss's dawdling; IDM ignores it).
        tau_s: desired time headway ``tau`` [s].
        min_gap_m: standstill gap ``minGap`` [m].
        accel_mps2: ``accel`` [m/s^2] (default: the driver's ``accel_max_mps2``).
        decel_mps2: ``decel`` [m/s^2] (default: the driver's ``brake_limit_mps2``).
        speed_factor: ``speedFactor`` (desired speed over the lane's limit).
    """

    car_follow_model: Literal["Krauss", "IDM"] = "Krauss"
    sigma: Probability = 0.5
    tau_s: PositiveFloat = 1.0
    min_gap_m: NonNegativeFloat = 2.5
    accel_mps2: PositiveFloat | None = None
    decel_mps2: PositiveFloat | None = None
    speed_factor: PositiveFloat = 1.0


class TrafficSource(_Settings):
    """Where an HV comes from SUMO's own traffic (``from_traffic`` of a ``[[humans]]``
    entry): the entry is a *place* in the tree that vehicles of the route files fill.

    A vehicle of the ``[sumo] additional_routes`` (a flow, a trip, a vehicle) that drives
    the entry's route and matches ``vtype`` and ``id_pattern`` becomes this HV once it is
    within ``area_m`` of its conflict zone along that route, not yet in it, while the AV
    is at most ``ego_within_m`` before the zone on its own route (and has not passed it),
    and the place is free (the nearest such vehicle first); from then on its policy
    drives it, with its decision drawn at its ``s_br`` like any HV's (at once if taken
    past it). It goes back to SUMO's driver model ``release_after_m`` past the end of its
    conflict zone, and the place is free again. Farther from the AV, SUMO drives it.

    Attributes:
        vtype: the candidates' SUMO vType id (``None``: any).
        id_pattern: shell pattern on the candidates' ids, e.g. ``"north.*"`` (``None``: any).
        area_m: a candidate is taken at most this far before its conflict zone [m].
        ego_within_m: the place takes vehicles while the AV is at most this far before
            the zone along its route [m].
        release_after_m: back to SUMO this far past its conflict zone's end [m].
    """

    vtype: str | None = Field(default=None, min_length=1)
    id_pattern: str | None = Field(default=None, min_length=1)
    area_m: PositiveFloat = 100.0
    ego_within_m: PositiveFloat = 150.0
    release_after_m: NonNegativeFloat = 10.0

    @model_validator(mode="after")
    def _names_its_vehicles(self) -> TrafficSource:
        if self.vtype is None and self.id_pattern is None:
            raise ValueError("from_traffic needs vtype or id_pattern (which vehicles)")
        return self

    def matches(self, vehicle_id: str, vtype: str) -> bool:
        """Whether a vehicle of this id and vType may fill the place."""
        if self.vtype is not None and vtype != self.vtype:
            return False
        return self.id_pattern is None or fnmatch.fnmatchcase(vehicle_id, self.id_pattern)


class HumanSettings(_Settings):
    """One interacting human-driven vehicle (HV): ``[human]``, or an entry of ``[[humans]]``.

    Attributes:
        id: its SUMO vehicle id (default ``human`` for the first, ``human_<n>`` after).
        route: SUMO edge ids of its route.
        depart_pos_m: initial position on the first edge [m].
        depart_speed_mps: initial speed [m/s].
        length_m: vehicle length [m].
        s_br_m: branching point ``s_br``, path length along its route [m]; must lie
            between the departure and the conflict point.
        v_ref_before_mps: reference speed of ``pi_before`` (velocity tracking) [m/s].
        driver: gains and limits.
        decision: this HV's decision, of the scenario's kind (default: the scenario's
            ``[decision]``).
        reaction_delay_s: ``[world]`` only: the simulated HV applies what its policy
            asks this late [s] (a multiple of the SUMO step).
        accel_noise_mps2: ``[world]`` only: standard deviation of a white noise added to
            the simulated HV's acceleration each step [m/s^2].
        sumo: ``[world]`` only: SUMO's driver model drives the simulated HV instead of its
            policy (``"human.driver" = "sumo"`` is short for the defaults).
        from_traffic: the HV is taken from SUMO's traffic (:class:`TrafficSource`): no
            departure of its own (``depart_pos_m`` / ``depart_speed_mps`` are not used).
    """

    id: str | None = Field(default=None, min_length=1)
    route: list[str] = Field(min_length=1)
    depart_pos_m: NonNegativeFloat
    depart_speed_mps: NonNegativeFloat
    length_m: PositiveFloat = 5.0
    s_br_m: NonNegativeFloat
    v_ref_before_mps: PositiveFloat
    driver: DriverSettings = Field(default_factory=DriverSettings)
    decision: Decision | None = None
    reaction_delay_s: NonNegativeFloat = 0.0
    accel_noise_mps2: NonNegativeFloat = 0.0
    sumo: SumoDriverSettings | None = None
    from_traffic: TrafficSource | None = None

    @model_validator(mode="before")
    @classmethod
    def _no_departure_from_traffic(cls, data: Any) -> Any:
        """An HV from the traffic departs with its flow: no departure to give."""
        if isinstance(data, Mapping) and data.get("from_traffic") is not None:
            data = {"depart_pos_m": 0.0, "depart_speed_mps": 0.0, **data}
        return data

    @property
    def from_sumo_traffic(self) -> bool:
        """SUMO's traffic fills this HV's place (``from_traffic``)."""
        return self.from_traffic is not None

    @property
    def sumo_driven(self) -> bool:
        """SUMO's driver model drives it (a ``[world]`` setting)."""
        return self.sumo is not None


__all__ = [
    "CrossingDecision",
    "Decision",
    "DriverTypeDecision",
    "DriverTypeOption",
    "RouteConflict",
    "Scenario",
    "ScenarioError",
    "ScenarioFile",
    "TrafficLightDecision",
    "TrafficSource",
    "load_scenario",
]


class WeightSettings(_Settings):
    """Stage-cost weights (see :class:`CostWeights`)."""

    q_v: NonNegativeFloat = CostWeights.q_v
    r_u: NonNegativeFloat = CostWeights.r_u
    r_j: NonNegativeFloat = CostWeights.r_j

    def weights(self) -> CostWeights:
        """The pure-model weights."""
        return CostWeights(**self.model_dump())


class InferenceSettings(_Settings):
    """Mode inference (``planner.observation = "inferred"``, see :mod:`sumo_branch.inference`).

    Attributes:
        sigma_mps2: standard deviation of an observed acceleration around a policy's [m/s^2].
        floor: no mode's posterior drops below this (renormalised after), so none dies.
        threshold: a mode is known once its posterior reaches this.
        switch_delay_max_s: the belief allows an HV to switch to its policy this long
            after ``s_br`` at the latest, still driving ``pi_before`` until then (a delay
            uniform in ``[0, switch_delay_max_s]``) [s]; 0: it switches at ``s_br``.
    """

    sigma_mps2: PositiveFloat = 0.5
    floor: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.01
    threshold: Annotated[float, Field(gt=0.5, le=1.0)] = 0.95
    switch_delay_max_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0


class TubeSettings(_Settings):
    """The crossing's tube against a world that departs from the belief
    (:mod:`sumo_branch.models.disturbance`).

    Attributes:
        kappa: standard deviations of the HV's position the tube covers; 0: no tube.
        cap_s: the tube grows with the prediction time up to this [s] (the plan is solved
            again every period: what matters is the error before the AV can react).
        window: planning periods whose residuals estimate the departure.
    """

    kappa: NonNegativeFloat = 2.0
    cap_s: NonNegativeFloat = 1.0
    window: Annotated[int, Field(ge=1, le=1000)] = 10


class PlannerSettings(_Settings):
    """The AV's planner.

    Attributes:
        name: planner name from the registry (``sumo-branch run --help`` lists them).
        period_s: planning period [s]; a multiple of the SUMO step.
        horizon_s: prediction horizon [s].
        dt_s: prediction step [s]; a multiple of the SUMO step.
        dt_obs_s: the observation delay ``dt_obs`` after branching the planner assumes [s]
            (``None``: the world's, ``decision.reveal_after_s``).
        d_safe_m: bumper-to-bumper distance kept after the merge point [m].
        zone_margin_m: margin around the intersection's conflict zone [m].
        interaction: predict the HV as interaction-aware (reacting to the AV).
        fixed_probabilities: use the scenario's fixed branch probabilities instead of
            the decision model (intersection).
        weights: stage-cost weights.
        deadline_ms: time budget of one tree-MPC planning cycle [ms] (wall clock, from
            the call of ``plan()``): the search stops between solves once it is spent and
            returns the best plan found that passes the constraint check (see the
            README, "Real-time planning"). ``inf`` (TOML ``inf``): the exhaustive
            search; ``None``: half the planning period (100 ms at 0.2 s). The shipped
            scenarios set ``inf`` so that their episodes do not depend on the host's
            speed.
        max_scenarios: with several HVs, the tree keeps at most this many joint
            scenarios (the most probable; see :mod:`sumo_branch.joint_tree`).
        observation: how the AV learns an HV's policy: ``oracle`` — the label ``dt_obs``
            after branching (the paper's assumption), where the world has one (a
            SUMO-driven HV has none: its policy is inferred); ``inferred`` — every HV's
            from its observed accelerations (recursive Bayes, ``inference``).
        inference: settings of the mode inference.
        tube: at a crossing, the margin added to the HV's safety rows against an HV
            that departs from its predicted motion, measured from its observed speeds
            (zero in a world that is the belief).
        safety_layer: check the safety layer's front invariant and rear rule every
            cycle and override the planner's input where they say so
            (:mod:`sumo_branch.planners.safety_layer`).
    """

    name: str = "idm"
    period_s: PositiveFloat = 0.2
    horizon_s: PositiveFloat = 8.0
    dt_s: PositiveFloat = 0.2
    dt_obs_s: NonNegativeFloat | None = None
    d_safe_m: NonNegativeFloat = 4.0
    zone_margin_m: NonNegativeFloat = 1.0
    interaction: bool = True
    fixed_probabilities: bool = False
    weights: WeightSettings = Field(default_factory=WeightSettings)
    deadline_ms: PositiveFloat | None = None
    max_scenarios: Annotated[int, Field(ge=1, le=64)] = 8
    observation: Literal["oracle", "inferred"] = "oracle"
    inference: InferenceSettings = Field(default_factory=InferenceSettings)
    tube: TubeSettings = Field(default_factory=TubeSettings)
    safety_layer: bool = True

    @property
    def budget_ms(self) -> float:
        """The planning cycle's time budget [ms] (``deadline_ms``, default half the period)."""
        return 0.5 * self.period_s * 1e3 if self.deadline_ms is None else self.deadline_ms


class ScenarioFile(_Settings):
    """The schema of a scenario file (see ``scenarios/*.toml`` for documented examples).

    Attributes:
        name: scenario name.
        description: one line for humans.
        network: the SUMO ``.net.xml``, relative to the scenario file.
        seed: seed of the episode (SUMO's ``--seed`` and the decision sampling).
        step_s: SUMO step length [s].
        duration_s: episode length; the closed-loop cost is summed over it [s].
        goal_after_conflict_m: travel time is measured until the AV's front is this far
            past its conflict point (the conflict zone's end, at the intersection) [m].
        initial: ranges of a random initial state, dotted numeric settings with
            ``[low, high]`` (e.g. ``"ego.depart_speed_mps" = [10.0, 14.0]``): drawn
            uniformly per seed by ``sumo-branch run --random-initial`` and
            :meth:`Scenario.with_random_initial`; a study draws from its own ``[initial]``.
        world: what drives the simulated vehicles where it differs from what the planner
            predicts with, as dotted settings (``"human.driver.d_ref_m" = 8.0``,
            ``"decision.red_duration_s" = 60.0``, ``"humans.1.driver" = "sumo"``; nested
            tables work too): the HVs' ``driver``, ``decision``, ``v_ref_before_mps`` and
            the world-only ``reaction_delay_s``, ``accel_noise_mps2``, ``sumo``; the
            scenario's ``decision``. Empty: the world is the belief.
        active_humans: only the first ``n`` of ``[[humans]]`` take part; the others,
            with their ``[initial]`` and ``[world]`` keys, are left out (``None``: all).
            A study grid over it varies the traffic's density on one file.
    """

    name: str = Field(min_length=1)
    description: str = ""
    network: str
    seed: Annotated[int, Field(ge=0)] = 0
    step_s: PositiveFloat = 0.1
    duration_s: PositiveFloat = 20.0
    goal_after_conflict_m: NonNegativeFloat = 30.0
    sumo: SumoSettings = Field(default_factory=SumoSettings)
    ego: EgoSettings
    humans: list[HumanSettings] = Field(default_factory=list)
    decision: Decision
    planner: PlannerSettings = Field(default_factory=PlannerSettings)
    initial: dict[str, tuple[float, float]] = Field(default_factory=dict)
    world: dict[str, Any] = Field(default_factory=dict)
    active_humans: Annotated[int, Field(ge=0)] | None = None

    @model_validator(mode="before")
    @classmethod
    def _single_human(cls, data: Any) -> Any:
        """``[human]`` is the list of one ``[[humans]]``; with both, ``human`` sets keys of
        the first entry (so ``human.depart_pos_m`` is an alias of ``humans.0.depart_pos_m``
        in overrides, ``[initial]`` and study grids)."""
        if not isinstance(data, Mapping) or "human" not in data:
            return _active_humans(data)
        data = dict(data)
        single = data.pop("human")
        humans = data.get("humans")
        if not humans:
            data["humans"] = [] if single is None else [single]
        elif isinstance(single, Mapping) and isinstance(humans, list):
            first = humans[0]
            merged = _deep_merge(dict(first), single) if isinstance(first, Mapping) else single
            data["humans"] = [merged, *humans[1:]]
        return _active_humans(data)

    @field_validator("initial", mode="before")
    @classmethod
    def _flatten_initial(cls, value: Any) -> Any:
        """``[initial.ego] depart_speed_mps = [..]`` and ``"ego.depart_speed_mps" = [..]``."""
        return flatten_ranges(value) if isinstance(value, Mapping) else value

    @field_validator("world", mode="before")
    @classmethod
    def _flatten_world(cls, value: Any) -> Any:
        """Nested tables as dotted keys, ``human.*`` as ``humans.0.*``; each key names a
        setting the world may change."""
        if not isinstance(value, Mapping):
            return value
        flat = {world_key(key): item for key, item in flatten_settings(value).items()}
        for key in flat:
            parts = key.split(".")
            allowed = parts[0] == "decision" or (
                len(parts) >= 3
                and parts[0] == "humans"
                and parts[1].isdigit()
                and parts[2] in WORLD_HUMAN_KEYS
            )
            if not allowed:
                raise ValueError(
                    f"'{key}' is not a setting of the world (it may set decision.*, "
                    f"human.<{'|'.join(WORLD_HUMAN_KEYS)}> and humans.<i>.*)"
                )
        return flat

    @model_validator(mode="after")
    def _check_humans(self) -> ScenarioFile:
        ids = self.human_ids()
        for index, vehicle_id in enumerate(ids):
            if vehicle_id == "ego" or vehicle_id in ids[:index]:
                raise ValueError(f"humans[{index}].id: '{vehicle_id}' is taken (ids must differ)")
        for index, human in enumerate(self.humans):
            if human.decision is not None and human.decision.kind != self.decision.kind:
                raise ValueError(
                    f"humans[{index}].decision: kind '{human.decision.kind}' differs from the "
                    f"scenario's '{self.decision.kind}' (one conflict kind per scenario)"
                )
        return self

    @property
    def human(self) -> HumanSettings | None:
        """The first HV (``None`` without HV): the one of a ``[human]`` scenario."""
        return self.humans[0] if self.humans else None

    def human_ids(self) -> list[str]:
        """The HVs' SUMO ids, in file order."""
        return [
            h.id or (FIRST_HUMAN_ID if i == 0 else f"{FIRST_HUMAN_ID}_{i + 1}")
            for i, h in enumerate(self.humans)
        ]


@dataclass(frozen=True)
class HumanVehicle:
    """One interacting HV of a loaded scenario: its settings and its conflict with the AV.

    Positions of this HV are ``xi = s - conflict.s_conflict_m`` along its route; the AV's
    position *relative to this HV's conflict* is ``s_A - ego_conflict.s_conflict_m`` (the
    same number for every HV at one merge point; at a crossing with traffic from two sides
    each side's zone lies elsewhere on the AV's route).

    Attributes:
        index: its place in the file's ``[[humans]]`` (0 for ``[human]``).
        vehicle_id: its SUMO id.
        field: how messages name it (``human`` or ``humans[i]``).
        settings: its settings.
        conflict: the conflict along its route.
        ego_conflict: the same conflict along the AV's route.
        decision: its decision settings (its own or the scenario's).
        policies: its policies after ``s_br`` (its tree's children).
    """

    index: int
    vehicle_id: str
    field: str
    settings: HumanSettings
    conflict: RouteConflict
    ego_conflict: RouteConflict
    decision: Any
    policies: tuple[HumanPolicy, ...]

    @property
    def policy_before(self) -> HumanPolicy:
        """``pi_before``: velocity tracking at its initial reference speed."""
        return HumanPolicy("before", PolicyKind.TRACK, self.settings.v_ref_before_mps)

    @property
    def xi_branch_m(self) -> float:
        """Its branching point relative to its conflict point, ``s_br - s_conflict`` [m]."""
        return self.settings.s_br_m - self.conflict.s_conflict_m

    @property
    def lane_key(self) -> tuple[str, ...]:
        """HVs with the same key drive one lane in one coordinate and keep their order
        (today: the same route)."""
        return tuple(self.settings.route)


@dataclass(frozen=True)
class Scenario:
    """A loaded, validated scenario: the settings plus what the network tells about them.

    Attributes:
        file: the scenario file it came from.
        settings: the validated settings.
        network_file: absolute path of the ``.net.xml``.
        ego_conflict: conflict geometry along the AV's route (with the first HV).
        humans: the interacting HVs, in file order (empty without HV).
        additional_routes: absolute paths of extra route files.
        world: the scenario of what drives the simulated vehicles where ``[world]``
            differs from this one, the planner's belief (``None``: no difference).
    """

    file: Path
    settings: ScenarioFile
    network_file: Path
    ego_conflict: RouteConflict
    humans: tuple[HumanVehicle, ...]
    additional_routes: tuple[Path, ...]
    world: Scenario | None = None

    @property
    def simulated(self) -> Scenario:
        """What drives the simulated vehicles: ``[world]`` applied (this one without it).
        Its HVs are this one's (same ids, routes, departures, conflicts)."""
        return self if self.world is None else self.world

    @property
    def human_conflict(self) -> RouteConflict | None:
        """The first HV's conflict along its route (``None`` without HV)."""
        return self.humans[0].conflict if self.humans else None

    @property
    def n_humans(self) -> int:
        """How many interacting HVs."""
        return len(self.humans)

    @property
    def name(self) -> str:
        """Scenario name."""
        return self.settings.name

    @property
    def kind(self) -> str:
        """The conflict kind's name: ``driver_type`` (merge), ``crossing`` or ``traffic_light``."""
        return self.settings.decision.kind

    @property
    def conflict_kind(self) -> ConflictKind:
        """The conflict kind object (:mod:`sumo_branch.kinds`): ask it, do not compare names."""
        return conflict_kind(self.settings.decision.kind)

    @property
    def dt_obs_s(self) -> float:
        """The planner's observation window ``dt_obs`` [s] (default: when the world reveals)."""
        return self.conflict_kind.observation_window_s(self)

    @property
    def steps_per_plan(self) -> int:
        """SUMO steps per planning period."""
        return round(self.settings.planner.period_s / self.settings.step_s)

    @cached_property
    def human_policies(self) -> tuple[HumanPolicy, ...]:
        """The first HV's possible policies after ``s_br`` (the tree's child branches)."""
        if not self.humans:
            return self.conflict_kind.human_policies(self.settings.decision)
        return self.humans[0].policies

    @cached_property
    def human_policy_before(self) -> HumanPolicy | None:
        """``pi_before`` of the first HV: velocity tracking at its initial reference speed."""
        return self.humans[0].policy_before if self.humans else None

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with top-level or dotted settings replaced, re-validated.

        Args:
            **changes: e.g. ``seed=3`` or ``{"planner.name": "branch"}`` passed as
                ``**{"planner.name": "branch"}``.
        """
        data = self.settings.model_dump()
        for dotted, value in changes.items():
            set_dotted(data, dotted.split("."), value)
        # Changing only keys the [initial] box draws leaves its corner check as it was
        # (each corner overwrites exactly those keys): no need to run it again.
        return _build(self.file, data, check_initial=not set(changes) <= set(self.settings.initial))

    def random_initial(self, seed: int) -> dict[str, float]:
        """The random initial state of episode ``seed``, drawn from ``[initial]``.

        One uniform number per key in sorted order from
        ``default_rng([seed, RANDOM_INITIAL_STREAM])`` (a stream apart from the decision
        draw), rounded to :data:`INITIAL_DECIMALS`: the same seed gives the same state.

        Raises:
            ScenarioError: the scenario has no ``[initial]`` ranges.
        """
        if not self.settings.initial:
            raise ScenarioError(
                self.file, "initial", "no [initial] ranges to draw a random initial state from"
            )
        rng = np.random.default_rng([seed, RANDOM_INITIAL_STREAM])
        return draw_uniform(self.settings.initial, rng)

    def with_random_initial(self, seed: int) -> Scenario:
        """This scenario with the random initial state of episode ``seed`` applied."""
        return self.with_overrides(**self.random_initial(seed))


def index_ahead(
    humans: Sequence[HumanVehicle], i: int, positions: Sequence[float | None]
) -> int | None:
    """The HV directly ahead of HV ``i`` on its lane: the nearest one further along.

    Args:
        humans: the scenario's HVs.
        i: the HV asked about.
        positions: each HV's position ``xi`` [m] (``None``: gone), in ``humans``' order.
    """
    own = positions[i]
    if own is None:
        return None
    best: int | None = None
    for j, other in enumerate(humans):
        xi = positions[j]
        if j == i or xi is None or other.lane_key != humans[i].lane_key or xi <= own:
            continue
        if best is None or xi < positions[best]:  # type: ignore[operator]
            best = j
    return best


def draw_uniform(
    ranges: Mapping[str, tuple[float, float]], rng: np.random.Generator
) -> dict[str, float]:
    """One uniform number per dotted key of ``ranges``, in sorted key order, rounded.

    Args:
        ranges: dotted keys with ``(low, high)``.
        rng: the generator (the caller seeds it).
    """
    return {
        key: round(float(rng.uniform(low, high)), INITIAL_DECIMALS)
        for key, (low, high) in sorted(ranges.items())
    }


def flatten_ranges(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables of ``[low, high]`` (or ``{low, high}``) as dotted keys."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping) and not set(value) <= {"low", "high"}:
            flat.update(flatten_ranges(value, dotted))
        elif isinstance(value, Mapping):
            flat[dotted] = [value.get("low"), value.get("high")]
        else:
            flat[dotted] = value
    return flat


#: What ``[world]`` may set of an HV.
WORLD_HUMAN_KEYS = (
    "driver",
    "decision",
    "v_ref_before_mps",
    "reaction_delay_s",
    "accel_noise_mps2",
    "sumo",
)
#: HV settings only the world reads: the planner has no model of them.
WORLD_ONLY_KEYS = ("reaction_delay_s", "accel_noise_mps2", "sumo")


def flatten_settings(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables as dotted keys (lists and other values are leaves)."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping) and not (dotted.endswith(".sumo") and not value):
            flat.update(flatten_settings(value, dotted))
        else:
            flat[dotted] = value
    return flat


def world_key(dotted: str) -> str:
    """A ``[world]`` key in its one spelling: ``human.x`` is ``humans.0.x``."""
    return "humans.0." + dotted.removeprefix("human.") if dotted.startswith("human.") else dotted


def dotted_value(data: Mapping[str, Any], dotted: str) -> tuple[bool, Any]:
    """``(present, value)`` of a dotted key in nested settings.

    A number indexes a list (``humans.1.depart_pos_m``); ``human.*`` reads the first HV
    of settings that hold ``humans`` (the ``[human]`` alias).
    """
    if dotted.startswith("world.") and isinstance(data.get("world"), Mapping):
        world = flatten_settings(data["world"])
        key = world_key(dotted.removeprefix("world."))
        return (key in world, world.get(key))
    node: Any = data
    for key in _aliased(data, dotted.split(".")):
        if isinstance(node, list) and key.isdigit() and int(key) < len(node):
            node = node[int(key)]
        elif isinstance(node, Mapping) and key in node:
            node = node[key]
        else:
            return False, None
    return True, node


def _aliased(data: Mapping[str, Any], keys: Sequence[str]) -> list[str]:
    """``human.x`` as ``humans.0.x`` where ``data`` holds a ``humans`` list, not ``human``."""
    if keys and keys[0] == "human" and "human" not in data and isinstance(data.get("humans"), list):
        return ["humans", "0", *keys[1:]]
    return list(keys)


def set_dotted(data: dict[str, Any], keys: Sequence[str], value: Any) -> None:
    """Set a dotted key (its parts ``keys``), creating tables on the way (see
    :func:`dotted_value` for list indices and the ``human`` alias)."""
    if len(keys) > 1 and keys[0] == "world":  # one flat table of world keys
        world = data.get("world")
        flat = flatten_settings(world) if isinstance(world, Mapping) else {}
        flat = {world_key(k): v for k, v in flat.items()}
        flat[world_key(".".join(keys[1:]))] = value
        data["world"] = flat
        return
    node: Any = data
    keys = _aliased(data, keys)
    for key in keys[:-1]:
        node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
    if isinstance(node, list):
        node[int(keys[-1])] = value
    else:
        node[keys[-1]] = value


def resolve_named_toml(
    name_or_path: str | Path, directory: Path, kind: str, error: type[ScenarioError]
) -> Path:
    """A shipped name (a ``.toml`` in ``directory``) or a path to a ``.toml`` file.

    Args:
        name_or_path: ``merge`` or ``path/to/file.toml``.
        directory: where the shipped files are.
        kind: ``scenario`` or ``study``, for the message.
        error: the error class to raise.
    """
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.is_file():
        return candidate
    shipped = directory / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    names = ", ".join(shipped_names(directory)) or "none found"
    raise error(candidate, None, f"no such {kind} file or shipped name ({names})")


def shipped_names(directory: Path) -> list[str]:
    """Names of the ``.toml`` files in ``directory``."""
    return sorted(p.stem for p in directory.glob("*.toml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario name (``merge``) or a path to a ``.toml`` file."""
    return resolve_named_toml(name_or_path, SCENARIOS_DIR, "scenario", ScenarioError)


def shipped_scenarios() -> list[str]:
    """Names of the scenarios in ``scenarios/``."""
    return shipped_names(SCENARIOS_DIR)


def _read_toml(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    if not path.is_file():
        raise ScenarioError(path, None, "file not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(path, None, f"TOML syntax error: {err}") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(path, None, f"not UTF-8 text: {err}") from None
    _anchor_paths(data, path.parent)
    base_name = data.pop("extends", None)
    if base_name is None:
        return data
    if not isinstance(base_name, str):
        raise ScenarioError(path, "extends", "must be a file name (string)")
    base_path = (path.parent / base_name).resolve()
    if base_path in chain or base_path == path.resolve():
        raise ScenarioError(path, "extends", f"circular extends through {base_path}")
    base = _read_toml(base_path, (*chain, path.resolve()))
    return _deep_merge(base, data)


def _anchor_paths(data: dict[str, Any], directory: Path) -> None:
    """Make the file paths of a scenario absolute, relative to the file that names them.

    So a file that ``extends`` another one in a different folder keeps the network and
    route files of its base.
    """
    network = data.get("network")
    if isinstance(network, str):
        data["network"] = str((directory / network).resolve())
    sumo = data.get("sumo")
    if isinstance(sumo, dict) and isinstance(sumo.get("additional_routes"), list):
        sumo["additional_routes"] = [
            str((directory / p).resolve()) if isinstance(p, str) else p
            for p in sumo["additional_routes"]
        ]


def _active_humans(data: Any) -> Any:
    """``data`` with only its first ``active_humans`` HVs, and the ``[initial]`` and
    ``[world]`` keys of the others dropped (unchanged without ``active_humans``)."""
    if not isinstance(data, Mapping):
        return data
    count, humans = data.get("active_humans"), data.get("humans")
    if count is None or not isinstance(humans, list):
        return data
    if not isinstance(count, int) or isinstance(count, bool) or count < 0:
        return data  # the field's own validation names the problem
    if count > len(humans):
        raise ValueError(
            f"active_humans: {count} but the file has {len(humans)} [[humans]] entries"
        )
    data = dict(data, humans=humans[:count])

    def kept(key: str) -> bool:
        parts = world_key(key).split(".")
        return not (len(parts) > 1 and parts[0] == "humans" and parts[1].isdigit()
                    and int(parts[1]) >= count)  # fmt: skip

    for table in ("initial", "world"):
        value = data.get(table)
        if isinstance(value, Mapping):
            flat = flatten_settings(value) if table == "world" else flatten_ranges(value)
            data[table] = {k: v for k, v in flat.items() if kept(k)}
    return data


def _deep_merge(base: dict[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = _deep_merge(dict(merged[key]), value)
        else:
            merged[key] = value
    return merged


def _field_name(location: Sequence[int | str]) -> str:
    parts: list[str] = []
    for item in location:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in kind_names() and parts == ["decision"]:
            continue  # the discriminated-union tag pydantic inserts
        else:
            parts.append(("." if parts else "") + item)
    return "".join(parts) or "(top level)"


def _validation_error(path: Path, err: ValidationError, single_human: bool = True) -> ScenarioError:
    """One error naming the first problem's field (``human.*`` for a one-HV file)."""
    problems = err.errors(include_url=False)
    first = problems[0]
    field = _field_name(first["loc"])
    if single_human and field.startswith("humans[0]"):
        field = "human" + field.removeprefix("humans[0]")
    reason = first["msg"].removeprefix("Value error, ")
    if "input" in first and first["type"] not in ("missing", "extra_forbidden"):
        reason += f" (got {first['input']!r})"
    if first["type"] == "extra_forbidden":
        reason = "unknown key"
    if len(problems) > 1:
        others = "; ".join(
            f"{_field_name(p['loc'])}: {p['msg'].removeprefix('Value error, ')}"
            for p in problems[1:4]
        )
        reason += f" (also: {others})"
    return ScenarioError(path, field, reason)


def _build(
    path: Path, data: dict[str, Any], check_initial: bool = True, world: bool = False
) -> Scenario:
    try:
        settings = ScenarioFile.model_validate(data)
    except ValidationError as err:
        humans = data.get("humans")
        single = not isinstance(humans, list) or len(humans) <= 1
        raise _validation_error(path, err, single) from None
    if not world:
        _check_belief(path, settings)
    scenario = _with_network(path, settings)
    if settings.initial and check_initial:
        _check_initial(path, settings)
    if settings.world and not world:
        scenario = replace(scenario, world=_build_world(path, scenario))
    return scenario


def _check_belief(path: Path, settings: ScenarioFile) -> None:
    """World-only HV settings appear only in ``[world]``; the inference's threshold can
    be reached (``threshold <= 1 - (n - 1) floor`` with ``n`` policies)."""
    single = len(settings.humans) == 1
    inference = settings.planner.inference
    kind = conflict_kind(settings.decision.kind)
    for index, human in enumerate(settings.humans):
        field = "human" if single else f"humans[{index}]"
        n = len(kind.human_policies(human.decision or settings.decision))
        if n > 1 and inference.threshold > 1.0 - (n - 1) * inference.floor + 1e-12:
            raise ScenarioError(
                path,
                "planner.inference.threshold",
                f"{inference.threshold:g} can never be reached with {n} policies and floor "
                f"{inference.floor:g} (at most {1.0 - (n - 1) * inference.floor:g})",
            )
        for key in WORLD_ONLY_KEYS:
            if getattr(human, key) != HumanSettings.model_fields[key].default:
                raise ScenarioError(
                    path,
                    f"{field}.{key}",
                    "drives the simulated HV only (the planner has no model of it): set it "
                    f'in [world], e.g. "{field.replace("[", ".").rstrip("]")}.{key}"',
                )


def apply_world(data: dict[str, Any], world: Mapping[str, Any]) -> dict[str, Any]:
    """Settings ``data`` (of a validated scenario) with the ``[world]`` keys applied."""
    data = {**data, "world": {}, "initial": {}}
    data["humans"] = [dict(h) for h in data.get("humans", [])]
    # "driver = sumo" first: it opens the sumo table the other keys may fill
    ordered = sorted(world.items(), key=lambda item: item[1] != "sumo")
    for key, value in ordered:
        parts = key.split(".")
        if parts[2:] == ["driver"] and value == "sumo":
            parts, value = [*parts[:2], "sumo"], {}
        node: Any = data
        for part in parts[:-1]:
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ScenarioError("", f'world."{key}"', f"no HV number {part}")
                node = node[int(part)]
            elif isinstance(node.get(part), list):
                node = node[part]
            else:
                if not isinstance(node.get(part), Mapping):
                    node[part] = {}
                node[part] = dict(node[part])
                node = node[part]
        node[parts[-1]] = value
    return data


def _build_world(path: Path, belief: Scenario) -> Scenario:
    """The scenario that drives the simulated vehicles: the belief with ``[world]`` applied."""
    world = belief.settings.world
    try:
        data = apply_world(belief.settings.model_dump(), world)
        scenario = _build(path, data, check_initial=False, world=True)
    except ScenarioError as err:
        field = err.field or ""
        if not field.startswith("world."):
            field = f"world.{field}" if field else "world"
        raise ScenarioError(path, field, err.reason) from None
    if scenario.kind != belief.kind:
        raise ScenarioError(path, "world.decision.kind", "the world has the belief's conflict kind")
    for mine, theirs in zip(scenario.humans, belief.humans, strict=True):
        field = f"world.{mine.field}"
        settings = mine.settings
        if settings.sumo_driven and (settings.reaction_delay_s or settings.accel_noise_mps2):
            raise ScenarioError(
                path,
                f"{field}.sumo",
                "SUMO's driver model drives this HV: reaction_delay_s and accel_noise_mps2 "
                "apply to our policies only (use the sumo table's sigma, tau_s)",
            )
        known = {p.name for p in theirs.policies}
        unknown = [p.name for p in mine.policies if p.name not in known]
        if unknown:
            raise ScenarioError(
                path,
                f"{field}.decision",
                f"the world's policies {unknown} are not the planner's ({sorted(known)}): "
                "give a different world policy the name of the belief's it stands for",
            )
    return scenario


def _check_initial(path: Path, settings: ScenarioFile) -> None:
    """Every ``[initial]`` key names a numeric setting of a state, and every corner of
    the ranges' box (up to :data:`_MAX_CORNER_KEYS` keys; else all lows and all highs)
    makes a valid scenario."""
    data = settings.model_dump()
    for key, (low, high) in settings.initial.items():
        field = f'initial."{key}"' if "." in key else f"initial.{key}"
        present, value = dotted_value(data, key)
        if not present:
            raise ScenarioError(path, field, "no such setting in the scenario")
        if key.split(".")[0] in ("initial", *_NOT_INITIAL):
            raise ScenarioError(path, field, "not part of an initial state")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(path, field, f"not a number in the scenario (is {value!r})")
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ScenarioError(
                path, field, f"need finite [low, high] with low <= high, got [{low:g}, {high:g}]"
            )
    # The checks on a state (s_br after the departure, before the conflict ...) are
    # monotonic in each value, so the corners of the box are its worst cases.
    keys = sorted(settings.initial)
    picks = (
        itertools.product((0, 1), repeat=len(keys))
        if len(keys) <= _MAX_CORNER_KEYS
        else (
            (0,) * len(keys),
            (1,) * len(keys),
        )
    )
    for pick in picks:
        corner = {key: settings.initial[key][end] for key, end in zip(keys, pick, strict=True)}
        corner_data = settings.model_dump()
        corner_data["initial"] = {}
        for key, value in corner.items():
            set_dotted(corner_data, key.split("."), value)
        try:
            _with_network(path, ScenarioFile.model_validate(corner_data))
        except ValidationError as err:
            problem = _validation_error(path, err)
        except ScenarioError as err:
            problem = err
        else:
            continue
        shown = ", ".join(f"{k} = {v:g}" for k, v in corner.items())
        raise ScenarioError(
            path, "initial", f"the corner ({shown}) is invalid: {problem.field}: {problem.reason}"
        )


def _with_network(path: Path, settings: ScenarioFile) -> Scenario:
    network_file = (path.parent / settings.network).resolve()
    if not network_file.is_file():
        raise ScenarioError(path, "network", f"network file {network_file} not found")
    _check_steps(path, settings)
    additional = []
    for index, route_file in enumerate(settings.sumo.additional_routes):
        resolved = (path.parent / route_file).resolve()
        if not resolved.is_file():
            raise ScenarioError(path, f"sumo.additional_routes[{index}]", f"{resolved} not found")
        additional.append(resolved)

    decision = settings.decision
    kind = conflict_kind(decision.kind)
    ego_length = _route_length(path, network_file, settings.ego.route, "ego.route")
    single = len(settings.humans) == 1
    if not kind.needs_human:
        try:
            ego_conflict = kind.route_conflict(network_file, settings, None, True, ego_length)
        except ValueError as err:
            raise ScenarioError(path, "ego.route", str(err)) from None
        humans: list[HumanVehicle] = []
    else:
        if not settings.humans:
            raise ScenarioError(path, "human", f"a '{decision.kind}' decision needs a [human]")
        humans = [
            _human_vehicle(path, network_file, settings, kind, index, single)
            for index in range(len(settings.humans))
        ]
        ego_conflict = humans[0].ego_conflict
    _check_departure(path, "ego", settings.ego.depart_pos_m, ego_conflict)
    _check_route_length(path, settings, ego_conflict)
    for human in humans:
        _check_departure(path, "ego", settings.ego.depart_pos_m, human.ego_conflict)
        if human.settings.from_sumo_traffic:
            _check_traffic_place(path, human)
            continue
        _check_departure(path, human.field, human.settings.depart_pos_m, human.conflict)
        if not human.settings.depart_pos_m < human.settings.s_br_m < human.conflict.s_conflict_m:
            raise ScenarioError(
                path,
                f"{human.field}.s_br_m",
                f"{human.settings.s_br_m:g} m must lie after the departure "
                f"({human.settings.depart_pos_m:g} m) and before the conflict point at "
                f"{human.conflict.s_conflict_m:.1f} m",
            )
    _check_lanes_shared(path, humans)
    _check_traffic_sources(path, settings, kind, humans)
    settings = kind.check(path, settings, ego_conflict)
    return Scenario(
        file=path,
        settings=settings,
        network_file=network_file,
        ego_conflict=ego_conflict,
        humans=tuple(humans),
        additional_routes=tuple(additional),
    )


def _route_length(path: Path, network_file: Path, route: Sequence[str], field: str) -> float:
    """The route's path length [m] (``field`` names it in the error)."""
    # Imported here: the network geometry needs sumolib, the schema above does not.
    from .sumo.geometry import route_path

    try:
        return route_path(network_file, route).length_m
    except ValueError as err:
        raise ScenarioError(path, field, str(err)) from None


def _human_vehicle(
    path: Path,
    network_file: Path,
    settings: ScenarioFile,
    kind: ConflictKind,
    index: int,
    single: bool,
) -> HumanVehicle:
    """HV ``index`` with its conflict found by the kind on both routes."""
    human = settings.humans[index]
    field = "human" if single else f"humans[{index}]"
    own_length = _route_length(path, network_file, human.route, f"{field}.route")
    ego_length = _route_length(path, network_file, settings.ego.route, "ego.route")
    try:  # a pair that does not meet is the HV route's fault: the AV's comes first
        ego_conflict = kind.route_conflict(network_file, settings, human, True, ego_length)
        conflict = kind.route_conflict(network_file, settings, human, False, own_length)
    except ValueError as err:
        raise ScenarioError(path, f"{field}.route", str(err)) from None
    decision = settings.decision if human.decision is None else human.decision
    return HumanVehicle(
        index=index,
        vehicle_id=settings.human_ids()[index],
        field=field,
        settings=human,
        conflict=conflict,
        ego_conflict=ego_conflict,
        decision=decision,
        policies=kind.human_policies(decision),
    )


def _check_traffic_place(path: Path, human: HumanVehicle) -> None:
    """An HV from the traffic decides inside the area it is taken in, before its conflict."""
    source = human.settings.from_traffic
    assert source is not None
    taken_at = human.conflict.s_conflict_m - source.area_m
    if not taken_at <= human.settings.s_br_m < human.conflict.s_conflict_m:
        raise ScenarioError(
            path,
            f"{human.field}.s_br_m",
            f"{human.settings.s_br_m:g} m must lie inside the area it is taken in "
            f"(from {max(0.0, taken_at):.1f} m, from_traffic.area_m before the conflict point) "
            f"and before the conflict point at {human.conflict.s_conflict_m:.1f} m",
        )


def _check_traffic_sources(
    path: Path, settings: ScenarioFile, kind: ConflictKind, humans: Sequence[HumanVehicle]
) -> None:
    """Places filled from SUMO's traffic need route files to come from, and a crossing:
    the joint tree keeps the order of HVs on the AV's lane by their departure order,
    which vehicles that come and go would break."""
    places = [h for h in humans if h.settings.from_sumo_traffic]
    if not places:
        return
    if not settings.sumo.additional_routes:
        raise ScenarioError(
            path,
            f"{places[0].field}.from_traffic",
            "the vehicles come from SUMO's route files: give them in [sumo] additional_routes",
        )
    if kind.shares_lane_after:
        raise ScenarioError(
            path,
            f"{places[0].field}.from_traffic",
            f"HVs from the traffic are supported at crossings, not with a '{kind.name}' "
            "decision (an HV on the AV's lane keeps its departure order in the tree)",
        )
    for place in places:
        for other in humans:
            if other.lane_key == place.lane_key and not other.settings.from_sumo_traffic:
                raise ScenarioError(
                    path,
                    f"{place.field}.route",
                    f"{other.field} departs on the same route: an approach's HVs either all "
                    "come from the traffic or none does",
                )


def _check_lanes_shared(path: Path, humans: Sequence[HumanVehicle]) -> None:
    """HVs on one lane do not overlap at their departure (the later entry is named)."""
    humans = [h for h in humans if not h.settings.from_sumo_traffic]
    for j, later in enumerate(humans):
        for earlier in humans[:j]:
            if earlier.lane_key != later.lane_key:
                continue
            xi_e = earlier.settings.depart_pos_m - earlier.conflict.s_conflict_m
            xi_l = later.settings.depart_pos_m - later.conflict.s_conflict_m
            ahead = earlier if xi_e >= xi_l else later
            if abs(xi_e - xi_l) < ahead.settings.length_m:
                raise ScenarioError(
                    path,
                    f"{later.field}.depart_pos_m",
                    f"{later.settings.depart_pos_m:g} m overlaps {earlier.field} "
                    f"({earlier.settings.depart_pos_m:g} m; {ahead.settings.length_m:g} m "
                    "long ahead) on the same lane",
                )


def _check_departure(path: Path, who: str, depart_pos_m: float, conflict: RouteConflict) -> None:
    if depart_pos_m >= conflict.s_conflict_m:
        raise ScenarioError(
            path,
            f"{who}.depart_pos_m",
            f"{depart_pos_m:g} m is not before the conflict point at {conflict.s_conflict_m:.1f} m",
        )


def _check_route_length(path: Path, settings: ScenarioFile, conflict: RouteConflict) -> None:
    """The AV's route outlasts the episode at its reference speed.

    The closed-loop cost is summed over ``duration_s`` so planners compare on equal
    terms; an AV that reaches the end of its route earlier ends the episode early.
    """
    ego = settings.ego
    available_m = conflict.route_length_m - ego.depart_pos_m
    needed_m = ego.v_ref_mps * settings.duration_s
    if available_m < needed_m:
        raise ScenarioError(
            path,
            "ego.route",
            f"{available_m:.1f} m of route after the departure at {ego.depart_pos_m:g} m, but "
            f"{needed_m:.0f} m are driven in the {settings.duration_s:g} s episode at "
            f"v_ref {ego.v_ref_mps:g} m/s: lengthen the route or shorten duration_s",
        )


def _check_steps(path: Path, settings: ScenarioFile) -> None:
    step = settings.step_s
    for field, value in (
        ("planner.period_s", settings.planner.period_s),
        ("planner.dt_s", settings.planner.dt_s),
    ):
        ratio = value / step
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ScenarioError(
                path, field, f"{value:g} s is not a multiple of the SUMO step {step:g} s"
            )
    if settings.duration_s < step:
        raise ScenarioError(path, "duration_s", "shorter than one step")
    single = len(settings.humans) == 1
    for index, human in enumerate(settings.humans):
        ratio = human.reaction_delay_s / step
        if abs(ratio - round(ratio)) > 1e-9:
            field = "human" if single else f"humans[{index}]"
            raise ScenarioError(
                path,
                f"{field}.reaction_delay_s",
                f"{human.reaction_delay_s:g} s is not a multiple of the SUMO step {step:g} s",
            )


def build_scenario(path: Path, data: dict[str, Any]) -> Scenario:
    """Validate settings given as a dict (as if read from ``path``) into a scenario.

    Raises:
        ScenarioError: the file, the field and the reason when anything is wrong.
    """
    return _build(path, data)


def load_scenario(name_or_path: str | Path, **overrides: Any) -> Scenario:
    """Load and validate a scenario.

    Args:
        name_or_path: a shipped scenario name (``merge``) or a path to a ``.toml`` file.
        **overrides: dotted settings to replace before validation, e.g.
            ``**{"planner.name": "idm", "seed": 3}``.

    Returns:
        The validated scenario.

    Raises:
        ScenarioError: the file, the field and the reason when anything is wrong.
    """
    path = resolve_scenario_path(name_or_path)
    data = _read_toml(path)
    for dotted, value in overrides.items():
        set_dotted(data, dotted.split("."), value)
    return _build(path, data)
