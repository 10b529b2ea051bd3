"""Time alignment of the pressure sensors against the CAN IMUs (thesis 2.5).

The analog pressures arrive earlier than the IMU signals on the CAN bus, and an IMU that derives its
angular acceleration from the rate adds its own lag (2.5); the thesis delays the pressures to align
them. The delay is not visible at standstill, only in motion: the payload reading of a known load
then oscillates with the accelerations when the torques of the static model (pressures) and of the
multi-body model (IMUs) are out of step. This procedure weighs recordings of a known load (the empty
loader: 0 kg) for a grid of pressure delays and keeps the one with the smallest robust spread of the
reading during motion.

Delaying the pressures cannot undo the lag of the derived angular acceleration behind the IMU's
own rate and specific force. That lag (the *derivative delay*) is found first, from the IMU channels
alone: the delay τ for which the IMUs' ``dgy`` best matches the zero-phase derivative of their
``gy`` (least squares over a grid); the weigher then delays every other channel by τ
(``Weigher(derivative_delay=…)``).
"""

from __future__ import annotations

import numpy as np

from ._base import CalibrationProcedure

__all__ = ["TimeLagCalibration", "derivative_delay"]


def derivative_delay(recordings, imus=None, delays=None, default: float = float("nan")) -> float:
    """The lag of the IMUs' derived angular accelerations behind their rates [s] (thesis 2.5).

    For every IMU with a rate ``<imu>_gy`` and a derived ``<imu>_dgy``: the delay τ (on the grid
    ``delays``, default 0 … 50 ms in 0.5 ms) that minimises Σ (dgy(t) − ġy_c(t − τ))² over all
    recordings, ġy_c the central difference of the rate (zero phase), interpolated. The 3-point
    slope of the plant's IMUs gives one sample, 10 ms at 100 Hz. ``default`` (NaN unless given)
    when no recording holds both channels of an IMU.

    Parameters
    ----------
    recordings : sequence of Recording
    imus : sequence of str, optional
        Channel prefixes (default: every ``sN`` with ``sN_gy`` and ``sN_dgy``).
    delays : array_like, optional
        Candidate delays [s].
    default : float
        Returned when there is nothing to estimate from (0 for "no lag to correct").
    """
    grid = np.asarray(delays if delays is not None else np.arange(0.0, 0.05001, 0.0005), float)
    sse = np.zeros(grid.size)
    used = 0
    for rec in recordings:
        t = np.asarray(rec.time, float)
        ch = rec.channels
        names = imus if imus is not None else sorted(k[:-3] for k in ch if k.endswith("_gy") and f"{k[:-3]}_dgy" in ch)
        for name in names:
            if f"{name}_gy" not in ch or f"{name}_dgy" not in ch or t.size < 10:
                continue
            gy, dgy = np.asarray(ch[f"{name}_gy"], float), np.asarray(ch[f"{name}_dgy"], float)
            ok = np.isfinite(gy) & np.isfinite(t)
            if ok.sum() < 10:
                continue
            d = np.gradient(gy[ok], t[ok])
            for i, tau in enumerate(grid):
                x = np.interp(t - tau, t[ok], d, left=np.nan, right=np.nan)
                m = np.isfinite(x) & np.isfinite(dgy)
                m[:5] = m[-5:] = False     # the differentiator's start-up and the gradient's edge
                sse[i] += np.sum((dgy[m] - x[m]) ** 2) if m.any() else np.inf
            used += 1
    return float(grid[int(np.argmin(sse))]) if used and np.isfinite(sse).any() else float(default)


def _load(r):
    from ..recording import Recording, load_recording

    return r if isinstance(r, Recording) else load_recording(r)


