"""Study sub-commands of ``sumo-branch`` (``study``, ``report``, ``figures``)."""

from __future__ import annotations

import argparse
from typing import Any

COMMANDS: frozenset[str] = frozenset()


def add_commands(commands: Any) -> None:
    """Add the study sub-commands to the ``sumo-branch`` parser."""


def run(args: argparse.Namespace) -> int:
    """Run a study sub-command; returns the exit status."""
    raise ValueError(f"unknown command {args.command}")
