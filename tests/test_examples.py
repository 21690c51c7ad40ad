"""The shipped configs: reachable by name, copied out without overwriting edits, and inside the wheel with the git
revision it was built from."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from motorbench import cli
from motorbench.errors import ConfigError
from motorbench.examples import configs_dir, copy_examples, resolve_config, shipped_files, shipped_names

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def invoke(*args: object):
    return CliRunner().invoke(cli.app, [str(a) for a in args])


def test_the_checkout_ships_its_configs_folder():
    assert configs_dir() == CONFIGS
    names = {p.name for p in shipped_files()}
    assert names == {p.name for p in CONFIGS.glob("*.yaml")} | {"scenario.schema.json"}
    assert "case3" in shipped_names() and "sweep-order" in shipped_names()


def test_names_resolve_to_shipped_configs_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_config(Path("case3")) == CONFIGS / "case3.yaml"
    assert resolve_config(Path("case3.yaml")) == CONFIGS / "case3.yaml"
    assert resolve_config(Path("configs/sweep-order.yaml")) == CONFIGS / "sweep-order.yaml"
    assert resolve_config(Path("configs")) == CONFIGS
    (tmp_path / "case3.yaml").write_text("mine", encoding="utf-8")
    assert resolve_config(Path("case3.yaml")) == Path("case3.yaml")  # a file of the user's comes first
    assert resolve_config(Path("other/case9.yaml")) == Path("other/case9.yaml")  # loading reports it
    with pytest.raises(ConfigError, match=r"^case9: no such file, and no shipped config of that name; shipped: "
                                          r"case1-forensic, .*case3, "):
        resolve_config(Path("case9"))


def test_cli_accepts_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke("validate", "case1")
    assert result.exit_code == 0, result.output
    assert result.stdout.strip().startswith("ok: case1 (")
    result = invoke("validate", "case9")
    assert result.exit_code == 2
    assert result.stderr.strip().startswith("error: case9: no such file, and no shipped config")
    assert list(tmp_path.iterdir()) == []


def test_copy_examples_never_overwrites_edits_silently(tmp_path):
    dest = tmp_path / "mine"
    done = copy_examples(dest)
    assert sorted(p.name for p, _ in done) == sorted(p.name for p in shipped_files())
    assert {state for _, state in done} == {"written"}
    for path, _ in done:
        assert path.read_bytes() == (CONFIGS / path.name).read_bytes()
    assert {state for _, state in copy_examples(dest)} == {"unchanged"}  # again: nothing to do, nothing lost

    edited = dest / "case3.yaml"
    edited.write_text(edited.read_text(encoding="utf-8") + "# my edit\n", encoding="utf-8")
    (dest / "case2.yaml").unlink()
    with pytest.raises(ConfigError, match=r"mine: would overwrite case3\.yaml .*use --force"):
        copy_examples(dest)
    assert edited.read_text(encoding="utf-8").endswith("# my edit\n")
    assert not (dest / "case2.yaml").exists()  # nothing half-done
    states = dict((p.name, s) for p, s in copy_examples(dest, force=True))
    assert states["case3.yaml"] == "written" and states["case2.yaml"] == "written"
    assert edited.read_bytes() == (CONFIGS / "case3.yaml").read_bytes()

    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x", encoding="utf-8")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        copy_examples(not_a_folder)


def test_examples_command(tmp_path):
    dest = tmp_path / "ex"
    result = invoke("examples", dest)
    assert result.exit_code == 0, result.output
    assert f"{dest}: {len(shipped_files())} files written, 0 unchanged" in result.stdout
    (dest / "case1.yaml").write_text("edited\n", encoding="utf-8")
    result = invoke("examples", dest)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "would overwrite case1.yaml" in lines[0] and "--force" in lines[0]
    assert (dest / "case1.yaml").read_text(encoding="utf-8") == "edited\n"
    result = invoke("examples", dest, "--force")
    assert result.exit_code == 0 and "1 files written" in result.stdout
    assert "Example: motorbench examples" in invoke("examples", "--help").stdout


# ----------------------------------------------------------------------------------------------------------
# The wheel (what `python3 -m pip install .` installs)
# ----------------------------------------------------------------------------------------------------------


def _source_files() -> list[str]:
    try:
        done = subprocess.run(["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard"],
                              capture_output=True, text=True, timeout=60, check=False)
    except OSError:
        pytest.skip("git is not available")
    if done.returncode != 0:
        pytest.skip("not a git checkout")
    return [line for line in done.stdout.splitlines() if line and (ROOT / line).is_file()]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """A wheel built (pip wheel . --no-deps) from a git repository holding a copy of this source tree."""
    src = tmp_path_factory.mktemp("src")
    for name in _source_files():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    git = ["git", "-C", str(src), "-c", "user.email=test@example.invalid", "-c", "user.name=test"]
    for args in (["init", "-q"], ["add", "-A"], ["commit", "-q", "-m", "snapshot"]):
        subprocess.run([*git, *args], check=True, capture_output=True, timeout=120)
    revision = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True,
                              timeout=60).stdout.strip()
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(out)],
                          capture_output=True, text=True, timeout=900, check=False)
    if done.returncode != 0:
        text = done.stdout + done.stderr
        if any(s in text for s in ("No matching distribution", "Could not find a version", "NewConnectionError",
                                   "Temporary failure in name resolution")):
            pytest.skip("the build requirements cannot be downloaded here")
        pytest.fail(f"pip wheel failed:\n{text[-3000:]}")
    (path,) = out.glob("motorbench-*.whl")
    return path, revision


def test_wheel_holds_the_shipped_configs_and_the_build_revision(wheel):
    path, revision = wheel
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        shipped = {n.removeprefix("motorbench/configs/") for n in names if n.startswith("motorbench/configs/")}
        assert shipped == {p.name for p in CONFIGS.glob("*.yaml")} | {"scenario.schema.json"}
        for name in shipped:
            assert zf.read(f"motorbench/configs/{name}") == (CONFIGS / name).read_bytes()
        build_info = zf.read("motorbench/build_info.py").decode()
    assert f"'revision': '{revision}'" in build_info and "'dirty': False" in build_info
    assert "motorbench/data/paper_tables.csv" in names


def test_installed_wheel_finds_configs_by_name_and_records_the_revision(wheel, tmp_path):
    path, revision = wheel
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(path)],
                   check=True, capture_output=True, timeout=600)
    probe = (
        "import json; from pathlib import Path\n"
        "import motorbench; from motorbench import examples, results\n"
        "print(json.dumps({'package': motorbench.__file__, 'configs': str(examples.configs_dir()),\n"
        "                  'case3': str(examples.resolve_config(Path('case3'))),\n"
        "                  'git': results.recorded_git_revision()}))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    work = tmp_path / "elsewhere"
    work.mkdir()
    done = subprocess.run([sys.executable, "-c", probe], cwd=work, env=env, capture_output=True, text=True,
                          timeout=120, check=True)
    found = json.loads(done.stdout)
    assert Path(found["package"]).resolve().is_relative_to(target.resolve())
    assert found["configs"] == str(target / "motorbench" / "configs")
    assert found["case3"] == str(target / "motorbench" / "configs" / "case3.yaml")
    assert found["git"] == {"revision": revision, "dirty": False}
    assert list(work.iterdir()) == []
