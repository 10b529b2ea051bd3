"""Issue #7: the calibration bars measured on the plant (realistic effects, as-built perturbation,
sensor noise on), against the plant's ground truth.

Default run: the pressure-sensor zero (no mechanics to simulate). The bars that need the
calibration manoeuvres (≈ 8 min of simulation with 2 processes) are ``slow``: set
``DYNWEISYS_SLOW=1``; set ``DYNWEISYS_CALIBRATION_WORK`` to a directory to keep and reuse the
recordings of ``scripts/make_reference_calibration.py`` (``--work``).

Bars (issue #7):

- r_cogSum (4.6.2–4.6.4) within 30 mm of the as-built machine's merged CoG, level and tilted ±5°;
- IMU mounting angles within 0.2° and accelerometer offsets within 10 % of the injected error (3.5, 3.6);
- line pressure drop Δp_B (A.8, eq. A.26) within 10 % of the plant's chamber − sensor difference;
- friction R² ≥ 0.8 on held-out manoeuvres (in ``test_calibration.py``) and the warnings for
  too fast / too short movements.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from dynweisys.calibration.procedures import PressureOffsetCalibration, ReducedModelCalibration
from dynweisys.model import LoaderModel
from dynweisys.recording import (
    Recording,
    load_ground_truth,
    load_recording,
    save_ground_truth,
    save_recording,
)

_SLOW = pytest.mark.skipif(not os.environ.get("DYNWEISYS_SLOW"), reason="slow: set DYNWEISYS_SLOW=1")
R_COG_BAR = 0.030  # [m]
MOUNT_BAR = math.radians(0.2)
OFFSET_BAR = 0.10  # of the injected offset
LINE_DROP_BAR = 0.10


# ------------------------------------------------------------------------------------------------
# pressure-sensor zero (default run)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plant_pressure_sensors():
    """The plant's own pressure sensors (seed 1, drawn offsets of ±0.3 bar, 0-bar range clip)."""
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.scenarios import resolve_effects

    return Plant(None, effects=resolve_effects("realistic"), seed=1).pressure_sensors


def _relieved(sensors, p: float, name: str) -> Recording:
    t = np.arange(0.0, 5.0, 0.001)
    t_out = np.arange(0.0, 4.95, 0.01)
    return Recording(t_out, {k: s.measure(t, np.full_like(t, p), t_out=t_out) for k, s in sensors.items()},
                     meta={"name": name, "reference_pressure": p})


def test_clipped_negative_zero_offsets_need_a_reference_pressure(plant_pressure_sensors):
    """A negative offset is clipped by the 0-bar range minimum (the plant's seed 1 has two): the
    0-bar recording alone gets them wrong by their full size; with a second recording of the
    relieved lines at a known 5 bar every offset is within 3 kPa (noise 0.1 bar / √495)."""
    sens = plant_pressure_sensors
    true = {k: s.params.offset for k, s in sens.items()}
    assert any(v < -2e4 for v in true.values()), "seed 1 should draw a clearly negative offset"
    zero = _relieved(sens, 0.0, "zero")
    only_zero = PressureOffsetCalibration().fit(zero)
    assert any("clipped" in w for w in only_zero.report_["warnings"])
    assert max(abs(only_zero.offsets_[k] - v) for k, v in true.items()) > 2e4
    both = PressureOffsetCalibration().fit([zero, _relieved(sens, 5e5, "ref5")])
    for k, v in true.items():
        assert both.offsets_[k] == pytest.approx(v, abs=3e3), k
    # two levels: the gain error is fitted too (drawn with σ = 0.25 %)
    three = PressureOffsetCalibration().fit([zero, _relieved(sens, 5e5, "ref5"), _relieved(sens, 20e5, "ref20")])
    for k, s in sens.items():
        if k not in three.report_["clipped"]:
            assert three.gains_[k] == pytest.approx(s.params.gain_error, abs=2e-3), k
            assert three.offsets_[k] == pytest.approx(true[k], abs=5e3), k


