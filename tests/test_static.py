"""Tests for dynweisys.static (thesis 4.1): pressures → TQ1_meas, TQ2_meas.

Reference values come from (a) the thesis' law-of-sines levers eqs. 4.12–4.17, evaluated on pin
coordinates read from the URDF with yourdfpy (a parser independent of Pinocchio) and a
hand-solved four-bar (circle intersection), (b) hand-derived point-mass gravity torques, and
(c) Pinocchio's RNEA gravity torques through the model's static equilibrium (round trip).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yourdfpy

from dynweisys import hydraulics as hy
from dynweisys.flags import SampleFlag
from dynweisys.machine import reference_urdf
from dynweisys.model import GRAVITY, LoaderModel
from dynweisys.planar_reference import FrontLoaderGeometry
from dynweisys.static import StaticModel

BAR = 1e5


@pytest.fixture(scope="module")
def lm():
    return LoaderModel()


@pytest.fixture(scope="module")
def geo():
    """Planar (x, z) pin coordinates from the URDF, read with yourdfpy."""
    r = yourdfpy.URDF.load(str(reference_urdf()), build_scene_graph=False, load_meshes=False,
                           build_collision_scene_graph=False, load_collision_meshes=False)

    def xz(joint):
        t = r.joint_map[joint].origin[:3, 3]
        return np.array([t[0], t[2]])

    return {
        "base_bm": xz("boom_cyl_l_base"),  # K2
        "mount_bm": xz("boom_mount_l_fix"),  # K3
        "j2": xz("J2"),  # K3
        "base_bu": xz("bucket_cyl_l_base"),  # K3
        "pivot_o": xz("o_link_l_pivot"),  # K3
        "len_o": float(np.linalg.norm(xz("pin_io_l_fix"))),
        "kpin": xz("i_link_l_pin"),  # K4
        "len_i": float(np.linalg.norm(xz("i_link_l_end_fix"))),
        "payload": xz("payload_point_fix"),  # K4
    }


def rot(phi, p):
    """R_y(φ) on (x, z): x' = c x + s z, z' = −s x + c z (child → parent)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([c * p[0] + s * p[1], -s * p[0] + c * p[1]])


def cross_y(a, b):
    """y component of a × b for planar (x, z) vectors."""
    return a[1] * b[0] - a[0] * b[1]


def angle(u, v):
    return math.acos(np.clip(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)), -1.0, 1.0))


def io_pin_k3(geo, phi_4, near):
    """Four-bar by circle intersection: |X − pivot| = O, |X − K| = I; branch nearest ``near``."""
    po, k = geo["pivot_o"], geo["j2"] + rot(phi_4, geo["kpin"])
    d = np.linalg.norm(k - po)
    a = (geo["len_o"] ** 2 - geo["len_i"] ** 2 + d**2) / (2 * d)
    h = math.sqrt(geo["len_o"] ** 2 - a**2)
    e = (k - po) / d
    n = np.array([-e[1], e[0]])
    cands = [po + a * e + h * n, po + a * e - h * n]
    return min(cands, key=lambda x: np.linalg.norm(x - near)), k


