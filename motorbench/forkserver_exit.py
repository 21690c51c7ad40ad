"""Imported only as a preload of the process pool's forkserver (``pool_start.PRELOAD``): the server then ends
without the interpreter's teardown (``quick_exit``), which would keep the command's stdout and stderr open for
0.15-0.3 s after the command is done. Importing it anywhere else would arm that exit in the importing process."""

from __future__ import annotations

from . import quick_exit

__all__: list[str] = []

quick_exit.arm(0)
