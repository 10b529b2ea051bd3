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


def test_oil_torques_batch_is_the_per_pose_oil_torque(lm):
    """The batch form (chain solved for all poses at once) gives oil_torques at each pose's
    per-sample solution; a NaN angle or specific force and an unreachable pose give NaN rows."""
    poses = random_poses(lm, 5, seed=12)
    pb = np.array([a for a, _, _ in poses] + [np.nan, 0.0, 50.0])
    p4 = np.array([b for _, b, _ in poses] + [0.3, 0.3, 0.3])
    f = np.tile([0.5, 0.0, GRAVITY], (len(pb), 1))
    f[6, 2] = np.nan
    out = lm.oil_torques_batch(pb, p4, f)
    for i, (a, b, _) in enumerate(poses):
        np.testing.assert_allclose(out[i], lm.oil_torques(lm.solve(a, b, check_limits=False), f[i]),
                                   rtol=1e-9, atol=1e-9)
    assert np.all(np.isnan(out[5:]))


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


def test_reduced_model_does_not_read_another_poses_kinematics():
    """The merged CoG of a pose is the same after the model's data held another configuration
    (frame_placement at another q) while the pose's solve and reduction come from their memos;
    before the fix it read K3's rotation of that other configuration (found by review)."""
    lm = LoaderModel(reference_urdf())
    first = lm.reduced_model(0.0, 0.3).r_cog_sum
    q_other, _ = lm.solve_batch([-0.5], [0.1])
    lm.frame_placement(q_other[0], lm.spec.payload_frame)
    np.testing.assert_allclose(lm.reduced_model(0.0, 0.3).r_cog_sum, first, rtol=0, atol=1e-12)
    # and it is the value of a fresh model (no memo at all)
    np.testing.assert_allclose(LoaderModel(reference_urdf()).reduced_model(0.0, 0.3).r_cog_sum, first,
                               rtol=0, atol=1e-12)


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


# ---------------------------------------------------------------- vectorized solve (solve_batch)
def per_sample(lm, pb, p4):
    """``solve(check_limits=False)`` sample by sample: (q, ok), NaN rows where it raises."""
    q = np.full((len(pb), lm.model.nq), np.nan)
    ok = np.zeros(len(pb), dtype=bool)
    for i, (a, b) in enumerate(zip(pb, p4, strict=True)):
        try:
            q[i] = lm.solve(float(a), float(b), check_limits=False)
            ok[i] = True
        except UnreachablePoseError:
            pass
    return q, ok


def poses_in_box(lm, n, beyond, seed):
    """n random (φ_BM, φ_4) up to ``beyond`` rad outside the J1/J2 limits, in a boustrophedon
    order (bands of φ_BM) so that the per-sample continuation takes short walks."""
    rng = np.random.default_rng(seed)
    (lo1, hi1), (lo2, hi2) = lm.limits[lm.spec.j1], lm.limits[lm.spec.j2]
    pb = rng.uniform(lo1 - beyond, hi1 + beyond, n)
    p4 = rng.uniform(lo2 - beyond, hi2 + beyond, n)
    band = np.floor((pb - lo1 + beyond) / 0.25).astype(int)
    order = np.lexsort((np.where(band % 2, -p4, p4), band))
    return pb[order], p4[order]


def assert_closed(lm, q, tol=1e-12):
    """Closures closed at every row (Pinocchio's forward kinematics, not the batch's own)."""
    for x in q:
        assert np.max(np.abs(lm.closure_residual(x))) < tol + 1e-14


def test_planar_closure_kernel_equals_pinocchio(lm):
    """The batched closure residual and constraint Jacobian (phasor form of the planar chain)
    equal Pinocchio's closure_residual and constraint_jacobian at closed and at perturbed
    (not closed) configurations."""
    q, ok = lm.solve_batch(*trajectory(lm, 40))
    q = q[ok]
    for qq in (q, q + np.random.default_rng(5).normal(0.0, 0.05, q.shape)):
        r, J = lm._closure_planar(qq)
        np.testing.assert_allclose(r, [lm.closure_residual(x) for x in qq], rtol=0, atol=1e-13)
        np.testing.assert_allclose(J, [lm.constraint_jacobian(x) for x in qq], rtol=0, atol=1e-13)