def levers_thesis(lm, geo, phi_bm, phi_4, q):
    """(h1, TQ1 per N, |TQ2| per N, TQ2 per N signed) from eqs. 4.12–4.17 at one pose."""
    # J1 (eqs. 4.12–4.14): triangle J1, base (side A), mount (side B), cylinder Z1
    base = geo["base_bm"]
    mount = rot(phi_bm, geo["mount_bm"])
    A, B = np.linalg.norm(base), np.linalg.norm(mount)
    Z1 = np.linalg.norm(mount - base)
    phi_ab = angle(base, mount)
    h1 = A * B * math.sin(phi_ab) / Z1  # eq. 4.14 lever
    tq1_vec = cross_y(mount, (mount - base) / Z1)  # moment of a 1 N push about J1
    # J2 (eqs. 4.15–4.17), in K3
    io_model = lm.frame_placement(q, "pin_io_l").translation
    io_model_k3 = rot(-phi_bm, np.array([io_model[0], io_model[2]]))
    x, kpin = io_pin_k3(geo, phi_4, io_model_k3)
    assert np.linalg.norm(x - io_model_k3) < 1e-9  # the solver closes the same four-bar
    z2 = x - geo["base_bu"]
    u_o = x - geo["pivot_o"]
    u_i = x - kpin
    k_vec = kpin - geo["j2"]
    f_i = math.sin(angle(z2, u_o)) / math.sin(angle(u_i, u_o))  # eq. 4.15, per N
    tq2_mag = f_i * np.linalg.norm(k_vec) * math.sin(angle(u_i, k_vec))  # eqs. 4.16, 4.17
    # signed: moments about the O pivot on the pin, then the I-link force on the K pin
    fc = z2 / np.linalg.norm(z2)
    ui = u_i / np.linalg.norm(u_i)
    lam = -cross_y(u_o, fc) / cross_y(u_o, ui)
    tq2_vec = cross_y(k_vec, -lam * ui)
    return h1, tq1_vec, tq2_mag, tq2_vec


def random_poses(lm, n, seed, margin=0.03):
    rng = np.random.default_rng(seed)
    (lo1, hi1), (lo2, hi2) = lm.limits[lm.spec.j1], lm.limits[lm.spec.j2]
    out = []
    while len(out) < n:
        p1, p2 = rng.uniform(lo1, hi1), rng.uniform(lo2, hi2)
        try:
            s = lm.strokes(p1, p2)
        except ValueError:
            continue
        if all(c.stroke_min + margin < s[f] < c.stroke_max - margin
               for f in lm.functions for c in lm.spec.cylinders_of(f)):
            out.append((p1, p2))
    return out


def areas(lm, fn):
    cs = lm.spec.cylinders_of(fn)
    return sum(c.area_a for c in cs), sum(c.area_b for c in cs)


def pressures_for(lm, forces, p_low=5 * BAR):
    """Sensor pressures that give the function forces (eq. 4.3): low side at p_low."""
    out = {}
    for fn, f in forces.items():
        a_a, a_b = areas(lm, fn)
        if f >= 0:
            out[f"{fn}_b"] = p_low
            out[f"{fn}_a"] = (f + p_low * a_b) / a_a
        else:
            out[f"{fn}_a"] = p_low
            out[f"{fn}_b"] = (p_low * a_a - f) / a_b
    return out


# ------------------------------------------------------------------------------ levers


def test_torques_equal_law_of_sines_levers(lm, geo):
    sm = StaticModel(lm, friction=None)
    planar = FrontLoaderGeometry.from_urdf(reference_urdf())
    rng = np.random.default_rng(7)
    a_bm = areas(lm, "boom")
    a_bu = areas(lm, "bucket")
    for phi_bm, phi_4 in random_poses(lm, 20, seed=1):
        p = {"boom_a": rng.uniform(20, 200) * BAR, "boom_b": rng.uniform(0, 30) * BAR,
             "bucket_a": rng.uniform(0, 150) * BAR, "bucket_b": rng.uniform(0, 150) * BAR}
        f_bm = p["boom_a"] * a_bm[0] - p["boom_b"] * a_bm[1]
        f_bu = p["bucket_a"] * a_bu[0] - p["bucket_b"] * a_bu[1]
        r = sm.torques(phi_bm, phi_4, p, {"boom": 0.0, "bucket": 0.0})
        assert r.valid, r.reasons()
        assert r.f_cyl["boom"] == pytest.approx(f_bm, rel=1e-12)
        q = lm.solve(phi_bm, phi_4)
        h1, tq1_unit, tq2_mag, tq2_unit = levers_thesis(lm, geo, phi_bm, phi_4, q)
        # eq. 4.14, sign included: TQ1 = −|F| A B sin(φ_AB)/Z1 (the bucket cylinder adds nothing)
        assert tq1_unit == pytest.approx(-h1, rel=1e-12)
        assert r.tq1_meas == pytest.approx(-f_bm * h1, rel=1e-9)
        # eq. 4.17 magnitude; sign from the moment of the I-link force on the tool carrier
        assert abs(tq2_unit) == pytest.approx(tq2_mag, rel=1e-9)
        assert r.tq2_meas == pytest.approx(f_bu * tq2_unit, rel=1e-9)
        # and the lead's hand-derived reference module (eqs. 4.12–4.17) agrees
        assert r.tq1_meas == pytest.approx(planar.boom_torque(phi_bm, f_bm), rel=1e-9)
        assert r.tq2_meas == pytest.approx(planar.bucket_torque(phi_bm, phi_4, f_bu), rel=1e-9)


