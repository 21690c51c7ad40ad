"""``motorbench reproduce``: every shipped case and order-sweep config, then the side-by-side report.

One command regenerates docs/reproduction-report.md (the rendered part of docs/reproduction.md):
the case configs (``case*.yaml``: the calibrated, paper-literal and forensic variants of Cases I-III) through the
runner, the order-sweep configs (``sweep-order*.yaml``) through ``order_sweep.run_order_sweep``, the held-out
validation (``heldout.run_heldout`` into ``<out>/heldout``; kept when its inputs are unchanged, refit with
``force``) and ``report.write_report`` over all of their result folders.
"""

from __future__ import annotations

from pathlib import Path

from .executors import make_executor
from .heldout import run_heldout
from .order_sweep import run_order_sweep
from .report import write_report
from .runner import run_configs
from .scenario import load_scenario


def shipped_configs(configs_dir: Path) -> tuple[list[Path], list[Path]]:
    """(case configs, order-sweep configs) in ``configs_dir``, sorted by name."""
    return sorted(configs_dir.glob("case*.yaml")), sorted(configs_dir.glob("sweep-order*.yaml"))


def reproduce(*, configs_dir: Path, out: Path, report: Path, workers: int | None = None, force: bool = False,
              progress: bool = True) -> Path:
    """Run the reproduction and write the report; returns the report's path."""
    cases, sweeps = shipped_configs(configs_dir)
    sweep_scenarios = [load_scenario(p) for p in sweeps]  # validate everything before running anything
    summary = run_configs(configs=cases, out=out, workers=workers, force=force, progress=progress)
    folders = [r.folder for r in summary.scenarios]
    with make_executor("process", workers=workers) as engine:
        for scenario in sweep_scenarios:
            folders.append(run_order_sweep(scenario=scenario, orders=list(scenario.order_sweep.orders), out=out,
                                           progress=progress, executor=engine))
    folders.append(run_heldout(configs=configs_dir, out=out / "heldout", workers=workers or 2, force=force))
    return write_report(results=folders, out=report)
