"""Tests of the plant (dynweisys.sim.mechanics / plant / scenarios).

Independent references: the estimator's Pinocchio model (LoaderModel) for the statics, the
analytic hydraulic spring of sim.hydraulics with MuJoCo's own mass matrix for the oscillation
frequency, and each effect's physics for its sign. Default-run tests simulate a few seconds.

The slow benchmark at the end is marked ``@pytest.mark.slow`` and only runs with
``DYNWEISYS_SLOW=1`` (register the marker in pyproject: ``markers = ["slow: long simulations"]``).
Run it directly with ``python tests/test_plant.py`` to print seconds per simulated minute.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from dynweisys.model import LoaderModel
from dynweisys.recording import load_ground_truth, load_recording
from dynweisys.sim import scenarios as S
from dynweisys.sim.effects import PlantEffects
from dynweisys.sim.mechanics import AsBuilt, Terrain, build_mechanics
from dynweisys.sim.mechanics import known_weight as weight
from dynweisys.sim.plant import Plant

POSE = (-0.3, 0.2)  # phi_bm, phi_4 [rad]: boom slightly up, tool carrier slightly dumped


@pytest.fixture(scope="module")
def loader_model():
    return LoaderModel()


def _function_forces(plant: Plant, pressures: np.ndarray) -> dict[str, float]:
    """p_A ΣA_A − p_B ΣA_B per function from (p_A, p_B) pairs in function order [N]."""
    out = {}
    for i, f in enumerate(plant.functions):
        P = plant.hyd[f].params
        out[f] = pressures[2 * i] * P.area_a.sum() - pressures[2 * i + 1] * P.area_b.sum()
    return out


@pytest.mark.parametrize("mass", [0.0, 1024.0])
def test_rest_pressures_match_static_equilibrium(loader_model, mass):
    """Every effect off, nominal as-built: after settling on its tyres, the pressures at the
    sensors give the cylinder forces that LoaderModel.static_equilibrium (Pinocchio, a
    different engine and formulation) predicts for the pose and gravity direction, to 0.5 %."""
    p = Plant(effects=PlantEffects(), as_built=AsBuilt.nominal(), payload=weight(mass) if mass else None, seed=3)
    p.reset(phi_bm=POSE[0], phi_4=POSE[1])
    for _ in range(500):
        p.step({"boom": 0.0, "bucket": 0.0})
    mech = p.mech
    assert abs(mech.phi_bm - POSE[0]) < 2e-4 and abs(mech.phi_4 - POSE[1]) < 2e-4
    cog = mech.load_cog_k4() if mass else (0.0, 0.0, 0.0)
    want = loader_model.static_equilibrium(mech.phi_bm, mech.phi_4, mass, cog, mech.gravity_k2())
    got = _function_forces(p, p.true_pressures())
    for f in p.functions:
        assert got[f] == pytest.approx(want[f], rel=5e-3, abs=50.0), f
    # the chassis stands level-ish on its tyres and every tyre carries load
    assert np.all(mech.tyre_force[:, 2] > 0)


def test_mujoco_statics_equal_pinocchio_statics(loader_model):
    """The plant's own static solver (virtual work on MuJoCo's closure Jacobian) against
    Pinocchio's reduction: both exact, so 1e-6 relative."""
    mech = build_mechanics(loader_model.spec, payload=weight(1524), fixed_base=True)
    q = loader_model.solve(-0.5, 0.6)
    guess = {loader_model.model.names[i]: float(q[loader_model.model.joints[i].idx_q])
             for i in range(1, loader_model.model.njoints)}
    err = mech.assemble({"J1": -0.5, "J2": 0.6}, guess)
    assert err < 1e-10
    got = mech.static_cylinder_forces()
    want = loader_model.static_equilibrium(-0.5, 0.6, 1524, loader_model.payload_point_k4)
    for f in want:
        assert got[f] == pytest.approx(want[f], rel=1e-6)


