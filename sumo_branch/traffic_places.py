"""Deciding humans taken from SUMO's own traffic (``from_traffic`` places).

A ``[[humans]]`` entry with ``from_traffic`` is a *place* in the planner's tree: a fixed
route, conflict and driver, which vehicles of the scenario's route files (flows, trips,
vehicles) fill one after the other. Each step :class:`TrafficPlaces` hands a free place
to the matching vehicle nearest its conflict point that is inside the place's area and
not yet in the conflict zone, takes control of it with a fresh
:class:`~sumo_branch.agents.HumanAgent` and its own decision draw, and gives it back to
SUMO's driver model ``release_after_m`` past the end of its conflict zone. A vehicle
taken before the place's ``s_br`` decides there; one taken past it (it queued behind the
place's previous vehicle) decides at once. A place is free when its vehicle was released
or left the network; several places on one route take its vehicles nearest first.

Positions: a vehicle's path length along the place's route is read once, when it is
taken (the start of its edge on the route plus its lane position), then followed with its
odometer, exactly like the HVs the scenario departs itself.

Vehicles that match an active place's source, are inside its area and are not held by
any place (every place of that route busy) are *unplanned*: the AV does not plan against
them. They are counted every step (``unplanned_max`` in the summary), so a scenario with
too few places shows it. Relevance is order along the lane: a place takes the vehicle
nearest its conflict, so an unplanned vehicle is normally behind a held one that has not
entered the zone yet, and cannot reach the conflict before it (one lane per approach).
Unplanned vehicles with no such vehicle ahead of them — they could reach the conflict
first, the AV does not see them — are counted apart (``unshielded_max``: most at once).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .agents import HumanAgent, WorldResponse
from .scenario import HumanVehicle, Scenario
from .sumo.geometry import route_path
from .sumo.routes import EGO_ID
from .sumo.session import SumoSession

#: Second word of the seed of a traffic vehicle's decision draw, ``[seed, 4, crc32(id)]``.
TRAFFIC_DECISION_STREAM = 4
#: Second word of the seed of its acceleration noise, ``[seed, 5, crc32(id)]``.
TRAFFIC_NOISE_STREAM = 5


def traffic_draw(seed: int, vehicle_id: str) -> float:
    """The decision draw of a vehicle taken from the traffic: uniform in ``[0, 1)``, a
    function of the episode's seed and the vehicle's id only (so every planner of a study
    faces the same draw for the same vehicle, whichever place it fills)."""
    key = zlib.crc32(vehicle_id.encode("utf-8"))
    return float(np.random.default_rng([seed, TRAFFIC_DECISION_STREAM, key]).random())


@dataclass
class Occupant:
    """The vehicle filling a place.

    Attributes:
        vehicle_id: its SUMO id.
        s0_m: its path length along the place's route when taken [m].
        odometer0_m: its odometer then [m].
        agent: its deciding driver (the place's world settings, its own draw).
        response: how it carries out its policy (the place's delay and noise).
        taken_s: when it was taken [s].
    """

    vehicle_id: str
    s0_m: float
    odometer0_m: float
    agent: HumanAgent
    response: WorldResponse
    taken_s: float


@dataclass
class Served:
    """A vehicle a place held, for the summary.

    Attributes:
        vehicle_id: its SUMO id.
        place: the place's vehicle id (``humans[i]``'s).
        taken_s: when it was taken [s].
        released_s: when it went back to SUMO (``None``: still held, or it left).
        agent: its driver (its decision).
    """

    vehicle_id: str
    place: str
    taken_s: float
    agent: HumanAgent
    released_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        event = self.agent.event
        return {
            "place": self.place,
            "taken_s": round(self.taken_s, 6),
            "released_s": None if self.released_s is None else round(self.released_s, 6),
            "decision": None if event is None else event.policy,
        }


@dataclass
class _Place:
    human: HumanVehicle  # the world's (its driver drives the occupant)
    edge_start_m: dict[str, float]  # normal edge of the route -> its start [m]
    lane_index: dict[str, int]  # normal edge -> the lane the route drives on it
    occupant: Occupant | None = None
    served: list[Served] = field(default_factory=list)


class TrafficPlaces:
    """Which SUMO vehicle fills which ``from_traffic`` place, step by step.

    Args:
        world: the scenario of what drives the simulated vehicles (its HVs' drivers).
        seed: the episode's seed (decision draws and noise per vehicle).
        dt_s: the SUMO step [s].
    """

    def __init__(self, world: Scenario, seed: int, dt_s: float) -> None:
        self.seed = seed
        self.dt_s = dt_s
        self.world = world
        self.places: dict[int, _Place] = {}
        for human in world.humans:
            if not human.settings.from_sumo_traffic:
                continue
            path = route_path(world.network_file, human.settings.route)
            starts: dict[str, float] = {}
            lanes: dict[str, int] = {}
            for span in path.lanes:
                if span.internal:
                    continue
                edge = span.lane_id.rsplit("_", 1)[0]
                starts.setdefault(edge, span.start_m)
                lanes.setdefault(edge, span.index)
            self.places[human.index] = _Place(human, starts, lanes)
        self._taken: set[str] = set()  # every vehicle a place ever held
        self.unplanned_max = 0
        self.unshielded_max = 0
        self.unplanned_now: set[str] = set()  # this step's unplanned vehicles
        self.unshielded_now: set[str] = set()  # ... with no held vehicle ahead of them
        self.in_area_max = 0

    def __contains__(self, index: int) -> bool:
        return index in self.places

    def occupant(self, index: int) -> Occupant | None:
        """The vehicle filling place ``index`` (``None``: free)."""
        return self.places[index].occupant

    def vehicle_id(self, index: int) -> str:
        """The id observations carry for place ``index``: its vehicle's, or the place's."""
        occupant = self.places[index].occupant
        return self.places[index].human.vehicle_id if occupant is None else occupant.vehicle_id

    def state(self, sim: SumoSession, index: int) -> tuple[float, float] | None:
        """Place ``index``'s ``(xi [m], v [m/s])`` relative to its conflict (``None``: free)."""
        place = self.places[index]
        occupant = place.occupant
        if occupant is None:
            return None
        odometer = sim.odometer(occupant.vehicle_id)
        if odometer is None:  # it left the network
            place.occupant = None
            return None
        s = occupant.s0_m + odometer[0] - occupant.odometer0_m
        return s - place.human.conflict.s_conflict_m, odometer[1]

    def occupants(self) -> list[str]:
        """The ids of the vehicles held now."""
        return [p.occupant.vehicle_id for p in self.places.values() if p.occupant is not None]

    def served(self) -> list[Served]:
        """Every vehicle a place held, in the order they were taken."""
        every = [s for p in self.places.values() for s in p.served]
        return sorted(every, key=lambda s: (s.taken_s, s.vehicle_id))

    # -- each step ----------------------------------------------------------------------
    def update(self, sim: SumoSession, t: float, ego_s_m: float) -> None:
        """Release the vehicles past their places, then fill the free places of the
        crossings the AV is near (``ego_s_m``: its path length along its route [m])."""
        for place in self.places.values():
            occupant = place.occupant
            if occupant is None:
                continue
            state = self.state(sim, place.human.index)
            if state is None:
                continue
            source = place.human.settings.from_traffic
            assert source is not None
            if state[0] > place.human.conflict.zone_length_m + source.release_after_m:
                sim.release(occupant.vehicle_id)
                place.served[-1].released_s = t
                place.occupant = None
        active = {i for i, p in self.places.items() if self._active(p, ego_s_m)}
        candidates = self._candidates(sim, active)
        free = [p for p in self.places.values() if p.occupant is None and p.human.index in active]
        held: set[str] = set()
        for place in free:
            mine = [c for c in candidates.get(place.human.index, []) if c[1] not in held]
            if not mine:
                continue
            _, vehicle_id, s, odometer = max(mine)  # nearest its conflict point
            held.add(vehicle_id)
            self._take(sim, place, vehicle_id, s, odometer, t)
        occupants = set(self.occupants())  # once per step, not once per candidate
        unplanned = {
            c[1]
            for options in candidates.values()
            for c in options
            if c[1] not in held and c[1] not in occupants
        }
        self.unplanned_max = max(self.unplanned_max, len(unplanned))
        self.in_area_max = max(self.in_area_max, len(unplanned) + len(occupants))
        self.unplanned_now = unplanned
        self.unshielded_now = self._unshielded(sim, candidates, unplanned) if unplanned else set()
        self.unshielded_max = max(self.unshielded_max, len(self.unshielded_now))

    def _unshielded(
        self,
        sim: SumoSession,
        candidates: dict[int, list[tuple[float, str, float, float]]],
        unplanned: set[str],
    ) -> set[str]:
        """The unplanned vehicles with no held vehicle ahead of them on their route that
        has not yet entered its zone: the ones that could reach the conflict before any
        vehicle the AV plans against (a single lane: a vehicle behind a held one cannot)."""
        fronts: dict[tuple[str, ...], list[float]] = {}  # route -> held ones before the zone
        for index, place in self.places.items():
            state = self.state(sim, index)
            if state is not None and state[0] <= 0.0:
                route = tuple(place.human.settings.route)
                fronts.setdefault(route, []).append(state[0] + place.human.conflict.s_conflict_m)
        exposed = set()
        for index, options in candidates.items():
            ahead = fronts.get(tuple(self.places[index].human.settings.route), [])
            for _, vehicle_id, s, _ in options:
                if vehicle_id in unplanned and not any(front > s for front in ahead):
                    exposed.add(vehicle_id)
        return exposed

    def release_all(self, sim: SumoSession, t: float) -> None:
        """Every held vehicle back to SUMO (the window ended)."""
        for place in self.places.values():
            if place.occupant is not None:
                sim.release(place.occupant.vehicle_id)
                place.served[-1].released_s = t
                place.occupant = None

    def _active(self, place: _Place, ego_s_m: float) -> bool:
        """The AV is at most ``ego_within_m`` before the place's zone, not past it."""
        source = place.human.settings.from_traffic
        assert source is not None
        conflict = place.human.ego_conflict
        xi_a = ego_s_m - conflict.s_conflict_m
        length = self.world.settings.ego.length_m
        return -source.ego_within_m <= xi_a <= conflict.zone_length_m + length

    def _candidates(
        self, sim: SumoSession, active: set[int]
    ) -> dict[int, list[tuple[float, str, float, float]]]:
        """Per active place: ``(xi, id, s, odometer)`` of the vehicles in its area that
        could fill it (not held, never held, on its lane, driving on along its route)."""
        held = set(self.occupants())
        found: dict[int, list[tuple[float, str, float, float]]] = {}
        if not active:
            return found
        for vehicle_id in sim.vehicle_ids():
            if vehicle_id == EGO_ID or vehicle_id in held or vehicle_id in self._taken:
                continue
            vtype: str | None = None
            location: tuple[str, int, float] | None = None
            for index, place in self.places.items():
                if index not in active:
                    continue
                source = place.human.settings.from_traffic
                assert source is not None
                if vtype is None:
                    vtype = sim.vehicle_type(vehicle_id)
                if not source.matches(vehicle_id, vtype):
                    continue
                if location is None:
                    location = sim.vehicle_place(vehicle_id)
                edge, lane, position = location
                start = place.edge_start_m.get(edge)
                if start is None or lane != place.lane_index[edge]:
                    continue
                s = start + position
                xi = s - place.human.conflict.s_conflict_m
                if xi < -source.area_m or xi > 0.0:
                    continue
                if not self._drives_on(sim, vehicle_id, place, edge):
                    continue
                odometer = sim.api.vehicle.getDistance(vehicle_id)
                found.setdefault(index, []).append((xi, vehicle_id, s, float(odometer)))
        return found

    @staticmethod
    def _drives_on(sim: SumoSession, vehicle_id: str, place: _Place, edge: str) -> bool:
        """The vehicle's route goes on along the place's route from ``edge`` to its end."""
        route, at = sim.vehicle_route(vehicle_id)
        wanted = tuple(place.human.settings.route)
        rest = wanted[wanted.index(edge) :]
        return tuple(route[at : at + len(rest)]) == rest

    def _take(
        self, sim: SumoSession, place: _Place, vehicle_id: str, s: float, odometer: float, t: float
    ) -> None:
        human = place.human
        key = zlib.crc32(vehicle_id.encode("utf-8"))
        agent = HumanAgent(self.world, traffic_draw(self.seed, vehicle_id), human)
        response = WorldResponse(
            human.settings.reaction_delay_s,
            human.settings.accel_noise_mps2,
            self.dt_s,
            np.random.default_rng([self.seed, TRAFFIC_NOISE_STREAM, key]),
        )
        sim.take_control(vehicle_id)
        self._taken.add(vehicle_id)
        place.occupant = Occupant(vehicle_id, s, odometer, agent, response, t)
        place.served.append(Served(vehicle_id, human.vehicle_id, t, agent))
