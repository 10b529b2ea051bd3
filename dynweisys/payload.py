"""Payload solver (thesis 4.3, 4.5.1, 4.6.1) and the common weighing system of A.7.

The payload follows from the torque balances at the two joints of a planar chain (4.3.1-4.3.3):
the payload's torque at J1 is its torque at J2 plus the moment of its force about J1 through J2,
so with ΔTQ = TQ_meas − TQ_model (measured minus the empty loader's model torques)

    m_L = [ΔTQ1 − ΔTQ2]_y / [r_N × f_L]_y                     (eq. 4.42, full model)
    m_L = [(TQ1 − TQ2)_meas − (TQ1 − TQ2)_reduced]_y / [r_N × f_L]_y   (eq. 4.48, reduced)

whatever the payload's CoG on the tool carrier and its inertia (both cancel in the
difference), as long as f_L, the specific force of the payload, is the same at the assumed
payload point r_cogL as at the true CoG: exact whenever the tool carrier does not rotate
(4.2.2.1, eq. 4.36). f_L is transferred from the boom's motion across J2 with the relative
tool-carrier rate and acceleration (eq. 4.25 / 2.24) and expressed, like r_N, in K3.

Sign: with the package's torques (the generalized forces that hold the motion, the same sign for
TQ_meas and TQ_model) a payload contributes m_L [r_N × f_L]_y to TQ1 − TQ2, so the plain ratio is
positive for a positive payload (the thesis' eq. 4.42 negates both, eq. 4.41). The tool's own
mass shows as tare when the model does not contain the tool (4.3.3): ``tare`` is subtracted.

When |[r_N × f_L]_y| is small (f_L nearly parallel to r_N, e.g. a boom pointing straight up or a
free fall) the payload is not determinable: NaN and ``SampleFlag.NOT_DETERMINABLE``.

The core (:func:`payload_mass`, :func:`payload_mass_batch`, :func:`tool_point_specific_force`)
works on any planar two-joint chain (axis given); :class:`PayloadSolver` wires it to a
:class:`~dynweisys.model.LoaderModel` with the full (:func:`dynweisys.dynamics.model_torques`)
or reduced (:class:`dynweisys.dynamics.ReducedDynamics`) multi-body model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ._vec import cross as _cross
from .dynamics import (
    BaseMotion,
    BoomMotion,
    ChainGeometry,
    ReducedDynamics,
    boom_motion_from_base,
    model_torques,
    model_torques_batch,
)
from .flags import SampleFlag
from .model import GRAVITY, LoaderModel, UnreachablePoseError

__all__ = [
    "DEFAULT_MIN_DENOMINATOR_FRACTION",
    "A7_CALIBRATION",
    "CommonSystem",
    "PayloadEstimate",
    "PayloadSolver",
    "fit_two_point",
    "min_denominator",
    "payload_mass",
    "payload_mass_batch",
    "tool_point_specific_force",
]

DEFAULT_MIN_DENOMINATOR_FRACTION = 0.2
"""|[r_N × f_L]_y| below this fraction of |r_N| g counts as not determinable [-] (a choice of this
package, not the thesis': at 20 % an error of [ΔTQ1 − ΔTQ2] worth 1 % of the capacity at rest
becomes at most 5 % of the capacity)."""


def _v(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


def min_denominator(r_n, fraction: float = DEFAULT_MIN_DENOMINATOR_FRACTION, g: float = GRAVITY) -> float:
    """Threshold on |[r_N × f_L]_y| [m²/s²]: ``fraction · |r_N| · g``."""
    return float(fraction * np.linalg.norm(_v(r_n)) * g)


def tool_point_specific_force(boom: BoomMotion, r_n, R_4, dphi_4, ddphi_4, r_point, axis=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Specific force of a point on the tool carrier, in boom axes (eq. 4.25 / 2.24).

    Parameters
    ----------
    boom : BoomMotion
        Specific force at the boom-frame origin (J1), boom ω and ω̇, boom axes (single or batch).
    r_n : array (3,)
        J2 in boom axes, r_N [m].
    R_4 : ndarray (3, 3) or (n, 3, 3)
        Tool-carrier axes → boom axes (R_y(φ_4) on the loader).
    dphi_4, ddphi_4 : float or ndarray (n,)
        Relative tool-carrier rate [rad/s] and acceleration [rad/s²] at J2.
    r_point : array (3,)
        The point in tool-carrier axes (r_cogL, 4.2.2.1) [m].
    axis : array (3,)
        J2's axis in boom axes.

    Returns
    -------
    ndarray (3,) or (n, 3)
        f_L in boom axes [m/s²].

    Notes
    -----
    With c = R₄ r_cogL, d = r_N + c (from J1), ω_4 = φ̇₄ â:
    ``f_L = f_J1 + ω × (ω × d) + ω̇ × d + 2 ω × (ω_4 × c) + ω_4 × (ω_4 × c) + ω̇_4 × c``,
    exact for a rigid boom with its full ω, ω̇ (eq. 2.24 with the IMU moved to J1 by eq. 4.23).
    """
    a = _v(axis)
    c = np.einsum("...ij,j->...i", _v(R_4), _v(r_point))
    d = _v(r_n) + c
    w, dw = _v(boom.omega), _v(boom.domega)
    wr = _v(dphi_4)[..., None] * a
    dwr = _v(ddphi_4)[..., None] * a
    return (_v(boom.specific_force) + _cross(w, _cross(w, d)) + _cross(dw, d)
            + 2.0 * _cross(w, _cross(wr, c)) + _cross(wr, _cross(wr, c)) + _cross(dwr, c))