def test_kinematics_batch_levers_equal_function_levers_batch(lm):
    """kinematics_batch takes the levers from the batched Newton's last Jacobian: the same as
    function_levers_batch on its configurations, and as the per-sample function_levers."""
    pb, p4 = trajectory(lm, 120)
    ok, strokes, lev = lm.kinematics_batch(pb, p4)
    q, okq = lm.solve_batch(pb, p4)
    np.testing.assert_array_equal(ok, okq)
    np.testing.assert_allclose(lev, lm.function_levers_batch(q), rtol=0, atol=1e-12)
    for i in np.flatnonzero(ok)[::10]:
        np.testing.assert_allclose(lev[i], lm.function_levers(q[i]), rtol=0, atol=1e-10)


def test_solve_batch_matches_per_sample_solve(lm):
    """300 random poses within the J1/J2 limits and up to 0.08 rad beyond: the same rows
    assemble, every row agrees with the per-sample solve to 1e-10 in every joint (so the same
    branch of every four-bar) and its closures are closed to 1e-12 m; a random call order of the
    per-sample solve (long continuation walks) gives the same."""
    pb, p4 = poses_in_box(lm, 300, 0.08, seed=21)
    q, ok = lm.solve_batch(pb, p4)
    q_ps, ok_ps = per_sample(lm, pb, p4)
    np.testing.assert_array_equal(ok, ok_ps)
    assert ok.mean() > 0.9
    assert np.all(np.isnan(q[~ok]))
    np.testing.assert_allclose(q[ok], q_ps[ok], rtol=0, atol=1e-10)
    assert_closed(lm, q[ok])
    pick = np.random.default_rng(22).permutation(np.flatnonzero(ok))[:25]
    q_rand, _ = per_sample(lm, pb[pick], p4[pick])
    np.testing.assert_allclose(q[pick], q_rand, rtol=0, atol=1e-10)


def trajectory(lm, n=400):
    """A smooth lift-and-tilt trajectory over most of the J1/J2 ranges."""
    (lo1, hi1), (lo2, hi2) = lm.limits[lm.spec.j1], lm.limits[lm.spec.j2]
    t = np.linspace(0.0, 1.0, n)
    pb = lo1 + (hi1 - lo1) * (0.5 - 0.45 * np.cos(2 * np.pi * t))
    p4 = lo2 + (hi2 - lo2) * (0.5 + 0.4 * np.sin(3 * np.pi * t))
    return pb, p4


def test_solve_batch_and_levers_along_a_trajectory(lm):
    """A smooth trajectory, solved sample by sample as the position detector does (solve,
    strokes(q=q), function_levers(q)) and in one batch: configurations to 1e-10, strokes to
    1e-10 m, levers to 1e-9 m/rad."""
    pb, p4 = trajectory(lm)
    q, ok = lm.solve_batch(pb, p4)
    assert ok.all()
    strokes = lm.strokes_batch(q)
    levers = lm.function_levers_batch(q)
    assert levers.shape == (pb.size, 2, len(lm.functions))
    for i, (a, b) in enumerate(zip(pb, p4, strict=True)):
        qi = lm.solve(a, b, check_limits=False)
        np.testing.assert_allclose(q[i], qi, rtol=0, atol=1e-10)
        s = lm.strokes(a, b, q=qi)
        for f in lm.functions:
            assert strokes[f][i] == pytest.approx(s[f], abs=1e-10)
        np.testing.assert_allclose(levers[i], lm.function_levers(qi), rtol=0, atol=1e-9)


