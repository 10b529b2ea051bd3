"""Tests of the effects registry (dynweisys.effects) and the plant switches (dynweisys.sim.effects)."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

import dynweisys.effects as fx_mod
from dynweisys.effects import EFFECTS, Effect, PlantParameter, effect_names, get_effect
from dynweisys.machine import read_machine_spec, reference_urdf
from dynweisys.sim.effects import PlantEffects
from dynweisys.sim.friction import SealFriction
from dynweisys.sim.hydraulics import HydraulicFunction, HydraulicFunctionParams
from dynweisys.sim.sensors import ImuParams

REQUIRED = {
    "seal_friction", "stribeck", "asymmetric_rod_seal", "line_pressure_drop", "imu_bias",
    "imu_scale", "imu_misalignment", "sensor_time_lag", "extra_boom_mass", "inertia_error",
    "hose_forces", "oil_mass", "elastic_deflection", "swinging_payload", "standstill_settling",
    "bearing_friction",
}


def test_registry_has_every_required_effect():
    assert REQUIRED <= set(EFFECTS)
    for name, e in EFFECTS.items():
        assert e.name == name and e.description and e.thesis_reference and e.parameters
        assert e.plant_switch == f"{e.plant_group}.enabled"
        for r in e.requires:
            assert r in EFFECTS and r != name


def test_every_effect_names_existing_plant_parameters():
    """Registry → plant: each group and field exists, defaults agree, switches are off."""
    groups = {f.name: f for f in fields(PlantEffects)}
    plant = PlantEffects()
    for e in EFFECTS.values():
        assert e.plant_group in groups, e.name
        group = getattr(plant, e.plant_group)
        assert group.enabled is False, f"{e.name} must be off by default"
        for p in e.parameters:
            assert hasattr(group, p.field), p.name
            assert getattr(group, p.field) == pytest.approx(p.default), p.name
            assert p.low <= p.default <= p.high


def test_every_plant_group_and_field_belongs_to_one_effect():
    """Plant → registry: no switch or magnitude without its effect entry."""
    owners = {}
    for e in EFFECTS.values():
        owners.setdefault(e.plant_group, []).append(e.name)
    for f in fields(PlantEffects):
        assert owners.get(f.name) == [f.name], f"group {f.name!r} owned by {owners.get(f.name)}"
        group_fields = {g.name for g in fields(getattr(PlantEffects(), f.name))}
        assert "enabled" in group_fields
        named = {p.field for p in EFFECTS[f.name].parameters}
        assert group_fields - {"enabled"} == named, f.name


def test_registry_does_not_import_the_plant():
    """The wall: the estimator side imports effects.py; it must not pull in dynweisys.sim."""
    code = ("import sys, dynweisys.effects; "
            "print(sorted(m for m in sys.modules if m.startswith('dynweisys.sim')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    tree = ast.parse(Path(fx_mod.__file__).read_text())
    mods = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    mods += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not any("sim" in m.split(".") for m in mods)


def test_lookups_and_slot_registration(monkeypatch):
    assert set(effect_names("friction")) == {"seal_friction", "stribeck", "asymmetric_rod_seal",
                                             "bearing_friction"}
    with pytest.raises(KeyError, match="known: seal_friction"):
        get_effect("gremlins")
    with pytest.raises(ValueError, match="unknown category"):
        effect_names("magic")
    monkeypatch.setattr(fx_mod, "EFFECTS", dict(EFFECTS))  # restore after the test
    # start from empty slots (dynweisys.gap fills them when it is imported)
    fx_mod.EFFECTS["line_pressure_drop"] = dataclasses.replace(fx_mod.EFFECTS["line_pressure_drop"],
                                                               correction=None, signature=None)

    def sig(q):
        return np.column_stack([q["v"]])

    e = fx_mod.register_signature("line_pressure_drop", sig)
    assert e.signature is sig and fx_mod.EFFECTS["line_pressure_drop"].signature is sig
    e = fx_mod.register_correction("line_pressure_drop", dict)
    assert e.correction is dict and e.signature is sig


def test_parameter_and_effect_validation():
    with pytest.raises(ValueError, match="not in"):
        PlantParameter("a.b", 5.0, 0.0, 1.0, "m")
    with pytest.raises(ValueError, match="group"):
        PlantParameter("ab", 0.5, 0.0, 1.0, "m")
    with pytest.raises(ValueError, match="log-uniform"):
        PlantParameter("a.b", 0.5, 0.0, 1.0, "m", "loguniform")
    with pytest.raises(ValueError, match="not in group"):
        Effect("x", "d", "r", "friction", "x", (PlantParameter("y.b", 0.5, 0.0, 1.0, "m"),))
    assert get_effect("stribeck").parameter("stiction_ratio").name == "stribeck.stiction_ratio"
    with pytest.raises(KeyError, match="no plant parameter"):
        get_effect("stribeck").parameter("nope")


def test_draw_is_seeded_and_inside_the_registry_ranges():
    base = PlantEffects()
    a = base.draw(np.random.default_rng(1), names=list(EFFECTS))
    b = base.draw(np.random.default_rng(1), names=list(EFFECTS))
    assert a == b and a != base.draw(np.random.default_rng(2), names=list(EFFECTS))
    assert a.enabled_effects() == PlantEffects.group_names()
    for e in EFFECTS.values():
        for p in e.parameters:
            v = getattr(getattr(a, e.plant_group), p.field)
            assert p.low <= v <= p.high, p.name
    # draw() without names redraws only the effects that are on
    c = base.enable("imu_scale").draw(np.random.default_rng(3))
    assert c.enabled_effects() == ["imu_scale"] and c.imu_scale.scale != 0.04


def test_off_plant_is_ideal_and_variants_need_their_base():
    s = PlantEffects().plant_settings()
    assert s["seal_friction"] is None and s["bearing_friction"] is None
    assert s["sensor_line_length"] == 0.0 and s["imu_lag"] == 0.0 and s["valve_leakage"] == 0.0
    assert s["as_built"] == {"mass_tolerance": 0.0, "cog_tolerance": 0.0, "valve_mass": 0.0,
                             "valve_position": None}
    assert s["oil_temperature"] == pytest.approx(323.15)
    imu = PlantEffects().imu_params(np.random.default_rng(0))
    assert imu == ImuParams()
    only_variant = PlantEffects().enable("stribeck")
    assert not only_variant.is_on("stribeck") and only_variant.seal_friction_params() is None
    sf = PlantEffects().enable("seal_friction").seal_friction_params()
    assert sf.stiction_ratio == 1.0 and sf.rod_asymmetry == 0.0 and sf.settle_gain == 0.0
    full = PlantEffects().enable("seal_friction", "stribeck", "asymmetric_rod_seal",
                                 seal_friction={"scale": 1.2}).seal_friction_params()
    assert (full.scale, full.stiction_ratio, full.rod_asymmetry) == (1.2, 1.3, 0.3)


def test_realistic_settings_use_the_registry_defaults():
    r = PlantEffects.realistic()
    assert "swinging_payload" not in r.enabled_effects()
    s = r.plant_settings()
    assert s["sensor_line_length"] == get_effect("line_pressure_drop").parameter("sensor_line_length").default
    assert s["imu_lag"] == 0.02 and s["valve_leakage"] == 2e-15
    assert s["bearing_friction"].mu == 0.105
    assert s["as_built"]["valve_position"] == (1.5, 0.0, 0.35)
    p = r.imu_params(np.random.default_rng(4))
    assert p.delay == 0.02 and all(abs(x) <= 0.04 for x in p.accel_scale)
    ps = r.pressure_sensor_params(np.random.default_rng(5))
    assert ps.noise == 0.1e5 and ps.resolution == pytest.approx(250e5 / 4096)
    assert r.to_dict()["stribeck"] == {"enabled": True, "stiction_ratio": 1.3, "stribeck_velocity": 0.005}


def test_standstill_settling_signature_pressure_force_decays_without_visible_drift():
    """A.6: with leakage and LuGre seals, the force measured by pressures falls at standstill
    while the cylinder drifts by micrometres; the fall equals the load the bristles take up,
    2 σ0 Δs. Without the effect nothing changes; without friction the force stays m g."""
    cyl = read_machine_spec(reference_urdf()).cylinders_of("boom")

    def run(fx, t_end=10.0, dt=1e-3):
        P = HydraulicFunctionParams.from_cylinders(cyl, valve=fx.valve_params())
        hyd = HydraulicFunction(P)
        fp = fx.seal_friction_params()
        fr = SealFriction.from_cylinders(cyl, fp) if fp else None
        m, g, s, v = 3000.0, 9.81, 1.2, 0.0
        pb = 5e5
        st = hyd.initial_state(p_a=(m * g + pb * P.area_b.sum()) / P.area_a.sum(), p_b=pb)
        fs = fr.initial_state() if fr else None
        for _ in range(int(t_end / dt)):
            ff = fr.step(fs, dt, [v, v], st.p_a, st.p_b) if fr else 0.0
            v += (hyd.cylinder_forces(st, ff).sum() - m * g) / m * dt
            s += v * dt
            hyd.step(st, dt, 0.0, [s, s], [v, v])
        raw = float(st.p_a * P.area_a.sum() - st.p_b * P.area_b.sum())
        return raw - m * g, s - 1.2, fp

    d_raw, drift, _ = run(PlantEffects())
    assert d_raw == pytest.approx(0.0, abs=1e-6) and drift == 0.0
    d_raw, drift, _ = run(PlantEffects().enable("standstill_settling"))
    assert abs(d_raw) < 1.0 and drift < 0  # leaks and sinks, force still m g
    d_raw, drift, fp = run(PlantEffects().enable("standstill_settling", "seal_friction"))
    assert d_raw < -50.0  # the pressures "lose" load ...
    assert -2e-5 < drift < 0  # ... while the cylinder moves by micrometres only
    assert d_raw == pytest.approx(2 * fp.bristle_stiffness * drift, rel=0.02)
