"""The lock that gives a ``timing`` test the machine to itself under pytest-xdist
(``tests/conftest.py``): ordinary tests share it, a timing test waits for them and keeps
the next ones out until it is done, and outside an xdist run nothing is locked."""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from tests.conftest import LOCK_KINDS, _lock_path, _machine


def _hold(exclusive: bool, entered: threading.Event, release: threading.Event) -> None:
    with _machine(exclusive):
        entered.set()
        release.wait(10.0)


def _start(exclusive: bool) -> tuple[threading.Thread, threading.Event, threading.Event]:
    entered, release = threading.Event(), threading.Event()
    thread = threading.Thread(target=_hold, args=(exclusive, entered, release), daemon=True)
    thread.start()
    return thread, entered, release


def test_a_timing_test_waits_for_the_shared_ones_and_keeps_the_next_out(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("PYTEST_XDIST_TESTRUNUID", f"lock-test-{uuid.uuid4().hex}")
    try:
        ordinary, ordinary_in, ordinary_done = _start(exclusive=False)
        assert ordinary_in.wait(5.0)
        second, second_in, second_done = _start(exclusive=False)
        assert second_in.wait(5.0), "two ordinary tests share the machine"
        timing, timing_in, timing_done = _start(exclusive=True)
        time.sleep(0.2)
        assert not timing_in.is_set(), "a timing test started beside ordinary ones"
        late, late_in, late_done = _start(exclusive=False)
        time.sleep(0.2)
        assert not late_in.is_set(), "an ordinary test overtook the waiting timing test"
        ordinary_done.set()
        second_done.set()
        assert timing_in.wait(5.0), "the timing test did not start once the others ended"
        time.sleep(0.2)
        assert not late_in.is_set(), "an ordinary test ran beside the timing test"
        timing_done.set()
        assert late_in.wait(5.0)
        late_done.set()
        for thread in (ordinary, second, timing, late):
            thread.join(5.0)
            assert not thread.is_alive()
    finally:
        for kind in LOCK_KINDS:
            path = _lock_path(kind)
            if path is not None:
                path.unlink(missing_ok=True)


def test_outside_an_xdist_run_nothing_is_locked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PYTEST_XDIST_TESTRUNUID", raising=False)
    assert _lock_path("machine") is None
    with _machine(exclusive=True), _machine(exclusive=True):  # would deadlock if locked
        pass
