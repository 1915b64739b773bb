"""Shared test helpers, and the machine to itself for timing checks under pytest-xdist.

The suite runs on several workers (``-n auto`` in ``pyproject.toml``). A test marked
``timing`` asserts something that depends on the host's speed (``bench --quick``'s deadline
check: no overrun beyond the slack), so it must not share the machine with another
worker's test: each test runs holding a lock on a file shared by the run's workers, shared
for ordinary tests and exclusive for ``timing`` ones. A second lock (the turnstile) is
taken on the way in, so a waiting ``timing`` test is not starved by the other workers'
next tests. The lock covers the whole test protocol (setup, call, teardown), so a
module-scoped fixture that the test sets up (``bench.run(quick=True)``) runs inside it.
With ``-n 0`` (one process) nothing is locked; without pytest-xdist installed, run with
``-p no:xdist -o addopts=-ra`` (the ``-n`` of ``addopts`` needs it). The run's two lock
files are removed by the controlling process when the run ends.

The closed-loop safety tests are *not* ``timing``: they run at the default deadline
beside the other worker on purpose — a loaded host is a slower host, and their safety
assertions must hold on one.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
import uuid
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


LOCK_KINDS = ("turnstile", "machine")


def _lock_path(kind: str, run: str | None = None) -> Path | None:
    """The lock file of ``kind`` of xdist run ``run`` (a worker's own run when not
    given), or ``None`` outside an xdist run."""
    run = run or os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        return None
    return Path(tempfile.gettempdir()) / f"sumo_branch_pytest_{run}_{kind}.lock"


def pytest_configure(config: pytest.Config) -> None:
    """In the controlling process of an xdist run: fix the run's id (xdist's
    ``--testrunuid``, passed to every worker) so that its lock files can be removed."""
    controller = not hasattr(config, "workerinput")
    if controller and config.getoption("numprocesses", default=None):
        if config.getoption("testrunuid", default=None) is None:
            config.option.testrunuid = uuid.uuid4().hex


def pytest_unconfigure(config: pytest.Config) -> None:
    """The controlling process removes the run's lock files (every worker has ended)."""
    run = None if hasattr(config, "workerinput") else config.getoption("testrunuid", default=None)
    if run:
        for kind in LOCK_KINDS:
            path = _lock_path(kind, run)
            if path is not None:
                path.unlink(missing_ok=True)


@contextmanager
def _machine(exclusive: bool) -> Iterator[None]:
    """Hold the machine shared (an ordinary test) or to itself (a ``timing`` test)."""
    turnstile_path, machine_path = (_lock_path(kind) for kind in LOCK_KINDS)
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
