"""Filters on the payload signal: medians from lift-off, running medians, low-pass, 3-s segments.

The payload solver gives one raw estimate per sample (eq. 4.42 / 4.48), which still oscillates
and carries sensor noise (thesis 5.5, 6). Everything here works on that signal: a time vector
``t`` [s], the payload ``m`` [kg] and a validity mask ``valid`` (False where the estimator flagged
the sample or the value is not finite, see :mod:`dynweisys.flags`).

Every filter exists twice, with identical results:

- a *streaming* object with ``update(t, m, valid) -> value`` (one sample at a time, for the
  machine's display), and
- a *batch* function over whole arrays (for the benchmark and the plots).

The batch functions drive the streaming objects, so the two cannot drift apart; the tests check
both against independent references (``numpy.median`` over explicit slices, the closed-form step
response of the low-pass).

Filters
-------
- :class:`ContinuousMedian` / :func:`continuous_median` — median of *all* valid samples since the
  last lift-off, reset at set-down (thesis 5.5, fig. 5.12: "the range for calculating the median
  increases with every sample point and is reset at the time when the load is lifted from the
  ground").
- :class:`RunningMedian` / :func:`running_median` — median over a sliding time window.
- :class:`LowPass` / :func:`low_pass` — first-order low-pass with cut-off frequency ``f_c``
  (thesis 6: "filtering the calculated payload signal with a low-pass filter").
- :class:`SegmentMedians` / :func:`segment_medians` — a lifted phase cut into 3-s segments, the
  median of each (thesis 5.6.2, figs. 5.16/5.17).
- :class:`BandSettling` / :func:`time_to_band` — time after lift-off from which the filtered
  reading stays within ±band of a reference (thesis 5.5, fig. 5.13: ±1 % of the 2000 kg capacity
  is reached ≈1 s after lift-off with IMU, ≥3 s without).

Examples
--------
>>> import numpy as np
>>> t = np.arange(6) * 0.01
>>> m = np.array([100.0, 104.0, np.nan, 96.0, 102.0, 98.0])
>>> continuous_median(t, m)
array([100., 102., 102., 100., 101., 100.])
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = [
    "valid_mask",
    "lift_phases",
    "ContinuousMedian",
    "continuous_median",
    "RunningMedian",
    "running_median",
    "LowPass",
    "low_pass",
    "Segment",
    "SegmentMedians",
    "segment_medians",
    "BandSettling",
    "time_to_band",
    "settling_times",
    "settling_curve",
]

#: Segment length of thesis 5.6.2 [s].
SEGMENT_LENGTH = 3.0


# ----------------------------------------------------------------------------------- helpers
def valid_mask(m, flags=None, valid=None) -> np.ndarray:
    """Valid samples: finite ``m``, no flag set and ``valid`` (when given) True.

    Parameters
    ----------
    m : array_like (n,)
        Payload signal [kg].
    flags : array_like of int (n,), optional
        :class:`dynweisys.flags.SampleFlag` values; non-zero means invalid.
    valid : array_like of bool (n,), optional
        An extra mask.

    Returns
    -------
    ndarray of bool (n,)
    """
    m = np.asarray(m, dtype=float)
    ok = np.isfinite(m)
    if flags is not None:
        ok &= np.asarray(flags).reshape(m.shape) == 0
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool).reshape(m.shape)
    return ok


def lift_phases(lifted) -> list[slice]:
    """Index slices of the contiguous runs where ``lifted`` is True.

    Parameters
    ----------
    lifted : array_like of bool (n,)

    Returns
    -------
    list of slice

    Examples
    --------
    >>> lift_phases([False, True, True, False, True])
    [slice(1, 3, None), slice(4, 5, None)]
    """
    a = np.asarray(lifted, dtype=bool).astype(np.int8)
    d = np.diff(np.concatenate([[0], a, [0]]))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)
    return [slice(int(s), int(e)) for s, e in zip(starts, stops, strict=True)]


def _is_valid(m: float, valid: bool) -> bool:
    return bool(valid) and math.isfinite(m)


def _median_sorted(s: list[float]) -> float:
    """Median of a sorted list (mean of the two middle values for an even count, as numpy)."""
    n = len(s)
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return s[k]
    return (s[k - 1] + s[k]) / 2.0


def _arrays(t, m, valid, lifted):
    t = np.asarray(t, dtype=float).reshape(-1)
    m = np.asarray(m, dtype=float).reshape(-1)
    if m.size != t.size:
        raise ValueError(f"m has {m.size} samples, t has {t.size}")
    v = np.ones(t.size, bool) if valid is None else np.asarray(valid, dtype=bool).reshape(-1)
    if v.size != t.size:
        raise ValueError(f"valid has {v.size} samples, t has {t.size}")
    lf = np.ones(t.size, bool) if lifted is None else np.asarray(lifted, dtype=bool).reshape(-1)
    if lf.size != t.size:
        raise ValueError(f"lifted has {lf.size} samples, t has {t.size}")
    return t, m, v, lf


# -------------------------------------------------------------------------- continuous median
class ContinuousMedian:
    """Median of all valid samples since the last lift-off (thesis 5.5, fig. 5.12).

    The window grows with every sample while the load is lifted and is cleared at set-down
    (``lifted=False``) or by :meth:`reset`. Samples are kept in a sorted list (insertion
    O(log n) search + O(n) move; a 60-s lift at 100 Hz holds 6000 values).

    Examples
    --------
    >>> f = ContinuousMedian()
    >>> [f.update(0.01 * i, x) for i, x in enumerate([3.0, 1.0, 2.0])]
    [3.0, 2.0, 2.0]
    >>> f.update(0.03, 5.0, lifted=False)  # set-down: reset, no value
    nan
    """

    def __init__(self) -> None:
        self._sorted: list[float] = []
        self.t_start = math.nan  #: time of the first sample of the current lift [s]

    def reset(self) -> None:
        """Forget all samples (call at lift-off or set-down)."""
        self._sorted.clear()
        self.t_start = math.nan

    @property
    def n(self) -> int:
        """Number of valid samples in the current window."""
        return len(self._sorted)

    @property
    def value(self) -> float:
        """Current median [kg] (NaN before the first valid sample)."""
        return _median_sorted(self._sorted)

    def quantile(self, q: float) -> float:
        """Empirical quantile ``q`` in [0, 1] of the window (linear interpolation as numpy)."""
        if not self._sorted:
            return math.nan
        return float(np.quantile(self._sorted, q))

    def update(self, t: float, m: float, valid: bool = True, lifted: bool = True) -> float:
        """Add one sample; return the median since lift-off [kg].

        Parameters
        ----------
        t : float
            Sample time [s].
        m : float
            Payload reading [kg].
        valid : bool
            False for flagged samples (they are skipped; the output holds).
        lifted : bool
            False while the load is on the ground: the window is cleared, the output is NaN.
        """
        if not lifted:
            self.reset()
            return math.nan
        if math.isnan(self.t_start):
            self.t_start = float(t)
        if _is_valid(m, valid):
            bisect.insort(self._sorted, float(m))
        return self.value


def continuous_median(t, m, valid=None, lifted=None) -> np.ndarray:
    """Batch form of :class:`ContinuousMedian`.

    Parameters
    ----------
    t : array_like (n,)
        Time [s].
    m : array_like (n,)
        Payload [kg].
    valid : array_like of bool (n,), optional
        Validity (default: all; non-finite ``m`` is always invalid).
    lifted : array_like of bool (n,), optional
        Lifted phases; the median restarts at each rising edge (default: one phase).

    Returns
    -------
    ndarray (n,)
        Median of the valid samples from the start of the current lifted phase up to and
        including each sample [kg]; NaN outside lifted phases and before the first valid sample.
    """
    t, m, v, lf = _arrays(t, m, valid, lifted)
    f = ContinuousMedian()
    return np.array([f.update(ti, mi, vi, li) for ti, mi, vi, li in zip(t, m, v, lf, strict=True)])


# ----------------------------------------------------------------------------- running median
class RunningMedian:
    """Median over the sliding time window ``(t - window, t]``.

    Parameters
    ----------
    window : float
        Window length [s] (> 0).
    min_samples : int
        Fewer valid samples in the window give NaN.

    Examples
    --------
    >>> f = RunningMedian(window=0.025)
    >>> [f.update(0.01 * i, x) for i, x in enumerate([1.0, 9.0, 2.0, 3.0])]
    [1.0, 5.0, 2.0, 3.0]
    """

    def __init__(self, window: float, min_samples: int = 1) -> None:
        if not window > 0:
            raise ValueError(f"window must be > 0 s, got {window!r}")
        self.window = float(window)
        self.min_samples = int(min_samples)
        self._fifo: deque[tuple[float, float]] = deque()
        self._sorted: list[float] = []

    def reset(self) -> None:
        """Forget all samples."""
        self._fifo.clear()
        self._sorted.clear()

    @property
    def n(self) -> int:
        """Valid samples in the window."""
        return len(self._sorted)

    @property
    def value(self) -> float:
        """Current median [kg] (NaN with fewer than ``min_samples`` samples)."""
        return _median_sorted(self._sorted) if len(self._sorted) >= self.min_samples else math.nan

    def values(self) -> list[float]:
        """The valid samples in the window, sorted."""
        return list(self._sorted)

    def update(self, t: float, m: float, valid: bool = True) -> float:
        """Add one sample at time ``t`` [s]; return the window median [kg]."""
        t = float(t)
        if _is_valid(m, valid):
            self._fifo.append((t, float(m)))
            bisect.insort(self._sorted, float(m))
        t_old = t - self.window
        while self._fifo and self._fifo[0][0] <= t_old:
            _, x = self._fifo.popleft()
            del self._sorted[bisect.bisect_left(self._sorted, x)]
        return self.value


def running_median(t, m, window: float, valid=None, min_samples: int = 1) -> np.ndarray:
    """Batch form of :class:`RunningMedian` (window ``(t_i - window, t_i]`` [s])."""
    t, m, v, _ = _arrays(t, m, valid, None)
    f = RunningMedian(window, min_samples=min_samples)
    return np.array([f.update(ti, mi, vi) for ti, mi, vi in zip(t, m, v, strict=True)])


# ----------------------------------------------------------------------------------- low-pass
class LowPass:
    """First-order low-pass, exact for a piecewise-constant input: y += (1 − e^(−Δt/τ))(x − y).

    Parameters
    ----------
    cutoff : float
        Cut-off (−3 dB) frequency f_c [Hz]; τ = 1 / (2π f_c).

    Notes
    -----
    The first valid sample initialises the output (no start-up ramp from zero). Invalid samples
    do not change the state; the output holds (NaN before the first valid sample). The time
    step is taken from the last valid sample, so gaps are bridged with the true elapsed time.

    Examples
    --------
    >>> f = LowPass(cutoff=1.0)
    >>> round(f.update(0.0, 0.0), 6), round(f.update(1 / (2 * np.pi), 1.0), 6)  # one τ later
    (0.0, 0.632121)
    """

    def __init__(self, cutoff: float) -> None:
        if not cutoff > 0:
            raise ValueError(f"cutoff must be > 0 Hz, got {cutoff!r}")
        self.cutoff = float(cutoff)
        self.tau = 1.0 / (2.0 * math.pi * self.cutoff)
        self.reset()

    def reset(self) -> None:
        """Forget the state."""
        self._y = math.nan
        self._t = math.nan

    @property
    def value(self) -> float:
        """Current output [kg]."""
        return self._y

    def update(self, t: float, m: float, valid: bool = True) -> float:
        """Add one sample; return the filtered value [kg]."""
        if _is_valid(m, valid):
            if math.isnan(self._y):
                self._y = float(m)
            else:
                dt = max(float(t) - self._t, 0.0)
                self._y += -math.expm1(-dt / self.tau) * (float(m) - self._y)
            self._t = float(t)
        return self._y


def low_pass(t, m, cutoff: float, valid=None) -> np.ndarray:
    """Batch form of :class:`LowPass` (cut-off ``cutoff`` [Hz])."""
    t, m, v, _ = _arrays(t, m, valid, None)
    f = LowPass(cutoff)
    return np.array([f.update(ti, mi, vi) for ti, mi, vi in zip(t, m, v, strict=True)])


# --------------------------------------------------------------------------- segment medians
@dataclass(frozen=True)
class Segment:
    """One segment of a lifted phase (thesis 5.6.2).

    Attributes
    ----------
    t_start, t_end : float
        Segment bounds [s]: samples with ``t_start <= t < t_end``.
    median : float
        Median of the valid samples [kg] (NaN if too few).
    n_valid, n_total : int
        Valid and all samples in the segment.
    lift : int
        Index of the lifted phase (0-based).
    """

    t_start: float
    t_end: float
    median: float
    n_valid: int
    n_total: int
    lift: int


class SegmentMedians:
    """Split each lifted phase into segments of ``length`` seconds; the median of each.

    A segment starts at lift-off and then every ``length`` seconds; it is complete when a sample
    at or after its end time arrives (or the phase ends and ``keep_partial`` is True).

    Parameters
    ----------
    length : float
        Segment length [s] (thesis: 3 s).
    min_valid_fraction : float
        A segment with fewer valid samples than this fraction of its samples gets a NaN median.
    keep_partial : bool
        Keep the shorter last segment of a phase (default False: the thesis uses whole 3-s
        segments only).

    Attributes
    ----------
    segments : list of Segment
        All completed segments so far.

    Notes
    -----
    :meth:`update` returns the median of the segment completed by this sample, else NaN.
    """

    def __init__(self, length: float = SEGMENT_LENGTH, min_valid_fraction: float = 0.5,
                 keep_partial: bool = False) -> None:
        if not length > 0:
            raise ValueError(f"length must be > 0 s, got {length!r}")
        self.length = float(length)
        self.min_valid_fraction = float(min_valid_fraction)
        self.keep_partial = bool(keep_partial)
        self.segments: list[Segment] = []
        self._lift = -1
        self._in_phase = False
        self._t0 = math.nan
        self._vals: list[float] = []
        self._n = 0

    def _close(self, t_end: float) -> float:
        n_valid = len(self._vals)
        ok = self._n > 0 and n_valid >= self.min_valid_fraction * self._n and n_valid > 0
        med = float(np.median(self._vals)) if ok else math.nan
        self.segments.append(Segment(self._t0, t_end, med, n_valid, self._n, self._lift))
        self._vals = []
        self._n = 0
        return med

    def _end_phase(self, t_end: float) -> float:
        out = math.nan
        if self._in_phase and self._n and self.keep_partial:
            out = self._close(t_end)
        self._in_phase = False
        self._vals = []
        self._n = 0
        return out

    def finish(self, t_end: float | None = None) -> float:
        """End the current phase (keeps a partial segment if ``keep_partial``)."""
        return self._end_phase(self._t0 + self.length if t_end is None else float(t_end))

    def update(self, t: float, m: float, valid: bool = True, lifted: bool = True) -> float:
        """Add one sample; the median of a segment completed by it [kg], else NaN."""
        t = float(t)
        if not lifted:
            return self._end_phase(t)
        out = math.nan
        if not self._in_phase:
            self._in_phase = True
            self._lift += 1
            self._t0 = t
        while t >= self._t0 + self.length:
            out = self._close(self._t0 + self.length) if self._n else out
            self._vals, self._n = [], 0
            self._t0 += self.length
        self._n += 1
        if _is_valid(m, valid):
            self._vals.append(float(m))
        return out


def segment_medians(t, m, valid=None, lifted=None, length: float = SEGMENT_LENGTH,
                    min_valid_fraction: float = 0.5, keep_partial: bool = False) -> list[Segment]:
    """Batch form of :class:`SegmentMedians` (thesis 5.6.2).

    Parameters
    ----------
    t, m, valid, lifted
        As for :func:`continuous_median`.
    length : float
        Segment length [s].
    min_valid_fraction : float
        See :class:`SegmentMedians`.
    keep_partial : bool
        Keep the last, shorter segment of each phase.

    Returns
    -------
    list of Segment

    Examples
    --------
    >>> t = np.arange(700) * 0.01
    >>> [round(s.median, 1) for s in segment_medians(t, 100 + t)]
    [101.5, 104.5]
    """
    t, m, v, lf = _arrays(t, m, valid, lifted)
    f = SegmentMedians(length, min_valid_fraction, keep_partial)
    for ti, mi, vi, li in zip(t, m, v, lf, strict=True):
        f.update(ti, mi, vi, li)
    if t.size and lf[-1]:
        f.finish(float(t[-1]) + (float(t[-1] - t[-2]) if t.size > 1 else 0.0))
    return f.segments


# ---------------------------------------------------------------------- time to within band
class BandSettling:
    """Time after lift-off from which the reading stays within ±band of a reference (fig. 5.13).

    Parameters
    ----------
    reference : float
        True payload [kg].
    band : float
        Half width [kg], e.g. 1 % of the capacity: ``0.01 * 2000`` = 20 kg.
    t0 : float, optional
        Lift-off time [s]; default: the first sample's time.

    Notes
    -----
    :meth:`update` returns the current candidate, ``t_in − t0`` where ``t_in`` is the time of
    the first sample of the current unbroken in-band run, or NaN while outside the band. The
    final value after the last sample of the lift is the settling time; a NaN reading counts as
    outside the band (conservative).

    Examples
    --------
    >>> f = BandSettling(reference=100.0, band=1.0)
    >>> [f.update(t, x) for t, x in [(0.0, 90.0), (0.5, 99.5), (1.0, 102.0), (1.5, 100.2), (2.0, 99.9)]]
    [nan, 0.5, nan, 1.5, 1.5]
    """

    def __init__(self, reference: float, band: float, t0: float | None = None) -> None:
        if not band >= 0:
            raise ValueError(f"band must be >= 0 kg, got {band!r}")
        self.reference = float(reference)
        self.band = float(band)
        self.t0 = math.nan if t0 is None else float(t0)
        self._t_in = math.nan

    @property
    def value(self) -> float:
        """Current settling-time candidate [s] (NaN while outside the band)."""
        return self._t_in - self.t0

    def update(self, t: float, m: float, valid: bool = True) -> float:
        """Add one (filtered) reading; return the candidate settling time [s]."""
        t = float(t)
        if math.isnan(self.t0):
            self.t0 = t
        inside = _is_valid(m, valid) and abs(float(m) - self.reference) <= self.band
        if not inside:
            self._t_in = math.nan
        elif math.isnan(self._t_in):
            self._t_in = t
        return self.value


def time_to_band(t, m, reference: float, band: float, valid=None, t0: float | None = None) -> float:
    """Settling time of one lift (thesis 5.5, fig. 5.13).

    Parameters
    ----------
    t : array_like (n,)
        Time of the lift's samples [s], from lift-off on.
    m : array_like (n,)
        The (filtered) reading [kg], e.g. :func:`continuous_median` of the lift.
    reference : float
        True payload [kg].
    band : float
        Half width of the band [kg] (±1 % of capacity = 20 kg for the thesis loader).
    valid : array_like of bool (n,), optional
        Validity of the reading.
    t0 : float, optional
        Lift-off time [s] (default ``t[0]``).

    Returns
    -------
    float
        ``t_in − t0`` [s] with ``t_in`` the earliest sample time from which all later samples
        lie within the band; NaN if the last sample is outside (never settled) or no samples.

    Examples
    --------
    >>> t = np.arange(5) * 0.5
    >>> time_to_band(t, [90, 99.5, 102, 100.2, 99.9], reference=100.0, band=1.0)
    1.5
    """
    t, m, v, _ = _arrays(t, m, valid, None)
    if t.size == 0:
        return math.nan
    f = BandSettling(reference, band, t0=t0 if t0 is not None else float(t[0]))
    out = math.nan
    for ti, mi, vi in zip(t, m, v, strict=True):
        out = f.update(ti, mi, vi)
    return float(out)


def settling_times(t, m, reference, band: float, lifted, valid=None, filt: str = "continuous_median",
                   **filter_kwargs) -> np.ndarray:
    """Settling time of every lifted phase (the benchmark of fig. 5.13).

    Parameters
    ----------
    t, m : array_like (n,)
        Time [s] and raw payload [kg].
    reference : float or array_like (n,)
        True payload [kg] (per sample allowed: the value at each phase's first sample is used).
    band : float
        Half width [kg].
    lifted : array_like of bool (n,)
        Lifted phases.
    valid : array_like of bool (n,), optional
    filt : {"continuous_median", "low_pass", "raw"}
        Filter applied to each phase before timing it.
    **filter_kwargs
        E.g. ``cutoff=1.0`` for ``"low_pass"``.

    Returns
    -------
    ndarray (n_phases,)
        Seconds after lift-off; NaN where a phase never settles.
    """
    t, m, v, lf = _arrays(t, m, valid, lifted)
    ref = np.broadcast_to(np.asarray(reference, dtype=float), t.shape)
    out = []
    for sl in lift_phases(lf):
        tt, mm, vv = t[sl], m[sl], v[sl]
        if filt == "continuous_median":
            y = continuous_median(tt, mm, vv)
        elif filt == "low_pass":
            y = low_pass(tt, mm, valid=vv, **filter_kwargs)
        elif filt == "raw":
            y = np.where(vv, mm, np.nan)
        else:
            raise ValueError(f"unknown filt {filt!r}; use 'continuous_median', 'low_pass' or 'raw'")
        out.append(time_to_band(tt, y, float(ref[sl.start]), band))
    return np.array(out, dtype=float)


def settling_curve(t, m, reference, lifted, valid=None, t_max: float = 5.0, dt: float = 0.01):
    """Deviation of the continuous median over the time since lift-off, per lift and as RMS.

    The benchmark curve of thesis fig. 5.13 ("error_RMS" over the lifting time for several
    loading cycles of one payload): each lifted phase restarts at t = 0; its continuous median
    minus the reference is sampled on a common grid; the RMS is taken across phases.

    Parameters
    ----------
    t, m : array_like (n,)
        Time [s] and raw payload [kg].
    reference : float or array_like (n,)
        True payload [kg] (per sample allowed: the value at each phase's first sample is used).
    lifted : array_like of bool (n,)
        Lifted phases.
    valid : array_like of bool (n,), optional
    t_max : float
        Length of the grid [s].
    dt : float
        Grid step [s].

    Returns
    -------
    grid : ndarray (k,)
        Time since lift-off [s].
    deviation : ndarray (n_phases, k)
        Continuous median − reference [kg] (held at each sample until the next; NaN before a
        phase's first value and after its end).
    rms : ndarray (k,)
        RMS over the phases that have a value at that time [kg] (NaN where none has).

    Notes
    -----
    ``time_to_band(grid, rms, 0.0, band)`` is the settling time of the RMS curve.
    """
    t, m, v, lf = _arrays(t, m, valid, lifted)
    ref = np.broadcast_to(np.asarray(reference, dtype=float), t.shape)
    grid = np.arange(int(round(t_max / dt)) + 1) * dt
    phases = lift_phases(lf)
    dev = np.full((len(phases), grid.size), np.nan)
    for j, sl in enumerate(phases):
        tt = t[sl] - t[sl.start]
        y = continuous_median(t[sl], m[sl], v[sl]) - ref[sl.start]
        idx = np.searchsorted(tt, grid + 1e-9, side="right") - 1
        ok = (idx >= 0) & (grid <= tt[-1] + 1e-9)
        dev[j, ok] = y[idx[ok]]
    with np.errstate(invalid="ignore"):
        cnt = np.sum(np.isfinite(dev), axis=0)
        rms = np.sqrt(np.nansum(dev**2, axis=0) / np.where(cnt, cnt, 1))
    rms[cnt == 0] = np.nan
    return grid, dev, rms
