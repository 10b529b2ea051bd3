"""Each plant effect switched on alone changes the recording by the order of magnitude the thesis
reports (issue #6): seal friction (5.4), pressure oscillations after an abrupt stop (5.5), the IMU
standstill error (ch. 6), plus a regression test of the S4 chatter found while checking them.

Independent references: the thesis' figures (≈40 kg / ≈75 kg uncompensated friction error, 5.4;
≈4 % IMU deviation from gravity at standstill, ch. 6), the thesis' own friction fit eq. 4.10 with
the seal diameters of Table A.5, and the analytic hydraulic spring k_h = β(A_A²/V_A + A_B²/V_B)
with MuJoCo's own mass matrix for the oscillation frequency (as tests/test_plant.py). The
default run simulates ≈40 s of plant time (≈40 s of wall time).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynweisys.sim import scenarios as S
from dynweisys.sim.effects import PlantEffects
from dynweisys.sim.mechanics import AsBuilt, known_weight
from dynweisys.sim.plant import Plant

#: Thesis 5.4: uncompensated payload deviation on boom up/down movements [kg].
THESIS_FRICTION_ERROR = {0.0: 40.0, 1024.0: 75.0}
#: Thesis eq. 4.10 coefficients and Table A.5 seal diameters (boom cylinders) [-, -, N, m].
EQ_4_10 = (0.12, 0.07, 700.0)
A_SEAL_PISTON = math.pi / 4 * (0.08**2 - 0.06**2)  # D_BMpiston, D_seal_innerDiameter
A_SEAL_ROD = math.pi / 4 * (0.05**2 - 0.04**2)  # D_seal_outerDiameter, D_BMrod
CAPACITY = 2000.0  # kg (thesis 5.1: maximum lifting capacity)
SPEED = 0.03  # m/s: slow boom movements


# ------------------------------------------------------------------------- 1. seal friction (5.4)
def _slow_boom_scenario(mass: float):
    if mass == 0.0:  # test configuration 4: no tool, no payload
        return S.configuration_4(speeds=(SPEED,), low=0.25, high=0.55, dwell=0.8)
    return S.configuration_1(payload_mass=mass, speeds=(SPEED,), low=0.25, high=0.55, dwell=0.8)


@pytest.fixture(scope="module")
def friction_runs():
    """Slow boom up/down, empty and with 1024 kg, with seal friction alone and with no effect.

    Returns {(mass, friction_on): (Recording, GroundTruth)}.
    """
    out = {}
    for mass in THESIS_FRICTION_ERROR:
        sc = _slow_boom_scenario(mass)
        for on in (False, True):
            fx = PlantEffects().enable("seal_friction") if on else PlantEffects()
            out[mass, on] = Plant(effects=fx, as_built=AsBuilt.nominal(), payload=sc.payload, seed=0).run(sc)
    return out


def _up_down(truth):
    v = truth["stroke_rate_boom_cyl_l"]
    return v > 0.7 * SPEED, v < -0.7 * SPEED


@pytest.fixture(scope="module")
def friction_errors(friction_runs):
    """Median apparent payload per direction [kg], uncompensated and compensated, per run."""
    from dynweisys.weigher import Weigher

    w = {False: Weigher(friction=False), True: Weigher(friction=True)}
    out = {}
    for (mass, on), (rec, tr) in friction_runs.items():
        up, down = _up_down(tr)
        assert up.sum() > 200 and down.sum() > 200
        for comp in (False, True) if on else (False,):
            m = w[comp].run(rec).mass
            out[mass, on, comp] = (float(np.nanmedian(m[up])), float(np.nanmedian(m[down])))
    return out


@pytest.mark.parametrize("mass", sorted(THESIS_FRICTION_ERROR))
def test_seal_friction_uncompensated_error_has_the_thesis_magnitude(friction_errors, mass):
    """Seal friction alone, weighed without friction compensation: lifting reads heavy, lowering
    light, by the thesis' ≈40 kg empty / ≈75 kg at 1024 kg to within a factor 2 (5.4, figs. 5.9,
    5.10). The error is the change against the same run without friction (the estimator's own
    model error, a few kg, cancels). Measured: ≈±50 kg empty, ≈±100 kg at 1024 kg — eq. 4.10 at
    the plant's pressures and the weigher's lever (see the next test for why the loaded figure
    is above the thesis' 75 kg)."""
    up1, dn1 = friction_errors[mass, True, False]
    up0, dn0 = friction_errors[mass, False, False]
    err_up, err_down = up1 - up0, dn1 - dn0
    assert err_up > 0.0 > err_down  # friction opposes the motion: heavy up, light down
    ref = THESIS_FRICTION_ERROR[mass]
    for e in (err_up, -err_down):
        assert 0.5 * ref <= e <= 2.0 * ref, (mass, err_up, err_down)


def test_seal_friction_error_grows_with_the_load(friction_errors):
    """Thesis 5.4: "If the front loader is charged with a payload, the friction increases due to
    higher cylinder pressures" — the uncompensated error at 1024 kg exceeds the empty one by
    more than the payload-independent preload of eq. 4.10 alone would give (factor > 1.4)."""
    def half_span(mass):
        up1, dn1 = friction_errors[mass, True, False]
        up0, dn0 = friction_errors[mass, False, False]
        return 0.5 * ((up1 - up0) - (dn1 - dn0))

    assert half_span(1024.0) > 1.4 * half_span(0.0)


@pytest.mark.parametrize("mass", sorted(THESIS_FRICTION_ERROR))
def test_seal_friction_follows_eq_4_10(friction_runs, mass):
    """The plant's seal friction while sliding is the thesis' fit eq. 4.10 evaluated at the true
    chamber pressures with the Table A.5 seal areas (plus the plant's small viscous part B ẋ,
    2000 N s/m × 0.03 m/s = 60 N): the magnitude of the friction error is inherited from the
    thesis' own fit, not from a plant parameter. Tolerance 5 %."""
    rec, tr = friction_runs[mass, True]
    up, down = _up_down(tr)
    k1, k2, k3 = EQ_4_10
    pa, pb = tr["p_boom_a_chamber"], tr["p_boom_b_chamber"]
    f_sp = np.maximum(np.maximum(pa, pb), 0.0) * A_SEAL_PISTON
    f_sr = np.maximum(pb, 0.0) * A_SEAL_ROD
    eq = k1 * f_sp + k2 * f_sr + k3
    fr = tr["friction_boom_cyl_l"]
    for sel in (up, down):
        ratio = np.median(np.abs(fr[sel]) / eq[sel])
        assert ratio == pytest.approx(1.0, abs=0.05), (mass, ratio)


@pytest.mark.parametrize("mass", sorted(THESIS_FRICTION_ERROR))
def test_seal_friction_compensated_within_thesis_band(friction_errors, mass):
    """With the estimator's friction compensation (eq. 4.11) the same runs weigh within the
    thesis' bands: ±1 % of capacity lifting, ±1.5 % lowering (5.4)."""
    up, down = friction_errors[mass, True, True]
    assert abs(up - mass) <= 0.01 * CAPACITY
    assert abs(down - mass) <= 0.015 * CAPACITY


# ------------------------------------------------------------ 2. rough stop oscillations (5.5)
T_MOVE, U_MOVE, T_AFTER = 1.2, 0.6, 3.5  # s, valve command, s


def _stop_run(fixed_base: bool, ramp: float):
    """Boom up at valve command 0.6 (≈0.1 m/s) with 1024 kg, then the lever is let go: at once
    (ramp 0, the thesis' "stopped abruptly") or over ``ramp`` s. Seal friction on (the real
    machine's damping), nothing else. Returns (t, p_A boom chamber, plant, t_closed)."""
    p = Plant(effects=PlantEffects().enable("seal_friction"), as_built=AsBuilt.nominal(),
              payload=known_weight(1024.0), seed=0, fixed_base=fixed_base)
    p.reset(phi_bm=0.3, phi_4=0.2, settle_time=0.3)
    dt = p.timestep
    t_closed = T_MOVE + ramp
    n = int(round((t_closed + T_AFTER) / dt))
    t = np.arange(n) * dt
    pa = np.empty(n)
    for k in range(n):
        tk = k * dt
        u = U_MOVE if tk < T_MOVE else (U_MOVE * max(0.0, 1.0 - (tk - T_MOVE) / ramp) if ramp > 0 else 0.0)
        p.step({"boom": u, "bucket": 0.0})
        pa[k] = p.hyd_state["boom"].p_a
    return t, pa, p, t_closed


@pytest.fixture(scope="module")
def stop_runs():
    return {(fixed, ramp): _stop_run(fixed, ramp) for fixed in (True, False) for ramp in (0.0, 0.4)}


def _amplitude(t, x, t0, t1):
    sel = (t >= t0) & (t < t1)
    return 0.5 * float(np.ptp(x[sel]))


def _frequency(t, x, t0, t1):
    sel = (t >= t0) & (t < t1)
    y = x[sel] - x[sel].mean()
    zc = np.flatnonzero(np.diff(np.sign(y)) != 0)
    return (len(zc) - 1) / 2.0 / (t[sel][zc[-1]] - t[sel][zc[0]])


def _mode_frequencies(p: Plant, extra_stiffness: float = 0.0):
    """sqrt(eig(M_s⁻¹ K)) / 2π at the plant's present pose [Hz]: K the analytic hydraulic springs
    (+ ``extra_stiffness`` per cylinder in parallel), M_s MuJoCo's reduced mass matrix."""
    s = p.mech.strokes()
    K = np.diag([p.hyd[f].stiffness(s[p._fn_cyl[f]]) + extra_stiffness * len(p._fn_cyl[f]) for f in p.functions])
    w2 = np.linalg.eigvals(np.linalg.solve(p.reduced_mass_matrix(), K)).real
    return np.sort(np.sqrt(w2)) / (2 * np.pi)


@pytest.mark.parametrize("fixed", [True, False], ids=["loader_alone", "on_tyres"])
def test_abrupt_stop_excites_decaying_pressure_oscillation(stop_runs, fixed):
    """Thesis 5.5: the boom "started and stopped abruptly to trigger oscillations". After the
    valve closes at once, the piston-side pressure oscillates by ≥ 10 % of its static value
    (measured ≈70 % with the loader alone, ≈40 % on tyres), decays (3 s later < 1/4), and a
    stop with a 0.4-s lever ramp excites much less (< 1/2; measured 1/14 and 1/3)."""
    t, pa, _, tc = stop_runs[fixed, 0.0]
    ts, pas, _, tcs = stop_runs[fixed, 0.4]
    p_static = np.median(pa[t > t[-1] - 0.5])
    a0 = _amplitude(t, pa, tc, tc + 0.25)
    assert a0 >= 0.10 * p_static
    assert _amplitude(t, pa, tc + 2.75, tc + 3.25) < 0.25 * a0
    assert _amplitude(ts, pas, tcs, tcs + 0.25) < 0.5 * a0


def test_abrupt_stop_oscillates_at_the_hydraulic_natural_frequency(stop_runs):
    """Loader alone (chassis welded): while the seals slide (first 0.5 s after the stop) the
    pressure oscillates at the analytic hydraulic natural frequency of the boom mode,
    sqrt(eig(M_s⁻¹ K_h)) (≈4.1 Hz; measured ≈3.9 Hz, tolerance 15 %). Once the oscillation is
    small the seals stick and their bristles (σ0 per cylinder, LuGre pre-sliding) stiffen the
    spring in parallel: the tail frequency follows sqrt(eig(M_s⁻¹ (K_h + n σ0))) (≈6 Hz,
    tolerance 10 %)."""
    t, pa, p, tc = stop_runs[True, 0.0]
    f_slide = _mode_frequencies(p)[0]
    assert _frequency(t, pa, tc, tc + 0.5) == pytest.approx(f_slide, rel=0.15)
    sigma0 = p.seal["boom"].params.bristle_stiffness
    f_stick = _mode_frequencies(p, extra_stiffness=sigma0)[0]
    assert _frequency(t, pa, tc + 1.5, tc + 3.0) == pytest.approx(f_stick, rel=0.10)
    assert f_stick > 1.2 * f_slide  # the two regimes really differ


# ------------------------------------------------------------------- 3. IMU standstill error (ch. 6)
def _standstill_deviation(effects: PlantEffects, seeds=range(6)):
    """Relative deviation of each IMU's standstill reading from the true specific force (gravity
    seen in its axes), over the axes the unit has: (‖f‖/‖f_true‖ − 1, ‖f − f_true‖/‖f_true‖)."""
    sc = S.hold(duration=0.5, payload_mass=0.0, boom=0.4, bucket=0.3)
    mag, vec = [], []
    for seed in seeds:
        p = Plant(effects=effects, as_built=AsBuilt.nominal(), payload=sc.payload, seed=seed)
        rec, tr = p.run(sc)
        for imu in p.machine.imus:
            key = imu.name.lower()
            axes = [a for a in ("ax", "ay", "az") if a in imu.axes]
            f = np.array([np.median(rec[f"{key}_{a}"]) for a in axes])
            f0 = np.array([np.median(tr[f"{key}_{a}_true"]) for a in axes])
            assert np.linalg.norm(f0) == pytest.approx(9.81, rel=0.01)  # at rest: gravity
            mag.append(np.linalg.norm(f) / np.linalg.norm(f0) - 1.0)
            vec.append(np.linalg.norm(f - f0) / np.linalg.norm(f0))
    return np.abs(mag), np.array(vec)


def test_imu_standstill_error_is_a_few_percent():
    """Thesis ch. 6: "the signal deviates approximately 4 % from the gravity during standstill".
    With bias, scale and misalignment on (18 drawn units), the largest deviation is 2–8 % (the
    thesis' 4 % within a factor 2; measured 4.5 % as a vector, 3.4 % in magnitude), no unit is
    above 8 %; with the effects off the reading is exact."""
    mag, vec = _standstill_deviation(PlantEffects().enable("imu_bias", "imu_scale", "imu_misalignment"))
    assert 0.02 <= vec.max() <= 0.08
    assert 0.015 <= mag.max() <= 0.08
    assert np.median(vec) > 0.005  # not one outlier: the units are generally off
    mag0, vec0 = _standstill_deviation(PlantEffects(), seeds=[0])
    assert vec0.max() < 1e-6


# -------------------------------------------------------- 4. S4 chatter (the 16° φ_4 observation)
@pytest.mark.parametrize("effects, mass", [
    (("seal_friction",), 0.0),
    (("seal_friction", "bearing_friction"), 0.0),
    (("seal_friction", "elastic_deflection"), 1024.0),
    ("realistic", 1024.0),
], ids=["empty_seal_friction", "empty_bearing_friction", "elastic_seal_friction", "realistic"])
def test_no_step_to_step_chatter_at_the_imus(effects, mass):
    """The true specific force at every IMU is smooth from one 1-ms step to the next while the
    boom moves slowly: its second difference stays < 0.05 m/s² (the ideal plant shows ≈0.004
    empty and ≈0.01 with 1024 kg; a physical 1 m/s² oscillation at 10 Hz would give 0.004).
    With the seal's former bristle damping σ1 = 1e5 N s/m the explicit coupling made the bucket
    stroke chatter with a 2-step period: second differences of ≈5 m/s² (empty) and ≈12 m/s²
    (elastic deflection) at S4, aliased by the 2-step true-signal buffer into a slowly varying
    S4 offset and up to 16° of φ_4 error in the position detection. The bearings' bristle
    damping σ1 = 2e3 N m s/rad did the same on the empty loader (second differences of ≈4 m/s² at
    S4; in a benchmark run 0.16 rad of φ_4 error with the bucket rolled back, half the recording
    unusable): σ1 is now 2e2 and capped there by the plant."""
    fx = PlantEffects.realistic() if effects == "realistic" else PlantEffects().enable(*effects)
    p = Plant(effects=fx, payload=known_weight(mass), seed=0)
    p.reset(phi_bm=-0.3, phi_4=-0.38, settle_time=0.2)
    acc = []
    for k in range(500):
        p.step({"boom": 0.3, "bucket": 0.0})
        if k >= 100:
            acc.append(p.true_imu()[:, :3].copy())
    acc = np.array(acc)
    d2 = np.abs(acc[2:] - 2 * acc[1:-1] + acc[:-2]).max()
    assert d2 < 0.05
