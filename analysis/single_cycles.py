"""The paper's single planning cycles, drawn from one closed-loop run each.

Usage::

    python analysis/single_cycles.py --out figures/

Traffic light (Robust, Contingency and Branch one cycle before ``s_br``), merge
(Branch vs Robust), merge from a standstill (non-interactive vs interaction-aware HV
model) and intersection (fixed vs adapting probabilities). A figure whose planners are
not registered is skipped with a note.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sumo_branch.study.figures import cycle_figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("figures"), help="figure folder")
    args = parser.parse_args()
    for path in cycle_figures(args.out):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
