"""Tests of motorbench.plots: every figure function writes a valid PNG; the (84) normalisation, the automatic
inset windows and the min/max decimation do what they promise. All output goes to pytest's tmp_path."""

from __future__ import annotations

from pathlib import Path

import matplotlib as mpl
import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from motorbench import plots
from motorbench.errors import ParameterError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
LABELS = ("LQI", "PID", "MPC_o", "MPC_p")


def _series(
    *,
    n: int = 3000,
    ts: float = 0.01,
    labels: tuple[str, ...] = LABELS,
    estimators: tuple[str, ...] = ("MPC_o", "MPC_p"),
    load_step: float | None = 8.0,
    noise: float = 0.0,
    seed: int = 0,
) -> dict[str, pd.DataFrame]:
    """A Case-I-like run: smooth 0 -> 6 rad/s ramp, a 3.5 N m load step, lagging tracking and estimates."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * ts
    s = np.clip((t - 1.0) / 4.0, 0.0, 1.0)
    y_ref = 6.0 * s**3 * (10 - 15 * s + 6 * s**2)
    tau = np.where(t >= load_step, 3.5, 0.0) if load_step is not None else 2.0 + np.sin(0.85 * t)
    out = {}
    for k, label in enumerate(labels):
        lag = 0.05 + 0.05 * k
        y = np.interp(t - lag, t, y_ref)
        if load_step is not None:
            after = np.clip(t - load_step, 0.0, None)
            y = y - (0.3 / (k + 1)) * (t >= load_step) * after * np.exp(-after / 0.3) / 0.3
        tau_hat = np.full(n, np.nan)
        if label in estimators:
            tau_hat = np.interp(t - 0.2 * (k + 1), t, tau)
        y_meas = y + noise * rng.standard_normal(n)
        u = 6.7 * y + 0.3 * tau
        out[label] = pd.DataFrame(
            {
                "t": t,
                "y_ref": y_ref,
                "y": y,
                "y_meas": y_meas,
                "current": u / 3.0,
                "u": u,
                "tau_load": tau,
                "xi_hat": tau_hat * 0.1,
                "tau_hat": tau_hat,
                "compute_time": np.full(n, 1e-4),
            }
        )
    return out


def _metrics(seeds: tuple[int, ...] = (0,)) -> pd.DataFrame:
    rows = []
    base = {
        "LQI": (0.021, 1.380, 22.745, 1167.550, 0.159),
        "PID": (0.008, 0.282, 2.894, 1165.490, 0.161),
        "MPC_o": (0.010, 0.415, 5.279, 1164.150, 0.157),
        "MPC_p": (0.001, 0.087, 1.470, 1168.010, 0.251),
    }  # Table 3 of the paper
    for seed in seeds:
        for label, (nrmse, iae, itae, u_l2, du_l2) in base.items():
            f = 1.0 + 0.05 * seed
            est = label.startswith("MPC")
            rows.append(
                {
                    "label": label,
                    "type": label.lower(),
                    "seed": seed,
                    "nrmse": nrmse * f,
                    "iae": iae * f,
                    "itae": itae * f,
                    "u_l2": u_l2,
                    "du_l2": du_l2 * f,
                    "rmse_tau": 0.26 * f if est else np.nan,
                    "mae_tau": 0.18 * f if est else np.nan,
                    "emax_tau": 2.9 if est else np.nan,
                    "std_tau": 0.26 * f if est else np.nan,
                }
            )
    return pd.DataFrame(rows)


def _assert_png(path: Path | None, *, size: tuple[float, float] | None = None) -> np.ndarray:
    """Valid, non-empty PNG; with size=(width_in, height_in) its pixel size matches the figure at ~150 dpi."""
    assert path is not None
    path = Path(path)
    assert path.is_file() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    if size is not None:
        width, height = size
        assert abs(img.shape[1] - width * plots.DPI) <= 2
        assert abs(img.shape[0] - height * plots.DPI) <= 2
    else:
        assert img.shape[0] > 300 and img.shape[1] > 300
    # not a blank canvas
    assert float(img[..., :3].std()) > 0.01
    return img


# ---------------------------------------------------------------------------------------------------- helpers


def test_normalise_metrics_matches_hand_computed_values() -> None:
    metrics = pd.DataFrame(
        {
            "label": ["A", "B", "C"],
            "nrmse": [0.02, 0.01, 0.04],
            "iae": [3.0, 1.5, 1.0],
        }
    )
    norm = plots.normalise_metrics(metrics, ["nrmse", "iae"])
    assert list(norm.index) == ["A", "B", "C"]
    np.testing.assert_allclose(norm["nrmse"], [0.5, 0.25, 1.0])
    np.testing.assert_allclose(norm["iae"], [1.0, 0.5, 1.0 / 3.0])
    np.testing.assert_allclose(norm.max(), [1.0, 1.0])
    # ratios between controllers are preserved
    assert norm.loc["A", "nrmse"] / norm.loc["B", "nrmse"] == pytest.approx(2.0)


def test_normalise_metrics_on_paper_table_3() -> None:
    norm = plots.normalise_metrics(_metrics(), plots.DEFAULT_METRICS)
    np.testing.assert_allclose(norm.max().to_numpy(), 1.0)
    assert norm.loc["LQI", "itae"] == pytest.approx(1.0)
    assert norm.loc["MPC_p", "itae"] == pytest.approx(1.470 / 22.745)
    assert norm.loc["MPC_p", "du_l2"] == pytest.approx(1.0)
    assert norm.loc["PID", "u_l2"] == pytest.approx(1165.490 / 1168.010)


def test_normalise_metrics_averages_seeds_then_normalises() -> None:
    metrics = pd.DataFrame({"label": ["A", "A", "B", "B"], "seed": [0, 1, 0, 1], "iae": [1.0, 3.0, 4.0, 4.0]})
    norm = plots.normalise_metrics(metrics, ["iae"])
    np.testing.assert_allclose(norm["iae"], [0.5, 1.0])  # means 2 and 4


def test_normalise_metrics_zero_and_nan_columns() -> None:
    metrics = pd.DataFrame(
        {"label": ["A", "B"], "zero": [0.0, 0.0], "none": [np.nan, np.nan], "part": [np.nan, 2.0]}
    )
    norm = plots.normalise_metrics(metrics, ["zero", "none", "part"])
    np.testing.assert_allclose(norm["zero"], [0.0, 0.0])
    assert norm["none"].isna().all()
    assert np.isnan(norm.loc["A", "part"]) and norm.loc["B", "part"] == 1.0


def test_normalise_metrics_rejects_missing_column() -> None:
    with pytest.raises(ParameterError, match="nrmse"):
        plots.normalise_metrics(pd.DataFrame({"label": ["A"], "iae": [1.0]}), ["nrmse"])


def test_decimation_preserves_min_max_of_spiky_signal() -> None:
    rng = np.random.default_rng(1)
    n = 50_000
    t = np.arange(n) * 1e-3
    y = 0.01 * rng.standard_normal(n)
    y[12_345] = 7.5  # single-sample spikes that every-k-th thinning would miss
    y[40_001] = -4.25
    td, yd = plots.minmax_decimate(t, y, max_points=1000)
    assert yd.size <= 1010
    assert yd.max() == y.max() == 7.5
    assert yd.min() == y.min() == -4.25
    assert 12.345 in td and 40.001 in td
    assert np.all(np.diff(td) > 0)  # time order kept
    assert td[0] == t[0] and td[-1] == t[-1]


@pytest.mark.parametrize("seed", range(6))
def test_decimated_envelope_contains_every_sample_and_attains_the_extremes(seed: int) -> None:
    """Per pixel column (equal time columns over the span): every sample's value lies within the kept points'
    [min, max] of its column, both are attained by kept samples, kept points are original samples in time order,
    and an all-NaN column keeps a NaN. Uneven sampling and spans wider than the data included."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3_000, 60_000))
    t = np.cumsum(rng.uniform(0.2, 1.8, n)) * 1e-3  # uneven sampling
    y = np.cumsum(rng.standard_normal(n)) + rng.standard_normal(n) * (rng.random(n) < 0.001) * 50.0  # spikes
    y[rng.integers(0, n, 20)] = np.nan
    gap = int(rng.integers(0, n - 500))
    y[gap : gap + 400] = np.nan
    columns = int(rng.integers(50, 1200))
    span = (t[0], t[-1]) if seed % 2 else (t[0] - 1.0, t[-1] + 2.0)
    td, yd = plots.minmax_decimate(t, y, 2 * columns, span=span)
    assert td.size <= 2 * columns + 2 + 2 * columns  # two per column, the ends, a NaN per gap column at most
    assert np.all(np.diff(td) > 0) and td[0] == t[0] and td[-1] == t[-1]
    idx = np.searchsorted(t, td)
    np.testing.assert_array_equal(t[idx], td)  # kept points are samples
    assert np.array_equal(y[idx], yd, equal_nan=True)
    col = np.floor((t - span[0]) * (columns / (span[1] - span[0]))).astype(int)
    kept_col = col[idx]
    for c in np.unique(col):
        mine, kept = y[col == c], yd[kept_col == c]
        finite = mine[np.isfinite(mine)]
        if finite.size == 0:
            assert np.isnan(kept).any()  # the gap stays a gap
            continue
        assert np.nanmin(kept) == finite.min() and np.nanmax(kept) == finite.max()  # attained
        assert np.all((finite >= np.nanmin(kept)) & (finite <= np.nanmax(kept)))  # contained