def test_batch_levers_and_seal_loads_equal_hand_formulas(lm, geo):
    """The levers and seal loads that the batch result exposes (for the gap diagnosis) are the
    law-of-sines levers of eqs. 4.14/4.17 and the seal loads of eq. 4.7 / fig. 4.10."""
    sm = StaticModel(lm, friction=None)
    poses = random_poses(lm, 6, seed=5)
    pb, p4 = np.array([p[0] for p in poses]), np.array([p[1] for p in poses])
    rng = np.random.default_rng(3)
    p = {k: rng.uniform(0, 150, len(poses)) * BAR for k in ("boom_a", "boom_b", "bucket_a", "bucket_b")}
    r = sm.torques_batch(pb, p4, p, {"boom": np.zeros(len(poses)), "bucket": np.zeros(len(poses))})
    for i, (phi_bm, phi_4) in enumerate(poses):
        h1, tq1_unit, tq2_mag, tq2_unit = levers_thesis(lm, geo, phi_bm, phi_4, lm.solve(phi_bm, phi_4))
        assert r.lever_j1["boom"][i] == pytest.approx(-h1, rel=1e-9)
        assert r.lever_j2["bucket"][i] == pytest.approx(tq2_unit, rel=1e-9)
        assert abs(r.lever_j2["bucket"][i]) == pytest.approx(tq2_mag, rel=1e-9)
        assert abs(r.lever_j1["bucket"][i]) < 1e-9  # the bucket cylinder sits on the boom
    for fn in ("boom", "bucket"):
        cs = lm.spec.cylinders_of(fn)
        a, b = p[f"{fn}_a"], p[f"{fn}_b"]
        np.testing.assert_allclose(r.seal_rod[fn], b * sum(c.area_seal_rod for c in cs), rtol=1e-12)
        np.testing.assert_allclose(r.seal_piston[fn], np.maximum(a, b) * sum(c.area_seal_piston for c in cs),
                                   rtol=1e-12)


# ------------------------------------------------------------------------------ round trip


def test_round_trip_static_equilibrium_gives_gravity_torques(lm, geo):
    sm = StaticModel(lm)  # thesis friction on, but v = 0 → tanh(0) = 0
    m_l = 1024.0
    f_up = np.array([0.0, GRAVITY])  # specific force at rest, (x, z) in K2
    for phi_bm, phi_4 in random_poses(lm, 8, seed=2):
        q = lm.solve(phi_bm, phi_4)
        tq_g = {}
        for m in (0.0, m_l):
            forces = lm.static_equilibrium(phi_bm, phi_4, m, lm.payload_point_k4)
            r = sm.torques(phi_bm, phi_4, pressures_for(lm, forces), {"boom": 0.0, "bucket": 0.0})
            assert r.valid, r.reasons()
            # Pinocchio RNEA gravity torques reduced to J1/J2 (what the cylinders must hold)
            tau = lm.joint_torques(q) + (lm.point_mass_tau(q, m, lm.payload_point_k4, [0, 0, GRAVITY])
                                         if m else 0.0)
            t1, t2 = lm.reduce(q, tau)
            assert r.tq1_meas == pytest.approx(t1, rel=1e-9)
            assert r.tq2_meas == pytest.approx(t2, rel=1e-9)
            tq_g[m] = (r.tq1_meas, r.tq2_meas)
        # hand-derived point-mass torques: TQ = [r × m f]_y about J1 and about J2
        j2 = rot(phi_bm, geo["j2"])
        p = rot(phi_bm, geo["j2"] + rot(phi_4, geo["payload"]))
        d1 = tq_g[m_l][0] - tq_g[0.0][0]
        d2 = tq_g[m_l][1] - tq_g[0.0][1]
        assert d1 == pytest.approx(cross_y(p, m_l * f_up), rel=1e-9)
        assert d2 == pytest.approx(cross_y(p - j2, m_l * f_up), rel=1e-9)