class TimeLagCalibration(CalibrationProcedure):
    """Pressure delay that aligns the pressures with the IMUs.

    Parameters
    ----------
    machine : str, Path or LoaderModel, optional
        The machine description.
    payload : float
        Known payload of the recordings [kg] (0: empty loader).
    delays : sequence of float
        Candidate delays [s] (default 0 … 60 ms in 2.5 ms steps).
    calibration : CalibrationRecord, optional
        Record whose other entries (IMU, friction, reduced model) configure the weigher used.
    min_speed : float
        Boom or bucket stroke speed above which a sample counts as "in motion" [m/s].

    Attributes
    ----------
    delay_ : float
        Chosen pressure delay [s].
    derivative_delay_ : float
        Lag of the IMUs' derived angular accelerations behind their rates (:func:`derivative_delay`;
        0 when the recordings hold no ``dgy``) [s].
    spreads_ : ndarray
        Robust spread (1.4826 · MAD) of the reading in motion per candidate [kg].
    """

    key = "time_lag"
    title = "TimeLagCalibration (thesis 2.5: pressures delayed to the CAN IMUs)"

    def __init__(self, machine=None, payload: float = 0.0, delays=None, calibration=None, min_speed: float = 0.01):
        self.machine = machine
        self.payload = payload
        self.delays = delays
        self.calibration = calibration
        self.min_speed = min_speed

    def fit(self, recordings) -> TimeLagCalibration:
        from ..weigher import Weigher

        recs = [_load(r) for r in (recordings if isinstance(recordings, (list, tuple)) else [recordings])]
        lm = self._loader_model()
        delays = np.asarray(self.delays if self.delays is not None else np.arange(0.0, 0.0601, 0.0025), dtype=float)
        spreads, counts, warnings = [], [], []
        self.derivative_delay_ = derivative_delay(recs, default=0.0)
        w = Weigher(lm, self.calibration, derivative_delay=self.derivative_delay_)
        errs = [[] for _ in delays]
        for rec in recs:
            for k, res in enumerate(w.iter_delays(rec, delays)):  # the pose is detected once per recording
                moving = np.zeros(len(res), dtype=bool)
                for fn in lm.functions:
                    moving |= np.abs(np.nan_to_num(res.signals[f"stroke_velocity_{fn}"])) > self.min_speed
                ok = res.valid & moving
                errs[k].append(res.mass[ok] - self.payload)
        for ek in errs:
            e = np.concatenate(ek) if ek else np.array([])
            counts.append(e.size)
            spreads.append(1.4826 * np.median(np.abs(e - np.median(e))) if e.size else np.nan)
        spreads = np.array(spreads)
        if np.all(~np.isfinite(spreads)) or max(counts) < 200:
            warnings.append("too short: fewer than 200 samples in motion; the delay is not determined")
        i = int(np.nanargmin(spreads)) if np.isfinite(spreads).any() else 0
        if i in (0, len(delays) - 1) and np.isfinite(spreads).any():
            warnings.append(f"the best delay {delays[i] * 1e3:.1f} ms lies at the end of the searched range")
        self.delays_ = delays
        self.spreads_ = spreads
        self.delay_ = float(delays[i])
        self.recordings_ = [str(getattr(r, "meta", {}).get("name", f"recording_{k}")) for k, r in enumerate(recs)]
        self.report_ = {"n_samples_in_motion": int(max(counts) if counts else 0), "spread_at_best_kg": float(spreads[i]),
                        "spread_at_zero_kg": float(spreads[0]), "warnings": warnings}
        return self

    def _values(self):
        return {"pressure_delay": (self.delay_, "s"), "derivative_delay": (self.derivative_delay_, "s")}

    def _plot(self, plt):
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(self.delays_ * 1e3, self.spreads_, "o-")
        ax.axvline(self.delay_ * 1e3, color="tab:red", label=f"chosen {self.delay_ * 1e3:.1f} ms")
        ax.set_xlabel("pressure delay [ms]")
        ax.set_ylabel("spread of the reading in motion [kg]")
        ax.set_title("Time alignment pressures ↔ IMUs (2.5)")
        ax.legend()
        fig.tight_layout()
        return fig