def _core(tq1_meas, tq2_meas, model_difference, r_n, f_l, axis, tare, min_den):
    r_n, f_l, axis = _v(r_n), _v(f_l), _v(axis)
    num = (_v(tq1_meas) - _v(tq2_meas)) - _v(model_difference)
    den = _cross(r_n, f_l) @ axis
    thr = min_denominator(r_n) if min_den is None else float(min_den)
    with np.errstate(divide="ignore", invalid="ignore"):
        m = num / den - tare
    flags = np.where(np.isfinite(den) & (np.abs(den) >= thr), 0, int(SampleFlag.NOT_DETERMINABLE))
    flags = np.where(np.isfinite(num) | (flags != 0), flags, int(SampleFlag.NOT_DETERMINABLE))
    m = np.where(flags == 0, m, np.nan)
    return m, flags.astype(np.int64), num, den


def payload_mass(tq1_meas: float, tq2_meas: float, model_difference: float, r_n, f_l,
                 axis=(0.0, 1.0, 0.0), tare: float = 0.0,
                 min_den: float | None = None) -> tuple[float, SampleFlag]:
    """Payload of one sample (eq. 4.42 / 4.48), machine-agnostic.

    Parameters
    ----------
    tq1_meas, tq2_meas : float
        Measured torques at J1 and J2 (static model) [N m].
    model_difference : float
        [TQ1 − TQ2] of the empty loader's model [N m]: full model ``TQ1_model − TQ2_model``
        (eq. 4.42) or :meth:`ReducedDynamics.torque_difference` (eq. 4.48).
    r_n : array (3,)
        J2 in boom axes [m].
    f_l : array (3,)
        Specific force at the assumed payload point, boom axes [m/s²]
        (:func:`tool_point_specific_force`).
    axis : array (3,)
        The joints' axis in boom axes (ŷ on the loader).
    tare : float
        Subtracted from the result (the tool's mass if the model lacks the tool, 4.3.3) [kg].
    min_den : float, optional
        |[r_N × f_L]_y| threshold [m²/s²]; default :func:`min_denominator` (20 % of |r_N| g).

    Returns
    -------
    (float, SampleFlag)
        m_L [kg] (NaN if not determinable) and the flag.

    Examples
    --------
    A 1000 kg point load 2.95 m out on a level boom, at rest:

    >>> f = np.array([0.0, 0.0, 9.81]); rn = np.array([2.95, 0.0, 0.0])
    >>> dtq = 1000.0 * np.cross(rn, f)[1]
    >>> m, flag = payload_mass(dtq, 0.0, 0.0, rn, f)
    >>> round(m, 6), flag == SampleFlag.OK
    (1000.0, True)
    """
    m, fl, _, _ = _core(tq1_meas, tq2_meas, model_difference, r_n, f_l, axis, tare, min_den)
    return float(m), SampleFlag(int(fl))


