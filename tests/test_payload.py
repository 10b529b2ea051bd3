"""Tests of the payload solver and the common weighing system (issue 4: dynweisys.payload).

The synthetic samples are consistent by construction and independent of the solver: the
measured torques are RNEA torques of a Pinocchio model with the payload appended as a rigid body
(mass, CoG anywhere on the tool carrier, own inertia) on the tool carrier, reduced to J1/J2; the
IMU readings are Pinocchio's frame accelerations and velocities of the IMU frames. The solver sees
only the readings, the pose and the measured torques.
"""

from __future__ import annotations

import glob
import os
import sys

import numpy as np
import pinocchio as pin
import pytest

from dynweisys.dynamics import (
    BaseMotion,
    BoomMotion,
    ChainGeometry,
    ImuReading,
    ReducedDynamics,
    base_motion_from_imu,
    imu_mount,
)
from dynweisys.flags import SampleFlag
from dynweisys.model import GRAVITY, LoaderModel
from dynweisys.payload import (
    A7_CALIBRATION,
    CommonSystem,
    PayloadSolver,
    fit_two_point,
    min_denominator,
    payload_mass,
    payload_mass_batch,
    tool_point_specific_force,
)
from dynweisys.position import rot_y

LOCAL = pin.ReferenceFrame.LOCAL
ALL_AXES = ("ax", "ay", "az", "gx", "gy", "gz")
Y = np.array([0.0, 1.0, 0.0])


@pytest.fixture(scope="module")
def lm():
    return LoaderModel()


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


class Synth:
    """Consistent synthetic samples of the reference loader with a rigid payload."""

    def __init__(self, lm):
        self.lm = lm
        self.m0 = pin.Model(lm.model_ff)
        self.m0.gravity.setZero()
        self.j2 = self.m0.getJointId(lm.spec.j2)

    def sample(self, phi, phi4, qd, qdd, f, w, dw, mass, cog_k4, theta_l=0.0):
        lm = self.lm
        q = lm.solve(phi, phi4)
        v, a = lm.motion(q, qd, qdd)
        model = pin.Model(self.m0)
        if mass:
            model.appendBodyToJoint(self.j2, pin.Inertia(mass, np.asarray(cog_k4, float),
                                                         np.diag([theta_l, theta_l, theta_l])), pin.SE3.Identity())
        d = model.createData()
        qf = np.concatenate([[0, 0, 0, 0, 0, 0, 1.0], q])
        vf = np.concatenate([[0, 0, 0], w, v])
        af = np.concatenate([f, dw, a])
        tau = pin.rnea(model, d, qf, vf, af)[6:]
        tq = lm.reduce(q, tau)
        pin.forwardKinematics(model, d, qf, vf, af)
        pin.updateFramePlacements(model, d)
        fid = model.getFrameId(lm.spec.imu("S3").frame)
        acc = pin.getFrameClassicalAcceleration(model, d, fid, LOCAL)
        r = ImuReading(np.array(acc.linear), np.array(pin.getFrameVelocity(model, d, fid, LOCAL).angular),
                       np.array(acc.angular))
        return tq, r


@pytest.fixture(scope="module")
def synth(lm):
    return Synth(lm)


def solve(lm, solver, tq, reading, phi, phi4, qd, qdd, axes=ALL_AXES):
    chain = ChainGeometry.from_loader(lm)
    base = base_motion_from_imu(chain, imu_mount(lm, "S3", axes=axes), reading, phi, qd[0], qdd[0])
    return solver.solve(tq, phi, phi4, qd, qdd, base)


