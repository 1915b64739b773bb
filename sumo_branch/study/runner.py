"""Run a study into a directory, resumably.

Layout of a study directory ``OUT``::

    OUT/study.json                 what the study is: name, keys, variants, planned
                                   episode ids and the digests of their specs
    OUT/study.toml                 the study file as run
    OUT/episodes/<episode_id>.json one record per finished episode (ok or failed)
    OUT/sumo/<episode_id>_tripinfo.xml, _statistics.xml   SUMO's outputs
    OUT/episodes.csv, .parquet, OUT/trips.csv, .parquet   the tables (at the end)

Every file is written to a temporary name and renamed, the episode record last, so a
study stopped at any moment (Ctrl-C, a killed worker, a crashed SUMO) holds only whole
episodes. Started again with the same ``OUT`` it runs what is missing, failed, or was
run with other settings, and nothing else.
"""

from __future__ import annotations

import datetime
import json
import os
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from .backends import make_backend
from .plan import EpisodeSpec, plan_study, run_order
from .records import episode_path, read_record, write_atomic
from .studyfile import Study, StudyError
from .tables import load_study

#: Version of ``OUT/study.json``.
STUDY_FORMAT = 1


@dataclass
class StudyRun:
    """What a call of :func:`run_study` did.

    Attributes:
        out_dir: the study directory.
        planned: episodes in the study.
        already_done: episodes the directory held before (finished and unchanged).
        ran: episodes run now.
        ok: of those, finished.
        failed: of those, recorded as failed.
        remaining: planned episodes still missing or failed after this call.
        wall_s: wall time of the run [s].
        interrupted: stopped by Ctrl-C.
        failures: ``(episode_id, error)`` of the failed ones.
    """

    out_dir: Path
    planned: int
    already_done: int
    ran: int = 0
    ok: int = 0
    failed: int = 0
    remaining: int = 0
    wall_s: float = 0.0
    interrupted: bool = False
    failures: list[tuple[str, str]] = field(default_factory=list)

    @property
    def episodes_per_min(self) -> float:
        """Episodes finished (ok or failed) per minute of wall time."""
        return 60.0 * self.ran / self.wall_s if self.wall_s > 0 else 0.0

    def describe(self) -> str:
        """A few lines for humans."""
        lines = [
            f"{self.planned} episodes planned, {self.already_done} already done, "
            f"{self.ran} run now: {self.ok} ok, {self.failed} failed"
            + (" (interrupted)" if self.interrupted else ""),
            f"wall time {self.wall_s:.1f} s, {self.episodes_per_min:.1f} episodes/min",
        ]
        for episode_id, error in self.failures[:5]:
            lines.append(f"  failed {episode_id}: {error.splitlines()[0] if error else ''}")
        if len(self.failures) > 5:
            lines.append(f"  ... and {len(self.failures) - 5} more (column 'error')")
        if self.remaining:
            lines.append(
                f"{self.remaining} episodes missing or failed: run the same command again "
                "to run them"
            )
        return "\n".join(lines)


def status_of(specs: Iterable[EpisodeSpec], out_dir: Path) -> dict[str, str]:
    """Each spec's state in ``out_dir``: ``done``, ``failed``, ``changed`` or ``missing``."""
    states = {}
    for spec in specs:
        record = read_record(episode_path(out_dir, spec.episode_id))
        if record is None:
            states[spec.episode_id] = "missing"
        elif not EpisodeSpec.from_dict(record["spec"]).same_episode(spec):
            states[spec.episode_id] = "changed"
        else:
            states[spec.episode_id] = "done" if record.get("status") == "ok" else "failed"
    return states


