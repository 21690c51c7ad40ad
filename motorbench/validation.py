"""Everything checked before any work starts: the one validation entry point of every command.

``validate_scenario(scenario, labels)`` runs after the schema (``scenario.load_scenario`` /
``Scenario.with_overrides``) has accepted the config: it builds each selected controller once with the
scenario's context, which checks its type and its params (what only the controller class can check). Checks that
concern a whole scenario (such as an estimate of the memory its matrices and series need) belong here too, so
that ``run``, ``sweep``, ``sweep-order`` and ``validate`` all refuse the same inputs before writing anything.

A ``Validator`` remembers what it has built: a controller whose type, params and context are the same as one
already validated (the grid points of a sweep that do not change it, several configs sharing a controller) is
not built again. ``load_configs`` is the config side of ``run`` and ``validate`` (files, ``--set``, names,
``--only``, seeds). Nothing here imports pandas or matplotlib: ``motorbench validate`` loads neither.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

from .controllers import build_controller
from .errors import ConfigError, ControllerNotFound, ParameterError
from .factory import build_context, deterministic_load
from .memory import check_memory
from .options import SeedSpec, apply_overrides, seed_spec
from .scenario import Scenario, load_scenario

__all__ = ["Validator", "load_configs", "validate_scenario"]


class Validator:
    """Validates scenarios; each distinct (controller, context) is built once per ``Validator``."""

    def __init__(self) -> None:
        self._seen: set[str] = set()

    def __call__(self, scenario: Scenario, labels: Sequence[str] | None = None) -> None:
        """Build each controller of ``scenario`` (or only ``labels``) once: errors name the file and
        ``controllers[i]`` (the index in the file). First, before anything is built, a task whose matrices or
        series would not fit in memory is refused (``memory.check_memory``). The signal files of
        ``reference.add`` / ``load_torque.add`` are read here too (a bad file is one line naming it and the key)."""
        check_memory(scenario, labels)
        context = build_context(scenario)
        deterministic_load(scenario)
        for index, spec in enumerate(scenario.controllers):
            if labels is not None and spec.label not in labels:
                continue
            params = spec.params_dict()
            # the context's repr names every field with exact float reprs (frozen dataclasses)
            key = json.dumps({"type": spec.type, "label": spec.label, "params": params, "context": repr(context)},
                             sort_keys=True, default=repr)
            if key in self._seen:
                continue
            try:
                build_controller(spec.type, context, label=spec.label, params=params)
            except ControllerNotFound as exc:
                raise ControllerNotFound(exc.detail, file=scenario.source, key=f"controllers[{index}].type") from None
            except ParameterError as exc:
                raise ParameterError(f"{scenario.source}: controllers[{index}].params: {exc}") from None
            self._seen.add(key)


def validate_scenario(scenario: Scenario, labels: Sequence[str] | None = None) -> None:
    """Validate one scenario (``Validator`` without memory across calls)."""
    Validator()(scenario, labels)


def load_configs(configs: Sequence[str | os.PathLike[str]], *, seeds: SeedSpec | Sequence[int] | None = None,
                 only: Sequence[str] | None = None, overrides: Mapping[str, Any] | None = None) -> list[Scenario]:
    """Load, validate and prepare every config (``--set`` values and seeds applied, ``only`` selected); raise on
    the first error. A scenario with none of the ``only`` labels is left out; a label no scenario has is an error."""
    if not configs:
        raise ConfigError("no config files given")
    spec, validate = seed_spec(seeds), Validator()
    loaded: list[Scenario] = []
    names: dict[str, str] = {}
    for path in configs:
        scenario = apply_overrides(load_scenario(os.fspath(path)), overrides)
        if scenario.name.startswith("."):
            raise ConfigError("must not start with '.' (reserved for internal folders of the results directory)",
                              file=scenario.source, key="name")
        if scenario.name in names:
            raise ConfigError(f"duplicate scenario name {scenario.name!r} (also in {names[scenario.name]}); each "
                              "scenario writes the folder OUT/<name>", file=scenario.source, key="name")
        names[scenario.name] = scenario.source
        loaded.append(scenario)
    known = {label for s in loaded for label in s.labels}
    missing = [label for label in dict.fromkeys(only or ()) if label not in known]
    if missing:
        raise ConfigError(f"--only: unknown controller label {missing[0]!r}; labels: {', '.join(sorted(known))}")
    out: list[Scenario] = []
    for scenario in loaded:
        labels = [label for label in scenario.labels if not only or label in only]
        if labels:
            validate(scenario, labels)
            scenario = spec.apply(scenario)
            out.append(scenario.select(labels) if len(labels) != len(scenario.labels) else scenario)
    return out