# ---------------------------------------------------------------- core
def test_core_sign_threshold_and_batch_equals_per_sample():
    rng = np.random.default_rng(1)
    r_n = np.array([2.95, 0.0, 0.0])
    n = 50
    f = rng.normal(0, 3.0, (n, 3)) + [0, 0, GRAVITY]
    f[3] = [GRAVITY, 0.0, 0.1]           # nearly parallel to r_N: not determinable
    f[4] = 0.0                           # free fall
    m_true = rng.uniform(0, 2000, n)
    diff = rng.normal(0, 5e3, n)
    tq2 = rng.normal(0, 2e3, n)
    tq1 = tq2 + diff + m_true * np.cross(r_n, f)[:, 1]
    m, fl = payload_mass_batch(tq1, tq2, diff, r_n, f, tare=10.0)
    for i in range(n):
        mi, fi = payload_mass(tq1[i], tq2[i], diff[i], r_n, f[i], tare=10.0)
        assert fi == fl[i]
        assert (np.isnan(mi) and np.isnan(m[i])) or mi == pytest.approx(m[i], rel=1e-14)
    ok = fl == 0
    assert not ok[3] and not ok[4] and fl[3] == SampleFlag.NOT_DETERMINABLE and np.isnan(m[4])
    den = np.abs(np.cross(r_n, f)[:, 1])
    np.testing.assert_array_equal(ok, den >= 0.2 * 2.95 * GRAVITY)
    np.testing.assert_allclose(m[ok], m_true[ok] - 10.0, rtol=1e-10)
    assert min_denominator(r_n) == pytest.approx(0.2 * 2.95 * GRAVITY)
    # positive payload positive at rest with a level boom: [r_N × f]_y < 0 and ΔTQ1 < 0 alike
    assert payload_mass(-1000 * 2.95 * GRAVITY, 0.0, 0.0, r_n, [0, 0, GRAVITY])[0] == pytest.approx(1000.0)


def test_tool_point_transfer_matches_pinocchio(lm, synth):
    """eq. 4.25 from the boom's motion vs Pinocchio's classical acceleration of the payload frame."""
    rng = np.random.default_rng(2)
    m, d = synth.m0, synth.m0.createData()
    fid = m.getFrameId(lm.spec.payload_frame)
    j1 = m.getJointId(lm.spec.j1)
    for _ in range(10):
        phi, phi4 = rng.uniform(-0.6, 0.3), rng.uniform(-0.3, 0.8)
        q = lm.solve(phi, phi4)
        qd, qdd = rng.normal(0, 0.5, 2), rng.normal(0, 2, 2)
        v, a = lm.motion(q, qd, qdd)
        f, w, dw = rng.normal(size=3) + [0, 0, GRAVITY], rng.normal(0, 0.5, 3), rng.normal(size=3)
        pin.forwardKinematics(m, d, np.concatenate([[0, 0, 0, 0, 0, 0, 1.0], q]),
                              np.concatenate([[0, 0, 0], w, v]), np.concatenate([f, dw, a]))
        pin.updateFramePlacements(m, d)
        boom_acc = pin.getClassicalAcceleration(m, d, j1, LOCAL)
        boom = BoomMotion(np.array(boom_acc.linear), np.array(d.v[j1].angular), np.array(boom_acc.angular))
        f_l = tool_point_specific_force(boom, lm.j2_position_k3, rot_y(phi4), qd[1], qdd[1], lm.payload_point_k4)
        R = d.oMi[j1].rotation.T @ d.oMf[fid].rotation
        np.testing.assert_allclose(f_l, R @ pin.getFrameClassicalAcceleration(m, d, fid, LOCAL).linear, atol=1e-10)


