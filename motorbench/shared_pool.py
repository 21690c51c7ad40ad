"""One executor for two clients: a command's pipeline and side work that runs on the same workers meanwhile.

``motorbench reproduce`` runs the held-out refit (``heldout.HeldoutRun``'s jobs) beside the pipeline's tasks and
plot jobs, so neither waits for the other and no worker idles while work is left. :class:`SharedExecutor` wraps
an executor (``executors.Executor``); the pipeline uses it as its ``engine``. Its ``map_unordered`` submits the
side jobs first (they are the longest chains), then the pipeline's items; each outcome goes to its own client's
``then`` with the client's own index (the pipeline indexes its units by it), and only the pipeline's outcomes
are yielded. Both clients' follow-up jobs join the same queue.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any

from .executors import Executor, Outcome

__all__ = ["SharedExecutor", "call_pair"]

SIDE, MAIN = 0, 1


def call_pair(pair: tuple[Callable[[Any], Any], Any]) -> Any:
    """What a worker runs for either client: ``fn(item)`` (both top-level and picklable)."""
    fn, item = pair
    return fn(item)


class SharedExecutor:
    """``engine`` shared by the caller's pipeline and side work: ``side_jobs`` (run by ``side_fn``) are started
    with the first ``map_unordered`` call and ``side_then(outcome)`` returns each finished side job's follow-ups."""

    def __init__(self, engine: Executor, *, side_jobs: Iterable[Any], side_fn: Callable[[Any], Any],
                 side_then: Callable[[Outcome[Any, Any]], Iterable[Any]]) -> None:
        self.engine = engine
        self.name = engine.name
        self.workers = getattr(engine, "workers", None)
        self.local = getattr(engine, "local", True)
        self._side: list[Any] = list(side_jobs)
        self._side_fn, self._side_then = side_fn, side_then
        self._started = False

    def add_side_jobs(self, jobs: Iterable[Any]) -> None:
        """More side jobs, started with the others (after them) by the first ``map_unordered`` call."""
        if self._started:
            raise RuntimeError("side jobs are added before the shared executor starts")
        self._side += list(jobs)

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any], *, describe: Callable[[Any], str] = str,
                      then: Callable[[Outcome[Any, Any]], Iterable[Any]] | None = None) -> Iterator[Outcome[Any, Any]]:
        owner: list[tuple[int, int]] = []  # queue index -> (client, the client's own index)
        count = [0, 0]
        fns = (self._side_fn, fn)

        def enqueue(client: int, new: Iterable[Any]) -> list[tuple[Callable[[Any], Any], Any]]:
            pairs = []
            for item in new:
                owner.append((client, count[client]))
                count[client] += 1
                pairs.append((fns[client], item))
            return pairs

        side, self._side, self._started = self._side, [], True  # started once, by the first call
        queue = enqueue(SIDE, side) + enqueue(MAIN, items)

        def routed(outcome: Outcome[Any, Any]) -> tuple[int, Outcome[Any, Any]]:
            client, index = owner[outcome.index]
            return client, Outcome(index, outcome.item[1], outcome.result, outcome.error)

        def combined(outcome: Outcome[Any, Any]) -> list[tuple[Callable[[Any], Any], Any]]:
            client, own = routed(outcome)
            follow = self._side_then(own) if client == SIDE else (then(own) if then is not None else ())
            return enqueue(client, follow)

        def described(pair: tuple[Callable[[Any], Any], Any]) -> str:
            return describe(pair[1]) if pair[0] is fn else str(pair[1])

        for outcome in self.engine.map_unordered(call_pair, queue, describe=described, then=combined):
            client, own = routed(outcome)
            if client == MAIN:
                yield own

    def close(self) -> None:
        self.engine.close()

    def __enter__(self) -> SharedExecutor:
        self.engine.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.engine.__exit__(*exc)
