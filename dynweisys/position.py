"""Position detection of the loader from three IMUs (thesis chapter 3, 2.6, A.5).

The boom angle φ_BM (K3 vs K2) and the tool-carrier angle φ_4 (K4 vs K3, φ_BU = φ_BM + φ_4)
follow from comparing the specific-force vectors that two IMUs on neighbouring parts measure:
the chassis IMU's vector is transferred to the boom IMU's position (eq. 3.1, a special case of
eq. 2.22), both vectors then differ only by the rotation about the joint axis, whose angle is
eq. 3.2. The tool-carrier angle comes the same way from the boom and tool-carrier IMUs with
eq. 2.24 (3.2). The noisy but drift-free measured angles are fused with the integrated gyro
rates by a first-order Luenberger observer (3.7.1, eq. 3.12, gain L = 2.5 of 3.7.1.3).

Pure functions carry the physics (:func:`transfer_acceleration`, :func:`transfer_across_joint`,
:func:`signed_angle_xz`, :func:`continuous_angle`, :func:`tilt_angle`,
:func:`mount_angle_from_gravity`, :func:`observer_step`, :func:`luenberger_filter`);
:class:`PositionDetector` is the streaming wrapper that holds the observer state, handles bad
input and adds the cylinder strokes from the closed-chain model, sample by sample
(:meth:`~PositionDetector.update`) or on blocks of samples with the same numbers
(:meth:`~PositionDetector.update_block`, :meth:`~PositionDetector.run`).

Conventions (see the package README): SI units; rotations about +y with
R_y(φ) = [[c, 0, s], [0, 1, 0], [-s, 0, c]] mapping child to parent coordinates, so that a
positive angle turns +x towards -z and boom *up* is a *negative* φ_BM. Direction angles of a
vector in the x-z plane are measured as in the thesis (3.3, fig. 3.1): φ_acc = atan2(a_z, a_x),
so gravity's reaction (specific force at rest, pointing up) has φ_acc = π/2 in a level frame.
An IMU measures the specific force f = a - g in its sensor axes; the sensor axes are the part
axes pitched by the mounting angle: ``v_part = R_y(-mount_angle) @ v_sensor`` (eq. 3.4).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from dynweisys._vec import cross as _cross
from dynweisys.flags import SampleFlag

__all__ = [
    "STANDARD_GRAVITY",
    "DEFAULT_OBSERVER_GAIN",
    "DEFAULT_SAMPLE_TIME",
    "DEFAULT_MAX_COAST",
    "DEFAULT_MAX_RATE_HOLD",
    "DEFAULT_MIN_SPECIFIC_FORCE",
    "DEFAULT_ACCEL_RANGE",
    "DEFAULT_GYRO_RANGE",
    "DEFAULT_INITIAL_ITERATIONS",
    "DEFAULT_RANGE_MARGIN",
    "rot_y",
    "transfer_acceleration",
    "transfer_across_joint",
    "signed_angle_xz",
    "direction_angle",
    "continuous_angle",
    "start_angle_from_limits",
    "tilt_angle",
    "mount_angle_from_gravity",
    "ImuCorrection",
    "observer_predict",
    "observer_correct",
    "observer_step",
    "luenberger_filter",
    "ImuGeometry",
    "LoaderGeometry",
    "loader_geometry",
    "PositionStatus",
    "PositionState",
    "PositionDetector",
]

# ---------------------------------------------------------------------------------------------
# Module-level defaults, each with its source
# ---------------------------------------------------------------------------------------------
STANDARD_GRAVITY = 9.80665
"""Standard gravity g_n [m/s²] (CGPM 1901); used only for default ranges."""

DEFAULT_OBSERVER_GAIN = 2.5
"""Observer gain L [1/s], chosen from experiments in thesis 3.7.1.3."""

DEFAULT_SAMPLE_TIME = 0.01
"""IMU sample time [s]: the thesis' IMUs send at 100 Hz on CAN (2.5)."""

DEFAULT_MAX_COAST = 0.5
"""Longest time [s] the observer integrates the gyro alone before the position is declared
unknown (project choice, issue 5: the drift under a 1 °/s gyro offset stays below 0.5°)."""

DEFAULT_MAX_RATE_HOLD = 0.03
"""Longest time [s] a missing gyro sample is replaced by the last valid rate (zero-order hold
over up to three dropped 100-Hz CAN frames; project choice). Longer -> position unknown."""

DEFAULT_MIN_SPECIFIC_FORCE = 3.0
"""Shortest x-z specific-force vector [m/s²] that still has a usable direction (project choice,
issue 5: below ≈ g/3 the machine is in free fall or an impact rebound)."""

DEFAULT_ACCEL_RANGE = 4.0 * STANDARD_GRAVITY
"""Accelerometer full scale [m/s²]; a reading at or above it is taken as saturated. Not given in
the thesis; ±4 g is typical of vehicle-stability MEMS units (2.5). Set from the data sheet."""

DEFAULT_GYRO_RANGE = math.radians(300.0)
"""Gyro full scale [rad/s] (±300 °/s, typical of vehicle-stability MEMS units; not in the thesis)."""

DEFAULT_RANGE_MARGIN = 0.05
"""Margin [rad] beyond the URDF joint limits before an estimated angle is flagged OUT_OF_RANGE
(project choice, ≈ 3°: larger than the noise of the filtered angle, smaller than a wrong mount)."""

DEFAULT_INITIAL_ITERATIONS = 10
"""Fixed-point iterations of eqs. 3.1/3.2 at the first valid sample (see PositionDetector)."""

_TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------------------------------------
# Kinematics (2.4, 2.6)
# ---------------------------------------------------------------------------------------------
def rot_y(phi) -> np.ndarray:
    """Rotation about +y, child -> parent coordinates (eq. 2.4).

    Parameters
    ----------
    phi : float or ndarray (n,)
        Rotation angle [rad]; positive turns +x towards -z.

    Returns
    -------
    ndarray (3, 3) or (n, 3, 3)
        ``[[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]``.

    Examples
    --------
    >>> import numpy as np
    >>> np.round(rot_y(np.pi / 2) @ [1.0, 0.0, 0.0], 12)
    array([ 0.,  0., -1.])
    """
    phi = np.asarray(phi, dtype=float)
    c, s = np.cos(phi), np.sin(phi)
    z, o = np.zeros_like(phi), np.ones_like(phi)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def transfer_acceleration(a_s, omega, domega, r_from, r_to) -> np.ndarray:
    """Acceleration of a point of a rigid body from the acceleration measured elsewhere on it.

    ``a_P = a_S + ω × (ω × r_SP) + ω̇ × r_SP`` with ``r_SP = r_to - r_from`` (eq. 2.20, 4.43).
    Works equally for the specific force a - g (gravity is the same at both points).

    Parameters
    ----------
    a_s : array_like (..., 3)
        Acceleration (or specific force) at the measuring point S [m/s²].
    omega, domega : array_like (..., 3)
        Angular velocity [rad/s] and angular acceleration [rad/s²] of the body.
    r_from, r_to : array_like (..., 3)
        Positions of S and of the target point P [m].

    All vectors in the same (body) axes; leading dimensions broadcast.

    Returns
    -------
    ndarray (..., 3)
        Acceleration at P [m/s²], in the same axes.

    Examples
    --------
    Centripetal acceleration of a point 2 m from a body spinning at 3 rad/s about z:

    >>> transfer_acceleration([0, 0, 0], [0, 0, 3.0], [0, 0, 0], [0, 0, 0], [2.0, 0, 0])
    array([-18.,   0.,   0.])
    """
    a_s, w, dw = (np.asarray(x, dtype=float) for x in (a_s, omega, domega))
    d = np.asarray(r_to, dtype=float) - np.asarray(r_from, dtype=float)
    return a_s + _cross(w, _cross(w, d)) + _cross(dw, d)


def transfer_across_joint(a_s, omega_s, domega_s, r_s, r_joint, phi, dphi, ddphi, r_t) -> np.ndarray:
    """Specific force a point on a child body would feel, from an IMU on the parent body.

    The child is joined to the parent by a revolute joint about +y at ``r_joint`` (parent axes),
    its frame rotated by R_y(φ) against the parent. With ``c = R_y(φ) r_t``, ``d = r_joint + c -
    r_s`` and the relative rate ``ω_rel = [0, φ̇, 0]``:

    ``a_T = a_S + ω × (ω × d) + ω̇ × d + 2 ω × (ω_rel × c) + ω_rel × (ω_rel × c) + ω̇_rel × c``

    This is eq. 3.1 (S2 -> S3, ``r_joint = 0`` since K3's origin J1 is K2's origin) and eq. 2.24
    (S3 -> S4, ``r_joint = r_3K4``, the position of J2 in K3). It is exact for any rigid motion of
    the parent, provided ω and ω̇ are its full absolute rate and angular acceleration; with only
    the y components (the thesis' IMUs, 4.5.2.5) it is exact for motion in the x-z plane.

    Parameters
    ----------
    a_s : array_like (3,)
        Specific force measured on the parent at r_s, in parent axes [m/s²].
    omega_s, domega_s : array_like (3,)
        Parent's absolute angular velocity [rad/s] and acceleration [rad/s²], parent axes.
    r_s : array_like (3,)
        Position of the parent IMU in the parent frame [m].
    r_joint : array_like (3,)
        Position of the joint (child frame origin) in the parent frame [m].
    phi : float
        Joint angle, child vs parent [rad] (the previous estimate in the streaming use, 3.1).
    dphi, ddphi : float
        Relative joint rate [rad/s] and acceleration [rad/s²]: the difference of the two IMUs'
        y rates and y angular accelerations (2.6.5: φ̇_BM = φ̇_S3 - φ̇_S2).
    r_t : array_like (3,)
        Position of the target point (the child IMU) in the child frame [m].

    Returns
    -------
    ndarray (3,)
        Specific force at the target point, in *parent* axes [m/s²] (a_S3byS2 of eq. 3.1).
    """
    # plain-float arithmetic: this runs twice per sample in the streaming detector
    ax, ay, az = (float(v) for v in a_s)
    wx, wy, wz = (float(v) for v in omega_s)
    ex, ey, ez = (float(v) for v in domega_s)
    tx, ty, tz = (float(v) for v in r_t)
    cp, sp = math.cos(phi), math.sin(phi)
    cx, cy, cz = cp * tx + sp * tz, ty, -sp * tx + cp * tz  # c = R_y(φ) r_t
    jx, jy, jz = (float(v) for v in r_joint)
    sx, sy, sz = (float(v) for v in r_s)
    dx, dy, dz = jx + cx - sx, jy + cy - sy, jz + cz - sz
    # ω × (ω × d) = ω (ω·d) - d |ω|²
    wd, ww = wx * dx + wy * dy + wz * dz, wx * wx + wy * wy + wz * wz
    # ω_rel × c = φ̇ [c_z, 0, -c_x]; ω_rel × (ω_rel × c) = -φ̇² [c_x, 0, c_z]
    dp, ddp = float(dphi), float(ddphi)
    ux, uz = dp * cz, -dp * cx  # u = ω_rel × c (u_y = 0); 2 ω × u below
    out_x = (ax + wx * wd - dx * ww + (ey * dz - ez * dy)
             + 2.0 * wy * uz - dp * dp * cx + ddp * cz)
    out_y = (ay + wy * wd - dy * ww + (ez * dx - ex * dz)
             + 2.0 * (wz * ux - wx * uz))
    out_z = (az + wz * wd - dz * ww + (ex * dy - ey * dx)
             - 2.0 * wy * ux - dp * dp * cz - ddp * cx)
    return np.array([out_x, out_y, out_z])