# ---------------------------------------------------------------- invariances (4.2.2.1, 4.4, 5.3)
SCENARIOS = {
    "level_rest": (np.array([0, 0, GRAVITY]), np.zeros(3), np.zeros(3)),
    "roll_0.2rad": (rot_x(0.2).T @ [0, 0, GRAVITY], np.zeros(3), np.zeros(3)),
    "slope_0.25rad": (rot_y(0.25).T @ [0, 0, GRAVITY], np.zeros(3), np.zeros(3)),
    "roll_and_slope": (rot_y(-0.15).T @ rot_x(-0.25).T @ [0, 0, GRAVITY], np.zeros(3), np.zeros(3)),
    "bounce_+4mps2": (np.array([0.0, 0.0, GRAVITY + 4.0]), np.zeros(3), np.zeros(3)),
    "braking": (np.array([-3.0, 0.5, GRAVITY - 2.0]), np.zeros(3), np.zeros(3)),
}


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_payload_invariant_without_tool_carrier_rotation(lm, synth, scenario):
    """Roll, slope, bounce, braking, any payload CoG on the tool carrier (forks over ≈4 m, 5.3)
    and a rigid payload inertia: the same m_L (1e-8 relative) as long as the tool carrier does
    not rotate, here also while the boom lifts with a parallel-guided tool carrier (φ̇_4 = −φ̇_BM)."""
    f, w, dw = SCENARIOS[scenario]
    solver = PayloadSolver(lm)
    motions = [((0.0, 0.0), (0.0, 0.0)), ((-0.3, 0.3), (-1.2, 1.2))]
    for qd, qdd in motions:
        for x in np.linspace(-0.5, 3.5, 5):
            cog = np.array([x, 0.2, -0.4 + 0.2 * x])
            tq, r = synth.sample(-0.2, 0.25, qd, qdd, f, w, dw, 1000.0, cog, theta_l=80.0)
            est = solve(lm, solver, tq, r, -0.2, 0.25, qd, qdd)
            assert est.flags == SampleFlag.OK
            assert est.mass == pytest.approx(1000.0, rel=1e-8), (scenario, qd, x)


def test_payload_exact_under_yaw_rate_and_boom_motion_at_assumed_point(lm, synth):
    """Yaw/roll/pitch rates and accelerations with a full IMU, boom and tool carrier moving,
    payload at the assumed point: exact (eq. 4.25 includes all relative-motion terms)."""
    rng = np.random.default_rng(3)
    solver = PayloadSolver(lm)
    n_ok = 0
    for _ in range(8):
        phi, phi4 = rng.uniform(-0.6, 0.3), rng.uniform(-0.3, 0.8)
        qd, qdd = rng.normal(0, 0.4, 2), rng.normal(0, 2.0, 2)
        f = rng.normal(0, 2.0, 3) + [0, 0, GRAVITY]
        w, dw = rng.normal(0, 0.4, 3), rng.normal(0, 1.5, 3)
        tq, r = synth.sample(phi, phi4, qd, qdd, f, w, dw, 1500.0, lm.payload_point_k4, theta_l=0.0)
        est = solve(lm, solver, tq, r, phi, phi4, qd, qdd)
        if est.flags:  # a random motion may turn f_L along r_N
            assert est.flags == SampleFlag.NOT_DETERMINABLE and abs(est.denominator) < solver.min_den
            continue
        n_ok += 1
        assert est.mass == pytest.approx(1500.0, rel=1e-8)
    assert n_ok >= 6


def test_error_with_rotation_matches_the_rotation_terms(lm, synth):
    """4.2.2.1 / eq. 4.36: with the tool carrier rotating and the payload CoG off the assumed
    point by Δ, the error is m [r_N × (ω̇_4 × Δ + ω_4 × (ω_4 × Δ))]_y / [r_N × f_L]_y with the
    tool carrier's absolute ω_4, ω̇_4 (K3 axes), a point mass (Θ_L cancels anyway)."""
    rng = np.random.default_rng(4)
    solver = PayloadSolver(lm)
    r_n = lm.j2_position_k3
    signs = set()
    for _ in range(8):
        phi, phi4 = rng.uniform(-0.6, 0.3), rng.uniform(-0.3, 0.8)
        qd, qdd = rng.normal(0, 0.5, 2), rng.normal(0, 3.0, 2)
        f = np.array([0.0, 0.0, GRAVITY])
        w, dw = np.array([0.0, rng.normal(0, 0.2), 0.0]), np.array([0.0, rng.normal(0, 1.0), 0.0])
        cog = lm.payload_point_k4 + [rng.uniform(-0.5, 1.5), 0.0, rng.uniform(-0.3, 0.3)]
        m_true = 1000.0
        tq, r = synth.sample(phi, phi4, qd, qdd, f, w, dw, m_true, cog)
        est = solve(lm, solver, tq, r, phi, phi4, qd, qdd)
        if est.flags:
            assert abs(est.denominator) < solver.min_den
            continue
        w4 = (w[1] + qd[0] + qd[1]) * Y
        dw4 = (dw[1] + qdd[0] + qdd[1]) * Y
        delta = rot_y(phi4) @ (cog - lm.payload_point_k4)
        df = np.cross(dw4, delta) + np.cross(w4, np.cross(w4, delta))
        expected = m_true * np.cross(r_n, df)[1] / est.denominator
        assert est.mass - m_true == pytest.approx(expected, rel=1e-7, abs=1e-7)
        signs.add(np.sign(expected))
    assert len(signs) == 2  # the deviation takes either sign, as the rotation terms do


