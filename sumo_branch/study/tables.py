"""Collect: a study directory as pandas tables, and their CSV / Parquet export.

``load_study(DIR)`` reads the episode records of the study's current plan (records of
episodes no longer planned, or run with other settings, are left out):

- ``episodes``: one row per episode — id, scenario, variant, planner and switches, grid
  point (the dotted keys as columns), seed (with ``outcomes = "enumerate"``: the
  ``outcome``, its probability ``weight`` and its draw ``u_decision``), initial state,
  ``status`` and ``error``,
  the flattened ``run --json`` summary (``solve_ms_median``, ...), ``wall_s``;
- ``trips``: SUMO's tripinfo per vehicle and episode (``episode_id`` + SUMO's
  attributes: ``id``, ``duration``, ``routeLength``, ``timeLoss``, ...).

Columns have fixed dtypes (nullable ``boolean``/``Int64``/``string`` where a failed
episode leaves a gap), so :func:`read_table` gives back exactly the exported tables.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .plan import EpisodeSpec
from .records import episode_path, read_record
from .studyfile import StudyError

#: Columns measured on the wall clock: kept in the tables, left out when comparing runs.
WALL_CLOCK_COLUMNS = (
    "solve_ms_median",
    "solve_ms_p95",
    "solve_ms_max",
    "wall_s",
    "worker",
    "finished_at",
    # how many cycles a finite planning deadline cut depends on the host's load too
    "deadline_cuts",
)

_STRING = "string"
_DTYPES: dict[str, str] = {
    "episode_id": _STRING,
    "study": _STRING,
    "scenario": _STRING,
    "variant": _STRING,
    "planner": _STRING,
    "interaction": "boolean",
    "fixed_probabilities": "boolean",
    "grid_index": "int64",
    "seed": "int64",
    "outcome": _STRING,
    "weight": "float64",
    "u_decision": "float64",
    "status": _STRING,
    "error": _STRING,
    "hv_decision": _STRING,
    "p_cross_at_branch": "float64",
    "collision": "boolean",
    "sumo_collisions": "Int64",
    "red_light_violation": "boolean",
    "min_gap_m": "float64",
    "closed_loop_cost": "float64",
    "travel_time_s": "float64",
    "max_decel_mps2": "float64",
    "max_jerk_mps3": "float64",
    "solve_ms_median": "float64",
    "solve_ms_p95": "float64",
    "solve_ms_max": "float64",
    "planning_cycles": "Int64",
    "solver_failures": "Int64",
    "fallbacks": "Int64",
    "deadline_cuts": "Int64",
    "duration_s": "float64",
    "wall_s": "float64",
    "worker": _STRING,
    "finished_at": _STRING,
    # trips
    "id": _STRING,
    "vType": _STRING,
    "departLane": _STRING,
    "arrivalLane": _STRING,
    "devices": _STRING,
    "vaporized": _STRING,
    "waitingCount": "Int64",
    "rerouteNo": "Int64",
}

_SPEC_COLUMNS = (
    "episode_id",
    "study",
    "scenario",
    "variant",
    "planner",
    "interaction",
    "fixed_probabilities",
    "grid_index",
)


#: Columns of a study that enumerates its decision's outcomes: the outcome the episode
#: ran, its probability and the draw that gave it (absent from a sampled study).
ENUMERATION_COLUMNS = ("outcome", "weight", "u_decision")


@dataclass
class StudyResults:
    """The tables of a study directory.

    Attributes:
        directory: the study directory.
        meta: ``study.json`` (name, grid keys, variants, planned episode ids, ...).
        episodes: one row per episode of the plan that has a record.
        trips: SUMO tripinfo rows of the finished episodes.
        missing: planned episode ids without a record yet (or with the record of other
            settings, not run again yet).
    """

    directory: Path
    meta: dict[str, Any]
    episodes: pd.DataFrame
    trips: pd.DataFrame
    missing: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        """Study name."""
        return str(self.meta.get("study", self.directory.name))

    @property
    def grid_keys(self) -> list[str]:
        """The grid's dotted keys (columns of ``episodes``)."""
        return list(self.meta.get("grid_keys", []))

    @property
    def failed(self) -> pd.DataFrame:
        """The failed episodes with their errors."""
        return self.episodes[self.episodes["status"] != "ok"]

    def export(self, directory: Path | None = None) -> list[Path]:
        """Write ``episodes`` and ``trips`` as CSV and Parquet.

        Args:
            directory: where (default: the study directory).

        Returns:
            The files written.
        """
        directory = self.directory if directory is None else Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        written = []
        for name, table in (("episodes", self.episodes), ("trips", self.trips)):
            for suffix in (".csv", ".parquet"):
                path = directory / f"{name}{suffix}"
                temporary = path.with_name(f".{path.name}.tmp")
                if suffix == ".csv":
                    table.to_csv(temporary, index=False)
                else:
                    table.to_parquet(temporary, index=False)
                temporary.replace(path)
                written.append(path)
        return written


