"""Tests of the multi-body model with IMU-derived base motion (issue 4: dynweisys.dynamics).

References, each independent of the code under test:
- the thesis' acceleration transfers (eqs. 2.20, 2.22, 2.23, 2.24) written out below with numpy
  cross products, against Pinocchio's frame classical accelerations on the free-flyer model;
- the hand-derived torque equilibria (eqs. 4.26-4.35) of a two-body boom + tool-carrier chain
  built here programmatically, against RNEA;
- MuJoCo's inverse dynamics (its own URDF parser and engine) against Pinocchio's RNEA;
- the power balance TQ·q̇ = dE/dt of the closed chain (finite differences of Pinocchio's
  kinetic and potential energy), for the closed-chain model torques;
- a direct static force balance of every body of the linkage (pin forces as unknowns, no
  Jacobians, no virtual work) for the virtual-work torques of cylinder forces and gravity;
- LoaderModel.reduced_model (merged CoG from static loads) for the reduced model.

The model-level tests run over every machine under urdf/ (fixture ``lm``); the ones that check
the thesis' numbers of the reference loader use ``ref``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from dynweisys.dynamics import (
    BaseMotion,
    ChainGeometry,
    ImuReading,
    ReducedDynamics,
    base_motion_from_boom,
    base_motion_from_imu,
    boom_motion_from_base,
    imu_mount,
    model_torques,
    model_torques_batch,
    rest_base_motion,
    select_base_motion,
)
from dynweisys.flags import SampleFlag
from dynweisys.machine import machine_urdfs, reference_urdf
from dynweisys.model import GRAVITY, LoaderModel, UnreachablePoseError
from dynweisys.position import ImuCorrection, rot_y

LOCAL = pin.ReferenceFrame.LOCAL
ALL_AXES = ("ax", "ay", "az", "gx", "gy", "gz")
Y = np.array([0.0, 1.0, 0.0])
MACHINES = machine_urdfs()


@pytest.fixture(scope="module", params=MACHINES, ids=[p.stem for p in MACHINES])
def lm(request):
    return LoaderModel(request.param)


@pytest.fixture(scope="module")
def ref():
    return LoaderModel(reference_urdf())


def random_pose(lm, rng):
    while True:
        a = rng.uniform(*lm.limits[lm.spec.j1])
        b = rng.uniform(*lm.limits[lm.spec.j2])
        try:
            return a, b, lm.solve(a, b)
        except UnreachablePoseError:
            continue


def ff_state(lm, q, v, a, f, w, dw):
    """Free-flyer vectors with the chassis at the origin, zero linear velocity (spatial = classical)."""
    qf = np.concatenate([[0, 0, 0, 0, 0, 0, 1.0], q])
    vf = np.concatenate([[0, 0, 0], w, v])
    af = np.concatenate([f, dw, a])
    return qf, vf, af


def imu_readings(lm, q, v, a, f, w, dw):
    """What ideal IMUs with all six axes read in their sensor axes (gravity-up trick: the model's
    gravity is zero and the base accelerates with the specific force)."""
    m = lm.model_ff
    d = m.createData()
    qf, vf, af = ff_state(lm, q, v, a, f, w, dw)
    pin.forwardKinematics(m, d, qf, vf, af)
    pin.updateFramePlacements(m, d)
    out = {}
    for s in lm.spec.imus:
        fid = m.getFrameId(s.frame)
        acc = pin.getFrameClassicalAcceleration(m, d, fid, LOCAL)
        vel = pin.getFrameVelocity(m, d, fid, LOCAL)
        out[s.name] = ImuReading(np.array(acc.linear), np.array(vel.angular), np.array(acc.angular))
    return out


def random_motion(rng, planar=False):
    f = rng.normal(0, 2.0, 3) + [0, 0, GRAVITY]
    w = rng.normal(0, 0.5, 3)
    dw = rng.normal(0, 2.0, 3)
    if planar:
        f[1], w[[0, 2]], dw[[0, 2]] = 0.0, 0.0, 0.0
    return f, w, dw


# ---------------------------------------------------------------- acceleration transfer (2.6)
def eq_2_20(a_s, w2, dw2, r_sp):
    """Rigid chassis: a_P = a_S + ω₂ × (ω₂ × r_SP) + ω̇₂ × r_SP."""
    return a_s + np.cross(w2, np.cross(w2, r_sp)) + np.cross(dw2, r_sp)


def eq_2_22(a_s, w2, dw2, rho, w3, dw3, r_3p):
    """Point on the boom from a chassis IMU; rho = r_2K3 + r_3P − r_2S2, ω₃/ω̇₃ relative."""
    return (a_s + np.cross(w2, np.cross(w2, rho)) + np.cross(dw2, rho)
            + 2 * np.cross(w2, np.cross(w3, r_3p)) + np.cross(w3, np.cross(w3, r_3p)) + np.cross(dw3, r_3p))


def eq_2_23(a_s, w2, dw2, rho, w3, dw3, w4, dw4, r_3k4, r_4p):
    """Point on the tool carrier from a chassis IMU; rho = r_2K3 + r_3K4 + r_4P − r_2S2."""
    s = r_3k4 + r_4p
    return (a_s + np.cross(w2, np.cross(w2, rho)) + np.cross(dw2, rho)
            + 2 * np.cross(w3, np.cross(w4, r_4p)) + 2 * np.cross(w2, np.cross(w4, r_4p) + np.cross(w3, s))
            + np.cross(w3, np.cross(w3, s)) + np.cross(dw3, s) + np.cross(w4, np.cross(w4, r_4p)) + np.cross(dw4, r_4p))


def eq_2_24(a_s3, w_s3, dw_s3, rho, w4, dw4, r_4p):
    """Point on the tool carrier from the boom IMU; rho = r_3K4 + r_4P − r_3S3, ω_S3 absolute."""
    return (a_s3 + np.cross(w_s3, np.cross(w_s3, rho)) + np.cross(dw_s3, rho)
            + 2 * np.cross(w_s3, np.cross(w4, r_4p)) + np.cross(w4, np.cross(w4, r_4p)) + np.cross(dw4, r_4p))


def frame_acc_in(m, d, fid, R_ref):
    """Classical acceleration of a frame origin in the axes of a reference frame (R_ref: its world rotation)."""
    return R_ref.T @ d.oMf[fid].rotation @ pin.getFrameClassicalAcceleration(m, d, fid, LOCAL).linear


def test_hand_derived_acceleration_transfer_vs_pinocchio(lm):
    """Eqs. 2.20, 2.22, 2.23 (from S2) and 2.24 (from S3) vs Pinocchio's frame classical
    accelerations, free-flyer chassis with random orientation, linear velocity, roll/pitch/yaw
    rates and accelerations, boom and tool carrier moving (Coriolis terms included): 1e-9."""
    m = lm.model_ff
    d = m.createData()
    rng = np.random.default_rng(10)
    fr = {n: m.getFrameId(lm.spec.imu(n.upper()).frame) for n in ("s2", "s3", "s4")}
    fr = {f"imu_{k}": v for k, v in fr.items()} | {"payload_point": m.getFrameId(lm.spec.payload_frame)}
    j1, j2 = m.getJointId(lm.spec.j1), m.getJointId(lm.spec.j2)
    for _ in range(25):
        phi, phi4, q = random_pose(lm, rng)
        v, a = lm.motion(q, rng.normal(0, 0.5, 2), rng.normal(0, 2.0, 2))
        quat = pin.Quaternion(*rng.normal(size=4)).normalized()
        qf = np.concatenate([rng.normal(size=3), quat.coeffs(), q])
        vf = np.concatenate([rng.normal(0, 1.0, 6) * [3, 3, 3, 0.5, 0.5, 0.5], v])
        af = np.concatenate([rng.normal(0, 2.0, 6), a])
        pin.forwardKinematics(m, d, qf, vf, af)
        pin.updateFramePlacements(m, d)
        o2 = d.oMi[1]                                    # K2 in the world
        w2, dw2 = vf[3:6], af[3:6]                        # chassis rate/acceleration in K2 (free flyer, LOCAL)
        dphi, ddphi = v[lm.independent[0]], a[lm.independent[0]]
        dphi4, ddphi4 = v[lm.independent[1]], a[lm.independent[1]]

        a_s2 = frame_acc_in(m, d, fr["imu_s2"], o2.rotation)
        r_2s2 = o2.actInv(d.oMf[fr["imu_s2"]]).translation
        # eq. 2.20: chassis point P = K2 origin
        a_k2 = eq_2_20(a_s2, w2, dw2, -r_2s2)
        a_k2_pin = pin.getClassicalAcceleration(m, d, 1, LOCAL).linear
        np.testing.assert_allclose(a_k2, a_k2_pin, atol=1e-9 * max(1.0, np.abs(a_k2_pin).max()))
        # eq. 2.22: boom point P = boom IMU S3; r_2K3 = 0 (J1 at the K2 origin)
        R3 = rot_y(phi)
        r_3p = R3 @ lm.frame_in_parent(lm.spec.imu("S3").frame)[1].translation
        w3, dw3 = dphi * Y, ddphi * Y                     # relative boom motion in K2 (2.6.5.1)
        a_p = eq_2_22(a_s2, w2, dw2, r_3p - r_2s2, w3, dw3, r_3p)
        np.testing.assert_allclose(a_p, frame_acc_in(m, d, fr["imu_s3"], o2.rotation), atol=1e-9 * max(1.0, np.abs(a_p).max()))
        # eq. 2.23: tool-carrier point P = payload point, from S2
        r_3k4 = R3 @ lm.j2_position_k3
        r_4p = R3 @ rot_y(phi4) @ lm.payload_point_k4
        w4, dw4 = dphi4 * Y, ddphi4 * Y
        a_p = eq_2_23(a_s2, w2, dw2, r_3k4 + r_4p - r_2s2, w3, dw3, w4, dw4, r_3k4, r_4p)
        a_pl = frame_acc_in(m, d, fr["payload_point"], o2.rotation)
        np.testing.assert_allclose(a_p, a_pl, atol=1e-9 * max(1.0, np.abs(a_pl).max()))
        # eq. 2.24: the same point from the boom IMU S3, in K3 axes; ω_S3 = ω2 + ω3 (absolute)
        o3 = d.oMi[j1]
        R_k3 = o3.rotation.T @ d.oMf[fr["imu_s3"]].rotation
        a_s3 = R_k3 @ pin.getFrameClassicalAcceleration(m, d, fr["imu_s3"], LOCAL).linear
        w_s3 = R_k3 @ pin.getFrameVelocity(m, d, fr["imu_s3"], LOCAL).angular
        dw_s3 = R_k3 @ pin.getFrameClassicalAcceleration(m, d, fr["imu_s3"], LOCAL).angular
        np.testing.assert_allclose(w_s3, R3.T @ w2 + dphi * Y, atol=1e-12)
        r_3s3 = lm.frame_in_parent(lm.spec.imu("S3").frame)[1].translation
        r4p = rot_y(phi4) @ lm.payload_point_k4
        a_p3 = eq_2_24(a_s3, w_s3, dw_s3, lm.j2_position_k3 + r4p - r_3s3, w4, dw4, r4p)
        assert m.frames[fr["payload_point"]].parentJoint == j2
        np.testing.assert_allclose(R3 @ a_p3, a_pl, atol=1e-9 * max(1.0, np.abs(a_pl).max()))


@pytest.mark.parametrize("source", ["S2", "S3"])
def test_base_motion_from_full_imu_is_exact(lm, source):
    """Base motion from either IMU (all six axes) equals the true chassis motion: 1e-10."""
    rng = np.random.default_rng(11)
    chain = ChainGeometry.from_loader(lm)
    mount = imu_mount(lm, source, axes=ALL_AXES)
    for _ in range(20):
        phi, _phi4, q = random_pose(lm, rng)
        qd, qdd = rng.normal(0, 0.5, 2), rng.normal(0, 2.0, 2)
        v, a = lm.motion(q, qd, qdd)
        f, w, dw = random_motion(rng)
        r = imu_readings(lm, q, v, a, f, w, dw)[source]
        b = base_motion_from_imu(chain, mount, r, phi, qd[0], qdd[0])
        np.testing.assert_allclose(b.specific_force, f, atol=1e-10)
        np.testing.assert_allclose(b.omega, w, atol=1e-12)
        np.testing.assert_allclose(b.domega, dw, atol=1e-10)


def test_thesis_imu_axes_exact_in_plane_and_zero_out_of_plane(lm):
    """With the thesis' axes (S3: ax az gy) the transfer is exact for motion in the x-z plane;
    out-of-plane rates are dropped as in eq. 4.45 (ω_x = ω_z = 0, f_y = 0)."""
    rng = np.random.default_rng(12)
    chain = ChainGeometry.from_loader(lm)
    mount = imu_mount(lm, "S3")
    assert mount.axes == ("ax", "az", "gy")
    phi, _phi4, q = random_pose(lm, rng)
    qd, qdd = np.array([0.3, -0.2]), np.array([1.5, 0.7])
    v, a = lm.motion(q, qd, qdd)
    f, w, dw = random_motion(rng, planar=True)
    b = base_motion_from_imu(chain, mount, imu_readings(lm, q, v, a, f, w, dw)["S3"], phi, qd[0], qdd[0])
    np.testing.assert_allclose(b.specific_force, f, atol=1e-10)
    np.testing.assert_allclose(b.omega, w, atol=1e-12)
    np.testing.assert_allclose(b.domega, dw, atol=1e-10)
    f, w, dw = random_motion(rng)
    b = base_motion_from_imu(chain, mount, imu_readings(lm, q, v, a, f, w, dw)["S3"], phi, qd[0], qdd[0])
    assert b.omega[0] == 0.0 and b.omega[2] == 0.0 and abs(b.omega[1] - w[1]) < 1e-12
    # chassis ω̇_y = ω̇_S3,y − φ̈_BM when ω_x,z are unmeasured
    r = imu_readings(lm, q, v, a, f, w, dw)["S3"]
    assert b.domega[1] == pytest.approx(r.angular_acceleration[1] - qdd[0], abs=1e-12)


def test_mount_correction_rotates_sensor_axes(lm):
    """A calibrated mount angle different from the nominal one is used instead of it."""
    chain = ChainGeometry.from_loader(lm)
    nominal = lm.spec.imu("S2").mount_angle
    err = 0.02
    f_k2 = np.array([0.0, 0.0, GRAVITY])
    # a sensor mounted at nominal + err reads R_y(mount)ᵀ-rotated...: v_sensor = R_y(mount) v_part
    f_sensor = rot_y(nominal + err) @ f_k2
    r = ImuReading(f_sensor, np.zeros(3), np.zeros(3))
    ok = base_motion_from_imu(chain, imu_mount(lm, "S2", ImuCorrection(mount_angle=nominal + err)), r)
    bad = base_motion_from_imu(chain, imu_mount(lm, "S2"), r)
    np.testing.assert_allclose(ok.specific_force, f_k2, atol=1e-12)
    assert abs(bad.specific_force[0]) == pytest.approx(GRAVITY * np.sin(err), rel=1e-9)


def test_boom_motion_round_trip_and_channels(lm):
    rng = np.random.default_rng(13)
    chain = ChainGeometry.from_loader(lm)
    n = 7
    base = BaseMotion(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    phi, dphi, ddphi = rng.normal(size=(3, n))
    back = base_motion_from_boom(chain, boom_motion_from_base(chain, base, phi, dphi, ddphi), phi, dphi, ddphi)
    for k in ("specific_force", "omega", "domega"):
        np.testing.assert_allclose(getattr(back, k), getattr(base, k), atol=1e-12)
    ch = {"s3_ax": np.ones(n), "s3_az": np.full(n, 9.0), "s3_gy": np.zeros(n), "s3_dgy": np.zeros(n)}
    r = ImuReading.from_channels(ch, "S3")
    assert r.specific_force.shape == (n, 3) and np.isnan(r.specific_force[0, 1])
    b = select_base_motion(lm, {"S3": r}, "S3", np.zeros(n), np.zeros(n), np.zeros(n))
    assert np.all(np.isfinite(b.specific_force)) and b.specific_force.shape == (n, 3)


# ---------------------------------------------------------------- two-body chain: eqs. 4.26-4.35
def two_body_model(m_bm, c_bm, th_bm, r_n, m_bu, c_bu, th_bu):
    """Free-flyer base (massless) - J1 (RY) - boom - J2 (RY at r_N) - tool carrier."""
    model = pin.Model()
    jff = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    j1 = model.addJoint(jff, pin.JointModelRY(), pin.SE3.Identity(), "J1")
    model.appendBodyToJoint(j1, pin.Inertia(m_bm, np.array(c_bm), np.diag([5.0, th_bm, 7.0])), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRY(), pin.SE3(np.eye(3), np.array(r_n)), "J2")
    model.appendBodyToJoint(j2, pin.Inertia(m_bu, np.array(c_bu), np.diag([2.0, th_bu, 3.0])), pin.SE3.Identity())
    model.gravity.setZero()
    return model, j1, j2


def test_hand_derived_torque_equilibria_vs_rnea():
    """Eqs. 4.26 (J1) and 4.29 (J2) with accelerations by eqs. 2.22/2.23, and the payload of
    eqs. 4.33-4.35, against RNEA on a two-body chain with a rigid payload (mass, CoG, Θ_L)."""
    rng = np.random.default_rng(20)
    m_bm, c_bm, th_bm = 341.8, np.array([1.524, 0.0, 0.395]), 166.2
    r_n = np.array([2.95, 0.0, 0.0])
    m_bu, c_bu, th_bu = 77.5, np.array([0.1465, 0.0, -0.105]), 1.47
    m_l, c_l, th_l = 1024.0, np.array([0.8, 0.0, 0.3]), 120.0
    model, j1, j2 = two_body_model(m_bm, c_bm, th_bm, r_n, m_bu, c_bu, th_bu)
    loaded = pin.Model(model)
    loaded.appendBodyToJoint(j2, pin.Inertia(m_l, c_l, np.diag([50.0, th_l, 60.0])), pin.SE3.Identity())
    d0, d1 = model.createData(), loaded.createData()
    for _ in range(30):
        phi, phi4 = rng.uniform(-0.9, 0.7), rng.uniform(-1.0, 1.5)
        dphi, dphi4, ddphi, ddphi4 = rng.normal(0, [0.5, 0.5, 3.0, 3.0])
        f2 = rng.normal(0, 2.0, 3) + [0, 0, GRAVITY]          # specific force at the K2 origin (with roll: y)
        w2y, dw2y = rng.normal(0, [0.4, 2.0])                  # chassis pitch rate / acceleration
        w2, dw2 = w2y * Y, dw2y * Y
        qf = np.concatenate([[0, 0, 0, 0, 0, 0, 1], [phi, phi4]])
        vf = np.concatenate([[0, 0, 0], w2, [dphi, dphi4]])
        af = np.concatenate([f2, dw2, [ddphi, ddphi4]])
        tq_e = pin.rnea(model, d0, qf, vf, af)[6:]
        tq_l = pin.rnea(loaded, d1, qf, vf, af)[6:]
        # hand derivation in K3 axes: K2 quantities rotated by R_y(φ)ᵀ (the IMU at the K2 origin)
        R3t, R4 = rot_y(phi).T, rot_y(phi4)
        f, w, dw = R3t @ f2, R3t @ w2, R3t @ dw2
        w3, dw3, w4, dw4 = dphi * Y, ddphi * Y, dphi4 * Y, ddphi4 * Y

        # eqs. 2.22 / 2.23 with the IMU at the K2 origin (r_2S2 = 0, r_2K3 = 0), in K3 axes
        a_bm = eq_2_22(f, w, dw, c_bm, w3, dw3, c_bm)
        a_bu = eq_2_23(f, w, dw, r_n + R4 @ c_bu, w3, dw3, w4, dw4, r_n, R4 @ c_bu)
        a_l = eq_2_23(f, w, dw, r_n + R4 @ c_l, w3, dw3, w4, dw4, r_n, R4 @ c_l)
        dphi_bm_abs = dw2y + ddphi          # ω̇ of the boom about y (φ̈_S3)
        dphi_bu_abs = dphi_bm_abs + ddphi4  # ω̇ of the tool carrier (φ̈_S4)

        def cy(r, x):
            return np.cross(r, x)[1]

        # eq. 4.26 (needed torque = −TQ_1 of the thesis): parts on J2 act with lever r_N + R r_cog
        tq1 = (m_bm * cy(c_bm, a_bm) + th_bm * dphi_bm_abs
               + m_bu * cy(r_n + R4 @ c_bu, a_bu) + m_l * cy(r_n + R4 @ c_l, a_l) + (th_bu + th_l) * dphi_bu_abs)
        # eq. 4.29
        tq2 = m_bu * cy(R4 @ c_bu, a_bu) + m_l * cy(R4 @ c_l, a_l) + (th_bu + th_l) * dphi_bu_abs
        np.testing.assert_allclose([tq1, tq2], tq_l, rtol=1e-10, atol=1e-8)
        # empty chain: the same without the payload terms
        tq1_e = m_bm * cy(c_bm, a_bm) + th_bm * dphi_bm_abs + m_bu * cy(r_n + R4 @ c_bu, a_bu) + th_bu * dphi_bu_abs
        np.testing.assert_allclose([tq1_e, m_bu * cy(R4 @ c_bu, a_bu) + th_bu * dphi_bu_abs], tq_e, rtol=1e-10, atol=1e-8)
        # eqs. 4.33-4.35: m_L = TQ_num / TQ_denum (sign of the package's torques)
        num = (tq_l[0] - tq_l[1]) - m_bm * cy(c_bm, a_bm) - m_bu * cy(r_n, a_bu) - th_bm * dphi_bm_abs
        den = cy(r_n, a_l)
        assert num / den == pytest.approx(m_l, rel=1e-10)
        # eq. 4.42: the same from the model torques of the empty chain
        assert ((tq_l[0] - tq_e[0]) - (tq_l[1] - tq_e[1])) / den == pytest.approx(m_l, rel=1e-10)


# ---------------------------------------------------------------- MuJoCo vs Pinocchio
def urdf_root_link(path) -> str:
    """The URDF's root link (the chassis): the link that is no joint's child."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    children = {j.find("child").get("link") for j in root.iter("joint")}
    (name,) = [lk.get("name") for lk in root.iter("link") if lk.get("name") not in children]
    return name


