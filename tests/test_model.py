"""Tests of the machine description and the closed-chain model (issue: loader model).

References: the thesis' hand-derived planar formulas (dynweisys.planar_reference, read with
yourdfpy), finite differences, the potential energy, MuJoCo's URDF parser, and Table A.2/A.13.
The model-level tests run over every machine under urdf/.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from dynweisys.machine import (
    MachineDescriptionError,
    machine_urdfs,
    read_machine_spec,
    reference_urdf,
)
from dynweisys.model import GRAVITY, LoaderModel, UnreachablePoseError
from dynweisys.planar_reference import FrontLoaderGeometry

MACHINES = machine_urdfs()


@pytest.fixture(scope="module", params=MACHINES, ids=[p.stem for p in MACHINES])
def lm(request):
    return LoaderModel(request.param)


@pytest.fixture(scope="module")
def ref():
    return LoaderModel(reference_urdf())


def random_poses(lm, n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        a = rng.uniform(*lm.limits[lm.spec.j1])
        b = rng.uniform(*lm.limits[lm.spec.j2])
        try:
            out.append((a, b, lm.solve(a, b)))
        except UnreachablePoseError:  # corners of the (φ_BM, φ_4) box lie outside the stroke ranges
            continue
    return out


# ---------------------------------------------------------------- generic solver vs thesis formulas
def test_strokes_and_levers_match_hand_derived_formulas(ref):
    """Eqs. 3.20–3.23 (strokes) and 4.12–4.17 (levers) vs the generic solver: 1e-9 relative."""
    geo = FrontLoaderGeometry.from_urdf(reference_urdf())
    rng = np.random.default_rng(1)
    for a, b, q in random_poses(ref, 150, seed=1):
        s = ref.strokes(a, b, q=q)
        assert geo.boom_stroke(a) == pytest.approx(s["boom"], rel=1e-9)
        assert geo.bucket_stroke(a, b) == pytest.approx(s["bucket"], rel=1e-9)
        f_bm, f_bu = rng.uniform(-2e5, 2e5, 2)
        tq1, tq2 = ref.cylinder_torques(q, {"boom": f_bm, "bucket": 0.0})
        assert tq1 == pytest.approx(geo.boom_torque(a, f_bm), rel=1e-9)
        assert abs(tq2) < 1e-9 * abs(tq1)  # boom cylinder gives no torque at J2 (4.1.3.1)
        tq1, tq2 = ref.cylinder_torques(q, {"boom": 0.0, "bucket": f_bu})
        assert tq2 == pytest.approx(geo.bucket_torque(a, b, f_bu), rel=1e-9)
        assert abs(tq1) < 1e-9 * abs(tq2)  # non-self-levelling: no share at J1 (2.2.2)


def test_table_a3_dimensions_recovered_from_urdf():
    geo = FrontLoaderGeometry.from_urdf(reference_urdf())
    # Table A.3 (U is replaced by the O-pivot placement, see scripts/make_jd683_urdf.py)
    for name, val in dict(A=0.415, B=1.160, N=2.950, P=0.229, R=1.413, K=0.227).items():
        assert getattr(geo, name) == pytest.approx(val, abs=1e-6), name
    assert geo.o_len == pytest.approx(0.350) and geo.i_len == pytest.approx(0.250)


# ---------------------------------------------------------------- closures, velocities, accelerations
def test_closures_close_and_stay_in_plane(lm):
    for _a, _b, q in random_poses(lm, 40, seed=2):
        assert np.max(np.abs(lm.closure_residual(q))) < 1e-11
        assert np.max(np.abs(lm.closure_residual(q, out_of_plane=True))) < 1e-9


def test_passive_velocities_and_accelerations_vs_finite_differences(lm):
    """q̇ = S q̇_i and the velocity-product term vs central differences along a trajectory."""
    rng = np.random.default_rng(3)
    for a0, b0, _q in random_poses(lm, 8, seed=3):
        qd = rng.uniform(-0.4, 0.4, 2)
        qdd = rng.uniform(-2.0, 2.0, 2)

        def ind(t, a0=a0, b0=b0, qd=qd, qdd=qdd):
            return a0 + qd[0] * t + 0.5 * qdd[0] * t * t, b0 + qd[1] * t + 0.5 * qdd[1] * t * t

        h = 1e-4
        try:
            qs = [lm.solve(*ind(t), check_limits=False) for t in (-h, 0.0, h)]
        except UnreachablePoseError:
            continue
        v, acc = lm.motion(qs[1], qd, qdd)
        v_fd = (qs[2] - qs[0]) / (2 * h)
        a_fd = (qs[2] - 2 * qs[1] + qs[0]) / h**2
        np.testing.assert_allclose(v, v_fd, atol=1e-6)
        np.testing.assert_allclose(acc, a_fd, atol=2e-3 * max(1.0, np.max(np.abs(a_fd))))


def test_strokes_angles_round_trip(lm):
    for a, b, q in random_poses(lm, 20, seed=4):
        s = lm.strokes(a, b, q=q)
        a2, b2 = lm.angles_from_strokes(*[s[f] for f in lm.functions])
        assert a2 == pytest.approx(a, abs=1e-9) and b2 == pytest.approx(b, abs=1e-9)


def test_stroke_ranges_reachable_and_linkage_assembles(lm):
    """The four corners of the stroke box are reachable and a dense grid of strokes assembles."""
    cb, cu = (lm.spec.cylinders_of(f)[0] for f in lm.functions)
    for s1 in np.linspace(cb.stroke_min, cb.stroke_max, 7):
        for s2 in np.linspace(cu.stroke_min, cu.stroke_max, 7):
            a, b = lm.angles_from_strokes(s1, s2)
            q = lm.solve(a, b)
            assert np.max(np.abs(lm.closure_residual(q))) < 1e-11
            assert np.linalg.cond(lm.constraint_jacobian(q)[:, lm.passive]) < 1e6


# ---------------------------------------------------------------- statics
def potential_energy(lm, q, g=GRAVITY):
    pin.centerOfMass(lm.model, lm.data, q)
    return lm.m_sum * g * lm.data.com[0][2]


def test_gravity_torques_equal_potential_energy_gradient(lm):
    """Sᵀ·RNEA at rest (gravity via the base specific force) = dV/d(φ_BM, φ_4) (finite differences)."""
    for a, b, q in random_poses(lm, 10, seed=5):
        tq = lm.reduce(q, lm.joint_torques(q))
        h = 1e-6
        grad = []
        for da, db in ((h, 0), (0, h)):
            qp = lm.solve(a + da, b + db, check_limits=False)
            qm = lm.solve(a - da, b - db, check_limits=False)
            grad.append((potential_energy(lm, qp) - potential_energy(lm, qm)) / (2 * h))
        np.testing.assert_allclose(tq, grad, rtol=1e-6, atol=1e-3)


def test_oil_torques_equal_the_gradient_of_the_oil_weight(lm):
    """The oil's holding torques per unit density (Jacobian transpose at the barrels' CoGs) =
    d/d(φ_BM, φ_4) of Σ V_i g z_i with the oil volumes V_i frozen at the pose (finite
    differences of the barrels' heights from forward kinematics); on a slope, the specific
    force turned by the pitch, the same with z along it."""
    m, d = lm.model, lm.data
    barrels = [m.parents[lm._jid[c.joint]] for c in lm.spec.cylinders]

    def cogs(q):
        pin.forwardKinematics(m, d, q)
        return np.array([d.oMi[j].act(m.inertias[j].lever) for j in barrels])

    for k, (a, b, q) in enumerate(random_poses(lm, 6, seed=11)):
        vol = np.array([c.area_a * (q[lm._vidx[c.joint]] - c.stroke_min)
                        + c.area_b * (c.stroke_max - q[lm._vidx[c.joint]]) for c in lm.spec.cylinders])
        assert np.all(vol > 0)
        tilt = 0.1 * k
        f = GRAVITY * np.array([np.sin(tilt), 0.0, np.cos(tilt)])
        tq = lm.oil_torques(q, f)
        h = 1e-6
        grad = []
        for da, db in ((h, 0), (0, h)):
            zp = cogs(lm.solve(a + da, b + db, check_limits=False)) @ f
            zm = cogs(lm.solve(a - da, b - db, check_limits=False)) @ f
            grad.append(float(vol @ (zp - zm)) / (2 * h))
        np.testing.assert_allclose(tq, grad, rtol=1e-6, atol=1e-6)
        assert abs(tq[0]) > 1e-3    # the boom cylinders' oil needs a torque at J1


def test_static_equilibrium_balances_payload(ref):
    """Cylinder forces from the equilibrium query reproduce the needed J1/J2 torques, and a payload
    adds exactly m·[r × f]_y at J1 and J2 (hand computation in K2)."""
    a, b = -0.3, 0.4
    q = ref.solve(a, b)
    m, r4 = 1024.0, np.array([0.5, 0.0, 0.2])
    f0 = ref.static_equilibrium(a, b)
    f1 = ref.static_equilibrium(a, b, m, r4)
    d1, d2 = np.subtract(ref.cylinder_torques(q, f1), ref.cylinder_torques(q, f0))
    R = ref.data.oMi[ref.model.getJointId(ref.spec.j1)].rotation
    rn = ref.j2_position_k3
    p_k2 = R @ (rn + pin.utils.rotate("y", b) @ r4)
    j2_k2 = R @ rn
    f = np.array([0.0, 0.0, m * GRAVITY])
    assert d1 == pytest.approx(np.cross(p_k2, f)[1], rel=1e-9)
    assert d2 == pytest.approx(np.cross(p_k2 - j2_k2, f)[1], rel=1e-9)


def test_static_boom_force_matches_thesis_a7(ref):
    """A.7: the empty loader needs F_BMcyl ≈ 22 850 N at strokes 1.167 / 1.202 m (thesis,
    multi-body model). Our decoded geometry and Table A.2 masses give the same within 5 %."""
    a, b = ref.angles_from_strokes(1.167, 1.202)
    f = ref.static_equilibrium(a, b)
    assert f["boom"] == pytest.approx(22850.0, rel=0.05)


# ---------------------------------------------------------------- thesis values (A.13, 4.6.6.1)
def test_reduced_model_thesis_values(ref):
    rm = ref.reduced_model(0.0, 0.3)
    assert rm.m_sum == pytest.approx(541.5, abs=0.05)
    assert rm.theta_sum == pytest.approx(339.98, abs=0.01)


def test_merged_cog_stays_in_thesis_area(ref):
    """4.6.6.1: over all strokes the merged CoG stays inside ≈62×35 mm and near [1.7508, 0, 0.3005]."""
    cb, cu = ref.spec.cylinders_of("boom")[0], ref.spec.cylinders_of("bucket")[0]
    pts = []
    for s1 in np.linspace(cb.stroke_min, cb.stroke_max, 6):
        for s2 in np.linspace(cu.stroke_min, cu.stroke_max, 6):
            pts.append(ref.reduced_model(*ref.angles_from_strokes(s1, s2)).r_cog_sum)
    pts = np.array(pts)
    span = pts.max(0) - pts.min(0)
    assert span[0] < 0.062 and span[2] < 0.035
    assert np.max(np.linalg.norm(pts - [1.7508, 0.0, 0.3005], axis=1)) < 0.040


# ---------------------------------------------------------------- parsers agree
def test_urdf_loads_in_three_parsers_with_same_masses(lm):
    import mujoco
    import yourdfpy

    path = lm.spec.urdf_path
    robot = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False)
    children = {j.child for j in robot.robot.joints}  # the root link (the carrier) is nobody's child
    yd_mass = sum(link.inertial.mass for link in robot.robot.links if link.inertial is not None and link.name in children)
    mj = mujoco.MjModel.from_xml_path(str(path))
    assert yd_mass == pytest.approx(lm.m_sum, rel=1e-12)
    assert float(mj.body_mass.sum()) == pytest.approx(lm.m_sum, rel=1e-9)
    # per moving body: mass and principal moments (MuJoCo fuses fixed children like Pinocchio)
    for i in range(1, lm.model.njoints):
        child = lm.model.frames[[k for k, f in enumerate(lm.model.frames)
                                 if f.parentJoint == i and f.type == pin.FrameType.BODY][0]].name
        bid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, child)
        inert = lm.model.inertias[i]
        assert mj.body_mass[bid] == pytest.approx(inert.mass, rel=1e-9), child
        eig = np.sort(np.linalg.eigvalsh(inert.inertia))
        np.testing.assert_allclose(np.sort(mj.body_inertia[bid]), eig, rtol=1e-6, atol=1e-9, err_msg=child)


# ---------------------------------------------------------------- bad input
def test_pose_outside_range_is_rejected(ref):
    lo, hi = ref.limits[ref.spec.j1]
    with pytest.raises(UnreachablePoseError, match="boom angle"):
        ref.solve(hi + 0.2, 0.0)
    with pytest.raises(UnreachablePoseError, match="outside"):
        ref.angles_from_strokes(0.5, 1.4)
    with pytest.raises(UnreachablePoseError):
        ref.solve(float("nan"), 0.0)
    # inside J1/J2 limits but a cylinder would leave its stroke range
    with pytest.raises(UnreachablePoseError, match="stroke of bucket_cyl"):
        ref.solve(0.0, ref.limits[ref.spec.j2][0] + 0.01)  # URDF limit = stroke limit − 0.02 rad


def _edit(tmp_path, old, new, name="m.urdf"):
    text = reference_urdf().read_text()
    assert old in text
    p = tmp_path / name
    p.write_text(text.replace(old, new, 1))
    return p


def test_malformed_descriptions_give_clear_errors(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(MachineDescriptionError, match="not well-formed"):
        read_machine_spec(bad)
    p = _edit(tmp_path, "<dynweisys", "<other")
    p.write_text(p.read_text().replace("</dynweisys>", "</other>"))
    with pytest.raises(MachineDescriptionError, match="no <dynweisys>"):
        read_machine_spec(p)
    with pytest.raises(MachineDescriptionError, match="no such link"):
        read_machine_spec(_edit(tmp_path, 'frame_b="boom_mount_l"', 'frame_b="nowhere"'))
    with pytest.raises(MachineDescriptionError, match="not a prismatic"):
        read_machine_spec(_edit(tmp_path, 'joint="boom_cyl_l_stroke"', 'joint="J1"'))
    with pytest.raises(MachineDescriptionError, match="passive joints"):
        LoaderModel(_edit(tmp_path, '<closure name="i_link_r"', '<!-- removed --><x name="i_link_r"'))
    # a closure that cannot be assembled: the I-link made far too short
    p = _edit(tmp_path, 'name="i_link_l_end_fix" type="fixed">', 'name="i_link_l_end_fix" type="fixed">', "n.urdf")
    text = p.read_text()
    i0 = text.index('name="i_link_l_end_fix"')
    j0 = text.index("<origin xyz=", i0)
    j1 = text.index('"', j0 + len("<origin xyz=") + 1)
    p.write_text(text[:j0] + '<origin xyz="0.02 0 0' + text[j1:])
    with pytest.raises(MachineDescriptionError, match="do not assemble"):
        LoaderModel(p)


def test_missing_file():
    with pytest.raises(MachineDescriptionError, match="no machine description"):
        read_machine_spec("/nonexistent/loader.urdf")


def test_imu_frames_and_mount_angles(ref):
    """Table A.4: positions in the part frames and mounting angles."""
    table = {"S2": ("universe", [-0.246, -0.535, -0.640], -0.0074),
             "S3": (ref.spec.j1, [0.513, -0.574, 0.317], 0.5744),
             "S4": (ref.spec.j2, [0.118, -0.442, -0.030], -1.0144)}
    for name, (joint, pos, mount) in table.items():
        imu = ref.spec.imu(name)
        parent, placement = ref.frame_in_parent(imu.frame)
        assert parent == joint
        np.testing.assert_allclose(placement.translation, pos, atol=1e-12)
        assert imu.mount_angle == pytest.approx(mount, abs=1e-12)
        # sensor axes: v_part = R_y(−mount) v_sensor
        np.testing.assert_allclose(placement.rotation, pin.utils.rotate("y", -mount), atol=1e-9)
        assert math.isfinite(imu.mount_angle)
