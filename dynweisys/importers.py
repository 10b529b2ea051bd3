"""Importers: logger CSV files, MDF4 measurement files and the project's own format → Recording.

A real machine's data logger names its channels its own way and writes them in its own units
("PressureBoomA" in bar, "IMU3_GyroY" in deg/s). A *channel mapping* tells the importer which
column feeds which project channel (see :mod:`dynweisys.recording` for the names) and in which
unit the column is::

    mapping = {
        "p_boom_a": ("PressureBoomA", "bar"),
        "p_boom_b": ("PressureBoomB", "bar"),
        "s3_gy": ("IMU3_GyroY", "deg/s"),
        "s3_ax": ("IMU3_AccX", "g"),
        "oil_temp": ("OilTemp", "degC"),
    }

Units are converted once, here, to SI (:data:`UNITS`); the converted unit must be the one the
project channel expects (a pressure mapped with ``"deg"`` is an error). A mapping value may be
just the column name when the column is already in SI, or ``(column, None)`` to use the unit
the MDF file stores with the channel.

Data problems never change the number of rows: cells that are empty or not numbers become NaN
(with one warning per column counting them), spikes and out-of-range values pass through
unchanged (the estimator flags them, :mod:`dynweisys.flags`). A mapped column that is absent
raises :class:`MissingChannelsError` naming every missing one, or, with
``allow_missing=True``, gives an all-NaN channel and a :class:`MissingChannelWarning`.

Examples
--------
>>> import io
>>> text = "Zeit;PressureBoomA;IMU3_GyroY\\n0,00;100,5;1,0\\n0,01;101,0;-2,0\\n"
>>> rec = read_csv(io.StringIO(text), {"p_boom_a": ("PressureBoomA", "bar"),
...                                     "s3_gy": ("IMU3_GyroY", "deg/s")}, time=("Zeit", "s"))
>>> rec.channels["p_boom_a"].tolist(), round(float(rec.channels["s3_gy"][1]), 6)
([10050000.0, 10100000.0], -0.034907)
"""

from __future__ import annotations

import io
import math
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .recording import EDGE_UNITS, Recording, RecordingFormatError, channel_unit, load_recording

__all__ = [
    "UNITS",
    "ImportFormatError",
    "MissingChannelsError",
    "MissingChannelWarning",
    "UnparsableCellsWarning",
    "unit_to_si",
    "to_si",
    "read_csv",
    "read_mdf",
    "read_recording",
    "read_any",
    "load_mapping",
    "convert_file",
]

G0 = 9.80665  #: standard gravity [m/s²] (for accelerometers logging in g)

#: Edge unit → (SI unit, factor, offset): ``SI = value * factor + offset``.
UNITS: dict[str, tuple[str, float, float]] = {
    # pressure
    "Pa": ("Pa", 1.0, 0.0),
    "hPa": ("Pa", 1e2, 0.0),
    "kPa": ("Pa", 1e3, 0.0),
    "MPa": ("Pa", 1e6, 0.0),
    "mbar": ("Pa", 1e2, 0.0),
    "bar": ("Pa", 1e5, 0.0),
    "psi": ("Pa", 6894.757293168361, 0.0),  # lbf/in² = 4.4482216152605 N / (0.0254 m)²
    # angle, angular rate, angular acceleration
    "rad": ("rad", 1.0, 0.0),
    "deg": ("rad", math.pi / 180.0, 0.0),
    "rad/s": ("rad/s", 1.0, 0.0),
    "deg/s": ("rad/s", math.pi / 180.0, 0.0),
    "rpm": ("rad/s", 2.0 * math.pi / 60.0, 0.0),
    "rad/s^2": ("rad/s^2", 1.0, 0.0),
    "deg/s^2": ("rad/s^2", math.pi / 180.0, 0.0),
    # acceleration (specific force)
    "m/s^2": ("m/s^2", 1.0, 0.0),
    "g": ("m/s^2", G0, 0.0),
    "mg": ("m/s^2", G0 * 1e-3, 0.0),
    # temperature
    "K": ("K", 1.0, 0.0),
    "degC": ("K", 1.0, 273.15),
    "degF": ("K", 5.0 / 9.0, 273.15 - 32.0 * 5.0 / 9.0),
    # time, length, speed, mass, force, dimensionless
    "s": ("s", 1.0, 0.0),
    "ms": ("s", 1e-3, 0.0),
    "us": ("s", 1e-6, 0.0),
    "ns": ("s", 1e-9, 0.0),
    "min": ("s", 60.0, 0.0),
    "m": ("m", 1.0, 0.0),
    "mm": ("m", 1e-3, 0.0),
    "cm": ("m", 1e-2, 0.0),
    "m/s": ("m/s", 1.0, 0.0),
    "mm/s": ("m/s", 1e-3, 0.0),
    "kg": ("kg", 1.0, 0.0),
    "t": ("kg", 1e3, 0.0),
    "N": ("N", 1.0, 0.0),
    "kN": ("N", 1e3, 0.0),
    "Nm": ("Nm", 1.0, 0.0),
    "kNm": ("Nm", 1e3, 0.0),
    "1": ("1", 1.0, 0.0),
    "%": ("1", 1e-2, 0.0),
}

