"""Tests of dynweisys.position (thesis chapter 3, 2.6, A.5).

Exact IMU signals are generated independently of the estimator with Pinocchio on the free-flyer
model of the reference loader (the chassis is the free-flyer root): for a state (q, v, a) each IMU
frame's classical acceleration minus gravity, its angular velocity and angular acceleration, all in
the IMU frame (LOCAL), which is the sensor frame of the URDF (rpy pitch = -mount angle).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from dynweisys.flags import SampleFlag
from dynweisys.machine import machine_urdfs, read_machine_spec, reference_urdf
from dynweisys.model import LoaderModel
from dynweisys.position import (
    DEFAULT_OBSERVER_GAIN,
    ImuCorrection,
    PositionDetector,
    PositionStatus,
    continuous_angle,
    direction_angle,
    loader_geometry,
    luenberger_filter,
    mount_angle_from_gravity,
    observer_step,
    rot_y,
    signed_angle_xz,
    start_angle_from_limits,
    tilt_angle,
    transfer_acceleration,
    transfer_across_joint,
)

G = 9.80665
DT = 0.01
PARTS = {"S2": "chassis", "S3": "boom", "S4": "tool_carrier"}


# ------------------------------------------------------------------------------------------------
# independent exact-signal generator (Pinocchio, free-flyer chassis)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lm():
    return LoaderModel()


@pytest.fixture(scope="module")
def geom(lm):
    return loader_geometry(lm)


class Plant:
    """Free-flyer loader for exact IMU signals."""

    def __init__(self, lm):
        self.m = lm.model_ff
        self.d = self.m.createData()
        self.spec = lm.spec
        self.fid = {s.name: self.m.getFrameId(s.frame) for s in lm.spec.imus}
        j1, j2 = self.m.getJointId(lm.spec.j1), self.m.getJointId(lm.spec.j2)
        self.iq = (self.m.joints[j1].idx_q, self.m.joints[j2].idx_q)
        self.iv = (self.m.joints[j1].idx_v, self.m.joints[j2].idx_v)

    def state(self, base_R, base_p, base_v_lin, base_w, base_a_lin, base_dw, phi, dphi, ddphi):
        """q, v, a with the base twist given in base axes (Pinocchio's free-flyer convention)."""
        q = pin.neutral(self.m)
        q[:3] = base_p
        q[3:7] = pin.Quaternion(base_R).coeffs()
        v = np.zeros(self.m.nv)
        a = np.zeros(self.m.nv)
        v[:3], v[3:6], a[:3], a[3:6] = base_v_lin, base_w, base_a_lin, base_dw
        for k in range(2):
            q[self.iq[k]], v[self.iv[k]], a[self.iv[k]] = phi[k], dphi[k], ddphi[k]
        return q, v, a

    def signals(self, q, v, a):
        """name -> (specific force, angular velocity, angular acceleration), sensor axes."""
        pin.forwardKinematics(self.m, self.d, q, v, a)
        pin.updateFramePlacements(self.m, self.d)
        out = {}
        for name, fid in self.fid.items():
            R = self.d.oMf[fid].rotation
            acc = pin.getFrameClassicalAcceleration(self.m, self.d, fid, pin.LOCAL).linear
            f = acc + R.T @ np.array([0.0, 0.0, G])  # a - g, g = (0, 0, -G) in K1
            w = pin.getFrameVelocity(self.m, self.d, fid, pin.LOCAL).angular
            dw = pin.getFrameAcceleration(self.m, self.d, fid, pin.LOCAL).angular
            out[name] = (f.copy(), w.copy(), dw.copy())
        return out

    def position(self, q, name):
        pin.framesForwardKinematics(self.m, self.d, q)
        return self.d.oMf[self.fid[name]].translation.copy(), self.d.oMf[self.fid[name]].rotation.copy()


@pytest.fixture(scope="module")
def plant(lm):
    return Plant(lm)


def planar_trajectory(t):
    """Chassis surge, bounce and pitch (on a slope) and a moving boom and tool carrier.

    Returns per time: base pose (R, p), its world velocity/acceleration, pitch rate/acc, and the
    joint angles with their derivatives - all analytic.
    """
    w1, w2, w3, wb, w4 = 0.7, 2 * math.pi * 1.5, 2 * math.pi * 0.8, 0.8, 1.1
    x, dx, ddx = 0.5 * np.sin(w1 * t), 0.5 * w1 * np.cos(w1 * t), -0.5 * w1**2 * np.sin(w1 * t)
    z, dz, ddz = 0.02 * np.sin(w2 * t), 0.02 * w2 * np.cos(w2 * t), -0.02 * w2**2 * np.sin(w2 * t)
    th = 0.05 + 0.04 * np.sin(w3 * t)
    dth, ddth = 0.04 * w3 * np.cos(w3 * t), -0.04 * w3**2 * np.sin(w3 * t)
    pb = -0.3 - 0.4 * np.sin(wb * t)
    dpb, ddpb = -0.4 * wb * np.cos(wb * t), 0.4 * wb**2 * np.sin(wb * t)
    p4 = 0.3 * np.sin(w4 * t)
    dp4, ddp4 = 0.3 * w4 * np.cos(w4 * t), -0.3 * w4**2 * np.sin(w4 * t)
    return dict(p=np.stack([x, 0 * t, z], -1), dp=np.stack([dx, 0 * t, dz], -1),
                ddp=np.stack([ddx, 0 * t, ddz], -1), th=th, dth=dth, ddth=ddth,
                phi=np.stack([pb, p4], -1), dphi=np.stack([dpb, dp4], -1),
                ddphi=np.stack([ddpb, ddp4], -1))


def planar_state(plant, tr, k):
    R = rot_y(tr["th"][k])
    w = np.array([0.0, tr["dth"][k], 0.0])
    v_lin = R.T @ tr["dp"][k]
    a_lin = R.T @ tr["ddp"][k] - np.cross(w, v_lin)  # classical base acceleration = R^T p''
    return plant.state(R, tr["p"][k], v_lin, w, a_lin, np.array([0.0, tr["ddth"][k], 0.0]),
                       tr["phi"][k], tr["dphi"][k], tr["ddphi"][k])


def make_recording(plant, spec, n, thesis_axes=True, t0=0.0):
    """Exact recording of the planar trajectory with the channels of the thesis' IMUs."""
    t = t0 + np.arange(n) * DT
    tr = planar_trajectory(t)
    rec = {"t": t}
    for s in spec.imus:
        for ax in ("ax", "ay", "az", "gx", "gy", "gz", "dgx", "dgy", "dgz"):
            rec[f"{s.name.lower()}_{ax}"] = np.zeros(n)
    for k in range(n):
        sig = plant.signals(*planar_state(plant, tr, k))
        for name, (f, w, dw) in sig.items():
            p = name.lower()
            for i, c in enumerate("xyz"):
                rec[f"{p}_a{c}"][k], rec[f"{p}_g{c}"][k], rec[f"{p}_dg{c}"][k] = f[i], w[i], dw[i]
    if thesis_axes:
        axes = {s.name.lower(): set(s.axes) | {"dgy"} for s in spec.imus}
        rec = {k: v for k, v in rec.items() if k == "t" or k.split("_", 1)[1] in axes[k.split("_")[0]]}
    return rec, tr


# ------------------------------------------------------------------------------------------------
# the generator itself (finite differences) and the 2.6.5 rate relations
# ------------------------------------------------------------------------------------------------
def test_generator_matches_finite_differences(plant):
    """Pinocchio's specific force of an IMU equals the second difference of its world position."""
    h = 1e-4
    tk = np.array([0.37 - h, 0.37, 0.37 + h])
    tr = planar_trajectory(tk)
    pos = []
    for k in range(3):
        q, _, _ = planar_state(plant, tr, k)
        pos.append(plant.position(q, "S4"))
    acc_world = (pos[2][0] - 2 * pos[1][0] + pos[0][0]) / h**2
    R = pos[1][1]
    f_fd = R.T @ (acc_world + np.array([0.0, 0.0, G]))
    f_pin = plant.signals(*planar_state(plant, tr, 1))["S4"][0]
    np.testing.assert_allclose(f_pin, f_fd, atol=2e-5)  # FD truncation O(h^2), rounding O(eps/h^2)


def test_relative_rates_are_gyro_differences_with_roll_and_yaw(plant):
    """2.6.5: φ̇_BM = ω_S3,y − ω_S2,y and φ̈_BM = ω̇_S3,y − ω̇_S2,y hold for any chassis motion."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        R = pin.rpy.rpyToMatrix(*rng.uniform(-0.3, 0.3, 3))
        q, v, a = plant.state(R, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
                              rng.normal(size=3) * 3, rng.normal(size=3) * 2,
                              [-0.2, 0.4], rng.normal(size=2), rng.normal(size=2) * 2)
        sig = plant.signals(q, v, a)
        assert sig["S3"][1][1] - sig["S2"][1][1] == pytest.approx(v[plant.iv[0]], abs=1e-12)
        assert sig["S3"][2][1] - sig["S2"][2][1] == pytest.approx(a[plant.iv[0]], abs=1e-12)
        assert sig["S4"][1][1] - sig["S3"][1][1] == pytest.approx(v[plant.iv[1]], abs=1e-12)
        assert sig["S4"][2][1] - sig["S3"][2][1] == pytest.approx(a[plant.iv[1]], abs=1e-12)


# ------------------------------------------------------------------------------------------------
# pure kinematics
# ------------------------------------------------------------------------------------------------
def test_rot_y_convention_matches_pinocchio(lm):
    phi = -0.4  # boom up
    np.testing.assert_allclose(rot_y(phi), [[math.cos(phi), 0, math.sin(phi)], [0, 1, 0],
                                            [-math.sin(phi), 0, math.cos(phi)]], atol=0)
    q = lm.solve(phi, 0.1)
    np.testing.assert_allclose(lm.frame_placement(q, "boom").rotation, rot_y(phi), atol=1e-12)
    assert (rot_y(phi) @ [1.0, 0, 0])[2] > 0  # negative angle lifts +x: boom up is negative
    assert rot_y(np.array([0.1, 0.2])).shape == (2, 3, 3)


def test_transfer_acceleration_against_finite_differences():
    """Eq. 2.20 vs the second difference of r(t) = Rot(axis, θ(t)) r0 with a fixed axis."""
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    th0, w0, al = 0.2, 1.3, -2.1
    r_s, r_p = np.array([0.4, -0.2, 0.1]), np.array([-1.1, 0.6, 2.0])

    def pos(t, r0):
        return pin.exp3(axis * (th0 + w0 * t + 0.5 * al * t**2)) @ r0

    h, t = 1e-4, 0.3
    acc = {k: (pos(t + h, r) - 2 * pos(t, r) + pos(t - h, r)) / h**2 for k, r in (("s", r_s), ("p", r_p))}
    R = pin.exp3(axis * (th0 + w0 * t + 0.5 * al * t**2))
    w, dw = axis * (w0 + al * t), axis * al
    got = transfer_acceleration(acc["s"], w, dw, R @ r_s, R @ r_p)
    np.testing.assert_allclose(got, acc["p"], atol=1e-5)


def test_transfer_across_joint_equals_vector_formula():
    """The scalar implementation equals eq. 3.1/2.24 written with np.cross (random inputs)."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        a_s, w, dw, r_s, r_j, r_t = rng.normal(size=(6, 3))
        phi, dphi, ddphi = rng.normal(size=3)
        c = rot_y(phi) @ r_t
        d = r_j + c - r_s
        wr, dwr = np.array([0, dphi, 0.0]), np.array([0, ddphi, 0.0])
        ref = (a_s + np.cross(w, np.cross(w, d)) + np.cross(dw, d) + 2 * np.cross(w, np.cross(wr, c))
               + np.cross(wr, np.cross(wr, c)) + np.cross(dwr, c))
        got = transfer_across_joint(a_s, w, dw, r_s, r_j, phi, dphi, ddphi, r_t)
        np.testing.assert_allclose(got, ref, atol=1e-12)
    # with r_joint = r_s = 0 and no rotation it is eq. 2.20 on the child point
    np.testing.assert_allclose(
        transfer_across_joint(a_s, w, dw, np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0, r_t),
        transfer_acceleration(a_s, w, dw, np.zeros(3), r_t), atol=1e-12)


def test_eq_3_2_atan2_equals_arccos_form():
    """Eq. 3.2 as written (−sign(cross_y)·arccos) and the atan2 form agree on random vectors."""
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(200, 3)), rng.normal(size=(200, 3))
    a[:, 1] = b[:, 1] = 0.0
    cross_y = np.cross(a, b)[:, 1]
    ref = -np.sign(cross_y) * np.arccos(np.sum(a * b, 1) / np.linalg.norm(a, axis=1)
                                        / np.linalg.norm(b, axis=1))
    np.testing.assert_allclose(signed_angle_xz(a, b), ref, atol=1e-9)
    # and it is the rotation: a_parent = R_y(φ) a_child
    phi = rng.uniform(-3, 3, 50)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(signed_angle_xz(np.einsum("nij,nj->ni", rot_y(phi), v), v), phi, atol=1e-12)


