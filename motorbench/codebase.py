"""The identity of the code that computes a result: a hash of the package's files and the numerical libraries.

A result is reused (a resumed task, the held-out cache) only where it is known which code computed it; the
pipeline records :func:`current_code_fingerprint` with every task it runs and says so when it resumes a task that
other code computed.
"""

from __future__ import annotations

import hashlib
import platform
from functools import lru_cache
from pathlib import Path

__all__ = ["LIBRARIES", "code_fingerprint", "current_code_fingerprint"]

#: The libraries whose numerics a result depends on (their versions join the fingerprint).
LIBRARIES = ("numpy", "scipy", "pandas", "piqp")


def code_fingerprint(root: Path | None = None) -> str:
    """The package's code and data (every file under ``root``, default ``motorbench/``, by relative path and
    content), Python's and the numerical libraries' versions, as 16 hex digits."""
    from importlib.metadata import PackageNotFoundError, version

    root = Path(__file__).resolve().parent if root is None else Path(root)
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                       and p.suffix not in (".pyc", ".pyo")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    for name in LIBRARIES:
        try:
            h.update(f"{name}={version(name)};".encode())
        except PackageNotFoundError:
            h.update(f"{name}=?;".encode())
    h.update(platform.python_version().encode())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def current_code_fingerprint() -> str:
    """:func:`code_fingerprint` of the running package, computed once per process."""
    return code_fingerprint()