_ALIASES = {
    "": "1", "-": "1", "none": "1",
    "°": "deg", "degree": "deg", "degrees": "deg",
    "°/s": "deg/s", "dps": "deg/s", "degps": "deg/s", "radps": "rad/s",
    "°/s^2": "deg/s^2", "degps2": "deg/s^2", "radps2": "rad/s^2",
    "mps2": "m/s^2", "m/s2": "m/s^2", "m/s/s": "m/s^2",
    "°c": "degC", "degc": "degC", "c": "degC", "celsius": "degC", "°f": "degF", "degf": "degF",
    "kelvin": "K", "sec": "s", "µs": "us", "μs": "us", "n·m": "Nm", "n*m": "Nm", "n m": "Nm",
    "mps": "m/s", "bar(g)": "bar", "barg": "bar",
}
_LOWER = {k.lower(): k for k in UNITS}


class ImportFormatError(RecordingFormatError):
    """An input file cannot be imported (layout, time column, unknown unit …)."""


class MissingChannelsError(ImportFormatError, KeyError):
    """Mapped columns are absent from the file (``missing``: channel → column)."""

    def __init__(self, missing: dict[str, str], available: list[str], source: str = "") -> None:
        self.missing = dict(missing)
        self.available = list(available)
        lst = ", ".join(f"{ch} <- {col!r}" for ch, col in missing.items())
        avail = ", ".join(repr(a) for a in available[:30]) + (" …" if len(available) > 30 else "")
        msg = (f"{source + ': ' if source else ''}missing column(s) for channel(s) {lst}; "
               f"available: {avail}; pass allow_missing=True to fill them with NaN")
        super().__init__(msg)

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class MissingChannelWarning(UserWarning):
    """A mapped column is absent and was filled with NaN (``allow_missing=True``)."""


class UnparsableCellsWarning(UserWarning):
    """Cells that are not numbers were read as NaN."""


def unit_to_si(unit: str) -> tuple[str, float, float]:
    """(SI unit, factor, offset) of an edge unit; ``SI = value * factor + offset``.

    Accepts the keys of :data:`UNITS` (case-insensitive where unambiguous), ``²`` for ``^2``,
    ``°`` for ``deg`` and a few logger spellings (``degps``, ``mps2``, ``°C``).

    Raises
    ------
    ImportFormatError
        For an unknown unit (the message lists the known ones).

    Examples
    --------
    >>> unit_to_si("bar"), unit_to_si("°/s")[0], unit_to_si("m/s²")[0], unit_to_si("°C")
    (('Pa', 100000.0, 0.0), 'rad/s', 'm/s^2', ('K', 1.0, 273.15))
    """
    if unit is None:
        unit = "1"
    u = str(unit).strip().replace("²", "^2").replace("**", "^")
    if u in UNITS:
        return UNITS[u]
    low = u.lower()
    if low in _ALIASES:
        return UNITS[_ALIASES[low]]
    if u in ("Mpa", "MPA"):
        return UNITS["MPa"]
    low = low.replace("°", "deg")
    if low in _LOWER and low not in ("mpa", "mbar"):  # milli or mega: must be spelt right
        return UNITS[_LOWER[low]]
    raise ImportFormatError(f"unknown unit {unit!r}; known: {', '.join(UNITS)}")