def test_imu_reads_gravity_in_sensor_axes_at_rest(loader_model):
    """At rest every IMU reads the specific force −g expressed in its own axes; the sensor
    axes come from Pinocchio's placement of the URDF IMU frames (independent of MuJoCo's URDF
    import), gravity in K2 from the plant's chassis attitude."""
    sc = S.hold(duration=0.3, payload_mass=306.0, boom=0.4, bucket=0.3)
    p = Plant(effects=PlantEffects(), as_built=AsBuilt.nominal(), payload=sc.payload, seed=0)
    rec, tr = p.run(sc)
    mech = p.mech
    q = loader_model.solve(mech.phi_bm, mech.phi_4)
    f_k2 = -mech.gravity_k2()
    for imu in p.machine.imus:
        R = loader_model.frame_placement(q, imu.frame).rotation  # sensor axes → K2
        want = R.T @ f_k2
        key = imu.name.lower()
        for j, ax in enumerate(("ax", "ay", "az")):
            if ax in imu.axes:
                assert np.median(rec[f"{key}_{ax}"]) == pytest.approx(want[j], abs=5e-3), (imu.name, ax)


def test_imu_specific_force_matches_finite_differences():
    """While the boom and bucket move and the machine drives off, MuJoCo's accelerometer at
    S4 equals Rᵀ (ẍ − g) with ẍ the second difference of the IMU site's world position and R
    its orientation: the recorded channels really are specific force in sensor axes
    (tolerance 0.05 m/s² against peaks of ≈15 m/s²; measured ≈0.01)."""
    p = Plant(effects=PlantEffects(), payload=weight(1024), seed=0)
    p.reset(phi_bm=POSE[0], phi_4=POSE[1])
    d = p.mech.data
    sid = p.mech.imu_sites["S4"]
    i_imu = [s.name for s in p.machine.imus].index("S4")
    pos, rot, acc = [], [], []
    for k in range(800):
        u = 1.0 if k < 400 else -1.0
        p.step({"boom": u, "bucket": -u}, travel_speed=1.0 if k > 200 else 0.0)
        pos.append(d.site_xpos[sid].copy())  # after the step: kinematics of the step's start
        rot.append(d.site_xmat[sid].reshape(3, 3).copy())
        acc.append(p.true_imu()[i_imu, :3])
    pos, rot, acc = np.array(pos), np.array(rot), np.array(acc)
    a = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) / p.timestep**2
    f = np.einsum("kji,kj->ki", rot[1:-1], a - np.array([0.0, 0.0, -p.mech.gravity]))
    assert np.abs(acc).max() > 5.0
    np.testing.assert_allclose(acc[1:-1], f, atol=0.05)


def test_terrain_gradient_matches_finite_differences():
    """The analytic terrain gradient (slopes + cosine bumps) against central differences."""
    t = Terrain(0.05, -0.02, (S.Bump(1.0, 0.5, 0.05, 0.8), S.Bump(1.2, 0.4, -0.03, 0.5)))
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0.4, 1.6, 50), rng.uniform(0.0, 1.0, 50)
    z, gx, gy = t.height_and_gradient(x, y)
    e = 1e-6
    np.testing.assert_allclose(z, t.height(x, y), atol=1e-15)
    np.testing.assert_allclose(gx, (t.height(x + e, y) - t.height(x - e, y)) / (2 * e), atol=1e-7)
    np.testing.assert_allclose(gy, (t.height(x, y + e) - t.height(x, y - e)) / (2 * e), atol=1e-7)


