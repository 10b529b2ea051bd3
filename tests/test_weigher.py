"""The weighing pipeline on plant recordings: rows, statuses, streaming = batch, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynweisys.flags import SampleFlag
from dynweisys.recording import Recording
from dynweisys.sim.plant import Plant
from dynweisys.weigher import STATUS_NAMES, Weigher, status_of


@pytest.fixture(scope="module")
def weigher():
    return Weigher()


def test_one_row_per_input_row_and_end_stroke_flagged(plant_lift):
    rec, _ = plant_lift
    weigher = Weigher(end_stroke_margin=0.03)
    res = weigher.run(rec)
    assert len(res) == len(rec.time) and len(res.mass) == len(rec.time)
    # the run starts and ends with the boom 15 mm off its end stop: inside a 30 mm margin (the
    # uncalibrated IMUs put the estimate a few mm off)
    est = res.signals["stroke_boom"]
    near = est < rec_min_stroke(weigher) + 0.03
    assert near[:50].all() and not near.all()
    end = (res.flags & int(SampleFlag.END_STROKE)) != 0
    np.testing.assert_array_equal(end[np.isfinite(est)], near[np.isfinite(est)] | _bucket_near(weigher, res)[np.isfinite(est)])
    assert np.all(np.isnan(res.mass[res.status >= 2]))
    # while lifted there are valid readings (their accuracy without a calibration record is a
    # benchmark figure, not a test: the IMU and friction errors of the plant are uncalibrated here)
    lifted = res.valid & (est > rec_min_stroke(weigher) + 0.05)
    assert lifted.sum() > 300


def _bucket_near(weigher, res):
    c = weigher.lm.spec.cylinders_of("bucket")[0]
    s = res.signals["stroke_bucket"]
    return (s < c.stroke_min + 0.03) | (s > c.stroke_max - 0.03)


def rec_min_stroke(weigher):
    return weigher.lm.spec.cylinders_of("boom")[0].stroke_min


def _with_faults(rec: Recording) -> Recording:
    ch = {k: np.array(v, dtype=float) for k, v in rec.channels.items()}
    n = len(rec.time)
    rng = np.random.default_rng(0)
    ch["p_boom_a"][rng.choice(n, 30, replace=False)] = np.nan  # pressure dropouts
    ch["p_bucket_b"][400:410] = 5e8  # out of range
    for k in ch:  # dropped CAN frames of S3
        if k.startswith("s3_"):
            ch[k][600:603] = np.nan
    for k in ch:  # a long IMU outage of S4
        if k.startswith("s4_"):
            ch[k][800:900] = np.nan
    return Recording(rec.time.copy(), ch, dict(rec.meta))


def test_bad_input_is_flagged_not_dropped(weigher, plant_lift):
    rec, _ = plant_lift
    bad = _with_faults(rec)
    res = weigher.run(bad)
    assert len(res) == len(rec.time)
    nan_p = np.isnan(bad.channels["p_boom_a"])
    assert np.all(res.flags[nan_p] & int(SampleFlag.PRESSURE_MISSING))
    assert np.all(res.flags[400:410] & int(SampleFlag.PRESSURE_RANGE))
    assert np.all(np.isnan(res.mass[nan_p]))
    # long S4 outage: position unknown after the coasting time, never a stale number
    assert np.all(np.isnan(res.mass[860:900]))
    assert np.all(res.status[860:900] == STATUS_NAMES.index("sensor_fault"))
    # and the weigher recovers afterwards
    assert np.isfinite(res.mass[910:1000]).mean() > 0.5


def test_streaming_equals_batch(weigher, plant_lift):
    rec, _ = plant_lift
    bad = _with_faults(rec)
    batch = weigher.run(bad)
    stream = weigher.stream()
    keys = list(bad.channels)
    out = np.array([stream.update({"t": t, **{k: bad.channels[k][i] for k in keys}}).mass
                    for i, t in enumerate(bad.time)])
    np.testing.assert_array_equal(np.isnan(out), np.isnan(batch.mass))
    np.testing.assert_allclose(out, batch.mass, rtol=1e-9, atol=1e-9, equal_nan=True)


@pytest.mark.parametrize("delays", [{"pressure_delay": 0.025},
                                    {"pressure_delay": 0.025, "derivative_delay": 0.015}])
def test_delays_streaming_equals_batch(plant_lift, delays):
    """A pressure delay of 2.5 samples (whole and fractional part), alone and with a derivative
    delay on top (the pressures by their sum, the other channels by the derivative delay, the
    derived angular accelerations not at all): stream and batch agree. A text column passes
    through the stream, a malformed pressure value in it counts as the batch's NaN."""
    rec, _ = plant_lift
    w = Weigher(**delays)
    sl = slice(300, 700)
    sub = Recording(rec.time[sl], {k: v[sl] for k, v in rec.channels.items()}, {})
    sub.channels["p_boom_a"] = sub.channels["p_boom_a"].copy()
    sub.channels["p_boom_a"][150] = np.nan
    batch = w.run(sub)
    s = w.stream()
    rows = [{"t": t, "operator": "anna", **{k: sub.channels[k][i] for k in sub.channels}}
            for i, t in enumerate(sub.time)]
    rows[150]["p_boom_a"] = "garbage"
    out = np.array([s.update(r).mass for r in rows])
    assert np.isnan(batch.mass[150:156]).any()   # the NaN reaches the weight 2.5 or 4 samples later
    assert np.all(np.isnan(batch.mass[:3]))  # the first three samples have no delayed pressure
    assert np.isfinite(batch.mass).mean() > 0.5
    np.testing.assert_allclose(out, batch.mass, rtol=1e-9, atol=1e-9, equal_nan=True)
    assert batch.meta["derivative_delay"] == delays.get("derivative_delay", 0.0)


