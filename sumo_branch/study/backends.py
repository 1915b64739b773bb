"""Where episodes run: a local process pool (default) or Ray, looked up by name.

Both run :func:`~sumo_branch.study.episode.run_spec`, one episode at a time per worker
process (libsumo is one simulation per process), and hand every record to ``emit`` in
the calling process as soon as it is finished.

- ``process``: :class:`concurrent.futures.ProcessPoolExecutor` with the ``forkserver``
  start method (``spawn`` where there is none). At most ``workers`` episodes are in
  flight, so when a worker dies (``BrokenProcessPool``: a crashed SUMO, a killed
  process) the episodes it may have been running are known; they are run again one
  at a time in a fresh pool, which tells the culprit, recorded as failed, from the
  innocent.
- ``ray``: the same function as Ray tasks (``ray.init(address=...)``, or a local Ray
  with ``workers`` CPUs); a task whose worker dies is recorded as failed.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from .episode import failed_record, run_spec
from .plan import EpisodeSpec

Emit = Callable[[dict[str, Any]], None]


class BackendError(RuntimeError):
    """A backend that cannot run here (e.g. the ``ray`` extra is not installed)."""


class Backend(Protocol):
    """Runs episode specs and emits each record as it finishes."""

    def run(self, specs: Sequence[EpisodeSpec], emit: Emit) -> None:
        """Run every spec; ``emit`` is called in this process once per spec."""
        ...


# -- local process pool ---------------------------------------------------------------
_DEAD_WORKER = "worker process died while running this episode (BrokenProcessPool): {}"


def _init_worker() -> None:
    # Ctrl-C goes to the whole process group: the parent handles it and ends the
    # workers, which must not die half-way through writing anything.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _context() -> multiprocessing.context.BaseContext:
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        # Imported once in the fork server, so a new worker starts in milliseconds.
        context.set_forkserver_preload(["sumo_branch.study.episode", "sumo_branch.cosim"])
        return context
    return multiprocessing.get_context("spawn")


class ProcessBackend:
    """A local process pool, one libsumo per worker process.

    Args:
        workers: number of worker processes (each runs one episode at a time).
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise BackendError(f"--workers must be at least 1, got {workers}")
        self.workers = workers

    def run(self, specs: Sequence[EpisodeSpec], emit: Emit) -> None:
        """Run every spec; see the module docstring for dead workers."""
        queue = deque(specs)
        isolated: deque[EpisodeSpec] = deque()
        while queue:
            suspects, error = self._pass(queue, min(self.workers, len(queue)), emit)
            if len(suspects) == 1:
                emit(failed_record(suspects[0], _DEAD_WORKER.format(error)))
            else:
                isolated.extend(suspects)
        while isolated:  # one at a time: a crash now names its episode
            suspects, error = self._pass(isolated, 1, emit)
            for spec in suspects:
                emit(failed_record(spec, _DEAD_WORKER.format(error)))

    def _pass(
        self, queue: deque[EpisodeSpec], workers: int, emit: Emit
    ) -> tuple[list[EpisodeSpec], str]:
        """Run from ``queue`` until it is empty or the pool breaks.

        Returns:
            The specs in flight when the pool broke (empty if it did not), and why.
        """
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=_context(), initializer=_init_worker
        )
        running: dict[Future[dict[str, Any]], EpisodeSpec] = {}
        try:
            while queue or running:
                while queue and len(running) < workers:
                    spec = queue.popleft()
                    try:
                        running[pool.submit(run_spec, spec)] = spec
                    except BrokenProcessPool as err:  # a worker died since the last wait
                        queue.appendleft(spec)  # it never ran: not a suspect
                        return list(running.values()), str(err)
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                broken: str | None = None
                for future in done:
                    spec = running.pop(future)
                    try:
                        record = future.result()
                    except BrokenProcessPool as err:
                        broken = str(err)
                        running[future] = spec  # still a suspect
                        continue
                    except Exception as err:  # e.g. a spec that cannot be sent
                        record = failed_record(spec, f"{type(err).__name__}: {err}")
                    emit(record)
                if broken is not None:
                    return list(running.values()), broken
        except BaseException:
            _terminate(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return [], ""


def _terminate(pool: ProcessPoolExecutor) -> None:
    """End this pool's worker processes now (after Ctrl-C): their episodes are lost
    and run again next time, everything finished is already on disk."""
    processes = getattr(pool, "_processes", None) or {}
    for process in list(processes.values()):
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


# -- Ray -------------------------------------------------------------------------------
class RayBackend:
    """Ray tasks: a Ray cluster (``address``) or a local Ray with ``workers`` CPUs.

    Every node needs ``sumo_branch`` installed and the scenario files at the same paths
    (e.g. the repository checked out at the same place).

    Args:
        workers: at most this many episodes in flight (local Ray: its CPUs).
        address: Ray address (``auto``, ``ray://host:10001``); ``None`` starts a local Ray.
    """

    def __init__(self, workers: int | None, address: str | None) -> None:
        if workers is not None and workers < 1:
            raise BackendError(f"--workers must be at least 1, got {workers}")
        self.workers = workers
        self.address = address
        self._import_ray()  # a missing extra fails before anything is written

    @staticmethod
    def _import_ray() -> Any:
        try:
            import ray
        except ImportError as err:
            raise BackendError(
                "the ray backend needs Ray: pip install 'sumo_branch[ray]' "
                f"(or pip install 'ray>=2.9') ({err})"
            ) from None
        return ray

    def run(self, specs: Sequence[EpisodeSpec], emit: Emit) -> None:
        """Run every spec as a Ray task."""
        ray = self._import_ray()
        started_here = not ray.is_initialized()
        if started_here:
            if self.address is None:
                ray.init(num_cpus=self.workers, include_dashboard=False)
            else:
                ray.init(address=self.address)
        task = ray.remote(num_cpus=1, max_retries=0)(run_spec)
        limit = self.workers or len(specs)
        queue = deque(specs)
        pending: dict[Any, EpisodeSpec] = {}
        try:
            while queue or pending:
                while queue and len(pending) < limit:
                    spec = queue.popleft()
                    pending[task.remote(spec)] = spec
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    spec = pending.pop(ref)
                    try:
                        record = ray.get(ref)
                    except ray.exceptions.RayError as err:  # a dead worker, a lost node
                        record = failed_record(spec, f"{type(err).__name__}: {err}")
                    emit(record)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            if started_here:
                ray.shutdown()


#: The backends by name (``--backend``).
BACKENDS: dict[str, Callable[[int | None, str | None], Backend]] = {
    "process": lambda workers, address: ProcessBackend(workers or 1),
    "ray": lambda workers, address: RayBackend(workers, address),
}


def make_backend(name: str, workers: int | None, address: str | None = None) -> Backend:
    """The backend ``name`` (``process`` or ``ray``).

    Raises:
        KeyError: unknown name (the message lists the known ones).
        BackendError: ``--address`` given to a backend that has none.
    """
    if name not in BACKENDS:
        raise KeyError(f"unknown backend '{name}' (known: {', '.join(sorted(BACKENDS))})")
    if address is not None and name != "ray":
        raise BackendError("--address is for --backend ray")
    return BACKENDS[name](workers, address)
