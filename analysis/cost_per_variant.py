"""Box plots of the closed-loop cost per planner variant (and grid point) of a study.

Usage (e.g. after ``sumo-branch study merge_driver_types --out runs/merge``)::

    python analysis/cost_per_variant.py runs/merge runs/intersection --out figures/

Writes ``<study>_cost_per_variant.png`` and ``.pdf`` per study directory and prints the
aggregate table (``sumo-branch report``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sumo_branch.study import load_study
from sumo_branch.study.figures import cost_per_variant
from sumo_branch.study.report import format_report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directories", type=Path, nargs="+", help="study directories")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="figure folder")
    args = parser.parse_args()
    for directory in args.directories:
        results = load_study(directory)
        print(format_report(results))
        for path in cost_per_variant(results, args.out / f"{results.name}_cost_per_variant.png"):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
