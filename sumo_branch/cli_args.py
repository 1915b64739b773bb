"""Argument types of the ``sumo-branch`` command: bad input stops before any work.

Each type raises :class:`argparse.ArgumentTypeError`, so argparse prints one line naming
the option and the reason and exits with status 2.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import tomllib


def seed(text: str) -> int:
    """An episode seed: a non-negative integer (numpy and SUMO take no negative seed)."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_int(text: str) -> int:
    """A count that must be at least 1 (workers, episodes, seeds)."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def non_negative_float(text: str) -> float:
    """A number that must be at least 0 (a delay)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def deadline_ms(text: str) -> float:
    """A planning cycle's time budget [ms]: a number above 0, or ``inf`` (none)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0 (or inf), got {text}")
    return value


def output_dir(text: str) -> Path:
    """An output folder: created now (with its parents) and writable, so a run does not
    fail only after the whole episode has been simulated."""
    path = Path(text)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot create {path}: {err.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{path} is not writable")
    return path


def setting(text: str) -> tuple[str, Any]:
    """``KEY=VALUE``: a dotted scenario setting and its value, read as TOML
    (``active_humans=4``, ``planner.d_safe_m=6.0``, ``planner.observation="inferred"``;
    a bare word is a string)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise argparse.ArgumentTypeError(f"need KEY=VALUE with a dotted key, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key, parsed


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