def to_si(values, unit: str) -> tuple[np.ndarray, str]:
    """Convert values in ``unit`` to SI; returns (values, SI unit).

    Examples
    --------
    >>> to_si([1.0, 2.0], "psi")[0].round(3).tolist(), to_si([20.0], "degC")
    ([6894.757, 13789.515], (array([293.15]), 'K'))
    """
    si, fac, off = unit_to_si(unit)
    a = np.asarray(values, dtype=float)
    return a * fac + off if (fac != 1.0 or off != 0.0) else a.copy(), si


def _parse_mapping(mapping: Mapping[str, Any]) -> dict[str, tuple[str, str | None]]:
    out = {}
    for ch, spec in mapping.items():
        if isinstance(spec, str):
            col, unit = spec, channel_unit(ch)
        else:
            try:
                col, unit = spec
            except (TypeError, ValueError):
                raise ImportFormatError(
                    f"mapping for {ch!r} must be 'column' or ('column', 'unit'), got {spec!r}") from None
        out[str(ch)] = (str(col), unit)
    return out


def _check_unit(ch: str, si: str) -> None:
    want = channel_unit(ch)
    if want != "1" and si != want:
        raise ImportFormatError(f"channel {ch!r} expects {want}, but its unit converts to {si}")
    if si not in EDGE_UNITS:
        raise ImportFormatError(f"channel {ch!r}: SI unit {si!r} cannot be stored in a recording")


def _missing(missing, available, allow_missing, source):
    if not missing:
        return
    if not allow_missing:
        raise MissingChannelsError(missing, available, source)
    for ch, col in missing.items():
        warnings.warn(f"{source + ': ' if source else ''}column {col!r} for channel {ch!r} is "
                      "missing; filled with NaN", MissingChannelWarning, stacklevel=3)


# ------------------------------------------------------------------------------------- CSV
def _sniff_sep(first_line: str) -> str:
    counts = {s: first_line.count(s) for s in (";", "\t", ",")}
    best = max(counts, key=counts.get)
    return best if counts[best] else ","


_DECIMAL_COMMA = re.compile(r"(?:^|[;\t ])[+-]?\d*,\d+(?:[eE][+-]?\d+)?(?=$|[;\t ])", re.M)


def _numeric(col: np.ndarray, decimal: str) -> tuple[np.ndarray, int]:
    """Strings → float; unparsable non-empty cells → NaN; returns (values, number unparsable)."""
    import pandas as pd

    s = pd.Series(col, dtype="object").astype(str).str.strip()
    if decimal != ".":  # "1.234,5" -> "1234.5"; a cell without the decimal mark is left as is
        has = s.str.contains(decimal, regex=False)
        s = s.where(~has, s.str.replace(".", "", regex=False).str.replace(decimal, ".", regex=False))
    empty = s.isin(["", "nan", "NaN", "NAN", "None", "null", "NULL", "NA", "N/A", "-"])
    vals = pd.to_numeric(s.where(~empty, "nan"), errors="coerce").to_numpy(dtype=float)
    bad = int((np.isnan(vals) & ~empty.to_numpy()).sum())
    return vals, bad


