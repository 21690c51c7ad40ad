"""Executors: run one top-level function over many picklable items and yield each outcome as it completes.

The protocol is deliberately small so that any backend (a process pool, Dask, a batch queue) fits::

    with make_executor("process", workers=4) as ex:
        for outcome in ex.map_unordered(run_task, tasks, describe=lambda t: t.key):
            outcome.index, outcome.item, outcome.ok, outcome.result, outcome.error

* ``fn`` is a plain top-level function (importable by name) and every item is picklable.
* Outcomes arrive in completion order; ``outcome.index`` is the item's position in ``items``, so the caller
  can assemble results in a deterministic order whatever the number of workers.
* ``then`` (optional) is called in the caller's process with each outcome before it is yielded; the items it
  returns are run too, after the ones given (their indices continue ``items``). This is how work that depends
  on finished tasks (the plots of a folder whose tasks are done) joins the same pool while other tasks run.
* A task never raises out of ``map_unordered``: an exception inside ``fn`` becomes ``outcome.error``, a
  :class:`TaskError` (picklable; it carries the exception's type name, message and formatted traceback),
  because arbitrary exceptions do not always survive pickling. Only ``KeyboardInterrupt``/``SystemExit`` in
  the caller's process stop the iteration; closing the iterator early (``break``, Ctrl-C) stops the workers.
* Workers wrap the call in :func:`call_safely`, which returns ``("ok", result)`` or ``("error", TaskError)``.
  A new backend only has to submit ``call_safely(fn, item)`` and map its own failure modes to ``TaskError``.

Backends here:

* :class:`InlineExecutor`: in the calling process, one item after the other (tests, ``--workers 1``, debugging
  with pdb).
* :class:`ProcessExecutor`: ``concurrent.futures.ProcessPoolExecutor`` with the ``forkserver`` start method
  on POSIX (``spawn`` elsewhere). ``fork`` is not used: the parent runs threads (the pool's manager thread,
  rich's refresh thread) and forking a multi-threaded process can deadlock the child. ``forkserver`` preloads
  ``motorbench.closed_loop`` once in the server, so a fresh worker costs a fork instead of re-importing
  numpy/scipy/pandas (measured on 2 cores, 8 short tasks on 2 workers: 0.43 s with a running forkserver,
  1.5 s including the server's start, 0.46 s with ``fork``, 3.9 s with ``spawn``). Workers ignore SIGINT;
  the parent terminates them on Ctrl-C.
  A worker that dies outright (segfault in a native solver, ``os._exit``, the OOM killer) breaks a plain pool
  for every pending item (``BrokenProcessPool``). This executor keeps at most ``workers`` items in flight, so
  after a break only those can be to blame: it reruns each of them alone in a fresh child process (results
  are identical, the tasks are seeded), records the one(s) that die again as
  ``TaskError("worker process died (exit code -11) while running MPC_p@seed0")`` and continues with the
  remaining items on a fresh pool.

* :class:`DaskExecutor`: Dask distributed (the optional extra ``pip install motorbench[dask]``, imported only
  when used). Without an address it starts a ``LocalCluster`` of ``workers`` single-threaded worker processes on
  the loopback interface (127.0.0.1, no dashboard); with ``address`` (``--scheduler tcp://host:8786``) it
  connects to a running scheduler and uses that cluster's workers, which need motorbench (and any plugin
  controllers) installed (docs/cluster.md). Each item is one Dask task running ``call_safely(fn, item)``; a task
  whose worker dies is retried by Dask on another worker (``distributed.scheduler.allowed-failures``, 3 by
  default) and then reported as ``TaskError(kind="died")``. Closing the iterator early cancels the pending tasks.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ALL_COMPLETED, FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeAlias, TypeVar

from .errors import ParameterError
from .pool_start import FIGURE_PRELOAD, PRELOAD, default_context, warm_up

if TYPE_CHECKING:
    from .pool_start import MPContext

__all__ = [
    "EXECUTORS",
    "DaskExecutor",
    "Executor",
    "FIGURE_PRELOAD",
    "InlineExecutor",
    "Outcome",
    "PRELOAD",
    "ProcessExecutor",
    "TaskError",
    "available_executors",
    "call_safely",
    "default_context",
    "make_executor",
    "warm_up",
]

T = TypeVar("T")
R = TypeVar("R")

class TaskError(Exception):
    """Why one item failed: an exception inside ``fn`` (``kind='exception'``) or a dead worker (``'died'``).

    Picklable by construction (only strings and an int), so it crosses process boundaries unchanged.
    ``str(error)`` is one line: ``"ValueError: boom"`` or
    ``"worker process died (exit code -11, SIGSEGV) while running X"``.
    """

    def __init__(self, message: str, *, kind: str = "exception", type_name: str = "", details: str = "",
                 exit_code: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.kind = kind
        self.type_name = type_name
        self.details = details  # formatted traceback (may be empty)
        self.exit_code = exit_code

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild_task_error, (self.message, self.kind, self.type_name, self.details, self.exit_code))

    def __str__(self) -> str:
        if self.kind == "exception" and self.type_name:
            return f"{self.type_name}: {self.message}"
        return self.message

    @classmethod
    def from_exception(cls, exc: BaseException) -> TaskError:
        if isinstance(exc, TaskError):
            return exc
        message = " ".join(str(exc).split()) or "(no message)"
        details = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        return cls(message, kind="exception", type_name=type(exc).__name__, details=details)

    @classmethod
    def died(cls, description: str, exit_code: int | None) -> TaskError:
        code = "unknown exit code" if exit_code is None else f"exit code {exit_code}"
        name = _signal_name(exit_code)
        code += f", {name}" if name else ""
        return cls(f"worker process died ({code}) while running {description}", kind="died",
                   exit_code=exit_code)


def _rebuild_task_error(message: str, kind: str, type_name: str, details: str,
                        exit_code: int | None) -> TaskError:
    return TaskError(message, kind=kind, type_name=type_name, details=details, exit_code=exit_code)


def _signal_name(exit_code: int | None) -> str:
    if exit_code is None or exit_code >= 0:
        return ""
    try:
        return signal.Signals(-exit_code).name
    except ValueError:
        return ""


@dataclass
class Outcome(Generic[T, R]):
    """One finished item: its position in the input, the item, and either its result or its error."""

    index: int
    item: T
    result: R | None = None
    error: TaskError | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def call_safely(fn: Callable[[T], R], item: T) -> tuple[str, Any]:
    """What a worker runs: ``("ok", fn(item))`` or ``("error", TaskError)``; never raises an ``Exception``."""
    try:
        return "ok", fn(item)
    except Exception as exc:  # noqa: BLE001 - every task failure is reported, not raised
        return "error", TaskError.from_exception(exc)


def _outcome(index: int, item: Any, payload: tuple[str, Any]) -> Outcome[Any, Any]:
    status, value = payload
    if status == "ok":
        return Outcome(index, item, result=value)
    return Outcome(index, item, error=value if isinstance(value, TaskError) else TaskError(str(value)))


#: ``then`` of ``map_unordered``: outcome -> further items to run.
Then: TypeAlias = Callable[[Outcome[T, R]], Iterable[T]]


class Executor(Protocol):
    """Runs ``fn`` over ``items`` and yields an :class:`Outcome` per item, in completion order."""

    name: str

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T], *, describe: Callable[[T], str] = str,
                      then: Then[T, R] | None = None) -> Iterator[Outcome[T, R]]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc: object) -> None: ...


class _Base:
    name = "base"

    def close(self) -> None:
        """Release resources (the pools here live only inside ``map_unordered``)."""

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InlineExecutor(_Base):
    """Runs every item in the calling process, in order; exceptions become outcomes as elsewhere."""

    name = "inline"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = 1

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T], *, describe: Callable[[T], str] = str,
                      then: Then[T, R] | None = None) -> Iterator[Outcome[T, R]]:
        queue = list(items)
        index = 0
        while index < len(queue):
            outcome: Outcome[T, R] = _outcome(index, queue[index], call_safely(fn, queue[index]))
            index += 1
            if then is not None:
                queue.extend(then(outcome))
            yield outcome


def _init_worker(sys_path: Sequence[str]) -> None:
    """Worker start-up: the parent's import path (for ``module:Class`` plugins) and SIGINT ignored."""
    for entry in reversed(list(sys_path)):
        if entry not in sys.path:
            sys.path.insert(0, entry)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _isolated_main(conn: multiprocessing.connection.Connection, fn: Callable[[Any], Any], item: Any,
                   sys_path: Sequence[str]) -> None:
    _init_worker(sys_path)
    payload = call_safely(fn, item)
    try:
        conn.send(payload)
    except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
        conn.send(("error", TaskError.from_exception(exc)))
    conn.close()