def _transfer_bm(sig, geom, phi, dphi, ddphi, full=True):
    c = ImuCorrection(geom.imus["chassis"].mount_angle)
    b = ImuCorrection(geom.imus["boom"].mount_angle)
    f2, w2, dw2 = c.specific_force(sig["S2"][0]), c.rate(sig["S2"][1]), c.rotate(sig["S2"][2])
    if not full:
        w2, dw2 = w2 * [0, 1, 0], dw2 * [0, 1, 0]
    a = transfer_across_joint(f2, w2, dw2, geom.imus["chassis"].position, np.zeros(3), phi, dphi,
                              ddphi, geom.imus["boom"].position)
    return a, b.specific_force(sig["S3"][0])


def _transfer_4(sig, geom, phi, dphi, ddphi, full=True):
    b = ImuCorrection(geom.imus["boom"].mount_angle)
    t = ImuCorrection(geom.imus["tool_carrier"].mount_angle)
    f3, w3, dw3 = b.specific_force(sig["S3"][0]), b.rate(sig["S3"][1]), b.rotate(sig["S3"][2])
    if not full:
        w3, dw3 = w3 * [0, 1, 0], dw3 * [0, 1, 0]
    a = transfer_across_joint(f3, w3, dw3, geom.imus["boom"].position, geom.r_j2, phi, dphi,
                              ddphi, geom.imus["tool_carrier"].position)
    return a, t.specific_force(sig["S4"][0])


def _random_3d_state(plant, rng):
    R = pin.rpy.rpyToMatrix(*rng.uniform(-0.35, 0.35, 3))  # roll, pitch, yaw
    phi = np.array([rng.uniform(-0.9, 0.6), rng.uniform(-1.2, 1.9)])
    return plant.state(R, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) * 0.5,
                       rng.normal(size=3) * 2.0, rng.normal(size=3) * 1.0, phi,
                       rng.normal(size=2) * 0.5, rng.normal(size=2) * 1.0), phi


