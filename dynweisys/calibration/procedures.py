"""Calibration procedures of the empty loader, the calibration record, and the CLI entry point.

Procedures (each a scikit-learn-style estimator, see :mod:`dynweisys.calibration._base`):

=========================== ====================================== ===========================
key                         class                                  thesis
=========================== ====================================== ===========================
``imu_output``              :class:`ImuOutputCalibration`          3.6 (IMU units on a bench)
``imu``                     :class:`ImuCalibration`                3.5, 3.6
``reduced_model``           :class:`ReducedModelCalibration`       4.6.2–4.6.5, A.5
``friction``                :class:`FrictionCalibration`           4.1.2.2 (eqs. 4.4–4.10)
``line_drop``               :class:`LineDropCalibration`           A.8 (eq. A.26)
``common_system``           :class:`CommonSystemCalibration`       A.7 (eq. A.16)
``pressure_offsets``        :class:`PressureOffsetCalibration`     (sensor zero; not in thesis)
=========================== ====================================== ===========================

:func:`build_record` collects fitted procedures into a
:class:`~dynweisys.calibration.record.CalibrationRecord`; :func:`imu_corrections_from_record`,
:func:`friction_from_record`, :func:`line_drop_from_record` and
:func:`reduced_model_from_record` read the values back for the weighing pipeline;
:func:`calibrate_main` is what ``dynweisys calibrate`` runs.

The wall (DESIGN §6): nothing here imports :mod:`dynweisys.sim` or reads ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from dynweisys.hydraulics import FrictionCoefficients, LineDrop
from dynweisys.position import ImuCorrection

from ._base import CalibrationProcedure, NotFittedError
from .hydraulic import (
    CommonSystemCalibration,
    FrictionCalibration,
    LineDropCalibration,
    PressureOffsetCalibration,
)
from .imu import ImuCalibration, ImuOutputCalibration
from .record import CalibrationRecord, CalibrationRecordError
from .reduced_model import ReducedModelCalibration

__all__ = [
    "PROCEDURES",
    "CalibrationProcedure",
    "NotFittedError",
    "ImuCalibration",
    "ImuOutputCalibration",
    "imu_output_from_record",
    "ReducedModelCalibration",
    "FrictionCalibration",
    "LineDropCalibration",
    "CommonSystemCalibration",
    "PressureOffsetCalibration",
    "CavitationCalibration",
    "build_record",
    "pressure_offsets_from_record",
    "imu_corrections_from_record",
    "friction_from_record",
    "line_drop_from_record",
    "reduced_model_from_record",
    "calibrate_main",
]

#: Procedure key (CLI name, record entry) → class.
from .cavitation import CavitationCalibration  # noqa: E402  (after the other procedures it builds on)
from .time_lag import TimeLagCalibration  # noqa: E402

PROCEDURES: dict[str, type[CalibrationProcedure]] = {
    c.key: c for c in (PressureOffsetCalibration, ImuOutputCalibration, ImuCalibration, ReducedModelCalibration,
                       FrictionCalibration,
                       LineDropCalibration, CommonSystemCalibration, TimeLagCalibration, CavitationCalibration)
}


def build_record(machine: str, procedures: Iterable[CalibrationProcedure], notes: str = "",
                 record: CalibrationRecord | None = None) -> CalibrationRecord:
    """A calibration record from fitted procedures (one entry per procedure key).

    Parameters
    ----------
    machine : str
        Machine name (``MachineSpec.name``).
    procedures : iterable of fitted procedures
    notes : str
        Free text stored in the record.
    record : CalibrationRecord, optional
        Update this record instead of starting a new one (entries of the same key are replaced).

    Returns
    -------
    CalibrationRecord

    Raises
    ------
    NotFittedError
        If a procedure is not fitted.
    """
    rec = record if record is not None else CalibrationRecord(machine=machine)
    if notes:
        rec.notes = notes
    for p in procedures:
        rec.add(p.key, p.to_entry())
    return rec


def _imu_entry_corrections(e, key_suffix: str, mounted: bool) -> dict[str, ImuCorrection]:
    """ImuCorrection per IMU name from a record entry whose keys are ``<imu>_<field>``; one IMU per
    key ending in ``key_suffix``. ``mounted``: read ``<imu>_mount_angle`` (else 0)."""
    out = {}
    for key in e.values:
        if key.endswith(key_suffix) and not key.endswith("_gyro" + key_suffix):
            p = key[: -len(key_suffix)]
            out[p.upper()] = ImuCorrection.from_dict({
                "mount_angle": e.value(f"{p}_mount_angle") if mounted else 0.0,
                "offset": e.values.get(f"{p}_offset", ([0.0] * 3, ""))[0],
                "scale": e.values.get(f"{p}_scale", ([1.0] * 3, ""))[0],
                "gyro_offset": e.values.get(f"{p}_gyro_offset", ([0.0] * 3, ""))[0],
            })
    return out


def imu_corrections_from_record(record: CalibrationRecord) -> dict[str, ImuCorrection]:
    """ImuCorrection per IMU name from the record's ``imu`` entry ({} if absent)."""
    if "imu" not in record:
        return {}
    return _imu_entry_corrections(record.get("imu"), "_mount_angle", mounted=True)