def run_study(
    study: Study,
    out_dir: Path,
    *,
    backend: str = "process",
    workers: int | None = None,
    address: str | None = None,
    max_episodes: int | None = None,
    progress: bool = True,
    export: bool = True,
    log: TextIO | None = None,
) -> StudyRun:
    """Run a study's missing episodes into ``out_dir`` and export its tables.

    Args:
        study: the loaded study.
        out_dir: the study directory (created; resumed when it exists).
        backend: ``process`` (local pool) or ``ray``.
        workers: worker processes (default: ``os.cpu_count()``; Ray: its CPUs).
        address: Ray cluster address (``--backend ray``).
        max_episodes: run at most this many of the missing episodes.
        progress: show a progress bar (or progress lines when stderr is not a terminal).
        export: write ``episodes``/``trips`` CSV and Parquet at the end.
        log: where progress goes (default: stderr).

    Returns:
        What was run.

    Raises:
        StudyError: ``out_dir`` holds another study.
        BackendError: a backend that cannot run (bad options, ``ray`` not installed).
        StudyInterrupted: Ctrl-C (after saving the tables of what was done).
    """
    log = sys.stderr if log is None else log
    if workers is None and backend == "process":
        workers = os.cpu_count() or 1
    runner = make_backend(backend, workers, address)  # bad options fail before any file
    specs = plan_study(study)
    _write_study_files(study, specs, out_dir)
    states = status_of(specs, out_dir)
    todo = [s for s in run_order(specs) if states[s.episode_id] != "done"]
    changed = sum(1 for s in todo if states[s.episode_id] == "changed")
    if changed and progress:
        print(
            f"{changed} episodes in {out_dir} were run with other settings: running again", file=log
        )
    if max_episodes is not None:
        todo = todo[: max(0, max_episodes)]
    outcome = StudyRun(
        out_dir=out_dir,
        planned=len(specs),
        already_done=len(specs) - sum(1 for state in states.values() if state != "done"),
    )
    bar = _Progress(len(todo), log) if progress and todo else None
    started = time.perf_counter()

    def emit(record: dict[str, Any]) -> None:
        store_record(out_dir, record)
        outcome.ran += 1
        if record["status"] == "ok":
            outcome.ok += 1
        else:
            outcome.failed += 1
            outcome.failures.append((record["spec"]["episode_id"], record.get("error") or ""))
        if bar is not None:
            bar.update(outcome.failed)

    try:
        if todo:
            runner.run(todo, emit)
    except KeyboardInterrupt:
        outcome.interrupted = True
    finally:
        outcome.wall_s = time.perf_counter() - started
        if bar is not None:
            bar.close()
    outcome.remaining = sum(1 for state in status_of(specs, out_dir).values() if state != "done")
    if export:
        load_study(out_dir).export()
    if outcome.interrupted:
        raise StudyInterrupted(outcome)
    return outcome


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C during a study; ``.outcome`` tells what was done (and is on disk)."""

    def __init__(self, outcome: StudyRun) -> None:
        super().__init__("interrupted")
        self.outcome = outcome


def store_record(out_dir: Path, record: dict[str, Any]) -> None:
    """Write an episode's SUMO outputs, then its record (the record marks it done)."""
    episode_id = record["spec"]["episode_id"]
    files: Mapping[str, str] = record.pop("sumo_files", None) or {}
    for kind, text in files.items():
        write_atomic(out_dir / "sumo" / f"{episode_id}_{kind}.xml", text)
    write_atomic(episode_path(out_dir, episode_id), json.dumps(record, allow_nan=True) + "\n")


def _write_study_files(study: Study, specs: list[EpisodeSpec], out_dir: Path) -> None:
    meta_path = out_dir / "study.json"
    if meta_path.exists():
        try:
            previous = json.loads(meta_path.read_text(encoding="utf-8"))
        except ValueError:
            previous = {}
        if previous.get("study") not in (None, study.name):
            raise StudyError(
                meta_path,
                "study",
                f"{out_dir} holds the results of study '{previous['study']}', not "
                f"'{study.name}': choose another --out",
            )
    (out_dir / "episodes").mkdir(parents=True, exist_ok=True)
    (out_dir / "sumo").mkdir(parents=True, exist_ok=True)
    meta = {
        "format": STUDY_FORMAT,
        "study": study.name,
        "description": study.settings.description,
        "file": str(study.file.resolve()),
        "scenarios": [s.name for s in study.scenarios],
        "variants": [v.label for v in study.variants],
        "grid_keys": list(study.grid_keys),
        "initial_keys": list(study.initial_keys),
        "random_keys": sorted(study.settings.initial),
        "seeds": list(study.seeds),
        "outcomes": study.settings.outcomes,
        "updated": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "episodes": [s.episode_id for s in specs],
        "digests": {s.episode_id: s.digest() for s in specs},
    }
    write_atomic(meta_path, json.dumps(meta, indent=1) + "\n")
    write_atomic(out_dir / "study.toml", study.file.read_text(encoding="utf-8"))


class _Progress:
    """A tqdm bar on a terminal; a line every 10 % (at most every 5 s) otherwise."""

    def __init__(self, total: int, stream: TextIO) -> None:
        self.total = total
        self.stream = stream
        self.done = 0
        self.started = time.perf_counter()
        self.last_line = 0.0
        self.bar: Any = None
        if stream.isatty():
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(
                    total=total, file=stream, unit="episode", dynamic_ncols=True, smoothing=0.1
                )

    def update(self, failed: int) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{failed} failed", refresh=False)
            self.bar.update(1)
            return
        now = time.perf_counter()
        step = max(1, self.total // 10)
        if self.done == self.total or (self.done % step == 0 and now - self.last_line >= 5.0):
            self.last_line = now
            elapsed = now - self.started
            rate = self.done / elapsed if elapsed > 0 else 0.0
            left = (self.total - self.done) / rate if rate > 0 else float("nan")
            print(
                f"  {self.done}/{self.total} episodes, {failed} failed, "
                f"{60.0 * rate:.1f} episodes/min, about {_duration(left)} left",
                file=self.stream,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _duration(seconds: float) -> str:
    if seconds != seconds:  # nan
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
