"""The project's exception hierarchy.

Every message is one line that says what is wrong and what is allowed. Only the CLI turns these into a message
and an exit code (2 for bad input); library code raises them and never prints.
"""

from __future__ import annotations


class MotorbenchError(Exception):
    """Base class of every error motorbench raises on purpose."""


class ParameterError(MotorbenchError, ValueError):
    """A numeric parameter is outside its allowed range (names the parameter and the range)."""


class ConfigError(MotorbenchError):
    """A scenario file is invalid: names the file, the key and what is allowed."""

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None) -> None:
        self.file = file
        self.key = key
        self.detail = message
        where = ": ".join(part for part in (file, key) if part)
        super().__init__(f"{where}: {message}" if where else message)


class ControllerNotFound(ConfigError):
    """A controller type is not registered (the message lists the available types)."""


class SolverError(MotorbenchError):
    """A numerical solver failed in a way its fallback cannot absorb."""


class TaskFailed(MotorbenchError):
    """One or more runner tasks failed; the others' results were written."""


class ResultsConflict(ConfigError):
    """A results folder holds results that this command would replace or drop (a different config, another
    command's results); the message says how to proceed (--force, another --out or scenario name)."""


class WriteFailed(MotorbenchError):
    """Results could not be written (disk full, permissions); what was finished before is kept."""


class PlotsIncomplete(MotorbenchError):
    """The results were written but some figures were not (the message names the folder and the cause)."""