def load_study(directory: str | Path) -> StudyResults:
    """The tables of a study directory (written by ``sumo-branch study --out DIR``).

    Raises:
        StudyError: not a study directory.
    """
    directory = Path(directory)
    meta_path = directory / "study.json"
    if not meta_path.is_file():
        raise StudyError(directory, None, "not a study directory (no study.json)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except ValueError as err:
        raise StudyError(meta_path, None, f"unreadable: {err}") from None
    rows: list[dict[str, Any]] = []
    trips: list[dict[str, Any]] = []
    missing: list[str] = []
    digests = meta.get("digests", {})
    for episode_id in meta.get("episodes", []):
        record = read_record(episode_path(directory, episode_id))
        if record is None or (
            episode_id in digests
            and digests[episode_id] not in EpisodeSpec.from_dict(record["spec"]).digests()
        ):
            missing.append(episode_id)  # not run yet, or run with other settings
            continue
        rows.append(episode_row(record))
        trips += [{"episode_id": episode_id, **trip} for trip in record.get("trips", [])]
    episodes = _table(rows, _episode_columns(meta, rows))
    trip_table = _table(trips, _columns(trips, ("episode_id", "id")))
    return StudyResults(directory, meta, episodes, trip_table, missing)


def episode_row(record: Mapping[str, Any]) -> dict[str, Any]:
    """One ``episodes`` row of an episode record."""
    spec = record["spec"]
    row: dict[str, Any] = {key: spec[key] for key in _SPEC_COLUMNS}
    row.update(spec["grid"])
    row["seed"] = spec["seed"]
    for key in ENUMERATION_COLUMNS:  # only an enumerated episode has them
        if key in spec:
            row[key] = spec[key]
    row.update(spec["initial"])
    row["status"] = record["status"]
    row["error"] = record.get("error")
    for key, value in (record.get("summary") or {}).items():
        row.setdefault(key, value)  # the spec's columns win (scenario, planner, seed)
    for key in ("wall_s", "worker", "finished_at"):
        row[key] = record.get(key)
    return row


def _episode_columns(meta: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]) -> list[str]:
    enumerated = [k for k in ENUMERATION_COLUMNS if any(k in row for row in rows)]
    lead = [*_SPEC_COLUMNS, *meta.get("grid_keys", []), "seed", *enumerated]
    lead += meta.get("initial_keys", [])
    lead += ["status", "error"]
    return _columns(rows, lead, tail=("wall_s", "worker", "finished_at"))


def _columns(
    rows: Sequence[Mapping[str, Any]], lead: Sequence[str], tail: Sequence[str] = ()
) -> list[str]:
    columns = list(dict.fromkeys(lead))
    for row in rows:
        for key in row:
            if key not in columns and key not in tail:
                columns.append(key)
    return columns + [k for k in tail if k not in columns]


def _table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> pd.DataFrame:
    table = pd.DataFrame.from_records(list(rows), columns=list(columns))
    return normalise_dtypes(table)


def normalise_dtypes(table: pd.DataFrame) -> pd.DataFrame:
    """The tables' fixed dtypes: known columns by name, others by their values (text ->
    ``string``, flags -> ``boolean``, numbers -> ``float64``/``int64``); empty text is
    missing."""
    table = table.copy()
    for column in table.columns:
        series = table[column]
        dtype = _DTYPES.get(column) or _inferred_dtype(series)
        if dtype is not None and str(series.dtype) != dtype:
            if dtype == "boolean" and series.dtype == object:
                series = series.map(_as_bool, na_action="ignore")
            table[column] = series.astype(dtype)
        if dtype == _STRING:  # CSV cannot tell "" from missing: "" is missing
            table[column] = table[column].replace("", pd.NA)
    return table


def _as_bool(value: Any) -> Any:
    if isinstance(value, str):
        return {"true": True, "false": False}.get(value.lower(), value)
    return value


def _inferred_dtype(series: pd.Series) -> str | None:
    values = series.dropna()
    if series.dtype.kind in "biufc":
        return None
    if len(values) == 0:
        return "float64"
    if all(isinstance(v, bool) for v in values):
        return "boolean"
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return "float64"
    return _STRING


def read_table(path: str | Path) -> pd.DataFrame:
    """An exported table (``.csv`` or ``.parquet``) with the tables' dtypes."""
    path = Path(path)
    if path.suffix == ".parquet":
        return normalise_dtypes(pd.read_parquet(path))
    options: dict[str, Any] = {"keep_default_na": False, "na_values": [""]}
    if int(pd.__version__.split(".")[0]) < 3:  # pandas 3 parses floats exactly by default
        options["float_precision"] = "round_trip"
    return normalise_dtypes(pd.read_csv(path, **options))