def test_thesis_imu_axes_planar_motion_exact(lm, synth):
    """S3 with the thesis' axes (ax az gy): exact for motion in the x-z plane (pitch rate and
    acceleration, bounce, boom and tool carrier moving)."""
    solver = PayloadSolver(lm)
    f, w, dw = np.array([1.0, 0.0, GRAVITY + 2.0]), np.array([0.0, 0.3, 0.0]), np.array([0.0, -1.5, 0.0])
    qd, qdd = (0.2, -0.4), (1.0, 2.0)
    tq, r = synth.sample(-0.3, 0.4, qd, qdd, f, w, dw, 700.0, lm.payload_point_k4, theta_l=30.0)
    est = solve(lm, solver, tq, r, -0.3, 0.4, qd, qdd, axes=lm.spec.imu("S3").axes)
    assert est.mass == pytest.approx(700.0, rel=1e-8)


def test_yaw_rate_with_the_thesis_imus(lm, synth):
    """Partial IMUs under a yaw rate (a turning tractor), boom lifting: S3 (ax az gy) drops ω_z, so
    the centripetal terms of the yaw are missing and the error grows with ω_z² (×4 for twice the
    rate); S2 (ax az gy gz, the thesis' chassis unit) keeps ω_z and stays within 0.2 %."""
    chain = ChainGeometry.from_loader(lm)
    solver = PayloadSolver(lm)
    qd, qdd = (-0.3, 0.1), (0.5, 0.0)
    err3, err2 = [], []
    for wz in (0.3, 0.6):
        f, w, dw = np.array([0, 0, GRAVITY]), np.array([0.0, 0.0, wz]), np.zeros(3)
        tq, r3 = synth.sample(-0.2, 0.25, qd, qdd, f, w, dw, 1000.0, lm.payload_point_k4)
        err3.append(solve(lm, solver, tq, r3, -0.2, 0.25, qd, qdd, axes=lm.spec.imu("S3").axes).mass - 1000.0)
        r2 = synth_reading(synth, "S2", -0.2, 0.25, qd, qdd, f, w, dw)
        b2 = base_motion_from_imu(chain, imu_mount(lm, "S2"), r2, -0.2, qd[0], qdd[0])
        err2.append(solver.solve(tq, -0.2, 0.25, qd, qdd, b2).mass - 1000.0)
    print(f"\nyaw 0.3 / 0.6 rad/s, 1000 kg: S3 (ax az gy) error {err3[0]:+.2f} / {err3[1]:+.2f} kg; "
          f"S2 (ax az gy gz) error {err2[0]:+.2f} / {err2[1]:+.2f} kg")
    assert err3[1] / err3[0] == pytest.approx(4.0, rel=0.05)
    assert max(abs(e) for e in err2) < 2.0


def synth_reading(synth, imu, phi, phi4, qd, qdd, f, w, dw):
    """Ideal reading of any IMU of the synthetic loader (no payload needed for kinematics)."""
    lm, m = synth.lm, synth.m0
    d = m.createData()
    q = lm.solve(phi, phi4)
    v, a = lm.motion(q, qd, qdd)
    pin.forwardKinematics(m, d, np.concatenate([[0, 0, 0, 0, 0, 0, 1.0], q]), np.concatenate([[0, 0, 0], w, v]),
                          np.concatenate([f, dw, a]))
    pin.updateFramePlacements(m, d)
    fid = m.getFrameId(lm.spec.imu(imu).frame)
    acc = pin.getFrameClassicalAcceleration(m, d, fid, LOCAL)
    return ImuReading(np.array(acc.linear), np.array(pin.getFrameVelocity(m, d, fid, LOCAL).angular),
                      np.array(acc.angular))


