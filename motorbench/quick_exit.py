"""Ending a process without the interpreter's teardown, once its work is done and its output flushed.

Freeing what a motorbench process imported (numpy, scipy, pandas, pydantic, matplotlib) takes 0.1-0.2 s after its
last line; whoever waits for the process, or reads its stdout and stderr to their end (a shell pipe,
``subprocess.run(capture_output=True)``, the benchmarks), waits that long. Two processes skip it:

* the command line's own process: cli.py imports this module before anything else, so that the exit handler
  registered here runs after every other one (multiprocessing's, temporary folders', ...); ``arm(code)`` is
  called with the exit code of the process's own command line only (not for a CliRunner in a test);
* the process pool's forkserver (``pool_start.PRELOAD``), which holds nothing to flush or clean up but keeps the
  command's stdout and stderr open until it has torn down: armed when ``multiprocessing.forkserver.main`` (the
  server's preload) imports this module, and only then (its workers inherit the flag but end with
  ``os._exit`` anyway).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys

__all__ = ["arm", "armed"]

_CODE: dict[str, int] = {}


def arm(code: int) -> None:
    """End this process with ``code`` after the other exit handlers, skipping the teardown."""
    _CODE["code"] = int(code)


def armed() -> int | None:
    """The exit code this process will leave with (None: a normal exit, with teardown)."""
    return _CODE.get("code")


def _leave() -> None:
    if "code" not in _CODE:
        return
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError, AttributeError):  # closed or absent: nothing to flush
            stream.flush()
    os._exit(_CODE["code"])


atexit.register(_leave)
