"""Study sub-commands of ``sumo-branch`` (``study``, ``report``, ``figures``).

::

    sumo-branch study STUDY [--workers N] [--backend process|ray] [--address ADDR]
                            [--out DIR] [--max-episodes K] [--seeds N] [--dry-run]
    sumo-branch report DIR [--csv FILE] [--reference VARIANT] [--paired-csv FILE] [--markdown]
    sumo-branch figures [DIR ...] --out FIGDIR [--cycles]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from . import cli_args

COMMANDS: frozenset[str] = frozenset({"study", "report", "figures"})

_EXIT_ERROR = 1
_EXIT_USAGE = 2
_EXIT_INTERRUPTED = 130


def add_commands(commands: Any) -> None:
    """Add the study sub-commands to the ``sumo-branch`` parser."""
    study = commands.add_parser(
        "study",
        help="run a batch study (resumable; see studies/)",
        description=(
            "Run a study: every planner variant x grid point x seed, one episode per worker "
            "process at a time. Each finished episode is written under OUT/episodes/ at "
            "once; run the same command again to run only what is missing or failed."
        ),
    )
    study.add_argument("study", help="shipped study name (smoke, ...) or path to a .toml")
    study.add_argument(
        "--workers",
        type=cli_args.positive_int,
        help="worker processes, >= 1 (default: all CPUs; ray: its CPUs)",
    )
    study.add_argument(
        "--backend", choices=("process", "ray"), default="process", help="default: process"
    )
    study.add_argument("--address", help="Ray cluster address (with --backend ray)")
    study.add_argument("--out", type=Path, help="study directory (default: runs/<study name>)")
    study.add_argument(
        "--max-episodes",
        type=cli_args.positive_int,
        metavar="K",
        help="run at most K of the missing episodes",
    )
    study.add_argument(
        "--seeds",
        type=cli_args.positive_int,
        metavar="N",
        help="only the first N seeds of every grid point",
    )
    study.add_argument(
        "--dry-run", action="store_true", help="print the plan and what is missing, run nothing"
    )
    study.add_argument("--quiet", action="store_true", help="no progress output")

    report = commands.add_parser(
        "report",
        help="aggregate table of a study directory (mean ± 95%% CI) and paired differences "
        "between its planners",
    )
    report.add_argument("directory", type=Path, help="study directory (the --out of study)")
    report.add_argument("--csv", type=Path, help="also write the aggregate table as CSV")
    report.add_argument(
        "--reference",
        metavar="VARIANT",
        help="variant label (or planner name) the paired differences are taken against "
        "(default: the first Branch variant, else the first variant)",
    )
    report.add_argument(
        "--paired-csv", type=Path, metavar="FILE", help="also write the paired differences as CSV"
    )
    report.add_argument("--markdown", action="store_true", help="print the tables as Markdown")

    figures = commands.add_parser("figures", help="figures of study directories (PNG and PDF)")
    figures.add_argument("directories", type=Path, nargs="*", help="study directories")
    figures.add_argument("--out", type=Path, required=True, help="folder for the figures")
    figures.add_argument(
        "--cycles",
        action="store_true",
        help="also draw the paper's single planning cycles (needs the MPC planners)",
    )


def run(args: argparse.Namespace) -> int:
    """Run a study sub-command; returns the exit status."""
    from .study.backends import BackendError
    from .study.figures import PlotDependencyError

    try:
        if args.command == "study":
            return _cmd_study(args)
        if args.command == "report":
            return _cmd_report(args)
        if args.command == "figures":
            return _cmd_figures(args)
    except (BackendError, PlotDependencyError) as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return _EXIT_USAGE
    raise ValueError(f"unknown command {args.command}")


def _cmd_study(args: argparse.Namespace) -> int:
    from .study import StudyInterrupted, load_study_file, plan_study, run_study
    from .study.runner import status_of

    study = load_study_file(args.study)
    if args.seeds is not None:
        study = study.with_seeds(args.seeds)
    out = args.out if args.out is not None else Path("runs") / study.name
    if args.dry_run:
        specs = plan_study(study)
        states = status_of(specs, out)
        counts = {s: sum(1 for v in states.values() if v == s) for s in set(states.values())}
        outcomes = ""
        if study.settings.outcomes == "enumerate":
            outcomes = " x every outcome of the decision (enumerated, probability-weighted)"
        print(
            f"study {study.name}: {len(specs)} episodes = {len(study.scenarios)} scenario(s) x "
            f"{len(study.variants)} variant(s) x {len(study.grid)} grid point(s) x "
            f"{len(study.seeds)} seed(s){outcomes}"
        )
        print("  variants: " + "; ".join(v.label for v in study.variants))
        print(f"  in {out}: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
        return 0
    print(f"study {study.name} -> {out} ({args.backend} backend)", file=sys.stderr)
    try:
        outcome = run_study(
            study,
            out,
            backend=args.backend,
            workers=args.workers,
            address=args.address,
            max_episodes=args.max_episodes,
            progress=not args.quiet,
        )
    except StudyInterrupted as stop:
        print(f"study {study.name}: {stop.outcome.describe()}")
        print("sumo-branch: interrupted: run the same command again to resume", file=sys.stderr)
        return _EXIT_INTERRUPTED
    print(f"study {study.name}: {outcome.describe()}")
    print(f"tables in {out}/episodes.csv, .parquet and {out}/trips.csv, .parquet")
    if outcome.failed:
        print(
            f"sumo-branch: {outcome.failed} episodes failed (column 'error' of "
            f"{out}/episodes.csv); running again retries them",
            file=sys.stderr,
        )
        return _EXIT_ERROR
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from .study import load_study
    from .study.report import (
        aggregate,
        format_paired,
        format_report,
        format_traffic_effect,
        paired_differences,
        reference_variant,
    )

    results = load_study(args.directory)
    if not results.episodes.empty:  # a bad --reference fails before any output
        reference_variant(results, args.reference)
    print(format_report(results, markdown=args.markdown))
    paired = format_paired(results, args.reference, markdown=args.markdown)
    if paired:
        print()
        print(paired)
    traffic = format_traffic_effect(results, markdown=args.markdown)
    if traffic:
        print()
        print(traffic)
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        aggregate(results).to_csv(args.csv, index=False)
        print(f"wrote {args.csv}")
    if args.paired_csv is not None:
        args.paired_csv.parent.mkdir(parents=True, exist_ok=True)
        paired_differences(results, args.reference).to_csv(args.paired_csv, index=False)
        print(f"wrote {args.paired_csv}")
    return 0


def _cmd_figures(args: argparse.Namespace) -> int:
    from .study import load_study
    from .study.figures import cycle_figures, study_figures

    if not args.directories and not args.cycles:
        print("sumo-branch: figures needs study directories or --cycles", file=sys.stderr)
        return _EXIT_USAGE
    written: list[Path] = []
    for directory in args.directories:
        results = load_study(directory)
        files = study_figures(results, args.out)
        if not files:
            print(f"{directory}: no finished episodes, no figure")
        written += files
    if args.cycles:
        written += cycle_figures(args.out, note=lambda line: print(line))
    for path in written:
        print(f"wrote {path}")
    return 0
