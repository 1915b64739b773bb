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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from .agents import HumanAgent
from .kinds import PairGeometry
from .metrics import crossed_on_red, first_time_reaching, percentiles_ms
from .models.cost import stage_cost
from .models.vehicle import no_reverse
from .plan_record import plans_header, write_plans
from .planners.base import Observation, Plan, Planner, VehicleState
from .planners.registry import make_planner
from .scenario import Scenario
from .sumo.geometry import route_path
from .sumo.routes import EGO_ID, HUMAN_ID, ControlledVehicle, write_route_file
from .sumo.session import SumoRun, SumoSession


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
    human = scenario.settings.human
    if human is not None and scenario.human_conflict is not None:
        vehicles.append(
            ControlledVehicle(
                HUMAN_ID,
                tuple(human.route),
                human.depart_pos_m,
                human.depart_speed_mps,
                human.length_m,
                "220,30,30",
                lane(human.route),
            )
        )
    return vehicles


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
    if u_decision is None:
        u_decision = decision_draw(seed)
    elif not 0.0 <= u_decision < 1.0:
        raise ValueError(f"u_decision must lie in [0, 1), got {u_decision!r}")
    prefix = output_prefix(scenario, planner.name, seed)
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
            end_s=settings.duration_s + 10.0 * settings.step_s,
            output_dir=out_dir,
            output_prefix=prefix,
            gui=gui,
            extra_args=(
                *settings.sumo.options,
                *(viewer.sumo_args(sumo_args) if viewer is not None else ()),
                *sumo_args,
            ),
        )
        loop = _Loop(scenario, planner, u_decision, _shown(viewer, on_plan))
        with SumoSession(run) as sim:
            if viewer is not None:
                viewer.attach(sim)
            try:
                loop.run(sim, settings.duration_s if stop_at_s is None else stop_at_s)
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


