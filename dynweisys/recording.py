"""Recordings: the sensor stream of a loader, and the simulator's separate ground truth.

A :class:`Recording` is what a real machine's data logger gives: a time vector and named channels
(four cylinder pressures, the IMU axes, optionally the oil temperature), all in SI units inside the
code. A :class:`GroundTruth` has the same shape but holds what only a simulator knows (true payload,
joint angles, cylinder forces, friction, chamber pressures, the effects switched on). They are kept in
*separate* files so that the estimator and calibration code (which read recordings only) can never
see the truth (the wall of DESIGN.md §6); only tests, benchmarks and the gap evaluation read truth.

Channel names (SI inside)
-------------------------
- ``p_{function}_{a|b}``: piston-side (a) / rod-side (b) pressure of a hydraulic function, e.g.
  ``p_boom_a`` [Pa].
- ``{imu}_{axis}`` with ``imu`` the lower-case IMU name (``s2``, ``s3``, ``s4``) and ``axis`` one of
  ``ax ay az`` (specific force a − g in sensor axes) [m/s²], ``gx gy gz`` (angular rate) [rad/s],
  ``dgx dgy dgz`` (angular acceleration) [rad/s²].
- ``oil_temp`` [K].
Missing values are NaN.

File format (version 1)
-----------------------
A recording ``NAME`` is a pair ``NAME.csv`` + ``NAME.json``; the ground truth of the same run is
``NAME.truth.csv`` + ``NAME.truth.json``. The CSV has one header row; each column name carries
its unit at the file edge (``time_s``, ``p_boom_a_bar``, ``s3_ax_mps2``, ``s3_gy_radps``,
``s3_dgy_radps2``, ``oil_temp_degc``); values are written with 17 significant digits, NaN as
``nan``. The JSON holds ``format``, ``version``, ``meta`` and ``columns`` (column name →
``{"channel", "unit"}``). A path given as a directory means ``DIR/recording.csv`` + ``.json``
(or the only recording in the directory when loading).

Examples
--------
>>> import numpy as np, tempfile, pathlib
>>> rec = Recording(np.arange(3) * 0.01, {"p_boom_a": np.array([1e5, 2e5, np.nan])},
...                 meta={"machine": "demo", "sample_rate": 100.0})
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = save_recording(rec, d / "run")
>>> (d / "run.csv").read_text().splitlines()[:2]
['time_s,p_boom_a_bar', '0,1']
>>> float(load_recording(d / "run").channels["p_boom_a"][1])
200000.0
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FORMAT_VERSION",
    "RecordingFormatError",
    "EDGE_UNITS",
    "channel_unit",
    "Recording",
    "GroundTruth",
    "save_recording",
    "load_recording",
    "save_ground_truth",
    "load_ground_truth",
    "recording_paths",
]

FORMAT_VERSION = 1
_FORMAT_REC = "dynweisys-recording"
_FORMAT_TRUTH = "dynweisys-ground-truth"

#: SI unit → (column suffix at the file edge, factor, offset): SI = edge * factor + offset.
EDGE_UNITS: dict[str, tuple[str, float, float]] = {
    "s": ("s", 1.0, 0.0),
    "Pa": ("bar", 1e5, 0.0),
    "m/s^2": ("mps2", 1.0, 0.0),
    "rad/s": ("radps", 1.0, 0.0),
    "rad/s^2": ("radps2", 1.0, 0.0),
    "K": ("degc", 1.0, 273.15),
    "kg": ("kg", 1.0, 0.0),
    "m": ("m", 1.0, 0.0),
    "m/s": ("mps", 1.0, 0.0),
    "rad": ("rad", 1.0, 0.0),
    "N": ("N", 1.0, 0.0),
    "Nm": ("Nm", 1.0, 0.0),
    "1": ("", 1.0, 0.0),
}
_SUFFIX_TO_SI = {v[0].lower(): k for k, v in EDGE_UNITS.items() if v[0]}
# further edge units accepted when reading (loggers): suffix → (SI unit, factor, offset)
_EXTRA_READ = {
    "pa": ("Pa", 1.0, 0.0),
    "deg": ("rad", math.pi / 180.0, 0.0),
    "degps": ("rad/s", math.pi / 180.0, 0.0),
    "k": ("K", 1.0, 0.0),
}

_IMU_RE = re.compile(r"^s\d+_(?P<q>ax|ay|az|gx|gy|gz|dgx|dgy|dgz)$")


class RecordingFormatError(ValueError):
    """A recording or ground-truth file is missing, malformed or inconsistent."""


def channel_unit(name: str) -> str:
    """SI unit of a recording channel, inferred from its name.

    Parameters
    ----------
    name : str
        Channel name (``p_boom_a``, ``s3_ax``, ``oil_temp``, …).

    Returns
    -------
    str
        A key of :data:`EDGE_UNITS`; ``"1"`` for names it does not know.

    Examples
    --------
    >>> channel_unit("p_bucket_b"), channel_unit("s4_gy"), channel_unit("s2_dgy")
    ('Pa', 'rad/s', 'rad/s^2')
    """
    if re.match(r"^p_\w+_[ab]$", name):
        return "Pa"
    m = _IMU_RE.match(name)
    if m:
        q = m.group("q")
        return "m/s^2" if q[0] == "a" else ("rad/s^2" if q.startswith("dg") else "rad/s")
    if name == "oil_temp":
        return "K"
    if name == "time":
        return "s"
    return "1"


def _edge(unit: str) -> tuple[str, float, float]:
    if unit not in EDGE_UNITS:
        raise RecordingFormatError(f"unit {unit!r} has no file-edge representation; known: {sorted(EDGE_UNITS)}")
    return EDGE_UNITS[unit]


def _column_name(channel: str, unit: str) -> str:
    suffix = _edge(unit)[0]
    return f"{channel}_{suffix}" if suffix else channel


def _parse_column_name(col: str) -> tuple[str, str, float, float]:
    """(channel, SI unit, scale, offset) of a column without a JSON map entry."""
    if "_" in col:
        stem, suffix = col.rsplit("_", 1)
        key = suffix.lower()
        if key in _SUFFIX_TO_SI:
            si = _SUFFIX_TO_SI[key]
            _, sc, off = EDGE_UNITS[si]
            return stem, si, sc, off
        if key in _EXTRA_READ:
            si, sc, off = _EXTRA_READ[key]
            return stem, si, sc, off
    return col, "1", 1.0, 0.0


@dataclass(eq=False)
class _Table:
    """Common container: a time vector and equally long named channels (SI units)."""

    time: np.ndarray
    channels: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=float).reshape(-1)
        n = self.time.size
        chans = {}
        for k, v in self.channels.items():
            a = np.asarray(v, dtype=float).reshape(-1)
            if a.size != n:
                raise ValueError(f"channel {k!r} has {a.size} samples, time has {n}")
            chans[str(k)] = a
        self.channels = chans
        if n > 1 and np.any(np.diff(self.time) < 0):
            raise ValueError("time must be non-decreasing")
        self.units = {k: self.units.get(k, self._default_unit(k)) for k in self.channels}
        for u in self.units.values():
            _edge(u)  # validates

    @staticmethod
    def _default_unit(name: str) -> str:
        return channel_unit(name)

    def __len__(self) -> int:
        return int(self.time.size)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.channels[name]
        except KeyError:
            raise KeyError(f"no channel {name!r}; have {sorted(self.channels)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.channels

    @property
    def sample_rate(self) -> float:
        """Sample rate [Hz]: ``meta['sample_rate']`` or from the median time step."""
        if "sample_rate" in self.meta:
            return float(self.meta["sample_rate"])
        if self.time.size < 2:
            return float("nan")
        return 1.0 / float(np.median(np.diff(self.time)))

    def slice(self, t0: float, t1: float):
        """The samples with ``t0 <= time <= t1`` [s] (a copy of the same type)."""
        sel = (self.time >= t0) & (self.time <= t1)
        return type(self)(
            self.time[sel].copy(),
            {k: v[sel].copy() for k, v in self.channels.items()},
            meta=dict(self.meta),
            units=dict(self.units),
        )

    def to_dataframe(self):
        """A ``pandas.DataFrame`` indexed by time [s] with one SI column per channel.

        Raises
        ------
        ImportError
            If pandas is not installed.
        """
        import pandas as pd

        df = pd.DataFrame(self.channels, index=pd.Index(self.time, name="time"))
        df.attrs.update(self.meta)
        return df

    def equals(self, other: _Table) -> bool:
        """Same time, channels (NaN-aware, bit for bit), units and meta."""
        if type(other) is not type(self) or self.channels.keys() != other.channels.keys():
            return False
        if not np.array_equal(self.time, other.time):
            return False
        return (
            all(np.array_equal(v, other.channels[k], equal_nan=True) for k, v in self.channels.items())
            and self.units == other.units
            and self.meta == other.meta
        )


@dataclass(eq=False)
class Recording(_Table):
    """A sensor recording (what the machine's data logger gives).

    Parameters
    ----------
    time : ndarray (n,)
        Sample times [s].
    channels : dict[str, ndarray (n,)]
        Channels in SI units (see the module docstring for names). NaN for missing values.
    meta : dict
        Free metadata, JSON-serialisable: ``machine`` (name), ``sample_rate`` [Hz], ``imu_axes``
        (IMU name → list of axes), ``source`` (``"sim"``, a logger name …), ``notes``.
    units : dict[str, str]
        SI unit per channel (keys of :data:`EDGE_UNITS`); inferred from the name when absent.
    """


@dataclass(eq=False)
class GroundTruth(_Table):
    """What the simulator knows and a real machine does not (never read by the estimator).

    Typical channels: ``payload_mass`` [kg], ``payload_cog_x|y|z`` in K4 [m], ``phi_bm``,
    ``phi_4`` [rad], ``stroke_<cylinder>`` [m], ``force_<cylinder>`` (hydraulic force on the
    rod) [N], ``friction_<cylinder>`` [N], ``p_<function>_<a|b>_chamber`` [Pa]. ``meta`` holds
    ``effects`` (name → magnitudes), the as-built perturbation, seed and scenario. Units must be
    given in ``units`` for channels whose names do not imply one (see :func:`channel_unit`).
    """

    @staticmethod
    def _default_unit(name: str) -> str:
        if name.endswith("_chamber") or name.startswith("p_"):
            return "Pa"
        for prefix, unit in (("payload_mass", "kg"), ("payload_cog", "m"), ("phi_", "rad"),
                             ("stroke_", "m"), ("force_", "N"), ("friction_", "N")):
            if name.startswith(prefix):
                return unit
        return channel_unit(name)


# ------------------------------------------------------------------------------------- paths
def recording_paths(path: str | Path, truth: bool = False, must_exist: bool = False) -> tuple[Path, Path]:
    """The (CSV, JSON) file pair of a recording (or its ground truth) at ``path``.

    ``path`` may be ``NAME``, ``NAME.csv``, ``NAME.json`` or a directory. A directory means
    ``DIR/recording.*`` when saving and, when loading, the only recording pair it holds.
    """
    p = Path(path)
    tag = ".truth" if truth else ""
    if p.is_dir():
        if must_exist:
            stems = sorted(
                f.name[: -len(".csv")] for f in p.glob("*.csv") if not f.name.endswith(".truth.csv")
            )
            if len(stems) == 1:
                stem = stems[0]
            elif "recording" in stems:
                stem = "recording"
            else:
                raise RecordingFormatError(
                    f"{p}: expected exactly one recording (NAME.csv + NAME.json), found {stems or 'none'}"
                )
        else:
            stem = "recording"
        base = p / stem
    else:
        name = p.name
        for ext in (".truth.csv", ".truth.json", ".csv", ".json"):
            if name.endswith(ext):
                name = name[: -len(ext)]
                break
        base = p.with_name(name)
    return base.with_name(base.name + tag + ".csv"), base.with_name(base.name + tag + ".json")


def _format_column(col: np.ndarray) -> list[str]:
    """Text of one column: Python's shortest round-trip repr, integers without ``.0``, NaN as
    ``nan``."""
    out = []
    for x in col.tolist():
        if x != x:
            out.append("nan")
        elif x.is_integer() and abs(x) < 1e15:
            out.append(str(int(x)))
        else:
            out.append(repr(x))
    return out


def _save(tab: _Table, path, truth: bool) -> tuple[Path, Path]:
    csv_path, json_path = recording_paths(path, truth=truth)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    cols = {"time_s": ("time", "s")}
    for ch, unit in tab.units.items():
        col = _column_name(ch, unit)
        if col in cols:
            raise RecordingFormatError(f"channels {cols[col][0]!r} and {ch!r} both map to column {col!r}")
        cols[col] = (ch, unit)
    data = [tab.time]
    for ch, unit in list(cols.values())[1:]:
        _, fac, off = _edge(unit)
        data.append((tab.channels[ch] - off) / fac)
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    # shortest round-trip repr per value; integral values without ".0" (readable time/zeros)
    str_cols = [_format_column(col) for col in data]
    for row in zip(*str_cols, strict=True):
        buf.write(",".join(row))
        buf.write("\n")
    csv_path.write_text(buf.getvalue())
    doc = {
        "format": _FORMAT_TRUTH if truth else _FORMAT_REC,
        "version": FORMAT_VERSION,
        "meta": tab.meta,
        "columns": {c: {"channel": ch, "unit": u} for c, (ch, u) in cols.items()},
    }
    try:
        json_path.write_text(json.dumps(doc, indent=2, default=_json_default))
    except TypeError as exc:
        raise RecordingFormatError(f"meta is not JSON-serialisable: {exc}") from exc
    return csv_path, json_path


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON-serialisable")


def _read_csv(csv_path: Path) -> tuple[list[str], np.ndarray]:
    text = csv_path.read_text()
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise RecordingFormatError(f"{csv_path.name}: empty file, no header row")
    header = [h.strip() for h in next(csv.reader([lines[0]]))]
    dup = {h for h in header if header.count(h) > 1}
    if dup:
        raise RecordingFormatError(f"{csv_path.name}: duplicate column(s) {sorted(dup)}")
    body = [ln for ln in lines[1:] if ln.strip()]
    if not body:
        return header, np.zeros((0, len(header)))
    try:
        arr = np.loadtxt(io.StringIO("\n".join(body)), delimiter=",", ndmin=2)
        if arr.shape[1] == len(header):
            return header, arr
    except ValueError:
        pass
    # slow path: find the offending cell and name its column
    out = np.full((len(body), len(header)), np.nan)
    for i, row in enumerate(csv.reader(body)):
        if len(row) != len(header):
            raise RecordingFormatError(
                f"{csv_path.name}: row {i + 2} has {len(row)} values, the header has {len(header)} columns"
            )
        for j, cell in enumerate(row):
            s = cell.strip()
            if s == "":
                continue
            try:
                out[i, j] = float(s)
            except ValueError:
                raise RecordingFormatError(
                    f"{csv_path.name}: column {header[j]!r}, row {i + 2}: {s!r} is not a number"
                ) from None
    return header, out


def _load(path, truth: bool, cls):
    csv_path, json_path = recording_paths(path, truth=truth, must_exist=True)
    if not csv_path.is_file():
        raise RecordingFormatError(f"no {'ground-truth' if truth else 'recording'} CSV at {csv_path}")
    doc: dict[str, Any] = {}
    if json_path.is_file():
        try:
            doc = json.loads(json_path.read_text())
        except json.JSONDecodeError as exc:
            raise RecordingFormatError(f"{json_path.name}: not valid JSON: {exc}") from exc
        if not isinstance(doc, dict):
            raise RecordingFormatError(f"{json_path.name}: top level is not an object")
        fmt = doc.get("format")
        want = _FORMAT_TRUTH if truth else _FORMAT_REC
        if fmt is not None and fmt != want:
            raise RecordingFormatError(f"{json_path.name}: format is {fmt!r}, expected {want!r}")
        ver = doc.get("version", FORMAT_VERSION)
        if not isinstance(ver, int) or ver > FORMAT_VERSION:
            raise RecordingFormatError(
                f"{json_path.name}: format version {ver!r} is newer than this reader ({FORMAT_VERSION})"
            )
    elif truth:
        raise RecordingFormatError(f"no ground-truth JSON at {json_path}")
    colmap = doc.get("columns", {}) or {}
    if not isinstance(colmap, dict):
        raise RecordingFormatError(f"{json_path.name}: 'columns' is not an object")
    header, arr = _read_csv(csv_path)
    missing = [c for c in colmap if c not in header]
    if missing:
        raise RecordingFormatError(
            f"{csv_path.name}: column(s) {missing} listed in {json_path.name} are missing from the CSV"
        )
    if "time_s" not in header:
        raise RecordingFormatError(f"{csv_path.name}: no 'time_s' column (have {header})")
    time = arr[:, header.index("time_s")]
    channels, units = {}, {}
    for j, col in enumerate(header):
        if col == "time_s":
            continue
        if col in colmap:
            entry = colmap[col]
            try:
                ch, si = entry["channel"], entry["unit"]
            except (TypeError, KeyError):
                raise RecordingFormatError(
                    f"{json_path.name}: column {col!r} entry must have 'channel' and 'unit'"
                ) from None
            if si not in EDGE_UNITS:
                raise RecordingFormatError(f"{json_path.name}: column {col!r} has unknown unit {si!r}")
            _, sc, off = EDGE_UNITS[si]
        else:  # unknown column: kept, unit from its suffix if it has a known one
            ch, si, sc, off = _parse_column_name(col)
            if ch in channels:
                ch = col
        if ch in channels:
            raise RecordingFormatError(f"{csv_path.name}: column {col!r} duplicates channel {ch!r}")
        channels[ch] = arr[:, j] * sc + off
        units[ch] = si
    if time.size and not np.all(np.isfinite(time)):
        raise RecordingFormatError(f"{csv_path.name}: column 'time_s' has missing or non-finite values")
    try:
        return cls(time, channels, meta=doc.get("meta", {}) or {}, units=units)
    except ValueError as exc:
        raise RecordingFormatError(f"{csv_path.name}: {exc}") from exc


def save_recording(rec: Recording, path: str | Path) -> tuple[Path, Path]:
    """Write a recording as ``NAME.csv`` + ``NAME.json`` (see the module docstring).

    Parameters
    ----------
    rec : Recording
        The recording (SI units).
    path : str or Path
        ``NAME`` (with or without ``.csv``/``.json``) or a directory.

    Returns
    -------
    (Path, Path)
        The CSV and JSON files written.
    """
    if isinstance(rec, GroundTruth):
        raise TypeError("save ground truth with save_ground_truth (kept in separate files)")
    return _save(rec, path, truth=False)


def load_recording(path: str | Path) -> Recording:
    """Read a recording written by :func:`save_recording` (or a logger CSV with unit suffixes).

    Columns not listed in the JSON are kept; their unit is read from a known suffix
    (``_bar``, ``_mps2``, ``_radps``, ``_radps2``, ``_degc``, ``_deg``, ``_degps`` …), else they
    are taken as dimensionless. Without a JSON file, every column is interpreted that way.

    Raises
    ------
    RecordingFormatError
        When the files are missing, a column named in the JSON is absent, a cell is not a number
        (the message names the column and row), ``time_s`` is missing, or the JSON is malformed.
    """
    return _load(path, truth=False, cls=Recording)


def save_ground_truth(truth: GroundTruth, path: str | Path) -> tuple[Path, Path]:
    """Write ground truth as ``NAME.truth.csv`` + ``NAME.truth.json`` next to recording ``NAME``."""
    return _save(truth, path, truth=True)


def load_ground_truth(path: str | Path) -> GroundTruth:
    """Read ground truth written by :func:`save_ground_truth` (``path`` as for the recording)."""
    return _load(path, truth=True, cls=GroundTruth)