def payload_mass_batch(tq1_meas, tq2_meas, model_difference, r_n, f_l, axis=(0.0, 1.0, 0.0),
                       tare: float = 0.0, min_den: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`payload_mass` for arrays: torques (n,), f_l (n, 3) -> (m_L (n,), flags (n,) int64)."""
    m, fl, _, _ = _core(np.atleast_1d(tq1_meas), np.atleast_1d(tq2_meas),
                        np.atleast_1d(model_difference), r_n, np.atleast_2d(f_l), axis, tare, min_den)
    return m, fl


@dataclass(frozen=True)
class PayloadEstimate:
    """Result of :meth:`PayloadSolver.solve` (arrays for ``solve_batch``).

    Attributes
    ----------
    mass : float or ndarray
        m_L after tare [kg]; NaN where flagged.
    flags : SampleFlag or ndarray
        Why a sample is invalid (``NOT_DETERMINABLE``, ``POSITION_UNKNOWN``, ``IMU_FAULT``).
    numerator : float or ndarray
        [ΔTQ1 − ΔTQ2]_y [N m].
    denominator : float or ndarray
        [r_N × f_L]_y [m²/s²].
    f_l : ndarray
        Specific force at the assumed payload point, K3 [m/s²].
    tq_model : (TQ1_model, TQ2_model) or None
        The empty loader's model torques at J1 and J2 one by one [N m] (full model, eq. 4.42);
        None for the reduced model, which gives only their difference (eq. 4.48).
    boom : BoomMotion or None
        The boom's motion the model torques were computed from (K3 axes: specific force at
        J1, absolute angular velocity and acceleration; eq. 2.16, 4.23); ``solve_batch`` only.
    """

    mass: float | np.ndarray
    flags: SampleFlag | np.ndarray
    numerator: float | np.ndarray
    denominator: float | np.ndarray
    f_l: np.ndarray
    tq_model: tuple | None = None
    boom: BoomMotion | None = None


class PayloadSolver:
    """Payload of a loader from measured torques and the IMU-derived base motion (4.5.1, 4.6.1).

    Parameters
    ----------
    lm : LoaderModel
    model : "full" or ReducedDynamics
        ``"full"``: the empty loader's torques by :func:`~dynweisys.dynamics.model_torques`
        (eq. 4.42); a :class:`~dynweisys.dynamics.ReducedDynamics`: eq. 4.48 (its r_N is used).
    payload_point_k4 : array (3,), optional
        Assumed payload CoG r_cogL in K4 [m]; default the machine description's payload frame.
    tare : float
        Subtracted [kg] (4.3.3).
    min_denominator_fraction : float
        Not-determinable threshold as a fraction of |r_N| g (default 0.2).

    Examples
    --------
    >>> from dynweisys.dynamics import rest_base_motion
    >>> lm = LoaderModel()
    >>> solver = PayloadSolver(lm)
    >>> q = lm.solve(-0.2, 0.3)
    >>> tq = lm.reduce(q, lm.joint_torques(q) + lm.point_mass_tau(q, 800.0, lm.payload_point_k4, [0, 0, 9.80665]))
    >>> est = solver.solve(tq, -0.2, 0.3, (0, 0), (0, 0), rest_base_motion())
    >>> round(float(est.mass), 6)
    800.0
    """

    def __init__(self, lm: LoaderModel, model="full", payload_point_k4=None, tare: float = 0.0,
                 min_denominator_fraction: float = DEFAULT_MIN_DENOMINATOR_FRACTION):
        self.lm = lm
        self.chain = ChainGeometry.from_loader(lm)
        if not (isinstance(model, ReducedDynamics) or model == "full"):
            raise ValueError(f"model must be 'full' or a ReducedDynamics, got {model!r}")
        self.model = model
        self.payload_point_k4 = _v(lm.payload_point_k4 if payload_point_k4 is None else payload_point_k4).copy()
        self.tare = float(tare)
        self.r_n = model.r_n_k3 if isinstance(model, ReducedDynamics) else self.chain.r_n
        self.min_den = min_denominator(self.r_n, min_denominator_fraction)

    def payload_specific_force(self, boom: BoomMotion, phi_4, dphi_4, ddphi_4) -> np.ndarray:
        """f_L at the assumed payload point in K3 (eq. 4.25)."""
        return tool_point_specific_force(boom, self.r_n, self.chain.rotation_2(phi_4), dphi_4, ddphi_4,
                                         self.payload_point_k4, self.chain.axis)

    def solve(self, tq_meas, phi_bm: float, phi_4: float, qd_ind, qdd_ind, base: BaseMotion) -> PayloadEstimate:
        """One sample.

        Parameters
        ----------
        tq_meas : (float, float)
            Measured (TQ1, TQ2) [N m] (:class:`dynweisys.static.StaticModel`).
        phi_bm, phi_4 : float
            Pose [rad].
        qd_ind, qdd_ind : array (2,)
            (φ̇_BM, φ̇_4) [rad/s], (φ̈_BM, φ̈_4) [rad/s²].
        base : BaseMotion
            Chassis motion of this sample.
        """
        qd, qdd = _v(qd_ind), _v(qdd_ind)
        if not (np.isfinite(phi_bm) and np.isfinite(phi_4)):
            return PayloadEstimate(np.nan, SampleFlag.POSITION_UNKNOWN, np.nan, np.nan, np.full(3, np.nan))
        if not (base.finite and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))):
            return PayloadEstimate(np.nan, SampleFlag.IMU_FAULT, np.nan, np.nan, np.full(3, np.nan))
        boom = boom_motion_from_base(self.chain, base, phi_bm, qd[0], qdd[0])
        f_l = self.payload_specific_force(boom, phi_4, qd[1], qdd[1])
        if isinstance(self.model, ReducedDynamics):
            diff = self.model.torque_difference(boom)
        else:
            try:
                q = self.lm.solve(float(phi_bm), float(phi_4), check_limits=False)
            except UnreachablePoseError:
                return PayloadEstimate(np.nan, SampleFlag.POSITION_UNKNOWN, np.nan, np.nan, f_l)
            t1, t2 = model_torques(self.lm, q, qd, qdd, base)
            diff = t1 - t2
        m, fl, num, den = _core(tq_meas[0], tq_meas[1], diff, self.r_n, f_l, self.chain.axis, self.tare, self.min_den)
        return PayloadEstimate(float(m), SampleFlag(int(fl)), float(num), float(den), f_l)

    def solve_batch(self, tq1_meas, tq2_meas, phi_bm, phi_4, dphi_bm, dphi_4, ddphi_bm, ddphi_4,
                    base: BaseMotion) -> PayloadEstimate:
        """A whole recording: all inputs (n,), ``base`` a batch of n (see :meth:`solve`)."""
        arrs = np.broadcast_arrays(*(np.atleast_1d(_v(x)) for x in
                                     (tq1_meas, tq2_meas, phi_bm, phi_4, dphi_bm, dphi_4, ddphi_bm, ddphi_4)))
        t1m, t2m, pb, p4, dpb, dp4, ddpb, ddp4 = arrs
        boom = boom_motion_from_base(self.chain, base, pb, dpb, ddpb)
        f_l = self.payload_specific_force(boom, p4, dp4, ddp4)
        tq_model = None
        if isinstance(self.model, ReducedDynamics):
            diff = self.model.torque_difference(boom)
            flags0 = np.zeros(len(pb), dtype=np.int64)
        else:
            t1, t2, flags0 = model_torques_batch(self.lm, pb, p4, dpb, dp4, ddpb, ddp4, base)
            diff = t1 - t2
            tq_model = (np.asarray(t1, float), np.asarray(t2, float))
        bad = ~np.all(np.isfinite(np.column_stack([dpb, dp4, ddpb, ddp4])), axis=1) | ~np.atleast_1d(base.finite)
        flags0 = flags0 | np.where(bad, int(SampleFlag.IMU_FAULT), 0)
        flags0 = flags0 | np.where(np.isfinite(pb) & np.isfinite(p4), 0, int(SampleFlag.POSITION_UNKNOWN))
        m, fl, num, den = _core(t1m, t2m, diff, self.r_n, f_l, self.chain.axis, self.tare, self.min_den)
        # a sample invalid upstream keeps its reason and not a NOT_DETERMINABLE consequence of it
        fl = np.where(flags0 != 0, flags0, fl)
        return PayloadEstimate(np.where(fl == 0, m, np.nan), fl, num, den, f_l, tq_model, boom)


# ---------------------------------------------------------------------------------------------
# the common weighing system (A.7)
# ---------------------------------------------------------------------------------------------
def fit_two_point(f0: float, m0: float, f1: float, m1: float) -> tuple[float, float]:
    """Two-point calibration of the common system (A.7): a, b of ``m = a F + b`` (eq. A.16).

    Parameters
    ----------
    f0, f1 : float
        Raw boom-cylinder forces at the calibrated stroke, boom up [N].
    m0, m1 : float
        The known payloads [kg].

    Returns
    -------
    (a [kg/N], b [kg])

    Examples
    --------
    A.7, test configuration 1 (F0 = 22850 N empty, F1 = 111400 N with 1024 kg):

    >>> a, b = fit_two_point(22850.0, 0.0, 111400.0, 1024.0)
    >>> round(a, 4), round(b)
    (0.0116, -264)
    """
    if not f1 != f0:
        raise ValueError("fit_two_point needs two different forces")
    a = (m1 - m0) / (f1 - f0)
    return float(a), float(m0 - a * f0)


A7_CALIBRATION = {"f0": 22850.0, "m0": 0.0, "f1": 111400.0, "m1": 1024.0,
                  "stroke_boom": 1.167, "stroke_bucket": 1.202}
"""The thesis' two-point calibration of the common system (A.7, test configuration 1) [N, kg, m]."""