def test_batch_solver_equals_per_sample_and_tare(lm, synth):
    rng = np.random.default_rng(5)
    chain = ChainGeometry.from_loader(lm)
    mount = imu_mount(lm, "S3", axes=ALL_AXES)
    n = 6
    rows = []
    for _ in range(n):
        phi, phi4 = rng.uniform(-0.6, 0.3), rng.uniform(-0.3, 0.8)
        qd, qdd = rng.normal(0, 0.3, 2), rng.normal(0, 1.0, 2)
        f, w, dw = rng.normal(0, 0.5, 3) + [0, 0, GRAVITY], rng.normal(0, 0.2, 3), rng.normal(0, 0.5, 3)
        tq, r = synth.sample(phi, phi4, qd, qdd, f, w, dw, 500.0, lm.payload_point_k4)
        rows.append((tq, r, phi, phi4, qd, qdd))
    for model in ("full", ReducedDynamics.from_loader(lm)):
        solver = PayloadSolver(lm, model=model, tare=77.5)
        single = [solver.solve(tq, p, p4, qd, qdd, base_motion_from_imu(chain, mount, r, p, qd[0], qdd[0]))
                  for tq, r, p, p4, qd, qdd in rows]
        tq = np.array([x[0] for x in rows])
        phi, phi4 = np.array([x[2] for x in rows]), np.array([x[3] for x in rows])
        qd, qdd = np.array([x[4] for x in rows]), np.array([x[5] for x in rows])
        reading = ImuReading(*(np.array([getattr(x[1], k) for x in rows])
                               for k in ("specific_force", "rate", "angular_acceleration")))
        base = base_motion_from_imu(chain, mount, reading, phi, qd[:, 0], qdd[:, 0])
        est = solver.solve_batch(tq[:, 0], tq[:, 1], phi, phi4, qd[:, 0], qd[:, 1], qdd[:, 0], qdd[:, 1], base)
        np.testing.assert_allclose(est.mass, [s.mass for s in single], rtol=1e-12)
        assert list(est.flags) == [int(s.flags) for s in single]
        if model == "full":
            np.testing.assert_allclose(est.mass, 500.0 - 77.5, rtol=1e-8)
    # a bad sample keeps its own reason
    base_bad = BaseMotion(np.full((1, 3), np.nan), np.zeros((1, 3)), np.zeros((1, 3)))
    est = PayloadSolver(lm).solve_batch([0.0], [0.0], [-0.2], [0.3], [0], [0], [0], [0], base_bad)
    assert est.flags[0] == SampleFlag.IMU_FAULT and np.isnan(est.mass[0])
    rd = PayloadSolver(lm, model=ReducedDynamics.from_loader(lm))
    base_ok = BaseMotion(np.array([[0.0, 0.0, GRAVITY]] * 2), np.zeros((2, 3)), np.zeros((2, 3)))
    est = rd.solve_batch([0.0, 0.0], [0.0, 0.0], [np.nan, -0.2], [0.3, 0.3], 0, 0, 0, 0, base_ok)
    assert est.flags[0] == SampleFlag.POSITION_UNKNOWN and est.flags[1] == SampleFlag.OK
    assert rd.solve((0.0, 0.0), np.nan, 0.3, (0, 0), (0, 0), base_ok[0]).flags == SampleFlag.POSITION_UNKNOWN
    with pytest.raises(ValueError, match="full"):
        PayloadSolver(lm, model="reduced")


def test_not_determinable_when_boom_points_along_the_specific_force(lm, synth):
    """A boom (r_N) parallel to the specific force: [r_N × f_L]_y ≈ 0 -> NaN + NOT_DETERMINABLE."""
    solver = PayloadSolver(lm)
    phi = -0.3
    # specific force along r_N in K3, i.e. along R_y(φ) x̂ in K2 (a chassis "standing on its tail")
    f = rot_y(phi) @ np.array([GRAVITY, 0.0, 0.0])
    tq, r = synth.sample(phi, 0.2, (0, 0), (0, 0), f, np.zeros(3), np.zeros(3), 800.0, lm.payload_point_k4)
    est = solve(lm, solver, tq, r, phi, 0.2, (0, 0), (0, 0))
    assert est.flags == SampleFlag.NOT_DETERMINABLE and np.isnan(est.mass)


