"""Reports: Markdown with tables and figures, and the payload plots of thesis chapter 5.

- :func:`markdown_table` turns a list of dicts into a Markdown table.
- :class:`MarkdownReport` collects headings, text, tables and PNG figures and writes one ``.md``
  file (image links relative to it).
- :func:`plot_payload` draws the payload over time like thesis fig. 5.3: the continuous
  reading, optionally a second system's reading ("common system", A.7), the true payload, and in
  a second panel the deviation with the ±1 % bands of the maximum lifting capacity and of the
  payload.
- :func:`plot_settling` draws the deviation of the filtered reading over the time since lift-off
  for several lifts with the ±band, like fig. 5.13.

Plots use :class:`matplotlib.figure.Figure` directly (no pyplot state, no GUI backend); mass in
kg and time in s at this edge, like everywhere.

Examples
--------
>>> print(markdown_table([{"lift": 1, "m_kg": 1024.04}, {"lift": 2, "m_kg": 306.0}]))
| lift | m_kg |
| ---: | ---: |
| 1 | 1024.0 |
| 2 | 306.0 |
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["markdown_table", "MarkdownReport", "plot_payload", "plot_settling", "totals_section"]


def _cell(v: Any, floatfmt: str) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return "" if math.isnan(v) else format(float(v), floatfmt)
    return str(v).replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None,
                   floatfmt: str = ".1f", headers: dict[str, str] | None = None) -> str:
    """A Markdown (GitHub) table from a list of dicts.

    Parameters
    ----------
    rows : list of dict
        One dict per row.
    columns : list of str, optional
        Columns in order (default: the union of the keys, in first-seen order).
    floatfmt : str
        Format of floats (``format(x, floatfmt)``); NaN and None give an empty cell.
    headers : dict, optional
        Column → header text.

    Returns
    -------
    str
        The table; numeric columns are right-aligned. Empty string for no rows and no columns.
    """
    if columns is None:
        columns = []
        for r in rows:
            columns += [k for k in r if k not in columns]
    if not columns:
        return ""
    headers = headers or {}

    def numeric(c):
        vals = [r.get(c) for r in rows if r.get(c) is not None]
        return bool(vals) and all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
                                  for v in vals)

    head = "| " + " | ".join(_cell(headers.get(c, c), floatfmt) for c in columns) + " |"
    sep = "| " + " | ".join("---:" if numeric(c) else "---" for c in columns) + " |"
    body = ["| " + " | ".join(_cell(r.get(c), floatfmt) for c in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


class MarkdownReport:
    """A Markdown document built block by block.

    Parameters
    ----------
    title : str
        The level-1 heading.

    Examples
    --------
    >>> r = MarkdownReport("Benchmark")
    >>> r.heading("Lifts").table([{"lift": 1, "ok": True}]).text("All good.")  # doctest: +ELLIPSIS
    <dynweisys.report.MarkdownReport object at ...>
    >>> print(r.render())
    # Benchmark
    <BLANKLINE>
    ## Lifts
    <BLANKLINE>
    | lift | ok |
    | ---: | --- |
    | 1 | yes |
    <BLANKLINE>
    All good.
    <BLANKLINE>
    """

    def __init__(self, title: str) -> None:
        self.title = title
        self._blocks: list[tuple[str, Any]] = []

    def heading(self, text: str, level: int = 2) -> MarkdownReport:
        """Add a heading (level 2 by default)."""
        self._blocks.append(("md", "#" * max(1, int(level)) + " " + text))
        return self

    def text(self, text: str) -> MarkdownReport:
        """Add a paragraph (Markdown allowed)."""
        self._blocks.append(("md", text.strip()))
        return self

    def table(self, rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None,
              floatfmt: str = ".1f", caption: str | None = None) -> MarkdownReport:
        """Add a table (see :func:`markdown_table`), with an optional caption line below."""
        t = markdown_table(rows, columns, floatfmt) or "*(no rows)*"
        self._blocks.append(("md", t + (f"\n\n*{caption}*" if caption else "")))
        return self

    def image(self, path: str | Path, caption: str = "") -> MarkdownReport:
        """Add a PNG (or any image); the link is made relative to the report when saved."""
        self._blocks.append(("img", (Path(path), caption)))
        return self

    def render(self, base: str | Path | None = None) -> str:
        """The Markdown text; image links relative to directory ``base`` when given."""
        parts = [f"# {self.title}"]
        for kind, val in self._blocks:
            if kind == "md":
                parts.append(val)
            else:
                p, cap = val
                link = p
                if base is not None:
                    try:
                        link = Path(os.path.relpath(p.resolve(), Path(base).resolve()))
                    except ValueError:  # other drive on Windows
                        link = p
                parts.append(f"![{cap}]({link.as_posix()})" + (f"\n\n*{cap}*" if cap else ""))
        return "\n\n".join(parts) + "\n"

    def save(self, path: str | Path) -> Path:
        """Write the report to ``path`` (``.md``); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.render(base=path.parent))
        return path