def test_figures_draw_an_envelope_per_pixel_column_and_every_sample_in_insets(tmp_path: Path, monkeypatch) -> None:
    """plot_responses of a 50 000-sample run: main-panel lines have at most two points per pixel column (plus the
    ends), insets hold every sample of their window."""
    series = _series(n=50_000, ts=1e-3, noise=0.015, load_step=8.0)
    seen = []
    save = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, path, **kw: (seen.append([
        (ax, [line.get_xdata() for line in ax.get_lines()]) for ax in fig.axes
        for ax in [ax, *ax.child_axes]]), save(fig, path, **kw))[1])
    plots.plot_responses(series, tmp_path / "long.png", insets=[(20.0, 27.5)])
    (axes,) = seen
    t = series["LQI"]["t"].to_numpy()
    in_window = int(((t >= 20.0) & (t <= 27.5)).sum())
    insets = [lines for ax, lines in axes if ax.get_xlim() == (20.0, 27.5)]
    mains = [(ax, lines) for ax, lines in axes if ax.get_xlim() != (20.0, 27.5)]
    assert len(insets) == 8 and len(mains) == 8
    for lines in insets:
        assert lines and all(in_window <= x.size <= in_window + 2 for x in lines)  # plus one sample either side
    for ax, lines in mains:
        assert lines and all(x.size <= 2 * plots.pixel_columns(ax) + 2 for x in lines)
        assert max(x.size for x in lines) > 0.5 * plots.pixel_columns(ax)  # not thinner than the pixels