def test_rnea_matches_mujoco_inverse_dynamics(lm):
    """The open-chain URDF tree in MuJoCo (own parser, free joint on the chassis, mj_inverse)
    gives the same joint forces as Pinocchio's RNEA for random q, v, a and base motions: 1e-6."""
    mujoco = pytest.importorskip("mujoco")
    spec = mujoco.MjSpec.from_file(str(lm.spec.urdf_path))
    spec.compiler.fusestatic = False
    spec.body(urdf_root_link(lm.spec.urdf_path)).add_freejoint()
    mj = spec.compile()
    mj.opt.gravity[:] = 0.0
    mj.dof_damping[:] = 0.0
    mj.dof_armature[:] = 0.0
    mj.dof_frictionloss[:] = 0.0
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT  # no joint limits, no contacts
    md = mujoco.MjData(mj)
    m = pin.Model(lm.model_ff)
    m.gravity.setZero()
    dp = m.createData()
    names = [m.names[i] for i in range(2, m.njoints)]
    mj_q = [mj.jnt_qposadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names]
    mj_v = [mj.jnt_dofadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names]
    pin_v = [m.joints[m.getJointId(n)].idx_v for n in names]
    pin_q = [m.joints[m.getJointId(n)].idx_q for n in names]
    rng = np.random.default_rng(30)
    for _ in range(20):
        qf = np.zeros(m.nq)
        quat = pin.Quaternion(*rng.normal(size=4)).normalized()
        qf[3:7] = quat.coeffs()
        qf[:3] = rng.normal(size=3)
        for i in pin_q:  # open chain: any joint values (strokes inside their range below)
            qf[i] = rng.uniform(-1.0, 1.0)
        for c in lm.spec.cylinders:
            qf[m.joints[m.getJointId(c.joint)].idx_q] = rng.uniform(c.stroke_min, c.stroke_max)
        vf = rng.normal(0, 0.5, m.nv)
        vf[:3] = 0.0        # zero base linear velocity: spatial = classical base acceleration
        af = rng.normal(0, 2.0, m.nv)
        tau = pin.rnea(m, dp, qf, vf, af)
        R = quat.toRotationMatrix()
        md.qpos[:3] = qf[:3]
        md.qpos[3:7] = [quat.w, quat.x, quat.y, quat.z]
        md.qvel[:6] = np.concatenate([R @ vf[:3], vf[3:6]])
        md.qacc[:6] = np.concatenate([R @ af[:3], af[3:6]])   # world linear, local angular
        for iq, ivm, ip, ivp in zip(mj_q, mj_v, pin_q, pin_v, strict=True):
            md.qpos[iq] = qf[ip]
            md.qvel[ivm] = vf[ivp]
            md.qacc[ivm] = af[ivp]
        mujoco.mj_inverse(mj, md)
        t_mj = np.array([md.qfrc_inverse[i] for i in mj_v])
        t_pin = tau[pin_v]
        np.testing.assert_allclose(t_mj, t_pin, rtol=1e-6, atol=1e-6 * np.abs(t_pin).max())


