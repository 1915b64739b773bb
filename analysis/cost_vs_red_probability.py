"""The paper's average closed-loop cost against the red-light probability.

Usage (after ``sumo-branch study traffic_light_probabilities --out runs/tlp``)::

    python analysis/cost_vs_red_probability.py runs/tlp --out figures/

Writes ``<study>_cost_vs_p_red.png`` and ``.pdf``: one line per planner with its 95 %
confidence band over the seeds, and prints the numbers behind it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sumo_branch.study import load_study
from sumo_branch.study.figures import cost_vs_parameter
from sumo_branch.study.report import aggregate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path, help="traffic_light_probabilities study directory")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="figure folder")
    parser.add_argument("--key", default="decision.p_red", help="grid key on the x axis")
    args = parser.parse_args()
    results = load_study(args.directory)
    table = aggregate(results)
    columns = ["variant", args.key, "episodes", "closed_loop_cost_mean", "closed_loop_cost_ci95"]
    print(table[columns].to_string(index=False))
    stem = f"{results.name}_cost_vs_{args.key.split('.')[-1]}"
    for path in cost_vs_parameter(results, args.key, args.out / f"{stem}.png"):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