# ---------------------------------------------------------------- reduced vs full (4.6.6)
def test_reduced_vs_full_payload_over_poses(lm, synth):
    """Reduced model (parameters from the mid pose) vs full model over a sweep of poses at rest,
    1000 kg at the assumed point: difference below 0.5 % of the capacity (10 kg)."""
    full = PayloadSolver(lm)
    red = PayloadSolver(lm, model=ReducedDynamics.from_loader(lm))
    cap = lm.spec.capacity
    worst = 0.0
    cb, cu = (lm.spec.cylinders_of(f)[0] for f in lm.functions)
    for s1 in np.linspace(cb.stroke_min + 0.01, cb.stroke_max - 0.01, 6):
        for s2 in np.linspace(cu.stroke_min + 0.01, cu.stroke_max - 0.01, 5):
            phi, phi4 = lm.angles_from_strokes(s1, s2)
            tq, r = synth.sample(phi, phi4, (0, 0), (0, 0), np.array([0, 0, GRAVITY]), np.zeros(3), np.zeros(3),
                                 1000.0, lm.payload_point_k4)
            a = solve(lm, full, tq, r, phi, phi4, (0, 0), (0, 0))
            b = solve(lm, red, tq, r, phi, phi4, (0, 0), (0, 0))
            if a.flags or b.flags:
                continue
            assert a.mass == pytest.approx(1000.0, rel=1e-8)
            worst = max(worst, abs(b.mass - a.mass))
    print(f"\nreduced vs full payload at rest over 30 poses: worst {worst:.2f} kg ({100 * worst / cap:.2f} % of {cap:.0f} kg)")
    assert worst < 0.005 * cap


# ---------------------------------------------------------------- URDF swap: double pendulum
def _double_pendulum_urdf():
    try:
        import example_robot_data as erd  # noqa: F401
        return erd.getModelPath("double_pendulum_description/urdf/double_pendulum.urdf")
    except Exception:
        pass
    hits = glob.glob(os.path.join(sys.prefix, "lib", "python*", "site-packages", "cmeel.prefix", "share",
                                  "example-robot-data", "robots", "double_pendulum_description", "urdf",
                                  "double_pendulum.urdf"))
    if not hits:
        pytest.skip("example-robot-data's double pendulum is not installed")
    return hits[0]