# ---------------------------------------------------------------- closed-chain model torques
def test_model_torques_power_balance(lm):
    """Chassis at rest: TQ_model · q̇_ind = d/dt (kinetic + potential energy) of the closed chain
    (finite differences of Pinocchio's energies along a trajectory): the velocity-product and
    inertial terms of the closed chain are right."""
    rng = np.random.default_rng(40)
    h = 1e-4
    model = pin.Model(lm.model)
    model.gravity.linear = np.array([0.0, 0.0, -GRAVITY])
    md = model.createData()
    for _ in range(5):
        phi0, phi40, _q = random_pose(lm, rng)
        qd, qdd = rng.normal(0, 0.4, 2), rng.normal(0, 2.0, 2)

        def energy(t, phi0=phi0, phi40=phi40, qd=qd, qdd=qdd):
            x = np.array([phi0, phi40]) + qd * t + 0.5 * qdd * t * t
            q = lm.solve(*x, check_limits=False)
            v, _a = lm.motion(q, qd + qdd * t, qdd)
            ke = pin.computeKineticEnergy(model, md, q, v)
            pe = pin.computePotentialEnergy(model, md, q)
            return ke + pe

        de = (energy(h) - energy(-h)) / (2 * h)
        q = lm.solve(phi0, phi40, check_limits=False)
        tq = model_torques(lm, q, qd, qdd, rest_base_motion())
        assert np.dot(tq, qd) == pytest.approx(de, rel=1e-5, abs=1e-3)


