"""Calibration records: one TOML file per machine under ``calibration/``.

A record holds, per calibration procedure, every fitted value with its unit, the procedure and the
recordings it came from, the date, and the procedure's quality report. The weighing pipeline reads
it back; nothing in it comes from a simulator's ground truth.

Layout::

    format_version = 1
    machine = "jd683_nsl"
    created = "2026-12-13T13:20:00+00:00"

    [procedures.reduced_model]
    procedure = "ReducedModelCalibration (thesis 4.6.2-4.6.4)"
    recordings = ["boom_slow.csv"]
    date = "2026-12-13T13:20:00+00:00"
    warnings = []
    [procedures.reduced_model.values]
    l_cog_sum = { value = 1.75, unit = "m" }
    [procedures.reduced_model.quality]
    n_samples = 4000
"""

from __future__ import annotations

import datetime as _dt
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

__all__ = ["CalibrationEntry", "CalibrationRecord", "CalibrationRecordError", "FORMAT_VERSION"]

FORMAT_VERSION = 1


class CalibrationRecordError(ValueError):
    """A calibration record is malformed or lacks a value the caller needs."""


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


def _plain(v: Any) -> Any:
    """NumPy → TOML-serialisable Python values."""
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)  # TOML has nan/inf but keep records readable by strict readers
    return v


@dataclass
class CalibrationEntry:
    """Result of one calibration procedure.

    Attributes
    ----------
    procedure : str
        Name of the procedure and the thesis section it implements.
    values : dict[str, tuple[value, unit]]
        Fitted values in SI with their unit string (``"m"``, ``"kg"``, ``"rad"``, ``"N"``, ...);
        a value may be a number or a list of numbers.
    recordings : list[str]
        The recordings the values were fitted from.
    date : str
        ISO 8601 time of the fit.
    quality : dict
        The procedure's quality report (residuals, sample counts, ...).
    warnings : list[str]
        Warnings of the procedure (too fast, too short, end stroke ...).
    """

    procedure: str
    values: dict[str, tuple[Any, str]]
    recordings: list[str] = field(default_factory=list)
    date: str = field(default_factory=_now)
    quality: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def value(self, name: str) -> Any:
        if name not in self.values:
            raise CalibrationRecordError(f"calibration entry {self.procedure!r} has no value {name!r}")
        return self.values[name][0]

    def to_dict(self) -> dict:
        return {
            "procedure": self.procedure,
            "recordings": list(self.recordings),
            "date": self.date,
            "warnings": list(self.warnings),
            "values": {k: {"value": _plain(v), "unit": u} for k, (v, u) in self.values.items()},
            "quality": _plain(self.quality),
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "") -> CalibrationEntry:
        try:
            values = {k: (v["value"], v["unit"]) for k, v in d.get("values", {}).items()}
            return cls(procedure=d["procedure"], values=values, recordings=list(d.get("recordings", [])),
                       date=str(d.get("date", "")), quality=dict(d.get("quality", {})),
                       warnings=list(d.get("warnings", [])))
        except (KeyError, TypeError) as exc:
            raise CalibrationRecordError(f"malformed calibration entry {where}: {exc}") from exc


@dataclass
class CalibrationRecord:
    """All calibration results of one machine (see module docstring for the file layout)."""

    machine: str
    entries: dict[str, CalibrationEntry] = field(default_factory=dict)
    created: str = field(default_factory=_now)
    notes: str = ""

    def add(self, key: str, entry: CalibrationEntry) -> CalibrationRecord:
        self.entries[key] = entry
        return self

    def __contains__(self, key: str) -> bool:
        return key in self.entries

    def get(self, key: str, name: str | None = None, default: Any = ...) -> Any:
        """An entry, or one value of it; ``default`` instead of an error when absent."""
        if key not in self.entries:
            if default is not ...:
                return default
            raise CalibrationRecordError(f"calibration record of {self.machine!r} has no {key!r} entry")
        if name is None:
            return self.entries[key]
        if name not in self.entries[key].values and default is not ...:
            return default
        return self.entries[key].value(name)

    def to_dict(self) -> dict:
        d = {"format_version": FORMAT_VERSION, "machine": self.machine, "created": self.created,
             "procedures": {k: e.to_dict() for k, e in self.entries.items()}}
        if self.notes:
            d["notes"] = self.notes
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CalibrationRecord:
        if d.get("format_version") != FORMAT_VERSION:
            raise CalibrationRecordError(f"unsupported calibration format_version {d.get('format_version')!r}")
        if "machine" not in d:
            raise CalibrationRecordError("calibration record names no machine")
        entries = {k: CalibrationEntry.from_dict(v, k) for k, v in d.get("procedures", {}).items()}
        return cls(machine=d["machine"], entries=entries, created=str(d.get("created", "")), notes=d.get("notes", ""))

    def to_toml(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(tomli_w.dumps(self.to_dict()).encode())
        return path

    @classmethod
    def from_toml(cls, path: str | Path) -> CalibrationRecord:
        path = Path(path)
        if not path.is_file():
            raise CalibrationRecordError(f"no calibration record at {path}")
        try:
            return cls.from_dict(tomllib.loads(path.read_text()))
        except tomllib.TOMLDecodeError as exc:
            raise CalibrationRecordError(f"{path.name}: not valid TOML: {exc}") from exc