@pytest.mark.parametrize("delays", [{}, {"pressure_delay": 0.025, "derivative_delay": 0.015}])
def test_a_stream_in_blocks_weighs_as_the_stream_and_the_batch(plant_lift, delays):
    """Blocks of 1, 2, 3, 72 … rows, cut through the faults (dropped S3 frames at 600–602, S4's
    outage from 800): the observer state and the delays' history carry over the cuts, so the
    blocks give the batch's and the per-sample stream's numbers and flags."""
    rec, _ = plant_lift
    bad = _with_faults(rec)
    w = Weigher(**delays)
    sl = slice(450, 950)
    sub = Recording(bad.time[sl], {k: v[sl] for k, v in bad.channels.items()}, {})
    batch = w.run(sub)
    s = w.stream()
    one = np.array([s.update({"t": t, **{k: v[i] for k, v in sub.channels.items()}}).mass
                    for i, t in enumerate(sub.time)])
    b = w.stream()
    cuts = [0, 1, 3, 6, 78, 151, 152, 153, 349, 352, 500]
    parts = [b.update_block({"t": sub.time[i:j], **{k: v[i:j] for k, v in sub.channels.items()}})
             for i, j in zip(cuts, cuts[1:], strict=False)]
    mass = np.concatenate([p.mass for p in parts])
    flags = np.concatenate([p.flags for p in parts])
    assert sum(len(p) for p in parts) == len(sub.time)
    np.testing.assert_array_equal(flags, batch.flags)
    np.testing.assert_allclose(mass, batch.mass, rtol=1e-9, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(mass, one, rtol=1e-9, atol=1e-9, equal_nan=True)
    assert np.isfinite(mass).mean() > 0.3
    with pytest.raises(ValueError, match="blocks"):
        b.update({"t": 99.0, **{k: v[0] for k, v in sub.channels.items()}})
    with pytest.raises(ValueError, match="sample by sample"):
        s.update_block({"t": sub.time[:2], **{k: v[:2] for k, v in sub.channels.items()}})


def test_run_delays_equals_one_weigher_per_delay(plant_lift):
    """The time-lag calibration's grid: one pose detection for every pressure delay gives what a
    weigher built with that delay gives (with a derivative delay and a record's pressure offset
    on the way); bad delays raise before anything is weighed."""
    from dynweisys.calibration import CalibrationEntry, CalibrationRecord

    rec, _ = plant_lift
    sl = slice(300, 600)
    sub = Recording(rec.time[sl], {k: v[sl] for k, v in rec.channels.items()}, {})
    cal = CalibrationRecord(Weigher().lm.spec.name)
    cal.add("pressure_offsets", CalibrationEntry("test", {"p_boom_a": (1.0e5, "Pa")}))
    w = Weigher(calibration=cal, derivative_delay=0.01, pressure_delay=0.02)
    delays = [0.0, 0.015, 0.04]
    many = w.run_delays(sub, delays)
    assert [r.meta["pressure_delay"] for r in many] == delays
    for d, r in zip(delays, many, strict=True):
        one = Weigher(calibration=cal, derivative_delay=0.01, pressure_delay=d).run(sub)
        np.testing.assert_array_equal(r.flags, one.flags)
        np.testing.assert_allclose(r.mass, one.mass, rtol=1e-9, atol=1e-9, equal_nan=True)
        np.testing.assert_allclose(r.signals["tq1_meas"], one.signals["tq1_meas"], rtol=1e-9, equal_nan=True)
    assert not np.allclose(many[0].mass, many[2].mass, equal_nan=True)  # the delay really differs
    assert w.pressure_delay == 0.02  # the weigher itself is left as it was
    with pytest.raises(ValueError, match="finite and >= 0"):
        w.run_delays(sub, [0.01, -0.01])


def test_derivative_delay_delays_every_channel_but_the_derived_accelerations():
    w = Weigher(pressure_delay=0.02, derivative_delay=0.01)
    t = np.arange(0, 2, 0.01)
    x = np.sin(3 * t)
    out = w._delay_channels(t, {"p_boom_a": x, "s3_ax": x, "s3_gy": x, "s3_dgy": x, "oil_temp": x})
    ok = t >= 0.05
    np.testing.assert_allclose(out["p_boom_a"][ok], np.interp(t[ok] - 0.03, t, x), rtol=1e-12)
    for k in ("s3_ax", "s3_gy", "oil_temp"):
        np.testing.assert_allclose(out[k][ok], np.interp(t[ok] - 0.01, t, x), rtol=1e-12)
    assert out["s3_dgy"] is x
    # longer than the recording: nothing left; a column that is no signal passes through
    names = np.array(["a"] * 5)
    out = Weigher(derivative_delay=0.5)._delay_channels(t[:5], {"s3_ax": x[:5], "label": names})
    assert np.all(np.isnan(out["s3_ax"])) and out["label"] is names
    with pytest.raises(ValueError, match="delays must be finite"):
        Weigher(derivative_delay=-0.01)


def test_derivative_delay_of_a_causal_slope_and_of_nothing():
    """A causal 3-point slope of a rate lags it by one sample (here 20 ms at 50 Hz); without an IMU
    pair of rate and derived acceleration there is nothing to find: NaN, or the default given."""
    from dynweisys.calibration.time_lag import derivative_delay

    t = np.arange(0, 10, 0.02)
    gy = np.sin(2.1 * t) + 0.3 * np.sin(5.3 * t)
    dgy = np.full_like(gy, np.nan)
    dgy[2:] = (gy[2:] - gy[:-2]) / 0.04
    rec = Recording(t, {"s2_gy": gy, "s2_dgy": dgy}, {})
    assert derivative_delay([rec]) == pytest.approx(0.02, abs=1e-9)
    bare = Recording(t, {"p_boom_a": gy}, {})
    assert np.isnan(derivative_delay([bare])) and derivative_delay([bare], default=0.0) == 0.0


def test_derivative_delay_of_the_plants_imus_is_found_and_mends_rough_operation():
    """Rough operation (abrupt boom starts and stops, 1724 kg; thesis 5.5) on the plant with ideal
    sensors and no friction: the IMUs derive ``dgy`` with a causal 3-point slope, one sample
    (10 ms) behind their rate. :func:`derivative_delay` finds it from the IMU channels alone, and
    with the other channels delayed by it the payload error falls to under a third (measured
    278 → 49.8 kg RMS, unfiltered)."""
    from dynweisys.calibration.time_lag import derivative_delay
    from dynweisys.sim import scenarios

    sc = scenarios.rough_start_stop(payload_mass=1724.0, seed=4)
    rec, truth = Plant(payload=sc.payload, seed=4).run(sc, progress=False)
    dd = derivative_delay([rec])
    assert dd == pytest.approx(0.01, abs=5e-4)
    m = np.asarray(truth.channels["payload_mass"], float)
    rms = {}
    for d in (0.0, dd):
        r = Weigher(friction=False, derivative_delay=d).run(rec)
        ok = r.valid & np.isfinite(r.mass)
        assert ok.mean() > 0.9
        rms[d] = float(np.sqrt(np.mean((r.mass[ok] - m[ok]) ** 2)))
    assert rms[dd] < rms[0.0] / 3.0, rms


def test_status_priority():
    f = np.array([0, SampleFlag.STANDSTILL, SampleFlag.END_STROKE | SampleFlag.STANDSTILL,
                  SampleFlag.IMU_FAULT | SampleFlag.END_STROKE, SampleFlag.NOT_DETERMINABLE])
    assert [STATUS_NAMES[i] for i in status_of(f)] == ["valid", "standstill", "end_stroke", "sensor_fault",
                                                       "not_determinable"]


def test_calibration_for_another_machine_is_rejected(tmp_path):
    from dynweisys.calibration import CalibrationRecord

    p = CalibrationRecord("some_other_loader").to_toml(tmp_path / "x.toml")
    with pytest.raises(ValueError, match="calibration record is for 'some_other_loader'"):
        Weigher(calibration=p)


_SLICE = slice(250, 330)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_streaming_weigher_never_raises_and_keeps_rows(weigher, plant_lift, data):
    """Random NaNs, dropped samples, spikes and out-of-range values: no exception, one row each."""
    rec, _ = plant_lift
    keys = list(rec.channels)
    n = _SLICE.stop - _SLICE.start
    stream = weigher.stream()
    count = 0
    for i in range(n):
        j = _SLICE.start + i
        sample = {"t": float(rec.time[j]), **{k: float(rec.channels[k][j]) for k in keys}}
        action = data.draw(st.sampled_from(["keep"] * 6 + ["nan", "drop", "spike", "huge", "inf"]))
        k = data.draw(st.sampled_from(keys))
        if action == "nan":
            sample[k] = math.nan
        elif action == "drop":
            del sample[k]
        elif action == "spike":
            sample[k] *= data.draw(st.floats(-50, 50))
        elif action == "huge":
            sample[k] = 1e12
        elif action == "inf":
            sample[k] = math.inf
        out = stream.update(sample)
        assert out.status in STATUS_NAMES
        assert math.isnan(out.mass) or (out.status in ("valid", "standstill") and math.isfinite(out.mass))
        count += 1
    assert count == n


def test_fractional_pressure_delay_is_linear_interpolation():
    """p(t − d) by interpolation between samples: compare with numpy.interp on a smooth signal."""
    w = Weigher(pressure_delay=0.037)
    t = np.arange(0, 2, 0.01)
    p = 1e7 + 1e6 * np.sin(3 * t)
    out = w._delay_channels(t, {"p_boom_a": p, "s3_ax": t})
    ok = t >= 0.037 + 0.01
    np.testing.assert_allclose(out["p_boom_a"][ok], np.interp(t[ok] - 0.037, t, p), rtol=1e-12)
    assert np.all(np.isnan(out["p_boom_a"][:4])) and out["s3_ax"] is t


def test_pressure_offsets_of_the_record_are_subtracted(weigher, plant_lift):
    """A sensor zero offset in the recording and the same offset in the record cancel (batch and stream);
    without the record the payload moves by the offset's torque, so the entry is really applied."""
    from dynweisys.calibration import CalibrationEntry, CalibrationRecord

    rec, _ = plant_lift
    sl = slice(400, 520)
    offsets = {"p_boom_a": 2.0e5, "p_boom_b": -0.5e5, "p_bucket_a": 0.3e5}
    shifted = {k: (v[sl] + offsets.get(k, 0.0)) for k, v in rec.channels.items()}
    sub = Recording(rec.time[sl], {k: v[sl] for k, v in rec.channels.items()}, {})
    sub_shifted = Recording(rec.time[sl], shifted, {})
    cal = CalibrationRecord(weigher.lm.spec.name)
    cal.add("pressure_offsets", CalibrationEntry("test", {k: (v, "Pa") for k, v in offsets.items()}))
    w_cal = Weigher(calibration=cal)
    ref = weigher.run(sub).mass
    ok = np.isfinite(ref)
    assert ok.sum() > 50
    np.testing.assert_allclose(w_cal.run(sub_shifted).mass[ok], ref[ok], rtol=1e-9, atol=1e-6)
    s = w_cal.stream()
    out = np.array([s.update({"t": t, **{k: sub_shifted.channels[k][i] for k in shifted}}).mass
                    for i, t in enumerate(sub.time)])
    np.testing.assert_allclose(out[ok], ref[ok], rtol=1e-9, atol=1e-6)
    # the offsets move the uncorrected payload by tens of kg: the entry matters
    assert np.nanmedian(np.abs(weigher.run(sub_shifted).mass[ok] - ref[ok])) > 20.0


def test_pressure_span_errors_of_the_record_are_corrected(weigher, plant_lift):
    """A span (gain) error and offset in the recording and the same in the record's
    ``pressure_offsets`` entry (``p_<fn>_<a|b>_gain``) cancel, batch and stream: the reading is
    corrected as (reading − offset) / (1 + gain); without the gain the payload moves."""
    from dynweisys.calibration import CalibrationEntry, CalibrationRecord

    rec, _ = plant_lift
    sl = slice(400, 520)
    gains = {"p_boom_a": -0.006, "p_bucket_b": 0.004}
    offsets = {"p_boom_a": 0.4e5, "p_bucket_b": -0.2e5}
    sub = Recording(rec.time[sl], {k: v[sl] for k, v in rec.channels.items()}, {})
    bad = {k: (v * (1.0 + gains.get(k, 0.0)) + offsets.get(k, 0.0)) for k, v in sub.channels.items()}
    sub_bad = Recording(sub.time, bad, {})
    vals = {**{k: (v, "Pa") for k, v in offsets.items()}, **{f"{k}_gain": (g, "1") for k, g in gains.items()}}
    cal = CalibrationRecord(weigher.lm.spec.name)
    cal.add("pressure_offsets", CalibrationEntry("test", vals))
    ref = weigher.run(sub).mass
    ok = np.isfinite(ref)
    assert ok.sum() > 50
    w_cal = Weigher(calibration=cal)
    np.testing.assert_allclose(w_cal.run(sub_bad).mass[ok], ref[ok], rtol=1e-9, atol=1e-6)
    s = w_cal.stream()
    out = np.array([s.update({"t": t, **{k: sub_bad.channels[k][i] for k in bad}}).mass for i, t in enumerate(sub.time)])
    np.testing.assert_allclose(out[ok], ref[ok], rtol=1e-9, atol=1e-6)
    only_offsets = CalibrationRecord(weigher.lm.spec.name)
    only_offsets.add("pressure_offsets", CalibrationEntry("test", {k: (v, "Pa") for k, v in offsets.items()}))
    assert np.nanmedian(np.abs(Weigher(calibration=only_offsets).run(sub_bad).mass[ok] - ref[ok])) > 10.0


def test_full_model_exposes_per_joint_torques_for_the_diagnosis(plant_lift):
    """With the full model the result carries TQ1_model and TQ2_model one by one (eq. 4.42), and
    the diagnosis' residual table gets meaningful per-joint residuals; the reduced model gives
    only the difference (eq. 4.48)."""
    from dynweisys.gap.residuals import from_weigh_result

    rec, _ = plant_lift
    sl = slice(400, 460)
    sub = Recording(rec.time[sl], {k: v[sl] for k, v in rec.channels.items()}, {})
    full = Weigher(model="full").run(sub)
    s = full.signals
    ok = np.isfinite(s["model_difference"])
    assert ok.sum() > 40
    np.testing.assert_allclose(s["tq1_model"][ok] - s["tq2_model"][ok], s["model_difference"][ok], rtol=1e-9)
    # the loader's own weight loads J1 far more than J2
    assert np.all(np.abs(s["tq1_model"][ok]) > 2 * np.abs(s["tq2_model"][ok]))
    tab = from_weigh_result(full, 1024.0, sub)
    assert np.isfinite(tab.tq2_model[ok]).all() and np.any(tab.tq2_model[ok] != 0)
    for fn in ("boom", "bucket"):
        assert np.isfinite(tab.lever_j1[fn]).all() and np.isfinite(tab.seal_load_rod[fn]).all()
    assert "tq1_model" not in Weigher().run(sub).signals


def _rotated_imu(rec, imu: str, delta: float):
    """The recording with IMU ``imu``'s accelerometer turned by ``delta`` about y (mounted off)."""
    import dataclasses

    ch = dict(rec.channels)
    ax, az = np.asarray(ch[f"{imu}_ax"], float), np.asarray(ch[f"{imu}_az"], float)
    ch[f"{imu}_ax"] = np.cos(delta) * ax + np.sin(delta) * az
    ch[f"{imu}_az"] = -np.sin(delta) * ax + np.cos(delta) * az
    return dataclasses.replace(rec, channels=ch)


def _residual_change(r0, r1, m):
    """Change of the difference-torque residual N − m·D from weigh result r0 to r1 (eq. 4.48)."""
    def numerator(r):
        s = r.signals
        return s["tq1_meas"] - s["tq2_meas"] - s["model_difference"]
    return numerator(r1) - numerator(r0) - m * (r1.signals["denominator"] - r0.signals["denominator"])


def test_angle_sensitivities_predict_a_mounting_error(weigher, plant_lift):
    """Weigher.angle_sensitivities against an independent route: re-weighing the recording with
    one IMU's accelerometer turned by 0.5° (through the position detector and the base motion,
    which the finite differences bypass). The change of the difference-torque residual
    N − m·D is a combination of the three sensitivity columns (R² > 0.99, measured 0.998–0.9999);
    the frame IMU S2 turns φ_BM by +δ, the tool-link IMU S4 turns φ_4 by −δ, the boom IMU S3
    turns φ_BM by −δ and the gravity direction by +δ (coefficients to 5 %)."""
    rec, _ = plant_lift
    m, delta = 1024.0, math.radians(0.5)
    r0 = weigher.run(rec, angle_sensitivities=True)
    sens = weigher.angle_sensitivities(rec)
    assert set(sens) == {f"{k}_{a}" for k in ("num", "den")
                         for a in ("phi_bm", "phi_4", "gravity", "dphi_bm", "dphi_4")}
    np.testing.assert_allclose(sens["num_phi_bm"], r0.signals["sens_num_phi_bm"], equal_nan=True)
    X = np.column_stack([sens[f"num_{a}"] - m * sens[f"den_{a}"] for a in ("phi_bm", "phi_4", "gravity")])
    expected = {"s2": {0: 1.0}, "s4": {1: -1.0}, "s3": {0: -1.0, 2: 1.0}}
    for imu, coef in expected.items():
        r1 = weigher.run(_rotated_imu(rec, imu, delta))
        dr = _residual_change(r0, r1, m)
        ok = np.isfinite(dr) & r0.valid & r1.valid & np.all(np.isfinite(X), axis=1)
        assert ok.sum() > 500
        b, *_ = np.linalg.lstsq(X[ok], dr[ok], rcond=None)
        res = dr[ok] - X[ok] @ b
        assert 1 - res @ res / (dr[ok] @ dr[ok]) > 0.99, imu
        for k, v in coef.items():
            assert b[k] / delta == pytest.approx(v, abs=0.05), (imu, b / delta)


def test_rate_sensitivities_predict_a_gyro_offset(weigher, plant_lift):
    """The rate sensitivities against an independent route: re-weighing the recording with a
    constant offset on one gyro (through the position observer, the stroke velocities and the
    friction compensation eq. 4.11). A frame-gyro offset δ makes the boom rate φ̇_BM (gyro S3
    minus S2, 2.6.5) read −δ: where the boom stands still the friction compensation, tanh(k v)
    with 1/k = 2.5 mm/s, then takes a few mm/s of creep for real. The change of N − m·D is a
    combination of the rate and angle sensitivity columns (the observer, eq. 3.18, also turns a
    rate offset into an angle offset δ/L), with the φ̇_BM coefficient −δ to 5 %."""
    import dataclasses

    from dynweisys.position import DEFAULT_OBSERVER_GAIN

    rec, _ = plant_lift
    m, delta = 1024.0, 2.0e-3
    r0 = weigher.run(rec, angle_sensitivities=True)
    names = ("phi_bm", "phi_4", "gravity", "dphi_bm", "dphi_4")
    s = r0.signals
    X = np.column_stack([s[f"sens_num_{a}"] - m * s[f"sens_den_{a}"] for a in names])
    ch = dict(rec.channels)
    ch["s2_gy"] = np.asarray(ch["s2_gy"], float) + delta
    r1 = weigher.run(dataclasses.replace(rec, channels=ch))
    dr = _residual_change(r0, r1, m)
    ok = np.isfinite(dr) & r0.valid & r1.valid & np.all(np.isfinite(X), axis=1)
    assert ok.sum() > 500
    assert np.sqrt(np.mean(dr[ok] ** 2)) > 100.0          # the offset matters: > 100 N m RMS
    b, *_ = np.linalg.lstsq(X[ok], dr[ok], rcond=None)
    res = dr[ok] - X[ok] @ b
    assert 1 - res @ res / (dr[ok] @ dr[ok]) > 0.95
    assert b[3] / delta == pytest.approx(-1.0, abs=0.05), b / delta
    assert b[0] / delta == pytest.approx(-1.0 / DEFAULT_OBSERVER_GAIN, abs=0.1), b / delta