# ------------------------------------------------------------------------------ friction


def test_friction_compensation_and_apparent_payload_thesis_5_4(lm, capsys):
    """Empty loader, boom lifting at 0.01–0.11 m/s (thesis 5.4: ≈ 40 kg apparent payload).

    Sensor pressures are built forwards: load force from the model's equilibrium plus the
    thesis friction (eq. 4.11) at those pressures (fixed point), rod side back pressure rising
    with flow (fig. 4.7; 3 bar + 80 bar/(m/s) · v — our assumption).
    """
    comp = StaticModel(lm)
    raw = StaticModel(lm, friction=None)
    cyl = lm.spec.cylinders_of("boom")
    a_a, a_b = areas(lm, "boom")
    r_n = float(np.linalg.norm(lm.j2_position_k3))
    figures = []
    for phi_bm in (-0.5, 0.0, 0.4):
        load = lm.static_equilibrium(phi_bm, 0.0)
        q = lm.solve(phi_bm, 0.0)
        t_load = lm.cylinder_torques(q, load)
        for v in (0.01, 0.05, 0.11):
            p_b = 3 * BAR + 80 * BAR * v
            p_a = (load["boom"] + p_b * a_b) / a_a
            for _ in range(30):  # F_raw = F_load + F_friction(p_a, p_b, v)
                f_fr = hy.function_friction_force(p_a, p_b, v, cyl)
                p_a = (load["boom"] + f_fr + p_b * a_b) / a_a
            pb = pressures_for(lm, {"bucket": load["bucket"]})
            p = {"boom_a": p_a, "boom_b": p_b, **pb}
            vel = {"boom": v, "bucket": 0.0}
            rc, ru = comp.torques(phi_bm, 0.0, p, vel), raw.torques(phi_bm, 0.0, p, vel)
            # compensated: the structure's load torques again
            assert rc.tq1_meas == pytest.approx(t_load[0], rel=1e-9)
            assert rc.tq2_meas == pytest.approx(t_load[1], rel=1e-9)
            assert rc.f_friction["boom"] > 0 and rc.f_friction["bucket"] == 0.0
            # apparent payload of the friction share, [ΔTQ1 − ΔTQ2]_y / [r_N × g]_y
            # (eq. 4.42 at rest; a_L = (0, 0, g) in K2 rotated into K3)
            d = (ru.tq1_meas - rc.tq1_meas) - (ru.tq2_meas - rc.tq2_meas)
            denom = -r_n * math.cos(phi_bm) * GRAVITY
            m_app = d / denom
            m_app_flat = abs(d) / (r_n * 9.81)
            figures.append((phi_bm, v, m_app, m_app_flat))
            assert 10.0 < m_app < 120.0
    with capsys.disabled():
        print("\napparent payload from uncompensated friction, empty loader (thesis 5.4: ≈ 40 kg)")
        for phi_bm, v, m_app, m_flat in figures:
            print(f"  phi_bm={phi_bm:+.2f} rad v={v:.2f} m/s: {m_app:5.1f} kg "
                  f"(|ΔTQ|/(|r_N| 9.81) = {m_flat:5.1f} kg)")
    # friction grows with the back pressure, hence with speed (5.4)
    by_pose = {}
    for phi_bm, _v, m_app, _ in figures:
        by_pose.setdefault(phi_bm, []).append(m_app)
    for vals in by_pose.values():
        assert vals == sorted(vals)


