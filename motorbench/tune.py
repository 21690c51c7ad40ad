"""``motorbench tune``: minimise an objective built from run metrics over named scenario keys, within bounds.

The objective is a weighted sum of metrics, each optionally raised to a power, averaged over every (scenario,
seed) pair: ``"iae + 0.05*du_l2"``, ``"nrmse^2*1e4 + u_l2^2"``. Any column of metrics.csv may appear
(docs/architecture.md). The parameters are dotted scenario keys (as ``--set`` takes them) with a box,
``controllers.PID.params.kp=0.1:20``; a box with a positive lower bound is searched in log space. The search is
calibration.py's fitting core (``calibration.minimise``, Nelder-Mead); every evaluation runs the closed loops
exactly as ``motorbench run`` does (``closed_loop.run_scenario_controller``).

Output folder ``<out>/<name>-tune/``: ``best.yaml`` (the best values as an ``overrides:`` block; with one
scenario a runnable variant that ``extends:`` the config), ``history.csv`` (one row per evaluation: the values,
every objective term averaged, the objective) and ``history.png`` (objective per evaluation, best so far; also
or instead ``.pdf``/``.svg`` with ``--format``).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .atomic import atomic_write_text, replace_folder
from .calibration import FreeParameter, minimise
from .closed_loop import run_scenario_controller
from .controllers import build_controller
from .errors import ConfigError, ParameterError
from .factory import build_context
from .figure_files import save_figure
from .options import check_formats
from .scenario import Scenario

_TERM = re.compile(r"^\s*(?:(?P<w1>[0-9.eE+-]+)\s*\*\s*)?(?P<metric>[A-Za-z_][A-Za-z0-9_]*)"
                   r"(?:\s*\^\s*(?P<power>[0-9.]+))?(?:\s*\*\s*(?P<w2>[0-9.eE+-]+))?\s*$")


@dataclass(frozen=True)
class Term:
    metric: str
    weight: float = 1.0
    power: float = 1.0

    def __str__(self) -> str:
        power = f"^{self.power:g}" if self.power != 1 else ""
        return f"{self.weight:g}*{self.metric}{power}"


@dataclass(frozen=True)
class Objective:
    """sum_i weight_i * metric_i ^ power_i, averaged over the (scenario, seed) pairs."""

    terms: tuple[Term, ...]

    @classmethod
    def parse(cls, text: str) -> Objective:
        terms = []
        for part in str(text).split("+"):
            m = _TERM.match(part)
            if m is None:
                raise ParameterError(f"--objective: cannot read term {part.strip()!r}; write terms as METRIC, "
                                     "W*METRIC or METRIC^P*W joined by +, e.g. 'iae + 0.05*du_l2'")
            w1, w2 = m.group("w1"), m.group("w2")
            try:
                weight = float(w1 if w1 is not None else 1.0) * float(w2 if w2 is not None else 1.0)
                power = float(m.group("power") or 1.0)
            except ValueError:
                raise ParameterError(f"--objective: bad number in term {part.strip()!r}") from None
            if not (math.isfinite(weight) and weight > 0 and math.isfinite(power) and power > 0):
                raise ParameterError(f"--objective: weights and powers must be finite and > 0 in {part.strip()!r}")
            terms.append(Term(m.group("metric"), weight, power))
        return cls(tuple(terms))

    def __str__(self) -> str:
        return " + ".join(str(t) for t in self.terms)


def parse_free(text: str) -> FreeParameter:
    """KEY=LOW:HIGH with LOW < HIGH (log search when LOW > 0)."""
    key, eq, box = str(text).partition("=")
    low, colon, high = box.partition(":")
    try:
        lo, hi = float(low), float(high)
    except ValueError:
        lo = hi = math.nan
    if not (eq and colon and key.strip() and math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ParameterError(f"--free: expected KEY=LOW:HIGH with finite LOW < HIGH, got {text!r}")
    return FreeParameter(key.strip(), lo, hi, log=lo > 0)


@dataclass
class TuneResult:
    values: dict[str, float]
    objective: float
    history: pd.DataFrame
    evaluations: int


def tune(*, scenarios: Sequence[Scenario], label: str, free: Sequence[FreeParameter], objective: Objective,
         start: dict[str, float] | None = None, seeds: Sequence[int] | None = None, max_evaluations: int = 60,
         progress: bool = False) -> TuneResult:
    """Minimise ``objective`` for controller ``label`` over the ``free`` keys (module docstring).

    ``start`` gives initial values (default: the box's geometric or arithmetic middle); ``seeds`` the seeds of
    every scenario (default: each scenario's own). Every key and the label are checked on the first scenario
    before the search starts.
    """
    if not free:
        raise ParameterError("--free: name at least one parameter to tune")
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) or max_evaluations < 1:
        raise ParameterError(f"--max-evaluations: must be an integer >= 1, got {max_evaluations!r}")
    for s in scenarios:
        if label not in s.labels:
            raise ConfigError(f"no controller labelled {label!r}; the scenario has {', '.join(s.labels)}",
                              file=s.source, key="controllers")
    begin = dict(start or {})
    for p in free:
        if p.key not in begin:
            begin[p.key] = math.sqrt(p.low * p.high) if p.log else 0.5 * (p.low + p.high)
    selected = [s.select([label]) for s in scenarios]
    for s in selected:  # a bad key or value fails here, before any simulation
        first = s.with_overrides(begin)
        spec = next(c for c in first.controllers if c.label == label)
        build_controller(spec.type, build_context(first), label=label, params=dict(spec.params))
    pairs = [(s, seed) for s in selected for seed in (seeds if seeds is not None else s.seed_list)]
    rows: list[dict[str, float]] = []
    bar = _progress(progress, max_evaluations)
    task: dict[str, object] = {}

    def cost(values: dict[str, float]) -> float:
        sums = dict.fromkeys((t.metric for t in objective.terms), 0.0)
        total = 0.0
        for s, seed in pairs:
            metrics = run_scenario_controller(s.with_overrides(values), label, seed).metrics
            for t in objective.terms:
                if t.metric not in metrics:
                    raise ParameterError(f"--objective: unknown metric {t.metric!r}; metrics: "
                                         f"{', '.join(metrics)}")
                value = float(metrics[t.metric])
                sums[t.metric] += value / len(pairs)
                total += t.weight * value**t.power / len(pairs)
        if not math.isfinite(total):
            total = math.inf
        rows.append({**{p.key: values[p.key] for p in free}, **sums, "objective": total})
        if bar is not None and "id" in task:
            bar.update(task["id"], advance=1)
        return total

    if bar is not None:
        with bar:
            task["id"] = bar.add_task(f"tuning {label}", total=max_evaluations)
            values, best, count = minimise(cost, free=free, start=begin, max_evaluations=max_evaluations)
    else:
        values, best, count = minimise(cost, free=free, start=begin, max_evaluations=max_evaluations)
    history = pd.DataFrame(rows)
    history.insert(0, "evaluation", np.arange(1, len(history) + 1))
    return TuneResult({p.key: values[p.key] for p in free}, best, history, count)


def _progress(enabled: bool, total: int):  # noqa: ANN202 - rich's Progress or None
    if not enabled:
        return None
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=console, disable=not console.is_terminal)


def best_yaml(result: TuneResult, scenarios: Sequence[Scenario], objective: Objective) -> str:
    """The best values as an ``overrides:`` block; with one scenario a variant that extends its config."""
    head = [f"# motorbench tune: objective {objective} = {result.objective:.6g} after {result.evaluations} "
            "evaluations"]
    body: dict[str, object] = {}
    if len(scenarios) == 1 and scenarios[0].source and Path(scenarios[0].source).exists():
        body["extends"] = str(Path(scenarios[0].source).resolve())
        body["name"] = f"{scenarios[0].name}-tuned"  # its results do not land on the original's
    body["overrides"] = {k: float(v) for k, v in result.values.items()}
    return "\n".join(head) + "\n" + yaml.safe_dump(body, sort_keys=False)


def write_tuning(folder: str | os.PathLike[str], result: TuneResult, scenarios: Sequence[Scenario],
                 objective: Objective, *, force: bool = False, formats: Sequence[str] = ("png",)) -> Path:
    """best.yaml, history.csv, history.<format> into ``folder`` (staged; an existing folder is kept unless
    force)."""
    target = Path(folder)
    if target.exists() and not force:
        raise ConfigError(f"{target} exists (an earlier tuning); use --force to replace it")

    def write(staging: Path) -> None:
        atomic_write_text(staging / "best.yaml", best_yaml(result, scenarios, objective))
        atomic_write_text(staging / "history.csv", result.history.to_csv(index=False, lineterminator="\n"))
        _plot_history(result.history, staging / "history.png", formats)

    return replace_folder(target, write)


def _plot_history(history: pd.DataFrame, path: Path, formats: Sequence[str]) -> None:
    fig = Figure(figsize=(6.4, 3.2), dpi=150, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    j = history["objective"].to_numpy()
    ax.plot(history["evaluation"], j, ".", color="#1f77b4", label="evaluation")
    ax.plot(history["evaluation"], np.minimum.accumulate(j), "-", color="#d62728", label="best so far")
    if np.all(j[np.isfinite(j)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("objective")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    save_figure(fig, path, formats=formats, dpi=150)


def run_tune(*, scenarios: Sequence[Scenario], label: str, free: Sequence[str], objective: str,
             out: str | os.PathLike[str], seeds: Sequence[int] | None = None, max_evaluations: int = 60,
             force: bool = False, progress: bool = True, formats: Sequence[str] = ("png",)
             ) -> tuple[Path, TuneResult]:
    """``motorbench tune``: parse, tune, write ``<out>/<first scenario>-tune/`` (the history plot once per
    format of ``formats``)."""
    formats = check_formats(formats)
    parsed_free = [parse_free(f) for f in free]
    parsed_objective = Objective.parse(objective)
    folder = Path(out) / f"{scenarios[0].name}-tune"
    if folder.exists() and not force:
        raise ConfigError(f"{folder} exists (an earlier tuning); use --force to replace it")
    result = tune(scenarios=scenarios, label=label, free=parsed_free, objective=parsed_objective, seeds=seeds,
                  max_evaluations=max_evaluations, progress=progress)
    return write_tuning(folder, result, scenarios, parsed_objective, force=force, formats=formats), result