def imu_output_from_record(record: CalibrationRecord) -> dict[str, ImuCorrection]:
    """Bench output corrections (offsets, scales, gyro offsets) per IMU name from the record's
    ``imu_output`` entry ({} if absent); ``ImuCalibration(output=...)`` holds them."""
    if "imu_output" not in record:
        return {}
    return _imu_entry_corrections(record.get("imu_output"), "_offset", mounted=False)


def pressure_offsets_from_record(record: CalibrationRecord) -> dict[str, float]:
    """Pressure-sensor corrections from the ``pressure_offsets`` entry ({} if absent): zero offsets
    {channel: Pa} and, where the span was calibrated, ``{channel}_gain`` [-]; from the
    ``cavitation`` entry ``range_floor`` and ``cavitation_pressure`` [Pa] (see
    :func:`dynweisys.hydraulics.correct_pressures`)."""
    out = {}
    if "pressure_offsets" in record:
        out = {k: float(v) for k, (v, _) in record.get("pressure_offsets").values.items()}
    if "cavitation" in record:
        e = record.get("cavitation")
        floor = float(e.value("pressure_floor"))
        if math.isfinite(floor):     # NaN: no sensor clipped
            out.update(range_floor=floor, cavitation_pressure=float(e.value("cavitation_pressure")))
    return out


def friction_from_record(record: CalibrationRecord) -> FrictionCoefficients | None:
    """FrictionCoefficients from the record's ``friction`` entry (None if absent)."""
    if "friction" not in record:
        return None
    e = record.get("friction")
    return FrictionCoefficients.from_dict({k: e.value(k) for k in ("k1", "k2", "k3", "k_tanh") if k in e.values})


def line_drop_from_record(record: CalibrationRecord) -> LineDrop | None:
    """LineDrop from the record's ``line_drop`` entry (None if absent)."""
    if "line_drop" not in record:
        return None
    e = record.get("line_drop")

    def per_function(suffix, keep_zero=True):
        return {k[: -len(suffix)]: float(v) for k, (v, _) in e.values.items()
                if k.endswith(suffix) and (keep_zero or float(v) > 0)}

    kw = {}
    if "oil_temperature" in e.values:
        kw = {"temperature": float(e.value("oil_temperature")),
              **{k: float(e.value(f"oil_{k}")) for k in ("nu_40", "nu_100") if f"oil_{k}" in e.values}}
    return LineDrop(laminar=per_function("_laminar"), quadratic=per_function("_quadratic", False),
                    seal_viscous=per_function("_seal_viscous", False), **kw)