def test_eq_3_1_and_2_24_exact_for_3d_chassis_motion_with_all_rates(plant, geom):
    """With all three rates and angular accelerations, eqs. 3.1/2.24 + 3.2 give the true angles
    to 1e-9 rad under pitch, roll, yaw, bounce and surge (random states, seeded)."""
    rng = np.random.default_rng(3)
    for _ in range(8):
        (q, v, a), phi = _random_3d_state(plant, rng)
        sig = plant.signals(q, v, a)
        dphi, ddphi = v[list(plant.iv)], a[list(plant.iv)]
        a_p, a_c = _transfer_bm(sig, geom, phi[0], dphi[0], ddphi[0])
        assert abs(signed_angle_xz(a_p, a_c) - phi[0]) < 1e-9
        # the whole vector matches, y included (the transfer is exact, not just its direction)
        np.testing.assert_allclose(rot_y(phi[0]).T @ a_p, a_c, atol=1e-9)
        a_p, a_c = _transfer_4(sig, geom, phi[1], dphi[1], ddphi[1])
        assert abs(signed_angle_xz(a_p, a_c) - phi[1]) < 1e-9
        np.testing.assert_allclose(rot_y(phi[1]).T @ a_p, a_c, atol=1e-9)


def test_y_rates_only_exact_for_planar_motion(plant, geom):
    """The thesis' IMUs (y rates only) are exact when the chassis moves in the x-z plane."""
    tr = planar_trajectory(np.linspace(0.0, 5.0, 7))
    for k in range(7):
        q, v, a = planar_state(plant, tr, k)
        sig = plant.signals(q, v, a)
        a_p, a_c = _transfer_bm(sig, geom, tr["phi"][k, 0], tr["dphi"][k, 0], tr["ddphi"][k, 0], full=False)
        assert abs(signed_angle_xz(a_p, a_c) - tr["phi"][k, 0]) < 1e-9
        a_p, a_c = _transfer_4(sig, geom, tr["phi"][k, 1], tr["dphi"][k, 1], tr["ddphi"][k, 1], full=False)
        assert abs(signed_angle_xz(a_p, a_c) - tr["phi"][k, 1]) < 1e-9


def test_y_rates_only_error_bounded_under_roll_and_yaw(plant, geom):
    """With roll/yaw rates but only y measured, the angle error is real but bounded by
    asin(|Δ_xz| / |a_xz|), Δ = the omitted terms (full minus y-only transfer)."""
    rng = np.random.default_rng(5)
    errs = []
    for _ in range(8):
        (q, v, a), phi = _random_3d_state(plant, rng)
        sig = plant.signals(q, v, a)
        dphi, ddphi = v[list(plant.iv)], a[list(plant.iv)]
        full, a_c = _transfer_bm(sig, geom, phi[0], dphi[0], ddphi[0])
        part, _ = _transfer_bm(sig, geom, phi[0], dphi[0], ddphi[0], full=False)
        err = abs(signed_angle_xz(part, a_c) - phi[0])
        d = (full - part)[[0, 2]]
        bound = math.asin(min(1.0, np.linalg.norm(d) / np.linalg.norm(full[[0, 2]])))
        assert err <= bound + 1e-12
        errs.append(err)
    assert max(errs) > 1e-4  # the omission matters at these rates (|ω_xz| ~ 0.5 rad/s)


def test_continuous_angle_and_start_angle(geom):
    lo, hi = geom.limits_bm
    s = start_angle_from_limits(lo, hi)
    assert s < lo and s + 2 * math.pi > hi
    assert s == pytest.approx(lo - 0.5 * (2 * math.pi - (hi - lo)))
    x = np.linspace(-10, 10, 101)
    y = continuous_angle(x, s)
    assert np.all((y >= s) & (y < s + 2 * math.pi))
    np.testing.assert_allclose(np.cos(y), np.cos(x), atol=1e-12)
    np.testing.assert_allclose(np.sin(y), np.sin(x), atol=1e-12)
    # an angle just beyond +π stays continuous when the start is below -π (3.4, fig. 3.2)
    assert continuous_angle(-math.pi + 0.01, -3.5) == pytest.approx(-math.pi + 0.01)
    assert continuous_angle(-3.6, -3.5) == pytest.approx(-3.6 + 2 * math.pi)
    assert np.isnan(continuous_angle(np.nan, s))
    with pytest.raises(ValueError, match="shorter than 2π"):
        start_angle_from_limits(-4.0, 4.0)


