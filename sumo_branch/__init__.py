"""sumo_branch: Branch MPC with interaction- and decision-making-aware human models in SUMO.

Layout (one role per module):

- ``models/`` — pure models (vehicle dynamics, human policies, decision model, cost) that
  work on floats and on CasADi symbols; used by the simulator *and* the planners.
- ``scenario.py`` — typed, validated scenario settings loaded from TOML files.
- ``sumo/`` — the only code that imports libsumo / TraCI.
- ``planners/`` — planners: ``observation -> Plan``.
- ``cosim.py`` — the closed loop; ``cli.py`` — the ``sumo-branch`` command.
"""

from __future__ import annotations

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    """Lazy re-exports, so ``import sumo_branch`` stays light (no pandas, no CasADi)."""
    if name == "load_study":
        from .study import load_study

        return load_study
    raise AttributeError(f"module 'sumo_branch' has no attribute {name!r}")