def signed_angle_xz(a_parent, a_child):
    """Rotation angle about y between one vector seen in two frames (eq. 3.2).

    Returns φ such that ``a_parent ≈ R_y(φ) @ a_child`` in the x-z plane, i.e. the direction angle
    in the child frame minus that in the parent frame (fig. 3.1). Eq. 3.2 writes it as
    ``-sign([a_p × a_c]_y) arccos(a_p·a_c / |a_p||a_c|)``; here it is evaluated as
    ``atan2(-[a_p × a_c]_y, a_p·a_c)`` with the x-z components only, which is the same angle
    but well conditioned near 0 and π, and exact when the vectors have a y component (roll).

    Parameters
    ----------
    a_parent, a_child : array_like (..., 3)
        The vector in parent axes (e.g. a_S3byS2 in K2) and in child axes (a_S3 in K3) [any unit].

    Returns
    -------
    float or ndarray (...)
        Angle in (-π, π] [rad].

    Examples
    --------
    >>> import numpy as np
    >>> round(float(signed_angle_xz(rot_y(-0.3) @ [0.0, 0.0, 9.81], [0.0, 0.0, 9.81])), 12)
    -0.3
    """
    p = np.asarray(a_parent, dtype=float)
    c = np.asarray(a_child, dtype=float)
    cross_y = p[..., 2] * c[..., 0] - p[..., 0] * c[..., 2]
    dot = p[..., 0] * c[..., 0] + p[..., 2] * c[..., 2]
    return np.arctan2(-cross_y, dot)


def direction_angle(a):
    """Direction of a vector in the x-z plane, φ_acc = atan2(a_z, a_x) [rad] (3.3, fig. 3.1)."""
    a = np.asarray(a, dtype=float)
    return np.arctan2(a[..., 2], a[..., 0])


def continuous_angle(phi, phi_start):
    """Map an angle into [φ_start, φ_start + 2π) (3.4, fig. 3.2).

    Parameters
    ----------
    phi : float or ndarray
        Angle, e.g. the output of eq. 3.2 in (-π, π] [rad].
    phi_start : float
        Start angle outside the motion range [rad].

    Returns
    -------
    float or ndarray
        ``phi + 2πk`` in [φ_start, φ_start + 2π) [rad]; NaN stays NaN.

    Examples
    --------
    >>> round(float(continuous_angle(3.0, -3.5)), 6)
    -3.283185
    """
    return phi_start + np.mod(np.asarray(phi, dtype=float) - phi_start, _TWO_PI)


def start_angle_from_limits(lower: float, upper: float) -> float:
    """Start angle φ_start of 3.4 in the middle of the gap outside a joint's range [rad].

    Parameters
    ----------
    lower, upper : float
        Joint limits [rad], ``upper - lower < 2π``.

    Examples
    --------
    >>> round(start_angle_from_limits(-1.0, 1.0), 6)
    -3.141593
    """
    if not (np.isfinite(lower) and np.isfinite(upper)) or not 0.0 < upper - lower < _TWO_PI:
        raise ValueError(f"joint range [{lower}, {upper}] must be finite and shorter than 2π")
    return float(lower - 0.5 * (_TWO_PI - (upper - lower)))


def tilt_angle(f_chassis):
    """Machine tilt (pitch) from the chassis IMU's specific force (A.5, eq. A.14).

    ``φ_tilt = φ_acc_0 - π/2`` with φ_acc_0 = atan2(f_z, f_x), the direction of the specific force
    in the x-z plane of K2. At rest it equals the chassis pitch about y in the package's sense
    (positive = nose down, as R_y); while the machine accelerates it is the *apparent* tilt of the
    specific force, as in the thesis.

    Parameters
    ----------
    f_chassis : array_like (..., 3)
        Specific force in chassis axes K2 (mounting-corrected) [m/s²].

    Returns
    -------
    float or ndarray
        Tilt angle in (-π, π] [rad].

    Examples
    --------
    >>> import numpy as np
    >>> round(float(tilt_angle(rot_y(-0.1) @ [0.0, 0.0, 9.81])), 12)
    0.1
    """
    return np.mod(direction_angle(f_chassis) - 0.5 * math.pi + math.pi, _TWO_PI) - math.pi


def mount_angle_from_gravity(f_sensor, part_pitch: float = 0.0) -> float:
    """IMU mounting angle from a reading at rest (3.5, eqs. 3.3-3.4).

    With the part at absolute pitch ``part_pitch`` (0 = its x axis horizontal, eq. 3.3), the
    specific force in part axes points at φ_acc,K = π/2 + part_pitch; the sensor sees it at
    φ_acc,KS = atan2(f_z, f_x), and eq. 3.4 gives φ_mount = φ_acc,K - φ_acc,KS.

    Parameters
    ----------
    f_sensor : array_like (3,) or (n, 3)
        Specific force at rest in sensor axes [m/s²]; several samples are averaged first.
    part_pitch : float
        Known pitch of the part against the horizontal, R_y sense [rad].

    Returns
    -------
    float
        φ_mount in (-π, π] [rad], such that ``R_y(-φ_mount) @ f_sensor`` is in part axes.

    Examples
    --------
    >>> import numpy as np
    >>> f = rot_y(0.5744) @ [0.0, 0.0, 9.81]   # sensor pitched by 0.5744 rad on a level part
    >>> round(mount_angle_from_gravity(f), 12)
    0.5744
    """
    f = np.asarray(f_sensor, dtype=float)
    if f.ndim == 2:
        f = f.mean(axis=0)
    if f.shape != (3,) or not np.all(np.isfinite(f)) or math.hypot(f[0], f[2]) == 0.0:
        raise ValueError("f_sensor must be a finite, non-zero specific force (3,) or (n, 3)")
    m = 0.5 * math.pi + part_pitch - math.atan2(f[2], f[0])
    return float(math.remainder(m, _TWO_PI))


@dataclass(frozen=True)
class ImuCorrection:
    """Mounting (3.5) and output (3.6) correction of one IMU.

    The raw reading is corrected per sensor axis, then rotated into the part axes:

    ``f_sensor = (f_raw - offset) * scale``, ``f_part = R_y(-mount_angle) @ f_sensor``,
    ``ω_part = R_y(-mount_angle) @ (ω_raw - gyro_offset)`` (angular accelerations are rotated
    only). The calibration procedures fit these parameters; the defaults are the nominal mount
    angle of the machine description and an ideal sensor.

    Parameters
    ----------
    mount_angle : float
        φ_mount [rad] (Table A.4 sense: ``R_y(-φ_mount)`` maps sensor to part axes).
    offset : tuple of 3 float
        Accelerometer offset per sensor axis x, y, z [m/s²].
    scale : tuple of 3 float
        Accelerometer scale correction per axis [-] (1 = ideal).
    gyro_offset : tuple of 3 float
        Gyro offset per sensor axis [rad/s].
    """

    mount_angle: float = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gyro_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("offset", "scale", "gyro_offset"):
            val = tuple(float(v) for v in getattr(self, name))
            if len(val) != 3 or not all(math.isfinite(v) for v in val):
                raise ValueError(f"ImuCorrection.{name} must be 3 finite numbers, got {val}")
            object.__setattr__(self, name, val)
        if not math.isfinite(self.mount_angle):
            raise ValueError(f"ImuCorrection.mount_angle must be finite, got {self.mount_angle}")
        if any(s == 0.0 for s in self.scale):
            raise ValueError("ImuCorrection.scale must not contain zeros")
        object.__setattr__(self, "mount_angle", float(self.mount_angle))
        object.__setattr__(self, "_r", rot_y(-self.mount_angle))

    def specific_force(self, f_raw) -> np.ndarray:
        """Corrected specific force in part axes [m/s²] from a raw reading (..., 3) [m/s²]."""
        f = (np.asarray(f_raw, dtype=float) - np.asarray(self.offset)) * np.asarray(self.scale)
        return f @ self._r.T

    def rate(self, w_raw) -> np.ndarray:
        """Angular rate in part axes [rad/s] from a raw gyro reading (..., 3) [rad/s]."""
        return (np.asarray(w_raw, dtype=float) - np.asarray(self.gyro_offset)) @ self._r.T

    def rotate(self, v) -> np.ndarray:
        """Rotate a sensor-axes vector (..., 3) into part axes (angular accelerations)."""
        return np.asarray(v, dtype=float) @ self._r.T

    def to_dict(self) -> dict:
        """Plain-data form (for the calibration record): SI units, lists for vectors."""
        return {"mount_angle": self.mount_angle, "offset": list(self.offset),
                "scale": list(self.scale), "gyro_offset": list(self.gyro_offset)}

    @classmethod
    def from_dict(cls, d: Mapping) -> ImuCorrection:
        """Inverse of :meth:`to_dict`; missing keys take the ideal defaults except mount_angle."""
        if "mount_angle" not in d:
            raise ValueError("ImuCorrection record needs 'mount_angle'")
        unknown = set(d) - {"mount_angle", "offset", "scale", "gyro_offset"}
        if unknown:
            raise ValueError(f"ImuCorrection record has unknown keys {sorted(unknown)}")
        return cls(float(d["mount_angle"]), tuple(d.get("offset", (0.0, 0.0, 0.0))),
                   tuple(d.get("scale", (1.0, 1.0, 1.0))), tuple(d.get("gyro_offset", (0.0, 0.0, 0.0))))