def read_csv(source, mapping: Mapping[str, Any], time: str | tuple[str, str] = ("time", "s"), *,
             sep: str | None = None, decimal: str | None = None, skiprows: int | list[int] | None = None,
             encoding: str = "utf-8", allow_missing: bool = False, time_zero: bool = False,
             meta: dict | None = None) -> Recording:
    """Read a logger CSV file with a channel mapping into a :class:`~dynweisys.recording.Recording`.

    Parameters
    ----------
    source : str, Path or file-like
        The CSV file (one header row with column names).
    mapping : dict
        Project channel → ``(column, unit)`` or ``column`` (already SI), see the module docstring.
    time : str or (str, str)
        Time column and its unit (``"s"``, ``"ms"``, ``"us"``, ``"min"``, or ``"datetime"`` for
        ISO timestamps, converted to seconds since the first one).
    sep : str, optional
        Field separator; default: the most frequent of ``;``, tab, ``,`` in the header line.
    decimal : str, optional
        Decimal mark; default: ``","`` when the separator is not ``","`` and some cell looks like
        ``12,5`` (German spreadsheet export), else ``"."``. In a cell that contains the decimal
        comma, dots are thousands separators and removed (``1.234,5`` → 1234.5).
    skiprows : int or list of int, optional
        Preamble rows to skip before the header (as ``pandas.read_csv``).
    encoding : str
        Text encoding.
    allow_missing : bool
        Fill mapped columns that are absent with NaN (with a warning) instead of raising.
    time_zero : bool
        Shift time so that the first sample is at 0 s.
    meta : dict, optional
        Extra metadata for the recording.

    Returns
    -------
    Recording
        One sample per data row of the file (rows are never dropped), channels in SI.

    Raises
    ------
    MissingChannelsError
        If mapped columns (or the time column) are absent (and ``allow_missing`` is False;
        a missing time column always raises).
    ImportFormatError
        Unknown unit, a unit that does not fit the channel, a time column with empty or
        non-numeric cells, decreasing time, or a malformed file.
    """
    import pandas as pd

    if isinstance(source, (str, Path)):
        text = Path(source).read_text(encoding=encoding)
        name = str(source)
    else:
        text = source.read()
        if isinstance(text, bytes):
            text = text.decode(encoding)
        name = getattr(source, "name", "") or "<csv>"
    lines = text.splitlines()
    nskip = skiprows if isinstance(skiprows, int) else 0
    header_line = next((ln for ln in lines[nskip:] if ln.strip()), "")
    if not header_line:
        raise ImportFormatError(f"{name}: empty file, no header row")
    sep = sep or _sniff_sep(header_line)
    if decimal is None:
        decimal = "," if sep != "," and _DECIMAL_COMMA.search(text) else "."
    try:
        df = pd.read_csv(io.StringIO(text), sep=sep, dtype=str, keep_default_na=False,
                         skiprows=skiprows, skipinitialspace=True, engine="c")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        raise ImportFormatError(f"{name}: cannot parse as CSV (sep={sep!r}): {exc}") from exc
    df.columns = [str(c).strip().lstrip("\ufeff").strip() for c in df.columns]
    cols = list(df.columns)
    tcol, tunit = (time, "s") if isinstance(time, str) else time
    if tcol not in cols:
        raise MissingChannelsError({"time": tcol}, cols, name)
    if str(tunit).lower() == "datetime":
        stamps = pd.to_datetime(df[tcol].str.strip(), errors="coerce")
        if stamps.isna().any():
            rows = list(np.flatnonzero(stamps.isna().to_numpy())[:5] + 2 + nskip)
            raise ImportFormatError(f"{name}: time column {tcol!r} has unparsable timestamps (rows {rows})")
        t = (stamps - stamps.iloc[0]).dt.total_seconds().to_numpy(dtype=float) if len(df) else np.zeros(0)
    else:
        traw, bad = _numeric(df[tcol].to_numpy(), decimal)
        if not np.all(np.isfinite(traw)):
            rows = list(np.flatnonzero(~np.isfinite(traw))[:5] + 2 + nskip)
            raise ImportFormatError(f"{name}: time column {tcol!r} has empty or non-numeric cells (rows {rows})")
        t, si = to_si(traw, tunit)
        if si != "s":
            raise ImportFormatError(f"{name}: time unit {tunit!r} is not a time")
    if time_zero and t.size:
        t = t - t[0]
    spec = _parse_mapping(mapping)
    missing = {ch: col for ch, (col, _) in spec.items() if col not in cols}
    _missing(missing, cols, allow_missing, name)
    channels, units, n = {}, {}, len(df)
    for ch, (col, unit) in spec.items():
        si, _, _ = unit_to_si(unit if unit is not None else channel_unit(ch))
        _check_unit(ch, si)
        units[ch] = si
        if ch in missing:
            channels[ch] = np.full(n, np.nan)
            continue
        raw, bad = _numeric(df[col].to_numpy(), decimal)
        if bad:
            warnings.warn(f"{name}: column {col!r}: {bad} cell(s) are not numbers, read as NaN",
                          UnparsableCellsWarning, stacklevel=2)
        channels[ch] = to_si(raw, unit if unit is not None else si)[0]
    md = {"source": "csv", "file": name, "mapping": {k: list(v) for k, v in spec.items()}}
    if t.size > 1:
        md["sample_rate"] = float(1.0 / np.median(np.diff(t))) if np.median(np.diff(t)) > 0 else float("nan")
    md.update(meta or {})
    if not math.isfinite(md.get("sample_rate", 0.0)):
        md.pop("sample_rate")
    try:
        return Recording(t, channels, meta=md, units=units)
    except ValueError as exc:
        raise ImportFormatError(f"{name}: {exc}") from exc


