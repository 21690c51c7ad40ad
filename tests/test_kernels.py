"""Tests of motorbench.kernels, the loader of the optional compiled kernels, for every kernel the package calls: a
kernel is required where MOTORBENCH_REQUIRE_KERNEL=1 (``nox -s tests``), a built one must come from the checkout's
source and interface, and one built for another interface or from another source is ignored with a warning."""

from __future__ import annotations

import hashlib
import importlib
import os
from types import ModuleType, SimpleNamespace

import pytest

from motorbench import dual_active_set, kernels, qp

#: every compiled kernel and the module that calls it (which exports KERNEL, whether it loaded, and KERNEL_ABI)
CALLERS: dict[str, ModuleType] = {"box_kernel": qp, "dual_kernel": dual_active_set}
NAMES = sorted(CALLERS)


def kernel_source_matches(module, source) -> bool:
    """Whether the compiled module was built from this file (setup.py compiles the source's SHA-256 into it)."""
    return module.SOURCE_SHA256 == hashlib.sha256(source.read_bytes()).hexdigest()


def kernel_requirement(require: str | None, built: bool) -> str:
    """"ok", "skip" or "fail": the kernel test's rule for the environment's MOTORBENCH_REQUIRE_KERNEL."""
    if built:
        return "ok"
    return "fail" if require == "1" else "skip"


@pytest.mark.parametrize("name", NAMES)
def test_the_kernel_is_built_where_required(name):
    """CI must not lose a kernel silently: with MOTORBENCH_REQUIRE_KERNEL=1 (``nox -s tests``, the CI command, sets
    it after ``pip install -e .``) each kernel must have been built and be the one used. Elsewhere (a bare checkout
    on PYTHONPATH that nothing has built) the test is skipped with the command that builds it."""
    verdict = kernel_requirement(os.environ.get("MOTORBENCH_REQUIRE_KERNEL"), CALLERS[name].KERNEL)
    if verdict == "skip":
        pytest.skip(kernels.not_built(name))
    assert verdict == "ok", f"MOTORBENCH_REQUIRE_KERNEL=1 but {kernels.not_built(name)}"


def test_the_kernel_requirement_says_no_when_required_and_not_built():
    assert kernel_requirement("1", False) == "fail"
    assert kernel_requirement(None, False) == "skip" and kernel_requirement("0", False) == "skip"
    assert kernel_requirement("1", True) == "ok" and kernel_requirement(None, True) == "ok"


@pytest.mark.parametrize("name", NAMES)
def test_a_built_kernel_is_built_from_this_checkouts_source(name, tmp_path):
    """A compiled module next to motorbench/<name>.c must come from that file (a failed rebuild, e.g. a compile
    error under the optional extension's warning, leaves the old module in place) and have the interface version
    its caller calls; a module of another version is not used. The check says no to another source."""
    try:
        module = importlib.import_module(f"motorbench.{name}")
    except ImportError:
        pytest.skip(kernels.not_built(name))
    abi = getattr(module, "ABI", None)
    caller = CALLERS[name]
    assert abi == caller.KERNEL_ABI and caller.KERNEL, \
        f"{module.__file__} is a stale build (interface {abi}): rebuild it: {kernels.REBUILD}"
    source = kernels.source_path(name)
    if not source.exists():  # an installed wheel carries no source
        pytest.skip(f"no motorbench/{name}.c beside the module")
    assert kernel_source_matches(module, source), \
        f"{module.__file__} was built from another {name}.c than {source}: rebuild it: {kernels.REBUILD}"
    edited = tmp_path / f"{name}.c"
    edited.write_bytes(source.read_bytes() + b"\n")
    assert not kernel_source_matches(module, edited)


@pytest.mark.parametrize("name", NAMES)
def test_a_kernel_built_for_another_interface_is_ignored_with_a_warning(name, monkeypatch):
    abi = CALLERS[name].KERNEL_ABI
    versions: dict | None = {"ABI": abi}
    imported = []

    def fake_import(module_name, package=None):
        imported.append((module_name, package))
        if versions is None:
            raise ImportError(module_name)
        return SimpleNamespace(__file__=f"{name}.so", **versions)

    monkeypatch.setattr(kernels.importlib, "import_module", fake_import)
    source = kernels.source_path(name)
    if source.is_file():  # beside its source, a module must also be built from it
        versions["SOURCE_SHA256"] = hashlib.sha256(source.read_bytes()).hexdigest()
        assert kernels.load(name, abi) is not None
        versions["SOURCE_SHA256"] = "0" * 64
        with pytest.warns(UserWarning, match=f"built from another version of {name}.c"):
            assert kernels.load(name, abi) is None
    else:
        assert kernels.load(name, abi) is not None
    assert imported[0] == (f".{name}", "motorbench")
    versions = {"ABI": abi + 1}
    with pytest.warns(UserWarning, match="built for kernel interface"):
        assert kernels.load(name, abi) is None
    versions = {}  # a module from before the version was exported
    with pytest.warns(UserWarning, match="interface None"):
        assert kernels.load(name, abi) is None
    versions = None
    assert kernels.load(name, abi) is None