def test_decimation_keeps_short_series_and_nan_gaps() -> None:
    t = np.arange(10.0)
    y = np.arange(10.0) ** 2
    td, yd = plots.minmax_decimate(t, y, max_points=100)
    np.testing.assert_array_equal(td, t)
    np.testing.assert_array_equal(yd, y)
    t = np.arange(10_000.0)
    y = np.sin(t / 100.0)
    y[3000:5000] = np.nan
    td, yd = plots.minmax_decimate(t, y, max_points=200)
    assert np.isnan(yd).any()  # the gap stays a gap
    assert np.nanmax(yd) == pytest.approx(np.nanmax(y))


def test_auto_inset_window_contains_largest_error() -> None:
    series = _series(load_step=None)
    # a sharp tracking error burst at t = 21.7 s in one controller, larger than any ramp lag
    df = series["PID"]
    bump = 2.0 * np.exp(-(((df["t"] - 21.7) / 0.1) ** 2))
    df["y"] = df["y"] - bump
    windows = plots.auto_inset_windows(series)
    assert windows
    i_max = int(np.argmax(np.abs(df["y"] - df["y_ref"]).to_numpy()))
    t_max = float(df["t"].iloc[i_max])
    assert t_max == pytest.approx(21.7, abs=0.02)
    assert any(lo <= t_max <= hi for lo, hi in windows)
    duration = float(df["t"].iloc[-1] - df["t"].iloc[0])
    assert all(hi - lo <= 0.2 * duration for lo, hi in windows)


