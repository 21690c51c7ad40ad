"""The ``motorbench`` console script: the process pool's forkserver is started for this command line before the
command-line module is imported (Typer, pydantic: the workers' imports begin ~0.1-0.15 s sooner), then the command
runs. Importing this module does nothing, so a worker that imports the script again (as ``__mp_main__``, with the
parent's ``sys.argv``) starts no server of its own."""

from __future__ import annotations

import sys

__all__ = ["main"]


def main() -> None:
    """Run ``motorbench`` with this process's command line."""
    # blas_threads: before numpy is imported; quick_exit: its exit handler registered first, so it runs last
    from . import blas_threads, quick_exit  # noqa: F401
    from .pool_start import warm_up_for

    warm_up_for(sys.argv[1:])
    from .cli import app

    app(prog_name="motorbench")