def test_strokes_and_levers_batch_equal_the_per_sample_forms(lm):
    """On the same configurations: strokes_batch = strokes(q=q) and function_levers_batch =
    function_levers(q) row by row."""
    pb, p4 = poses_in_box(lm, 120, 0.0, seed=23)
    q, ok = lm.solve_batch(pb, p4)
    strokes = lm.strokes_batch(q)
    levers = lm.function_levers_batch(q)
    for i in np.flatnonzero(ok):
        s = lm.strokes(0.0, 0.0, q=q[i])
        for f in lm.functions:
            assert strokes[f][i] == pytest.approx(s[f], rel=1e-15, abs=0)
        lev = lm.function_levers(q[i])
        np.testing.assert_allclose(levers[i], lev, rtol=1e-12, atol=1e-14 * np.max(np.abs(lev)))


def test_levers_batch_equal_finite_differences_of_strokes_batch(lm):
    """∂stroke/∂(φ_BM, φ_4) from the constraint Jacobian vs central differences of
    strokes_batch(solve_batch(…)) (h = 2e-5 rad: the truncation error, 1e-7 m/rad at h = 1e-4
    near the wheel loader's Z-bar dead point, and the 1e-12 m closure tolerance ≲ 3e-8 m/rad)."""
    pb, p4 = poses_in_box(lm, 100, 0.0, seed=24)
    q, ok = lm.solve_batch(pb, p4)
    pb, p4, q = pb[ok], p4[ok], q[ok]
    lev = lm.function_levers_batch(q)
    h = 2e-5
    for k, (da, db) in enumerate(((h, 0.0), (0.0, h))):
        qp, okp = lm.solve_batch(pb + da, p4 + db)
        qm, okm = lm.solve_batch(pb - da, p4 - db)
        assert okp.all() and okm.all()
        sp, sm = lm.strokes_batch(qp), lm.strokes_batch(qm)
        for j, f in enumerate(lm.functions):
            np.testing.assert_allclose(lev[:, k, j], (sp[f] - sm[f]) / (2 * h), rtol=0, atol=1e-7)


