"""Build steps only; every piece of metadata is in pyproject.toml.

The wheel (and so ``pip install .``) gets
* the repository's top-level ``configs/`` as ``motorbench/configs/`` (``motorbench run case3``,
  ``motorbench examples DIR``; motorbench/examples.py), and
* ``motorbench/build_info.py`` with the git revision it was built from, so that manifests of an installed copy
  record it (``results.provenance``); an sdist carries the revision of the checkout it was made from.
Editable installs keep the checkout's files: there the configs and git are read at run time.

It also compiles two kernels in plain C (no numpy headers or BLAS): ``motorbench.dual_kernel``
(motorbench/dual_kernel.c: the dual active-set solve of the QP with rows) and ``motorbench.box_kernel``
(motorbench/box_kernel.c: the run steps of the box QP's active set), each with the SHA-256 of its source compiled in
(``SOURCE_SHA256``: motorbench.kernels and the tests compare it with the checkout's file, so a module left from an
older source is found). The extensions are optional: without a C compiler the build goes on and motorbench's
dual_active_set and qp use their Python paths (the same algorithms). GCC and Clang
get ``-ffp-contract=off`` (the compiler fuses no multiply-adds, which would round differently from the written
order where the target has them) and MSVC ``/fp:precise``; results may still differ across platforms by rounding
(``hypot`` is the C library's, and an x87 build keeps extended precision). No ``-march``: wheels stay portable.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

ROOT = Path(__file__).resolve().parent
SHIPPED = ("*.yaml", "scenario.schema.json")


def git_state() -> dict[str, object] | None:
    """{"revision", "dirty"} of the checkout this file is the top level of, or None (no git, not a checkout)."""

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30,
                                  check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != ROOT:
        return None
    revision = git("rev-parse", "HEAD")
    if revision is None:
        return None
    status = git("status", "--porcelain")
    return {"revision": revision, "dirty": None if status is None else bool(status)}


def write_build_info(package_dir: Path) -> None:
    state = git_state()
    if state is None:
        return  # e.g. a build from an sdist: keep the build_info.py it carries
    target = package_dir / "build_info.py"
    text = target.read_text(encoding="utf-8").replace("GIT: dict[str, Any] | None = None",
                                                      f"GIT: dict[str, Any] | None = {state!r}")
    target.unlink()  # it may be a hard link to the source file (sdist release trees)
    target.write_text(text, encoding="utf-8")


class BuildPy(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        package = Path(self.build_lib) / "motorbench"
        configs = package / "configs"
        configs.mkdir(parents=True, exist_ok=True)
        for pattern in SHIPPED:
            for path in sorted((ROOT / "configs").glob(pattern)):
                shutil.copyfile(path, configs / path.name)
        write_build_info(package)


class SDist(sdist):
    def make_release_tree(self, base_dir: str, files: list[str]) -> None:
        super().make_release_tree(base_dir, files)
        write_build_info(Path(base_dir) / "motorbench")


class BuildExt(build_ext):
    """Compiler flags by compiler type (MSVC does not know GCC's)."""

    def build_extensions(self) -> None:
        flags = ["/O2", "/fp:precise"] if self.compiler.compiler_type == "msvc" else ["-O3", "-ffp-contract=off"]
        for ext in self.extensions:
            ext.extra_compile_args = flags
        super().build_extensions()


def kernel(name: str) -> Extension:
    """The optional extension motorbench.<name> from motorbench/<name>.c, with the SHA-256 of its source compiled in
    as <NAME>_SOURCE_SHA256 (a bare token, stringified in the source: no quotes to survive each compiler's command
    line)."""
    source = f"motorbench/{name}.c"
    sha256 = hashlib.sha256((ROOT / source).read_bytes()).hexdigest()
    return Extension(f"motorbench.{name}", [source], optional=True,
                     define_macros=[(f"{name.upper()}_SOURCE_SHA256", sha256)])


setup(cmdclass={"build_py": BuildPy, "build_ext": BuildExt, "sdist": SDist},
      ext_modules=[kernel("dual_kernel"), kernel("box_kernel")])
