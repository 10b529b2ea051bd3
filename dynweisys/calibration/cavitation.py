"""Readings at the pressure sensors' lower range end: a cavitating chamber.

When a pulling load lowers the boom faster than the pump fills the rod chambers, their oil
cavitates: the chamber sits near vacuum, below 0 bar gauge. A 0–250 bar gauge transducer reads its
range minimum, 0 bar, and after the zero correction (``pressure_offsets``) whatever its offset
makes of 0. The force the weigher computes (eq. 4.3) is then off by ΔpB·A_B while the boom is
lowered. The thesis computes the force from the two pressures (eq. 4.3, fig. 4.3) and does not
treat a sensor at its range end; this procedure is the project's.

:class:`CavitationCalibration` finds the reading at which the sensors clip (the range floor) in
recordings where a chamber cavitates or a line is relieved, and records the pressure a clipped
reading stands for. The weigher puts it in place of every reading at the floor
(:func:`dynweisys.hydraulics.substitute_clipped`).

On the plant's diagnosis protocol with 1024 kg (ideal sensors but for their 0-bar floor, no
friction on either side, the rod side clipped in 36 % of the samples) the payload error below 2 Hz
fell from 9.0 to 6.6 kg RMS with −0.9 bar, to 7.2 kg with −0.5 bar; with the benchmark's
background (seal friction, line drop, IMU noise; friction compensated) from 26.8 to 25.0 kg.
"""

from __future__ import annotations

import numpy as np

from dynweisys.hydraulics import VACUUM_GAUGE_PRESSURE, range_floor

from ._base import CalibrationProcedure, as_recordings

__all__ = ["CavitationCalibration", "CAVITATION_GAUGE_PRESSURE"]

#: Gauge pressure of cavitating mineral oil [Pa]: about 0.1 bar absolute, where the dissolved air
#: comes out (textbook values 0.1–0.3 bar absolute; project choice).
CAVITATION_GAUGE_PRESSURE = -0.9e5


class CavitationCalibration(CalibrationProcedure):
    """The sensors' range floor, and the pressure a reading there stands for.

    A channel clips when a share of at least ``min_share`` of its samples (and 20 or more) sits
    at its lowest reading (within 1 Pa, and at or below ``max_floor``): a plateau, which a smooth
    signal's minimum is not (a sine of 10 kPa amplitude at 1 rad/s, sampled at 100 Hz, has 3
    samples within 1 Pa of its minimum). The floor is the median of the clipping
    channels' lowest readings (one sensor type on the machine). The pressure a clipped reading
    stands for is not fitted: with a known payload it cannot be told apart from a friction or line
    drop that differs between lifting and lowering, since the rod side clips only while the boom
    is lowered (on the plant a least-squares fit to the payload error gave −0.32 bar for a
    chamber at −0.9 bar). It is ``cavitation_pressure``, the oil's gas-release pressure.

    Parameters
    ----------
    machine : str, Path or LoaderModel, optional
        The machine description (its functions give the channel names).
    cavitation_pressure : float
        Pressure a clipped reading stands for [Pa, gauge]; held within
        [:data:`~dynweisys.hydraulics.VACUUM_GAUGE_PRESSURE`, floor].
    min_share : float
        Share of a channel's samples at its minimum from which it counts as clipped.
    max_floor : float
        Highest reading taken for a range floor [Pa] (a channel whose minimum is higher holds
        pressure all the time).

    Attributes
    ----------
    pressure_floor_ : float
        The reading at which the sensors clip [Pa] (NaN if no channel clipped).
    cavitation_pressure_ : float
        What the weigher substitutes for it [Pa].
    report_ : dict
        ``clipped`` (channel → share of its samples at the floor), ``minimum`` (channel →
        lowest reading) and ``warnings``.
    """

    key = "cavitation"
    title = "CavitationCalibration (readings at the sensors' range floor)"

    def __init__(self, machine=None, cavitation_pressure: float = CAVITATION_GAUGE_PRESSURE,
                 min_share: float = 0.02, max_floor: float = 1.0e5):
        self.machine = machine
        self.cavitation_pressure = cavitation_pressure
        self.min_share = min_share
        self.max_floor = max_floor

    def fit(self, recordings) -> CavitationCalibration:
        recs = as_recordings(recordings)
        lm = self._loader_model()
        keys = [f"p_{fn}_{s}" for fn in lm.functions for s in ("a", "b")]
        warnings: list[str] = []
        minimum, clipped = {}, {}
        for key in keys:
            x = np.concatenate([np.asarray(r.channels[key], float) for _, r in recs if key in r.channels] or [np.array([])])
            x = x[np.isfinite(x)]
            if x.size == 0:
                continue
            lo, at = range_floor(x, self.min_share, 20, self.max_floor)
            minimum[key] = lo
            if at is not None:
                clipped[key] = float(np.count_nonzero(at)) / x.size
        if clipped:
            floor = float(np.median([minimum[k] for k in clipped]))
            spread = max(minimum[k] for k in clipped) - min(minimum[k] for k in clipped)
            if spread > 1.0e3:
                warnings.append(f"the clipping channels' floors differ by {spread / 1e5:.3f} bar; their median is used")
            sub = float(np.clip(self.cavitation_pressure, VACUUM_GAUGE_PRESSURE, floor))
        else:
            floor, sub = float("nan"), float(self.cavitation_pressure)
            warnings.append("no channel sits at a range floor in these recordings: record a lowering of the "
                            "boom with a heavy load, or the relieved lines; the weigher takes readings as they are")
        self.pressure_floor_ = floor
        self.cavitation_pressure_ = sub
        self.recordings_ = [name for name, _ in recs]
        self.report_ = {"clipped": clipped, "minimum": minimum, "warnings": warnings}
        return self

    def _values(self):
        return {"pressure_floor": (self.pressure_floor_, "Pa"), "cavitation_pressure": (self.cavitation_pressure_, "Pa")}

    def _plot(self, plt):
        fig, ax = plt.subplots(figsize=(6, 4))
        names = list(self.report_["minimum"])
        shares = [100.0 * self.report_["clipped"].get(k, 0.0) for k in names]
        ax.bar(names, shares)
        ax.set_ylabel("samples at the range floor [%]")
        ax.set_title(f"Range floor {self.pressure_floor_ / 1e5:.2f} bar → {self.cavitation_pressure_ / 1e5:.2f} bar")
        fig.tight_layout()
        return fig
