"""Commands do not pay for imports they do not use (issue 14): a fresh interpreter per check, sys.modules read.

matplotlib (figures), scipy.signal, scipy.stats (multi-seed statistics) and scipy.optimize (calibration) each
cost 0.3-1.5 s to import; --help and validate need none of them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import motorbench

ROOT = Path(__file__).resolve().parent.parent
#: The interpreter runs in a temporary folder, so the package under test goes on its path explicitly.
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(motorbench.__file__).resolve().parent.parent),
                                                    os.environ.get("PYTHONPATH", "")])}
HEAVY = ("matplotlib", "scipy.signal", "scipy.stats", "scipy.optimize")

PROBE = """
import importlib, json, sys
import motorbench.cli as cli
for name in json.loads(sys.argv[3]):
    importlib.import_module(name)
sys.argv, heavy = ["motorbench", *json.loads(sys.argv[1])], json.loads(sys.argv[2])
try:
    cli.cli_main()
except SystemExit as exc:
    code = exc.code
else:
    code = 0
print(json.dumps({"code": code, "loaded": sorted(m for m in heavy if m in sys.modules)}))
"""


def loaded_after(*argv: str, cwd: Path, preload: tuple[str, ...] = ()) -> dict:
    """Run motorbench with argv in a new interpreter (after importing ``preload``); the exit code and which HEAVY
    modules were imported."""
    args = [json.dumps(list(argv)), json.dumps(HEAVY), json.dumps(list(preload))]
    out = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=cwd, env=ENV, capture_output=True,
                         text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_importing_the_cli_loads_none_of_the_heavy_modules(tmp_path):
    result = loaded_after(cwd=tmp_path)  # no command: Typer prints the usage and exits
    assert result["loaded"] == []


def test_help_and_validate_load_none_of_the_heavy_modules(tmp_path):
    assert loaded_after("--help", cwd=tmp_path) == {"code": 0, "loaded": []}
    assert loaded_after("run", "--help", cwd=tmp_path) == {"code": 0, "loaded": []}
    result = loaded_after("validate", str(ROOT / "configs" / "case3.yaml"), cwd=tmp_path)
    assert result == {"code": 0, "loaded": []}


def test_the_probe_sees_an_import_when_there_is_one(tmp_path):
    """The check can say no: with the plots module (which draws with matplotlib) imported first it reports it."""
    result = loaded_after("--help", cwd=tmp_path, preload=("motorbench.plots",))
    assert result == {"code": 0, "loaded": ["matplotlib"]}