def test_load_rests_on_ground_then_lifts_off(loader_model):
    """A load set down below its touch pose is carried by the ground (truth: supported ≈ 0,
    ground force ≈ weight) and after lifting by the loader alone (supported = 1)."""
    from dataclasses import replace

    m = loader_model.spec
    b = S.ScenarioBuilder(m, {"boom": 0.12, "bucket": 0.0})
    pl = weight(1024.0)
    cog = S._payload_point(m)
    pl = replace(pl, ground_clearance=S.ground_clearance(m, b, 0.07, 0.0, cog), ground_stiffness=2e5)
    b.hold(0.3).move(0.06, boom=0.05).hold(1.0).move(0.06, boom=0.2).hold(1.0)
    sc = b.build("ground", payload=pl)
    p = Plant(effects=PlantEffects(), payload=pl, seed=0)
    rec, tr = p.run(sc)
    on = (tr.time > 1.0) & (tr.time < 1.6)
    assert np.median(tr["payload_supported"][on]) < 0.3
    assert np.median(tr["load_ground_force"][on]) > 0.7 * 1024 * 9.81
    up = tr.time > sc.duration - 0.5
    assert np.all(tr["payload_supported"][up] == 1.0)
    # while the ground carries the load, the boom cylinders carry far less
    cyl = m.cylinders_of("boom")[0]
    force = rec["p_boom_a"] * cyl.area_a - rec["p_boom_b"] * cyl.area_b
    assert np.median(force[on]) < 0.6 * np.median(force[up])


def test_realistic_plant_lift_off_is_smooth():
    """All effects on (friction, bearings, elastic hinges, sensors…), a 1.5 t load set down and
    lifted off the ground: loop closures < 0.1 mm and no numerical chatter of the linkage
    (stroke-rate change per 10 ms sample < 0.05 m/s; chatter showed ≈0.2)."""
    sc = S.working_cycle(payload_mass=1524.0)
    sc.duration = 5.0
    p = Plant(effects=PlantEffects.realistic(), payload=sc.payload, terrain=sc.terrain, seed=0)
    rec, tr = p.run(sc)
    assert np.nanmax(tr["closure_error"]) < 1e-4
    for c in p.machine.cylinders:
        assert np.abs(np.diff(tr[f"stroke_rate_{c.name}"])).max() < 0.05, c.name
    assert all(np.isfinite(v).all() for v in rec.channels.values())


def test_closure_error_while_moving():
    """Boom up and bucket in at high speed (and the end stops): loop closures stay < 0.1 mm."""
    p = Plant(effects=PlantEffects(), payload=weight(1024), seed=1)
    p.reset(phi_bm=POSE[0], phi_4=POSE[1])
    errs, s0 = [], p.mech.strokes().copy()
    for k in range(1500):
        p.step({"boom": 1.0, "bucket": -1.0 if k < 800 else 1.0})
        errs.append(p.mech.closure_error())
    assert max(errs) < 1e-4
    moved = p.mech.strokes() - s0
    assert moved[0] > 0.1  # the boom really moved (≈ 0.13 m/s)


def test_hydraulic_stiffness_frequency():
    """Valves closed: the small oscillation frequencies equal sqrt(eig(M_s⁻¹ K_h)), with K_h the
    analytic hydraulic springs k_h = β(A_A²/V_A + A_B²/V_B) of sim.hydraulics per function and
    M_s the loader's reduced mass matrix in stroke coordinates taken from MuJoCo's own joint
    inertia matrix (mj_fullM) and the closure null space. Tolerance 10 % (measured ≈0.5 %)."""
    p = Plant(effects=PlantEffects(), payload=weight(1024), fixed_base=True, seed=0)
    p.reset(phi_bm=POSE[0], phi_4=POSE[1])
    s = p.mech.strokes()
    K = np.diag([p.hyd[f].stiffness(s[p._fn_cyl[f]]) for f in p.functions])
    M = p.reduced_mass_matrix()
    w2, V = np.linalg.eig(np.linalg.solve(M, K))
    order = np.argsort(w2.real)
    f_pred = np.sqrt(w2.real[order]) / (2 * np.pi)
    V = V.real[:, order]
    T, vadr = p.stroke_coordinates()
    dt = p.timestep
    for mode in range(2):
        p.reset(phi_bm=POSE[0], phi_4=POSE[1])
        p.mech.data.qvel[vadr] = T @ (V[:, mode] / np.abs(V[:, mode]).max() * 2e-3)
        n = int(round(4.0 / f_pred[mode] / dt))  # four periods
        x = np.empty(n)
        j = int(np.argmax(np.abs(V[:, mode])))
        for k in range(n):
            p.step({f: 0.0 for f in p.functions})
            x[k] = p.mech.strokes()[p._fn_cyl[p.functions[j]][0]]
        x -= x.mean()
        zc = np.flatnonzero(np.diff(np.sign(x)) != 0)
        f_meas = (len(zc) - 1) / 2 / ((zc[-1] - zc[0]) * dt)
        assert f_meas == pytest.approx(f_pred[mode], rel=0.10), (mode, f_meas, f_pred[mode])


