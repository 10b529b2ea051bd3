"""Plant sensor models: MEMS IMUs on CAN and analog pressure sensors (thesis 2.5).

True signals from the plant go in, a recording's channels come out. IMUs (S2, S3, S4) sample
at 100 Hz, measure specific force (a − g) and angular rate in their own axes, only on the axes
their :class:`~dynweisys.machine.ImuSpec` declares (the thesis' units: ``ax az gy``, S2 also
``gz``), and deliver the y angular acceleration ``dgy`` that their controller derives from the
sampled rate. Errors: white noise, bias, per-axis scale error (the thesis saw ≈4 % deviation
from gravity at standstill, chapter 6), mounting misalignment (extra rotation about y, and small
about x/z), a CAN delay against the analog pressures, an anti-aliasing low-pass, saturation,
quantisation, dropped frames (NaN). Pressure sensors: noise, offset, gain, range clip
(0…250 or 0…400 bar), ADC quantisation.

API summary
-----------
``controller_times(t_start, t_end, rate=100.0)``
    The controller's sample instants t_k [s] (one time base for all channels).
``rotation_x``, ``rotation_y``, ``rotation_z``
    Elementary rotations (project convention R_y(φ) = [[c,0,s],[0,1,0],[−s,0,c]]).
``ImuParams``; ``ImuParams.draw(rng, ...)``
    Error parameters of one IMU (SI); ``draw`` makes a random realistic instance.
``misalignment_matrix(misalignment)``
    M with v_real_axes = M v_nominal_axes.
``ImuSensor(spec, params, rng)``; ``.measure(t, specific_force, angular_velocity, t_out=None)``
    → dict ``{"t", <declared axes>, "dgy"}`` of ndarrays at the controller rate.
``derivative_weights(n, dt)``, ``causal_derivative(x, n, dt)``
    The IMU controller's least-squares differentiator over the last n samples.
``PressureSensorParams``; ``PressureSensorParams.draw(rng, ...)``;
``PressureSensor(params, rng)``; ``.measure(t, pressure, t_out=None)`` → ndarray [Pa]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from dynweisys.machine import ImuSpec

__all__ = [
    "G0",
    "controller_times",
    "rotation_x",
    "rotation_y",
    "rotation_z",
    "misalignment_matrix",
    "ImuParams",
    "ImuSensor",
    "derivative_weights",
    "causal_derivative",
    "PressureSensorParams",
    "PressureSensor",
]

#: Standard gravity [m/s²] (ISO 80000-3), used for the g-based defaults below.
G0 = 9.80665
_AXES = {"ax": (0, 0), "ay": (0, 1), "az": (0, 2), "gx": (1, 0), "gy": (1, 1), "gz": (1, 2)}


def controller_times(t_start: float, t_end: float, rate: float = 100.0) -> np.ndarray:
    """Controller sample instants ``t_start + k/rate`` up to and including ``t_end`` [s]."""
    n = int(math.floor((t_end - t_start) * rate + 1e-9)) + 1
    return t_start + np.arange(n) / rate


def rotation_x(a: float) -> np.ndarray:
    """R_x(a) [-], right-handed about +x."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(a: float) -> np.ndarray:
    """R_y(a) = [[c,0,s],[0,1,0],[−s,0,c]] (thesis 2.4; positive a turns +x toward −z)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(a: float) -> np.ndarray:
    """R_z(a) [-], right-handed about +z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def misalignment_matrix(misalignment) -> np.ndarray:
    """Matrix M that maps a vector's nominal-axes components to the real (misaligned) axes.

    Parameters
    ----------
    misalignment : array_like (3,)
        (δ_x, δ_y, δ_z) [rad]. δ_y is a mounting-angle error: the real mounting angle is
        ``ImuSpec.mount_angle + δ_y``, so with v_part = R_y(−φ_mount) v_sensor the real sensor
        reads R_y(δ_y) v_nominal. δ_x, δ_z are small tilts about the sensor's x and z axes.

    Returns
    -------
    ndarray (3, 3)
        M = R_y(δ_y) R_x(δ_x)ᵀ R_z(δ_z)ᵀ; ``v_real = M @ v_nominal``.
    """
    dx, dy, dz = (float(v) for v in misalignment)
    return rotation_y(dy) @ rotation_x(dx).T @ rotation_z(dz).T