# ------------------------------------------------------------------------------------- MDF
def _resample(ts, xs, grid, interpolation, max_gap):
    out = np.full(grid.size, np.nan)
    if ts.size == 0:
        return out
    order = np.argsort(ts, kind="stable")
    ts, xs = ts[order], xs[order]
    inside = (grid >= ts[0]) & (grid <= ts[-1])
    if ts.size == 1:
        out[np.isclose(grid, ts[0])] = xs[0]
        return out
    if interpolation == "linear":
        out[inside] = np.interp(grid[inside], ts, xs)
    elif interpolation == "previous":
        idx = np.searchsorted(ts, grid[inside], side="right") - 1
        out[inside] = xs[np.clip(idx, 0, ts.size - 1)]
    else:
        raise ValueError(f"interpolation must be 'linear' or 'previous', got {interpolation!r}")
    if max_gap is not None:
        i = np.clip(np.searchsorted(ts, grid, side="right"), 1, ts.size - 1)
        gap = ts[i] - ts[i - 1]
        exact = np.isclose(grid, ts[i - 1]) | np.isclose(grid, ts[i])
        out[(gap > max_gap) & ~exact] = np.nan
    return out


def read_mdf(path, mapping: Mapping[str, Any], *, raster: float = 0.01, master: str | None = None,
             interpolation: str = "linear", max_gap: float | None = 0.1, allow_missing: bool = False,
             time_zero: bool = False, meta: dict | None = None) -> Recording:
    """Read an ASAM MDF (v3/v4) measurement file with asammdf and resample it.

    Parameters
    ----------
    path : str or Path
        ``.mf4`` / ``.mdf`` / ``.dat`` file.
    mapping : dict
        Project channel → ``(MDF channel name, unit)``; unit ``None`` (or a bare name) takes the
        unit stored in the file (falling back to SI when the file has none).
    raster : float
        Step of the common time base [s] (default 0.01 s = 100 Hz), from the earliest to the
        latest sample of the mapped channels.
    master : str, optional
        Use the time stamps of this MDF channel as the time base instead of ``raster``.
    interpolation : {"linear", "previous"}
        Between samples: linear, or hold the previous value (CAN-style).
    max_gap : float or None
        Grid points inside a gap of a channel longer than this [s] become NaN (no bridging of
        dropouts); None bridges every gap.
    allow_missing : bool
        Fill absent channels with NaN (warning) instead of raising.
    time_zero : bool
        Shift the time base to start at 0 s.
    meta : dict, optional
        Extra metadata.

    Returns
    -------
    Recording
        Outside a channel's own time span its values are NaN (never extrapolated).

    Raises
    ------
    MissingChannelsError
        Absent channels (or master), unless ``allow_missing``.
    ImportFormatError
        Unreadable file, unknown or unfitting unit.
    """
    from asammdf import MDF

    path = Path(path)
    try:
        mdf = MDF(str(path))
    except Exception as exc:  # asammdf raises several types for broken files
        raise ImportFormatError(f"{path}: cannot read as MDF: {exc}") from exc
    try:
        available = sorted(mdf.channels_db)
        spec = _parse_mapping({k: (v, None) if isinstance(v, str) else v for k, v in mapping.items()})
        missing = {ch: col for ch, (col, _) in spec.items() if col not in mdf.channels_db}
        if master is not None and master not in mdf.channels_db:
            raise MissingChannelsError({"time (master)": master}, available, str(path))
        _missing(missing, available, allow_missing, str(path))
        sigs = {}
        for ch, (col, _) in spec.items():
            if ch in missing:
                continue
            s = mdf.get(col)
            samples = np.asarray(s.samples)
            if samples.dtype.kind not in "biuf":
                raise ImportFormatError(f"{path}: channel {col!r} is not numeric ({samples.dtype})")
            sigs[ch] = (np.asarray(s.timestamps, float), samples, str(s.unit or "").strip())
        if master is not None:
            grid = np.asarray(mdf.get(master).timestamps, dtype=float)
        else:
            if not raster > 0:
                raise ValueError(f"raster must be > 0 s, got {raster!r}")
            spans = [(ts[0], ts[-1]) for ts, _, _ in sigs.values() if ts.size]
            if spans:
                t0, t1 = min(a for a, _ in spans), max(b for _, b in spans)
                grid = t0 + np.arange(int(math.floor((t1 - t0) / raster + 1e-9)) + 1) * raster
            else:
                grid = np.zeros(0)
    finally:
        mdf.close()
    channels, units = {}, {}
    for ch, (_, unit) in spec.items():
        if ch in sigs:
            ts, xs, file_unit = sigs[ch]
            u = unit if unit is not None else (file_unit or channel_unit(ch))
            vals, si = to_si(xs.astype(float), u)
            interp = "previous" if xs.dtype.kind in "biu" else interpolation
            channels[ch] = _resample(ts, vals, grid, interp, max_gap)
        else:
            si = unit_to_si(unit)[0] if unit is not None else channel_unit(ch)
            channels[ch] = np.full(grid.size, np.nan)
        _check_unit(ch, si)
        units[ch] = si
    t = grid - grid[0] if (time_zero and grid.size) else grid
    md = {"source": "mdf", "file": str(path), "mapping": {k: list(v) for k, v in spec.items()}}
    if master is None:
        md["sample_rate"] = 1.0 / raster
    md.update(meta or {})
    try:
        return Recording(t, channels, meta=md, units=units)
    except ValueError as exc:
        raise ImportFormatError(f"{path}: {exc}") from exc