class _Loop:
    """The state of one closed loop (kept out of ``run_episode`` for readability)."""

    def __init__(
        self,
        scenario: Scenario,
        planner: Planner,
        u_decision: float,
        on_plan: Callable[[Observation, Plan], None] | None,
    ) -> None:
        self.scenario = scenario
        self.planner = planner
        self.on_plan = on_plan
        settings = scenario.settings
        self.dt = settings.step_s
        self.ego = settings.ego
        self.human_agent = HumanAgent(scenario, u_decision) if scenario.human_conflict else None
        self.kind = scenario.conflict_kind
        self.light = self.kind.light_agent(scenario, u_decision)
        self.geometry = PairGeometry.from_scenario(scenario)
        self.reveal_after_s = self.kind.reveal_after_s(settings.decision)
        self.records: list[dict[str, Any]] = []
        self.plans: list[tuple[float, Plan]] = []
        self.solve_ms: list[float] = []
        self.solver_failures = 0
        self.fallbacks = 0
        self.deadline_cuts = 0
        self.sumo_collisions: set[str] = set()
        self.red_light_violation = False
        self.cost = 0.0
        self.weights = settings.planner.weights.weights()

    # -- the loop ---------------------------------------------------------------------
    def run(self, sim: SumoSession, duration_s: float) -> None:
        sim.step()  # inserts the vehicles (departing at 0 s)
        controlled = [EGO_ID] + ([HUMAN_ID] if self.human_agent else [])
        present = set(sim.vehicle_ids())
        for vehicle_id in controlled:
            if vehicle_id not in present:
                raise RuntimeError(
                    f"SUMO did not insert '{vehicle_id}' at 0 s (blocked departure position?)"
                )
            sim.take_control(vehicle_id)
        tls_id = self.light.decision.tls_id if self.light else None
        light_state: str | None = None
        n_steps = round(duration_s / self.dt)
        steps_per_plan = self.scenario.steps_per_plan
        u_ego = 0.0
        u_prev = 0.0
        ego_depart = self.ego.depart_pos_m
        human = self.scenario.settings.human
        for k in range(n_steps):
            t = k * self.dt
            ego_state = sim.odometer(EGO_ID)
            if ego_state is None:
                break  # the AV reached the end of its route
            xi_a = ego_depart + ego_state[0] - self.scenario.ego_conflict.s_conflict_m
            v_a = ego_state[1]
            human_state = sim.odometer(HUMAN_ID) if self.human_agent else None
            xi_h = v_h = None
            if human_state is not None and human is not None:
                xi_h = (
                    human.depart_pos_m + human_state[0] - self.scenario.human_conflict.s_conflict_m
                )  # type: ignore[union-attr]
                v_h = human_state[1]
            red = None
            if self.light is not None:
                red = self.light.update(t, xi_a)
                wanted = "r" if red else "G"
                if wanted != light_state:
                    sim.set_light(tls_id, wanted * sim.light_links(tls_id))  # type: ignore[arg-type]
                    light_state = wanted
            u_h = None
            if self.human_agent is not None and xi_h is not None:
                u_h = self.human_agent.acceleration(t, xi_h, v_h, xi_a, v_a, self.dt)  # type: ignore[arg-type]
            plan: Plan | None = None
            if k % steps_per_plan == 0:
                observation = self._observe(t, xi_a, v_a, xi_h, v_h, u_prev)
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
            self._record(
                t, ego_depart + ego_state[0], xi_a, v_a, u_applied, xi_h, v_h, u_h, red, plan
            )
            sim.set_speed(EGO_ID, v_a + u_applied * self.dt)
            if u_h is not None:
                sim.set_speed(HUMAN_ID, v_h + u_h * self.dt)  # type: ignore[operator]
            u_prev = u_applied
            sim.step()
            self.sumo_collisions.update(sim.colliding_vehicles())
            if red is not None:
                after = sim.odometer(EGO_ID)
                if after is not None:
                    xi_after = ego_depart + after[0] - self.scenario.ego_conflict.s_conflict_m
                    self.red_light_violation |= crossed_on_red(xi_a, xi_after, red)

    def _observe(
        self,
        t: float,
        xi_a: float,
        v_a: float,
        xi_h: float | None,
        v_h: float | None,
        u_prev: float,
    ) -> Observation:
        human_state = None if xi_h is None else VehicleState(xi_h, v_h)  # type: ignore[arg-type]
        branched = False
        t_branch = None
        branch = None
        oracle = None
        light_red = None
        if self.human_agent is not None:
            event = self.human_agent.event
            if event is not None:
                branched, t_branch = True, event.t_s
                if t >= event.t_s + self.reveal_after_s - 1e-9:
                    branch = event.policy
            oracle = self.human_agent.predetermined_policy
        if self.light is not None:
            oracle = self.light.truth
            if self.light.event is not None:
                branched, t_branch, branch = True, self.light.event.t_s, self.light.event.policy
                light_red = self.light.red_at(t)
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
        if self.on_plan is not None:
            self.on_plan(observation, plan)

    def _record(
        self,
        t: float,
        s_a: float,
        xi_a: float,
        v_a: float,
        u_a: float,
        xi_h: float | None,
        v_h: float | None,
        u_h: float | None,
        red: bool | None,
        plan: Plan | None,
    ) -> None:
        gap = self._gap(xi_a, xi_h)
        row: dict[str, Any] = {
            "t_s": t,
            "ego_s_m": s_a,
            "ego_xi_m": xi_a,
            "ego_v_mps": v_a,
            "ego_u_mps2": u_a,
            "human_xi_m": math.nan if xi_h is None else xi_h,
            "human_v_mps": math.nan if v_h is None else v_h,
            "human_u_mps2": math.nan if u_h is None else u_h,
            "human_policy": self.human_agent.policy.name if self.human_agent else "",
            "light_red": red,
            "gap_m": math.nan if gap is None else gap,
            "plan_status": "" if plan is None else plan.status,
            "solve_ms": math.nan if plan is None else plan.solve_ms,
        }
        self.records.append(row)

    def _gap(self, xi_a: float, xi_h: float | None) -> float | None:
        if xi_h is None or self.human_agent is None:
            return None
        return self.kind.gap_m(self.geometry, xi_a, xi_h)

    # -- the summary ------------------------------------------------------------------
    def summary(self, seed: int) -> dict[str, Any]:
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
        if self.light is not None:
            decision = self.light.truth
        own_collision = min_gap is not None and min_gap < 0.0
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
            "duration_s": float(t[-1] + self.scenario.settings.step_s) if len(t) else 0.0,
        }