def test_auto_inset_windows_include_load_step() -> None:
    series = _series(load_step=20.0, n=4000)
    windows = plots.auto_inset_windows(series)
    assert any(lo < 20.0 < hi for lo, hi in windows)
    assert windows == sorted(windows)
    assert all(a[1] < b[0] for a, b in zip(windows, windows[1:], strict=False))  # disjoint


def test_controller_colors_are_fixed_and_stable() -> None:
    a = plots.controller_colors(["LQI", "PID", "MPC_o", "MPC_p", "ablation_x"])
    b = plots.controller_colors(["ablation_x", "mpc_p"])
    assert len(set(a.values())) == 5
    assert a["MPC_p"] == b["mpc_p"]
    assert a["ablation_x"] == b["ablation_x"]
    many = plots.controller_colors([f"variant{i}" for i in range(8)])
    assert len(set(many.values())) == 8


def test_display_label_subscripts() -> None:
    assert plots.display_label("MPC_p") == "MPC$_{p}$"
    assert plots.display_label("LQI") == "LQI"
    assert not plots.display_label("_hidden").startswith("_")


# ---------------------------------------------------------------------------------------------------- figures


def test_plot_responses_writes_png(tmp_path: Path) -> None:
    path = plots.plot_responses(_series(noise=0.015), tmp_path / "responses.png", title="Case I")
    assert path == tmp_path / "responses.png"
    _assert_png(path, size=(12.0, 1.0 + 2.3 * 4))


def test_plot_responses_with_explicit_insets_and_nan_columns(tmp_path: Path) -> None:
    series = _series(labels=("LQI", "MPC_p"))
    series["LQI"]["y_meas"] = np.nan
    series["LQI"].loc[100:200, "u"] = np.nan
    series["MPC_p"] = series["MPC_p"].drop(columns=["y_meas", "current"])
    path = plots.plot_responses(series, tmp_path / "sub" / "r.png", insets=[(7.5, 10.0)])
    _assert_png(path, size=(12.0, 1.0 + 2.3 * 2))
    with pytest.raises(ParameterError):
        plots.plot_responses(series, tmp_path / "bad.png", insets=[(3.0, 2.0)])


def test_plot_responses_long_series(tmp_path: Path) -> None:
    series = _series(n=50_000, ts=1e-3, noise=0.015, load_step=8.0)
    _assert_png(plots.plot_responses(series, tmp_path / "long.png"))


def test_plot_tracking_and_inputs(tmp_path: Path) -> None:
    series = _series()
    _assert_png(plots.plot_tracking(series, tmp_path / "tracking.png", title="x"), size=(10.0, 5.0))
    _assert_png(plots.plot_inputs(series, tmp_path / "inputs.png"), size=(10.0, 5.0))


def test_plot_disturbance_estimates(tmp_path: Path) -> None:
    path = plots.plot_disturbance_estimates(_series(), tmp_path / "dist.png")
    _assert_png(path, size=(10.0, 0.9 + 2.6 * 2))


