"""Calibration of the reduced multi-body model: merged CoG r_cogSum (thesis 4.6.2–4.6.5).

The empty loader moves its boom slowly up and down. The static model's uncompensated torques
give y = [TQ1_meas − TQ2_meas]_y over the boom angle; the mean of the up and the down curve is
free of (symmetric) friction (4.6.4), and with the machine tilt φ_tilt from the chassis IMU
(A.5, eq. A.14) the mean curve is the shifted cosine of eqs. 4.52–4.55:

    y(ψ) = −m_Sum l_cogSum g cos(ψ + φ_cogSum),   ψ = φ_BM + φ_tilt,

in this package's sign convention (TQ_meas = TQ_model of the loader, so y < 0 when the boom
cylinders hold the boom, eq. 4.14). Written as y = a cos ψ + b sin ψ it is linear in (a, b):
m_Sum g r_x = −a and m_Sum g r_z = −b with r_cogSum = [r_x, 0, r_z] in K3 (eq. 4.49), so
T_max = hypot(a, b) = m_Sum l_cogSum g (eq. 4.54) and φ_cogSum = atan2(b, −a) — the angle at
the curve's extreme is −φ_cogSum − φ_tilt (eq. 4.55). m_Sum comes from the machine description
or a weighing (4.6.2); only m_Sum·l_cogSum is measured (eq. 4.56), so a wrong m_Sum scales
l_cogSum by its inverse (reported for m_Sum ± 5 %, 4.6.5). Θ_Sum is the box of eq. 4.47/A.13.
"""

from __future__ import annotations

import math

import numpy as np

from dynweisys.model import GRAVITY
from dynweisys.static import StaticModel

from ._base import (
    DEFAULT_STANDSTILL_VELOCITY,
    DEFAULT_STEP,
    DEFAULT_TRIM,
    CalibrationProcedure,
    analyse_recording,
    as_recordings,
    binned_mean,
    movement_segments,
)

__all__ = ["ReducedModelCalibration", "shifted_cosine_fit"]

#: Fastest boom stroke velocity still "slow" for the merged-CoG calibration [m/s]: twice the
#: thesis' ≈ 0.015 m/s (4.1.2.2, 4.6.4); faster movements raise the return pressure and the
#: friction, and the up/down mean no longer cancels it.
DEFAULT_MAX_SPEED_REDUCED = 0.03


def shifted_cosine_fit(psi, y) -> tuple[float, float, np.ndarray]:
    """Least-squares fit of y = −T cos(ψ + φ_c) (eqs. 4.52, 4.55 in the form of 4.6.4).

    Parameters
    ----------
    psi : array_like (n,)
        Absolute boom pitch ψ = φ_BM + φ_tilt [rad].
    y : array_like (n,)
        [TQ1_meas − TQ2_meas]_y [N m].

    Returns
    -------
    (T, phi_c, residuals) : (float, float, ndarray (n,))
        T = m_Sum l_cogSum g [N m], φ_cogSum [rad], and y − fit [N m].

    Examples
    --------
    >>> import numpy as np
    >>> psi = np.linspace(-0.7, 0.6, 50)
    >>> T, phi, res = shifted_cosine_fit(psi, -9000.0 * np.cos(psi - 0.17))
    >>> round(T, 6), round(phi, 6)
    (9000.0, -0.17)
    """
    psi = np.asarray(psi, dtype=float)
    y = np.asarray(y, dtype=float)
    A = np.column_stack([np.cos(psi), np.sin(psi)])
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(math.hypot(a, b)), float(math.atan2(b, -a)), y - A @ np.array([a, b])


