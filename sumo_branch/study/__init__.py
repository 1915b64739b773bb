"""Studies: batch Monte Carlo over scenarios, planner variants, grids and seeds.

Plan → run → collect, each its own module:

- ``studyfile.py`` — study files (TOML, validated): scenarios, planner variants, grid,
  random initial conditions, seeds;
- ``plan.py`` — a study expanded into :class:`EpisodeSpec` rows with stable ids;
- ``episode.py`` — the episode function every backend runs (one libsumo per process);
- ``backends.py`` — a local process pool or Ray, by name;
- ``runner.py`` — runs the missing episodes into a study directory, one file each;
- ``tables.py`` — the directory as ``episodes`` / ``trips`` tables, CSV and Parquet;
- ``report.py``, ``figures.py`` — aggregates with 95 % confidence intervals, figures.

::

    from sumo_branch.study import load_study_file, run_study, load_study

    run_study(load_study_file("smoke"), Path("runs/smoke"), workers=2)
    results = load_study("runs/smoke")
    results.episodes.groupby("variant")["closed_loop_cost"].mean()
"""

from __future__ import annotations

from .plan import EpisodeSpec, plan_study
from .runner import StudyInterrupted, StudyRun, run_study
from .studyfile import Study, StudyError, load_study_file, shipped_studies
from .tables import WALL_CLOCK_COLUMNS, StudyResults, load_study, read_table

__all__ = [
    "WALL_CLOCK_COLUMNS",
    "EpisodeSpec",
    "Study",
    "StudyError",
    "StudyInterrupted",
    "StudyResults",
    "StudyRun",
    "load_study",
    "load_study_file",
    "plan_study",
    "read_table",
    "run_study",
    "shipped_studies",
]