def totals_section(report: MarkdownReport, totals) -> MarkdownReport:
    """Add a :class:`dynweisys.logic.Totals` to a report: summary, trucks, lifts, warnings."""
    report.heading(f"Job {totals.job}")
    summary = [{"quantity": "total [kg]", "value": round(totals.job_total, 1)},
               {"quantity": "target [kg]", "value": totals.job_target},
               {"quantity": "loaded lifts", "value": totals.n_lifts},
               {"quantity": "empty lifts", "value": totals.n_empty_lifts},
               {"quantity": "full dumps", "value": totals.n_dumps},
               {"quantity": "partial dumps", "value": totals.n_partial_dumps},
               {"quantity": "set down with load", "value": totals.n_set_down},
               {"quantity": "tare [kg]", "value": round(totals.tare, 1)}]
    report.table(summary, ["quantity", "value"])
    report.heading("Trucks", 3).table(totals.truck_rows())
    lifts = [{"lift": r.index, "truck": r.truck, "t_lift_off_s": r.t_lift_off, "value_kg": r.value,
              "quality": r.quality, "billed_kg": r.billed, "outcome": r.outcome} for r in totals.lifts]
    report.heading("Lifts", 3).table(lifts)
    if totals.warnings:
        report.heading("Warnings", 3).text("\n".join(f"- {w}" for w in totals.warnings))
    return report