# ---------------------------------------------------------------------------------------------
# Observer (3.7.1)
# ---------------------------------------------------------------------------------------------
def observer_predict(phi_prev: float, rate_prev: float, rate: float, dt: float,
                     drate_prev: float = 0.0, drate: float = 0.0) -> float:
    """Prediction step of the position observer: integrate the gyro rate over one step.

    ``φ̂⁻_k = φ̂_{k-1} + dt (φ̇_{k-1} + φ̇_k)/2 + dt² (φ̈_{k-1} - φ̈_k)/12`` (cubic Hermite rule,
    exact for a cubic φ(t); with the angular accelerations left at 0 the trapezoidal rule, exact
    for a constant φ̈). See :func:`observer_step`.

    Parameters
    ----------
    phi_prev : float
        Estimate of the previous sample φ̂_{k-1} [rad].
    rate_prev, rate : float
        Measured rates of the previous and the current sample [rad/s].
    dt : float
        Time between the samples [s].
    drate_prev, drate : float
        Measured angular accelerations of the previous and current sample [rad/s²].
    """
    return phi_prev + 0.5 * dt * (rate_prev + rate) + dt * dt / 12.0 * (drate_prev - drate)


def observer_correct(phi_pred: float, phi_meas: float, dt: float,
                     gain: float = DEFAULT_OBSERVER_GAIN) -> float:
    """Correction step: ``φ̂_k = φ̂⁻_k + dt L (φ_meas,k - φ̂⁻_k)``; NaN ``phi_meas`` -> no correction.

    The innovation is wrapped to (-π, π] so that it takes the short way across the 2π seam.
    """
    if math.isfinite(phi_meas):
        return phi_pred + dt * gain * math.remainder(phi_meas - phi_pred, _TWO_PI)
    return phi_pred


def observer_step(phi_prev: float, rate_prev: float, rate: float, phi_meas: float, dt: float,
                  gain: float = DEFAULT_OBSERVER_GAIN) -> float:
    """One step of the discrete position observer (eq. 3.12, A = 0, B = C = 1).

    ``φ̂⁻_k = φ̂_{k-1} + dt (φ̇_{k-1} + φ̇_k)/2``, ``φ̂_k = φ̂⁻_k + dt L (φ_meas,k - φ̂⁻_k)``.
    With ``phi_meas`` NaN the correction is skipped (coasting on the gyro).

    Parameters
    ----------
    phi_prev : float
        Previous estimate φ̂_{k-1} [rad].
    rate_prev, rate : float
        Measured angular rate φ̇_meas of the previous and current sample [rad/s].
    phi_meas : float
        Measured angle φ_meas,k from eq. 3.2 [rad], or NaN.
    dt : float
        Sample time [s].
    gain : float
        Observer gain L [1/s]; ``dt * L`` must be in (0, 1] for a stable, non-oscillating filter.

    Returns
    -------
    float
        φ̂_k [rad].

    Notes
    -----
    The issue states the explicit-Euler form ``φ̂_{k+1} = φ̂_k + dt (φ̇_k + L (φ_meas,k - φ̂_k))``.
    This is the same continuous observer (eq. 3.12) with two changes of discretisation: the
    correction uses the current measurement (predict, then correct), and the rate is integrated
    with the trapezoidal rule (:class:`PositionDetector` adds the angular-acceleration term of
    :func:`observer_predict`). Explicit Euler lags by ≈ dt φ̈ / (2 L) under angular acceleration
    (2 mrad at 1 rad/s², 100 Hz, L = 2.5); the trapezoid is exact for constant φ̈, the Hermite
    rule for constant jerk. For constant inputs all forms agree.

    Continuous transfer functions (eq. 3.18): ``φ̂ = φ_t + δ1/(s + L) + L δ2/(s + L)``: a gyro
    offset δ1 leaves a steady error δ1/L (eq. 3.19; discrete: the prediction φ̂⁻ has exactly δ1/L,
    the corrected φ̂ has (1 - L dt) δ1/L), angle noise δ2 is low-passed with its corner at ω = L.
    """
    return observer_correct(observer_predict(phi_prev, rate_prev, rate, dt), phi_meas, dt, gain)


def luenberger_filter(phi_meas, rate, dt: float, gain: float = DEFAULT_OBSERVER_GAIN,
                      phi0: float | None = None, phi_start: float | None = None) -> np.ndarray:
    """Run :func:`observer_step` over arrays (eq. 3.12); NaN measurements coast on the rate.

    Parameters
    ----------
    phi_meas : array_like (n,)
        Measured angles [rad] (NaN where invalid).
    rate : array_like (n,)
        Measured rates [rad/s] (finite).
    dt : float
        Sample time [s].
    gain : float
        Observer gain L [1/s].
    phi0 : float, optional
        Prediction φ̂⁻_0 for the first sample (it is corrected with ``phi_meas[0]``); default
        ``phi_meas[0]``.
    phi_start : float, optional
        Start angle of 3.4 (outside the joint's range, e.g. :func:`start_angle_from_limits`):
        every estimate is kept in [φ_start, φ_start + 2π), the branch of the measurement
        (:func:`continuous_angle`). The innovation takes the short way across the 2π seam, so
        without it an estimate started in the gap outside the range (``phi0`` or a jolted first
        reading) can settle on the measurement + 2π (:class:`PositionDetector` always keeps its
        estimates on the branch). Default: no branch, angles as they come (as for a joint
        turning without limits).

    Returns
    -------
    ndarray (n,)
        Estimates φ̂_k [rad].

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(5) * 0.01
    >>> np.round(luenberger_filter(0.2 * t, np.full(5, 0.2), 0.01), 12)
    array([0.   , 0.002, 0.004, 0.006, 0.008])
    """
    pm = np.asarray(phi_meas, dtype=float)
    w = np.asarray(rate, dtype=float)
    if pm.shape != w.shape or pm.ndim != 1 or pm.size == 0:
        raise ValueError("phi_meas and rate must be non-empty 1-d arrays of equal length")
    if not np.all(np.isfinite(w)):
        raise ValueError("rate must be finite everywhere")
    if phi0 is None:
        if not math.isfinite(pm[0]):
            raise ValueError("phi_meas[0] is not finite and no phi0 is given")
        phi0 = float(pm[0])
    if phi_start is not None and not math.isfinite(phi_start):
        raise ValueError(f"phi_start must be finite, got {phi_start!r}")

    def branch(phi):
        return phi if phi_start is None else float(continuous_angle(phi, phi_start))

    out = np.empty_like(pm)
    out[0] = branch(observer_correct(float(phi0), float(pm[0]), dt, gain))
    for k in range(1, pm.size):
        out[k] = branch(observer_step(out[k - 1], float(w[k - 1]), float(w[k]), float(pm[k]), dt, gain))
    return out


# ---------------------------------------------------------------------------------------------
# Geometry from the machine description
# ---------------------------------------------------------------------------------------------
_PARTS = ("chassis", "boom", "tool_carrier")


def _boom_rates(w_c, dw_c, w_b, dw_b, phi_bm):
    """Boom rate and angular acceleration (..., 3) in K3 with their x/z components from the
    chassis IMU's (w_c, dw_c) through J1 and the boom IMU's own y components (w_b, dw_b):
    ω_3 = R_y(φ)ᵀ ω_2 + ω_rel, ω̇_3 = R_y(φ)ᵀ ω̇_2 + (R_y(φ)ᵀ ω_2) × ω_rel + ω̇_rel, ω_rel = [0, φ̇_BM, 0]."""
    w_c, dw_c, w_b, dw_b = (np.asarray(v, dtype=float) for v in (w_c, dw_c, w_b, dw_b))
    c, s = np.cos(phi_bm), np.sin(phi_bm)
    # R_y(φ)ᵀ v = [c v_x - s v_z, v_y, s v_x + c v_z]
    w2x, w2z = c * w_c[..., 0] - s * w_c[..., 2], s * w_c[..., 0] + c * w_c[..., 2]
    d2x, d2z = c * dw_c[..., 0] - s * dw_c[..., 2], s * dw_c[..., 0] + c * dw_c[..., 2]
    dphi = w_b[..., 1] - w_c[..., 1]
    w = np.stack([w2x, w_b[..., 1], w2z], axis=-1)
    dw = np.stack([d2x - w2z * dphi, dw_b[..., 1], d2z + w2x * dphi], axis=-1)
    return w, dw


def _float_column(values) -> np.ndarray:
    """A channel as float (n,): what ``float(v)`` gives per value, NaN where it cannot."""
    a = np.asarray(values)
    if a.dtype.kind in "fiub":
        return a.astype(float)
    out = np.empty(a.shape[0])
    for i, v in enumerate(a.tolist()):
        try:
            out[i] = float(v)
        except (TypeError, ValueError):
            out[i] = math.nan
    return out


@dataclass(frozen=True)
class ImuGeometry:
    """Where an IMU sits: its part (``chassis``/``boom``/``tool_carrier``), its position in that
    part's frame (K2/K3/K4) [m], its nominal mounting angle [rad], declared axes and the channel
    prefix (lower-case IMU name, e.g. ``s3``)."""

    name: str
    part: str
    position: tuple[float, float, float]
    mount_angle: float
    axes: tuple[str, ...]
    prefix: str


@dataclass(frozen=True)
class LoaderGeometry:
    """What position detection needs from the machine description.

    ``imus`` maps part -> :class:`ImuGeometry`; ``r_j2`` is J2 in K3 [m] (r_3K4 of eq. 2.24);
    ``limits_bm``/``limits_4`` are the J1/J2 joint limits [rad] (for the 3.4 start angles).
    """

    imus: dict[str, ImuGeometry]
    r_j2: tuple[float, float, float]
    limits_bm: tuple[float, float]
    limits_4: tuple[float, float]


