"""Shared test helpers, and the machine to itself for timing checks under pytest-xdist.

The suite runs on several workers (``-n auto`` in ``pyproject.toml``). A test marked
``timing`` asserts something that depends on the host's speed (``bench --quick``'s deadline
check: no overrun beyond the slack), so it must not share the machine with another
worker's test: each test runs holding a lock on a file shared by the run's workers, shared
for ordinary tests and exclusive for ``timing`` ones. A second lock (the turnstile) is
taken on the way in, so a waiting ``timing`` test is not starved by the other workers'
next tests. The lock covers the whole test protocol (setup, call, teardown), so a
module-scoped fixture that the test sets up (``bench.run(quick=True)``) runs inside it.
Without xdist (``-p no:xdist`` or ``-n 0``) nothing is locked.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from sumo_branch.planners.base import Observation, Plan


@dataclass
class ScriptedPlanner:
    """A planner that applies ``accel(t)`` regardless of the world (to test the loop)."""

    accel: object
    name: str = "scripted"
    seen: list[Observation] = field(default_factory=list)

    def plan(self, observation: Observation) -> Plan:
        self.seen.append(observation)
        return Plan(u0_mps2=float(self.accel(observation.t_s)))  # type: ignore[operator]


def _lock_path(kind: str) -> Path | None:
    """The run's lock file of ``kind``, or ``None`` outside an xdist run."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        return None
    return Path(tempfile.gettempdir()) / f"sumo_branch_pytest_{run}_{kind}.lock"


@contextmanager
def _machine(exclusive: bool) -> Iterator[None]:
    """Hold the machine shared (an ordinary test) or to itself (a ``timing`` test)."""
    turnstile_path, machine_path = _lock_path("turnstile"), _lock_path("machine")
    if turnstile_path is None or machine_path is None:
        yield
        return
    with open(turnstile_path, "a") as turnstile, open(machine_path, "a") as machine:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(machine, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            if not exclusive:
                fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(machine, fcntl.LOCK_UN)
            if exclusive:
                fcntl.flock(turnstile, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    with _machine(exclusive=item.get_closest_marker("timing") is not None):
        yield