# ------------------------------------------------------------------------------------ plots
def _new_figure(nrows: int, height: float):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, height), layout="constrained")
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def plot_payload(t, m, truth, capacity: float = 2000.0, path: str | Path | None = None, *,
                 common=None, common_t=None, label: str = "DynWeiSys", common_label: str = "common system",
                 filtered=None, filtered_label: str = "continuous median", title: str | None = None,
                 dpi: int = 120):
    """Payload over time with truth and ±1 % bands (thesis fig. 5.3).

    Parameters
    ----------
    t : array_like (n,)
        Time [s].
    m : array_like (n,)
        Continuous payload reading [kg] (NaN where not determinable: gaps in the line).
    truth : float or array_like (n,)
        True payload [kg] (per sample allowed; NaN where there is none).
    capacity : float
        Maximum lifting capacity [kg]; the ±1 % band of capacity is ±0.01·capacity.
    path : str or Path, optional
        Save the figure as PNG there.
    common : array_like, optional
        A second system's reading [kg] (e.g. the common system of A.7, which weighs once per
        lift at a given boom stroke), drawn beside the first; at ``common_t`` [s] if given
        (markers), else on ``t`` (line).
    filtered : array_like (n,), optional
        A filtered reading [kg] (e.g. :func:`dynweisys.filters.continuous_median`) to overlay.
    title : str, optional
        Figure title.
    dpi : int
        PNG resolution.

    Returns
    -------
    matplotlib.figure.Figure
        Top: readings, truth, ±1 % of capacity (shaded) and ±1 % of payload (dotted) around
        the truth. Bottom: deviation reading − truth [kg] with both bands.
    """
    t = np.asarray(t, dtype=float)
    m = np.asarray(m, dtype=float)
    tr = np.broadcast_to(np.asarray(truth, dtype=float), t.shape)
    band_c = 0.01 * float(capacity)
    band_p = 0.01 * np.abs(tr)
    fig, (ax, axd) = _new_figure(2, 6.5)
    ax.fill_between(t, tr - band_c, tr + band_c, color="tab:green", alpha=0.18, lw=0,
                    label=f"±1 % of capacity (±{band_c:.0f} kg)")
    ax.plot(t, tr - band_p, ":", color="tab:green", lw=1.0, label="±1 % of payload")
    ax.plot(t, tr + band_p, ":", color="tab:green", lw=1.0)
    ax.plot(t, m, color="tab:blue", lw=0.8, label=label)
    if filtered is not None:
        ax.plot(t, np.asarray(filtered, float), color="tab:purple", lw=1.4, label=filtered_label)
    ax.plot(t, tr, "k--", lw=1.2, label="true payload")
    axd.axhspan(-band_c, band_c, color="tab:green", alpha=0.18, lw=0)
    axd.plot(t, band_p, ":", color="tab:green", lw=1.0)
    axd.plot(t, -band_p, ":", color="tab:green", lw=1.0)
    axd.plot(t, m - tr, color="tab:blue", lw=0.8, label=label)
    if common is not None:
        c = np.asarray(common, dtype=float)
        if common_t is not None:
            ct = np.asarray(common_t, dtype=float)
            ax.plot(ct, c, "s", color="tab:orange", ms=5, label=common_label)
            axd.plot(ct, c - np.interp(ct, t, tr), "s", color="tab:orange", ms=5, label=common_label)
        else:
            ax.plot(t, c, color="tab:orange", lw=0.8, label=common_label)
            axd.plot(t, c - tr, color="tab:orange", lw=0.8, label=common_label)
    if filtered is not None:
        axd.plot(t, np.asarray(filtered, float) - tr, color="tab:purple", lw=1.4, label=filtered_label)
    axd.axhline(0.0, color="k", lw=0.6)
    ax.set_ylabel("payload [kg]")
    axd.set_ylabel("deviation [kg]")
    axd.set_xlabel("time [s]")
    dev = np.abs(m - tr)
    dev = dev[np.isfinite(dev)]
    lim = max(3.0 * band_c, float(np.percentile(dev, 99)) * 1.2 if dev.size else 0.0)
    axd.set_ylim(-lim, lim)
    ax.legend(loc="upper left", fontsize=8, ncol=2)
    axd.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    axd.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    if path is not None:
        _save_png(fig, path, dpi)
    return fig


def plot_settling(cycles: Iterable[tuple[Any, Any, str]], band: float, path: str | Path | None = None,
                  *, title: str | None = None, t_max: float | None = None, dpi: int = 120):
    """Deviation of the filtered reading over the time since lift-off (thesis fig. 5.13).

    Parameters
    ----------
    cycles : iterable of (t_since_lift_off, deviation, label)
        Per lift: time from lift-off [s] and filtered reading − truth [kg].
    band : float
        Half width of the band [kg] (±1 % of capacity).
    path : str or Path, optional
        Save as PNG.
    t_max : float, optional
        Right end of the time axis [s].

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, (ax,) = _new_figure(1, 4.0)
    ax.axhspan(-band, band, color="tab:green", alpha=0.18, lw=0, label=f"±{band:.0f} kg")
    for ts, dev, lab in cycles:
        ax.plot(np.asarray(ts, float), np.asarray(dev, float), lw=1.0, label=lab)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time since lift-off [s]")
    ax.set_ylabel("deviation [kg]")
    if t_max is not None:
        ax.set_xlim(0.0, t_max)
    ax.set_ylim(-5 * band, 5 * band)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    if title:
        ax.set_title(title)
    if path is not None:
        _save_png(fig, path, dpi)
    return fig


def _save_png(fig, path, dpi) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=dpi)
    return path