def direct_static_balance(lm, q, cylinder_forces, gravity=0.0):
    """Joint torques at J1 and J2 that hold the linkage still, by a free-body force balance.

    Every moving body of the open tree gets its planar equilibrium (forces in x and z, moment
    about y) with the pin forces as unknowns: a revolute joint passes a force (2 unknowns; J1
    and J2 also a torque about their axis), a cylinder's prismatic joint the given cylinder force
    along its axis plus an unknown normal force and moment, a loop closure a pin force (2
    unknowns, opposite on its two frames). Gravity acts at each body's CoG. The square linear
    system is solved directly: no Jacobians, no reduction, no virtual work.
    """
    m, d = lm.model, lm.data
    pin.forwardKinematics(m, d, q)
    pin.updateFramePlacements(m, d)
    pin.computeJointJacobians(m, d, q)
    cyl_joint = {m.getJointId(c.joint): (c.function, len(lm.spec.cylinders_of(c.function))) for c in lm.spec.cylinders}
    ind = {m.getJointId(lm.spec.j1): 0, m.getJointId(lm.spec.j2): 1}
    nb = m.njoints - 1                                  # body i ↔ joint i (1..nb); 0 = chassis (ground)
    cols: list[tuple] = []                              # (kind, joint or closure, component)
    for j in range(1, m.njoints):
        cols += [("f", j, 0), ("f", j, 1)]
        if j in ind:
            cols.append(("tau", j, 0))
    for k in range(len(lm.spec.closures)):
        cols += [("lam", k, 0), ("lam", k, 1)]
    col = {c: i for i, c in enumerate(cols)}
    A = np.zeros((3 * nb, len(cols)))
    b = np.zeros(3 * nb)

    def add_force(body, point, fvec, column=None):
        """Force fvec (x, z) at a world point on a body: as an unknown's column or a known term."""
        if body == 0:
            return
        r = 3 * (body - 1)
        terms = np.array([fvec[0], fvec[1], point[2] * fvec[0] - point[0] * fvec[1]])
        if column is None:
            b[r:r + 3] -= terms
        else:
            A[r:r + 3, column] += terms

    def add_moment(body, my, column=None):
        if body == 0:
            return
        if column is None:
            b[3 * (body - 1) + 2] -= my
        else:
            A[3 * (body - 1) + 2, column] += my

    for j in range(1, m.njoints):
        parent, o = m.parents[j], d.oMi[j].translation
        Jl = np.asarray(pin.getJointJacobian(m, d, j, LOCAL))[:, m.joints[j].idx_v]
        lin, ang = d.oMi[j].rotation @ Jl[:3], d.oMi[j].rotation @ Jl[3:]
        if np.linalg.norm(lin) > 0.5:                   # prismatic: axis u, normal n in the plane
            u = np.array([lin[0], lin[2]])
            n = np.array([-u[1], u[0]])
            for body, sign in ((j, 1.0), (parent, -1.0)):
                add_force(body, o, sign * n, col[("f", j, 0)])
                add_moment(body, sign, col[("f", j, 1)])
                if j in cyl_joint:
                    fn, ncyl = cyl_joint[j]
                    add_force(body, o, sign * cylinder_forces.get(fn, 0.0) / ncyl * u)
        else:                                           # revolute about ±y
            assert abs(abs(ang[1]) - 1.0) < 1e-9
            for body, sign in ((j, 1.0), (parent, -1.0)):
                add_force(body, o, sign * np.array([1.0, 0.0]), col[("f", j, 0)])
                add_force(body, o, sign * np.array([0.0, 1.0]), col[("f", j, 1)])
                if j in ind:
                    add_moment(body, sign * ang[1], col[("tau", j, 0)])
        inert = m.inertias[j]
        c = d.oMi[j].act(inert.lever)
        add_force(j, c, np.array([0.0, -inert.mass * gravity]))
    for k, cl in enumerate(lm.spec.closures):
        for frame, sign in ((cl.frame_a, 1.0), (cl.frame_b, -1.0)):
            fid = m.getFrameId(frame)
            body, pt = m.frames[fid].parentJoint, d.oMf[fid].translation
            add_force(body, pt, sign * np.array([1.0, 0.0]), col[("lam", k, 0)])
            add_force(body, pt, sign * np.array([0.0, 1.0]), col[("lam", k, 1)])
    assert A.shape[0] == A.shape[1], "the free-body system of a mobility-2 linkage is square"
    x = np.linalg.solve(A, b)
    return np.array([x[col[("tau", j, 0)]] for j in sorted(ind, key=ind.get)])