def loader_geometry(loader) -> LoaderGeometry:
    """Read IMU positions, J2's position in K3 and the joint limits from a machine description.

    Parameters
    ----------
    loader : LoaderModel, MachineSpec, str or Path
        Anything with ``.spec`` (and optionally a fixed-base Pinocchio ``.model``), a
        :class:`~dynweisys.machine.MachineSpec`, or the path of a URDF.

    Returns
    -------
    LoaderGeometry

    Raises
    ------
    ValueError
        If the machine has not exactly one IMU on each of chassis, boom and tool carrier, or J2
        is not a child of J1.

    Examples
    --------
    >>> from dynweisys.machine import reference_urdf
    >>> g = loader_geometry(reference_urdf())
    >>> g.imus["boom"].name, g.imus["boom"].position, g.r_j2
    ('S3', (0.513, -0.574, 0.317), (2.95, 0.0, 0.0))
    """
    import pinocchio as pin

    from dynweisys.machine import MachineSpec, read_machine_spec

    if isinstance(loader, (str, Path)):
        spec, model = read_machine_spec(loader), None
    elif isinstance(loader, MachineSpec):
        spec, model = loader, None
    else:
        spec, model = loader.spec, getattr(loader, "model", None)
    if model is None or not hasattr(model, "getFrameId"):
        model = pin.buildModelFromUrdf(str(spec.urdf_path))
    j1, j2 = model.getJointId(spec.j1), model.getJointId(spec.j2)
    if model.parents[j2] != j1 or model.parents[j1] != 0:
        raise ValueError(f"{spec.name}: J2 ({spec.j2}) must be a child of J1 ({spec.j1}), "
                         "J1 of the chassis")
    part_of = {0: "chassis", j1: "boom", j2: "tool_carrier"}
    imus: dict[str, ImuGeometry] = {}
    for s in spec.imus:
        fr = model.frames[model.getFrameId(s.frame)]
        part = part_of.get(int(fr.parentJoint))
        if part is None:
            raise ValueError(f"{spec.name}: IMU {s.name} sits on joint "
                             f"{model.names[fr.parentJoint]!r}, not on chassis, boom or tool carrier")
        if part in imus:
            raise ValueError(f"{spec.name}: two IMUs on the {part} ({imus[part].name}, {s.name})")
        pos = tuple(float(v) for v in fr.placement.translation)
        imus[part] = ImuGeometry(s.name, part, pos, float(s.mount_angle), tuple(s.axes), s.name.lower())
    missing = [p for p in _PARTS if p not in imus]
    if missing:
        raise ValueError(f"{spec.name}: position detection needs an IMU on each of chassis, boom "
                         f"and tool carrier; missing on {missing}")
    lim = (model.lowerPositionLimit, model.upperPositionLimit)
    iq1, iq2 = model.joints[j1].idx_q, model.joints[j2].idx_q
    return LoaderGeometry(
        imus=imus,
        r_j2=tuple(float(v) for v in model.jointPlacements[j2].translation),
        limits_bm=(float(lim[0][iq1]), float(lim[1][iq1])),
        limits_4=(float(lim[0][iq2]), float(lim[1][iq2])),
    )


# ---------------------------------------------------------------------------------------------
# Streaming detector
# ---------------------------------------------------------------------------------------------
class PositionStatus:
    """Bit values of :attr:`PositionState.status` (combine with ``|``; 0 = all fine).

    ``COASTING_BM``/``COASTING_4``: the angle is integrated from the gyro alone (its measured angle
    is invalid) for at most ``max_coast``. ``RATE_HELD_BM``/``RATE_HELD_4``: a gyro sample is
    missing and the last valid rate is held (at most ``max_rate_hold``). ``UNKNOWN_BM``/
    ``UNKNOWN_4``: the angle is NaN (outage too long, or no valid start yet). The remaining bits
    say why: an accelerometer reading is missing/not finite, saturated, or too short to have a
    direction; a gyro reading missing or saturated; a time gap (dropped frames) or a time stamp
    that does not increase; the tilt is unknown; the strokes are unknown (chain not assemblable or
    no loader model). ``RESTART``: an observer was (re)initialised from this sample's measured
    angle (first sample, after an outage, after a time gap longer than ``max_rate_hold``): the
    angle carries that one measurement's noise, unfiltered. ``OUT_OF_RANGE``: φ_BM or φ_4 lies
    more than ``range_margin`` outside its joint limits (wrong mounting angle, or wrong limits).
    """

    OK = 0
    COASTING_BM = 1 << 0
    COASTING_4 = 1 << 1
    RATE_HELD_BM = 1 << 2
    RATE_HELD_4 = 1 << 3
    UNKNOWN_BM = 1 << 4
    UNKNOWN_4 = 1 << 5
    ACCEL_MISSING = 1 << 6
    ACCEL_SATURATED = 1 << 7
    ACCEL_SHORT = 1 << 8
    GYRO_MISSING = 1 << 9
    GYRO_SATURATED = 1 << 10
    TIME_GAP = 1 << 11
    TILT_UNKNOWN = 1 << 12
    STROKES_UNKNOWN = 1 << 13
    RESTART = 1 << 14
    OUT_OF_RANGE = 1 << 15

    _NAMES = ("COASTING_BM", "COASTING_4", "RATE_HELD_BM", "RATE_HELD_4", "UNKNOWN_BM",
              "UNKNOWN_4", "ACCEL_MISSING", "ACCEL_SATURATED", "ACCEL_SHORT", "GYRO_MISSING",
              "GYRO_SATURATED", "TIME_GAP", "TILT_UNKNOWN", "STROKES_UNKNOWN", "RESTART",
              "OUT_OF_RANGE")

    @classmethod
    def names(cls, status: int) -> list[str]:
        """Names of the bits set in ``status``."""
        return [n for n in cls._NAMES if int(status) & getattr(cls, n)]


@dataclass
class PositionState:
    """Output of :meth:`PositionDetector.update` for one sample (SI units, rad).

    Angles: ``phi_bm`` (K3 vs K2), ``phi_4`` (K4 vs K3, J2), ``phi_bu = phi_bm + phi_4``;
    ``*_meas`` are the raw eq. 3.2 angles (NaN where invalid). Relative rates ``dphi_*`` [rad/s]
    and angular accelerations ``ddphi_*`` [rad/s²] from gyro differences (2.6.5); absolute y
    rates ``omega_*`` and angular accelerations ``domega_*`` of chassis, boom and tool carrier
    (NaN where that IMU's gyro failed). ``tilt`` [rad] from eq. A.14. ``strokes`` /
    ``stroke_velocities``: function -> pin-to-pin length [m] / rate [m/s]; ``levers``: function ->
    (∂stroke/∂φ_BM, ∂stroke/∂φ_4) [m/rad], the static model's TQ per newton of cylinder force
    (:meth:`~dynweisys.model.LoaderModel.function_levers`). ``status``: bits of
    :class:`PositionStatus`; ``flags``: the shared :class:`~dynweisys.flags.SampleFlag`;
    ``reasons``: human-readable causes.
    """

    t: float = math.nan
    phi_bm: float = math.nan
    phi_4: float = math.nan
    phi_bu: float = math.nan
    phi_bm_meas: float = math.nan
    phi_4_meas: float = math.nan
    dphi_bm: float = math.nan
    dphi_4: float = math.nan
    dphi_bu: float = math.nan
    ddphi_bm: float = math.nan
    ddphi_4: float = math.nan
    ddphi_bu: float = math.nan
    omega_chassis: float = math.nan
    omega_boom: float = math.nan
    omega_tool: float = math.nan
    domega_chassis: float = math.nan
    domega_boom: float = math.nan
    domega_tool: float = math.nan
    tilt: float = math.nan
    coast_time_bm: float = 0.0
    coast_time_4: float = 0.0
    status: int = 0
    flags: int = 0
    strokes: dict[str, float] = field(default_factory=dict)
    stroke_velocities: dict[str, float] = field(default_factory=dict)
    levers: dict[str, tuple[float, float]] = field(default_factory=dict)
    reasons: tuple[str, ...] = ()


_SCALAR_FIELDS = tuple(f.name for f in fields(PositionState)
                       if f.name not in ("strokes", "stroke_velocities", "levers", "reasons"))


@dataclass
class _ImuReading:
    f: np.ndarray | None  # specific force, part axes
    w: np.ndarray | None  # rate, part axes
    dw: np.ndarray | None  # angular acceleration, part axes
    accel_problem: int
    gyro_problem: int
    why: list[str]
    xz_rates_measured: bool = True  # the unit measures gx or gz