def test_span_error_from_a_reference_near_working_pressure(plant_pressure_sensors):
    """The plant's sensors are 0.25 %-class (span error σ 0.25 %): a 0/5-bar pair cannot see it
    (0.0125 bar between its levels, under the 0.06-bar quantisation) and its gain stays out of
    the corrections; a 150-bar level (hand pump, reference gauge) fits every span error to
    0.05 % absolute, and the corrected reading of a 200-bar line is within 0.1 bar."""
    from dynweisys.hydraulics import correct_pressures

    sens = plant_pressure_sensors
    zero, ref5 = _relieved(sens, 0.0, "zero"), _relieved(sens, 5e5, "ref5")
    short = PressureOffsetCalibration().fit([zero, ref5])
    assert not any(k.endswith("_gain") for k in short.corrections_)
    est = PressureOffsetCalibration().fit([zero, ref5, _relieved(sens, 150e5, "ref150")])
    for k, s in sens.items():
        assert est.corrections_[f"{k}_gain"] == pytest.approx(s.params.gain_error, abs=5e-4), k
    line = _relieved(sens, 200e5, "line200")
    fixed = correct_pressures(line.channels, est.corrections_)
    for k in sens:
        assert np.mean(fixed[k]) == pytest.approx(200e5, abs=0.1e5), k
    assert any(abs(np.mean(line.channels[k]) - 200e5) > 0.3e5 for k in sens), "no span error to correct"


# ------------------------------------------------------------------------------------------------
# the reference calibration chain on the plant (slow)
# ------------------------------------------------------------------------------------------------
# ``plant_reference`` (script module, work dir, procedures, comparison): conftest.py


@pytest.mark.slow
@_SLOW
def test_plant_r_cog_sum_level(plant_reference):
    """m_Sum·r_cogSum of the reference chain against the as-built machine (extra valve, CoG
    tolerances) with the oil in its cylinders. Measured 2026-12-13 (third session, span errors
    corrected, heavy test weight): 19 mm; 28 mm against the rigid bodies alone (the oil is ≈ 8 kg, 10 mm)."""
    *_, cmp = plant_reference
    assert cmp["m_r_error_mm"] < 1e3 * R_COG_BAR


@pytest.fixture(scope="module")
def tilted_boom_slow(plant_reference):
    """Short slow empty boom up/down on ±5° ground pitch (same plant, seed 1): {slope: (rec, truth)}."""
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.mechanics import Terrain
    from dynweisys.sim.plant import Plant

    _, work, *_ = plant_reference
    out = {}
    for deg in (-5, 5):
        name = f"boom_slow_tilt{deg:+d}"
        if not (work / f"{name}.csv").is_file():
            sc = S.calibration_slow_boom(speed=0.02, low=0.1, high=0.85, seed=1,
                                         terrain=Terrain(slope_x=math.radians(deg)))
            plant = Plant(None, effects=S.resolve_effects("realistic"), as_built=sc.as_built, payload=sc.payload,
                          terrain=sc.terrain, seed=1)
            rec, tr = plant.run(sc, progress=False)
            rec.meta["name"] = name
            save_recording(rec, work / name)
            save_ground_truth(tr, work / name)
        out[deg] = name
    return out


@pytest.mark.slow
@_SLOW
def test_plant_r_cog_sum_tilted(plant_reference, tilted_boom_slow):
    """The same bar on a machine standing on ±5° ground: the tilt from the chassis IMU (eq. A.14)
    enters ψ = φ_BM + φ_tilt (eq. 4.55). Measured: 21.9 mm (nose up 4.9°), 15.4 mm (nose down 5.5°)."""
    M, work, procs, _ = plant_reference
    for deg, name in tilted_boom_slow.items():
        r_true, lm_true = M.true_merged_cog(work, name)
        tr = load_ground_truth(work / name)
        assert abs(abs(np.mean(tr["chassis_pitch"])) - math.radians(abs(deg))) < math.radians(1.5)  # R_y sense: uphill = nose up
        est = ReducedModelCalibration(machine=LoaderModel(), imu_corrections=procs["imu"].corrections_,
                                      friction=procs["friction"].coefficients_, line_drop=procs["line_drop"].line_drop_,
                                      pressure_offsets=procs["pressure_offsets"].offsets_).fit(load_recording(work / name))
        err = np.linalg.norm(est.m_sum_ * est.r_cog_sum_ - lm_true.m_sum * r_true) / lm_true.m_sum
        assert err < R_COG_BAR, f"{deg:+d}°: {err * 1e3:.0f} mm"


@pytest.mark.slow
@_SLOW
def test_plant_warnings_for_unsuitable_movements(plant_reference):
    """Plant recordings that do not suit a procedure are reported (4.1.1, 4.6.4): the boom_speeds
    runs (up to 100 mm/s) are too fast for the merged CoG, the bucket's short strokes in the
    friction set too short, and the static-pose manoeuvre drives the cylinders onto their end stops."""
    _, work, procs, _ = plant_reference
    lm = LoaderModel()
    off = procs["pressure_offsets"].offsets_
    fast = ReducedModelCalibration(machine=lm, pressure_offsets=off).fit(load_recording(work / "boom_speeds"))
    assert any("too fast" in x for x in fast.report_["warnings"])
    assert any("too short" in x for x in procs["friction"].report_["warnings"])
    from dynweisys.calibration._base import analyse_recording, movement_segments

    kin = analyse_recording("imu_poses", load_recording(work / "imu_poses"), lm)
    assert any("end stroke" in w for seg in movement_segments(kin, "boom", lm) for w in seg.warnings)


