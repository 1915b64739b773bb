"""Write the per-episode SUMO route file (``.rou.xml``) for the controlled vehicles."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

EGO_ID = "ego"
HUMAN_ID = "human"

CONTROLLED_TYPE = "controlled"
"""vType of the AV and the HV: every random element of SUMO's driver model is off
(``sigma=0``, ``speedDev=0``) and the limits are wide, because our code sets their
speed each step with all of SUMO's checks off."""


@dataclass(frozen=True)
class ControlledVehicle:
    """A vehicle whose speed ``sumo_branch`` sets every step.

    Attributes:
        vehicle_id: SUMO vehicle id.
        edges: route edge ids.
        depart_pos_m: position on the first edge [m].
        depart_speed_mps: initial speed [m/s].
        length_m: length [m].
        color: SUMO color string (``r,g,b``).
        depart_lane: lane index on the first edge, the one the lane rule of
            :func:`sumo_branch.sumo.geometry.route_path` chooses (it never changes lanes).
        sumo_model: SUMO vType attributes of a vehicle SUMO's driver model drives
            (``carFollowModel``, ``sigma`` ...; ``None``: ours sets its speed).
    """

    vehicle_id: str
    edges: tuple[str, ...]
    depart_pos_m: float
    depart_speed_mps: float
    length_m: float
    color: str
    depart_lane: int = 0
    sumo_model: tuple[tuple[str, str], ...] | None = None


def write_route_file(path: Path, vehicles: list[ControlledVehicle]) -> Path:
    """Write a ``.rou.xml`` with one vType per vehicle and the vehicles departing at 0 s.

    Args:
        path: where to write.
        vehicles: the controlled vehicles.

    Returns:
        ``path``.
    """
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    for vehicle in vehicles:
        vtype = f"{CONTROLLED_TYPE}_{vehicle.vehicle_id}"
        if vehicle.sumo_model is not None:
            attributes = " ".join(f"{k}={quoteattr(v)}" for k, v in vehicle.sumo_model)
            lines.append(
                f'    <vType id="{vtype}" {attributes} speedDev="0" '
                f'length="{vehicle.length_m:g}" color="{vehicle.color}"/>'
            )
            continue
        lines.append(
            f'    <vType id="{vtype}" accel="20" decel="20" emergencyDecel="20" '
            f'sigma="0" speedFactor="1" speedDev="0" length="{vehicle.length_m:g}" '
            f'minGap="0" maxSpeed="60" color="{vehicle.color}"/>'
        )
    for vehicle in vehicles:
        edges = quoteattr(" ".join(vehicle.edges))
        lines.append(
            f'    <vehicle id="{vehicle.vehicle_id}" type="{CONTROLLED_TYPE}_{vehicle.vehicle_id}" '
            f'depart="0" departPos="{vehicle.depart_pos_m:.6f}" '
            f'departSpeed="{vehicle.depart_speed_mps:.6f}" departLane="{vehicle.depart_lane:d}" '
            # its speed is ours from the first step: SUMO's safe-gap check at insertion
            # (its own car following's) would refuse an HV closer behind another than
            # SUMO's drivers keep; overlaps are the scenario check's to reject
            'insertionChecks="none">'
        )
        lines.append(f"        <route edges={edges}/>")
        lines.append("    </vehicle>")
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