def test_solve_batch_bad_rows_are_nan_and_do_not_disturb_the_others(lm, monkeypatch):
    """Non-finite angles, angles more than 1 rad beyond the limits and poses that do not
    assemble give ok False and NaN rows (strokes and levers NaN too), never an exception; the
    other rows are those of a batch without the bad rows and of the per-sample solve."""
    (lo1, hi1), (lo2, hi2) = lm.limits[lm.spec.j1], lm.limits[lm.spec.j2]
    pb, p4 = poses_in_box(lm, 30, 0.0, seed=25)
    bad_pb = [np.nan, 0.0, np.inf, hi1 + 1.5, lo1 - 2.0, -np.inf, np.nan, 0.0]
    bad_p4 = [0.3, np.nan, 0.3, 0.3, p4[0], 0.3, np.nan, hi2 + 1.01]
    at = np.random.default_rng(26).choice(len(pb) + len(bad_pb), len(bad_pb), replace=False)
    is_bad = np.zeros(len(pb) + len(bad_pb), dtype=bool)
    is_bad[at] = True
    all_pb, all_p4 = np.empty(is_bad.size), np.empty(is_bad.size)
    all_pb[is_bad], all_p4[is_bad] = bad_pb, bad_p4
    all_pb[~is_bad], all_p4[~is_bad] = pb, p4
    q, ok = lm.solve_batch(all_pb, all_p4)
    assert not ok[is_bad].any() and np.all(np.isnan(q[is_bad]))
    q_good, ok_good = lm.solve_batch(pb, p4)
    np.testing.assert_array_equal(ok[~is_bad], ok_good)
    np.testing.assert_allclose(q[~is_bad], q_good, rtol=0, atol=1e-13)
    q_ps, ok_ps = per_sample(lm, pb, p4)
    np.testing.assert_array_equal(ok_good, ok_ps)
    np.testing.assert_allclose(q_good[ok_good], q_ps[ok_ps], rtol=0, atol=1e-10)
    strokes, levers = lm.strokes_batch(q), lm.function_levers_batch(q)
    for f in lm.functions:
        assert np.all(np.isnan(strokes[f][~ok])) and np.all(np.isfinite(strokes[f][ok]))
    assert np.all(np.isnan(levers[~ok])) and np.all(np.isfinite(levers[ok]))
    monkeypatch.setattr(lm, "_CHUNK", 7)  # several passes of the batched kinematics
    qc, okc = lm.solve_batch(all_pb, all_p4)
    np.testing.assert_array_equal(okc, ok)
    np.testing.assert_allclose(qc, q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(lm.function_levers_batch(qc), levers, rtol=0, atol=1e-13)
    monkeypatch.undo()
    # a pose far beyond the tool-carrier limit (within 1 rad): solve refuses or solves it, the batch agrees
    for a, b in ((0.0, hi2 + 0.9), (hi1 + 0.9, 0.3), (lo1 - 0.5, lo2 - 0.5)):
        qb, okb = lm.solve_batch([a], [b])
        qs, oks = per_sample(lm, [a], [b])
        assert okb[0] == oks[0]
        np.testing.assert_allclose(qb, qs, rtol=0, atol=1e-10)
    # empty and all-bad batches
    q0, ok0 = lm.solve_batch([], [])
    assert q0.shape == (0, lm.model.nq) and ok0.shape == (0,)
    assert lm.function_levers_batch(q0).shape == (0, 2, len(lm.functions))
    qn, okn = lm.solve_batch([np.nan, np.nan], 0.0)
    assert not okn.any() and np.all(np.isnan(qn))


def test_solve_batch_fallback_gives_the_per_sample_solve(lm):
    """Rows the batched Newton does not finish (here: no iteration allowed) and rows outside
    the warm-start table are solved by the per-sample solve: the same results."""
    pb, p4 = poses_in_box(lm, 40, 0.3, seed=27)
    q, ok = lm.solve_batch(pb, p4, max_iter=0)
    q_ps, ok_ps = per_sample(lm, pb, p4)
    np.testing.assert_array_equal(ok, ok_ps)
    np.testing.assert_allclose(q[ok], q_ps[ok], rtol=0, atol=1e-10)
    q2, ok2 = lm.solve_batch(pb, p4)  # outside the table's margin: the fallback too
    np.testing.assert_array_equal(ok2, ok_ps)
    np.testing.assert_allclose(q2[ok2], q_ps[ok_ps], rtol=0, atol=1e-10)


def test_batch_methods_leave_the_per_sample_state_and_build_the_table_once():
    """solve_batch (with fallback rows) and the lever batch change neither the last solution,
    the memos nor the Pinocchio data of the per-sample methods; the warm-start table is made on
    the first batch call and kept."""
    lm = LoaderModel()
    assert lm._table is None
    q0 = lm.solve(-0.2, 0.4)
    lev0 = lm.function_levers(q0)
    before = (lm._q_last.copy(), lm._memo, lm._s_memo, lm._j_memo,
              [np.array(lm.data.oMi[i].translation) for i in range(lm.model.njoints)])
    hi1 = lm.limits[lm.spec.j1][1]
    q, ok = lm.solve_batch([0.1, hi1 + 0.5, np.nan, 0.2], [0.2, 0.3, 0.0, 0.1], max_iter=1)
    lm.function_levers_batch(q)
    table = lm._table
    assert table is not None
    lm.solve_batch([0.0], [0.0])
    assert lm._table is table
    assert ok.tolist() == [True, True, False, True]
    np.testing.assert_array_equal(lm._q_last, before[0])
    assert lm._memo is before[1] and lm._s_memo is before[2] and lm._j_memo is before[3]
    for i in range(lm.model.njoints):
        np.testing.assert_array_equal(lm.data.oMi[i].translation, before[4][i])
    np.testing.assert_array_equal(lm.solve(-0.2, 0.4), q0)
    np.testing.assert_array_equal(lm.function_levers(q0), lev0)