@dataclass(frozen=True)
class CommonSystem:
    """The common weighing system of A.7: raw boom force at a calibrated boom stroke, boom up.

    Parameters
    ----------
    a : float
        Gain [kg/N].
    b : float
        Offset [kg].
    stroke_window : (float, float)
        Boom strokes [m] between which a sample counts as "at the calibrated position".
    min_stroke_velocity : float
        A sample counts only while the boom moves up faster than this [m/s] (A.7: "during a
        boom up movement"); 0 accepts any extending movement.
    bucket_stroke_window : (float, float), optional
        Bucket strokes [m] that also must hold (A.7 calibrates at a bucket stroke too, 1.202 m);
        None: not checked.

    Examples
    --------
    >>> cs = CommonSystem.fit(22850.0, 0.0, 111400.0, 1024.0, stroke_window=(1.162, 1.172))
    >>> m, flag = cs.mass(111400.0, 1.167, 0.05)
    >>> round(m, 6)
    1024.0
    """

    a: float
    b: float
    stroke_window: tuple[float, float]
    min_stroke_velocity: float = 0.0
    bucket_stroke_window: tuple[float, float] | None = None

    @classmethod
    def fit(cls, f0: float, m0: float, f1: float, m1: float, stroke_window: tuple[float, float],
            min_stroke_velocity: float = 0.0,
            bucket_stroke_window: tuple[float, float] | None = None) -> CommonSystem:
        """:func:`fit_two_point`, then the system."""
        a, b = fit_two_point(f0, m0, f1, m1)
        return cls(a, b, tuple(stroke_window), min_stroke_velocity,
                   None if bucket_stroke_window is None else tuple(bucket_stroke_window))

    def mass_batch(self, force, stroke, stroke_velocity, bucket_stroke=None) -> tuple[np.ndarray, np.ndarray]:
        """m = a F + b where the boom is in the window and moving up, NaN + NOT_DETERMINABLE elsewhere.

        Parameters
        ----------
        force : ndarray (n,)
            Raw boom-cylinder force (both cylinders, no friction compensation) [N].
        stroke : ndarray (n,)
            Boom stroke [m].
        stroke_velocity : ndarray (n,)
            Boom stroke velocity [m/s] (> 0 extending = boom up).
        bucket_stroke : ndarray (n,), optional
            Bucket stroke [m]; needed when ``bucket_stroke_window`` is set.
        """
        force, stroke, vel = np.broadcast_arrays(*(np.atleast_1d(_v(x)) for x in (force, stroke, stroke_velocity)))
        lo, hi = self.stroke_window
        ok = (stroke >= lo) & (stroke <= hi) & (vel > self.min_stroke_velocity) & np.isfinite(force)
        if self.bucket_stroke_window is not None:
            if bucket_stroke is None:
                raise ValueError("this CommonSystem checks the bucket stroke: pass bucket_stroke")
            bs = np.broadcast_to(np.atleast_1d(_v(bucket_stroke)), ok.shape)
            ok &= (bs >= self.bucket_stroke_window[0]) & (bs <= self.bucket_stroke_window[1])
        m = np.where(ok, self.a * force + self.b, np.nan)
        return m, np.where(ok, 0, int(SampleFlag.NOT_DETERMINABLE)).astype(np.int64)

    def mass(self, force: float, stroke: float, stroke_velocity: float,
             bucket_stroke: float | None = None) -> tuple[float, SampleFlag]:
        """One sample of :meth:`mass_batch`."""
        m, f = self.mass_batch(force, stroke, stroke_velocity, bucket_stroke)
        return float(m[0]), SampleFlag(int(f[0]))

    def to_dict(self) -> dict:
        """Plain data (SI) for a calibration record."""
        d = {"a": self.a, "b": self.b, "stroke_window": list(self.stroke_window),
             "min_stroke_velocity": self.min_stroke_velocity}
        if self.bucket_stroke_window is not None:
            d["bucket_stroke_window"] = list(self.bucket_stroke_window)
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> CommonSystem:
        """Inverse of :meth:`to_dict`."""
        bw = d.get("bucket_stroke_window")
        return cls(float(d["a"]), float(d["b"]), tuple(d["stroke_window"]), float(d.get("min_stroke_velocity", 0.0)),
                   None if bw is None else tuple(bw))