def test_plot_disturbance_estimates_returns_none_without_estimate(tmp_path: Path) -> None:
    series = _series(estimators=())
    series["PID"] = series["PID"].drop(columns=["tau_hat"])
    out = tmp_path / "dist.png"
    assert plots.plot_disturbance_estimates(series, out) is None
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_plot_radar_and_bars(tmp_path: Path) -> None:
    metrics = _metrics(seeds=(0, 1))
    _assert_png(plots.plot_radar(metrics, tmp_path / "radar.png", title="Case I"))
    _assert_png(plots.plot_normalised_bars(metrics, tmp_path / "bars.png"))
    cols = ("rmse_tau", "mae_tau", "emax_tau", "std_tau")
    _assert_png(plots.plot_radar(metrics, tmp_path / "radar_tau.png", metrics_cols=cols))
    with pytest.raises(ParameterError):
        plots.plot_radar(metrics, tmp_path / "radar2.png", metrics_cols=("nrmse", "iae"))


def test_plot_order_sweep(tmp_path: Path) -> None:
    sweep = pd.DataFrame(
        {
            "order": range(6),
            "rmse_tau": [1.0748, 0.2675, 0.2640, 0.2630, 0.2626, 0.2626],
            "mae_tau": [0.7593, 0.1816, 0.1780, 0.1770, 0.1766, 0.1764],
            "emax_tau": [3.9094, 2.885, 2.885, 2.885, 2.885, 2.885],
            "std_tau": [1.0523, 0.2672, 0.2636, 0.2626, 0.2622, 0.2621],
        }
    )  # Table 1 of the paper
    _assert_png(plots.plot_order_sweep(sweep, tmp_path / "order.png"), size=(9.0, 6.0))
    two = pd.concat([sweep.assign(variant="10 ms"), sweep.assign(variant="1 ms")], ignore_index=True)
    _assert_png(plots.plot_order_sweep(two, tmp_path / "order2.png", title="Sec. 4.6"))


def test_plot_seed_spread(tmp_path: Path) -> None:
    _assert_png(plots.plot_seed_spread(_metrics(seeds=(0, 1, 2, 3)), tmp_path / "seeds.png"))


def test_plot_metric_grid_and_sensitivity(tmp_path: Path) -> None:
    rows = [
        {
            "label": lab,
            "N": n,
            "seed": s,
            "nrmse": f / n + 0.001 * s,
            "iae": f * n,
            "itae": 1.0,
            "u_l2": 2.0,
            "du_l2": np.nan,
        }
        for lab, f in (("MPC_o", 1.0), ("MPC_p", 0.5))
        for n in (2, 10, 100, 1000)
        for s in (0, 1)
    ]
    table = pd.DataFrame(rows)
    _assert_png(plots.plot_metric_grid(table, tmp_path / "grid.png", x="N"))
    _assert_png(plots.plot_metric_grid(table, tmp_path / "grid_nohue.png", x="N", hue=None))
    table["Je_error"] = table["N"].map({2: -0.2, 10: 0.0, 100: 0.1, 1000: 0.2})
    _assert_png(plots.plot_sensitivity(table, tmp_path / "sens.png", x="Je_error"))
    table["solver"] = table["N"].map({2: "piqp", 10: "daqp", 100: "osqp", 1000: "exact"})
    _assert_png(plots.plot_metric_grid(table, tmp_path / "cat.png", x="solver", metrics_cols=("nrmse",)))
    with pytest.raises(ParameterError):
        plots.plot_metric_grid(table, tmp_path / "bad.png", x="nope")


def test_write_scenario_plots(tmp_path: Path) -> None:
    out = tmp_path / "case1"
    paths = plots.write_scenario_plots(_series(), _metrics(), out, title="Case I")
    names = [p.name for p in paths]
    assert names == [
        "responses.png",
        "tracking.png",
        "inputs.png",
        "disturbance.png",
        "radar.png",
        "bars.png",
    ]
    for p in paths:
        assert p.parent == out
        _assert_png(p)
    assert sorted(x.name for x in out.iterdir()) == sorted(names)  # no temporary files left behind


