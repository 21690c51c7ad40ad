"""Starting the process pool's forkserver, and what it imports before it forks any worker; light (importing
this module imports nothing; starting the server imports multiprocessing's forkserver module), so that the
command line can start it before importing anything else.

The forkserver preloads ``motorbench.closed_loop`` once (numpy, scipy, pandas, the controllers), and
``motorbench.plots`` (matplotlib) for a command that draws, so a fresh worker costs a fork instead of those
imports; executors.py uses it (``ProcessExecutor``); :func:`warm_up` starts it in the background while the caller
validates its configs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, TypeAlias

if TYPE_CHECKING:
    from multiprocessing.context import DefaultContext, ForkContext, ForkServerContext, SpawnContext

    #: A start method's context, as ``multiprocessing.get_context`` returns it (``BaseContext`` has no ``Process``).
    MPContext: TypeAlias = DefaultContext | SpawnContext | ForkContext | ForkServerContext

__all__ = ["FIGURE_PRELOAD", "POOL_COMMANDS", "PRELOAD", "WORKER_MODULES", "default_context", "warm_up",
           "warm_up_for"]

#: The modules every worker process imports up front (forkserver preload), in order: one BLAS thread per worker
#: (set before numpy loads), the server's exit without teardown (``forkserver_exit``), then the worker and the
#: pipeline (the module of the function every unit of work runs, ``pipeline.run_job``).
PRELOAD = ("motorbench.blas_threads", "motorbench.forkserver_exit", "motorbench.closed_loop", "motorbench.pipeline")
#: What :func:`warm_up` adds for a command that draws figures.
FIGURE_PRELOAD = ("motorbench.plots",)
#: The commands whose tasks run on the process pool unless ``--executor`` says otherwise.
POOL_COMMANDS = frozenset({"run", "sweep", "sweep-order", "reproduce"})
#: What a command's workers import beyond :data:`PRELOAD` (imported once in the server instead of once per
#: worker): reproduce's held-out jobs (scipy.optimize, the fits; ~0.25 CPU-s per worker).
WORKER_MODULES = {"reproduce": ("motorbench.shared_pool", "motorbench.heldout")}


def default_context() -> MPContext:
    """``forkserver`` (with :data:`PRELOAD` preloaded) where available, else ``spawn``."""
    import multiprocessing

    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        return ctx
    return multiprocessing.get_context("spawn")


def warm_up(name: str, *, figures: bool = False, modules: Sequence[str] = ()) -> None:
    """Start what the workers of executor ``name`` fork from, in the background, and return at once: for
    ``process`` with ``forkserver``, the server process, which imports :data:`PRELOAD` (numpy, scipy, pandas,
    the controllers: ~0.55 CPU-s) while the caller validates its configs, instead of after the first task is
    submitted; with ``figures``, also :data:`FIGURE_PRELOAD` (matplotlib, ~0.3 CPU-s), imported once there
    instead of once in every worker that draws; ``modules``: further modules every worker of the command imports
    (its jobs' own, :data:`WORKER_MODULES`), likewise imported once. Only the first call in a process starts the
    server; other executors and start methods need nothing."""
    import multiprocessing
    import multiprocessing.forkserver

    if name == "process" and default_context().get_start_method() == "forkserver":
        if figures or modules:
            multiprocessing.get_context("forkserver").set_forkserver_preload(
                [*PRELOAD, *(FIGURE_PRELOAD if figures else ()), *modules])
        multiprocessing.forkserver.ensure_running()


def warm_up_for(argv: Sequence[str]) -> None:
    """:func:`warm_up` for a command line (the arguments after the program name) that will ask for the pool: a
    command of :data:`POOL_COMMANDS`, no ``--help``, ``--executor process`` (the default); with the figure
    modules unless the last of ``--plots``/``--no-plots`` is ``--no-plots``. Any other command line starts
    nothing, and a start that fails is left to the command's own (which reports it)."""
    args = list(argv)
    if not args or args[0] not in POOL_COMMANDS or "--help" in args or "-h" in args:
        return
    executor, figures = "process", True
    for i, arg in enumerate(args):
        if arg == "--executor" and i + 1 < len(args):
            executor = args[i + 1]
        elif arg.startswith("--executor="):
            executor = arg.partition("=")[2]
        elif arg in ("--plots", "--no-plots"):
            figures = arg == "--plots"
    if executor == "process":
        try:
            warm_up(executor, figures=figures, modules=WORKER_MODULES.get(args[0], ()))
        except OSError:  # e.g. no processes left: the command's own start reports it
            pass
