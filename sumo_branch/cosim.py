"""The closed loop: step SUMO, observe, plan, act, record.

One episode = one SUMO run of a scenario with one planner and one seed. SUMO (libsumo)
owns time, the network, insertion and the outputs; each step this loop reads the AV's
and the HV's states through subscriptions, lets the human agent and the traffic light
decide, asks the planner for the AV's acceleration every planning period (held in
between), applies both accelerations and records everything.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from .agents import HumanAgent, WorldResponse
from .kinds import PairGeometry
from .metrics import crossed_on_red, first_time_reaching, percentiles_ms
from .models.cost import stage_cost
from .models.vehicle import no_reverse
from .plan_record import plans_header, write_plans
from .planners.base import HumanObservation, Observation, Plan, Planner, VehicleState, prepare
from .planners.registry import make_planner
from .scenario import HumanVehicle, Scenario, index_ahead
from .sumo.geometry import route_path
from .sumo.routes import EGO_ID, ControlledVehicle, write_route_file
from .sumo.session import SumoRun, SumoSession
from .traffic_places import TrafficPlaces


@dataclass
class EpisodeResult:
    """What an episode produced.

    Attributes:
        summary: the ``run --json`` summary.
        records: one row per SUMO step.
        plans: ``(time [s], Plan)`` of every planning cycle.
    """

    summary: dict[str, Any]
    records: pd.DataFrame
    plans: list[tuple[float, Plan]] = field(default_factory=list)


def output_prefix(scenario: Scenario, planner_name: str, seed: int) -> str:
    """Per-run prefix of every output file, so parallel runs never collide."""
    return f"{scenario.name}_{planner_name}_seed{seed}_"


def _controlled_vehicles(scenario: Scenario) -> list[ControlledVehicle]:
    def lane(route: Sequence[str]) -> int:
        return route_path(scenario.network_file, route).depart_lane

    ego = scenario.settings.ego
    vehicles = [
        ControlledVehicle(
            EGO_ID,
            tuple(ego.route),
            ego.depart_pos_m,
            ego.depart_speed_mps,
            ego.length_m,
            "255,215,0",
            lane(ego.route),
        )
    ]
    for human in scenario.simulated.humans:
        if human.settings.from_sumo_traffic:
            continue  # SUMO's traffic fills this place (traffic_places)
        vehicles.append(
            ControlledVehicle(
                human.vehicle_id,
                tuple(human.settings.route),
                human.settings.depart_pos_m,
                human.settings.depart_speed_mps,
                human.settings.length_m,
                _HUMAN_COLORS[human.index % len(_HUMAN_COLORS)],
                lane(human.settings.route),
                _sumo_model(human),
            )
        )
    return vehicles


def _sumo_model(human: HumanVehicle) -> tuple[tuple[str, str], ...] | None:
    """The vType attributes of an HV SUMO's driver model drives (``None``: ours drives)."""
    model = human.settings.sumo
    if model is None:
        return None
    driver = human.settings.driver
    accel = driver.accel_max_mps2 if model.accel_mps2 is None else model.accel_mps2
    decel = driver.brake_limit_mps2 if model.decel_mps2 is None else model.decel_mps2
    return (
        ("carFollowModel", model.car_follow_model),
        ("accel", f"{accel:g}"),
        ("decel", f"{decel:g}"),
        ("emergencyDecel", f"{max(decel, 9.0):g}"),
        ("sigma", f"{model.sigma:g}"),
        ("tau", f"{model.tau_s:g}"),
        ("minGap", f"{model.min_gap_m:g}"),
        ("speedFactor", f"{model.speed_factor:g}"),
    )


#: SUMO colours of the HVs, in order (the first one's red as ever).
_HUMAN_COLORS = ("220,30,30", "230,120,20", "200,40,160", "150,30,30", "240,80,80")
#: Second word of the seed of HV ``i >= 1``'s decision draw, ``[seed, stream, i]``.
DECISION_STREAM = 2
#: Second word of the seed of HV ``i``'s acceleration noise (``[world]``), ``[seed, 3, i]``.
WORLD_NOISE_STREAM = 3
#: The policy column of an HV SUMO's driver model drives.
SUMO_DRIVEN = "sumo"


def decision_draw(seed: int) -> float:
    """The episode's one decision draw: a uniform number in ``[0, 1)`` from the seed.

    The first ``numpy.random.default_rng(seed).random()``; the merge's driver type, the
    light's colour and the intersection's cross/stop (``u < P_cross``) are functions of
    it, so every planner faces the same draw for the same seed.

    Args:
        seed: the episode's seed (the one SUMO gets as ``--seed`` too).

    Returns:
        The draw ``u`` [-], ``0 <= u < 1``.
    """
    return float(np.random.default_rng(seed).random())