def test_virtual_work_torques_match_direct_force_balance(lm):
    """The static model's torques by virtual work (LoaderModel.cylinder_torques: Sᵀ of the cylinder
    forces) and the gravity torques (Sᵀ·RNEA at rest) against a direct free-body force balance of
    every body of the closed linkage (:func:`direct_static_balance`): 1e-8 relative."""
    rng = np.random.default_rng(42)
    for _ in range(15):
        _phi, _phi4, q = random_pose(lm, rng)
        forces = {fn: rng.uniform(-2e5, 2e5) for fn in lm.functions}
        for one in [dict(forces)] + [{fn: f} for fn, f in forces.items()]:
            held = direct_static_balance(lm, q, one)           # the joints hold against the cylinders
            tq = np.array(lm.cylinder_torques(q, one))
            np.testing.assert_allclose(-held, tq, rtol=1e-8, atol=1e-8 * np.abs(tq).max())
        need = direct_static_balance(lm, q, {}, gravity=GRAVITY)  # the joints hold the linkage up
        tq_g = np.array(lm.reduce(q, lm.joint_torques(q)))
        np.testing.assert_allclose(need, tq_g, rtol=1e-8, atol=1e-8 * np.abs(tq_g).max())
        # and together: the cylinder forces of the static equilibrium leave nothing for the joints
        phi, phi4 = q[lm.independent[0]], q[lm.independent[1]]
        eq = lm.static_equilibrium(phi, phi4)
        rest = direct_static_balance(lm, q, eq, gravity=GRAVITY)
        assert np.all(np.abs(rest) < 1e-6 * np.abs(tq_g).max())


