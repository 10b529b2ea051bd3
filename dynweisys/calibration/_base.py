"""Shared machinery of the calibration procedures: the estimator contract and signal helpers.

Every procedure (:mod:`dynweisys.calibration.procedures`) follows scikit-learn's estimator
contract (STYLE.md): the constructor stores settings only, ``fit(recordings)`` returns ``self``,
fitted values end in ``_``, ``report_`` holds the quality report (residuals, sample counts,
warnings), ``plot(path)`` draws the fit and ``to_entry()`` gives the
:class:`~dynweisys.calibration.record.CalibrationEntry` for the calibration record.

The wall (DESIGN §6): this package reads recordings and the nominal machine description only.
Angles, strokes and stroke velocities come from the recording through the position detection
(:class:`dynweisys.position.PositionDetector`), never from a simulator's ground truth.
"""

from __future__ import annotations

import inspect
import math
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dynweisys.hydraulics import correct_pressures
from dynweisys.model import LoaderModel
from dynweisys.recording import Recording, load_recording

__all__ = [
    "CalibrationProcedure",
    "NotFittedError",
    "RecordingKinematics",
    "Segment",
    "analyse_recording",
    "as_recordings",
    "movement_segments",
    "smooth",
    "binned_mean",
]

#: Default decimation of the static evaluation: every 5th sample of a 100-Hz recording (20 Hz).
#: The position observer always runs on every sample (it integrates the gyro rates).
DEFAULT_STEP = 5

#: Stroke velocity below which a function counts as standing still [m/s] (project choice:
#: a tenth of the thesis' slow calibration speed of ≈ 0.015 m/s, 4.1.2.2, above the observer's
#: angle noise differentiated over the smoothing window).
DEFAULT_STANDSTILL_VELOCITY = 0.004

#: Time cut from the start and end of every movement to leave the "box" of fig. 4.6 in which
#: the movement is smooth and fluent (4.1.2.2) [s] (project choice: 1 s covers the valve's and
#: the pressures' settling after a step command at the thesis' speeds).
DEFAULT_TRIM = 1.0


class NotFittedError(RuntimeError):
    """A fitted attribute, ``plot`` or ``to_entry`` was used before ``fit``."""


