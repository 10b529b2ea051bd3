"""The weighing pipeline: a recording (or a live stream) in, a payload signal with a status out.

Per sample (thesis fig. 4.1, DESIGN §2)::

    IMUs ──► PositionDetector (ch. 3) ──► φ_BM, φ_4, rates, strokes, stroke velocities
    pressures ─► StaticModel (4.1) ──► TQ1_meas, TQ2_meas (friction, line drop, end strokes)
    IMU S3 (or S2) ─► base motion (2.6) ─► PayloadSolver (4.42 full / 4.48 reduced) ─► m_L

Every block takes its parameters from the machine description and a calibration record
(:class:`~dynweisys.calibration.CalibrationRecord`); nothing here knows the reference loader or
the simulator. One output row per input row: a sample that cannot be weighed carries NaN and a
:class:`~dynweisys.flags.SampleFlag` saying why. The status of a sample is one of

``valid``, ``standstill`` (valid number, but the seal friction is unknown at standstill, A.6),
``end_stroke``, ``sensor_fault`` (pressure, IMU or position), ``not_determinable``.

:class:`Weigher` is configured once (the machine and its calibration are immutable while
weighing); :meth:`Weigher.run` weighs a whole recording, :meth:`Weigher.stream` returns a
stateful :class:`WeighStream` whose ``update`` takes one sample at a time and gives the same
numbers.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .calibration import CalibrationRecord
from .calibration.procedures import (
    friction_from_record,
    imu_corrections_from_record,
    line_drop_from_record,
    pressure_offsets_from_record,
    reduced_model_from_record,
)
from .dynamics import BaseMotion, ImuReading, ReducedDynamics, rest_base_motion, select_base_motion
from .flags import SampleFlag
from .hydraulics import (
    DEFAULT_END_STROKE_MARGIN,
    FLOOR_KEYS,
    THESIS_FRICTION,
    FrictionCoefficients,
    correct_pressures,
)
from .model import GRAVITY, LoaderModel
from .payload import CommonSystem, PayloadSolver
from .position import PositionDetector
from .static import StaticModel

__all__ = ["STATUS_NAMES", "WeighResult", "WeighSample", "WeighStream", "Weigher", "status_of"]

STATUS_NAMES = ("valid", "standstill", "end_stroke", "sensor_fault", "not_determinable")

_FAULT = (SampleFlag.PRESSURE_MISSING | SampleFlag.PRESSURE_RANGE | SampleFlag.VELOCITY_INVALID
          | SampleFlag.POSITION_UNKNOWN | SampleFlag.IMU_FAULT)

RATE_SENSITIVITY_STEP = 1e-4
"""Step of the joint rates in :meth:`Weigher.angle_sensitivities` [rad/s] (project choice: a
stroke velocity step of ~0.05 mm/s, well inside the tanh transition of eq. 4.11, 1/k_tanh = 2.5 mm/s)."""

DEFAULT_STANDSTILL_SPEED = 2e-3
"""Stroke speed [m/s] below which a function counts as standing still (project choice: 2 mm/s is
well inside the tanh transition of the friction model, eq. 4.11)."""


def status_of(flags) -> np.ndarray:
    """Status index per sample (into :data:`STATUS_NAMES`) from :class:`SampleFlag` bits.

    Priority: sensor fault > end stroke > not determinable > standstill > valid.
    """
    f = np.atleast_1d(np.asarray(flags, dtype=np.int64))
    out = np.zeros(f.shape, dtype=np.int64)
    out[(f & int(SampleFlag.STANDSTILL)) != 0] = 1
    out[(f & int(SampleFlag.NOT_DETERMINABLE)) != 0] = 4
    out[(f & int(SampleFlag.END_STROKE)) != 0] = 2
    out[(f & int(_FAULT)) != 0] = 3
    return out


# ------------------------------------------------------------------------------------- parameters
def _friction(record: CalibrationRecord | None) -> FrictionCoefficients:
    fr = friction_from_record(record) if record is not None else None
    return fr if fr is not None else THESIS_FRICTION


def _reduced(record: CalibrationRecord | None, lm: LoaderModel) -> ReducedDynamics:
    default = ReducedDynamics.from_loader(lm)
    if record is None or "reduced_model" not in record:
        return default
    r = reduced_model_from_record(record)
    return ReducedDynamics(m_sum=r["m_sum"], r_cog_sum_k3=r["r_cog_sum"], theta_sum=r["theta_sum"], r_n_k3=default.r_n_k3)


def _common(record: CalibrationRecord | None) -> CommonSystem | None:
    if record is None or "common_system" not in record:
        return None
    e = record.get("common_system")
    half = 0.5 * float(e.value("window"))  # full width of the boom-stroke window
    tol = float(e.values.get("bucket_tolerance", (0.02, ""))[0])
    sb, su = float(e.value("stroke_boom")), float(e.value("stroke_bucket"))
    return CommonSystem(a=float(e.value("a")), b=float(e.value("b")), stroke_window=(sb - half, sb + half),
                        bucket_stroke_window=(su - tol, su + tol))


# ------------------------------------------------------------------------------------- results
@dataclass
class WeighResult:
    """Output of :meth:`Weigher.run`: one row per input sample (SI units).

    Attributes
    ----------
    time : ndarray (n,) [s]
    mass : ndarray (n,)
        Payload m_L per sample [kg]; NaN where not weighable.
    flags : ndarray (n,) int64
        :class:`SampleFlag` bits (0 = valid).
    status : ndarray (n,) int64
        Index into :data:`STATUS_NAMES`.
    signals : dict of str -> ndarray (n,)
        Intermediate signals: ``phi_bm``, ``phi_4`` [rad], ``stroke_<fn>`` [m],
        ``stroke_velocity_<fn>`` [m/s], ``tq1_meas``, ``tq2_meas`` [N m], ``model_difference``
        [N m] (the empty loader's TQ1 − TQ2), ``denominator`` [r_N × f_L]_y,
        ``specific_force_x``, ``specific_force_z`` (f_L at the assumed payload point in boom axes
        K3, eq. 4.25) [m/s²], ``f_raw_<fn>`` [N],
        ``common`` (the common system of A.7, NaN outside its window) [kg].
    """

    time: np.ndarray
    mass: np.ndarray
    flags: np.ndarray
    status: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time)

    @property
    def valid(self) -> np.ndarray:
        """Samples with a payload number (status valid or standstill)."""
        return np.isfinite(self.mass) & (self.status <= 1)

    def status_names(self) -> list[str]:
        return [STATUS_NAMES[i] for i in self.status]

    def to_dict(self) -> dict[str, np.ndarray]:
        d = {"time_s": self.time, "mass_kg": self.mass, "flags": self.flags, "status": self.status}
        d.update(self.signals)
        return d

    def to_csv(self, path: str | Path) -> Path:
        """Write all signals as CSV (units in the column names at the edge)."""
        import csv

        path = Path(path)
        cols = self.to_dict()
        names = list(cols)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names + ["status_name"])
            sn = self.status_names()
            for i in range(len(self)):
                w.writerow([f"{cols[k][i]:.9g}" if np.issubdtype(np.asarray(cols[k]).dtype, np.floating) else int(cols[k][i])
                            for k in names] + [sn[i]])
        return path


@dataclass
class WeighSample:
    """Output of :meth:`WeighStream.update` for one sample."""

    time: float
    mass: float
    flags: int
    status: str
    signals: dict[str, float] = field(default_factory=dict)


# ------------------------------------------------------------------------------------- the weigher
class Weigher:
    """Weighs recordings of one machine with its calibration record.

    Parameters
    ----------
    machine : str, Path or LoaderModel, optional
        The machine description (default: the bundled reference loader).
    calibration : CalibrationRecord, str or Path, optional
        Calibration record; without one the nominal values are used (mounting angles of the URDF,
        the thesis' friction fit eq. 4.10, the reduced model from the part masses, no line drop).
    model : {"reduced", "full"}
        Multi-body model of the empty loader: reduced (eq. 4.48, thesis default, 4.6) or full
        (eq. 4.42).
    source : {"S3", "S2"}
        IMU that gives the base motion (4.5.2.4: S3).
    use_imu : bool
        False: the multi-body model sees constant gravity along −z of the chassis (the thesis'
        "w/o IMU", 5.5) instead of the measured base motion.
    friction : bool
        Friction compensation (4.1.2) on/off.
    pressure_delay : float, optional
        Delay applied to the pressure channels to align them with the CAN IMUs [s] (2.5); default
        from the calibration record's ``time_lag`` entry, else 0.
    derivative_delay : float, optional
        Group delay of the IMUs' derived angular accelerations (``*_dgy``) behind their rates
        [s]: the IMU controller differentiates the rate causally (thesis 2.5), an n-point slope
        lags by (n − 1)/2 samples. Every other channel is delayed by it (the pressures by it
        plus ``pressure_delay``), so that accelerations, rates and angular accelerations line
        up; the weight comes that much later. On the plant's diagnosis protocol with 1024 kg
        (ideal sensors, the 3-point slope's 10 ms) the payload error below 2 Hz fell from 21.7
        to 9.0 kg RMS. Default from the calibration record's ``time_lag`` entry (estimated by
        :class:`~dynweisys.calibration.time_lag.TimeLagCalibration` from the IMU channels),
        else 0.
    cavitation_pressure : float, optional
        Pressure [Pa, gauge] that a reading at the sensors' lower range end stands for: a rod
        chamber that cavitates under a pulling load sits near vacuum and its 0–250 bar sensor
        reads 0 bar (:func:`~dynweisys.hydraulics.substitute_clipped`). On the plant's diagnosis
        protocol with 1024 kg (no friction; ideal sensors but for the floor) the payload error
        below 2 Hz fell from 9.0 to 6.6 kg RMS. Default from the calibration record's
        ``cavitation`` entry (:class:`~dynweisys.calibration.cavitation.CavitationCalibration`
        finds the floor), else None: readings are taken as they are.
    pressure_floor : float, optional
        The sensors' lower range end as read [Pa] (default from the ``cavitation`` entry, else 0).
        Both go into :attr:`pressure_offsets` (``range_floor``, ``cavitation_pressure``), so
        that :func:`~dynweisys.hydraulics.correct_pressures` applies them with the zero
        correction.
    standstill_speed : float
        Stroke speed below which a function stands still [m/s].
    tare : float
        Subtracted from the payload [kg] (4.3.3: a tool the model does not contain).
    end_stroke_margin : float
        Distance from a cylinder's end stop within which the pressure does not measure the force
        (4.1.1) [m].
    **position_kw
        Passed to :class:`~dynweisys.position.PositionDetector` (e.g. ``observer_gain``).
    """

    def __init__(self, machine=None, calibration=None, *, model: str = "reduced", source: str = "S3",
                 use_imu: bool = True, friction: bool = True, pressure_delay: float | None = None,
                 derivative_delay: float | None = None, cavitation_pressure: float | None = None,
                 pressure_floor: float | None = None, standstill_speed: float = DEFAULT_STANDSTILL_SPEED, tare: float = 0.0,
                 end_stroke_margin: float = DEFAULT_END_STROKE_MARGIN, **position_kw):
        self.lm = machine if isinstance(machine, LoaderModel) else LoaderModel(machine)
        if calibration is not None and not isinstance(calibration, CalibrationRecord):
            calibration = CalibrationRecord.from_toml(calibration)
        if calibration is not None and calibration.machine != self.lm.spec.name:
            raise ValueError(f"calibration record is for {calibration.machine!r}, the machine is {self.lm.spec.name!r}")
        if model not in ("reduced", "full"):
            raise ValueError(f"model must be 'reduced' or 'full', got {model!r}")
        if source not in ("S2", "S3"):
            raise ValueError(f"source must be 'S2' or 'S3', got {source!r}")
        self.calibration = calibration
        self.functions = tuple(self.lm.functions)
        self.model_kind, self.source, self.use_imu = model, source, use_imu
        self.corrections = imu_corrections_from_record(calibration) if calibration is not None else {}
        self.friction = _friction(calibration) if friction else None
        self.line_drop = line_drop_from_record(calibration) if calibration is not None else None
        self.pressure_offsets = pressure_offsets_from_record(calibration) if calibration is not None else {}
        self.reduced = _reduced(calibration, self.lm)
        self.common = _common(calibration)
        if pressure_delay is None:
            pressure_delay = float(calibration.get("time_lag", "pressure_delay", default=0.0)) if calibration else 0.0
        self.pressure_delay = float(pressure_delay)
        if derivative_delay is None:
            derivative_delay = (float(calibration.get("time_lag", "derivative_delay", default=0.0))
                                if calibration else 0.0)
        if not (math.isfinite(derivative_delay) and derivative_delay >= 0.0) or not (
                math.isfinite(self.pressure_delay) and self.pressure_delay >= 0.0):
            raise ValueError(f"delays must be finite and >= 0, got pressure_delay={self.pressure_delay}, "
                             f"derivative_delay={derivative_delay}")
        self.derivative_delay = float(derivative_delay)
        po = self.pressure_offsets      # with the record's cavitation entry, if any
        if cavitation_pressure is None:
            cavitation_pressure = po.get("cavitation_pressure")
        if pressure_floor is None:
            pressure_floor = po.get("range_floor", 0.0)
        if cavitation_pressure is not None and not (math.isfinite(cavitation_pressure) and math.isfinite(pressure_floor)):
            raise ValueError(f"cavitation_pressure and pressure_floor must be finite, got {cavitation_pressure}, "
                             f"{pressure_floor}")
        self.cavitation_pressure = None if cavitation_pressure is None else float(cavitation_pressure)
        self.pressure_floor = float(pressure_floor)
        self.pressure_offsets = {k: v for k, v in po.items() if k not in FLOOR_KEYS}
        if self.cavitation_pressure is not None:
            self.pressure_offsets.update(range_floor=self.pressure_floor, cavitation_pressure=self.cavitation_pressure)
        self.standstill_speed = float(standstill_speed)
        self.static = StaticModel(self.lm, friction=self.friction, line_drop=self.line_drop,
                                  end_stroke_margin=end_stroke_margin, min_pressure=self.cavitation_pressure)
        self.solver = PayloadSolver(self.lm, model=self.reduced if model == "reduced" else "full", tare=tare)
        self._position_kw = dict(position_kw)
        self.imu_names = [s.name for s in self.lm.spec.imus]
        self._pressure_keys = [f"p_{k}" for k in self.static.pressure_keys()]

    def _detector(self) -> PositionDetector:
        return PositionDetector(self.lm, corrections=self.corrections or None, **self._position_kw)

    # -------------------------------------------------------------------------------- batch
    def run(self, recording, *, angle_sensitivities: bool = False, sensitivity_step: float = 1.0e-3,
            oil_torques: bool = False) -> WeighResult:
        """Weigh a whole recording (:class:`~dynweisys.recording.Recording` or mapping with ``t``).

        With ``angle_sensitivities`` the signals also hold :meth:`angle_sensitivities`
        (``sens_num_<angle>``, ``sens_den_<angle>``; five more solver passes), for the gap
        diagnosis. With ``oil_torques`` they hold ``oil_torque_j1``, ``oil_torque_j2``: the
        torques the cylinders' oil needs per unit of its density under the chassis' specific
        force (:meth:`~dynweisys.model.LoaderModel.oil_torques`, thesis 4.5.2.2; one more chain
        solve per sample), the diagnosis' oil-mass signature.

        Returns a :class:`WeighResult` with one row per input row.
        """
        return self._weigh(*self._prepare(recording), angle_sensitivities=angle_sensitivities,
                           sensitivity_step=sensitivity_step, oil_torques=oil_torques)

    def run_delays(self, recording, pressure_delays) -> list[WeighResult]:
        """Weigh one recording once per pressure delay (the time-lag calibration's grid, thesis 2.5).

        Each result equals ``Weigher(…, pressure_delay=d).run(recording)`` with this weigher's
        other settings; the pose, which no pressure enters, is detected once for all of them.

        Parameters
        ----------
        recording : Recording or mapping with ``t``
        pressure_delays : sequence of float
            Delays of the pressures behind the IMUs [s], each finite and >= 0.

        Returns
        -------
        list of WeighResult
            One per delay, in their order.
        """
        return list(self.iter_delays(recording, pressure_delays))

    def iter_delays(self, recording, pressure_delays):
        """:meth:`run_delays` one result at a time (a long recording's results need not all be
        held at once)."""
        delays = [float(d) for d in np.atleast_1d(np.asarray(pressure_delays, dtype=float))]
        bad = [d for d in delays if not (math.isfinite(d) and d >= 0.0)]
        if bad:
            raise ValueError(f"pressure delays must be finite and >= 0, got {bad}")
        time, raw = self._channels(recording)
        zeroed = self._zero_pressures(raw)
        _, ch, pos, _, sv, temp = self._prepare_zeroed(time, zeroed)
        pressures = {k: v for k, v in zeroed.items() if k.startswith("p_")}   # only these differ per delay
        for d in delays:
            w = copy.copy(self)
            w.pressure_delay = d
            ch_d = {**ch, **w._delay_channels(time, pressures)}
            yield w._weigh(time, ch_d, pos, w._pressures(ch_d, len(time)), sv, temp)

    def _weigh(self, time, ch, pos, pressures, sv, temp, *, angle_sensitivities: bool = False,
               sensitivity_step: float = 1.0e-3, oil_torques: bool = False) -> WeighResult:
        """Static model, payload solver, flags and signals of a prepared recording (:meth:`_prepare`)."""
        n = len(time)
        # the detector solved the chain at these poses already: its strokes and levers
        st = self.static.torques_batch(pos["phi_bm"], pos["phi_4"], pressures, sv, temp, kinematics=pos)
        base = self._base_motion_batch(ch, pos, n)
        est = self.solver.solve_batch(st.tq1_meas, st.tq2_meas, pos["phi_bm"], pos["phi_4"], pos["dphi_bm"],
                                      pos["dphi_4"], pos["ddphi_bm"], pos["ddphi_4"], base)
        flags = np.asarray(pos["flags"], dtype=np.int64) | np.asarray(st.flags, dtype=np.int64) | np.asarray(est.flags, dtype=np.int64)
        flags = flags | np.where(self._standstill(sv), int(SampleFlag.STANDSTILL), 0)
        status = status_of(flags)
        mass = np.where(status <= 1, est.mass, np.nan)
        signals = {"phi_bm": pos["phi_bm"], "phi_4": pos["phi_4"], "tilt": pos["tilt"],
                   # the rates and accelerations the solver used: gyro differences (2.6.5), not
                   # differences of the observer's angles, whose accelerometer corrections jump
                   # in dynamic motion
                   "dphi_bm": pos["dphi_bm"], "dphi_4": pos["dphi_4"],
                   "ddphi_bm": pos["ddphi_bm"], "ddphi_4": pos["ddphi_4"],
                   "tq1_meas": np.asarray(st.tq1_meas), "tq2_meas": np.asarray(st.tq2_meas),
                   "denominator": np.asarray(est.denominator),
                   # f_L at the assumed payload point in boom axes K3 (eq. 4.25) [m/s²]
                   "specific_force_x": np.asarray(est.f_l, float)[:, 0],
                   "specific_force_z": np.asarray(est.f_l, float)[:, 2],
                   "model_difference": np.asarray(st.tq1_meas) - np.asarray(st.tq2_meas) - np.asarray(est.numerator),
                   # the boom's motion the model torques came from, K3 axes (eq. 2.16, 4.23):
                   # specific force at J1, absolute pitch rate and acceleration
                   "boom_specific_force_x": np.asarray(est.boom.specific_force, float)[:, 0],
                   "boom_specific_force_z": np.asarray(est.boom.specific_force, float)[:, 2],
                   "boom_omega": np.asarray(est.boom.omega, float)[:, 1],
                   "boom_domega": np.asarray(est.boom.domega, float)[:, 1]}
        for fn in self.functions:
            signals[f"stroke_{fn}"] = pos[f"stroke_{fn}"]
            signals[f"stroke_velocity_{fn}"] = pos[f"stroke_velocity_{fn}"]
            signals[f"f_raw_{fn}"] = np.asarray(st.f_raw[fn])
            signals[f"f_friction_{fn}"] = np.asarray(st.f_friction[fn])
            signals[f"seal_piston_{fn}"] = np.asarray(st.seal_piston[fn])
            signals[f"seal_rod_{fn}"] = np.asarray(st.seal_rod[fn])
            signals[f"lever_j1_{fn}"] = np.asarray(st.lever_j1[fn])
            signals[f"lever_j2_{fn}"] = np.asarray(st.lever_j2[fn])
        if est.tq_model is not None:  # the full model gives the joints' torques one by one (eq. 4.42)
            signals["tq1_model"], signals["tq2_model"] = est.tq_model
        signals["common"] = self._common_batch(signals)
        if angle_sensitivities:
            signals.update(self._sensitivities(ch, pos, pressures, sv, temp, st, base, est, sensitivity_step))
        if oil_torques:
            oil = self.lm.oil_torques_batch(pos["phi_bm"], pos["phi_4"], np.atleast_2d(base.specific_force))
            signals["oil_torque_j1"], signals["oil_torque_j2"] = oil[:, 0], oil[:, 1]
        meta = {"machine": self.lm.spec.name, "model": self.model_kind, "source": self.source,
                "use_imu": self.use_imu, "friction": self.friction is not None,
                "capacity": self.lm.spec.capacity, "pressure_delay": self.pressure_delay,
                "derivative_delay": self.derivative_delay, "cavitation_pressure": self.cavitation_pressure}
        return WeighResult(time, mass, flags, status, signals, meta)

    def _prepare(self, recording):
        """Channels after zero/span and delay correction, the detected pose, pressures, stroke
        velocities and oil temperature of a recording (or mapping with ``t``)."""
        time, ch = self._channels(recording)
        return self._prepare_zeroed(time, self._zero_pressures(ch))

    def _prepare_zeroed(self, time: np.ndarray, zeroed: dict):
        """:meth:`_prepare` from the time and the zero-corrected channels."""
        ch = self._delay_channels(time, zeroed)
        return self._prepared(time, ch, self._detector().run({**ch, "t": time}))

    def _prepared(self, time: np.ndarray, ch: dict, pos: dict):
        """:meth:`_prepare`'s tuple from the delayed channels and their detected pose."""
        n = len(time)
        sv = {fn: pos[f"stroke_velocity_{fn}"] for fn in self.functions}
        temp = np.asarray(ch["oil_temp"], dtype=float) if "oil_temp" in ch else None
        return time, ch, pos, self._pressures(ch, n), sv, temp

    @staticmethod
    def _channels(recording) -> tuple[np.ndarray, dict]:
        """Time [s] and channels of a Recording or of a mapping with ``t`` (or ``time``)."""
        if hasattr(recording, "channels"):
            return np.asarray(recording.time, dtype=float), dict(recording.channels)
        ch = {k: np.asarray(v) for k, v in recording.items()}
        time = np.asarray(ch.pop("t", ch.pop("time", np.arange(len(next(iter(ch.values())))) * 0.01)), dtype=float)
        return time, ch

    def _pressures(self, ch: Mapping, n: int) -> dict[str, np.ndarray]:
        """The static model's pressure inputs ``<function>_<side>`` from the channels ``p_…`` [Pa]."""
        return {k: np.asarray(ch.get(f"p_{k}", np.full(n, np.nan)), dtype=float) for k in self.static.pressure_keys()}

    def angle_sensitivities(self, recording, delta: float = 1.0e-3) -> dict[str, np.ndarray]:
        """How the payload numerator and denominator move with the angles the IMUs give.

        The estimator's payload is m = N / D (eq. 4.48) with N = TQ1_meas − TQ2_meas −
        (TQ1_model − TQ2_model) and D = [r_N × f_L]_y. An IMU mounted off by a small angle, an
        accelerometer bias or scale error turn the angles the estimator uses (φ_BM, φ_4) or the
        gravity direction it sees: the difference-torque residual changes by
        δ·(∂N/∂θ − m·∂D/∂θ). The static model (levers, eq. 4.1–4.4) and the payload solver are
        re-run with each angle moved by ``delta`` [rad] (forward difference):

        - ``phi_bm``: the boom angle (K3 against K2), with everything that depends on it;
        - ``phi_4``: the tool-carrier angle;
        - ``gravity``: the base motion's specific force turned about the pitch axis (a chassis
          tilt the IMU sees wrong, or a base IMU mounted off);
        - ``dphi_bm``, ``dphi_4``: the joint rates (gyro differences, 2.6.5) moved by
          :data:`RATE_SENSITIVITY_STEP` [rad/s], with the stroke velocities they give (the
          friction compensation's tanh(k_tanh·v), eq. 4.11, reads them): a gyro bias makes a
          standing cylinder look as if it crept, and the estimator compensates a friction that
          is not there.

        Same as ``run(recording, angle_sensitivities=True)`` (signals ``sens_*``).

        Returns
        -------
        dict
            ``num_<angle>`` [N m/rad] and ``den_<angle>`` [N m/(kg rad)] per sample (per rad/s for
            the rates), NaN where the estimate is undetermined. Used by the gap diagnosis (the IMU signatures).
        """
        res = self.run(recording, angle_sensitivities=True, sensitivity_step=delta)
        return {k[len("sens_"):]: v for k, v in res.signals.items() if k.startswith("sens_")}

    def _sensitivities(self, ch, pos, pressures, sv, temp, st0, base0, est0, delta: float) -> dict:
        """The finite differences of :meth:`angle_sensitivities` (``sens_*`` signals)."""
        n = len(pos["phi_bm"])
        pb, p4 = np.asarray(pos["phi_bm"], float), np.asarray(pos["phi_4"], float)

        def solve(pb, p4, base, st=None, rates=(0.0, 0.0), v=sv, kinematics=None):
            if st is None:
                st = self.static.torques_batch(pb, p4, pressures, v, temp, kinematics=kinematics)
            est = self.solver.solve_batch(st.tq1_meas, st.tq2_meas, pb, p4, pos["dphi_bm"] + rates[0],
                                          pos["dphi_4"] + rates[1], pos["ddphi_bm"], pos["ddphi_4"], base)
            return np.asarray(est.numerator, float), np.asarray(est.denominator, float)

        def rate_moved(j):
            # a joint rate off by h moves every stroke velocity by ∂s/∂q_j·h (the levers of the
            # static model, virtual work: model.stroke_velocities)
            h = RATE_SENSITIVITY_STEP
            lev = st0.lever_j1 if j == 0 else st0.lever_j2
            v = {fn: np.asarray(sv[fn], float) + np.nan_to_num(np.asarray(lev[fn], float)) * h for fn in sv}
            nn, dd = solve(pb, p4, base0, rates=(h, 0.0) if j == 0 else (0.0, h), v=v, kinematics=pos)
            return (nn - n0) / h, (dd - d0) / h

        n0, d0 = np.asarray(est0.numerator, float), np.asarray(est0.denominator, float)
        c, s = np.cos(delta), np.sin(delta)
        f = np.atleast_2d(base0.specific_force)
        rot = BaseMotion(np.column_stack([c * f[:, 0] + s * f[:, 2], f[:, 1], -s * f[:, 0] + c * f[:, 2]]),
                         base0.omega, base0.domega)
        out = {}
        for name, (nn, dd) in (("phi_bm", solve(pb + delta, p4, self._base_motion_batch(ch, {**pos, "phi_bm": pb + delta}, n))),
                               ("phi_4", solve(pb, p4 + delta, base0)),
                               ("gravity", solve(pb, p4, rot, st0))):
            out[f"sens_num_{name}"] = (nn - n0) / delta
            out[f"sens_den_{name}"] = (dd - d0) / delta
        for j, name in enumerate(("dphi_bm", "dphi_4")):
            out[f"sens_num_{name}"], out[f"sens_den_{name}"] = rate_moved(j)
        return out

    def _standstill(self, stroke_velocity: Mapping) -> np.ndarray:
        """True where every function's stroke speed is below ``standstill_speed`` (unknown = moving)."""
        return np.all([np.abs(np.nan_to_num(np.asarray(stroke_velocity.get(fn, np.nan), dtype=float), nan=np.inf))
                       < self.standstill_speed for fn in self.functions], axis=0)

    def _zero_pressures(self, ch: dict) -> dict:
        """Correct the pressure sensors' zero and span with the record's ``pressure_offsets`` entry,
        and put ``cavitation_pressure`` where a reading sits at the sensor's range floor."""
        return correct_pressures(ch, self.pressure_offsets)

    @staticmethod
    def _delay_split(delay: float, dt: float) -> tuple[int, float]:
        """A delay as k whole samples plus a fraction α of one: x(t − d) ≈ (1 − α) x[i−k] + α x[i−k−1]."""
        x = delay / dt
        k = int(np.floor(x + 1e-9))
        return k, float(x - k) if x - k > 1e-9 else 0.0

    def _channel_delay(self, key: str) -> float:
        """What a channel is delayed by [s]: the IMUs' derived angular accelerations nothing,
        the pressures ``pressure_delay + derivative_delay``, every other channel
        ``derivative_delay`` (see the class docstring)."""
        if key.endswith("_dgy") or key in ("t", "time"):
            return 0.0
        return self.derivative_delay + (self.pressure_delay if key.startswith("p_") else 0.0)

    def _delay_channels(self, time: np.ndarray, ch: dict, dt: float | None = None) -> dict:
        """The channels delayed as :meth:`_channel_delay` says (linear interpolation between samples;
        NaN where the delayed time lies before the first sample). The sample period is ``dt``,
        or the median step of ``time``."""
        if self.pressure_delay == 0.0 and self.derivative_delay == 0.0:
            return ch
        if dt is None:
            if len(time) < 2:
                return ch
            dt = float(np.median(np.diff(time)))
        out = dict(ch)
        n = len(time)
        groups: dict[tuple[int, float], list] = {}   # the channels of one delay, shifted together
        for key in list(ch):
            delay = self._channel_delay(key)
            if delay == 0.0:
                continue
            try:
                p = np.asarray(ch[key], dtype=float)
            except (TypeError, ValueError):
                continue     # not a signal (e.g. a text column): passed through as it is
            groups.setdefault(self._delay_split(delay, dt), []).append((key, p))
        for (k, a), items in groups.items():
            p = np.vstack([v for _, v in items])
            d = np.full(p.shape, np.nan)
            if k < n:
                d[:, k:] = p[:, : n - k]
            if a:
                d2 = np.full(p.shape, np.nan)
                if k + 1 < n:
                    d2[:, k + 1:] = p[:, : n - k - 1]
                d = (1.0 - a) * d + a * d2
            for row, (key, _) in zip(d, items, strict=True):
                out[key] = row
        return out

    def _base_motion_batch(self, ch: Mapping, pos: Mapping, n: int) -> BaseMotion:
        if not self.use_imu:
            b = rest_base_motion((0.0, 0.0, -GRAVITY))
            return BaseMotion(np.tile(b.specific_force, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)))
        readings = {name: ImuReading.from_channels(ch, name) for name in self.imu_names}
        return select_base_motion(self.lm, readings, self.source, pos["phi_bm"], pos["dphi_bm"], pos["ddphi_bm"],
                                  corrections=self.corrections or None)

    def _common_batch(self, signals: Mapping) -> np.ndarray:
        n = len(signals["phi_bm"])
        if self.common is None or "boom" not in self.functions:
            return np.full(n, np.nan)
        m, _ = self.common.mass_batch(signals["f_raw_boom"], signals["stroke_boom"], signals["stroke_velocity_boom"],
                                      bucket_stroke=signals.get("stroke_bucket"))
        return np.asarray(m, dtype=float)

    # -------------------------------------------------------------------------------- streaming
    def stream(self) -> WeighStream:
        """A stateful per-sample weigher giving the same numbers as :meth:`run`."""
        return WeighStream(self)


class WeighStream:
    """Streaming form of :class:`Weigher`: sample by sample (:meth:`update`) or in blocks of
    samples (:meth:`update_block`, at batch speed), with the numbers of :meth:`Weigher.run`."""

    def __init__(self, weigher: Weigher):
        self.w = weigher
        self.detector = weigher._detector()
        self._dt: float | None = None
        self._splits: dict[str, tuple[int, float]] = {}   # per delayed channel, once the period is known
        self._seen: set[str] = set()    # channel keys met so far
        self._text: set[str] = set()    # of them, the text columns (passed through undelayed)
        self._buf: deque = deque()
        self._t_prev = math.nan
        self._mode: str | None = None   # "samples" (update) or "blocks" (update_block)
        self._tail = None       # (time, zeroed channels) of the last rows, for the delays of the next block

    def update(self, sample: Mapping[str, float]) -> WeighSample:
        """Weigh one sample: a mapping of channel -> value (SI) with ``t`` [s] (or ``time``).

        With a pressure or derivative delay, the channels of this sample are used that much
        later (:meth:`Weigher._channel_delay`; interpolated between samples, the sample period
        taken from the first two samples; NaN until enough samples have come).
        """
        w = self.w
        if self._mode == "blocks":
            raise ValueError("this stream is fed in blocks (update_block); start another for single samples")
        self._mode = "samples"
        s = dict(sample)
        t = float(s.get("t", s.get("time", math.nan)))
        s["t"] = t
        if w.pressure_offsets:
            # a malformed value is flagged downstream (NaN), not raised here
            raw = {k: _as_float(s[k]) for k in w._pressure_keys if k in s}
            s.update({k: float(v) for k, v in correct_pressures(raw, w.pressure_offsets).items()})
        if w.pressure_delay > 0.0 or w.derivative_delay > 0.0:
            delays = {k: w._channel_delay(k) for k in s}
            # a text column (text in the first sample that has the key) passes through as it is,
            # as in the batch path; a malformed number later in a signal is delayed as NaN
            for k in s:
                if k not in self._seen:
                    self._seen.add(k)
                    if _is_text(s[k]):
                        self._text.add(k)
            keys = [k for k, d in delays.items() if d > 0.0 and k not in self._text]
            self._buf.append({k: s[k] for k in keys})
            if self._dt is None and math.isfinite(self._t_prev) and t > self._t_prev:
                self._dt = t - self._t_prev
            longest = 0
            for k in keys:
                v = math.nan
                if self._dt is not None:
                    if k not in self._splits:
                        self._splits[k] = w._delay_split(delays[k], self._dt)
                    kk, a = self._splits[k]
                    need = kk + (2 if a else 1)
                    longest = max(longest, need)
                    if len(self._buf) >= need:
                        cur = _as_float(self._buf[-1 - kk].get(k, math.nan))
                        v = (1.0 - a) * cur + a * _as_float(self._buf[-2 - kk].get(k, math.nan)) if a else cur
                s[k] = v
            while self._dt is not None and len(self._buf) > max(longest, 1):
                self._buf.popleft()
        self._t_prev = t
        return self._weigh(s, t)

    def update_block(self, block) -> WeighResult:
        """Weigh the next block of samples: the numbers :meth:`update` gives row by row, on arrays.

        A data logger that delivers frames in blocks (CAN bursts, a file that grows) is weighed
        at batch speed: the position detector carries its observer state across the blocks
        (:meth:`~dynweisys.position.PositionDetector.update_block`), the delays keep the last
        rows of the previous block, and everything else is per sample. A stream is fed either
        by :meth:`update` or by this method, not by both.

        Parameters
        ----------
        block : Recording or mapping channel -> array_like (n,)
            With the time ``t`` (or ``time``) [s]; the same channels in every block.

        Returns
        -------
        WeighResult
            One row per row of the block (as :meth:`Weigher.run` on the whole stream would
            give them, to rounding, when the sample period is constant).
        """
        w = self.w
        if self._mode == "samples":
            raise ValueError("this stream is fed sample by sample (update); start another for blocks")
        self._mode = "blocks"
        time, raw = w._channels(block)
        zeroed = w._zero_pressures(raw)
        ch = zeroed
        if w.pressure_delay > 0.0 or w.derivative_delay > 0.0:
            tail_t, tail = self._tail if self._tail is not None else (time[:0], {k: np.asarray(v)[:0] for k, v in zeroed.items()})
            if set(tail) != set(zeroed):
                raise ValueError(f"a block has the channels {sorted(zeroed)}, the stream had {sorted(tail)}")
            t_all = np.concatenate([tail_t, time])
            ch_all = {k: np.concatenate([tail[k], np.asarray(v)]) for k, v in zeroed.items()}
            if self._dt is None and len(t_all) >= 2 and t_all[1] > t_all[0]:
                self._dt = float(t_all[1] - t_all[0])   # as update(): the period of the first two samples
            if self._dt is None:   # no period yet (one sample so far): no delayed value either
                delayed = dict(ch_all)
                for k, v in ch_all.items():
                    if w._channel_delay(k) > 0.0 and not _is_text_column(v):
                        delayed[k] = np.full(len(t_all), np.nan)
                keep = len(t_all)
            else:
                delayed = w._delay_channels(t_all, ch_all, self._dt)
                keep = 2 + max(w._delay_split(w._channel_delay(k), self._dt)[0] for k in ch_all)
            m = len(tail_t)
            ch = {k: np.asarray(v)[m:] for k, v in delayed.items()}
            self._tail = (t_all[-keep:], {k: v[-keep:] for k, v in ch_all.items()})
        pos = self.detector.update_block({**ch, "t": time})
        return w._weigh(*w._prepared(time, ch, pos))

    def _weigh(self, s: Mapping, t: float) -> WeighSample:
        # a non-finite or infinite reading is flagged below (IMU fault, pressure range): no
        # RuntimeWarning per bad sample in a logger's loop
        with np.errstate(invalid="ignore", over="ignore"):
            return self._weigh_sample(s, t)

    def _weigh_sample(self, s: Mapping, t: float) -> WeighSample:
        w = self.w
        pst = self.detector.update(s)
        pressures = {f"{fn}_{x}": s.get(f"p_{fn}_{x}", math.nan) for fn in w.functions for x in ("a", "b")}
        st = w.static.torques(pst.phi_bm, pst.phi_4, pressures, pst.stroke_velocities or None,
                              _finite_or_none(s.get("oil_temp")))
        if w.use_imu:
            readings = {name: ImuReading.from_channels(s, name) for name in w.imu_names}
            base = select_base_motion(w.lm, readings, w.source, pst.phi_bm, pst.dphi_bm, pst.ddphi_bm,
                                      corrections=w.corrections or None)
        else:
            base = rest_base_motion((0.0, 0.0, -GRAVITY))
        est = w.solver.solve((st.tq1_meas, st.tq2_meas), pst.phi_bm, pst.phi_4, (pst.dphi_bm, pst.dphi_4),
                             (pst.ddphi_bm, pst.ddphi_4), base)
        flags = int(pst.flags) | int(st.flags) | int(est.flags)
        sv = pst.stroke_velocities
        if w._standstill(sv):
            flags |= int(SampleFlag.STANDSTILL)
        status = int(status_of(flags)[0])
        mass = float(est.mass) if status <= 1 else math.nan
        sig = {"phi_bm": pst.phi_bm, "phi_4": pst.phi_4, "tq1_meas": float(st.tq1_meas), "tq2_meas": float(st.tq2_meas)}
        for fn in w.functions:
            sig[f"stroke_{fn}"] = pst.strokes.get(fn, math.nan)
            sig[f"stroke_velocity_{fn}"] = sv.get(fn, math.nan)
            sig[f"f_raw_{fn}"] = st.f_raw.get(fn, math.nan)
        return WeighSample(t, mass, flags, STATUS_NAMES[status], sig)


def _as_float(x) -> float:
    """A stream sample's value as a float (NaN if malformed)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _is_text(x) -> bool:
    """A stream sample's value that is text, not a (possibly malformed) number."""
    if not isinstance(x, str):
        return False
    try:
        float(x)
    except ValueError:
        return x.strip().lower() not in ("", "nan", "none", "null", "na", "n/a")
    return False


def _is_text_column(values) -> bool:
    """True for a column that is not a signal (what :meth:`Weigher._delay_channels` passes through)."""
    try:
        np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return True
    return False


def _finite_or_none(x) -> float | None:
    """A stream sample's value as a finite float, or None (missing, malformed or NaN)."""
    x = _as_float(x)
    return x if math.isfinite(x) else None