class ProcessExecutor(_Base):
    """A process pool that survives dead workers; see the module docstring."""

    name = "process"

    def __init__(self, workers: int | None = None, *,
                 mp_context: MPContext | None = None) -> None:
        if workers is not None and workers < 1:
            raise ParameterError(f"workers: must be an integer >= 1, got {workers!r}")
        self.workers = workers or os.cpu_count() or 1
        self.mp_context = mp_context

    def _context(self) -> MPContext:
        if self.mp_context is None:
            self.mp_context = default_context()
        return self.mp_context

    def _pool(self, size: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=size, mp_context=self._context(), initializer=_init_worker,
                                   initargs=(list(sys.path),))

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T], *, describe: Callable[[T], str] = str,
                      then: Then[T, R] | None = None) -> Iterator[Outcome[T, R]]:
        queue = list(items)
        todo: deque[int] = deque(range(len(queue)))

        def emit(outcome: Outcome[Any, Any]) -> Outcome[Any, Any]:
            if then is not None:
                for item in then(outcome):
                    queue.append(item)
                    todo.append(len(queue) - 1)
            return outcome

        while todo:
            suspects: list[int] = []
            emitted = 0
            for outcome in self._run_pool(fn, queue, todo, suspects, grows=then is not None):
                emitted += 1
                yield emit(outcome)
            if not emitted and not suspects:
                raise RuntimeError("the process pool broke before it could run any task")
            for index in sorted(suspects):  # the pool broke: find the culprit(s) one at a time
                yield emit(self._run_isolated(fn, index, queue[index], describe))

    def _run_pool(self, fn: Callable[[Any], Any], items: list[Any], todo: deque[int],
                  suspects: list[int], *, grows: bool = False) -> Iterator[Outcome[Any, Any]]:
        """Run items from ``todo`` until it is empty or the pool breaks (then the in-flight ones go to
        ``suspects``). At most ``queue_depth`` items per worker are in flight, so only those can be to blame for
        a break; the queued ones keep the workers busy while the caller handles an outcome (writes results,
        submits plot jobs). With ``grows`` (items may join while it runs) the pool has every worker."""
        size = self.workers if grows else min(self.workers, len(todo))
        pool = self._pool(size)
        depth = size * self.queue_depth
        running: dict[Future[Any], int] = {}
        clean = stuck = broken = False
        done: set[Future[Any]] | None = None
        try:
            while (todo or running) and not broken:
                broken = self._fill(pool, fn, items, todo, running, depth)
                if not running:
                    break
                done = self._wait(pool, running, FIRST_COMPLETED)
                if done is None:  # stuck: see _wait
                    stuck = True
                    break
                finished = []
                for future in sorted(done, key=running.__getitem__):
                    index = running.pop(future)
                    outcome = self._collect(future, index, items[index])
                    if outcome is None:
                        broken = True
                        suspects.append(index)
                    else:
                        finished.append(outcome)
                if not broken:  # keep the workers busy while the caller handles the outcomes
                    broken = self._fill(pool, fn, items, todo, running, depth)
                yield from finished
            if running and not stuck:  # the pool broke: the others in flight fail too, unless they finished
                done = self._wait(pool, running, ALL_COMPLETED)
                stuck = done is None
            if running:
                done = done or set()
                for future, index in sorted(running.items(), key=lambda kv: kv[1]):
                    outcome = self._collect(future, index, items[index]) if future in done else None
                    if outcome is None:
                        suspects.append(index)
                    else:
                        yield outcome
                running.clear()
            clean = not stuck and not broken
        finally:
            if clean:
                pool.shutdown(wait=True)
            else:  # broken, interrupted (Ctrl-C, generator closed) or stuck: do not wait for the pool's thread
                _terminate(pool)

    #: Items in flight per worker: 2 keeps a worker's next task queued while the caller is busy with an outcome.
    queue_depth = 2

    #: Seconds between checks for dead workers while waiting, and how long a dead worker may go unnoticed by
    #: the pool before the pool is considered stuck.
    poll_interval = 0.5
    stall_grace = 3.0

    def _wait(self, pool: ProcessPoolExecutor, running: dict[Future[Any], int],
              return_when: str) -> set[Future[Any]] | None:
        """``concurrent.futures.wait`` that notices a stuck pool and returns None then.

        A worker that dies while sending its result leaves the pool's manager thread blocked on the rest of
        the message: the pool never reports the death and its futures never finish. If a worker has been dead
        for ``stall_grace`` seconds without the futures completing, the pool is stuck; the caller terminates
        it and treats every item in flight as a suspect.
        """
        dead_since: float | None = None
        while True:
            done, not_done = wait(running, timeout=self.poll_interval, return_when=return_when)
            if (done and return_when == FIRST_COMPLETED) or not not_done:
                return done
            if any(p.exitcode is not None for p in list((getattr(pool, "_processes", None) or {}).values())):
                dead_since = dead_since if dead_since is not None else time.monotonic()
                if time.monotonic() - dead_since > self.stall_grace:
                    return None

    @staticmethod
    def _fill(pool: ProcessPoolExecutor, fn: Callable[[Any], Any], items: list[Any], todo: deque[int],
              running: dict[Future[Any], int], size: int) -> bool:
        """Submit items until ``size`` are in flight; True if the pool turned out to be broken."""
        while todo and len(running) < size:
            index = todo.popleft()
            try:
                running[pool.submit(call_safely, fn, items[index])] = index
            except BrokenProcessPool:
                todo.appendleft(index)
                return True
        return False

    @staticmethod
    def _collect(future: Future[Any], index: int, item: Any) -> Outcome[Any, Any] | None:
        """The outcome of a finished future; ``None`` if the pool broke under it."""
        exc = future.exception()
        if isinstance(exc, BrokenProcessPool):
            return None
        if exc is not None:  # e.g. the item or the result could not be pickled
            return Outcome(index, item, error=TaskError.from_exception(exc))
        return _outcome(index, item, future.result())

    def _run_isolated(self, fn: Callable[[Any], Any], index: int, item: Any,
                      describe: Callable[[Any], str]) -> Outcome[Any, Any]:
        """Run one item alone in a fresh child process; a death is blamed on this item with its exit code."""
        ctx = self._context()
        receiver, sender = ctx.Pipe(duplex=False)
        process = ctx.Process(target=_isolated_main, args=(sender, fn, item, list(sys.path)), daemon=True)
        process.start()
        sender.close()
        payload: tuple[str, Any] | None = None
        try:
            multiprocessing.connection.wait([receiver, process.sentinel])
            try:
                payload = receiver.recv()
            except (EOFError, OSError):  # died before or while sending its result
                payload = None
            process.join()
        finally:
            receiver.close()
            if process.is_alive():  # interrupted while waiting
                process.terminate()
                process.join()
        if payload is None:
            return Outcome(index, item, error=TaskError.died(describe(item), process.exitcode))
        return _outcome(index, item, payload)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Shut a pool down without waiting for its running tasks (their workers are killed).

    Also the only safe end of a broken pool: ``shutdown(wait=True)`` joins the pool's manager thread, which (CPython
    3.11) kills only the workers it knew when the break began; a worker that ``submit`` was starting just then (it
    starts them on demand, holding the pool's lock, which the manager thread then waits for) is added after that,
    never told to stop, and joined forever (``test_a_worker_started_while_the_pool_breaks_does_not_hang``). Killing
    every worker in ``_processes`` here (complete by then: workers are started only in ``submit``) ends that join.

    CPython < 3.14 has no public API for this, so this reaches into the pool: ``shutdown()`` drops
    ``_processes``, hence they are taken first. A worker killed while it was sending its result leaves the
    pool's manager thread blocked reading the rest of that message, and the interpreter joins that thread at
    exit (a hang seen with 1.6 MB results). Once the workers are dead, the only other writer of the result
    pipe is the parent's own copy of its write end; closing it gives the manager thread EOF.
    """
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    processes = list((getattr(pool, "_processes", None) or {}).values())
    result_queue = getattr(pool, "_result_queue", None)
    if callable(terminate):
        terminate()
    else:
        for process in processes:
            if process.is_alive():
                process.terminate()
    for process in processes:
        process.join(timeout=5)
    pool.shutdown(wait=False, cancel_futures=True)
    writer = getattr(result_queue, "_writer", None)
    if writer is not None:
        with contextlib.suppress(OSError):
            writer.close()


def _call_with_path(fn: Callable[[T], R], item: T, sys_path: Sequence[str] | None) -> tuple[str, Any]:
    """What a Dask worker runs: the client's import path first (local clusters only), then ``call_safely``."""
    if sys_path:
        for entry in reversed(list(sys_path)):
            if entry not in sys.path:
                sys.path.insert(0, entry)
    return call_safely(fn, item)


class DaskExecutor(_Base):
    """Dask distributed: a LocalCluster on loopback, or an existing scheduler at ``address``.

    ``workers`` is the number of LocalCluster worker processes (default: the number of cores); it is not allowed
    with ``address`` (the cluster brings its own workers; ``self.workers`` is then their number when connected).
    The cluster is started (or the scheduler connected) on entering the ``with`` block or on the first
    :meth:`map_unordered`, and closed by :meth:`close`.
    """

    name = "dask"
    #: Seconds to wait for a scheduler at ``address`` (and for LocalCluster workers to come up).
    connect_timeout = 30.0

    def __init__(self, *, address: str | None = None, workers: int | None = None) -> None:
        if importlib.util.find_spec("distributed") is None:
            raise ParameterError(
                "--executor: 'dask' needs the optional dependency dask.distributed, which is not installed: "
                "pip install 'motorbench[dask]'"
            )
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise ParameterError(f"--workers: must be an integer >= 1, got {workers!r}")
        if address is not None and workers is not None:
            raise ParameterError(
                "--workers: not allowed with --scheduler (the cluster's own workers run the tasks; "
                "--workers sets the size of the local cluster started without --scheduler)"
            )
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ParameterError(f"--scheduler: must be a scheduler address such as tcp://host:8786, got {address!r}")
        self.address = address.strip() if address is not None else None
        self.workers: int | None = (workers or os.cpu_count() or 1) if address is None else None
        self._client: Any = None
        self._cluster: Any = None

    @property
    def local(self) -> bool:
        return self.address is None

    def __enter__(self) -> DaskExecutor:
        self.start()
        return self

    def start(self) -> Any:
        """Start the LocalCluster or connect to the scheduler (once); returns the ``distributed.Client``."""
        if self._client is not None:
            return self._client
        from distributed import Client, LocalCluster

        if self.local:
            self._cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                # no dashboard; the scheduler's plain HTTP endpoint (health, metrics) on a free loopback port
                # rather than on the well-known 8787 another user of the machine may hold
                scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.ERROR,
            )
            self._client = Client(self._cluster, timeout=self.connect_timeout)
            self._client.wait_for_workers(self.workers, timeout=self.connect_timeout)
        else:
            try:
                self._client = Client(self.address, timeout=self.connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ParameterError(
                    f"--scheduler: cannot connect to {self.address!r}: {' '.join(str(exc).split())}"
                ) from None
            self.workers = len(self._client.scheduler_info().get("workers", {})) or None
        return self._client

    def close(self) -> None:
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        with contextlib.suppress(Exception):
            if client is not None:
                client.close()
        with contextlib.suppress(Exception):
            if cluster is not None:
                cluster.close()

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T], *, describe: Callable[[T], str] = str,
                      then: Then[T, R] | None = None) -> Iterator[Outcome[T, R]]:
        from distributed import as_completed

        client = self.start()
        queue = list(items)
        sys_path = list(sys.path) if self.local else None  # a remote machine has its own installation
        token = os.urandom(4).hex()
        futures: dict[Any, int] = {}

        def submit(index: int) -> Any:
            key = "-".join(["motorbench", token, str(index), *describe(queue[index]).split()])
            future = client.submit(_call_with_path, fn, queue[index], sys_path, key=key, pure=False)
            futures[future] = index
            return future

        pending = as_completed([submit(index) for index in range(len(queue))])
        try:
            for future in pending:
                index = futures.pop(future)
                outcome: Outcome[T, R] = self._collect(future, index, queue[index], describe)
                future.release()
                if then is not None:
                    for item in then(outcome):
                        queue.append(item)
                        pending.add(submit(len(queue) - 1))
                yield outcome
        finally:
            if futures:  # closed early (break, Ctrl-C, an error in the caller): stop what is still pending
                with contextlib.suppress(Exception):
                    client.cancel(list(futures))

    @staticmethod
    def _collect(future: Any, index: int, item: Any, describe: Callable[[Any], str]) -> Outcome[Any, Any]:
        if future.status == "finished":
            return _outcome(index, item, future.result())
        if future.status == "cancelled":
            return Outcome(index, item, error=TaskError(f"cancelled while running {describe(item)}"))
        exc = future.exception()
        if type(exc).__name__ == "KilledWorker":
            return Outcome(index, item, error=TaskError(
                f"worker process died while running {describe(item)} (Dask gave up after the task's workers "
                "died repeatedly)", kind="died"))
        return Outcome(index, item, error=TaskError.from_exception(exc))