def test_model_torques_batch_equals_per_sample_and_flags(lm):
    rng = np.random.default_rng(41)
    poses = [random_pose(lm, rng)[:2] for _ in range(6)]
    phi, phi4 = np.array(poses).T
    qd, qdd = rng.normal(0, 0.3, (2, 6)), rng.normal(0, 1.5, (2, 6))
    base = BaseMotion(rng.normal(size=(6, 3)) + [0, 0, GRAVITY], rng.normal(0, 0.3, (6, 3)), rng.normal(size=(6, 3)))
    base.specific_force[4, 0] = np.nan
    phi = phi.copy()
    phi[5] = np.nan
    t1, t2, fl = model_torques_batch(lm, phi, phi4, qd[0], qd[1], qdd[0], qdd[1], base)
    for i in range(4):
        q = lm.solve(phi[i], phi4[i])
        np.testing.assert_allclose([t1[i], t2[i]], model_torques(lm, q, qd[:, i], qdd[:, i], base[i]), rtol=1e-12)
    assert fl[4] == SampleFlag.IMU_FAULT and np.isnan(t1[4])
    assert fl[5] == SampleFlag.POSITION_UNKNOWN and np.isnan(t2[5])
    assert np.all(fl[:4] == 0)


# ---------------------------------------------------------------- reduced model (4.6.1)
def test_reduced_model_equals_full_model_at_rest(lm):
    """At rest, under any static specific force (level, slope, roll), the reduced model with its
    parameters from the same pose gives the full model's TQ1 − TQ2 (1e-9); with parameters from
    the mid pose it stays within the merged-CoG accuracy (m_Sum g × a few cm) over all poses."""
    rng = np.random.default_rng(50)
    chain = ChainGeometry.from_loader(lm)
    rd_mid = ReducedDynamics.from_loader(lm)
    worst = 0.0
    for _ in range(30):
        phi, phi4, q = random_pose(lm, rng)
        g = rot_y(rng.uniform(-0.3, 0.3)).T @ [rng.uniform(-2, 2), rng.uniform(-2, 2), GRAVITY]
        base = BaseMotion(g, np.zeros(3), np.zeros(3))
        t1, t2 = model_torques(lm, q, (0, 0), (0, 0), base)
        boom = boom_motion_from_base(chain, base, phi, 0.0, 0.0)
        rd = ReducedDynamics.from_loader(lm, phi, phi4)
        assert rd.torque_difference(boom) == pytest.approx(t1 - t2, rel=1e-9, abs=1e-6)
        worst = max(worst, abs(rd_mid.torque_difference(boom) - (t1 - t2)))
    print(f"\nreduced (mid-pose parameters) vs full at rest: worst |Δ(TQ1−TQ2)| = {worst:.1f} N m")
    assert worst < rd_mid.m_sum * GRAVITY * 0.05