def test_friction_sign_down_movement(lm):
    """Lowering (v < 0): the measured force is below the load, compensation adds friction back."""
    sm = StaticModel(lm)
    p = {"boom_a": 40 * BAR, "boom_b": 5 * BAR, "bucket_a": 10 * BAR, "bucket_b": 10 * BAR}
    up = sm.torques(0.0, 0.0, p, {"boom": 0.05, "bucket": 0.0})
    down = sm.torques(0.0, 0.0, p, {"boom": -0.05, "bucket": 0.0})
    assert up.f_friction["boom"] == pytest.approx(-down.f_friction["boom"], rel=1e-12)
    assert up.f_cyl["boom"] < up.f_raw["boom"] < down.f_cyl["boom"]
    expected = 2 * (0.12 * 40 * BAR * lm.spec.cylinders[0].area_seal_piston
                    + 0.07 * 5 * BAR * lm.spec.cylinders[0].area_seal_rod + 700.0)
    assert up.f_friction["boom"] == pytest.approx(expected * math.tanh(hy.K_TANH_DEFAULT * 0.05))


# ------------------------------------------------------------------------------ line drop


def test_line_drop_correction_restores_chamber_torques(lm):
    r_lam = 3.0e8  # Pa s/m³
    ld = hy.LineDrop(laminar={"boom": r_lam})
    sm = StaticModel(lm, friction=None, line_drop=ld)
    ref = StaticModel(lm, friction=None)
    a_a, a_b = areas(lm, "boom")
    chamber = {"boom_a": 60 * BAR, "boom_b": 8 * BAR, "bucket_a": 10 * BAR, "bucket_b": 12 * BAR}
    v = 0.1
    sensor = dict(chamber)
    sensor["boom_a"] = chamber["boom_a"] + r_lam * a_a * v  # eq. A.22 forwards
    sensor["boom_b"] = chamber["boom_b"] - r_lam * a_b * v
    got = sm.torques(0.1, 0.2, sensor, {"boom": v, "bucket": 0.0})
    want = ref.torques(0.1, 0.2, chamber)
    assert got.p_a["boom"] == pytest.approx(chamber["boom_a"], rel=1e-12)
    assert got.tq1_meas == pytest.approx(want.tq1_meas, rel=1e-9)
    assert got.tq2_meas == pytest.approx(want.tq2_meas, rel=1e-9)
    # the line drop needs the velocity: missing velocity flags the sample
    r = sm.torques(0.1, 0.2, sensor, None)
    assert r.flags == SampleFlag.VELOCITY_INVALID and math.isnan(r.tq1_meas)


# ------------------------------------------------------------------------------ flags


def _batch_inputs(lm, n=12, seed=5):
    rng = np.random.default_rng(seed)
    poses = random_poses(lm, n, seed=seed)
    phi_bm = np.array([p[0] for p in poses])
    phi_4 = np.array([p[1] for p in poses])
    p = {"boom_a": rng.uniform(20, 150, n) * BAR, "boom_b": rng.uniform(1, 20, n) * BAR,
         "bucket_a": rng.uniform(1, 100, n) * BAR, "bucket_b": rng.uniform(1, 100, n) * BAR}
    v = {"boom": rng.uniform(-0.1, 0.1, n), "bucket": rng.uniform(-0.1, 0.1, n)}
    return phi_bm, phi_4, p, v


