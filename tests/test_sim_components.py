"""Tests of the plant components: hydraulics, friction, sensors (dynweisys.sim).

Reference values are analytic (steady states, exponential decays, spring–mass frequency,
orifice and Hagen–Poiseuille formulas recomputed here) or a second algorithm (scipy's Radau).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dynweisys.machine import read_machine_spec, reference_urdf
from dynweisys.sim.friction import (
    BEARING_DIAMETER,
    BEARING_FRICTION_COEFFICIENT,
    BearingFriction,
    SealFriction,
    SealFrictionParams,
    bearing_friction_torque,
    lugre_step,
    seal_loads,
    stribeck_friction,
)
from dynweisys.sim.hydraulics import (
    HydraulicFunction,
    HydraulicFunctionParams,
    LineParams,
    OilParams,
    SupplyParams,
    ValveParams,
    hydraulic_stiffness,
    laminar_line_conductance,
    orifice_flow,
    return_line_pressure,
    walther_viscosity,
)

SPEC = read_machine_spec(reference_urdf())
BOOM = SPEC.cylinders_of("boom")
T50 = 273.15 + 50.0


def boom(**groups) -> HydraulicFunction:
    return HydraulicFunction(HydraulicFunctionParams.from_cylinders(BOOM, **groups))


# ---------------------------------------------------------------------------- hydraulics
def test_orifice_flow_turbulent_limit_and_sign():
    # Q = Cd A sqrt(2 dp / rho); the laminar regularisation changes it by ~ sqrt(p_tr/dp)/2.
    area, dp = 2e-5, 100e5
    ref = 0.7 * area * math.sqrt(2 * dp / 870.0)
    q = orifice_flow(dp, area, 0.7, 870.0, transition_pressure=2e4)
    assert q == pytest.approx(ref, rel=0.5 * math.sqrt(2e4 / dp) + 1e-3)
    assert orifice_flow(-dp, area) == pytest.approx(-orifice_flow(dp, area))
    assert orifice_flow(dp, 0.0) == 0.0
    # smooth through zero: finite slope c/sqrt(p_tr)
    c = 0.7 * area * math.sqrt(2 / 870.0)
    assert orifice_flow(1.0, area) == pytest.approx(c / math.sqrt(2e4), rel=1e-3)


def test_walther_viscosity_reproduces_its_data_points():
    assert walther_viscosity(273.15 + 40) == pytest.approx(46e-6, rel=1e-9)
    assert walther_viscosity(273.15 + 100) == pytest.approx(6.8e-6, rel=1e-9)
    nu = walther_viscosity(np.array([273.15 + 20, 273.15 + 60, 273.15 + 80]))
    assert np.all(np.diff(nu) < 0)  # thinner when hot (1.2.4)


def test_steady_extension_pressures_match_flow_balance():
    """Prescribed extension: p_B settles where the meter-out orifice + return line pass A_B v
    (fig. 4.7 back pressure), p_A where the meter-in orifice passes A_A v from p_max."""
    sup = SupplyParams(return_resistance=2e8, return_quadratic=3e11)
    hyd = boom(supply=sup)
    u, v = 0.6, 0.04
    st = hyd.initial_state(p_a=100e5, p_b=10e5)
    for _ in range(2000):
        hyd.step(st, 1e-3, u, [1.2, 1.2], [v, v])
    P = hyd.params
    area = hyd.opening_area(u)
    assert area == pytest.approx(4e-5 * (0.6 - 0.05) / 0.95)
    c = 0.7 * area * math.sqrt(2 / 870.0)
    r_lam = math.sqrt(2e4) / c
    qb = P.area_b.sum() * v
    pb_ref = return_line_pressure(qb, 0.0, 2e8, 3e11) + qb**2 / c**2 + r_lam * qb
    qa = P.area_a.sum() * v
    assert qa < sup.pump_flow
    pa_ref = sup.relief_pressure - (qa**2 / c**2 + r_lam * qa)
    assert st.p_b == pytest.approx(pb_ref, rel=1e-4)
    assert st.p_a == pytest.approx(pa_ref, rel=1e-4)
    # faster -> higher back pressure (fig. 4.7)
    st2 = hyd.initial_state(p_a=100e5, p_b=10e5)
    for _ in range(2000):
        hyd.step(st2, 1e-3, u, [1.2, 1.2], [2 * v, 2 * v])
    assert st2.p_b > st.p_b * 2


def test_closed_centre_blocks_ports_inside_deadband():
    hyd = boom()
    st = hyd.initial_state(p_a=80e5, p_b=3e5)
    for _ in range(500):
        hyd.step(st, 1e-3, 0.04, [1.1, 1.1], [0.0, 0.0])  # |u| < deadband 0.05
    assert st.p_a == pytest.approx(80e5, abs=1e-6) and st.p_b == pytest.approx(3e5, abs=1e-6)


def test_leakage_decay_is_exponential_and_temperature_dependent():
    """A.6: locked piston, closed valve: ṗ = −β k_vl p / V -> p(t) = p0 exp(−t/τ)."""
    k = 2e-12  # exaggerated so that 5 s show a clear decay
    hyd = boom(valve=ValveParams(leakage_conductance=k))
    stroke = [1.2, 1.2]
    va, vb = hyd.node_volumes(stroke)
    for temp in (T50, 273.15 + 70):
        st = hyd.initial_state(p_a=100e5, p_b=20e5, temperature=temp)
        for _ in range(5000):
            hyd.step(st, 1e-3, 0.0, stroke, [0.0, 0.0])
        oil = hyd.params.oil
        kt = k * oil.dynamic_viscosity(T50) / oil.dynamic_viscosity(temp)  # laminar: ∝ 1/η
        for p, p0, vol in ((st.p_a, 100e5, va), (st.p_b, 20e5, vb)):
            lam = 1.4e9 * kt / vol
            # implicit Euler's global error ≈ λ² h t / 2 (relative); allow 1.5× that
            tol = 1.5 * lam**2 * 1e-3 * 5.0 / 2
            assert p == pytest.approx(p0 * math.exp(-lam * 5.0), rel=tol)
            assert abs(p / (p0 * math.exp(-lam * 5.0)) - 1) > tol / 10  # tolerance not vacuous
        assert st.dp_a < 0


def test_hydraulic_spring_natural_frequency():
    """A mass on the locked boom cylinders oscillates at sqrt(k_h/m)/(2π)."""
    hyd = boom()
    P = hyd.params
    m, g, s, v = 4000.0, 9.81, 1.2, 0.005
    st = hyd.initial_state(p_a=(m * g + 5e5 * P.area_b.sum()) / P.area_a.sum(), p_b=5e5)
    dt, xs = 1e-4, []
    for _ in range(4000):
        v += (hyd.cylinder_forces(st).sum() - m * g) / m * dt
        s += v * dt
        hyd.step(st, dt, 0.0, [s, s], [v, v])
        xs.append(s)
    x = np.array(xs) - np.mean(xs)
    up = np.where(np.diff(np.sign(x)) > 0)[0]
    f_sim = 1.0 / (np.mean(np.diff(up)) * dt)
    va, vb = hyd.node_volumes(1.2)
    k_h = hydraulic_stiffness(P.area_a.sum(), P.area_b.sum(), va, vb, 1.4e9)
    assert hyd.stiffness(1.2) == pytest.approx(k_h)
    assert f_sim == pytest.approx(math.sqrt(k_h / m) / (2 * math.pi), rel=0.01)


def _radau_case(max_substep):
    """Up at u = +0.8 for 0.5 s, then down at −0.8, piston following a 1-Hz sine."""
    hyd = boom(valve=ValveParams(time_constant=0.03, leakage_conductance=1e-12),
               min_pressure=-1e7, max_substep=max_substep)  # no clamp: Radau has none
    stroke = np.array([1.1, 1.1])
    tau = 0.03

    def vel(t):
        return 0.06 * math.sin(2 * math.pi * t)

    def spool(t):
        if t < 0.5:
            return 0.8 * (1 - math.exp(-t / tau))
        return -0.8 + (0.8 * (1 - math.exp(-0.5 / tau)) + 0.8) * math.exp(-(t - 0.5) / tau)

    P = hyd.params
    va, vb = hyd.node_volumes(stroke)

    def rhs(t, p):
        v = vel(t)
        return hyd._rhs(spool(t), p[0], p[1], P.area_a.sum() * v, P.area_b.sum() * v,
                        va / 1.4e9, vb / 1.4e9, 1.0)

    ts = np.arange(1, 1001) * 1e-3
    ref = solve_ivp(rhs, (0, 1.0), [60e5, 5e5], method="Radau", t_eval=ts, rtol=1e-8, atol=1.0,
                    max_step=1e-3)
    st = hyd.initial_state(p_a=60e5, p_b=5e5)
    out = []
    for k in range(1000):
        v = vel((k + 0.5) * 1e-3)
        hyd.step(st, 1e-3, 0.8 if k < 500 else -0.8, stroke, [v, v])
        out.append((st.p_a, st.p_b))
    return np.array(out) - ref.y.T, ref


def test_semi_implicit_step_matches_radau_on_stiff_transient():
    """dt = 1 ms against scipy Radau (rtol 1e-8). The orifice time constant at small Δp is
    V/(β dQ/dp) ≈ 0.3 ms < dt, and the valve reversal swings both chambers by 200 bar in a few
    ms: the 1-ms scheme stays within 1.5 % of that swing at worst and 0.5 bar rms; sub-stepping
    to 0.1 ms (first-order scheme) cuts the error several-fold."""
    err, ref = _radau_case(1e-3)
    assert np.ptp(ref.y[0]) > 190e5 and np.ptp(ref.y[1]) > 190e5
    assert np.max(np.abs(err)) < 3e5
    assert np.sqrt(np.mean(err**2)) < 0.5e5
    err_fine, _ = _radau_case(1e-4)
    assert np.sqrt(np.mean(err_fine**2)) < np.sqrt(np.mean(err**2)) / 4


def test_sensor_pressure_drop_is_laminar_line_law():
    """Eq. A.19/A.22: p_sensor − p_chamber = Q/k_D; extending: A reads high, B low, Δp_A = α Δp_B."""
    line = LineParams(sensor_line_length=1.5, sensor_line_diameter=0.008)
    hyd = boom(line=line)
    v = 0.05
    st = hyd.initial_state(p_a=80e5, p_b=5e5)
    for _ in range(1500):
        hyd.step(st, 1e-3, 0.7, [1.2, 1.2], [v, v])
    psa, psb = hyd.sensor_pressures(st, [1.2, 1.2], [v, v])
    eta = OilParams().density * walther_viscosity(T50)
    k_d = math.pi * 0.004**4 / (8 * eta * 1.5)
    assert laminar_line_conductance(0.008, 1.5, eta) == pytest.approx(k_d)
    c = BOOM[0]
    assert psa - st.p_a == pytest.approx(c.area_a * v / k_d, rel=1e-3)
    assert st.p_b - psb == pytest.approx(c.area_b * v / k_d, rel=1e-3)
    assert (psa - st.p_a) / (st.p_b - psb) == pytest.approx(c.ratio, rel=1e-3)  # eq. A.20
    # without a line section the sensors read the chamber
    hyd0 = boom()
    assert hyd0.sensor_pressures(st, [1.2, 1.2], [v, v]) == (st.p_a, st.p_b)


def test_cylinder_force_volumes_and_oil_mass():
    hyd = boom()
    st = hyd.initial_state(p_a=100e5, p_b=10e5)
    c = BOOM[0]
    f = hyd.cylinder_forces(st, friction=[500.0, -500.0])
    assert f == pytest.approx([100e5 * c.area_a - 10e5 * c.area_b - 500, 100e5 * c.area_a - 10e5 * c.area_b + 500])
    va, vb = hyd.chamber_volumes([c.stroke_min, c.stroke_max])
    assert va == pytest.approx([0.03 * c.area_a, 0.03 * c.area_a + c.area_a * (c.stroke_max - c.stroke_min)])
    assert vb == pytest.approx([0.03 * c.area_b + c.area_b * (c.stroke_max - c.stroke_min), 0.03 * c.area_b])
    assert hyd.oil_mass([1.2, 1.2]) == pytest.approx(870 * (va + vb).mean() * np.ones(2), rel=0.2)


def test_hydraulic_parameter_errors():
    with pytest.raises(ValueError, match="stroke_max"):
        HydraulicFunctionParams(area_a=[1e-3], area_b=[5e-4], stroke_min=[1.0], stroke_max=[0.9],
                                dead_volume_a=[1e-5], dead_volume_b=[1e-5])
    with pytest.raises(ValueError, match="sensor_cylinder"):
        HydraulicFunctionParams.from_cylinders(BOOM, line=LineParams(sensor_cylinder=2))
    with pytest.raises(ValueError, match="dt"):
        boom().step(boom().initial_state(), 0.0, 0.0, [1.2, 1.2], [0, 0])


# ------------------------------------------------------------------------------ friction
SEAL = SealFriction.from_cylinders(BOOM[:1])


def run_const(fr, v, pa, pb, t=0.5, dt=1e-3):
    st = fr.initial_state()
    for _ in range(int(t / dt)):
        f = fr.step(st, dt, [v], pa, pb)
    return float(f[0]), st


def test_lugre_steady_state_equals_static_stribeck_curve():
    """Eq. 2.41: at constant velocity the LuGre force is the Stribeck curve eq. 2.35."""
    c = BOOM[0]
    pa, pb = 90e5, 4e5
    f_c = 0.12 * max(pa, pb) * c.area_seal_piston + 0.07 * pb * c.area_seal_rod + 700.0  # eq. 4.10
    f_s = 1.15 * f_c
    for v in (-0.08, -0.004, 0.002, 0.005, 0.01, 0.1):
        f, _ = run_const(SEAL, v, pa, pb, t=max(0.5, 0.02 / abs(v)))
        ref = np.sign(v) * (f_c + (f_s - f_c) * math.exp(-((v / 0.005) ** 2))) + 2000.0 * v
        assert f == pytest.approx(ref, rel=1e-6)
        assert f == pytest.approx(float(SEAL.steady_state_force(v, pa, pb)[0]), rel=1e-6)


def test_lugre_exact_update_matches_ode_solution():
    z0, v, dt, level, s0 = -3e-5, 0.003, 0.02, 2500.0, 4e7
    sol = solve_ivp(lambda t, z: v - abs(v) * s0 / level * z, (0, dt), [z0], rtol=1e-12, atol=1e-15)
    z1, _ = lugre_step(np.array([z0]), np.array([v]), dt, np.array([level]), s0)
    assert z1[0] == pytest.approx(sol.y[0, -1], rel=1e-8)
    z_still, _ = lugre_step(np.array([z0]), np.array([0.0]), dt, np.array([level]), s0)
    assert z_still[0] == z0


def test_presliding_stiffness_for_tiny_displacements():
    """Displacement of ±1 µm (≪ F_C/σ0 ≈ 70 µm): F ≈ σ0 x, a spring, not sliding."""
    p = SealFrictionParams(bristle_damping=0.0, viscous=0.0)
    fr = SealFriction.from_cylinders(BOOM[:1], p)
    st = fr.initial_state()
    dt, w, amp = 1e-3, 2 * math.pi * 0.5, 1e-6
    xs, fs = [], []
    for k in range(2000):
        t = (k + 0.5) * dt
        f = fr.step(st, dt, [amp * w * math.cos(w * t)], 80e5, 5e5)
        xs.append(amp * math.sin(w * (t + 0.5 * dt)))
        fs.append(f[0])
    slope = np.polyfit(xs, fs, 1)[0]
    assert slope == pytest.approx(p.bristle_stiffness, rel=0.01)
    assert np.max(np.abs(fs)) < 0.1 * float(fr.coulomb_level(80e5, 5e5, 0.0)[0])


def test_hysteresis_sign_and_dissipated_energy():
    """Large sinusoid: friction opposes the motion and dissipates 4 F_C A + π B ω A² per cycle."""
    p = SealFrictionParams(stiction_ratio=1.0)
    fr = SealFriction.from_cylinders(BOOM[:1], p)
    st = fr.initial_state()
    dt, freq, amp = 5e-4, 0.5, 0.05
    w = 2 * math.pi * freq
    n = int(round(2 / freq / dt))  # two cycles, evaluate the second
    work, fs, vs = 0.0, [], []
    for k in range(n):
        v = amp * w * math.cos(w * (k + 0.5) * dt)
        f = fr.step(st, dt, [v], 60e5, 5e5)[0]
        if k >= n // 2:
            work += f * v * dt
        fs.append(f)
        vs.append(v)
    f_c = float(fr.coulomb_level(60e5, 5e5, 0.0)[0])
    assert work == pytest.approx(4 * f_c * amp + math.pi * p.viscous * w * amp**2, rel=0.01)
    fs, vs = np.array(fs), np.array(vs)
    moving = np.abs(vs) > 0.02  # after a reversal the bristles need ~2 F_C/σ0 of travel
    assert np.all(np.sign(fs[moving]) == np.sign(vs[moving]))


def test_asymmetric_rod_seal_and_pressure_dependence():
    c = BOOM[0]
    a = 0.4
    fr = SealFriction.from_cylinders(BOOM[:1], SealFrictionParams(rod_asymmetry=a, viscous=0.0))
    pa, pb = 10e5, 120e5
    f_out, _ = run_const(fr, 0.05, pa, pb)
    f_in, _ = run_const(fr, -0.05, pa, pb)
    f_sr = pb * c.area_seal_rod
    assert f_out - (-f_in) == pytest.approx(2 * a * 0.07 * f_sr, rel=1e-6)
    # seal loads: the piston seal sees the higher pressure (fig. 4.10)
    fsp, fsr = seal_loads(pa, pb, c.area_seal_piston, c.area_seal_rod)
    assert fsp == pytest.approx(pb * c.area_seal_piston) and fsr == pytest.approx(f_sr)
    lo = float(SEAL.coulomb_level(50e5, 5e5, 0.1)[0])
    hi = float(SEAL.coulomb_level(100e5, 5e5, 0.1)[0])
    assert hi - lo == pytest.approx(0.12 * 50e5 * c.area_seal_piston)


def test_standstill_settling_raises_breakaway_force():
    """A.6 settling: after a dwell T the stiction level is F_S (1 + g (1 − e^{−T/τ})), and the
    breakaway peak of a slow velocity ramp scales with it (the dwell memory fades over the
    reset distance, so the dwell left at the peak is used for the reference)."""
    g, tau = 0.5, 20.0
    fr = SealFriction.from_cylinders(BOOM[:1], SealFrictionParams(settle_gain=g, settle_time=tau,
                                                                   stiction_ratio=1.3, viscous=0.0))

    def breakaway(dwell):
        st = fr.initial_state()
        for _ in range(int(dwell / 0.01)):  # at standstill z is frozen: 10-ms steps suffice
            fr.step(st, 0.01, [0.0], 80e5, 5e5)
        dt = 1e-3
        assert st.dwell[0] == pytest.approx(dwell, abs=2e-3)
        peak, dwell_at_peak = 0.0, 0.0
        for k in range(1000):  # slow ramp, 1 mm/s², so that breakaway happens below v_stribeck
            f = fr.step(st, dt, [1e-6 * k], 80e5, 5e5)[0]
            if f > peak:
                peak, dwell_at_peak = f, st.dwell[0]
        return peak, dwell_at_peak

    (fresh, d0), (settled, d1) = breakaway(0.0), breakaway(40.0)
    assert d1 > 0.5 * 40.0  # the settled stiction is felt at breakaway
    ratio_ref = (1 + g * (1 - math.exp(-d1 / tau))) / (1 + g * (1 - math.exp(-d0 / tau)))
    # the LuGre peak lags the level (bristles approach g exponentially): 2.5 % allowance
    assert settled / fresh == pytest.approx(ratio_ref, rel=0.025)
    f_c = float(fr.coulomb_level(80e5, 5e5, 0.0)[0])
    assert fresh == pytest.approx(1.3 * f_c, rel=0.02)
    assert float(fr.stiction_level(80e5, 5e5, 0.0, 40.0)[0]) == pytest.approx(
        1.3 * f_c * (1 + g * (1 - math.exp(-2.0))))


def test_bearing_friction_torque_formula():
    """Eq. A.28: TQ = μ F_N D/2 with μ = 0.105, D = 35 mm (A.9)."""
    assert BEARING_FRICTION_COEFFICIENT == 0.105 and BEARING_DIAMETER == 0.035
    tq = bearing_friction_torque(20e3, 0.3)
    assert tq == pytest.approx(0.105 * 20e3 * 0.0175, rel=1e-9)
    assert bearing_friction_torque(20e3, -0.3) == pytest.approx(-tq)
    assert bearing_friction_torque(20e3, 0.0) == 0.0
    bf = BearingFriction()
    st = bf.initial_state(2)
    for _ in range(300):
        out = bf.step(st, 1e-3, [0.2, -0.1], [20e3, 5e3])
    assert out == pytest.approx([0.105 * 20e3 * 0.0175, -0.105 * 5e3 * 0.0175], rel=1e-6)
    assert float(stribeck_friction(0.0, 1.0, 2.0, 0.01)) == 0.0


# ------------------------------------------------------------------------------- sensors
from dynweisys.machine import ImuSpec  # noqa: E402
from dynweisys.sim.sensors import (  # noqa: E402
    ImuParams,
    ImuSensor,
    PressureSensor,
    PressureSensorParams,
    causal_derivative,
    controller_times,
    misalignment_matrix,
    rotation_x,
    rotation_y,
)

T_PLANT = np.arange(0, 2001) * 1e-3  # 2 s at 1 kHz
S3 = ImuSpec("S3", "imu_s3", "boom", 0.5744, ("ax", "az", "gy"))
FULL = ImuSpec("X", "imu_x", "boom", 0.0, ("ax", "ay", "az", "gx", "gy", "gz"))


def const(v):
    return np.tile(np.asarray(v, dtype=float), (T_PLANT.size, 1))


def test_imu_declares_only_its_axes_and_samples_at_100hz():
    out = ImuSensor(S3, ImuParams(), np.random.default_rng(1)).measure(T_PLANT, const([0, 0, 9.81]),
                                                                      const([0, 0.1, 0]))
    assert sorted(out) == ["ax", "az", "dgy", "gy", "t"]
    assert np.allclose(np.diff(out["t"]), 0.01) and out["t"].size == 201
    assert np.allclose(out["dgy"], 0.0) and np.allclose(out["gy"], 0.1)


def test_imu_bias_scale_misalignment_exact_distortion():
    """Level part, gravity only: the reading is (1+s) ⊙ R_y(φ_mount + δ_y) f_part + b (eq. 3.4)."""
    g = 9.81
    m, dy = S3.mount_angle, 0.03
    f_part = np.array([0.0, 0.0, g])
    f_nom = rotation_y(m) @ f_part  # what the nominal sensor reads (v_part = R_y(−m) v_sensor)
    p = ImuParams(accel_bias=(0.05, 0.0, -0.08), accel_scale=(0.04, 0.0, -0.02),
                  gyro_bias=(0.0, 0.003, 0.0), gyro_scale=(0.0, 0.01, 0.0), misalignment=(0.0, dy, 0.0))
    out = ImuSensor(S3, p, np.random.default_rng(2)).measure(T_PLANT, const(f_nom), const([0, 0.2, 0]))
    real = rotation_y(m + dy) @ f_part
    assert out["ax"] == pytest.approx(np.full(201, 1.04 * real[0] + 0.05), abs=1e-12)
    assert out["az"] == pytest.approx(np.full(201, 0.98 * real[2] - 0.08), abs=1e-12)
    assert out["gy"] == pytest.approx(np.full(201, 1.01 * 0.2 + 0.003), abs=1e-12)
    # the gravity angle in sensor axes is off by exactly the mount-angle error (eq. 3.4)
    ang_nom = math.atan2(f_nom[2], f_nom[0])
    ang = math.atan2(real[2], real[0])
    assert ang - ang_nom == pytest.approx(-dy)
    # small tilt about x: az = g cos δx, ay = g sin δx
    dx = 0.01
    out = ImuSensor(FULL, ImuParams(misalignment=(dx, 0.0, 0.0)), np.random.default_rng(3)).measure(
        T_PLANT, const([0, 0, g]), const([0, 0, 0]))
    assert out["az"][0] == pytest.approx(g * math.cos(dx)) and out["ay"][0] == pytest.approx(g * math.sin(dx))
    assert misalignment_matrix((dx, 0, 0)) == pytest.approx(rotation_x(dx).T)
    assert np.allclose(misalignment_matrix((0.01, 0.02, 0.03)) @ misalignment_matrix((0.01, 0.02, 0.03)).T,
                       np.eye(3))


def test_imu_lag_shifts_by_the_right_number_of_samples():
    f = np.stack([np.sin(2 * np.pi * 1.3 * T_PLANT), np.zeros_like(T_PLANT), 9.81 + np.cos(5 * T_PLANT)], 1)
    w = np.stack([np.zeros_like(T_PLANT), 0.3 * np.sin(4 * T_PLANT), np.zeros_like(T_PLANT)], 1)
    rng = np.random.default_rng(4)
    out0 = ImuSensor(S3, ImuParams(), rng).measure(T_PLANT, f, w)
    out3 = ImuSensor(S3, ImuParams(delay=0.03), rng).measure(T_PLANT, f, w)
    for key in ("ax", "az", "gy", "dgy"):
        assert out3[key][3:] == pytest.approx(out0[key][:-3], abs=1e-9)
    # half a sample: linear interpolation between neighbours
    out_h = ImuSensor(S3, ImuParams(delay=0.025), rng).measure(T_PLANT, f, w)
    t_q = out_h["t"][10] - 0.025
    assert out_h["ax"][10] == pytest.approx(np.interp(t_q, T_PLANT, f[:, 0]), abs=1e-12)


def test_imu_noise_std_and_reproducibility():
    p = ImuParams(accel_noise=0.05, gyro_noise=0.002)
    t = np.arange(0, 100001) * 1e-3  # 100 s -> 10001 samples
    zero = np.zeros((t.size, 3))
    out = ImuSensor(FULL, p, np.random.default_rng(5)).measure(t, zero, zero)
    # std of a sample std ≈ σ/sqrt(2n) = 0.7 %: 3 % is > 4 of those
    assert np.std(out["ax"]) == pytest.approx(0.05, rel=0.03)
    assert np.std(out["gz"]) == pytest.approx(0.002, rel=0.03)
    assert abs(np.mean(out["az"])) < 4 * 0.05 / math.sqrt(t.size / 10)
    # the derived dgy of a 3-point differentiator amplifies rate noise by sqrt(2)/(2 T)
    assert np.std(out["dgy"]) == pytest.approx(0.002 * math.sqrt(2) / 0.02, rel=0.05)
    again = ImuSensor(FULL, p, np.random.default_rng(5)).measure(t, zero, zero)
    assert np.array_equal(out["ax"], again["ax"])


def test_dgy_is_a_causal_differentiator():
    alpha = 0.7  # rad/s²: a ramp in rate is differentiated exactly
    w = np.stack([np.zeros_like(T_PLANT), alpha * T_PLANT, np.zeros_like(T_PLANT)], 1)
    out = ImuSensor(S3, ImuParams(), np.random.default_rng(6)).measure(T_PLANT, const([0, 0, 9.81]), w)
    assert out["dgy"][2:] == pytest.approx(np.full(199, alpha), rel=1e-9)
    # sine: matches the analytic derivative delayed by (n−1)/2 samples
    om = 2 * np.pi * 0.5
    x = np.sin(om * controller_times(0, 2))
    d = causal_derivative(x, 5, 0.01)
    ref = om * np.cos(om * (controller_times(0, 2) - 0.02))
    assert np.max(np.abs(d[4:] - ref[4:])) < 0.01 * om


def test_imu_saturation_quantisation_and_dropped_frames():
    p = ImuParams(accel_range=2 * 9.81, accel_resolution=0.01, drop_rate=0.1)
    t = np.arange(0, 50001) * 1e-3
    f = np.tile([30.0, 0.0, 9.8123], (t.size, 1))
    out = ImuSensor(S3, p, np.random.default_rng(7)).measure(t, f, np.zeros((t.size, 3)))
    ok = np.isfinite(out["ax"])
    assert np.all(out["ax"][ok] == pytest.approx(19.62))
    assert np.all(out["az"][ok] == pytest.approx(9.81))
    lost = ~ok
    assert np.array_equal(lost, ~np.isfinite(out["gy"])) and np.array_equal(lost, ~np.isfinite(out["dgy"]))
    n = t.size // 10 + 1
    assert lost.mean() == pytest.approx(0.1, abs=4 * math.sqrt(0.09 / n))


def test_imu_draw_is_seeded_and_within_ranges():
    a = ImuParams.draw(np.random.default_rng(8))
    b = ImuParams.draw(np.random.default_rng(8))
    assert a == b
    assert all(abs(s) <= 0.04 for s in a.accel_scale + a.gyro_scale)
    assert 0.01 <= a.delay <= 0.03
    assert ImuParams.draw(np.random.default_rng(8), delay=0.0, scale=0.0).accel_scale == (0.0, 0.0, 0.0)


def test_pressure_sensor_offset_gain_clip_quantisation_noise():
    t = T_PLANT
    p_true = 100e5 + 200e5 * np.sin(2 * np.pi * 0.5 * t)  # −100 … 300 bar: clips both ends
    ps = PressureSensor(PressureSensorParams(offset=0.5e5, gain_error=0.01, resolution=250e5 / 4096),
                        np.random.default_rng(9))
    out = ps.measure(t, p_true)
    t_out = controller_times(0, 2)
    ref = np.clip(np.interp(t_out, t, p_true) * 1.01 + 0.5e5, 0.0, 250e5)
    assert np.max(np.abs(out - ref)) <= 0.5 * 250e5 / 4096 + 1e-6
    assert out.min() == 0.0 and out.max() == pytest.approx(250e5, abs=250e5 / 4096)
    steps = np.unique(np.round(out / (250e5 / 4096), 6) % 1)
    assert np.allclose(steps, 0.0)
    noisy = PressureSensor(PressureSensorParams(noise=0.2e5, range_min=-1e9, range_max=1e9),
                           np.random.default_rng(10)).measure(np.arange(0, 100001) * 1e-3,
                                                              np.full(100001, 50e5))
    assert np.std(noisy) == pytest.approx(0.2e5, rel=0.03)
    assert PressureSensorParams.draw(np.random.default_rng(11), range_max=400e5).resolution == 400e5 / 4096


def test_analytic_pressure_jacobian_matches_finite_differences():
    hyd = boom(valve=ValveParams(leakage_conductance=1e-12, piston_leakage_conductance=3e-13))
    va, vb = hyd.node_volumes([1.2, 1.2])
    for spool, pa, pb, fa, fb in ((0.6, 120e5, 8e5, 4e-4, 3e-4), (-0.4, 60e5, 150e5, -2e-4, -1.5e-4),
                                  (0.9, 255e5, 2e5, 1e-4, 1e-4), (0.02, 40e5, 5e5, 0.0, 0.0)):
        out = hyd._rhs_jac(spool, pa, pb, fa, fb, va / 1.4e9, vb / 1.4e9, 1.0)
        h = 10.0
        for col, (dpa, dpb) in enumerate(((h, 0.0), (0.0, h))):
            fp = hyd._rhs(spool, pa + dpa, pb + dpb, fa, fb, va / 1.4e9, vb / 1.4e9, 1.0)
            fm = hyd._rhs(spool, pa - dpa, pb - dpb, fa, fb, va / 1.4e9, vb / 1.4e9, 1.0)
            fd = [(fp[i] - fm[i]) / (2 * h) for i in range(2)]
            an = [out[2 + col], out[4 + col]]
            assert an == pytest.approx(fd, rel=1e-4, abs=1e-9 * max(1.0, abs(out[2])))


def test_shared_return_line_and_pump_split():
    """Another function's return flow Q_o adds back pressure: p_B settles where
    Q²/c² + r Q + p_return(Q + Q_o) = p_B (fig. 4.7); a reduced pump share limits the speed."""
    hyd = boom()
    u, v, q_o = 0.6, 0.04, 5e-4
    st = hyd.initial_state(p_a=100e5, p_b=10e5)
    for _ in range(2000):
        hyd.step(st, 1e-3, u, [1.2, 1.2], [v, v], return_flow_other=q_o)
    c = 0.7 * hyd.opening_area(u) * math.sqrt(2 / 870.0)
    qb = hyd.params.area_b.sum() * v
    ref = qb**2 / c**2 + math.sqrt(2e4) / c * qb + return_line_pressure(qb + q_o, 0.0, 2e8, 3e11)
    assert st.p_b == pytest.approx(ref, rel=1e-4)
    assert st.return_flow == pytest.approx(qb, rel=1e-4)
    assert st.pump_demand == pytest.approx(hyd.params.area_a.sum() * v, rel=1e-3)
    # pump share below the demand: the piston side cannot keep up and cavitates to the clamp
    st2 = hyd.initial_state(p_a=100e5, p_b=10e5)
    for _ in range(500):
        hyd.step(st2, 1e-3, u, [1.2, 1.2], [v, v], pump_flow=0.5 * st.pump_demand)
    assert st2.p_a == hyd.params.min_pressure and st2.q_a == pytest.approx(0.5 * st.pump_demand)


def test_colder_oil_raises_the_line_pressure_drop():
    """Laminar line: Δp ∝ η(T) (eq. A.19), 1.2.4's temperature dependence."""
    hyd = boom(line=LineParams(sensor_line_length=1.0))
    drops = []
    for temp in (T50, 273.15 + 20):
        st = hyd.initial_state(p_a=80e5, p_b=5e5, temperature=temp)
        for _ in range(300):
            hyd.step(st, 1e-3, 0.7, [1.2, 1.2], [0.05, 0.05])
        drops.append(hyd.sensor_pressures(st, [1.2, 1.2], [0.05, 0.05])[0] - st.p_a)
    oil = OilParams()
    assert drops[1] / drops[0] == pytest.approx(oil.dynamic_viscosity(273.15 + 20) / oil.dynamic_viscosity(T50),
                                                rel=1e-3)
    assert drops[1] / drops[0] > 3  # ISO VG 46: ~4x thicker at 20 °C than at 50 °C
