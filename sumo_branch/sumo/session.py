"""A SUMO run as a context manager: ``with SumoSession(run) as sim: ...``.

The command line is built in one place (:func:`sumo_command`). ``libsumo`` runs SUMO
in-process (fast, one simulation per process); ``gui=True`` starts ``sumo-gui`` through
TraCI with the same command line. Controlled vehicles get speed mode 32: every check
SUMO would apply to a commanded speed is off (safe speed, acceleration and deceleration
limits, right of way, red lights); bit 5 set means "disregard right of way within
intersections" — our planner and human policies own safety — and lane-change mode 0
(no lane changes at all: each stays on the lane chain the route file's ``departLane``
starts, see :func:`sumo_branch.sumo.geometry.route_path`). Their speed is then set
each step to ``v + u dt`` with ``setSpeed``, which SUMO's ballistic update turns into
exactly the model step of :mod:`sumo_branch.models.vehicle`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from .binaries import find_binary
from .routes import CONTROLLED_TYPE

SPEED_MODE_ALL_CHECKS_OFF = 32
"""Speed mode for the AV and the HV: bits 0-4 off (no safe-speed, accel, decel,
right-of-way or red-light checks), bit 5 on (inverted: disregard right of way inside
junctions)."""

SPEED_MODE_DEFAULT = 31
"""SUMO's default speed mode, every check on: a vehicle handed back to SUMO's driver."""

LANE_CHANGE_MODE_NONE = 0
"""Lane-change mode for the AV and the HV: no strategic, cooperative, speed-gain or
keep-right changes, so each drives the lanes its path lengths were computed on."""

_VAR_SPEED = 64  # traci.constants.VAR_SPEED
_VAR_DISTANCE = 132  # traci.constants.VAR_DISTANCE


class SumoError(RuntimeError):
    """SUMO could not start or failed during the run."""


@dataclass(frozen=True)
class SumoRun:
    """Everything that goes on the SUMO command line.

    Attributes:
        net_file: the ``.net.xml``.
        route_files: ``.rou.xml`` files (controlled vehicles first, then extra traffic).
        step_s: step length [s].
        seed: SUMO's ``--seed``.
        end_s: simulation end time [s].
        output_dir: directory for SUMO's tripinfo and statistics outputs (``None``: none).
        output_prefix: ``--output-prefix`` for these outputs (one per run in parallel).
        gui: run ``sumo-gui`` through TraCI instead of libsumo.
        extra_args: further SUMO options, passed through as given (scenario, then CLI).
        traffic_scale: demand factor of every vehicle type but ours (``controlled_*``),
            set as each type's ``scale`` when SUMO starts (SUMO's ``--scale`` for the
            route files' traffic only; 1: nothing set).
    """

    net_file: Path
    route_files: tuple[Path, ...]
    step_s: float
    seed: int
    end_s: float
    output_dir: Path | None = None
    output_prefix: str = ""
    gui: bool = False
    extra_args: tuple[str, ...] = field(default_factory=tuple)
    traffic_scale: float = 1.0

    def output_files(self) -> dict[str, Path]:
        """The SUMO output files this run writes, by kind."""
        if self.output_dir is None:
            return {}
        return {
            "tripinfo": self.output_dir / f"{self.output_prefix}tripinfo.xml",
            "statistics": self.output_dir / f"{self.output_prefix}statistics.xml",
        }


def sumo_command(run: SumoRun) -> list[str]:
    """The SUMO command line of a run (the only place it is built)."""
    binary = find_binary("sumo-gui" if run.gui else "sumo")
    command = [
        str(binary),
        "--net-file",
        str(run.net_file),
        "--route-files",
        ",".join(str(p) for p in run.route_files),
        "--step-length",
        f"{run.step_s:g}",
        "--step-method.ballistic",
        "true",
        "--seed",
        str(run.seed),
        "--end",
        f"{run.end_s:g}",
        "--no-step-log",
        "true",
        "--duration-log.disable",
        "true",
        "--collision.check-junctions",
        "true",
        "--collision.action",
        "warn",
        # a collision is an overlap, not a gap below a driver's minGap (SUMO-driven HVs
        # keep minGap 2.5 m; ours 0)
        "--collision.mingap-factor",
        "0",
        "--time-to-teleport",
        "-1",
    ]
    outputs = run.output_files()
    if outputs:
        command += [
            "--output-prefix",
            run.output_prefix,
            "--tripinfo-output",
            str(run.output_dir / "tripinfo.xml"),
            "--tripinfo-output.write-unfinished",
            "true",
            "--statistic-output",
            str(run.output_dir / "statistics.xml"),
        ]
    if run.gui:
        # Start at once and quit at the end, unless the passed-through options say
        # otherwise (SUMO refuses an option given twice).
        for option in ("--start", "--quit-on-end"):
            if option not in run.extra_args:
                command += [option, "true"]
    return command + list(run.extra_args)


class SumoSession:
    """A running SUMO simulation.

    Use as a context manager; SUMO is closed on exit, also after an error.
    """

    def __init__(self, run: SumoRun) -> None:
        self.run = run
        self._api: ModuleType | None = None
        self._subscribed: set[str] = set()
        self._step_delay_s = 0.0
        self._last_step_wall: float | None = None

    # -- life cycle -------------------------------------------------------------------
    def __enter__(self) -> SumoSession:
        command = sumo_command(self.run)
        if self.run.output_dir is not None:
            self.run.output_dir.mkdir(parents=True, exist_ok=True)
        if self.run.gui:
            import traci

            api: Any = traci
            try:
                traci.start(command)
            except Exception as err:  # traci raises plain exceptions on start-up
                raise SumoError(f"sumo-gui did not start: {err}") from err
        else:
            import libsumo

            api = libsumo
            try:
                libsumo.start(command)
            except Exception as err:  # libsumo.TraCIException and friends
                raise SumoError(f"SUMO did not start ({' '.join(command)}): {err}") from err
        self._api = api
        if self.run.traffic_scale != 1.0:
            # before the first step: SUMO takes a type's scale when it inserts a vehicle
            # (the same vehicles as --scale gives, without cloning ours)
            for type_id in api.vehicletype.getIDList():
                if not type_id.startswith(CONTROLLED_TYPE):
                    api.vehicletype.setScale(type_id, self.run.traffic_scale)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close SUMO (writes its outputs); safe to call twice."""
        if self._api is not None:
            api, self._api = self._api, None
            with contextlib.suppress(Exception):  # closing a dead connection is fine
                api.close()

    @property
    def api(self) -> Any:
        """The libsumo or traci module of this session."""
        if self._api is None:
            raise SumoError("the SUMO session is not running")
        return self._api

    # -- time -------------------------------------------------------------------------
    def set_step_delay(self, delay_ms: float) -> None:
        """Pace the simulation: each step takes at least ``delay_ms`` of wall time.

        sumo-gui's own ``--delay`` does not act on steps a TraCI client asks for, so the
        pace is kept here: :meth:`step` sleeps until ``delay_ms`` have passed since the
        previous step (the loop's own work counts towards it).

        Args:
            delay_ms: wall time per simulation step [ms]; 0 runs as fast as possible.
        """
        self._step_delay_s = max(0.0, delay_ms) / 1e3

    def step(self) -> None:
        """Advance one step (no sooner than the step delay allows)."""
        if self._step_delay_s > 0.0:
            now = time.perf_counter()
            if self._last_step_wall is not None:
                wait = self._last_step_wall + self._step_delay_s - now
                if wait > 0.0:
                    time.sleep(wait)
            self._last_step_wall = time.perf_counter()
        try:
            self.api.simulationStep()
        except Exception as err:
            raise SumoError(f"SUMO failed in simulationStep: {err}") from err

    @property
    def time_s(self) -> float:
        """Simulation time [s]."""
        return float(self.api.simulation.getTime())

    # -- vehicles ---------------------------------------------------------------------
    def vehicle_ids(self) -> tuple[str, ...]:
        """Vehicles currently in the network."""
        return tuple(self.api.vehicle.getIDList())

    def take_control(self, vehicle_id: str) -> None:
        """Switch off SUMO's checks and lane changes for a vehicle; subscribe to its state."""
        vehicle = self.api.vehicle
        vehicle.setSpeedMode(vehicle_id, SPEED_MODE_ALL_CHECKS_OFF)
        vehicle.setLaneChangeMode(vehicle_id, LANE_CHANGE_MODE_NONE)
        vehicle.subscribe(vehicle_id, [_VAR_SPEED, _VAR_DISTANCE])
        self._subscribed.add(vehicle_id)

    def release(self, vehicle_id: str) -> None:
        """Hand a controlled vehicle back to SUMO's driver model (speed checks on, no
        commanded speed); nothing if it has left the network."""
        vehicle = self.api.vehicle
        if vehicle_id in vehicle.getIDList():
            vehicle.setSpeed(vehicle_id, -1.0)
            vehicle.setSpeedMode(vehicle_id, SPEED_MODE_DEFAULT)

    def vehicle_type(self, vehicle_id: str) -> str:
        """A vehicle's vType id."""
        return str(self.api.vehicle.getTypeID(vehicle_id))

    def vehicle_place(self, vehicle_id: str) -> tuple[str, int, float]:
        """Where a vehicle is: ``(edge id, lane index, position on the lane [m])``; the
        edge id starts with ``:`` inside a junction."""
        vehicle = self.api.vehicle
        return (
            str(vehicle.getRoadID(vehicle_id)),
            int(vehicle.getLaneIndex(vehicle_id)),
            float(vehicle.getLanePosition(vehicle_id)),
        )

    def vehicle_route(self, vehicle_id: str) -> tuple[tuple[str, ...], int]:
        """A vehicle's route edges and the index of the edge it is on."""
        vehicle = self.api.vehicle
        return tuple(vehicle.getRoute(vehicle_id)), int(vehicle.getRouteIndex(vehicle_id))

    def expected_vehicles(self) -> int:
        """Vehicles in the network or still to depart (SUMO's minimum expected number)."""
        return int(self.api.simulation.getMinExpectedNumber())

    def observe(self, vehicle_id: str) -> None:
        """Subscribe to a vehicle's state and leave SUMO's driver model in charge (its
        lane changes off: the planner's coordinate is the route's one lane)."""
        self.api.vehicle.setLaneChangeMode(vehicle_id, LANE_CHANGE_MODE_NONE)
        self.api.vehicle.subscribe(vehicle_id, [_VAR_SPEED, _VAR_DISTANCE])
        self._subscribed.add(vehicle_id)

    def odometer(self, vehicle_id: str) -> tuple[float, float] | None:
        """``(distance driven since departure [m], speed [m/s])`` or ``None`` if gone."""
        results = self.api.vehicle.getSubscriptionResults(vehicle_id)
        if not results:
            return None
        return float(results[_VAR_DISTANCE]), float(results[_VAR_SPEED])

    def set_speed(self, vehicle_id: str, speed_mps: float) -> None:
        """Command the speed the vehicle has at the end of the next step [m/s]."""
        self.api.vehicle.setSpeed(vehicle_id, max(0.0, speed_mps))

    def colliding_vehicles(self) -> tuple[str, ...]:
        """Vehicles SUMO saw colliding in the last step."""
        return tuple(self.api.simulation.getCollidingVehiclesIDList())

    def arrived_vehicles(self) -> tuple[str, ...]:
        """Vehicles that reached the end of their route in the last step."""
        return tuple(self.api.simulation.getArrivedIDList())

    # -- traffic lights ---------------------------------------------------------------
    def set_light(self, tls_id: str, state: str) -> None:
        """Set a traffic light's signal state (e.g. ``"r"`` or ``"G"``) and hold it."""
        tls = self.api.trafficlight
        tls.setRedYellowGreenState(tls_id, state)
        tls.setPhaseDuration(tls_id, 1e6)

    def light_state(self, tls_id: str) -> str:
        """A traffic light's current signal state."""
        return str(self.api.trafficlight.getRedYellowGreenState(tls_id))

    def light_links(self, tls_id: str) -> int:
        """Number of signal indices of a traffic light."""
        return len(self.api.trafficlight.getRedYellowGreenState(tls_id))


def parse_extra_args(args: Sequence[str]) -> tuple[str, ...]:
    """SUMO options passed through from the command line (after ``--``)."""
    return tuple(a for a in args if a != "--")