def test_flags_nan_range_velocity_position(lm):
    sm = StaticModel(lm)
    phi_bm, phi_4, p, v = _batch_inputs(lm)
    p["boom_a"][1] = np.nan
    p["bucket_b"][2] = 400 * BAR
    p["boom_b"][3] = -5 * BAR
    v["bucket"][4] = np.inf
    phi_bm[5] = np.nan
    phi_4[6] = lm.limits[lm.spec.j2][1] + 0.5
    p["boom_b"][7] = -1 * BAR  # noise below zero within tolerance: fine
    r = sm.torques_batch(phi_bm, phi_4, p, v)
    F = SampleFlag
    expected = {1: F.PRESSURE_MISSING, 2: F.PRESSURE_RANGE, 3: F.PRESSURE_RANGE,
                4: F.VELOCITY_INVALID, 5: F.POSITION_UNKNOWN, 6: F.POSITION_UNKNOWN}
    assert r.tq1_meas.shape == r.tq2_meas.shape == r.flags.shape == (12,)
    for i in range(12):
        assert r.flags[i] == int(expected.get(i, F.OK)), (i, r.reasons(i))
        assert np.isfinite(r.tq1_meas[i]) == (i not in expected)
        assert np.isfinite(r.tq2_meas[i]) == (i not in expected)
    assert np.isnan(r.f_cyl["boom"][1]) and np.isfinite(r.f_cyl["bucket"][1])
    assert np.isnan(r.f_cyl["bucket"][4]) and np.isfinite(r.f_cyl["boom"][4])
    assert np.isfinite(r.f_cyl["boom"][5])  # pose unknown: forces still known
    assert r.reasons(5) == ["loader position unknown or not assemblable"]

    # without friction (and line drop) the velocity is not used, so it is not flagged
    r0 = StaticModel(lm, friction=None).torques_batch(phi_bm, phi_4, p, v)
    assert r0.flags[4] == 0 and np.isfinite(r0.tq1_meas[4])
    # a missing pressure channel flags every sample, nothing raises
    p_missing = {k: x for k, x in p.items() if k != "bucket_a"}
    rm = sm.torques_batch(phi_bm, phi_4, p_missing, v)
    assert np.all(rm.flags & int(F.PRESSURE_MISSING)) and np.all(np.isnan(rm.tq2_meas))
    # a missing velocity channel with friction on
    rv = sm.torques_batch(phi_bm, phi_4, p, {"boom": v["boom"]})
    assert np.all(rv.flags & int(F.VELOCITY_INVALID))


def test_end_stroke_flagged_and_only_those(lm):
    sm = StaticModel(lm, end_stroke_margin=0.01)
    c_bm, c_bu = lm.spec.cylinders_of("boom")[0], lm.spec.cylinders_of("bucket")[0]
    mid_bu = 0.5 * (c_bu.stroke_min + c_bu.stroke_max)
    mid_bm = 0.5 * (c_bm.stroke_min + c_bm.stroke_max)
    cases = [  # (boom stroke, bucket stroke, flagged?)
        (c_bm.stroke_min + 0.005, mid_bu, True),
        (c_bm.stroke_min + 0.015, mid_bu, False),
        (c_bm.stroke_max - 0.002, mid_bu, True),
        (c_bm.stroke_max - 0.02, mid_bu, False),
        (mid_bm, c_bu.stroke_min, True),
        (mid_bm, c_bu.stroke_min + 0.012, False),
        (mid_bm, c_bu.stroke_max - 0.009, True),
        (mid_bm, mid_bu, False),
    ]
    poses = np.array([lm.angles_from_strokes(a, b) for a, b, _ in cases])
    n = len(cases)
    p = {"boom_a": np.full(n, 50 * BAR), "boom_b": np.full(n, 5 * BAR),
         "bucket_a": np.full(n, 20 * BAR), "bucket_b": np.full(n, 20 * BAR)}
    v = {"boom": np.zeros(n), "bucket": np.zeros(n)}
    r = sm.torques_batch(poses[:, 0], poses[:, 1], p, v)
    for i, (_, _, flagged) in enumerate(cases):
        assert r.flags[i] == (int(SampleFlag.END_STROKE) if flagged else 0), (i, r.reasons(i))
        assert np.isnan(r.tq1_meas[i]) == flagged
    # a wider margin flags more
    r2 = StaticModel(lm, end_stroke_margin=0.02).torques_batch(poses[:, 0], poses[:, 1], p, v)
    assert r2.flags[1] == int(SampleFlag.END_STROKE) and r2.flags[7] == 0


def test_batch_equals_per_sample_loop(lm):
    sm = StaticModel(lm, line_drop=hy.LineDrop(laminar={"boom": 2e8, "bucket": 1e8}))
    phi_bm, phi_4, p, v = _batch_inputs(lm, n=10, seed=9)
    p["bucket_a"][3] = np.nan
    phi_bm[6] = np.nan
    r = sm.torques_batch(phi_bm, phi_4, p, v)
    for i in range(10):
        ri = sm.torques(phi_bm[i], phi_4[i], {k: x[i] for k, x in p.items()},
                        {k: x[i] for k, x in v.items()})
        assert int(ri.flags) == r.flags[i]
        for a, b in ((ri.tq1_meas, r.tq1_meas[i]), (ri.tq2_meas, r.tq2_meas[i]),
                     (ri.f_cyl["boom"], r.f_cyl["boom"][i]), (ri.f_friction["bucket"], r.f_friction["bucket"][i])):
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-9)