def derivative_weights(n: int, dt: float) -> np.ndarray:
    """Least-squares slope weights over the last ``n`` samples (newest first) [1/s].

    ``ẋ_k ≈ Σ_j w_j x_{k−j}``; exact for a ramp; group delay (n − 1)/2 samples. n = 2 is the
    backward difference. A short, efficient differentiator in the spirit of [KK87] (thesis 2.5).
    """
    if n < 2:
        raise ValueError(f"a differentiator needs n >= 2 samples, got {n}")
    j = np.arange(n, dtype=float)
    c = j - j.mean()
    return -c / (np.sum(c * c) * dt)


def causal_derivative(x: np.ndarray, n: int, dt: float) -> np.ndarray:
    """Causal derivative of a sampled signal with :func:`derivative_weights` [unit/s].

    The first ``n − 1`` outputs use the first sample repeated (start-up of the filter). NaN
    inputs (dropped frames) are held at the last valid value before differentiating.
    """
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return x.copy()
    xf = x.copy()
    bad = ~np.isfinite(xf)
    if bad.all():
        return np.full_like(xf, np.nan)
    if bad.any():
        idx = np.where(~bad, np.arange(xf.size), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.argmax(~bad))
        idx[:first] = first
        xf = xf[idx]
    w = derivative_weights(n, dt)
    pad = np.concatenate([np.full(n - 1, xf[0]), xf])
    out = np.zeros_like(xf)
    for j in range(n):
        out += w[j] * pad[n - 1 - j: n - 1 - j + xf.size]
    return out


def _lowpass(t: np.ndarray, x: np.ndarray, bandwidth: float | None) -> np.ndarray:
    """First-order low-pass (−3 dB at ``bandwidth`` Hz), exact for piecewise-linear input hold."""
    if bandwidth is None or not np.isfinite(bandwidth):
        return x
    tau = 1.0 / (2.0 * math.pi * bandwidth)
    y = np.empty_like(x)
    y[0] = x[0]
    dts = np.diff(t)
    for k in range(1, x.shape[0]):
        a = math.exp(-dts[k - 1] / tau)
        y[k] = a * y[k - 1] + (1.0 - a) * x[k]
    return y