def test_same_core_recovers_payload_on_double_pendulum():
    """The machine-agnostic core on example-robot-data's double pendulum (axes along x, J2
    offset in x and z): joint1 = J1, joint2 = J2, a rigid payload on link 2, torques from RNEA,
    the "IMU" a point on link 1. Exact for any payload CoG while link 2 does not rotate; exact
    at the assumed point in any motion."""
    model = pin.buildModelFromUrdf(_double_pendulum_urdf())
    j1, j2 = model.getJointId("joint1"), model.getJointId("joint2")
    chain = ChainGeometry.from_model(model, j1, j2)
    np.testing.assert_allclose(chain.axis, [1.0, 0.0, 0.0])
    rng = np.random.default_rng(6)
    r_assumed = np.array([0.0, 0.02, 0.15])
    imu_link1 = np.array([0.01, 0.005, 0.05])
    for k in range(12):
        model.gravity.linear = rng.normal(0, 1.0, 3) + [0, 0, -GRAVITY]
        q = rng.uniform(-2, 2, 2)
        if k < 6:   # link 2 does not rotate in space: v2 = a2 = −(v1, a1), fixed base
            v1, a1 = rng.normal(0, 1.5, 2)
            v, a = np.array([v1, -v1]), np.array([a1, -a1])
            cog = r_assumed + rng.uniform(-0.3, 0.3, 3)
        else:
            v, a = rng.normal(0, 1.5, 2), rng.normal(0, 4.0, 2)
            cog = r_assumed
        loaded = pin.Model(model)
        m_l = 0.8
        loaded.appendBodyToJoint(j2, pin.Inertia(m_l, cog, np.diag([1e-3, 2e-3, 3e-3])), pin.SE3.Identity())
        d0, d1 = model.createData(), loaded.createData()
        tq_model = pin.rnea(model, d0, q, v, a)
        tq_meas = pin.rnea(loaded, d1, q, v, a)
        # the "IMU" on link 1: specific force (classical acceleration − g) and rates in link-1 axes
        pin.forwardKinematics(model, d0, q, v, a)
        acc = pin.getClassicalAcceleration(model, d0, j1, LOCAL)
        w1 = np.array(d0.v[j1].angular)
        g1 = d0.oMi[j1].rotation.T @ model.gravity.linear
        lin = np.array(acc.linear) + np.cross(np.array(acc.angular), imu_link1) + np.cross(w1, np.cross(w1, imu_link1))
        f_imu = lin - g1
        # the estimator side: IMU -> link-1 origin (eq. 4.23) -> payload point (eq. 4.25)
        from dynweisys.position import transfer_acceleration
        f_o = transfer_acceleration(f_imu, w1, np.array(acc.angular), imu_link1, np.zeros(3))
        boom = BoomMotion(f_o, w1, np.array(acc.angular))
        f_l = tool_point_specific_force(boom, chain.r_n, chain.rotation_2(q[1]), v[1], a[1], r_assumed, chain.axis)
        m, flag = payload_mass(tq_meas[0], tq_meas[1], tq_model[0] - tq_model[1], chain.r_n, f_l, axis=chain.axis,
                               min_den=0.01)
        assert flag == SampleFlag.OK
        assert m == pytest.approx(m_l, rel=1e-8), k


# ---------------------------------------------------------------- common system (A.7)
def test_common_system_reproduces_a7():
    """A.7, test configuration 1: F0 = 22850 N (0 kg), F1 = 111400 N (1024 kg) give
    a = 0.0116 kg/N and b = −264 kg (the thesis' rounding)."""
    c = A7_CALIBRATION
    a, b = fit_two_point(c["f0"], c["m0"], c["f1"], c["m1"])
    assert round(a, 4) == 0.0116 and round(b) == -264
    assert a == pytest.approx(1024.0 / 88550.0, rel=1e-12)
    sys_ = CommonSystem.fit(c["f0"], c["m0"], c["f1"], c["m1"], stroke_window=(c["stroke_boom"] - 0.005, c["stroke_boom"] + 0.005))
    m, fl = sys_.mass_batch([22850.0, 111400.0, 111400.0, 111400.0], [1.167, 1.167, 1.20, 1.167], [0.05, 0.05, 0.05, -0.05])
    np.testing.assert_allclose(m[:2], [0.0, 1024.0], atol=1e-9)
    assert np.isnan(m[2]) and np.isnan(m[3])           # outside the window / boom moving down
    assert list(fl) == [0, 0, SampleFlag.NOT_DETERMINABLE, SampleFlag.NOT_DETERMINABLE]
    assert CommonSystem.from_dict(sys_.to_dict()) == sys_
    # with the bucket stroke window of A.7 (1.202 m) as well
    cs2 = CommonSystem.fit(c["f0"], c["m0"], c["f1"], c["m1"], (1.162, 1.172), bucket_stroke_window=(1.197, 1.207))
    m, fl = cs2.mass_batch([111400.0, 111400.0], [1.167, 1.167], [0.05, 0.05], bucket_stroke=[1.202, 1.30])
    assert m[0] == pytest.approx(1024.0) and np.isnan(m[1]) and fl[1] == SampleFlag.NOT_DETERMINABLE
    assert CommonSystem.from_dict(cs2.to_dict()) == cs2
    with pytest.raises(ValueError, match="bucket_stroke"):
        cs2.mass(111400.0, 1.167, 0.05)
    with pytest.raises(ValueError, match="different"):
        fit_two_point(1.0, 0.0, 1.0, 5.0)