def test_write_scenario_plots_draws_only_the_figures_asked_for(tmp_path: Path) -> None:
    """The pipeline's plot jobs each draw a group of figures; together they are the full set, no figure twice."""
    full = {p.name for p in plots.write_scenario_plots(_series(), _metrics(seeds=(0, 1)), tmp_path / "all")}
    parts: list[str] = []
    for group in (("responses",), ("tracking", "inputs"), ("disturbance", "limits"), ("radar", "bars", "seeds")):
        out = tmp_path / "-".join(group)
        written = [p.name for p in plots.write_scenario_plots(_series(), _metrics(seeds=(0, 1)), out, figures=group)]
        assert sorted(x.name for x in out.iterdir()) == sorted(written)
        assert all(name.removesuffix(".png") in group for name in written)
        parts += written
    assert sorted(parts) == sorted(full) and len(parts) == len(set(parts))
    assert [p.name for p in plots.write_scenario_plots({}, _metrics(), tmp_path / "m", figures=("bars",))] == [
        "bars.png"]  # the metric figures need no series
    with pytest.raises(ParameterError, match="unknown figure 'response'"):
        plots.write_scenario_plots(_series(), _metrics(), tmp_path / "bad", figures=("response",))


def test_write_scenario_plots_seeds_and_no_estimate(tmp_path: Path) -> None:
    paths = plots.write_scenario_plots(_series(estimators=()), _metrics(seeds=(0, 1, 2)), tmp_path)
    names = {p.name for p in paths}
    assert "seeds.png" in names
    assert "disturbance.png" not in names


def test_no_global_matplotlib_state_leaks(tmp_path: Path) -> None:
    before = dict(mpl.rcParams)
    plots.plot_tracking(_series(labels=("LQI",)), tmp_path / "t.png")
    plots.plot_radar(_metrics(), tmp_path / "r.png")
    assert dict(mpl.rcParams) == before


