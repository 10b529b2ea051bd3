"""Multi-body model of the loader with IMU-derived base motion (thesis 2.6, 4.2, 4.5.2, 4.6.1).

The full multi-body model turns the measured motion into the torques at J1 and J2 that the
*empty* loader needs (TQ_model, "TQ_by acc" of eq. 4.39-4.42): every part of the URDF tree
(boom, tool carrier, cylinders, rods, links) by RNEA on the free-flyer model, the passive joints
following the loop closures (:meth:`LoaderModel.motion`) and the tree torques reduced to J1/J2 by
virtual work (:meth:`LoaderModel.reduce`). Gravity enters through the specific force of the
chassis origin ("gravity points upwards", 2.6.6).

That base motion (specific force at the K2 origin, ω and ω̇ of the chassis, all in K2) comes from
one IMU (:func:`base_motion_from_imu`):

- ``source="S3"`` (the thesis' choice, 4.5.2.4): the boom IMU gives the boom's motion; the
  K3 origin (J1, which is also the K2 origin) follows by the rigid-body transfer on the boom
  (eq. 4.23 / 2.20), the chassis rate by removing the joint rate, ω_2 = ω_S3 − φ̇_BM ŷ (2.6.5.1),
  and ω̇_2 likewise (with the Coriolis-like term ω_2 × φ̇_BM ŷ of a rotating joint axis);
- ``source="S2"``: the chassis IMU, transferred to the K2 origin by eq. 2.20.

IMUs that measure only some axes (4.5.2.5; Table A.4: ``ax az gy`` on S3) have their unmeasured
rate and angular-acceleration components set to zero, as the thesis does (eq. 4.45), and an
unmeasured ``ay`` to zero (y forces are carried by the joints, 4.4).

The reduced model (4.6.1, eq. 4.48) replaces all parts by the merged mass m_Sum at r_cogSum
(K3) and the box inertia Θ_Sum (eq. 4.47): :class:`ReducedDynamics`.

Conventions (DESIGN §4): SI units; R_y(φ) maps child to parent coordinates, positive φ turns +x
towards −z (boom up = negative φ_BM); TQ1, TQ2 are the generalized forces at J1/J2 about +y
that hold the motion [N m], the same map as the static model's TQ_meas, so that for an empty
loader TQ_meas = TQ_model (the thesis writes them with the opposite sign, eq. 4.41).
Angular accelerations are derivatives of the angular velocity in the inertial frame, given in the
body's axes (which equals the derivative of the body-axes components).

Nothing here reads ground truth; the module never imports :mod:`dynweisys.sim`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ._vec import cross as _cross
from .flags import SampleFlag
from .model import GRAVITY, LoaderModel, UnreachablePoseError
from .position import ImuCorrection, transfer_acceleration

__all__ = [
    "BaseMotion",
    "BoomMotion",
    "ChainGeometry",
    "ImuMount",
    "ImuReading",
    "ReducedDynamics",
    "base_motion_from_imu",
    "base_motion_from_boom",
    "boom_motion_from_base",
    "imu_mount",
    "model_torques",
    "model_torques_batch",
    "rest_base_motion",
    "select_base_motion",
]

_AXES = ("x", "y", "z")


# ---------------------------------------------------------------------------------------------
# small vector helpers (broadcast over leading sample dimensions)
# ---------------------------------------------------------------------------------------------
def _v(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


def _rot(R, v):
    """R @ v for R (3, 3) or (n, 3, 3) and v (3,) or (n, 3)."""
    return np.einsum("...ij,...j->...i", R, v)


def _rot_t(R, v):
    """Rᵀ @ v."""
    return np.einsum("...ji,...j->...i", R, v)


def _axis_rotation(axis: np.ndarray, phi) -> np.ndarray:
    """Rotation about a unit axis by φ (Rodrigues), (3, 3) or (n, 3, 3); R_y(φ) for axis ŷ."""
    phi = np.asarray(phi, dtype=float)
    K = pin.skew(np.asarray(axis, dtype=float))
    s, c = np.sin(phi)[..., None, None], np.cos(phi)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


# ---------------------------------------------------------------------------------------------
# motions
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaseMotion:
    """Motion of the chassis frame K2 that drives the multi-body model (thesis 2.6.4, 2.6.6).

    Attributes
    ----------
    specific_force : ndarray (3,) or (n, 3)
        Specific force f = a − g of the K2 origin (on the J1 axis) in K2 axes [m/s²]; at rest on
        level ground (0, 0, +g).
    omega : ndarray (3,) or (n, 3)
        Chassis angular velocity ω_2 in K2 axes [rad/s].
    domega : ndarray (3,) or (n, 3)
        Chassis angular acceleration ω̇_2 in K2 axes [rad/s²].
    """

    specific_force: np.ndarray
    omega: np.ndarray
    domega: np.ndarray

    def __post_init__(self):
        for name in ("specific_force", "omega", "domega"):
            val = _v(getattr(self, name))
            if val.shape[-1:] != (3,):
                raise ValueError(f"BaseMotion.{name} must have shape (3,) or (n, 3), got {val.shape}")
            object.__setattr__(self, name, val)

    def __len__(self) -> int:
        return 1 if self.specific_force.ndim == 1 else self.specific_force.shape[0]

    def __getitem__(self, i) -> BaseMotion:
        """Sample i of a batch."""
        return BaseMotion(self.specific_force[i], self.omega[i], self.domega[i])

    @classmethod
    def from_imu(cls, lm: LoaderModel, reading: ImuReading, source: str = "S3", phi_bm=0.0, dphi_bm=0.0,
                 ddphi_bm=0.0, correction: ImuCorrection | None = None,
                 axes: tuple[str, ...] | None = None) -> BaseMotion:
        """Base motion of a loader from one IMU (see :func:`base_motion_from_imu`).

        Parameters
        ----------
        lm : LoaderModel
        reading : ImuReading
            The IMU's sensor-axes output (single sample or batch).
        source : str
            IMU name: ``"S3"`` (boom, the thesis' choice, 4.5.2.4) or ``"S2"`` (chassis).
        phi_bm, dphi_bm, ddphi_bm : float or ndarray (n,)
            Boom angle [rad], rate [rad/s] and acceleration [rad/s²] (used for a boom IMU).
        correction : ImuCorrection, optional
            Calibrated mounting/output correction; default the nominal mount angle.
        axes : tuple of str, optional
            Measured axes; default those of the machine description.

        Examples
        --------
        >>> from dynweisys.position import rot_y
        >>> lm = LoaderModel()
        >>> phi = -0.3
        >>> f_s3 = rot_y(-lm.spec.imu("S3").mount_angle).T @ rot_y(phi).T @ [0.0, 0.0, 9.81]
        >>> b = BaseMotion.from_imu(lm, ImuReading(f_s3, np.zeros(3), np.zeros(3)), "S3", phi)
        >>> np.round(b.specific_force, 9) + 0.0
        array([0.  , 0.  , 9.81])
        """
        return base_motion_from_imu(ChainGeometry.from_loader(lm), imu_mount(lm, source, correction, axes),
                                    reading, phi_bm, dphi_bm, ddphi_bm)

    @property
    def finite(self) -> np.ndarray | bool:
        """True where all nine components are finite."""
        ok = np.all(np.isfinite(np.concatenate([self.specific_force, self.omega, self.domega], -1)), -1)
        return bool(ok) if np.ndim(ok) == 0 else ok


@dataclass(frozen=True)
class BoomMotion:
    """Motion of the boom frame K3 (the body behind J1), in K3 axes.

    Attributes
    ----------
    specific_force : ndarray (3,) or (n, 3)
        Specific force at the K3 origin (J1) [m/s²].
    omega, domega : ndarray (3,) or (n, 3)
        Absolute angular velocity [rad/s] and acceleration [rad/s²] of the boom (ω_S3, ω̇_S3).
    """

    specific_force: np.ndarray
    omega: np.ndarray
    domega: np.ndarray


def rest_base_motion(gravity_k2=(0.0, 0.0, -GRAVITY)) -> BaseMotion:
    """Base motion of a chassis standing still: f = −g, ω = ω̇ = 0.

    Parameters
    ----------
    gravity_k2 : array (3,)
        Gravity in K2 axes [m/s²] (a tilted machine has x/y components).
    """
    return BaseMotion(-_v(gravity_k2), np.zeros(3), np.zeros(3))


# ---------------------------------------------------------------------------------------------
# chain geometry J1 -> J2 (machine-agnostic)
# ---------------------------------------------------------------------------------------------
def _joint_axis_local(model: pin.Model, jid: int) -> np.ndarray:
    """Unit rotation axis of revolute joint ``jid`` in its own frame (from the motion subspace)."""
    data = model.createData()
    q = pin.neutral(model)
    pin.computeJointJacobians(model, data, q)
    col = pin.getJointJacobian(model, data, jid, pin.ReferenceFrame.LOCAL)[:, model.joints[jid].idx_v]
    w = np.array(col[3:])
    if np.linalg.norm(w) < 1e-12 or np.linalg.norm(col[:3]) > 1e-12:
        raise ValueError(f"joint {model.names[jid]!r} is not a revolute joint")
    return w / np.linalg.norm(w)


@dataclass(frozen=True)
class ChainGeometry:
    """The two independent joints of a planar chain: base → J1 → body 1 → J2 → body 2.

    Attributes
    ----------
    p1 : ndarray (3,)
        J1 origin in the base frame (K2) [m]; zero for the loader (K2 origin on J1).
    R1 : ndarray (3, 3)
        Rotation of J1's frame in the base frame at zero joint angle.
    a1 : ndarray (3,)
        J1 axis in J1's frame (ŷ for the loader).
    r_n : ndarray (3,)
        J2 origin in J1's frame: r_N [m] (K3: [2.95, 0, 0] on the reference loader).
    R2 : ndarray (3, 3)
        Rotation of J2's frame in J1's frame at zero joint angle.
    a2 : ndarray (3,)
        J2 axis in J2's frame.

    The body-2 frame is rotated against body 1 by ``R2 @ R_axis(a2, φ_4)``.
    """

    p1: np.ndarray
    R1: np.ndarray
    a1: np.ndarray
    r_n: np.ndarray
    R2: np.ndarray
    a2: np.ndarray

    @classmethod
    def from_model(cls, model: pin.Model, j1: int | str, j2: int | str) -> ChainGeometry:
        """From a Pinocchio model and the joint ids (or names) of J1 and J2 (J1 must be J2's parent)."""
        i1 = model.getJointId(j1) if isinstance(j1, str) else int(j1)
        i2 = model.getJointId(j2) if isinstance(j2, str) else int(j2)
        if model.parents[i2] != i1:
            raise ValueError(f"joint {model.names[i1]!r} must be the parent of {model.names[i2]!r}")
        m1, m2 = model.jointPlacements[i1], model.jointPlacements[i2]
        return cls(np.array(m1.translation), np.array(m1.rotation), _joint_axis_local(model, i1),
                   np.array(m2.translation), np.array(m2.rotation), _joint_axis_local(model, i2))

    @classmethod
    def from_loader(cls, lm: LoaderModel) -> ChainGeometry:
        """From a :class:`~dynweisys.model.LoaderModel` (its fixed-base model); computed once per
        model and kept on it (the geometry is that of the nominal description)."""
        cached = lm.__dict__.get("_chain_geometry")
        if cached is None or not isinstance(cached, cls):
            cached = cls.from_model(lm.model, lm.spec.j1, lm.spec.j2)
            lm.__dict__["_chain_geometry"] = cached
        return cached

    def rotation_1(self, phi_1) -> np.ndarray:
        """Body-1 axes → base axes at J1 angle φ (R_y(φ_BM) for the loader)."""
        return self.R1 @ _axis_rotation(self.a1, phi_1)

    def rotation_2(self, phi_2) -> np.ndarray:
        """Body-2 axes → body-1 axes at J2 angle φ (R_y(φ_4) for the loader: K4 → K3)."""
        return self.R2 @ _axis_rotation(self.a2, phi_2)

    @property
    def axis(self) -> np.ndarray:
        """J2's axis in body-1 axes (parallel to J1's for a planar chain)."""
        return self.R2 @ self.a2


def boom_motion_from_base(chain: ChainGeometry, base: BaseMotion, phi_1, dphi_1, ddphi_1) -> BoomMotion:
    """Motion of body 1 (the boom, K3) from the base motion and J1's angle, rate and acceleration.

    Parameters
    ----------
    chain : ChainGeometry
    base : BaseMotion
        K2 motion (single sample or batch).
    phi_1, dphi_1, ddphi_1 : float or ndarray (n,)
        φ_BM [rad], φ̇_BM [rad/s], φ̈_BM [rad/s²].

    Returns
    -------
    BoomMotion
        In K3 axes.

    Notes
    -----
    With R = R_K2←K3, the J1 origin p₁ and the axis â (eq. 2.16 with r_2K3 fixed):
    ``f_J1 = Rᵀ (f_K2 + ω̇₂ × p₁ + ω₂ × (ω₂ × p₁))``, ``ω₃ = Rᵀ ω₂ + φ̇ â``,
    ``ω̇₃ = Rᵀ ω̇₂ + φ̈ â + (Rᵀ ω₂) × φ̇ â``.
    """
    R = chain.rotation_1(phi_1)
    dphi_1, ddphi_1 = _v(dphi_1)[..., None], _v(ddphi_1)[..., None]
    f, w, dw = base.specific_force, base.omega, base.domega
    p = chain.p1
    f1 = _rot_t(R, f + _cross(dw, p) + _cross(w, _cross(w, p)))
    w2 = _rot_t(R, w)
    rel = dphi_1 * chain.a1
    return BoomMotion(f1, w2 + rel, _rot_t(R, dw) + ddphi_1 * chain.a1 + _cross(w2, rel))


def base_motion_from_boom(chain: ChainGeometry, boom: BoomMotion, phi_1, dphi_1, ddphi_1) -> BaseMotion:
    """Inverse of :func:`boom_motion_from_base`: K2 motion from the boom's (2.6.5, eq. 4.23-4.24).

    Notes
    -----
    ``ω₂ = R (ω₃ − φ̇ â)`` (the thesis' ω_2 = ω_S3 − φ̇_BM ŷ), ``ω̇₂ = R (ω̇₃ − φ̈ â − ω₃ × φ̇ â)``,
    ``f_K2 = R f_J1 − ω̇₂ × p₁ − ω₂ × (ω₂ × p₁)`` (p₁ = 0 on the loader: J1 is the K2 origin).
    """
    R = chain.rotation_1(phi_1)
    dphi_1, ddphi_1 = _v(dphi_1)[..., None], _v(ddphi_1)[..., None]
    rel = dphi_1 * chain.a1
    w = _rot(R, boom.omega - rel)
    dw = _rot(R, boom.domega - ddphi_1 * chain.a1 - _cross(boom.omega, rel))
    p = chain.p1
    f = _rot(R, boom.specific_force) - _cross(dw, p) - _cross(w, _cross(w, p))
    return BaseMotion(f, w, dw)


# ---------------------------------------------------------------------------------------------
# IMUs
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImuReading:
    """One IMU's output in its own sensor axes (single sample or batch).

    Attributes
    ----------
    specific_force : ndarray (3,) or (n, 3)
        a − g [m/s²] (channels ``ax ay az``).
    rate : ndarray (3,) or (n, 3)
        Angular rate [rad/s] (``gx gy gz``).
    angular_acceleration : ndarray (3,) or (n, 3)
        Angular acceleration [rad/s²] (``dgx dgy dgz``; the thesis' units derive it from the rate).

    Unmeasured components may be NaN; :func:`base_motion_from_imu` sets them to zero.
    """

    specific_force: np.ndarray
    rate: np.ndarray
    angular_acceleration: np.ndarray

    def __post_init__(self):
        for name in ("specific_force", "rate", "angular_acceleration"):
            object.__setattr__(self, name, _v(getattr(self, name)))

    @classmethod
    def from_channels(cls, channels: Mapping, imu: str) -> ImuReading:
        """From recording channels ``{imu}_ax`` … ``{imu}_dgz`` (:mod:`dynweisys.recording`);
        missing channels are NaN."""
        p = imu.lower()
        n = None
        for v in channels.values():
            if np.ndim(v):
                n = len(v)
                break

        def col(key):
            if key in channels:
                return _v(channels[key])
            return np.full(n, np.nan) if n is not None else np.nan

        def vec(prefix):
            return np.stack([col(f"{p}_{prefix}{a}") for a in _AXES], -1)

        return cls(vec("a"), vec("g"), vec("dg"))


@dataclass(frozen=True)
class ImuMount:
    """Where an IMU sits and what it measures.

    Attributes
    ----------
    name : str
        IMU name (``"S2"``, ``"S3"``).
    part : str
        ``"base"`` (chassis, K2) or ``"boom"`` (body behind J1, K3).
    position : ndarray (3,)
        Sensor origin in the part frame [m] (Table A.4).
    correction : ImuCorrection
        Mounting angle and output correction: ``v_part = R_y(−mount) (v_raw − offset) …``.
    axes : tuple of str
        Measured axes, from ``ax ay az gx gy gz``.
    """

    name: str
    part: str
    position: np.ndarray
    correction: ImuCorrection
    axes: tuple[str, ...]

    def to_part_axes(self, reading: ImuReading) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, ω, ω̇) in part axes: unmeasured components zeroed (4.5.2.5), then corrected/rotated."""
        fm = np.array([f"a{a}" in self.axes for a in _AXES])
        gm = np.array([f"g{a}" in self.axes for a in _AXES])
        f = np.where(fm, reading.specific_force, 0.0)
        w = np.where(gm, reading.rate, 0.0)
        dw = np.where(gm, reading.angular_acceleration, 0.0)
        c = self.correction
        # offsets apply to measured axes only (an unmeasured axis stays zero)
        f = np.where(fm, (f - np.asarray(c.offset)) * np.asarray(c.scale), 0.0)
        w = np.where(gm, w - np.asarray(c.gyro_offset), 0.0)
        return c.rotate(f), c.rotate(w), c.rotate(dw)


def imu_mount(lm: LoaderModel, name: str, correction: ImuCorrection | None = None,
              axes: tuple[str, ...] | None = None) -> ImuMount:
    """The :class:`ImuMount` of a machine's IMU from its description.

    Parameters
    ----------
    lm : LoaderModel
    name : str
        IMU name in the ``<dynweisys>`` element (``"S2"``, ``"S3"``).
    correction : ImuCorrection, optional
        Calibrated correction; default the nominal mounting angle of the URDF.
    axes : tuple of str, optional
        Override the measured axes (e.g. all six for a full IMU).

    Raises
    ------
    ValueError
        The IMU is neither on the chassis (root) nor on the body behind J1.
    """
    spec = lm.spec.imu(name)
    parent, placement = lm.frame_in_parent(spec.frame)
    if parent == "universe":
        part = "base"
    elif parent == lm.spec.j1:
        part = "boom"
    else:
        raise ValueError(f"IMU {name!r} sits behind joint {parent!r}; base motion needs it on the "
                         f"chassis or on the body behind {lm.spec.j1!r}")
    corr = correction if correction is not None else ImuCorrection(mount_angle=spec.mount_angle)
    return ImuMount(name, part, np.array(placement.translation), corr,
                    tuple(axes) if axes is not None else tuple(spec.axes))


def base_motion_from_imu(chain: ChainGeometry, mount: ImuMount, reading: ImuReading,
                         phi_1=0.0, dphi_1=0.0, ddphi_1=0.0) -> BaseMotion:
    """Base motion (K2) from one IMU on the chassis or on the boom (eqs. 2.20, 4.23, 2.6.5).

    Parameters
    ----------
    chain : ChainGeometry
        :meth:`ChainGeometry.from_loader`.
    mount : ImuMount
        :func:`imu_mount` (``part`` selects the path).
    reading : ImuReading
        Sensor-axes output (single sample or batch).
    phi_1, dphi_1, ddphi_1 : float or ndarray (n,)
        φ_BM [rad], φ̇_BM [rad/s], φ̈_BM [rad/s²] (only for a boom IMU), e.g. from the position
        detection (φ̇_BM = φ̇_S3 − φ̇_S2, 2.6.5.1).

    Returns
    -------
    BaseMotion

    Notes
    -----
    Chassis IMU S2 (eq. 2.20 with P = K2 origin): ``f_K2 = f_S2 + ω₂ × (ω₂ × r_S2K2) + ω̇₂ × r_S2K2``
    with r_S2K2 = −r_S2 and ω₂ = ω_S2. Boom IMU S3 (eq. 4.23 to the J1 origin, then
    :func:`base_motion_from_boom`). Components the IMU does not measure are zero (eq. 4.45); so
    with the thesis' IMUs the transfer is exact only for motion in the x-z plane.
    """
    f, w, dw = mount.to_part_axes(reading)
    zero = np.zeros(3)
    if mount.part == "base":
        return BaseMotion(transfer_acceleration(f, w, dw, mount.position, zero), w, dw)
    if mount.part == "boom":
        f1 = transfer_acceleration(f, w, dw, mount.position, zero)
        return base_motion_from_boom(chain, BoomMotion(f1, w, dw), phi_1, dphi_1, ddphi_1)
    raise ValueError(f"ImuMount.part must be 'base' or 'boom', got {mount.part!r}")


def select_base_motion(lm: LoaderModel, readings: Mapping[str, ImuReading], source: str = "S3",
                       phi_bm=0.0, dphi_bm=0.0, ddphi_bm=0.0,
                       corrections: Mapping[str, ImuCorrection] | None = None) -> BaseMotion:
    """Convenience: base motion of a loader from the IMU ``source`` (``"S3"`` default, 4.5.2.4).

    Parameters
    ----------
    lm : LoaderModel
    readings : mapping IMU name -> ImuReading
    source : {"S3", "S2"}
        Which IMU to use.
    phi_bm, dphi_bm, ddphi_bm : float or ndarray
        Boom angle, rate, acceleration [rad, rad/s, rad/s²] (needed for S3).
    corrections : mapping IMU name -> ImuCorrection, optional
    """
    return BaseMotion.from_imu(lm, readings[source], source, phi_bm, dphi_bm, ddphi_bm,
                               (corrections or {}).get(source))


# ---------------------------------------------------------------------------------------------
# full model
# ---------------------------------------------------------------------------------------------
def model_torques(lm: LoaderModel, q: np.ndarray, qd_ind, qdd_ind, base: BaseMotion) -> tuple[float, float]:
    """(TQ1, TQ2)_model of the empty loader from the full tree (eq. 4.20, 4.22; TQ_by acc of 4.39).

    Every part of the URDF tree moves as the closures dictate (:meth:`LoaderModel.motion`); RNEA
    on the free-flyer model with the base motion (gravity as specific force, 2.6.6) gives the tree's
    generalized forces, reduced to J1 and J2 by Sᵀ (virtual work, which splits the cylinders' and
    links' inertial forces between the joints as A.11 does by hand).

    Parameters
    ----------
    lm : LoaderModel
    q : ndarray (nq,)
        Full configuration (:meth:`LoaderModel.solve`).
    qd_ind, qdd_ind : array (2,)
        (φ̇_BM, φ̇_4) [rad/s] and (φ̈_BM, φ̈_4) [rad/s²].
    base : BaseMotion
        Single-sample chassis motion.

    Returns
    -------
    (float, float)
        TQ1, TQ2 about +y [N m], same sign as :meth:`LoaderModel.cylinder_torques`.

    Examples
    --------
    >>> lm = LoaderModel()
    >>> q = lm.solve(-0.3, 0.4)
    >>> tq = model_torques(lm, q, (0, 0), (0, 0), rest_base_motion())
    >>> bool(np.allclose(tq, lm.reduce(q, lm.joint_torques(q))))
    True
    """
    v, a = lm.motion(q, qd_ind, qdd_ind)
    tau = lm.joint_torques(q, v, a, base.specific_force, base.omega, base.domega)
    return lm.reduce(q, tau)


def model_torques_batch(lm: LoaderModel, phi_bm, phi_4, dphi_bm, dphi_4, ddphi_bm, ddphi_4,
                        base: BaseMotion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`model_torques` for a whole recording.

    Parameters
    ----------
    lm : LoaderModel
    phi_bm, phi_4 : ndarray (n,)
        Pose [rad].
    dphi_bm, dphi_4 : ndarray (n,)
        Rates [rad/s].
    ddphi_bm, ddphi_4 : ndarray (n,)
        Angular accelerations [rad/s²].
    base : BaseMotion
        Batch of n samples (or a single one, used for all).

    Returns
    -------
    tq1, tq2 : ndarray (n,)
        [N m]; NaN where the sample is invalid.
    flags : ndarray (n,) int64
        ``SampleFlag.POSITION_UNKNOWN`` (pose not finite or not assemblable),
        ``SampleFlag.IMU_FAULT`` (base motion or rates not finite).
    """
    phi_bm, phi_4, dphi_bm, dphi_4, ddphi_bm, ddphi_4 = np.broadcast_arrays(
        *(np.atleast_1d(_v(x)) for x in (phi_bm, phi_4, dphi_bm, dphi_4, ddphi_bm, ddphi_4)))
    n = phi_bm.shape[0]
    single = base.specific_force.ndim == 1
    tq = np.full((n, 2), np.nan)
    flags = np.zeros(n, dtype=np.int64)
    fin = base.finite
    for i in range(n):
        b = base if single else base[i]
        if not (fin if single else fin[i]) or not np.all(np.isfinite([dphi_bm[i], dphi_4[i], ddphi_bm[i], ddphi_4[i]])):
            flags[i] |= SampleFlag.IMU_FAULT
            continue
        try:
            q = lm.solve(float(phi_bm[i]), float(phi_4[i]), check_limits=False)
        except UnreachablePoseError:
            flags[i] |= SampleFlag.POSITION_UNKNOWN
            continue
        tq[i] = model_torques(lm, q, (dphi_bm[i], dphi_4[i]), (ddphi_bm[i], ddphi_4[i]), b)
    return tq[:, 0], tq[:, 1], flags


# ---------------------------------------------------------------------------------------------
# reduced model (4.6.1)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReducedDynamics:
    """Reduced multi-body model of thesis 4.6.1 (eq. 4.48).

    ``[TQ1 − TQ2]_model = m_Sum [r_cogSum × f_Sum]_y + Θ_Sum ω̇_boom,y``

    with f_Sum the specific force at the merged CoG (transferred on the boom from the K3 origin or
    an IMU, eq. 4.23) in K3 axes. Signs as :func:`model_torques` (needed torques; the thesis'
    TQ has the opposite sign).

    Parameters
    ----------
    m_sum : float
        Total loader mass m_Sum [kg] (eq. A.13: 541.5 kg).
    r_cog_sum_k3 : array (3,)
        Merged CoG r_cogSum in K3 [m] (eq. 4.49).
    theta_sum : float
        Θ_Sum [kg m²] (eq. 4.47).
    r_n_k3 : array (3,)
        r_N, J2 in K3 [m].

    Examples
    --------
    >>> rd = ReducedDynamics(541.5, [1.75, 0.0, 0.30], 340.0, [2.95, 0.0, 0.0])
    >>> round(rd.torque_difference(BoomMotion(np.array([0, 0, 9.81]), np.zeros(3), np.zeros(3))), 1)
    -9296.2
    """

    m_sum: float
    r_cog_sum_k3: np.ndarray
    theta_sum: float
    r_n_k3: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "m_sum", float(self.m_sum))
        object.__setattr__(self, "theta_sum", float(self.theta_sum))
        for name in ("r_cog_sum_k3", "r_n_k3"):
            val = _v(getattr(self, name)).copy()
            if val.shape != (3,) or not np.all(np.isfinite(val)):
                raise ValueError(f"ReducedDynamics.{name} must be 3 finite numbers, got {val}")
            object.__setattr__(self, name, val)
        if not (np.isfinite(self.m_sum) and self.m_sum > 0 and np.isfinite(self.theta_sum) and self.theta_sum >= 0):
            raise ValueError(f"ReducedDynamics needs m_sum > 0 and theta_sum ≥ 0, got {self.m_sum}, {self.theta_sum}")

    @classmethod
    def from_loader(cls, lm: LoaderModel, phi_bm: float | None = None, phi_4: float | None = None) -> ReducedDynamics:
        """Nominal parameters from the machine description (:meth:`LoaderModel.reduced_model`).

        Default pose: both cylinders at mid stroke.
        """
        if phi_bm is None or phi_4 is None:
            mids = [0.5 * (c.stroke_min + c.stroke_max) for c in (lm.spec.cylinders_of(f)[0] for f in lm.functions)]
            phi_bm, phi_4 = lm.angles_from_strokes(*mids)
        rm = lm.reduced_model(phi_bm, phi_4)
        return cls(rm.m_sum, rm.r_cog_sum, rm.theta_sum, lm.j2_position_k3)

    def specific_force_at_cog(self, boom: BoomMotion) -> np.ndarray:
        """f_Sum in K3 [m/s²]: eq. 4.23 from the K3 origin to r_cogSum."""
        return transfer_acceleration(boom.specific_force, boom.omega, boom.domega, np.zeros(3), self.r_cog_sum_k3)

    def torque_difference(self, boom: BoomMotion) -> np.ndarray | float:
        """[TQ1 − TQ2]_model [N m] (eq. 4.48), per sample."""
        f = self.specific_force_at_cog(boom)
        r = self.r_cog_sum_k3
        cross_y = r[2] * f[..., 0] - r[0] * f[..., 2]
        out = self.m_sum * cross_y + self.theta_sum * _v(boom.domega)[..., 1]
        return float(out) if np.ndim(out) == 0 else out

    def to_dict(self) -> dict:
        """Plain data for the calibration record (SI)."""
        return {"m_sum": self.m_sum, "r_cog_sum_k3": self.r_cog_sum_k3.tolist(),
                "theta_sum": self.theta_sum, "r_n_k3": self.r_n_k3.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping) -> ReducedDynamics:
        """Inverse of :meth:`to_dict`."""
        keys = {"m_sum", "r_cog_sum_k3", "theta_sum", "r_n_k3"}
        if set(d) != keys:
            raise ValueError(f"ReducedDynamics record needs exactly the keys {sorted(keys)}, got {sorted(d)}")
        return cls(d["m_sum"], d["r_cog_sum_k3"], d["theta_sum"], d["r_n_k3"])