class _Joint:
    """Observer state for one joint (bm or 4)."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.ready = False
        self.phi = math.nan  # estimate of the previous sample
        self.rate = math.nan
        self.drate = math.nan
        self.coast = 0.0
        self.hold = 0.0


class PositionDetector:
    """Streaming position detection from three IMUs (thesis chapter 3).

    Per sample: correct the IMU readings (3.5, 3.6), transfer the chassis IMU's specific force to
    the boom IMU (eq. 3.1) and the boom IMU's to the tool-carrier IMU (eq. 2.24), take the angles
    between the vector pairs (eq. 3.2), make them continuous (3.4), fuse them with the gyro
    difference rates in the observer (eq. 3.12), and derive tilt (eq. A.14) and the cylinder
    strokes and stroke velocities (3.8, via the closed-chain model).

    Parameters
    ----------
    loader : LoaderModel, MachineSpec, str or Path
        The machine. With a ``LoaderModel`` (``dynweisys.model``) the strokes and stroke
        velocities are computed; with a spec or path a ``LoaderModel`` is built if
        ``dynweisys.model`` is importable, else strokes are left empty (STROKES_UNKNOWN).
    observer_gain : float
        L [1/s] (3.7.1.3); default 2.5.
    corrections : mapping IMU name -> ImuCorrection, optional
        Calibrated corrections; IMUs not listed use their nominal mounting angle only.
    max_coast : float
        Longest gyro-only integration [s] before the angle is declared unknown.
    dt : float
        Nominal sample time [s]; used when a sample has no time stamp ``t``. A step longer than
        1.5 dt between time stamps is flagged TIME_GAP; it is bridged by integrating the rates
        at both ends when the missing time (step - dt) is at most ``max_rate_hold``, otherwise
        the observers restart from the new sample's measurement.
    min_specific_force : float
        Shortest usable x-z specific-force vector [m/s²].
    accel_range, gyro_range : float
        Full scales [m/s², rad/s]; readings at or beyond are saturated.
    max_rate_hold : float
        Longest time [s] a missing gyro sample is replaced by the last valid rate.
    start_angles : (float, float), optional
        φ_start for φ_BM and φ_4 (3.4) [rad]; default the middle of the gap outside each joint's
        limits in the URDF.
    initial_iterations : int
        Fixed-point iterations of eq. 3.1/3.2 at a (re)start (see Notes).
    range_margin : float
        Margin beyond the J1/J2 limits before OUT_OF_RANGE is set [rad].
    boom_rates_from_chassis : bool
        If the boom IMU measures neither gx nor gz, take the boom's x/z angular velocity and
        acceleration from the chassis IMU through the J1 kinematics (see Notes) instead of 0
        (the thesis' choice, 4.5.2.5; ``False`` reproduces it).
    compute_strokes : bool
        Evaluate strokes and stroke velocities (one loop-closure solve per sample).

    Notes
    -----
    **Input sample** (a mapping, SI units). Per IMU with channel prefix ``p`` = lower-case IMU name
    (``s2``, ``s3``, ``s4`` for the reference loader): ``p_ax``, ``p_ay``, ``p_az`` specific force
    [m/s²] and ``p_gx``, ``p_gy``, ``p_gz`` angular rate [rad/s], all in sensor axes, and ``p_dgx``,
    ``p_dgy``, ``p_dgz`` angular acceleration [rad/s²] (the thesis' IMUs derive ``dgy``). Optional
    ``t`` [s]. Channels the IMU declares in the machine description (``axes``) and ``p_ax``,
    ``p_az``, ``p_gy`` must be present and finite, otherwise the IMU is faulty for that sample.
    Undeclared axes that are absent or NaN are unmeasured and taken as 0 (4.5.2.5); finite ones
    are used. An absent or NaN angular acceleration is the backward difference of its rate (0 at
    the first sample). A :class:`~dynweisys.recording.Recording` has exactly these channels.

    **Exactness.** The transfer of eqs. 3.1/2.24 is exact for any rigid motion when all three
    rates and angular accelerations are given; with the y components only (thesis IMUs) it is exact
    for chassis motion in the x-z plane (pitch, bounce, surge) and has an error of order
    |ω_xz|²r + |ω̇_xz|r under roll/yaw. The thesis sets unmeasured rates to 0 (4.5.2.5); but a
    boom IMU without gx/gz has the chassis' x/z rates turned by φ_BM (J1 is a pin about y), so
    with ``boom_rates_from_chassis`` these are taken from the chassis IMU for eq. 2.24. On the
    reference loader turning at 0.3 rad/s yaw with the boom moving (S2 measures gz), this cuts the
    φ_4 error of the thesis' IMU set from 31 mrad to 0.1 mrad (7 mrad with an added roll of
    0.2 rad/s and 1 rad/s², which no IMU of the set measures) (tested). The rotation R_y(φ) in the transfer uses the observer's
    prediction for the current sample (the thesis uses the previous step's angle, 3.1).

    **Observer** (eq. 3.12, one per joint, on φ_BM and φ_4 with the gyro-difference rates):
    prediction ``φ̂⁻_k = φ̂_{k-1} + h (φ̇_{k-1} + φ̇_k)/2 + h² (φ̈_{k-1} - φ̈_k)/12`` (cubic Hermite
    with the IMUs' angular accelerations, :func:`observer_predict`), correction
    ``φ̂_k = φ̂⁻_k + h L (φ_meas,k - φ̂⁻_k)``. The explicit-Euler form of the issue lags by
    ≈ h φ̈ / (2 L) under angular acceleration; this one tracks exact signals to 1e-12 rad.

    **Accuracy** (tests/test_position.py): exact IMU signals of a pitching, bouncing chassis with a
    moving boom and tool carrier: < 1e-9 rad throughout. With the plant's IMU model (white noise
    0.03 m/s², 2e-3 rad/s, ``dgy`` from the unit's 3-sample differentiator), after start-up:
    about 2 mrad rms against 13-19 mrad rms for eq. 3.2 alone; most of the 2 mrad is the one-sample
    lag of the derived ``dgy`` in the transfer of eq. 3.1 (chassis pitch jerk x lever arm).

    **Start-up.** The thesis starts eq. 3.1 with φ = 0 and accepts a deviation for the first
    cycles. Here, at the first valid sample (and after an outage), eqs. 3.1/3.2 are iterated as a
    fixed point φ ← angle(transfer(φ)) starting from 0; the contraction factor is about
    (|ω|² + |ω̇|) r / |f| (< 0.1 for loader motion), so ``initial_iterations = 10`` reaches the
    exact angle to < 1e-9 rad (tested), and the observer is initialised with it: there is no
    settling from a wrong start. What remains is the noise δ2 of that one measurement, which decays
    as exp(-L t): time constant 1/L = 0.4 s, 1 % after ln(100)/L = 1.84 s at L = 2.5 (tested on
    the discrete filter: (1 - L dt)^k).

    **Bad input.** A sample whose accelerometer reading (of either IMU of a joint) is missing, not
    finite, saturated or shorter than ``min_specific_force`` gives no measured angle: the observer
    coasts on the gyro (COASTING_*, IMU_FAULT) for at most ``max_coast`` and recovers without a
    restart; after that the angle is NaN (UNKNOWN_*, POSITION_UNKNOWN) until a valid measurement
    restarts it. A missing gyro sample is bridged with the last rate for ``max_rate_hold``
    (RATE_HELD_*), a longer gyro outage makes the angle unknown at once; the same holds for
    dropped frames seen as a time gap (TIME_GAP), after which the observer restarts (RESTART) as
    soon as a valid measurement arrives. Arrays keep their length.

    Examples
    --------
    >>> from dynweisys.machine import reference_urdf
    >>> det = PositionDetector(reference_urdf(), compute_strokes=False)
    >>> g = 9.81
    >>> s = {"s2_ax": 0.0, "s2_az": g, "s2_gy": 0.0, "s2_gz": 0.0,
    ...      "s3_ax": 0.0, "s3_az": g, "s3_gy": 0.0, "s4_ax": 0.0, "s4_az": g, "s4_gy": 0.0}
    >>> st = det.update(s)   # all sensors read "up" in their own axes
    >>> round(st.phi_bm, 4), round(st.phi_4, 4)   # = the mounting angle differences (Table A.4)
    (0.5818, -1.5888)
    """

    def __init__(self, loader, observer_gain: float = DEFAULT_OBSERVER_GAIN,
                 corrections: Mapping[str, ImuCorrection] | None = None,
                 max_coast: float = DEFAULT_MAX_COAST, dt: float = DEFAULT_SAMPLE_TIME,
                 min_specific_force: float = DEFAULT_MIN_SPECIFIC_FORCE,
                 accel_range: float = DEFAULT_ACCEL_RANGE, gyro_range: float = DEFAULT_GYRO_RANGE,
                 max_rate_hold: float = DEFAULT_MAX_RATE_HOLD,
                 start_angles: tuple[float, float] | None = None,
                 initial_iterations: int = DEFAULT_INITIAL_ITERATIONS,
                 range_margin: float = DEFAULT_RANGE_MARGIN,
                 boom_rates_from_chassis: bool = True,
                 compute_strokes: bool = True):
        for name, val in (("observer_gain", observer_gain), ("dt", dt),
                          ("accel_range", accel_range), ("gyro_range", gyro_range)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive finite number, got {val}")
        for name, val in (("max_coast", max_coast), ("max_rate_hold", max_rate_hold),
                          ("min_specific_force", min_specific_force), ("range_margin", range_margin)):
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {val}")
        if observer_gain * dt > 1.0:
            raise ValueError(f"observer_gain * dt = {observer_gain * dt} > 1: the discrete "
                             "observer would oscillate")
        if int(initial_iterations) < 1:
            raise ValueError("initial_iterations must be >= 1")
        self.geometry = loader_geometry(loader)
        self.observer_gain = float(observer_gain)
        self.max_coast = float(max_coast)
        self.dt = float(dt)
        self.min_specific_force = float(min_specific_force)
        self.accel_range = float(accel_range)
        self.gyro_range = float(gyro_range)
        self.max_rate_hold = float(max_rate_hold)
        self.initial_iterations = int(initial_iterations)
        self.range_margin = float(range_margin)
        self.boom_rates_from_chassis = bool(boom_rates_from_chassis)
        g = self.geometry
        if start_angles is None:
            start_angles = (start_angle_from_limits(*g.limits_bm), start_angle_from_limits(*g.limits_4))
        self.start_angles = (float(start_angles[0]), float(start_angles[1]))
        corrections = dict(corrections or {})
        names = {i.name for i in g.imus.values()}
        unknown = set(corrections) - names
        if unknown:
            raise ValueError(f"corrections for unknown IMUs {sorted(unknown)}; machine has {sorted(names)}")
        self.corrections = {i.name: corrections.get(i.name, ImuCorrection(i.mount_angle))
                            for i in g.imus.values()}
        self._pos = {p: np.asarray(i.position) for p, i in g.imus.items()}
        self._r_j2 = np.asarray(g.r_j2)
        self.loader_model = None
        self.compute_strokes = bool(compute_strokes)
        if compute_strokes:
            self.loader_model = self._make_loader_model(loader)
        self.functions: list[str] = []
        if self.loader_model is not None:
            self.functions = list(self.loader_model.spec.functions)
        self.reset()

    # -- set-up helpers -------------------------------------------------------------------
    @staticmethod
    def _make_loader_model(loader):
        if hasattr(loader, "strokes") and hasattr(loader, "spec"):
            return loader
        try:
            from dynweisys.model import LoaderModel
        except ImportError:
            return None
        path = loader.urdf_path if hasattr(loader, "urdf_path") else loader
        return LoaderModel(path)

    def reset(self) -> None:
        """Forget the observer state (a new recording starts)."""
        self._joints = {"bm": _Joint(), "4": _Joint()}
        self._t_prev = math.nan
        self._prev_rates: dict[str, np.ndarray | None] = {p: None for p in _PARTS}

    # -- input ----------------------------------------------------------------------------
    def _read(self, sample: Mapping, part: str, h: float) -> _ImuReading:
        imu = self.geometry.imus[part]
        corr = self.corrections[imu.name]
        p = imu.prefix
        why: list[str] = []
        declared = set(imu.axes) | {"ax", "az", "gy"}

        def value(key):
            if key not in sample:
                return None
            try:
                return float(sample[key])
            except (TypeError, ValueError):
                return math.nan

        def channel(axis):
            """(value, measured): declared axes must be finite, others are 0 if not given."""
            v = value(f"{p}_{axis}")
            if axis in declared:
                return (math.nan if v is None else v), True
            if v is not None and math.isfinite(v):
                return v, True
            return 0.0, False

        acc = [channel(a) for a in ("ax", "ay", "az")]
        accel_problem = 0
        fa = np.array([v for v, _ in acc])
        if not np.all(np.isfinite(fa)):
            accel_problem = PositionStatus.ACCEL_MISSING
            why.append(f"{imu.name}: specific force missing or not finite")
        elif np.any(np.abs(fa) >= self.accel_range):
            accel_problem = PositionStatus.ACCEL_SATURATED
            why.append(f"{imu.name}: accelerometer saturated")
        f = None
        if not accel_problem:
            meas = np.array([m for _, m in acc])
            f = corr.rotate(np.where(meas, (fa - np.asarray(corr.offset)) * np.asarray(corr.scale), 0.0))
            if math.hypot(f[0], f[2]) < self.min_specific_force:
                accel_problem = PositionStatus.ACCEL_SHORT
                why.append(f"{imu.name}: specific force shorter than "
                           f"{self.min_specific_force} m/s² (no direction)")
                f = None
        rates = [channel(a) for a in ("gx", "gy", "gz")]
        wr = np.array([v for v, _ in rates])
        gyro_problem = 0
        w = dw = None
        prev = self._prev_rates[part]
        self._prev_rates[part] = None
        if not np.all(np.isfinite(wr)):
            gyro_problem = PositionStatus.GYRO_MISSING
            why.append(f"{imu.name}: angular rate missing or not finite")
        elif np.any(np.abs(wr) >= self.gyro_range):
            gyro_problem = PositionStatus.GYRO_SATURATED
            why.append(f"{imu.name}: gyro saturated")
        else:
            meas = np.array([m for _, m in rates])
            ws = np.where(meas, wr - np.asarray(corr.gyro_offset), 0.0)  # sensor axes, offset-free
            dws = np.zeros(3)
            for i, axis in enumerate(("dgx", "dgy", "dgz")):
                v = value(f"{p}_{axis}")
                if v is not None and math.isfinite(v):
                    dws[i] = v
                elif rates[i][1] and prev is not None:
                    dws[i] = (ws[i] - prev[i]) / h  # derived from the rate, as the IMU does (2.5)
                    if v is not None:
                        why.append(f"{imu.name}: {axis} not finite, derived from the rate")
            w, dw = corr.rotate(ws), corr.rotate(dws)
            self._prev_rates[part] = ws
        return _ImuReading(f, w, dw, accel_problem, gyro_problem, why,
                           xz_rates_measured=rates[0][1] or rates[2][1])

    # -- measured angles --------------------------------------------------------------------
    def _meas_bm(self, rc: _ImuReading, rb: _ImuReading, phi: float) -> float:
        """Eq. 3.1 + 3.2 for φ_BM given the angle used in R_y."""
        a = transfer_across_joint(rc.f, rc.w, rc.dw, self._pos["chassis"], np.zeros(3), phi,
                                  rb.w[1] - rc.w[1], rb.dw[1] - rc.dw[1], self._pos["boom"])
        return float(continuous_angle(signed_angle_xz(a, rb.f), self.start_angles[0]))

    def _meas_4(self, rb: _ImuReading, rt: _ImuReading, phi: float) -> float:
        """Eq. 2.24 + 3.2 for φ_4 given the angle used in R_y."""
        a = transfer_across_joint(rb.f, rb.w, rb.dw, self._pos["boom"], self._r_j2, phi,
                                  rt.w[1] - rb.w[1], rt.dw[1] - rb.dw[1], self._pos["tool_carrier"])
        return float(continuous_angle(signed_angle_xz(a, rt.f), self.start_angles[1]))

    @staticmethod
    def _boom_rates_from_chassis(rc: _ImuReading, rb: _ImuReading, phi_bm: float) -> _ImuReading:
        """Boom x/z rate and angular acceleration from the chassis IMU (J1 is a pin about y).

        ω_3 = R_y(φ)ᵀ ω_2 + ω_rel, ω̇_3 = R_y(φ)ᵀ ω̇_2 + (R_y(φ)ᵀ ω_2) × ω_rel + ω̇_rel (K3 axes),
        ω_rel = [0, φ̇_BM, 0]; the boom IMU's own y components are kept.
        """
        w, dw = _boom_rates(rc.w, rc.dw, rb.w, rb.dw, phi_bm)
        return _ImuReading(rb.f, w, dw, rb.accel_problem, rb.gyro_problem, rb.why,
                           xz_rates_measured=True)

    def _fixed_point(self, fn, r1, r2, phi0: float) -> float:
        phi = phi0
        for _ in range(self.initial_iterations):
            new = fn(r1, r2, phi)
            if abs(new - phi) < 1e-13:
                return new
            phi = new
        return phi

    # -- observer per joint -----------------------------------------------------------------
    def _step_joint(self, j: _Joint, h: float, meas_fn, r1, r2, coast_bit, held_bit, unknown_bit,
                    phi_start: float):
        """Observer for one joint. Returns (phi_out, phi_meas, rate, drate, status bits).

        The estimate is kept in the measurement's range [φ_start, φ_start + 2π) (3.4): the
        innovation takes the short way across the 2π seam, so an estimate started in the gap
        outside the joint's range (a restart on a jolted reading) would otherwise settle on the
        measurement + 2π, an angle the loader cannot have, and stay there for the whole run.
        """
        status = 0
        if j.ready and h - self.dt > self.max_rate_hold + 1e-12:
            j.reset()  # frames dropped for longer than a rate hold may bridge: start afresh
        accel_ok = r1.f is not None and r2.f is not None
        gyro_ok = r1.w is not None and r2.w is not None
        nan4 = (math.nan, math.nan, math.nan, math.nan)
        if gyro_ok:
            rate = float(r2.w[1] - r1.w[1])
            drate = float(r2.dw[1] - r1.dw[1])
        if not j.ready:
            if accel_ok and gyro_ok:
                phi_m = self._fixed_point(meas_fn, r1, r2, 0.0)
                j.ready, j.coast, j.hold = True, 0.0, 0.0
                j.phi, j.rate, j.drate = phi_m, rate, drate
                return phi_m, phi_m, rate, drate, PositionStatus.RESTART
            return (*nan4, unknown_bit)
        rate_prev, drate_prev = j.rate, j.drate
        if gyro_ok:
            j.hold = 0.0
            j.rate, j.drate = rate, drate
        else:  # zero-order hold of the last rate over dropped gyro samples
            j.hold += h
            status |= held_bit
            if j.hold > self.max_rate_hold + 1e-12:
                j.reset()
                return (*nan4, unknown_bit)
        phi_pred = observer_predict(j.phi, rate_prev, j.rate, h, drate_prev, j.drate)
        phi_m = math.nan
        if accel_ok and gyro_ok:
            phi_m = meas_fn(r1, r2, phi_pred)  # R_y(φ) of eq. 3.1/2.24 at the predicted angle
            j.coast = 0.0
        else:
            j.coast += h
            status |= coast_bit
            if j.coast > self.max_coast + 1e-12:
                j.reset()
                return (*nan4, unknown_bit)
        # over a long step (bridged gap) the correction weight h L is capped at 1
        j.phi = float(continuous_angle(observer_correct(phi_pred, phi_m, h, min(self.observer_gain, 1.0 / h)),
                                       phi_start))
        return j.phi, phi_m, j.rate, j.drate, status

    # -- public -----------------------------------------------------------------------------
    def update(self, sample: Mapping) -> PositionState:
        """Process one sample (see the class Notes for the channel names) -> PositionState."""
        t = sample.get("t", math.nan)
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        status = 0
        h = self.dt
        why: list[str] = []
        if math.isfinite(t) and math.isfinite(self._t_prev):
            if t > self._t_prev:
                h = t - self._t_prev
                if h > 1.5 * self.dt:
                    status |= PositionStatus.TIME_GAP
                    why.append(f"time gap of {h:.3g} s (dropped frames)")
            else:
                status |= PositionStatus.TIME_GAP
                why.append(f"time stamp {t} does not increase; nominal step used")
        if math.isfinite(t):
            self._t_prev = t
        rd = {p: self._read(sample, p, h) for p in _PARTS}
        why += [w for p in _PARTS for w in rd[p].why]
        for r in rd.values():
            status |= r.accel_problem | r.gyro_problem
        rc, rb, rt = rd["chassis"], rd["boom"], rd["tool_carrier"]
        S = PositionStatus
        p_bm, m_bm, w_bm, dw_bm, s1 = self._step_joint(self._joints["bm"], h, self._meas_bm, rc, rb,
                                                       S.COASTING_BM, S.RATE_HELD_BM, S.UNKNOWN_BM,
                                                       self.start_angles[0])
        if (self.boom_rates_from_chassis and not rb.xz_rates_measured and rb.w is not None
                and rc.w is not None and math.isfinite(p_bm)):
            rb = self._boom_rates_from_chassis(rc, rb, p_bm)
        p_4, m_4, w_4, dw_4, s2 = self._step_joint(self._joints["4"], h, self._meas_4, rb, rt,
                                                   S.COASTING_4, S.RATE_HELD_4, S.UNKNOWN_4,
                                                   self.start_angles[1])
        status |= s1 | s2
        st = PositionState(t=t, phi_bm=p_bm, phi_4=p_4, phi_bu=p_bm + p_4, phi_bm_meas=m_bm,
                           phi_4_meas=m_4, dphi_bm=w_bm, dphi_4=w_4, dphi_bu=w_bm + w_4,
                           ddphi_bm=dw_bm, ddphi_4=dw_4, ddphi_bu=dw_bm + dw_4,
                           coast_time_bm=self._joints["bm"].coast, coast_time_4=self._joints["4"].coast)
        for part, name in (("chassis", "chassis"), ("boom", "boom"), ("tool_carrier", "tool")):
            r = rd[part]
            if r.w is not None:
                setattr(st, f"omega_{name}", float(r.w[1]))
                setattr(st, f"domega_{name}", float(r.dw[1]))
        if rc.f is not None:
            st.tilt = float(tilt_angle(rc.f))
        else:
            status |= S.TILT_UNKNOWN
            why.append("tilt unknown: chassis IMU specific force invalid")
        for val, (lo, hi), what in ((p_bm, self.geometry.limits_bm, "boom angle"),
                                    (p_4, self.geometry.limits_4, "tool-carrier angle")):
            if math.isfinite(val) and not lo - self.range_margin <= val <= hi + self.range_margin:
                status |= S.OUT_OF_RANGE
                why.append(f"{what} {val:.4g} rad outside the joint limits [{lo:.4g}, {hi:.4g}]")
        if s1 & S.UNKNOWN_BM:
            why.append("boom angle unknown")
        if s2 & S.UNKNOWN_4:
            why.append("tool-carrier angle unknown")
        if s1 & S.COASTING_BM or s2 & S.COASTING_4:
            why.append("coasting on the gyro")
        # strokes (3.8) via the closed-chain model
        if self.loader_model is not None and math.isfinite(p_bm) and math.isfinite(p_4):
            try:
                lm = self.loader_model
                q = lm.solve(p_bm, p_4, check_limits=False)
                st.strokes = {k: float(v) for k, v in lm.strokes(p_bm, p_4, q=q).items()}
                lev = lm.function_levers(q)  # = model.stroke_velocities' levers
                vel = lev.T @ np.array([w_bm, w_4], dtype=float)
                st.stroke_velocities = {fn: float(x) for fn, x in zip(lm.functions, vel, strict=True)}
                st.levers = {fn: (float(lev[0, k]), float(lev[1, k])) for k, fn in enumerate(lm.functions)}
            except (ValueError, np.linalg.LinAlgError) as exc:  # UnreachablePoseError is a ValueError
                st.strokes, st.stroke_velocities, st.levers = {}, {}, {}
                status |= S.STROKES_UNKNOWN
                why.append(f"strokes unknown: {exc}")
        elif self.compute_strokes:
            status |= S.STROKES_UNKNOWN
        if self.loader_model is not None and not st.strokes:
            st.strokes = {fn: math.nan for fn in self.functions}
            st.stroke_velocities = {fn: math.nan for fn in self.functions}
        st.status, st.flags, st.reasons = int(status), int(self._flags_of(status)), tuple(why)
        return st

    def _flags_of(self, status):
        """The shared :class:`~dynweisys.flags.SampleFlag` of status bits (an int or an array)."""
        S = PositionStatus
        imu = S.ACCEL_MISSING | S.ACCEL_SATURATED | S.ACCEL_SHORT | S.GYRO_MISSING | S.GYRO_SATURATED | S.TIME_GAP
        unknown = S.UNKNOWN_BM | S.UNKNOWN_4 | (S.STROKES_UNKNOWN if self.loader_model is not None else 0)
        return (np.where(status & imu, int(SampleFlag.IMU_FAULT), 0)
                | np.where(status & unknown, int(SampleFlag.POSITION_UNKNOWN), 0))

    # -- blocks of samples (vectorised; same numbers as update) ------------------------------
    def update_block(self, channels: Mapping) -> dict[str, np.ndarray]:
        """Process a block of samples from the current state; the arrays :meth:`update` gives.

        The same results as calling :meth:`update` on each row in turn (to rounding, < 1e-12
        rad; statuses and flags identical), and the detector is left in the same state, so a
        stream cut into blocks of any length gives the same numbers as one block or single
        samples. The IMU corrections, the transfer of eqs. 3.1/2.24 and the closed-chain strokes
        (3.8) are evaluated on whole arrays; only the observer of eq. 3.12 runs sample by sample,
        with the measured angle's dependence on the predicted angle written as
        ``a(φ) = A + B cos φ + C sin φ`` (the transfer is affine in R_y(φ) r_t).

        Parameters
        ----------
        channels : mapping channel -> array_like (n,)
            The channels of the class Notes (plus ``t`` [s] if known), all of length n.

        Returns
        -------
        dict of str -> ndarray (n,)
            As :meth:`run`.
        """
        arrays = {k: np.asarray(v) for k, v in channels.items()}
        lengths = {k: v.shape for k, v in arrays.items()}
        n_set = {s[0] if len(s) == 1 else -1 for s in lengths.values()}
        if len(n_set) != 1 or -1 in n_set:
            raise ValueError(f"recording channels must be 1-d arrays of equal length, got {lengths}")
        n = n_set.pop()
        S = PositionStatus
        out = {k: np.full(n, math.nan) for k in _SCALAR_FIELDS}
        out["status"] = np.zeros(n, dtype=np.int64)
        out["flags"] = np.zeros(n, dtype=np.int64)
        levers = self.loader_model is not None
        for fn in self.functions:
            for key in ("stroke", "stroke_velocity") + (("lever_j1", "lever_j2") if levers else ()):
                out[f"{key}_{fn}"] = np.full(n, math.nan)
        if n == 0:
            return out
        # time steps, as update(): t_prev is the last finite stamp before the sample
        t = _float_column(arrays["t"]) if "t" in arrays else np.full(n, math.nan)
        fin = np.isfinite(t)
        prev_t = np.empty(n)
        prev_t[0] = self._t_prev
        if n > 1:
            idx = np.where(fin[:-1], np.arange(n - 1), -1)
            np.maximum.accumulate(idx, out=idx)
            prev_t[1:] = np.where(idx >= 0, t[np.maximum(idx, 0)], self._t_prev)
        both = fin & np.isfinite(prev_t)
        with np.errstate(invalid="ignore"):
            inc = both & (t > prev_t)
            h = np.where(inc, t - prev_t, self.dt)
        status = np.where((both & ~inc) | (inc & (h > 1.5 * self.dt)), int(S.TIME_GAP), 0).astype(np.int64)
        if np.any(fin):
            self._t_prev = float(t[np.flatnonzero(fin)[-1]])
        out["t"] = t
        rd = {p: self._read_block(arrays, p, h, n) for p in _PARTS}
        for r in rd.values():
            status |= r["accel_problem"] | r["gyro_problem"]
        rc, rb, rt = rd["chassis"], rd["boom"], rd["tool_carrier"]
        zero = np.zeros(3)
        # boom joint: eq. 3.1 + 3.2
        coef = self._transfer_coefficients(rc, rb, self._pos["chassis"], zero, self._pos["boom"])
        p_bm, m_bm, w_bm, dw_bm, c_bm, s1 = self._joint_block(
            self._joints["bm"], h, rc, rb, coef, S.COASTING_BM, S.RATE_HELD_BM, S.UNKNOWN_BM, self.start_angles[0])
        if self.boom_rates_from_chassis:
            rb = self._boom_rates_from_chassis_block(rc, rb, p_bm)
        coef = self._transfer_coefficients(rb, rt, self._pos["boom"], self._r_j2, self._pos["tool_carrier"])
        p_4, m_4, w_4, dw_4, c_4, s2 = self._joint_block(
            self._joints["4"], h, rb, rt, coef, S.COASTING_4, S.RATE_HELD_4, S.UNKNOWN_4, self.start_angles[1])
        status |= s1 | s2
        out.update(phi_bm=p_bm, phi_4=p_4, phi_bu=p_bm + p_4, phi_bm_meas=m_bm, phi_4_meas=m_4,
                   dphi_bm=w_bm, dphi_4=w_4, dphi_bu=w_bm + w_4, ddphi_bm=dw_bm, ddphi_4=dw_4,
                   ddphi_bu=dw_bm + dw_4, coast_time_bm=c_bm, coast_time_4=c_4)
        for part, name in (("chassis", "chassis"), ("boom", "boom"), ("tool_carrier", "tool")):
            r = rd[part]
            out[f"omega_{name}"] = np.where(r["w_ok"], r["w"][:, 1], math.nan)
            out[f"domega_{name}"] = np.where(r["w_ok"], r["dw"][:, 1], math.nan)
        out["tilt"] = np.where(rc["f_ok"], tilt_angle(rc["f"]), math.nan)
        status |= np.where(rc["f_ok"], 0, int(S.TILT_UNKNOWN))
        for val, (lo, hi) in ((p_bm, self.geometry.limits_bm), (p_4, self.geometry.limits_4)):
            with np.errstate(invalid="ignore"):
                bad = np.isfinite(val) & ~((lo - self.range_margin <= val) & (val <= hi + self.range_margin))
            status |= np.where(bad, int(S.OUT_OF_RANGE), 0)
        # strokes (3.8) via the closed-chain model
        known = np.isfinite(p_bm) & np.isfinite(p_4)
        if self.loader_model is not None:
            solved = self._strokes_block(out, known, p_bm, p_4, w_bm, w_4)
            status |= np.where(solved, 0, int(S.STROKES_UNKNOWN))
        elif self.compute_strokes:
            status |= int(S.STROKES_UNKNOWN)
        out["status"], out["flags"] = status.astype(np.int64), self._flags_of(status).astype(np.int64)
        return out

    def _read_block(self, arrays: Mapping, part: str, h: np.ndarray, n: int) -> dict:
        """:meth:`_read` on whole arrays: corrected f, ω, ω̇ (n, 3), validity and problem bits."""
        imu = self.geometry.imus[part]
        corr = self.corrections[imu.name]
        p = imu.prefix
        declared = set(imu.axes) | {"ax", "az", "gy"}

        def channel(axis):
            key = f"{p}_{axis}"
            v = _float_column(arrays[key]) if key in arrays else None
            if axis in declared:
                return (np.full(n, math.nan) if v is None else v), np.ones(n, dtype=bool)
            if v is None:
                return np.zeros(n), np.zeros(n, dtype=bool)
            ok = np.isfinite(v)
            return np.where(ok, v, 0.0), ok

        with np.errstate(invalid="ignore"):   # NaN readings are flagged, not warned about
            S = PositionStatus
            acc = [channel(a) for a in ("ax", "ay", "az")]
            fa = np.column_stack([v for v, _ in acc])
            meas = np.column_stack([m for _, m in acc])
            missing = ~np.all(np.isfinite(fa), axis=1)
            sat = ~missing & np.any(np.abs(fa) >= self.accel_range, axis=1)
            f = corr.rotate(np.where(meas, (fa - np.asarray(corr.offset)) * np.asarray(corr.scale), 0.0))
            short = ~missing & ~sat & (np.hypot(f[:, 0], f[:, 2]) < self.min_specific_force)
            accel_problem = np.where(missing, int(S.ACCEL_MISSING), np.where(sat, int(S.ACCEL_SATURATED), np.where(
                short, int(S.ACCEL_SHORT), 0))).astype(np.int64)
            rates = [channel(a) for a in ("gx", "gy", "gz")]
            wr = np.column_stack([v for v, _ in rates])
            wmeas = np.column_stack([m for _, m in rates])
            gmissing = ~np.all(np.isfinite(wr), axis=1)
            gsat = ~gmissing & np.any(np.abs(wr) >= self.gyro_range, axis=1)
            gyro_problem = np.where(gmissing, int(S.GYRO_MISSING), np.where(gsat, int(S.GYRO_SATURATED), 0)).astype(np.int64)
            w_ok = gyro_problem == 0
            ws = np.where(wmeas, wr - np.asarray(corr.gyro_offset), 0.0)
            # the previous sample's offset-free rate, where its gyro was valid (update's _prev_rates)
            prev = np.full((n, 3), math.nan)
            if self._prev_rates[part] is not None:
                prev[0] = self._prev_rates[part]
            prev[1:] = np.where(w_ok[:-1, None], ws[:-1], math.nan)
            has_prev = np.isfinite(prev[:, 0])
            dws = np.zeros((n, 3))
            for i, axis in enumerate(("dgx", "dgy", "dgz")):
                key = f"{p}_{axis}"
                d = np.where(wmeas[:, i] & has_prev, (ws[:, i] - prev[:, i]) / h, 0.0)
                if key in arrays:
                    v = _float_column(arrays[key])
                    d = np.where(np.isfinite(v), v, d)
                dws[:, i] = d
        self._prev_rates[part] = ws[-1].copy() if w_ok[-1] else None
        return {"f": f, "f_ok": accel_problem == 0, "w": corr.rotate(ws), "dw": corr.rotate(dws), "w_ok": w_ok,
                "accel_problem": accel_problem, "gyro_problem": gyro_problem,
                "xz_measured": wmeas[:, 0] | wmeas[:, 2]}

    @staticmethod
    def _boom_rates_from_chassis_block(rc: dict, rb: dict, phi_bm: np.ndarray) -> dict:
        """:meth:`_boom_rates_from_chassis` on the samples where update() applies it."""
        use = ~rb["xz_measured"] & rb["w_ok"] & rc["w_ok"] & np.isfinite(phi_bm)
        if not np.any(use):
            return rb
        w, dw = rb["w"].copy(), rb["dw"].copy()
        w[use], dw[use] = _boom_rates(rc["w"][use], rc["dw"][use], w[use], dw[use], phi_bm[use])
        return {**rb, "w": w, "dw": dw}

    @staticmethod
    def _transfer_coefficients(r1: dict, r2: dict, r_s, r_joint, r_t) -> tuple[list, ...]:
        """A, B, C (x and z) of ``a(φ) = A + B cos φ + C sin φ``, the transfer of eq. 3.1 /
        2.24 (:func:`transfer_across_joint`) from IMU r1 to IMU r2's point, per sample.

        The transfer is affine in c = R_y(φ) r_t = cos φ (t_x, 0, t_z) + sin φ (t_z, 0, −t_x)
        + (0, t_y, 0): a = K + L c with K = a_S + ω × (ω × d₀) + ω̇ × d₀, d₀ = r_joint − r_s, and
        L v = ω × (ω × v) + ω̇ × v + 2 ω × (ω_rel × v) + ω_rel × (ω_rel × v) + ω̇_rel × v.
        """
        f, w, dw = r1["f"], r1["w"], r1["dw"]
        wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
        ex, ey, ez = dw[:, 0], dw[:, 1], dw[:, 2]
        dp, ddp = r2["w"][:, 1] - wy, r2["dw"][:, 1] - ey
        ww = wx * wx + wy * wy + wz * wz
        tx, ty, tz = (float(v) for v in r_t)

        def rigid(vx, vy, vz):  # ω × (ω × v) + ω̇ × v, x and z
            wv = wx * vx + wy * vy + wz * vz
            return wx * wv - vx * ww + (ey * vz - ez * vy), wz * wv - vz * ww + (ex * vy - ey * vx)

        def lin(vx, vy, vz):  # L v, x and z; ω_rel × v = φ̇ (v_z, 0, −v_x)
            lx, lz = rigid(vx, vy, vz)
            return (lx - 2.0 * wy * dp * vx - dp * dp * vx + ddp * vz,
                    lz - 2.0 * wy * dp * vz - dp * dp * vz - ddp * vx)

        with np.errstate(invalid="ignore", over="ignore"):
            d0 = np.asarray(r_joint, dtype=float) - np.asarray(r_s, dtype=float)
            kx, kz = rigid(*d0)
            yx, yz = lin(0.0, ty, 0.0)
            bx, bz = lin(tx, 0.0, tz)
            cx, cz = lin(tz, 0.0, -tx)
            ax, az = f[:, 0] + kx + yx, f[:, 2] + kz + yz
        return ax.tolist(), az.tolist(), bx.tolist(), bz.tolist(), cx.tolist(), cz.tolist()

    def _joint_block(self, j: _Joint, h: np.ndarray, r1: dict, r2: dict, coef, coast_bit, held_bit,
                     unknown_bit, phi_start: float):
        """:meth:`_step_joint` over a block: (φ, φ_meas, rate, drate, coast time, status) arrays."""
        n = len(h)
        accel_ok = (r1["f_ok"] & r2["f_ok"]).tolist()
        gyro_ok = (r1["w_ok"] & r2["w_ok"]).tolist()
        with np.errstate(invalid="ignore"):
            rates = (r2["w"][:, 1] - r1["w"][:, 1]).tolist()
            drates = (r2["dw"][:, 1] - r1["dw"][:, 1]).tolist()
        fx, fz = r2["f"][:, 0].tolist(), r2["f"][:, 2].tolist()
        ax, az, bx, bz, cx, cz = coef
        hs = h.tolist()
        nan = math.nan
        phi_o, meas_o, rate_o, drate_o = [nan] * n, [nan] * n, [nan] * n, [nan] * n
        coast_o, st_o = [0.0] * n, [0] * n
        dt, hold_max, coast_max = self.dt, self.max_rate_hold + 1e-12, self.max_coast + 1e-12
        gain, iters, two_pi = self.observer_gain, self.initial_iterations, _TWO_PI
        cos, sin, atan2, remainder = math.cos, math.sin, math.atan2, math.remainder

        def meas(k, phi):  # eq. 3.1/2.24 + 3.2 + 3.4 at the angle phi used in R_y
            cp, sp = cos(phi), sin(phi)
            px = ax[k] + bx[k] * cp + cx[k] * sp
            pz = az[k] + bz[k] * cp + cz[k] * sp
            ang = atan2(-(pz * fx[k] - px * fz[k]), px * fx[k] + pz * fz[k])
            return phi_start + (ang - phi_start) % two_pi

        hl = (h * np.minimum(gain, 1.0 / h)).tolist()   # the correction weight h L, capped at 1
        # the joint's state in locals while the block runs (written back below)
        ready, phi, rate, drate, coast, hold = j.ready, j.phi, j.rate, j.drate, j.coast, j.hold
        for k in range(n):
            hk = hs[k]
            if ready and hk - dt > hold_max:   # j.reset()
                ready, phi, rate, drate, coast, hold = False, nan, nan, nan, 0.0, 0.0
            ok = accel_ok[k] and gyro_ok[k]
            if not ready:
                if ok:
                    phi = 0.0
                    for _ in range(iters):
                        new = meas(k, phi)
                        if abs(new - phi) < 1e-13:
                            phi = new
                            break
                        phi = new
                    ready, coast, hold = True, 0.0, 0.0
                    rate, drate = rates[k], drates[k]
                    phi_o[k] = meas_o[k] = phi
                    rate_o[k], drate_o[k], st_o[k] = rate, drate, PositionStatus.RESTART
                else:
                    st_o[k] = unknown_bit
                    coast_o[k] = coast
                continue
            status = 0
            rate_prev, drate_prev = rate, drate
            if gyro_ok[k]:
                hold = 0.0
                rate, drate = rates[k], drates[k]
            else:
                hold += hk
                status |= held_bit
            if not ok:   # (a gyro outage is also an outage of the measured angle)
                coast += hk
                status |= coast_bit
                if hold > hold_max or coast > coast_max:   # outage too long: j.reset()
                    ready, phi, rate, drate, coast, hold = False, nan, nan, nan, 0.0, 0.0
                    st_o[k] = unknown_bit
                    continue
            phi_pred = phi + 0.5 * hk * (rate_prev + rate) + hk * hk / 12.0 * (drate_prev - drate)
            x = phi_pred  # observer_correct: no correction from a NaN (or no) measurement
            if ok:
                phi_m = meas(k, phi_pred)
                coast = 0.0
                if phi_m == phi_m:
                    x = phi_pred + hl[k] * remainder(phi_m - phi_pred, two_pi)
                meas_o[k] = phi_m
            phi = phi_start + (x - phi_start) % two_pi
            phi_o[k], rate_o[k], drate_o[k] = phi, rate, drate
            coast_o[k], st_o[k] = coast, status
        j.ready, j.phi, j.rate, j.drate, j.coast, j.hold = ready, phi, rate, drate, coast, hold
        return (np.array(phi_o), np.array(meas_o), np.array(rate_o), np.array(drate_o), np.array(coast_o),
                np.array(st_o, dtype=np.int64))

    def _strokes_block(self, out: dict, known: np.ndarray, p_bm, p_4, w_bm, w_4) -> np.ndarray:
        """Strokes, stroke velocities and levers (3.8) of the samples with both angles known;
        returns where they were solved."""
        lm = self.loader_model
        solved = np.zeros(len(known), dtype=bool)
        idx = np.flatnonzero(known)
        if idx.size == 0:
            return solved
        ok, strokes, lev = lm.kinematics_batch(p_bm[idx], p_4[idx])  # lev (m, 2, n_functions)
        good = idx[ok]
        solved[good] = True
        rates = np.column_stack([w_bm[good], w_4[good]])
        for k, fn in enumerate(self.functions):
            out[f"stroke_{fn}"][good] = np.asarray(strokes[fn])[ok]
            out[f"stroke_velocity_{fn}"][good] = np.einsum("ij,ij->i", lev[ok, :, k], rates)
            out[f"lever_j1_{fn}"][good] = lev[ok, 0, k]
            out[f"lever_j2_{fn}"][good] = lev[ok, 1, k]
        return solved

    def run(self, recording: Mapping) -> dict[str, np.ndarray]:
        """Process a whole recording; same result as calling :meth:`update` sample by sample.

        Parameters
        ----------
        recording : Recording or mapping channel -> array_like (n,)
            A :class:`~dynweisys.recording.Recording` (its ``time`` becomes ``t``) or the
            channels of the class Notes, all of length n (plus ``t`` [s] if known).

        Returns
        -------
        dict of str -> ndarray (n,)
            One array per scalar field of :class:`PositionState` (``status``/``flags`` int64),
            plus ``stroke_<function>`` [m] and ``stroke_velocity_<function>`` [m/s], and with a
            loader model ``lever_j1_<function>`` / ``lever_j2_<function>`` [m/rad] (the
            :attr:`PositionState.levers`, which the static model can take instead of solving
            the chain again: :meth:`~dynweisys.static.StaticModel.torques_batch`).

        The detector is reset before and left in the state after the last sample.
        """
        if hasattr(recording, "channels") and hasattr(recording, "time"):
            arrays = {k: np.asarray(v) for k, v in recording.channels.items()}
            arrays["t"] = np.asarray(recording.time)
        else:
            arrays = {k: np.asarray(v) for k, v in recording.items()}
        self.reset()
        return self.update_block(arrays)