def test_tilt_equals_chassis_pitch_at_rest(plant, geom):
    """Eq. A.14 at standstill gives the chassis pitch (positive = nose down, R_y sense)."""
    c = ImuCorrection(geom.imus["chassis"].mount_angle)
    for pitch in (-0.2, 0.0, 0.13):
        q, v, a = plant.state(rot_y(pitch), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                              np.zeros(3), [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
        f = c.specific_force(plant.signals(q, v, a)["S2"][0])
        assert tilt_angle(f) == pytest.approx(pitch, abs=1e-12)
        assert direction_angle(f) == pytest.approx(math.pi / 2 + pitch, abs=1e-12)


# ------------------------------------------------------------------------------------------------
# corrections (3.5, 3.6)
# ------------------------------------------------------------------------------------------------
def test_mounting_and_output_correction_removed():
    """A known mount angle plus per-axis offset and scale error are undone exactly."""
    rng = np.random.default_rng(11)
    corr = ImuCorrection(0.5744, offset=(0.12, -0.05, -0.31), scale=(1.04, 0.98, 0.96),
                         gyro_offset=(0.001, -0.02, 0.003))
    f_part = rng.normal(size=(20, 3)) * 5
    w_part = rng.normal(size=(20, 3))
    # what a faulty, pitched sensor reads: sensor axes, then scale error and offset
    f_sensor = f_part @ rot_y(0.5744).T  # rows: R_y(mount) @ f_part
    f_raw = f_sensor / np.asarray(corr.scale) + np.asarray(corr.offset)
    w_raw = w_part @ rot_y(0.5744).T + np.asarray(corr.gyro_offset)
    np.testing.assert_allclose(corr.specific_force(f_raw), f_part, atol=1e-12)
    np.testing.assert_allclose(corr.rate(w_raw), w_part, atol=1e-12)
    # without the correction the direction is off by the mount angle
    err = signed_angle_xz(f_raw, f_part)
    assert np.median(np.abs(err)) > 0.3


def test_mount_angle_from_gravity(plant, geom):
    """Eqs. 3.3/3.4 recover the boom IMU's Table A.4 mounting angle from a standstill reading,
    with the boom level (eq. 3.3) and at a known angle."""
    for phi_bm in (0.0, -0.5):
        q, v, a = plant.state(np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                              np.zeros(3), [phi_bm, 0.2], [0.0, 0.0], [0.0, 0.0])
        f = plant.signals(q, v, a)["S3"][0]
        assert mount_angle_from_gravity(f, part_pitch=phi_bm) == pytest.approx(0.5744, abs=1e-12)
    assert mount_angle_from_gravity(np.tile(f, (5, 1)), part_pitch=-0.5) == pytest.approx(0.5744)
    with pytest.raises(ValueError, match="non-zero specific force"):
        mount_angle_from_gravity([0.0, 1.0, 0.0])


def test_imu_correction_record_round_trip():
    c = ImuCorrection(-0.0074, (0.1, 0.0, -0.2), (1.01, 1.0, 0.99), (0.0, 0.002, 0.0))
    d = c.to_dict()
    assert d == {"mount_angle": -0.0074, "offset": [0.1, 0.0, -0.2], "scale": [1.01, 1.0, 0.99],
                 "gyro_offset": [0.0, 0.002, 0.0]}
    assert ImuCorrection.from_dict(d) == c
    assert ImuCorrection.from_dict({"mount_angle": 0.3}) == ImuCorrection(0.3)
    with pytest.raises(ValueError, match="needs 'mount_angle'"):
        ImuCorrection.from_dict({"offset": [0, 0, 0]})
    with pytest.raises(ValueError, match="unknown keys"):
        ImuCorrection.from_dict({"mount_angle": 0.0, "gain": 2})
    with pytest.raises(ValueError, match="3 finite numbers"):
        ImuCorrection(0.0, offset=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="zeros"):
        ImuCorrection(0.0, scale=(1.0, 0.0, 1.0))


# ------------------------------------------------------------------------------------------------
# observer (3.7.1)
# ------------------------------------------------------------------------------------------------
L = DEFAULT_OBSERVER_GAIN


def test_observer_gain_default_is_thesis_value():
    assert L == 2.5


def test_gyro_offset_steady_state_error_is_delta1_over_L():
    """Eq. 3.19: a gyro offset δ1 leaves φ̂ - φ_t = δ1/L in steady state."""
    d1 = math.radians(1.0)
    n = 4000  # 40 s = 100 time constants
    out = luenberger_filter(np.zeros(n), np.full(n, d1), DT, L, phi0=0.0)
    state = out[-1] + DT * d1  # the discrete state φ̂_{k+1}
    assert state == pytest.approx(d1 / L, rel=1e-9)
    assert out[-1] == pytest.approx((1 - L * DT) * d1 / L, rel=1e-9)  # corrected output
    assert out[-1] == pytest.approx(d1 / L, rel=L * DT * 1.01)  # = δ1/L up to the O(L dt) term
    # halving L doubles the error (fig. 3.9)
    out2 = luenberger_filter(np.zeros(n), np.full(n, d1), DT, L / 2, phi0=0.0)
    assert out2[-1] + DT * d1 == pytest.approx(2 * d1 / L, rel=1e-6)


def _gain_at(omega, gain=L, dt=DT):
    t = np.arange(int(60.0 / dt)) * dt + 0.0
    x = np.sin(omega * t)
    y = luenberger_filter(x, np.zeros_like(t), dt, gain, phi0=0.0)
    k = t > 20.0  # after the transient (50 time constants)
    A = np.stack([np.sin(omega * t[k]), np.cos(omega * t[k])], 1)
    c = np.linalg.lstsq(A, y[k], rcond=None)[0]
    return float(np.hypot(*c))


def test_measurement_noise_low_pass_corner_at_L():
    """Eq. 3.18: φ̂/δ2 = L/(s + L): 0 dB at low frequency, -3 dB at ω = L, -20 dB/dec above."""
    assert _gain_at(0.05 * L) == pytest.approx(1 / math.hypot(1, 0.05), rel=0.005)
    g_corner = _gain_at(L)
    assert 20 * math.log10(g_corner) == pytest.approx(-3.01, abs=0.15)
    assert _gain_at(10 * L) == pytest.approx(1 / math.hypot(1, 10), rel=0.03)
    # locate the -3 dB frequency by bisection
    lo, hi = 0.3 * L, 3 * L
    for _ in range(20):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if _gain_at(mid) > 1 / math.sqrt(2) else (lo, mid)
    assert math.sqrt(lo * hi) == pytest.approx(L, rel=0.03)  # discretisation at L dt = 0.025


def test_observer_settling_time():
    """An initial error decays as (1 - L dt)^k ≈ exp(-L t): 1 % after ln(100)/L = 1.84 s."""
    e0 = 0.1
    n = 400
    out = luenberger_filter(np.zeros(n), np.zeros(n), DT, L, phi0=e0)
    np.testing.assert_allclose(out, e0 * (1 - L * DT) ** np.arange(1, n + 1), rtol=1e-12)
    k1 = int(np.argmax(np.abs(out) < 0.01 * e0))
    assert k1 * DT == pytest.approx(math.log(100) / L, rel=0.02)


def test_luenberger_filter_started_in_the_gap_keeps_the_joints_branch():
    """The standalone filter's twin of the detector's restart test: a start ``phi0`` in the gap
    outside the range, readings of an angle in it, the short way round across the seam. Without
    a branch the estimate settles on the reading + 2π; with ``phi_start`` on the reading, and it
    never leaves [φ_start, φ_start + 2π)."""
    lo, hi = -2.0, 1.0
    start = start_angle_from_limits(lo, hi)
    phi_true, phi0 = lo + 0.83, hi + 1.0          # phi0 in the gap, above the upper limit
    n = int(6.0 / DT)                             # 15 / L
    meas = np.full(n, phi_true)
    meas[: n // 2] += 0.002 * np.sin(np.arange(n // 2))   # noise does not matter
    free = luenberger_filter(meas, np.zeros(n), DT, L, phi0=phi0)
    assert free[-1] == pytest.approx(phi_true + 2 * math.pi, abs=1e-4)   # the weakness
    out = luenberger_filter(meas, np.zeros(n), DT, L, phi0=phi0, phi_start=start)
    assert np.all((out >= start) & (out < start + 2 * math.pi))
    assert out[-1] == pytest.approx(phi_true, abs=1e-4)
    # inside the range the branch changes nothing
    inside = luenberger_filter(meas, np.zeros(n), DT, L, phi0=phi_true + 0.2, phi_start=start)
    np.testing.assert_allclose(inside, luenberger_filter(meas, np.zeros(n), DT, L, phi0=phi_true + 0.2),
                               rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="phi_start must be finite"):
        luenberger_filter(meas, np.zeros(n), DT, L, phi_start=math.nan)


def test_observer_step_coasts_on_nan_and_wraps_innovation():
    # coasting: trapezoidal integration of the rate only
    assert observer_step(1.0, 0.4, 0.6, math.nan, 0.01) == pytest.approx(1.005, abs=1e-15)
    # innovation across the ±π seam takes the short way
    out = observer_step(math.pi - 0.01, 0.0, 0.0, -math.pi + 0.01, 0.01, 2.5)
    assert out == pytest.approx(math.pi - 0.01 + 0.01 * 2.5 * 0.02)
    with pytest.raises(ValueError, match="is not finite and no phi0"):
        luenberger_filter([math.nan], [0.0], 0.01)
    with pytest.raises(ValueError, match="rate must be finite"):
        luenberger_filter([0.0], [math.nan], 0.01)


# ------------------------------------------------------------------------------------------------
# geometry from the machine description
# ------------------------------------------------------------------------------------------------
def test_loader_geometry_from_spec_and_model(lm):
    g1, g2 = loader_geometry(lm), loader_geometry(read_machine_spec(reference_urdf()))
    assert g1 == g2
    assert g1.imus["chassis"].name == "S2" and g1.imus["tool_carrier"].name == "S4"
    # Table A.4 positions and mounting angles
    assert g1.imus["chassis"].position == pytest.approx((-0.246, -0.535, -0.640))
    assert g1.imus["tool_carrier"].position == pytest.approx((0.118, -0.442, -0.030))
    assert g1.imus["boom"].mount_angle == pytest.approx(0.5744)
    assert g1.imus["tool_carrier"].mount_angle == pytest.approx(-1.0144)
    assert g1.r_j2 == pytest.approx((2.95, 0.0, 0.0))  # r_N (Table A.3 N = 2.950 m)


def test_loader_geometry_requires_three_imus(tmp_path):
    text = reference_urdf().read_text()
    text = "\n".join(ln for ln in text.splitlines() if 'imu name="S4"' not in ln)
    p = tmp_path / "no_s4.urdf"
    p.write_text(text)
    with pytest.raises(ValueError, match=r"missing on \['tool_carrier'\]"):
        loader_geometry(p)


# ------------------------------------------------------------------------------------------------
# the streaming detector
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def exact_rec(plant, lm):
    return make_recording(plant, lm.spec, 300)


def _rows(rec):
    keys = list(rec)
    return [{k: float(rec[k][i]) for k in keys} for i in range(len(rec["t"]))]


def test_detector_tracks_exact_planar_motion(lm, exact_rec):
    """Thesis IMU axes (ax az gy [gz] dgy), moving chassis (pitch, bounce, surge), moving boom and
    tool carrier: angles, rates, tilt-free strokes equal the truth."""
    rec, tr = exact_rec
    det = PositionDetector(lm, compute_strokes=False)
    out = det.run(rec)
    assert out["status"][0] == PositionStatus.RESTART  # start-up from the first measurement
    assert np.all(out["status"][1:] == 0) and np.all(out["flags"] == 0)
    # exact to 1e-9 rad over the whole run: measured angles are exact, the observer's Hermite
    # prediction with the IMUs' angular accelerations integrates the gyro without lag
    np.testing.assert_allclose(out["phi_bm"], tr["phi"][:, 0], atol=1e-9)
    np.testing.assert_allclose(out["phi_4"], tr["phi"][:, 1], atol=1e-9)
    np.testing.assert_allclose(out["phi_bu"], tr["phi"].sum(1), atol=2e-9)
    np.testing.assert_allclose(out["phi_bm_meas"], tr["phi"][:, 0], atol=1e-7)
    np.testing.assert_allclose(out["dphi_bm"], tr["dphi"][:, 0], atol=1e-12)
    np.testing.assert_allclose(out["ddphi_4"], tr["ddphi"][:, 1], atol=1e-12)
    np.testing.assert_allclose(out["omega_chassis"], tr["dth"], atol=1e-12)
    # first sample: the start-up iteration gives the exact angle (no settling from zero)
    assert abs(out["phi_bm"][0] - tr["phi"][0, 0]) < 1e-9
    assert abs(out["phi_4"][0] - tr["phi"][0, 1]) < 1e-9


def test_startup_iteration_vs_thesis_zero_start(lm, plant):
    """The thesis starts eq. 3.1 at φ = 0 (one pass): visibly off while the loader moves; the
    fixed-point start is exact."""
    rec, tr = make_recording(plant, lm.spec, 1, t0=1.3)  # fast boom and chassis motion
    s = _rows(rec)[0]
    one = PositionDetector(lm, compute_strokes=False, initial_iterations=1).update(s)
    it = PositionDetector(lm, compute_strokes=False).update(s)
    assert abs(it.phi_bm - tr["phi"][0, 0]) < 1e-9 and abs(it.phi_4 - tr["phi"][0, 1]) < 1e-9
    assert abs(one.phi_bm - tr["phi"][0, 0]) > 1e-5


def test_detector_strokes_and_stroke_velocities(lm, exact_rec):
    rec, tr = exact_rec
    sub = {k: v[:60:6] for k, v in rec.items()}
    det = PositionDetector(lm)
    out = det.run(sub)
    h = 1e-6
    for i, k in enumerate(range(0, 60, 6)):
        s_true = lm.strokes(*tr["phi"][k])
        assert out["stroke_boom"][i] == pytest.approx(s_true["boom"], abs=1e-5)
        assert out["stroke_bucket"][i] == pytest.approx(s_true["bucket"], abs=1e-5)
        # velocity vs a finite difference of the strokes along the true motion
        sp = lm.strokes(*(tr["phi"][k] + h * tr["dphi"][k]))
        sm = lm.strokes(*(tr["phi"][k] - h * tr["dphi"][k]))
        for fn in ("boom", "bucket"):
            assert out[f"stroke_velocity_{fn}"][i] == pytest.approx((sp[fn] - sm[fn]) / (2 * h), abs=1e-6)
            # the levers ∂stroke/∂(φ_BM, φ_4), by finite differences of the strokes along each angle
            for j, e in enumerate(np.eye(2)):
                d = (lm.strokes(*(tr["phi"][k] + h * e))[fn] - lm.strokes(*(tr["phi"][k] - h * e))[fn]) / (2 * h)
                assert out[f"lever_j{j + 1}_{fn}"][i] == pytest.approx(d, abs=1e-5)


def _noisy(rec, seed=2):
    rng = np.random.default_rng(seed)
    r = {k: (v + rng.normal(0, 0.05, v.shape) if k != "t" else v.copy()) for k, v in rec.items()}
    r["s3_ax"][40:45] = np.nan          # dropped frames of S3's accelerometer
    r["s4_gy"][100] = np.nan            # one missing gyro sample
    r["s2_az"][150:160] = 0.5           # free fall of the chassis IMU (short vector)
    r["s4_ax"][200] = 80.0              # saturated axis
    return r


def test_streaming_equals_batch(lm, exact_rec):
    rec = _noisy(exact_rec[0])
    rec["t"] = rec["t"].copy()
    rec["t"][120] = np.nan               # a sample without a time stamp
    rec["t"][250] = rec["t"][249]        # one that does not increase
    rec["t"][270:] += 0.05               # five dropped frames
    det = PositionDetector(lm, compute_strokes=False)
    det.run({k: v[:50] for k, v in rec.items()})  # used before: run() must start fresh
    batch = det.run(rec)
    stream = PositionDetector(lm, compute_strokes=False)
    states = [stream.update(s) for s in _rows(rec)]
    # the batch evaluates the transfer on arrays, as A + B cos φ + C sin φ: equal to rounding
    for key, arr in batch.items():
        ref = np.array([getattr(s, key) for s in states])
        if arr.dtype.kind == "i":
            np.testing.assert_array_equal(arr, ref, err_msg=key)
        else:
            np.testing.assert_allclose(arr, ref, rtol=0, atol=1e-12, err_msg=key)
            np.testing.assert_array_equal(np.isnan(arr), np.isnan(ref), err_msg=key)
    assert len(batch["phi_bm"]) == len(rec["t"])
    # a stream cut into blocks of any length carries the observer state across the cuts
    blocks = PositionDetector(lm, compute_strokes=False)
    cuts = [0, 1, 8, 43, 44, 120, 121, 151, 230, 250, 270, len(rec["t"])]
    parts = [blocks.update_block({k: v[a:b] for k, v in rec.items()}) for a, b in zip(cuts, cuts[1:], strict=False)]
    for key, arr in batch.items():
        np.testing.assert_allclose(np.concatenate([p[key] for p in parts]), arr, rtol=0, atol=1e-12, err_msg=key)
    nxt = {k: v[:1] for k, v in rec.items()} | {"t": rec["t"][-1:] + DT}
    # the step after the unstamped sample is measured from the last stamp (two periods: a gap)
    for k in (121, 250, 270):
        assert batch["status"][k] & PositionStatus.TIME_GAP, k
    np.testing.assert_allclose(blocks.update_block(nxt)["phi_bm"], [stream.update(_rows(nxt)[0]).phi_bm],
                               rtol=0, atol=1e-12)


def test_bad_input_coasts_then_recovers(lm, exact_rec):
    rec, tr = exact_rec
    noisy = _noisy(rec, seed=4)
    r = noisy | {k: v for k, v in rec.items() if "_g" in k or "_dg" in k}  # exact gyros ...
    r["s4_gy"] = np.where(np.isnan(noisy["s4_gy"]), np.nan, rec["s4_gy"])  # ... but one gap
    out = PositionDetector(lm, compute_strokes=False).run(r)
    st = out["status"]
    S = PositionStatus
    # S3 accelerometer out (40..44): both joints coast, flagged, angle stays close (gyro exact)
    assert np.all(st[40:45] & S.COASTING_BM) and np.all(st[40:45] & S.COASTING_4)
    assert np.all(st[40:45] & S.ACCEL_MISSING) and np.all(out["flags"][40:45] & SampleFlag.IMU_FAULT)
    assert not np.any(out["flags"][40:45] & SampleFlag.POSITION_UNKNOWN)
    assert np.all(np.isfinite(out["phi_bm"][40:45]))
    assert out["coast_time_bm"][44] == pytest.approx(5 * DT)
    assert np.all(np.isnan(out["phi_bm_meas"][40:45]))
    assert st[46] & (S.COASTING_BM | S.COASTING_4) == 0  # recovered without restart
    # one missing gyro sample: the rate is held, the tool-carrier angle coasts one sample
    assert st[100] & S.RATE_HELD_4 and st[100] & S.GYRO_MISSING and not st[100] & S.UNKNOWN_4
    # short vector (free fall of S2): boom coasts, tool carrier (S3/S4) unaffected, tilt unknown
    assert np.all(st[150:160] & S.ACCEL_SHORT) and np.all(st[150:160] & S.COASTING_BM)
    assert not np.any(st[150:160] & S.COASTING_4) and np.all(st[150:160] & S.TILT_UNKNOWN)
    assert np.all(np.isnan(out["tilt"][150:160]))
    # saturated S4 axis: only the tool carrier coasts
    assert st[200] & S.ACCEL_SATURATED and st[200] & S.COASTING_4 and not st[200] & S.COASTING_BM
    # the estimate stays near the truth all along (noise 0.05 m/s²: the start-up sample is off by
    # the single-sample noise, ≈ 1e-2 rad, which decays with 1/L = 0.4 s)
    np.testing.assert_allclose(out["phi_bm"], tr["phi"][:, 0], atol=0.03)
    np.testing.assert_allclose(out["phi_4"], tr["phi"][:, 1], atol=0.03)
    np.testing.assert_allclose(out["phi_bm"][100:], tr["phi"][100:, 0], atol=0.005)
    np.testing.assert_allclose(out["phi_4"][100:], tr["phi"][100:, 1], atol=0.005)


def test_long_outage_gives_unknown_then_restarts(lm, exact_rec):
    rec, tr = exact_rec
    r = {k: v.copy() for k, v in rec.items()}
    r["s3_az"][50:130] = np.nan  # 0.8 s > max_coast = 0.5 s
    out = PositionDetector(lm, compute_strokes=False, max_coast=0.5).run(r)
    S = PositionStatus
    st = out["status"]
    # coasting up to 0.5 s (samples 50..99), then unknown (NaN + flag), not a stale number
    assert np.all(st[50:100] & S.COASTING_BM) and not np.any(st[50:100] & S.UNKNOWN_BM)
    assert np.all(np.isfinite(out["phi_bm"][50:100]))
    assert np.all(st[100:130] & S.UNKNOWN_BM) and np.all(np.isnan(out["phi_bm"][100:130]))
    assert np.all(out["flags"][100:130] & SampleFlag.POSITION_UNKNOWN)
    assert np.all(np.isnan(out["phi_bu"][100:130]))
    # restart at the first valid sample, exact again
    assert st[130] == PositionStatus.RESTART and abs(out["phi_bm"][130] - tr["phi"][130, 0]) < 1e-9
    np.testing.assert_allclose(out["phi_bm"][130:], tr["phi"][130:, 0], atol=1e-9)


def test_gyro_outage_gives_unknown(lm, exact_rec):
    rec, tr = exact_rec
    r = {k: v.copy() for k, v in rec.items()}
    r["s2_gy"][60:80] = np.nan  # 0.2 s > max_rate_hold = 0.03 s
    out = PositionDetector(lm, compute_strokes=False).run(r)
    S = PositionStatus
    st = out["status"]
    assert np.all(st[60:63] & S.RATE_HELD_BM) and np.all(np.isfinite(out["phi_bm"][60:63]))
    assert np.all(st[63:80] & S.UNKNOWN_BM) and np.all(np.isnan(out["phi_bm"][63:80]))
    assert not np.any(st[60:80] & (S.UNKNOWN_4 | S.COASTING_4))  # S3/S4 still fine
    assert abs(out["phi_bm"][80] - tr["phi"][80, 0]) < 1e-9


def test_time_gap_is_flagged_and_bridged_or_restarted(lm, exact_rec):
    rec, tr = exact_rec
    # two dropped frames (0.02 s <= max_rate_hold): bridged by the rates at both ends
    keep = np.r_[0:100, 102:300]
    out = PositionDetector(lm, compute_strokes=False).run({k: v[keep] for k, v in rec.items()})
    assert out["status"][100] == PositionStatus.TIME_GAP
    assert out["flags"][100] & SampleFlag.IMU_FAULT
    np.testing.assert_allclose(out["phi_bm"], tr["phi"][keep, 0], atol=1e-7)
    np.testing.assert_allclose(out["phi_4"], tr["phi"][keep, 1], atol=1e-7)
    # 19 dropped frames (0.19 s > max_rate_hold): restart from the new sample, no stale bridge
    keep = np.r_[0:100, 120:300]
    out = PositionDetector(lm, compute_strokes=False).run({k: v[keep] for k, v in rec.items()})
    assert out["status"][100] == PositionStatus.TIME_GAP | PositionStatus.RESTART
    np.testing.assert_allclose(out["phi_bm"], tr["phi"][keep, 0], atol=1e-9)
    # a time stamp that goes backwards is flagged, the nominal step is used
    r = {k: v[:20].copy() for k, v in rec.items()}
    r["t"][10] = r["t"][9]
    out = PositionDetector(lm, compute_strokes=False).run(r)
    assert out["status"][10] & PositionStatus.TIME_GAP


def test_missing_channel_key_is_a_fault_not_a_crash(lm, exact_rec):
    row = _rows(exact_rec[0])[0]
    del row["s3_gy"]
    st = PositionDetector(lm, compute_strokes=False).update(row)
    assert np.isnan(st.phi_bm) and st.status & PositionStatus.UNKNOWN_BM
    assert st.flags & SampleFlag.POSITION_UNKNOWN and any("S3" in r for r in st.reasons)
    row["s3_gy"] = "garbage"
    st = PositionDetector(lm, compute_strokes=False).update(row)
    assert st.status & PositionStatus.GYRO_MISSING


def test_all_axes_fed_3d_detector_first_sample_exact(plant, lm):
    """With every axis fed (undeclared channels are used when given), the detector's start-up
    measurement is exact for a 3-D chassis state."""
    rng = np.random.default_rng(9)
    (q, v, a), phi = _random_3d_state(plant, rng)
    sig = plant.signals(q, v, a)
    s = {}
    for name, (f, w, dw) in sig.items():
        for i, c in enumerate("xyz"):
            s[f"{name.lower()}_a{c}"], s[f"{name.lower()}_g{c}"] = f[i], w[i]
            s[f"{name.lower()}_dg{c}"] = dw[i]
    st = PositionDetector(lm, compute_strokes=False).update(s)
    assert abs(st.phi_bm - phi[0]) < 1e-9 and abs(st.phi_4 - phi[1]) < 1e-9


def test_corrections_are_applied(lm, exact_rec):
    """A sensor with offset/scale error and a different mounting angle, given its correction,
    gives the same angles as the ideal sensor."""
    rec, tr = exact_rec
    r = {k: v[:40].copy() for k, v in rec.items()}
    corr = ImuCorrection(0.5744 + 0.02, offset=(0.2, 0.0, -0.1), scale=(1.03, 1.0, 0.97))
    f = np.stack([r["s3_ax"], np.zeros(40), r["s3_az"]], 1) @ rot_y(-0.02)  # sensor pitched more
    f = f / np.asarray(corr.scale) + np.asarray(corr.offset)
    r["s3_ax"], r["s3_az"] = f[:, 0], f[:, 2]
    good = PositionDetector(lm, compute_strokes=False, corrections={"S3": corr}).run(r)
    np.testing.assert_allclose(good["phi_bm"], tr["phi"][:40, 0], atol=1e-9)
    bad = PositionDetector(lm, compute_strokes=False).run(r)
    assert np.max(np.abs(bad["phi_bm"] - tr["phi"][:40, 0])) > 0.01


def test_detector_parameter_errors(lm):
    with pytest.raises(ValueError, match="observer_gain must be a positive"):
        PositionDetector(lm, observer_gain=-1.0)
    with pytest.raises(ValueError, match="would oscillate"):
        PositionDetector(lm, observer_gain=200.0)
    with pytest.raises(ValueError, match="unknown IMUs"):
        PositionDetector(lm, corrections={"S9": ImuCorrection(0.0)})
    with pytest.raises(ValueError, match="max_coast must be"):
        PositionDetector(lm, max_coast=math.nan)
    det = PositionDetector(lm, compute_strokes=False)
    with pytest.raises(ValueError, match="equal length"):
        det.run({"t": np.zeros(3), "s2_ax": np.zeros(2)})


def static_sample(geom, phi_bm, phi_4, pitch=0.0):
    """Standstill readings by hand: specific force (0, 0, g) in K1 seen in each sensor frame."""
    up = np.array([0.0, 0.0, G])
    absolute = {"chassis": pitch, "boom": pitch + phi_bm, "tool_carrier": pitch + phi_bm + phi_4}
    s = {}
    for part, imu in geom.imus.items():
        f_part = rot_y(absolute[part]).T @ up
        f_sensor = rot_y(imu.mount_angle) @ f_part
        p = imu.prefix
        s |= {f"{p}_ax": f_sensor[0], f"{p}_az": f_sensor[2], f"{p}_gy": 0.0, f"{p}_dgy": 0.0}
        if "gz" in imu.axes:
            s[f"{p}_gz"] = 0.0
    return s


def test_static_pose_by_hand_on_a_slope(lm, geom):
    """Standstill on a 0.1 rad slope: angles, tilt and strokes from hand-built readings."""
    st = PositionDetector(lm).update(static_sample(geom, -0.6, 0.4, pitch=0.1))
    assert st.phi_bm == pytest.approx(-0.6, abs=1e-12)
    assert st.phi_4 == pytest.approx(0.4, abs=1e-12)
    assert st.phi_bu == pytest.approx(-0.2, abs=1e-12)
    assert st.tilt == pytest.approx(0.1, abs=1e-12)
    ref = lm.strokes(-0.6, 0.4)
    assert st.strokes == pytest.approx(ref, abs=1e-9)
    assert st.stroke_velocities == pytest.approx({"boom": 0.0, "bucket": 0.0}, abs=1e-12)
    assert st.status == PositionStatus.RESTART and st.flags == 0


def test_unreachable_pose_flags_strokes_and_out_of_range(lm, geom):
    st = PositionDetector(lm).update(static_sample(geom, 0.0, -2.0))
    assert st.phi_4 == pytest.approx(-2.0, abs=1e-12)  # the angle itself is measured
    assert st.status & PositionStatus.STROKES_UNKNOWN and st.status & PositionStatus.OUT_OF_RANGE
    assert st.flags & SampleFlag.POSITION_UNKNOWN
    assert math.isnan(st.strokes["bucket"]) and any("strokes unknown" in r for r in st.reasons)


def test_restart_in_the_gap_settles_on_the_loaders_branch_not_2pi_above(lm, geom):
    """A jolt at start-up (seen on the plant: a swinging load dropping onto the ground) gives a
    first tool-carrier reading in the gap outside J2's range; the following readings are right.
    The observer must settle on the true angle, not on the true angle + 2π, which is the short
    way round from the gap and which no pose of the loader has (every later sample unusable)."""
    lo, hi = geom.limits_4
    start = start_angle_from_limits(lo, hi)
    phi_gap = hi + 0.3 * (start + 2 * math.pi - hi)   # in the gap, nearer the upper limit
    phi_true = lo + 0.1
    # the short way from phi_gap to phi_true crosses the seam: the old observer went to phi_true + 2π
    assert abs(math.remainder(phi_true - phi_gap, 2 * math.pi)) < abs(phi_true - phi_gap)
    det = PositionDetector(lm)
    first = det.update(static_sample(geom, -0.3, phi_gap))
    assert first.phi_4 == pytest.approx(phi_gap, abs=1e-9) and first.status & PositionStatus.OUT_OF_RANGE
    good = static_sample(geom, -0.3, phi_true)
    states = [det.update(good) for _ in range(int(5.0 / DT))]   # 5 s = 12.5 / L
    p4 = np.array([s.phi_4 for s in states])
    assert np.all((p4 >= start) & (p4 < start + 2 * math.pi))   # never outside the branch of 3.4
    assert p4[-1] == pytest.approx(phi_true, abs=1e-4)
    assert states[-1].flags == 0 and states[-1].strokes["bucket"] == pytest.approx(
        lm.strokes(-0.3, phi_true)["bucket"], abs=1e-4)


def test_run_accepts_a_recording(lm, exact_rec):
    from dynweisys.recording import Recording

    rec, tr = exact_rec
    r = Recording(rec["t"], {k: v for k, v in rec.items() if k != "t"})
    out = PositionDetector(lm, compute_strokes=False).run(r)
    np.testing.assert_allclose(out["phi_bm"], tr["phi"][:, 0], atol=1e-9)
    np.testing.assert_array_equal(out["t"], rec["t"])


def test_angular_acceleration_derived_when_not_delivered(lm, exact_rec):
    """Without dgy channels the angular accelerations are backward differences of the rates
    (0 at the first sample); they lag half a sample, which for the chassis pitch oscillation
    (d³θ/dt³ ≈ 5 rad/s³) is ≈ 0.025 rad/s² x 1.5 m lever ≈ 0.04 m/s²: a few mrad of angle."""
    rec, tr = exact_rec
    r = {k: v for k, v in rec.items() if "_dg" not in k}
    out = PositionDetector(lm, compute_strokes=False).run(r)
    dw = np.diff(rec["s3_gy"] - rec["s2_gy"]) / DT
    np.testing.assert_allclose(out["ddphi_bm"][1:], dw, atol=1e-12)
    assert out["ddphi_bm"][0] == 0.0
    assert np.all(out["status"][1:] == 0)
    err = np.abs(out["phi_bm"][150:] - tr["phi"][150:, 0])
    assert 1e-4 < err.max() < 5e-3


def test_detector_gyro_offset_steady_error_eq_3_19(lm, geom):
    """End to end at standstill: an offset δ1 on the boom gyro biases φ_BM by δ1/L (eq. 3.19;
    the corrected discrete output by (1 - L dt) δ1/L) and φ_4 by the opposite amount."""
    d1 = math.radians(0.5)
    s = static_sample(geom, -0.3, 0.5)
    s["s3_gy"] = d1
    det = PositionDetector(lm, compute_strokes=False)
    for i in range(3000):  # 30 s = 75 time constants
        st = det.update(s | {"t": i * DT})
    expected = (1 - L * DT) * d1 / L
    # the biased rate also enters the transfers' centripetal/Coriolis terms, δ1² |r| / g ≈ 2e-5
    # rad on φ_4 (lever J2 - S3 ≈ 2.4 m), 5e-6 rad on φ_BM: hence the tolerances
    assert st.phi_bm - (-0.3) == pytest.approx(expected, abs=1e-5)
    assert st.phi_4 - 0.5 == pytest.approx(-expected, abs=3e-5)
    assert st.phi_bu == pytest.approx(0.2, abs=3e-5)  # S2, S4 unbiased: only the δ1² terms


@pytest.fixture(scope="module")
def sim_signals(plant):
    """True specific force and rate of the planar trajectory at a 500 Hz plant rate."""
    tp = np.arange(0.0, 6.0, 0.002)
    tr = planar_trajectory(tp)
    F = {n: np.zeros((tp.size, 3)) for n in PARTS}
    W = {n: np.zeros((tp.size, 3)) for n in PARTS}
    for k in range(tp.size):
        for n, (f, w, _) in plant.signals(*planar_state(plant, tr, k)).items():
            F[n][k], W[n][k] = f, w
    return tp, F, W


def test_observer_reduces_sensor_noise_from_the_simulated_imus(lm, sim_signals):
    """With the plant's IMU model (white noise 0.03 m/s², 2e-3 rad/s; dgy from the unit's own
    3-sample differentiator), the observer output is far better than eq. 3.2 alone."""
    from dynweisys.sim.sensors import ImuParams, ImuSensor

    tp, F, W = sim_signals
    rng = np.random.default_rng(21)
    rec = {}
    for s in lm.spec.imus:
        out = ImuSensor(s, ImuParams(accel_noise=0.03, gyro_noise=2e-3), rng).measure(
            tp, F[s.name], W[s.name])
        rec["t"] = out["t"]
        rec |= {f"{s.name.lower()}_{k}": v for k, v in out.items() if k != "t"}
    out = PositionDetector(lm, compute_strokes=False).run(rec)
    truth = planar_trajectory(rec["t"])["phi"]
    k = rec["t"] > 2.0  # after the start-up transient (5 time constants)
    for j, key in ((0, "bm"), (1, "4")):
        rms = np.sqrt(np.mean((out[f"phi_{key}"][k] - truth[k, j]) ** 2))
        rms_raw = np.sqrt(np.mean((out[f"phi_{key}_meas"][k] - truth[k, j]) ** 2))
        assert rms < 0.25 * rms_raw and rms < 3e-3, (key, rms, rms_raw)


@pytest.mark.parametrize("urdf", machine_urdfs(), ids=lambda p: p.stem)
def test_every_bundled_machine(urdf):
    """Nothing is specific to the reference loader: on every bundled machine description a
    static pose by hand and an exact moving 3-D state (all axes fed) give the true angles."""
    lmx = LoaderModel(urdf)
    g = loader_geometry(lmx)
    pb, p4 = 0.3 * g.limits_bm[0] + 0.7 * g.limits_bm[1], 0.6 * g.limits_4[0] + 0.4 * g.limits_4[1]
    st = PositionDetector(lmx).update(static_sample(g, pb, p4, pitch=-0.08))
    assert st.phi_bm == pytest.approx(pb, abs=1e-12) and st.phi_4 == pytest.approx(p4, abs=1e-12)
    assert st.strokes == pytest.approx(lmx.strokes(pb, p4), abs=1e-9)
    assert st.tilt == pytest.approx(-0.08, abs=1e-12)
    px = Plant(lmx)
    q, v, a = px.state(pin.rpy.rpyToMatrix(0.1, -0.05, 0.2), np.zeros(3), [1.0, 0.2, -0.1],
                       [0.1, -0.3, 0.2], [0.5, 0.1, -1.0], [0.4, -1.0, 0.3], [pb, p4], [0.3, -0.4],
                       [1.0, 0.8])
    s = {}
    for name, (f, w, dw) in px.signals(q, v, a).items():
        for i, c in enumerate("xyz"):
            s |= {f"{name.lower()}_a{c}": f[i], f"{name.lower()}_g{c}": w[i], f"{name.lower()}_dg{c}": dw[i]}
    st = PositionDetector(lmx, compute_strokes=False).update(s)
    assert abs(st.phi_bm - pb) < 1e-9 and abs(st.phi_4 - p4) < 1e-9
    _assert_block_is_update(PositionDetector(lmx), s, PositionDetector(lmx).update(s))


def _assert_block_is_update(det, sample, st):
    """The array path (update_block, one row) gives what update() gave for the sample."""
    out = det.run({k: np.array([v]) for k, v in sample.items()})
    for key in ("phi_bm", "phi_4", "phi_bm_meas", "phi_4_meas", "tilt"):
        assert out[key][0] == pytest.approx(getattr(st, key), abs=1e-12), key
    assert out["status"][0] == st.status
    for fn, v in st.strokes.items():
        assert out[f"stroke_{fn}"][0] == pytest.approx(v, abs=1e-10)
        assert out[f"stroke_velocity_{fn}"][0] == pytest.approx(st.stroke_velocities[fn], abs=1e-10)


def _thesis_sample(sig, spec):
    """Only the thesis' channels: declared axes plus dgy."""
    s = {}
    for imu in spec.imus:
        f, w, dw = sig[imu.name]
        p = imu.name.lower()
        vals = {"ax": f[0], "ay": f[1], "az": f[2], "gx": w[0], "gy": w[1], "gz": w[2]}
        s |= {f"{p}_{a}": vals[a] for a in imu.axes} | {f"{p}_dgy": dw[1]}
    return s


@pytest.mark.parametrize("roll", [0.0, 0.2])
def test_boom_rates_from_chassis_under_yaw(lm, plant, roll):
    """Turning (yaw 0.3 rad/s, S2 measures gz) with the boom and tool carrier moving: the thesis'
    zero x/z boom rates give tens of mrad on φ_4; rates propagated from S2 through J1 are exact
    without roll and leave only the (unmeasurable) roll error with it."""
    errs = {True: [], False: []}
    for phi in [(-0.8, 0.5), (-0.3, 0.0), (0.5, -1.0)]:
        q, v, a = plant.state(pin.rpy.rpyToMatrix(0.05, 0.03, 0.0), np.zeros(3), [2.0, 0, 0],
                              [roll, 0.1, 0.3], [0.5, 0, 0.2], [5 * roll, 0.3, 0.0], phi,
                              [0.3, -0.3], [0.5, 0.5])
        s = _thesis_sample(plant.signals(q, v, a), lm.spec)
        for flag in (True, False):
            st = PositionDetector(lm, compute_strokes=False, boom_rates_from_chassis=flag).update(s)
            errs[flag].append(abs(st.phi_4 - phi[1]))
            _assert_block_is_update(PositionDetector(lm, compute_strokes=False, boom_rates_from_chassis=flag), s, st)
            if roll == 0.0:
                # S2 has gy and gz; what is left: its sensor z is pitched by the mount angle
                # (-0.0074 rad), so 0.3 sin(0.0074) rad/s of yaw falls on the unmeasured gx
                assert abs(st.phi_bm - phi[0]) < 2e-4
    assert max(errs[False]) > 0.02
    if roll == 0.0:
        assert max(errs[True]) < 2e-4
    else:
        assert max(errs[True]) < 0.25 * max(errs[False])
