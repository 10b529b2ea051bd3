"""IMU mounting (3.5) and output (3.6) calibration from static poses.

Two procedures: :class:`ImuOutputCalibration` fits the units' offsets and scales on a bench
(thesis 3.6, the units turned to known angles against gravity); :class:`ImuCalibration` fits the
mounting angles (and, without a bench, the offsets and scales as far as the poses see them) from
the machine's static poses.

At standstill an IMU measures only gravity's reaction: in sensor axes, with the part at absolute
pitch ψ (R_y sense) and the sensor mounted at φ_mount on it (``v_part = R_y(−φ_mount) v_sensor``,
eq. 3.4), the true specific force is

    f_sensor = R_y(φ_mount − ψ) [0, 0, g]ᵀ = g [sin(φ_mount − ψ), 0, cos(φ_mount − ψ)]ᵀ,

and the raw output per axis is ``f_raw = f_sensor / scale + offset`` (the inverse of
:class:`dynweisys.position.ImuCorrection`, 3.6). The parts' pitches are tied together by the
machine: ψ_chassis = φ_tilt, ψ_boom = φ_tilt + φ_BM, ψ_tool = φ_tilt + φ_BM + φ_4.

The fit is a least-squares problem over all static poses at once: unknowns are, per IMU, φ_mount,
the x and z offsets and scales, and per pose the angles that are not known. What is known
comes with the pose: the machine levelled (φ_tilt), the boom horizontal (ψ_boom = 0, thesis
3.5), cylinders at an end stop (φ_BM, φ_4 from the machine description's stroke limits, thesis
3.5 for S2/S4), or joint angles measured otherwise. Free pose angles leave only |f| = g, which
still constrains offsets and scales; known angles fix the mounting angles. Weak priors (nominal
mounting angle, zero offset, unit scale) keep directions the poses cannot see at their nominal
value, and the report says which parameters the poses determined (posterior standard deviation
well below the prior's). Gyro offsets are the mean rates at standstill.

Not calibrated: the y axis (the thesis' IMUs measure x and z only, Table A.4), cross-axis
misalignment (roll of the sensor), and the absolute tilt reference (it must come from a pose).

Recording meta
--------------
Each static recording describes its pose in ``meta['pose']`` (or pass ``poses=`` to ``fit``), a
mapping with any of: ``tilt`` [rad], ``boom_pitch`` [rad], ``tool_pitch`` [rad], ``phi_bm``
[rad], ``phi_4`` [rad], ``boom_stroke`` and ``bucket_stroke`` ("min", "max" or a length [m]).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from dynweisys.model import GRAVITY
from dynweisys.position import ImuCorrection, loader_geometry

from ._base import CalibrationProcedure, as_recordings

__all__ = ["ImuCalibration", "ImuOutputCalibration", "pose_angles"]

_PARTS = ("chassis", "boom", "tool_carrier")
_KNOWN_SIGMA = 1e-5  # [rad] weight of a known pose angle (a hard constraint in practice)


def pose_angles(pose: Mapping, loader_model) -> dict[str, float]:
    """Known angles of a static pose: ``tilt``, ``phi_bm``, ``phi_4``, ``boom_pitch``, ``tool_pitch``.

    End-stop strokes (``boom_stroke``/``bucket_stroke`` = "min"/"max" or a length [m]) are turned
    into joint angles with the machine description (thesis 3.5: "known angle φ_BM and φ_BU at the
    cylinder end-stroke position").

    Raises
    ------
    ValueError
        On unknown keys or a bucket stroke without a known boom angle.
    """
    known = {"tilt", "boom_pitch", "tool_pitch", "phi_bm", "phi_4", "boom_stroke", "bucket_stroke"}
    unknown = set(pose) - known
    if unknown:
        raise ValueError(f"unknown pose key(s) {sorted(unknown)}; expected {sorted(known)}")
    out = {k: float(pose[k]) for k in ("tilt", "boom_pitch", "tool_pitch", "phi_bm", "phi_4") if k in pose}
    fns = list(loader_model.functions)
    strokes = {}
    for key, fn in (("boom_stroke", fns[0]), ("bucket_stroke", fns[1] if len(fns) > 1 else None)):
        if key in pose and fn is not None:
            c = loader_model.spec.cylinders_of(fn)[0]
            v = pose[key]
            strokes[fn] = c.stroke_min if v == "min" else c.stroke_max if v == "max" else float(v)
    if fns[0] in strokes and fns[1] in strokes:
        phi_bm, phi_4 = loader_model.angles_from_strokes(strokes[fns[0]], strokes[fns[1]])
        out.setdefault("phi_bm", phi_bm)
        out.setdefault("phi_4", phi_4)
    elif fns[0] in strokes:
        c = loader_model.spec.cylinders_of(fns[1])[0]
        out.setdefault("phi_bm", loader_model.angles_from_strokes(strokes[fns[0]], 0.5 * (c.stroke_min + c.stroke_max))[0])
    elif len(fns) > 1 and fns[1] in strokes:
        if "phi_bm" not in out:
            raise ValueError("a bucket end-stroke pose needs the boom angle too (boom_stroke or phi_bm)")
        from scipy.optimize import brentq

        lo, hi = loader_model.limits[loader_model.spec.j2]

        def err(p4):
            return loader_model.strokes(out["phi_bm"], p4)[fns[1]] - strokes[fns[1]]

        grid = np.linspace(lo, hi, 41)
        vals = []
        for p4 in grid:
            try:
                vals.append(err(p4))
            except ValueError:
                vals.append(np.nan)
        vals = np.array(vals)
        for i in range(grid.size - 1):
            if np.isfinite(vals[i]) and np.isfinite(vals[i + 1]) and vals[i] * vals[i + 1] <= 0:
                out.setdefault("phi_4", brentq(err, grid[i], grid[i + 1], xtol=1e-12))
                break
        else:
            raise ValueError("no tool-carrier angle reaches the given bucket stroke at this boom angle")
    return out


class ImuCalibration(CalibrationProcedure):
    """Mounting angles, accelerometer offsets/scales and gyro offsets of the IMUs (3.5, 3.6).

    Parameters
    ----------
    machine : str, Path, LoaderModel or None
        Nominal machine description (IMU names, nominal mounting angles).
    prior_mount : float
        Prior standard deviation of a mounting angle about its nominal value [rad] (3°).
    prior_offset : float
        Prior standard deviation of an accelerometer offset [m/s²] (0.2, a few times the bias of vehicle-stability MEMS units).
    prior_scale : float
        Prior standard deviation of a scale factor about 1 [-] (0.05).
    noise_floor : float
        Smallest standard deviation assumed for a pose's mean reading [m/s²]: covers drift,
        vibration and model error beyond the white noise averaged over the recording.
    max_rate : float
        Largest standard deviation of a gyro rate at "standstill" [rad/s]; above it the
        recording gets a warning (vibration, a part still moving).
    min_duration : float
        Shortest static recording [s] (warning below).
    fit_scale : bool or {"x", "z"}
        Fit the x/z scale factors (False: both fixed at 1; "x" or "z": only that one). A scale
        the poses do not determine (posterior sd above half the prior's in a first fit) is then
        held at exactly 1 and the fit repeated, with a warning: a chassis IMU on level ground sees
        ≈ 0 g along x, and its x scale drifted to 1.10 within the prior on the reference plant.
        With poses that all see 0.8–1 g along z, the z scale and z offset are nearly one
        parameter (their sum at g); fitting only x keeps that sum in the offset.
    imus : sequence of str or None
        IMUs to calibrate (default all); the others keep their nominal mounting angle and an
        ideal output, and their readings are not used.
    robust_scale : float or None
        Residual (in standard deviations) above which a pose reading is down-weighted by a
        soft-L1 loss (a part vibrating at "standstill", a knock); None = plain least squares.
    reject_moving : bool
        Leave out an IMU's accelerations in a pose where one of its gyro rates fluctuates by more
        than ``max_rate`` (the part is not at rest, so its mean reading is not gravity alone).
    output : mapping of IMU name to ImuCorrection, or ImuOutputCalibration, optional
        Output corrections from the bench (:class:`ImuOutputCalibration`, thesis 3.6): these
        units' offsets and scales are held at the bench values and only their mounting angles
        (and the pose angles) are fitted. On the machine a chassis IMU's z offset and z scale
        are one number (≈ 1 g along z in every pose); the bench tells them apart.

    Attributes
    ----------
    corrections_ : dict of str to ImuCorrection
        Per IMU name (``S2``, ``S3``, ``S4``) — pass to ``PositionDetector(corrections=...)``.
    std_ : dict of str to dict
        Posterior standard deviations of mount_angle [rad], offset_x/z [m/s²], scale_x/z [-]
        (0 for a parameter held fixed).
    determined_ : dict of str to dict of bool
        Whether the poses determined each parameter (posterior std < half the prior's).
    pose_angles_ : list of dict
        Fitted tilt, φ_BM, φ_4 per pose [rad].
    report_ : dict
        ``n_samples``, ``n_poses``, ``residual_rms`` [m/s²], ``residual_max`` [m/s²],
        ``gravity_error_rms`` (|f| − g after correction) [m/s²], ``warnings``.
    """

    key = "imu"
    title = "ImuCalibration (thesis 3.5, 3.6)"

    def __init__(self, machine=None, prior_mount: float = math.radians(3.0), prior_offset: float = 0.2,
                 prior_scale: float = 0.05, noise_floor: float = 0.002, max_rate: float = 0.01,
                 min_duration: float = 1.0, fit_scale: bool = True, robust_scale: float | None = 5.0,
                 imus: Sequence[str] | None = None, reject_moving: bool = True, output=None):
        self.machine = machine
        self.output = output
        self.prior_mount = prior_mount
        self.prior_offset = prior_offset
        self.prior_scale = prior_scale
        self.noise_floor = noise_floor
        self.max_rate = max_rate
        self.min_duration = min_duration
        if fit_scale not in (True, False, "x", "z"):
            raise ValueError(f"fit_scale must be True, False, 'x' or 'z', got {fit_scale!r}")
        self.fit_scale = fit_scale
        self.robust_scale = robust_scale
        self.imus = imus
        self.reject_moving = reject_moving

    def fit(self, recordings, poses: Sequence[Mapping] | None = None) -> ImuCalibration:
        """Fit the IMU corrections from static pose recordings.

        Parameters
        ----------
        recordings : Recording, path, or list of them
            One static pose per recording (the machine at rest).
        poses : sequence of mapping, optional
            Known angles per recording (see the module docstring); default ``meta['pose']``.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            If no pose carries an absolute reference (tilt, boom_pitch or tool_pitch) or no
            pose has two IMU readings.
        """
        from scipy.optimize import least_squares

        lm = self._loader_model()
        geo = loader_geometry(lm)
        recs = as_recordings(recordings)
        if poses is None:
            poses = [dict(r.meta.get("pose", {})) for _, r in recs]
        if len(poses) != len(recs):
            raise ValueError(f"{len(recs)} recordings but {len(poses)} poses")
        imus = [geo.imus[p] for p in _PARTS]
        warnings: list[str] = []
        means, sigmas, gyro, n_samples = [], [], {i.name: [] for i in imus}, 0
        known = []
        for (name, rec), pose in zip(recs, poses, strict=True):
            dur = float(rec.time[-1] - rec.time[0]) if len(rec) > 1 else 0.0
            if dur < self.min_duration:
                warnings.append(f"{name}: static recording too short ({dur:.1f} s < {self.min_duration:.1f} s)")
            m, s = np.full((3, 2), np.nan), np.full((3, 2), np.nan)
            for k, imu in enumerate(imus):
                for j, ax in enumerate(("ax", "az")):
                    ch = f"{imu.prefix}_{ax}"
                    if ch in rec.channels:
                        x = rec.channels[ch][np.isfinite(rec.channels[ch])]
                        if x.size:
                            m[k, j] = float(np.mean(x))
                            s[k, j] = max(float(np.std(x)) / math.sqrt(x.size), self.noise_floor)
                moving = False
                for axn in ("gx", "gy", "gz"):
                    ch = f"{imu.prefix}_{axn}"
                    if ch in rec.channels and np.isfinite(rec.channels[ch]).any():
                        w = rec.channels[ch]
                        if np.nanstd(w) > self.max_rate:
                            moving = True
                            warnings.append(f"{name}: {imu.name} {axn} has a standard deviation above "
                                            f"{self.max_rate:.3f} rad/s: the part is not at rest"
                                            + (" (its accelerations are not used)" if self.reject_moving else ""))
                if moving and self.reject_moving:
                    # a vibrating part's mean specific force is not gravity (its mean centripetal and
                    # tangential accelerations do not vanish, and they alias into the sampled mean)
                    m[k, :] = np.nan
                gyro[imu.name].append([float(np.nanmean(rec.channels[f"{imu.prefix}_{a}"]))
                                       if f"{imu.prefix}_{a}" in rec.channels else np.nan
                                       for a in ("gx", "gy", "gz")])
            means.append(m)
            sigmas.append(s)
            known.append(pose_angles(pose, lm))
            n_samples += len(rec)
        means, sigmas = np.array(means), np.array(sigmas)  # (K, 3, 2)
        if not any(("tilt" in k) or ("boom_pitch" in k) or ("tool_pitch" in k) for k in known):
            raise ValueError("no pose gives an absolute reference (tilt, boom_pitch or tool_pitch): the "
                             "mounting angles are only known up to a common rotation")
        K = len(recs)
        nom = np.array([i.mount_angle for i in imus])
        # initial pose pitches from the nominal mounts: ψ = φ_mount − π/2 + atan2(f_z, f_x) (eq. 3.4)
        psi0 = nom[None, :] - 0.5 * math.pi + np.arctan2(means[:, :, 1], means[:, :, 0])
        th0 = np.nan_to_num(psi0[:, 0])
        pb0 = np.nan_to_num(psi0[:, 1] - psi0[:, 0])
        p40 = np.nan_to_num(psi0[:, 2] - psi0[:, 1])
        n_imu = 5
        x0 = np.concatenate([np.concatenate([[nom[k], 0.0, 0.0, 1.0, 1.0] for k in range(3)]), th0, pb0, p40])

        def unpack(x):
            P = x[: 3 * n_imu].reshape(3, n_imu)
            th, pb, p4 = x[3 * n_imu: 3 * n_imu + K], x[3 * n_imu + K: 3 * n_imu + 2 * K], x[3 * n_imu + 2 * K:]
            return P, th, pb, p4

        fit_x, fit_z = self.fit_scale in (True, "x"), self.fit_scale in (True, "z")
        prior_sd = np.array([self.prior_mount, self.prior_offset, self.prior_offset,
                             self.prior_scale if fit_x else 1e-9,
                             self.prior_scale if fit_z else 1e-9])
        prior_mu = np.array([[nom[k], 0.0, 0.0, 1.0, 1.0] for k in range(3)])
        ok = np.isfinite(means)
        use = [self.imus is None or i.name in self.imus for i in imus]
        if self.imus is not None:
            unknown_imus = set(self.imus) - {i.name for i in imus}
            if unknown_imus:
                raise ValueError(f"unknown IMU(s) {sorted(unknown_imus)}")
        for k in range(3):
            if not use[k]:
                ok[:, k, :] = False
        prior_sd_imu = np.array([prior_sd if use[k] else np.full(n_imu, 1e-9) for k in range(3)])
        bench = _bench_outputs(self.output)
        unknown_bench = set(bench) - {i.name for i in imus}
        if unknown_bench:
            raise ValueError(f"bench output for unknown IMU(s) {sorted(unknown_bench)}")
        for k, imu in enumerate(imus):
            if use[k] and imu.name in bench:  # offsets and scales from the bench, held fixed
                c = bench[imu.name]
                prior_mu[k, 1:] = (c.offset[0], c.offset[2], c.scale[0], c.scale[2])
                prior_sd_imu[k, 1:] = 1e-9
        x0[: 3 * n_imu] = np.where(prior_sd_imu.ravel() <= 1e-9, prior_mu.ravel(), x0[: 3 * n_imu])

        def residuals(x):
            P, th, pb, p4 = unpack(x)
            psi = np.column_stack([th, th + pb, th + pb + p4])  # (K, 3)
            ang = P[None, :, 0] - psi
            pred = np.stack([GRAVITY * np.sin(ang) / P[None, :, 3] + P[None, :, 1],
                             GRAVITY * np.cos(ang) / P[None, :, 4] + P[None, :, 2]], axis=-1)
            r_data = ((pred - means) / sigmas)[ok]
            r_prior = ((P - prior_mu) / prior_sd_imu).ravel()
            r_known = []
            for k, kn in enumerate(known):
                for key, val in kn.items():
                    cur = {"tilt": th[k], "phi_bm": pb[k], "phi_4": p4[k], "boom_pitch": th[k] + pb[k],
                           "tool_pitch": th[k] + pb[k] + p4[k]}[key]
                    r_known.append((cur - val) / _KNOWN_SIGMA)
            return np.concatenate([r_data, r_prior, np.asarray(r_known)])

        # robust loss on the data rows (a pose disturbed by a vibrating part or a bad reading is
        # down-weighted); priors and known angles are quadratic
        n_data = int(np.count_nonzero(ok))

        def robust(x):
            r = residuals(x)
            d = r[:n_data]
            c = self.robust_scale
            if c is not None and c > 0:
                d = np.sign(d) * np.sqrt(2.0 * c * c * (np.sqrt(1.0 + (d / c) ** 2) - 1.0))  # soft-L1
            return np.concatenate([d, r[n_data:]])

        # bounds keep the fit off the mirrored solution (mount + π with negative scales)
        lo = np.full(x0.size, -np.inf)
        hi = np.full(x0.size, np.inf)
        for k in range(3):
            lo[k * n_imu], hi[k * n_imu] = nom[k] - 0.5, nom[k] + 0.5
            lo[k * n_imu + 3: k * n_imu + 5], hi[k * n_imu + 3: k * n_imu + 5] = 0.5, 2.0
        def solve(x_start):
            # plain least squares first, then the robust loss from there: started cold, the
            # soft-L1 loss (linear beyond 5 σ ≈ 0.01 m/s²) could settle in a basin where a few
            # poses fit and the rest count as outliers (S4 at its scale bound of 2 with a
            # −3.4 m/s² offset once the ramp poses were added)
            kw = dict(method="trf", bounds=(lo, hi), x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                      max_nfev=4000)
            x1 = least_squares(residuals, x_start, **kw).x
            return least_squares(robust, x1, **kw)

        def posterior_sd(x):
            """Posterior standard deviations of the IMU parameters (Gauss–Newton, plain residuals).

            Parameters held fixed (prior sd ≤ 1e-6) are constants, not unknowns, and pose angles
            that no reading or known value touches carry no information; both are left out of
            the inversion (they made the normal matrix singular, so every sd came out NaN).
            """
            r0 = residuals(x)
            J = np.empty((r0.size, x.size))
            for j in range(x.size):
                dx = np.zeros_like(x)
                dx[j] = 1e-7 * max(1.0, abs(x[j]))
                J[:, j] = (residuals(x + dx) - r0) / dx[j]
            fixed = np.zeros(x.size, dtype=bool)
            fixed[: 3 * n_imu] = (prior_sd_imu <= 1e-6).ravel()
            free = ~fixed & np.any(J != 0.0, axis=0)
            sd = np.zeros(x.size)
            sd[~free & ~fixed] = np.nan
            try:
                cov = np.linalg.inv(J[:, free].T @ J[:, free])
                sd[free] = np.sqrt(np.clip(np.diag(cov), 0, None))
            except np.linalg.LinAlgError:
                sd[free] = np.nan
            return sd[: 3 * n_imu].reshape(3, n_imu)

        sol = solve(x0)
        sd = posterior_sd(sol.x)
        # a scale factor the poses do not determine is held at 1 rather than left to drift within
        # its prior: an all-but-level chassis IMU sees ≈ 0 g along x, and a drifted x scale
        # (1.10 against the true 0.99 on the reference plant) multiplies the chassis' driving
        # accelerations in the dynamic model
        refit = False
        for k in range(3):
            for j in (3, 4):
                if use[k] and prior_sd_imu[k, j] > 1e-6 and not sd[k, j] < 0.5 * prior_sd[j]:
                    prior_sd_imu[k, j] = 1e-9
                    refit = True
        if refit:
            xs = sol.x.copy()
            xs[: 3 * n_imu] = np.where(prior_sd_imu.ravel() <= 1e-9, prior_mu.ravel(), xs[: 3 * n_imu])
            sol = solve(xs)
            sd = posterior_sd(sol.x)
        held = [(imus[k].name, ("scale_x", "scale_z")[j - 3]) for k in range(3) for j in (3, 4)
                if use[k] and prior_sd_imu[k, j] <= 1e-9 and (fit_x, fit_z)[j - 3] and imus[k].name not in bench]
        P, th, pb, p4 = unpack(sol.x)
        for k, imu in enumerate(imus):
            if use[k] and imu.name in bench:
                P[k, 1:] = prior_mu[k, 1:]  # exactly the bench's (the fit held them to 1e-9)
        names = ("mount_angle", "offset_x", "offset_z", "scale_x", "scale_z")
        self.corrections_, self.std_, self.determined_ = {}, {}, {}
        for k, imu in enumerate(imus):
            g = np.array(gyro[imu.name], dtype=float).reshape(-1, 3)
            goff = tuple(float(np.mean(col[np.isfinite(col)])) if np.isfinite(col).any() else 0.0 for col in g.T)
            if imu.name in bench and not np.isfinite(g).any():
                goff = bench[imu.name].gyro_offset
            self.corrections_[imu.name] = ImuCorrection(float(math.remainder(P[k, 0], 2 * math.pi)),
                                                        (float(P[k, 1]), 0.0, float(P[k, 2])),
                                                        (float(P[k, 3]), 1.0, float(P[k, 4])), goff)
            self.std_[imu.name] = {n: float(v) for n, v in zip(names, sd[k], strict=True)}
            det = {n: bool(use[k] and prior_sd_imu[k, j] > 1e-6 and sd[k, j] < 0.5 * prior_sd[j])
                   for j, n in enumerate(names)}
            self.determined_[imu.name] = det
            held_k = [n for name, n in held if name == imu.name]
            und = ([n for n in names[:3] if not det[n] and not (imu.name in bench and n != "mount_angle")]
                   if use[k] else [])
            if und:
                warnings.append(f"{imu.name}: {', '.join(und)} not determined by the poses (kept near the "
                                "prior); add poses with other orientations of this part")
            if held_k:
                warnings.append(f"{imu.name}: {', '.join(held_k)} not determined by the poses (held at 1); "
                                "add poses that turn this part through a wider range of angles")
        self.pose_angles_ = [{"tilt": float(th[k]), "phi_bm": float(pb[k]), "phi_4": float(p4[k])} for k in range(K)]
        r = residuals(sol.x)[: int(np.count_nonzero(ok))] * sigmas[ok]
        gerr = []
        for k, imu in enumerate(imus):
            c = self.corrections_[imu.name]
            for kk in range(K):
                if np.all(np.isfinite(means[kk, k])):
                    f = c.specific_force([means[kk, k, 0], 0.0, means[kk, k, 1]])
                    gerr.append(math.hypot(f[0], f[2]) - GRAVITY)
        self.means_ = means
        self.recordings_ = [n for n, _ in recs]
        self.report_ = {
            "n_samples": n_samples,
            "n_poses": K,
            "residual_rms": float(np.sqrt(np.mean(r**2))),
            "residual_max": float(np.max(np.abs(r))),
            "gravity_error_rms": float(np.sqrt(np.mean(np.square(gerr)))) if gerr else float("nan"),
            "std": self.std_,
            "determined": self.determined_,
            "warnings": warnings,
        }
        return self

    def _values(self):
        return _correction_values(self.corrections_, mounted=True)

    def _plot(self, plt):
        fig, axes = plt.subplots(1, 3, figsize=(12, 4))
        t = np.linspace(0, 2 * math.pi, 200)
        for ax, (name, c) in zip(axes, self.corrections_.items(), strict=False):
            k = list(self.corrections_).index(name)
            m = self.means_[:, k, :]
            ax.plot(m[:, 0], m[:, 1], "o", label="raw mean per pose")
            fx = GRAVITY * np.cos(t) / c.scale[0] + c.offset[0]
            fz = GRAVITY * np.sin(t) / c.scale[2] + c.offset[2]
            ax.plot(fx, fz, "-", lw=0.8, label="|f| = g (fitted)")
            ax.set_aspect("equal")
            ax.set_title(f"{name}: mount {math.degrees(c.mount_angle):.2f}°")
            ax.set_xlabel("a_x raw [m/s²]")
            ax.set_ylabel("a_z raw [m/s²]")
            ax.grid(True, alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        return fig


def _correction_values(corrections: Mapping[str, ImuCorrection], mounted: bool) -> dict:
    """Record values ``<imu>_mount_angle`` (if ``mounted``), ``_offset``, ``_scale``, ``_gyro_offset``
    (read back by ``procedures._imu_entry_corrections``)."""
    out = {}
    for name, c in corrections.items():
        p = name.lower()
        if mounted:
            out[f"{p}_mount_angle"] = (c.mount_angle, "rad")
        out[f"{p}_offset"] = (list(c.offset), "m/s^2")
        out[f"{p}_scale"] = (list(c.scale), "1")
        out[f"{p}_gyro_offset"] = (list(c.gyro_offset), "rad/s")
    return out


def _bench_outputs(output) -> dict[str, ImuCorrection]:
    """{IMU name: ImuCorrection} from ``ImuCalibration(output=...)`` (a mapping or a fitted
    :class:`ImuOutputCalibration`)."""
    if output is None:
        return {}
    if isinstance(output, ImuOutputCalibration):
        output._check_fitted()
        return dict(output.corrections_)
    return {str(k): v for k, v in dict(output).items()}


class ImuOutputCalibration(CalibrationProcedure):
    """Accelerometer offsets and scales of IMU units on a bench (thesis 3.6).

    Thesis 3.6: "These values can be obtained by aligning the IMU with different previously
    defined angles relative to the gravity and comparing the actual acceleration output with the
    gravity." The units sit on a fixture turned about their y axis to known angles θ (a dividing
    head, or the faces of a machined cube); at rest the true specific force in sensor axes is

        f = g (sin θ, 0, cos θ),     θ = 0: lying flat, z up,

    and each axis' mean reading over the positions is a straight line in its true value,
    ``f_raw = f / scale + offset`` (the inverse of :class:`~dynweisys.position.ImuCorrection`).
    Positions at θ and θ + 180° see ±g on the same axis, which splits offset from scale; the
    fixture's angle error enters only through the cosine there (a 0.05° error: 4e-7 g). Gyro
    offsets are the mean rates. The mounting angle is not seen on the bench: pass the result to
    :class:`ImuCalibration` (``output=``), which then fits the mounting from the machine's poses
    with these offsets and scales held.

    Parameters
    ----------
    machine : str, Path, LoaderModel or None
        Nominal machine description (IMU names and channel prefixes).
    min_span : float
        Smallest spread of an axis' true specific force over the positions [m/s²] (1.5 g):
        below it the axis' scale is held at 1 and its offset is the mean residual (warning).
    max_rate : float
        Largest gyro standard deviation at rest [rad/s]; above it the position gets a warning.
    min_duration : float
        Shortest position recording [s] (warning below).

    Attributes
    ----------
    corrections_ : dict of str to ImuCorrection
        Offsets, scales and gyro offsets per unit (mount angle 0: not determined here).
    residual_ : dict of str to ndarray (n_positions, 2)
        Per unit the x/z mean readings minus the fitted line [m/s²].
    report_ : dict
        ``n_samples``, ``n_positions`` per unit, ``residual_rms`` [m/s²], ``determined``,
        ``warnings``.

    Recording meta
    --------------
    ``meta["bench_angle"]`` [rad], the fixture's angle θ for every unit whose channels the
    recording holds (or ``meta["bench_angles"] = {"S2": θ, ...}`` per unit).
    """

    key = "imu_output"
    title = "ImuOutputCalibration (thesis 3.6, bench)"

    def __init__(self, machine=None, min_span: float = 1.5 * GRAVITY, max_rate: float = 0.01,
                 min_duration: float = 1.0):
        self.machine = machine
        self.min_span = min_span
        self.max_rate = max_rate
        self.min_duration = min_duration

    def fit(self, recordings) -> ImuOutputCalibration:
        """Fit offsets and scales from bench recordings (one fixture angle per recording).

        Raises
        ------
        ValueError
            If a recording gives no fixture angle, or no unit has two positions.
        """
        lm = self._loader_model()
        geo = loader_geometry(lm)
        units = {i.name: i for i in (geo.imus[p] for p in _PARTS)}
        recs = as_recordings(recordings)
        warnings: list[str] = []
        data: dict[str, list] = {n: [] for n in units}  # (θ, mean_x, mean_z, gyro means)
        n_samples = 0
        for name, rec in recs:
            meta = rec.meta
            angles = dict(meta.get("bench_angles", {}))
            if "bench_angle" in meta:
                angles = {u: float(meta["bench_angle"]) for u in units} | angles
            if not angles:
                raise ValueError(f"{name}: no fixture angle (meta['bench_angle'] or meta['bench_angles'])")
            dur = float(rec.time[-1] - rec.time[0]) if len(rec) > 1 else 0.0
            if dur < self.min_duration:
                warnings.append(f"{name}: bench recording too short ({dur:.1f} s < {self.min_duration:.1f} s)")
            n_samples += len(rec)
            for u, theta in angles.items():
                if u not in units:
                    raise ValueError(f"{name}: unknown IMU {u!r} in bench_angles")
                pre = units[u].prefix
                chans = [f"{pre}_{a}" for a in ("ax", "az")]
                if not any(c in rec.channels for c in chans):
                    continue
                m = [float(np.nanmean(rec.channels[c])) if c in rec.channels and np.isfinite(rec.channels[c]).any()
                     else np.nan for c in chans]
                gm = []
                for a in ("gx", "gy", "gz"):
                    c = f"{pre}_{a}"
                    w = rec.channels.get(c)
                    if w is None or not np.isfinite(w).any():
                        gm.append(np.nan)
                        continue
                    if np.nanstd(w) > self.max_rate:
                        warnings.append(f"{name}: {u} {a} fluctuates by {np.nanstd(w):.3f} rad/s: not at rest")
                    gm.append(float(np.nanmean(w)))
                data[u].append((float(theta), m[0], m[1], gm))
        self.corrections_, self.residual_ = {}, {}
        determined, n_pos, rms = {}, {}, {}
        for u, rows in data.items():
            if len(rows) < 2:
                continue
            th = np.array([r[0] for r in rows])
            f_true = np.column_stack([GRAVITY * np.sin(th), GRAVITY * np.cos(th)])
            raw = np.array([[r[1], r[2]] for r in rows])
            off, sc, res, det = [0.0, 0.0], [1.0, 1.0], np.full_like(raw, np.nan), [False, False]
            for j, axis in enumerate(("x", "z")):
                ok = np.isfinite(raw[:, j])
                if not ok.any():
                    continue
                f, y = f_true[ok, j], raw[ok, j]
                if np.ptp(f) >= self.min_span:
                    A = np.column_stack([f, np.ones_like(f)])
                    (inv_s, b), *_ = np.linalg.lstsq(A, y, rcond=None)
                    sc[j], off[j], det[j] = 1.0 / inv_s, b, True
                else:
                    off[j] = float(np.mean(y - f))
                    warnings.append(f"{u}: the positions span {np.ptp(f):.1f} m/s² along {axis} "
                                    f"(< {self.min_span:.1f}): scale_{axis} held at 1")
                res[ok, j] = y - (f / sc[j] + off[j])
            g = np.array([r[3] for r in rows], dtype=float)
            goff = tuple(float(np.nanmean(col)) if np.isfinite(col).any() else 0.0 for col in g.T)
            self.corrections_[u] = ImuCorrection(0.0, (off[0], 0.0, off[1]), (sc[0], 1.0, sc[1]), goff)
            self.residual_[u] = res
            determined[u] = {"offset_x": det[0], "offset_z": det[1], "scale_x": det[0], "scale_z": det[1]}
            n_pos[u] = len(rows)
            rms[u] = float(np.sqrt(np.nanmean(res**2))) if np.isfinite(res).any() else float("nan")
        if not self.corrections_:
            raise ValueError("ImuOutputCalibration needs at least two fixture positions of one unit")
        self.recordings_ = [n for n, _ in recs]
        self.report_ = {"n_samples": n_samples, "n_positions": n_pos, "residual_rms": rms,
                        "determined": determined, "warnings": warnings}
        self._data = data
        return self

    def _values(self):
        return _correction_values(self.corrections_, mounted=False)

    def _plot(self, plt):
        fig, axes = plt.subplots(1, len(self.corrections_), figsize=(4 * len(self.corrections_), 3.6), squeeze=False)
        for ax, (u, c) in zip(axes[0], self.corrections_.items(), strict=True):
            res = self.residual_[u] * 1e3
            th = np.degrees([r[0] for r in self._data[u]])
            ax.plot(th, res[:, 0], "o", label=f"x: offset {c.offset[0]:+.3f}, scale {c.scale[0]:.4f}")
            ax.plot(th, res[:, 1], "s", label=f"z: offset {c.offset[2]:+.3f}, scale {c.scale[2]:.4f}")
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_xlabel("fixture angle θ [°]")
            ax.set_ylabel("residual [mm/s²]")
            ax.set_title(f"{u} on the bench (3.6)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        return fig
