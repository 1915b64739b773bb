"""The ``bench`` sub-command of ``sumo-branch``: the planning-time benchmark.

::

    sumo-branch bench [--json | --markdown] [--quick] [--planners branch,robust] [--workers N]
                      [--reference-every N] [--out FILE] [--from FILE]

The benchmark itself lives in ``benchmarks/`` next to the package (it is not installed:
it needs the recorded problems and the reference route of a source checkout); this
module finds it and runs it. See ``benchmarks/bench.py``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

COMMANDS: frozenset[str] = frozenset({"bench"})

_EXIT_USAGE = 2
#: The source checkout's root (``benchmarks/`` lives there).
_ROOT = Path(__file__).resolve().parents[1]


def add_commands(commands: Any) -> None:
    """Add the ``bench`` sub-command to the ``sumo-branch`` parser."""
    bench = commands.add_parser(
        "bench",
        help="planning-time benchmark: the planners against the reference route",
        description=(
            "Replay the recorded planning problems (benchmarks/problems/) with the "
            "project's planners and with the reference route (CasADi Opti + default "
            "Ipopt, rebuilt every cycle); report cycle times, their ratio, the answers' "
            "differences from a tight-tolerance solution, the closed-loop real-time "
            "factor and the peak memory. Needs a source checkout."
        ),
    )
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--markdown", action="store_true", help="print the README's Markdown table")
    bench.add_argument("--quick", action="store_true", help="a few problems, Branch MPC only (CI)")
    bench.add_argument(
        "--planners",
        default="branch,robust,prescient,contingency",
        help="comma-separated planners (default: the four tree MPCs)",
    )
    bench.add_argument(
        "--cases",
        metavar="NAMES",
        help="comma-separated recorded cases (benchmarks/problems/; default: all)",
    )
    bench.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    bench.add_argument(
        "--reference-every",
        type=int,
        default=10,
        metavar="N",
        help="run the (slow) reference route on every N-th cycle (default 10)",
    )
    bench.add_argument(
        "--deadline-ms",
        type=float,
        default=100.0,
        metavar="MS",
        help="the default route's budget per cycle [ms], or inf (default 100)",
    )
    bench.add_argument("--out", type=Path, help="also write the JSON document to this file")
    bench.add_argument(
        "--from",
        dest="from_file",
        type=Path,
        metavar="FILE",
        help="show a saved JSON document (table, --markdown or --json) instead of running",
    )


def run(args: argparse.Namespace) -> int:
    """Run the ``bench`` sub-command; returns the exit status."""
    if args.command != "bench":
        raise ValueError(f"unknown command {args.command}")
    try:
        bench = _benchmark_module()
    except ModuleNotFoundError as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return _EXIT_USAGE
    if args.workers < 1 or args.reference_every < 1:
        print("sumo-branch: --workers and --reference-every must be >= 1", file=sys.stderr)
        return _EXIT_USAGE
    if not args.deadline_ms > 0.0:
        print("sumo-branch: --deadline-ms must be > 0 (or inf)", file=sys.stderr)
        return _EXIT_USAGE
    return int(bench.run_from_args(args))


def _benchmark_module() -> ModuleType:
    """``benchmarks.bench`` of the source checkout this package was installed from.

    Raises:
        ModuleNotFoundError: not a source checkout (``benchmarks/`` is not next to the
            package).
    """
    if not (_ROOT / "benchmarks" / "bench.py").is_file():
        raise ModuleNotFoundError(
            f"the benchmark needs a source checkout: no benchmarks/bench.py in {_ROOT} "
            "(install with `pip install -e .` from the repository)"
        )
    if str(_ROOT) not in sys.path:
        sys.path.insert(0, str(_ROOT))
    return importlib.import_module("benchmarks.bench")