#: Executor name -> factory ``(workers=..., scheduler=...) -> Executor``.
EXECUTORS: dict[str, Callable[..., Any]] = {
    "process": lambda *, workers=None, scheduler=None: ProcessExecutor(workers),
    "inline": lambda *, workers=None, scheduler=None: InlineExecutor(workers),
}


def available_executors() -> list[str]:
    """The executor names usable now (``dask`` only once ``DaskExecutor`` exists in this module)."""
    names = list(EXECUTORS)
    if "dask" not in names and globals().get("DaskExecutor") is not None:
        names.append("dask")
    return names


def make_executor(name: str, *, workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor called ``name`` (process, inline, dask); ParameterError if unknown or unavailable."""
    if name in EXECUTORS:
        return EXECUTORS[name](workers=workers, scheduler=scheduler)
    if name == "dask":
        cls = globals().get("DaskExecutor")
        if cls is None:
            raise ParameterError(
                "--executor: 'dask' is not available in this version of motorbench (no DaskExecutor yet); "
                f"allowed: {', '.join(available_executors())}"
            )
        return cls(address=scheduler, workers=workers)
    allowed = ", ".join(dict.fromkeys([*available_executors(), "dask"]))
    raise ParameterError(f"--executor: must be one of {allowed}, got {name!r}")
