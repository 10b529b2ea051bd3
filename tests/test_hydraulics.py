"""Tests for dynweisys.hydraulics and dynweisys.flags (thesis 4.1, 1.2.4, A.8)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
import tomli_w

from dynweisys import hydraulics as hy
from dynweisys.flags import SampleFlag, describe, empty_flags, ok, reasons
from dynweisys.machine import CylinderSpec

BAR = 1e5

# Table A.5 boom cylinder, areas computed here by hand (not via CylinderSpec) for independence.
D_P, D_R, D_SI, D_SO = 0.08, 0.04, 0.06, 0.05
A_A = math.pi / 4 * D_P**2  # 5.0265e-3 m²
A_B = math.pi / 4 * (D_P**2 - D_R**2)  # 3.7699e-3 m²
A_SP = math.pi / 4 * (D_P**2 - D_SI**2)  # 2.1991e-3 m²
A_SR = math.pi / 4 * (D_SO**2 - D_R**2)  # 7.0686e-4 m²


def _cyl(name="c", function="boom", dp=D_P, dr=D_R, dsi=D_SI, dso=D_SO):
    return CylinderSpec(name=name, joint=name + "_j", function=function, piston_diameter=dp,
                        rod_diameter=dr, piston_seal_inner_diameter=dsi,
                        rod_seal_outer_diameter=dso, stroke_min=0.9, stroke_max=1.5)


# ------------------------------------------------------------------------------- forces


def test_raw_force_eq_4_3_hand_value():
    # 100 bar on the piston, 10 bar on the rod side of the Table A.5 boom cylinder:
    # 1e7 * 5.0265e-3 − 1e6 * 3.7699e-3 = 50265.5 − 3769.9 = 46495.6 N
    f = hy.raw_force(100 * BAR, 10 * BAR, A_A, A_B)
    assert f == pytest.approx(1e7 * A_A - 1e6 * A_B, rel=1e-12)
    assert f == pytest.approx(46495.6, abs=0.1)


def test_function_raw_force_sums_cylinders():
    cyls = [_cyl("l"), _cyl("r")]
    f = hy.function_raw_force(120 * BAR, 8 * BAR, cyls)
    assert f == pytest.approx(2 * (120 * BAR * A_A - 8 * BAR * A_B), rel=1e-12)
    # different cylinders: still the plain sum of the single raw forces
    mixed = [_cyl("l"), _cyl("r", dp=0.07)]
    a_a2 = math.pi / 4 * 0.07**2
    a_b2 = math.pi / 4 * (0.07**2 - D_R**2)
    assert hy.function_raw_force(50 * BAR, 5 * BAR, mixed) == pytest.approx(
        50 * BAR * (A_A + a_a2) - 5 * BAR * (A_B + a_b2), rel=1e-12)
    with pytest.raises(ValueError, match="at least one cylinder"):
        hy.function_raw_force(1.0, 1.0, [])


def test_cylinder_spec_areas_match_hand_formulas():
    c = _cyl()
    assert (c.area_a, c.area_b, c.area_seal_piston, c.area_seal_rod) == pytest.approx(
        (A_A, A_B, A_SP, A_SR), rel=1e-12)


def test_seal_loads_eq_4_7_and_fig_4_10():
    # rod seal: p_B A_sealRod
    assert hy.seal_load_rod(20 * BAR, A_SR) == pytest.approx(2e6 * A_SR, rel=1e-12)
    # piston seal takes the higher pressure, from either side
    assert hy.seal_load_piston(150 * BAR, 20 * BAR, A_SP) == pytest.approx(1.5e7 * A_SP)
    assert hy.seal_load_piston(3 * BAR, 90 * BAR, A_SP) == pytest.approx(9e6 * A_SP)
    # sensor noise below zero gauge does not pull the seals
    assert hy.seal_load_rod(-0.5 * BAR, A_SR) == 0.0
    assert hy.seal_load_piston(-0.5 * BAR, -1 * BAR, A_SP) == 0.0


def test_thesis_friction_eq_4_10_values():
    c = hy.THESIS_FRICTION
    assert (c.k1, c.k2, c.k3) == (0.12, 0.07, 700.0)
    p_a, p_b = 100 * BAR, 12 * BAR
    f_sp, f_sr = 1e7 * A_SP, 1.2e6 * A_SR  # 21991.1 N, 848.2 N
    expected = 0.12 * f_sp + 0.07 * f_sr + 700.0  # eq. 4.10: 3398.3 N
    assert expected == pytest.approx(3398.3, abs=0.1)
    assert hy.friction_magnitude(p_a, p_b, A_SP, A_SR) == pytest.approx(expected, rel=1e-12)
    # eq. 4.11: sign and transition from tanh(k_tanh v)
    for v in (0.05, -0.05, 0.003, -0.001, 0.0):
        f = hy.friction_force(p_a, p_b, v, A_SP, A_SR)
        assert f == pytest.approx(math.tanh(c.k_tanh * v) * expected, rel=1e-12, abs=1e-12)
    assert hy.friction_force(p_a, p_b, 0.05, A_SP, A_SR) == pytest.approx(expected, rel=1e-8)
    assert hy.friction_force(p_a, p_b, -0.05, A_SP, A_SR) == pytest.approx(-expected, rel=1e-8)
    assert hy.friction_force(p_a, p_b, 0.0, A_SP, A_SR) == 0.0


def test_k_tanh_default_reaches_96_percent_at_5_mm_per_s():
    assert math.tanh(hy.K_TANH_DEFAULT * 0.005) >= 0.96
    assert math.tanh(hy.K_TANH_DEFAULT * 0.002) < 0.96  # not a step function


def test_function_friction_counts_k3_per_cylinder():
    cyls = [_cyl("l"), _cyl("r")]
    c0 = hy.FrictionCoefficients(0.0, 0.0, 700.0)
    assert hy.function_friction_force(0.0, 0.0, 1.0, cyls, c0) == pytest.approx(1400.0)
    f1 = hy.friction_force(80 * BAR, 6 * BAR, 0.03, A_SP, A_SR)
    assert hy.function_friction_force(80 * BAR, 6 * BAR, 0.03, cyls) == pytest.approx(2 * f1)


def test_vectorised_equals_scalar_loop():
    rng = np.random.default_rng(3)
    p_a = rng.uniform(0, 200 * BAR, 50)
    p_b = rng.uniform(0, 50 * BAR, 50)
    v = rng.uniform(-0.1, 0.1, 50)
    fr = hy.friction_force(p_a, p_b, v, A_SP, A_SR)
    raw = hy.raw_force(p_a, p_b, A_A, A_B)
    assert fr.shape == raw.shape == (50,)
    for i in range(50):
        assert fr[i] == pytest.approx(hy.friction_force(p_a[i], p_b[i], v[i], A_SP, A_SR), rel=1e-14)
        assert raw[i] == pytest.approx(hy.raw_force(p_a[i], p_b[i], A_A, A_B), rel=1e-14)


def test_friction_coefficients_dict_and_toml_round_trip():
    c = hy.FrictionCoefficients(k1=0.1, k2=0.05, k3=650.0, k_tanh=300.0)
    text = tomli_w.dumps({"friction": c.to_dict()})
    back = hy.FrictionCoefficients.from_dict(tomllib.loads(text)["friction"])
    assert back == c
    # k_tanh optional in a record
    assert hy.FrictionCoefficients.from_dict({"k1": 1, "k2": 2, "k3": 3}).k_tanh == hy.K_TANH_DEFAULT


def test_friction_coefficients_errors():
    with pytest.raises(ValueError, match="unknown friction coefficient"):
        hy.FrictionCoefficients.from_dict({"k1": 0.1, "k2": 0.1, "k3": 1.0, "k4": 2.0})
    with pytest.raises(ValueError, match="missing friction coefficient"):
        hy.FrictionCoefficients.from_dict({"k1": 0.1, "k2": 0.1})
    with pytest.raises(ValueError, match="must be numbers"):
        hy.FrictionCoefficients.from_dict({"k1": "a", "k2": 0.1, "k3": 1.0})
    with pytest.raises(ValueError, match="finite"):
        hy.FrictionCoefficients(k1=float("nan"), k2=0.0, k3=0.0)
    with pytest.raises(ValueError, match="k_tanh.*positive"):
        hy.FrictionCoefficients(k1=0.1, k2=0.0, k3=0.0, k_tanh=0.0)


# ------------------------------------------------------------------------------- line drop


def test_line_drop_laminar_hagen_poiseuille_and_eq_a22_signs():
    # Hagen–Poiseuille (eq. A.19) for a 2 m hose of 12 mm bore, η = 0.03 Pa s (≈ 35 cSt oil):
    r, l, eta = 0.006, 2.0, 0.03
    k_d = math.pi * r**4 / (8 * eta * l)
    ld = hy.LineDrop.from_conductance({"boom": k_d})
    alpha = A_A / A_B
    v = 0.1
    dp_b = ld.drop("boom", A_B * v)
    assert dp_b == pytest.approx(A_B * v / k_d, rel=1e-12)
    p_a, p_b = hy.chamber_pressures(100 * BAR, 10 * BAR, v, A_A, A_B, ld.laminar["boom"])
    # extending: sensor A reads high, sensor B reads low (eq. 1.4)
    assert p_a == pytest.approx(100 * BAR - alpha * dp_b, rel=1e-12)  # Δp_A = α Δp_B (A.20)
    assert p_b == pytest.approx(10 * BAR + dp_b, rel=1e-12)
    # retracting: the other way round
    p_a2, p_b2 = hy.chamber_pressures(100 * BAR, 10 * BAR, -v, A_A, A_B, ld.laminar["boom"])
    assert p_a2 == pytest.approx(100 * BAR + alpha * dp_b)
    assert p_b2 == pytest.approx(10 * BAR - dp_b)
    # off: pass through
    assert hy.chamber_pressures(1.0, 2.0, v, A_A, A_B, 0.0) == (1.0, 2.0)
    assert hy.LineDrop().is_off("boom") and not ld.is_off("boom")


def test_line_drop_quadratic_term_sign():
    assert hy.line_pressure_drop(2e-3, 0.0, 1e11) == pytest.approx(4e5)
    assert hy.line_pressure_drop(-2e-3, 0.0, 1e11) == pytest.approx(-4e5)
    assert hy.line_pressure_drop(np.array([1e-3, -1e-3]), 1e8, 1e11).tolist() == pytest.approx(
        [1e5 + 1e5, -2e5])


def test_line_drop_record_round_trip_and_errors():
    ld = hy.LineDrop(laminar={"boom": 2.5e8}, quadratic={"bucket": 1e10})
    back = hy.LineDrop.from_dict(tomllib.loads(tomli_w.dumps({"line_drop": ld.to_dict()}))["line_drop"])
    assert back == ld
    with pytest.raises(ValueError, match="must be a finite number ≥ 0"):
        hy.LineDrop(laminar={"boom": -1.0})
    with pytest.raises(ValueError, match="unknown line drop key"):
        hy.LineDrop.from_dict({"turbulent": {}})
    with pytest.raises(ValueError, match="must be positive"):
        hy.LineDrop.from_conductance({"boom": 0.0})
    assert hy.LineDrop.from_conductance({"boom": math.inf}).is_off("boom")


def _synthetic_lift(force_over_ab, p_b_chamber, alpha, area_b, resistance, v):
    """Sensor pressures for a lift at velocity v whose chamber pressures satisfy the force
    balance α p_A − p_B = force_over_ab (eq. A.23) — built forwards from eq. A.22."""
    p_a_chamber = (force_over_ab + p_b_chamber) / alpha
    dp_b = resistance * area_b * v
    return p_a_chamber + alpha * dp_b, p_b_chamber - dp_b


def test_identify_line_drop_eq_a26_recovers_known_drop():
    alpha = A_A / A_B
    area_b = 2 * A_B  # two cylinders on one line
    resistance = 4.0e8  # Pa s/m³ -> at 0.12 m/s: Δp_B = 4e8 * 7.54e-3 * 0.12 = 3.6 bar
    load = 90 * BAR  # (F_cyl + F_friction)/A_B, the same for both lifts (A.24)
    v_fast = 0.12
    # slow lift: no drop (A.21); fast lift: rod side back pressure rises by 4 bar from the valve
    pa1, pb1 = _synthetic_lift(load, 6 * BAR, alpha, area_b, resistance, 0.0)
    pa2, pb2 = _synthetic_lift(load, 10 * BAR, alpha, area_b, resistance, v_fast)
    dp_b, k_d = hy.identify_line_drop(pa1, pb1, pa2, pb2, alpha, v_fast, area_b)
    true_dp_b = resistance * area_b * v_fast
    assert dp_b == pytest.approx(true_dp_b, rel=0.01)
    assert k_d == pytest.approx(1 / resistance, rel=0.01)

    # noisy arrays (seeded) at matching positions, and a slow lift that is not quite at rest
    rng = np.random.default_rng(11)
    n = 400
    pa1, pb1 = _synthetic_lift(load, 6 * BAR, alpha, area_b, resistance, 0.015)
    pa2, pb2 = _synthetic_lift(load, 10 * BAR, alpha, area_b, resistance, v_fast)
    noisy = [x + rng.normal(0, 0.3 * BAR, n) for x in (pa1, pb1, pa2, pb2)]
    dp_b, k_d = hy.identify_line_drop(*noisy, alpha, v_fast, area_b, v_slow=0.015)
    assert dp_b == pytest.approx(true_dp_b, rel=0.01)
    # ignoring the slow lift's drop (thesis A.21) underestimates by v_slow/v_fast = 12.5 %
    dp_b_thesis, _ = hy.identify_line_drop(*noisy, alpha, v_fast, area_b)
    assert dp_b_thesis == pytest.approx(true_dp_b * (1 - 0.015 / v_fast), rel=0.01)

    # the identified line drop restores the slow lift's force balance from the fast lift
    ld = hy.LineDrop.from_conductance({"boom": k_d})
    pa_c, pb_c = hy.chamber_pressures(pa2, pb2, v_fast, alpha * area_b, area_b, ld.laminar["boom"])
    assert alpha * pa_c - pb_c == pytest.approx(load, rel=1e-3)


def test_identify_line_drop_errors_and_no_drop():
    assert hy.identify_line_drop(1e6, 1e5, 1e6, 1e5, 1.3, 0.1, 1e-3) == (0.0, math.inf)
    with pytest.raises(ValueError, match="not finite"):
        hy.identify_line_drop(np.nan, 1e5, 1e6, 1e5, 1.3, 0.1, 1e-3)
    with pytest.raises(ValueError, match="must be positive"):
        hy.identify_line_drop(1e6, 1e5, 1e6, 1e5, -1.0, 0.1, 1e-3)
    with pytest.raises(ValueError, match="must differ"):
        hy.identify_line_drop(1e6, 1e5, 1e6, 1e5, 1.3, 0.0, 1e-3)


# ------------------------------------------------------------------------------- validation


def test_end_stroke_flags_only_near_the_stops():
    s = np.array([0.915, 0.92, 0.9249, 0.926, 1.2, 1.484, 1.4851, 1.495, 1.6, np.nan])
    got = hy.end_stroke(s, 0.915, 1.495, margin=0.01)
    assert got.tolist() == [True, True, True, False, False, False, True, True, True, False]
    assert hy.end_stroke(0.93, 0.915, 1.495, margin=0.02) is True
    assert hy.end_stroke(0.93, 0.915, 1.495) is False
    with pytest.raises(ValueError, match="margin"):
        hy.end_stroke(1.0, 0.9, 1.5, margin=-0.1)


def test_pressure_flags():
    p = np.array([0.0, -1 * BAR, -3 * BAR, 250 * BAR, 301 * BAR, np.nan, np.inf, -np.inf])
    f = hy.pressure_flags(p)
    M, R = int(SampleFlag.PRESSURE_MISSING), int(SampleFlag.PRESSURE_RANGE)
    assert f.tolist() == [0, 0, R, 0, R, M, M, M]
    assert hy.pressure_flags(None) == M
    assert hy.pressure_flags(50 * BAR) == 0
    assert hy.pressure_flags(50 * BAR, pressure_range=(0.0, 40 * BAR)) == R


def test_velocity_flags():
    f = hy.velocity_flags(np.array([0.0, -0.2, np.nan, np.inf]))
    V = int(SampleFlag.VELOCITY_INVALID)
    assert f.tolist() == [0, 0, V, V]
    assert hy.velocity_flags(None) == V
    assert hy.velocity_flags(0.01) == 0


def test_flags_helpers():
    f = SampleFlag.PRESSURE_RANGE | SampleFlag.END_STROKE
    assert reasons(f) == ["cylinder pressure outside the sensor range",
                          "cylinder at or near an end stop (force not measurable)"]
    assert describe(0) == "ok"
    assert reasons(1 << 30) == ["unknown flag bits 0x40000000"]
    assert ok(np.array([0, 2, 0])).tolist() == [True, False, True]
    assert ok(0) is True
    assert empty_flags(4).tolist() == [0, 0, 0, 0]
    names = {m.name for m in SampleFlag}
    assert {"PRESSURE_MISSING", "PRESSURE_RANGE", "VELOCITY_INVALID", "END_STROKE",
            "POSITION_UNKNOWN", "IMU_FAULT", "NOT_DETERMINABLE", "STANDSTILL"} <= names
    assert len({int(m) for m in SampleFlag if m}) == len([m for m in SampleFlag if m])


def test_oil_viscosity_walther_through_the_data_sheet_points():
    """ASTM D341 through ν(40 °C) and ν(100 °C) of ISO VG 46 gives those two back, and at 50 °C the
    ≈ 30 mm²/s of VG 46 tables (VI ≈ 100: 29–31 mm²/s); η ratio 30/50 °C independent of the base."""
    nu40, nu100 = hy.ISO_VG46
    assert hy.walther_viscosity(313.15) == pytest.approx(nu40, rel=1e-12)
    assert hy.walther_viscosity(373.15) == pytest.approx(nu100, rel=1e-12)
    assert 29e-6 < hy.walther_viscosity(323.15) < 31.5e-6
    r = hy.viscosity_ratio(303.15, 323.15)
    assert r == pytest.approx(hy.walther_viscosity(303.15) / hy.walther_viscosity(323.15), rel=1e-12)
    assert hy.viscosity_ratio(np.array([323.15, np.nan, 40.0, 1e4]), 323.15) == pytest.approx([1.0] * 4)


def test_line_drop_with_temperature_and_viscous_seal_friction():
    """R_lam scales with η(T)/η(T_ref); no temperature means as calibrated; the viscous seal
    friction is c·v; the record form round-trips; bad values are refused."""
    ld = hy.LineDrop(laminar={"boom": 2.0e8}, seal_viscous={"boom": 4000.0}, temperature=303.15)
    assert ld.resistance("boom") == 2.0e8 and ld.resistance("boom", None) == 2.0e8
    assert ld.resistance("boom", 323.15) == pytest.approx(2.0e8 * hy.viscosity_ratio(323.15, 303.15))
    assert ld.resistance("boom", 323.15) < 0.5 * 2.0e8  # VG 46: 2.5× thinner at 50 °C than at 30 °C
    assert ld.viscous_force("boom", np.array([0.1, -0.05])) == pytest.approx([400.0, -200.0])
    assert not ld.is_off("boom") and ld.is_off("bucket")
    assert not hy.LineDrop(seal_viscous={"boom": 1.0}).is_off("boom")
    p_a, p_b = ld.chamber_pressures("boom", 100e5, 5e5, 0.1, 0.01, 0.005, 323.15)
    r = ld.resistance("boom", 323.15)
    assert (100e5 - p_a, p_b - 5e5) == pytest.approx((r * 0.001, r * 0.0005))
    back = hy.LineDrop.from_dict(tomllib.loads(tomli_w.dumps({"line_drop": ld.to_dict()}))["line_drop"])
    assert back == ld
    with pytest.raises(ValueError, match="temperature"):
        hy.LineDrop(laminar={"boom": 1.0}, temperature=30.0)  # °C, not K
    with pytest.raises(ValueError, match="seal_viscous"):
        hy.LineDrop(seal_viscous={"boom": -1.0})
    with pytest.raises(ValueError, match="nu_40"):
        hy.LineDrop(nu_40=1e-6, nu_100=7e-6)


def test_substitute_clipped_replaces_readings_at_the_range_floor_only():
    """A raw reading at the floor (within 1 Pa) takes the substitute, whatever the zero correction
    made of it; readings above it, NaN and other channels stay as corrected."""
    raw = {"p_boom_a": np.array([0.0, 0.5, 3e5, np.nan]), "p_boom_b": 0.0, "s3_ax": np.zeros(4)}
    corrected = hy.correct_pressures(raw, {"p_boom_a": -0.7e5, "p_boom_b": 0.2e5})
    out = hy.substitute_clipped(raw, corrected, 0.0, -0.9e5)
    np.testing.assert_array_equal(out["p_boom_a"][:3], [-0.9e5, -0.9e5, 3.7e5])
    assert np.isnan(out["p_boom_a"][3]) and out["p_boom_b"] == -0.9e5 and out["s3_ax"] is raw["s3_ax"]
    assert hy.substitute_clipped(raw, corrected, -2e5, -0.9e5)["p_boom_a"][0] == pytest.approx(0.7e5)


def test_range_floor_finds_a_plateau_and_not_a_smooth_minimum():
    """A channel clipped at 0 bar in 10 % of its samples has its floor there, the mask marks
    exactly those samples (a reading 0.5 Pa above the floor too, one 2 Pa above not); a sine of
    10 kPa amplitude sampled at 100 Hz, a plateau of too few samples or one above 1 bar do
    not clip; NaN is neither."""
    t = np.arange(2000) / 100.0
    p = 50e5 + 10e3 * np.sin(t)
    at = (np.arange(2000) % 10) == 0
    clipped = np.where(at, 0.0, p)
    clipped[1], clipped[2] = 0.5, 2.0
    clipped[3] = np.nan
    lo, mask = hy.range_floor(clipped)
    assert lo == 0.0
    np.testing.assert_array_equal(mask, at | (np.arange(2000) == 1))
    assert hy.range_floor(p)[1] is None and hy.range_floor(p)[0] == pytest.approx(50e5 - 10e3, abs=1.0)
    few = np.where(np.arange(2000) < 15, 0.0, p)                   # 15 samples < 20
    assert hy.range_floor(few)[1] is None
    high = np.where(at, 2e5, p)                                     # a 2-bar plateau
    assert hy.range_floor(high)[1] is None and hy.range_floor(high, max_floor=3e5)[1] is not None
    assert hy.range_floor(np.full(5, np.nan)) == (pytest.approx(np.nan, nan_ok=True), None)


def test_line_drop_takes_no_chamber_below_the_cavitation_pressure():
    """Lowering (v < 0) fills the rod chamber through its line: the chamber is below the sensor by
    the drop (eq. A.22), but not below the cavitation pressure a floor reading stands for."""
    p_a, p_b = hy.chamber_pressures(np.array([50e5, 50e5, np.nan]), np.array([-0.9e5, 3e5, -0.9e5]),
                                    -0.1, 0.01, 0.008, 1.3e8)
    assert p_b[0] < -0.9e5 and p_a[0] > 50e5
    q_a, q_b = hy.chamber_pressures(np.array([50e5, 50e5, np.nan]), np.array([-0.9e5, 3e5, -0.9e5]),
                                    -0.1, 0.01, 0.008, 1.3e8, min_pressure=-0.9e5)
    np.testing.assert_array_equal(q_b[:2], [-0.9e5, p_b[1]])
    np.testing.assert_array_equal(q_a[:2], p_a[:2])
    assert np.isnan(q_a[2]) and q_b[2] == -0.9e5