def _interp_rows(t_query: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of ``x`` (n, m) at ``t_query``; held at the ends."""
    return np.stack([np.interp(t_query, t, x[:, i]) for i in range(x.shape[1])], axis=1)


@dataclass(frozen=True)
class ImuParams:
    """Error model of one IMU (sensor axes; SI).

    Parameters
    ----------
    sample_rate : float
        CAN output rate [Hz] (thesis 2.5: 100 Hz).
    delay : float
        Latency of the CAN IMU against the analog pressure sensors [s] (thesis 2.5: the
        pressures had to be delayed to synchronise).
    accel_noise, gyro_noise : float
        White-noise standard deviation per output sample [m/s²], [rad/s].
    accel_bias, gyro_bias : tuple (3,)
        Constant offsets on x, y, z [m/s²], [rad/s].
    accel_scale, gyro_scale : tuple (3,)
        Relative scale errors s (reading = (1 + s) · true) [-]; the thesis saw ≈4 % (ch. 6).
    misalignment : tuple (3,)
        (δ_x, δ_y, δ_z) [rad], see :func:`misalignment_matrix`.
    accel_range, gyro_range : float
        Saturation limits ± [m/s²], [rad/s].
    accel_resolution, gyro_resolution : float
        Output quantisation step (0: none) [m/s²], [rad/s].
    bandwidth : float or None
        Internal anti-aliasing low-pass, first order [Hz] (None: none).
    derivative_samples : int
        Length n of the controller's differentiator that derives ``dgy`` from ``gy``.
    drop_rate : float
        Probability that a CAN frame is lost (the whole sample becomes NaN) [-].
    """

    sample_rate: float = 100.0
    delay: float = 0.0
    accel_noise: float = 0.0
    gyro_noise: float = 0.0
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    misalignment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_range: float = 4.0 * G0
    gyro_range: float = math.radians(300.0)
    accel_resolution: float = 0.0
    gyro_resolution: float = 0.0
    bandwidth: float | None = None
    derivative_samples: int = 3
    drop_rate: float = 0.0

    @classmethod
    def draw(cls, rng: np.random.Generator, *, accel_noise: float = 0.03, gyro_noise: float = 2e-3,
             accel_bias: float = 0.05, gyro_bias: float = 2e-3, scale: float = 0.04,
             misalignment_y: float = math.radians(1.0), misalignment_xz: float = math.radians(0.5),
             delay: float = 0.02, **fixed) -> ImuParams:
        """A random, realistic instance for vehicle-stability-class MEMS units.

        Biases and misalignments are normal with the given standard deviations; scale errors
        uniform in ±``scale`` (the thesis' ≈4 % at standstill); the delay is uniform in
        [0.5, 1.5]·``delay`` (one to two CAN frames); noise levels are used as given.
        ``fixed`` overrides any field afterwards.
        """
        p = cls(
            delay=float(rng.uniform(0.5, 1.5) * delay),
            accel_noise=accel_noise,
            gyro_noise=gyro_noise,
            accel_bias=tuple(rng.normal(0.0, accel_bias, 3)),
            gyro_bias=tuple(rng.normal(0.0, gyro_bias, 3)),
            accel_scale=tuple(rng.uniform(-scale, scale, 3)),
            gyro_scale=tuple(rng.uniform(-scale, scale, 3)),
            misalignment=(float(rng.normal(0.0, misalignment_xz)), float(rng.normal(0.0, misalignment_y)),
                          float(rng.normal(0.0, misalignment_xz))),
        )
        return replace(p, **fixed) if fixed else p


class ImuSensor:
    """One IMU applied to true signals (batch).

    Parameters
    ----------
    spec : ImuSpec
        Which axes the unit has (``spec.axes``) and its name.
    params : ImuParams
        Error model.
    rng : numpy.random.Generator
        Source of the noise and the dropped frames.

    Examples
    --------
    A unit lying flat at rest reads +g on z (specific force of a body at rest points up);
    a 4 % scale error on z shows exactly:

    >>> import numpy as np
    >>> from dynweisys.machine import ImuSpec
    >>> imu = ImuSensor(ImuSpec("S3", "imu_s3", "boom", 0.0, ("ax", "az", "gy")),
    ...                 ImuParams(accel_scale=(0.0, 0.0, 0.04)), np.random.default_rng(0))
    >>> t = np.linspace(0.0, 1.0, 1001)
    >>> out = imu.measure(t, np.tile([0.0, 0.0, 9.81], (t.size, 1)), np.zeros((t.size, 3)))
    >>> sorted(out), round(float(out["az"][0]), 4)
    (['ax', 'az', 'dgy', 'gy', 't'], 10.2024)
    """

    def __init__(self, spec: ImuSpec, params: ImuParams, rng: np.random.Generator):
        self.spec = spec
        self.params = params
        self.rng = rng
        self._m = misalignment_matrix(params.misalignment)

    def distort(self, specific_force, angular_velocity) -> tuple[np.ndarray, np.ndarray]:
        """Deterministic part: misalignment, scale and bias on (n, 3) signals in nominal axes.

        ``y = (1 + s) ⊙ (M v) + b`` for the specific force [m/s²] and the rate [rad/s].
        """
        P = self.params
        f = np.atleast_2d(np.asarray(specific_force, dtype=float)) @ self._m.T
        w = np.atleast_2d(np.asarray(angular_velocity, dtype=float)) @ self._m.T
        f = f * (1.0 + np.asarray(P.accel_scale)) + np.asarray(P.accel_bias)
        w = w * (1.0 + np.asarray(P.gyro_scale)) + np.asarray(P.gyro_bias)
        return f, w

    def measure(self, t, specific_force, angular_velocity, t_out=None) -> dict[str, np.ndarray]:
        """Sample the unit's outputs at the controller rate.

        Parameters
        ----------
        t : ndarray (n,)
            Plant time stamps, increasing [s].
        specific_force : ndarray (n, 3)
            True specific force a − g at the IMU, in the *nominal* sensor axes (the URDF
            ``spec.frame``) [m/s²].
        angular_velocity : ndarray (n, 3)
            True angular velocity of the sensor's part, nominal sensor axes [rad/s].
        t_out : ndarray, optional
            Controller instants [s]; default :func:`controller_times` over ``t`` at
            ``params.sample_rate``.

        Returns
        -------
        dict
            ``"t"``: the controller instants; one ndarray per declared axis (``"ax"``, …,
            ``"gz"``) [m/s²] or [rad/s]; ``"dgy"`` [rad/s²] if ``"gy"`` is declared (derived
            from the sampled, noisy ``gy``). Lost frames are NaN in every channel.

        Notes
        -----
        Order: misalignment → scale/bias → anti-aliasing low-pass (plant rate) → delayed
        sampling (the value at t_k − delay, linear interpolation) → noise → saturation →
        quantisation → ``dgy`` → dropped frames.
        """
        P = self.params
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("t must be an increasing 1-D array with at least two samples")
        f, w = self.distort(specific_force, angular_velocity)
        if f.shape != (t.size, 3) or w.shape != (t.size, 3):
            raise ValueError("specific_force and angular_velocity must have shape (len(t), 3)")
        f, w = _lowpass(t, f, P.bandwidth), _lowpass(t, w, P.bandwidth)
        if t_out is None:
            t_out = controller_times(t[0], t[-1], P.sample_rate)
        t_out = np.asarray(t_out, dtype=float)
        ts = t_out - P.delay
        fs, ws = _interp_rows(ts, t, f), _interp_rows(ts, t, w)
        n = t_out.size
        out: dict[str, np.ndarray] = {"t": t_out}
        for ax in self.spec.axes:
            kind, i = _AXES[ax]
            if kind == 0:
                x = fs[:, i] + (self.rng.normal(0.0, P.accel_noise, n) if P.accel_noise > 0 else 0.0)
                x = np.clip(x, -P.accel_range, P.accel_range)
                res = P.accel_resolution
            else:
                x = ws[:, i] + (self.rng.normal(0.0, P.gyro_noise, n) if P.gyro_noise > 0 else 0.0)
                x = np.clip(x, -P.gyro_range, P.gyro_range)
                res = P.gyro_resolution
            out[ax] = np.round(x / res) * res if res > 0 else x
        if "gy" in out:
            out["dgy"] = causal_derivative(out["gy"], P.derivative_samples, 1.0 / P.sample_rate)
        if P.drop_rate > 0:
            lost = self.rng.random(n) < P.drop_rate
            for key, val in out.items():
                if key != "t":
                    val[lost] = np.nan
        return out


@dataclass(frozen=True)
class PressureSensorParams:
    """Error model of an analog pressure transducer read by the controller's ADC.

    Parameters
    ----------
    sample_rate : float
        Controller rate [Hz] (thesis: 10 ms).
    delay : float
        Extra latency [s] (0: the analog path is the fast one, thesis 2.5).
    noise : float
        White noise per sample, std [Pa].
    offset : float
        Zero offset [Pa].
    gain_error : float
        Relative span error (reading = (1 + e) · p + offset) [-].
    range_min, range_max : float
        Measuring range [Pa] (gauge); readings are clipped to it (250 bar or 400 bar types).
    resolution : float
        ADC step [Pa] (12 bit over 250 bar ≈ 6.1 kPa; 0: none).
    bandwidth : float or None
        First-order low-pass of the transducer electronics [Hz].
    """

    sample_rate: float = 100.0
    delay: float = 0.0
    noise: float = 0.0
    offset: float = 0.0
    gain_error: float = 0.0
    range_min: float = 0.0
    range_max: float = 250.0e5
    resolution: float = 0.0
    bandwidth: float | None = None

    @classmethod
    def draw(cls, rng: np.random.Generator, *, noise: float = 0.1e5, offset: float = 0.3e5,
             gain_error: float = 0.0025, range_max: float = 250.0e5, bits: int = 12,
             **fixed) -> PressureSensorParams:
        """A random instance of an industrial 0.25 %-class transducer (offset and gain normal
        with the given standard deviations; noise as given; ADC with ``bits`` over the range)."""
        p = cls(noise=noise, offset=float(rng.normal(0.0, offset)),
                gain_error=float(rng.normal(0.0, gain_error)), range_max=range_max,
                resolution=range_max / 2**bits)
        return replace(p, **fixed) if fixed else p


class PressureSensor:
    """An analog pressure sensor applied to a true pressure signal (batch).

    Parameters
    ----------
    params : PressureSensorParams
    rng : numpy.random.Generator
    """

    def __init__(self, params: PressureSensorParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng

    def measure(self, t, pressure, t_out=None) -> np.ndarray:
        """Readings at the controller instants ``t_out`` (default from ``t``) [Pa].

        Order: low-pass → delayed sampling → gain/offset → noise → range clip → quantisation.
        """
        P = self.params
        t = np.asarray(t, dtype=float)
        p = np.asarray(pressure, dtype=float)
        if p.shape != t.shape:
            raise ValueError("pressure must have the shape of t")
        p = _lowpass(t, p[:, None], P.bandwidth)[:, 0]
        if t_out is None:
            t_out = controller_times(t[0], t[-1], P.sample_rate)
        t_out = np.asarray(t_out, dtype=float)
        x = np.interp(t_out - P.delay, t, p) * (1.0 + P.gain_error) + P.offset
        if P.noise > 0:
            x = x + self.rng.normal(0.0, P.noise, t_out.size)
        x = np.clip(x, P.range_min, P.range_max)
        if P.resolution > 0:
            x = np.round(x / P.resolution) * P.resolution
        return x
