"""A per-process cache of the last few values by key, for the inputs a fit's evaluations share.

A fit varies only gains or filter tunings, so its hundreds of evaluations run on the same seeded signals, plant
model and initial state (keyed by ``factory.plant_key``); the box QP's tail and run factors are shared by the QPs
of a process with the same Hessian. :class:`Recent` keeps the most recently used few, so memory stays bounded in a
long-lived worker that runs many scenarios.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

__all__ = ["Recent"]

V = TypeVar("V")


class Recent(Generic[V]):
    """The values of the last ``size`` keys used; :meth:`get` makes a missing one with ``make()``."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self.size = size
        self._values: dict[Hashable, V] = {}

    def get(self, key: Hashable, make: Callable[[], V]) -> V:
        value = self._values.pop(key) if key in self._values else make()
        self._values[key] = value  # most recently used last
        while len(self._values) > self.size:
            del self._values[next(iter(self._values))]
        return value

    def __len__(self) -> int:
        return len(self._values)