# --------------------------------------------------------------------------- own format
def read_recording(path) -> Recording:
    """The project's own format (``NAME.csv`` + ``NAME.json``), see :func:`~dynweisys.recording.load_recording`."""
    return load_recording(path)


def read_any(path, mapping: Mapping[str, Any] | None = None, **kwargs) -> Recording:
    """Pick the importer from the file: MDF (``.mf4``/``.mdf``/``.dat``), the project's own
    format (a CSV with a JSON of format ``dynweisys-recording`` beside it, or a directory),
    else a logger CSV (needs ``mapping``).

    Raises
    ------
    ImportFormatError
        A logger CSV without a mapping.
    """
    p = Path(path)
    if p.suffix.lower() in (".mf4", ".mdf", ".dat"):
        if mapping is None:
            raise ImportFormatError(f"{p}: an MDF file needs a channel mapping")
        return read_mdf(p, mapping, **kwargs)
    if p.is_dir() or p.with_suffix(".json").is_file() or (p.suffix == "" and p.with_suffix(".csv").is_file()):
        return read_recording(p)
    if mapping is None:
        raise ImportFormatError(f"{p}: a logger CSV needs a channel mapping (no {p.with_suffix('.json').name})")
    return read_csv(p, mapping, **kwargs)


# ----------------------------------------------------------------------- mapping files, CLI
_OPTION_KEYS = {"time", "sep", "decimal", "skiprows", "encoding", "raster", "master", "interpolation",
                "max_gap", "allow_missing", "time_zero"}


