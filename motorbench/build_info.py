"""What an installed copy of motorbench was built from (setup.py's build step rewrites this file in the wheel).

``GIT`` is ``{"revision": sha, "dirty": bool}`` of the checkout the wheel was built from (``pip install .``), or
None here in the source tree, where ``results.git_revision()`` asks git at run time instead.
"""

from __future__ import annotations

from typing import Any

GIT: dict[str, Any] | None = None