# ---------------------------------------------------------------------------------------------
# recordings
# ---------------------------------------------------------------------------------------------
def as_recordings(recordings) -> list[tuple[str, Recording]]:
    """Normalise the ``recordings`` argument of ``fit``: a Recording, a path, or a list of them.

    Returns
    -------
    list of (name, Recording)
        The name is ``meta['name']``, the file stem of a path, or ``recording<i>``.
    """
    if isinstance(recordings, (Recording, str, Path)):
        recordings = [recordings]
    out = []
    for i, r in enumerate(recordings):
        if isinstance(r, (str, Path)):
            rec = load_recording(r)
            name = str(rec.meta.get("name") or Path(r).name)
        elif isinstance(r, Recording):
            rec = r
            name = str(rec.meta.get("name") or f"recording{i}")
        else:
            raise TypeError(f"recording {i}: expected a Recording or a path, got {type(r).__name__}")
        out.append((name, rec))
    if not out:
        raise ValueError("fit needs at least one recording")
    return out


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over ``n`` samples, NaN-aware (edges use the available samples)."""
    x = np.asarray(x, dtype=float)
    if n <= 1 or x.size == 0:
        return x.copy()
    ok = np.isfinite(x)
    k = np.ones(int(n))
    num = np.convolve(np.where(ok, x, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


@dataclass
class RecordingKinematics:
    """What the position detection gives for one recording, at the decimated samples.

    Attributes
    ----------
    name : str
        Recording name.
    time : ndarray (m,)
        Sample times [s] of the decimated samples.
    index : ndarray (m,) of int
        Their indices in the recording.
    phi_bm, phi_4, tilt : ndarray (m,)
        Boom angle, tool-carrier angle and machine tilt (eq. A.14) [rad].
    strokes, stroke_velocity : dict of str to ndarray (m,)
        Pin-to-pin length [m] and its rate [m/s] per hydraulic function (3.8); the velocity is
        the derivative of the smoothed stroke, which is quieter than the gyro difference.
    pressures : dict of str to ndarray (m,)
        Sensor pressures ``"<function>_a"``/``"<function>_b"`` [Pa].
    flags : ndarray (m,) of int
        :class:`~dynweisys.flags.SampleFlag` of the position detection.
    sample_rate : float
        Rate of the decimated samples [Hz].
    oil_temperature : ndarray (m,) or None
        Oil temperature [K] from the ``oil_temp`` channel (None without it).
    """

    name: str
    time: np.ndarray
    index: np.ndarray
    phi_bm: np.ndarray
    phi_4: np.ndarray
    tilt: np.ndarray
    strokes: dict[str, np.ndarray]
    stroke_velocity: dict[str, np.ndarray]
    pressures: dict[str, np.ndarray]
    flags: np.ndarray
    sample_rate: float
    oil_temperature: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.time.size)


#: Results of :func:`analyse_recording` per recording object (recordings are treated as
#: immutable: several procedures fitted on the same recordings share one position detection).
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _corrections_key(corrections) -> tuple:
    if not corrections:
        return ()
    return tuple(sorted((str(k), repr(v)) for k, v in dict(corrections).items()))


def analyse_recording(name: str, recording: Recording, loader_model: LoaderModel,
                      corrections=None, step: int = DEFAULT_STEP,
                      smooth_time: float = 0.5, pressure_offsets=None) -> RecordingKinematics:
    """Position detection (chapter 3) and strokes (3.8) of a recording at every ``step``-th sample.

    Results are cached per recording object, loader model, corrections and settings (a
    recording must not be changed in place after it has been analysed).

    Parameters
    ----------
    name : str
        Recording name (for messages).
    recording : Recording
        Sensor recording with the IMU and pressure channels (SI).
    loader_model : LoaderModel
        Nominal machine description.
    corrections : mapping of IMU name to ImuCorrection, optional
        IMU corrections from :class:`~dynweisys.calibration.imu.ImuCalibration`.
    step : int
        Decimation of the static evaluation (the observer runs on every sample).
    smooth_time : float
        Window of the centred moving average on the strokes before differentiation [s].
    pressure_offsets : mapping of channel to float, optional
        Zero offsets of the pressure sensors [Pa] (``PressureOffsetCalibration``), subtracted
        from the pressures.

    Returns
    -------
    RecordingKinematics
    """
    key = (id(loader_model), _corrections_key(corrections), int(step), float(smooth_time))
    try:
        per_rec = _CACHE.setdefault(recording, {})
    except TypeError:  # not weak-referenceable
        per_rec = {}
    if key in per_rec and per_rec[key][0] is loader_model:
        kin = per_rec[key][1]
        kin = kin if kin.name == name else RecordingKinematics(**{**kin.__dict__, "name": name})
        return _with_offsets(kin, pressure_offsets)
    kin = _analyse(name, recording, loader_model, corrections, step, smooth_time)
    per_rec[key] = (loader_model, kin)
    return _with_offsets(kin, pressure_offsets)


def _with_offsets(kin: RecordingKinematics, pressure_offsets) -> RecordingKinematics:
    if not pressure_offsets:
        return kin
    p = correct_pressures({f"p_{k}": v for k, v in kin.pressures.items()}, pressure_offsets)
    p = {k[2:]: v for k, v in p.items()}
    return RecordingKinematics(**{**kin.__dict__, "pressures": p})


def _analyse(name, recording, loader_model, corrections, step, smooth_time) -> RecordingKinematics:
    from dynweisys.position import PositionDetector

    det = PositionDetector(loader_model, corrections=corrections, compute_strokes=False)
    out = det.run(recording)
    n = len(recording)
    idx = np.arange(0, n, max(1, int(step)))
    t = recording.time[idx]
    phi_bm, phi_4 = out["phi_bm"][idx], out["phi_4"][idx]
    fns = list(loader_model.functions)
    strokes = {fn: np.full(idx.size, np.nan) for fn in fns}
    known = np.flatnonzero(np.isfinite(phi_bm) & np.isfinite(phi_4))
    _, solved, _ = loader_model.kinematics_batch(phi_bm[known], phi_4[known])   # NaN where it does not assemble
    for fn in fns:
        strokes[fn][known] = solved[fn]
    rate = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else float("nan")
    nsm = max(1, int(round(smooth_time * rate))) if math.isfinite(rate) else 1
    vel = {}
    for fn in fns:
        s = smooth(strokes[fn], nsm)
        vel[fn] = np.gradient(s, t) if t.size > 1 else np.zeros_like(s)
    pressures = {}
    for fn in fns:
        for side in ("a", "b"):
            ch = f"p_{fn}_{side}"
            pressures[f"{fn}_{side}"] = (recording.channels[ch][idx] if ch in recording.channels
                                         else np.full(idx.size, np.nan))
    return RecordingKinematics(name=name, time=t, index=idx, phi_bm=phi_bm, phi_4=phi_4,
                               tilt=out["tilt"][idx], strokes=strokes, stroke_velocity=vel,
                               pressures=pressures, flags=out["flags"][idx].astype(np.int64),
                               sample_rate=rate,
                               oil_temperature=(np.asarray(recording.channels["oil_temp"], dtype=float)[idx]
                                                if "oil_temp" in recording.channels else None))


# ---------------------------------------------------------------------------------------------
# movements
# ---------------------------------------------------------------------------------------------
@dataclass
class Segment:
    """One movement of a hydraulic function in one direction (a run of samples).

    ``start``/``stop`` index the decimated samples of the whole movement, ``box`` is the boolean
    mask of the trimmed middle part (fig. 4.6's box) within the recording.
    """

    recording: str
    function: str
    direction: int
    start: int
    stop: int
    box: np.ndarray
    speed: float
    travel: float
    duration: float
    warnings: list[str] = field(default_factory=list)


def movement_segments(kin: RecordingKinematics, function: str, loader_model: LoaderModel,
                      v_min: float = DEFAULT_STANDSTILL_VELOCITY, trim: float = DEFAULT_TRIM,
                      min_duration: float = 2.0, min_travel: float = 0.05,
                      max_speed: float | None = None, end_stroke_margin: float = 0.010,
                      others_still: bool = True, min_blip: float = 0.02) -> list[Segment]:
    """Split a recording into movements of one function and mark each movement's box.

    A movement is a run of samples whose stroke velocity has one sign and exceeds ``v_min``; its
    box drops ``trim`` seconds at both ends (acceleration and deceleration, 4.1.2.2) and the
    samples within ``end_stroke_margin`` of an end stop (4.1.1). Warnings say when a movement is
    too short (box shorter than ``min_duration`` or travel below ``min_travel``), too fast
    (median speed above ``max_speed``), or hit an end stroke.

    Parameters
    ----------
    kin : RecordingKinematics
    function : str
        Hydraulic function (``"boom"``, ``"bucket"``).
    loader_model : LoaderModel
        For the end-stop strokes of the function's cylinders.
    v_min : float
        Standstill threshold [m/s].
    trim : float
        Time cut at both ends of a movement [s].
    min_duration, min_travel : float
        Shortest usable box [s] and stroke travel of the movement [m].
    max_speed : float or None
        Speed above which the movement is "too fast" for the procedure [m/s].
    end_stroke_margin : float
        Distance to an end stop that counts as "at the end stroke" [m].
    min_blip : float
        Runs with less stroke travel are not movements (drift, knocks, noise) and are skipped
        without a warning [m]; so are runs during which another function moves more than twice
        as fast (a cylinder following another one's movement).
    others_still : bool
        Exclude samples where another function moves faster than ``v_min`` and a quarter of
        this function's speed (the box needs one moving function; a cylinder that follows a
        little through oil compression or linkage play does not count).

    Returns
    -------
    list of Segment
    """
    v = kin.stroke_velocity[function]
    s = kin.strokes[function]
    t = kin.time
    cyl = loader_model.spec.cylinders_of(function)
    lo = max(c.stroke_min for c in cyl) + end_stroke_margin
    hi = min(c.stroke_max for c in cyl) - end_stroke_margin
    sign = np.where(np.isfinite(v) & (np.abs(v) > v_min), np.sign(v), 0).astype(int)
    segs: list[Segment] = []
    i, n = 0, sign.size
    while i < n:
        if sign[i] == 0:
            i += 1
            continue
        j = i
        while j < n and sign[j] == sign[i]:
            j += 1
        d = int(sign[i])
        dur = float(t[j - 1] - t[i]) if j - 1 > i else 0.0
        if dur < 0.3:  # a blip (noise or a bump), not a movement
            i = j
            continue
        box = np.zeros(n, dtype=bool)
        box[i:j] = True
        box &= (t >= t[i] + trim) & (t <= t[j - 1] - trim)
        with np.errstate(invalid="ignore"):
            at_end = (s <= lo) | (s >= hi)
        box &= ~at_end & np.isfinite(s) & (kin.flags == 0)
        if others_still:  # another function moving faster than a quarter of this one's speed
            for fn, vo in kin.stroke_velocity.items():
                if fn != function:
                    with np.errstate(invalid="ignore"):
                        box &= ~(np.abs(vo) > np.maximum(v_min, 0.25 * np.abs(v)))
        seg_s = s[i:j]
        travel = float(np.nanmax(seg_s) - np.nanmin(seg_s)) if np.isfinite(seg_s).any() else 0.0
        if travel < min_blip:  # drift, a knock or noise: not a movement of the operator
            i = j
            continue
        follower = False
        for fn, vo in kin.stroke_velocity.items():
            if fn != function and np.isfinite(vo[i:j]).any():
                # the cylinder only follows another function's movement (oil compression, play)
                follower |= bool(np.nanmedian(np.abs(vo[i:j])) > 2.0 * np.nanmedian(np.abs(v[i:j])))
        if follower:
            i = j
            continue
        speed = float(np.nanmedian(np.abs(v[box]))) if box.any() else float(np.nanmedian(np.abs(v[i:j])))
        seg = Segment(kin.name, function, d, i, j, box, speed, travel, float(np.count_nonzero(box)) / kin.sample_rate)
        what = f"{kin.name}: {function} {'up/out' if d > 0 else 'down/in'} movement at t={t[i]:.1f}-{t[j - 1]:.1f} s"
        if seg.duration < min_duration or travel < min_travel:
            seg.warnings.append(f"{what} is too short (box {seg.duration:.1f} s < {min_duration:.1f} s "
                                f"or travel {travel * 1e3:.0f} mm < {min_travel * 1e3:.0f} mm)")
        if max_speed is not None and speed > max_speed:
            seg.warnings.append(f"{what} is too fast ({speed * 1e3:.1f} mm/s > {max_speed * 1e3:.1f} mm/s)")
        with np.errstate(invalid="ignore"):
            if np.any(at_end[i:j]):
                seg.warnings.append(f"{what} hits an end stroke (samples within {end_stroke_margin * 1e3:.0f} mm "
                                    "of the end stop are excluded)")
        segs.append(seg)
        i = j
    return segs


def binned_mean(x: np.ndarray, y: np.ndarray, edges: np.ndarray, min_count: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``y`` in bins of ``x`` (NaN where fewer than ``min_count`` samples).

    Returns
    -------
    (mean, count) : ndarray (len(edges) - 1,)
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    k = np.digitize(x[ok], edges) - 1
    nb = len(edges) - 1
    inside = (k >= 0) & (k < nb)
    cnt = np.bincount(k[inside], minlength=nb).astype(float)
    tot = np.bincount(k[inside], weights=y[ok][inside], minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnt >= min_count, tot / np.maximum(cnt, 1), np.nan)
    return mean, cnt


# ---------------------------------------------------------------------------------------------
# estimator base
# ---------------------------------------------------------------------------------------------
class CalibrationProcedure:
    """Base of the calibration procedures (scikit-learn estimator contract).

    Subclasses set :attr:`key` (the record's entry name) and :attr:`title`, implement
    ``fit`` (returning ``self``), ``_values`` ({name: (value, unit)}) and ``_plot(ax_or_fig)``.
    """

    key: str = ""
    title: str = ""

    def get_params(self) -> dict[str, Any]:
        """The constructor settings (scikit-learn's ``get_params``, without nesting)."""
        sig = inspect.signature(type(self).__init__)
        return {p: getattr(self, p) for p in sig.parameters if p != "self"}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items()
                         if not isinstance(v, LoaderModel))
        return f"{type(self).__name__}({args})"

    # -- helpers for subclasses
    def _loader_model(self) -> LoaderModel:
        m = getattr(self, "machine", None)
        if isinstance(m, LoaderModel):
            return m
        return LoaderModel(m)

    def _check_fitted(self) -> None:
        if not hasattr(self, "report_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet: call fit(recordings) first")

    def _values(self) -> dict[str, tuple[Any, str]]:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_entry(self):
        """The fitted values as a :class:`~dynweisys.calibration.record.CalibrationEntry`."""
        from .record import CalibrationEntry

        self._check_fitted()
        quality = {k: v for k, v in self.report_.items() if k != "warnings"}
        return CalibrationEntry(procedure=self.title, values=self._values(),
                                recordings=list(self.recordings_), quality=quality,
                                warnings=list(self.report_.get("warnings", [])))

    def plot(self, path: str | Path) -> Path:
        """Draw the fit to an image file (PNG, PDF, … by the suffix) and return its path."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        self._check_fitted()
        fig = self._plot(plt)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path
