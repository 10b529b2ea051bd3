"""Tests of dynweisys.report: Markdown tables/report and the PNG plots (to tmp files only)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from dynweisys import filters as F
from dynweisys import report as R
from dynweisys.logic import WeighingLogic

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_markdown_table_alignment_formatting_and_escaping():
    rows = [{"a": 1, "b": 2.345, "c": "x|y"}, {"a": 2, "b": float("nan"), "d": True}]
    text = R.markdown_table(rows, floatfmt=".2f")
    lines = text.splitlines()
    assert lines[0] == "| a | b | c | d |"
    assert lines[1] == "| ---: | ---: | --- | --- |"
    assert lines[2] == "| 1 | 2.35 | x\\|y |  |"
    assert lines[3] == "| 2 |  |  | yes |"
    assert R.markdown_table([]) == ""
    assert R.markdown_table(rows, columns=["c"], headers={"c": "C"}).splitlines()[0] == "| C |"


def test_plot_payload_writes_png(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(0, 20, 0.01)
    truth = np.where((t > 2) & (t < 18), 1024.0, np.nan)
    m = truth + rng.normal(0, 15, t.size)
    m[rng.random(t.size) < 0.02] = np.nan
    lifted = np.isfinite(truth)
    cm = F.continuous_median(t, m, lifted=lifted)
    out = tmp_path / "fig" / "payload.png"
    fig = R.plot_payload(t, m, truth, 2000.0, out, common=[1050.0, 990.0], common_t=[4.0, 12.0],
                         filtered=cm, title="test configuration 1")
    assert out.is_file() and out.stat().st_size > 5000
    w, h = _png_size(out)
    assert (w, h) == (9 * 120, int(6.5 * 120))
    top, bottom = fig.axes[:2]
    labels = [ln.get_label() for ln in top.get_lines()]
    assert {"DynWeiSys", "true payload", "common system", "continuous median"} <= set(labels)
    lo, hi = bottom.get_ylim()
    assert lo == pytest.approx(-hi) and hi >= 60.0  # at least 3 × the ±20-kg band


def test_plot_payload_with_common_line_and_scalar_truth(tmp_path):
    t = np.linspace(0, 5, 501)
    out = R.plot_payload(t, 306 + np.sin(t), 306.0, path=tmp_path / "p.png", common=300 + t)
    assert (tmp_path / "p.png").read_bytes()[:8] == PNG_MAGIC
    assert len(out.axes[1].get_lines()) >= 4


def test_plot_settling_writes_png(tmp_path):
    t = np.arange(0, 5, 0.01)
    cycles = [(t, 200 * np.exp(-t / k) * np.cos(12 * t), f"cycle {k}") for k in (0.3, 0.6)]
    R.plot_settling(cycles, 20.0, tmp_path / "settle.png", t_max=5.0, title="fig. 5.13")
    assert _png_size(tmp_path / "settle.png")[0] > 0


def test_markdown_report_with_image_and_totals(tmp_path):
    t = np.arange(0, 12, 0.01)
    logic = WeighingLogic(truck_target=700.0)
    logic.run(t, np.where((t > 1) & (t < 6), 800.0, 0.0))
    img = tmp_path / "figs" / "payload.png"
    R.plot_payload(t, np.where((t > 1) & (t < 6), 800.0, np.nan), 800.0, path=img)
    rep = R.MarkdownReport("Job report").text("Synthetic.").image(img, "Payload over time")
    R.totals_section(rep, logic.totals())
    path = rep.save(tmp_path / "out" / "report.md")
    text = path.read_text()
    assert text.startswith("# Job report\n")
    assert "![Payload over time](../figs/payload.png)" in text
    assert "| total [kg] | 800.0 |" in text
    assert "## Job job" in text and "### Warnings" in text and "exceeded" in text
    # the linked file exists relative to the report
    assert (path.parent / "../figs/payload.png").resolve().is_file()