@pytest.mark.slow
@_SLOW
def test_plant_pressure_offsets(plant_reference):
    """The reference chain's sensor zero (0 bar + 5 bar reference) against the plant's offsets."""
    *_, cmp = plant_reference
    for k, v in cmp["pressure_offsets"]["true"].items():
        assert cmp["pressure_offsets"]["fit"][k] == pytest.approx(v, abs=3e3), k


def _imu_errors(cmp_imu: dict, name: str) -> tuple[float, float, float]:
    """(mount error [rad], offset error norm [m/s²], injected offset norm [m/s²]) of one IMU."""
    c = cmp_imu[name]
    err = float(np.hypot(*(np.array(c["offset_fit"]) - np.array(c["offset_true"]))))
    return math.radians(c["mount_error_deg"]), err, float(np.hypot(*c["offset_true"]))


@pytest.mark.slow
@_SLOW
def test_plant_imu_mounting_angles(plant_reference):
    """The reference chain (offsets and scales from the bench, then static poses on level ground
    and on ±5° ramps with a boom inclinometer): every IMU's mounting angle within 0.2°. Measured:
    S2 −0.01°, S3 +0.01°, S4 +0.00° (without the bench: S2 +0.01°, S3 +0.03°, S4 −0.00°; on the
    level-only poses without the bench S2 was +0.41°)."""
    *_, cmp = plant_reference
    for name in ("S2", "S3", "S4"):
        mount, *_ = _imu_errors(cmp["imu"], name)
        assert abs(mount) < MOUNT_BAR, f"{name}: {math.degrees(mount):+.3f}°"


@pytest.mark.slow
@_SLOW
def test_plant_imu_offsets_realistic_magnitude(plant_reference):
    """The offsets bar on the reference unit's own (realistic, small: |b| = 0.02–0.09 m/s²) biases,
    with the units' offsets and scales from the bench (thesis 3.6, ``ImuOutputCalibration``): a
    0.05° inclinometer on the machine resolves only g·0.05° ≈ 0.009 m/s² (S3 21 %, S4 10.5 %
    without the bench), the bench's ±g positions resolve the offset to the noise."""
    *_, cmp = plant_reference
    for name in ("S2", "S3", "S4"):
        _, err, inj = _imu_errors(cmp["imu"], name)
        assert err < OFFSET_BAR * inj, f"{name}: {err:.4f} against {inj:.4f} m/s²"


@pytest.fixture(scope="module")
def clear_bias_poses(plant_reference, tmp_path_factory):
    """The chain's static-pose manoeuvres (level and ramps) on the plant with every realistic
    effect, but the IMU biases drawn with a standard deviation of 0.25 m/s² (5× realistic):
    injected errors at a magnitude the 10 % bar can be judged on. Returns (poses, truth meta)."""
    import json
    from dataclasses import replace

    from dynweisys.sim import scenarios as S
    from dynweisys.sim.plant import Plant

    M, *_ = plant_reference
    work = tmp_path_factory.mktemp("imu_clear_bias")
    eff = S.resolve_effects("realistic")
    eff = replace(eff, imu_bias=replace(eff.imu_bias, accel_bias=0.25))
    M.simulate_bench(work, 1, effects=eff)
    meta = None
    for name, (sc, notes) in M._scenarios(1).items():
        if not name.startswith("imu_"):
            continue
        plant = Plant(None, effects=eff, as_built=sc.as_built, payload=sc.payload, terrain=sc.terrain, seed=1)
        rec, tr = plant.run(sc, progress=False)
        save_recording(rec, work / name)
        save_ground_truth(tr, work / name)
        (work / f"{name}.operator.json").write_text(json.dumps(notes))
        meta = tr.meta
    bench = [load_recording(work / M.bench_name(d)) for d in M.BENCH_ANGLES_DEG]
    return M.static_pose_recordings(work, LoaderModel()), meta, bench


