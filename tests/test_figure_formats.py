"""``--format``: every figure of every command in the formats asked for (PNG by default), each file listed in the
manifest; a bad value is one line naming the option and the allowed values, exit 2, nothing written."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from motorbench.errors import ParameterError
from motorbench.figure_files import drawing_formats, save_figure
from motorbench.options import check_formats, parse_formats

from .test_cli import invoke, one_line_error
from .test_runner import write_config

LQI_PID = [{"label": "LQI", "type": "lqi"}, {"label": "PID", "type": "pid"}]


def check_file(path: Path) -> None:
    """The file is what its suffix says: PNG signature, PDF header and trailer, SVG as well-formed XML."""
    data = path.read_bytes()
    if path.suffix == ".png":
        assert data.startswith(b"\x89PNG\r\n\x1a\n"), path
    elif path.suffix == ".pdf":
        assert data.startswith(b"%PDF-") and b"%%EOF" in data[-64:], path
    elif path.suffix == ".svg":
        assert ET.fromstring(data).tag == "{http://www.w3.org/2000/svg}svg", path
    else:
        raise AssertionError(f"unexpected figure file {path}")


def test_parse_formats():
    assert parse_formats(None) == ("png",) and parse_formats([]) == ("png",)
    assert parse_formats("png,pdf") == ("png", "pdf")
    assert parse_formats(["svg", "png, PDF"]) == ("svg", "png", "pdf")
    assert check_formats(("pdf",)) == ("pdf",)
    for bad in ("jpg", "png,", "png;pdf", ""):
        with pytest.raises(ParameterError, match=r"^--format: must be one or more of png, pdf, svg"):
            parse_formats(bad)
    with pytest.raises(ParameterError, match="--format: png is given twice"):
        parse_formats(["png", "png"])
    with pytest.raises(ParameterError, match="--format"):
        check_formats(())


def test_save_figure_writes_each_format_and_the_same_figure_gives_the_same_bytes(tmp_path):
    def draw() -> Figure:
        fig = Figure(figsize=(2, 2))
        FigureCanvasAgg(fig)
        fig.subplots().plot([0, 1], [1, 0], label="x")
        return fig

    written = save_figure(draw(), tmp_path / "a" / "f.png", formats=("png", "pdf", "svg"))
    assert [p.name for p in written] == ["f.png", "f.pdf", "f.svg"]
    for p in written:
        check_file(p)
    with drawing_formats(("svg",)):
        (again,) = save_figure(draw(), tmp_path / "b" / "f.png")
    assert again.name == "f.svg" and again.read_bytes() == written[2].read_bytes()
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b", "f.pdf", "f.png", "f.svg", "f.svg"]


def _plots(folder: Path) -> tuple[list[str], list[str]]:
    manifest = json.loads((folder / "manifest.json").read_text())
    on_disk = sorted(p.relative_to(folder).as_posix() for p in (folder / "plots").iterdir())
    return sorted(manifest["files"]["plots"]), on_disk


def test_run_writes_every_figure_in_every_format_and_the_manifest_lists_them(tmp_path):
    out = tmp_path / "r"
    result = invoke("run", write_config(tmp_path, controllers=LQI_PID), "--out", out, "--executor", "inline",
                    "--format", "png,pdf", "--format", "svg")
    assert result.exit_code == 0, result.output
    listed, on_disk = _plots(out / "tiny")
    assert listed == on_disk
    stems = {Path(p).stem for p in listed}
    assert {"responses", "tracking", "inputs"} <= stems
    assert sorted(listed) == sorted(f"plots/{s}.{fmt}" for s in stems for fmt in ("png", "pdf", "svg"))
    for name in listed:
        check_file(out / "tiny" / name)


def test_the_default_is_png_alone_and_vector_only_runs_draw_no_png(tmp_path):
    config = write_config(tmp_path, controllers=LQI_PID)
    assert invoke("run", config, "--out", tmp_path / "png", "--executor", "inline").exit_code == 0
    listed, on_disk = _plots(tmp_path / "png" / "tiny")
    assert listed == on_disk and listed and all(p.endswith(".png") for p in listed)
    assert invoke("run", config, "--out", tmp_path / "pdf", "--executor", "inline", "--format", "pdf").exit_code == 0
    vector, _ = _plots(tmp_path / "pdf" / "tiny")
    assert vector == sorted(p[:-4] + ".pdf" for p in listed)


def test_sweep_and_sweep_order_figures_in_svg(tmp_path):
    config = write_config(tmp_path, controllers=[{"label": "MPC_p", "type": "flat_mpc", "params": {"horizon": 5}}],
                          duration=1.0, order_sweep={"orders": [0, 1]})
    out = tmp_path / "r"
    assert invoke("sweep-order", config, "--out", out, "--executor", "inline", "--format", "svg").exit_code == 0
    assert invoke("sweep", config, "--set", "seed=1,2", "--out", out, "--executor", "inline",
                  "--format", "svg,png").exit_code == 0
    for folder, formats in (("tiny-order-sweep", {".svg"}), ("tiny-sweep", {".svg", ".png"})):
        listed, on_disk = _plots(out / folder)
        assert listed == on_disk and listed
        assert {Path(p).suffix for p in listed} == formats
        for name in listed:
            check_file(out / folder / name)


@pytest.mark.parametrize("command", [
    ["run", "{config}"], ["sweep", "{config}", "--set", "seed=1,2"], ["sweep-order", "{config}"],
    ["reproduce", "--configs", "{configs}", "--report", "{out}/report.md"], ["analyze", "{config}"],
    ["tune", "{config}", "--label", "PID", "--free", "controllers.PID.params.kp=0.001:1"],
])
@pytest.mark.parametrize("value", ["jpg", "png,eps", "png,png"])
def test_a_bad_format_is_one_line_exit_2_and_nothing_written(tmp_path, command, value):
    config = write_config(tmp_path, controllers=LQI_PID, order_sweep={"orders": [0]})
    out = tmp_path / "out"
    args = [a.format(config=config, configs=tmp_path, out=out) for a in command]
    result = invoke(*args, "--out", out, "--format", value)
    assert result.exit_code == 2, result.output
    one_line_error(result, "--format")
    if value != "png,png":
        one_line_error(result, "png, pdf, svg")
    assert not out.exists()


def test_analyze_and_tune_write_their_figures_in_the_formats_asked_for(tmp_path):
    configs = Path(__file__).resolve().parents[1] / "configs"
    result = invoke("analyze", configs / "case2.yaml", "--only", "PID", "--out", tmp_path / "a", "--format", "pdf,svg")
    assert result.exit_code == 0, result.output
    folder = tmp_path / "a" / "case2-analysis"
    figures = sorted(p.name for p in folder.iterdir() if p.suffix != ".csv")
    assert figures == ["bode.pdf", "bode.svg", "sensitivity.pdf", "sensitivity.svg"]
    for name in figures:
        check_file(folder / name)
    config = tmp_path / "short.yaml"
    config.write_text(f"extends: {configs / 'case2.yaml'}\noverrides: {{duration: 6.0}}\n")
    result = invoke("tune", config, "--label", "PID", "--free", "controllers.PID.params.kp=0.001:1",
                    "--max-evaluations", "2", "--seeds", "1-1", "--out", tmp_path / "t", "--format", "svg")
    assert result.exit_code == 0, result.output
    folder = next((tmp_path / "t").iterdir())
    assert sorted(p.name for p in folder.iterdir()) == ["best.yaml", "history.csv", "history.svg"]
    check_file(folder / "history.svg")


def test_png_has_the_pixels_savefig_draws_without_the_opaque_alpha_channel(tmp_path):
    """save_figure's PNG of an opaque figure: RGB with exactly the pixels of matplotlib's own savefig (RGBA);
    a figure with transparent pixels keeps its alpha channel."""
    from PIL import Image

    def draw(face: str) -> Figure:
        fig = Figure(figsize=(3, 2), dpi=150, facecolor=face)
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.plot([0, 1, 2], [1, 0, 2], label="x")
        ax.set_title("$\\omega_1$ [rad/s]")
        return fig

    (ours,) = save_figure(draw("white"), tmp_path / "ours.png", formats=("png",), dpi=150)
    draw("white").savefig(tmp_path / "theirs.png", format="png", dpi=150)
    mine, theirs = Image.open(ours), Image.open(tmp_path / "theirs.png")
    assert mine.mode == "RGB" and theirs.mode == "RGBA" and mine.info["dpi"] == pytest.approx((150, 150), abs=0.05)
    assert mine.tobytes() == theirs.convert("RGB").tobytes()
    assert theirs.getchannel("A").getextrema() == (255, 255)
    (clear,) = save_figure(draw("none"), tmp_path / "clear.png", formats=("png",), dpi=150)
    draw("none").savefig(tmp_path / "clear-theirs.png", format="png", dpi=150)
    assert Image.open(clear).mode == "RGBA"
    assert Image.open(clear).tobytes() == Image.open(tmp_path / "clear-theirs.png").tobytes()


def test_png_at_another_dpi_than_the_figures_goes_through_savefig(tmp_path):
    """A figure drawn at 100 dpi saved at 150: savefig's path (the canvas is drawn at the saving dpi)."""
    from PIL import Image

    fig = Figure(figsize=(2, 2), dpi=100)
    FigureCanvasAgg(fig)
    fig.subplots().plot([0, 1], [1, 0])
    path, _ = save_figure(fig, tmp_path / "f.png", formats=("png", "svg"), dpi=150)
    assert Image.open(path).size == (300, 300)
