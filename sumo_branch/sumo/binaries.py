"""Locate the SUMO binaries shipped by the ``eclipse-sumo`` package (no SUMO_HOME needed)."""

from __future__ import annotations

import shutil
from pathlib import Path


class SumoNotFoundError(RuntimeError):
    """A SUMO binary is missing: install the ``eclipse-sumo`` package."""


def sumo_home() -> Path | None:
    """SUMO_HOME of the ``eclipse-sumo`` package, or ``None`` if it is not installed."""
    try:
        import sumo  # the eclipse-sumo package
    except ImportError:
        return None
    home = getattr(sumo, "SUMO_HOME", None)
    return Path(home) if home else None


def find_binary(name: str) -> Path:
    """Path of a SUMO binary (``sumo``, ``sumo-gui``, ``netconvert``).

    The eclipse-sumo package's own binary is preferred, so it always matches the pinned
    libsumo; a binary on the PATH is the fallback.

    Raises:
        SumoNotFoundError: neither exists.
    """
    home = sumo_home()
    if home is not None:
        candidate = home / "bin" / name
        if candidate.is_file():
            return candidate
    found = shutil.which(name)
    if found:
        return Path(found)
    raise SumoNotFoundError(
        f"SUMO binary '{name}' not found: install the project (pip install -e .), which "
        "brings the eclipse-sumo package"
    )
