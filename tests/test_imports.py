"""Commands do not pay for imports they do not use (issue 14): a fresh interpreter per check, sys.modules read.

matplotlib (figures), scipy.signal, scipy.stats (multi-seed statistics) and scipy.optimize (calibration) each
cost 0.3-1.5 s to import, pandas (tables, time series) ~0.25 s; --help and validate need none of them."""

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
#: The environment of the probe: no BLAS thread count set (the CLI sets its own).
ENV_ONE_BLAS_UNSET = {k: v for k, v in ENV.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                                 "MKL_NUM_THREADS")}
HEAVY = ("matplotlib", "pandas", "scipy.signal", "scipy.stats", "scipy.optimize")

PROBE = """
import importlib, json, os, sys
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
print(json.dumps({"code": code, "loaded": sorted(m for m in heavy if m in sys.modules),
                  "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}))
"""


def loaded_after(*argv: str, cwd: Path, preload: tuple[str, ...] = (), env: dict | None = None) -> dict:
    """Run motorbench with argv in a new interpreter (after importing ``preload``); the exit code and which HEAVY
    modules were imported (and, under ``blas_threads``, OPENBLAS_NUM_THREADS at the end)."""
    args = [json.dumps(list(argv)), json.dumps(HEAVY), json.dumps(list(preload))]
    out = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=cwd, env=env or ENV_ONE_BLAS_UNSET,
                         capture_output=True, text=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    if env is None:
        del result["blas_threads"]
    return result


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
    assert result == {"code": 0, "loaded": ["matplotlib", "pandas"]}
    result = loaded_after("--help", cwd=tmp_path, preload=("motorbench.closed_loop",))
    assert result == {"code": 0, "loaded": ["pandas"]}


def test_the_command_line_uses_one_blas_thread_unless_the_user_set_it(tmp_path):
    """blas_threads is imported before numpy: the parent only validates, a second BLAS thread only contends."""
    assert loaded_after("--help", cwd=tmp_path, env=ENV_ONE_BLAS_UNSET)["blas_threads"] == "1"
    assert loaded_after("--help", cwd=tmp_path, env={**ENV_ONE_BLAS_UNSET, "OPENBLAS_NUM_THREADS": "3"}
                        )["blas_threads"] == "3"