@pytest.fixture(scope="module")
def boom_up_runs():
    """A 3-s boom-up movement with 1024 kg, simulated once per effect switched on alone."""
    sc = S.configuration_1(payload_mass=1024.0, speeds=(0.08,), low=0.2, high=0.45, dwell=0.4)
    sc.duration = 3.0
    runs = {}
    for name in (None, "seal_friction", "line_pressure_drop", "imu_bias", "imu_scale", "sensor_time_lag"):
        fx = PlantEffects() if name is None else PlantEffects().enable(name)
        p = Plant(effects=fx, as_built=AsBuilt.nominal(), payload=sc.payload, seed=5)
        runs[name] = p.run(sc)
    return sc, runs


def _moving(truth, function="boom"):
    v = truth[f"stroke_rate_{function}_cyl_l"]
    return np.abs(v) > 0.03


def test_effect_seal_friction_raises_lift_pressure(boom_up_runs):
    """Seal friction opposes the extension: the piston-side pressure needed to lift is higher,
    by about the friction force / A_A."""
    _, runs = boom_up_runs
    rec0, tr0 = runs[None]
    rec1, tr1 = runs["seal_friction"]
    mv = _moving(tr0) & _moving(tr1)
    assert mv.sum() > 50
    dp = np.median(rec1["p_boom_a"][mv] - rec0["p_boom_a"][mv])
    fr = np.median(tr1["friction_boom_cyl_l"][mv])
    assert fr > 500.0  # thesis eq. 4.10 gives ≥ 700 N per cylinder
    assert np.all(tr0["friction_boom_cyl_l"] == 0.0)
    area_a = LoaderModel().spec.cylinders_of("boom")[0].area_a
    # the truth's cylinder force is sim.hydraulics' F = p_A A_A − p_B A_B − F_friction
    from dynweisys.sim.hydraulics import HydraulicFunction, HydraulicFunctionParams, HydraulicState

    cyls = LoaderModel().spec.cylinders_of("boom")
    hyd = HydraulicFunction(HydraulicFunctionParams.from_cylinders(cyls))
    i = int(np.flatnonzero(mv)[len(np.flatnonzero(mv)) // 2])
    st = HydraulicState(p_a=tr1["p_boom_a_chamber"][i], p_b=tr1["p_boom_b_chamber"][i])
    want = hyd.cylinder_forces(st, [tr1[f"friction_{c.name}"][i] for c in cyls])
    np.testing.assert_allclose([tr1[f"force_{c.name}"][i] for c in cyls], want, rtol=1e-12)
    assert dp > 0.0
    assert dp == pytest.approx(fr / area_a, rel=0.5)


def test_effect_line_drop(boom_up_runs):
    """With a sensor line, the sensor reads above the chamber on the side oil flows into (A,
    extending) and below it on the side oil leaves (B); without it they are equal."""
    _, runs = boom_up_runs
    rec0, tr0 = runs[None]
    rec1, tr1 = runs["line_pressure_drop"]
    mv = _moving(tr1)
    np.testing.assert_allclose(rec0["p_boom_a"], tr0["p_boom_a_sensor_true"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(tr0["p_boom_a_sensor_true"], tr0["p_boom_a_chamber"], rtol=1e-12, atol=1e-3)
    assert np.median((rec1["p_boom_a"] - tr1["p_boom_a_chamber"])[mv]) > 0.05e5
    assert np.median((rec1["p_boom_b"] - tr1["p_boom_b_chamber"])[mv]) < -0.05e5


def test_effect_imu_bias_and_scale(boom_up_runs):
    """IMU bias shifts and scale error multiplies the reading by the realised parameters
    (stored in the truth's meta); without errors the reading is the true specific force."""
    _, runs = boom_up_runs
    rec0, tr0 = runs[None]
    np.testing.assert_allclose(rec0["s3_az"], tr0["s3_az_true"], atol=1e-9)
    rec1, tr1 = runs["imu_bias"]
    b = tr1.meta["imu_params"]["S3"]["accel_bias"]
    assert abs(b[2]) > 0
    np.testing.assert_allclose(rec1["s3_az"] - tr1["s3_az_true"], b[2], atol=1e-9)
    rec2, tr2 = runs["imu_scale"]
    s = tr2.meta["imu_params"]["S3"]["accel_scale"]
    np.testing.assert_allclose(rec2["s3_az"], (1 + s[2]) * tr2["s3_az_true"], rtol=1e-9, atol=1e-9)


def test_effect_time_lag(boom_up_runs):
    """With the CAN delay on, the IMU reading equals the true signal shifted by the delay."""
    _, runs = boom_up_runs
    rec, tr = runs["sensor_time_lag"]
    delay = tr.meta["imu_params"]["S3"]["delay"]
    assert delay > 0.005
    t = tr.time
    shifted = np.interp(t - delay, t, tr["s3_gy_true"])
    err_shifted = np.nanmax(np.abs(rec["s3_gy"] - shifted)[t > delay + 0.05])
    err_plain = np.nanmax(np.abs(rec["s3_gy"] - tr["s3_gy_true"])[t > delay + 0.05])
    assert err_plain > 5 * err_shifted


def test_effect_elastic_deflection_statics():
    """Elastic deflection on: the tool carrier's compliant hinge deflects by the payload's
    gravity moment about it divided by its stiffness (θ = x_cog m g / k, hinge at J2), the
    plant starts at rest, and the boom hinge bends the same way (load down)."""
    fx = PlantEffects().enable("elastic_deflection")
    p = Plant(effects=fx, payload=weight(1024.0), fixed_base=True, seed=0)
    p.reset(phi_bm=POSE[0], phi_4=POSE[1])
    mech = p.mech
    assert mech.bend_joints == ["boom_bend", "tool_carrier_bend"]
    d = mech.data
    b = mech.load_body
    j = mech.model.joint("tool_carrier_bend").id
    lever = d.xipos[b][0] - d.xanchor[j][0]  # horizontal lever about the hinge (fixed base: world = K2)
    want = lever * 1024.0 * mech.gravity / fx.elastic_deflection.tool_carrier_stiffness
    assert mech.joint_value("tool_carrier_bend") == pytest.approx(want, rel=0.02)
    assert mech.joint_value("boom_bend") > 0.0
    th0 = mech.joint_value("tool_carrier_bend")
    for _ in range(300):
        p.step({"boom": 0.0, "bucket": 0.0})
    assert mech.joint_value("tool_carrier_bend") == pytest.approx(th0, rel=0.05)
    assert abs(mech.phi_bm - POSE[0]) < 2e-4


def test_load_sensing_supply_keeps_outlet_pressure_low(loader_model):
    """Load-sensing pump (default): lifting the empty boom, the rod side (outlet) sits at a few
    bar that grow with the flow (return line, thesis fig. 4.7 / 5.4); the pump runs at load +
    margin. A constant-pressure supply throttles the surplus in both metering edges and
    pressurises the outlet side to ≈ 0.56 (p_relief − p_A)."""
    b = S.ScenarioBuilder(loader_model.spec, {"boom": 0.1, "bucket": 0.2})
    b.hold(0.3).move(0.02, boom=0.17).move(0.09, boom=0.5).hold(0.2)
    sc = b.build("ls")
    out = {}
    for mode in ("load_sensing", "constant_pressure"):
        p = Plant(effects=PlantEffects(), supply=mode, seed=0)
        rec, tr = p.run(sc)
        v = tr["stroke_rate_boom_cyl_l"]
        slow, fast = (v > 0.015) & (v < 0.025), (v > 0.08) & (v < 0.1)
        assert slow.sum() > 30 and fast.sum() > 30
        out[mode] = (np.median(rec["p_boom_b"][slow]), np.median(rec["p_boom_b"][fast]),
                     np.median(rec["p_boom_a"][slow]), np.median(tr["pump_pressure"][slow]))
    pb_slow, pb_fast, pa_slow, pump = out["load_sensing"]
    assert pb_slow < 15e5 and pb_fast > pb_slow
    assert pump == pytest.approx(pa_slow + p.ls_margin, abs=5e5)
    assert out["constant_pressure"][0] > 3 * pb_slow


def test_terrain_slope_tilts_gravity():
    """On a 5° uphill slope the chassis pitches nose up: gravity in K2 gets a −x component
    g·sin(5°) (within the tyre deflection's share)."""
    import math

    p = Plant(effects=PlantEffects(), terrain=Terrain(slope_x=math.radians(5.0)), seed=0)
    p.reset(phi_bm=POSE[0], phi_4=POSE[1])
    g = p.mech.gravity_k2()
    assert g[0] == pytest.approx(-9.80665 * math.sin(math.radians(5.0)), rel=0.1)
    for _ in range(300):
        p.step({"boom": 0.0, "bucket": 0.0})
    assert abs(p.mech.data.qpos[0]) < 0.01  # held on the slope by the tyre/ground springs


def test_simulate_main_writes_recording_and_separate_truth(tmp_path):
    """simulate_main: a recording without truth channels and a separate truth file."""
    out = S.simulate_main("hold", seed=2, out_dir=tmp_path, duration=0.5, payload_mass=306.0,
                          effects="imu_noise")
    rec = load_recording(out["recording"])
    truth = load_ground_truth(out["recording"])
    assert rec.meta["sample_rate"] == 100.0 and len(rec) == 51
    assert not any(k.startswith(("payload", "force_", "friction_", "phi_")) for k in rec.channels)
    assert set(rec.channels) >= {"p_boom_a", "p_boom_b", "p_bucket_a", "p_bucket_b", "s3_ax", "s3_az", "s3_gy",
                                 "s3_dgy", "s2_gz"}
    assert np.all(truth["payload_mass"] == 306.0)
    assert "imu_noise" in truth.meta["effects_on"]
    assert np.std(rec["s2_az"]) > 0.01  # noise is on


def test_same_seed_same_recording():
    """Seeded: two plants with the same seed give identical recordings (noise, IMU errors,
    as-built draw); another seed gives other noise."""
    sc = S.hold(duration=0.2, payload_mass=306.0)
    fx = PlantEffects().enable("imu_noise", "pressure_sensor_errors", "imu_bias", "inertia_error")
    r1, _ = Plant(effects=fx, payload=sc.payload, seed=7).run(sc)
    r2, _ = Plant(effects=fx, payload=sc.payload, seed=7).run(sc)
    r3, _ = Plant(effects=fx, payload=sc.payload, seed=8).run(sc)
    assert r1.equals(r2)
    assert not np.allclose(r1["s3_az"], r3["s3_az"])


def test_scenario_registry_builds():
    """Every registered scenario builds with its defaults and references stay in stroke range."""
    lm = LoaderModel()
    for name, fn in S.SCENARIOS.items():
        sc = fn(seed=1)
        assert sc.duration > 0, name
        for f, pts in sc.waypoints.items():
            c = lm.spec.cylinders_of(f)[0]
            assert all(c.stroke_min <= s <= c.stroke_max for _, s in pts), (name, f)


@pytest.mark.parametrize("name", ["test_configuration_3", "swinging_load", "bale_handling", "multi_truck_job"])
def test_scenarios_run(name):
    """A few scenarios with changing or special payloads run (first 1.5 s), all effects on."""
    sc = S.SCENARIOS[name](seed=1)
    sc.duration = 1.5
    rec, tr = Plant(effects=PlantEffects.realistic(), payload=sc.payload, terrain=sc.terrain, seed=1).run(sc)
    assert all(np.isfinite(v).all() for v in rec.channels.values())
    assert np.nanmax(tr["closure_error"]) < 1e-4
    assert np.all(tr["tool_mass"] == sc.payload.tool_mass)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("DYNWEISYS_SLOW"), reason="slow: set DYNWEISYS_SLOW=1")
@pytest.mark.parametrize("name", sorted(S.SCENARIOS))
def test_every_scenario_runs_fully(name):
    sc = S.SCENARIOS[name](seed=1)
    rec, tr = Plant(effects=PlantEffects.realistic(), payload=sc.payload, terrain=sc.terrain, seed=1).run(sc)
    assert all(np.isfinite(v).all() for v in rec.channels.values())
    assert np.nanmax(tr["closure_error"]) < 1e-4


def benchmark_working_cycle(duration: float = 60.0, effects: str = "realistic") -> float:
    """Seconds of wall time per 60 simulated seconds of working cycles (prints and returns)."""
    sc = S.working_cycle(cycles=2)
    sc.duration = min(sc.duration, duration)
    plant = Plant(effects=S.resolve_effects(effects), payload=sc.payload, terrain=sc.terrain, seed=0)
    t0, c0 = time.perf_counter(), time.process_time()
    plant.run(sc, progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    per_min = wall / sc.duration * 60.0
    print(f"working cycle, effects={effects}: {wall:.1f} s wall ({cpu:.1f} s CPU) for {sc.duration:.1f} s "
          f"simulated -> {per_min:.1f} s wall ({cpu / sc.duration * 60:.1f} s CPU) per simulated minute")
    return per_min


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("DYNWEISYS_SLOW"), reason="slow: set DYNWEISYS_SLOW=1")
def test_benchmark_working_cycle():
    assert benchmark_working_cycle() < 600.0


if __name__ == "__main__":
    benchmark_working_cycle(effects="none")
    benchmark_working_cycle(effects="realistic")


def test_unit_fixes_the_machine_and_seed_the_noise():
    """Plant(unit=u, seed=s): the as-built draw and the sensors' realised errors follow the unit
    (what a calibration finds stays with the machine), the noise follows the seed."""
    from dynweisys.sim.effects import PlantEffects
    from dynweisys.sim.plant import Plant

    eff = PlantEffects.realistic()
    a = Plant(effects=eff, seed=5, unit=1)
    b = Plant(effects=eff, seed=6, unit=1)
    c = Plant(effects=eff, seed=1)  # unit = seed
    d = Plant(effects=eff, seed=5)
    for p in (b, c):
        assert p.imus["S3"].params == a.imus["S3"].params
        assert p.pressure_sensors["p_boom_a"].params == a.pressure_sensors["p_boom_a"].params
        np.testing.assert_allclose(p.mech.model.body_mass, a.mech.model.body_mass)
    assert d.imus["S3"].params != a.imus["S3"].params
    assert not np.allclose(d.mech.model.body_mass, a.mech.model.body_mass)
    # the noise differs between seeds of the same unit
    assert not np.allclose(a.imus["S3"].rng.standard_normal(4), b.imus["S3"].rng.standard_normal(4))