def load_mapping(path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read a channel-mapping file (JSON or TOML).

    The file holds ``channels`` (project channel → ``[column, unit]`` or ``column``) and,
    optionally, importer options (``time = ["Zeit", "s"]``, ``sep``, ``decimal``, ``skiprows``,
    ``raster``, ``master``, ``interpolation``, ``max_gap``, ``allow_missing``, ``time_zero``)::

        # logger.toml
        time = ["Zeit", "ms"]
        sep = ";"
        [channels]
        p_boom_a = ["PressureBoomA", "bar"]
        s3_gy = ["IMU3_GyroY", "deg/s"]

    Returns
    -------
    (dict, dict)
        The mapping (channel → (column, unit)) and the options (keyword arguments of
        :func:`read_csv` / :func:`read_mdf`).

    Raises
    ------
    ImportFormatError
        Unreadable file, no ``channels`` table, or unknown keys.
    """
    p = Path(path)
    try:
        if p.suffix.lower() == ".toml":
            import tomllib

            doc = tomllib.loads(p.read_text())
        else:
            import json

            doc = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ImportFormatError(f"{p}: cannot read the mapping: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("channels"), dict):
        raise ImportFormatError(f"{p}: the mapping needs a 'channels' table (channel -> [column, unit])")
    unknown = set(doc) - _OPTION_KEYS - {"channels"}
    if unknown:
        raise ImportFormatError(f"{p}: unknown key(s) {sorted(unknown)}; known: channels, {sorted(_OPTION_KEYS)}")
    mapping = {ch: (v if isinstance(v, str) else tuple(v)) for ch, v in doc["channels"].items()}
    opts = {k: v for k, v in doc.items() if k != "channels"}
    if isinstance(opts.get("time"), list):
        opts["time"] = tuple(opts["time"])
    return mapping, opts


def convert_file(src, dst, mapping: Mapping[str, Any] | str | Path | None = None, **options):
    """Import ``src`` (logger CSV, MDF or own format) and save it in the project's format.

    Parameters
    ----------
    src : str or Path
        Input file.
    dst : str or Path
        Output ``NAME`` (``NAME.csv`` + ``NAME.json`` are written).
    mapping : dict or path, optional
        Channel mapping, or a mapping file for :func:`load_mapping` (its options are used,
        ``options`` override them).
    **options
        Keyword arguments of :func:`read_csv` / :func:`read_mdf`.

    Returns
    -------
    (Recording, (Path, Path))
        The recording and the files written.
    """
    from .recording import save_recording

    if isinstance(mapping, (str, Path)):
        mapping, file_opts = load_mapping(mapping)
        options = {**file_opts, **options}
    p = Path(src)
    if p.suffix.lower() in (".mf4", ".mdf", ".dat"):
        options = {k: v for k, v in options.items() if k not in ("time", "sep", "decimal", "skiprows", "encoding")}
    else:
        options = {k: v for k, v in options.items() if k not in ("raster", "master", "interpolation", "max_gap")}
    rec = read_any(p, mapping, **options)
    return rec, save_recording(rec, dst)
