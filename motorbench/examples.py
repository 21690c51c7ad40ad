"""The shipped configs (``configs/`` of the repository): where they are, configs by name, copying them out.

A wheel carries them as ``motorbench/configs/`` (setup.py's build step copies the repository's top-level
``configs/`` there); in a checkout (or an editable install) they are the checkout's ``configs/``. So
``motorbench run case3`` works wherever motorbench is installed, and ``motorbench examples DIR`` copies the files
(with the JSON Schema their first line names) into a folder of the user's own.
"""

from __future__ import annotations

from pathlib import Path

from .atomic import atomic_write_text
from .errors import ConfigError

#: What a shipped-configs folder holds: the scenario files and the JSON Schema they name for editors.
PATTERNS = ("*.yaml", "scenario.schema.json")


def configs_dir() -> Path | None:
    """The shipped configs: the installed copy inside the package, else the checkout's ``configs/``."""
    package = Path(__file__).resolve().parent
    for candidate in (package / "configs", package.parent / "configs"):
        if candidate.is_dir() and any(candidate.glob("*.yaml")):
            return candidate
    return None


def shipped_files() -> list[Path]:
    """Every shipped file (configs and the schema), sorted by name; empty if none are installed."""
    folder = configs_dir()
    if folder is None:
        return []
    return sorted({p for pattern in PATTERNS for p in folder.glob(pattern) if p.is_file()}, key=lambda p: p.name)


def shipped_names() -> list[str]:
    """The shipped scenario names (``case3`` for ``case3.yaml``)."""
    return [p.stem for p in shipped_files() if p.suffix == ".yaml"]


def resolve_config(path: Path) -> Path:
    """A config path as given if it exists; else a shipped config of that name (``case3``, ``case3.yaml`` or
    ``configs/case3.yaml``; ``configs`` itself is the shipped folder). A bare name that matches nothing is a
    ``ConfigError`` listing the shipped names; any other path is returned unchanged (loading reports it)."""
    if path.exists() or path.is_absolute():
        return path
    folder = configs_dir()
    parts = path.parts
    if folder is None or not (len(parts) == 1 or (len(parts) == 2 and parts[0] == "configs")):
        return path
    if parts == ("configs",):
        return folder
    name = parts[-1]
    for candidate in (folder / name, folder / f"{name}.yaml"):
        if candidate.is_file():
            return candidate
    if path.suffix == "":
        raise ConfigError(f"no such file, and no shipped config of that name; shipped: {', '.join(shipped_names())}",
                          file=str(path))
    return path


def copy_examples(dest: Path, *, force: bool = False) -> list[tuple[Path, str]]:
    """Copy the shipped files into ``dest`` (created if needed): ``[(path, "written" | "unchanged")]``.

    A file in ``dest`` that exists with other content is not replaced unless ``force``: then nothing is written
    and a ``ConfigError`` names the files (so nothing a user edited is lost silently).
    """
    files = shipped_files()
    if not files:
        raise ConfigError("no shipped configs are installed with this copy of motorbench", file=str(dest))
    if dest.exists() and not dest.is_dir():
        raise ConfigError("exists and is not a folder", file=str(dest))
    texts = {p.name: p.read_text(encoding="utf-8") for p in files}
    plan = []
    for name, text in texts.items():
        target = dest / name
        same = target.is_file() and target.read_text(encoding="utf-8", errors="replace") == text
        plan.append((target, text, same))
    clashes = [t.name for t, _, same in plan if t.exists() and not same]
    if clashes and not force:
        raise ConfigError(f"would overwrite {', '.join(clashes)} (edited or older copies); use --force to replace "
                          "them, or another folder", file=str(dest))
    dest.mkdir(parents=True, exist_ok=True)
    done = []
    for target, text, same in plan:
        if not same:
            atomic_write_text(target, text)
        done.append((target, "unchanged" if same else "written"))
    return done