def test_reduced_dynamics_record_round_trip(lm):
    rd = ReducedDynamics.from_loader(lm)
    assert rd.m_sum == pytest.approx(lm.m_sum)
    back = ReducedDynamics.from_dict(rd.to_dict())
    assert (back.m_sum, back.theta_sum) == (rd.m_sum, rd.theta_sum)
    assert np.array_equal(back.r_cog_sum_k3, rd.r_cog_sum_k3) and np.array_equal(back.r_n_k3, rd.r_n_k3)
    with pytest.raises(ValueError, match="keys"):
        ReducedDynamics.from_dict({"m_sum": 1.0})
    with pytest.raises(ValueError, match="m_sum > 0"):
        ReducedDynamics(-1.0, [1, 0, 0], 1.0, [2, 0, 0])


def test_reduced_dynamics_thesis_values(ref):
    """Thesis checks (A.13) on the reference loader: m_Sum = 541.5 kg, merged CoG near
    [1.7508, 0, 0.3005] m."""
    rd = ReducedDynamics.from_loader(ref)
    assert rd.m_sum == pytest.approx(541.5, abs=0.5)
    np.testing.assert_allclose(rd.r_cog_sum_k3, [1.7508, 0.0, 0.3005], atol=0.05)


def test_inertia_effect_of_the_box_estimate(ref):
    """4.6.6.2: Θ_Sum (box, eq. 4.47) vs the full model's effective inertia about the merged CoG.

    Effective Θ_full = ∂[TQ1 − TQ2]/∂φ̈_BM − m_Sum |r_cogSum|² (pure boom acceleration, chassis
    still, no gravity, tool carrier fixed to the boom). The thesis finds Θ_sumReal = 259-334 kg m²
    against Θ_Sum = 340 kg m², a torque error of ≈0.12 kN m at 3 rad/s². Here Θ_full includes the
    tool carrier acting at J2 (m_BU |r_N − r_cogSum|² ≈ 150 kg m²), which eq. 4.47 leaves out with
    m_BU; without it the figure is the thesis' band."""
    lm = ref
    rd = ReducedDynamics.from_loader(lm)
    zero = BaseMotion(np.zeros(3), np.zeros(3), np.zeros(3))
    m_bu = float(lm.model.inertias[lm.model.getJointId(lm.spec.j2)].mass)
    thetas, thetas_wo_bu = [], []
    cb, cu = (lm.spec.cylinders_of(f)[0] for f in lm.functions)
    for s1 in np.linspace(cb.stroke_min + 0.02, cb.stroke_max - 0.02, 4):
        for s2 in np.linspace(cu.stroke_min + 0.02, cu.stroke_max - 0.02, 4):
            phi, phi4 = lm.angles_from_strokes(s1, s2)
            q = lm.solve(phi, phi4)
            r = lm.reduced_model(phi, phi4).r_cog_sum
            t1, t2 = model_torques(lm, q, (0, 0), (1.0, 0.0), zero)
            th = (t1 - t2) - rd.m_sum * (r[0] ** 2 + r[2] ** 2)
            thetas.append(th)
            thetas_wo_bu.append(th - m_bu * float(np.sum((rd.r_n_k3 - r) ** 2)))
    thetas, thetas_wo_bu = np.array(thetas), np.array(thetas_wo_bu)
    err = 3.0 * np.mean(np.abs(rd.theta_sum - thetas))
    err_wo = 3.0 * np.mean(np.abs(rd.theta_sum - thetas_wo_bu))
    print(f"\nΘ_full effective: {thetas.min():.1f} … {thetas.max():.1f} kg m² (mean {thetas.mean():.1f}); "
          f"without the tool carrier at J2: {thetas_wo_bu.min():.1f} … {thetas_wo_bu.max():.1f} "
          f"(mean {thetas_wo_bu.mean():.1f}; thesis 259 … 334, mean 296); Θ_Sum = {rd.theta_sum:.1f} kg m²; "
          f"mean torque error at 3 rad/s²: {err / 1e3:.3f} kN m with, {err_wo / 1e3:.3f} kN m without the "
          f"tool carrier (thesis ≈0.12 kN m)")
    assert np.all(thetas > 0)
    assert 0.01e3 < err < 0.6e3 and 0.01e3 < err_wo < 0.6e3     # same order as the thesis' 0.12 kN m
    assert 200.0 < thetas_wo_bu.mean() < 400.0
