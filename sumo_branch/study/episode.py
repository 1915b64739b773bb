"""Run: the episode function every backend runs, one episode per call.

:func:`run_spec` builds the scenario and the planner of a spec, runs the closed loop
in a scratch folder and returns a JSON-ready record: the flattened summary, the SUMO
tripinfo rows, and the text of SUMO's output files (the caller stores them, so a Ray
node needs no shared file system). Any exception becomes a record with the error.
libsumo runs one simulation per process: a worker runs one episode at a time.
"""

from __future__ import annotations

import datetime
import os
import socket
import tempfile
import time
import traceback
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .plan import EpisodeSpec

#: Version of the episode record format (``OUT/episodes/<id>.json``).
RECORD_FORMAT = 1

#: SUMO output files kept per episode, by kind.
SUMO_OUTPUTS = ("tripinfo", "statistics")

#: Summary fields that are not table columns (file paths of the scratch folder; the
#: vehicles' roles, which go to the trips table).
_DROPPED = ("outputs", "roles")

#: A trip's role when the episode's summary does not name its vehicle.
BACKGROUND = "background"

#: tripinfo attributes that stay text (everything else numeric is a float).
_TRIP_TEXT = frozenset({"id", "vType", "departLane", "arrivalLane", "devices", "vaporized"})
_TRIP_INT = frozenset({"waitingCount", "rerouteNo"})


def run_spec(spec: EpisodeSpec) -> dict[str, Any]:
    """Run one episode of a study.

    Args:
        spec: the episode.

    Returns:
        The record: ``spec``, ``status`` (``ok`` / ``failed``), ``error``, ``summary``
        (flattened), ``trips`` (tripinfo rows), ``sumo_files`` (output text by kind),
        ``wall_s``, ``worker``, ``finished_at``.
    """
    started = time.perf_counter()
    try:
        summary, files, roles = _run(spec)
    except (Exception, SystemExit) as err:  # every failure is data, never a lost row
        detail = "".join(traceback.format_exception(err)[-6:])
        record = failed_record(spec, f"{type(err).__name__}: {err}", detail, started)
        record["worker"] = _worker_name()
        return record
    trips = [
        # arrival -1: still driving when SUMO's run ended (the window, or the trip cap)
        {
            **trip,
            "role": roles.get(str(trip.get("id")), BACKGROUND),
            "unfinished": trip.get("arrival", -1) < 0,
        }
        for trip in parse_tripinfo(files.get("tripinfo", ""))
    ]
    record = _record(spec, "ok", None, None, started)
    record["worker"] = _worker_name()
    record.update(summary=summary, trips=trips, sumo_files=files)
    return record


def failed_record(
    spec: EpisodeSpec, error: str, detail: str | None = None, started: float | None = None
) -> dict[str, Any]:
    """The record of an episode that did not finish (exception, dead worker)."""
    record = _record(spec, "failed", error, detail, started)
    record.update(summary=None, trips=[], sumo_files={})
    return record


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _record(
    spec: EpisodeSpec, status: str, error: str | None, detail: str | None, started: float | None
) -> dict[str, Any]:
    return {
        "format": RECORD_FORMAT,
        "spec": spec.to_dict(),
        "status": status,
        "error": error,
        "traceback": detail,
        "wall_s": None if started is None else time.perf_counter() - started,
        "worker": None,
        "finished_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def run_spec_episode(spec: EpisodeSpec, out_dir: Path, record_plans: bool = False) -> Any:
    """Build a spec's scenario and planner and run its closed loop, outputs in ``out_dir``.

    Args:
        spec: the episode.
        out_dir: where SUMO's outputs (and the plans, with ``record_plans``) are written.
        record_plans: also write every cycle's plan (what ``sumo-branch animate`` reads).

    Returns:
        The :class:`sumo_branch.cosim.EpisodeResult`.
    """
    from ..cosim import run_episode
    from ..planners import make_planner
    from ..scenario import load_scenario
    from .studyfile import load_plugins

    load_plugins(spec.plugins)
    scenario = load_scenario(spec.scenario_file, **dict(spec.overrides))
    planner = make_planner(scenario.settings.planner.name, scenario)
    return run_episode(
        scenario,
        planner,
        seed=spec.seed,
        u_decision=spec.u_decision,
        out_dir=out_dir,
        record_plans=record_plans,
    )


def _run(spec: EpisodeSpec) -> tuple[dict[str, Any], dict[str, str], dict[str, str]]:
    with tempfile.TemporaryDirectory(prefix="sumo_branch_study_") as scratch:
        result = run_spec_episode(spec, Path(scratch))
        files = {}
        for kind in SUMO_OUTPUTS:
            path = result.summary.get("outputs", {}).get(kind)
            if path and Path(path).is_file():
                files[kind] = Path(path).read_text(encoding="utf-8")
    return flatten_summary(result.summary), files, dict(result.summary.get("roles", {}))


def flatten_summary(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The ``run --json`` summary as flat columns: ``solve_ms.median`` ->
    ``solve_ms_median``, lists -> their length (``sumo_collisions``, ``traffic_served``),
    paths dropped."""
    flat: dict[str, Any] = {}
    for key, value in summary.items():
        if key in _DROPPED:
            continue
        if isinstance(value, Mapping):
            for sub, item in value.items():
                # a list one level down counts too (traffic.served: the vehicles taken)
                flat[f"{key}_{sub}"] = len(item) if isinstance(item, (list, tuple)) else item
        elif isinstance(value, (list, tuple)):
            flat[key] = len(value)
        else:
            flat[key] = value
    return flat


def parse_tripinfo(text: str) -> list[dict[str, Any]]:
    """SUMO's tripinfo XML as one dict per vehicle (numbers as floats, counts as ints)."""
    if not text.strip():
        return []
    trips = []
    for element in ET.fromstring(text).iter("tripinfo"):
        row: dict[str, Any] = {}
        for name, value in element.attrib.items():
            row[name] = _trip_value(name, value)
        trips.append(row)
    return trips


def _trip_value(name: str, value: str) -> Any:
    if name in _TRIP_TEXT:
        return value
    try:
        number = float(value)
    except ValueError:
        return value
    if name in _TRIP_INT and number.is_integer():
        return int(number)
    return number