def test_given_kinematics_equal_solving_the_chain_and_flag_what_does_not_assemble(lm):
    """The weigher hands the position detector's strokes and levers to the static model instead of
    solving the chain twice: same torques and flags as solving, a NaN lever (the chain did not
    assemble there) flags the pose unknown, an end stroke is still found from the given strokes."""
    sm = StaticModel(lm, end_stroke_margin=0.01)
    phi_bm, phi_4, p, v = _batch_inputs(lm, n=10, seed=11)
    c_bm, c_bu = lm.spec.cylinders_of("boom")[0], lm.spec.cylinders_of("bucket")[0]
    phi_bm[2], phi_4[2] = lm.angles_from_strokes(c_bm.stroke_min + 0.004, 0.5 * (c_bu.stroke_min + c_bu.stroke_max))
    # per-sample kinematics as PositionDetector.run stacks them (stroke_<fn>, lever_j1/j2_<fn>)
    kin = {f"{w}_{fn}": np.full(10, np.nan) for fn in lm.functions for w in ("stroke", "lever_j1", "lever_j2")}
    for i in range(10):
        q = lm.solve(phi_bm[i], phi_4[i], check_limits=False)
        lev = lm.function_levers(q)
        for k, fn in enumerate(lm.functions):
            kin[f"stroke_{fn}"][i] = lm.strokes(0, 0, q=q)[fn]
            kin[f"lever_j1_{fn}"][i], kin[f"lever_j2_{fn}"][i] = lev[:, k]
    kin["lever_j2_bucket"][7] = np.nan
    r = sm.torques_batch(phi_bm, phi_4, p, v)
    rk = sm.torques_batch(phi_bm, phi_4, p, v, kinematics=kin)
    assert r.flags[2] == int(SampleFlag.END_STROKE) == rk.flags[2]
    assert rk.flags[7] == int(SampleFlag.POSITION_UNKNOWN) and r.flags[7] == 0 and np.isnan(rk.tq1_meas[7])
    keep = np.arange(10) != 7
    assert np.array_equal(r.flags[keep], rk.flags[keep])
    np.testing.assert_allclose(rk.tq1_meas[keep], r.tq1_meas[keep], rtol=1e-10, atol=1e-6)
    np.testing.assert_allclose(rk.tq2_meas[keep], r.tq2_meas[keep], rtol=1e-10, atol=1e-6)
    with pytest.raises(ValueError, match="lever_j1_boom"):
        sm.torques_batch(phi_bm, phi_4, p, v, kinematics={**kin, "lever_j1_boom": np.zeros(3)})


def test_single_sample_none_values_and_constructor_errors(lm):
    sm = StaticModel(lm)
    r = sm.torques(0.0, 0.0, {"boom_a": None, "boom_b": 5 * BAR, "bucket_a": 1e6, "bucket_b": 1e6},
                   {"boom": 0.0, "bucket": None})
    assert r.flags == SampleFlag.PRESSURE_MISSING | SampleFlag.VELOCITY_INVALID
    assert math.isnan(r.tq1_meas) and math.isnan(r.tq2_meas)
    assert sm.pressure_keys() == ["boom_a", "boom_b", "bucket_a", "bucket_b"]
    with pytest.raises(ValueError, match="end_stroke_margin"):
        StaticModel(lm, end_stroke_margin=-0.01)
    with pytest.raises(ValueError, match="pressure_range"):
        StaticModel(lm, pressure_range=(3e7, 0.0))
    with pytest.raises(TypeError, match="FrictionCoefficients"):
        StaticModel(lm, friction={"k1": 0.1})
    with pytest.raises(ValueError, match="expected \\(3,\\)"):
        sm.torques_batch(np.zeros(3), np.zeros(3), {"boom_a": np.zeros(2)})