@pytest.mark.slow
@_SLOW
def test_plant_imu_offsets_and_mounting_at_a_clear_bias(clear_bias_poses):
    """IMU mounting angles within 0.2° and offsets within 10 % of the injected error, the
    chain's procedures (``ImuOutputCalibration`` on the bench, then ``ImuCalibration`` on the
    machine's poses with the bench's offsets and scales held) on plant recordings whose biases
    are injected at 0.25 m/s² (std). Without the bench, S2's z offset is not determined (a chassis
    that only tilts by ±5° sees ≈ 1 g along z in every pose: z offset and z scale are one number),
    and the report says so; S3 and S4 meet the bar from the poses alone (4.3 %, 2.1 %)."""
    from dynweisys.calibration.imu import ImuCalibration, ImuOutputCalibration

    recs, meta, bench = clear_bias_poses
    lm = LoaderModel()
    out = ImuOutputCalibration(machine=lm).fit(bench)
    assert not out.report_["warnings"]
    est = ImuCalibration(machine=lm, fit_scale=True, output=out).fit(recs)
    alone = ImuCalibration(machine=lm, fit_scale=True).fit(recs)
    for s in lm.spec.imus:
        p = meta["imu_params"][s.name]
        inj = np.array([p["accel_bias"][0], p["accel_bias"][2]])
        for e in (est, alone):
            c = e.corrections_[s.name]
            mount = c.mount_angle - (s.mount_angle + p["misalignment"][1])
            assert abs(mount) < MOUNT_BAR, f"{s.name}: {math.degrees(mount):+.3f}°"
            if e is alone and s.name == "S2":
                assert not alone.determined_["S2"]["offset_z"]
                assert any(w.startswith("S2:") and "offset_z" in w for w in alone.report_["warnings"])
                continue
            err = np.array([c.offset[0], c.offset[2]]) - inj
            assert np.linalg.norm(err) < OFFSET_BAR * np.linalg.norm(inj), f"{s.name}: {err} against {inj}"


@pytest.mark.slow
@_SLOW
def test_plant_chassis_tilt_reference(plant_reference):
    """What the chassis IMU's calibration can give: the tilt (mounting angle and x offset
    combined, eq. A.14) over the static poses within 0.2° of the plant's chassis pitch."""
    M, work, procs, _ = plant_reference
    from dynweisys.position import PositionDetector

    rec, tr = load_recording(work / "imu_poses"), load_ground_truth(work / "imu_poses")
    out = PositionDetector(LoaderModel(), corrections=procs["imu"].corrections_, compute_strokes=False).run(rec)
    import json

    notes = json.loads((work / "imu_poses.operator.json").read_text())
    for t0, t1 in notes["windows"]:
        sel = (rec.time >= t0) & (rec.time <= t1)
        err = np.nanmean(out["tilt"][sel]) - np.mean(tr["chassis_pitch"][sel])
        assert abs(err) < MOUNT_BAR, f"pose at {t0:.0f} s: {math.degrees(err):+.2f}°"


@pytest.mark.slow
@_SLOW
def test_plant_line_drop_and_viscous_friction_together(plant_reference):
    """What eq. A.26 identifies per fast lift: the line drop plus the viscous part of the seal
    friction (2000 N s/m per cylinder), both ∝ v and independent of the pressures. Against the
    plant's true drop plus that share, c·v / (A_B (α² + 1)), at both oil temperatures."""
    *_, cmp = plant_reference
    lm = LoaderModel()
    cyl = lm.spec.cylinders_of("boom")
    a_a, a_b = sum(c.area_a for c in cyl), sum(c.area_b for c in cyl)
    for row in cmp["line_drop"]:
        both = row["dp_b_true"] + row["seal_viscous_true"] * row["speed"] / (a_b * ((a_a / a_b) ** 2 + 1.0))
        assert row["dp_b_a26"] == pytest.approx(both, rel=LINE_DROP_BAR), f"{row['speed'] * 1e3:.0f} mm/s"


@pytest.mark.slow
@_SLOW
def test_plant_line_drop(plant_reference):
    """Δp_B per speed and oil temperature against the plant's chamber − sensor pressure difference
    (A.8): the speed runs cold (30 °C) and warm (50 °C) separate the drop (∝ η(T), eq. A.19) from
    the viscous seal friction, which is recovered too."""
    *_, cmp = plant_reference
    temps = {round(r["temperature"]) for r in cmp["line_drop"]}
    assert len(temps) == 2
    for row in cmp["line_drop"]:
        assert row["dp_b_fit"] == pytest.approx(row["dp_b_true"], rel=LINE_DROP_BAR), \
            f"{row['speed'] * 1e3:.0f} mm/s at {row['temperature'] - 273.15:.0f} °C"
        assert row["seal_viscous_fit"] == pytest.approx(row["seal_viscous_true"], rel=0.3)
