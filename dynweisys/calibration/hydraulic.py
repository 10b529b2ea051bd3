"""Hydraulic calibrations: seal friction (4.1.2.2), line pressure drop (A.8), common system (A.7).

All three work on the raw function force F_raw = p_A A_A − p_B A_B (eq. 4.3) of the sensor
pressures over the cylinder stroke, which the position detection (chapter 3, 3.8) gives from
the recording. Conventions of :mod:`dynweisys.hydraulics`: gauge pressures [Pa], stroke velocity
positive extending [m/s], forces positive pushing, summed over the cylinders of a function [N].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dynweisys import hydraulics as hy
from dynweisys.hydraulics import K_TANH_DEFAULT, FrictionCoefficients, LineDrop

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

__all__ = ["PressureOffsetCalibration", "FrictionCalibration", "LineDropCalibration", "CommonSystemCalibration"]

#: Slowest speed still accepted as the "very slow" reference movement of eq. 4.4 [m/s]: twice
#: the thesis' ≈ 0.015 m/s (4.1.2.2). Faster references raise a warning.
DEFAULT_MAX_REFERENCE_SPEED = 0.03


def _function_forces(lm, fn: str, p_a, p_b, v, line_drop: LineDrop | None, temperature=None,
                     min_pressure: float | None = None):
    """(F, p_A, p_B) of a function with the optional line-drop correction (eqs. 4.3, A.22).

    F is the raw force of eq. 4.3 from the chamber pressures, less the line drop's viscous seal
    friction c·v (:class:`~dynweisys.hydraulics.LineDrop`) when one is given: what is left for
    the pressure-dependent friction of eq. 4.8. ``temperature`` [K] scales the laminar drop;
    ``min_pressure`` is the cavitation pressure of the ``cavitation`` entry (no chamber below it).
    """
    cyl = lm.spec.cylinders_of(fn)
    if line_drop is not None and not line_drop.is_off(fn):
        p_a, p_b = line_drop.chamber_pressures(fn, p_a, p_b, v, sum(c.area_a for c in cyl),
                                               sum(c.area_b for c in cyl), temperature, min_pressure)
        f = hy.function_raw_force(p_a, p_b, cyl) - line_drop.viscous_force(fn, v)
    else:
        f = hy.function_raw_force(p_a, p_b, cyl)
    return f, np.asarray(p_a, float), np.asarray(p_b, float)


def _friction_regressors(lm, fn: str, p_a, p_b, v, k_tanh: float) -> np.ndarray:
    """(n, 3) regressors of eq. 4.8 summed over the function's cylinders, times tanh(k v) (4.11):
    [Σ F_sealPiston, Σ F_sealRod, n_cylinders] (seal loads eq. 4.7, fig. 4.10)."""
    cyl = lm.spec.cylinders_of(fn)
    fp = sum(hy.seal_load_piston(p_a, p_b, c.area_seal_piston) for c in cyl)
    fr = sum(hy.seal_load_rod(p_b, c.area_seal_rod) for c in cyl)
    th = np.tanh(k_tanh * np.abs(np.asarray(v, float)))
    return np.column_stack([fp * th, fr * th, len(cyl) * th])


def _group_key(kin, fn: str, box: np.ndarray, tol: float) -> tuple:
    """Pose of the other functions during a movement, rounded to ``tol`` [m] (F_load depends on it)."""
    key = []
    for other, s in kin.strokes.items():
        if other != fn:
            med = float(np.nanmedian(s[box])) if box.any() else float("nan")
            key.append(round(med / tol) if math.isfinite(med) else None)
    return tuple(key)


# =============================================================================================
class PressureOffsetCalibration(CalibrationProcedure):
    """Zero offsets of the pressure sensors from recordings of the depressurised hydraulics.

    Not a procedure of the thesis, but the first one of any pressure-based scale: with the
    engine off and the lines relieved (valve floated, the loader resting on the ground or on its
    end stops) every sensor reads its zero offset. An offset of ΔpA on the piston side changes the
    raw force by ΔpA·A_A (eq. 4.3), i.e. ≈ 0.35 bar ≈ 350 N on the reference boom — several
    per cent of the empty loader's torque and so of r_cogSum (4.6.2).

    A sensor whose range starts at 0 bar clips a *negative* offset: at 0 bar it reads 0, and the
    offset cannot be seen. The operator then adds a recording with a small known pressure in the
    relieved lines (a hand pump and a reference gauge, ``meta['reference_pressure']`` [Pa] or
    ``fit(..., reference_pressures=...)``); a channel's offset is its reading minus the reference
    pressure, from the recordings in which it is not clipped (with two or more reference levels,
    reading = (1 + gain) p_ref + offset is fitted by least squares and the gain reported).

    Parameters
    ----------
    machine : str, Path, LoaderModel or None
        Nominal machine description (the functions, hence the channel names).
    max_offset : float
        A mean reading further than this from its reference pressure is taken as "not
        depressurised" (warning) [Pa].
    max_std : float
        A reading fluctuating more than this is not at rest (warning) [Pa].
    min_gain_span : float
        Smallest spread of a channel's reference levels for its gain to enter the record [Pa]
        (50 bar): a span error of 0.25 % is 0.5 bar at 200 bar, but only 0.0125 bar between 0 and
        5 bar, below the sensors' quantisation; the gain fitted over a short span is reported, not
        applied. Record one relieved-line level near working pressure (a hand pump with a
        reference gauge or a dead-weight tester) to calibrate the span.

    Attributes
    ----------
    offsets_ : dict of str to float
        Offset per channel ``p_<function>_<a|b>`` [Pa].
    gains_ : dict of str to float
        Relative gain error per channel [-] (0 unless two reference levels were recorded).
    corrections_ : dict of str to float
        What the weigher and the other procedures apply (``pressure_offsets=``): the offsets, and
        ``p_<function>_<a|b>_gain`` for the channels whose reference levels span at least
        ``min_gain_span``; the corrected pressure is ``(reading − offset) / (1 + gain)``.
    report_ : dict
        ``n_samples``, ``std`` per channel [Pa], ``clipped`` (channels clipped in every
        recording: their offset is only known to be ≤ the clip), ``warnings``.
    """

    key = "pressure_offsets"
    title = "PressureOffsetCalibration (sensor zero, depressurised lines)"

    def __init__(self, machine=None, max_offset: float = 2.0e5, max_std: float = 0.3e5, min_gain_span: float = 50.0e5):
        self.machine = machine
        self.max_offset = max_offset
        self.max_std = max_std
        self.min_gain_span = min_gain_span

    def fit(self, recordings, reference_pressures: Sequence[float] | None = None) -> PressureOffsetCalibration:
        """Mean sensor readings of depressurised recordings minus their reference pressures.

        Parameters
        ----------
        recordings : Recording, path, or list of them
            The relieved lines, each at a known (gauge) pressure, default 0 Pa.
        reference_pressures : sequence of float, optional
            Known pressure per recording [Pa]; default ``meta['reference_pressure']`` or 0.

        Raises
        ------
        ValueError
            If a pressure channel of the machine is missing from all recordings.
        """
        lm = self._loader_model()
        recs = as_recordings(recordings)
        if reference_pressures is None:
            reference_pressures = [float(r.meta.get("reference_pressure", 0.0)) for _, r in recs]
        if len(reference_pressures) != len(recs):
            raise ValueError(f"{len(recs)} recordings but {len(reference_pressures)} reference pressures")
        chans = [f"p_{fn}_{s}" for fn in lm.functions for s in ("a", "b")]
        warnings, offsets, gains, stds, clipped, n = [], {}, {}, {}, [], 0
        spans = {}  # channels whose reference levels span min_gain_span: their gain is applied
        for ch in chans:
            levels = []  # (p_ref, mean, std, size) of the recordings where ch is not clipped
            seen = False
            for (name, r), pref in zip(recs, reference_pressures, strict=True):
                if ch not in r.channels:
                    continue
                x = r.channels[ch][np.isfinite(r.channels[ch])]
                if x.size == 0:
                    continue
                seen = True
                n = max(n, int(x.size))
                if np.mean(x == x.min()) > 0.5:
                    warnings.append(f"{name}: {ch} sits at {x.min() / 1e5:.2f} bar most of the time (clipped at its "
                                    f"range minimum?): a negative zero offset cannot be seen at "
                                    f"{pref / 1e5:.2f} bar")
                    continue
                levels.append((float(pref), float(np.mean(x)), float(np.std(x)), int(x.size)))
                if float(np.std(x)) > self.max_std:
                    warnings.append(f"{name}: {ch} fluctuates by {np.std(x) / 1e5:.2f} bar: not at rest")
                if abs(float(np.mean(x)) - pref) > self.max_offset:
                    warnings.append(f"{name}: {ch} reads {np.mean(x) / 1e5:.2f} bar at {pref / 1e5:.2f} bar: the "
                                    "line is not depressurised")
            if not seen:
                raise ValueError(f"no recording has the pressure channel {ch!r}")
            if not levels:
                clipped.append(ch)
                warnings.append(f"{ch}: clipped in every recording; offset set to 0 (it is ≤ 0): record the "
                                "relieved line at a known reference pressure")
                offsets[ch], gains[ch], stds[ch] = 0.0, 0.0, float("nan")
                continue
            pr = np.array([v[0] for v in levels])
            mu = np.array([v[1] for v in levels])
            w = np.array([v[3] for v in levels], dtype=float)
            stds[ch] = float(np.max([v[2] for v in levels]))
            if np.ptp(pr) > 0.5e5:  # two or more reference levels: reading = (1 + gain) p + offset
                A = np.column_stack([pr, np.ones_like(pr)]) * np.sqrt(w)[:, None]
                (k, b), *_ = np.linalg.lstsq(A, mu * np.sqrt(w), rcond=None)
                offsets[ch], gains[ch] = float(b), float(k - 1.0)
                if np.ptp(pr) >= self.min_gain_span:
                    spans[ch] = float(np.ptp(pr))
            else:
                offsets[ch], gains[ch] = float(np.sum(w * (mu - pr)) / np.sum(w)), 0.0
        self.offsets_ = offsets
        self.gains_ = gains
        self.corrections_ = {**offsets, **{f"{ch}_gain": gains[ch] for ch in spans}}
        self.recordings_ = [nm for nm, _ in recs]
        self.report_ = {"n_samples": n, "std": stds, "gain": gains, "clipped": clipped, "warnings": warnings}
        return self

    def _values(self):
        return {ch: (v, "1" if ch.endswith("_gain") else "Pa") for ch, v in self.corrections_.items()}

    def _plot(self, plt):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        names = list(self.offsets_)
        ax.bar(names, [self.offsets_[k] / 1e5 for k in names],
               yerr=np.nan_to_num([self.report_["std"][k] / 1e5 for k in names]))
        ax.set_ylabel("zero offset [bar]")
        ax.set_title("Pressure sensor zero offsets")
        ax.grid(True, axis="y", alpha=0.3)
        fig.tight_layout()
        return fig


# =============================================================================================
class FrictionCalibration(CalibrationProcedure):
    """Seal friction coefficients k1..k3 of eq. 4.8 from up/down movements (4.1.2.2).

    Per hydraulic function and pose of the other functions, the slowest up and the slowest down
    movement give F_cyl_mean(stroke), the mean of their raw forces (eq. 4.4). Every movement's
    box (fig. 4.6: the smooth middle part) gives F_raw − F_cyl_mean over the stroke, and the
    friction plane over the seal loads (fig. 4.11, eqs. 4.8, 4.10) is fitted to it, per cylinder
    as in :func:`dynweisys.hydraulics.function_friction_force`.

    The thesis takes F_load = F_cyl_mean (eq. 4.4), which holds if the friction is the same up and
    down. It is not when the pressures differ between the directions (the return pressure of
    fig. 4.7, a meter-out valve that raises the pressures while lowering): the reference is then
    off by half the friction difference, F_load = F_cyl_mean − ½ [F_fr(up) − F_fr(down)], and the
    thesis' fit cannot see the pressure dependence (the reference pair measures the mean friction
    of both directions). With ``reference="compensated"`` (default) that half-difference is
    modelled with the same coefficients: the signed deviation of every movement is

        F_raw − F_cyl_mean = d · F_fr(p) − ½ [F_fr(p_up,ref) − F_fr(p_down,ref)],   d = sign(v),

    which is linear in k1..k3 and solved in one least-squares step (bounded k ≥ 0). Movements at
    other speeds (other pressures) make the asymmetry identifiable. ``reference="mean"`` is the
    thesis' procedure (the half-difference taken as 0, eq. 4.9).

    Parameters
    ----------
    machine : str, Path, LoaderModel or None
        Nominal machine description.
    imu_corrections : mapping of IMU name to ImuCorrection, optional
        From :class:`~dynweisys.calibration.imu.ImuCalibration`.
    line_drop : LineDrop or None
        Line pressure drop to correct before computing forces and seal loads (A.8); None = off.
        Without it the line drop (same sign as the friction, growing with the speed) is fitted
        as friction.
    functions : sequence of str or None
        Functions to use (default all of the machine).
    reference : {"compensated", "mean"}
        F_load reference, see above.
    k_tanh : float
        tanh gain of eq. 4.11 [s/m] stored with the coefficients (not fitted).
    nonnegative : bool
        Constrain k1, k2, k3 ≥ 0 (friction cannot be negative).
    bin_width : float
        Stroke bin of the F_load reference [m].
    pose_tolerance : float
        Other functions' strokes that differ by less than this share a reference [m]; so do
        recordings with the same ``meta['load_case']`` (a label for the payload, default None:
        the empty loader), since F_load depends on the pose and the payload.
    max_reference_speed : float
        Speed above which the reference movement is "too fast" [m/s].
    trim, min_duration : float
        Box trim at both ends and shortest box of a movement [s].
    step : int
        Decimation of the evaluation.
    pressure_offsets : mapping of channel to float, optional
        Zero offsets of the pressure sensors [Pa] from :class:`PressureOffsetCalibration`
        (``{"p_boom_a": ...}``), subtracted from the readings before everything else.
    velocity_term : bool
        Fit a nuisance term c_v·v alongside k1..k3 (not part of eq. 4.8 and not stored in the
        coefficients): it takes up what grows with the speed but not with the pressures — viscous
        friction and the line drop (A.19) — so that they do not bias the pressure dependence.

    Attributes
    ----------
    coefficients_ : FrictionCoefficients
    velocity_coefficient_ : float
        c_v of the nuisance term [N s/m] (0 without ``velocity_term``).
    f_load_ : dict
        F_load references {(function, pose key): (stroke bin centres [m], F_load [N])}.
    samples_ : dict of str to ndarray
        The fit's samples: ``function`` index, ``f_measured`` = |F_raw − F_load| (eq. 4.9) [N],
        ``f_model`` [N], seal loads ``f_seal_piston``, ``f_seal_rod`` [N], ``speed`` [m/s].
    report_ : dict
        ``n_samples``, ``r2`` (of the friction magnitude), ``residual_rms`` [N],
        ``residual_max`` [N], ``n_movements``, ``speeds`` [m/s], ``reference_bias`` (mean
        |F_load − F_cyl_mean|) [N], ``warnings``.
    """

    key = "friction"
    title = "FrictionCalibration (thesis 4.1.2.2, eqs. 4.4-4.10)"

    def __init__(self, machine=None, imu_corrections=None, line_drop: LineDrop | None = None,
                 functions: Sequence[str] | None = None, reference: str = "compensated",
                 k_tanh: float = K_TANH_DEFAULT, nonnegative: bool = True, bin_width: float = 0.005,
                 pose_tolerance: float = 0.02, max_reference_speed: float = DEFAULT_MAX_REFERENCE_SPEED,
                 trim: float = DEFAULT_TRIM, min_duration: float = 1.5, step: int = DEFAULT_STEP,
                 velocity_term: bool = False, pressure_offsets=None):
        self.machine = machine
        self.imu_corrections = imu_corrections
        self.line_drop = line_drop
        self.functions = functions
        self.velocity_term = velocity_term
        self.reference = reference
        self.k_tanh = k_tanh
        self.nonnegative = nonnegative
        self.bin_width = bin_width
        self.pose_tolerance = pose_tolerance
        self.max_reference_speed = max_reference_speed
        self.trim = trim
        self.min_duration = min_duration
        self.step = step
        self.pressure_offsets = pressure_offsets

    # -- shared by fit and score
    def _movements(self, lm, recs, warnings):
        fns = list(self.functions) if self.functions is not None else list(lm.functions)
        moves = []  # (fn, key, segment, stroke, f_raw, p_a, p_b, v, X)
        for name, rec in recs:
            kin = analyse_recording(name, rec, lm, self.imu_corrections, self.step,
                                    pressure_offsets=self.pressure_offsets)
            for fn in fns:
                for seg in movement_segments(kin, fn, lm, DEFAULT_STANDSTILL_VELOCITY, self.trim,
                                             self.min_duration, 0.05):
                    warnings.extend(seg.warnings)
                    if not seg.box.any():
                        continue
                    b = seg.box
                    v = kin.stroke_velocity[fn][b]
                    f, pa, pb = _function_forces(lm, fn, kin.pressures[f"{fn}_a"][b], kin.pressures[f"{fn}_b"][b],
                                                 v, self.line_drop,
                                                 None if kin.oil_temperature is None else kin.oil_temperature[b],
                                                 (self.pressure_offsets or {}).get("cavitation_pressure"))
                    X = _friction_regressors(lm, fn, pa, pb, v, self.k_tanh)
                    key = _group_key(kin, fn, b, self.pose_tolerance) + (rec.meta.get("load_case"),)
                    moves.append((fn, key, seg, kin.strokes[fn][b], f, pa, pb, v, X))
        return fns, moves

    @staticmethod
    def _at(centres, curve, s):
        """Interpolate a binned curve (n_bins,) or (n_bins, k) at strokes s (NaN outside)."""
        curve = np.asarray(curve, dtype=float)
        if curve.ndim == 1:
            ok = np.isfinite(curve)
            if not ok.any():
                return np.full(np.shape(s), np.nan)
            return np.interp(s, centres[ok], curve[ok], left=np.nan, right=np.nan)
        return np.column_stack([FrictionCalibration._at(centres, curve[:, j], s) for j in range(curve.shape[1])])

    def _rows(self, moves, refs):
        """Per-sample (y = F_raw − F_cyl_mean, A, X, d, speed, function, movement, F_cyl_mean, D)."""
        out = {k: [] for k in ("y", "A", "X", "d", "speed", "fn", "mov", "fmean", "D")}
        for k, (fn, key, seg, s, f, _pa, _pb, v, X) in enumerate(moves):
            ref = refs.get((fn, key))
            if ref is None:
                continue
            centres, fmean, dref = ref
            fm = self._at(centres, fmean, s)
            D = self._at(centres, dref, s)
            if self.reference == "mean":
                D = np.zeros_like(D)
            y = f - fm
            d = float(seg.direction)
            A = d * X - D
            if self.velocity_term:  # nuisance c_v·v: viscous friction and any line drop left (both ∝ v)
                A = np.column_stack([A, np.asarray(v, dtype=float)])
            ok = np.isfinite(y) & np.all(np.isfinite(A), axis=1)
            for name, val in (("y", y), ("A", A), ("X", X), ("speed", np.abs(v)), ("fmean", fm), ("D", D)):
                out[name].append(val[ok])
            n = int(np.count_nonzero(ok))
            out["d"].append(np.full(n, d))
            out["fn"].append(np.full(n, seg.function, dtype=object))
            out["mov"].append(np.full(n, k))
        if not out["y"]:
            return None
        return {k: np.concatenate(v) for k, v in out.items()}

    def fit(self, recordings) -> FrictionCalibration:
        """Fit k1, k2, k3 from boom and bucket up/down movements at several speeds.

        Parameters
        ----------
        recordings : Recording, path, or list of them
            Movements of the empty loader; per function and pose at least one slow up and one
            slow down movement (the F_load reference) and movements at further speeds.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            If no function has a slow up and down reference movement, or on an unknown
            ``reference``.
        """
        if self.reference not in ("compensated", "mean"):
            raise ValueError(f"reference={self.reference!r}: expected 'compensated' or 'mean'")
        lm = self._loader_model()
        recs = as_recordings(recordings)
        warnings: list[str] = []
        fns, moves = self._movements(lm, recs, warnings)
        refs = {}
        for fn in fns:
            for key in sorted({m[1] for m in moves if m[0] == fn}, key=str):
                cand = [m for m in moves if m[0] == fn and m[1] == key]
                ups = [m for m in cand if m[2].direction > 0]
                dns = [m for m in cand if m[2].direction < 0]
                if not ups or not dns:
                    warnings.append(f"{fn} at pose {key}: no slow up and down movement for the F_load reference; "
                                    f"{len(cand)} movement(s) not used")
                    continue
                up = min(ups, key=lambda m: m[2].speed)
                dn = min(dns, key=lambda m: m[2].speed)
                for m in (up, dn):
                    if m[2].speed > self.max_reference_speed:
                        warnings.append(f"{m[2].recording}: the {fn} reference movement is too fast "
                                        f"({m[2].speed * 1e3:.1f} mm/s > {self.max_reference_speed * 1e3:.1f} mm/s): "
                                        "F_load of eq. 4.4 is biased")
                lo = max(np.nanmin(up[3]), np.nanmin(dn[3]))
                hi = min(np.nanmax(up[3]), np.nanmax(dn[3]))
                if not hi - lo > 2 * self.bin_width:
                    warnings.append(f"{fn} at pose {key}: slow up and down movements do not overlap in stroke")
                    continue
                edges = np.arange(lo, hi + self.bin_width, self.bin_width)
                cu, _ = binned_mean(up[3], up[4], edges, 2)
                cd, _ = binned_mean(dn[3], dn[4], edges, 2)
                xu = np.column_stack([binned_mean(up[3], up[8][:, j], edges, 2)[0] for j in range(3)])
                xd = np.column_stack([binned_mean(dn[3], dn[8][:, j], edges, 2)[0] for j in range(3)])
                fmean = 0.5 * (cu + cd)  # eq. 4.4
                if np.count_nonzero(np.isfinite(fmean)) < 3:
                    warnings.append(f"{fn} at pose {key}: slow up and down movements share fewer than 3 stroke "
                                    "bins; no F_load reference")
                    continue
                refs[(fn, key)] = (0.5 * (edges[1:] + edges[:-1]), fmean, 0.5 * (xu - xd))
        data = self._rows(moves, refs)
        if data is None:
            raise ValueError("FrictionCalibration: no function has a slow up and down reference movement. "
                             + "; ".join(warnings))
        A, y = data["A"], data["y"]
        if self.nonnegative:
            from scipy.optimize import lsq_linear

            k = lsq_linear(A, y, bounds=(0.0, np.inf)).x
        else:
            k = np.linalg.lstsq(A, y, rcond=None)[0]
        self.velocity_coefficient_ = float(k[3]) if self.velocity_term else 0.0
        # identifiability: with the compensated reference every reference pair only measures its
        # mean friction ½ k·(X_up + X_down); the split between the pressure terms and k3 (and so
        # the up/down difference) needs movements at other seal loads (a payload, other speeds)
        An = A / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
        sv = np.linalg.svd(An, compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
        dof = max(y.size - A.shape[1], 1)
        sigma2 = float(np.sum((y - A @ k) ** 2)) / dof
        try:
            k_std = np.sqrt(np.clip(np.diag(np.linalg.inv(A.T @ A)) * sigma2, 0, None))[:3]
        except np.linalg.LinAlgError:
            k_std = np.full(3, np.inf)
        if cond > 100.0:  # project choice: 496 without, 51 with a loaded pair on the reference plant
            warnings.append(f"k1, k2, k3 are poorly separated by these movements (condition {cond:.0f}): the seal "
                            "loads hardly vary between them; add slow up/down movements with a test weight "
                            "(meta['load_case']) so that the pressure dependence and the up/down difference "
                            "of the friction are identifiable")
        self.coefficients_ = FrictionCoefficients(float(k[0]), float(k[1]), float(k[2]), float(self.k_tanh))
        kk = np.array([k[0], k[1], k[2]])
        self.f_load_ = {key: (c, fm - (0.0 if self.reference == "mean" else dref @ kk)) for key, (c, fm, dref) in refs.items()}
        f_meas = np.abs(y + data["D"] @ kk)  # |F_raw − F_load| (eq. 4.9) with the fitted reference
        f_mod = data["X"] @ kk
        res = f_meas - f_mod
        ss_tot = float(np.sum((f_meas - f_meas.mean()) ** 2))
        self.samples_ = {"function": data["fn"], "f_measured": f_meas, "f_model": f_mod,
                         "f_seal_piston": data["X"][:, 0], "f_seal_rod": data["X"][:, 1], "speed": data["speed"]}
        self.recordings_ = [n for n, _ in recs]
        self.report_ = {
            "n_samples": int(y.size),
            "n_movements": len(np.unique(data["mov"])),
            "r2": 1.0 - float(np.sum(res**2)) / ss_tot if ss_tot > 0 else float("nan"),
            "residual_rms": float(np.sqrt(np.mean(res**2))),
            "residual_max": float(np.max(np.abs(res))),
            "f_measured_mean": float(np.mean(f_meas)),
            "reference_bias": float(np.mean(np.abs(data["D"] @ kk))),
            "condition": cond,
            "k_std": k_std.tolist(),
            "speeds": sorted({round(m[2].speed, 4) for m in moves}),
            "warnings": warnings,
        }
        return self

    def score(self, recordings) -> float:
        """R² of the fitted friction model on other movements (eq. 4.9 with the fitted F_load).

        The held-out movements must be at poses of the fit's references.

        Returns
        -------
        float
            1 − SS_res / SS_tot of the friction magnitude over the held-out samples [-].
        """
        self._check_fitted()
        lm = self._loader_model()
        _, moves = self._movements(lm, as_recordings(recordings), [])
        c = self.coefficients_
        kk = np.array([c.k1, c.k2, c.k3])
        ym, ys = [], []
        for fn, key, _seg, s, f, _pa, _pb, _v, X in moves:
            ref = self.f_load_.get((fn, key))
            if ref is None:
                continue
            fl = self._at(ref[0], ref[1], s)
            fm = np.abs(f - fl)
            ok = np.isfinite(fm)
            ym.append(fm[ok])
            ys.append((X @ kk)[ok])
        if not ym:
            raise ValueError("no held-out movement matches a reference pose of the fit")
        y, m = np.concatenate(ym), np.concatenate(ys)
        return 1.0 - float(np.sum((y - m) ** 2)) / float(np.sum((y - y.mean()) ** 2))

    def _values(self):
        c = self.coefficients_
        return {"k1": (c.k1, "1"), "k2": (c.k2, "1"), "k3": (c.k3, "N"), "k_tanh": (c.k_tanh, "s/m")}

    def _plot(self, plt):
        s = self.samples_
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.5))
        for fn in sorted(set(s["function"].tolist())):
            m = s["function"] == fn
            a1.plot(s["f_seal_piston"][m] / 1e3, s["f_measured"][m] / 1e3, ".", ms=2, label=str(fn))
        a1.set_xlabel("Σ F_sealPiston [kN]")
        a1.set_ylabel("|F_raw − F_load| [kN] (eq. 4.9)")
        a1.set_title("Measured friction over seal load (fig. 4.11)")
        a1.grid(True, alpha=0.3)
        a1.legend(fontsize=8)
        a2.plot(s["f_model"] / 1e3, s["f_measured"] / 1e3, ".", ms=2)
        lim = [0, max(np.max(s["f_model"]), np.max(s["f_measured"])) / 1e3]
        a2.plot(lim, lim, "k-", lw=0.8)
        c = self.coefficients_
        a2.set_title(f"k1={c.k1:.3f}, k2={c.k2:.3f}, k3={c.k3:.0f} N, R²={self.report_['r2']:.2f}")
        a2.set_xlabel("model (eq. 4.8) [kN]")
        a2.set_ylabel("measured [kN]")
        a2.grid(True, alpha=0.3)
        fig.tight_layout()
        return fig


# =============================================================================================
class LineDropCalibration(CalibrationProcedure):
    """Line pressure drop from a slow and fast lift with unchanged payload (A.8, eq. A.26).

    The slowest lifting movement is the reference (its drop is accounted for with the laminar
    model, ``identify_line_drop(v_slow=...)``); every faster lift gives Δp_B by eq. A.26 from
    the pressures at matching strokes. Δp_B over the flow Q_B = A_B v (A_B summed over the
    function's cylinders, as :class:`dynweisys.hydraulics.LineDrop` applies it) is fitted by a
    laminar resistance (eq. A.19), optionally plus a quadratic term.

    Eq. A.26 assumes equal friction in both lifts (A.24). Seal friction has a part that grows
    with the speed (viscous, c·v); it is odd in v and independent of the pressures like the
    laminar drop, so at one oil temperature the fitted "line drop" is the sum of both. The two
    differ in one respect: the drop scales with the oil's viscosity η(T) (eq. A.19), the seal's
    film much less. Given speed runs at two or more oil temperatures (recording channel
    ``oil_temp``; e.g. after a cold start and warm), each temperature gets its own slow
    reference, and the increments of all fast lifts are fitted at once by

        ΔΔp_B = R_lam · η(T)/η(T_ref) · A_B Δv  [+ R_quad · Δ(Q²)]  +  c · Δv / (A_B (α² + 1)),

    which separates R_lam (at T_ref) from the viscous seal friction c [N s/m]; both go into
    :attr:`line_drop_` (its ``seal_viscous`` and ``temperature``), and the weigher scales the
    drop with the recording's oil temperature. At one temperature c is 0 and the report says
    that the drop includes the viscous friction.

    Parameters
    ----------
    machine : str, Path, LoaderModel or None
        Nominal machine description.
    imu_corrections : mapping, optional
        IMU corrections for the position detection.
    function : str or sequence of str
        Hydraulic function(s) whose lines are identified (the thesis: the boom). With several,
        each is identified on its own up movements in the recordings (e.g. the bucket's on its
        speed runs) and the record entry holds all of them: a tilt cylinder with a long line
        (the wheel loader's Z-bar) has a line drop of several kN at 70 mm/s that the friction
        fit otherwise takes for friction.
    friction : FrictionCoefficients or None
        If given, the difference of the (pressure-dependent) friction between the two lifts is
        removed before eq. A.26, which otherwise assumes equal friction (A.24).
    quadratic : bool
        Also fit a quadratic (turbulent) term (needs at least two fast speeds).
    min_speed_ratio : float
        A lift counts as "fast" if its speed is at least this multiple of the slow one.
    bin_width : float
        Stroke bin for matching positions [m].
    trim, min_duration : float
        Box trim and shortest box [s].
    step : int
        Decimation.
    pressure_offsets : mapping of channel to float, optional
        Zero offsets of the pressure sensors [Pa] from :class:`PressureOffsetCalibration`
        (``{"p_boom_a": ...}``), subtracted from the readings before everything else.
    temperature_tolerance : float
        Lifts whose mean oil temperatures differ by less than this are one temperature [K].
    min_temperature_span : float
        Smallest span of the oil temperatures that separates the viscous seal friction [K];
        below it (or without ``oil_temp``) c = 0.
    nu_40, nu_100 : float
        The oil's kinematic viscosity at 40 °C and 100 °C [m²/s] (data sheet; default ISO VG 46).

    Attributes
    ----------
    line_drop_ : LineDrop
    dp_b_ : ndarray
        Δp_B per fast lift [Pa] (eq. A.26: line drop plus the viscous friction's share),
        ``speeds_`` their stroke speeds [m/s], ``temperatures_`` their oil temperatures [K].
    seal_viscous_ : float
        c [N s/m] (0 if not separated).
    report_ : dict
        ``n_samples``, ``slow_speed``, ``speeds``, ``temperatures``, ``dp_b`` [Pa], ``dp_a``
        [Pa], ``dp_b_line`` (the drop alone), ``residual_rms`` [Pa], ``separated``,
        ``warnings``.
    """

    key = "line_drop"
    title = "LineDropCalibration (thesis A.8, eq. A.26)"

    def __init__(self, machine=None, imu_corrections=None, function: str = "boom",
                 friction: FrictionCoefficients | None = None, quadratic: bool = False,
                 min_speed_ratio: float = 2.0, bin_width: float = 0.01, trim: float = DEFAULT_TRIM,
                 min_duration: float = 1.0, step: int = DEFAULT_STEP, pressure_offsets=None,
                 temperature_tolerance: float = 3.0, min_temperature_span: float = 8.0,
                 nu_40: float = hy.ISO_VG46[0], nu_100: float = hy.ISO_VG46[1]):
        self.machine = machine
        self.imu_corrections = imu_corrections
        self.function = function
        self.friction = friction
        self.quadratic = quadratic
        self.min_speed_ratio = min_speed_ratio
        self.bin_width = bin_width
        self.trim = trim
        self.min_duration = min_duration
        self.step = step
        self.pressure_offsets = pressure_offsets
        self.temperature_tolerance = temperature_tolerance
        self.min_temperature_span = min_temperature_span
        self.nu_40 = nu_40
        self.nu_100 = nu_100

    def fit(self, recordings) -> LineDropCalibration:
        """Identify the line drop of ``function`` from lifting movements at different speeds.

        Parameters
        ----------
        recordings : Recording, path, or list of them
            At least one slow and one fast up movement of the function, same payload; for the
            viscous seal friction the same at a second oil temperature.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Without a slow and a fast lift over a common stroke range.
        """
        if not isinstance(self.function, str):
            return self._fit_several(recordings, list(self.function))
        self.per_function_ = {self.function: self}
        lm = self._loader_model()
        recs = as_recordings(recordings)
        fn = self.function
        cyl = lm.spec.cylinders_of(fn)
        if not cyl:
            raise ValueError(f"machine has no hydraulic function {fn!r}")
        a_a, a_b = sum(c.area_a for c in cyl), sum(c.area_b for c in cyl)
        alpha = a_a / a_b  # eq. A.17
        warnings: list[str] = []
        lifts = []
        for name, rec in recs:
            kin = analyse_recording(name, rec, lm, self.imu_corrections, self.step,
                                    pressure_offsets=self.pressure_offsets)
            for seg in movement_segments(kin, fn, lm, DEFAULT_STANDSTILL_VELOCITY, self.trim, self.min_duration, 0.05):
                warnings.extend(seg.warnings)
                if seg.direction > 0 and seg.box.any():
                    b = seg.box
                    temp = (float(np.nanmean(kin.oil_temperature[b]))
                            if kin.oil_temperature is not None and np.isfinite(kin.oil_temperature[b]).any()
                            else math.nan)
                    lifts.append((seg, kin.strokes[fn][b], kin.pressures[f"{fn}_a"][b], kin.pressures[f"{fn}_b"][b],
                                  kin.stroke_velocity[fn][b], temp))
        if len(lifts) < 2:
            raise ValueError(f"LineDropCalibration needs a slow and a fast lift of {fn!r}; found {len(lifts)}. "
                             + "; ".join(warnings))
        groups = self._temperature_groups(lifts)
        rows = []  # (speed, v_slow, temperature, dp_b)
        n_used = 0
        for group in groups:
            group.sort(key=lambda x: x[0].speed)
            slow = group[0]
            v_slow = slow[0].speed
            fast = [x for x in group[1:] if x[0].speed >= self.min_speed_ratio * v_slow]
            for seg, s, pa, pb, _v, temp in fast:
                lo = max(np.nanmin(s), np.nanmin(slow[1]))
                hi = min(np.nanmax(s), np.nanmax(slow[1]))
                if not hi - lo > 2 * self.bin_width:
                    warnings.append(f"{seg.recording}: lift at {seg.speed * 1e3:.0f} mm/s does not overlap the slow lift")
                    continue
                edges = np.arange(lo, hi + self.bin_width, self.bin_width)
                pa1, _ = binned_mean(slow[1], slow[2], edges, 2)
                pb1, _ = binned_mean(slow[1], slow[3], edges, 2)
                pa2, _ = binned_mean(s, pa, edges, 2)
                pb2, _ = binned_mean(s, pb, edges, 2)
                ok = np.isfinite(pa1) & np.isfinite(pb1) & np.isfinite(pa2) & np.isfinite(pb2)
                if np.count_nonzero(ok) < 2:
                    continue
                pa1, pb1, pa2, pb2 = pa1[ok], pb1[ok], pa2[ok], pb2[ok]
                if self.friction is not None:
                    # remove the friction difference between the lifts from the A-side (A.24 without
                    # the equal-friction assumption): α Δ(p_A) − Δ(p_B) loses ΔF_friction / A_B
                    f1 = hy.function_friction_force(pa1, pb1, v_slow, cyl, self.friction)
                    f2 = hy.function_friction_force(pa2, pb2, seg.speed, cyl, self.friction)
                    pa2 = pa2 - (f2 - f1) / a_a
                dp_b, _ = hy.identify_line_drop(pa1, pb1, pa2, pb2, alpha, seg.speed, a_b, v_slow)
                rows.append((seg.speed, v_slow, temp, dp_b))
                n_used += int(s.size)
            n_used += int(slow[1].size)
        if not rows:
            if not any(len(g) > 1 for g in groups):
                raise ValueError(f"no lift of {fn!r} is {self.min_speed_ratio}x faster than the slowest at its oil temperature")
            raise ValueError("no fast lift overlaps the slow lift in stroke")
        speeds, v_slows, temps, dps = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
        known_t = temps[np.isfinite(temps)]
        separated = known_t.size == temps.size and np.ptp(known_t) >= self.min_temperature_span
        t_ref = float(self._reference_temperature(groups)) if known_t.size == temps.size else None
        ratio = (hy.viscosity_ratio(temps, t_ref, self.nu_40, self.nu_100) if t_ref is not None
                 else np.ones_like(temps))
        # Δp_B(v) = R(T) Q + R_q Q|Q| (+ the viscous friction's share) with Q = A_B v, through the
        # increments against each temperature's slow lift: identify_line_drop returned the fast
        # lift's drop under the laminar model, dps·(1 − v_s/v_f) is the increment itself
        q_f, q_s = a_b * speeds, a_b * v_slows
        incr = dps * (1.0 - v_slows / speeds)
        cols = [ratio * (q_f - q_s)]
        if self.quadratic:
            if np.unique(np.round(speeds, 3)).size < 2:
                warnings.append("quadratic line drop needs two fast speeds; fitted laminar only")
            else:
                cols.append(q_f**2 - q_s**2)
        if separated:
            cols.append((speeds - v_slows) / (a_b * (alpha**2 + 1.0)))
        elif known_t.size and np.ptp(known_t) > 0:
            warnings.append(f"oil temperatures span {np.ptp(known_t):.1f} K < {self.min_temperature_span:.0f} K: "
                            "the line drop includes the viscous seal friction")
        from scipy.optimize import nnls

        A = np.column_stack(cols)
        coef, _ = nnls(A, incr)
        r_lam = float(coef[0])
        r_q = float(coef[1]) if self.quadratic and len(cols) > (2 if separated else 1) else 0.0
        c_visc = float(coef[-1]) if separated else 0.0
        if separated and (r_lam == 0.0 or c_visc == 0.0):
            warnings.append("the two oil temperatures did not split line drop and viscous friction "
                            f"(R_lam={r_lam:.3g}, c={c_visc:.3g} at the bound 0)")
        self.seal_viscous_ = c_visc
        self.line_drop_ = LineDrop(laminar={fn: r_lam}, quadratic={fn: r_q} if r_q else {},
                                   seal_viscous={fn: c_visc} if c_visc else {},
                                   temperature=t_ref, nu_40=self.nu_40, nu_100=self.nu_100)
        line = hy.line_pressure_drop(q_f, r_lam * ratio, r_q)
        model_dp = (A @ coef) / (1.0 - v_slows / speeds)
        self.speeds_ = speeds
        self.temperatures_ = temps
        self.dp_b_ = dps
        self.slow_speed_ = float(np.min(v_slows))
        self.recordings_ = [n for n, _ in recs]
        self.report_ = {
            "n_samples": n_used,
            "alpha": alpha,
            "slow_speed": self.slow_speed_,
            "speeds": speeds.tolist(),
            "temperatures": temps.tolist(),
            "reference_temperature": math.nan if t_ref is None else t_ref,
            "separated": bool(separated),
            "seal_viscous": c_visc,
            "dp_b": dps.tolist(),
            "dp_a": (alpha * dps).tolist(),
            "dp_b_model": np.asarray(model_dp).tolist(),
            "dp_b_line": np.asarray(line).tolist(),
            "residual_rms": float(np.sqrt(np.mean((dps - model_dp) ** 2))),
            "warnings": warnings,
        }
        return self

    def _temperature_groups(self, lifts) -> list[list]:
        """Lifts grouped by oil temperature (within ``temperature_tolerance``), in the order the
        temperatures first appear; lifts without a temperature form one group."""
        groups: list[tuple[float, list]] = []
        for x in lifts:
            t = x[-1]
            for i, (t0, members) in enumerate(groups):
                same = (math.isnan(t) and math.isnan(t0)) or abs(t - t0) < self.temperature_tolerance
                if same:
                    members.append(x)
                    groups[i] = (t0, members)
                    break
            else:
                groups.append((t, [x]))
        return [m for _, m in groups]

    @staticmethod
    def _reference_temperature(groups) -> float:
        """T_ref: the mean oil temperature of the largest group (of equal ones, the first listed)."""
        best = max(groups, key=len)
        return float(np.mean([x[-1] for x in best]))

    def _fit_several(self, recordings, functions: list[str]) -> LineDropCalibration:
        """One identification per function on the same recordings; merged line drop and report."""
        if not functions:
            raise ValueError("LineDropCalibration needs at least one function")
        params = self.get_params()
        self.per_function_ = {}
        for fn in functions:
            self.per_function_[fn] = type(self)(**{**params, "function": fn}).fit(recordings)
        first = self.per_function_[functions[0]]
        temps = {e.line_drop_.temperature for e in self.per_function_.values()}
        if len(temps) > 1:
            # one reference temperature for the entry: the first function's (every laminar
            # resistance is rescaled to it by the viscosity ratio)
            t_ref = first.line_drop_.temperature
            lam = {fn: (e.line_drop_.resistance(fn, t_ref) if t_ref is not None else e.line_drop_.laminar[fn])
                   for fn, e in self.per_function_.items()}
        else:
            t_ref = temps.pop()
            lam = {fn: e.line_drop_.laminar[fn] for fn, e in self.per_function_.items()}
        self.line_drop_ = LineDrop(laminar=lam,
                                   quadratic={fn: e.line_drop_.quadratic[fn] for fn, e in self.per_function_.items()
                                              if fn in e.line_drop_.quadratic},
                                   seal_viscous={fn: e.line_drop_.seal_viscous[fn] for fn, e in self.per_function_.items()
                                                 if fn in e.line_drop_.seal_viscous},
                                   temperature=t_ref, nu_40=self.nu_40, nu_100=self.nu_100)
        self.speeds_, self.dp_b_, self.slow_speed_ = first.speeds_, first.dp_b_, first.slow_speed_
        self.temperatures_, self.seal_viscous_ = first.temperatures_, first.seal_viscous_
        self.recordings_ = first.recordings_
        self.report_ = {"n_samples": sum(e.report_["n_samples"] for e in self.per_function_.values()),
                        "per_function": {fn: {k: v for k, v in e.report_.items() if k != "warnings"}
                                         for fn, e in self.per_function_.items()},
                        "residual_rms": {fn: e.report_["residual_rms"] for fn, e in self.per_function_.items()},
                        "warnings": [w for e in self.per_function_.values() for w in e.report_["warnings"]]}
        return self

    def _values(self):
        out = {}
        for fn, e in self.per_function_.items():
            out.update({f"{fn}_laminar": (self.line_drop_.laminar.get(fn, 0.0), "Pa s/m^3"),
                        f"{fn}_quadratic": (self.line_drop_.quadratic.get(fn, 0.0), "Pa s^2/m^6"),
                        f"{fn}_seal_viscous": (self.line_drop_.seal_viscous.get(fn, 0.0), "N s/m"),
                        f"{fn}_speeds": (e.speeds_.tolist(), "m/s"),
                        f"{fn}_dp_b": (e.dp_b_.tolist(), "Pa")})
            if self.line_drop_.temperature is not None:
                out[f"{fn}_temperatures"] = (e.temperatures_.tolist(), "K")
        if self.line_drop_.temperature is not None:
            out.update({"oil_temperature": (self.line_drop_.temperature, "K"),
                        "oil_nu_40": (self.line_drop_.nu_40, "m^2/s"),
                        "oil_nu_100": (self.line_drop_.nu_100, "m^2/s")})
        return out

    def _plot(self, plt):
        fig, axes = plt.subplots(1, len(self.per_function_), figsize=(6 * len(self.per_function_), 4), squeeze=False)
        lm = self._loader_model()
        ld = self.line_drop_
        for ax, (fn, e) in zip(axes[0], self.per_function_.items(), strict=True):
            v = np.linspace(0, max(e.speeds_) * 1.1, 50)
            q = sum(c.area_b for c in lm.spec.cylinders_of(fn)) * v
            temps = e.temperatures_
            levels = [math.nan] if not np.isfinite(temps).any() else sorted({round(float(t), 1) for t in temps})
            for k, t in enumerate(levels):
                sel = np.isnan(temps) if math.isnan(t) else np.abs(temps - t) < 0.5
                lab = "" if math.isnan(t) else f" at {t - 273.15:.0f} °C"
                ax.plot(e.speeds_[sel] * 1e3, e.dp_b_[sel] / 1e5, "o", color=f"C{k}", label=f"Δp_B by eq. A.26{lab}")
                tt = None if math.isnan(t) else t
                ax.plot(v * 1e3, ld.drop(fn, q, tt) / 1e5, "-", color=f"C{k}", label=f"line drop{lab}")
            if ld.seal_viscous.get(fn, 0.0):
                a_b = sum(c.area_b for c in lm.spec.cylinders_of(fn))
                alpha = sum(c.area_a for c in lm.spec.cylinders_of(fn)) / a_b
                ax.plot(v * 1e3, ld.seal_viscous[fn] * v / (a_b * (alpha**2 + 1)) / 1e5, "k--",
                        label=f"viscous seal friction c={ld.seal_viscous[fn]:.0f} N s/m")
            ax.set_xlabel("stroke velocity [mm/s]")
            ax.set_ylabel("Δp_B [bar]")
            ax.set_title(f"Line pressure drop, {fn} (A.8)")
            ax.grid(True, alpha=0.3)
            ax.legend()
        fig.tight_layout()
        return fig


# =============================================================================================
class CommonSystemCalibration(CalibrationProcedure):
    """Two-point calibration of the common weighing system (A.7, eq. A.16).

    m_common = a F_BMcyl_raw@position + b: the raw boom force (eq. 4.3, no friction
    compensation) is averaged where the boom stroke passes ``stroke_boom ± window/2`` during a
    boom-up movement with the bucket at ``stroke_bucket``; two (or more) known payloads give a
    and b by a straight line.

    Parameters
    ----------
    machine : str, Path, LoaderModel or None
        Nominal machine description.
    stroke_boom, stroke_bucket : float
        Calibrated measuring position [m] (thesis A.7 used 1.167 m and 1.202 m on its loader);
        default the middle of each function's stroke range.
    window : float
        Width of the boom-stroke window [m].
    bucket_tolerance : float
        Largest accepted deviation of the bucket stroke from ``stroke_bucket`` [m].
    imu_corrections : mapping, optional
        IMU corrections for the position detection.
    function : str
        The lifting function (boom).
    step : int
        Decimation (1 = every sample; the window is short).
    pressure_offsets : mapping of channel to float, optional
        Zero offsets of the pressure sensors [Pa] from :class:`PressureOffsetCalibration`
        (``{"p_boom_a": ...}``), subtracted from the readings before everything else.

    Attributes
    ----------
    a_, b_ : float
        [kg/N], [kg].
    forces_ : ndarray
        F_raw at the position per recording [N]; ``payloads_`` the known masses [kg].
    report_ : dict
    """

    key = "common_system"
    title = "CommonSystemCalibration (thesis A.7, eq. A.16)"

    def __init__(self, machine=None, stroke_boom: float | None = None, stroke_bucket: float | None = None,
                 window: float = 0.02, bucket_tolerance: float = 0.02, imu_corrections=None,
                 function: str = "boom", step: int = 2, pressure_offsets=None):
        self.machine = machine
        self.stroke_boom = stroke_boom
        self.stroke_bucket = stroke_bucket
        self.window = window
        self.bucket_tolerance = bucket_tolerance
        self.imu_corrections = imu_corrections
        self.function = function
        self.step = step
        self.pressure_offsets = pressure_offsets

    def fit(self, recordings, payloads: Sequence[float] | None = None) -> CommonSystemCalibration:
        """Fit a, b from boom-up recordings with known payloads.

        Parameters
        ----------
        recordings : list of Recording or paths
            One boom-up movement through the measuring position per known payload.
        payloads : sequence of float, optional
            The known payloads [kg], one per recording; default ``meta['known_payload']`` of
            each recording (what the operator typed in).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Fewer than two recordings, unknown payloads, equal forces, or a recording that does
            not pass the measuring position while lifting.
        """
        lm = self._loader_model()
        recs = as_recordings(recordings)
        if payloads is None:
            try:
                payloads = [float(r.meta["known_payload"]) for _, r in recs]
            except KeyError as exc:
                raise ValueError("give payloads=[...] or meta['known_payload'] in every recording") from exc
        payloads = [float(p) for p in payloads]
        if len(payloads) != len(recs) or len(recs) < 2:
            raise ValueError(f"need >= 2 recordings with one known payload each, got {len(recs)} / {len(payloads)}")
        fn = self.function
        others = [f for f in lm.functions if f != fn]
        cyl = lm.spec.cylinders_of(fn)

        def mid(f):
            c = lm.spec.cylinders_of(f)[0]
            return 0.5 * (c.stroke_min + c.stroke_max)

        self.stroke_boom_ = float(self.stroke_boom) if self.stroke_boom is not None else mid(fn)
        self.stroke_bucket_ = (float(self.stroke_bucket) if self.stroke_bucket is not None
                               else (mid(others[0]) if others else float("nan")))
        forces, warnings, n = [], [], 0
        for (name, rec), _m in zip(recs, payloads, strict=True):
            kin = analyse_recording(name, rec, lm, self.imu_corrections, self.step,
                                    pressure_offsets=self.pressure_offsets)
            s, v = kin.strokes[fn], kin.stroke_velocity[fn]
            with np.errstate(invalid="ignore"):
                sel = (np.abs(s - self.stroke_boom_) <= 0.5 * self.window) & (v > DEFAULT_STANDSTILL_VELOCITY)
            if not sel.any():
                raise ValueError(f"{name}: the {fn} does not pass stroke {self.stroke_boom_} m while lifting")
            for o in others:
                dev = float(np.nanmedian(kin.strokes[o][sel])) - self.stroke_bucket_
                if abs(dev) > self.bucket_tolerance:
                    warnings.append(f"{name}: {o} stroke is {dev * 1e3:+.0f} mm off the calibrated position")
            f = hy.function_raw_force(kin.pressures[f"{fn}_a"][sel], kin.pressures[f"{fn}_b"][sel], cyl)
            forces.append(float(np.nanmean(f)))
            n += int(np.count_nonzero(sel))
        F, M = np.array(forces), np.array(payloads)
        if np.ptp(F) <= 0:
            raise ValueError("the raw forces of the calibration lifts are equal: a, b not determinable")
        a, b = np.polyfit(F, M, 1)  # two points: a = Δm/ΔF, b = m0 − a F0 (A.7)
        self.a_, self.b_ = float(a), float(b)
        self.forces_, self.payloads_ = F, M
        self.recordings_ = [nm for nm, _ in recs]
        res = M - (a * F + b)
        self.report_ = {"n_samples": n, "forces": F.tolist(), "payloads": M.tolist(),
                        "residual_rms": float(np.sqrt(np.mean(res**2))), "warnings": warnings}
        return self

    def predict(self, f_raw):
        """Payload of the common system, eq. A.16 [kg], from F_raw at the position [N]."""
        self._check_fitted()
        return self.a_ * np.asarray(f_raw, dtype=float) + self.b_

    def _values(self):
        return {"a": (self.a_, "kg/N"), "b": (self.b_, "kg"), "stroke_boom": (self.stroke_boom_, "m"),
                "stroke_bucket": (self.stroke_bucket_, "m"), "window": (float(self.window), "m")}

    def _plot(self, plt):
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(self.forces_ / 1e3, self.payloads_, "o", label="calibration lifts")
        f = np.linspace(min(self.forces_) * 0.9, max(self.forces_) * 1.1, 10)
        ax.plot(f / 1e3, self.predict(f), "-", label=f"a={self.a_:.4g} kg/N, b={self.b_:.0f} kg")
        ax.set_xlabel("F_BMcyl_raw at the position [kN]")
        ax.set_ylabel("payload [kg]")
        ax.set_title("Common system (A.7)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        return fig