def decision_draws(seed: int, n_humans: int) -> list[float]:
    """One decision draw per HV: the first is :func:`decision_draw` (so a one-HV episode
    is what it always was), HV ``i >= 1`` draws from ``default_rng([seed, 2, i])``.

    Args:
        seed: the episode's seed.
        n_humans: how many deciding HVs.

    Returns:
        ``n_humans`` uniform numbers in ``[0, 1)`` (at least one: the light draws too).
    """
    draws = [decision_draw(seed)]
    for i in range(1, n_humans):
        draws.append(float(np.random.default_rng([seed, DECISION_STREAM, i]).random()))
    return draws


def run_episode(
    scenario: Scenario,
    planner: Planner | None = None,
    *,
    seed: int | None = None,
    u_decision: float | None = None,
    out_dir: Path | None = None,
    gui: bool = False,
    sumo_args: Sequence[str] = (),
    stop_at_s: float | None = None,
    on_plan: Callable[[Observation, Plan], None] | None = None,
    viewer: Viewer | None = None,
    record_plans: bool = True,
) -> EpisodeResult:
    """Run one closed-loop episode.

    Args:
        scenario: the validated scenario.
        planner: the AV's planner (default: the scenario's ``planner.name``).
        seed: overrides the scenario's seed (SUMO ``--seed`` and the decision draw).
        u_decision: the decision draw in ``[0, 1)`` in place of ``decision_draw(seed)``
            (a study that enumerates the decision's outcomes gives each one's draw).
        out_dir: write trajectories (CSV, Parquet), the summary and SUMO's tripinfo and
            statistics here; ``None`` writes nothing.
        gui: run ``sumo-gui`` instead of libsumo.
        sumo_args: extra SUMO options, passed through.
        stop_at_s: end the episode early at this time [s] (e.g. to plan once at ``T``).
        on_plan: called with every observation and its plan.
        viewer: shows the episode (e.g. :class:`sumo_branch.sumo.viewer.GuiViewer` with
            ``gui=True``): its SUMO options go on the command line, it is attached to the
            session once it runs, shown every cycle's plan (before ``on_plan``) and told
            when the episode ends.
        record_plans: with ``out_dir``, also write every cycle's plan
            (``<prefix>plans.jsonl``, what ``sumo-branch animate`` reads; 0.7-1.7 MB).

    Returns:
        The summary, the step records and the plans.
    """
    settings = scenario.settings
    seed = settings.seed if seed is None else seed
    if planner is None:
        planner = make_planner(settings.planner.name, scenario)
    u_decisions = decision_draws(seed, scenario.n_humans)
    if u_decision is not None:  # the first HV's (or the light's) draw, given
        if not 0.0 <= u_decision < 1.0:
            raise ValueError(f"u_decision must lie in [0, 1), got {u_decision!r}")
        u_decisions[0] = u_decision
    prefix = output_prefix(scenario, planner.name, seed)
    # complete trips: SUMO runs on after the window (not when stopped early on purpose)
    trip_cap_s = (
        settings.sumo.trip_cap_s if settings.sumo.complete_trips and stop_at_s is None else 0.0
    )
    with tempfile.TemporaryDirectory(prefix="sumo_branch_") as scratch:
        work_dir = Path(scratch)
        route_file = write_route_file(
            work_dir / f"{prefix}vehicles.rou.xml", _controlled_vehicles(scenario)
        )
        run = SumoRun(
            net_file=scenario.network_file,
            route_files=(route_file, *scenario.additional_routes),
            step_s=settings.step_s,
            seed=seed,
            end_s=settings.duration_s + trip_cap_s + 10.0 * settings.step_s,
            output_dir=out_dir,
            output_prefix=prefix,
            gui=gui,
            extra_args=(
                *settings.sumo.options,
                *(viewer.sumo_args(sumo_args) if viewer is not None else ()),
                *sumo_args,
            ),
            traffic_scale=settings.sumo.traffic_scale,
        )
        loop = _Loop(scenario, planner, u_decisions, _shown(viewer, on_plan), seed)
        with SumoSession(run) as sim:
            if viewer is not None:
                viewer.attach(sim)
            try:
                loop.run(sim, settings.duration_s if stop_at_s is None else stop_at_s)
                if stop_at_s is None and settings.sumo.complete_trips:
                    loop.finish_trips(sim, settings.duration_s, trip_cap_s)
            finally:
                if viewer is not None:
                    viewer.finish()
    summary = loop.summary(seed)
    records = pd.DataFrame.from_records(loop.records)
    outputs: dict[str, str] = {}
    if out_dir is not None:
        outputs = _write_outputs(out_dir, prefix, records, run)
        if record_plans:
            plans_file = out_dir / f"{prefix}plans.jsonl"
            write_plans(plans_file, plans_header(scenario, planner.name, seed), loop.plans)
            outputs["plans"] = str(plans_file)
    summary["outputs"] = outputs
    if out_dir is not None:
        (out_dir / f"{prefix}summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return EpisodeResult(summary=summary, records=records, plans=loop.plans)


class Viewer(Protocol):
    """What shows an episode while it runs (see ``run_episode(viewer=...)``)."""

    def sumo_args(self, passthrough: Sequence[str]) -> tuple[str, ...]:
        """The viewer's SUMO options, given the passed-through ones."""
        ...

    def attach(self, sim: SumoSession) -> None:
        """SUMO runs."""
        ...

    def show(self, observation: Observation, plan: Plan) -> None:
        """A planning cycle's plan."""
        ...

    def finish(self) -> None:
        """The episode is over (SUMO still runs)."""
        ...


def _shown(
    viewer: Viewer | None, on_plan: Callable[[Observation, Plan], None] | None
) -> Callable[[Observation, Plan], None] | None:
    """``on_plan`` that shows the plan to the viewer first."""
    if viewer is None:
        return on_plan

    def show_then_call(observation: Observation, plan: Plan) -> None:
        viewer.show(observation, plan)
        if on_plan is not None:
            on_plan(observation, plan)

    return show_then_call


def _write_outputs(
    out_dir: Path, prefix: str, records: pd.DataFrame, run: SumoRun
) -> dict[str, str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / f"{prefix}trajectory.csv"
    parquet_path = out_dir / f"{prefix}trajectory.parquet"
    records.to_csv(csv_path, index=False)
    records.to_parquet(parquet_path, index=False)
    outputs = {"trajectory_csv": str(csv_path), "trajectory_parquet": str(parquet_path)}
    for kind, path in run.output_files().items():
        if path.exists():
            outputs[kind] = str(path)
    outputs["summary"] = str(out_dir / f"{prefix}summary.json")
    return outputs


def _held_beside(sim: SumoSession, vehicle_ids: list[str]) -> dict[str, str]:
    """Of our vehicles standing inside one junction on different internal lanes into the
    same lane, all but the one nearest its lane's end, each with that one: SUMO sees no
    leader across two internal lanes, so released together they start side by side into
    the one lane (merge_stream: the AV and the tail HV, both waiting at the merge point
    when the window ends). These stay stopped until that one has left the junction."""
    standing: dict[str, list[tuple[float, str]]] = {}  # next lane -> (distance left, id)
    for vehicle_id in vehicle_ids:
        edge, _, position = sim.vehicle_place(vehicle_id)
        if not edge.startswith(":") or sim.api.vehicle.getSpeed(vehicle_id) > 0.5:
            continue
        lane = sim.api.vehicle.getLaneID(vehicle_id)
        links = sim.api.lane.getLinks(lane)
        if not links:
            continue
        left = sim.api.lane.getLength(lane) - position
        standing.setdefault(str(links[0][0]), []).append((left, vehicle_id))
    held: dict[str, str] = {}
    for group in standing.values():
        if len(group) > 1:
            group.sort()
            first = group[0][1]
            for _, vehicle_id in group[1:]:
                sim.set_speed(vehicle_id, 0.0)
                held[vehicle_id] = first
    return held


def release_when_clear(sim: SumoSession, held: dict[str, str]) -> None:
    """Release each vehicle of :func:`_held_beside` whose one beside it has left the
    junction (or the network); ``held`` loses them."""
    for vehicle_id, ahead in list(held.items()):
        on_network = ahead in sim.vehicle_ids()
        if not on_network or not sim.vehicle_place(ahead)[0].startswith(":"):
            sim.release(vehicle_id)
            del held[vehicle_id]


class _Loop:
    """The state of one closed loop (kept out of ``run_episode`` for readability)."""

    def __init__(
        self,
        scenario: Scenario,
        planner: Planner,
        u_decisions: Sequence[float],
        on_plan: Callable[[Observation, Plan], None] | None,
        seed: int = 0,
    ) -> None:
        self.scenario = scenario
        self.planner = planner
        self.on_plan = on_plan
        settings = scenario.settings
        self.dt = settings.step_s
        self.ego = settings.ego
        self.humans = scenario.humans
        # The world drives the simulated vehicles ([world]; the belief without it): its
        # HVs are the belief's (ids, routes, conflicts), their drivers may differ.
        world = scenario.simulated
        self.world_humans = world.humans
        self.agents = [
            HumanAgent(world, u, human) for human, u in zip(world.humans, u_decisions, strict=False)
        ]
        self.responses = [
            WorldResponse(
                h.settings.reaction_delay_s,
                h.settings.accel_noise_mps2,
                self.dt,
                np.random.default_rng([seed, WORLD_NOISE_STREAM, h.index]),
            )
            for h in world.humans
        ]
        self.sumo_driven = [h.settings.sumo_driven for h in world.humans]
        # places SUMO's traffic fills (from_traffic): agents and responses per vehicle
        self.places = TrafficPlaces(world, seed, self.dt)
        self._served_inference: dict[str, Any] = {}  # per traffic vehicle, for its summary
        # when a SUMO-driven HV passed the belief's s_br [s] (no agent decides for it)
        self._passed_s_br: list[float | None] = [None] * len(world.humans)
        self.human_agent = self.agents[0] if self.agents else None
        self.kind = scenario.conflict_kind
        self.light = self.kind.light_agent(world, u_decisions[0])
        self.geometries = [_pair_geometry(scenario, human) for human in scenario.humans]
        self.reveal_after_s = self.kind.reveal_after_s(world.settings.decision)  # the world tells
        self.records: list[dict[str, Any]] = []
        self.plans: list[tuple[float, Plan]] = []
        self.solve_ms: list[float] = []
        self.solver_failures = 0
        self.fallbacks = 0
        self.deadline_cuts = 0
        self.inferred: dict[str, tuple[float, str]] = {}  # first (t, policy) known per HV
        self.wrong_cycles = 0
        self.safety_overrides = 0
        self.sumo_collisions: set[str] = set()
        self.trip_collisions: set[str] = set()  # after the window (complete trips)
        self.trips_unfinished: int | None = None  # None: no complete trips run
        self.trips_end_s: float | None = None
        self.red_light_violation = False
        self._light_shown: str | None = None  # the signal state set in SUMO ("r" / "G")
        self.cost = 0.0
        self.weights = settings.planner.weights.weights()

    # -- the loop ---------------------------------------------------------------------
    def run(self, sim: SumoSession, duration_s: float) -> None:
        sim.step()  # inserts the vehicles (departing at 0 s)
        controlled = [EGO_ID] + [
            human.vehicle_id for human in self.humans if human.index not in self.places
        ]
        present = set(sim.vehicle_ids())
        sumo_driven = {
            h.vehicle_id for h, by in zip(self.humans, self.sumo_driven, strict=True) if by
        }
        for vehicle_id in controlled:
            if vehicle_id not in present:
                raise RuntimeError(
                    f"SUMO did not insert '{vehicle_id}' at 0 s (blocked departure position?)"
                )
            if vehicle_id in sumo_driven:
                sim.observe(vehicle_id)  # SUMO's driver model keeps driving it
            else:
                sim.take_control(vehicle_id)
        n_steps = round(duration_s / self.dt)
        steps_per_plan = self.scenario.steps_per_plan
        u_ego = 0.0
        u_prev = 0.0
        ego_depart = self.ego.depart_pos_m
        for k in range(n_steps):
            t = k * self.dt
            ego_state = sim.odometer(EGO_ID)
            if ego_state is None:
                break  # the AV reached the end of its route
            s_a = ego_depart + ego_state[0]
            xi_a = s_a - self.scenario.ego_conflict.s_conflict_m
            v_a = ego_state[1]
            if self.places.places:
                self._fill_places(sim, t, s_a)
            states = [self._human_state(sim, human) for human in self.humans]
            red = None
            if self.light is not None:
                red = self.light.update(t, xi_a)
                self._show_light(sim, red)
            inputs: list[float | None] = []
            for i, (human, agent) in enumerate(zip(self.humans, self.agents, strict=True)):
                state = states[i]
                if state is None or self.sumo_driven[i]:
                    if state is not None and self._passed_s_br[i] is None:
                        if state[0] >= human.xi_branch_m:
                            self._passed_s_br[i] = t
                    inputs.append(None)
                    continue
                xi_a_own = s_a - human.ego_conflict.s_conflict_m
                ahead = self._hv_ahead(i, states)
                u_policy = agent.acceleration(t, state[0], state[1], xi_a_own, v_a, self.dt, ahead)
                inputs.append(self.responses[i](u_policy, state[1], self.dt))
            plan: Plan | None = None
            if k % steps_per_plan == 0:
                observation = self._observe(t, s_a, xi_a, v_a, states, u_prev)
                if k == 0:  # before the AV is under control
                    prepare(self.planner, observation)
                plan = self.planner.plan(observation)
                self._account(t, observation, plan)
                u_ego = float(plan.u0_mps2)
            u_applied = float(
                no_reverse(
                    v_a, max(-self.ego.brake_max_mps2, min(self.ego.accel_max_mps2, u_ego)), self.dt
                )
            )
            self.cost += float(
                stage_cost(
                    v_a,
                    u_applied,
                    u_prev,
                    self.ego.v_ref_mps,
                    self.weights,
                    self.dt,
                )
            )
            self._record(t, s_a, xi_a, v_a, u_applied, states, inputs, red, plan)
            sim.set_speed(EGO_ID, v_a + u_applied * self.dt)
            for human, state, u_h in zip(self.humans, states, inputs, strict=True):
                if state is not None and u_h is not None:
                    sim.set_speed(self._vehicle_id(human), state[1] + u_h * self.dt)
            u_prev = u_applied
            sim.step()
            self.sumo_collisions.update(sim.colliding_vehicles())
            if red is not None:
                after = sim.odometer(EGO_ID)
                if after is not None:
                    xi_after = ego_depart + after[0] - self.scenario.ego_conflict.s_conflict_m
                    self.red_light_violation |= crossed_on_red(xi_a, xi_after, red)

    def _show_light(self, sim: SumoSession, red: bool) -> None:
        """Set SUMO's signal to the light agent's colour when it changes."""
        assert self.light is not None
        wanted = "r" if red else "G"
        if wanted != self._light_shown:
            tls_id = self.light.decision.tls_id
            sim.set_light(tls_id, wanted * sim.light_links(tls_id))
            self._light_shown = wanted

    def finish_trips(self, sim: SumoSession, window_s: float, cap_s: float) -> None:
        """After the window: every vehicle to SUMO's driver models until all have
        arrived, at most ``cap_s`` [s]; the light keeps the world's schedule."""
        self.places.release_all(sim, sim.time_s)
        ours = [EGO_ID, *(h.vehicle_id for h in self.humans if h.index not in self.places)]
        held = _held_beside(sim, [v for v in ours if v in sim.vehicle_ids()])
        for vehicle_id in ours:
            if vehicle_id not in held:
                sim.release(vehicle_id)
        t = sim.time_s
        end_s = window_s + cap_s
        while sim.expected_vehicles() > 0 and t < end_s - 1e-9:
            release_when_clear(sim, held)
            if self.light is not None:
                ego = sim.odometer(EGO_ID)
                xi_a = (
                    None
                    if ego is None
                    else self.ego.depart_pos_m + ego[0] - self.scenario.ego_conflict.s_conflict_m
                )
                self._show_light(sim, self.light.update(t, xi_a))
            sim.step()
            self.trip_collisions.update(sim.colliding_vehicles())
            t = sim.time_s
        self.trips_unfinished = sim.expected_vehicles()
        self.trips_end_s = t

    def _fill_places(self, sim: SumoSession, t: float, ego_s_m: float) -> None:
        """Hand the free places to traffic vehicles (:mod:`.traffic_places`); a place's
        agent and response are its current vehicle's."""
        self.places.update(sim, t, ego_s_m)
        for index in self.places.places:
            occupant = self.places.occupant(index)
            if occupant is not None:
                self.agents[index] = occupant.agent
                self.responses[index] = occupant.response

    def _vehicle_id(self, human: HumanVehicle) -> str:
        """The SUMO id of the vehicle in HV ``human``'s place (its own, or the traffic's)."""
        if human.index in self.places:
            return self.places.vehicle_id(human.index)
        return human.vehicle_id

    def _human_state(self, sim: SumoSession, human: HumanVehicle) -> tuple[float, float] | None:
        """The HV's ``(xi [m], v [m/s])`` relative to its conflict point (``None``: gone,
        or a free place)."""
        if human.index in self.places:
            return self.places.state(sim, human.index)
        odometer = sim.odometer(human.vehicle_id)
        if odometer is None:
            return None
        xi = human.settings.depart_pos_m + odometer[0] - human.conflict.s_conflict_m
        return xi, odometer[1]

    def _hv_ahead(
        self, i: int, states: Sequence[tuple[float, float] | None]
    ) -> tuple[float, float] | None:
        """The state of the HV directly ahead of HV ``i`` on its lane (``None``: none)."""
        j = self._index_ahead(i, states)
        return None if j is None else states[j]

    def _index_ahead(self, i: int, states: Sequence[tuple[float, float] | None]) -> int | None:
        """The HV directly ahead of HV ``i`` on its lane (:func:`~.scenario.index_ahead`)."""
        return index_ahead(self.humans, i, [None if st is None else st[0] for st in states])

    def _observe(
        self,
        t: float,
        s_a: float,
        xi_a: float,
        v_a: float,
        states: Sequence[tuple[float, float] | None],
        u_prev: float,
    ) -> Observation:
        humans = tuple(
            self._observe_human(t, s_a, human, agent, state)
            for human, agent, state in zip(self.humans, self.agents, states, strict=True)
        )
        branched = False
        t_branch = None
        branch = None
        oracle = None
        light_red = None
        human_state = None
        if humans:
            first = humans[0]
            human_state = first.state
            branched, t_branch, branch = first.branched, first.t_branch_s, first.branch
            oracle = first.oracle_branch
        green_at = None
        if self.light is not None:
            oracle = self.light.truth
            if self.light.event is not None:
                branched, t_branch, branch = True, self.light.event.t_s, self.light.event.policy
                light_red = self.light.red_at(t)
                if self.light.is_red:
                    green_at = self.light.event.t_s + self.light.decision.red_duration_s
        return Observation(
            t_s=t,
            ego=VehicleState(xi_a, v_a),
            ego_u_prev_mps2=u_prev,
            human=human_state,
            human_branched=branched,
            t_branch_s=t_branch,
            branch=branch,
            light_red=light_red,
            oracle_branch=oracle,
            humans=humans,
            oracle_green_at_s=green_at,
        )

    def _observe_human(
        self,
        t: float,
        s_a: float,
        human: HumanVehicle,
        agent: HumanAgent,
        state: tuple[float, float] | None,
    ) -> HumanObservation:
        event = agent.event
        branched = event is not None
        t_branch = None if event is None else event.t_s
        branch = None
        if event is not None and t >= event.t_s + self.reveal_after_s - 1e-9:
            branch = event.policy
        oracle = agent.predetermined_policy
        if self.sumo_driven[human.index]:  # seen passing s_br; no label, no draw
            t_branch = self._passed_s_br[human.index]
            branched, branch, oracle = t_branch is not None, None, None
        return HumanObservation(
            vehicle_id=self._vehicle_id(human),
            state=None if state is None else VehicleState(state[0], state[1]),
            ego_xi_m=s_a - human.ego_conflict.s_conflict_m,
            branched=branched,
            t_branch_s=t_branch,
            branch=branch,
            oracle_branch=oracle,
        )

    def _account(self, t: float, observation: Observation, plan: Plan) -> None:
        self.plans.append((t, plan))
        self.solve_ms.append(plan.solve_ms)
        if plan.fallback:
            self.fallbacks += 1
        if plan.info.get("deadline_cut"):
            self.deadline_cuts += 1
        if plan.status != "ok":
            self.solver_failures += 1
        if plan.info.get("safety"):
            self.safety_overrides += 1
        inference = plan.info.get("inference")
        if inference:
            self._account_inference(t, inference, observation)
        if self.on_plan is not None:
            self.on_plan(observation, plan)

    def _account_inference(
        self, t: float, inference: Mapping[str, Any], observation: Observation
    ) -> None:
        """When mode inference first knew each HV's policy, and every cycle it was wrong."""
        for i, seen in enumerate(observation.humans):
            if seen.state is None:
                continue
            known = inference.get(seen.vehicle_id, {}).get("known")
            if known is None:
                continue
            truth = self._truth(i)
            if seen.vehicle_id not in self.inferred:
                self.inferred[seen.vehicle_id] = (t, known)
            if truth is not None and known != truth:
                self.wrong_cycles += 1

    def _truth(self, i: int) -> str | None:
        """HV ``i``'s policy as decided by the world (``None``: not yet, or SUMO drives it)."""
        event = self.agents[i].event
        return None if event is None or self.sumo_driven[i] else event.policy

    def _inference_summary(self) -> dict[str, Any]:
        """Per HV: when the inference knew its policy after branching [s], what it took it
        for, the world's policy; and the counts over HVs (see the README, "Mode inference")."""
        inferred = self.scenario.settings.planner.observation == "inferred"
        if not self.humans or not (inferred or any(self.sumo_driven)):
            return {}
        per_hv: dict[str, Any] = {}
        delays: list[float] = []
        wrong = 0
        deciders = [  # (id, agent, when SUMO's driver passed s_br, SUMO drives it)
            (h.vehicle_id, self.agents[i], self._passed_s_br[i], self.sumo_driven[i])
            for i, h in enumerate(self.humans)
            if i not in self.places
        ] + [(s.vehicle_id, s.agent, None, False) for s in self.places.served()]
        for vehicle_id, agent, passed_s_br, by_sumo in deciders:
            first = self.inferred.get(vehicle_id)
            event = agent.event
            t_branch = event.t_s if event is not None else passed_s_br
            delay = None
            if first is not None and t_branch is not None:
                delay = round(first[0] - t_branch, 6)
                delays.append(delay)
            truth = None if event is None or by_sumo else event.policy
            first_wrong = first is not None and truth is not None and first[1] != truth
            wrong += int(first_wrong)
            per_hv[vehicle_id] = {
                "t_decide_s": delay,
                "decided": None if first is None else first[1],
                "truth": truth,
                "wrong": first_wrong,
            }
        # the traffic's vehicles are listed under traffic.served (one column per vehicle
        # id would grow a study's table with every vehicle of every episode)
        self._served_inference = {
            s.vehicle_id: per_hv.pop(s.vehicle_id) for s in self.places.served()
        }
        return {
            "inference": per_hv,
            # mean time from branching to the first confident policy [s] (dt_obs: oracle)
            "inference_delay_s": float(np.mean(delays)) if delays else None,
            "inference_wrong": wrong,
            "inference_wrong_cycles": self.wrong_cycles,
        }

    def _record(
        self,
        t: float,
        s_a: float,
        xi_a: float,
        v_a: float,
        u_a: float,
        states: Sequence[tuple[float, float] | None],
        inputs: Sequence[float | None],
        red: bool | None,
        plan: Plan | None,
    ) -> None:
        first = states[0] if states else None
        u_first = inputs[0] if inputs else None
        gaps = [
            self._gap(s_a - human.ego_conflict.s_conflict_m, state, geometry)
            for human, state, geometry in zip(self.humans, states, self.geometries, strict=True)
        ]
        known = [g for g in gaps if g is not None]
        row: dict[str, Any] = {
            "t_s": t,
            "ego_s_m": s_a,
            "ego_xi_m": xi_a,
            "ego_v_mps": v_a,
            "ego_u_mps2": u_a,
            "human_xi_m": math.nan if first is None else first[0],
            "human_v_mps": math.nan if first is None else first[1],
            "human_u_mps2": math.nan if u_first is None else u_first,
            "human_policy": self._policy_name(0) if self.human_agent else "",
            "light_red": red,
            "gap_m": min(known) if known else math.nan,
            "plan_status": "" if plan is None else plan.status,
            "solve_ms": math.nan if plan is None else plan.solve_ms,
        }
        if len(self.humans) > 1:  # the others' columns, and the gaps between HVs
            for i, human in enumerate(self.humans[1:], start=1):
                state, u_h = states[i], inputs[i]
                prefix = human.vehicle_id
                row[f"{prefix}_xi_m"] = math.nan if state is None else state[0]
                row[f"{prefix}_v_mps"] = math.nan if state is None else state[1]
                row[f"{prefix}_u_mps2"] = math.nan if u_h is None else u_h
                row[f"{prefix}_policy"] = self._policy_name(i)
                if i in self.places:
                    occupant = self.places.occupant(i)
                    row[f"{prefix}_vehicle"] = "" if occupant is None else occupant.vehicle_id
            for i, gap in enumerate(gaps):
                row[f"gap_{self.humans[i].vehicle_id}_m"] = math.nan if gap is None else gap
            row["hv_gap_m"] = self._hv_gap(states)
        self.records.append(row)

    def _policy_name(self, i: int) -> str:
        """HV ``i``'s current policy (``sumo``: SUMO's driver model drives it; empty: a
        free place)."""
        if i in self.places and self.places.occupant(i) is None:
            return ""
        return SUMO_DRIVEN if self.sumo_driven[i] else self.agents[i].policy.name

    def _gap(
        self, xi_a: float, state: tuple[float, float] | None, geometry: PairGeometry
    ) -> float | None:
        if state is None:
            return None
        return self.kind.gap_m(geometry, xi_a, state[0])

    def _hv_gap(self, states: Sequence[tuple[float, float] | None]) -> float:
        """The smallest bumper gap between consecutive HVs on one lane [m] (< 0: a collision)."""
        smallest = math.inf
        for i, own in enumerate(states):
            j = self._index_ahead(i, states)
            if j is None or own is None:
                continue
            ahead = states[j]
            assert ahead is not None
            smallest = min(smallest, ahead[0] - self.humans[j].settings.length_m - own[0])
        return smallest if math.isfinite(smallest) else math.nan

    # -- the summary ------------------------------------------------------------------
    def summary(self, seed: int) -> dict[str, Any]:
        inference = self._inference_summary()  # first: traffic.served carries its parts
        t = np.array([r["t_s"] for r in self.records])
        xi = np.array([r["ego_xi_m"] for r in self.records])
        u = np.array([r["ego_u_mps2"] for r in self.records])
        gaps = np.array([r["gap_m"] for r in self.records], dtype=float)
        finite_gaps = gaps[np.isfinite(gaps)]
        min_gap = float(finite_gaps.min()) if finite_gaps.size else None
        goal = (
            self.scenario.ego_conflict.zone_length_m + self.scenario.settings.goal_after_conflict_m
        )
        travel = first_time_reaching(t, xi, goal) if len(t) else math.nan
        decision = None
        p_cross = None
        if self.human_agent is not None and self.human_agent.event is not None:
            decision = self.human_agent.event.policy
            p_cross = self.human_agent.event.p_cross
        if self.sumo_driven and self.sumo_driven[0]:
            decision = SUMO_DRIVEN
        if self.light is not None:
            decision = self.light.truth
        own_collision = min_gap is not None and min_gap < 0.0
        several: dict[str, Any] = {}
        if len(self.humans) > 1:
            hv_gaps = np.array([r["hv_gap_m"] for r in self.records], dtype=float)
            finite_hv = hv_gaps[np.isfinite(hv_gaps)]
            min_hv_gap = float(finite_hv.min()) if finite_hv.size else None
            own_collision |= min_hv_gap is not None and min_hv_gap < 0.0
            several = {
                # per HV id: its decision (``None``: it did not reach its s_br)
                "hv_decisions": {  # the traffic's vehicles': under traffic.served
                    h.vehicle_id: None if a.event is None else a.event.policy
                    for h, a in zip(self.humans, self.agents, strict=True)
                    if h.index not in self.places
                },
                "min_hv_gap_m": min_hv_gap,
            }
        if self.places.places:
            several["traffic"] = {
                # every vehicle a from_traffic place held: its place, when, its decision
                "served": [
                    {
                        "vehicle_id": s.vehicle_id,
                        **s.to_dict(),
                        "inference": self._served_inference.get(s.vehicle_id),
                    }
                    for s in self.places.served()
                ],
                # most vehicles at once in a place's area that no place held
                "unplanned_max": self.places.unplanned_max,
                "unshielded_max": self.places.unshielded_max,
                # most vehicles at once in the areas of the places near the AV, held or not
                "in_area_max": self.places.in_area_max,
            }
        return {
            "scenario": self.scenario.name,
            "planner": self.planner.name,
            "seed": seed,
            "hv_decision": decision,
            "p_cross_at_branch": p_cross,
            "collision": bool(own_collision or self.sumo_collisions),
            "sumo_collisions": sorted(self.sumo_collisions),
            "red_light_violation": bool(self.red_light_violation),
            "min_gap_m": min_gap,
            "closed_loop_cost": float(self.cost),
            "travel_time_s": None if math.isnan(travel) else travel,
            "max_decel_mps2": float(max(0.0, -u.min())) if u.size else 0.0,
            "max_jerk_mps3": float(np.abs(np.diff(u)).max() / self.scenario.settings.step_s)
            if u.size > 1
            else 0.0,
            "solve_ms": percentiles_ms(self.solve_ms),
            "planning_cycles": len(self.solve_ms),
            "solver_failures": self.solver_failures,
            "fallbacks": self.fallbacks,
            # cycles the planner's deadline cut (``planner.deadline_ms``; 0 with inf)
            "deadline_cuts": self.deadline_cuts,
            # cycles the safety layer changed the planner's input (planners.safety_layer)
            "safety_overrides": self.safety_overrides,
            "duration_s": float(t[-1] + self.scenario.settings.step_s) if len(t) else 0.0,
            # complete trips (sumo.complete_trips): when SUMO's run ended [s], the
            # vehicles still in it or to depart then, collisions after the window
            # (SUMO's drivers; not the planner's, not in ``collision``)
            "trips_end_s": self.trips_end_s,
            # each controlled vehicle's role in the trips table (others: background)
            "roles": {
                EGO_ID: "av",
                **{
                    h.vehicle_id: "sumo_hv" if by else "deciding_hv"
                    for h, by in zip(self.humans, self.sumo_driven, strict=True)
                    if h.index not in self.places
                },
                **{s.vehicle_id: "deciding_hv" for s in self.places.served()},
            },
            "trips_unfinished": self.trips_unfinished,
            "trip_collisions": sorted(self.trip_collisions),
            **several,
            **inference,
        }


def _pair_geometry(scenario: Scenario, human: HumanVehicle) -> PairGeometry:
    """The safety rule's constants of the AV and one HV (what the gap metric uses)."""
    settings = scenario.settings
    return PairGeometry(
        ego_length_m=settings.ego.length_m,
        ego_zone_m=human.ego_conflict.zone_length_m,
        human_length_m=human.settings.length_m,
        human_zone_m=human.conflict.zone_length_m,
        d_safe_m=settings.planner.d_safe_m,
    )
