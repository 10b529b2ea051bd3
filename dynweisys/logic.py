"""Weighing logic: lifts, dumps, tare, trucks and jobs on top of the continuous payload signal.

The thesis ends with the outlook of a "Weighing Logic" that "identifies loading cycles such as
payload pick up, dumping, removing, or adding", "counts the cycles and accumulates or subtracts
the payload automatically and gives a comprehensive analysis of the handled material to the
operator" (chapter 6). This module is that logic, with the behaviour users of commercial loader
scales expect: automatic lift detection, a stable reading per lift, tare and a "check zero"
reminder, accumulation per truck and per job against a target, and overload warnings.

Input per sample (all SI): time ``t`` [s], the gross payload ``m`` [kg] from the weigher (NaN
where not determinable), its :class:`~dynweisys.flags.SampleFlag`, and optional motion hints:
boom cylinder stroke [m] and velocity [m/s], bucket (tool) cylinder stroke [m].

Rules (all thresholds are fields of :class:`LogicConfig`)
---------------------------------------------------------
The detectors look at the *net* reading ``m − tare`` after a short running median
(``short_window``, 0.3 s) that removes spikes; the weighed value is the continuous median of the
raw valid samples since lift-off (thesis 5.5, fig. 5.12).

Lift-off (state GROUND → LIFTED)
    (P) the net reading stays above ``lift_on`` for ``confirm_time``, and, when the boom stroke
    is known, the boom is not at its low pose (digging forces are not a payload); the lift starts
    at the first of those samples. Or (B), when a boom stroke and ``low_stroke`` are given: the boom
    stroke rises above ``low_stroke`` with a velocity above ``boom_up_velocity``, after having
    been below ``low_stroke`` since the last lift ("moving up from a low pose"). Rule B also
    catches lifts of an empty bucket, whose readings feed the zero check.
Stable reading (LiftWeighed)
    At least ``settle_time`` (1 s, fig. 5.13) after lift-off and ``min_samples`` valid samples,
    when the running median over ``stable_window`` agrees with the continuous median within
    ``stable_band`` (quality "good"), or at ``max_weigh_time`` anyway (quality "fair"), or when a
    dump starts first (quality "poor"). A reading below ``empty_threshold`` is an *empty lift*:
    not counted, but checked against the zero.
Dump start (LIFTED → DUMPING)
    For a loaded lift: the bucket stroke moves towards tipping (``dump_direction``) faster than
    ``dump_bucket_velocity``, or the net reading falls more than
    ``max(dump_drop, dump_drop_fraction·value)`` below the lift's value, for ``dump_confirm``.
    The value before the dump, V, is frozen at the first of those samples.
Dump end
    After ``dump_min_time``, when the bucket no longer tips and the short median has varied less
    than ``dump_settle_band`` over ``dump_settle_time`` (or after ``dump_timeout``). The residual
    R is the median over that settle window; the counted amount is V − R (this also removes a
    zero drift from the bill: a drift shifts V and R alike).

    - R < ``residual_threshold``: full dump (:class:`Dumped`); the lift ends; R is an empty
      reading for the zero check.
    - R ≥ ``residual_threshold``: partial dump (:class:`PartialDump`); the residual stays in the
      bucket, the lift goes on and its value restarts from the dump end.
    - V − R < half the drop threshold: no dump (the bucket only moved); the lift goes on.
    - When a bucket stroke is available but the bucket never tipped, a drop is not billed: to
      an empty reading it is a set-down (load put back on the ground), otherwise the lift goes on
      with a new value. Without a bucket stroke, a drop to empty with the boom at its low pose
      is a set-down; every other drop is a dump.
Set-down (LIFTED → GROUND)
    The net reading below ``lift_off`` (or not available) for ``confirm_time`` and, when the
    boom stroke is known, the boom below ``low_stroke``.
Trucks and jobs
    Dumps add to the current truck and job (a lift in subtract mode,
    :meth:`WeighingLogic.subtract_next`, takes material back out: its dumps count negative). A truck is closed by :meth:`WeighingLogic.new_truck`
    or when no dump happened for ``truck_pause`` seconds (:class:`TruckDone`). With a target,
    :class:`Overload` warns when a weighed lift *would* exceed it (``would_exceed``), when the
    total reaches it within ``overload_tolerance`` (``target_reached``) and when it exceeds it
    by more than ``overload_tolerance`` (``exceeded``).
Zero
    :meth:`WeighingLogic.zero` sets the tare from an empty reading (bucket or tool lifted empty;
    the tool's own mass counts as tare, thesis 1.3 / 4.3). :class:`CheckZero` reminds when an
    empty reading differs from zero by more than ``zero_tolerance``, after ``zero_every_lifts``
    lifts, or ``zero_every_time`` seconds after the last zeroing.

Examples
--------
>>> import numpy as np
>>> t = np.arange(0, 12, 0.01)
>>> m = np.where((t > 1) & (t < 6), 800.0, 0.0)     # lifted at 1 s, dumped at 6 s
>>> events = WeighingLogic().run(t, m)
>>> [e.kind for e in events]
['LiftStarted', 'LiftWeighed', 'Dumped', 'TruckDone']
>>> round(events[2].amount, 1), events[3].total
(800.0, 800.0)
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import deque
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .filters import ContinuousMedian, RunningMedian
from .flags import SampleFlag

__all__ = [
    "LogicConfig",
    "Event",
    "LiftStarted",
    "LiftWeighed",
    "Dumped",
    "PartialDump",
    "SetDown",
    "TruckDone",
    "Overload",
    "CheckZero",
    "Zeroed",
    "LiftRecord",
    "TruckRecord",
    "Totals",
    "WeighingLogic",
    "events_to_dicts",
    "events_to_csv",
    "events_to_json",
    "save_job",
]

#: Maximum lifting capacity of the thesis loader [kg] (5.6: all errors relative to 2000 kg).
THESIS_CAPACITY = 2000.0
#: Boom poses below this fraction of the boom cylinder's stroke range count as the low (digging)
#: pose in :meth:`LogicConfig.for_machine`.
LOW_POSE_FRACTION = 0.1


@dataclass(frozen=True)
class LogicConfig:
    """Thresholds of the weighing logic (see the module docstring for the rules).

    Defaults are for a 2000-kg front loader (thesis 5.6); 1 % of capacity = 20 kg.

    Attributes
    ----------
    capacity : float
        Maximum lifting capacity [kg] (used only in reports, e.g. ±1 % bands).
    lift_on, lift_off : float
        Hysteresis on the net reading for lift-off / set-down [kg].
    confirm_time : float
        How long a lift-off, set-down condition must hold [s].
    short_window : float
        Running-median window of the detectors [s].
    low_stroke : float or None
        Boom stroke below which the boom is at its low pose [m]; None disables the boom rule.
    boom_up_velocity : float
        Boom stroke velocity that counts as "moving up" [m/s].
    settle_time, stable_window, stable_band, max_weigh_time, min_samples
        Stable reading: earliest time after lift-off [s], window [s] and band [kg] of the
        stability check, latest time [s], minimum valid samples.
    empty_threshold : float
        A weighed value below this is an empty lift [kg].
    dump_bucket_velocity : float
        Bucket stroke velocity towards tipping that starts a dump [m/s].
    dump_direction : int
        +1 if the bucket stroke *increases* when the bucket tips (dumps), −1 otherwise.
    dump_drop, dump_drop_fraction : float
        A drop of ``max(dump_drop, dump_drop_fraction·value)`` [kg] starts a dump.
    dump_confirm, dump_min_time, dump_settle_time, dump_settle_band, dump_timeout
        Dump confirmation [s], minimum duration [s], settle window [s] and band [kg], timeout [s].
    residual_threshold : float
        A residual at or above this is a partial dump [kg].
    zero_tolerance : float
        An empty reading further than this from zero asks for a check [kg].
    zero_every_lifts, zero_every_time : int, float
        Remind to check zero after this many lifts / seconds since zeroing (0 disables).
    truck_pause : float
        No dump for this long closes the current truck [s] (0 disables).
    truck_target, job_target : float or None
        Default targets [kg].
    overload_tolerance : float
        Tolerance around a target [kg].
    velocity_window : float
        Window for stroke velocities derived from strokes [s].
    accept_flags : int
        :class:`~dynweisys.flags.SampleFlag` bits that do *not* exclude a finite reading
        (default: ``STANDSTILL``, a load held still is the usual weighing situation; the
        friction-direction caveat of A.6 is the weigher's to handle). Any other bit excludes it.
    """

    capacity: float = THESIS_CAPACITY
    lift_on: float = 100.0
    lift_off: float = 50.0
    confirm_time: float = 0.3
    short_window: float = 0.3
    low_stroke: float | None = None
    boom_up_velocity: float = 0.01
    settle_time: float = 1.0
    stable_window: float = 1.0
    stable_band: float = 20.0
    max_weigh_time: float = 5.0
    min_samples: int = 20
    empty_threshold: float = 50.0
    dump_bucket_velocity: float = 0.05
    dump_direction: int = 1
    dump_drop: float = 100.0
    dump_drop_fraction: float = 0.1
    dump_confirm: float = 0.2
    dump_min_time: float = 0.5
    dump_settle_time: float = 0.7
    dump_settle_band: float = 40.0
    dump_timeout: float = 15.0
    residual_threshold: float = 50.0
    zero_tolerance: float = 20.0
    zero_every_lifts: int = 50
    zero_every_time: float = 1800.0
    truck_pause: float = 120.0
    truck_target: float | None = None
    job_target: float | None = None
    overload_tolerance: float = 50.0
    velocity_window: float = 0.2
    accept_flags: int = int(SampleFlag.STANDSTILL)

    #: fields in kg that scale with the capacity in :meth:`for_capacity`
    _KG_FIELDS: ClassVar[tuple[str, ...]] = (
        "lift_on", "lift_off", "stable_band", "empty_threshold", "dump_drop", "dump_settle_band",
        "residual_threshold", "zero_tolerance", "overload_tolerance")

    @classmethod
    def for_capacity(cls, capacity: float, **overrides) -> LogicConfig:
        """Defaults scaled to another machine: every kg threshold × capacity / 2000 kg.

        Parameters
        ----------
        capacity : float
            Maximum lifting capacity [kg].
        **overrides
            Fields to set explicitly (not scaled).

        Examples
        --------
        >>> c = LogicConfig.for_capacity(5000.0)
        >>> c.stable_band, c.lift_on, c.settle_time
        (50.0, 250.0, 1.0)
        """
        k = float(capacity) / THESIS_CAPACITY
        base = cls()
        vals = {f: getattr(base, f) * k for f in cls._KG_FIELDS}
        vals.update(overrides)
        return cls(capacity=float(capacity), **vals)

    @classmethod
    def for_machine(cls, lm, **overrides) -> LogicConfig:
        """Defaults for a machine description: :meth:`for_capacity` with its capacity, the
        ``dump_direction`` of its tool cylinder from the kinematics, and ``low_stroke`` (the
        digging / pile pose) at :data:`LOW_POSE_FRACTION` of the boom cylinder's stroke range when
        the boom cylinder extends to raise the boom.

        Dumping turns the tool nose-down, i.e. φ_4 grows (the frames' +y axis, DESIGN §4); the
        tool function's stroke then grows where ∂stroke/∂φ_4 > 0 (a front loader's bucket
        cylinder extends) and shrinks where it is negative (a Z-bar's tilt cylinder retracts).

        Parameters
        ----------
        lm : dynweisys.model.LoaderModel
        **overrides
            Fields to set explicitly.
        """
        spec = lm.spec
        tool = spec.functions[1] if len(spec.functions) > 1 else None
        extra = {}
        boom = spec.functions[0]
        (lo1, hi1), (lo2, hi2) = lm.limits[spec.j1], lm.limits[spec.j2]
        q_mid = lm.solve(0.5 * (lo1 + hi1), 0.5 * (lo2 + hi2), check_limits=False)
        levers = lm.function_levers(q_mid)  # rows J1, J2; columns the functions
        d_boom = float(levers[0, list(lm.functions).index(boom)])
        if d_boom < 0 and "low_stroke" not in overrides:  # the boom cylinder extends to raise (φ_BM < 0)
            cyl = spec.cylinders_of(boom)[0]
            extra["low_stroke"] = cyl.stroke_min + LOW_POSE_FRACTION * (cyl.stroke_max - cyl.stroke_min)
        if tool is not None and "dump_direction" not in overrides:
            d = float(levers[1, list(lm.functions).index(tool)])
            if d != 0.0 and math.isfinite(d):
                extra["dump_direction"] = 1 if d > 0 else -1
        cap = float(spec.capacity)
        if math.isfinite(cap) and cap > 0:
            return cls.for_capacity(cap, **extra, **overrides)
        return cls(**extra, **overrides)


# ------------------------------------------------------------------------------------ events
@dataclass
class Event:
    """Base of all events; ``t`` is the time of the sample that produced it [s]."""

    t: float
    kind: ClassVar[str] = "Event"

    def to_dict(self) -> dict[str, Any]:
        """``{"kind": ..., "t": ..., <fields>}`` (JSON-serialisable)."""
        return {"kind": self.kind, **{k: _plain(v) for k, v in asdict(self).items()}}


@dataclass
class LiftStarted(Event):
    """A lift began at ``t_lift_off`` [s], detected by rule ``by`` ("payload" or "boom")."""

    lift: int = 0
    t_lift_off: float = math.nan
    by: str = "payload"
    kind: ClassVar[str] = "LiftStarted"


@dataclass
class LiftWeighed(Event):
    """The stable reading of a lift: net ``value`` [kg], ``quality``, robust ``spread`` [kg]."""

    lift: int = 0
    value: float = math.nan
    quality: str = "good"
    spread: float = math.nan
    n_valid: int = 0
    empty: bool = False
    kind: ClassVar[str] = "LiftWeighed"


@dataclass
class Dumped(Event):
    """A full dump: ``amount`` [kg] added to truck ``truck``; ``residual`` [kg] left (< threshold)."""

    lift: int = 0
    amount: float = math.nan
    residual: float = math.nan
    truck: int = 0
    truck_total: float = math.nan
    job_total: float = math.nan
    kind: ClassVar[str] = "Dumped"


@dataclass
class PartialDump(Dumped):
    """A partial dump: ``amount`` [kg] counted, ``residual`` [kg] stays in the bucket."""

    kind: ClassVar[str] = "PartialDump"


@dataclass
class SetDown(Event):
    """The lift ended on the ground; ``value`` [kg] was the last reading; ``billed`` [kg] total dumped."""

    lift: int = 0
    value: float = math.nan
    billed: float = 0.0
    kind: ClassVar[str] = "SetDown"


@dataclass
class TruckDone(Event):
    """Truck ``truck`` closed (``reason``: "new_truck", "pause", "end") with ``total`` [kg]."""

    truck: int = 0
    name: str = ""
    total: float = 0.0
    n_dumps: int = 0
    reason: str = "new_truck"
    kind: ClassVar[str] = "TruckDone"


@dataclass
class Overload(Event):
    """Target warning: ``scope`` "truck"/"job", ``level`` "would_exceed"/"target_reached"/"exceeded"."""

    scope: str = "truck"
    level: str = "exceeded"
    total: float = math.nan
    target: float = math.nan
    excess: float = math.nan
    kind: ClassVar[str] = "Overload"


@dataclass
class CheckZero(Event):
    """Reminder to check the zero: ``reason`` "drift" (with the empty ``reading`` [kg]), "lifts", "time"."""

    reason: str = "drift"
    reading: float = math.nan
    kind: ClassVar[str] = "CheckZero"


@dataclass
class Zeroed(Event):
    """The tare was set to ``tare`` [kg] (gross reading of the empty tool)."""

    tare: float = 0.0
    kind: ClassVar[str] = "Zeroed"


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


def events_to_dicts(events) -> list[dict[str, Any]]:
    """Events as a list of dicts (``kind``, ``t`` and the event's fields)."""
    return [e.to_dict() for e in events]


def events_to_json(events, path: str | Path | None = None) -> str:
    """Events as JSON (NaN written as ``null``); also written to ``path`` when given."""
    text = json.dumps([_nan_to_none(d) for d in events_to_dicts(events)], indent=2)
    if path is not None:
        Path(path).write_text(text)
    return text


def events_to_csv(events, path: str | Path | None = None) -> str:
    """Events as CSV, one row per event, the union of all fields as columns."""
    rows = events_to_dicts(events)
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    return _write_csv(rows, cols, path)


def _nan_to_none(obj):
    if isinstance(obj, float) and math.isnan(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


def _write_csv(rows, cols, path) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if (isinstance(v, float) and math.isnan(v)) else v) for k, v in r.items()})
    text = buf.getvalue()
    if path is not None:
        Path(path).write_text(text)
    return text


# ----------------------------------------------------------------------------------- records
@dataclass
class LiftRecord:
    """One lift: times [s], the weighed net value [kg] and what became of it.

    ``outcome``: "dumped" (full dump ended it), "set_down" (put down, partly dumped or not),
    "aborted" (set down before it could be weighed), "open" (still lifted at the end).
    ``t_release``: when the reading began to fall in the first billed dump or in the set-down:
    the first sample of the confirmed drop less one ``short_window`` (the reach of the running
    median the detector looks at). The readings from ``t_lift_off`` up to it are the lifted
    load's. NaN while no dump or set-down has happened.
    """

    index: int
    truck: int
    t_lift_off: float
    by: str = "payload"
    t_weighed: float = math.nan
    value: float = math.nan
    quality: str = ""
    spread: float = math.nan
    n_valid: int = 0
    empty: bool = False
    t_end: float = math.nan
    billed: float = 0.0
    n_dumps: int = 0
    residual: float = math.nan
    outcome: str = "open"
    subtract: bool = False
    t_release: float = math.nan


@dataclass
class TruckRecord:
    """One truck (or trailer): accumulated ``total`` [kg] from ``n_dumps`` dumps."""

    index: int
    name: str
    target: float | None = None
    total: float = 0.0
    n_dumps: int = 0
    t_first: float = math.nan
    t_last: float = math.nan
    status: str = "open"
    warned: list[str] = field(default_factory=list)


@dataclass
class Totals:
    """Totals report of a job.

    Attributes
    ----------
    job : str
        Job name.
    job_target : float or None
        Job target [kg].
    job_total : float
        Sum of all dumped amounts [kg].
    n_lifts, n_empty_lifts, n_dumps, n_partial_dumps, n_set_down
        Loaded lifts weighed, empty lifts, full dumps, partial dumps, loaded lifts set down with
        material still in the bucket.
    tare : float
        Current tare [kg].
    trucks : list of TruckRecord
    lifts : list of LiftRecord
    warnings : list of str
        One line per Overload / CheckZero event and per poor-quality reading.
    """

    job: str
    job_target: float | None
    job_total: float
    n_lifts: int
    n_empty_lifts: int
    n_dumps: int
    n_partial_dumps: int
    n_set_down: int
    tare: float
    trucks: list[TruckRecord]
    lifts: list[LiftRecord]
    warnings: list[str]

    def to_dict(self) -> dict[str, Any]:
        """Nested dict (JSON-serialisable; NaN stays NaN, see :meth:`to_json`)."""
        return asdict(self)

    def to_json(self, path: str | Path | None = None) -> str:
        """JSON text (NaN → null); written to ``path`` when given."""
        text = json.dumps(_nan_to_none(self.to_dict()), indent=2)
        if path is not None:
            Path(path).write_text(text)
        return text

    def to_csv(self, path: str | Path | None = None, table: str = "lifts") -> str:
        """CSV of one table: ``"lifts"`` (one row per lift), ``"trucks"`` or ``"summary"``.

        Returns the text; writes it to ``path`` when given. Empty cells for NaN.
        """
        if table == "lifts":
            cols = [f.name for f in fields(LiftRecord)]
            rows = [asdict(r) for r in self.lifts]
        elif table == "trucks":
            cols = [f.name for f in fields(TruckRecord) if f.name != "warned"]
            rows = [asdict(r) for r in self.trucks]
        elif table == "summary":
            d = self.to_dict()
            rows = [{"quantity": k, "value": d[k]} for k in
                    ("job", "job_target", "job_total", "n_lifts", "n_empty_lifts", "n_dumps",
                     "n_partial_dumps", "n_set_down", "tare")]
            rows.append({"quantity": "n_trucks", "value": len(self.trucks)})
            rows.append({"quantity": "n_warnings", "value": len(self.warnings)})
            cols = ["quantity", "value"]
        else:
            raise ValueError(f"unknown table {table!r}; use 'lifts', 'trucks' or 'summary'")
        return _write_csv(rows, cols, path)

    def truck_rows(self) -> list[dict[str, Any]]:
        """Per-truck rows (for :func:`dynweisys.report.markdown_table`)."""
        return [{"truck": r.index, "name": r.name, "dumps": r.n_dumps, "total_kg": round(r.total, 1),
                 "target_kg": r.target, "status": r.status} for r in self.trucks]


# ------------------------------------------------------------------------------ state machine
_GROUND, _LIFTED, _DUMPING = "ground", "lifted", "dumping"


class _Rate:
    """Velocity of a stroke from its samples over a short window [m/s]."""

    def __init__(self, window: float) -> None:
        self.window = window
        self._q: deque[tuple[float, float]] = deque()

    def update(self, t: float, s: float) -> float:
        if math.isfinite(s):
            self._q.append((t, s))
        while self._q and self._q[0][0] < t - self.window:
            self._q.popleft()
        if len(self._q) < 2 or self._q[-1][0] <= self._q[0][0]:
            return math.nan
        (t0, s0), (t1, s1) = self._q[0], self._q[-1]
        return (s1 - s0) / (t1 - t0)


class WeighingLogic:
    """Streaming weighing logic (rules in the module docstring).

    Parameters
    ----------
    config : LogicConfig, optional
        Thresholds (defaults for a 2000-kg loader).
    tare : float
        Initial tare [kg] (gross reading of the empty tool).
    job : str
        Job name.
    **overrides
        Fields of :class:`LogicConfig` to override, e.g. ``truck_target=6000.0``.

    Attributes
    ----------
    events : list of Event
        Everything emitted so far.
    state : str
        "ground", "lifted" or "dumping".

    Examples
    --------
    >>> logic = WeighingLogic(truck_target=1500.0)
    >>> evs = []
    >>> for i in range(1200):
    ...     t = i * 0.01
    ...     evs += logic.update(t, 900.0 if 1 < t < 6 else 0.0)
    >>> evs += logic.finish(12.0)
    >>> [e.kind for e in evs]
    ['LiftStarted', 'LiftWeighed', 'Dumped', 'TruckDone']
    >>> logic.totals().job_total
    900.0
    """

    def __init__(self, config: LogicConfig | None = None, tare: float = 0.0, job: str = "job",
                 **overrides) -> None:
        cfg = config or LogicConfig()
        if overrides:
            cfg = LogicConfig(**{**asdict(cfg), **overrides})
        self.config = cfg
        self.tare = float(tare)
        self.job = job
        self.job_target = cfg.job_target
        self.job_total = 0.0
        self._job_warned: list[str] = []
        self.events: list[Event] = []
        self.lifts: list[LiftRecord] = []
        self.trucks: list[TruckRecord] = [TruckRecord(0, "truck 1", cfg.truck_target)]
        self.state = _GROUND
        self._short = RunningMedian(cfg.short_window)
        self._stable = RunningMedian(cfg.stable_window)
        self._settle = RunningMedian(cfg.dump_settle_time)
        self._cm = ContinuousMedian()
        self._boom_rate = _Rate(cfg.velocity_window)
        self._bucket_rate = _Rate(cfg.velocity_window)
        self._t = math.nan
        self._pending: float | None = None  # start time of a pending condition
        self._pend_buf: list[tuple[float, float, bool]] = []
        self._pend_by = ""
        self._armed = False
        self._lift: LiftRecord | None = None
        self._t_seg = math.nan  # start of the current value segment (lift-off or dump end)
        self._n_seg = 0  # all samples in the segment
        self._weighed = False
        self._ref = math.nan  # gross value of the lift before a drop
        self._dump_t0 = math.nan
        self._dump_v = math.nan
        self._dump_tipped = False
        self._ms_hist: deque[tuple[float, float]] = deque()
        self._bucket_seen = False
        self._t_zero = math.nan
        self._lifts_since_zero = 0
        self._reminded: set[str] = set()
        self._last_empty = math.nan  # gross
        self._subtract_next = False

    # ------------------------------------------------------------------ public actions
    @property
    def truck(self) -> TruckRecord:
        """The current truck."""
        return self.trucks[-1]

    def new_truck(self, t: float | None = None, name: str | None = None,
                  target: float | None = ..., reason: str = "new_truck") -> list[Event]:
        """Close the current truck (if anything was dumped into it) and start the next one.

        Parameters
        ----------
        t : float, optional
            Time [s] (default: the last sample's).
        name : str, optional
            Name of the new truck.
        target : float or None, optional
            Its target [kg] (default: ``config.truck_target``).

        Returns
        -------
        list of Event
            A :class:`TruckDone` when a truck was closed.
        """
        out = self._close_truck(self._t if t is None else float(t), name, target, reason)
        self.events += out
        return out

    def _close_truck(self, t, name, target, reason) -> list[Event]:
        tgt = self.config.truck_target if target is ... else target
        cur = self.truck
        if cur.n_dumps == 0:
            cur.name = name or cur.name
            cur.target = tgt
            return []
        cur.status = "done"
        ev = TruckDone(t, cur.index, cur.name, cur.total, cur.n_dumps, reason)
        k = len(self.trucks)
        self.trucks.append(TruckRecord(k, name or f"truck {k + 1}", tgt))
        if self._lift is not None:
            self._lift.truck = k
        return [ev]

    def new_job(self, name: str, target: float | None = ..., t: float | None = None) -> list[Event]:
        """Close the current truck and start a new job (totals restart; lifts are kept)."""
        out = self.new_truck(t)
        self.job = name
        self.job_target = self.config.job_target if target is ... else target
        self.job_total = 0.0
        self._job_warned = []
        return out

    def subtract_next(self, t: float | None = None) -> list[Event]:
        """Subtract mode: the current lift (or, on the ground, the next one) takes material back
        *out of* the truck; its dumped amounts are subtracted from the truck and job totals
        (correcting an overload, thesis 6: "accumulates or subtracts the payload").

        Returns
        -------
        list of Event
            Always empty (the effect shows in the later :class:`Dumped` with a negative amount).
        """
        if self._lift is not None:
            self._lift.subtract = True
        else:
            self._subtract_next = True
        return []

    def zero(self, t: float | None = None, value: float | None = None) -> list[Event]:
        """Set the tare (zero the empty bucket or tool).

        Parameters
        ----------
        t : float, optional
            Time [s].
        value : float, optional
            Gross reading of the empty tool [kg]. Default: the continuous median of the current
            (empty) lift, else the last empty reading (empty lift or residual after a full dump).

        Raises
        ------
        ValueError
            If no value is given and no empty reading is available.
        """
        t = self._t if t is None else float(t)
        if value is None:
            if self.state == _LIFTED and self._cm.n:
                value = self._cm.value
            elif math.isfinite(self._last_empty):
                value = self._last_empty
            else:
                raise ValueError("zero(): no empty reading yet; lift the empty tool or pass value=")
        self.tare = float(value)
        self._t_zero = t
        self._lifts_since_zero = 0
        self._reminded.clear()
        ev: list[Event] = [Zeroed(t, self.tare)]
        self.events += ev
        return ev

    # ----------------------------------------------------------------------- streaming
    def update(self, t: float, m: float, flag: int = 0, boom_stroke: float = math.nan,
               boom_velocity: float = math.nan, bucket_stroke: float = math.nan) -> list[Event]:
        """Process one sample.

        Parameters
        ----------
        t : float
            Time [s] (non-decreasing).
        m : float
            Gross payload from the weigher [kg] (NaN where not determinable).
        flag : int
            :class:`~dynweisys.flags.SampleFlag` of the sample (bits outside
            ``config.accept_flags`` exclude the reading).
        boom_stroke : float, optional
            Boom cylinder stroke [m].
        boom_velocity : float, optional
            Boom stroke velocity [m/s] (derived from ``boom_stroke`` when NaN).
        bucket_stroke : float, optional
            Bucket/tool cylinder stroke [m].

        Returns
        -------
        list of Event
            Events produced by this sample (usually empty).
        """
        c = self.config
        t = float(t)
        m = float(m)
        if math.isnan(self._t_zero):
            self._t_zero = t
        self._t = t
        valid = (int(flag) & ~c.accept_flags) == 0 and math.isfinite(m)
        ms_g = self._short.update(t, m, valid)
        self._stable.update(t, m, valid)
        ms = ms_g - self.tare  # net short median (NaN if none)
        vb = self._boom_rate.update(t, boom_stroke)
        if math.isfinite(boom_velocity):
            vb = float(boom_velocity)
        vk = self._bucket_rate.update(t, bucket_stroke)
        if math.isfinite(bucket_stroke):
            self._bucket_seen = True
        boom_known = c.low_stroke is not None and math.isfinite(boom_stroke)
        boom_low = boom_known and boom_stroke < c.low_stroke
        tipping = math.isfinite(vk) and c.dump_direction * vk > c.dump_bucket_velocity
        out: list[Event] = []

        if self.state == _GROUND:
            self._step_ground(t, m, valid, ms, boom_known, boom_low, vb, out)
        elif self.state == _LIFTED:
            self._step_lifted(t, m, valid, ms, boom_known, boom_low, tipping, out)
        else:
            self._step_dumping(t, m, valid, ms, boom_known, boom_low, tipping, out)

        # truck pause, zero-check timer
        tr = self.truck
        if (c.truck_pause > 0 and tr.n_dumps and self.state != _DUMPING
                and t - tr.t_last >= c.truck_pause):
            out += self._close_truck(t, None, ..., "pause")
        if c.zero_every_time > 0 and t - self._t_zero >= c.zero_every_time and "time" not in self._reminded:
            self._reminded.add("time")
            out.append(CheckZero(t, "time"))
        self.events += out
        return out

    def finish(self, t: float | None = None) -> list[Event]:
        """End of the data: close an open lift (outcome "open") and the current truck."""
        t = self._t if t is None else float(t)
        if self._lift is not None:
            self._lift.t_end = t
            self._lift.outcome = "open"
        out: list[Event] = []
        if self.truck.n_dumps:
            self.truck.status = "done"
            out.append(TruckDone(t, self.truck.index, self.truck.name, self.truck.total,
                                 self.truck.n_dumps, "end"))
        self.events += out
        return out

    def run(self, t, m, flags=None, *, boom_stroke=None, boom_velocity=None, bucket_stroke=None,
            actions=(), finish: bool = True) -> list[Event]:
        """Batch form: feed whole arrays through :meth:`update`.

        Parameters
        ----------
        t, m : array_like (n,)
            Time [s] and gross payload [kg].
        flags : array_like of int (n,), optional
        boom_stroke, boom_velocity, bucket_stroke : array_like (n,), optional
            Motion hints [m], [m/s], [m].
        actions : sequence of (float, str, dict)
            Operator actions ``(time, name, kwargs)`` with ``name`` one of "new_truck",
            "new_job", "zero", "subtract_next"; applied before the first sample at or after
            ``time``.
        finish : bool
            Call :meth:`finish` after the last sample.

        Returns
        -------
        list of Event
            The events of this run, in order. The state after each sample is kept in
            ``self.trace`` (n,): "ground", "lifted", "dropping" (a dump or set-down not yet
            confirmed) or "dumping".
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        n = t.size

        def arr(x, fill):
            if x is None:
                return np.full(n, fill)
            a = np.asarray(x, dtype=float).reshape(-1)
            if a.size != n:
                raise ValueError(f"an input has {a.size} samples, t has {n}")
            return a

        m = arr(m, math.nan)
        fl = np.zeros(n, dtype=np.int64) if flags is None else np.asarray(flags).reshape(-1).astype(np.int64)
        if fl.size != n:
            raise ValueError(f"flags has {fl.size} samples, t has {n}")
        bs, bv, ks = arr(boom_stroke, math.nan), arr(boom_velocity, math.nan), arr(bucket_stroke, math.nan)
        acts = sorted(actions, key=lambda a: a[0])
        for a in acts:
            if a[1] not in ("new_truck", "new_job", "zero", "subtract_next"):
                raise ValueError(f"unknown action {a[1]!r}; use 'new_truck', 'new_job', 'zero' "
                                 "or 'subtract_next'")
        start = len(self.events)
        k = 0
        trace = np.empty(n, dtype="<U8")
        for i in range(n):
            while k < len(acts) and acts[k][0] <= t[i]:
                at, name, kw = acts[k][0], acts[k][1], dict(acts[k][2] if len(acts[k]) > 2 else {})
                if name == "new_job":
                    self.new_job(kw.pop("name", "job"), t=at, **kw)
                else:
                    getattr(self, name)(t=at, **kw)
                k += 1
            self.update(t[i], m[i], int(fl[i]), bs[i], bv[i], ks[i])
            trace[i] = ("dropping" if self.state == _LIFTED and self._pend_by in ("dump", "down")
                        else self.state)
        self.trace = trace
        if finish:
            self.finish()
        return self.events[start:]

    def totals(self) -> Totals:
        """The totals report so far."""
        warnings = []
        for e in self.events:
            if isinstance(e, Overload):
                warnings.append(f"t={e.t:.2f} s: {e.scope} {e.level}: total {e.total:.1f} kg, "
                                f"target {e.target:.1f} kg")
            elif isinstance(e, CheckZero):
                extra = f" (empty reading {e.reading:.1f} kg)" if e.reason == "drift" else ""
                warnings.append(f"t={e.t:.2f} s: check zero: {e.reason}{extra}")
        for r in self.lifts:
            if r.quality == "poor":
                warnings.append(f"lift {r.index}: poor reading quality")
        loaded = [r for r in self.lifts if not r.empty and r.quality]
        return Totals(
            job=self.job, job_target=self.job_target, job_total=self.job_total,
            n_lifts=len(loaded), n_empty_lifts=sum(r.empty for r in self.lifts),
            n_dumps=sum(isinstance(e, Dumped) and not isinstance(e, PartialDump) for e in self.events),
            n_partial_dumps=sum(isinstance(e, PartialDump) for e in self.events),
            n_set_down=sum(r.outcome == "set_down" and not r.empty for r in self.lifts),
            tare=self.tare, trucks=[TruckRecord(**asdict(r)) for r in self.trucks],
            lifts=[LiftRecord(**asdict(r)) for r in self.lifts], warnings=warnings,
        )

    # -------------------------------------------------------------------------- states
    def _step_ground(self, t, m, valid, ms, boom_known, boom_low, vb, out):
        c = self.config
        if boom_low:
            self._armed = True
        # at the low pose the reading is not trusted for lift-off (digging, bucket on the pile)
        cond_p = math.isfinite(ms) and ms > c.lift_on and not boom_low
        cond_b = (boom_known and self._armed and not boom_low and math.isfinite(vb)
                  and vb > c.boom_up_velocity)
        if not (cond_p or cond_b):
            self._pending = None
            self._pend_buf = []
            return
        if self._pending is None:
            self._pending = t
            self._pend_buf = []
        self._pend_buf.append((t, m, valid))
        if cond_b or t - self._pending >= c.confirm_time:
            self._start_lift(self._pending, "boom" if cond_b else "payload", out)

    def _start_lift(self, t0, by, out):
        k = len(self.lifts)
        self._lift = LiftRecord(k, self.truck.index, t0, by, subtract=self._subtract_next)
        self._subtract_next = False
        self.lifts.append(self._lift)
        self.state = _LIFTED
        self._armed = False
        self._weighed = False
        self._begin_segment(t0)
        for ti, mi, vi in self._pend_buf:
            self._feed(ti, mi, vi)
        self._pending = None
        self._pend_buf = []
        out.append(LiftStarted(self._t, k, t0, by))

    def _begin_segment(self, t0):
        self._cm.reset()
        self._t_seg = t0
        self._n_seg = 0
        self._ref = math.nan

    def _feed(self, t, m, valid):
        self._cm.update(t, m, valid)
        self._n_seg += 1
        if self._cm.n:
            self._ref = self._cm.value

    def _step_lifted(self, t, m, valid, ms, boom_known, boom_low, tipping, out):
        c = self.config
        ref_net = self._ref - self.tare
        loaded = math.isfinite(ref_net) and ref_net >= c.empty_threshold
        drop = max(c.dump_drop, c.dump_drop_fraction * ref_net) if loaded else math.inf
        dropping = loaded and math.isfinite(ms) and ms < ref_net - drop
        dump_cond = loaded and (tipping or dropping)
        down_cond = (not math.isfinite(ms) or ms < c.lift_off) and (boom_low or not boom_known)
        if dump_cond:
            if self._pending is None or self._pend_by != "dump":
                self._pending, self._pend_by, self._pend_buf = t, "dump", []
                self._dump_tipped = False
            self._dump_tipped |= tipping
            self._pend_buf.append((t, m, valid))
            if t - self._pending >= c.dump_confirm:
                if not self._weighed:
                    self._weigh(t, "poor" if t - self._t_seg < c.settle_time else "fair", out)
                self.state = _DUMPING
                self._dump_t0 = self._pending
                self._dump_v = self._ref
                self._settle.reset()
                self._ms_hist.clear()
                for ti, mi, vi in self._pend_buf:
                    self._settle.update(ti, mi, vi)
                self._pending, self._pend_by, self._pend_buf = None, "", []
            return
        if self._pend_by == "dump":  # drop did not persist: the held samples belong to the lift
            for ti, mi, vi in self._pend_buf:
                self._feed(ti, mi, vi)
            self._pending, self._pend_by, self._pend_buf = None, "", []
        if down_cond and not loaded:
            if self._pending is None:
                self._pending, self._pend_by = t, "down"
            if t - self._pending >= c.confirm_time:
                t_release = self._pending
                self._pending, self._pend_by = None, ""
                self._set_down(t, out, t_release)
                return
        elif self._pend_by == "down":
            self._pending, self._pend_by = None, ""
        self._feed(t, m, valid)
        if not self._weighed and self._cm.n >= c.min_samples and t - self._t_seg >= c.settle_time:
            stable = abs(self._stable.value - self._cm.value) <= c.stable_band
            if stable or t - self._t_seg >= c.max_weigh_time:
                self._weigh(t, "good" if stable else "fair", out)

    def _weigh(self, t, quality, out):
        c = self.config
        lift = self._lift
        value = self._cm.value - self.tare
        n_valid = self._cm.n
        frac = n_valid / max(self._n_seg, 1)
        if n_valid < c.min_samples or frac < 0.5 or not math.isfinite(value):
            quality = "poor"
        elif frac < 0.8 and quality == "good":
            quality = "fair"
        spread = (self._cm.quantile(0.75) - self._cm.quantile(0.25)) / 1.349
        empty = bool(math.isfinite(value) and value < c.empty_threshold)
        lift.t_weighed, lift.value, lift.quality = t, value, quality
        lift.spread, lift.n_valid, lift.empty = spread, n_valid, empty
        self._weighed = True
        out.append(LiftWeighed(t, lift.index, value, quality, spread, n_valid, empty))
        if empty:
            self._empty_reading(t, self._cm.value, out)
            return
        self._lifts_since_zero += 1
        if c.zero_every_lifts > 0 and self._lifts_since_zero >= c.zero_every_lifts \
                and "lifts" not in self._reminded:
            self._reminded.add("lifts")
            out.append(CheckZero(t, "lifts", math.nan))
        tr = self.truck
        if tr.target is not None and math.isfinite(value) and not lift.subtract:
            would = tr.total + value
            if would > tr.target + c.overload_tolerance:
                out.append(Overload(t, "truck", "would_exceed", would, tr.target, would - tr.target))

    def _empty_reading(self, t, gross, out):
        self._last_empty = gross
        net = gross - self.tare
        if math.isfinite(net) and abs(net) > self.config.zero_tolerance:
            out.append(CheckZero(t, "drift", net))

    def _set_down(self, t, out, t_release=math.nan):
        lift = self._lift
        lift.t_end = t
        if math.isnan(lift.t_release):
            lift.t_release = max(t_release - self.config.short_window, lift.t_lift_off)
        if not lift.quality:
            lift.outcome = "aborted"
        else:
            lift.outcome = "set_down"
        out.append(SetDown(t, lift.index, self._ref - self.tare, lift.billed))
        self._lift = None
        self.state = _GROUND
        self._pending, self._pend_by, self._pend_buf = None, "", []

    def _step_dumping(self, t, m, valid, ms, boom_known, boom_low, tipping, out):
        c = self.config
        self._dump_tipped |= tipping
        self._settle.update(t, m, valid)
        if math.isfinite(ms):
            self._ms_hist.append((t, ms))
        while self._ms_hist and self._ms_hist[0][0] < t - c.dump_settle_time:
            self._ms_hist.popleft()
        dur = t - self._dump_t0
        settled = (
            dur >= c.dump_min_time and not tipping and len(self._ms_hist) >= 2
            and self._ms_hist[-1][0] - self._ms_hist[0][0] >= 0.9 * c.dump_settle_time
            and max(v for _, v in self._ms_hist) - min(v for _, v in self._ms_hist) <= c.dump_settle_band
            and self._settle.n > 0
        )
        if not settled and dur < c.dump_timeout:
            return
        lift = self._lift
        v_net = self._dump_v - self.tare
        r_gross = self._settle.value
        r_net = r_gross - self.tare
        amount = v_net - r_net
        drop = max(c.dump_drop, c.dump_drop_fraction * v_net)
        if not math.isfinite(amount) or amount < 0.5 * drop:  # no dump: the bucket only moved
            self.state = _LIFTED
            return
        emptied = r_net < c.residual_threshold
        billed = self._dump_tipped or (not self._bucket_seen and not (emptied and boom_low))
        if not billed:
            if emptied:
                self._set_down(t, out, self._dump_t0)
            else:  # the reading changed without tipping: re-weigh
                self.state = _LIFTED
                self._begin_segment(t)
                self._ref = r_gross
            return
        if lift.subtract:  # material taken back out of the truck
            amount = -amount
        tr = self.truck
        tr.total += amount
        tr.n_dumps += 1
        if math.isnan(tr.t_first):
            tr.t_first = t
        tr.t_last = t
        self.job_total += amount
        lift.billed += amount
        lift.n_dumps += 1
        if math.isnan(lift.t_release):
            lift.t_release = max(self._dump_t0 - c.short_window, lift.t_lift_off)
        lift.residual = r_net
        cls = Dumped if emptied else PartialDump
        out.append(cls(t, lift.index, amount, r_net, tr.index, tr.total, self.job_total))
        self._target_checks(t, out)
        if emptied:
            lift.t_end = t
            lift.outcome = "dumped"
            self._empty_reading(t, r_gross, out)
            self._lift = None
            self.state = _GROUND
            self._armed = False
        else:
            self.state = _LIFTED
            self._begin_segment(t)
            self._ref = r_gross

    def _target_checks(self, t, out):
        c = self.config
        for scope, total, target, warned in (
            ("truck", self.truck.total, self.truck.target, self.truck.warned),
            ("job", self.job_total, self.job_target, self._job_warned),
        ):
            if target is None:
                continue
            if total > target + c.overload_tolerance:
                level = "exceeded"
            elif total >= target - c.overload_tolerance:
                level = "target_reached"
            else:
                continue
            if level in warned:
                continue
            warned.append(level)
            out.append(Overload(t, scope, level, total, target, total - target))


def save_job(logic: WeighingLogic, out_dir: str | Path) -> dict[str, Path]:
    """Write a job's results to ``out_dir``: events (CSV, JSON), lifts and trucks (CSV), totals (JSON).

    Returns
    -------
    dict
        ``{"events_csv", "events_json", "lifts_csv", "trucks_csv", "totals_json"}`` → path.
    """
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    tot = logic.totals()
    paths = {"events_csv": d / "events.csv", "events_json": d / "events.json",
             "lifts_csv": d / "lifts.csv", "trucks_csv": d / "trucks.csv", "totals_json": d / "totals.json"}
    events_to_csv(logic.events, paths["events_csv"])
    events_to_json(logic.events, paths["events_json"])
    tot.to_csv(paths["lifts_csv"], table="lifts")
    tot.to_csv(paths["trucks_csv"], table="trucks")
    tot.to_json(paths["totals_json"])
    return paths