def reduced_model_from_record(record: CalibrationRecord) -> dict[str, object]:
    """``m_sum`` [kg], ``r_cog_sum`` (3,) [m], ``theta_sum`` [kg m²] from the ``reduced_model`` entry."""
    e = record.get("reduced_model")
    return {"m_sum": float(e.value("m_sum")), "r_cog_sum": np.asarray(e.value("r_cog_sum"), dtype=float),
            "theta_sum": float(e.value("theta_sum"))}


def calibrate_main(procedure: str, recordings: Sequence[str | Path], machine: str | Path | None = None,
                   output: str | Path | None = None, plot: bool = False, **settings) -> CalibrationRecord:
    """Run one calibration procedure on recordings and write/update the calibration record.

    What ``dynweisys calibrate PROCEDURE RECORDING... --machine URDF -o calibration/NAME.toml
    --plot`` does. An existing record at ``output`` is updated (the procedure's entry replaced);
    the IMU corrections of an existing ``imu`` entry and the sensor offsets of a
    ``pressure_offsets`` entry are used by the other procedures, and the friction of a
    ``friction`` entry by the line-drop procedure.

    Parameters
    ----------
    procedure : str
        A key of :data:`PROCEDURES` (``pressure_offsets``, ``cavitation``, ``imu_output``,
        ``imu``, ``reduced_model``, ``friction``, ``line_drop``, ``common_system``, ``time_lag``).
    recordings : sequence of paths
        Recording files (``NAME`` or ``NAME.csv``; see :mod:`dynweisys.recording`).
    machine : path, optional
        Machine description (URDF); default the reference loader.
    output : path, optional
        Calibration record (TOML); default ``calibration/<machine name>.toml``.
    plot : bool
        Also write ``<output stem>.<procedure>.png`` next to the record.
    **settings
        Further constructor settings of the procedure (e.g. ``m_sum=541.5``); ``payloads=[...]``
        is passed to ``CommonSystemCalibration.fit``.

    Returns
    -------
    CalibrationRecord
        The record as written.

    Raises
    ------
    ValueError
        On an unknown procedure.
    """
    from dynweisys.model import LoaderModel

    if procedure not in PROCEDURES:
        raise ValueError(f"unknown calibration procedure {procedure!r}; known: {sorted(PROCEDURES)}")
    lm = LoaderModel(machine)
    out = Path(output) if output is not None else Path("calibration") / f"{lm.spec.name}.toml"
    record = None
    if out.is_file():
        try:
            record = CalibrationRecord.from_toml(out)
        except CalibrationRecordError:
            record = None
    cls = PROCEDURES[procedure]
    fit_kw = {}
    if "payloads" in settings:
        fit_kw["payloads"] = settings.pop("payloads")
    if record is not None:
        import inspect

        params = inspect.signature(cls.__init__).parameters
        if "output" in params and "output" not in settings:
            bench = imu_output_from_record(record)
            if bench:
                settings["output"] = bench
        if "imu_corrections" in params and "imu_corrections" not in settings:
            corr = imu_corrections_from_record(record)
            if corr:
                settings["imu_corrections"] = corr
        if "pressure_offsets" in params and "pressure_offsets" not in settings:
            off = pressure_offsets_from_record(record)
            if off:
                settings["pressure_offsets"] = off
        if "calibration" in params and "calibration" not in settings:
            settings["calibration"] = record  # the whole record (TimeLagCalibration weighs with it)
        if "friction" in params and "friction" not in settings:
            fr = friction_from_record(record)
            if fr is not None:
                settings["friction"] = fr
    est = cls(machine=lm, **settings).fit([Path(r) for r in recordings], **fit_kw)
    record = build_record(lm.spec.name, [est], record=record)
    record.to_toml(out)
    if plot:
        est.plot(out.with_name(f"{out.stem}.{procedure}.png"))
    return record