def test_bad_series_input(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="empty"):
        plots.plot_tracking({}, tmp_path / "x.png")
    with pytest.raises(ParameterError, match="'t'"):
        plots.plot_tracking({"LQI": pd.DataFrame({"y": [1.0, 2.0]})}, tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []


def test_plot_limits_draws_every_limit_as_a_line(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from motorbench.plots import plot_limits

    t = np.arange(200) * 0.001
    df = pd.DataFrame({"t": t, "y": np.sin(t), "y_ref": np.sin(t), "current": 5 * np.cos(9 * t),
                       "u": np.clip(30 * np.sin(20 * t), -20, 20)})
    limits = {"u_min": -20.0, "u_max": 20.0, "input_rate_max": 300.0, "current_max": 4.0, "speed_min": None,
              "speed_max": 0.15}
    path = plot_limits({"MPC_p": df, "PID": df * 1.0}, tmp_path / "limits.png", limits=limits)
    assert path.exists() and path.stat().st_size > 1000
    with pytest.raises(ParameterError, match="unknown limit keys"):
        plot_limits({"MPC_p": df}, tmp_path / "x.png", limits={"i_max": 1.0})


# ---------------------------------------------------------------------------------------------------- layout


def _laid_out(monkeypatch, draw, *, placed: bool) -> list[tuple[float, float, float, float]]:
    """The main axes' positions in pixels (x0, y0, x1, y1) when ``draw`` saves its figure, laid out by
    ``_place_axes`` (placed) or by matplotlib's constrained layout."""
    seen: list[list[tuple[float, float, float, float]]] = []
    save, place = plots.save_figure, plots._place_axes
    if not placed:
        monkeypatch.setattr(plots, "_place_axes", lambda fig: False)

    def capture(fig, path, **kwargs):
        w, h = fig.get_figwidth() * fig.dpi, fig.get_figheight() * fig.dpi
        seen.append([(b.x0 * w, b.y0 * h, b.x1 * w, b.y1 * h) for b in (ax.get_position() for ax in fig.axes)])
        return save(fig, path, **kwargs)

    monkeypatch.setattr(plots, "save_figure", capture)
    draw()
    monkeypatch.setattr(plots, "_place_axes", place)
    monkeypatch.setattr(plots, "save_figure", save)
    (positions,) = seen
    return positions


@pytest.mark.parametrize("kind", ["responses", "tracking", "inputs", "disturbance", "limits", "order_sweep"])
def test_computed_margins_put_the_axes_where_constrained_layout_does(tmp_path: Path, monkeypatch, kind) -> None:
    """The figures laid out by ``_place_axes`` (no layout engine's extra draw pass) have their axes within 2
    pixels of where constrained layout puts them, suptitle, axes titles, tick and axis labels, legend included."""
    series = _series(n=20_000, ts=2.5e-3, noise=0.015)
    sweep = pd.DataFrame({"order": [0, 1, 2, 3], "rmse_tau": [0.3, 0.2, 0.1, 0.1], "mae_tau": [0.2, 0.1, 0.1, 0.1],
                          "emax_tau": [3.0, 2.0, 1.5, 1.4], "std_tau": [0.3, 0.2, 0.1, 0.1]})
    draw = {
        "responses": lambda: plots.plot_responses(series, tmp_path / "r.png", title="case"),
        "tracking": lambda: plots.plot_tracking(series, tmp_path / "t.png", title="case"),
        "inputs": lambda: plots.plot_inputs(series, tmp_path / "i.png", title="case"),
        "disturbance": lambda: plots.plot_disturbance_estimates(series, tmp_path / "d.png", title="case"),
        "limits": lambda: plots.plot_limits(series, tmp_path / "l.png", limits={"u_min": -60.0, "u_max": 60.0,
                                                                                  "current_max": 20.0}, title="case"),
        "order_sweep": lambda: plots.plot_order_sweep(sweep, tmp_path / "o.png", title="sweep"),
    }[kind]
    ours, theirs = _laid_out(monkeypatch, draw, placed=True), _laid_out(monkeypatch, draw, placed=False)
    assert len(ours) == len(theirs) > 0
    np.testing.assert_allclose(np.array(ours), np.array(theirs), atol=2.0)


def test_computed_margins_refuse_what_they_do_not_measure(tmp_path: Path) -> None:
    """An axis whose formatter shows an offset (values around 1e5 varying by 1e-2), and a polar axes, are left
    to constrained layout: ``_place_axes`` says no and changes nothing."""
    fig = plots._new_figure(4.0, 3.0)
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], [1e5, 1e5 + 1e-2])
    before = ax.get_position().bounds
    assert plots._place_axes(fig) is False and ax.get_position().bounds == before
    polar = plots._new_figure(4.0, 3.0)
    polar.add_subplot(projection="polar").plot([0.0, 1.0], [0.5, 1.0])
    assert plots._place_axes(polar) is False
    plain = plots._new_figure(4.0, 3.0)
    plain.add_subplot().plot([0.0, 1.0], [0.0, 1.0])
    assert plots._place_axes(plain) is True


def test_a_plot_job_gets_only_the_columns_its_figures_read(tmp_path: Path) -> None:
    """runner.figure_series: each run figure drawn from the columns FIGURE_COLUMNS names gives the same PNG bytes
    as from the whole time series; figures of metrics alone get no series."""
    from motorbench.runner import FIGURE_COLUMNS, figure_series

    series = _series(n=6000, ts=2.5e-3, noise=0.015)
    limits = {"u_min": -60.0, "u_max": 60.0, "current_max": 20.0}
    assert figure_series(series, ["radar", "bars", "seeds"]) == {}
    for name, columns in FIGURE_COLUMNS.items():
        part = figure_series(series, [name])
        assert all(list(df.columns) == [c for c in series["LQI"].columns if c in columns] for df in part.values())
        whole = plots.write_scenario_plots(series, _metrics(), tmp_path / "whole", limits=limits, figures=[name])
        some = plots.write_scenario_plots(part, _metrics(), tmp_path / "part", limits=limits, figures=[name])
        assert [p.name for p in whole] == [p.name for p in some] == [f"{name}.png"]
        assert whole[0].read_bytes() == some[0].read_bytes(), name
