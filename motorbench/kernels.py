"""The optional compiled kernels (plain-C CPython extensions that setup.py builds): loading one with its checks.

A kernel ``motorbench.<name>`` (source ``motorbench/<name>.c``) exports ``ABI``, the interface version of its
source, and ``SOURCE_SHA256``, the SHA-256 of the source it was compiled from (setup.py compiles it in). The
module that calls a kernel loads it with :func:`load` and the interface version it calls; a module that is not
built gives None (the caller's Python path), one built for another interface, or (beside its source, as in a
checkout or an editable install) from another version of the source, gives None with a warning.
"""

from __future__ import annotations

import hashlib
import importlib
import warnings
from pathlib import Path
from types import ModuleType

__all__ = ["REBUILD", "load", "not_built", "source_path"]

#: How a user builds (or rebuilds) the kernels of a checkout.
REBUILD = "python setup.py build_ext --inplace, or pip install -e ."


def source_path(name: str) -> Path:
    """Where kernel ``name``'s C source sits in a checkout (an installed wheel carries none)."""
    return Path(__file__).with_name(f"{name}.c")


def not_built(name: str) -> str:
    """The message for a kernel that is needed and not built."""
    return f"motorbench.{name} is not built ({REBUILD})"


def load(name: str, abi: int) -> ModuleType | None:
    """``motorbench.<name>`` if it imports, was built for interface ``abi`` and (where its source sits beside it)
    from that source; else None (with a warning unless it is simply not built)."""
    try:
        module = importlib.import_module(f".{name}", __package__)
    except ImportError:  # not built (no C compiler at install): the caller's Python path
        return None
    built_for = getattr(module, "ABI", None)
    if built_for != abi:
        warnings.warn(f"{module.__file__} was built for kernel interface {built_for}, this code calls {abi}: it is "
                      f"ignored and the Python path used (rebuild it: {REBUILD})", stacklevel=2)
        return None
    source = source_path(name)
    if source.is_file() and getattr(module, "SOURCE_SHA256", None) != hashlib.sha256(source.read_bytes()).hexdigest():
        warnings.warn(f"{module.__file__} was built from another version of {source.name}: it is ignored and the "
                      f"Python path used (rebuild it: {REBUILD})", stacklevel=2)
        return None
    return module
