"""The time-series CSV: byte for byte what pandas writes, faster, and read back to identical float64 values."""

import numpy as np
import pandas as pd
import pytest

from motorbench.closed_loop import run_scenario_controller
from motorbench.errors import ParameterError
from motorbench.scenario import parse_scenario
from motorbench.simulate import SERIES_COLUMNS
from motorbench.timeseries import csv_chunks, format_csv, read_timeseries_csv, write_timeseries_csv


def pandas_csv(frame: pd.DataFrame) -> str:
    return frame.to_csv(index=False, lineterminator="\n")


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def closed_loop_series() -> pd.DataFrame:
    sc = parse_scenario({
        "name": "ts", "seed": 3, "sampling_time": 0.01, "duration": 3.0,
        "reference": {"initial": 0.0, "transitions": [{"start": 0.2, "end": 1.0, "to": 2.0}]},
        "load_torque": {"kind": "composite", "ar1": {"alpha": 0.9, "sigma": 0.2}},
        "measurement_noise": {"speed_std": 0.015},
        "controllers": [{"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 20}},
                        {"label": "PID", "type": "pid"}],
    })
    return {label: run_scenario_controller(sc, label, 3).series for label in ("MPC_p", "PID")}


def awkward_frame(rng: np.random.Generator, n: int) -> pd.DataFrame:
    """Floats of every magnitude, signed zeros, infinities, NaN gaps, all-NaN and few-valued columns, integers."""
    wide = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    wide[rng.random(n) < 0.05] = np.nan
    steps = rng.choice([0.0, -0.0, 2.33, 1.0 / 3.0, np.nan, -np.inf], n)  # few distinct values, both zeros
    return pd.DataFrame({"t": np.arange(n) * 0.001, "wide": wide, "steps": steps, "none": np.full(n, np.nan),
                         "tiny": rng.standard_normal(n) * 5e-324, "k": np.arange(n), "flag": np.arange(n) % 3 == 0})


def test_format_csv_is_pandas_to_csv_byte_for_byte():
    for frame in closed_loop_series().values():
        assert list(frame.columns) == list(SERIES_COLUMNS)
        assert format_csv(frame) == pandas_csv(frame)
    rng = np.random.default_rng(0)
    for n in (0, 1, 63, 64, 3000):
        frame = awkward_frame(rng, n)
        assert format_csv(frame) == pandas_csv(frame), n
        pieces = list(csv_chunks(frame, rows=700))  # written piece by piece: header, then <= 700 lines each
        assert len(pieces) == 1 + -(-n // 700) and "".join(pieces) == pandas_csv(frame)


def test_written_series_read_back_to_identical_floats(tmp_path):
    for label, frame in closed_loop_series().items():
        path = write_timeseries_csv(frame, tmp_path / f"{label}.csv")
        back = read_timeseries_csv(path)
        assert list(back.columns) == list(SERIES_COLUMNS)
        for col in SERIES_COLUMNS:
            assert back[col].dtype == np.float64
            assert same_bits(back[col].to_numpy(), frame[col].to_numpy()), (label, col)
    frame = awkward_frame(np.random.default_rng(1), 2000)
    back = read_timeseries_csv(write_timeseries_csv(frame, tmp_path / "awkward.csv"))
    for col in ("t", "wide", "steps", "none", "tiny"):
        a, b = frame[col].to_numpy(), back[col].to_numpy()
        nan = np.isnan(a)
        assert np.array_equal(nan, np.isnan(b)) and same_bits(a[~nan], b[~nan]), col


def test_write_is_atomic_and_bad_frames_are_refused(tmp_path):
    with pytest.raises(ParameterError, match="numeric"):
        format_csv(pd.DataFrame({"a": ["x", "y"]}))
    with pytest.raises(ParameterError, match="quoting"):
        format_csv(pd.DataFrame({"a,b": [1.0]}))
    path = tmp_path / "series.csv"
    path.write_text("old\n")
    with pytest.raises(ParameterError):
        write_timeseries_csv(pd.DataFrame({"a": ["x"]}), path)
    assert path.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["series.csv"]


def test_a_task_formats_its_csv_where_it_runs_and_the_store_writes_that_text(tmp_path, monkeypatch):
    """``Task(csv=True)`` returns the CSV text pandas would write (formatted in the worker, in parallel); the store
    writes it unchanged. Past ``CSV_IN_TASK_MAX_ROWS`` (and without ``csv``) the task leaves it to the writer."""
    from motorbench import closed_loop
    from motorbench.closed_loop import Task
    from motorbench.results import ScenarioStore, TaskRecord

    data = parse_scenario({
        "name": "ts", "sampling_time": 0.01, "duration": 1.0, "measurement_noise": {"speed_std": 0.015},
        "reference": {"initial": 0.0, "transitions": [{"start": 0.2, "end": 0.8, "to": 2.0}]},
        "controllers": [{"label": "PID", "type": "pid"}]}, source="ts.yaml").to_dict()
    out = Task(scenario=data, source="ts.yaml", label="PID", seed=1, csv=True).run()
    assert out.csv is not None and "".join(out.csv) == pandas_csv(out.series)
    store = ScenarioStore(tmp_path, "ts")
    record = store.save(TaskRecord(key="PID@seed1", label="PID", type="pid", seed=1, status="ok"), out.series,
                        csv=out.csv)
    assert (store.staging / str(record.timeseries)).read_text() == pandas_csv(out.series)
    assert Task(scenario=data, source="ts.yaml", label="PID", seed=1).run().csv is None
    monkeypatch.setattr(closed_loop, "CSV_IN_TASK_MAX_ROWS", len(out.series) - 1)
    assert Task(scenario=data, source="ts.yaml", label="PID", seed=1, csv=True).run().csv is None