class ReducedModelCalibration(CalibrationProcedure):
    """Merged CoG r_cogSum of the reduced model from a slow empty boom up/down (4.6.2–4.6.5).

    Parameters
    ----------
    machine : str, Path, LoaderModel or None
        Nominal machine description (default: the reference loader).
    m_sum : float or None
        Total mass of the loader parts m_Sum [kg] from a weighing; None = the machine
        description's (``LoaderModel.m_sum``, "CAD data", 4.6.2).
    imu_corrections : mapping of IMU name to ImuCorrection, optional
        From :class:`~dynweisys.calibration.imu.ImuCalibration`.
    friction : FrictionCoefficients or None
        Friction model (from :class:`~dynweisys.calibration.hydraulic.FrictionCalibration`) to
        compensate before the up/down mean. None = the thesis' uncompensated torques (4.6.4),
        whose mean cancels friction only when it is equal in both directions; with
        pressure-dependent friction and different pressures up and down (return pressure,
        fig. 4.7) the compensated mean is unbiased.
    line_drop : LineDrop or None
        Line pressure drop to correct (A.8).
    bin_width : float
        Width of the boom-angle bins in which the up and down curves are averaged [rad].
    max_speed : float
        Boom stroke speed above which the movement is "too fast" [m/s].
    trim : float
        Time cut at both ends of each movement [s] (fig. 4.6 box).
    min_duration : float
        Shortest usable movement box [s].
    min_range : float
        Smallest boom-angle range covered by both up and down curves [rad]; below it the
        cosine is poorly determined (warning).
    step : int
        Decimation of the static evaluation.
    pressure_offsets : mapping of channel to float, optional
        Zero offsets of the pressure sensors [Pa] from :class:`PressureOffsetCalibration`
        (``{"p_boom_a": ...}``), subtracted from the readings before everything else.

    Attributes
    ----------
    r_cog_sum_ : ndarray (3,)
        Merged CoG in K3 [m] (eq. 4.49).
    l_cog_sum_, phi_cog_sum_ : float
        Its polar form [m, rad].
    m_sum_ : float
        m_Sum used [kg].
    theta_sum_ : float
        Θ_Sum (eq. 4.47, box estimate) [kg m²].
    t_max_ : float
        Fitted maximum torque m_Sum l_cogSum g [N m].
    l_sensitivity_ : dict
        l_cogSum for m_Sum − 5 % and + 5 % (4.6.5, eq. 4.56) [m].
    curves_ : dict
        Binned up, down, mean curves over φ_BM and tilt (for the plot).
    report_ : dict
        ``n_samples``, ``residual_rms`` [N m], ``residual_max`` [N m], ``friction_torque`` (half
        the up−down difference, mean) [N m], ``angle_range`` [rad], ``tilt_mean`` [rad],
        ``warnings``.
    """

    key = "reduced_model"
    title = "ReducedModelCalibration (thesis 4.6.2-4.6.5)"

    def __init__(self, machine=None, m_sum: float | None = None, imu_corrections=None,
                 friction=None, line_drop=None, bin_width: float = math.radians(1.0), max_speed: float = DEFAULT_MAX_SPEED_REDUCED,
                 trim: float = DEFAULT_TRIM, min_duration: float = 3.0,
                 min_range: float = math.radians(30.0), step: int = DEFAULT_STEP, pressure_offsets=None):
        self.machine = machine
        self.m_sum = m_sum
        self.imu_corrections = imu_corrections
        self.friction = friction
        self.line_drop = line_drop
        self.bin_width = bin_width
        self.max_speed = max_speed
        self.trim = trim
        self.min_duration = min_duration
        self.min_range = min_range
        self.step = step
        self.pressure_offsets = pressure_offsets

    def fit(self, recordings) -> ReducedModelCalibration:
        """Fit r_cogSum from slow empty boom up/down recordings.

        Parameters
        ----------
        recordings : Recording, path, or list of them
            One recording with an up and a down movement of the boom, or several.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            If the recordings contain no usable up and down movement over a common angle range.
        """
        lm = self._loader_model()
        recs = as_recordings(recordings)
        sm = StaticModel(lm, friction=self.friction, line_drop=self.line_drop)
        warnings: list[str] = []
        up_x, up_y, up_t, dn_x, dn_y, dn_t = [], [], [], [], [], []
        n_used = 0
        for name, rec in recs:
            kin = analyse_recording(name, rec, lm, self.imu_corrections, self.step,
                                    pressure_offsets=self.pressure_offsets)
            segs = movement_segments(kin, "boom", lm, DEFAULT_STANDSTILL_VELOCITY, self.trim,
                                     self.min_duration, 0.05, self.max_speed)
            if not segs:
                warnings.append(f"{name}: no boom movement found")
                continue
            sel = np.zeros(len(kin), dtype=bool)
            for s in segs:
                warnings.extend(s.warnings)
                sel |= s.box
            if not sel.any():
                continue
            ii = np.flatnonzero(sel)
            r = sm.torques_batch(kin.phi_bm[ii], kin.phi_4[ii],
                                 {k: v[ii] for k, v in kin.pressures.items()},
                                 {fn: v[ii] for fn, v in kin.stroke_velocity.items()},
                                 None if kin.oil_temperature is None else kin.oil_temperature[ii])
            y = r.tq1_meas - r.tq2_meas
            for s in segs:
                m = s.box[ii] & np.isfinite(y)
                (up_x if s.direction > 0 else dn_x).append(kin.phi_bm[ii][m])
                (up_y if s.direction > 0 else dn_y).append(y[m])
                (up_t if s.direction > 0 else dn_t).append(kin.tilt[ii][m])
                n_used += int(np.count_nonzero(m))
        if not up_x or not dn_x:
            raise ValueError("ReducedModelCalibration needs a boom up and a boom down movement; found "
                             f"{len(up_x)} up and {len(dn_x)} down movements. " + "; ".join(warnings))
        ux, uy, ut = (np.concatenate(v) for v in (up_x, up_y, up_t))
        dx, dy, dt = (np.concatenate(v) for v in (dn_x, dn_y, dn_t))
        if ux.size == 0 or dx.size == 0:
            raise ValueError("ReducedModelCalibration: no finite torque sample in the boom "
                             f"{'up' if ux.size == 0 else 'down'} movements (invalid angles or pressures "
                             "there; check the IMU corrections and the pressure channels). " + "; ".join(warnings))
        lo = max(np.min(ux), np.min(dx))
        hi = min(np.max(ux), np.max(dx))
        if not hi > lo:
            raise ValueError("the boom up and down movements do not overlap in φ_BM")
        nb = max(1, int(math.ceil((hi - lo) / self.bin_width)))
        edges = np.linspace(lo, hi, nb + 1)
        cu, _ = binned_mean(ux, uy, edges, 1)
        cd, _ = binned_mean(dx, dy, edges, 1)
        tu, _ = binned_mean(ux, ut, edges, 1)
        td, _ = binned_mean(dx, dt, edges, 1)
        centres = 0.5 * (edges[1:] + edges[:-1])
        both = np.isfinite(cu) & np.isfinite(cd) & np.isfinite(tu) & np.isfinite(td)
        if np.count_nonzero(both) < 5:
            raise ValueError("too few boom-angle bins with both an up and a down value "
                             f"({np.count_nonzero(both)}); move the boom over a wider range")
        mean_curve = 0.5 * (cu + cd)  # eq. 4.4 applied to the torques (4.6.4)
        tilt = 0.5 * (tu + td)
        psi = centres + tilt  # eq. 4.55
        T, phi_c, res = shifted_cosine_fit(psi[both], mean_curve[both])
        ang_range = float(np.ptp(centres[both]))
        if ang_range < self.min_range:
            warnings.append(f"the up and down movements cover only {math.degrees(ang_range):.0f}° of boom "
                            f"angle in common (< {math.degrees(self.min_range):.0f}°): the cosine fit is poorly "
                            "determined")
        extreme = -phi_c - float(np.nanmean(tilt[both]))
        if not (centres[both].min() <= extreme <= centres[both].max()):
            warnings.append(f"the torque extreme (φ_BM = {math.degrees(extreme):.1f}°) lies outside the recorded "
                            "range; φ_cogSum is extrapolated")
        m_sum = float(self.m_sum) if self.m_sum is not None else float(lm.m_sum)
        l_cog = T / (m_sum * GRAVITY)  # eq. 4.54
        self.m_sum_ = m_sum
        self.t_max_ = T
        self.l_cog_sum_ = l_cog
        self.phi_cog_sum_ = phi_c
        self.r_cog_sum_ = np.array([l_cog * math.cos(phi_c), 0.0, -l_cog * math.sin(phi_c)])  # eq. 4.49
        self.theta_sum_ = _theta_sum(lm, m_sum)
        self.l_sensitivity_ = {"m_sum_minus_5pct": T / (0.95 * m_sum * GRAVITY),
                               "m_sum_plus_5pct": T / (1.05 * m_sum * GRAVITY)}
        self.curves_ = {"phi_bm": centres, "up": cu, "down": cd, "mean": mean_curve, "tilt": tilt,
                        "used": both}
        self.recordings_ = [n for n, _ in recs]
        fr = 0.5 * (cu - cd)
        self.report_ = {
            "n_samples": n_used,
            "n_bins": int(np.count_nonzero(both)),
            "residual_rms": float(np.sqrt(np.mean(res**2))),
            "residual_max": float(np.max(np.abs(res))),
            "friction_torque": float(np.nanmean(np.abs(fr[both]))),
            "angle_range": ang_range,
            "tilt_mean": float(np.nanmean(tilt[both])),
            "phi_bm_at_extreme": extreme,
            "l_cog_sum_minus_5pct_m_sum": self.l_sensitivity_["m_sum_minus_5pct"],
            "l_cog_sum_plus_5pct_m_sum": self.l_sensitivity_["m_sum_plus_5pct"],
            "warnings": warnings,
        }
        return self

    def _values(self):
        return {
            "m_sum": (self.m_sum_, "kg"),
            "r_cog_sum": (self.r_cog_sum_.tolist(), "m"),
            "l_cog_sum": (self.l_cog_sum_, "m"),
            "phi_cog_sum": (self.phi_cog_sum_, "rad"),
            "theta_sum": (self.theta_sum_, "kg m^2"),
            "t_max": (self.t_max_, "N m"),
        }

    def _plot(self, plt):
        c = self.curves_
        fig, ax = plt.subplots(figsize=(7, 4.5))
        x = np.degrees(c["phi_bm"])
        ax.plot(x, c["up"] / 1e3, ".", ms=3, label="boom up (uncompensated)")
        ax.plot(x, c["down"] / 1e3, ".", ms=3, label="boom down")
        ax.plot(x, c["mean"] / 1e3, "k.", ms=4, label="mean (eq. 4.4)")
        psi = c["phi_bm"] + c["tilt"]
        fit = -self.t_max_ * np.cos(psi + self.phi_cog_sum_)
        ax.plot(x, fit / 1e3, "r-", label=f"fit: l={self.l_cog_sum_:.4f} m, φ={math.degrees(self.phi_cog_sum_):.2f}°")
        ax.set_xlabel("φ_BM [°]")
        ax.set_ylabel("TQ1_meas − TQ2_meas [kN m]")
        ax.set_title("Merged CoG from a slow empty boom up/down (4.6.2–4.6.4)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        return fig


def _theta_sum(lm, m_sum: float) -> float:
    """Θ_Sum of eq. 4.47/A.13 with the box of the machine description and a given m_Sum."""
    model = lm.model
    j2 = model.getJointId(lm.spec.j2)
    m_bu = float(model.inertias[j2].mass)
    n = float(np.linalg.norm(lm.j2_position_k3))
    return (m_sum - m_bu) * (n**2 + lm.spec.box_height**2) / 12.0
