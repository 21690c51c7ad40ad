"""A per-process cache of the last few values by key, for the inputs a fit's evaluations share.

A fit varies only gains or filter tunings, so its hundreds of evaluations run on the same seeded signals, plant
model and initial state; these depend on the scenario without its controllers and on the seed
(:func:`plant_key`). :class:`Recent` keeps the most recently used few, so memory stays bounded in a long-lived
worker that runs many scenarios.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

from .results import jsonable
from .scenario import Scenario

__all__ = ["Recent", "plant_key"]

V = TypeVar("V")


def plant_key(scenario: Scenario, seed: int) -> tuple[str, int]:
    """What a closed loop's signals, plant and initial state depend on: the resolved scenario without its
    controllers, and the seed."""
    data = {k: v for k, v in scenario.to_dict().items() if k != "controllers"}
    return json.dumps(jsonable(data), sort_keys=True), seed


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
